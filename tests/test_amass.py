"""AMASS import and resampling, checked against an independent SMPL chain,
C MuJoCo's mj_kinematics / mj_differentiatePos and scipy's Slerp.

Every good file here resamples to 16 frames at 30 fps, so all clips share one
jit-compiled bucket (the cost of these tests is that compile).
"""

import os

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from egokin import cli, kinematics
from egokin import rotations as rot
from egokin.model import smpl_constants as C
from egokin.motion import amass, library, resample, smpl

N_OUT = 16  # frames at 30 fps of every good file below


def _smooth_smpl(rng, t_frames, fps):
  """SMPL-layout params (T, 72) and z-up trans (T, 3), smooth in time.

  Body joints: a random pose at moderate scale plus slow sinusoids. Root:
  a changing yaw about world z times AMASS's +90 deg about x (the body's
  y-up rest frame stood up in the z-up world). Joints 22, 23 (hands) zero.
  """
  t = np.arange(t_frames)[:, None] / fps
  body = (rng.normal(scale=0.3, size=(1, 63))
          + 0.3 * np.sin(2 * np.pi * rng.uniform(0.3, 1.0, (1, 63)) * t
                         + rng.uniform(0, 2 * np.pi, (1, 63))))
  yaw = 0.8 * np.sin(2 * np.pi * 0.5 * t[:, 0]) + rng.uniform(-np.pi, np.pi)
  root = (Rotation.from_euler("z", yaw[:, None])
          * Rotation.from_euler("x", np.pi / 2)).as_rotvec()
  pose = np.concatenate([root, body, np.zeros((t_frames, 6))], axis=1)
  trans = np.stack([0.5 * t[:, 0], -0.3 * t[:, 0],
                    0.9 + 0.05 * np.sin(6 * t[:, 0])], axis=1)
  trans += rng.normal(scale=0.5, size=(1, 3)) * [1, 1, 0]
  return pose, trans


def _write(path, **arrays):
  os.makedirs(os.path.dirname(path), exist_ok=True)
  np.savez(path, **arrays)
  return str(path)


# name -> (fps_in, input frames, layout, framerate key).
_GOOD = {
    "smplh_120": (120.0, 61, "smplh", "mocap_framerate"),
    "smplx_60": (60.0, 31, "smplx", "mocap_frame_rate"),
    "split_120": (120.0, 61, "split", "mocap_frame_rate"),
    "smpl_5994": (59.94, 31, "smpl", "mocap_framerate"),
}


def _amass_arrays(rng, fps, t_frames, layout, rate_key):
  pose, trans = _smooth_smpl(rng, t_frames, fps)
  out = {"trans": trans, rate_key: np.array(fps), "betas": rng.normal(size=16),
         "gender": np.array("female")}
  hands = rng.normal(scale=0.3, size=(t_frames, 90))  # must be ignored
  if layout == "smpl":
    out["poses"] = pose
  elif layout == "smplh":
    out["poses"] = np.concatenate([pose[:, :66], hands], 1)
  elif layout == "smplx":
    jaw_eyes = rng.normal(scale=0.2, size=(t_frames, 9))
    out["poses"] = np.concatenate([pose[:, :66], jaw_eyes, hands], 1)
  else:
    out.update(root_orient=pose[:, :3], pose_body=pose[:, 3:66],
               pose_hand=hands)
  return out, pose, trans


@pytest.fixture(scope="module")
def amass_dir(tmp_path_factory):
  """A small AMASS-like tree: the good files plus their SMPL references."""
  root = tmp_path_factory.mktemp("amass")
  rng = np.random.default_rng(0)
  refs = {}
  for name, (fps, n, layout, key) in _GOOD.items():
    arrays, pose, trans = _amass_arrays(rng, fps, n, layout, key)
    path = _write(root / "DS" / "subject" / f"{name}.npz", **arrays)
    refs[name] = (path, pose, trans, fps)
  return root, refs


@pytest.fixture(scope="module")
def clips(amass_dir):
  _, refs = amass_dir
  return {name: amass.load_amass(path) for name, (path, *_) in refs.items()}


def test_shapes_fps_and_duration(clips, amass_dir):
  _, refs = amass_dir
  for name, clip in clips.items():
    fps, n = _GOOD[name][:2]
    assert clip.name == name
    assert clip.fps == 30.0
    assert clip.qpos.shape == (N_OUT, 76)
    # t_k = k / 30 for every t_k <= (n - 1) / fps.
    assert clip.num_frames == int(np.floor((n - 1) * 30.0 / fps + 1e-6)) + 1
    assert (clip.num_frames - 1) / 30.0 <= (n - 1) / fps
    assert clip.num_frames / 30.0 > (n - 1) / fps


@pytest.mark.parametrize("name", ["smplh_120", "smplx_60", "split_120"])
def test_body_positions_match_smpl_chain(clips, amass_dir, name):
  """clip.body_pos (MuJoCo z-up) == SMPL FK in AMASS's z-up world, at the
  input frames that coincide with 30 fps frames (every 4th at 120 fps)."""
  _, refs = amass_dir
  _, pose, trans, fps = refs[name]
  step = int(round(fps / 30.0))
  ref = smpl.smpl_joint_positions(pose[::step], trans[::step])
  got = np.asarray(kinematics.to_smpl_order(clips[name].body_pos))
  # Required: 1 cm; float32 FK of a mean-shape body gives ~1e-5 m.
  np.testing.assert_allclose(got, ref, atol=1e-3)


def test_one_frame_matches_mj_kinematics(clips, amass_dir, humanoid_scene):
  m = humanoid_scene.model
  assert m.nq == C.NQ  # the humanoid alone: its qpos is the whole qpos
  d = mujoco.MjData(m)
  _, pose, trans, _ = amass_dir[1]["smplh_120"]
  k = 7  # 30 fps frame 7 = 120 fps frame 28
  d.qpos[:] = clips["smplh_120"].qpos[k]
  mujoco.mj_kinematics(m, d)
  ref = smpl.smpl_joint_positions(pose[4 * k], trans[4 * k])
  np.testing.assert_allclose(d.xpos[humanoid_scene.ids.body],
                             ref[C.MJ_TO_SMPL], atol=1e-3)


def test_qvel_matches_mj_differentiate_pos(clips, humanoid_scene):
  """Also covers the bucket padding: the last frame repeats the one before."""
  m = humanoid_scene.model
  clip = clips["smplx_60"]
  dt = 1.0 / 30.0
  q = clip.qpos.astype(np.float64)
  for k in range(clip.num_frames - 1):
    v = np.zeros(m.nv)
    mujoco.mj_differentiatePos(m, v, dt, q[k], q[k + 1])
    # MuJoCo's hinge difference is not wrapped; the clip's is.
    v[6:] = np.asarray(rot.wrap_angle(v[6:] * dt)) / dt
    np.testing.assert_allclose(clip.qvel[k], v, atol=2e-3, rtol=1e-4)
  np.testing.assert_array_equal(clip.qvel[-1], clip.qvel[-2])


def test_59_94_fps_matches_scipy_slerp(clips, amass_dir):
  """Frames between input frames: SMPL FK of scipy-slerped parameters."""
  _, refs = amass_dir
  _, pose, trans, fps = refs["smpl_5994"]
  t_in = np.arange(pose.shape[0]) / fps
  t_out = np.arange(N_OUT) / 30.0
  aa = np.empty((N_OUT, 24, 3))
  for j in range(24):
    r = Rotation.from_rotvec(pose[:, 3 * j:3 * j + 3])
    aa[:, j] = Slerp(t_in, r)(t_out).as_rotvec()
  tr = np.stack([np.interp(t_out, t_in, trans[:, i]) for i in range(3)], 1)
  ref = smpl.smpl_joint_positions(aa.reshape(N_OUT, 72), tr)
  got = np.asarray(kinematics.to_smpl_order(clips["smpl_5994"].body_pos))
  np.testing.assert_allclose(got, ref, atol=1e-3)


def test_read_amass_metadata(amass_dir):
  path = amass_dir[1]["smplx_60"][0]
  motion = amass.read_amass(path)
  assert motion.body_model == "smplx" and motion.gender == "female"
  assert motion.betas.shape == (16,) and motion.fps == 60.0
  np.testing.assert_array_equal(motion.pose_aa[:, 66:], 0.0)  # hands zeroed


def test_read_amass_betas_of_shape_1_n(tmp_path):
  """betas stored (1, N), as some exports do, read as (N,)."""
  arrays, _, _ = _amass_arrays(np.random.default_rng(5), 60.0, 7, "smpl",
                               "mocap_framerate")
  arrays["betas"] = np.arange(10.0)[None]
  motion = amass.read_amass(_write(tmp_path / "b" / "betas.npz", **arrays))
  np.testing.assert_array_equal(motion.betas, np.arange(10.0))


# ----------------------------------------------------------------------------
# resample_qpos / resample_smpl directly.


@pytest.mark.parametrize("fps_in", [120.0, 59.94, 60.0, 100.0, 250.0])
def test_resample_qpos_against_scipy(fps_in):
  rng = np.random.default_rng(1)
  n = int(2.0 * fps_in) + 1  # 2 s
  t = np.arange(n) / fps_in
  q = np.zeros((n, 76))
  q[:, :3] = np.stack([np.sin(t), np.cos(2 * t), t], 1)
  root = Rotation.from_rotvec(np.outer(t, [0.3, -1.0, 2.0]))
  q[:, 3:7] = root.as_quat()[:, [3, 0, 1, 2]]
  hinge = rng.uniform(-1, 1, 69) + np.outer(t, rng.uniform(-2, 2, 69))
  hinge[:, 5] = 2.9 + 1.5 * t  # crosses +pi
  q[:, 7:] = np.asarray(rot.wrap_angle(hinge))
  out = resample.resample_qpos(q, fps_in)
  n_out = out.shape[0]
  assert out.shape == (n_out, 76)
  t_out = np.arange(n_out) / 30.0
  duration = (n - 1) / fps_in  # last output frame: the last t_k <= duration
  assert t_out[-1] <= duration + 1e-9 < t_out[-1] + 1.0 / 30.0
  ref_pos = np.stack([np.interp(t_out, t, q[:, i]) for i in range(3)], 1)
  np.testing.assert_allclose(out[:, :3], ref_pos, atol=1e-5)
  ref_root = Slerp(t, root)(t_out)
  got_root = Rotation.from_quat(out[:, [4, 5, 6, 3]])
  assert np.max((ref_root.inv() * got_root).magnitude()) < 1e-5
  ref_hinge = np.stack([np.interp(t_out, t, hinge[:, i]) for i in range(69)], 1)
  np.testing.assert_allclose(
      np.asarray(rot.wrap_angle(out[:, 7:] - ref_hinge)), 0.0, atol=1e-5)
  assert np.all(np.abs(out[:, 7:]) <= np.pi)


def test_resample_smpl_coinciding_frames_are_copies():
  rng = np.random.default_rng(2)
  pose, trans = rng.normal(size=(9, 72)), rng.normal(size=(9, 3))
  p, tr = resample.resample_smpl(pose, trans, 120.0)
  assert p.shape == (3, 72) and tr.shape == (3, 3)
  np.testing.assert_allclose(p, pose[::4], atol=1e-6)
  np.testing.assert_allclose(tr, trans[::4], atol=1e-6)
  p1, tr1 = resample.resample_smpl(pose[:1], trans[:1], 120.0)  # one frame
  assert p1.shape == (1, 72)


@pytest.mark.parametrize("fps", [0.0, -30.0, float("nan"), float("inf")])
def test_resample_bad_fps(fps):
  with pytest.raises(ValueError, match="fps_in must be a positive finite"):
    resample.resample_qpos(np.zeros((4, 76)), fps)


def test_resample_bad_shapes():
  with pytest.raises(ValueError, match=r"key 'qpos': expected shape \(T, 76\)"):
    resample.resample_qpos(np.zeros((4, 75)), 60.0)
  with pytest.raises(ValueError, match=r"key 'trans': expected shape \(T, 3\)"
                     " with T=4"):
    resample.resample_smpl(np.zeros((4, 72)), np.zeros((5, 3)), 60.0)
  with pytest.raises(ValueError, match="zero root quaternion .* frame 0"):
    resample.resample_qpos(np.zeros((4, 76)), 60.0)


# ----------------------------------------------------------------------------
# Bad input: every message names the file and the key.


def _good_arrays(n=61, fps=120.0):
  arrays, _, _ = _amass_arrays(np.random.default_rng(3), fps, n, "smplh",
                               "mocap_framerate")
  return arrays


def _bad(tmp_path, name="bad.npz", drop=(), **override):
  arrays = {k: v for k, v in _good_arrays().items() if k not in drop}
  arrays.update(override)
  return _write(tmp_path / name, **arrays)


def _expect(path, *patterns, exc=ValueError):
  with pytest.raises(exc) as info:
    amass.load_amass(path)
  msg = str(info.value)
  assert path in msg, msg
  for p in patterns:
    assert p in msg, msg
  return msg


def test_missing_trans(tmp_path):
  _expect(_bad(tmp_path, drop=("trans",)), "missing key 'trans'", "(T, 3)")


def test_poses_with_70_columns(tmp_path):
  _expect(_bad(tmp_path, poses=np.zeros((61, 70))), "key 'poses'",
          "(T, 72)", "(T, 156)", "(T, 165)", "got (61, 70)")


def test_nan_in_poses(tmp_path):
  poses = _good_arrays()["poses"]
  poses[10, 5] = np.nan
  _expect(_bad(tmp_path, poses=poses), "key 'poses'", "non-finite",
          "(10, 5)")


def test_trans_frame_count_mismatch(tmp_path):
  _expect(_bad(tmp_path, trans=np.zeros((60, 3))), "key 'trans'",
          "expected shape (T, 3) with T=61", "got (60, 3)")


def test_missing_framerate(tmp_path):
  _expect(_bad(tmp_path, drop=("mocap_framerate",)),
          "missing key 'mocap_framerate' (or 'mocap_frame_rate')")


@pytest.mark.parametrize("fps", [0.0, -120.0, float("nan")])
def test_bad_framerate(tmp_path, fps):
  _expect(_bad(tmp_path, mocap_framerate=np.array(fps)),
          "key 'mocap_framerate'", "positive finite frame rate")


def test_split_keys_need_both(tmp_path):
  arrays = _good_arrays()
  poses = arrays.pop("poses")
  path = _write(tmp_path / "half.npz", root_orient=poses[:, :3], **arrays)
  _expect(path, "missing key 'pose_body'", "(T, 63)")


def test_shape_file_without_poses(tmp_path):
  path = _write(tmp_path / "shape.npz", betas=np.zeros(16),
                gender=np.array("male"))
  _expect(path, "missing key 'poses'", "found: 'betas', 'gender'")


def test_truncated_file(tmp_path):
  path = _bad(tmp_path)
  data = open(path, "rb").read()
  with open(path, "wb") as f:
    f.write(data[:len(data) // 2])
  _expect(path, "not a readable .npz file")


def test_corrupt_member_names_key(tmp_path):
  path = _bad(tmp_path)
  data = bytearray(open(path, "rb").read())
  with np.load(path) as npz:
    assert "poses" in npz.files
  start = data.find(b"poses.npy") + 200  # inside the stored array bytes
  data[start:start + 64] = bytes(64)
  with open(path, "wb") as f:
    f.write(bytes(data))
  _expect(path, "key 'poses'", "unreadable")


def test_too_short(tmp_path):
  arrays = _good_arrays(n=3)  # 3 frames at 120 fps -> 1 frame at 30 fps
  _expect(_write(tmp_path / "short.npz", **arrays), "too short", "need at "
          "least 2")


def test_missing_file(tmp_path):
  with pytest.raises(FileNotFoundError):
    amass.load_amass(str(tmp_path / "nope.npz"))


# ----------------------------------------------------------------------------
# Directory import and the CLI.


def test_empty_dir(tmp_path):
  (tmp_path / "sub").mkdir()
  with pytest.raises(FileNotFoundError, match="no .npz files found"):
    amass.import_amass_dir(tmp_path, tmp_path / "lib.npz", progress=False)
  with pytest.raises(FileNotFoundError, match="no such directory"):
    amass.import_amass_dir(tmp_path / "x", tmp_path / "lib.npz",
                           progress=False)
  assert not (tmp_path / "lib.npz").exists()


def test_dir_with_only_bad_files(tmp_path):
  path = _bad(tmp_path / "d", drop=("trans",))
  with pytest.raises(ValueError, match="none of the 1 .npz files") as info:
    amass.import_amass_dir(tmp_path / "d", tmp_path / "lib.npz",
                           progress=False)
  assert path in str(info.value) and "'trans'" in str(info.value)
  assert not (tmp_path / "lib.npz").exists()


def test_dir_with_one_good_one_bad(tmp_path, amass_dir):
  src = tmp_path / "src"
  good = _write(src / "a" / "good.npz", **_good_arrays())
  bad = _bad(src / "b", poses=np.zeros((61, 70)))
  out = tmp_path / "out" / "lib.npz"
  lib, skipped = amass.import_amass_dir(src, out, progress=False)
  assert lib.names == (os.path.join("a", "good"),)
  assert int(lib.lengths[0]) == N_OUT
  assert [p for p, _ in skipped] == [bad]
  assert "key 'poses'" in skipped[0][1]
  loaded = library.load(str(out))
  np.testing.assert_array_equal(loaded.qpos, lib.qpos)
  np.testing.assert_allclose(loaded.qpos[0, :N_OUT],
                             amass.load_amass(good).qpos)


def test_cli_import_and_info(tmp_path, amass_dir, capsys):
  src, refs = amass_dir
  out = tmp_path / "lib.npz"
  assert cli.main(["data", "import-amass", str(src), str(out),
                   "--no-progress", "--test-fraction", "0.25"]) == 0
  text = capsys.readouterr().out
  assert f"imported {len(refs)} clips, {len(refs) * N_OUT} frames" in text
  assert "skipped 0 files" in text
  assert cli.main(["data", "info", str(out)]) == 0
  text = capsys.readouterr().out
  assert f"{len(refs)} clips, {len(refs) * N_OUT} frames" in text
  assert "none=4" in text and "sit=0" in text
  assert "train: 3 clips" in text and "test: 1 clips" in text
  # Re-importing into the same tree does not read the library as AMASS.
  lib2 = tmp_path / "again.npz"
  os.replace(out, src / "lib.npz")
  try:
    assert cli.main(["data", "import-amass", str(src), str(src / "lib.npz"),
                     "--no-progress"]) == 0
    assert "skipped 0 files" in capsys.readouterr().out
  finally:
    os.replace(src / "lib.npz", lib2)


def test_cli_errors(tmp_path, capsys):
  src = tmp_path / "src"
  bad = _bad(src, drop=("mocap_framerate",))
  assert cli.main(["data", "import-amass", str(src), str(tmp_path / "o.npz"),
                   "--no-progress"]) == 2
  err = capsys.readouterr().err
  assert bad in err and "mocap_framerate" in err
  assert cli.main(["data", "info", str(tmp_path / "nope.npz")]) == 2
  assert "nope.npz" in capsys.readouterr().err
