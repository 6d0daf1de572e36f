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
from typing import Any

from egokin.io import FileFormatError

# The columns `egokin curve` shows for a UHC run unless --keys says otherwise.
UHC_KEYS = ("episode/length", "episode/return", "episode/success_rate",
            "env/body_pos_error", "ppo/clip_frac", "ppo/kl",
            "policy/action_abs")
# The key that orders the rows (`iteration`; some trainers write `step`).
STEP_KEYS = ("iteration", "step")


def read_metrics_jsonl(path: str) -> list[dict[str, Any]]:
  """Rows of a metrics.jsonl file (a run directory or the file itself).

  Raises:
    FileNotFoundError; FileFormatError naming the file and line.
  """
  if os.path.isdir(path):
    path = os.path.join(path, "metrics.jsonl")
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{path}: no such metrics file")
  rows = []
  with open(path, encoding="utf-8") as f:
    for i, line in enumerate(f, 1):
      if not line.strip():
        continue
      try:
        row = json.loads(line)
      except json.JSONDecodeError as e:
        raise FileFormatError(f"{path}: line {i}: not JSON ({e})") from None
      if not isinstance(row, dict):
        raise FileFormatError(f"{path}: line {i}: expected a JSON object")
      rows.append(row)
  if not rows:
    raise FileFormatError(f"{path}: no rows")
  return rows


def read_metrics(path: str) -> list[dict]:
  """The rows of a run directory's (or a file's) metrics.jsonl, by their
  `iteration` (or `step`) key, ascending; a resumed run that re-ran
  iterations keeps the last row of each. A row without an integer one is an
  error naming the file and line."""
  rows = read_metrics_jsonl(path)
  key = next((k for k in STEP_KEYS if k in rows[0]), STEP_KEYS[0])
  by_step = {}
  for n, row in enumerate(rows, 1):
    if not isinstance(row.get(key), int):
      raise FileFormatError(f"{path}: row {n}: expected an integer "
                            f"'{key}' key")
    by_step[row[key]] = dict(row, iteration=row[key])
  return [by_step[i] for i in sorted(by_step)]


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
