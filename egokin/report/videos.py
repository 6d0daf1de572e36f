"""Side-by-side videos: egocentric input | estimate | ground truth.

`side_by_side_video(path, pred_qpos, gt_qpos, ...)` writes an mp4 (30 fps,
`egokin.observe.video.video_writer`) whose frames are three square panels of
`size` pixels:

1. the egocentric view: the take's input video when given, else the
   ground-truth head camera rendered in the take's room;
2. the predicted humanoid and the object where the method put it, from a
   third-person camera;
3. the ground-truth humanoid and object from the same camera.

Both third-person panels look at the ground-truth pelvis (smoothed), from a
fixed world direction, so a drifting estimate drifts on screen. Rendering is
headless MuJoCo (`egokin.observe.render`: EGL, else OSMesa) in the take's
procedurally textured room (walls hidden from the outside camera). When no GL
backend works, a matplotlib skeleton video of the same three panels is written
instead, and one line on stderr says so. With `web=True` (default) the same
frames also go to a WebM (VP9) next to the mp4, which browsers play (they
mostly do not play mp4v; `egokin.observe.video`), when this OpenCV writes
WebM. A PNG "contact sheet" (4 frames stacked) is written next to the video
as well.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import sys
from collections.abc import Iterator

import cv2
import mujoco
import numpy as np

from egokin.io import atomic_write
from egokin.model import humanoid
from egokin.model import smpl_constants as C
from egokin.observe import render
from egokin.observe import video as video_lib

FPS = 30.0
LABELS = ("input", "estimate", "ground truth")
BACKENDS = ("auto", "mujoco", "skeleton")
CAMERA_DISTANCE = 3.6  # m
CAMERA_AZIMUTH = 135.0  # degrees, world frame
CAMERA_ELEVATION = -18.0
SHEET_FRAMES = 4


@dataclasses.dataclass(frozen=True)
class VideoRecord:
  """What `side_by_side_video` wrote."""

  path: str
  sheet: str  # the contact-sheet PNG
  frames: int
  width: int
  height: int
  backend: str  # "mujoco" or "skeleton"
  web: str | None = None  # the WebM twin of `path`, if written


@functools.lru_cache(maxsize=None)
def _say_once(message: str) -> None:
  print(message, file=sys.stderr)


def _smooth(x: np.ndarray, frames: int = 15) -> np.ndarray:
  """Moving average over `frames` along axis 0 (edges: shorter windows)."""
  k = np.ones(min(frames, len(x)))
  num = np.stack([np.convolve(x[:, i], k, "same") for i in range(x.shape[1])],
                 -1)
  den = np.convolve(np.ones(len(x)), k, "same")[:, None]
  return num / den


def _look_at(qpos: np.ndarray) -> np.ndarray:
  """(T, 3) camera target: the smoothed pelvis xy at 0.9 m height."""
  look = _smooth(np.asarray(qpos)[:, :2])
  return np.concatenate([look, np.full((len(look), 1), 0.9)], -1)


def _label(img: np.ndarray, text: str) -> np.ndarray:
  h = img.shape[0]
  if h < 64:  # too small to read
    return img
  scale = h / 320.0
  out = np.ascontiguousarray(img)
  org, thick = (4, int(14 * scale + 6)), max(1, int(2 * scale))
  for colour, width in (((0, 0, 0), thick + 2), ((255, 255, 255), thick)):
    cv2.putText(out, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour,
                width, cv2.LINE_AA)  # white on a dark outline
  return out


def _ego_frames(video: str | None, n: int, size: int) -> np.ndarray | None:
  """(n, size, size, 3) frames of the input video (last frame repeated)."""
  if video is None:
    return None
  frames = video_lib.read_video(video, size=size)
  if len(frames) == 0:
    raise ValueError(f"{video}: no frames")
  idx = np.minimum(np.arange(n), len(frames) - 1)
  return np.asarray(frames)[idx]


def _objects(obj, pose):
  if obj is None:
    return (), None
  return (obj,), np.asarray(pose, np.float64)[:, None]


def _mujoco_frames(pred, gt, obj, pred_obj, gt_obj, ego, size, seed
                   ) -> Iterator[tuple[np.ndarray, ...]]:
  """(ego, estimate, truth) panels per frame, rendered with MuJoCo."""
  ref = gt if gt is not None else pred
  names, ref_obj = _objects(obj, gt_obj if gt_obj is not None else pred_obj)
  take = render.Take("video", ref, names, ref_obj)
  scene = render.build_take_scene(take, seed=seed)
  m = scene.model
  d_pred, d_gt = mujoco.MjData(m), mujoco.MjData(m)
  _, pred_obj = _objects(obj, pred_obj if pred_obj is not None else gt_obj)
  cam = mujoco.MjvCamera()
  cam.type = mujoco.mjtCamera.mjCAMERA_FREE
  cam.distance, cam.azimuth = CAMERA_DISTANCE, CAMERA_AZIMUTH
  cam.elevation = CAMERA_ELEVATION
  look = _look_at(ref)
  ego_opt, third_opt = render.scene_option(True), render.scene_option(False)
  renderer = render.make_renderer(m, size, size)
  blank = np.zeros((size, size, 3), np.uint8)
  try:
    for t in range(len(pred)):
      cam.lookat[:] = look[t]
      render.set_frame(scene, d_pred, pred[t],
                       None if pred_obj is None else pred_obj[t])
      renderer.update_scene(d_pred, camera=cam, scene_option=third_opt)
      est = renderer.render().copy()
      truth = blank
      if gt is not None:
        render.set_frame(scene, d_gt, gt[t], None if ref_obj is None
                         else ref_obj[t])
        renderer.update_scene(d_gt, camera=cam, scene_option=third_opt)
        truth = renderer.render().copy()
      if ego is not None:
        first = ego[t]
      else:
        renderer.update_scene(d_gt if gt is not None else d_pred,
                              camera=humanoid.HEAD_CAMERA_NAME,
                              scene_option=ego_opt)
        first = renderer.render().copy()
      yield first, est, truth
  finally:
    renderer.close()


def _skeleton_frames(pred, gt, ego, size) -> Iterator[tuple[np.ndarray, ...]]:
  """The same panels as matplotlib stick figures (no GL needed)."""
  # pylint: disable=import-outside-toplevel
  from egokin import evaluation
  from egokin.report.plots import pyplot
  plt = pyplot()
  ref = gt if gt is not None else pred
  look = _look_at(ref)
  a = np.deg2rad(CAMERA_AZIMUTH)
  right = np.array([-np.sin(a), np.cos(a)])  # screen-right in world xy
  bodies = {"est": evaluation.body_poses(pred)[0]}
  if gt is not None:
    bodies["gt"] = evaluation.body_poses(gt)[0]
  dpi = 100
  fig = plt.figure(figsize=(2 * size / dpi, size / dpi), dpi=dpi)
  axes = {}
  lines = {}
  for i, key in enumerate(("est", "gt")):
    ax = fig.add_axes((i / 2, 0, 1 / 2, 1))
    ax.set_xlim(-1.3, 1.3)
    ax.set_ylim(-0.1, 2.5)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.axhline(0.0, color="0.5", lw=0.5)
    axes[key] = ax
    lines[key] = [ax.plot([], [], color="tab:orange" if key == "est"
                          else "tab:blue", lw=1.5)[0]
                  for _ in range(1, C.NUM_BODIES)]
  blank = np.zeros((size, size, 3), np.uint8)
  try:
    for t in range(len(pred)):
      for key, pos in bodies.items():
        rel = pos[t, :, :2] - look[t, :2]
        u, v = rel @ right, pos[t, :, 2]
        for line, i in zip(lines[key], range(1, C.NUM_BODIES)):
          p = C.MJ_PARENTS[i]
          line.set_data([u[p], u[i]], [v[p], v[i]])
      fig.canvas.draw()
      img = np.asarray(fig.canvas.buffer_rgba())[..., :3]
      if img.shape[:2] != (size, 2 * size):
        img = cv2.resize(img, (2 * size, size), interpolation=cv2.INTER_AREA)
      truth = img[:, size:] if gt is not None else blank
      yield (ego[t] if ego is not None else blank), img[:, :size], truth
  finally:
    plt.close(fig)


def _write_sheet(path: str, frames: list[np.ndarray]) -> None:
  ok, png = cv2.imencode(".png", cv2.cvtColor(np.concatenate(frames, 0),
                                              cv2.COLOR_RGB2BGR))
  if not ok:
    raise RuntimeError(f"{path}: cannot encode the PNG")
  atomic_write(path, lambda f: f.write(png.tobytes()))


def side_by_side_video(path: str, pred_qpos: np.ndarray,
                       gt_qpos: np.ndarray | None = None, *,
                       obj: str | None = None,
                       pred_obj_pose: np.ndarray | None = None,
                       gt_obj_pose: np.ndarray | None = None,
                       ego_video: str | None = None, size: int = 128,
                       seed: int = 0, max_frames: int | None = None,
                       backend: str = "auto",
                       labels: tuple[str, str, str] = LABELS,
                       web: bool = True) -> VideoRecord:
  """Writes the three-panel video (see the module docstring).

  Args:
    path: the .mp4 to write (its folder is created); the contact sheet goes
      to the same name with ".png".
    pred_qpos: (T, 76) the estimate.
    gt_qpos: (T, 76) the ground truth, or None (a black third panel).
    obj: the take's object name, or None.
    pred_obj_pose, gt_obj_pose: (T, 7) object poses (either may be None:
      the other is used).
    ego_video: the egocentric input video (resized to `size`).
    size: panel size in pixels (the video is 3 * size x size).
    seed: the room's seed (as the dataset's take seed, for the same room).
    max_frames: only the first frames.
    backend: "auto" (MuJoCo, else skeleton), "mujoco" or "skeleton".
    labels: panel captions (drawn when size >= 64).
    web: also write the WebM twin (same name, ".webm") when OpenCV can.

  Returns:
    A `VideoRecord`.

  Raises:
    RenderBackendError: backend "mujoco" and no GL backend.
    PlotUnavailable: the skeleton fallback needs matplotlib.
  """
  if backend not in BACKENDS:
    raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
  pred = np.asarray(pred_qpos, np.float64)[:max_frames]
  n = len(pred)
  gt = None if gt_qpos is None else np.asarray(gt_qpos, np.float64)[:n]
  if gt is not None and len(gt) != n:
    raise ValueError(f"{path}: pred_qpos has {n} frames, gt_qpos {len(gt)}")
  if obj is not None and pred_obj_pose is None and gt_obj_pose is None:
    raise ValueError(f"{path}: object {obj!r} given without a pose")
  ego = _ego_frames(ego_video, n, size)
  used = backend
  if backend in ("auto", "mujoco"):
    try:
      render.select_gl_backend()
      used = "mujoco"
    except render.RenderBackendError as e:
      if backend == "mujoco":
        raise
      _say_once(f"egokin: no headless GL backend ({e}); writing matplotlib "
                "skeleton videos instead")
      used = "skeleton"
  if used == "mujoco":
    frames = _mujoco_frames(pred, gt, obj, pred_obj_pose, gt_obj_pose, ego,
                            size, seed)
  else:
    frames = _skeleton_frames(pred, gt, ego, size)
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  keep = set(np.linspace(0, n - 1, min(SHEET_FRAMES, n)).astype(int).tolist())
  sheet, count = [], 0
  web_path = (os.path.splitext(path)[0] + ".webm"
              if web and video_lib.can_write(".webm") else None)
  with contextlib.ExitStack() as stack:
    writers = [stack.enter_context(video_lib.video_writer(
        p, FPS, (3 * size, size))) for p in (path, web_path) if p]
    for t, panels in enumerate(frames):
      frame = np.concatenate([_label(p, s) for p, s in zip(panels, labels)],
                             1)
      for write in writers:
        write(frame)
      count += 1
      if t in keep:
        sheet.append(frame)
  sheet_path = os.path.splitext(path)[0] + ".png"
  _write_sheet(sheet_path, sheet)
  return VideoRecord(path, sheet_path, count, 3 * size, size, used, web_path)
