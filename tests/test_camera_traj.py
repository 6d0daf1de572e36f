"""Camera trajectories (error model, CSV, head velocities) and object inputs."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egokin.io import FileFormatError
from egokin.observe import camera
from egokin.observe import objects as obs_objects


def _walk(n=90, fps=30.0, seed=0):
  """A head walking along -y at 1 m/s, turning slowly and nodding."""
  t = np.arange(n) / fps
  pos = np.stack([0.1 * np.sin(t), -t, 1.6 + 0.02 * np.sin(6 * t)], -1)
  r = Rotation.from_euler("zx", np.stack([0.3 * t, 0.1 * np.sin(3 * t)], -1))
  q = r.as_quat()[:, [3, 0, 1, 2]]
  return np.concatenate([pos, q], -1)


def test_none_preset_is_ground_truth_and_disabled_is_zeros():
  pose = _walk()
  est = camera.estimate_head_pose(pose, camera.camera_error_preset("none"), 1)
  np.testing.assert_array_equal(est, pose)
  off = camera.estimate_head_pose(pose, camera.camera_error_preset("disabled"))
  assert off.shape == pose.shape and not off.any()
  assert not camera.head_velocities(off).any()
  with pytest.raises(ValueError, match="unknown camera error preset"):
    camera.camera_error_preset("perfect")
  with pytest.raises(ValueError, match="pos_drift"):
    camera.CameraErrorConfig(pos_drift=-1.0)


def test_drift_grows_with_time():
  fps, n = 30.0, 301
  pose = np.tile([0.0, 0.0, 1.6, 1.0, 0.0, 0.0, 0.0], (n, 1))
  cfg = camera.CameraErrorConfig(pos_drift=0.02, yaw_drift=0.01)
  errs = np.stack([camera.estimate_head_pose(pose, cfg, s, fps) - pose
                   for s in range(200)])
  pos_std = errs[:, :, :3].std(axis=0).mean(-1)  # (T,)
  yaw = 2 * np.arctan2(errs[:, :, 6], 1 + errs[:, :, 3])  # qw, qz of yaw only
  i1, i10 = int(1 * fps), int(10 * fps)
  assert pos_std[i10] > 2 * pos_std[i1]
  # Random walk: std ~ sigma sqrt(t), within sampling error.
  assert pos_std[i10] == pytest.approx(0.02 * np.sqrt(10), rel=0.2)
  assert yaw[:, i10].std() > 2 * yaw[:, i1].std()
  assert np.abs(errs[:, 0]).max() < 1e-12  # starts aligned


def test_yaw_drift_bends_the_path():
  pose = _walk(300)
  cfg = camera.CameraErrorConfig(yaw_drift=0.05)
  est = camera.estimate_head_pose(pose, cfg, 0)
  # Step lengths are preserved by a pure yaw drift, positions are not.
  def steps(p):
    return np.linalg.norm(np.diff(p[:, :3], axis=0), axis=1)
  np.testing.assert_allclose(steps(est), steps(pose), atol=1e-5)
  assert np.abs(est[-1, :2] - pose[-1, :2]).max() > 1e-3
  np.testing.assert_allclose(np.linalg.norm(est[:, 3:], axis=1), 1.0,
                             atol=1e-6)


def test_csv_round_trip(tmp_path):
  pose = _walk()
  path = tmp_path / "traj.csv"
  camera.write_trajectory(path, pose)
  assert path.read_text().splitlines()[0] == "time,x,y,z,qw,qx,qy,qz"
  traj = camera.read_trajectory(path)
  np.testing.assert_allclose(traj.time, np.arange(len(pose)) / 30.0, atol=1e-9)
  np.testing.assert_allclose(traj.pose, pose, atol=1e-7)


def test_csv_at_another_rate_is_resampled_to_30fps(tmp_path):
  pose60 = _walk(121, fps=60.0)
  path = tmp_path / "traj60.csv"
  camera.write_trajectory(path, pose60, fps=60.0)
  traj = camera.read_trajectory(path)
  assert traj.pose.shape == (61, 7)
  np.testing.assert_allclose(np.diff(traj.time), 1 / 30.0, atol=1e-9)
  # Every other 60 fps sample lands exactly on the 30 fps grid.
  np.testing.assert_allclose(traj.pose, pose60[::2], atol=1e-5)
  # Between samples: linear in position, on the unit sphere in rotation.
  half = camera.resample_poses(np.array([0.0, 1.0]), pose60[:2],
                               np.array([0.5]))
  np.testing.assert_allclose(half[0, :3], pose60[:2, :3].mean(0), atol=1e-9)
  assert np.linalg.norm(half[0, 3:]) == pytest.approx(1.0, abs=1e-6)


def test_csv_at_29_97_hz_is_resampled_and_epoch_times_survive(tmp_path):
  """A 29.97 Hz track (one pose per frame of a phone video) steps within
  0.1% of 1/30 s but drifts a frame from the 30 fps grid every 1,000
  samples: it is resampled onto the grid, not read as 30 fps. Unix-epoch
  times are written to the microsecond and read back."""
  n = 2000
  t = 1.7e9 + np.arange(n) / 29.97
  pose = _walk(n, fps=29.97)
  path = tmp_path / "ntsc.csv"
  camera.write_trajectory(path, pose, times=t)
  assert not camera.is_at_rate(t)
  assert camera.is_at_rate(t[:8])  # 8 samples drift < 1% of a frame
  traj = camera.read_trajectory(path)
  assert len(traj.time) == int((t[-1] - t[0]) * 30.0 + 1e-9) + 1 == 2002
  np.testing.assert_allclose(traj.time - t[0], np.arange(2002) / 30.0,
                             atol=2e-6)
  # The last 30 fps frame holds the pose of its own time, not of row 2001.
  k = 2001
  src = (traj.time[k] - t[0]) * 29.97
  lo = int(np.floor(src))
  frac = src - lo
  want = (1 - frac) * pose[lo, :3] + frac * pose[min(lo + 1, n - 1), :3]
  np.testing.assert_allclose(traj.pose[k, :3], want, atol=1e-5)


@pytest.mark.parametrize("body, match", [
    ("t,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n", "line 1: expected the header"),
    ("time,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0.1,0,0,0,1,0,0\n",
     "line 3: expected 8 columns"),
    ("time,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0.1,0,abc,0,1,0,0,0\n",
     r"line 3, column 3 \('y'\): 'abc' is not a number"),
    ("time,x,y,z,qw,qx,qy,qz\n0,0,0,nan,1,0,0,0\n",
     r"line 2, column 4 \('z'\): non-finite"),
    ("time,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n\n0,0,0,0,1,0,0,0\n",
     r"line 4, column 1 \('time'\): time 0 is not after"),
    ("time,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n0.1,0,0,0,0.5,0,0,0\n",
     r"line 3, columns 5-8 \(qw,qx,qy,qz\): quaternion norm 0.5"),
    ("time,x,y,z,qw,qx,qy,qz\n", "no data rows"),
    ("", "line 1: expected the header"),
])
def test_bad_csv_errors_name_file_and_line(tmp_path, body, match):
  path = tmp_path / "bad.csv"
  path.write_text(body)
  with pytest.raises(FileFormatError, match=match) as e:
    camera.read_trajectory(path)
  assert str(path) in str(e.value)


def test_missing_csv(tmp_path):
  with pytest.raises(FileNotFoundError, match="nope.csv"):
    camera.read_trajectory(tmp_path / "nope.csv")


def test_head_velocities_match_the_authors_definition():
  fps = 30.0
  pose = _walk(10, fps)
  v = camera.head_velocities(pose, fps)
  assert v.shape == (10, 6)
  np.testing.assert_allclose(v[-1], v[-2])
  # Independent scipy computation for one frame.
  t = 4
  q0, q1 = (Rotation.from_quat(pose[i, [4, 5, 6, 3]]) for i in (t, t + 1))
  hq = pose[t, 3:] * [1, 0, 0, 1]
  heading = Rotation.from_quat((hq / np.linalg.norm(hq))[[1, 2, 3, 0]])
  lin = heading.inv().apply((pose[t + 1, :3] - pose[t, :3]) * fps)
  ang = q0.inv().apply((q1 * q0.inv()).as_rotvec() * fps)
  np.testing.assert_allclose(v[t, :3], lin, atol=1e-4)
  np.testing.assert_allclose(v[t, 3:], ang, atol=1e-4)
  world = camera.head_velocities(pose, fps, linear_frame="world")
  np.testing.assert_allclose(world[t, :3],
                             (pose[t + 1, :3] - pose[t, :3]) * fps, atol=1e-5)


# ----------------------------------------------------------------------------
# Object inputs.


def test_object_state_layout():
  pose = np.tile([1.0, -2.0, 0.0, -0.6, 0.0, 0.0, -0.8], (5, 1))
  s = obs_objects.object_state("box", pose)
  assert s.shape == (5, 11)
  np.testing.assert_array_equal(s[0, :4], [0, 1, 0, 0])
  np.testing.assert_array_equal(s[0, 4:7], [1, -2, 0])
  np.testing.assert_allclose(s[0, 7:], [0.6, 0, 0, 0.8])  # canonical qw >= 0
  s6 = obs_objects.object_state(2, pose, rotation="6d")
  assert s6.shape == (5, 13)
  m = Rotation.from_quat([0.0, 0.0, 0.8, 0.6]).as_matrix()
  np.testing.assert_allclose(s6[0, 7:], np.r_[m[:, 0], m[:, 1]], atol=1e-6)
  assert not obs_objects.object_state(None, pose).any()


def test_object_noise_and_dropout_hold_last_value():
  n = 400
  pose = np.tile([0.0, -1.5, 0.0, 1.0, 0.0, 0.0, 0.0], (n, 1))
  est, seen = obs_objects.estimate_object_pose(
      pose, obs_objects.ObjectNoiseConfig(), 0)
  np.testing.assert_allclose(est, pose)
  assert seen.all()
  cfg = obs_objects.ObjectNoiseConfig(pos_std=0.05, yaw_std=0.1, dropout=0.3)
  est, seen = obs_objects.estimate_object_pose(pose, cfg, 0)
  assert seen[0] and 0.6 < seen.mean() < 0.8
  assert est[:, :3].std(0)[:2] == pytest.approx([0.05, 0.05], rel=0.25)
  for t in np.flatnonzero(~seen):
    np.testing.assert_array_equal(est[t], est[t - 1])
  np.testing.assert_allclose(est[:, 4:6], 0.0, atol=1e-6)  # yaw only
  both, seen2 = obs_objects.estimate_object_pose(np.stack([pose, pose], 1),
                                                 cfg, 1)
  assert both.shape == (n, 2, 7) and seen2.shape == (n, 2)


def test_object_pose_string_and_csv(tmp_path):
  names, p = obs_objects.load_object_poses("0,-1.5,0,1,0,0,0", 4,
                                           name="chair")
  assert names == ("chair",) and p.shape == (4, 1, 7)
  with pytest.raises(ValueError, match="expected 7 comma-separated"):
    obs_objects.parse_pose_string("0,0,0,1,0,0")
  with pytest.raises(ValueError, match="quaternion"):
    obs_objects.parse_pose_string("0,0,0,2,0,0,0")
  with pytest.raises(ValueError, match="needs the object's name"):
    obs_objects.load_object_poses("0,-1.5,0,1,0,0,0", 4)
  path = tmp_path / "objs.csv"
  path.write_text("time,name,x,y,z,qw,qx,qy,qz\n"
                  "0,box,0,0,0.8,1,0,0,0\n"
                  "0,chair,0,-1.5,0,1,0,0,0\n"
                  "0.1,box,0.3,0,0.8,1,0,0,0\n")
  names, p = obs_objects.load_object_poses(path, 5)
  assert names == ("chair", "box")  # class order
  np.testing.assert_allclose(p[:, 1, 0], [0, 0.1, 0.2, 0.3, 0.3], atol=1e-6)
  np.testing.assert_allclose(p[:, 0, 1], -1.5)
  path.write_text("time,name,x,y,z,qw,qx,qy,qz\n0,sofa,0,0,0,1,0,0,0\n")
  with pytest.raises(FileFormatError, match=r"line 2, column 2 \('name'\)"):
    obs_objects.read_object_csv(path)


def test_video_inputs_read_objects_on_the_camera_clock(tmp_path, monkeypatch):
  """With a camera track whose clock starts at 100 s, frame k is at
  100 + k/30 s and an object CSV on that clock is read there; without a
  track, object times count from 0."""
  from egokin import estimate
  from egokin.features import extract
  n = 60
  feats = {"features": np.zeros((n, 4), np.float32),
           "camera_time": 100.0 + np.arange(n) / 30.0,
           "camera_pose": np.tile([0, 0, 1.6, 1, 0, 0, 0], (n, 1))}
  monkeypatch.setattr(extract, "video_features", lambda *a, **k: feats)
  path = tmp_path / "box.csv"
  path.write_text("time,name,x,y,z,qw,qx,qy,qz\n"
                  "100,box,0,0,0.8,1,0,0,0\n"
                  "102,box,2,0,0.8,1,0,0,0\n")
  got = estimate.video_inputs("v.mp4", "cam.csv", "box", str(path),
                              encoder=object())
  np.testing.assert_allclose(got["obj_pose"][[0, 30, 59], 0],
                             [0.0, 1.0, 59 / 30], atol=1e-5)
  path.write_text("time,name,x,y,z,qw,qx,qy,qz\n"
                  "0,box,0,0,0.8,1,0,0,0\n2,box,2,0,0.8,1,0,0,0\n")
  got = estimate.video_inputs("v.mp4", None, "box", str(path),
                              encoder=object())
  np.testing.assert_allclose(got["obj_pose"][[0, 30], 0], [0.0, 1.0],
                             atol=1e-5)
