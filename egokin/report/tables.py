"""Result tables in the paper's layout, as markdown and as HTML.

`results_table(rows, title)` builds Table 1 (main methods) or Table 2
(ablations) with the paper's columns: S_inter, E_root, E_cam, E_mpjpe,
E_acc, FS, PT; `per_class_table` the success rate per action. A row is
`TableRow(method, summary, simulated)` with an `egokin.evaluation.summarize`
result; a method that is not simulated shows no S_inter ("-"), as the paper's
kinematic rows. Missing values show as "-".
"""

from __future__ import annotations

import dataclasses
import html
from collections.abc import Mapping, Sequence
from typing import Any

from egokin.model import smpl_constants as C

# (summary key, header, unit, format): the paper's Table 1 columns.
COLUMNS = (
    ("success_rate", "S_inter", "%", "{:.1f}"),
    ("root_error", "E_root", "", "{:.3f}"),
    ("cam_error", "E_cam", "", "{:.3f}"),
    ("mpjpe", "E_mpjpe", "mm", "{:.1f}"),
    ("accel_error", "E_acc", "mm/frame²", "{:.2f}"),
    ("foot_skating", "FS", "mm", "{:.2f}"),
    ("penetration", "PT", "mm", "{:.2f}"),
)
MISSING = "-"


@dataclasses.dataclass(frozen=True)
class Table:
  """A rendered-ready table: header and rows of strings."""

  title: str
  header: tuple[str, ...]
  rows: tuple[tuple[str, ...], ...]
  note: str = ""


@dataclasses.dataclass(frozen=True)
class TableRow:
  method: str
  summary: Mapping[str, Any]
  simulated: bool = True


def _fmt(value, fmt: str, percent: bool = False) -> str:
  if value is None:
    return MISSING
  return fmt.format(100.0 * value if percent else value)


def results_table(rows: Sequence[TableRow], title: str,
                  note: str = "") -> Table:
  """Table 1 / 2: one row per method, the paper's columns."""
  header = ("Method",) + tuple(f"{h} ({u})" if u else h
                               for _, h, u, _ in COLUMNS) + ("takes",)
  body = []
  for r in rows:
    cells = [r.method]
    for key, _, unit, fmt in COLUMNS:
      value = r.summary.get(key)
      if key == "success_rate" and not r.simulated:
        value = None
      cells.append(_fmt(value, fmt, unit == "%"))
    cells.append(str(r.summary.get("takes", 0)))
    body.append(tuple(cells))
  return Table(title, header, tuple(body), note)


def per_class_table(rows: Sequence[TableRow], title: str) -> Table:
  """Success rate (%) per action class, with the number of takes."""
  header = ("Method",) + tuple(f"{a} (%)" for a in C.SUCCESS_CLASSES) + (
      "all (%)",)
  body = []
  for r in rows:
    per = r.summary.get("per_class", {})
    cells = [r.method]
    for a in C.SUCCESS_CLASSES:
      c = per.get(a)
      if c is None or c.get("success_rate") is None or not r.simulated:
        cells.append(MISSING)
      else:
        cells.append(f"{100 * c['success_rate']:.1f} ({c['takes']})")
    overall = r.summary.get("success_rate") if r.simulated else None
    cells.append(_fmt(overall, "{:.1f}", True))
    body.append(tuple(cells))
  return Table(title, header, tuple(body),
               "cells: success rate (number of takes of the class)")


def repeats_table(stats: Mapping[str, Mapping[str, Any]], title: str) -> Table:
  """S_inter over repeated runs (`runner.repeat_stats` per method): mean ±
  standard deviation over the runs, per class and overall, and each run's
  overall rate."""
  header = (("Method", "runs") + tuple(f"{a} (%)" for a in C.SUCCESS_CLASSES)
            + ("all (%)", "per run (%)"))

  def pm(mean, std):
    return MISSING if mean is None else f"{100 * mean:.1f} ± {100 * std:.1f}"

  body = []
  for method, s in stats.items():
    cells = [method, str(s["runs"])]
    for a in C.SUCCESS_CLASSES:
      c = s["per_class"].get(a)
      cells.append(MISSING if c is None else pm(c["mean"], c["std"]))
    cells.append(pm(s["success_mean"], s["success_std"]))
    cells.append(", ".join(_fmt(v, "{:.0f}", True) for v in s["success_rate"]))
    body.append(tuple(cells))
  perturb = next(iter(stats.values()))["perturb"] if stats else 0.0
  return Table(title, header, tuple(body),
               f"run 0 is the tables' run; runs 1.. start from the method's "
               f"own first state with each joint angle moved by {perturb:g} x "
               f"N(0, 1) rad. Mean ± standard deviation over the runs.")


def to_markdown(table: Table) -> str:
  """A GitHub-flavoured markdown table, its title as a bold line."""
  def line(cells):
    return "| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |"
  out = [f"**{table.title}**", "", line(table.header),
         "|" + "|".join(["---"] + ["---:"] * (len(table.header) - 1)) + "|"]
  out += [line(r) for r in table.rows]
  if table.note:
    out += ["", f"_{table.note}_"]
  return "\n".join(out) + "\n"


def to_html(table: Table) -> str:
  """An HTML <table> with a caption (escaped)."""
  esc = html.escape
  head = "".join(f"<th>{esc(h)}</th>" for h in table.header)
  body = "".join(
      "<tr>" + "".join(f"<td>{esc(c)}</td>" for c in r) + "</tr>"
      for r in table.rows)
  note = (f'<p class="note">{esc(table.note)}</p>' if table.note else "")
  return (f'<table><caption>{esc(table.title)}</caption><thead><tr>{head}'
          f"</tr></thead><tbody>{body}</tbody></table>{note}")
