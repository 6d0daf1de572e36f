"""SMPL parameters <-> humanoid qpos, for the mean shape, in pure jnp.

SMPL: `pose_aa` (..., 72) axis-angle per joint in SMPL joint order, each in its
parent's y-up local frame (joint 0 is the global orientation), and `trans`
(..., 3), the translation of the SMPL model origin. With mean shape the pelvis
joint sits at `SMPL_PELVIS_YUP` from that origin.

The world of the SMPL parameters is either SMPL's own y-up frame
(`up_axis="y"`, the default) or a z-up world (`up_axis="z"`, as AMASS stores
it). With A the world-to-MuJoCo rotation (R for y-up, I for z-up) and R the
y-up-to-z-up rotation of the rest offsets, each MuJoCo body's world rotation
is Q_i = A G_i R^T, so joint-local rotations become R R_i R^T and the root
Q_0 = A G_0 R^T. No SMPL model file is needed: only the mean-shape offsets.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from egokin import rotations as rot
from egokin.model import smpl_constants as C

_R = C.SMPL_TO_MJ_ROT


def _world_rot(up_axis: str) -> np.ndarray:
  if up_axis == "y":
    return _R
  if up_axis == "z":
    return np.eye(3)
  raise ValueError(f"up_axis must be 'y' or 'z', got {up_axis!r}")


@functools.partial(jax.jit, static_argnames="up_axis")
def smpl_to_qpos(pose_aa, trans, up_axis: str = "y") -> jnp.ndarray:
  """SMPL (..., 72) axis-angle and (..., 3) trans -> qpos (..., 76).

  Hinge angles are the z-y-x Euler decomposition of each joint's rotation in
  the MuJoCo frame (exact; joint ranges are not enforced here).
  """
  pose_aa = jnp.asarray(pose_aa)
  trans = jnp.asarray(trans)
  if pose_aa.shape[-1] != 72:
    raise ValueError(f"pose_aa: expected shape (..., 72), got {pose_aa.shape}")
  if trans.shape[-1] != 3:
    raise ValueError(f"trans: expected shape (..., 3), got {trans.shape}")
  a = jnp.asarray(_world_rot(up_axis), pose_aa.dtype)
  r = jnp.asarray(_R, pose_aa.dtype)
  mats = rot.axis_angle_to_matrix(pose_aa.reshape(pose_aa.shape[:-1] + (24, 3)))
  root = a @ mats[..., 0, :, :] @ r.T
  local = r @ mats[..., 1:, :, :] @ r.T  # (..., 23, 3, 3), SMPL order
  local = local[..., C.MJ_TO_SMPL[1:] - 1, :, :]  # MuJoCo order
  angles = rot.quat_to_euler_zyx(rot.matrix_to_quat(local))
  pelvis = jnp.einsum("ij,...j->...i", a,
                      trans + jnp.asarray(C.SMPL_PELVIS_YUP, trans.dtype))
  root_q = rot.matrix_to_quat(root)
  return jnp.concatenate(
      [pelvis, root_q, angles.reshape(angles.shape[:-2] + (69,))], axis=-1)


@functools.partial(jax.jit, static_argnames="up_axis")
def qpos_to_smpl(qpos, up_axis: str = "y") -> tuple[jnp.ndarray, jnp.ndarray]:
  """qpos (..., 76) -> SMPL `pose_aa` (..., 72) and `trans` (..., 3)."""
  qpos = jnp.asarray(qpos)
  if qpos.shape[-1] != C.NQ:
    raise ValueError(f"qpos: expected shape (..., 76), got {qpos.shape}")
  a = jnp.asarray(_world_rot(up_axis), qpos.dtype)
  r = jnp.asarray(_R, qpos.dtype)
  angles = qpos[..., 7:].reshape(qpos.shape[:-1] + (23, 3))
  local = rot.quat_to_matrix(rot.euler_zyx_to_quat(angles))  # MuJoCo order
  local = local[..., C.SMPL_TO_MJ[1:] - 1, :, :]  # SMPL order
  smpl_local = r.T @ local @ r
  g0 = a.T @ rot.quat_to_matrix(rot.quat_normalize(qpos[..., 3:7])) @ r
  mats = jnp.concatenate([g0[..., None, :, :], smpl_local], axis=-3)
  pose_aa = rot.matrix_to_axis_angle(mats).reshape(qpos.shape[:-1] + (72,))
  trans = jnp.einsum("ji,...j->...i", a, qpos[..., :3]) - jnp.asarray(
      C.SMPL_PELVIS_YUP, qpos.dtype)
  return pose_aa, trans


def smpl_joint_positions(pose_aa, trans) -> np.ndarray:
  """Mean-shape SMPL joint positions (..., 24, 3) in the parameters' world.

  A plain numpy reimplementation of SMPL's kinematic chain (G_i = G_p R_i,
  J_i = J_p + G_p offset_i), independent of the MuJoCo humanoid; used as the
  reference in tests and by the AMASS importer's checks.
  """
  from scipy.spatial.transform import Rotation  # optional dependency
  pose = np.asarray(pose_aa, np.float64)
  batch = pose.shape[:-1]
  mats = Rotation.from_rotvec(pose.reshape(-1, 3)).as_matrix().reshape(
      batch + (24, 3, 3))
  g = [mats[..., 0, :, :]]
  j = [np.asarray(trans, np.float64) + C.SMPL_PELVIS_YUP]
  for i in range(1, 24):
    p = C.SMPL_PARENTS[i]
    j.append(j[p] + np.einsum("...ij,j->...i", g[p], C.SMPL_OFFSETS_YUP[i]))
    g.append(g[p] @ mats[..., i, :, :])
  return np.stack(j, axis=-2)
