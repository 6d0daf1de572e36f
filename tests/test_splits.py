"""The MoCap-like and real-world-like splits: tempo change against the
resampling it stands for, split libraries (sizes, seeds, tempos), and a
tiny `egokin synth splits` run whose manifests differ in exactly the
documented settings (rendering: skipped without a headless GL backend)."""

import argparse
import json
import os

import numpy as np
import pytest

from conftest import require_gl

from egokin import dataset, splits
from egokin.motion import synth
from egokin.observe import camera, objects


def test_change_tempo_hand_values():
  clip = synth.synthesize("push", 4, 2.0, 2.5)
  fast = splits.change_tempo(clip, 2.0)  # output frames = every 2nd input
  n = (clip.num_frames - 1) // 2 + 1
  assert fast.num_frames == n
  np.testing.assert_allclose(fast.qpos, clip.qpos[::2][:n], atol=1e-6)
  np.testing.assert_allclose(fast.obj_pose, clip.obj_pose[::2][:n],
                             atol=1e-6)
  np.testing.assert_allclose(fast.body_pos, clip.body_pos[::2][:n],
                             atol=1e-5)  # recomputed, not copied
  assert fast.action == clip.action and fast.obj_names == clip.obj_names
  slow = splits.change_tempo(clip, 0.5)  # a new frame between every two
  assert slow.num_frames == 2 * clip.num_frames - 1
  np.testing.assert_allclose(slow.qpos[1, :3],
                             0.5 * (clip.qpos[0, :3] + clip.qpos[1, :3]),
                             atol=1e-6)
  np.testing.assert_allclose(slow.obj_pose[2 * 7, :, :3],
                             clip.obj_pose[7, :, :3], atol=1e-6)
  # Twice as fast: twice the root speed.
  v = np.linalg.norm(clip.qvel[:-1, :2], axis=1).mean()
  v_fast = np.linalg.norm(fast.qvel[:-1, :2], axis=1).mean()
  assert v_fast == pytest.approx(2 * v, rel=0.05)
  assert splits.change_tempo(clip, 1.0) is clip
  with pytest.raises(ValueError, match="tempo must be > 0"):
    splits.change_tempo(clip, 0.0)


def test_split_libraries():
  lib, rec = splits.make_library(splits.MOCAP, 3, 2, 0, 0.5, 0.6)
  assert [r["split"] for r in rec].count("test") == 2
  assert lib.split == tuple(r["split"] for r in rec)
  assert all(r["tempo"] == 1.0 for r in rec)
  real, rrec = splits.make_library(splits.REAL, 0, 5, 0, 0.5, 0.6)
  assert set(real.split) == {"test"}
  assert all(0.8 <= r["tempo"] <= 1.25 for r in rrec)
  assert len({round(r["tempo"], 6) for r in rrec}) == 5
  assert {r["kind"] for r in rrec} <= set(splits.REAL.kinds)
  # Other seeds: no motion of the real split is one of the MoCap split.
  assert not {r["motion_seed"] for r in rec} & {r["motion_seed"]
                                                for r in rrec}
  with pytest.raises(ValueError, match="test-only split"):
    splits.make_library(splits.REAL, 1, 1, 0, 0.5, 0.6)
  with pytest.raises(ValueError, match="tempo_range"):
    splits.SplitConfig("x", "mocap", "vio", "detector", ("walk",), False,
                       tempo_range=(1.2, 1.0))
  with pytest.raises(ValueError, match="unknown camera error preset"):
    splits.SplitConfig("x", "mocap", "vio_x", "detector", ("walk",), False)


def test_a_split_without_takes_is_skipped(tmp_path, monkeypatch):
  built_dirs = []
  monkeypatch.setattr(splits.dataset_lib, "build_dataset",
                      lambda lib, d, *a, **k: built_dirs.append(d))
  m = splits.build_splits(str(tmp_path), 1, 1, 0, min_seconds=0.5,
                          max_seconds=0.6, max_frames=8, progress=False)
  assert list(m["datasets"]) == ["mocap"]
  assert built_dirs == [str(tmp_path / "mocap")]
  assert not (tmp_path / "real").exists()
  assert list(splits.read_splits(str(tmp_path))["datasets"]) == ["mocap"]
  with pytest.raises(ValueError, match="no takes to write"):
    splits.build_splits(str(tmp_path / "none"), 0, 0, 0, progress=False)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
  from egokin.commands import synth as synth_cmd
  require_gl()
  out = str(tmp_path_factory.mktemp("splits") / "splits")
  parser = argparse.ArgumentParser()
  synth_cmd.register(parser.add_subparsers(dest="command"))
  args = parser.parse_args(
      ["synth", "splits", "--out", out, "--n-train", "1", "--n-test", "1",
       "--n-real", "2", "--size", "32", "--min-seconds", "0.6",
       "--max-seconds", "0.7", "--max-frames", "16", "--features", "none",
       "--no-progress"])
  assert args.func(args) == 0
  return out


def test_manifests_differ_in_the_documented_settings(built):
  m = splits.read_splits(built)
  mocap, real = m["datasets"]["mocap"], m["datasets"]["real"]
  differ = {k for k in mocap["split"] if mocap["split"][k] != real["split"][k]}
  assert differ == {"name", "domain", "camera_noise", "object_noise",
                    "kinds", "test_only", "tempo_range", "seed_offset"}
  ds_differ = {k for k in mocap["dataset"]
               if mocap["dataset"][k] != real["dataset"][k]}
  assert ds_differ == {"domain", "camera_noise", "object_noise", "seed"}
  assert real["camera_error"] == {
      "pos_drift": 0.03, "yaw_drift": 0.012, "pos_noise": 0.009,
      "rot_noise": 0.012, "disabled": False}
  for k in ("pos_drift", "yaw_drift", "pos_noise", "rot_noise"):
    assert real["camera_error"][k] == pytest.approx(
        3 * mocap["camera_error"][k])
  assert real["object_error"]["pos_std"] > mocap["object_error"]["pos_std"]
  assert (mocap["n_train"], mocap["n_test"], real["n_train"],
          real["n_test"]) == (1, 1, 0, 2)
  assert mocap["features"] is None and m["size"] == 32
  assert m["max_frames"] == 16


def test_datasets_load_with_their_settings(built):
  errors = {}
  for name, split in (("mocap", splits.MOCAP), ("real", splits.REAL)):
    ds, manifest = dataset.load_dataset(os.path.join(built, name))
    assert manifest.settings["domain"] == split.domain
    assert manifest.settings["camera_noise"] == split.camera_noise
    assert manifest.settings["object_noise"] == split.object_noise
    assert len(ds.test) == (2 if name == "real" else 1)
    assert len(ds.train) == (0 if name == "real" else 1)
    for f in manifest.takes.values():
      assert os.path.isfile(f.video) and os.path.isfile(f.flow)
    rec = json.load(open(os.path.join(built, splits.SPLITS_FILE),
                         encoding="utf-8"))["datasets"][name]["takes"]
    assert [r["frames"] for r in rec] == [
        ds.takes[r["name"]]["qpos"].shape[0] for r in rec]
    cam = np.concatenate([t["cam_pose"][:, :3] - t["head_pose"][:, :3]
                          for t in ds.takes.values()])
    errors[name] = float(np.sqrt(np.mean(cam ** 2)))
  # 3x the per-frame noise and drift: clearly larger camera errors.
  assert errors["real"] > 1.5 * errors["mocap"]
  assert "vio_strong" in camera.CAMERA_ERROR_PRESETS
  assert "detector_strong" in objects.OBJECT_NOISE_PRESETS
