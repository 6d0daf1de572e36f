"""A motion clip (one take at 30 fps) and the quantities derived from it.

`MotionClip.from_qpos(name, qpos, ...)` computes, once, everything the envs,
policies and metrics read: qvel (finite differences with MuJoCo's conventions:
world-frame root linear velocity, body-frame root angular velocity, wrapped
hinge-angle differences), body positions and quaternions by forward
kinematics, and the head pose. Arrays are numpy float32; a clip is a frozen
value.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from egokin import kinematics
from egokin import rotations as rot
from egokin.io import check_array
from egokin.model import smpl_constants as C

FPS = 30.0
ACTIONS = C.ACTIONS + ("none",)  # sit, push, avoid, step, none


def bucket_size(n: int, minimum: int = 64) -> int:
  """Smallest power of two >= max(n, minimum): a padded length for jit.

  Padding the frame axis to a few bucket sizes compiles jitted kernels once
  per bucket instead of once per clip length.
  """
  return max(minimum, 1 << max(int(n) - 1, 0).bit_length())


def pad_frames(x: np.ndarray, n: int) -> np.ndarray:
  """Pads axis 0 of `x` (T >= 1, ...) to `n` rows by repeating the last row."""
  if x.shape[0] >= n:
    return x
  return np.concatenate([x, np.repeat(x[-1:], n - x.shape[0], axis=0)], 0)


@jax.jit
def _differences(q: jnp.ndarray, dt) -> jnp.ndarray:
  lin = (q[1:, :3] - q[:-1, :3]) / dt
  ang = rot.local_angular_velocity(q[:-1, 3:7], q[1:, 3:7], dt)
  hinge = rot.wrap_angle(q[1:, 7:] - q[:-1, 7:]) / dt
  return jnp.concatenate([lin, ang, hinge], -1)


def compute_qvel(qpos: np.ndarray, fps: float = FPS) -> np.ndarray:
  """qvel (T, 75) of qpos (T, 76) by forward differences, last frame repeated.

  Root: world linear velocity and body-frame angular velocity (MuJoCo's free
  joint convention); hinges: differences wrapped to (-pi, pi].
  """
  q = np.asarray(qpos, np.float32)
  n = q.shape[0]
  if n < 2:
    return np.zeros((n, C.NV), np.float32)
  v = np.asarray(_differences(pad_frames(q, bucket_size(n)), 1.0 / fps))[:n - 1]
  return np.concatenate([v, v[-1:]], 0)


def forward_kinematics_np(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """`kinematics.forward_kinematics` on host arrays (T, 76), compiled once per
  bucket of lengths rather than once per length."""
  n = qpos.shape[0]
  pos, quat = kinematics.forward_kinematics(
      jnp.asarray(pad_frames(qpos, bucket_size(n))))
  return np.asarray(pos)[:n], np.asarray(quat)[:n]


def action_one_hot(action: str, num_frames: int) -> np.ndarray:
  """(T, 4) one-hot over (sit, push, avoid, step); zeros for 'none'."""
  if action not in ACTIONS:
    raise ValueError(f"unknown action {action!r}: expected one of {ACTIONS}")
  out = np.zeros((num_frames, len(C.ACTIONS)), np.float32)
  if action != "none":
    out[:, C.ACTIONS.index(action)] = 1.0
  return out


@dataclasses.dataclass(frozen=True, eq=False)
class MotionClip:
  """One take. Body arrays are in MuJoCo body order (see smpl_constants)."""

  name: str
  qpos: np.ndarray  # (T, 76)
  qvel: np.ndarray  # (T, 75)
  body_pos: np.ndarray  # (T, 24, 3) world
  body_quat: np.ndarray  # (T, 24, 4) world, wxyz
  head_pose: np.ndarray  # (T, 7)
  action: str = "none"
  obj_names: tuple[str, ...] = ()
  obj_pose: np.ndarray | None = None  # (T, K, 7) per object, or None
  fps: float = FPS

  @property
  def num_frames(self) -> int:
    return int(self.qpos.shape[0])

  @property
  def action_one_hot(self) -> np.ndarray:
    return action_one_hot(self.action, self.num_frames)

  @classmethod
  def from_qpos(cls, name: str, qpos, *, action: str = "none",
                obj_names=(), obj_pose=None, fps: float = FPS) -> "MotionClip":
    """Builds a clip and its derived arrays; validates shapes and values."""
    if fps != FPS:
      raise ValueError(f"clip '{name}': expected fps {FPS}, got {fps}; "
                       "resample first (egokin.motion.resample)")
    dims: dict = {}
    qpos = check_array(name, "qpos", np.asarray(qpos, np.float32),
                       ("T", C.NQ), dims=dims)
    qpos = qpos.copy()
    norm = np.linalg.norm(qpos[:, 3:7], axis=-1, keepdims=True)
    if np.any(norm < 1e-6):
      frame = int(np.argmax(norm[:, 0] < 1e-6))
      raise ValueError(f"clip '{name}': key 'qpos': root quaternion "
                       f"(columns 3:7) is zero at frame {frame}")
    qpos[:, 3:7] /= norm
    obj_names = tuple(obj_names)
    if obj_pose is not None:
      obj_pose = np.asarray(obj_pose, np.float32)
      if obj_pose.ndim == 2:
        obj_pose = obj_pose.reshape(obj_pose.shape[0], -1, 7)
      check_array(name, "obj_pose", obj_pose, ("T", len(obj_names), 7),
                  dims=dims)
    elif obj_names:
      raise ValueError(f"clip '{name}': obj_names given without obj_pose")
    if action not in ACTIONS:
      raise ValueError(f"clip '{name}': unknown action {action!r}, expected "
                       f"one of {ACTIONS}")
    pos, quat = forward_kinematics_np(qpos)
    head = np.concatenate([pos[:, C.HEAD_ID], quat[:, C.HEAD_ID]], -1)
    return cls(name=name, qpos=qpos, qvel=compute_qvel(qpos, fps),
               body_pos=pos, body_quat=quat, head_pose=head, action=action,
               obj_names=obj_names, obj_pose=obj_pose, fps=fps)

  def slice(self, start: int, stop: int) -> "MotionClip":
    obj = None if self.obj_pose is None else self.obj_pose[start:stop]
    return dataclasses.replace(
        self, qpos=self.qpos[start:stop], qvel=self.qvel[start:stop],
        body_pos=self.body_pos[start:stop],
        body_quat=self.body_quat[start:stop],
        head_pose=self.head_pose[start:stop], obj_pose=obj)
