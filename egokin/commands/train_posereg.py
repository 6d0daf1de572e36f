"""`egokin train posereg`: the PoseReg baseline (features -> BiLSTM -> pose).

    egokin train posereg --data DIR [--config FILE] [--set key=value ...]
                         --out RUN [--resume RUN]

Trains `egokin.train.posereg` on a dataset directory with features
(`egokin synth dataset ... --features`, or `egokin features --dataset DIR`):
RUN/config.json, RUN/checkpoints/<step>/, RUN/tb/, RUN/metrics.jsonl and
RUN/eval.json (test split: loss terms, E_root, E_mpjpe, global MPJPE,
E_cam). --config is a PoseRegConfig JSON (experiments/posereg_*.json);
--set overrides single fields; --resume continues from a run's latest
checkpoint (its config.json is the default config).
"""

from __future__ import annotations

import argparse
import os


def _train(args: argparse.Namespace) -> int:
  # pylint: disable=import-outside-toplevel
  from egokin import config_json
  from egokin.train import posereg
  # pylint: enable=import-outside-toplevel
  if args.config is not None:
    config = posereg.load_config(args.config)
  elif args.resume is not None:
    config = posereg.load_config(os.path.join(args.resume,
                                              posereg.CONFIG_FILE))
  else:
    config = posereg.PoseRegConfig()
  config = config_json.replace_from_strings(config, args.set)
  ev = posereg.train(config, args.data, args.out, resume=args.resume)
  print(f"step {ev['step']}: test E_mpjpe {ev['mpjpe']:.1f} mm, E_root "
        f"{ev['root_error']:.3f}, loss {ev['loss']:.4f}; run in {args.out}")
  return 0


def add_run_arguments(p: argparse.ArgumentParser, config_help: str,
                      set_metavar: str = "KEY=VALUE") -> None:
  """--config, --set (repeatable), --out and --resume of a training run."""
  p.add_argument("--config", default=None, help=config_help)
  p.add_argument("--set", action="append", default=[], metavar=set_metavar,
                 help="override a config field (repeatable)")
  p.add_argument("--out", required=True, help="run directory")
  p.add_argument("--resume", default=None, metavar="RUN",
                 help="continue from this run's latest checkpoint")


def add_parser(train_subparsers) -> argparse.ArgumentParser:
  """Adds `posereg` to the `egokin train` subparsers."""
  p = train_subparsers.add_parser(
      "posereg", help="train the PoseReg baseline", description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--data", required=True,
                 help="dataset directory with features, or an authors' "
                 "pickle with its splits: PKL,meta=FILE[,features=FILE]")
  add_run_arguments(p, "PoseRegConfig JSON")
  p.set_defaults(func=_train)
  return p
