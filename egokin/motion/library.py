"""A motion library: many clips packed into padded arrays for use inside jit.

`MotionLibrary` is a pytree (arrays are leaves; names and splits are static
metadata), so an env can hold it and sample (clip, start frame) on device.
Arrays are padded to the longest clip by repeating each clip's last frame, so
that reading past a clip's end returns a valid pose. Save / load as one .npz.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from egokin.io import atomic_save_npz, load_npz
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.motion.clip import ACTIONS, MotionClip

_FIELDS = ("qpos", "qvel", "body_pos", "body_quat", "head_pose", "obj_pose")
_SHAPES = {"qpos": (C.NQ,), "qvel": (C.NV,), "body_pos": (24, 3),
           "body_quat": (24, 4), "head_pose": (7,), "obj_pose": (7,)}


@struct.dataclass
class MotionLibrary:
  """Padded clips. N clips, T = longest clip length, 30 fps."""

  qpos: jnp.ndarray  # (N, T, 76)
  qvel: jnp.ndarray  # (N, T, 75)
  body_pos: jnp.ndarray  # (N, T, 24, 3), MuJoCo body order
  body_quat: jnp.ndarray  # (N, T, 24, 4)
  head_pose: jnp.ndarray  # (N, T, 7)
  obj_pose: jnp.ndarray  # (N, T, 7) pose of the main object (zeros if none)
  lengths: jnp.ndarray  # (N,) int32
  action_id: jnp.ndarray  # (N,) int32 index in ACTIONS (4 = none)
  obj_class: jnp.ndarray  # (N,) int32 object class id, -1 for none
  names: tuple[str, ...] = struct.field(pytree_node=False, default=())
  split: tuple[str, ...] = struct.field(pytree_node=False, default=())

  @property
  def num_clips(self) -> int:
    return int(self.qpos.shape[0])

  @property
  def max_len(self) -> int:
    return int(self.qpos.shape[1])

  def indices(self, split: str) -> np.ndarray:
    """Clip indices of a split ('train' or 'test')."""
    if split not in ("train", "test"):
      raise ValueError(f"split must be 'train' or 'test', got {split!r}")
    return np.array([i for i, s in enumerate(self.split) if s == split],
                    dtype=np.int32)

  def subset(self, idx: Sequence[int]) -> "MotionLibrary":
    idx = np.asarray(idx, dtype=np.int32)
    arrays = {f: getattr(self, f)[idx] for f in
              _FIELDS + ("lengths", "action_id", "obj_class")}
    return MotionLibrary(**arrays, names=tuple(self.names[i] for i in idx),
                         split=tuple(self.split[i] for i in idx))

  def frame(self, clip: jnp.ndarray, t: jnp.ndarray) -> dict:
    """Arrays of one frame (clip, t), t clamped into the clip (jit-safe)."""
    t = jnp.clip(t, 0, self.lengths[clip] - 1)
    return {f: getattr(self, f)[clip, t] for f in _FIELDS}

  def clip(self, i: int) -> dict:
    """Host-side arrays of clip i, unpadded."""
    n = int(self.lengths[i])
    return {f: np.asarray(getattr(self, f)[i, :n]) for f in _FIELDS}


def _main_object(clip: MotionClip) -> tuple[np.ndarray, int]:
  n = clip.num_frames
  for k, name in enumerate(clip.obj_names):
    info = objs.OBJECTS.get(name)
    if info is not None and info.action == clip.action:
      return clip.obj_pose[:, k], info.class_id
  if clip.obj_names:
    k, name = 0, clip.obj_names[0]
    cid = objs.OBJECTS[name].class_id if name in objs.OBJECTS else -1
    return clip.obj_pose[:, k], cid
  return np.zeros((n, 7), np.float32), -1


def from_clips(clips: Sequence[MotionClip], test_fraction: float = 0.2,
               seed: int = 0, split: Sequence[str] | None = None
               ) -> MotionLibrary:
  """Packs clips; splits train / test by clip (seeded) unless `split` given."""
  if not clips:
    raise ValueError("from_clips: no clips given")
  n, t_max = len(clips), max(c.num_frames for c in clips)
  out = {f: np.zeros((n, t_max) + _SHAPES[f], np.float32) for f in _FIELDS}
  classes = np.zeros(n, np.int32)
  for i, c in enumerate(clips):
    obj, classes[i] = _main_object(c)
    src = {"qpos": c.qpos, "qvel": c.qvel, "body_pos": c.body_pos,
           "body_quat": c.body_quat, "head_pose": c.head_pose, "obj_pose": obj}
    for f in _FIELDS:
      pad = np.repeat(src[f][-1:], t_max - c.num_frames, axis=0)
      out[f][i] = np.concatenate([src[f], pad], 0)
  if not 0.0 <= test_fraction <= 1.0:
    raise ValueError(f"test_fraction must be in [0, 1], got {test_fraction}")
  if split is None:
    rng = np.random.default_rng(seed)
    n_test = int(round(test_fraction * n)) if n > 1 else 0
    test = set(rng.permutation(n)[:n_test].tolist())
    split = tuple("test" if i in test else "train" for i in range(n))
  elif len(split) != n or any(s not in ("train", "test") for s in split):
    raise ValueError("split: expected one of 'train'/'test' per clip")
  return MotionLibrary(
      **{f: jnp.asarray(v) for f, v in out.items()},
      lengths=jnp.asarray([c.num_frames for c in clips], jnp.int32),
      action_id=jnp.asarray([ACTIONS.index(c.action) for c in clips],
                            jnp.int32),
      obj_class=jnp.asarray(classes), names=tuple(c.name for c in clips),
      split=tuple(split))


def sample_start(lib: MotionLibrary, key: jax.Array, min_frames: int = 2,
                 clip_probs: jnp.ndarray | None = None):
  """Uniform (or `clip_probs`-weighted) clip, then a uniform start frame that
  leaves at least `min_frames` frames (jit-safe). Returns (clip, frame)."""
  k1, k2 = jax.random.split(key)
  n = lib.lengths.shape[0]
  clip = (jax.random.categorical(k1, jnp.log(clip_probs))
          if clip_probs is not None else jax.random.randint(k1, (), 0, n))
  last = jnp.maximum(lib.lengths[clip] - min_frames, 0)
  frame = jax.random.randint(k2, (), 0, last + 1)
  return clip, frame


def save(lib: MotionLibrary, path: str) -> None:
  """Writes the library as one .npz (atomic)."""
  meta = json.dumps({"names": list(lib.names), "split": list(lib.split),
                     "version": 1})
  n = lib.lengths
  atomic_save_npz(path, **{f: np.asarray(getattr(lib, f)) for f in _FIELDS},
                  lengths=np.asarray(n), action_id=np.asarray(lib.action_id),
                  obj_class=np.asarray(lib.obj_class),
                  meta=np.frombuffer(meta.encode(), np.uint8))


def load(path: str) -> MotionLibrary:
  """Reads a library written by `save`; errors name the file, key and shape."""
  from egokin.io import ArraySpec
  spec = {f: ("N", "T") + _SHAPES[f] for f in _FIELDS}
  spec.update(lengths=ArraySpec(("N",), "i"), action_id=ArraySpec(("N",), "i"),
              obj_class=ArraySpec(("N",), "i"), meta=ArraySpec((None,), "u"))
  arrays = load_npz(path, spec)
  try:
    meta = json.loads(arrays.pop("meta").tobytes().decode())
    names, split = tuple(meta["names"]), tuple(meta["split"])
  except (ValueError, KeyError) as e:
    raise ValueError(f"{path}: key 'meta': unreadable library metadata ({e})")
  n = arrays["qpos"].shape[0]
  if len(names) != n or len(split) != n:
    raise ValueError(f"{path}: key 'meta': {len(names)} names and "
                     f"{len(split)} split entries for {n} clips")
  if any(s not in ("train", "test") for s in split):
    raise ValueError(f"{path}: key 'meta': split entries must be 'train' or "
                     f"'test', got {sorted(set(split))}")
  return MotionLibrary(**{k: jnp.asarray(v) for k, v in arrays.items()},
                       names=names, split=split)
