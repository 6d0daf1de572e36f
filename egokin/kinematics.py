"""Forward kinematics of the humanoid in pure jax.numpy.

`forward_kinematics(qpos)` maps qpos (..., 76) to the world positions and
orientations of the 24 bodies, the same quantities as MuJoCo's `xpos` and
`xquat` of `mj_kinematics`, without a MuJoCo model: the skeleton comes from
`smpl_constants`. Batched over any leading shape; jit / vmap / grad safe.

Bodies come out in MuJoCo order (`MJ_NAMES`); `to_smpl_order` reorders any
(..., 24, k) array to SMPL order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from egokin import rotations as rot
from egokin.model import smpl_constants as C


def joint_angles(qpos: jnp.ndarray) -> jnp.ndarray:
  """(..., 76) -> (..., 23, 3) hinge angles (z, y, x) per non-root body."""
  return qpos[..., 7:].reshape(qpos.shape[:-1] + (C.NUM_BODIES - 1, 3))


def local_rotations(qpos: jnp.ndarray) -> jnp.ndarray:
  """(..., 76) -> (..., 24, 4): each body's rotation relative to its parent.

  Body 0 holds the root orientation (world frame).
  """
  local = rot.euler_zyx_to_quat(joint_angles(qpos))
  return jnp.concatenate([qpos[..., None, 3:7], local], axis=-2)


@jax.jit
def forward_kinematics(qpos: jnp.ndarray,
                       offsets: np.ndarray | jnp.ndarray = C.MJ_OFFSETS,
                       ) -> tuple[jnp.ndarray, jnp.ndarray]:
  """World body positions (..., 24, 3) and quaternions (..., 24, 4), MuJoCo order.

  Args:
    qpos: (..., 76) root position, root quaternion (wxyz), 69 hinge angles.
    offsets: (24, 3) child-minus-parent rest offsets (z-up), MuJoCo order.
  """
  offsets = jnp.asarray(offsets, dtype=qpos.dtype)
  local = local_rotations(qpos)
  pos = [qpos[..., 0:3]]
  quat = [rot.quat_normalize(local[..., 0, :])]
  for i in range(1, C.NUM_BODIES):
    p = int(C.MJ_PARENTS[i])
    pos.append(pos[p] + rot.quat_rotate(quat[p], offsets[i]))
    quat.append(rot.quat_mul(quat[p], local[..., i, :]))
  return jnp.stack(pos, axis=-2), jnp.stack(quat, axis=-2)


def to_smpl_order(x: jnp.ndarray) -> jnp.ndarray:
  """(..., 24, k) in MuJoCo body order -> SMPL joint order."""
  return x[..., C.SMPL_TO_MJ, :]


def to_mj_order(x: jnp.ndarray) -> jnp.ndarray:
  """(..., 24, k) in SMPL joint order -> MuJoCo body order."""
  return x[..., C.MJ_TO_SMPL, :]


def head_pose(qpos: jnp.ndarray) -> jnp.ndarray:
  """(..., 76) -> (..., 7) head body position and quaternion (wxyz)."""
  pos, quat = forward_kinematics(qpos)
  return jnp.concatenate([pos[..., C.HEAD_ID, :], quat[..., C.HEAD_ID, :]], -1)


def rest_qpos(root_pos=(0.0, 0.0, C.STANDING_ROOT_HEIGHT)) -> np.ndarray:
  """qpos (76,) of the upright rest (T-) pose, feet on the floor."""
  q = np.zeros(C.NQ, dtype=np.float32)
  q[:3] = root_pos
  q[3] = 1.0
  return q
