"""`egokin curve`: a training run's curve as a table of window means.

    egokin curve RUN [--keys K1,K2] [--window 20] [--every 100 | --at 20,140]
                 [--json OUT]

RUN is a run directory (RUN/metrics.jsonl) or a metrics.jsonl file. Each row
is the mean of every key over the `window` iterations ending at an iteration
of --at (or every --every iterations and the last one); NaN values (a
success rate of an iteration where no episode ended) are left out of a mean.
Printed as a markdown table, the form of docs/UHC.md's tables.
"""

from __future__ import annotations


def _ints(text: str) -> list[int]:
  try:
    return [int(t) for t in text.split(",") if t.strip()]
  except ValueError:
    raise ValueError(f"--at: expected comma-separated iterations, got "
                     f"{text!r}") from None


def _curve(args) -> int:
  from egokin.io import atomic_write_json
  from egokin.train import curve
  path = args.run
  rows = curve.read_metrics(path)
  keys = ([k for k in args.keys.split(",") if k] if args.keys
          else [k for k in curve.UHC_KEYS if k in rows[-1]])
  if not keys:
    raise ValueError(f"{path}: none of the default keys; pass --keys "
                     f"(e.g. {', '.join(sorted(rows[-1])[:4])})")
  missing = [k for k in keys if all(k not in r for r in rows)]
  if missing:
    raise KeyError(f"{path}: no row has {missing}")
  ends = _ints(args.at) if args.at else curve.default_ends(rows, args.every)
  entries = curve.window_means(rows, keys, ends, args.window)
  print(f"# {path}: means over {args.window} iterations")
  print(curve.markdown_table(entries, keys))
  if args.json:
    atomic_write_json(args.json, {"metrics": path, "window": args.window,
                                  "keys": keys, "rows": entries})
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser(
      "curve", help="a training run's curve: window means of its metrics")
  p.add_argument("run", help="run directory or metrics.jsonl")
  p.add_argument("--keys", help="comma-separated metric keys (default: the "
                 "UHC's episode length, return, success, body error, PPO "
                 "clip fraction, KL, |action|)")
  p.add_argument("--window", type=int, default=20,
                 help="iterations per mean (default 20)")
  where = p.add_mutually_exclusive_group()
  where.add_argument("--every", type=int, default=100,
                     help="a row every N iterations and the last (default 100)")
  where.add_argument("--at", help="comma-separated last iterations of the rows")
  p.add_argument("--json", help="write the rows here")
  p.set_defaults(func=_curve)
