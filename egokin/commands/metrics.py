"""`egokin metrics`: pose metrics of one predicted sequence against its ground truth.

    egokin metrics --pred P.npz --gt G.npz [--json OUT.json]

Each npz holds `root` (T, 7) and `jpos` (T, 24, 3), and optionally `head` (T, 7)
(xyz in metres + quaternion wxyz; SMPL joint order). `cam_error` is reported only when
both files have `head`. The JSON is the flat dict of `egokin.metrics.compute_all`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import zipfile
from pathlib import Path

import numpy as np

# Expected arrays: key -> (shape spec, required).
_KEYS = {
    "root": (("T", 7), True),
    "jpos": (("T", 24, 3), True),
    "head": (("T", 7), False),
}

_UNITS = {
    "root_error": "",
    "cam_error": "",
    "mpjpe": "mm",
    "global_mpjpe": "mm",
    "accel_error": "mm/frame^2",
    "foot_skating": "mm",
    "foot_skating_gt": "mm",
}


def register(subparsers) -> None:
  """Adds the `metrics` subcommand to the `egokin` parser."""
  parser = subparsers.add_parser(
      "metrics",
      help="pose metrics (E_root, E_cam, MPJPE, E_acc, FS) of a prediction vs ground truth",
      description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter,
  )
  parser.add_argument("--pred", required=True, type=Path, help="predicted sequence (.npz)")
  parser.add_argument("--gt", required=True, type=Path, help="ground-truth sequence (.npz)")
  parser.add_argument("--json", type=Path, default=None, help="write the metrics here (JSON)")
  parser.set_defaults(func=run)


def _shape_str(spec) -> str:
  return "(" + ", ".join(str(s) for s in spec) + ")"


def load_sequence(path: Path) -> dict[str, np.ndarray]:
  """Loads and checks one sequence file.

  Args:
    path: npz with `root` (T, 7), `jpos` (T, 24, 3), optional `head` (T, 7).

  Returns:
    {key: float64 array} with the keys present.

  Raises:
    FileNotFoundError: no such file.
    ValueError: unreadable file, missing key, wrong shape, non-numeric or non-finite
      values, a zero quaternion, fewer than 3 frames, or keys with different frame
      counts; the message names the file and the key.
  """
  path = Path(path)
  if not path.is_file():
    raise FileNotFoundError(f"{path}: no such file")
  if not zipfile.is_zipfile(path):
    raise ValueError(f"{path}: not an .npz archive (expected keys {list(_KEYS)})")
  try:
    with np.load(path, allow_pickle=False) as npz:
      raw = {k: npz[k] for k in _KEYS if k in npz.files}
      present = list(npz.files)
  except (OSError, zipfile.BadZipFile, ValueError) as e:
    raise ValueError(f"{path}: not a readable .npz file ({e})") from None
  out = {}
  for key, (spec, required) in _KEYS.items():
    if key not in raw:
      if required:
        raise ValueError(
            f"{path}: missing key {key!r} (expected shape {_shape_str(spec)}; "
            f"file has {present})"
        )
      continue
    x = raw[key]
    ok = x.ndim == len(spec) and all(
        isinstance(s, str) or d == s for d, s in zip(x.shape, spec)
    )
    if not ok:
      raise ValueError(
          f"{path}: key {key!r}: expected shape {_shape_str(spec)}, got {x.shape}"
      )
    if not (np.issubdtype(x.dtype, np.floating) or np.issubdtype(x.dtype, np.integer)):
      raise ValueError(f"{path}: key {key!r}: expected a numeric array, got dtype {x.dtype}")
    x = x.astype(np.float64)
    bad = ~np.isfinite(x)
    if bad.any():
      frame = int(np.argwhere(bad)[0, 0])
      raise ValueError(
          f"{path}: key {key!r}: {int(bad.sum())} non-finite values (first at frame {frame})"
      )
    if spec[-1] == 7:
      zero = np.linalg.norm(x[:, 3:], axis=-1) < 1e-8
      if zero.any():
        raise ValueError(
            f"{path}: key {key!r}: zero quaternion (columns 3:7, wxyz) at frame "
            f"{int(np.flatnonzero(zero)[0])}"
        )
    out[key] = x
  frames = {k: v.shape[0] for k, v in out.items()}
  if len(set(frames.values())) != 1:
    raise ValueError(f"{path}: keys have different frame counts T: {frames}")
  if frames["root"] < 3:
    raise ValueError(f"{path}: need T >= 3 frames (acceleration error), got T = {frames['root']}")
  return out


def format_table(results: dict[str, float]) -> str:
  """The metrics as an aligned two-column text table."""
  order = [k for k in _UNITS if k in results] + sorted(set(results) - set(_UNITS))
  width = max(len(k) for k in order)
  lines = [f"{'metric':<{width}}  {'value':>12}  unit"]
  for k in order:
    lines.append(f"{k:<{width}}  {results[k]:>12.4f}  {_UNITS.get(k, '')}".rstrip())
  return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
  """Computes, prints and optionally saves the metrics. Returns the exit code."""
  pred = load_sequence(args.pred)
  gt = load_sequence(args.gt)
  if pred["root"].shape[0] != gt["root"].shape[0]:
    raise ValueError(
        f"frame counts differ: {args.pred} has T = {pred['root'].shape[0]}, "
        f"{args.gt} has T = {gt['root'].shape[0]}"
    )
  if ("head" in pred) != ("head" in gt):
    which = args.pred if "head" not in pred else args.gt
    print(f"egokin metrics: note: {which} has no 'head'; cam_error omitted", file=sys.stderr)
  from egokin import metrics  # jax import deferred: keeps `egokin --help` fast

  results = metrics.compute_all(pred, gt)
  print(format_table(results))
  if args.json is not None:
    from egokin.io import atomic_write_json  # pylint: disable=import-outside-toplevel
    os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
    atomic_write_json(args.json, results, sort_keys=True)
  return 0
