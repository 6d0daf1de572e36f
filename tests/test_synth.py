"""Tests of the procedural motion synthesizer (egokin.motion.synth)."""

import json

import mujoco
import numpy as np
import pytest

from egokin.model import objects as objs
from egokin.motion import library, synth
from egokin.motion.synth import actions, gait, ik, quality

SHORT = dict(min_seconds=4.0, max_seconds=6.0)


@pytest.fixture(scope="module")
def clips():
  return {k: synth.synthesize(k, 1, **SHORT) for k in synth.KINDS}


def test_numpy_fk_matches_mujoco(clips, humanoid_scene):
  m = humanoid_scene.model
  d = mujoco.MjData(m)
  clip = clips["walk"]
  for t in range(0, clip.num_frames, 17):
    d.qpos[:] = clip.qpos[t]
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(d.xpos[humanoid_scene.ids.body],
                               clip.body_pos[t], atol=2e-5)
    q = d.xquat[humanoid_scene.ids.body]
    dots = np.abs(np.sum(q * clip.body_quat[t], -1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-5)


def test_qvel_matches_clip_convention(clips):
  from egokin.motion.clip import compute_qvel
  q = clips["run"].qpos[:40]
  np.testing.assert_allclose(synth.compute_qvel(q), compute_qvel(q),
                             atol=2e-3)


def test_deterministic_and_varied():
  a = synth.synthesize("walk", 7, **SHORT)
  b = synth.synthesize("walk", 7, **SHORT)
  c = synth.synthesize("walk", 8, **SHORT)
  np.testing.assert_array_equal(a.qpos, b.qpos)
  assert a.qpos.shape != c.qpos.shape or not np.allclose(a.qpos, c.qpos)
  p1, p2 = synth.synthesize("push", 3, **SHORT), synth.synthesize(
      "push", 4, **SHORT)
  assert not np.allclose(p1.obj_pose[0], p2.obj_pose[0])


def test_shapes_and_labels(clips):
  for kind, c in clips.items():
    assert c.qpos.shape == (c.num_frames, 76) and c.num_frames >= 4 * 30
    assert np.all(np.isfinite(c.qpos)) and np.all(np.isfinite(c.qvel))
    assert c.action == actions.ACTION_OF[kind]
    if c.obj_names:
      assert c.obj_pose.shape == (c.num_frames, len(c.obj_names), 7)


def _planted_slip(clip):
  """Max horizontal toe motion (m / frame) while the toe is at stance height
  and the foot's lowest corner is on the ground."""
  pos = clip.body_pos.astype(np.float64)
  worst = 0.0
  for side in gait.SIDES:
    toe = pos[:, gait.TOE_IDS[side]]
    ground = toe[:, 2].min()
    low = toe[:, 2] < ground + 1e-3
    pair = low[1:] & low[:-1]
    slip = np.linalg.norm(np.diff(toe[:, :2], axis=0), axis=-1)
    if pair.any():
      worst = max(worst, float(slip[pair].max()))
    ankle = pos[:, gait.ANKLE_IDS[side]]
    flat = ankle[:, 2] < ankle[:, 2].min() + 1e-3
    pair = flat[1:] & flat[:-1]
    slip = np.linalg.norm(np.diff(ankle[:, :2], axis=0), axis=-1)
    if pair.any():
      worst = max(worst, float(slip[pair].max()))
  return worst


@pytest.mark.parametrize("kind", ["walk", "run", "crouch"])
def test_planted_feet_and_no_floor_penetration(clips, kind):
  clip = clips[kind]
  assert _planted_slip(clip) < 5e-4
  assert quality.lowest_foot_corner(clip.qpos).min() >= -1e-3


@pytest.mark.parametrize("kind", synth.KINDS)
def test_quality_bar(clips, kind):
  clip = clips[kind]
  assert quality.foot_skating(clip) <= 2.0
  assert quality.penetration(clip) <= 2.0


def test_sit_ends_on_the_seat():
  clip = synth.synthesize("sit", 2, stand_up=False, **SHORT)
  chair = clip.obj_pose[-1, 0]
  yaw = 2 * np.arctan2(chair[6], chair[3])
  local = actions.to_local(chair[:2], yaw, clip.qpos[-1, :2])
  assert np.all(np.abs(local) < np.array(objs.CHAIR_SEAT_HALF[:2]))
  seat_top = 2 * objs.CHAIR_SEAT_HALF[2]
  clear = actions.capsule_box_clearance(
      clip.qpos[-10:].astype(np.float64), ("Pelvis", "L_Hip", "R_Hip"),
      np.array([chair[0], chair[1], objs.CHAIR_SEAT_HALF[2]]), yaw,
      objs.CHAIR_SEAT_HALF)
  assert np.all(clear > -0.005) and np.all(clear < 0.001)  # resting on it
  assert 0.1 < clip.qpos[-1, 2] - seat_top < 0.25  # pelvis joint above the seat


def test_push_moves_the_box(clips):
  box = clips["push"].obj_pose[:, 0]
  assert np.linalg.norm(box[-1, :3] - box[0, :3]) > 0.1
  assert np.all(np.diff(box[:, 2]) == 0)  # slides on the table


def test_avoid_keeps_clear(clips):
  clip = clips["avoid"]
  center = clip.obj_pose[0, 0, :2]
  d = np.linalg.norm(clip.body_pos[:, :, :2] - center, axis=-1)
  assert d[:, 0].min() >= objs.OBSTACLE_RADIUS + 0.3
  assert d.min() >= objs.OBSTACLE_RADIUS + 0.06


def test_step_raises_the_pelvis(clips):
  z = clips["step"].qpos[:, 2]
  assert z.max() - z[0] > 0.1


def test_library_and_cli(tmp_path):
  from egokin import cli
  out = tmp_path / "m"
  argv = ["synth", "motions", "--n", "3", "--seed", "5", "--out", str(out),
          "--kinds", "walk,push", "--min-seconds", "3", "--max-seconds", "4"]
  assert cli.main(argv) == 0
  lib = library.load(str(out / "motions.npz"))
  assert lib.num_clips == 3 and set(lib.split) <= {"train", "test"}
  report = json.loads((out / "quality.json").read_text())
  assert set(report["kinds"]) <= {"walk", "push"}
  lib2 = synth.synthesize_library(3, 5, kinds=("walk", "push"),
                                  min_seconds=3, max_seconds=4)
  np.testing.assert_array_equal(np.asarray(lib.qpos), np.asarray(lib2.qpos))
  assert lib.names == lib2.names
  with pytest.raises(ValueError, match="unknown"):
    synth.synthesize("dance", 0)


@pytest.mark.slow
@pytest.mark.parametrize("kind", synth.KINDS)
def test_quality_bar_many_seeds(kind):
  for seed in range(10, 16):
    clip = synth.synthesize(kind, seed)
    assert quality.foot_skating(clip) <= 2.0
    assert quality.penetration(clip) <= 2.0
    assert quality.lowest_foot_corner(clip.qpos).min() >= -1e-3
