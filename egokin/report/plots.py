"""Report plots (matplotlib, Agg backend, PNG): training curves, success bars.

`training_curves(run, out_png)` reads a run directory's `metrics.jsonl` (the
format of `egokin.train.loop` and `egokin sweep`: one JSON object per line
with "iteration" (or "step") and scalar metrics; a "member" column makes one
line per sweep member) and plots up to six metrics, one panel each.
`success_bars(rows, out_png)` draws the per-class success rate of each method.

matplotlib is the optional `plot` extra: without it, both raise
`PlotUnavailable` (the report skips its plots and says so).
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from egokin.io import atomic_write
from egokin.train.curve import read_metrics_jsonl
from egokin.model import smpl_constants as C

# Metrics plotted first when a run logs them (UHC / kinematic policy runs).
PREFERRED = ("episode/return", "episode/success_rate", "loss/total",
             "env/fell", "loss/supervised", "eval/mpjpe", "rollout/reward",
             "loss/policy", "loss/value")
MAX_PANELS = 6


class PlotUnavailable(RuntimeError):
  """matplotlib is not installed."""


def pyplot():
  """matplotlib.pyplot on the Agg backend; PlotUnavailable without it."""
  try:
    import matplotlib  # pylint: disable=import-outside-toplevel
  except ImportError:
    raise PlotUnavailable("matplotlib is not installed (pip install "
                          "'egokin[plot]')") from None
  matplotlib.use("Agg", force=True)
  import matplotlib.pyplot as plt  # pylint: disable=import-outside-toplevel
  return plt


def _save(fig, path: str) -> str:
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  buf = io.BytesIO()
  fig.savefig(buf, format="png", dpi=100)
  fig.clf()
  atomic_write(path, lambda f: f.write(buf.getvalue()))
  return path


def curve_keys(rows: Sequence[Mapping[str, Any]],
               keys: Sequence[str] | None = None) -> list[str]:
  """The metrics to plot: `keys`, else the preferred ones present, then
  other numeric ones, at most `MAX_PANELS`."""
  numeric = [k for k in rows[0] if k not in ("iteration", "step", "member")
             and isinstance(rows[0][k], (int, float))]
  for r in rows[1:]:
    numeric += [k for k in r if k not in numeric and k not in
                ("iteration", "step", "member")
                and isinstance(r[k], (int, float))]
  if keys is not None:
    missing = [k for k in keys if k not in numeric]
    if missing:
      raise ValueError(f"metrics {missing} are not logged (have "
                       f"{sorted(numeric)})")
    return list(keys)
  chosen = [k for k in PREFERRED if k in numeric]
  chosen += [k for k in numeric if k not in chosen]
  return chosen[:MAX_PANELS]


def training_curves(run: str, out_png: str, keys: Sequence[str] | None = None,
                    title: str | None = None) -> str:
  """Plots a run's metrics.jsonl against its iteration; returns the PNG path."""
  plt = pyplot()
  rows = read_metrics_jsonl(run)
  keys = curve_keys(rows, keys)
  xkey = "iteration" if "iteration" in rows[0] else (
      "step" if "step" in rows[0] else None)
  members = sorted({r.get("member") for r in rows}, key=str)
  cols = min(3, len(keys))
  nrows = -(-len(keys) // cols)
  fig, axes = plt.subplots(nrows, cols, figsize=(4 * cols, 2.8 * nrows),
                           squeeze=False)
  for ax, key in zip(axes.ravel(), keys):
    for mem in members:
      sel = [r for r in rows if r.get("member") == mem and key in r]
      x = [r[xkey] if xkey else i for i, r in enumerate(sel)]
      label = None if mem is None else f"member {mem}"
      ax.plot(x, [r[key] for r in sel], lw=1.2, label=label)
    ax.set_title(key, fontsize=9)
    ax.set_xlabel(xkey or "row", fontsize=8)
    ax.tick_params(labelsize=7)
    if len(members) > 1 and len(members) <= 8:
      ax.legend(fontsize=6)
  for ax in axes.ravel()[len(keys):]:
    ax.axis("off")
  fig.suptitle(title or os.path.basename(os.path.normpath(run)), fontsize=10)
  fig.tight_layout()
  try:
    return _save(fig, out_png)
  finally:
    plt.close(fig)


def success_bars(per_method: Mapping[str, Mapping[str, Any]], out_png: str,
                 title: str = "S_inter per action") -> str:
  """Grouped bars: per action class, each method's success rate (%).

  Args:
    per_method: method -> `egokin.evaluation.summarize` result.
    out_png: where to write.
  """
  plt = pyplot()
  actions = [a for a in C.SUCCESS_CLASSES if any(
      a in s.get("per_class", {}) for s in per_method.values())]
  fig, ax = plt.subplots(figsize=(max(4.0, 1.6 * len(actions) + 2), 3.2))
  width = 0.8 / max(len(per_method), 1)
  x = np.arange(len(actions))
  for i, (name, s) in enumerate(per_method.items()):
    rates = [s.get("per_class", {}).get(a, {}).get("success_rate")
             for a in actions]
    vals = [np.nan if r is None else 100.0 * r for r in rates]
    ax.bar(x + (i - (len(per_method) - 1) / 2) * width, vals, width,
           label=name)
  ax.set_xticks(x, actions)
  ax.set_ylim(0, 105)
  ax.set_ylabel("success (%)")
  ax.set_title(title, fontsize=10)
  if per_method:
    ax.legend(fontsize=7, loc="lower right")
  fig.tight_layout()
  try:
    return _save(fig, out_png)
  finally:
    plt.close(fig)
