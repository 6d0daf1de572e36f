"""Tests for egokin.io: atomic writes, array validation, safe unpickling."""

from __future__ import annotations

import builtins
import collections
import json
import os
import pickle
import pickletools
import shlex
import stat
import warnings

import numpy as np
import pytest

from egokin import io as eio


def _no_temp_files(directory) -> bool:
  return not [p for p in os.listdir(directory) if p.endswith(".tmp")]


# ----------------------------------------------------------------------------
# Atomic writes.


def test_atomic_write_replaces_file(tmp_path):
  path = tmp_path / "out.bin"
  path.write_bytes(b"old")
  eio.atomic_write(path, lambda f: f.write(b"new"))
  assert path.read_bytes() == b"new"
  assert _no_temp_files(tmp_path)


def test_atomic_write_keeps_old_file_when_writer_raises(tmp_path):
  path = tmp_path / "out.bin"
  path.write_bytes(b"old content")

  def writer(f):
    f.write(b"partial")
    raise RuntimeError("boom")

  with pytest.raises(RuntimeError, match="boom"):
    eio.atomic_write(path, writer)
  assert path.read_bytes() == b"old content"
  assert _no_temp_files(tmp_path)


def test_atomic_write_creates_nothing_when_writer_raises(tmp_path):
  path = tmp_path / "new.txt"
  with pytest.raises(KeyError):
    with eio.atomic_open(path, "w") as f:
      f.write("partial")
      raise KeyError("boom")
  assert not path.exists()
  assert os.listdir(tmp_path) == []


def test_atomic_open_rejects_read_and_append_modes(tmp_path):
  for mode in ("r", "ab", "w+"):
    with pytest.raises(ValueError, match="mode"):
      with eio.atomic_open(tmp_path / "x", mode):
        pass


def test_atomic_write_keeps_permissions_of_replaced_file(tmp_path):
  path = tmp_path / "out.txt"
  path.write_text("old")
  os.chmod(path, 0o640)
  eio.atomic_write_text(path, "new")
  assert path.read_text() == "new"
  assert stat.S_IMODE(os.stat(path).st_mode) == 0o640


def test_new_file_gets_umask_permissions_not_0600(tmp_path):
  path = tmp_path / "out.txt"
  eio.atomic_write_text(path, "x")
  mask = os.umask(0o022)
  os.umask(mask)
  assert stat.S_IMODE(os.stat(path).st_mode) == 0o666 & ~mask
  # Writers that must go through a named temporary file of their own (the
  # mp4 writer, scene export) give the same bits.
  from egokin.model.scene import export
  from egokin.observe import video
  with video.video_writer(tmp_path / "v.mp4", 30.0, (16, 16)) as write:
    write(np.zeros((16, 16, 3), np.uint8))
  export(str(tmp_path / "scene.xml"))
  for name in ("v.mp4", "scene.xml"):
    assert stat.S_IMODE(os.stat(tmp_path / name).st_mode) == 0o666 & ~mask


def test_atomic_write_text_and_json(tmp_path):
  eio.atomic_write_text(tmp_path / "a.txt", "héllo\n")
  assert (tmp_path / "a.txt").read_text(encoding="utf-8") == "héllo\n"
  obj = {"a": [1, 2], "b": np.arange(3), "c": np.float32(0.5), "d": "x"}
  eio.atomic_write_json(tmp_path / "a.json", obj)
  assert json.loads((tmp_path / "a.json").read_text()) == {
      "a": [1, 2], "b": [0, 1, 2], "c": 0.5, "d": "x"}


def test_atomic_write_json_refuses_nan_and_keeps_old_file(tmp_path):
  path = tmp_path / "cfg.json"
  eio.atomic_write_json(path, {"lr": 1e-3})
  with pytest.raises(ValueError):
    eio.atomic_write_json(path, {"lr": float("nan")})
  assert json.loads(path.read_text()) == {"lr": 1e-3}
  assert _no_temp_files(tmp_path)


def test_atomic_save_npz_round_trip_at_exact_path(tmp_path):
  path = tmp_path / "take.data"  # no .npz suffix appended
  qpos = np.random.default_rng(0).normal(size=(5, 76))
  eio.atomic_save_npz(path, qpos=qpos, n=np.int64(3), path=np.zeros(2))
  assert os.listdir(tmp_path) == ["take.data"]
  with np.load(path) as npz:
    np.testing.assert_array_equal(npz["qpos"], qpos)
    assert int(npz["n"]) == 3
    assert npz["path"].shape == (2,)


def test_atomic_save_npz_refuses_object_arrays(tmp_path):
  with pytest.raises(ValueError, match="object arrays"):
    eio.atomic_save_npz(tmp_path / "x.npz", a=np.array([1, "a"], dtype=object))
  assert not (tmp_path / "x.npz").exists()


# ----------------------------------------------------------------------------
# Validation.


def test_check_array_shape_message():
  with pytest.raises(ValueError) as e:
    eio.check_array("take.npz", "qpos", np.zeros((100, 75)), ("T", 76))
  assert str(e.value) == (
      "take.npz: key 'qpos': expected shape (T, 76), got (100, 75)")


def test_check_array_rank_and_free_dims():
  eio.check_array("f", "a", np.zeros((3, 4, 5)), (None, 4, "N"))
  with pytest.raises(ValueError, match=r"expected shape \(\*, 4\), got \(4,\)"):
    eio.check_array("f", "a", np.zeros(4), (None, 4))
  with pytest.raises(ValueError, match=r"expected shape \(T,\), got \(\)"):
    eio.check_array("f", "a", np.zeros(()), ("T",))


def test_check_array_symbol_must_agree_within_and_across_arrays():
  eio.check_array("f", "sq", np.zeros((3, 3)), ("N", "N"))
  with pytest.raises(ValueError, match=r"expected shape \(N, N\)"):
    eio.check_array("f", "sq", np.zeros((3, 4)), ("N", "N"))
  dims = {}
  eio.check_array("take.npz", "qpos", np.zeros((100, 76)), ("T", 76), dims=dims)
  assert dims == {"T": 100}
  with pytest.raises(ValueError) as e:
    eio.check_array("take.npz", "qvel", np.zeros((99, 75)), ("T", 75),
                    dims=dims)
  assert str(e.value) == ("take.npz: key 'qvel': expected shape (T, 75) with "
                          "T=100, got (99, 75)")


def test_check_array_non_finite_values():
  arr = np.zeros((4, 3))
  arr[1, 2] = np.nan
  arr[2, 0] = np.inf
  arr[3, 1] = -np.inf
  with pytest.raises(ValueError) as e:
    eio.check_array("take.npz", "qpos", arr, ("T", 3))
  assert "take.npz: key 'qpos': contains 3 non-finite values" in str(e.value)
  assert "(1, 2)" in str(e.value)


def test_check_array_dtype_and_type():
  with pytest.raises(ValueError, match=r"key 'qpos': expected a floating "
                     r"array \(dtype kind 'f'\), got dtype int64"):
    eio.check_array("take.npz", "qpos", np.zeros((2, 3), np.int64), ("T", 3))
  eio.check_array("f", "ids", np.zeros(3, np.int32), ("T",), dtype_kind="iu")
  eio.check_array("f", "any", np.zeros(3, bool), ("T",), dtype_kind=None)
  with pytest.raises(ValueError, match="expected a numpy array .* got list"):
    eio.check_array("take.npz", "qpos", [[0.0] * 3], ("T", 3))


def test_require_keys_names_missing_keys():
  eio.require_keys("take.npz", {"a": 1, "b": 2}, ["a"])
  with pytest.raises(ValueError) as e:
    eio.require_keys("take.npz", {"qpos": 1}, ["qpos", "qvel", "head_pose"])
  assert str(e.value) == ("take.npz: missing keys 'qvel', 'head_pose' "
                          "(found: 'qpos')")
  with pytest.raises(ValueError, match="expected a mapping"):
    eio.require_keys("take.npz", [1, 2], ["qpos"])


def test_load_npz_validates(tmp_path):
  path = tmp_path / "take.npz"
  required = {"qpos": ("T", 76), "qvel": ("T", 75),
              "ids": eio.ArraySpec(("T",), "i")}
  eio.atomic_save_npz(path, qpos=np.zeros((5, 76)), qvel=np.zeros((5, 75)),
                      ids=np.arange(5), extra=np.ones(2))
  out = eio.load_npz(path, required, optional={"feat": ("T", 512)})
  assert set(out) == {"qpos", "qvel", "ids", "extra"}

  eio.atomic_save_npz(path, qpos=np.zeros((5, 76)), qvel=np.zeros((4, 75)),
                      ids=np.arange(5))
  with pytest.raises(ValueError, match=r"take.npz: key 'qvel': expected shape "
                     r"\(T, 75\) with T=5, got \(4, 75\)"):
    eio.load_npz(path, required)

  eio.atomic_save_npz(path, qpos=np.zeros((5, 76)))
  with pytest.raises(ValueError, match="take.npz: missing keys 'qvel', 'ids'"):
    eio.load_npz(path, required)

  eio.atomic_save_npz(path, qpos=np.zeros((5, 76)), qvel=np.zeros((5, 75)),
                      ids=np.arange(5), feat=np.zeros((5, 511)))
  with pytest.raises(ValueError, match=r"key 'feat': expected shape "
                     r"\(T, 512\) with T=5, got \(5, 511\)"):
    eio.load_npz(path, required, optional={"feat": ("T", 512)})


def test_load_npz_corrupt_file(tmp_path):
  path = tmp_path / "take.npz"
  eio.atomic_save_npz(path, qpos=np.zeros((50, 76)))
  path.write_bytes(path.read_bytes()[:300])
  with pytest.raises(eio.FileFormatError, match=r"take.npz: not a readable "
                     r"\.npz file"):
    eio.load_npz(path, {"qpos": ("T", 76)})
  with pytest.raises(FileNotFoundError):
    eio.load_npz(tmp_path / "missing.npz", {})


# ----------------------------------------------------------------------------
# Safe unpickling.


def _sample_objects():
  return {
      "f32": np.arange(12, dtype=np.float32).reshape(3, 4),
      "f64_fortran": np.asfortranarray(np.random.default_rng(0).normal(
          size=(3, 5))),
      "strided": np.arange(20.0).reshape(4, 5)[::2, 1:],
      "empty": np.zeros((0, 76)),
      "int": np.arange(5, dtype=np.int64),
      "bool": np.array([True, False]),
      "str": np.array(["ab", "c"]),
      "structured": np.zeros(2, dtype=[("a", "<f4"), ("b", "<i4", (2,))]),
      "object": np.array([1, "x", None], dtype=object),
      "scalars": [np.float64(1.5), np.int32(-2), np.bool_(True), np.str_("s")],
      "dtype": np.dtype("<f8"),
      "plain": (1, 2.5, 3 + 4j, "s", b"b", bytearray(b"ba"), None, True,
                {1, 2}, frozenset({3}), slice(1, 5, 2)),
      "ordered": collections.OrderedDict(a=1, b=2),
      "default": collections.defaultdict(list, {"k": [1]}),
  }


def _assert_same(a, b):
  assert type(a) is type(b)
  if isinstance(a, np.ndarray):
    assert a.dtype == b.dtype and a.shape == b.shape
    np.testing.assert_array_equal(a, b)
  elif isinstance(a, dict):
    assert list(a) == list(b)
    for k in a:
      _assert_same(a[k], b[k])
    if isinstance(a, collections.defaultdict):
      assert a.default_factory is b.default_factory
  elif isinstance(a, (list, tuple)):
    assert len(a) == len(b)
    for x, y in zip(a, b):
      _assert_same(x, y)
  else:
    assert a == b


@pytest.mark.parametrize("protocol", [0, 1, 2, 3, 4, 5])
def test_numpy_pickles_load_in_every_protocol(tmp_path, protocol):
  objs = _sample_objects()
  path = tmp_path / "take.pkl"
  path.write_bytes(pickle.dumps(objs, protocol=protocol))
  _assert_same(objs, eio.safe_pickle_load(path))
  with open(path, "rb") as f:
    _assert_same(objs, eio.safe_pickle_load(f))


def _old_numpy_path(data: bytes) -> bytes:
  """Rewrites numpy 2 module names in a pickle as numpy 1.x wrote them."""
  out = data
  for new, old in ((b"numpy._core.multiarray", b"numpy.core.multiarray"),
                   (b"numpy._core.numeric", b"numpy.core.numeric")):
    out = out.replace(b"\n" + new + b"\n", b"\n" + old + b"\n")  # GLOBAL
    out = out.replace(b"c" + new + b"\n", b"c" + old + b"\n")
    out = out.replace(b"\x8c" + bytes([len(new)]) + new,  # SHORT_BINUNICODE
                      b"\x8c" + bytes([len(old)]) + old)
  return pickletools.optimize(out)  # re-frames protocol 4+ pickles


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_pickles_with_old_numpy_core_path_load(protocol):
  objs = {"a": np.arange(6.0).reshape(2, 3), "s": np.float32(2.0)}
  data = _old_numpy_path(pickle.dumps(objs, protocol=protocol))
  assert b"numpy.core." in data and b"numpy._core" not in data
  with warnings.catch_warnings():
    warnings.simplefilter("error")  # no numpy.core DeprecationWarning either
    _assert_same(objs, eio.safe_pickle_loads(data, name="old.pkl"))


class _Payload:
  """Pickles as a call that creates a marker file (harmless if it ever ran)."""

  def __init__(self, func, arg):
    self.func, self.arg = func, arg

  def __reduce__(self):
    return self.func, (self.arg,)


def _malicious_payloads(marker):
  return [
      _Payload(os.system, f"touch {shlex.quote(str(marker))}"),
      _Payload(builtins.eval, f"open({str(marker)!r}, 'w').close()"),
      _Payload(builtins.exec, f"open({str(marker)!r}, 'w').close()"),
  ]


@pytest.mark.parametrize("protocol", [0, 2, 4, 5])
@pytest.mark.parametrize("which", [0, 1, 2])
def test_malicious_pickle_is_refused(tmp_path, protocol, which):
  marker = tmp_path / "PWNED"
  payload = _malicious_payloads(marker)[which]
  path = tmp_path / "take.pkl"
  # Hidden among legitimate arrays, so the loader has already built some.
  path.write_bytes(pickle.dumps(
      {"qpos": np.zeros((2, 76)), "x": [payload]}, protocol=protocol))
  with pytest.raises(eio.UnsafePickleError) as e:
    eio.safe_pickle_load(path)
  msg = str(e.value)
  func = payload.func
  assert msg.startswith(f"{path}: refusing to load global ")
  assert f"'{func.__module__}.{func.__name__}'" in msg
  assert "only numpy arrays and plain containers are allowed" in msg
  assert isinstance(e.value, pickle.UnpicklingError)
  assert isinstance(e.value, ValueError)
  assert not marker.exists()


def test_refused_global_is_never_imported():
  # GLOBAL opcode for a module that does not exist: refusal, not ImportError.
  data = b"\x80\x02cegokin_no_such_module\nfunc\nq\x00)R."
  with pytest.raises(eio.UnsafePickleError, match=r"x.pkl: refusing to load "
                     r"global 'egokin_no_such_module.func'"):
    eio.safe_pickle_loads(data, name="x.pkl")


def test_numpy_functions_outside_the_allowlist_are_refused():
  data = pickle.dumps(np.load, protocol=4)
  with pytest.raises(eio.UnsafePickleError, match="refusing to load global"):
    eio.safe_pickle_loads(data)
  data = pickle.dumps(collections.Counter(a=1), protocol=4)
  with pytest.raises(eio.UnsafePickleError, match="collections.Counter"):
    eio.safe_pickle_loads(data)


def test_joblib_pickles_get_a_hint():
  data = b"\x80\x02cjoblib.numpy_pickle\nNumpyArrayWrapper\nq\x00)R."
  with pytest.raises(eio.UnsafePickleError, match="joblib.dump"):
    eio.safe_pickle_loads(data, name="data.p")


def test_persistent_ids_are_refused():
  data = b"\x80\x02X\x03\x00\x00\x00pidQ."  # BINPERSID on the string "pid"
  with pytest.raises(eio.UnsafePickleError, match="persistent id"):
    eio.safe_pickle_loads(data, name="p.pkl")


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_truncated_pickle_names_the_file(tmp_path, protocol):
  path = tmp_path / "take.pkl"
  data = pickle.dumps({"qpos": np.zeros((10, 76)), "names": ["a", "b"]},
                      protocol=protocol)
  for cut in (1, len(data) // 2, len(data) - 1):
    path.write_bytes(data[:cut])
    with pytest.raises(eio.CorruptPickleError) as e:
      eio.safe_pickle_load(path)
    assert str(e.value).startswith(f"{path}: truncated or corrupt pickle")
    assert isinstance(e.value, ValueError)


def test_empty_and_garbage_files(tmp_path):
  path = tmp_path / "take.pkl"
  path.write_bytes(b"")
  with pytest.raises(eio.CorruptPickleError, match="take.pkl: truncated"):
    eio.safe_pickle_load(path)
  path.write_bytes(b"this is not a pickle at all")
  with pytest.raises(eio.CorruptPickleError, match="take.pkl"):
    eio.safe_pickle_load(path)
  with pytest.raises(FileNotFoundError):
    eio.safe_pickle_load(tmp_path / "missing.pkl")
