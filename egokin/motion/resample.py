"""Resampling motion to a new frame rate (default 30 fps, the clip rate).

Output frame k sits at time t_k = k / fps_out, for every t_k up to the input
duration (T - 1) / fps_in, so the output has
floor((T - 1) * fps_out / fps_in) + 1 frames (one frame for T = 1). Each
output frame interpolates the two input frames around t_k:

* translations linearly;
* rotations by slerp (`egokin.rotations.slerp`), shortest path: each SMPL
  joint's axis-angle as a quaternion, the qpos root quaternion as it is;
* qpos hinge angles along the wrapped difference, so that an angle going
  from 3.1 to -3.1 rad passes through pi, not through 0; results are wrapped
  to (-pi, pi].

Output frames that coincide with an input frame (e.g. every 4th frame of
120 fps at 30 fps) copy it. Arrays are host-side numpy float32.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from egokin import rotations as rot
from egokin.io import check_array
from egokin.model import smpl_constants as C
from egokin.motion.clip import bucket_size, pad_frames

# |u - round(u)| below this (in input frames) counts as an input frame time.
_SNAP = 1e-6


def _check_fps(where: str, key: str, fps) -> float:
  try:
    value = float(fps)
  except (TypeError, ValueError):
    raise ValueError(f"{where}: {key} must be a number, got {fps!r}") from None
  if not math.isfinite(value) or value <= 0:
    raise ValueError(f"{where}: {key} must be a positive finite frame rate "
                     f"(Hz), got {fps!r}")
  return value


def num_resampled_frames(num_frames: int, fps_in: float,
                         fps_out: float = 30.0) -> int:
  """Number of output frames t_k = k / fps_out <= (num_frames - 1) / fps_in."""
  fps_in = _check_fps("num_resampled_frames", "fps_in", fps_in)
  fps_out = _check_fps("num_resampled_frames", "fps_out", fps_out)
  if num_frames < 1:
    raise ValueError(f"num_resampled_frames: need at least 1 frame, got "
                     f"{num_frames}")
  return int(math.floor((num_frames - 1) * fps_out / fps_in + _SNAP)) + 1


def interpolation_weights(num_frames: int, fps_in: float,
                          fps_out: float = 30.0
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
  """Input frames and weights of each output frame.

  Args:
    num_frames: T, input frames.
    fps_in: input frame rate (Hz), any positive value (59.94 included).
    fps_out: output frame rate (Hz).

  Returns:
    (i0, i1, alpha), each (T',): output frame k is
    (1 - alpha[k]) * x[i0[k]] + alpha[k] * x[i1[k]], alpha in [0, 1), with
    alpha exactly 0 where t_k falls on an input frame.
  """
  n_out = num_resampled_frames(num_frames, fps_in, fps_out)
  u = np.arange(n_out, dtype=np.float64) * (float(fps_in) / float(fps_out))
  i0 = np.floor(u + _SNAP)
  alpha = u - i0
  alpha[np.abs(alpha) < _SNAP] = 0.0
  alpha = np.clip(alpha, 0.0, 1.0)
  i0 = np.minimum(i0.astype(np.int64), num_frames - 1)
  i1 = np.minimum(i0 + 1, num_frames - 1)
  return i0, i1, alpha


@jax.jit
def _qpos_kernel(q0, q1, alpha):
  """(N, 76) pairs and (N,) fractions -> (N, 76) interpolated qpos."""
  a = alpha[:, None]
  pos = (1.0 - a) * q0[:, :3] + a * q1[:, :3]
  quat = rot.slerp(q0[:, 3:7], q1[:, 3:7], alpha)
  hinge = rot.wrap_angle(q0[:, 7:] + a * rot.wrap_angle(q1[:, 7:] - q0[:, 7:]))
  return jnp.concatenate([pos, quat, hinge], axis=-1)


@jax.jit
def _smpl_kernel(p0, p1, alpha):
  """(N, 72) axis-angle pairs and (N,) fractions -> (N, 72) slerped."""
  q0 = rot.axis_angle_to_quat(p0.reshape(-1, 24, 3))
  q1 = rot.axis_angle_to_quat(p1.reshape(-1, 24, 3))
  q = rot.slerp(q0, q1, alpha[:, None])
  return rot.quat_to_axis_angle(q).reshape(-1, 72)


def _interpolate(kernel, x: np.ndarray, i0, i1, alpha) -> np.ndarray:
  """Runs `kernel` on the frame pairs, padded to a bucket size."""
  n = i0.shape[0]
  size = bucket_size(n)
  args = [pad_frames(v.astype(np.float32), size)
          for v in (x[i0], x[i1], alpha)]
  out = np.array(kernel(*args))[:n]
  exact = alpha == 0.0  # on an input frame: copy it exactly
  out[exact] = x[i0[exact]]
  return out


def resample_qpos(qpos, fps_in: float, fps_out: float = 30.0) -> np.ndarray:
  """Resamples humanoid qpos to `fps_out`.

  Args:
    qpos: (T, 76) root position (m), root quaternion (wxyz), 69 hinge angles
      (rad), at `fps_in`.
    fps_in: input frame rate (Hz), e.g. 120, 59.94, 60, 100, 250.
    fps_out: output frame rate (Hz).

  Returns:
    (T', 76) float32 qpos at t_k = k / fps_out, T' as in
    `num_resampled_frames`; root quaternions unit norm, hinge angles in
    (-pi, pi].

  Raises:
    ValueError: wrong shape, non-finite values, a zero root quaternion or a
      bad frame rate.
  """
  fps_in = _check_fps("resample_qpos", "fps_in", fps_in)
  fps_out = _check_fps("resample_qpos", "fps_out", fps_out)
  qpos = check_array("resample_qpos", "qpos", np.asarray(qpos, np.float64),
                     ("T", C.NQ))
  if qpos.shape[0] < 1:
    raise ValueError("resample_qpos: key 'qpos': no frames")
  i0, i1, alpha = interpolation_weights(qpos.shape[0], fps_in, fps_out)
  norm = np.linalg.norm(qpos[:, 3:7], axis=-1, keepdims=True)
  if np.any(norm < 1e-9):
    frame = int(np.argmax(norm[:, 0] < 1e-9))
    raise ValueError(f"resample_qpos: key 'qpos': zero root quaternion "
                     f"(columns 3:7) at frame {frame}")
  qpos = qpos.copy()
  qpos[:, 3:7] /= norm
  qpos[:, 7:] = np.pi - np.mod(np.pi - qpos[:, 7:], 2 * np.pi)  # (-pi, pi]
  return _interpolate(_qpos_kernel, qpos, i0, i1, alpha).astype(np.float32)


def resample_smpl(pose_aa, trans, fps_in: float, fps_out: float = 30.0
                  ) -> tuple[np.ndarray, np.ndarray]:
  """Resamples SMPL parameters to `fps_out`.

  Args:
    pose_aa: (T, 72) axis-angle per SMPL joint (rad), at `fps_in`.
    trans: (T, 3) translation of the SMPL origin (m).
    fps_in: input frame rate (Hz), e.g. 120, 59.94, 60, 100, 250.
    fps_out: output frame rate (Hz).

  Returns:
    pose_aa (T', 72) and trans (T', 3), float32, at t_k = k / fps_out, T' as
    in `num_resampled_frames`. Each joint rotation is slerped as a
    quaternion; interpolated rotation vectors have angles in [0, pi], frames
    on an input frame copy its rotation vectors.

  Raises:
    ValueError: wrong shapes, different frame counts, non-finite values or a
      bad frame rate.
  """
  fps_in = _check_fps("resample_smpl", "fps_in", fps_in)
  fps_out = _check_fps("resample_smpl", "fps_out", fps_out)
  dims: dict = {}
  pose_aa = check_array("resample_smpl", "pose_aa",
                        np.asarray(pose_aa, np.float64), ("T", 72), dims=dims)
  trans = check_array("resample_smpl", "trans", np.asarray(trans, np.float64),
                      ("T", 3), dims=dims)
  if pose_aa.shape[0] < 1:
    raise ValueError("resample_smpl: key 'pose_aa': no frames")
  i0, i1, alpha = interpolation_weights(pose_aa.shape[0], fps_in, fps_out)
  pose = _interpolate(_smpl_kernel, pose_aa, i0, i1, alpha)
  a = alpha[:, None]
  trans = (1.0 - a) * trans[i0] + a * trans[i1]
  return pose.astype(np.float32), trans.astype(np.float32)
