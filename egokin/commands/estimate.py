"""`egokin estimate`: the whole chain from an egocentric video.

    egokin estimate VIDEO.mp4 [--camera traj.csv]
                    [--object chair --object-pose x,y,z,qw,qx,qy,qz | CSV]
                    [--kinpoly RUN] [--uhc DIR] --out result.npz

Reads the video (any OpenCV format, resized and resampled to 30 fps),
computes optical flow and the flow CNN's features, joins the camera track
and the object pose, and runs the kinematic policy closed loop with the UHC
on C MuJoCo (`egokin.estimate`). result.npz holds `qpos` (T, 76) simulated,
`target` (T, 76) kinematic targets, `obj_pose` (T, 7), and `root` (T, 7),
`jpos` (T, 24, 3) (SMPL order), `head` (T, 7) for `egokin metrics`.
"""

from __future__ import annotations


def _estimate(args) -> int:
  import json
  import sys
  import time

  import numpy as np

  from egokin import estimate, kinematics
  from egokin.io import atomic_save_npz
  t0 = time.perf_counter()
  models = estimate.load_models(args.kinpoly, args.uhc)
  result = estimate.estimate_video(args.video, args.camera, args.object,
                                   args.object_pose, models)
  q = result["qpos"].astype(np.float32)
  pos, _ = kinematics.forward_kinematics(q)
  arrays = {"qpos": q, "target": result["target"].astype(np.float32),
            "obj_pose": result["obj_pose"].astype(np.float32),
            "root": q[:, :7],
            "jpos": np.asarray(kinematics.to_smpl_order(pos), np.float32),
            "head": np.asarray(kinematics.head_pose(q), np.float32),
            "models": np.asarray(json.dumps(result["models"]))}
  atomic_save_npz(args.out, **arrays)
  print(f"egokin estimate: {q.shape[0]} frames -> {args.out} "
        f"({time.perf_counter() - t0:.1f} s; models {result['models']})")
  if result.get("diverged") is not None:
    print(f"egokin estimate: the simulation diverged at frame "
          f"{result['diverged']}; its last finite frame is held from there",
          file=sys.stderr)
  elif result.get("fell"):
    print(f"egokin estimate: the humanoid fell at frame "
          f"{result['fall_frame']} (its head below "
          f"{estimate.FALL_HEAD_HEIGHT} m)", file=sys.stderr)
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser(
      "estimate", help="estimate the wearer's motion from a head-camera video")
  p.add_argument("video", help="egocentric video (mp4 or any OpenCV format)")
  p.add_argument("--camera", help="camera trajectory CSV "
                 "(time,x,y,z,qw,qx,qy,qz)")
  p.add_argument("--object", choices=["chair", "box", "obstacle", "platform"],
                 help="the object the wearer interacts with")
  p.add_argument("--object-pose", help="x,y,z,qw,qx,qy,qz or an object CSV")
  p.add_argument("--kinpoly", help="kinematic-policy run (default: shipped)")
  p.add_argument("--uhc", help="UHC directory or run (default: shipped)")
  p.add_argument("--out", required=True, help="result .npz")
  p.set_defaults(func=_estimate)
