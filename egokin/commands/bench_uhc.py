"""`egokin bench uhc`: end-to-end PPO throughput, egokin's trainer and Brax's.

    egokin bench uhc --envs 1024,4096 --iterations 3 --brax --json OUT.json

Per env count: one row for egokin's trainer and, with --brax, one for Brax's
`ppo.train` on the same env (`egokin.bench.uhc`). The PPO settings are the
UHC defaults (`PPOConfig`) with `--unroll`, `--set key=value` overrides;
`--physics key=value` overrides the simulator settings (`PhysicsOptions`:
solver, iterations, ls_iterations, jacobian, ...), recorded in the JSON's
header, which is rewritten after every row.
"""

from __future__ import annotations

import dataclasses
import datetime


def _fmt_traced(r: dict) -> str:
  """The traced call's GPU busy and idle seconds (`--profile`), if any."""
  procs = r.get("profile", {}).get("processes", {})
  gpu = next((v for k, v in sorted(procs.items()) if "GPU" in k), None)
  if not gpu or "busy_ms" not in gpu:
    return ""
  return (f" traced: gpu_busy={gpu['busy_ms'] / 1e3:.3f}s "
          f"gpu_idle={gpu['idle_ms'] / 1e3:.3f}s")


# egokin.bench.uhc.BRAX_INITS, here without importing JAX for the parser.
BRAX_INITS = ("egokin", "brax")


def _fmt_row(r: dict) -> str:
  mem = r.get("device_mem_gib")
  return (f"{r['trainer']:<7} envs={r['envs']:<6} "
          f"policy/s={r['policy_steps_per_s']:>10.0f} "
          f"physics/s={r['physics_steps_per_s']:>11.0f} "
          f"iteration={r['iteration_s']:.3f}s compile={r['compile_s']:.1f}s"
          + (f" from_it={r['timed_from']}" if "timed_from" in r else "")
          + (f" rollout={r['rollout_s']:.3f}s rest={r['rest_s']:.3f}s"
             if "rollout_s" in r else "")
          + (f" mem={mem:.2f}GiB" if mem else "") + _fmt_traced(r))


def _profile_dir(args, trainer: str, envs: int) -> str | None:
  """--profile DIR: each row's trace in its own folder, DIR/TRAINER_ENVS."""
  import os
  return (os.path.join(args.profile, f"{trainer}_{envs}") if args.profile
          else None)


def imitation_config(physics_sets=()):
  """The default `ImitationConfig` with `--physics key=value` overrides of
  its `PhysicsOptions` (ValueError naming an unknown key or a bad value)."""
  from egokin import config_json
  from egokin.envs.imitation import ImitationConfig
  cfg = ImitationConfig()
  return dataclasses.replace(cfg, physics=config_json.replace_from_strings(
      cfg.physics, physics_sets))


def _run(args) -> int:
  from egokin.bench import physics as bp
  from egokin.bench import uhc
  from egokin.io import atomic_write_json
  from egokin.train.config import PPOConfig
  objects = tuple(o for o in args.objects.split(",") if o)
  base = PPOConfig(unroll_length=args.unroll).replace_from_strings(args.set)
  kinds = (tuple(k for k in args.kinds.split(",") if k) if args.kinds
           else uhc.DEFAULT_KINDS)
  if args.grouped and args.brax:
    raise SystemExit("egokin bench uhc: --brax runs Brax's PPO on one MJX "
                     "model; it does not take --grouped")

  envs = [int(t) for t in args.envs.split(",") if t]
  physics_sets = list(args.physics)
  if envs and not any(s.startswith("warp_max_envs=") for s in physics_sets):
    # MuJoCo Warp's contact buffer sized for the largest batch timed here
    physics_sets.append(f"warp_max_envs={max(envs)}")
  # One library and one set of MJX models for every env count: the grouped
  # env is re-batched with `with_num_envs`, which rebuilds nothing.
  env = uhc.make_env(objects, clips=args.clips, kinds=kinds,
                     config=imitation_config(physics_sets),
                     grouped=args.grouped,
                     num_envs=envs[0] if (args.grouped and envs) else None)
  header = {"device": bp.device_name(),
            "date": datetime.date.today().isoformat(), "objects": objects,
            "kinds": kinds, "grouped": args.grouped,
            "clips": args.clips, "iterations": args.iterations,
            "physics": dataclasses.asdict(env.cfg.physics)}
  print(f"# {header['device']}  {header['date']}  objects={list(objects)}  "
        f"grouped={args.grouped} kinds={list(kinds)} "
        f"unroll={base.unroll_length} minibatches={base.num_minibatches} "
        f"epochs={base.num_epochs}", flush=True)
  rows = []

  def emit(r):
    rows.append(r)
    print(_fmt_row(r), flush=True)
    if args.json:  # after every row, so a cut-off run keeps what it measured
      atomic_write_json(args.json, {**header, "results": rows})

  for n in envs:
    cfg = dataclasses.replace(base, num_envs=n)
    env_n = env.with_num_envs(n) if args.grouped else env
    if not args.skip_egokin:
      emit({**uhc.bench_egokin(env_n, cfg, iterations=args.iterations,
                               warmup=args.warmup, donate=args.donate,
                               split=args.split, scan=args.scan,
                               profile_dir=_profile_dir(args, "egokin", n)),
            "grouped": args.grouped})
    if args.brax:
      try:
        emit(uhc.bench_brax(env, cfg, iterations=args.iterations,
                            split=args.split,
                            profile_dir=_profile_dir(args, "brax", n),
                            init=args.brax_init))
      except Exception as e:  # a failed Brax run is a result too
        print(f"brax    envs={n:<6} failed: {type(e).__name__}: {e}",
              flush=True)
        rows.append({"trainer": "brax", "envs": n,
                     "error": f"{type(e).__name__}: {e}"})
        if args.json:
          atomic_write_json(args.json, {**header, "results": rows})
  return 0


def register(sub) -> None:
  """Adds `uhc` to the `egokin bench` subcommands."""
  p = sub.add_parser("uhc", help="PPO iterations/s on the imitation env "
                                 "(egokin trainer, optionally Brax's)")
  p.add_argument("--envs", default="1024,4096",
                 help="env counts (comma-separated)")
  p.add_argument("--iterations", type=int, default=3,
                 help="timed PPO iterations per env count")
  p.add_argument("--warmup", type=int, default=None, metavar="N",
                 help="egokin's untimed calls before the timed ones "
                      "(default: as many iterations as Brax's row runs "
                      "before its timed epoch, 2 x --iterations, so both "
                      "are timed at the same iterations of training)")
  p.add_argument("--unroll", type=int, default=24, help="unroll length")
  p.add_argument("--brax", action="store_true",
                 help="also time Brax's ppo.train on the same env")
  p.add_argument("--brax-init", choices=BRAX_INITS, default="egokin",
                 help="how Brax's networks start: as egokin's (default: "
                      "orthogonal, policy mean layer gain 0.01, so both "
                      "rollouts visit like states) or Brax's own LeCun "
                      "uniform (the rows before 2026-12-25)")
  p.add_argument("--donate", action="store_true",
                 help="egokin's iteration donates its TrainState (as Brax's "
                      "epoch donates its states)")
  p.add_argument("--split", action="store_true",
                 help="also time each trainer's rollout alone (rollout_s, "
                      "rest_s)")
  p.add_argument("--scan", action="store_true",
                 help="egokin's timed iterations as one compiled lax.scan "
                      "(as Brax times its training epoch)")
  p.add_argument("--profile", metavar="DIR",
                 help="trace one more iteration (egokin) / epoch (Brax) "
                      "after the timed ones with jax.profiler into "
                      "DIR/TRAINER_ENVS; per-process totals and the top "
                      "events go into each row's 'profile'")
  p.add_argument("--skip-egokin", action="store_true",
                 help="only Brax (with --brax), e.g. to split a run")
  p.add_argument("--objects", default="",
                 help="scene objects, e.g. chair,box,obstacle,platform")
  p.add_argument("--kinds", default="",
                 help="motion kinds of the clips (default: walk,run,crouch,"
                      "step); e.g. sit,push,step,avoid,walk with --objects")
  p.add_argument("--grouped", action="store_true",
                 help="one MJX model per object group (env.grouped)")
  p.add_argument("--clips", type=int, default=8,
                 help="clips in the synthetic library")
  p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                 help="PPOConfig override (repeatable), e.g. num_epochs=5")
  p.add_argument("--physics", action="append", default=[],
                 metavar="KEY=VALUE",
                 help="PhysicsOptions override (repeatable), e.g. "
                      "iterations=1, ls_iterations=4, solver=CG")
  p.add_argument("--json", help="write the results here")
  p.set_defaults(func=_run)
