"""Procedural motion synthesis: locomotion and object interactions as qpos.

    clip = synthesize("sit", seed=3)             # one MotionClip, 30 fps
    lib = synthesize_library(50, seed=0)         # a MotionLibrary

Kinds: walk, run, crouch (crouch + crouch-walk), sit, step, push, avoid (see
`actions`). Everything is numpy (footstep planning in `gait`, analytic IK in
`ik`, assembly in `body`); a clip's body positions come from the numpy FK in
`ik`, identical to `egokin.kinematics.forward_kinematics`, so no jit compile
is paid per clip length. `quality` measures FS / PT with `egokin.metrics`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from egokin.model import smpl_constants as C
from egokin.motion import library
from egokin.motion.clip import FPS, MotionClip
from egokin.motion.synth import actions, ik
from egokin.motion.synth.actions import KINDS

_MAKERS = {"walk": actions.make_walk, "run": actions.make_run,
           "crouch": actions.make_crouch}
for _k in ("sit", "step", "push", "avoid"):  # noqa: B007
  if hasattr(actions, f"make_{_k}"):
    _MAKERS[_k] = getattr(actions, f"make_{_k}")


def _wrap(a):
  return np.pi - np.mod(np.pi - a, 2 * np.pi)


def compute_qvel(qpos: np.ndarray, fps: float = FPS) -> np.ndarray:
  """Numpy twin of `egokin.motion.clip.compute_qvel` (T, 76) -> (T, 75)."""
  q = np.asarray(qpos, np.float64)
  if len(q) < 2:
    return np.zeros((len(q), C.NV), np.float32)
  lin = np.diff(q[:, :3], axis=0) * fps
  r0 = ik.quat_to_matrix(q[:-1, 3:7])
  r1 = ik.quat_to_matrix(q[1:, 3:7])
  rel = ik.matrix_to_quat(np.swapaxes(r0, -1, -2) @ r1)  # q0^-1 q1, w >= 0
  s = np.linalg.norm(rel[:, 1:], axis=-1, keepdims=True)
  angle = 2.0 * np.arctan2(s, rel[:, :1])
  ang = np.where(s > 1e-12, rel[:, 1:] / np.maximum(s, 1e-12) * angle,
                 2.0 * rel[:, 1:]) * fps
  hinge = _wrap(np.diff(q[:, 7:], axis=0)) * fps
  v = np.concatenate([lin, ang, hinge], -1)
  return np.concatenate([v, v[-1:]], 0).astype(np.float32)


def to_clip(name: str, motion: actions.Motion) -> MotionClip:
  """A MotionClip of a synthesized motion (numpy FK, float32 arrays)."""
  qpos = np.asarray(motion.qpos, np.float32).copy()
  qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=-1, keepdims=True)
  if not np.all(np.isfinite(qpos)):
    raise ValueError(f"clip '{name}': non-finite qpos")
  pos, mats = ik.forward_kinematics(qpos)
  quat = ik.matrix_to_quat(mats)
  head = np.concatenate([pos[:, C.HEAD_ID], quat[:, C.HEAD_ID]], -1)
  obj = (None if motion.obj_pose is None
         else np.asarray(motion.obj_pose, np.float32))
  return MotionClip(
      name=name, qpos=qpos, qvel=compute_qvel(qpos),
      body_pos=pos.astype(np.float32), body_quat=quat.astype(np.float32),
      head_pose=head.astype(np.float32), action=actions.ACTION_OF[motion.kind],
      obj_names=tuple(motion.obj_names), obj_pose=obj)


def _check_kind(kind: str) -> None:
  if kind not in _MAKERS:
    raise ValueError(f"unknown motion kind {kind!r}: expected one of "
                     f"{sorted(_MAKERS)}")


def synthesize(kind: str, seed: int, min_seconds: float = 6.0,
               max_seconds: float = 12.0, name: str | None = None,
               **options) -> MotionClip:
  """One synthesized clip of `kind`, deterministic for (kind, seed).

  Args:
    kind: one of KINDS.
    seed: numpy Generator seed.
    min_seconds, max_seconds: the clip length is sampled in between (actions
      whose content is longer may exceed `max_seconds` a little).
    name: clip name; default "<kind>-<seed>".
    **options: kind-specific switches, e.g. `stand_up=False` for "sit"
      (default: sampled).

  Returns:
    A MotionClip at 30 fps, with its objects and their (T, K, 7) poses.
  """
  _check_kind(kind)
  if not 0 < min_seconds <= max_seconds:
    raise ValueError(f"need 0 < min_seconds <= max_seconds, got "
                     f"{min_seconds}, {max_seconds}")
  rng = np.random.default_rng([seed, KINDS.index(kind)])
  motion = _MAKERS[kind](rng, min_seconds, max_seconds, **options)
  return to_clip(name or f"{kind}-{seed}", motion)


def clip_specs(n: int, seed: int, kinds: Sequence[str] = KINDS
               ) -> list[tuple[str, int]]:
  """(kind, clip seed) of the n clips of a library: kinds round-robin in a
  seeded order, clip seeds drawn from `seed`."""
  kinds = tuple(kinds)
  for k in kinds:
    _check_kind(k)
  rng = np.random.default_rng(seed)
  order = [kinds[i % len(kinds)] for i in range(n)]
  order = [order[i] for i in rng.permutation(n)]
  seeds = rng.integers(0, 2**31 - 1, size=n)
  return [(k, int(s)) for k, s in zip(order, seeds)]


def synthesize_library(n: int, seed: int, kinds: Sequence[str] = KINDS,
                       min_seconds: float = 6.0, max_seconds: float = 12.0,
                       test_fraction: float = 0.2, progress=None
                       ) -> library.MotionLibrary:
  """A library of n clips (kinds round-robin), seeded train / test split.

  `progress`, if given, wraps the iterable of specs (e.g. `tqdm`).
  """
  specs = clip_specs(n, seed, kinds)
  it = specs if progress is None else progress(specs)
  clips = [synthesize(k, s, min_seconds, max_seconds, name=f"{k}-{i:04d}")
           for i, (k, s) in enumerate(it)]
  return library.from_clips(clips, test_fraction=test_fraction, seed=seed)


__all__ = ["KINDS", "clip_specs", "compute_qvel", "synthesize",
           "synthesize_library", "to_clip"]
