"""Tests for egokin.motion.authors: the authors' per-take dataset pickle."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import shlex

import numpy as np
import pytest

from egokin import io as eio
from egokin.motion import authors


def _write(*args, **kwargs):
  """The layout's tests: random arrays, frames written as they are (the
  authors' frames conversion: tests/test_convention.py)."""
  return authors.write_authors_dataset(*args, **{"convention": "egokin",
                                                 **kwargs})


def _read(*args, **kwargs):
  return authors.read_authors_dataset(*args, **{"convention": "egokin",
                                                **kwargs})


def _make_take(rng, action, num_frames, num_objects=1, dtype=np.float64,
               features=True):
  t, k = num_frames, num_objects
  take = {
      "qpos": rng.normal(size=(t, 76)).astype(dtype),
      "qvel": rng.normal(size=(t, 75)).astype(dtype),
      "head_pose": rng.normal(size=(t, 7)).astype(dtype),
      "head_vels": rng.normal(size=(t, 6)).astype(dtype),
      "obj_pose": rng.normal(size=(t, 7 * k)).astype(dtype),
      "obj_head_relative_poses": rng.normal(size=(t, 7 * k)).astype(dtype),
      "action_one_hot": authors.make_action_one_hot(action, t),
      "wbpos": rng.normal(size=(t, 72)).astype(dtype),
      "wbquat": rng.normal(size=(t, 96)).astype(dtype),
      "bquat": rng.normal(size=(t, 96)).astype(dtype),
      # Non-array extras the authors keep; they must survive a round trip.
      "of_files": [f"fpv_of/{action}/{i:05d}.npy" for i in range(t)],
      "action": action,
  }
  if features:
    take["of_features"] = rng.normal(size=(t, 512)).astype(np.float32)
  return take


@pytest.fixture(name="takes")
def _takes():
  rng = np.random.default_rng(0)
  return {
      "sit-01": _make_take(rng, "sit", 5),
      "push-01": _make_take(rng, "push", 7, num_objects=2, dtype=np.float32),
      "avoid-02": _make_take(rng, "avoid", 4),
      "step-03": _make_take(rng, "step", 6),
  }


def _assert_takes_equal(expected, actual):
  assert list(actual) == list(expected)
  for name, take in expected.items():
    assert set(actual[name]) == set(take), name
    for key, value in take.items():
      got = actual[name][key]
      if isinstance(value, np.ndarray):
        assert got.dtype == value.dtype and got.shape == value.shape
        np.testing.assert_array_equal(got, value)
      else:
        assert got == value


# ----------------------------------------------------------------------------
# Round trips.


def test_round_trip_with_json_meta(tmp_path, takes):
  data, meta = tmp_path / "data.pkl", tmp_path / "meta.json"
  _write(data, takes, meta, train=["sit-01", "push-01"],
                                test=["step-03", "avoid-02"])
  ds = _read(data, meta)
  assert isinstance(ds, authors.AuthorsDataset)
  _assert_takes_equal(takes, ds.takes)
  assert ds.train == ("sit-01", "push-01")
  assert ds.test == ("step-03", "avoid-02")
  assert ds.fps == 30.0
  assert list(ds.split("test")) == ["step-03", "avoid-02"]
  assert json.loads(meta.read_text()) == {
      "train": ["sit-01", "push-01"], "test": ["step-03", "avoid-02"],
      "fps": 30.0}
  # Plain pickle protocol 4, readable without egokin.
  with open(data, "rb") as f:
    assert f.read(2) == b"\x80\x04"
  with pytest.raises(dataclasses.FrozenInstanceError):
    ds.train = ()  # type: ignore[misc]


def test_round_trip_with_yaml_meta(tmp_path, takes):
  yaml = pytest.importorskip("yaml")
  data, meta = tmp_path / "data.pkl", tmp_path / "meta.yml"
  _write(data, takes, meta, train=["sit-01"],
                                test=["push-01"], fps=25)
  assert yaml.safe_load(meta.read_text())["train"] == ["sit-01"]
  ds = _read(data, meta)
  assert (ds.train, ds.test, ds.fps) == (("sit-01",), ("push-01",), 25.0)


def test_reads_the_authors_yaml_meta_layout(tmp_path, takes):
  pytest.importorskip("yaml")
  data, meta = tmp_path / "data.pkl", tmp_path / "meta_subject_01.yaml"
  _write(data, takes)
  meta.write_text("capture:\n  fps: 30\nvideo_mocap_sync: {}\n"
                  "takes:\n  train:\n    - sit-01\n    - push-01\n"
                  "  test:\n    - step-03\n")
  ds = _read(data, meta)
  assert (ds.train, ds.test, ds.fps) == (("sit-01", "push-01"), ("step-03",),
                                         30.0)


def test_test_only_meta_and_no_meta(tmp_path, takes):
  data, meta = tmp_path / "data.pkl", tmp_path / "meta.json"
  _write(data, takes)
  ds = _read(data)
  assert (ds.train, ds.test) == ((), ())
  meta.write_text(json.dumps({"test": list(takes)}))
  ds = _read(data, meta)
  assert (ds.train, ds.test) == ((), tuple(takes))


def test_round_trip_with_separate_features_file(tmp_path, takes):
  data, feats = tmp_path / "data.pkl", tmp_path / "of_feats.p"
  _write(data, takes, features_path=feats)
  stored = eio.safe_pickle_load(data)
  assert all("of_features" not in take for take in stored.values())
  features = eio.safe_pickle_load(feats)
  assert set(features) == set(takes)
  np.testing.assert_array_equal(features["sit-01"],
                                takes["sit-01"]["of_features"])
  ds = _read(data, features_path=feats)
  _assert_takes_equal(takes, ds.takes)


def test_features_file_errors(tmp_path, takes):
  data, feats = tmp_path / "data.pkl", tmp_path / "feats.pkl"
  no_feats = {n: {k: v for k, v in t.items() if k != "of_features"}
              for n, t in takes.items()}
  _write(data, no_feats)
  features = {n: t["of_features"] for n, t in takes.items()}
  features["extra-take"] = np.zeros((3, 512))  # ignored
  eio.atomic_pickle_dump(feats, features)
  ds = _read(data, features_path=feats)
  assert ds.takes["sit-01"]["of_features"].shape == (5, 512)

  del features["avoid-02"]
  eio.atomic_pickle_dump(feats, features)
  with pytest.raises(ValueError, match=r"feats.pkl: no features for take "
                     r"'avoid-02'"):
    _read(data, features_path=feats)

  features["avoid-02"] = np.zeros((3, 512))  # the take has 4 frames
  eio.atomic_pickle_dump(feats, features)
  with pytest.raises(ValueError, match=r"feats.pkl: take 'avoid-02': key "
                     r"'of_features': expected shape \(T, 512\) with T=4, "
                     r"got \(3, 512\)"):
    _read(data, features_path=feats)

  _write(data, takes)  # features inline as well
  with pytest.raises(ValueError, match="keep only one"):
    _read(data, features_path=feats)

  with pytest.raises(ValueError, match=r"take 'sit-01': missing key "
                     r"'of_features'"):
    _write(data, no_feats, features_path=feats)


# ----------------------------------------------------------------------------
# Validation errors.


def _write_raw(path, takes):
  """Writes a dataset pickle without the writer's validation."""
  with open(path, "wb") as f:
    pickle.dump(takes, f, protocol=4)


def _expect_read_error(tmp_path, takes, pattern):
  path = tmp_path / "bad.pkl"
  _write_raw(path, takes)
  with pytest.raises(ValueError, match=pattern) as e:
    _read(path)
  assert str(e.value).startswith(f"{path}: ")
  # The writer refuses the same take before writing anything.
  out = tmp_path / "out.pkl"
  with pytest.raises(ValueError, match=pattern):
    _write(out, takes)
  assert not out.exists()


def test_wrong_qpos_shape(tmp_path, takes):
  takes["sit-01"]["qpos"] = np.zeros((5, 75))
  _expect_read_error(tmp_path, takes, r"take 'sit-01': key 'qpos': expected "
                     r"shape \(T, 76\), got \(5, 75\)$")


def test_nan_value(tmp_path, takes):
  takes["push-01"]["head_pose"][2, 3] = np.nan
  _expect_read_error(tmp_path, takes, r"take 'push-01': key 'head_pose': "
                     r"contains 1 non-finite value \(first at index \(2, 3\)\)")


def test_missing_key(tmp_path, takes):
  del takes["avoid-02"]["qvel"]
  _expect_read_error(tmp_path, takes,
                     r"take 'avoid-02': missing key 'qvel' \(found: ")


def test_mismatched_frame_counts(tmp_path, takes):
  takes["step-03"]["qvel"] = takes["step-03"]["qvel"][:-1]
  _expect_read_error(tmp_path, takes, r"take 'step-03': key 'qvel': expected "
                     r"shape \(T, 75\) with T=6, got \(5, 75\)")


def test_optional_key_wrong_shape(tmp_path, takes):
  takes["sit-01"]["wbpos"] = np.zeros((5, 24, 3))
  _expect_read_error(tmp_path, takes, r"key 'wbpos': expected shape "
                     r"\(T, 72\) with T=5, got \(5, 24, 3\)")


def test_integer_dtype(tmp_path, takes):
  takes["sit-01"]["head_vels"] = np.zeros((5, 6), np.int64)
  _expect_read_error(tmp_path, takes, r"key 'head_vels': expected a floating "
                     r"array")


def test_object_pose_width_and_count(tmp_path, takes):
  takes["sit-01"]["obj_pose"] = np.zeros((5, 8))
  _expect_read_error(tmp_path, takes, r"key 'obj_pose': expected shape "
                     r"\(T, 7\*K\) with K >= 1 objects .* got \(5, 8\)")
  takes["sit-01"]["obj_pose"] = np.zeros((5, 14))  # 2 objects vs 1
  _expect_read_error(tmp_path, takes,
                     r"key 'obj_head_relative_poses': expected shape "
                     r"\(T, 7\*K\) with T=5, K=2 .* got \(5, 7\)")


def test_action_one_hot_must_be_one_hot(tmp_path, takes):
  takes["sit-01"]["action_one_hot"][3] = [1.0, 1.0, 0.0, 0.0]
  _expect_read_error(tmp_path, takes, r"key 'action_one_hot': expected "
                     r"one-hot rows .* row 3 is \[1.0, 1.0, 0.0, 0.0\]")


def test_empty_take(tmp_path, takes):
  takes["sit-01"] = {k: v[:0] if isinstance(v, np.ndarray) else v
                     for k, v in takes["sit-01"].items()}
  _expect_read_error(tmp_path, takes, r"key 'qpos': expected shape "
                     r"\(T, 76\) with T >= 1, got \(0, 76\)")


def test_top_level_layout(tmp_path):
  path = tmp_path / "bad.pkl"
  _write_raw(path, [np.zeros(3)])
  with pytest.raises(ValueError, match="expected a dict of takes"):
    _read(path)
  _write_raw(path, {"sit-01": np.zeros((3, 76))})
  with pytest.raises(ValueError, match=r"take 'sit-01': expected a dict"):
    _read(path)


def test_validate_take_returns_frames_and_names_source(takes):
  assert authors.validate_take("sit-01", takes["sit-01"]) == 5
  takes["sit-01"]["qpos"] = takes["sit-01"]["qpos"][:, :70]
  with pytest.raises(ValueError, match=r"^mocap.pkl: take 'sit-01': key "
                     r"'qpos': expected shape \(T, 76\), got \(5, 70\)$"):
    authors.validate_take("sit-01", takes["sit-01"], source="mocap.pkl")


def test_unsafe_extras_are_refused_by_the_writer(tmp_path, takes):
  takes["sit-01"]["meta"] = {"fn": os.path.join}
  with pytest.raises(ValueError, match=r"take 'sit-01': key 'meta': cannot "
                     r"store a function"):
    _write(tmp_path / "data.pkl", takes)


# ----------------------------------------------------------------------------
# Splits / meta errors.


def test_missing_meta_take_name(tmp_path, takes):
  data, meta = tmp_path / "data.pkl", tmp_path / "meta.json"
  _write(data, takes)
  meta.write_text(json.dumps({"train": ["sit-01"], "test": ["sit-09"]}))
  with pytest.raises(ValueError, match=r"meta.json: 'test' lists take "
                     r"'sit-09', which is not in .*data.pkl"):
    _read(data, meta)
  with pytest.raises(ValueError, match=r"'train' lists take 'nope-01'"):
    _write(data, takes, meta, train=["nope-01"])


def test_split_overlap_and_bad_meta(tmp_path, takes):
  data, meta = tmp_path / "data.pkl", tmp_path / "meta.json"
  with pytest.raises(ValueError, match=r"take 'sit-01' is listed in 'train' "
                     r"and again in 'test'"):
    _write(data, takes, meta, train=["sit-01"],
                                  test=["sit-01"])
  assert not data.exists() and not meta.exists()
  with pytest.raises(ValueError, match="no meta_path"):
    _write(data, takes, train=["sit-01"])
  _write(data, takes)
  meta.write_text("{not json")
  with pytest.raises(ValueError, match="meta.json: cannot parse meta file"):
    _read(data, meta)
  meta.write_text(json.dumps({"val": []}))
  with pytest.raises(ValueError, match="meta.json: missing keys 'train', "
                     "'test'"):
    _read(data, meta)
  meta.write_text(json.dumps({"train": "sit-01"}))
  with pytest.raises(ValueError, match="key 'train': expected a list"):
    _read(data, meta)
  meta.write_text(json.dumps({"train": [], "fps": -1}))
  with pytest.raises(ValueError, match="key 'fps': expected a positive"):
    _read(data, meta)


# ----------------------------------------------------------------------------
# Unsafe / corrupt files and atomicity.


class _Payload:

  def __init__(self, marker):
    self.marker = marker

  def __reduce__(self):
    return os.system, (f"touch {shlex.quote(str(self.marker))}",)


def test_malicious_dataset_is_refused(tmp_path, takes):
  marker = tmp_path / "PWNED"
  takes["sit-01"]["meta"] = _Payload(marker)
  path = tmp_path / "data.pkl"
  _write_raw(path, takes)
  with pytest.raises(eio.UnsafePickleError, match=r"data.pkl: refusing to "
                     r"load global '(posix|nt|os).system'"):
    _read(path)
  assert not marker.exists()


def test_truncated_dataset(tmp_path, takes):
  path = tmp_path / "data.pkl"
  _write(path, takes)
  path.write_bytes(path.read_bytes()[:1000])
  with pytest.raises(ValueError, match=r"data.pkl: truncated or corrupt"):
    _read(path)


def test_failed_write_keeps_old_dataset(tmp_path, takes):
  path = tmp_path / "data.pkl"
  _write(path, takes)
  before = path.read_bytes()
  takes["sit-01"]["qvel"] = np.zeros((5, 74))
  with pytest.raises(ValueError):
    _write(path, takes)
  assert path.read_bytes() == before


def test_helpers():
  assert authors.ACTIONS == ("sit", "push", "avoid", "step")
  assert authors.action_of_take("avoid-12") == "avoid"
  with pytest.raises(ValueError):
    authors.action_of_take("1213_take_46")
  np.testing.assert_array_equal(authors.make_action_one_hot("step", 2),
                                [[0, 0, 0, 1], [0, 0, 0, 1]])
