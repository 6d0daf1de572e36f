"""Object pose input: detector-like estimates, the object state o_t, user files.

The object state of the paper is o_t = (class one-hot, position, rotation) of
the main object of interest. `object_state` builds it as a (T, D) array:

* columns 0-3: class one-hot over (sit/chair, push/box, avoid/obstacle,
  step/platform), `egokin.model.objects.OBJECTS[name].class_id`; all zero
  when there is no object;
* columns 4-6: world position (m);
* then the world orientation, either a unit quaternion wxyz canonicalised to
  qw >= 0 (D = 11, `rotation="quat"`), or the 6-D representation, the first
  two columns of the rotation matrix (Zhou et al. 2019; D = 13,
  `rotation="6d"`). Without an object the pose columns are zero.

Poses are (x, y, z, qw, qx, qy, qz): for the push box its body pose, for the
static objects their base pose (see `egokin.observe.render`).

`estimate_object_pose` imitates a detector / tracker: ground truth plus
per-frame position noise and yaw noise about world z, and optional dropout
(a frame is missed with a probability; missed frames hold the last observed
value, frame 0 is always observed).

User-supplied poses (`load_object_poses`, what the CLI's `--object-pose`
passes): a CSV `time,name,x,y,z,qw,qx,qy,qz` (time in seconds from the start
of the take, one or more objects, sampled at the take's frame times with
linear / slerp interpolation, holding the end values outside the file's
range), or one static pose as the string "x,y,z,qw,qx,qy,qz".
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import numpy as np

from egokin import rotations as rot
from egokin.io import FileFormatError
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.observe import camera

FPS = 30.0
OBJECT_CSV_HEADER = ("time", "name", "x", "y", "z", "qw", "qx", "qy", "qz")
NUM_CLASSES = len(C.ACTIONS)  # 4
ROTATIONS = {"quat": 4, "6d": 6}


@dataclasses.dataclass(frozen=True)
class ObjectNoiseConfig:
  """Detector-like error of an object's pose. All zero = ground truth."""

  pos_std: float = 0.0  # m, white, per axis
  yaw_std: float = 0.0  # rad, white, about world z
  dropout: float = 0.0  # probability a frame is missed (held), in [0, 1)

  def __post_init__(self):
    for f in ("pos_std", "yaw_std"):
      v = getattr(self, f)
      if not np.isfinite(v) or v < 0:
        raise ValueError(f"ObjectNoiseConfig.{f} must be finite and >= 0, "
                         f"got {v}")
    if not 0.0 <= self.dropout < 1.0:
      raise ValueError(f"ObjectNoiseConfig.dropout must be in [0, 1), got "
                       f"{self.dropout}")


OBJECT_NOISE_PRESETS: dict[str, ObjectNoiseConfig] = {
    "none": ObjectNoiseConfig(),
    "detector": ObjectNoiseConfig(pos_std=0.03, yaw_std=0.05, dropout=0.05),
    # The real-world split: ~3x the error, 3x the missed frames.
    "detector_strong": ObjectNoiseConfig(pos_std=0.08, yaw_std=0.15,
                                         dropout=0.15),
}


def class_id(obj: int | str | None) -> int:
  """Class id of an object name or id; -1 for None / "none" / -1."""
  if obj is None or (isinstance(obj, str) and obj == "none"):
    return -1
  if isinstance(obj, str):
    return objs.check_name(obj).class_id
  cid = int(obj)
  if not -1 <= cid < NUM_CLASSES:
    raise ValueError(f"object class id must be in [-1, {NUM_CLASSES}), "
                     f"got {cid}")
  return cid


def estimate_object_pose(obj_pose: np.ndarray, config: ObjectNoiseConfig,
                         seed: int | np.random.Generator = 0
                         ) -> tuple[np.ndarray, np.ndarray]:
  """A detector-like estimate of object poses.

  Args:
    obj_pose: (T, 7) or (T, K, 7) ground-truth poses.
    config: the error model.
    seed: an int or a `np.random.Generator`.

  Returns:
    (estimate, observed): poses of `obj_pose`'s shape (float64), and a bool
    (T,) or (T, K) mask of the frames actually observed (the others hold the
    last observed estimate).
  """
  p = np.asarray(obj_pose, np.float64)
  if p.ndim not in (2, 3) or p.shape[-1] != 7:
    raise ValueError(f"obj_pose: expected shape (T, 7) or (T, K, 7), got "
                     f"{p.shape}")
  rng = np.random.default_rng(seed)
  n = p.shape[0]
  out = p.copy()
  out[..., :3] += rng.normal(0.0, config.pos_std, p.shape[:-1] + (3,))
  yaw = rng.normal(0.0, config.yaw_std, p.shape[:-1])
  qz = np.stack([np.cos(0.5 * yaw), 0 * yaw, 0 * yaw, np.sin(0.5 * yaw)], -1)
  out[..., 3:] = np.asarray(
      rot.quat_mul(qz.astype(np.float32), p[..., 3:].astype(np.float32)),
      np.float64)
  out[..., 3:] /= np.linalg.norm(out[..., 3:], axis=-1, keepdims=True)
  observed = rng.uniform(size=p.shape[:-1]) >= config.dropout
  observed[0] = True
  # Hold the last observed value: index of the latest observed frame.
  idx = np.where(observed, np.arange(n).reshape((n,) + (1,) * (p.ndim - 2)),
                 0)
  idx = np.maximum.accumulate(idx, axis=0)
  out = np.take_along_axis(out, idx[..., None], axis=0)
  return out, observed


def object_state(obj_class: int | str | None, obj_pose: np.ndarray,
                 rotation: str = "quat") -> np.ndarray:
  """The object state o_t (T, D) = (one-hot (4), position (3), rotation).

  Args:
    obj_class: class id, object name, or None / -1 for no object.
    obj_pose: (T, 7) poses xyz + wxyz.
    rotation: "quat" (D = 11, canonical qw >= 0) or "6d" (D = 13).

  Returns:
    (T, D) float32; see the module docstring for the layout.
  """
  if rotation not in ROTATIONS:
    raise ValueError(f"rotation must be one of {sorted(ROTATIONS)}, got "
                     f"{rotation!r}")
  p = np.asarray(obj_pose, np.float64)
  if p.ndim != 2 or p.shape[1] != 7:
    raise ValueError(f"obj_pose: expected shape (T, 7), got {p.shape}")
  cid = class_id(obj_class)
  n = p.shape[0]
  out = np.zeros((n, NUM_CLASSES + 3 + ROTATIONS[rotation]), np.float32)
  if cid < 0:
    return out
  out[:, cid] = 1.0
  out[:, NUM_CLASSES:NUM_CLASSES + 3] = p[:, :3]
  q = p[:, 3:] / np.linalg.norm(p[:, 3:], axis=-1, keepdims=True)
  if rotation == "quat":
    out[:, NUM_CLASSES + 3:] = np.where(q[:, :1] < 0, -q, q)
  else:
    out[:, NUM_CLASSES + 3:] = np.asarray(
        rot.quat_to_rot6d(q.astype(np.float32)))
  return out


# ----------------------------------------------------------------------------
# User-supplied poses.


def parse_pose_string(text: str, what: str = "--object-pose") -> np.ndarray:
  """"x,y,z,qw,qx,qy,qz" -> (7,) float64 pose, quaternion normalised.

  Raises:
    ValueError: naming `what` and the text, for a wrong count, non-numbers,
      non-finite values or a quaternion whose norm is not 1 (within 1e-3).
  """
  parts = [s.strip() for s in str(text).split(",")]
  if len(parts) != 7:
    raise ValueError(f"{what} {text!r}: expected 7 comma-separated numbers "
                     f"x,y,z,qw,qx,qy,qz, got {len(parts)}")
  try:
    p = np.array([float(s) for s in parts])
  except ValueError:
    raise ValueError(f"{what} {text!r}: expected numbers x,y,z,qw,qx,qy,qz") \
        from None
  if not np.all(np.isfinite(p)):
    raise ValueError(f"{what} {text!r}: non-finite value")
  norm = np.linalg.norm(p[3:])
  if abs(norm - 1.0) > camera.QUAT_TOLERANCE:
    raise ValueError(f"{what} {text!r}: quaternion (qw,qx,qy,qz) norm "
                     f"{norm:.4g}, expected 1")
  p[3:] /= norm
  return p


def read_object_csv(path: str | os.PathLike
                    ) -> dict[str, camera.Trajectory]:
  """Reads `time,name,x,y,z,qw,qx,qy,qz`; returns name -> (time, pose).

  Rows of different objects may interleave; each object's times must
  increase.

  Raises:
    FileNotFoundError, FileFormatError naming file, line and column (also for
    unknown object names).
  """
  name = os.fspath(path)
  lines, rows = camera.read_csv_table(name, OBJECT_CSV_HEADER, ("name",))
  per: dict[str, list[tuple[int, list]]] = {}
  for lineno, row in zip(lines, rows):
    obj = row[1]
    if obj not in objs.OBJECTS:
      raise FileFormatError(
          f"{name}: line {lineno}, column 2 ('name'): unknown object {obj!r}, "
          f"expected one of {sorted(objs.OBJECTS)}")
    per.setdefault(obj, []).append((lineno, [row[0], *row[2:]]))
  out = {}
  for obj, items in per.items():
    ln = [i for i, _ in items]
    a = np.array([r for _, r in items], np.float64)
    poses = camera.check_pose_rows(name, ln, a[:, 0], a[:, 1:],
                                   OBJECT_CSV_HEADER, quat_col=5)
    out[obj] = camera.Trajectory(a[:, 0], poses)
  return out


def load_object_poses(source: str | os.PathLike, num_frames: int, *,
                      name: str | None = None, fps: float = FPS,
                      times: np.ndarray | None = None
                      ) -> tuple[tuple[str, ...], np.ndarray]:
  """User object poses on a take's frames, for `--object-pose`.

  Args:
    source: a CSV path (`OBJECT_CSV_HEADER`), or "x,y,z,qw,qx,qy,qz".
    num_frames: T, frames of the take.
    name: the object's name, required for a pose string; with a CSV, keeps
      only that object.
    fps: frame rate of the take.
    times: (T,) frame times in seconds (default k / fps).

  Returns:
    (names, poses (T, K, 7) float64), names sorted by class id.

  Raises:
    FileNotFoundError for a missing CSV; ValueError for bad content.
  """
  t = np.arange(num_frames) / fps if times is None else np.asarray(times)
  text = os.fspath(source)
  looks_like_pose = text.count(",") == 6 and not os.path.exists(text)
  if looks_like_pose:
    if name is None:
      raise ValueError(f"--object-pose {text!r}: a single pose needs the "
                       "object's name")
    objs.check_name(name)
    p = parse_pose_string(text)
    return (name,), np.broadcast_to(p, (len(t), 1, 7)).copy()
  tracks = read_object_csv(text)
  if name is not None:
    objs.check_name(name)
    if name not in tracks:
      raise ValueError(f"{text}: no rows for object {name!r} (found "
                       f"{sorted(tracks)})")
    tracks = {name: tracks[name]}
  names = tuple(sorted(tracks, key=lambda n: objs.OBJECTS[n].class_id))
  poses = np.stack([camera.resample_poses(*tracks[n], t) for n in names], 1)
  return names, poses
