"""`egokin bench physics|parity`: the measurements behind docs/BENCHMARKS.md."""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json

from egokin.commands import bench_contacts, bench_sweep, bench_uhc


def _ints(text: str) -> list[int]:
  return [int(t) for t in text.split(",") if t]


def _options(args):
  from egokin import config_json
  from egokin.model.scene import PhysicsOptions
  return config_json.replace_from_strings(
      PhysicsOptions(iterations=args.iterations,
                     ls_iterations=args.ls_iterations, jacobian=args.jacobian,
                     solver=args.solver, mjx_impl=args.impl), args.physics)


def _fmt_row(r: dict) -> str:
  mem = r.get("device_mem_gib")
  return (f"{r.get('variant', ''):<26} {r['backend']:<15} envs={r['envs']:<6} "
          f"policy/s={r['policy_steps_per_s']:>10.0f} "
          f"physics/s={r['physics_steps_per_s']:>11.0f}"
          + (f" compile={r['compile_s']:.1f}s" if "compile_s" in r else "")
          + (f" mem={mem:.2f}GiB" if mem else "")
          + (f" diverged={r['diverged']}" if "diverged" in r else ""))


def _physics(args) -> int:
  from egokin.bench import physics as bp
  from egokin.io import atomic_write_json
  base = _options(args)
  objects = [o for o in args.objects.split(",") if o]
  rows = []
  header = {"device": bp.device_name(), "date": datetime.date.today().isoformat(),
            "options": dataclasses.asdict(base), "objects": objects}
  print(f"# {header['device']}  {header['date']}  options={header['options']}")

  def emit(r, variant="base"):
    r = {"variant": variant, **r}
    rows.append(r)
    print(_fmt_row(r), flush=True)
    if args.json:  # after every row, so a cut-off run keeps what it measured
      atomic_write_json(args.json, {**header, "results": rows})

  if not args.skip_c:
    emit(bp.bench_c_single(base, objects, policy_steps=args.c_steps))
    emit(bp.bench_c_rollout(base, objects, policy_steps=args.c_steps // 3))
  for n in _ints(args.envs):
    emit(bp.bench_mjx(base, n, objects, policy_steps=args.steps))
  if args.sweep_envs:
    for name, opt in bp.variants(base).items():
      if name == "base":
        continue
      try:
        emit(bp.bench_mjx(opt, args.sweep_envs, objects,
                          policy_steps=args.steps), name)
      except Exception as e:  # a variant that does not run is a result too
        print(f"{name:<26} failed: {type(e).__name__}: {e}", flush=True)
        rows.append({"variant": name, "error": f"{type(e).__name__}: {e}"})
  return 0


def _parity(args) -> int:
  import numpy as np
  from egokin.bench import parity
  from egokin.bench import physics as bp
  from egokin.io import atomic_write_json
  r = parity.measure(_options(args), n_steps=args.steps)
  out = {"device": bp.device_name(), "date": datetime.date.today().isoformat(),
         "options": dataclasses.asdict(_options(args)),
         "qpos_error": {k: v.tolist() for k, v in r["qpos_error"].items()}}
  marks = [t for t in (1, 10, 30, 60) if t <= args.steps]
  print(f"# qpos max-abs error C MuJoCo vs MJX-{args.impl} ({out['device']}), "
        f"after policy "
        f"steps {marks}")
  for k, v in r["qpos_error"].items():
    print(f"{k:<8} " + "  ".join(f"{v[t - 1]:.2e}" for t in marks))
  if args.env_starts:
    e = parity.env_step_error(_options(args), envs=args.env_starts)
    err = e["qpos_error"]
    out["env_starts_qpos_error"] = err.tolist()
    print(f"# the UHC env from {args.env_starts} episode starts, zero "
          f"actions: max-abs qpos error per policy step (median / max over "
          f"the starts)")
    for t, row in enumerate(err, 1):
      print(f"step {t}  {np.median(row):.2e} / {row.max():.2e}")
  if args.json:
    atomic_write_json(args.json, out)
  return 0 if np.isfinite(list(r["qpos_error"].values())).all() else 1


def _common(p):
  p.add_argument("--iterations", type=int, default=4)
  p.add_argument("--ls-iterations", type=int, default=8)
  p.add_argument("--jacobian", default="auto", choices=["auto", "dense", "sparse"])
  p.add_argument("--solver", default="Newton", choices=["Newton", "CG"])
  p.add_argument("--impl", default="jax", choices=["jax", "warp"],
                 help="MJX implementation (warp: MuJoCo Warp, needs warp-lang)")
  p.add_argument("--physics", action="append", default=[],
                 metavar="KEY=VALUE",
                 help="any other PhysicsOptions field (after the flags "
                 "above), e.g. warp_dense_mass_max=80")
  p.add_argument("--json", help="write the results here")


def _estimate(args) -> int:
  from egokin.bench import estimate as bench_estimate
  from egokin.io import atomic_write_json
  models = None
  if args.kinpoly:
    from egokin import estimate
    models = estimate.load_models(args.kinpoly, args.uhc)
  r = bench_estimate.run(args.frames, args.repeats, args.batch, models,
                         overrides=args.set, calls=args.calls,
                         physics_sets=args.physics)
  print(f"# {r['machine']}  {r['date']}  {r['frames']} frames, models "
        f"{r['models']}")
  print(f"C MuJoCo single take: pipeline {r['cpu_pipeline_fps']:.0f} "
        f"frames/s, bare physics {r['cpu_bare_physics_fps']:.0f} frames/s, "
        f"pipeline / physics time {r['pipeline_over_physics']:.2f} "
        f"(without the recurrent overlap: "
        f"{r['cpu_pipeline_fps_no_overlap']:.0f} frames/s, "
        f"{r['no_overlap_over_physics']:.2f})")
  print(f"per frame inside the loop: policy call {r['loop_policy_ms_per_frame']:.2f} "
        f"ms, physics {r['loop_physics_ms_per_frame']:.2f} ms; the same "
        f"physics replayed alone {r['bare_physics_ms_per_frame']:.2f} ms "
        f"(held pose: {r['cpu_held_pose_physics_fps']:.0f} frames/s)")
  if "calls_ms" in r:
    print("ms per jitted call: " + ", ".join(
        f"{k} {v:.3f}" for k, v in r["calls_ms"].items()))
  if "batched_fps" in r:
    print(f"MJX batched ({r['batch']} takes): {r['batched_fps']:.0f} "
          f"frames/s (compile {r['batched_compile_s']:.0f} s)")
  if args.json:
    atomic_write_json(args.json, r)
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser("bench", help="benchmarks (docs/BENCHMARKS.md)")
  sub = p.add_subparsers(dest="bench_command", metavar="SUBCOMMAND")
  sub.required = True
  ph = sub.add_parser("physics", help="physics steps/s, C MuJoCo and MJX")
  ph.add_argument("--envs", default="1024,4096,16384",
                  help="MJX env counts (comma-separated; '' for none)")
  ph.add_argument("--steps", type=int, default=20,
                  help="policy steps per jitted MJX call")
  ph.add_argument("--c-steps", type=int, default=300)
  ph.add_argument("--objects", default="", help="e.g. chair")
  ph.add_argument("--skip-c", action="store_true")
  ph.add_argument("--sweep-envs", type=int, default=0,
                  help="also measure each solver / contact knob at this many envs")
  _common(ph)
  ph.set_defaults(func=_physics)
  pa = sub.add_parser("parity", help="qpos error C MuJoCo vs MJX over time")
  pa.add_argument("--steps", type=int, default=60)
  pa.add_argument("--env-starts", type=int, default=0, metavar="N",
                  help="also compare the UHC env from N episode starts")
  _common(pa)
  pa.set_defaults(func=_parity)
  bench_uhc.register(sub)
  bench_contacts.register(sub)
  bench_sweep.register(sub)
  pe = sub.add_parser("estimate", help="estimation frames/s: C MuJoCo "
                      "single take vs bare physics; MJX batched")
  pe.add_argument("--frames", type=int, default=300)
  pe.add_argument("--repeats", type=int, default=3)
  pe.add_argument("--batch", type=int, default=0,
                  help="also time MJX batched estimation of this many takes")
  pe.add_argument("--calls", type=int, default=0, metavar="N",
                  help="also time each part of a frame's jitted call "
                  "(median of N calls, ms)")
  pe.add_argument("--kinpoly", help="a trained kinematic-policy run "
                  "(default: FACTS-size networks at their initial weights)")
  pe.add_argument("--uhc", help="with --kinpoly: the UHC (default shipped)")
  pe.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                  help="KinPolicyConfig override of the untrained default "
                  "policy, e.g. step_gru=512")
  pe.add_argument("--physics", action="append", default=[],
                  metavar="KEY=VALUE",
                  help="PhysicsOptions of the batched run (--batch), e.g. "
                  "mjx_impl=warp")
  pe.add_argument("--json", help="write the results here")
  pe.set_defaults(func=_estimate)
