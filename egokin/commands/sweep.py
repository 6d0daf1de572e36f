"""`egokin sweep CONFIG --grid GRID --out DIR`: a vmapped hyper-parameter sweep.

CONFIG: for `--env toy` a PPOConfig JSON (flat, or a run config with a `ppo`
section); for `--env uhc` a UHC run config (`egokin train uhc --config`);
for `--env kinpoly-sl` a KinSLConfig JSON (`egokin train kinpoly --stage
sl --config`) with `--dataset`; for `--env kinpoly-dyna` a DynaTrainConfig
JSON with `--dataset` and `--sl-run` (the supervised run Alg. 2 starts from).
GRID: JSON (or YAML with pyyaml) mapping sweepable names to value lists, e.g.
{"policy_lr": [1e-4, 3e-4], "seed": [0, 1]}; see `egokin.train.sweep` and
`egokin.train.sweep_kinpoly` for the names each kind sweeps.
"""

from __future__ import annotations

import json
import math
import time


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


def _sweep_sl(args, grid, members) -> int:
  from egokin.train import kinpoly_sl, sweep, sweep_kinpoly
  cfg = kinpoly_sl.load_config(args.config, args.set)
  data, held_out = kinpoly_sl.load_train_test(args.dataset, cfg)
  steps = args.iterations or cfg.steps
  print(f"sweep: {len(members)} members x {steps} supervised steps "
        f"(batch {cfg.batch_size} each) on one device")
  t0 = time.perf_counter()
  _, metrics = sweep_kinpoly.run_sl_sweep(data, cfg, members, steps,
                                          held_out=held_out)
  print(f"trained in {time.perf_counter() - t0:.1f} s, compilation included")
  rows = sweep_kinpoly.summarize_sl(members, metrics)
  sweep.write_table(args.out, cfg.to_dict(), grid, members, metrics, rows,
                    "final_loss: the training loss (Eq. 2 + w_init x init) "
                    "over the last fifth of the steps; eval/*: the final "
                    "params on the held-out takes (whole takes from the "
                    "ground-truth first pose).")
  for r in rows:
    extra = "".join(f", {k} {r[k]:.4g}" for k in r if k.startswith("eval/"))
    print(f"  member {r['member']}: " + ", ".join(
        f"{k}={r[k]}" for k in members[0]) +
          f": final loss {r['final_loss']:.4g}{extra}")
  print(f"results in {args.out}/results.md")
  return 0


def _sweep_dyna(args, grid, members) -> int:
  from egokin import config_json
  from egokin.train import kinpoly_dyna, sweep, sweep_kinpoly
  if not args.sl_run:
    raise ValueError("--env kinpoly-dyna needs --sl-run (the supervised "
                     "run or shipped policy Alg. 2 starts from)")
  cfg = config_json.replace_from_strings(config_json.load_json(
      kinpoly_dyna.DynaTrainConfig, args.config), args.set)
  env, policy, params, sl_cfg, data, _ = kinpoly_dyna.build(
      args.dataset, args.sl_run, cfg, args.uhc)
  iters = args.iterations or cfg.total_iterations
  print(f"sweep: {len(members)} members x {iters} Alg. 2 iterations "
        f"({cfg.num_envs} envs each) on one device")
  t0 = time.perf_counter()
  _, metrics = sweep_kinpoly.run_dyna_sweep(env, policy, params, cfg, sl_cfg,
                                            data, members, iters)
  print(f"trained in {time.perf_counter() - t0:.1f} s, compilation included")
  rows = sweep_kinpoly.summarize_dyna(members, metrics)
  sweep.write_table(args.out, cfg.to_dict(), grid, members, metrics, rows,
                    "episode/return, episode/length: over the episodes that "
                    "ended in the last fifth of the iterations (-: none); "
                    "sl/loss: the supervised loss of visited states there.")
  for r in rows:
    print(f"  member {r['member']}: " + ", ".join(
        f"{k}={r[k]}" for k in members[0]) + ": " + ", ".join(
            f"{k} {r[k]:.4g}" for k in ("episode/return", "sl/loss")
            if k in r))
  print(f"results in {args.out}/results.md")
  return 0


def _sweep(args) -> int:
  from egokin.train import sweep
  if args.env.startswith("kinpoly"):
    if not args.dataset:
      raise ValueError(f"--env {args.env} needs --dataset (a dataset "
                       "directory or the authors' pickle)")
    grid = sweep.load_grid(args.grid)
    members = sweep.expand_grid(grid)
    run = _sweep_sl if args.env == "kinpoly-sl" else _sweep_dyna
    return run(args, grid, members)
  load = _load_toy if args.env == "toy" else _load_uhc
  env, cfg = load(args.config, args.set)
  grid = sweep.load_grid(args.grid)
  members = sweep.expand_grid(grid)
  iters = args.iterations or cfg.total_iterations
  print(f"sweep: {len(members)} members x {iters} iterations "
        f"({cfg.num_envs} envs each) on one device")
  t0 = time.perf_counter()
  _, metrics = sweep.run_sweep(env, cfg, members, iters)
  wall = time.perf_counter() - t0
  rows = sweep.write_results(args.out, cfg, grid, members, metrics)
  print(f"trained in {wall:.1f} s, compilation included "
        f"({len(members) * iters * cfg.num_envs * cfg.unroll_length:,} "
        f"policy steps)")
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
  p.add_argument("config", help="PPOConfig JSON (toy), UHC run config, "
                 "KinSLConfig (kinpoly-sl) or DynaTrainConfig (kinpoly-dyna)")
  p.add_argument("--grid", required=True,
                 help="grid JSON / YAML: name -> list of values")
  p.add_argument("--env", choices=("toy", "uhc", "kinpoly-sl", "kinpoly-dyna"),
                 default="toy", help="what each member trains")
  p.add_argument("--dataset", help="kinpoly-*: dataset directory or the "
                 "authors' pickle")
  p.add_argument("--sl-run", help="kinpoly-dyna: the supervised run / "
                 "shipped policy (e.g. assets/kinpoly/sl)")
  p.add_argument("--uhc", help="kinpoly-dyna: the UHC (default: shipped)")
  p.add_argument("--out", default="runs/sweep", help="results directory")
  p.add_argument("--iterations", type=int, default=0,
                 help="iterations (kinpoly-sl: steps) per member (default: "
                 "the config's total_iterations / steps)")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="config override, e.g. num_envs=64")
  p.set_defaults(func=_sweep)
