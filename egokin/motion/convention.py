"""The authors' humanoid frames and egokin's: conversions at the file boundary.

The authors' humanoid (UHC's SMPL MJCF, the one Kin_poly's pickles were made
with) keeps SMPL's rest pose as it is, y-up: its bodies sit at SMPL's y-up
rest positions (the pelvis at `SMPL_PELVIS_YUP`), its hinge axes are SMPL's
rest axes and a body's world rotation is SMPL's global rotation G_i. So the
root quaternion of their qpos is SMPL's (z-up world) global orientation, and
their hinge angles are the z-y-x Euler angles of SMPL's local rotations.

egokin's humanoid rests z-up (FACTS: offsets rotated by R = +90 degrees
about x, `smpl_constants.SMPL_TO_MJ_ROT`). The same pose in the world then
has (`smpl.py` derives the same rule from SMPL parameters):

* world rotations (root quaternion, `head_pose`, `wbquat`) Q_E = Q_A R^T;
* joint-local rotations L_E = R L_A R^T, their hinges re-decomposed z-y-x;
* positions (root, `wbpos`, objects) unchanged;
* poses relative to a body (`obj_head_relative_poses`,
  `obj_root_relative_poses`): p_E = R p_A, Q_E = R Q_A;
* angular velocities in a body's frame (the free joint's, `head_vels`):
  w_E = R w_A; hinge rates map through the two z-y-x Euler Jacobians, and
  `head_vels` / `cam_vels` are recomputed from the converted poses with the
  authors' rule (`observe.camera.head_velocities`).

`take_from_authors` / `take_to_authors` convert one take's dict (every key
the authors' layout and egokin's writer use; other keys are kept as they
are). Euler angles are not unique: a round trip gives the same rotations,
its hinge angles in z-y-x's principal range (y in [-pi/2, pi/2]).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from egokin import rotations as rot
from egokin.model import smpl_constants as C

AUTHORS = "authors"  # SMPL's y-up rest pose (their humanoid, their pickles)
EGOKIN = "egokin"  # egokin's z-up rest pose (egokin's model and memory)
CONVENTIONS = (AUTHORS, EGOKIN)

_R = C.SMPL_TO_MJ_ROT
# Quaternions (wxyz) of R (+90 degrees about x) and of R^T.
_QR = np.array([np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0])
_QR_T = _QR * np.array([1.0, -1.0, -1.0, -1.0])


def check_convention(convention: str) -> str:
  if convention not in CONVENTIONS:
    raise ValueError(f"convention must be one of {CONVENTIONS}, got "
                     f"{convention!r}")
  return convention


# The rotation functions on numpy rows, jitted once per padded size
# (`rotations.on_host`): eager jnp calls recompiled for every take length.
_quat_mul = rot.on_host(rot.quat_mul)
_euler_to_quat = rot.on_host(rot.euler_zyx_to_quat)
_quat_to_euler = rot.on_host(rot.quat_to_euler_zyx)


def _valid(q: np.ndarray) -> np.ndarray:
  """Rows with a non-zero quaternion (a zero one marks an absent input)."""
  return np.linalg.norm(q, axis=-1) > 1e-6


def _quat_right(q: np.ndarray, r: np.ndarray) -> np.ndarray:
  """q * r for (..., 4) q; zero quaternions stay zero."""
  return _quat_mul(q, np.broadcast_to(r, q.shape)) * _valid(q)[..., None]


def _quat_left(r: np.ndarray, q: np.ndarray) -> np.ndarray:
  """r * q for (..., 4) q; zero quaternions stay zero."""
  return _quat_mul(np.broadcast_to(r, q.shape), q) * _valid(q)[..., None]


def _world_quats(q: np.ndarray, to_egokin: bool) -> np.ndarray:
  """World rotations: Q_E = Q_A R^T, Q_A = Q_E R."""
  return _quat_right(q, _QR_T if to_egokin else _QR)


def _relative_poses(p: np.ndarray, to_egokin: bool) -> np.ndarray:
  """(T, 7K) poses in a body's frame: p_E = R p_A, Q_E = R Q_A."""
  x = np.asarray(p, np.float64).reshape(p.shape[0], -1, 7)
  m = _R if to_egokin else _R.T
  pos = x[..., :3] @ m.T
  quat = _quat_left(_QR if to_egokin else _QR_T, x[..., 3:])
  quat = np.where(quat[..., :1] < 0, -quat, quat)
  out = np.concatenate([pos, quat], -1) * _valid(x[..., 3:])[..., None]
  return out.reshape(p.shape)


def _local_quats(q: np.ndarray, to_egokin: bool) -> np.ndarray:
  """Parent-relative rotations: L_E = R L_A R^T (and back)."""
  left, right = (_QR, _QR_T) if to_egokin else (_QR_T, _QR)
  return _quat_right(_quat_left(left, q), right)


def _hinges(angles: np.ndarray, to_egokin: bool) -> np.ndarray:
  """(..., 23, 3) z-y-x hinge angles of L_A -> those of R L_A R^T."""
  return _quat_to_euler(_local_quats(_euler_to_quat(angles), to_egokin))


def euler_rate_jacobian(angles: np.ndarray) -> np.ndarray:
  """(..., 3, 3) J with w_parent = J @ (dz, dy, dx): the angular velocity
  in the parent's frame of three hinges z, y, x (R = Rz Ry Rx) at `angles`
  (..., 3) turning at the given rates."""
  a, b = angles[..., 0], angles[..., 1]
  zero, one = np.zeros_like(a), np.ones_like(a)
  cols = [np.stack([zero, zero, one], -1),
          np.stack([-np.sin(a), np.cos(a), zero], -1),
          np.stack([np.cos(a) * np.cos(b), np.sin(a) * np.cos(b), -np.sin(b)],
                   -1)]
  return np.stack(cols, -1)


def convert_qpos(qpos: np.ndarray, to_egokin: bool = True) -> np.ndarray:
  """(T, 76) qpos from the authors' frames to egokin's (or back)."""
  q = np.asarray(qpos, np.float64)
  hinges = _hinges(q[:, 7:].reshape(-1, C.NUM_BODIES - 1, 3), to_egokin)
  root = _world_quats(q[:, 3:7], to_egokin)
  return np.concatenate([q[:, :3], root, hinges.reshape(len(q), -1)], -1)


def convert_qvel(qvel: np.ndarray, qpos_from: np.ndarray,
                 qpos_to: np.ndarray, to_egokin: bool = True) -> np.ndarray:
  """(T, 75) qvel of the pose `qpos_from` in its frames -> the same motion's
  qvel in the other's (`qpos_to` = `convert_qpos(qpos_from)`): the root's
  linear velocity (world) unchanged, its angular velocity (body frame)
  rotated, each joint's hinge rates through the two Euler Jacobians."""
  v = np.asarray(qvel, np.float64)
  m = _R if to_egokin else _R.T
  n = len(v)
  a_from = np.asarray(qpos_from, np.float64)[:, 7:].reshape(n, -1, 3)
  a_to = np.asarray(qpos_to, np.float64)[:, 7:].reshape(n, -1, 3)
  rates = v[:, 6:].reshape(n, -1, 3)
  w = m @ np.einsum("tjab,tjb->tja", euler_rate_jacobian(a_from), rates)[
      ..., None]
  # pinv: finite (the least-squares rates) in gimbal lock (|y| = pi/2).
  out = np.einsum("tjab,tjb->tja", np.linalg.pinv(euler_rate_jacobian(a_to)),
                  w[..., 0])
  return np.concatenate([v[:, :3], v[:, 3:6] @ m.T, out.reshape(n, -1)], -1)


_WORLD_POSES = ("head_pose", "cam_pose")  # (T, 7) body / camera poses
_RELATIVE_POSES = ("obj_head_relative_poses", "obj_root_relative_poses")
_VELOCITIES = {"head_vels": "head_pose", "cam_vels": "cam_pose"}


def _convert_take(take: Mapping[str, Any], to_egokin: bool) -> dict[str, Any]:
  from egokin.observe import camera  # pylint: disable=import-outside-toplevel
  out = dict(take)
  if "qpos" in take:
    qpos = np.asarray(take["qpos"])
    out["qpos"] = convert_qpos(qpos, to_egokin).astype(qpos.dtype)
    if "qvel" in take:
      qvel = np.asarray(take["qvel"])
      out["qvel"] = convert_qvel(qvel, qpos, out["qpos"],
                                 to_egokin).astype(qvel.dtype)
  for key in _WORLD_POSES:
    if key in take:
      p = np.asarray(take[key])
      quat = _world_quats(np.asarray(p[:, 3:], np.float64), to_egokin)
      out[key] = np.concatenate([p[:, :3], quat], -1).astype(p.dtype)
  for key, pose in _VELOCITIES.items():
    if key in take and pose in out:
      out[key] = camera.head_velocities(out[pose]).astype(
          np.asarray(take[key]).dtype)
  for key in _RELATIVE_POSES:
    if key in take:
      p = np.asarray(take[key])
      out[key] = _relative_poses(p, to_egokin).astype(p.dtype)
  if "wbquat" in take:
    q = np.asarray(take["wbquat"])
    out["wbquat"] = _world_quats(
        q.reshape(len(q), -1, 4).astype(np.float64), to_egokin).reshape(
            q.shape).astype(q.dtype)
  if "bquat" in take:
    q = np.asarray(take["bquat"])
    b = q.reshape(len(q), -1, 4).astype(np.float64)
    conv = np.concatenate([_world_quats(b[:, :1], to_egokin),
                           _local_quats(b[:, 1:], to_egokin)], 1)
    out["bquat"] = conv.reshape(q.shape).astype(q.dtype)
  return out


def take_from_authors(take: Mapping[str, Any]) -> dict[str, Any]:
  """A take dict in the authors' frames -> egokin's (module doc)."""
  return _convert_take(take, True)


def take_to_authors(take: Mapping[str, Any]) -> dict[str, Any]:
  """A take dict in egokin's frames -> the authors' (module doc)."""
  return _convert_take(take, False)
