"""`egokin report`: the paper's tables for every registered method.

    egokin report --out DIR [--data DIR ...] [--methods a,b] [--limit N]
                  [--splits test[,train]] [--checkpoint NAME=PATH ...]
                  [--uhc DIR]
                  [--runs RUN ...] [--videos N] [--video-size PX]
                  [--video-frames N] [--video-backend auto|mujoco|skeleton]

Runs each method (`egokin.report.methods`: ground-truth, uhc-replay and
whatever the kinematic policies and baselines register) on each split of
each dataset (`egokin synth dataset` directories, or authors' pickles as
PKL,meta=META[,features=FEATURES]; default: the shipped demo clip,
assets/demo), and writes DIR/report.md,
DIR/report.html, DIR/results.json (every number, per take, with the
checkpoint it came from), DIR/plots/ and DIR/videos/ (side-by-side mp4:
input | estimate | ground truth). A method whose checkpoint is missing is
skipped, and the report says why. `--uhc` is the controller of every method
that tracks with the UHC (uhc-replay, sl+uhc, the closed loops; default
assets/uhc). `--runs` adds training curves of run directories (their
metrics.jsonl).
"""

from __future__ import annotations

import argparse


def _pairs(items: list[str]) -> dict[str, str]:
  out = {}
  for item in items:
    name, sep, path = item.partition("=")
    if not sep or not name or not path:
      raise ValueError(f"--checkpoint {item!r}: expected NAME=PATH, e.g. "
                       "uhc-replay=runs/uhc")
    out[name.strip()] = path.strip()
  return out


def _names(text: str | None) -> tuple[str, ...] | None:
  if text is None:
    return None
  names = tuple(n.strip() for n in text.split(",") if n.strip())
  if not names:
    raise ValueError(f"--methods {text!r}: no method names")
  return names


def run(args: argparse.Namespace) -> int:
  from egokin.report import runner, tables
  cfg = runner.ReportConfig(
      methods=_names(args.methods), splits=_names(args.splits) or ("test",),
      limit=args.limit, videos=args.videos, video_size=args.video_size,
      video_frames=args.video_frames or None,
      video_backend=args.video_backend, uhc=args.uhc, repeats=args.repeats,
      perturb=args.perturb)
  if args.data:
    sources = [runner.load_source(d) for d in args.data]
  else:
    from egokin.demo import demo_source
    sources = [demo_source()]
  try:
    payload = runner.run_report(args.out, sources, cfg,
                                _pairs(args.checkpoint), args.runs)
  except KeyError as e:  # an unknown method: one line, not a traceback
    raise ValueError(e.args[0]) from None
  for entry in payload["results"]:
    for t in runner.entry_tables(entry, payload["methods"])[:1]:
      print(tables.to_markdown(t))
  print(f"report in {args.out}/ (report.md, report.html, results.json, "
        "plots/, videos/)")
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser(
      "report", help="tables, plots and videos of every method (Table 1/2)",
      description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", required=True, help="output folder")
  p.add_argument("--data", action="append", default=[], metavar="DIR",
                 help="a dataset directory, or PKL,meta=FILE[,features=FILE]"
                 " (repeatable; default: the demo clip)")
  p.add_argument("--methods", default=None,
                 help="comma-separated method names (default: all)")
  p.add_argument("--splits", default="test", help="test, train or both")
  p.add_argument("--limit", type=int, default=None,
                 help="at most N takes per split")
  p.add_argument("--checkpoint", action="append", default=[],
                 metavar="NAME=PATH", help="a method's checkpoint")
  p.add_argument("--uhc", default=None, metavar="DIR",
                 help="the UHC of every method that tracks with one "
                 "(default: assets/uhc)")
  p.add_argument("--runs", action="append", default=[], metavar="RUN",
                 help="plot this run directory's metrics.jsonl")
  p.add_argument("--videos", type=int, default=1,
                 help="videos per dataset, split and method (default 1)")
  p.add_argument("--video-size", type=int, default=128)
  p.add_argument("--video-frames", type=int, default=300,
                 help="at most N frames per video (0: all)")
  p.add_argument("--video-backend", default="auto",
                 choices=["auto", "mujoco", "skeleton"])
  p.add_argument("--repeats", type=int, default=1, metavar="R",
                 help="run the closed-loop methods R times per take (runs "
                 "1.. from perturbed starts) and add S_inter's mean and "
                 "spread over the runs")
  p.add_argument("--perturb", type=float, default=1e-6, metavar="RAD",
                 help="with --repeats: the joint-angle perturbation of runs "
                 "1.. (default 1e-6 rad)")
  p.set_defaults(func=run)
