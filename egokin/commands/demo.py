"""`egokin demo`: estimate a wearer's motion from an egocentric clip.

    egokin demo [--out out/demo] [--video ego.mp4] [--camera camera.csv]
                [--object chair] [--object-pose object.csv | x,y,z,qw,qx,qy,qz]
                [--gt ground_truth.npz] [--kinpoly RUN] [--uhc DIR]
                [--size 128] [--video-backend auto|mujoco|skeleton]

Defaults: the shipped clip (assets/demo: a 4 s synthetic sit-on-chair take
with its camera trajectory, the chair's pose and the ground truth). Runs
`egokin.estimate.estimate_video(video, camera_csv, object, object_pose,
models)` and writes OUT/estimate.npz, OUT/metrics.json (against --gt, when
given), OUT/side_by_side.mp4 (input | estimate | ground truth) and
OUT/index.html (`egokin.demo.write_demo_outputs`). --kinpoly / --uhc pick
the models (`egokin.estimate.load_models`; default: the shipped
assets/kinpoly and assets/uhc). Without `egokin.estimate` in the checkout it
stops with a message saying so.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys


def _estimator():
  """`egokin.estimate.estimate_video`, or None with the reason."""
  try:
    module = importlib.import_module("egokin.estimate")
  except ModuleNotFoundError as e:
    if e.name != "egokin.estimate":
      return None, (f"egokin.estimate cannot be imported: module {e.name!r} "
                    "is missing")
    return None, ("the estimation stage is not in this checkout: module "
                  "egokin.estimate (egokin/estimate.py, estimate_video) is "
                  "missing")
  fn = getattr(module, "estimate_video", None)
  if fn is None:
    return None, "egokin.estimate has no estimate_video function"
  return fn, None


def _ground_truth_metrics(gt_path: str, take, estimate) -> dict:
  """Table-1 metrics when the ground truth has qpos, else pose metrics."""
  import numpy as np
  from egokin import evaluation, metrics
  from egokin.commands.metrics import load_sequence
  from egokin.demo import motion_arrays
  with np.load(gt_path, allow_pickle=False) as z:
    has_qpos = "qpos" in z.files
  if has_qpos and take is not None:
    return evaluation.evaluate_take(estimate["qpos"], take,
                                    estimate.get("obj_pose"),
                                    fell=estimate.get("fell"),
                                    resets=int(estimate.get("resets", 0)),
                                    name=gt_path)
  return metrics.compute_all(motion_arrays(np.asarray(estimate["qpos"])),
                             load_sequence(gt_path))


def run(args: argparse.Namespace) -> int:
  from egokin import demo
  shipped = demo.demo_files()
  video = args.video or shipped["video"]
  camera = args.camera or shipped["camera"]
  object_pose = args.object_pose or shipped["object"]
  gt = args.gt if args.gt is not None else (
      shipped["ground_truth"] if args.video is None else None)
  for what, path in (("--video", video), ("--camera", camera)):
    if not os.path.isfile(path):
      raise FileNotFoundError(f"{what} {path}: no such file")
  estimate_video, why = _estimator()
  if estimate_video is None:
    print(f"egokin demo: cannot estimate: {why}. Until it lands, `egokin "
          "report` evaluates the demo clip with the methods available.",
          file=sys.stderr)
    return 2
  obj = None if args.object == "none" else args.object
  models = None
  if args.kinpoly or args.uhc:
    from egokin.estimate import load_models
    models = load_models(args.kinpoly, args.uhc)
  estimate = estimate_video(video, camera, obj,
                            None if obj is None else object_pose, models)
  take = demo.demo_take() if gt == shipped["ground_truth"] else None
  scores = {} if gt is None else _ground_truth_metrics(gt, take, estimate)
  if isinstance(estimate.get("models"), dict):
    scores = {**scores, "models": estimate["models"]}  # provenance
  if take is None:
    take = {"name": os.path.splitext(os.path.basename(video))[0]}
    if estimate.get("obj_pose") is not None and obj is not None:
      from egokin.model import objects as objs
      take["obj_class"] = objs.OBJECTS[obj].class_id
  paths = demo.write_demo_outputs(args.out, take, estimate, scores, video,
                                  size=args.size, backend=args.video_backend)
  for key in ("page", "video", "web_video", "estimate", "metrics"):
    if key in paths:
      print(f"{key}: {paths[key]}")
  return 0


def register(subparsers) -> None:
  p = subparsers.add_parser(
      "demo", help="estimate the motion of the shipped (or your) clip",
      description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("--out", default="out/demo", help="output folder")
  p.add_argument("--video", help="egocentric video (default: assets/demo)")
  p.add_argument("--camera", help="camera trajectory CSV")
  p.add_argument("--object", default="chair",
                 choices=["chair", "box", "obstacle", "platform", "none"],
                 help="the object of interest (default chair)")
  p.add_argument("--object-pose", help="object pose CSV or x,y,z,qw,qx,qy,qz")
  p.add_argument("--gt", help="ground truth npz (root, jpos, head[, qpos])")
  p.add_argument("--kinpoly", help="kinematic-policy run (default: shipped)")
  p.add_argument("--uhc", help="UHC folder or run (default: assets/uhc)")
  p.add_argument("--size", type=int, default=128, help="video panel size")
  p.add_argument("--video-backend", default="auto",
                 choices=["auto", "mujoco", "skeleton"])
  p.set_defaults(func=run)
