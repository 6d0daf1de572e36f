"""egokin.evaluation: Table-1 metrics of one take, against hand-made cases.

Penetration and touches are checked against geometry computed independently of
the contact loop (MuJoCo's geom positions / `mj_geomDistance`); body poses
against `egokin.kinematics.forward_kinematics`. Hand-made takes have 5 frames,
so the metric functions compile once for the whole file.
"""

import mujoco
import numpy as np
import pytest

from egokin import evaluation, kinematics
from egokin.model import build_scene
from egokin.model import objects as objs
from egokin.model import smpl_constants as C

T = 5
CHAIR = np.array([0.0, 0.03, 0.0, 1.0, 0.0, 0.0, 0.0])  # seat under the thighs


def _joint(body: str, axis: str) -> int:
  return 7 + 3 * (C.MJ_NAMES.index(body) - 1) + "zyx".index(axis)


def _take(qpos, action=None, obj_pose=None, head=None):
  """A take dict of the authors' layout (egokin.dataset keys)."""
  qpos = np.asarray(qpos, np.float64)
  one_hot = np.zeros((len(qpos), 4))
  cls = -1
  if action is not None:
    one_hot[:, C.ACTIONS.index(action)] = 1.0
    cls = next(o.class_id for o in objs.OBJECTS.values() if o.action == action)
  if head is None:
    pos, quat = evaluation.body_poses(qpos)
    head = np.concatenate([pos[:, C.HEAD_ID], quat[:, C.HEAD_ID]], -1)
  return {"qpos": qpos, "head_pose": head, "action_one_hot": one_hot,
          "obj_class": cls,
          "obj_pose_gt": np.zeros((len(qpos), 7)) if obj_pose is None
          else np.asarray(obj_pose, np.float64)}


def _still(q):
  return np.tile(np.asarray(q, np.float64), (T, 1))


def _sitting_pose():
  """Thighs horizontal (hip x -90 deg), shanks down (knee x +90 deg)."""
  q = kinematics.rest_qpos().astype(np.float64)
  for side in "LR":
    q[_joint(f"{side}_Hip", "x")] = -np.pi / 2
    q[_joint(f"{side}_Knee", "x")] = np.pi / 2
  q[2] = 0.6
  return q


def _seat_gap(q) -> float:
  """Smallest distance (m) from the pelvis / hip / torso geoms to the seat."""
  scene = build_scene(["chair"], {"chair": CHAIR})
  m, d = scene.model, mujoco.MjData(scene.model)
  d.qpos[:76] = q
  mujoco.mj_forward(m, d)
  seat = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "chair_seat")
  mask = evaluation._body_geom_mask(m, scene.ids, evaluation.SIT_BODIES)
  return min(mujoco.mj_geomDistance(m, d, int(g), seat, 1.0, np.zeros(6))
             for g in np.flatnonzero(mask))


def test_identical_prediction_gives_zero_errors():
  q = _still(kinematics.rest_qpos())
  q[:, 1] -= 0.03 * np.arange(T)  # walking forward, feet on the floor
  take = _take(q)
  row = evaluation.evaluate_take(q, take)
  for k in ("root_error", "cam_error", "mpjpe", "global_mpjpe",
            "accel_error", "penetration"):
    assert row[k] == pytest.approx(0.0, abs=1e-4), k
  assert row["foot_skating"] == pytest.approx(row["foot_skating_gt"])
  assert row["foot_skating"] > 0  # the feet slide 3 cm a frame on the floor
  assert row["success"] is None and row["action"] is None
  assert row["frames"] == T and row["fell"] is None and row["resets"] == 0
  # Locomotion, simulated: a success unless the humanoid fell or was reset.
  assert evaluation.evaluate_take(q, take, fell=False)["success"] is True
  assert evaluation.evaluate_take(q, take, fell=True)["success"] is False
  assert evaluation.evaluate_take(q, take, resets=2)["success"] is False


def test_offset_prediction_errors():
  q = _still(kinematics.rest_qpos())
  pred = q.copy()
  pred[:, 0] += 0.1  # the whole body 10 cm to the side
  row = evaluation.evaluate_take(pred, _take(q))
  assert row["root_error"] == pytest.approx(0.1, abs=1e-5)
  assert row["cam_error"] == pytest.approx(0.1, abs=1e-5)
  assert row["mpjpe"] == pytest.approx(0.0, abs=1e-3)  # pelvis-relative
  assert row["global_mpjpe"] == pytest.approx(100.0, abs=1e-3)


def test_sunk_two_cm_gives_expected_penetration():
  sink = 0.02
  rest = kinematics.rest_qpos().astype(np.float64)
  # Independent geometry: the lowest point of each sole capsule end at rest.
  scene = build_scene()
  m, d = scene.model, mujoco.MjData(scene.model)
  d.qpos[:76] = rest
  mujoco.mj_forward(m, d)
  expected = 0.0
  for g in range(m.ngeom):
    name = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or ""
    if "_sole" not in name:
      continue
    r, half = m.geom_size[g, 0], m.geom_size[g, 1]
    axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
    for end in (-1, 1):  # capsule-plane: one contact per end cap
      low = d.geom_xpos[g, 2] + end * half * axis[2] - r
      expected += max(0.0, sink - low - 0.005)
  pred = _still(rest)
  pred[:, 2] -= sink
  row = evaluation.evaluate_take(pred, _take(_still(rest)))
  assert expected > 0.2  # 16 contacts of ~15 mm beyond the tolerance
  assert row["penetration"] == pytest.approx(expected * 1000.0, rel=1e-4)
  assert row["root_error"] == pytest.approx(sink, abs=1e-6)


def test_sitting_on_the_chair_succeeds():
  q = _sitting_pose()
  q[2] -= _seat_gap(q) + 0.002  # 2 mm into the seat
  # mj_geomDistance of capsule-box converges to ~2 micrometres.
  assert _seat_gap(q) == pytest.approx(-0.002, abs=1e-5)
  qs, chair = _still(q), np.tile(CHAIR, (T, 1))
  take = _take(qs, "sit", chair)
  row = evaluation.evaluate_take(qs, take, chair, fell=False)
  assert row["success"] is True and row["object"] == "chair"
  assert row["signals"]["touch_frames"] == T
  # A fall or a fail-safe reset fails it.
  assert evaluation.evaluate_take(qs, take, fell=True)["success"] is False
  assert evaluation.evaluate_take(qs, take, resets=1)["success"] is False


def test_hovering_above_the_chair_fails():
  q = _sitting_pose()
  q[2] -= _seat_gap(q) - 0.03  # 3 cm above the seat
  qs, chair = _still(q), np.tile(CHAIR, (T, 1))
  row = evaluation.evaluate_take(qs, _take(qs, "sit", chair), chair)
  assert row["success"] is False and row["signals"]["touch_frames"] == 0


def test_touch_distance_counts_near_contacts():
  q = _sitting_pose()
  q[2] -= _seat_gap(q) - 0.003  # 3 mm above the seat
  qs, chair = _still(q), np.tile(CHAIR, (T, 1))
  take = _take(qs, "sit", chair)
  assert evaluation.evaluate_take(qs, take)["success"] is True  # 5 mm
  strict = evaluation.EvalConfig(touch_distance=0.0)
  assert evaluation.evaluate_take(qs, take, config=strict)["success"] is False


def test_push_needs_the_box_trajectory():
  q = _still(kinematics.rest_qpos())
  box = np.tile([1.6, -1.4, 0.84, 1.0, 0.0, 0.0, 0.0], (T, 1))
  moved = box.copy()
  moved[:, 0] += np.linspace(0.0, 0.15, T)
  take = _take(q, "push", moved)
  assert evaluation.evaluate_take(q, take, moved)["success"] is True
  row = evaluation.evaluate_take(q, take, box)
  assert row["success"] is False
  assert row["signals"]["box_displacement"] == pytest.approx(0.0)
  assert evaluation.evaluate_take(q, take)["success"] is None
  # Without a box trajectory a fall or a reset still fails the take.
  assert evaluation.evaluate_take(q, take, fell=True)["success"] is False
  assert evaluation.evaluate_take(q, take, resets=2)["success"] is False


def test_avoid_head_error_and_obstacle_contact():
  q = _still(kinematics.rest_qpos())
  far = np.tile([0.0, -2.5, 0.0, 1.0, 0.0, 0.0, 0.0], (T, 1))
  take = _take(q, "avoid", far)
  assert evaluation.evaluate_take(q, take, far)["success"] is True
  off = q.copy()
  off[-1, 0] += 0.6  # the last head 0.6 m away from the truth
  row = evaluation.evaluate_take(off, take, far)
  assert row["success"] is False
  assert row["signals"]["final_head_error"] == pytest.approx(0.6, abs=1e-6)
  near = np.tile([0.0, -0.3, 0.0, 1.0, 0.0, 0.0, 0.0], (T, 1))  # in the legs
  row = evaluation.evaluate_take(q, take, near)
  assert row["success"] is False and row["signals"]["touch_frames"] == T
  # Raised beside the rest pose's left hand (x 0.77 m, 1.38 m up): only the
  # arm is inside it, which the authors' rule (legs and trunk) lets pass.
  by_hand = np.tile([0.9, 0.08, 1.0, 1.0, 0.0, 0.0, 0.0], (T, 1))
  row = evaluation.evaluate_take(q, take, by_hand)
  assert row["penetration"] > 0.0  # the hand is in the obstacle
  assert row["success"] is True and row["signals"]["touch_frames"] == 0


def test_step_needs_foot_contact_and_a_rise():
  rest = kinematics.rest_qpos().astype(np.float64)
  top = 2 * objs.PLATFORM_HALF[2]
  q = _still(rest)
  q[:, 2] += np.linspace(0.0, top, T)  # rises onto the platform's top
  platform = np.tile([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], (T, 1))
  take = _take(q, "step", platform)
  row = evaluation.evaluate_take(q, take, platform)
  assert row["success"] is True
  assert row["signals"]["pelvis_rise"] == pytest.approx(top, abs=1e-6)
  away = platform.copy()
  away[:, 0] = 3.0  # the platform elsewhere: no foot touches it
  assert evaluation.evaluate_take(q, take, away)["success"] is False


def test_body_poses_match_forward_kinematics():
  """MuJoCo's xpos / xquat against the synthesizer's numpy FK (the twin of
  egokin.kinematics, no jit compile)."""
  from egokin.motion.synth import ik
  rng = np.random.default_rng(0)
  q = np.tile(kinematics.rest_qpos().astype(np.float64), (3, 1))
  q[:, 7:] = rng.uniform(-0.5, 0.5, (3, 69))
  quat = rng.normal(size=(3, 4))
  q[:, 3:7] = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
  pos, rot = evaluation.body_poses(q)
  ref_pos, ref_mat = ik.forward_kinematics(q)
  np.testing.assert_allclose(pos, ref_pos, atol=1e-6)
  mat = np.zeros((3, 24, 9))
  for t in range(3):
    for b in range(24):
      mujoco.mju_quat2Mat(mat[t, b], rot[t, b])
  np.testing.assert_allclose(mat.reshape(3, 24, 3, 3), ref_mat, atol=1e-6)


def test_bad_input_names_the_key():
  q = _still(kinematics.rest_qpos())
  with pytest.raises(ValueError, match="'qpos'.*expected shape"):
    evaluation.evaluate_take(q[:-1], _take(q))
  with pytest.raises(ValueError, match="'head_pose'"):
    evaluation.evaluate_take(q, {"qpos": q})
  chair = np.tile(CHAIR, (T, 1))
  with pytest.raises(ValueError, match="'obj_pose'"):
    evaluation.evaluate_take(q, _take(q, "sit", chair), chair[:, :6])


def test_summarize():
  rows = [
      {"mpjpe": 10.0, "penetration": 1.0, "action": "sit", "success": True},
      {"mpjpe": 20.0, "penetration": 3.0, "action": "sit", "success": False},
      {"mpjpe": 30.0, "penetration": 2.0, "action": "push", "success": None},
      {"mpjpe": 60.0, "penetration": 0.0, "action": None, "success": None},
      {"mpjpe": 40.0, "penetration": 0.0, "action": "step", "success": True,
       "fell": False},
      {"mpjpe": 50.0, "penetration": 0.0, "action": None, "success": True,
       "fell": False},
      {"take": "broken", "error": "FloatingPointError: ..."},
  ]
  rows[1]["fell"] = True
  s = evaluation.summarize(rows[:-1])
  assert s["takes"] == 6 and s["mpjpe"] == pytest.approx(35.0)
  assert s["penetration"] == pytest.approx(1.0)
  assert s["root_error"] is None  # no row has it
  assert s["interaction_takes"] == 4 and s["falls"] == 1
  assert s["success_rate"] == pytest.approx(3 / 4)  # locomotion counts
  expected = {
      "sit": {"takes": 2, "success_rate": 0.5},
      "push": {"takes": 1, "success_rate": None},
      "step": {"takes": 1, "success_rate": 1.0},
      "locomotion": {"takes": 2, "success_rate": 1.0}}
  assert s["per_class"] == expected
  # An error row (no "action") is in no class.
  assert evaluation.summarize(rows)["per_class"] == expected
