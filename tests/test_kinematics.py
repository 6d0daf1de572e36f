"""Forward kinematics in jnp against C MuJoCo's mj_kinematics."""

import jax
import mujoco
import numpy as np

from egokin import kinematics
from egokin.model import smpl_constants as C


def _random_qpos(rng, n):
  q = np.zeros((n, 76))
  q[:, :3] = rng.normal(size=(n, 3))
  quat = rng.normal(size=(n, 4))
  q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
  q[:, 7:] = rng.uniform(-np.pi, np.pi, size=(n, 69))
  return q


def _sign_align(a, b):
  s = np.sign(np.sum(a * b, -1, keepdims=True))
  return a * s


def test_fk_matches_mujoco(humanoid_scene):
  m = humanoid_scene.model
  d = mujoco.MjData(m)
  rng = np.random.default_rng(0)
  qpos = _random_qpos(rng, 64)
  ref_pos, ref_quat = [], []
  for q in qpos:
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    ref_pos.append(d.xpos[1:25].copy())
    ref_quat.append(d.xquat[1:25].copy())
  pos, quat = jax.jit(kinematics.forward_kinematics)(qpos.astype(np.float32))
  np.testing.assert_allclose(pos, np.array(ref_pos), atol=2e-5)  # float32
  np.testing.assert_allclose(_sign_align(np.asarray(quat), np.array(ref_quat)),
                             np.array(ref_quat), atol=2e-5)


def test_smpl_order_roundtrip():
  x = np.arange(24 * 3).reshape(24, 3)
  smpl = np.asarray(kinematics.to_smpl_order(x))
  # Row k of the SMPL-ordered array belongs to SMPL joint k.
  for k, name in enumerate(C.SMPL_NAMES):
    np.testing.assert_array_equal(smpl[k], x[C.MJ_NAMES.index(name)])
  np.testing.assert_array_equal(kinematics.to_mj_order(smpl), x)


def test_head_pose_shape_batched():
  q = np.tile(kinematics.rest_qpos(), (2, 3, 1))
  hp = kinematics.head_pose(q)
  assert hp.shape == (2, 3, 7)
  np.testing.assert_allclose(hp[0, 0, :3], C.REST_POSITIONS[C.HEAD_ID] + q[0, 0, :3], atol=1e-6)
