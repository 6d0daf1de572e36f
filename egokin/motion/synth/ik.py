"""Numpy rotations, forward kinematics and analytic two-bone IK for synthesis.

Everything here is vectorised numpy over a leading time axis (T, ...), so a
10-s clip is solved in a few milliseconds without any jit compile. Conventions
match `egokin.rotations` / MuJoCo: a body with hinges (z, y, x) has the local
rotation ``R = Rz(z) @ Ry(y) @ Rx(x)``; quaternions are wxyz.

Two-bone IK (`two_bone_ik`) solves a 3-hinge joint (hip, shoulder) and a
1-hinge joint (knee about x, elbow about z) of the SMPL chain exactly: the
middle angle from the root-to-end distance (closed form, the SMPL offsets are
not collinear, so the law of cosines carries a phase), then the root rotation
that maps the resulting local root-to-end vector and a pole direction onto the
target ones.
"""

from __future__ import annotations

import numpy as np

from egokin.model import smpl_constants as C

_AXIS = {"x": 0, "y": 1, "z": 2}


# ---------------------------------------------------------------------------
# Rotations.


def rot_axis(axis: str, angle) -> np.ndarray:
  """Rotation matrices (..., 3, 3) by `angle` (...,) rad about a unit axis."""
  a = np.asarray(angle, np.float64)
  c, s = np.cos(a), np.sin(a)
  o, z = np.ones_like(a), np.zeros_like(a)
  if axis == "x":
    rows = [[o, z, z], [z, c, -s], [z, s, c]]
  elif axis == "y":
    rows = [[c, z, s], [z, o, z], [-s, z, c]]
  else:
    rows = [[c, -s, z], [s, c, z], [z, z, o]]
  return np.stack([np.stack(r, -1) for r in rows], -2)


def euler_zyx_to_matrix(angles: np.ndarray) -> np.ndarray:
  """(..., 3) hinge angles (z, y, x) -> (..., 3, 3) = Rz @ Ry @ Rx."""
  return (rot_axis("z", angles[..., 0]) @ rot_axis("y", angles[..., 1])
          @ rot_axis("x", angles[..., 2]))


def matrix_to_euler_zyx(r: np.ndarray) -> np.ndarray:
  """(..., 3, 3) -> (..., 3) angles (z, y, x), y in [-pi/2, pi/2]."""
  y = np.arcsin(np.clip(-r[..., 2, 0], -1.0, 1.0))
  x = np.arctan2(r[..., 2, 1], r[..., 2, 2])
  z = np.arctan2(r[..., 1, 0], r[..., 0, 0])
  return np.stack([z, y, x], -1)


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
  """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions, w >= 0."""
  tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
  d = np.stack([1 + tr, 1 + 2 * m[..., 0, 0] - tr, 1 + 2 * m[..., 1, 1] - tr,
                1 + 2 * m[..., 2, 2] - tr], -1)
  rows = np.stack([
      np.stack([d[..., 0], m[..., 2, 1] - m[..., 1, 2],
                m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1),
      np.stack([m[..., 2, 1] - m[..., 1, 2], d[..., 1],
                m[..., 1, 0] + m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0]], -1),
      np.stack([m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] + m[..., 0, 1],
                d[..., 2], m[..., 1, 2] + m[..., 2, 1]], -1),
      np.stack([m[..., 1, 0] - m[..., 0, 1], m[..., 0, 2] + m[..., 2, 0],
                m[..., 1, 2] + m[..., 2, 1], d[..., 3]], -1),
  ], -2)
  best = np.argmax(d, -1)
  q = np.take_along_axis(rows, best[..., None, None], -2)[..., 0, :]
  q = q / np.linalg.norm(q, axis=-1, keepdims=True)
  return np.where(q[..., :1] < 0, -q, q)


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
  """(..., 4) unit quaternions wxyz -> (..., 3, 3)."""
  w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
  return np.stack([
      np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w),
                2 * (x * z + y * w)], -1),
      np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z),
                2 * (y * z - x * w)], -1),
      np.stack([2 * (x * z - y * w), 2 * (y * z + x * w),
                1 - 2 * (x * x + y * y)], -1),
  ], -2)


def yaw_matrix(yaw) -> np.ndarray:
  """Rotations (..., 3, 3) about world +z; yaw 0 faces -y (the rest pose)."""
  return rot_axis("z", yaw)


def heading_of(direction_xy: np.ndarray) -> np.ndarray:
  """Yaw (...,) that turns the rest facing (0, -1) onto `direction_xy`."""
  return np.arctan2(direction_xy[..., 0], -direction_xy[..., 1])


def forward_of(yaw) -> np.ndarray:
  """(..., 2) unit facing direction of a yaw."""
  yaw = np.asarray(yaw)
  return np.stack([np.sin(yaw), -np.cos(yaw)], -1)


def left_of(yaw) -> np.ndarray:
  """(..., 2) unit left direction (+x at yaw 0)."""
  yaw = np.asarray(yaw)
  return np.stack([np.cos(yaw), np.sin(yaw)], -1)


# ---------------------------------------------------------------------------
# Forward kinematics.


def forward_kinematics(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Numpy FK: qpos (T, 76) -> body positions (T, 24, 3), rotations (T, 24, 3, 3).

  Same result as `egokin.kinematics.forward_kinematics` (MuJoCo body order),
  without a jit compile per clip length.
  """
  qpos = np.asarray(qpos, np.float64)
  local = euler_zyx_to_matrix(qpos[:, 7:].reshape(-1, C.NUM_BODIES - 1, 3))
  t = qpos.shape[0]
  pos = np.zeros((t, C.NUM_BODIES, 3))
  mats = np.zeros((t, C.NUM_BODIES, 3, 3))
  pos[:, 0] = qpos[:, :3]
  q = qpos[:, 3:7] / np.linalg.norm(qpos[:, 3:7], axis=-1, keepdims=True)
  mats[:, 0] = quat_to_matrix(q)
  for i in range(1, C.NUM_BODIES):
    p = C.MJ_PARENTS[i]
    pos[:, i] = pos[:, p] + mats[:, p] @ C.MJ_OFFSETS[i]
    mats[:, i] = mats[:, p] @ local[:, i - 1]
  return pos, mats


# ---------------------------------------------------------------------------
# Two-bone IK.


def _bend_terms(a: np.ndarray, b: np.ndarray, axis: str):
  """|a + R_axis(t) b|^2 = k + 2 r cos(t - phi); returns (k, r, phi)."""
  k_ = _AXIS[axis]
  i, j = (k_ + 1) % 3, (k_ + 2) % 3
  p = a[i] * b[i] + a[j] * b[j]
  q = a[j] * b[i] - a[i] * b[j]
  k = float(a @ a + b @ b + 2 * a[k_] * b[k_])
  return k, float(np.hypot(p, q)), float(np.arctan2(q, p))


def max_reach(a: np.ndarray, b: np.ndarray, axis: str, sign: float,
              min_bend: float) -> float:
  """Root-to-end distance (m) with the middle joint bent by `min_bend` rad."""
  k, r, phi = _bend_terms(a, b, axis)
  return float(np.sqrt(k + 2 * r * np.cos(sign * min_bend - phi)))


def bend_angle(dist: np.ndarray, a: np.ndarray, b: np.ndarray, axis: str,
               sign: float) -> np.ndarray:
  """Middle-joint angle (rad) giving root-to-end distance `dist` (...,) (m).

  `sign` picks the flexion side (+1 knee about x, -1 / +1 left / right elbow
  about z). Distances out of reach are clamped to the reachable range.
  """
  k, r, phi = _bend_terms(a, b, axis)
  c = np.clip((np.asarray(dist) ** 2 - k) / (2 * r), -1.0, 1.0)
  return phi + sign * np.arccos(c)


def _frame(e1: np.ndarray, pole: np.ndarray) -> np.ndarray:
  """Orthonormal frames (..., 3, 3) with columns (e1, pole_perp, e1 x pole)."""
  e1 = e1 / np.linalg.norm(e1, axis=-1, keepdims=True)
  f = pole - np.sum(pole * e1, -1, keepdims=True) * e1
  f = f / np.maximum(np.linalg.norm(f, axis=-1, keepdims=True), 1e-9)
  return np.stack([e1, f, np.cross(e1, f)], -1)


def two_bone_ik(parent_rot: np.ndarray, root_pos: np.ndarray,
                target: np.ndarray, pole_world: np.ndarray, a: np.ndarray,
                b: np.ndarray, axis: str, sign: float, pole_local: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
  """Root-joint rotation and middle angle reaching `target` (vectorised).

  Args:
    parent_rot: (T, 3, 3) world rotation of the root joint's parent body.
    root_pos: (T, 3) world position of the root joint (hip, shoulder).
    target: (T, 3) world target of the end point.
    pole_world: (T, 3) world direction the middle joint should bend towards.
    a: (3,) root -> middle offset in the root body frame.
    b: (3,) middle -> end offset in the middle body frame.
    axis: hinge axis of the middle joint ("x" knee, "z" elbow).
    sign: flexion sign of the middle angle.
    pole_local: (3,) direction in the root body frame that maps to the pole.

  Returns:
    (T, 3, 3) local rotation of the root body, (T,) middle angle (rad).
  """
  d_world = target - root_pos
  theta = bend_angle(np.linalg.norm(d_world, axis=-1), a, b, axis, sign)
  v_local = a + np.einsum("tij,j->ti", rot_axis(axis, theta), b)
  d_par = np.einsum("tji,tj->ti", parent_rot, d_world)
  pole_par = np.einsum("tji,tj->ti", parent_rot, pole_world)
  src = _frame(v_local, np.broadcast_to(pole_local, v_local.shape))
  dst = _frame(d_par, pole_par)
  return dst @ np.swapaxes(src, -1, -2), theta


def _leg(side: str):
  hip, knee, ankle, toe = (C.MJ_NAMES.index(f"{side}_{n}")
                           for n in ("Hip", "Knee", "Ankle", "Toe"))
  return hip, knee, ankle, toe


KNEE_MIN_BEND = np.radians(3.0)


def leg_reach(side: str) -> float:
  """Largest hip-to-ankle distance (m) the IK uses (knee bent >= 3 deg)."""
  _, knee, ankle, _ = _leg(side)
  return max_reach(C.MJ_OFFSETS[knee], C.MJ_OFFSETS[ankle], "x", 1.0,
                   KNEE_MIN_BEND)


def solve_leg(side: str, pelvis_pos: np.ndarray, pelvis_rot: np.ndarray,
              ankle_pos: np.ndarray, foot_rot: np.ndarray,
              toe_angle: np.ndarray) -> np.ndarray:
  """Hinge angles of one leg putting the ankle body at a world pose.

  Args:
    side: "L" or "R".
    pelvis_pos: (T, 3) pelvis position (m).
    pelvis_rot: (T, 3, 3) pelvis rotation.
    ankle_pos: (T, 3) world ankle-joint target (m).
    foot_rot: (T, 3, 3) world rotation of the ankle body.
    toe_angle: (T,) toe hinge x angle (rad).

  Returns:
    (T, 4, 3) (z, y, x) angles of the hip, knee, ankle and toe bodies.
  """
  hip, knee, ankle, _ = _leg(side)
  hip_pos = pelvis_pos + np.einsum("tij,j->ti", pelvis_rot, C.MJ_OFFSETS[hip])
  fwd = foot_rot[:, :, 1] * -1.0  # the foot's forward axis (-y of its frame)
  # Out-of-reach targets (swing feet) move towards the hip, knee bent 3 deg.
  d = ankle_pos - hip_pos
  n = np.linalg.norm(d, axis=-1, keepdims=True)
  ankle_pos = hip_pos + d * np.minimum(1.0, leg_reach(side) / n)
  r_hip, theta = two_bone_ik(
      pelvis_rot, hip_pos, ankle_pos, fwd, C.MJ_OFFSETS[knee],
      C.MJ_OFFSETS[ankle], "x", 1.0, np.array([0.0, -1.0, 0.0]))
  r_knee_world = pelvis_rot @ r_hip @ rot_axis("x", theta)
  r_ankle = np.swapaxes(r_knee_world, -1, -2) @ foot_rot
  out = np.zeros((pelvis_pos.shape[0], 4, 3))
  out[:, 0] = matrix_to_euler_zyx(r_hip)
  out[:, 1, 2] = theta
  out[:, 2] = matrix_to_euler_zyx(r_ankle)
  out[:, 3, 2] = toe_angle
  return out


def arm_chain(side: str):
  """Ids (thorax, shoulder, elbow, wrist, hand) and the elbow flexion sign."""
  ids = tuple(C.MJ_NAMES.index(f"{side}_{n}")
              for n in ("Thorax", "Shoulder", "Elbow", "Wrist", "Hand"))
  return ids, (-1.0 if side == "L" else 1.0)


def solve_arm(side: str, thorax_rot: np.ndarray, shoulder_pos: np.ndarray,
              target: np.ndarray, pole_world: np.ndarray,
              end_offset: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """Shoulder (z, y, x) angles (T, 3) and elbow z angle (T,) for a reach.

  The end point is `end_offset` (3,) in the elbow frame (wrist and hand
  angles stay zero), e.g. the tip of the hand capsule.
  """
  (_, _, elbow, _, _), sign = arm_chain(side)
  r, theta = two_bone_ik(thorax_rot, shoulder_pos, target, pole_world,
                         C.MJ_OFFSETS[elbow], end_offset, "z", sign,
                         np.array([0.0, 1.0, 0.0]))
  return matrix_to_euler_zyx(r), theta
