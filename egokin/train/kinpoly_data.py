"""Takes -> fixed-length windows for the kinematic policy's batches.

`load_kin_data(source)` reads the takes of a dataset (directory, authors'
pickle, or an `AuthorsDataset`) into `KinData`: every take's frames one
after another (float32), with the take starts and lengths. Per take it
needs (T frames, 30 fps; names as in `egokin.dataset`):

  qpos (T, 76), qvel (T, 75)    ground truth
  cam_pose (T, 7)               the camera estimate (`camera_key`; an
                                authors' pickle has only `head_pose`)
  obj_pose (T, 7K)              estimated object pose, first object used
  obj_pose_gt (T, 7K)           optional (default obj_pose): the loss's
  obj_class ()                  optional int, -1 none (default: the class
                                of the action one-hot, -1 if all zero)
  action_one_hot (T, 4)
  of_features (T, D)            when features are used (or `features=`)

Errors name the file, the take, the key and the expected shape.

`sample_windows(key, data, batch, length)` (jittable, device data) draws
takes with probability proportional to their transitions (T - 1) and a
uniform start in [0, max(T - length, 0)]; windows running past the end of
a take repeat its last frame and are masked. `Windows.inputs` is the
inputs dict of `egokin.policies.agent_centric` with axes (B, L, ...).
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from egokin import io as eio
from egokin.motion import authors

QPOS, QVEL = authors.QPOS_DIM, authors.QVEL_DIM
NUM_CLASSES = len(authors.ACTIONS)


@struct.dataclass
class KinData:
  """Frames of several takes (N frames in all, K takes), float32 / int32.

  prev[i] is the frame before i in its take (i itself at a take's start).
  features is (N, 0) when the data were loaded without features.
  """

  qpos: Any  # (N, 76)
  qvel: Any  # (N, 75)
  features: Any  # (N, D) or (N, 0)
  cam_pose: Any  # (N, 7)
  prev: Any  # (N,) int32
  obj_pose: Any  # (N, 7) estimated
  obj_pose_gt: Any  # (N, 7)
  obj_class: Any  # (N,) int32
  action: Any  # (N, 4)
  start: Any  # (K,) int32
  length: Any  # (K,) int32
  names: tuple[str, ...] = struct.field(pytree_node=False, default=())

  @property
  def num_frames(self) -> int:
    return int(self.qpos.shape[0])


@struct.dataclass
class Windows:
  """A batch of windows: inputs dict (B, L, ...), targets, mask (B, L)."""

  inputs: Any
  qpos: Any  # (B, L, 76) ground truth
  qvel: Any  # (B, L, 75)
  obj_pose_gt: Any  # (B, L, 7)
  obj_class: Any  # (B, L) int32
  mask: Any  # (B, L) bool


def _first_object(arr: np.ndarray) -> np.ndarray:
  return np.asarray(arr[:, :7], np.float32)


def _obj_class(where: str, take: Mapping[str, Any]) -> int:
  if "obj_class" in take:
    try:
      cid = int(take["obj_class"])
    except (TypeError, ValueError):
      raise eio.FileFormatError(
          f"{where}: key 'obj_class': expected an int class id, got "
          f"{take['obj_class']!r}") from None
    if not -1 <= cid < NUM_CLASSES:
      raise eio.FileFormatError(f"{where}: key 'obj_class': expected -1 .. "
                                f"{NUM_CLASSES - 1}, got {cid}")
    return cid
  rows = np.asarray(take["action_one_hot"])
  return int(np.argmax(rows[0])) if rows[0].any() else -1


def _take_arrays(where: str, take: Mapping[str, Any], camera_key: str,
                 feature_dim: int | None,
                 features: np.ndarray | None) -> dict[str, np.ndarray]:
  """One take's arrays, checked (feature_dim None: no features)."""
  eio.require_keys(where, take, ["qpos", "qvel", camera_key, "obj_pose",
                                 "action_one_hot"])
  if feature_dim is not None and features is None and \
      authors.FEATURES_KEY not in take:
    raise eio.FileFormatError(
        f"{where}: missing key {authors.FEATURES_KEY!r} (image features: "
        "extract them with `egokin features --dataset DIR`, or train without "
        "them: --set policy.use_features=false)")
  dims: dict[str, int] = {}
  get = lambda k: np.asarray(take[k])
  eio.check_array(where, "qpos", get("qpos"), ("T", QPOS), dims=dims)
  if dims["T"] < 2:
    raise eio.FileFormatError(f"{where}: key 'qpos': expected shape (T, 76) "
                              f"with T >= 2 frames, got {take['qpos'].shape}")
  eio.check_array(where, "qvel", get("qvel"), ("T", QVEL), dims=dims)
  eio.check_array(where, camera_key, get(camera_key), ("T", 7), dims=dims)
  eio.check_array(where, "action_one_hot", get("action_one_hot"),
                  ("T", NUM_CLASSES), dims=dims)
  for k in ("obj_pose", "obj_pose_gt"):
    if k in take:
      arr = eio.check_array(where, k, get(k), ("T", None), dims=dims)
      if arr.shape[1] < 7 or arr.shape[1] % 7:
        raise eio.FileFormatError(f"{where}: key {k!r}: expected shape "
                                  f"(T, 7*K), got {arr.shape}")
  out = {"qpos": get("qpos"), "qvel": get("qvel"),
         "cam_pose": get(camera_key), "action": get("action_one_hot"),
         "obj_pose": _first_object(get("obj_pose")),
         "obj_pose_gt": _first_object(get("obj_pose_gt") if "obj_pose_gt"
                                      in take else get("obj_pose"))}
  if feature_dim is not None:
    feats = get(authors.FEATURES_KEY) if features is None else features
    key = authors.FEATURES_KEY if features is None else "features"
    eio.check_array(where, key, np.asarray(feats), ("T", feature_dim),
                    dims=dims)
    out["features"] = feats
  out = {k: np.asarray(v, np.float32) for k, v in out.items()}
  out["obj_class"] = np.full(dims["T"], _obj_class(where, take), np.int32)
  return out


def open_dataset(source) -> tuple[authors.AuthorsDataset, str]:
  """(dataset, name for errors) of a dataset directory, an authors' pickle
  path or an `AuthorsDataset` (named "<dataset>")."""
  if isinstance(source, authors.AuthorsDataset):
    return source, "<dataset>"
  from egokin import dataset as dataset_lib  # pylint: disable=import-outside-toplevel
  ds, _ = dataset_lib.load_dataset(source)
  name = os.fspath(source)
  if os.path.isdir(name):
    name = os.path.join(name, dataset_lib.DATASET_PICKLE)
  return ds, name


def load_kin_data(source, names: Sequence[str] | None = None, *,
                  camera_key: str = "cam_pose",
                  feature_dim: int | None = authors.FEATURE_DIM,
                  features: Mapping[str, np.ndarray] | None = None,
                  source_name: str | None = None) -> KinData:
  """The frames of takes `names` (default all) of a dataset.

  Args:
    source: a dataset directory, an authors' pickle path or an
      `AuthorsDataset`.
    names: takes to load, in order.
    camera_key: the per-take key of the camera track ("cam_pose", or
      "head_pose" for ground truth / the authors' pickles).
    feature_dim: D of the image features; None loads none (the policy
      then must have use_features=False).
    features: {take: (T, D)} features to use instead of `of_features`.
    source_name: what errors call the source (default its path).

  Raises:
    FileFormatError (a ValueError) naming file, take, key and shape; KeyError
    for a take name that is not in the dataset.
  """
  ds, where = open_dataset(source)
  where = where if source_name is None else source_name
  names = tuple(ds.takes) if names is None else tuple(names)
  if not names:
    raise ValueError(f"{where}: no takes to load")
  parts = []
  for n in names:
    if n not in ds.takes:
      raise KeyError(f"{where}: no take {n!r}")
    feats = None
    if features is not None and feature_dim is not None:
      if n not in features:
        raise eio.FileFormatError(f"features: no entry for take {n!r}")
      feats = features[n]
    parts.append(_take_arrays(f"{where}: take {n!r}", ds.takes[n],
                              camera_key, feature_dim, feats))
  lengths = np.array([p["qpos"].shape[0] for p in parts], np.int32)
  starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int32)
  cat = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
  n_all = int(lengths.sum())
  if "features" not in cat:
    cat["features"] = np.zeros((n_all, 0), np.float32)
  prev = np.arange(n_all, dtype=np.int32) - 1
  prev[starts] = starts
  return KinData(prev=prev, start=starts, length=lengths, names=names, **cat)


def gather_windows(data: KinData, take, offset, length: int) -> Windows:
  """Windows (B, length) of takes `take` (B,) from frame `offset` (B,)."""
  t = jnp.arange(length)
  n = data.length[take] - offset
  mask = t[None, :] < n[:, None]
  first = data.start[take] + offset
  last = data.start[take] + data.length[take] - 1
  idx = jnp.minimum(first[:, None] + t[None, :], last[:, None])
  inputs = {"cam_pose": data.cam_pose[idx],
            "cam_pose_prev": data.cam_pose[data.prev[idx]],
            "obj_pose": data.obj_pose[idx], "obj_class": data.obj_class[idx],
            "action": data.action[idx]}
  if data.features.shape[-1]:
    inputs["features"] = data.features[idx]
  return Windows(inputs=inputs, qpos=data.qpos[idx], qvel=data.qvel[idx],
                 obj_pose_gt=data.obj_pose_gt[idx],
                 obj_class=data.obj_class[idx], mask=mask)


def sample_windows(key, data: KinData, batch_size: int,
                   length: int) -> Windows:
  """Random windows (see the module docstring); jittable."""
  kt, ko = jax.random.split(key)
  weight = jnp.maximum(data.length - 1, 0).astype(jnp.float32)
  take = jax.random.choice(kt, data.length.shape[0], (batch_size,),
                           p=weight / jnp.sum(weight))
  room = jnp.maximum(data.length[take] - length, 0)
  offset = jnp.floor(jax.random.uniform(ko, (batch_size,)) * (room + 1))
  offset = jnp.minimum(offset.astype(jnp.int32), room)
  return gather_windows(data, take, offset, length)


def whole_takes(data: KinData, length: int | None = None) -> Windows:
  """Every take from its first frame, cut / padded to `length` (default the
  longest take)."""
  length = int(np.max(np.asarray(data.length))) if length is None else length
  k = int(np.asarray(data.length).shape[0])
  return gather_windows(data, jnp.arange(k), jnp.zeros(k, jnp.int32), length)
