"""`egokin train kinpoly`: the kinematic policy, one stage at a time.

    egokin train kinpoly --stage sl --data DIR [--config FILE]
                         [--set key=value ...] --out RUN [--resume RUN]

`--stage sl` is the supervised training of Alg. 1
(`egokin.train.kinpoly_sl`): --data is a dataset directory (or an authors'
pickle), --config a `KinSLConfig` JSON (experiments/kinpoly_sl_*.json;
default the FACTS settings, or the resumed run's config), --set overrides
one field (`policy.step_gru=256` for the model). RUN gets config.json,
ckpt_<step>/, tb/, metrics.jsonl and, with held-out takes, eval.json.

Stages are the entries of `STAGES` (name -> function(args) -> exit code);
`--stage dyna` (Alg. 2, `egokin.train.kinpoly_dyna`) starts from the
supervised run --init SL_RUN and drives the UHC --uhc DIR (default the
shipped assets/uhc); --config is a `DynaTrainConfig` JSON
(experiments/kinpoly_dyna_*.json). Resumed (`--resume RUN`), a dyna run
takes --init and --uhc from RUN's dyna.json unless they are given.
"""

from __future__ import annotations

import argparse
import os
import sys


def _train_sl(args: argparse.Namespace) -> int:
  # pylint: disable=import-outside-toplevel
  from egokin.train import kinpoly_sl
  # pylint: enable=import-outside-toplevel
  config = args.config
  if config is None and args.resume is not None:
    config = os.path.join(args.resume, kinpoly_sl.CONFIG_FILE)
  cfg = kinpoly_sl.load_config(config, args.set)
  _, history = kinpoly_sl.train_sl(args.data, cfg, args.out,
                                   resume=args.resume)
  if history:
    step, m = history[-1]
    shown = [k for k in ("loss", "sl/root_pos", "sl/body_pos",
                         "eval/mpjpe_mm") if k in m]
    print(f"step {step}: " + ", ".join(f"{k}={m[k]:.4g}" for k in shown))
  print(f"checkpoints in {args.out}")
  return 0


def resumed_sources(resume, init, uhc):
  """(init, uhc) for a dyna run: as given, else, when resuming, the
  supervised run and controller the resumed run started from (its
  dyna.json), so `--resume RUN` alone continues it."""
  if not resume or (init is not None and uhc is not None):
    return init, uhc
  # pylint: disable-next=import-outside-toplevel
  from egokin.train import kinpoly_sl
  sources = kinpoly_sl.dyna_sources(resume)
  init = init if init is not None else sources.get("sl_run")
  uhc = uhc if uhc is not None else sources.get("uhc")
  return init, uhc


def _train_dyna(args: argparse.Namespace) -> int:
  # pylint: disable=import-outside-toplevel
  from egokin import config_json
  from egokin.train import kinpoly_dyna
  # pylint: enable=import-outside-toplevel
  args.init, args.uhc = resumed_sources(args.resume, args.init, args.uhc)
  if args.init is None:
    print("egokin train kinpoly: --stage dyna needs --init SL_RUN (the "
          "supervised run Alg. 2 starts from)", file=sys.stderr)
    return 2
  config = args.config
  if config is None and args.resume is not None:
    config = os.path.join(args.resume, "config.json")
  cfg = (config_json.load_json(kinpoly_dyna.DynaTrainConfig, config)
         if config else kinpoly_dyna.DynaTrainConfig())
  cfg = config_json.replace_from_strings(cfg, args.set)
  _, history = kinpoly_dyna.train_dyna(args.data, args.init, cfg, args.out,
                                       uhc_path=args.uhc, resume=args.resume)
  if history:
    it, m = history[-1]
    shown = [k for k in ("episode/return", "episode/length", "sl/loss",
                         "env/body_pos_error") if k in m]
    print(f"iteration {it}: " + ", ".join(f"{k}={m[k]:.4g}" for k in shown))
  print(f"checkpoints in {args.out}")
  return 0


# Stage name -> function(args) -> exit code.
STAGES = {"sl": _train_sl, "dyna": _train_dyna}


def _run(args: argparse.Namespace) -> int:
  return STAGES[args.stage](args)


def add_parser(train_sub) -> None:
  p = train_sub.add_parser("kinpoly", help="train the kinematic policy")
  p.add_argument("--stage", choices=sorted(STAGES), default="sl",
                 help="sl: supervised (Alg. 1); dyna: dynamics-regulated")
  p.add_argument("--data", required=True,
                 help="dataset directory (egokin synth dataset), or an "
                 "authors' pickle: PKL[,meta=FILE][,features=FILE]")
  p.add_argument("--config", help="KinSLConfig JSON (experiments/"
                 "kinpoly_sl_*.json)")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="override, e.g. batch_size=8 or policy.step_gru=256")
  p.add_argument("--init", help="dyna: the supervised (sl) run to start "
                 "from (resumed: the run's own, from its dyna.json)")
  p.add_argument("--uhc", help="dyna: UHC directory or run (default: "
                 "assets/uhc; resumed: the run's own)")
  p.add_argument("--out", required=True, help="run directory")
  p.add_argument("--resume", help="continue from the newest checkpoint in "
                 "RUN (may be --out)")
  p.set_defaults(func=_run)
