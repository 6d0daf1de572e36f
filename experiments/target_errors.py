"""Which errors of a kinematic policy's proposals make the UHC fall?

Tracks variants of each held-out take's target with a UHC on C MuJoCo
(`egokin.report.replay.simulate`, the `uhc-replay` / `sl+uhc` rows'
simulation) and prints, per take, the frame of the first fall (head below
0.5 m) or "ok":

  gt                 the ground truth
  sl                 the supervised policy's kinematic rollout (`sl+uhc`)
  sl_smooth2/4       the same, Gaussian-smoothed over time (sigma 2 / 4 frames)
  gt+white0.05       ground truth, joint angles + 0.05 rad white noise
  gt_z-5cm           ground truth, root 5 cm lower
  gt_root_pos_sl     ground truth with the policy's root position
  gt_joints_sl       ground-truth root (position, orientation), the policy's joints
  sl_root_pos_gt     the policy's motion with the ground-truth root position

and the statistics of the policy's joint-angle errors (RMS, mean |bias|,
autocorrelation at lags 1, 5, 15 and 30 frames; the per-joint RMS of the
largest ones), the shape `ImitationConfig.target_noise` imitates.

  python experiments/target_errors.py test.pkl --meta test.json \
      [--uhc DIR] [--sl DIR] [--takes a,b]
"""

from __future__ import annotations

import argparse

import numpy as np
from scipy.ndimage import gaussian_filter1d


def smooth(q: np.ndarray, sigma: float) -> np.ndarray:
  """qpos (T, 76) low-passed over time (root quaternion renormalised)."""
  out = q.copy()
  out[:, :3] = gaussian_filter1d(q[:, :3], sigma, axis=0)
  quat = q[:, 3:7] * np.sign(np.sum(q[:, 3:7] * q[:1, 3:7], -1,
                                    keepdims=True))
  quat = gaussian_filter1d(quat, sigma, axis=0)
  out[:, 3:7] = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
  out[:, 7:] = gaussian_filter1d(q[:, 7:], sigma, axis=0)
  return out


def variants(gt: np.ndarray, sl: np.ndarray, seed: int = 0) -> dict:
  rng = np.random.default_rng(seed)
  out = {"gt": gt, "sl": sl, "sl_smooth2": smooth(sl, 2.0),
         "sl_smooth4": smooth(sl, 4.0)}
  g = gt.copy()
  g[:, 7:] += 0.05 * rng.standard_normal(g[:, 7:].shape)
  out["gt+white0.05"] = g
  g = gt.copy()
  g[:, 2] -= 0.05
  out["gt_z-5cm"] = g
  g = gt.copy()
  g[:, :3] = sl[:, :3]
  out["gt_root_pos_sl"] = g
  g = gt.copy()
  g[:, 7:] = sl[:, 7:]
  out["gt_joints_sl"] = g
  g = sl.copy()
  g[:, :3] = gt[:, :3]
  out["sl_root_pos_gt"] = g
  return out


def error_stats(errors: list[np.ndarray], names) -> list[str]:
  lines = []
  for name, e in zip(names, errors):
    c = e - e.mean(0)
    ac = [np.mean(np.sum(c[k:] * c[:-k], 0) / np.sum(c * c, 0))
          for k in (1, 5, 15, 30)]
    lines.append(f"{name}: joint-angle error RMS {np.sqrt(np.mean(e ** 2)):.3f}"
                 f" rad, mean |bias| {np.abs(e.mean(0)).mean():.3f}, "
                 f"autocorrelation lag 1/5/15/30: "
                 + " / ".join(f"{a:.2f}" for a in ac))
  return lines


def main() -> None:
  # pylint: disable=import-outside-toplevel
  from egokin import evaluation
  from egokin import rotations as rot
  from egokin.model import smpl_constants as C
  from egokin.policies import uhc as uhc_lib
  from egokin.report import methods, replay, runner
  p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  p.add_argument("data", help="authors' pickle (or dataset directory)")
  p.add_argument("--meta", help="its split file")
  p.add_argument("--uhc", default=uhc_lib.DEFAULT_DIR)
  p.add_argument("--sl", default=None, help="kinpoly-sl checkpoint "
                 "(default: the shipped assets/kinpoly/sl)")
  p.add_argument("--takes", default=None, help="comma-separated take names "
                 "(default: the test split)")
  args = p.parse_args()
  spec = args.data + (f",meta={args.meta}" if args.meta else "")
  src = runner.load_source(spec)
  names = args.takes.split(",") if args.takes else list(src.data.test)
  uhc = uhc_lib.load_uhc(args.uhc)
  sl = methods.make_method("kinpoly-sl", args.sl)
  print(f"# UHC {args.uhc}; first fall frame per target variant")
  errors = []
  for name in names:
    inputs = runner._inputs(src, name, "test")  # pylint: disable=protected-access
    gt = evaluation.ground_truth(inputs.take, name)
    k = np.asarray(sl.predict(inputs)["qpos"], np.float64)
    errors.append(np.asarray(rot.wrap_angle(k[:, 7:] - gt.qpos[:, 7:]),
                             np.float64))
    cells = [f"{name} ({k.shape[0]} frames)"]
    for key, q in variants(gt.qpos, k).items():
      out = replay.simulate(uhc, q, gt.object, gt.obj_pose, None)
      cells.append(f"{key}: " + (f"fall@{out['fall_frame']}" if out["fell"]
                                 else "ok"))
    print("  ".join(cells), flush=True)
  for line in error_stats(errors, names):
    print(line)
  rms = np.sqrt(np.mean(np.concatenate(errors) ** 2, 0))
  top = np.argsort(-rms)[:8]
  print("largest per-joint RMS (rad): " + ", ".join(
      f"{C.JOINT_NAMES[j]} {rms[j]:.3f}"
      for j in top))


if __name__ == "__main__":
  main()
