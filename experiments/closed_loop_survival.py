"""How long the closed loop stays up: frames to the first fall, per take.

    python experiments/closed_loop_survival.py DATA.pkl KINPOLY_DIR [...]
        [--meta META] [--split test] [--uhc DIR] [--gt-start]
        [--batched mujoco|mjx]

For each kinematic policy (an `egokin train kinpoly` run, sl or dyna, or an
`egokin export kinpoly` directory) and each take of DATA (an authors'-layout
pickle, e.g. from experiments/dyna_data.py; with --meta only its --split),
runs `egokin.estimate.estimate_take` (the policy's mean action closed loop
with the frozen UHC on C MuJoCo, the estimation every report method that
simulates uses) and prints the first fall frame (`estimate.first_fall` of
the head height) against the take's length, and the MPJPE (mm, pelvis
relative) of the frames before it. By default the loop starts from pi_init's
pose and velocity; --gt-start starts from the take's ground-truth first
pose and velocity instead (the state Alg. 2's training episodes start
from, unless `init_start_prob` > 0), which separates pi_init's error from the loop's. The S_inter of `egokin report` only says whether a
take fell; this says when.

--batched BACKEND prints instead every run's first fall per take and the
two totals of Alg. 2's held-out evaluation (`kinpoly_dyna.make_holdout_eval`, what `--set eval_every=N`
logs as eval/frames_up and eval/no_fall): all takes at once in a
`DynaEnv` on C MuJoCo (mujoco) or MJX (mjx), from pi_init's state and,
with --repeats R, R - 1 more times from it perturbed by --perturb rad.
"""
import argparse
import os
import sys
import types

import numpy as np

from egokin import estimate, kinematics, metrics
from egokin.motion import authors
from egokin.train.kinpoly_methods import take_inputs


def _mpjpe_mm(qpos, gt_qpos) -> float:
  """`metrics.mpjpe` (the report's E_mpjpe) of two qpos sequences."""
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel
  p, _ = kinematics.forward_kinematics(jnp.asarray(qpos, jnp.float32))
  g, _ = kinematics.forward_kinematics(jnp.asarray(gt_qpos, jnp.float32))
  return float(metrics.mpjpe(p, g))


def _batched(ds, names, args) -> int:
  """`make_holdout_eval` of each policy on the takes `names` of `ds`."""
  # pylint: disable=import-outside-toplevel
  from egokin.envs.dyna import DynaConfig, DynaEnv, from_kin_data
  from egokin.model import objects as objs
  from egokin.policies.uhc import load_uhc
  from egokin.train import kinpoly_data, kinpoly_dyna, kinpoly_sl
  uhc = load_uhc(args.uhc or estimate.DEFAULT_UHC)  # one for every policy
  for path in args.kinpoly:
    policy, params, sl_cfg = kinpoly_sl.load_policy(path)
    data = kinpoly_data.load_kin_data(
        ds, list(names), camera_key=sl_cfg.camera_key,
        feature_dim=kinpoly_sl.feature_width(sl_cfg))
    lib, inputs = from_kin_data(data)
    objects = objs.names_of_classes(np.asarray(lib.obj_class))
    env = DynaEnv(lib, inputs, uhc, policy.cfg,
                  DynaConfig(objects=tuple(objects) or ("chair",),
                             backend=args.batched))
    got = kinpoly_dyna.make_holdout_eval(
        env, policy, data, args.repeats, args.perturb,
        per_take=True)(params)
    print(f"# {os.path.abspath(path)} ({kinpoly_sl.run_stage(path)}, batched, "
          f"{args.batched}, {args.repeats} runs a take, perturb "
          f"{args.perturb:g})")
    up = np.asarray(got["up"])
    for i, n in enumerate(names):
      length = int(data.length[i])
      runs = " ".join("-" if u == length else str(int(u)) for u in up[:, i])
      print(f"{n}: first fall of each run (-: none) / {length} frames: "
            f"{runs}")
    print(f"all: eval/no_fall {float(got['eval/no_fall']):.3f} "
          f"({len(names)} takes), eval/frames_up "
          f"{100.0 * float(got['eval/frames_up']):.1f}% "
          f"(std over runs {100.0 * float(got['eval/frames_up_std']):.1f})")
  return 0


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("data", help="an authors'-layout dataset pickle")
  p.add_argument("kinpoly", nargs="+", help="kinematic-policy directories")
  p.add_argument("--meta", default=None)
  p.add_argument("--split", default="test", choices=("train", "test"))
  p.add_argument("--uhc", default=None, help="default assets/uhc")
  p.add_argument("--gt-start", action="store_true")
  p.add_argument("--batched", choices=("mujoco", "mjx"), default=None)
  p.add_argument("--repeats", type=int, default=1,
                 help="with --batched: runs of each take (make_holdout_eval)")
  p.add_argument("--perturb", type=float, default=1e-6,
                 help="with --batched: joint-angle noise of runs 2.. (rad)")
  args = p.parse_args(argv)
  ds = authors.read_authors_dataset(args.data, args.meta)
  names = getattr(ds, args.split) if args.meta else tuple(ds.takes)
  if not names:
    print(f"{args.data}: no {args.split} takes", file=sys.stderr)
    return 1
  if args.batched:
    if args.gt_start:
      p.error("--gt-start: the batched evaluation starts from pi_init's "
              "state only")
    if args.repeats < 1:
      p.error(f"--repeats must be >= 1, got {args.repeats}")
    return _batched(ds, names, args)
  for path in args.kinpoly:
    models = estimate.load_models(path, args.uhc)
    survived, frames = 0, 0
    print(f"# {os.path.abspath(path)} ({models.source['stage']})")
    for n in names:
      take = ds.takes[n]
      x = take_inputs(types.SimpleNamespace(take=take, features=None))
      gt = np.asarray(take["qpos"], np.float64)
      q0 = v0 = None
      if args.gt_start:
        q0, v0 = gt[0], np.asarray(take["qvel"], np.float64)[0]
      out = estimate.estimate_take(models, x, qpos0=q0, qvel0=v0)
      length = gt.shape[0]
      fall = out["fall_frame"]
      up = length if fall is None else int(fall)
      survived += fall is None
      frames += up
      err = _mpjpe_mm(out["qpos"][:max(up, 1)], gt[:max(up, 1)])
      print(f"{n}: {'no fall' if fall is None else f'falls at {fall}'} "
            f"/ {length} frames, MPJPE before it {err:.1f} mm")
    total = sum(ds.takes[n]["qpos"].shape[0] for n in names)
    print(f"all: {survived}/{len(names)} takes without a fall, "
          f"{frames}/{total} frames ({100.0 * frames / total:.1f}%) up")
  return 0


if __name__ == "__main__":
  sys.exit(main())
