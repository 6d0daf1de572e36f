"""`egokin eval uhc`: success rate and pose errors of a trained controller;
`egokin eval kinpoly`: a kinematic policy's held-out rollout errors;
`egokin eval features`: a flow-feature encoder's head-velocity error against
the baselines (constant velocity, the camera track's, ...)."""

from __future__ import annotations

import sys


def _eval_uhc(args) -> int:
  from egokin.io import atomic_write_json
  from egokin.motion import library as library_lib
  from egokin.train import uhc_eval
  lib = library_lib.load(args.motions) if args.motions else None
  if args.checkpoint is None:
    from egokin.policies.uhc import DEFAULT_DIR
    args.checkpoint = DEFAULT_DIR
  try:
    policy = uhc_eval.load_policy(args.checkpoint, lib, args.split,
                                  args.physics)
  except ValueError as e:
    print(f"egokin eval uhc: {e}", file=sys.stderr)
    return 2
  result = uhc_eval.evaluate(policy, args.backend)
  result.update(checkpoint=args.checkpoint, split=args.split)
  impl = (f" ({policy.env.cfg.physics.mjx_impl})"
          if args.backend == "mjx" else "")
  print(f"# UHC {args.checkpoint} (iteration {policy.iteration}), split "
        f"{args.split}, backend {args.backend}{impl}")
  print(f"{'class':<8} {'clips':>5} {'success':>8} {'MPJPE':>8} "
        f"{'G-MPJPE':>8} {'E_acc':>7}")
  for name, s in result["summary"].items():
    print(f"{name:<8} {s['clips']:>5} {100 * s['success_rate']:>7.1f}% "
          f"{s['mpjpe']:>8.1f} {s['global_mpjpe']:>8.1f} "
          f"{s['accel_error']:>7.2f}")
  if args.json:
    atomic_write_json(args.json, result)
  return 0


def _eval_kinpoly(args) -> int:
  from egokin.io import atomic_write_json
  from egokin.train import kinpoly_sl
  try:
    result = kinpoly_sl.evaluate_checkpoint(args.checkpoint, args.data,
                                            args.split, args.length)
  except (FileNotFoundError, ValueError) as e:
    print(f"egokin eval kinpoly: error: {e}", file=sys.stderr)
    return 2
  print(f"# kinematic policy {args.checkpoint} on {result['data']}, split "
        f"{args.split}: {result['takes']} takes, first {result['length']} "
        "frames, kinematic rollout from the ground-truth first pose (no "
        "physics)")
  print(f"MPJPE {result['eval/mpjpe_mm']:.1f} mm, global MPJPE "
        f"{result['eval/global_mpjpe_mm']:.1f} mm, root position "
        f"{100 * result['eval/root_pos_m']:.1f} cm, pi_init's first root "
        f"{100 * result['eval/init_root_pos_m']:.1f} cm")
  if args.json:
    atomic_write_json(args.json, result)
  return 0


def _eval_features(args) -> int:
  from egokin.features import train as features_train
  from egokin.io import atomic_write_json
  try:
    result = features_train.evaluate_checkpoint(
        args.checkpoint, args.data, args.split, progress=not args.quiet)
  except (FileNotFoundError, ValueError) as e:
    print(f"egokin eval features: error: {e}", file=sys.stderr)
    return 2
  print(f"# feature encoder {result['checkpoint']} (step {result['step']}) "
        f"on {result['data']}, split {args.split}: {len(result['takes'])} "
        f"takes, {result['frames']} frames; head-velocity RMSE")
  print(f"{'predictor':<26} {'linear m/s':>10} {'angular rad/s':>13} "
        f"{'standardized':>12}")
  for name, r in result.items():
    if isinstance(r, dict) and "standardized" in r:
      print(f"{name:<26} {r['linear']:>10.4f} {r['angular']:>13.4f} "
            f"{r['standardized']:>12.4f}")
  if args.json:
    atomic_write_json(args.json, result)
  return 0


def _data_split_json(p, data_help: str) -> None:
  """--data (required), --split test|train|all and --json of an eval."""
  p.add_argument("--data", required=True, help=data_help)
  p.add_argument("--split", default="test", choices=["test", "train", "all"])
  p.add_argument("--json", help="write the results here")


def register(subparsers) -> None:
  p = subparsers.add_parser("eval", help="evaluate a trained stage")
  sub = p.add_subparsers(dest="eval_command", metavar="STAGE")
  sub.required = True
  u = sub.add_parser("uhc", help="evaluate a humanoid controller run")
  u.add_argument("--checkpoint", default=None,
                 help="run directory of `egokin train uhc`, or a shipped "
                 "controller directory (default: assets/uhc)")
  u.add_argument("--split", default="test", choices=["train", "test"])
  u.add_argument("--backend", default="mjx", choices=["mjx", "mujoco"])
  u.add_argument("--motions", help="motion library (default: the run's)")
  u.add_argument("--physics", action="append", default=[],
                 metavar="KEY=VALUE",
                 help="simulator setting of the evaluation env "
                      "(PhysicsOptions), e.g. mjx_impl=warp; repeatable")
  u.add_argument("--json", help="write the results here")
  u.set_defaults(func=_eval_uhc)
  k = sub.add_parser("kinpoly", help="a kinematic policy's rollout errors")
  k.add_argument("--checkpoint", required=True,
                 help="sl or dyna run, or an `egokin export kinpoly` "
                 "directory (e.g. assets/kinpoly/sl)")
  _data_split_json(k, "dataset directory or authors' pickle")
  k.add_argument("--length", type=int, default=None,
                 help="frames per take (default the run's eval_length)")
  k.set_defaults(func=_eval_kinpoly)
  f = sub.add_parser("features", help="a feature encoder's head-velocity "
                                      "error against the baselines")
  f.add_argument("--checkpoint", default=None,
                 help="`egokin train features` run or export (default: "
                 "assets/features)")
  _data_split_json(f, "dataset directory (`egokin synth dataset`)")
  f.add_argument("--quiet", action="store_true", help="no progress bars")
  f.set_defaults(func=_eval_features)
