"""PoseReg, the purely kinematic baseline: image features -> per-frame pose.

The network (`PoseRegNet`): per-frame flow features phi_t (T, 512),
standardised, -> a bidirectional LSTM (128 per direction) -> an MLP
[300, 200] (ReLU) -> 80 numbers per frame, standardised by the training
targets' mean / std (`Stats`), in the layout of `pose_targets`:

    [0:6]    heading-free root orientation, 6-D (`rotations.quat_to_rot6d`)
    [6]      root height (m)
    [7:76]   the 69 hinge angles (rad), qpos[7:]
    [76:79]  root linear velocity in the heading frame (m/s)
    [79]     root yaw rate (rad/s)

Velocities are forward differences at 30 fps (`root_velocities`): frame t's
velocity moves the root from frame t to t + 1 (the last frame repeats the one
before), so `integrate_root` of the ground-truth velocities gives back the
ground-truth root path exactly (up to float round-off).

Global root (`decode`). The horizontal root path is integrated from the
predicted velocities (heading_{t+1} = heading_t + yaw_rate_t dt,
xy_{t+1} = xy_t + Rz(heading_t) v_t[:2] dt); the root height is the
per-frame prediction, and the root orientation is the predicted heading-free
orientation turned by the integrated heading. The start (xy_0, heading_0)
comes from the first frame's camera pose (`anchor_from_camera`): the
predicted first-frame body is placed so that its head's horizontal position
and yaw match the camera's (the camera pose is the head pose, as in the
dataset: `egokin.dataset`). Only frame 0 of the camera is used: later
frames are pure prediction, as in the paper's PoseReg. A take without a
camera (an all-zero pose) starts at the origin with heading 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from egokin import kinematics
from egokin import rotations as rot
from egokin.model import smpl_constants as C

DT = 1.0 / 30.0
ROT6D = slice(0, 6)
HEIGHT = 6
JOINTS = slice(7, 7 + C.NU)
LIN_VEL = slice(76, 79)
YAW_RATE = 79
POSE_SIZE = 76
OUT_SIZE = 80


class Stats(NamedTuple):
  """Input / output standardisation, fit on the training takes."""

  feature_mean: jnp.ndarray  # (D,)
  feature_std: jnp.ndarray  # (D,)
  target_mean: jnp.ndarray  # (80,)
  target_std: jnp.ndarray  # (80,)


class PoseRegNet(nn.Module):
  """(B, T, D) standardised features -> (B, T, 80) standardised outputs.

  Attributes:
    lstm_size: hidden units per direction of the bidirectional LSTM.
    mlp_sizes: hidden sizes of the per-frame MLP (ReLU).
  """

  lstm_size: int = 128
  mlp_sizes: Sequence[int] = (300, 200)

  def setup(self):
    self.lstm = nn.Bidirectional(
        nn.RNN(nn.OptimizedLSTMCell(self.lstm_size)),
        nn.RNN(nn.OptimizedLSTMCell(self.lstm_size)))
    self.hidden = [nn.Dense(h) for h in self.mlp_sizes]
    self.out = nn.Dense(OUT_SIZE)

  def context(self, x: jnp.ndarray,
              lengths: jnp.ndarray | None = None) -> jnp.ndarray:
    """(B, T, D) -> (B, T, 2 * lstm_size) LSTM outputs (forward, backward).

    `lengths` (B,) int: valid frames per row; the backward direction starts
    at each row's last valid frame (padding never leaks into valid frames).
    """
    return self.lstm(x, seq_lengths=lengths)

  def __call__(self, x: jnp.ndarray,
               lengths: jnp.ndarray | None = None) -> jnp.ndarray:
    y = self.context(x, lengths)
    for layer in self.hidden:
      y = nn.relu(layer(y))
    return self.out(y)


# ----------------------------------------------------------------------------
# Targets and their inverse.


def root_velocities(qpos: jnp.ndarray, dt: float = DT) -> jnp.ndarray:
  """(T, 76) -> (T, 4): heading-frame root linear velocity (m/s), yaw rate.

  Forward differences: row t moves the root from frame t to t + 1, expressed
  in frame t's heading frame; the last row repeats row T - 2 (zeros for
  T = 1).
  """
  qpos = jnp.asarray(qpos, jnp.float32)
  if qpos.shape[0] < 2:
    return jnp.zeros((qpos.shape[0], 4), jnp.float32)
  heading = rot.get_heading(qpos[:, 3:7])
  lin = rot.quat_rotate_inv(rot.heading_quat(qpos[:-1, 3:7]),
                            qpos[1:, :3] - qpos[:-1, :3]) / dt
  yaw = rot.wrap_angle(heading[1:] - heading[:-1]) / dt
  v = jnp.concatenate([lin, yaw[:, None]], -1)
  return jnp.concatenate([v, v[-1:]], 0)


def pose_targets(qpos: jnp.ndarray, dt: float = DT) -> jnp.ndarray:
  """(T, 76) ground-truth qpos -> (T, 80) targets (module docstring layout)."""
  qpos = jnp.asarray(qpos, jnp.float32)
  local = rot.quat_to_rot6d(rot.remove_heading(qpos[:, 3:7]))
  return jnp.concatenate([local, qpos[:, 2:3], qpos[:, 7:],
                          root_velocities(qpos, dt)], -1)


def local_qpos(out: jnp.ndarray) -> jnp.ndarray:
  """(..., >= 76) outputs -> (..., 76) qpos with the root at (0, 0, height)
  and the heading-free orientation (heading removed exactly)."""
  quat = rot.remove_heading(rot.rot6d_to_quat(out[..., ROT6D]))
  zeros = jnp.zeros(out.shape[:-1] + (2,), out.dtype)
  return jnp.concatenate([zeros, out[..., HEIGHT:HEIGHT + 1], quat,
                          out[..., JOINTS]], -1)


def local_body_positions(out: jnp.ndarray) -> jnp.ndarray:
  """(..., >= 76) outputs -> (..., 24, 3) body positions (MuJoCo order) in
  the heading frame of the root's floor point.

  Differentiable everywhere: bodies are posed with an identity root, then
  rotated by the (Gram-Schmidt) 6-D root rotation, so no quaternion
  conversion sits on the gradient path.
  """
  shape = out.shape[:-1]
  base = jnp.concatenate([jnp.zeros(shape + (3,), out.dtype),
                          jnp.ones(shape + (1,), out.dtype),
                          jnp.zeros(shape + (3,), out.dtype),
                          out[..., JOINTS]], -1)
  pos, _ = kinematics.forward_kinematics(base)
  mat = rot.rot6d_to_matrix(out[..., ROT6D])
  pos = jnp.einsum("...ij,...bj->...bi", mat, pos)
  return pos.at[..., 2].add(out[..., HEIGHT:HEIGHT + 1])


def integrate_root(vel: jnp.ndarray, xy0: jnp.ndarray, heading0: jnp.ndarray,
                   dt: float = DT) -> tuple[jnp.ndarray, jnp.ndarray]:
  """Root path from heading-frame velocities.

  Args:
    vel: (T, 4) rows of `root_velocities` (only [:2] and [3] are used).
    xy0: (2,) root position of frame 0 (m).
    heading0: () heading of frame 0 (rad).
    dt: frame interval (s).

  Returns:
    (xy (T, 2), heading (T,)): frame t + 1 = frame t moved by row t:
    heading_{t+1} = heading_t + yaw_t dt, xy_{t+1} = xy_t + Rz(heading_t)
    v_t[:2] dt. Headings are not wrapped.
  """
  vel = jnp.asarray(vel, jnp.float32)

  def step(carry, v):
    xy, h = carry
    c, s = jnp.cos(h), jnp.sin(h)
    d = jnp.stack([c * v[0] - s * v[1], s * v[0] + c * v[1]]) * dt
    nxt = (xy + d, h + v[3] * dt)
    return nxt, carry

  init = (jnp.asarray(xy0, jnp.float32), jnp.asarray(heading0, jnp.float32))
  _, (xy, heading) = jax.lax.scan(step, init, vel)
  return xy, heading


def anchor_from_camera(cam_pose0: jnp.ndarray, qpos_local0: jnp.ndarray
                       ) -> tuple[jnp.ndarray, jnp.ndarray]:
  """(xy_0 (2,), heading_0 ()) putting the predicted head on the camera.

  Args:
    cam_pose0: (7,) the first frame's camera (head) pose, xyz + wxyz; all
      zeros for "no camera" (then the origin and heading 0).
    qpos_local0: (76,) the predicted first frame, root at (0, 0, h),
      heading-free (`local_qpos`).
  """
  head = kinematics.head_pose(qpos_local0)
  cam_q = cam_pose0[3:7]
  valid = jnp.linalg.norm(cam_q) > 1e-6
  cam_q = jnp.where(valid, cam_q, jnp.array([1.0, 0.0, 0.0, 0.0]))
  heading = rot.wrap_angle(rot.get_heading(cam_q) - rot.get_heading(head[3:7]))
  c, s = jnp.cos(heading), jnp.sin(heading)
  off = jnp.stack([c * head[0] - s * head[1], s * head[0] + c * head[1]])
  xy = cam_pose0[:2] - off
  return jnp.where(valid, xy, 0.0), jnp.where(valid, heading, 0.0)


def decode(out: jnp.ndarray, cam_pose0: jnp.ndarray,
           dt: float = DT) -> jnp.ndarray:
  """(T, 80) physical outputs + (7,) first camera pose -> qpos (T, 76)."""
  local = local_qpos(out)
  xy0, h0 = anchor_from_camera(cam_pose0, local[0])
  xy, heading = integrate_root(out[:, 76:80], xy0, h0, dt)
  yaw = jnp.stack([jnp.cos(0.5 * heading), jnp.zeros_like(heading),
                   jnp.zeros_like(heading), jnp.sin(0.5 * heading)], -1)
  quat = rot.quat_mul(yaw, local[:, 3:7])
  quat = jnp.where(quat[:, :1] < 0, -quat, quat)
  return jnp.concatenate([xy, local[:, 2:3], quat, local[:, 7:]], -1)


def standardize(x: jnp.ndarray, mean: jnp.ndarray,
                std: jnp.ndarray) -> jnp.ndarray:
  return (x - mean) / std


def fit_stats(features: Sequence[np.ndarray],
              targets: Sequence[np.ndarray]) -> Stats:
  """Per-dimension mean / std (floored at 1e-3) over all frames."""
  f = np.concatenate([np.asarray(x, np.float64) for x in features])
  y = np.concatenate([np.asarray(x, np.float64) for x in targets])
  floor = lambda s: np.maximum(s, 1e-3).astype(np.float32)  # noqa: E731
  return Stats(f.mean(0).astype(np.float32), floor(f.std(0)),
               y.mean(0).astype(np.float32), floor(y.std(0)))
