"""SMPL parameters <-> qpos, checked against an independent SMPL chain."""

import numpy as np
import pytest

from egokin import kinematics
from egokin.model import smpl_constants as C
from egokin.motion import smpl


def _random_smpl(rng, n, scale=1.0):
  return rng.normal(scale=scale, size=(n, 72)), rng.normal(size=(n, 3))


@pytest.mark.parametrize("up_axis", ["y", "z"])
def test_joint_positions_match_smpl_chain(up_axis):
  rng = np.random.default_rng(1)
  pose, trans = _random_smpl(rng, 32, scale=0.6)
  qpos = smpl.smpl_to_qpos(pose.astype(np.float32), trans.astype(np.float32), up_axis)
  pos, _ = kinematics.forward_kinematics(qpos)
  ref = smpl.smpl_joint_positions(pose, trans)  # SMPL order, params' world
  if up_axis == "y":
    ref = ref @ C.SMPL_TO_MJ_ROT.T
  np.testing.assert_allclose(kinematics.to_smpl_order(pos), ref, atol=1e-4)


def test_round_trip_qpos():
  rng = np.random.default_rng(2)
  pose, trans = _random_smpl(rng, 32, scale=0.5)
  qpos = smpl.smpl_to_qpos(pose, trans)
  pose2, trans2 = smpl.qpos_to_smpl(qpos)
  # Axis-angle is not unique: compare the joint positions and qpos instead.
  np.testing.assert_allclose(smpl.smpl_joint_positions(pose2, trans2),
                             smpl.smpl_joint_positions(pose, trans), atol=1e-4)
  np.testing.assert_allclose(trans2, trans, atol=1e-5)
  qpos2 = smpl.smpl_to_qpos(pose2, trans2)
  q1, q2 = np.array(qpos), np.array(qpos2)
  sign = np.sign(np.sum(q1[:, 3:7] * q2[:, 3:7], -1, keepdims=True))
  q2[:, 3:7] *= sign
  np.testing.assert_allclose(q2, q1, atol=1e-4)


def test_zero_pose_is_rest_facing_minus_y():
  qpos = np.asarray(smpl.smpl_to_qpos(np.zeros(72), np.zeros(3)))
  np.testing.assert_allclose(qpos[3:], np.r_[1.0, np.zeros(72)], atol=1e-6)
  # The SMPL origin maps to the pelvis offset, rotated to z-up.
  np.testing.assert_allclose(qpos[:3], C.SMPL_TO_MJ_ROT @ C.SMPL_PELVIS_YUP, atol=1e-6)


def test_bad_shapes():
  with pytest.raises(ValueError, match=r"pose_aa: expected shape \(\.\.\., 72\)"):
    smpl.smpl_to_qpos(np.zeros(69), np.zeros(3))
  with pytest.raises(ValueError, match="up_axis"):
    smpl.smpl_to_qpos(np.zeros(72), np.zeros(3), up_axis="x")
