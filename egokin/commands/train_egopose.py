"""`egokin train egopose`: the EgoPose baseline (PPO, PD targets from video).

    egokin train egopose --config experiments/egopose_*.json
                         [--set SECTION.KEY=VALUE ...] --out RUN
                         [--resume RUN]

Trains `egokin.train.egopose` on the training takes of `data.dataset` with
the video context of the PoseReg run `data.posereg`: RUN/run.json,
RUN/egopose.json, RUN/config.json (PPO), RUN/ckpt_<i>/, RUN/tb/,
RUN/metrics.jsonl. --set takes `data.dataset=DIR`, `data.posereg=RUN`,
`env.fall_distance=0.4`, `ppo.num_envs=16`, `failsafe.value_ratio=0.5`.
"""

from __future__ import annotations

import argparse


def _train(args: argparse.Namespace) -> int:
  from egokin.train import egopose  # pylint: disable=import-outside-toplevel
  cfg = egopose.load_run_config(args.config, args.set)
  _, history = egopose.run(cfg, args.out, resume=args.resume)
  last = history[-1] if history else None
  if last is not None:
    names = ("rollout/reward", "episode/length", "env/body_pos_error")
    print(f"iteration {last[0]}: " + ", ".join(
        f"{k} {last[1][k]:.3f}" for k in names if k in last[1]))
  print(f"EgoPose run in {args.out}")
  return 0


def add_parser(train_subparsers) -> argparse.ArgumentParser:
  """Adds `egopose` to the `egokin train` subparsers."""
  from egokin.commands.train_posereg import add_run_arguments  # pylint: disable=import-outside-toplevel
  p = train_subparsers.add_parser(
      "egopose", help="train the EgoPose baseline (PPO)", description=__doc__,
      formatter_class=argparse.RawDescriptionHelpFormatter)
  add_run_arguments(p, "run config JSON (experiments/egopose_*.json)",
                    "SECTION.KEY=VALUE")
  p.set_defaults(func=_train)
  return p
