"""The on-disk egocentric dataset: build, authors' reader round trip, splits,
manifest files, relative poses. The tiny dataset fixture (32x32, 3 short
clips) is built once per session and shared with test_features.py.
Skipped without a headless GL backend."""

import dataclasses
import functools
import os

import numpy as np
import pytest

from conftest import require_gl

from egokin import dataset
from egokin.motion import authors

SIZE = 32
FRAMES = 24


def tiny_library():
  """3 short clips: walk (train), push (train), crouch (test)."""
  from egokin.motion import library, synth
  clips = []
  for i, kind in enumerate(("walk", "push", "crouch")):
    c = synth.synthesize(kind, 1, 0.6, 0.8, name=f"{kind}-{i:02d}")
    n = min(FRAMES, c.num_frames)
    clips.append(dataclasses.replace(
        c, qpos=c.qpos[:n], qvel=c.qvel[:n], body_pos=c.body_pos[:n],
        body_quat=c.body_quat[:n], head_pose=c.head_pose[:n],
        obj_pose=None if c.obj_pose is None else c.obj_pose[:n]))
  return library.from_clips(clips, split=("train", "train", "test"))


@functools.lru_cache(maxsize=None)
def build_tiny_dataset(root: str) -> str:
  """`tiny_library()` at 32x32 in root."""
  out = os.path.join(root, "tiny_dataset")
  dataset.build_dataset(tiny_library(), out,
                        dataset.DatasetConfig(size=SIZE, seed=3),
                        progress=False)
  return out


@pytest.fixture(scope="session")
def tiny_dataset(tmp_path_factory):
  require_gl()
  return build_tiny_dataset(str(tmp_path_factory.getbasetemp()))


def test_round_trip_through_authors_reader(tiny_dataset):
  raw = dataset.read_manifest_json(tiny_dataset)
  ds = authors.read_authors_dataset(
      os.path.join(tiny_dataset, raw["dataset"]),
      os.path.join(tiny_dataset, raw["meta"]))
  assert ds.train == ("walk-00", "push-01")
  assert ds.test == ("crouch-02",)
  assert ds.fps == 30.0
  for name, take in ds.takes.items():
    t = take["qpos"].shape[0]
    for key, value in take.items():
      if isinstance(value, np.ndarray):
        assert value.shape[0] == t, (name, key)
    assert take["head_vels"].shape == (t, 6)
    assert take["obj_pose"].shape == (t, 7)
    assert take["wbpos"].shape == (t, 72)
    np.testing.assert_allclose(np.linalg.norm(take["cam_pose"][:, 3:], axis=1),
                               1.0, atol=1e-5)
  push = ds.takes["push-01"]
  assert push["obj_class"] == 1
  np.testing.assert_array_equal(push["action_one_hot"][:, 1], 1.0)
  walk = ds.takes["walk-00"]
  assert walk["obj_class"] == -1
  np.testing.assert_array_equal(walk["obj_pose"], 0.0)
  np.testing.assert_array_equal(walk["action_one_hot"], 0.0)
  # The detector noise moved the box estimate, but only by centimetres.
  err = np.linalg.norm(push["obj_pose"][:, :3] - push["obj_pose_gt"][:, :3],
                       axis=1)
  assert 0.0 < err.max() < 0.2


def test_load_dataset_manifest_files(tiny_dataset):
  from egokin.observe import camera, video
  ds, manifest = dataset.load_dataset(tiny_dataset)
  assert list(manifest.takes) == list(ds.takes)
  assert manifest.flow_config().width == SIZE
  for name, files in manifest.takes.items():
    t = ds.takes[name]["qpos"].shape[0]
    assert files.frames == t
    assert files.split == ("test" if name in ds.test else "train")
    assert video.read_video(files.video).shape == (t, SIZE, SIZE, 3)
    assert dataset.take_flow(files).shape == (t, SIZE, SIZE, 2)
    traj = camera.read_trajectory(files.camera)
    np.testing.assert_allclose(traj.pose, ds.takes[name]["cam_pose"],
                               atol=1e-6)


def test_authors_pickle_loads_alike(tiny_dataset):
  raw = dataset.read_manifest_json(tiny_dataset)
  ds, manifest = dataset.load_dataset(
      os.path.join(tiny_dataset, raw["dataset"]),
      meta=os.path.join(tiny_dataset, raw["meta"]))
  assert ds.train == ("walk-00", "push-01")
  assert manifest.takes["crouch-02"].split == "test"
  assert manifest.takes["crouch-02"].flow is None
  # The command line's --data form of the same files.
  spec, _ = dataset.load_dataset(
      f"{os.path.join(tiny_dataset, raw['dataset'])},"
      f"meta={os.path.join(tiny_dataset, raw['meta'])}")
  assert spec.train == ds.train and spec.test == ds.test


def test_parse_data_spec(tmp_path):
  assert dataset.parse_data_spec("d.pkl") == ("d.pkl", {})
  assert dataset.parse_data_spec("d.pkl,meta=m.json,features=f.pkl") == (
      "d.pkl", {"meta": "m.json", "features": "f.pkl"})
  odd = tmp_path / "a,b"  # an existing path is taken whole
  odd.mkdir()
  assert dataset.parse_data_spec(str(odd)) == (str(odd), {})
  for bad in ("d.pkl,metadata=m.json", "d.pkl,meta=a,meta=b", "d.pkl,meta=",
              "d.pkl,m.json"):
    with pytest.raises(ValueError, match="expected PATH"):
      dataset.parse_data_spec(bad)


def test_load_dataset_errors(tmp_path):
  with pytest.raises(FileNotFoundError, match="nowhere"):
    dataset.load_dataset(tmp_path / "nowhere")
  with pytest.raises(FileNotFoundError, match="manifest.json"):
    dataset.load_dataset(tmp_path)


def test_relative_pose():
  s = np.sqrt(0.5)
  frame = np.array([[1.0, 2.0, 0.0, s, 0.0, 0.0, s]])  # yaw +90 deg
  pose = np.array([[1.0, 3.0, 1.0, s, 0.0, 0.0, s]])
  rel = dataset.relative_pose(frame, pose)
  np.testing.assert_allclose(rel, [[1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]],
                             atol=1e-6)
  assert np.all(dataset.relative_pose(frame, np.zeros((1, 7))) == 0.0)


def test_camera_csv_reads_back_and_none_when_disabled(tmp_path):
  """A take's camera CSV reads back its poses; the "disabled" preset (all
  zeros, no trajectory) writes none."""
  from egokin.observe import camera
  n = 12
  cam = np.tile([0.0, 0.0, 1.6, 1.0, 0.0, 0.0, 0.0], (n, 1))
  cam[:, 0] = np.arange(n) / 30.0
  path = dataset.write_camera_csv(str(tmp_path), "sit/01", cam,
                                  dataset.DatasetConfig())
  assert os.path.basename(path).endswith(".csv")
  np.testing.assert_allclose(camera.read_trajectory(path).pose, cam,
                             atol=1e-7)
  assert dataset.write_camera_csv(
      str(tmp_path), "sit-02", np.zeros((n, 7)),
      dataset.DatasetConfig(camera_noise="disabled")) is None
  assert not os.path.exists(tmp_path / "sit-02.csv")


def test_config_checks():
  with pytest.raises(ValueError, match="camera error preset"):
    dataset.DatasetConfig(camera_noise="gps")
  with pytest.raises(ValueError, match="object noise"):
    dataset.DatasetConfig(object_noise="lidar")
  with pytest.raises(ValueError, match="size"):
    dataset.DatasetConfig(size=0)


def test_kinds_subset_is_the_whole_librarys_take(tiny_dataset, tmp_path):
  """--kinds renders only the named clips, each with the seeds of its index
  in the library: the subset's push take is the full dataset's, video and
  noisy camera / object estimates alike."""
  from egokin.observe import video
  full, full_manifest = dataset.load_dataset(tiny_dataset)
  lib = tiny_library()
  out = str(tmp_path / "push_only")
  manifest = dataset.build_dataset(
      lib, out, dataset.DatasetConfig(size=SIZE, seed=3, kinds=("push",)),
      progress=False)
  assert list(manifest.takes) == ["push-01"]
  sub, _ = dataset.load_dataset(out)
  assert sub.train == ("push-01",) and sub.test == ()
  for key in ("cam_pose", "obj_pose", "qpos", "head_vels"):
    np.testing.assert_array_equal(sub.takes["push-01"][key],
                                  full.takes["push-01"][key], err_msg=key)
  np.testing.assert_array_equal(
      video.read_video(manifest.takes["push-01"].video),
      video.read_video(full_manifest.takes["push-01"].video))
  with pytest.raises(ValueError, match="sit"):
    dataset.build_dataset(lib, str(tmp_path / "none"),
                          dataset.DatasetConfig(size=SIZE, kinds=("sit",)),
                          progress=False)
  with pytest.raises(ValueError, match="kinds"):
    dataset.DatasetConfig(kinds=())


def test_error_model_presets_and_overrides_reach_the_cli():
  """Every camera / object preset (the no-camera ablation's "disabled"
  too) and field overrides are reachable from `egokin synth dataset`; bad
  keys and values name the field."""
  from egokin import cli
  from egokin.dataset import DatasetConfig
  args = cli.build_parser().parse_args(
      ["synth", "dataset", "--motions", "m.npz", "--out", "d",
       "--camera-noise", "disabled", "--object-noise", "detector_strong",
       "--object-error", "dropout=0.4", "--camera-error", "pos_noise=0.0"])
  cfg = DatasetConfig(camera_noise=args.camera_noise,
                      object_noise=args.object_noise,
                      camera_error=tuple(args.camera_error),
                      object_error=tuple(args.object_error))
  assert cfg.camera_error_config().disabled
  obj = cfg.object_error_config()
  assert (obj.dropout, obj.pos_std) == (0.4, 0.08)  # override, preset
  vio = DatasetConfig(camera_error=("pos_drift=0.05", "yaw_drift=0"))
  got = vio.camera_error_config()
  assert (got.pos_drift, got.yaw_drift, got.pos_noise) == (0.05, 0.0, 0.003)
  with pytest.raises(ValueError, match="unknown ObjectNoiseConfig key"):
    DatasetConfig(object_error=("drop=0.1",))
  with pytest.raises(ValueError, match="pos_drift must be finite and >= 0"):
    DatasetConfig(camera_error=("pos_drift=-1",))
