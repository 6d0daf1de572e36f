"""`egokin eval uhc`: success rate and pose errors of a trained controller."""

from __future__ import annotations


def _eval_uhc(args) -> int:
  from egokin.io import atomic_write_json
  from egokin.motion import library as library_lib
  from egokin.train import uhc_eval
  lib = library_lib.load(args.motions) if args.motions else None
  if args.checkpoint is None:
    from egokin.policies.uhc import DEFAULT_DIR
    args.checkpoint = DEFAULT_DIR
  policy = uhc_eval.load_policy(args.checkpoint, lib, args.split)
  result = uhc_eval.evaluate(policy, args.backend)
  result.update(checkpoint=args.checkpoint, split=args.split)
  print(f"# UHC {args.checkpoint} (iteration {policy.iteration}), split "
        f"{args.split}, backend {args.backend}")
  print(f"{'class':<8} {'clips':>5} {'success':>8} {'MPJPE':>8} "
        f"{'G-MPJPE':>8} {'E_acc':>7}")
  for name, s in result["summary"].items():
    print(f"{name:<8} {s['clips']:>5} {100 * s['success_rate']:>7.1f}% "
          f"{s['mpjpe']:>8.1f} {s['global_mpjpe']:>8.1f} "
          f"{s['accel_error']:>7.2f}")
  if args.json:
    atomic_write_json(args.json, result)
  return 0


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
  u.add_argument("--json", help="write the results here")
  u.set_defaults(func=_eval_uhc)
