"""Tests of egokin.metrics and `egokin metrics`: each metric against hand-computed values."""

import json
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from egokin import cli
from egokin import metrics

# jax computes in float32: inputs of ~1 m round to ~6e-8 m = 6e-5 mm, so values in mm
# get an absolute tolerance of 1e-4 (0.1 micrometre); 1e-5 relative covers the sums.
RTOL = 1e-5
ATOL = 1e-4

_ID_QUAT = np.array([1.0, 0.0, 0.0, 0.0])
_C45 = math.cos(math.pi / 4)
_YAW90 = np.array([_C45, 0.0, 0.0, _C45])  # +90 degrees about z, wxyz


def _pose(pos, quat=_ID_QUAT):
  return np.concatenate([np.asarray(pos, float), np.asarray(quat, float)])


def _close(actual, expected):
  np.testing.assert_allclose(np.asarray(actual), expected, rtol=RTOL, atol=ATOL)


def _skeleton(t=5, pelvis_height=0.9):
  """(t, 24, 3) static, distinct joints: pelvis at `pelvis_height`, toes on z = 0."""
  base = np.stack([0.01 * np.arange(24), 0.02 * np.arange(24), np.linspace(0.1, 1.7, 24)], -1)
  base[metrics.PELVIS, 2] = pelvis_height
  base[list(metrics.TOES), 2] = 0.0
  return np.repeat(base[None], t, axis=0)


# ----------------------------------------------------------------------------- pose errors


def test_pose_to_transform_yaw90():
  tr = np.asarray(metrics.pose_to_transform(np.array([_pose([1.0, 2.0, 3.0], _YAW90)])))
  # Rz(90) maps x -> y, y -> -x.
  expected = np.array([[0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]], float)
  _close(tr[0], expected)


def test_pose_to_transform_matches_scipy():
  rotation = pytest.importorskip("scipy.spatial.transform").Rotation
  rng = np.random.default_rng(0)
  quat = rng.normal(size=(5, 4))  # non-unit on purpose: normalised by both
  pose = np.concatenate([rng.normal(size=(5, 3)), quat], axis=-1)
  tr = np.asarray(metrics.pose_to_transform(pose))
  rot = rotation.from_quat(quat, scalar_first=True).as_matrix()
  np.testing.assert_allclose(tr[:, :3, :3], rot, atol=1e-6)
  np.testing.assert_allclose(tr[:, :3, 3], pose[:, :3], atol=1e-6)
  np.testing.assert_allclose(tr[:, 3], np.tile([0, 0, 0, 1.0], (5, 1)))


def test_root_error_pure_translation():
  # T_pred T_gt^-1 = [[I, (0.1, 0, 0)], [0, 1]]; I minus it has one entry -0.1 -> 0.1.
  gt = np.array([_pose([0, 0, 0.9])] * 2)
  pred = gt.copy()
  pred[0, 0] += 0.1  # frame 0: 0.1; frame 1: 0 -> mean 0.05
  _close(metrics.root_error(pred, gt), 0.05)
  pred[1, 0] += 0.1
  _close(metrics.root_error(pred, gt), 0.1)


def test_root_error_rotations():
  gt = np.array([_pose([0, 0, 0])])
  # I - Rz(90) = [[1, 1, 0], [-1, 1, 0], [0, 0, 0]] (4x4 padded with 0): sqrt(4) = 2.
  _close(metrics.root_error(np.array([_pose([0, 0, 0], _YAW90)]), gt), 2.0)
  # I - Rz(180) = diag(2, 2, 0, 0): sqrt(8).
  _close(metrics.root_error(np.array([_pose([0, 0, 0], [0, 0, 0, 1])]), gt), math.sqrt(8))
  # A non-unit quaternion is normalised: (2, 0, 0, 0) is the identity.
  _close(metrics.root_error(np.array([_pose([0, 0, 0], [2, 0, 0, 0])]), gt), 0.0)


def test_root_error_uses_the_inverse_of_gt():
  # gt at p = (1, 0, 0), yawed 90; pred 0.1 m above it, same yaw: rel = [I, (0, 0, 0.1)] -> 0.1.
  gt = np.array([_pose([1, 0, 0], _YAW90)])
  _close(metrics.root_error(np.array([_pose([1, 0, 0.1], _YAW90)]), gt), 0.1)
  # gt at (1, 0, 0) unrotated; pred at (1, 0, 0) yawed 90:
  # rel = [Rz, p_pred - Rz p_gt] = [Rz, (1, 0, 0) - (0, 1, 0)] = [Rz, (1, -1, 0)];
  # ||I - rel||^2 = 4 (rotation block) + 1 + 1 (translation) = 6.
  gt = np.array([_pose([1, 0, 0])])
  _close(metrics.root_error(np.array([_pose([1, 0, 0], _YAW90)]), gt), math.sqrt(6))


def test_cam_error_is_root_error_of_heads():
  gt = np.array([_pose([0, 0, 1.6])] * 3)
  pred = gt + np.array([0.0, 0.0, 0.1, 0, 0, 0, 0])
  _close(metrics.cam_error(pred, gt), 0.1)


# ----------------------------------------------------------------------- joint positions


def test_mpjpe_one_joint_offset():
  gt = _skeleton(t=4)
  pred = gt.copy()
  pred[:, 5, 0] += 0.010  # R_Knee 10 mm off in every frame: 10 mm on 1 of 24 joints
  _close(metrics.mpjpe(pred, gt), 10.0 / 24)
  _close(metrics.global_mpjpe(pred, gt), 10.0 / 24)


def test_mpjpe_pelvis_offset_moves_the_other_23_joints():
  gt = _skeleton(t=4)
  pred = gt.copy()
  pred[:, 0, 1] += 0.010  # pelvis 10 mm off: relative to it, the other 23 joints are off
  _close(metrics.mpjpe(pred, gt), 23 * 10.0 / 24)
  _close(metrics.global_mpjpe(pred, gt), 10.0 / 24)


def test_mpjpe_ignores_global_translation():
  gt = _skeleton(t=3)
  pred = gt + np.array([1.0, 0.0, 0.0])
  _close(metrics.mpjpe(pred, gt), 0.0)
  _close(metrics.global_mpjpe(pred, gt), 1000.0)


def test_accel_error_parabola():
  # x(t) = a t^2 / 2 with a = 0.002 m / frame^2: x[t-1] - 2x[t] + x[t+1] = a = 2 mm.
  t = np.arange(6, dtype=float)
  gt = _skeleton(t=6)
  pred = gt.copy()
  pred[..., 0] += (0.5 * 0.002 * t**2)[:, None]
  _close(metrics.accel_error(pred, gt), 2.0)
  # Constant velocity has no acceleration.
  _close(metrics.accel_error(gt + (0.05 * t)[:, None, None], gt), 0.0)


def test_accel_error_needs_three_frames():
  with pytest.raises(ValueError, match="at least 3 frames"):
    metrics.accel_error(_skeleton(t=2), _skeleton(t=2))


# -------------------------------------------------------------------------- foot skating


def _sliding_toes(t=5, step=0.01, toes=metrics.TOES, pelvis_height=0.9):
  jpos = _skeleton(t=t, pelvis_height=pelvis_height)
  for j in toes:
    jpos[:, j, 0] += step * np.arange(t)
  return jpos


def test_foot_skating_sliding_on_the_ground():
  # Both toes at h = 0 (weight 2 - 2^0 = 1) slide 10 mm in each of 4 pairs:
  # 4 * 0.01 m / 5 frames = 8 mm per toe; mean of the toes = 8 mm.
  _close(metrics.foot_skating(_sliding_toes()), 8.0)
  # Only the left toe slides: (8 + 0) / 2 = 4 mm.
  _close(metrics.foot_skating(_sliding_toes(toes=(10,))), 4.0)
  # Horizontal displacement only: a toe moving in z does not skate.
  jpos = _skeleton(t=5)
  jpos[:, 10, 2] = [0.0, 0.0, 0.0, 0.001, 0.0]
  _close(metrics.foot_skating(jpos), 0.0)


def test_foot_skating_zero_when_root_low():
  _close(metrics.foot_skating(_sliding_toes(pelvis_height=0.5)), 0.0)


def test_foot_skating_root_height_of_the_later_frame():
  # Pelvis low only in frame 0: with the later frame of each pair, all 4 pairs count
  # (8 mm); with the earlier frame it would be 3 pairs (6 mm).
  jpos = _sliding_toes()
  jpos[0, 0, 2] = 0.5
  _close(metrics.foot_skating(jpos), 8.0)


def test_foot_skating_zero_when_toe_high():
  # Toes grounded on frames 0-2 (mean 0), lifted to 0.1 m on frames 3-5, sliding 10 mm
  # in pairs (3, 4) and (4, 5) only: h = 0.1 >= H, so nothing counts.
  jpos = _skeleton(t=6)
  for j in metrics.TOES:
    jpos[3:, j, 2] = 0.1
    jpos[:, j, 0] += 0.01 * np.maximum(np.arange(6) - 3, 0)
  _close(metrics.foot_skating(jpos), 0.0)
  # The same sliding on the ground: 2 pairs * 0.01 m / 6 frames = 3.333 mm.
  jpos[3:, list(metrics.TOES), 2] = 0.0
  _close(metrics.foot_skating(jpos), 2 * 10.0 / 6)


def test_foot_skating_height_weight_uses_the_pair_mean():
  # Left toe z = [0, 0, 0, H/2, H/2]: pair (3, 4) has mean height H/2 and slides 10 mm,
  # weight 2 - 2^(1/2) = 0.585786; 0.01 * 0.585786 / 5 frames = 1.171573 mm; right toe
  # still: (1.171573 + 0) / 2 = 0.585786 mm. Pair (2, 3) has h = H/4 but no slide.
  h = metrics.FOOT_HEIGHT_THRESHOLD
  jpos = _skeleton(t=5)
  jpos[3:, 10, 2] = h / 2
  jpos[4, 10, 0] += 0.01
  _close(metrics.foot_skating(jpos), (2 - math.sqrt(2)) * 10.0 / 5 / 2)


def test_foot_skating_grounds_each_toe_on_its_first_frames():
  # Quirk of the authors' code: a toe at a constant 0.2 m counts as on the ground.
  jpos = _sliding_toes()
  jpos[:, list(metrics.TOES), 2] = 0.2
  _close(metrics.foot_skating(jpos), 8.0)


# --------------------------------------------------------------------------- penetration


def test_penetration_tolerance():
  # max(0, 4 - 5) + max(0, 7 - 5) = 2 mm.
  _close(metrics.penetration(np.array([[0.004, 0.007]])), 2.0)
  # Frames: 2 mm and max(0, 10 - 5) = 5 mm -> mean 3.5 mm.
  depths = np.array([[0.004, 0.007], [0.010, 0.0]])
  _close(metrics.penetration(depths), 3.5)
  # Masking out the 10 mm contact: (2 + 0) / 2 = 1 mm.
  mask = np.array([[True, True], [False, True]])
  _close(metrics.penetration(depths, mask), 1.0)


def test_penetration_mask_shape_checked():
  with pytest.raises(ValueError, match=r"mask: expected \(2, 2\), got \(2,\)"):
    metrics.penetration(np.zeros((2, 2)), np.ones(2, bool))


_CONTACT_XML = """
<mujoco>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1"/>
    <geom name="wall" type="box" size="0.05 0.05 0.05" pos="-0.13 0 0.09"/>
    <body name="a" pos="0 0 0.09">
      <freejoint/>
      <geom name="ball_a" type="sphere" size="0.1"/>
    </body>
    <body name="b" pos="0.15 0 0.12">
      <freejoint/>
      <geom name="ball_b" type="sphere" size="0.1"/>
    </body>
  </worldbody>
</mujoco>
"""


def _contact_scene():
  """ball_a: 10 mm into the floor, 20 mm into the wall; ball_b: 47 mm into ball_a only."""
  m = mujoco.MjModel.from_xml_string(_CONTACT_XML)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  gid = lambda name: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
  human = np.zeros(m.ngeom, bool)
  human[[gid("ball_a"), gid("ball_b")]] = True
  scene = np.zeros(m.ngeom, bool)
  scene[[gid("floor"), gid("wall")]] = True
  return m, d, human, scene


def test_contact_depths_from_mjdata():
  m, d, human, scene = _contact_scene()
  assert d.ncon == 3  # floor-a, wall-a, a-b (self contact)
  depths = metrics.contact_depths_from_mjdata(m, d, human, scene)
  # Sphere r = 0.1 at z = 0.09 -> 0.01 below the plane; its -x side at -0.10 vs the wall
  # face at -0.08 -> 0.02. The a-b self contact (0.2 - |(0.15, 0.03)| = 0.047) is excluded.
  _close(np.sort(depths), [0.01, 0.02])
  # penetration of that frame: (10 - 5) + (20 - 5) = 20 mm.
  _close(metrics.penetration(metrics.pad_depths([depths, np.zeros(0)])), 20.0 / 2)


def test_contact_depths_masks_checked():
  m, d, human, scene = _contact_scene()
  with pytest.raises(ValueError, match="overlap"):
    metrics.contact_depths_from_mjdata(m, d, human, human | scene)
  with pytest.raises(ValueError, match=r"human_geom_mask: expected \(ngeom,\) = \(4,\)"):
    metrics.contact_depths_from_mjdata(m, d, human[:3], scene)


def test_contact_depths_from_mjx_matches_c():
  from egokin._mjx import mjx

  m, d, human, scene = _contact_scene()
  dx = mjx.put_data(m, d)
  fn = jax.jit(lambda dx: metrics.contact_depths_from_mjx(m, dx, human, scene))
  depths = np.asarray(fn(dx))
  _close(np.sort(depths[depths > 0]), [0.01, 0.02])
  _close(metrics.penetration(depths[None]), 20.0)


# --------------------------------------------------------------------- interaction success


def test_sit_success():
  touch = np.array([False, True, False])
  assert bool(metrics.sit_success(touch, False))
  assert not bool(metrics.sit_success(touch, True))
  assert not bool(metrics.sit_success(np.zeros(3, bool), False))


def test_push_success_is_the_largest_displacement():
  # The authors' rule: max over frames of the 3-D distance from frame 0.
  box = np.zeros((3, 3))
  box[-1] = [0.08, 0.08, 0.0]  # |(0.08, 0.08)| = 0.113 > 0.1
  assert bool(metrics.push_success(box, False))
  assert not bool(metrics.push_success(box, True))
  box[-1] = [0.05, 0.0, 0.05]  # 0.071 < 0.1
  assert not bool(metrics.push_success(box, False))
  box[1] = [0.0, 0.06, 0.09]  # 0.108 at frame 1, back by the end: counts
  assert bool(metrics.push_success(box, False))


def test_avoid_success():
  gt = np.zeros((3, 3))
  pred = gt.copy()
  pred[-1] = [0.3, 0.3, 0.0]  # final head error 0.424 < 0.5
  no_touch = np.zeros(3, bool)
  assert bool(metrics.avoid_success(no_touch, pred, gt, False))
  assert not bool(metrics.avoid_success(no_touch, pred, gt, True))
  assert not bool(metrics.avoid_success(np.array([False, True, False]), pred, gt, False))
  pred[-1] = [0.4, 0.4, 0.0]  # 0.566 >= 0.5
  assert not bool(metrics.avoid_success(no_touch, pred, gt, False))
  np.testing.assert_allclose(metrics.final_head_error(pred, gt),
                             0.4 * np.sqrt(2.0), rtol=1e-6)


def test_step_success():
  touch = np.array([False, True, True])
  up = np.array([0.9, 1.05, 0.95])  # max rise 0.15 > 0.1
  assert bool(metrics.step_success(touch, up, False))
  assert not bool(metrics.step_success(touch, up, True))
  assert not bool(metrics.step_success(np.zeros(3, bool), up, False))
  assert not bool(metrics.step_success(touch, np.array([0.9, 0.95, 0.98]), False))
  np.testing.assert_allclose(metrics.pelvis_rise(up), 0.15, rtol=1e-6)
  # The rise is from frame 0, not from the lowest frame.
  np.testing.assert_allclose(metrics.pelvis_rise(np.array([0.9, 0.7, 0.95])),
                             0.05, rtol=1e-5)


def test_interaction_success_dispatch():
  touch = np.ones(2, bool)
  assert bool(metrics.interaction_success("sit", chair_touch_pelvis_hips_torso=touch, fell=False))
  with pytest.raises(ValueError, match="unknown action 'dance'"):
    metrics.interaction_success("dance", fell=False)
  with pytest.raises(ValueError, match="missing \\['box_pos'\\]"):
    metrics.interaction_success("push", fell=False)


def test_success_jit_vmap():
  box = np.zeros((2, 3, 3))
  box[0, -1, 0] = 0.2
  fn = jax.jit(jax.vmap(metrics.push_success))
  np.testing.assert_array_equal(fn(box, jnp.array([False, False])), [True, False])


# ----------------------------------------------------------------- batching, shapes, all


def test_vmap_over_sequences():
  gt = np.stack([_skeleton(t=4), _skeleton(t=4)])
  pred = gt.copy()
  pred[0, :, 5, 0] += 0.010
  pred[1, :, 5, 0] += 0.020
  _close(jax.jit(jax.vmap(metrics.mpjpe))(pred, gt), [10.0 / 24, 20.0 / 24])


def test_shape_errors_name_the_argument():
  with pytest.raises(ValueError, match=r"pred jpos: expected \(T, 24, 3\), got \(10, 23, 3\)"):
    metrics.mpjpe(np.zeros((10, 23, 3)), np.zeros((10, 24, 3)))
  with pytest.raises(ValueError, match=r"gt root: expected \(T, 7\), got \(4, 6\)"):
    metrics.root_error(np.zeros((4, 7)), np.zeros((4, 6)))
  with pytest.raises(ValueError, match=r"frame counts differ \(4 vs 5\)"):
    metrics.global_mpjpe(np.zeros((4, 24, 3)), np.zeros((5, 24, 3)))


def _sequence(t=5, offset=(0.0, 0.0, 0.0), slide=0.0, head=True):
  offset = np.asarray(offset)
  jpos = _sliding_toes(t=t, step=slide) + offset
  root = np.array([_pose(p) for p in jpos[:, 0]])
  out = {"root": root, "jpos": jpos}
  if head:
    out["head"] = np.array([_pose(p) for p in jpos[:, 15]])
  return out


def test_compute_all():
  gt = _sequence()
  pred = _sequence(offset=(0.1, 0.0, 0.0), slide=0.01)
  out = metrics.compute_all(pred, gt)
  assert all(isinstance(v, float) for v in out.values())
  # Root and head 0.1 m off; toes slide 10 mm/frame relative to gt (mpjpe: 2 of 24 joints
  # off by 0, 10, 20, 30, 40 mm -> mean 2 * 20 / 24); foot skating 8 mm as above.
  _close(out["root_error"], 0.1)
  _close(out["cam_error"], 0.1)
  _close(out["mpjpe"], 2 * 20.0 / 24)
  _close(out["foot_skating"], 8.0)
  _close(out["foot_skating_gt"], 0.0)
  _close(out["accel_error"], 0.0)
  assert "cam_error" not in metrics.compute_all(_sequence(head=False), gt)
  with pytest.raises(ValueError, match="pred: missing key 'jpos'"):
    metrics.compute_all({"root": gt["root"]}, gt)


# ---------------------------------------------------------------------------------- CLI


def _save(path, seq):
  np.savez(path, **seq)
  return str(path)


def test_cli_writes_json(tmp_path, capsys):
  gt = _save(tmp_path / "gt.npz", _sequence())
  pred = _save(tmp_path / "pred.npz", _sequence(offset=(0.0, 0.1, 0.0)))
  out = tmp_path / "res" / "m.json"
  assert cli.main(["metrics", "--pred", pred, "--gt", gt, "--json", str(out)]) == 0
  res = json.loads(out.read_text())
  # A pure 0.1 m translation of the whole body: root / cam 0.1, global MPJPE 100 mm,
  # everything else 0.
  assert set(res) == {"root_error", "cam_error", "mpjpe", "global_mpjpe", "accel_error",
                      "foot_skating", "foot_skating_gt"}
  _close(res["root_error"], 0.1)
  _close(res["cam_error"], 0.1)
  _close(res["global_mpjpe"], 100.0)
  for k in ("mpjpe", "accel_error", "foot_skating", "foot_skating_gt"):
    _close(res[k], 0.0)
  assert [p.name for p in out.parent.iterdir()] == ["m.json"]  # no temp file left
  assert "global_mpjpe" in capsys.readouterr().out


def test_cli_head_optional(tmp_path):
  gt = _save(tmp_path / "gt.npz", _sequence(head=False))
  pred = _save(tmp_path / "pred.npz", _sequence(head=False))
  out = tmp_path / "m.json"
  assert cli.main(["metrics", "--pred", pred, "--gt", gt, "--json", str(out)]) == 0
  assert "cam_error" not in json.loads(out.read_text())


def _bad_input(tmp_path, capsys, pred_seq):
  gt = _save(tmp_path / "gt.npz", _sequence())
  pred = _save(tmp_path / "pred.npz", pred_seq)
  out = tmp_path / "m.json"
  code = cli.main(["metrics", "--pred", pred, "--gt", gt, "--json", str(out)])
  assert not out.exists()
  return code, capsys.readouterr().err


def test_cli_missing_key(tmp_path, capsys):
  seq = _sequence()
  del seq["jpos"]
  code, err = _bad_input(tmp_path, capsys, seq)
  assert code == 2
  assert "pred.npz" in err and "'jpos'" in err and "(T, 24, 3)" in err


def test_cli_wrong_shape(tmp_path, capsys):
  seq = _sequence()
  seq["jpos"] = seq["jpos"][:, :23]
  code, err = _bad_input(tmp_path, capsys, seq)
  assert code == 2
  assert "pred.npz" in err and "'jpos'" in err and "(T, 24, 3)" in err and "(5, 23, 3)" in err


def test_cli_non_finite(tmp_path, capsys):
  seq = _sequence()
  seq["root"][2, 1] = np.nan
  code, err = _bad_input(tmp_path, capsys, seq)
  assert code == 2 and "'root'" in err and "non-finite" in err and "frame 2" in err


def test_cli_frame_mismatch(tmp_path, capsys):
  code, err = _bad_input(tmp_path, capsys, _sequence(t=6))
  assert code == 2 and "T = 6" in err and "T = 5" in err


def test_cli_missing_file(tmp_path, capsys):
  gt = _save(tmp_path / "gt.npz", _sequence())
  code = cli.main(["metrics", "--pred", str(tmp_path / "nope.npz"), "--gt", gt])
  assert code == 2 and "nope.npz" in capsys.readouterr().err


def test_cli_not_an_npz(tmp_path, capsys):
  gt = _save(tmp_path / "gt.npz", _sequence())
  junk = tmp_path / "junk.npz"
  junk.write_text("junk")
  code = cli.main(["metrics", "--pred", str(junk), "--gt", gt])
  assert code == 2 and "junk.npz: not an .npz archive" in capsys.readouterr().err


def test_cli_zero_quaternion(tmp_path, capsys):
  seq = _sequence()
  seq["head"][1, 3:] = 0.0
  code, err = _bad_input(tmp_path, capsys, seq)
  assert code == 2 and "'head'" in err and "zero quaternion" in err and "frame 1" in err
