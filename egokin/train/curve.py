"""Training curves from a run's `metrics.jsonl`: window means at chosen
iterations, the tables of docs/UHC.md and docs/KINPOLY.md.

Every trainer's default progress (`egokin.train.loop.DefaultProgress` and the
kinematic-policy / baseline trainers) appends one JSON object per iteration
to RUN/metrics.jsonl, with an `iteration` key (1-based) and host floats.
"""

from __future__ import annotations

import json
import math
import os

# The columns `egokin curve` shows for a UHC run unless --keys says otherwise.
UHC_KEYS = ("episode/length", "episode/return", "episode/success_rate",
            "env/body_pos_error", "ppo/clip_frac", "ppo/kl",
            "policy/action_abs")


def metrics_path(run: str) -> str:
  """RUN/metrics.jsonl of a run directory, or `run` itself when a file."""
  path = os.path.join(run, "metrics.jsonl") if os.path.isdir(run) else run
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{path}: no metrics file (a run directory of "
                            "`egokin train ...` holds metrics.jsonl)")
  return path


def read_metrics(path: str) -> list[dict]:
  """The rows of a metrics.jsonl, in file order. A line that is not a JSON
  object with an integer `iteration` is an error naming the file and line;
  a resumed run that re-ran iterations keeps the last row of each."""
  by_iteration = {}
  with open(path, encoding="utf-8") as f:
    for n, line in enumerate(f, 1):
      if not line.strip():
        continue
      try:
        row = json.loads(line)
      except json.JSONDecodeError as e:
        raise ValueError(f"{path}:{n}: not JSON ({e.msg})") from None
      if not isinstance(row, dict) or not isinstance(row.get("iteration"),
                                                     int):
        raise ValueError(f"{path}:{n}: expected an object with an integer "
                         "'iteration' key")
      by_iteration[row["iteration"]] = row
  return [by_iteration[i] for i in sorted(by_iteration)]


def window_means(rows: list[dict], keys, ends, window: int) -> list[dict]:
  """For each iteration `e` of `ends`: {'first', 'last', 'rows', key: mean}
  over the rows with e - window < iteration <= e. Non-finite values (e.g. a
  success rate of an iteration where no episode ended) and missing keys are
  left out of a mean; a key with no value in the window is NaN."""
  if window < 1:
    raise ValueError(f"window must be >= 1, got {window}")
  out = []
  for e in ends:
    sel = [r for r in rows if e - window < r["iteration"] <= e]
    its = [r["iteration"] for r in sel]
    entry = {"first": min(its) if its else None,
             "last": max(its) if its else None, "rows": len(sel)}
    for k in keys:
      vals = [float(r[k]) for r in sel
              if isinstance(r.get(k), (int, float)) and math.isfinite(r[k])]
      entry[k] = sum(vals) / len(vals) if vals else math.nan
    out.append(entry)
  return out


def default_ends(rows: list[dict], every: int) -> list[int]:
  """Every `every`-th iteration up to the last one, and the last one."""
  if not rows:
    return []
  last = rows[-1]["iteration"]
  ends = list(range(every, last + 1, every))
  return ends if ends and ends[-1] == last else ends + [last]


def markdown_table(entries: list[dict], keys) -> str:
  """| iterations | key ... | rows, values to 3 significant digits."""
  head = "| iterations | " + " | ".join(keys) + " |"
  sep = "|---" * (len(keys) + 1) + "|"
  lines = [head, sep]
  for e in entries:
    span = "-" if e["rows"] == 0 else f"{e['first']}-{e['last']}"
    lines.append(f"| {span} | " + " | ".join(
        "nan" if math.isnan(e[k]) else f"{e[k]:.3g}" for k in keys) + " |")
  return "\n".join(lines)
