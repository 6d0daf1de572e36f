"""`egokin bench sweep`: M seeds as one vmapped run vs M runs in a row.

    egokin bench sweep --members 8 --envs 256 --iterations 2 [--env uhc]

`--env uhc`: the UHC imitation env on the humanoid alone (a small
synthetic library, as `egokin bench uhc`); `--env toy`: PointTracking.
PPO settings: the UHC defaults with `--unroll` and `--set` overrides.
"""

from __future__ import annotations

import dataclasses
import datetime


def _run(args) -> int:
  from egokin.bench import physics as bp
  from egokin.bench import sweep, uhc
  from egokin.io import atomic_write_json
  from egokin.train.config import PPOConfig
  cfg = dataclasses.replace(
      PPOConfig(unroll_length=args.unroll).replace_from_strings(args.set),
      num_envs=args.envs)
  if args.env == "uhc":
    env = uhc.make_env((), clips=args.clips)
  else:
    from egokin.envs import PointTracking
    env = PointTracking()
  r = sweep.bench_sweep(env, cfg, members=args.members,
                        iterations=args.iterations, repeats=args.repeats)
  r = {"device": bp.device_name(), "date": datetime.date.today().isoformat(),
       "env": args.env, **r}
  print(f"# {r['device']}  {r['date']}  env={args.env}")
  print(f"{args.members} members x {args.iterations} iterations x "
        f"{args.envs} envs: vmapped {r['sweep_s']:.2f} s, sequential "
        f"{r['sequential_s']:.2f} s ({args.members} x "
        f"{r['single_member_s']:.2f} s), speed-up {r['speedup']:.2f}x; "
        f"compile {r['sweep_compile_s']:.0f} s / {r['single_compile_s']:.0f} s")
  if args.json:
    atomic_write_json(args.json, r)
  return 0


def register(sub) -> None:
  p = sub.add_parser("sweep", help="vmapped sweep vs sequential runs")
  p.add_argument("--env", choices=("uhc", "toy"), default="uhc")
  p.add_argument("--members", type=int, default=8)
  p.add_argument("--envs", type=int, default=256, help="envs per member")
  p.add_argument("--iterations", type=int, default=2,
                 help="PPO iterations per member")
  p.add_argument("--unroll", type=int, default=16)
  p.add_argument("--clips", type=int, default=8)
  p.add_argument("--repeats", type=int, default=2)
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="PPOConfig override, e.g. num_minibatches=4")
  p.add_argument("--json", help="write the results here")
  p.set_defaults(func=_run)
