"""`egokin sweep CONFIG --grid GRID --out DIR`: a vmapped hyper-parameter sweep.

CONFIG: for `--env toy` a PPOConfig JSON (flat, or a run config with a `ppo`
section); for `--env uhc` a UHC run config (`egokin train uhc --config`).
GRID: JSON (or YAML with pyyaml) mapping sweepable names to value lists, e.g.
{"policy_lr": [1e-4, 3e-4], "seed": [0, 1]}; see `egokin.train.sweep`.
"""

from __future__ import annotations

import json
import math


def _load_toy(path: str, overrides):
  from egokin.envs import PointTracking
  from egokin.train import PPOConfig
  try:
    with open(path, encoding="utf-8") as f:
      raw = json.load(f)
  except FileNotFoundError:
    raise FileNotFoundError(f"{path}: config not found") from None
  except json.JSONDecodeError as e:
    raise ValueError(f"{path}: not valid JSON ({e})") from None
  cfg = PPOConfig.from_dict(raw["ppo"] if "ppo" in raw else raw)
  return PointTracking(), cfg.replace_from_strings(overrides)


def _load_uhc(path: str, overrides):
  from egokin.train import uhc
  run = uhc.load_run_config(path, [f"ppo.{o}" for o in overrides])
  lib = uhc.load_motions(run.motions)
  idx = lib.indices("train")
  if idx.size == 0:
    idx = list(range(lib.num_clips))
  # The run's own training env: with env.grouped, one model per object
  # group, as `egokin train uhc` builds it.
  return uhc.make_train_env(run, lib.subset(idx)), run.ppo


def _sweep(args) -> int:
  from egokin.train import sweep
  load = _load_toy if args.env == "toy" else _load_uhc
  env, cfg = load(args.config, args.set)
  grid = sweep.load_grid(args.grid)
  members = sweep.expand_grid(grid)
  iters = args.iterations or cfg.total_iterations
  print(f"sweep: {len(members)} members x {iters} iterations "
        f"({cfg.num_envs} envs each) on one device")
  _, metrics = sweep.run_sweep(env, cfg, members, iters)
  rows = sweep.write_results(args.out, cfg, grid, members, metrics)
  for r in rows:
    ret = r["final_return"]
    values = ", ".join(f"{k}={r[k]}" for k in members[0])
    print(f"  member {r['member']}: {values}: final return "
          f"{'nan' if math.isnan(ret) else f'{ret:.3f}'}")
  print(f"results in {args.out}/results.md")
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser(
      "sweep", help="train a grid of seeds / hyper-parameters at once (vmap)")
  p.add_argument("config", help="PPOConfig JSON (toy) or UHC run config")
  p.add_argument("--grid", required=True,
                 help="grid JSON / YAML: name -> list of values")
  p.add_argument("--env", choices=("toy", "uhc"), default="toy")
  p.add_argument("--out", default="runs/sweep", help="results directory")
  p.add_argument("--iterations", type=int, default=0,
                 help="iterations per member (default: total_iterations)")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="PPOConfig override, e.g. num_envs=64")
  p.set_defaults(func=_sweep)
