"""Reader and writer for the Kin_poly authors' per-take dataset pickle.

Layout (see FACTS.md, "Dataset format used by the authors"):

* The dataset pickle is a dict keyed by take name ("<action>-<take>", e.g.
  "sit-01"; names are not parsed or enforced). Each value is a dict of
  per-frame float arrays, all with the same number of frames T (30 fps):

  ======================== ========= =========================================
  key                      shape     content
  ======================== ========= =========================================
  qpos                     (T, 76)   root xyz + root quat wxyz + 23 x 3 hinges
  qvel                     (T, 75)   root lin + ang velocity + 69 hinge vels
  head_pose                (T, 7)    head xyz + quat wxyz (world)
  head_vels                (T, 6)    head linear + angular velocity
  obj_pose                 (T, 7K)   K objects, xyz + quat wxyz each
  obj_head_relative_poses  (T, 7K)   the same K objects in the head frame
  action_one_hot           (T, 4)    classes ordered `ACTIONS`
  ======================== ========= =========================================

  Optional arrays, checked when present (names as in the authors' code):

  ======================== ========= =========================================
  wbpos                    (T, 72)   world positions of the 24 bodies, xyz
  wbquat                   (T, 96)   world orientations of the 24 bodies, wxyz
  bquat                    (T, 96)   parent-relative (local) body quats, wxyz
  obj_root_relative_poses  (T, 7K)   the K objects in the root frame
  of_features              (T, 512)  per-frame image (optical-flow) features
  ======================== ========= =========================================

  Any other entry (the authors also keep e.g. `of_files`, `action`, `len`) is
  kept as is, provided it is made of plain values and numpy arrays.
* Image features either live in each take under `of_features`, or in a
  separate features pickle {take name: (T, 512) array}, as the authors'
  extracted-feature files are.
* A meta file lists the splits: {"train": [...], "test": [...], "fps": 30}.
  JSON is written by default; .yml / .yaml files are read with PyYAML's
  `safe_load` (and written with `safe_dump`), .pkl / .p with the safe
  unpickler. The authors' layout (splits under "takes", fps under
  "capture") is read too.

Pickles are read with `egokin.io.safe_pickle_load` (numpy arrays and plain
containers only) and written atomically with pickle protocol 4.

Frames. The authors' humanoid rests in SMPL's y-up pose, egokin's z-up, so
the same pose has other root / body quaternions, hinge angles and angular
velocities in the two (`egokin.motion.convention`). Files hold the authors'
frames (`convention="authors"`, the default of both functions): reading
converts every take to egokin's, writing converts back, so egokin's files
read like theirs and theirs train like egokin's. `convention="egokin"`
reads or writes egokin's frames unconverted (egokin's datasets of manifest
version 1 hold them).
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
from collections.abc import Iterable, Mapping
from typing import Any, NamedTuple

import numpy as np

from egokin import io as eio
from egokin.motion import convention as conv

FPS = 30.0
ACTIONS = ("sit", "push", "avoid", "step")
NUM_BODIES = 24
QPOS_DIM = 76
QVEL_DIM = 75
OBJ_POSE_DIM = 7
FEATURE_DIM = 512
FEATURES_KEY = "of_features"

# Fixed-width per-frame arrays: key -> shape spec ("T" = frames of `qpos`).
REQUIRED_ARRAYS: Mapping[str, eio.ShapeSpec] = {
    "qpos": ("T", QPOS_DIM),
    "qvel": ("T", QVEL_DIM),
    "head_pose": ("T", 7),
    "head_vels": ("T", 6),
    "action_one_hot": ("T", len(ACTIONS)),
}
OPTIONAL_ARRAYS: Mapping[str, eio.ShapeSpec] = {
    "wbpos": ("T", 3 * NUM_BODIES),
    "wbquat": ("T", 4 * NUM_BODIES),
    "bquat": ("T", 4 * NUM_BODIES),
    FEATURES_KEY: ("T", FEATURE_DIM),
}
# (T, 7 * K) arrays; K (number of objects) must agree between them.
REQUIRED_OBJECT_ARRAYS = ("obj_pose", "obj_head_relative_poses")
OPTIONAL_OBJECT_ARRAYS = ("obj_root_relative_poses",)
REQUIRED_KEYS = (*REQUIRED_ARRAYS, *REQUIRED_OBJECT_ARRAYS)
_ARRAY_KEYS = (*REQUIRED_KEYS, *OPTIONAL_ARRAYS, *OPTIONAL_OBJECT_ARRAYS)

_YAML_SUFFIXES = (".yml", ".yaml")
_PICKLE_SUFFIXES = (".pkl", ".p", ".pickle")


@dataclasses.dataclass(frozen=True, eq=False)
class AuthorsDataset:
  """A dataset in the authors' layout.

  Attributes:
    takes: take name -> {key: array or plain value}, see the module docstring.
    train: names of the training takes (empty without a meta file).
    test: names of the test takes (empty without a meta file).
    fps: frame rate of every take.
  """
  takes: Mapping[str, Mapping[str, Any]]
  train: tuple[str, ...] = ()
  test: tuple[str, ...] = ()
  fps: float = FPS

  def split(self, name: str) -> dict[str, Mapping[str, Any]]:
    """Returns {take name: take} for the "train" or "test" split, in order."""
    if name not in ("train", "test"):
      raise ValueError(f"split must be 'train' or 'test', got {name!r}")
    return {take: self.takes[take] for take in getattr(self, name)}


class AuthorsMeta(NamedTuple):
  """The content of a meta file."""
  train: tuple[str, ...]
  test: tuple[str, ...]
  fps: float = FPS


def action_of_take(name: str) -> str:
  """Returns the action of a "<action>-<take>" name, e.g. "sit-01" -> "sit"."""
  action = name.split("-", 1)[0]
  if action not in ACTIONS:
    raise ValueError(
        f"take {name!r}: name does not start with one of {ACTIONS} followed "
        "by '-'")
  return action


def make_action_one_hot(action: str, num_frames: int) -> np.ndarray:
  """Returns the (num_frames, 4) float64 one-hot rows of `action`."""
  if action not in ACTIONS:
    raise ValueError(f"unknown action {action!r}; expected one of {ACTIONS}")
  out = np.zeros((num_frames, len(ACTIONS)))
  out[:, ACTIONS.index(action)] = 1.0
  return out


# ----------------------------------------------------------------------------
# Validation.


def _check_object_array(where: str, key: str, arr: Any,
                        dims: dict[str, int]) -> None:
  """Checks a (T, 7 * K) object-pose array, binding / checking dims["K"]."""
  eio.check_array(where, key, arr, ("T", None), dims=dims)
  width = arr.shape[1]
  k = width // OBJ_POSE_DIM
  if width == 0 or width % OBJ_POSE_DIM:
    raise eio.FileFormatError(
        f"{where}: key {key!r}: expected shape (T, 7*K) with K >= 1 objects "
        f"(7 values per object), got {arr.shape}")
  if "K" in dims and dims["K"] != k:
    raise eio.FileFormatError(
        f"{where}: key {key!r}: expected shape (T, 7*K) with T={dims['T']}, "
        f"K={dims['K']} (as in the other object arrays), got {arr.shape}")
  dims["K"] = k


def _check_one_hot(where: str, arr: np.ndarray) -> None:
  binary = (arr == 0) | (arr == 1)
  rows = arr.sum(axis=1)
  bad = np.flatnonzero(~binary.all(axis=1) | (rows > 1))
  if bad.size:
    i = int(bad[0])
    raise eio.FileFormatError(
        f"{where}: key 'action_one_hot': expected one-hot rows over {ACTIONS} "
        f"(entries 0 or 1, at most one 1 per row); row {i} is "
        f"{arr[i].tolist()}")


def _check_plain(where: str, key: str, value: Any, depth: int = 0) -> None:
  """Checks that `value` is safe-unpickleable (numpy arrays, plain values)."""
  if depth > 32:
    raise eio.FileFormatError(f"{where}: key {key!r}: nesting too deep")
  if value is None or isinstance(value, (bool, int, float, complex, str, bytes,
                                         np.generic)):
    return
  if isinstance(value, np.ndarray):
    if value.dtype.hasobject:
      for item in value.flat:
        _check_plain(where, key, item, depth + 1)
    return
  if isinstance(value, (list, tuple, set, frozenset)):
    for item in value:
      _check_plain(where, key, item, depth + 1)
    return
  if type(value) in (dict, collections.OrderedDict):
    for k, item in value.items():
      _check_plain(where, key, k, depth + 1)
      _check_plain(where, key, item, depth + 1)
    return
  raise eio.FileFormatError(
      f"{where}: key {key!r}: cannot store a {type(value).__name__}; only "
      "numpy arrays and plain values (numbers, str, bytes, list, tuple, dict) "
      "can be read back safely")


def validate_take(name: str, take: Mapping[str, Any], *,
                  source: str = "<takes>") -> int:
  """Checks one take against the authors' layout.

  Every known array must be a finite float array of its documented shape,
  with T taken from `qpos`; `obj_pose`, `obj_head_relative_poses` and
  `obj_root_relative_poses` must describe the same number of objects, and
  `action_one_hot` rows must be one-hot (or all zero).

  Args:
    name: the take's name.
    take: the take's dict.
    source: the file it came from (or is going to), for error messages.

  Returns:
    The number of frames T.

  Raises:
    FileFormatError: (a ValueError) naming `source`, the take, the key and the
      expected shape.
  """
  where = f"{source}: take {name!r}"
  eio.require_keys(where, take, REQUIRED_KEYS)
  dims: dict[str, int] = {}
  eio.check_array(where, "qpos", take["qpos"], REQUIRED_ARRAYS["qpos"],
                  dims=dims)
  if dims["T"] == 0:
    raise eio.FileFormatError(
        f"{where}: key 'qpos': expected shape (T, {QPOS_DIM}) with T >= 1, "
        f"got {take['qpos'].shape}")
  for key, spec in {**REQUIRED_ARRAYS, **OPTIONAL_ARRAYS}.items():
    if key in take:
      eio.check_array(where, key, take[key], spec, dims=dims)
  for key in (*REQUIRED_OBJECT_ARRAYS, *OPTIONAL_OBJECT_ARRAYS):
    if key in take:
      _check_object_array(where, key, take[key], dims)
  _check_one_hot(where, take["action_one_hot"])
  return dims["T"]


def _validate_takes(source: str, takes: Any) -> None:
  if not isinstance(takes, Mapping):
    raise eio.FileFormatError(
        f"{source}: expected a dict of takes keyed by name, got "
        f"{type(takes).__name__}")
  for name, take in takes.items():
    if not isinstance(name, str):
      raise eio.FileFormatError(
          f"{source}: take names must be str, got {type(name).__name__} "
          f"{name!r}")
    if not isinstance(take, Mapping):
      raise eio.FileFormatError(
          f"{source}: take {name!r}: expected a dict of arrays, got "
          f"{type(take).__name__}")
    validate_take(name, take, source=source)


def _validate_splits(meta_source: str, data_source: str,
                     takes: Mapping[str, Any], train: Iterable[str],
                     test: Iterable[str]) -> tuple[tuple[str, ...], ...]:
  splits = {"train": tuple(train), "test": tuple(test)}
  seen: dict[str, str] = {}
  for split, names in splits.items():
    for take in names:
      if not isinstance(take, str):
        raise eio.FileFormatError(
            f"{meta_source}: {split!r} must list take names (str), got "
            f"{type(take).__name__} {take!r}")
      if take in seen:
        raise eio.FileFormatError(
            f"{meta_source}: take {take!r} is listed in {seen[take]!r} and "
            f"again in {split!r}")
      seen[take] = split
      if take not in takes:
        raise eio.FileFormatError(
            f"{meta_source}: {split!r} lists take {take!r}, which is not in "
            f"{data_source}")
  return splits["train"], splits["test"]


# ----------------------------------------------------------------------------
# Meta files.


def _suffix(path: str) -> str:
  return os.path.splitext(path)[1].lower()


def _import_yaml(path: str) -> Any:
  try:
    import yaml  # pylint: disable=import-outside-toplevel
  except ImportError as e:
    raise eio.FileFormatError(
        f"{path}: reading / writing YAML meta files needs PyYAML "
        "(pip install pyyaml), or use a .json meta file") from e
  return yaml


def read_meta(path: str | os.PathLike) -> AuthorsMeta:
  """Reads a meta file (.json, .yml / .yaml or .pkl) listing the splits.

  Accepted layouts: {"train": [...], "test": [...], "fps": 30} or the
  authors' {"takes": {"train": [...], "test": [...]}, "capture": {"fps": 30}}.
  A missing split is empty (the real-world set is test only); a missing fps
  is 30.
  """
  path = os.fspath(path)
  suffix = _suffix(path)
  try:
    if suffix in _YAML_SUFFIXES:
      yaml = _import_yaml(path)
      with open(path, encoding="utf-8") as f:
        meta = yaml.safe_load(f)
    elif suffix in _PICKLE_SUFFIXES:
      meta = eio.safe_pickle_load(path)
    else:
      with open(path, encoding="utf-8") as f:
        meta = json.load(f)
  except (eio.FileFormatError, OSError):
    raise
  except Exception as e:  # json / yaml syntax errors
    raise eio.FileFormatError(
        f"{path}: cannot parse meta file ({type(e).__name__}: {e})") from e
  if not isinstance(meta, Mapping):
    raise eio.FileFormatError(
        f"{path}: expected a mapping with 'train' / 'test' lists, got "
        f"{type(meta).__name__}")
  splits = meta
  if "train" not in meta and "test" not in meta and isinstance(
      meta.get("takes"), Mapping):
    splits = meta["takes"]
  if "train" not in splits and "test" not in splits:
    eio.require_keys(path, splits, ("train", "test"))
  lists = {}
  for split in ("train", "test"):
    names = splits.get(split) or []
    if not isinstance(names, (list, tuple)):
      raise eio.FileFormatError(
          f"{path}: key {split!r}: expected a list of take names, got "
          f"{type(names).__name__}")
    lists[split] = tuple(names)
  fps = meta.get("fps")
  if fps is None and isinstance(meta.get("capture"), Mapping):
    fps = meta["capture"].get("fps")
  fps = FPS if fps is None else fps
  if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not (
      np.isfinite(fps) and fps > 0):
    raise eio.FileFormatError(
        f"{path}: key 'fps': expected a positive number, got {fps!r}")
  return AuthorsMeta(lists["train"], lists["test"], float(fps))


def write_meta(path: str | os.PathLike, train: Iterable[str],
               test: Iterable[str], fps: float = FPS) -> None:
  """Atomically writes a meta file: YAML for .yml / .yaml, JSON otherwise."""
  path = os.fspath(path)
  meta = {"train": list(train), "test": list(test), "fps": float(fps)}
  if _suffix(path) in _YAML_SUFFIXES:
    yaml = _import_yaml(path)
    eio.atomic_write_text(path, yaml.safe_dump(meta, sort_keys=False))
  else:
    eio.atomic_write_json(path, meta)


# ----------------------------------------------------------------------------
# Datasets.


def _prepared_take(source: str, name: str,
                   take: Mapping[str, Any]) -> dict[str, Any]:
  """Returns a plain-dict copy of `take` with its known arrays as numpy."""
  out = {}
  for key, value in take.items():
    if key in _ARRAY_KEYS and not isinstance(value, np.ndarray):
      value = np.asarray(value)
    out[key] = value
  where = f"{source}: take {name!r}"
  for key, value in out.items():
    if not isinstance(key, str):
      raise eio.FileFormatError(
          f"{where}: keys must be str, got {type(key).__name__} {key!r}")
    _check_plain(where, key, value)
  return out


def write_authors_dataset(path: str | os.PathLike,
                          takes: Mapping[str, Mapping[str, Any]],
                          meta_path: str | os.PathLike | None = None,
                          train: Iterable[str] = (),
                          test: Iterable[str] = (), *,
                          features_path: str | os.PathLike | None = None,
                          fps: float = FPS,
                          convention: str = conv.AUTHORS) -> None:
  """Validates and writes a dataset in the authors' layout.

  Everything is validated before anything is written; each file is then
  written atomically (features, dataset, meta, in that order).

  Args:
    path: the dataset pickle (protocol 4).
    takes: take name -> take dict (see the module docstring). Array-like
      values of known keys are converted with `np.asarray`.
    meta_path: where to write the split lists (required when `train` or
      `test` is given).
    train: training take names.
    test: test take names.
    features_path: if given, every take's `of_features` array is written to
      this separate pickle {take name: (T, 512) array} instead of the dataset
      pickle.
    fps: frame rate recorded in the meta file.
    convention: the frames to write (module doc): "authors" (default; the
      takes, in egokin's frames, are converted) or "egokin" (as they are).

  Raises:
    FileFormatError: (a ValueError) for an invalid take or split.
  """
  conv.check_convention(convention)
  path = os.fspath(path)
  train, test = tuple(train), tuple(test)
  if meta_path is None and (train or test):
    raise ValueError(
        f"{path}: train / test splits given but no meta_path to write them to")
  prepared = {name: _prepared_take(path, name, take)
              for name, take in dict(takes).items()}
  _validate_takes(path, prepared)
  if convention == conv.AUTHORS:
    prepared = {name: conv.take_to_authors(take)
                for name, take in prepared.items()}
  if meta_path is not None:
    _validate_splits(os.fspath(meta_path), path, prepared, train, test)
  if features_path is not None:
    features = {}
    for name, take in prepared.items():
      if FEATURES_KEY not in take:
        raise eio.FileFormatError(
            f"{path}: take {name!r}: missing key {FEATURES_KEY!r} (needed "
            f"because features_path={os.fspath(features_path)!r} was given)")
      features[name] = take.pop(FEATURES_KEY)
    eio.atomic_pickle_dump(features_path, features, protocol=4)
  eio.atomic_pickle_dump(path, prepared, protocol=4)
  if meta_path is not None:
    write_meta(meta_path, train, test, fps)


def _merge_features(features_path: str, path: str,
                    takes: dict[str, dict[str, Any]]) -> None:
  features = eio.safe_pickle_load(features_path)
  if not isinstance(features, Mapping):
    raise eio.FileFormatError(
        f"{features_path}: expected a dict {{take name: (T, {FEATURE_DIM}) "
        f"array}}, got {type(features).__name__}")
  missing = [name for name in takes if name not in features]
  if missing:
    raise eio.FileFormatError(
        f"{features_path}: no features for take"
        f"{'s' if len(missing) > 1 else ''} "
        f"{', '.join(repr(n) for n in missing)} of {path}")
  for name, take in takes.items():
    if FEATURES_KEY in take:
      raise eio.FileFormatError(
          f"{path}: take {name!r}: has its own {FEATURES_KEY!r} and also "
          f"features in {features_path}; keep only one")
    dims = {"T": take["qpos"].shape[0]}
    eio.check_array(f"{features_path}: take {name!r}", FEATURES_KEY,
                    features[name], OPTIONAL_ARRAYS[FEATURES_KEY], dims=dims)
    take[FEATURES_KEY] = features[name]


def read_authors_dataset(path: str | os.PathLike,
                         meta_path: str | os.PathLike | None = None, *,
                         features_path: str | os.PathLike | None = None,
                         convention: str = conv.AUTHORS) -> AuthorsDataset:
  """Reads and validates a dataset in the authors' layout.

  Args:
    path: the dataset pickle.
    meta_path: optional meta file with the splits (and fps); without it the
      splits are empty and fps is 30.
    features_path: optional separate features pickle {take name: (T, 512)};
      its arrays are added to each take as `of_features`. Extra takes in it
      are ignored; every take of the dataset must have features.
    convention: the frames the file holds (module doc): "authors" (default;
      converted to egokin's) or "egokin" (read as they are).

  Returns:
    The dataset in egokin's frames, every take validated with
    `validate_take`.

  Raises:
    FileFormatError: (a ValueError) for unsafe, corrupt or invalid content.
      Unsafe / corrupt pickles raise its subclasses `UnsafePickleError` /
      `CorruptPickleError`.
  """
  conv.check_convention(convention)
  path = os.fspath(path)
  raw = eio.safe_pickle_load(path)
  if not isinstance(raw, Mapping):
    raise eio.FileFormatError(
        f"{path}: expected a dict of takes keyed by name, got "
        f"{type(raw).__name__}")
  takes = {name: dict(take) if isinstance(take, Mapping) else take
           for name, take in raw.items()}
  _validate_takes(path, takes)
  if convention == conv.AUTHORS:
    takes = {name: conv.take_from_authors(take)
             for name, take in takes.items()}
  if features_path is not None:
    _merge_features(os.fspath(features_path), path, takes)
  train: tuple[str, ...] = ()
  test: tuple[str, ...] = ()
  fps = FPS
  if meta_path is not None:
    meta = read_meta(meta_path)
    train, test = _validate_splits(os.fspath(meta_path), path, takes,
                                   meta.train, meta.test)
    fps = meta.fps
  return AuthorsDataset(takes=takes, train=train, test=test, fps=fps)
