"""The demo: its shipped input clip, and what `egokin demo` writes.

Shipped clip (`assets/demo/`, made by `make_demo_clip`, see its README):

    ego.mp4             egocentric head-camera video, 128 x 128, 30 fps
    camera.csv          the camera trajectory a headset's VIO would give
                        (`observe.camera.write_trajectory`:
                        time,x,y,z,qw,qx,qy,qz)
    object.csv          the chair's pose as a detector sees it
                        (`observe.objects.read_object_csv`: time,name,x,...,qz)
    ground_truth.npz    root (T, 7), jpos (T, 24, 3) SMPL order, head (T, 7)
                        (the `egokin metrics` format), plus qpos (T, 76),
                        obj_pose (T, 7) and object (the name)

Outputs (`write_demo_outputs`):

    estimate.npz        qpos (T, 76), obj_pose (T, 7) if any, and root / jpos /
                        head, so `egokin metrics --pred estimate.npz --gt
                        ground_truth.npz` reads it
    metrics.json        the metrics against the ground truth (if given)
    side_by_side.mp4    input | estimate | ground truth (`report.videos`),
                        side_by_side.webm the same for browsers (where
                        OpenCV writes WebM), side_by_side.png its frames
    index.html          a short page with the video, the metrics and links
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Mapping
from typing import Any

import numpy as np

from egokin import evaluation, kinematics
from egokin.io import atomic_save_npz, atomic_write_json, atomic_write_text
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.observe import camera as camera_lib
from egokin.observe import objects as objects_lib

DEMO_DIR = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(
    __file__))), "assets", "demo")
DEMO_TAKE = "sit-demo"
FILES = {"video": "ego.mp4", "camera": "camera.csv", "object": "object.csv",
         "ground_truth": "ground_truth.npz"}
FPS = 30.0


def demo_files(directory: str = DEMO_DIR) -> dict[str, str]:
  """Paths of the shipped clip's files (they need not exist)."""
  return {k: os.path.join(directory, v) for k, v in FILES.items()}


def motion_arrays(qpos: np.ndarray) -> dict[str, np.ndarray]:
  """root (T, 7), jpos (T, 24, 3) SMPL order and head (T, 7) of a motion."""
  pos, quat = evaluation.body_poses(qpos)
  return {"root": np.asarray(qpos)[:, :7],
          "jpos": kinematics.to_smpl_order(pos),
          "head": np.concatenate([pos[:, C.HEAD_ID], quat[:, C.HEAD_ID]], -1)}


def write_object_csv(path: str, name: str, pose: np.ndarray,
                     fps: float = FPS) -> None:
  """Writes (T, 7) poses of one object as `time,name,x,y,z,qw,qx,qy,qz`."""
  objs.check_name(name)
  rows = [",".join(objects_lib.OBJECT_CSV_HEADER)]
  rows += [",".join([f"{t / fps:.9g}", name] + [f"{v:.9g}" for v in p])
           for t, p in enumerate(np.asarray(pose, np.float64))]
  atomic_write_text(path, "\n".join(rows) + "\n")


# ---------------------------------------------------------------------------
# The shipped clip.


def make_demo_clip(out_dir: str = DEMO_DIR, seed: int = 0, size: int = 128,
                   seconds: float = 4.0) -> dict[str, str]:
  """Synthesizes a sit-on-chair take and writes the demo clip's files.

  The take is the `seconds` of `synthesize("sit", seed, stand_up=False)`
  that end 0.5 s after the pelvis comes down on the seat (the last steps to
  the chair, the turn, sitting down), rendered in a seeded
  "mocap" room; the camera track and the object pose carry the dataset's
  VIO / detector error models (`egokin.dataset.make_take`).
  """
  from egokin.dataset import DatasetConfig, make_take, take_seed
  from egokin.motion import library, synthesize
  from egokin.observe import render
  clip = synthesize("sit", seed=seed, name=DEMO_TAKE, stand_up=False)
  z = clip.qpos[:, 2]
  seated = int(np.argmax(z < z.min() + 0.01))  # pelvis within 1 cm of its low
  stop = min(seated + int(0.5 * FPS), clip.num_frames)
  clip = clip.slice(max(stop - int(round(seconds * FPS)), 0), stop)
  lib = library.from_clips([clip], test_fraction=0.0, split=("test",))
  take = make_take(lib.clip(0), int(lib.action_id[0]), int(lib.obj_class[0]),
                   DatasetConfig(size=size), take_seed(seed, 0))
  os.makedirs(out_dir, exist_ok=True)
  files = demo_files(out_dir)
  ego = render.Take("ego", take["qpos"], ("chair",),
                    take["obj_pose_gt"][:, None])  # -> ego.mp4
  render.write_take_videos(ego, out_dir, seed=take_seed(seed, 0), width=size,
                           height=size)
  camera_lib.write_trajectory(files["camera"], take["cam_pose"])
  write_object_csv(files["object"], "chair", take["obj_pose"])
  atomic_save_npz(files["ground_truth"], **motion_arrays(take["qpos"]),
                  qpos=take["qpos"], obj_pose=take["obj_pose_gt"],
                  object=np.array("chair"))
  return files


def demo_take(directory: str = DEMO_DIR) -> dict[str, Any]:
  """The shipped clip as a take in the authors' layout (`egokin.dataset`):
  ground truth from ground_truth.npz, `cam_pose` from camera.csv, `obj_pose`
  from object.csv; plus "name"."""
  from egokin.io import load_npz
  from egokin.motion.synth import compute_qvel
  files = demo_files(directory)
  gt = load_npz(files["ground_truth"], {"qpos": ("T", C.NQ), "head": ("T", 7),
                                        "obj_pose": ("T", 7)})
  n = gt["qpos"].shape[0]
  cam = camera_lib.read_trajectory(files["camera"]).pose
  names, obj = objects_lib.load_object_poses(files["object"], n)
  name = str(gt["object"]) if "object" in gt else names[0]
  if cam.shape[0] != n:
    raise ValueError(f"{files['camera']}: {cam.shape[0]} frames, the ground "
                     f"truth has {n}")
  one_hot = np.zeros((n, len(C.ACTIONS)))
  one_hot[:, objs.OBJECTS[name].class_id] = 1.0
  return {"name": DEMO_TAKE, "qpos": gt["qpos"],
          "qvel": compute_qvel(gt["qpos"]).astype(np.float64),
          "head_pose": gt["head"], "cam_pose": cam,
          "cam_vels": camera_lib.head_velocities(cam),
          "obj_pose": obj[:, names.index(name)], "obj_pose_gt": gt["obj_pose"],
          "obj_class": objs.OBJECTS[name].class_id, "action_one_hot": one_hot}


def demo_source(directory: str = DEMO_DIR):
  """The shipped clip as a one-take `egokin.report.Source` (split "test").

  With a shipped feature encoder (assets/features), the take gets
  `of_features`, the encoder's (T, D) features of ego.mp4, as a
  dataset take has them; without an encoder the methods that need them
  fail on the take with the reason."""
  from egokin.dataset import Manifest, TakeFiles
  from egokin.motion.authors import AuthorsDataset
  from egokin.report.runner import Source
  take = demo_take(directory)
  files = demo_files(directory)
  from egokin.features import extract  # pylint: disable=import-outside-toplevel
  if extract.default_checkpoint() is not None:
    feats = extract.video_features(extract.load_encoder(), files["video"],
                                   files["camera"])["features"]
    n = int(take["qpos"].shape[0])
    if feats.shape[0] != n:
      raise ValueError(f"{files['video']}: {feats.shape[0]} frames, the "
                       f"ground truth has {n}")
    take["of_features"] = np.asarray(feats, np.float32)
  t = TakeFiles(DEMO_TAKE, "test", int(take["qpos"].shape[0]),
                video=files["video"], camera=files["camera"])
  data = AuthorsDataset({DEMO_TAKE: take}, train=(), test=(DEMO_TAKE,))
  return Source("demo", data, Manifest(os.path.abspath(directory),
                                       {DEMO_TAKE: t}, {}))


# ---------------------------------------------------------------------------
# Outputs.


def _metric_rows(metrics: Mapping[str, Any]) -> str:
  import html  # pylint: disable=import-outside-toplevel
  rows = "".join(
      f"<tr><td>{html.escape(str(k))}</td><td>"
      f"{html.escape(f'{v:.4g}' if isinstance(v, float) else str(v))}"
      "</td></tr>" for k, v in metrics.items() if not isinstance(v, dict))
  return f"<table><caption>metrics</caption>{rows}</table>"


def write_demo_outputs(out_dir: str, take: Mapping[str, Any],
                       estimate: Mapping[str, Any],
                       metrics: Mapping[str, Any], video_path: str | None,
                       *, size: int = 128, backend: str = "auto"
                       ) -> dict[str, str]:
  """Writes the demo's outputs (see the module docstring).

  Args:
    out_dir: output folder (created).
    take: the take in the authors' layout (`demo_take`); the ground truth
      keys (`qpos`, `obj_pose_gt`) are optional. Its object comes from
      `obj_class`, its pose from `obj_pose_gt` or `obj_pose`.
    estimate: `egokin.estimate.estimate_video`'s result: "qpos" (T, 76) and
      optional "obj_pose" (T, 7); other entries are kept in the npz when
      they are arrays.
    metrics: what to write to metrics.json (e.g. `evaluation.evaluate_take`).
    video_path: the egocentric input video (the first panel), or None.
    size: video panel size, pixels.
    backend: video backend, see `report.videos.side_by_side_video`.

  Returns:
    {"estimate", "metrics", "video", "frames", "page"} and "web_video"
    (the WebM twin, where written): the paths written.
  """
  from egokin.report import page as page_lib
  from egokin.report import videos
  os.makedirs(out_dir, exist_ok=True)
  qpos = np.asarray(estimate["qpos"], np.float64)
  if qpos.ndim != 2 or qpos.shape[1] != C.NQ:
    raise ValueError(f"estimate: key 'qpos': expected shape (T, {C.NQ}), got "
                     f"{qpos.shape}")
  extra = {k: np.asarray(v) for k, v in estimate.items()
           if k not in ("qpos", "root", "jpos", "head")
           and isinstance(v, np.ndarray) and v.dtype != object}
  paths = {"estimate": os.path.join(out_dir, "estimate.npz"),
           "metrics": os.path.join(out_dir, "metrics.json"),
           "video": os.path.join(out_dir, "side_by_side.mp4"),
           "page": os.path.join(out_dir, "index.html")}
  atomic_save_npz(paths["estimate"], **extra, qpos=qpos,
                  **motion_arrays(qpos))
  atomic_write_json(paths["metrics"], dict(metrics))
  cls = int(take.get("obj_class", -1))
  obj = next((o.name for o in objs.OBJECTS.values() if o.class_id == cls),
             None)
  gt_pose = take.get("obj_pose_gt", take.get("obj_pose"))
  est_pose = estimate.get("obj_pose")
  rec = videos.side_by_side_video(
      paths["video"], qpos, take.get("qpos"), obj=obj,
      pred_obj_pose=None if est_pose is None else np.asarray(est_pose),
      gt_obj_pose=None if gt_pose is None or obj is None
      else np.asarray(gt_pose)[:, :7],
      ego_video=video_path, size=size, backend=backend)
  paths["frames"] = rec.sheet
  page = page_lib.Page(f"egokin demo: {take.get('name', 'take')}")
  page.paragraph(f"{len(qpos)} frames at 30 fps; object: {obj or 'none'}; "
                 f"video rendered with {rec.backend}.")
  if estimate.get("fell"):
    page.paragraph(f"The simulated humanoid fell at frame "
                   f"{estimate.get('fall_frame')} (its head near the floor) "
                   "and lies there from then on: the controller or the "
                   "kinematic policy is not good enough for this clip.")
  page.video(paths["video"], "input | estimate | ground truth",
             poster=rec.sheet, web=rec.web)
  if rec.web:
    paths["web_video"] = rec.web
  if metrics:
    page.html(_metric_rows(metrics))
  page.link(paths["estimate"], "estimate.npz (qpos, root, jpos, head)")
  page.link(paths["metrics"], "metrics.json")
  page.write(paths["page"])
  return paths


def main(argv: list[str] | None = None) -> int:
  """`python -m egokin.demo --make-clip DIR`: (re)makes the shipped clip."""
  p = argparse.ArgumentParser(prog="python -m egokin.demo",
                              description=make_demo_clip.__doc__)
  p.add_argument("--make-clip", metavar="DIR", default=DEMO_DIR)
  p.add_argument("--seed", type=int, default=0)
  p.add_argument("--size", type=int, default=128)
  p.add_argument("--seconds", type=float, default=4.0)
  args = p.parse_args(argv)
  files = make_demo_clip(args.make_clip, args.seed, args.size, args.seconds)
  for k, v in files.items():
    print(f"{k}: {v} ({os.path.getsize(v)} bytes)")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
