"""The two test splits of the paper, synthesized: MoCap-like and real-world-like.

Kin_poly is evaluated on a MoCap dataset (266 takes, 80 / 20 train / test)
and on a harder real-world dataset (183 takes, test only) recorded with
other people, rooms and a head-mounted camera tracked by the headset (FACTS,
"Dataset format"). `build_splits` makes both from the motion synthesizer:

* `mocap` (`MOCAP`): train + test takes; the studio palette (domain
  "mocap"), the VIO camera error ("vio") and the object detector error
  ("detector"); every motion kind; subjects at the synthesizer's own
  speeds.
* `real` (`REAL`): test only, with a domain shift in every input:
  - appearance: the "real" palette (other floor / wall textures, brighter
    home lighting, `egokin.observe.render.DOMAINS`);
  - camera: "vio_strong" (3x the VIO drift and noise);
  - objects: "detector_strong" (~3x the pose error, 3x the missed frames);
  - motion: other motions (other seeds, hence other sampled gait styles),
    an interaction-heavy mix of kinds (the real-world set is made of sit /
    push / avoid / step takes) and other subjects' speeds: every take is
    played at a tempo factor drawn from `tempo_range` (`change_tempo`:
    faster or slower, footholds and object paths unchanged).

Layout of DIR (`egokin synth splits --out DIR`):

    DIR/splits.json        every setting of both datasets (presets with
                           their numbers, kinds, seeds, per-take tempos)
    DIR/mocap/             an `egokin.dataset` directory + motions.npz
    DIR/real/              the same, every take in the "test" split

Both directories load with `egokin.dataset.load_dataset`; with a feature
checkpoint whose flow size equals `size` (the shipped one is 64 x 64), each
also gets its features.pkl.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from egokin import dataset as dataset_lib
from egokin import io as eio
from egokin.motion import library, resample, synth
from egokin.motion.clip import FPS, MotionClip
from egokin.motion.synth import actions
from egokin.observe import camera as camera_lib
from egokin.observe import objects as objects_lib

SPLITS_FILE = "splits.json"
MOTIONS_FILE = "motions.npz"
SPLITS_VERSION = 1


@dataclasses.dataclass(frozen=True)
class SplitConfig:
  """How one dataset of the benchmark is made."""

  name: str  # sub-directory
  domain: str  # render palette: "mocap" | "real"
  camera_noise: str  # observe.camera preset
  object_noise: str  # observe.objects preset
  kinds: tuple[str, ...]  # motion kinds, round-robin
  test_only: bool  # every take in the test split
  tempo_range: tuple[float, float] = (1.0, 1.0)  # per-take speed factor
  seed_offset: int = 0  # added to the run seed (motions, rooms, noise)

  def __post_init__(self):
    object.__setattr__(self, "kinds", tuple(self.kinds))
    object.__setattr__(self, "tempo_range",
                       tuple(float(x) for x in self.tempo_range))
    lo, hi = self.tempo_range
    if not 0.0 < lo <= hi:
      raise ValueError(f"SplitConfig.tempo_range must satisfy 0 < lo <= hi, "
                       f"got {self.tempo_range}")
    if not self.kinds or any(k not in synth.KINDS for k in self.kinds):
      raise ValueError(f"SplitConfig.kinds: expected a non-empty subset of "
                       f"{synth.KINDS}, got {self.kinds}")
    dataset_lib.DatasetConfig(domain=self.domain,
                              camera_noise=self.camera_noise,
                              object_noise=self.object_noise)  # validates


MOCAP = SplitConfig("mocap", domain="mocap", camera_noise="vio",
                    object_noise="detector", kinds=synth.KINDS,
                    test_only=False)
REAL = SplitConfig("real", domain="real", camera_noise="vio_strong",
                   object_noise="detector_strong",
                   kinds=("sit", "push", "avoid", "step", "walk"),
                   test_only=True, tempo_range=(0.8, 1.25), seed_offset=1000)


# ----------------------------------------------------------------------------
# Motion shift.


def change_tempo(clip: MotionClip, tempo: float) -> MotionClip:
  """`clip` performed `tempo` times faster (tempo < 1: slower), at 30 fps.

  The qpos is resampled in time (`egokin.motion.resample.resample_qpos`:
  frame k of the result is the clip at time k * tempo / 30 s), and so are
  the objects' poses (linear positions, slerp rotations), so the path,
  footholds and object interactions stay where they were and only their
  timing changes. Velocities, body positions and the head pose are
  recomputed (`egokin.motion.synth.to_clip`).
  """
  if not tempo > 0:
    raise ValueError(f"change_tempo: tempo must be > 0, got {tempo}")
  if tempo == 1.0:
    return clip
  qpos = resample.resample_qpos(clip.qpos, FPS * tempo, FPS)
  obj = None
  if clip.obj_pose is not None:
    t_in = np.arange(clip.num_frames) / (FPS * tempo)
    t_out = np.arange(qpos.shape[0]) / FPS
    obj = np.stack([camera_lib.resample_poses(t_in, clip.obj_pose[:, k],
                                              t_out)
                    for k in range(clip.obj_pose.shape[1])], 1)
  # The synthesizer's numpy path (no jit compile per clip length); any kind
  # of the clip's action gives that action.
  kind = next(k for k, a in actions.ACTION_OF.items() if a == clip.action)
  return synth.to_clip(clip.name, actions.Motion(kind, qpos, clip.obj_names,
                                                 obj))


def make_library(split: SplitConfig, n_train: int, n_test: int, seed: int,
                 min_seconds: float, max_seconds: float,
                 max_frames: int | None = None
                 ) -> tuple[library.MotionLibrary, list[dict[str, Any]]]:
  """The split's motions and one record per take (kind, seeds, tempo).

  The train / test assignment is a seeded permutation with exactly
  `n_test` test takes (all of them when `split.test_only`). `max_frames`
  cuts every take (after the tempo change) to its first frames.
  """
  n = n_train + n_test
  if n < 1 or n_train < 0 or n_test < 0:
    raise ValueError(f"{split.name}: need n_train, n_test >= 0 and at least "
                     f"one take, got {n_train}, {n_test}")
  if split.test_only and n_train:
    raise ValueError(f"{split.name} is a test-only split: n_train must be 0, "
                     f"got {n_train}")
  seed = seed + split.seed_offset
  rng = np.random.default_rng([seed, 7])
  tempos = rng.uniform(*split.tempo_range, size=n)
  test = set(rng.permutation(n)[:n_test].tolist())
  clips, records = [], []
  for i, (kind, s) in enumerate(synth.clip_specs(n, seed, split.kinds)):
    clip = synth.synthesize(kind, s, min_seconds, max_seconds,
                            name=f"{split.name}-{kind}-{i:04d}")
    clip = change_tempo(clip, float(tempos[i]))
    clips.append(clip if max_frames is None else clip.slice(0, max_frames))
    records.append({"name": clips[-1].name, "kind": kind, "motion_seed": s,
                    "tempo": float(tempos[i]),
                    "split": "test" if i in test else "train",
                    "frames": clips[-1].num_frames})
  lib = library.from_clips(clips, split=tuple(r["split"] for r in records))
  return lib, records


# ----------------------------------------------------------------------------
# Building.


def dataset_config(split: SplitConfig, size: int,
                   seed: int) -> dataset_lib.DatasetConfig:
  return dataset_lib.DatasetConfig(
      size=size, domain=split.domain, camera_noise=split.camera_noise,
      object_noise=split.object_noise, seed=seed + split.seed_offset)


def split_settings(split: SplitConfig, size: int, seed: int) -> dict:
  """Every setting of a split, presets with their numbers (for the record)."""
  return {
      "split": dataclasses.asdict(split),
      "dataset": dataclasses.asdict(dataset_config(split, size, seed)),
      "camera_error": dataclasses.asdict(
          camera_lib.camera_error_preset(split.camera_noise)),
      "object_error": dataclasses.asdict(
          objects_lib.OBJECT_NOISE_PRESETS[split.object_noise]),
  }


def build_splits(out_dir: str, n_train: int = 212, n_test: int = 54,
                 n_real: int = 183, *, size: int = 64, seed: int = 0,
                 min_seconds: float = 6.0, max_seconds: float = 12.0,
                 max_frames: int | None = None, encoder=None,
                 splits: Sequence[SplitConfig] = (MOCAP, REAL),
                 progress: bool = True) -> dict[str, Any]:
  """Synthesizes, renders and writes both datasets under `out_dir`.

  Args:
    out_dir: the output directory (see the module docstring).
    n_train, n_test: takes of the MoCap-like split (defaults: the paper's
      266 takes at 80 / 20).
    n_real: takes of the real-world-like (test-only) split (paper: 183).
    size: square render / flow size in pixels.
    seed: the run seed; each split adds its `seed_offset`.
    min_seconds, max_seconds: take lengths before the tempo change
      (interactions take at least their action's time, often ~6 s).
    max_frames: cut every take to its first frames (quick looks, tests).
    encoder: an `egokin.features.Encoder` whose flow size is `size`, to
      write each dataset's features.pkl; None: no features.
    splits: the split configs (a test-only one gets n_real takes); a
      split given no takes (e.g. n_real=0) is skipped: no directory, no
      manifest entry.
    progress: tqdm bars.

  Returns:
    The manifest written to DIR/splits.json.

  Raises:
    RenderBackendError: no headless GL backend.
    ValueError: no split has a take.
  """
  plan = [(split, (0, n_real) if split.test_only else (n_train, n_test))
          for split in splits]
  plan = [(split, sizes) for split, sizes in plan if sum(sizes) > 0]
  if not plan:
    raise ValueError(f"{out_dir}: no takes to write (n_train={n_train}, "
                     f"n_test={n_test}, n_real={n_real})")
  datasets = {}
  for split, sizes in plan:
    lib, records = make_library(split, *sizes, seed, min_seconds,
                                max_seconds, max_frames)
    d = os.path.join(out_dir, split.name)
    os.makedirs(d, exist_ok=True)
    motions = os.path.join(d, MOTIONS_FILE)
    library.save(lib, motions)
    dataset_lib.build_dataset(lib, d, dataset_config(split, size, seed),
                              motions_path=motions, progress=progress)
    features = None
    if encoder is not None:
      from egokin.features import extract  # pylint: disable=import-outside-toplevel
      features = os.path.relpath(extract.write_dataset_features(
          d, encoder, progress=progress), out_dir)
    datasets[split.name] = {
        **split_settings(split, size, seed), "dir": split.name,
        "n_train": sizes[0], "n_test": sizes[1], "features": features,
        "takes": records}
  manifest = {"version": SPLITS_VERSION, "seed": seed, "size": size,
              "min_seconds": min_seconds, "max_seconds": max_seconds,
              "max_frames": max_frames,
              "datasets": datasets}
  eio.atomic_write_json(os.path.join(out_dir, SPLITS_FILE), manifest)
  return manifest


def read_splits(out_dir: str) -> dict[str, Any]:
  """DIR/splits.json, checked for its version and datasets."""
  path = os.path.join(out_dir, SPLITS_FILE)
  raw = _read_json(path)
  eio.require_keys(path, raw, ("version", "datasets"))
  if raw["version"] != SPLITS_VERSION:
    raise eio.FileFormatError(f"{path}: version {raw['version']!r}, expected "
                              f"{SPLITS_VERSION}")
  return raw


def _read_json(path: str) -> Any:
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{path}: no such file (make it with `egokin "
                            "synth splits --out DIR`)")
  try:
    with open(path, encoding="utf-8") as f:
      return json.load(f)
  except json.JSONDecodeError as e:
    raise eio.FileFormatError(f"{path}: not valid JSON ({e})") from e
