"""Egocentric datasets on disk: renders, flow, camera tracks, authors' layout.

`build_dataset(library, out_dir, config)` turns a `MotionLibrary` into a
directory that the feature CNN, the kinematic policy and UHC read alike:

    DIR/
      manifest.json          settings, and per take its split and files
      dataset.pkl            takes in the authors' layout (motion.authors)
      meta.json              {"train": [...], "test": [...], "fps": 30}
      features.pkl           {take: (T, 512) of_features}, once extracted
      videos/<take>.mp4      egocentric render, 30 fps (observe.render)
      flow/<take>.<hash>.flow.npz   optical flow cache (observe.flow)
      camera/<take>.csv      VIO-like head-camera track (observe.camera)

Per take (T frames at 30 fps, names as in the library), `dataset.pkl` holds
the authors' keys and a few more:

* `qpos` (T, 76), `qvel` (T, 75), `wbpos` (T, 72), `wbquat` (T, 96) (bodies
  in MuJoCo order), `action_one_hot` (T, 4) (zeros for plain locomotion):
  ground truth.
* `head_pose` (T, 7) and `head_vels` (T, 6) (`observe.camera.
  head_velocities`: heading-frame linear m/s, head-frame angular rad/s):
  ground truth, as in the authors' MoCap set; the targets of the feature CNN.
* `cam_pose` (T, 7) and `cam_vels` (T, 6): the camera estimate (VIO error
  model `camera_noise`), what a real headset gives; also the CSV.
* `obj_pose` (T, 7): the main object's estimated world pose (detector error
  model `object_noise`), `obj_head_relative_poses` (T, 7) the same estimate
  in the estimated camera frame (position in m, quaternion wxyz), and
  `obj_pose_gt` (T, 7) the truth. Takes without an object hold zeros in
  all three (zeros stand for "no object", as a zero camera pose does);
  `obj_class` is the object's class id (-1 for none).

Take i's room seed is `take_seed(seed, i)` (the one `egokin synth video`
uses), so a take's render does not depend on `limit`; camera and object
noise use seeds derived from it. Paths in the manifest are relative to DIR,
so the directory can be moved (the flow files are read through the
manifest, not looked up by cache key).

`load_dataset(path)` reads such a directory (manifest, pickle, meta and
features.pkl if present) or an authors' pickle (with its meta / features
pickles) into `(AuthorsDataset, Manifest)`.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import tqdm

from egokin import config_json
from egokin import io as eio
from egokin import rotations as rot
from egokin.motion import authors
from egokin.motion import convention
from egokin.observe import camera as camera_lib
from egokin.observe import flow as flow_lib
from egokin.observe import objects as objects_lib
from egokin.observe import render

FPS = 30.0
MANIFEST = "manifest.json"
DATASET_PICKLE = "dataset.pkl"
META_FILE = "meta.json"
FEATURES_PICKLE = "features.pkl"
MANIFEST_VERSION = 2
# Version 1 datasets (before 2026-12-21) hold their pickle in egokin's frames;
# version 2 in the authors' (`egokin.motion.convention`), like theirs.
_MANIFEST_CONVENTION = {1: convention.EGOKIN, 2: convention.AUTHORS}
_NO_ACTION = 4  # index of "none" in egokin.motion.clip.ACTIONS


@dataclasses.dataclass(frozen=True)
class DatasetConfig:
  """How a motion library becomes an egocentric dataset."""

  size: int = 64  # square render and flow size, pixels
  domain: str = "mocap"  # room palette: "mocap" | "real"
  camera_noise: str = "vio"  # observe.camera preset: "vio" | "none"
  object_noise: str = "detector"  # observe.objects preset: "detector"|"none"
  seed: int = 0  # room / noise seeds
  limit: int | None = None  # only the first N clips of the library
  # Only the clips whose names start with one of these (e.g. ("walk", "sit"));
  # each keeps its library index's seeds, so it is the take the whole
  # library's dataset holds. None: every clip.
  kinds: tuple[str, ...] | None = None
  flow_method: str = "dis"  # observe.flow method
  flow_preset: str = "medium"  # DIS preset
  # "key=value" overrides of the presets' fields (`CameraErrorConfig`,
  # `ObjectNoiseConfig`), e.g. ("pos_drift=0.02",) or ("dropout=0.2",).
  camera_error: tuple[str, ...] = ()
  object_error: tuple[str, ...] = ()

  def __post_init__(self):
    if self.size <= 0:
      raise ValueError(f"DatasetConfig.size must be positive, got {self.size}")
    if self.limit is not None and self.limit <= 0:
      raise ValueError(f"DatasetConfig.limit must be positive, got "
                       f"{self.limit}")
    if self.kinds is not None and (
        not self.kinds or not all(isinstance(k, str) and k
                                  for k in self.kinds)):
      raise ValueError(f"DatasetConfig.kinds must be non-empty name "
                       f"prefixes, got {self.kinds!r}")
    render.palette(self.domain)
    if self.object_noise not in objects_lib.OBJECT_NOISE_PRESETS:
      raise ValueError(
          f"unknown object noise preset {self.object_noise!r}: expected one "
          f"of {sorted(objects_lib.OBJECT_NOISE_PRESETS)}")
    self.camera_error_config()  # unknown presets, keys and values fail here
    self.object_error_config()

  def camera_error_config(self) -> camera_lib.CameraErrorConfig:
    """The camera track's error model: the preset with `camera_error`."""
    return config_json.replace_from_strings(
        camera_lib.camera_error_preset(self.camera_noise), self.camera_error)

  def object_error_config(self) -> objects_lib.ObjectNoiseConfig:
    """The object poses' error model: the preset with `object_error`."""
    return config_json.replace_from_strings(
        objects_lib.OBJECT_NOISE_PRESETS[self.object_noise],
        self.object_error)

  def flow_config(self) -> flow_lib.FlowConfig:
    return flow_lib.FlowConfig(method=self.flow_method,
                               preset=self.flow_preset, width=self.size,
                               height=self.size, fps=FPS)


@dataclasses.dataclass(frozen=True)
class TakeFiles:
  """Absolute paths of one take's files (None where there is none)."""

  name: str
  split: str
  frames: int
  video: str | None = None
  flow: str | None = None
  camera: str | None = None


@dataclasses.dataclass(frozen=True)
class Manifest:
  """What `load_dataset` found besides the takes.

  Attributes:
    root: the dataset directory (or the pickle's directory).
    takes: take name -> its files, in dataset order.
    settings: the build settings (`DatasetConfig` fields, "flow" = the
      `FlowConfig` fields); empty for an authors' pickle.
    features: path of the features pickle, if any.
  """

  root: str
  takes: Mapping[str, TakeFiles]
  settings: Mapping[str, Any]
  features: str | None = None

  def flow_config(self) -> flow_lib.FlowConfig | None:
    """The FlowConfig the flow files were computed with (None if unknown)."""
    f = self.settings.get("flow")
    return None if f is None else flow_lib.FlowConfig(**f)


def take_seed(seed: int, index: int) -> int:
  """The room seed of take `index` under run seed `seed` (as synth video)."""
  return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


def relative_pose(frame_pose: np.ndarray, pose: np.ndarray) -> np.ndarray:
  """Poses expressed in another frame: frame^-1 * pose.

  Args:
    frame_pose: (T, 7) xyz (m) + unit quaternion wxyz of the frame (e.g. the
      head camera), world.
    pose: (T, 7) world poses.

  Returns:
    (T, 7) float64: position R_f^T (p - p_f) and quaternion q_f^-1 q,
    canonicalised to qw >= 0. Rows where either input has a zero quaternion
    (an absent input) are zero.
  """
  f = np.asarray(frame_pose, np.float64)
  p = np.asarray(pose, np.float64)
  valid = ((np.linalg.norm(f[:, 3:], axis=-1) > 1e-6)
           & (np.linalg.norm(p[:, 3:], axis=-1) > 1e-6))
  unit = np.array([1.0, 0.0, 0.0, 0.0])
  qf = np.where(valid[:, None], f[:, 3:], unit).astype(np.float32)
  qp = np.where(valid[:, None], p[:, 3:], unit).astype(np.float32)
  pos = np.asarray(rot.quat_rotate_inv(
      qf, (p[:, :3] - f[:, :3]).astype(np.float32)), np.float64)
  quat = np.asarray(rot.quat_mul(rot.quat_conj(qf), qp), np.float64)
  quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
  quat = np.where(quat[:, :1] < 0, -quat, quat)
  return np.concatenate([pos, quat], -1) * valid[:, None]


def make_take(arrays: Mapping[str, np.ndarray], action_id: int,
              obj_class: int, config: DatasetConfig,
              seed: int) -> dict[str, Any]:
  """One take's dict in the authors' layout (see the module docstring).

  Args:
    arrays: `MotionLibrary.clip(i)`: qpos (T, 76), qvel (T, 75), body_pos
      (T, 24, 3), body_quat (T, 24, 4), head_pose (T, 7), obj_pose (T, 7).
    action_id: index in `egokin.motion.clip.ACTIONS` (4 = none).
    obj_class: the main object's class id, -1 for none.
    config: noise presets.
    seed: the take's seed (camera noise uses it, object noise seed + 1).
  """
  n = arrays["qpos"].shape[0]
  head = np.asarray(arrays["head_pose"], np.float64)
  cam = camera_lib.estimate_head_pose(
      head, config.camera_error_config(), seed)
  one_hot = np.zeros((n, len(authors.ACTIONS)), np.float32)
  if action_id != _NO_ACTION:
    one_hot[:, action_id] = 1.0
  if obj_class >= 0:
    gt = np.asarray(arrays["obj_pose"], np.float64)
    est, _ = objects_lib.estimate_object_pose(
        gt, config.object_error_config(), seed + 1)
    rel = relative_pose(cam, est)
  else:
    gt = est = rel = np.zeros((n, 7))
  return {
      "qpos": np.asarray(arrays["qpos"], np.float64),
      "qvel": np.asarray(arrays["qvel"], np.float64),
      "head_pose": head,
      "head_vels": camera_lib.head_velocities(head),
      "cam_pose": cam,
      "cam_vels": camera_lib.head_velocities(cam),
      "obj_pose": est,
      "obj_head_relative_poses": rel,
      "obj_pose_gt": gt,
      "obj_class": int(obj_class),
      "action_one_hot": one_hot,
      "wbpos": np.asarray(arrays["body_pos"], np.float64).reshape(n, -1),
      "wbquat": np.asarray(arrays["body_quat"], np.float64).reshape(n, -1),
  }


def _rel(root: str, path: str | None) -> str | None:
  return None if path is None else os.path.relpath(path, root)


def build_dataset(lib, out_dir: str, config: DatasetConfig = DatasetConfig(),
                  *, motions_path: str | None = None,
                  progress: bool = True) -> Manifest:
  """Renders, computes flow and camera tracks, and writes the dataset.

  Args:
    lib: an `egokin.motion.library.MotionLibrary`.
    out_dir: the dataset directory (created; existing files are replaced).
    config: see `DatasetConfig`.
    motions_path: recorded in the manifest.
    progress: tqdm bars.

  Returns:
    The manifest (as `load_dataset` would read it back).

  Raises:
    RenderBackendError: no headless GL backend.
  """
  render.select_gl_backend()
  takes = render.takes_from_library(lib, config.limit)
  dirs = {k: os.path.join(out_dir, k) for k in ("videos", "flow", "camera")}
  for d in dirs.values():
    os.makedirs(d, exist_ok=True)
  flow_config = config.flow_config()
  chosen = [(i, t) for i, t in enumerate(takes)
            if config.kinds is None or t.name.startswith(tuple(config.kinds))]
  if config.kinds is not None and not chosen:
    raise ValueError(f"build_dataset: no clip of the library has a name "
                     f"starting with one of {list(config.kinds)} (names: "
                     f"{sorted({t.name for t in takes})[:5]}...)")
  records, data = [], {}
  for i, take in tqdm.tqdm(chosen, desc="dataset", unit="take",
                           disable=not progress):
    seed = take_seed(config.seed, i)  # the library index's: subsets agree
    rec = render.write_take_videos(take, dirs["videos"], seed=seed,
                                   domain=config.domain, width=config.size,
                                   height=config.size)
    video = rec["files"][0]
    flow_lib.video_flow(video, flow_config, dirs["flow"])
    flow_file = flow_lib.cache_path(dirs["flow"], video, flow_config)
    d = make_take(lib.clip(i), int(lib.action_id[i]), int(lib.obj_class[i]),
                  config, seed)
    cam_file = write_camera_csv(dirs["camera"], take.name, d["cam_pose"],
                                config)
    data[take.name] = d
    records.append({"name": take.name, "split": lib.split[i],
                    "frames": take.num_frames, "seed": seed,
                    "obj_class": int(lib.obj_class[i]),
                    "video": _rel(out_dir, video),
                    "flow": _rel(out_dir, flow_file),
                    "camera": _rel(out_dir, cam_file)})
  train = [r["name"] for r in records if r["split"] == "train"]
  test = [r["name"] for r in records if r["split"] == "test"]
  authors.write_authors_dataset(os.path.join(out_dir, DATASET_PICKLE), data,
                                os.path.join(out_dir, META_FILE), train, test,
                                fps=FPS)
  settings = dataclasses.asdict(config)
  settings["flow"] = dataclasses.asdict(flow_config)
  settings["camera_error_model"] = dataclasses.asdict(
      config.camera_error_config())
  settings["object_error_model"] = dataclasses.asdict(
      config.object_error_config())
  write_manifest(out_dir, {
      "version": MANIFEST_VERSION,
      "motions": None if motions_path is None else os.path.abspath(
          motions_path),
      "settings": settings, "dataset": DATASET_PICKLE, "meta": META_FILE,
      "features": None, "takes": records})
  return read_manifest(out_dir)


def write_camera_csv(camera_dir: str, name: str, cam_pose: np.ndarray,
                     config: DatasetConfig) -> str | None:
  """A take's camera track as CAMERA_DIR/<name>.csv, or None under the
  "disabled" preset (the no-camera ablation: its all-zero poses are no
  trajectory, and the CSV reader rightly refuses zero quaternions)."""
  if config.camera_error_config().disabled:
    return None
  path = os.path.join(camera_dir, render.safe_filename(name) + ".csv")
  camera_lib.write_trajectory(path, cam_pose)
  return path


def write_manifest(out_dir: str, payload: Mapping[str, Any]) -> None:
  eio.atomic_write_json(os.path.join(out_dir, MANIFEST), dict(payload))


def read_manifest_json(root: str) -> dict[str, Any]:
  """The raw manifest dict of a dataset directory."""
  path = os.path.join(root, MANIFEST)
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{path}: no such file (not an egokin dataset "
                            "directory; make one with `egokin synth dataset`)")
  try:
    with open(path, encoding="utf-8") as f:
      raw = json.load(f)
  except json.JSONDecodeError as e:
    raise eio.FileFormatError(f"{path}: not valid JSON ({e})") from e
  eio.require_keys(path, raw, ("version", "takes", "dataset", "meta"))
  if raw["version"] not in _MANIFEST_CONVENTION:
    raise eio.FileFormatError(f"{path}: manifest version {raw['version']!r}, "
                              f"expected one of {sorted(_MANIFEST_CONVENTION)}")
  return raw


def read_manifest(root: str) -> Manifest:
  """Reads DIR/manifest.json into a `Manifest` with absolute paths."""
  raw = read_manifest_json(root)
  path = os.path.join(root, MANIFEST)
  takes = {}
  for i, rec in enumerate(raw["takes"]):
    eio.require_keys(f"{path}: takes[{i}]", rec, ("name", "split", "frames"))
    files = {k: (None if rec.get(k) is None
                 else os.path.normpath(os.path.join(root, rec[k])))
             for k in ("video", "flow", "camera")}
    takes[rec["name"]] = TakeFiles(rec["name"], rec["split"],
                                   int(rec["frames"]), **files)
  features = raw.get("features")
  return Manifest(os.path.abspath(root), takes, raw.get("settings", {}),
                  None if features is None else os.path.join(root, features))


def set_manifest_features(root: str, features_file: str) -> None:
  """Records DIR/`features_file` (relative to DIR) in the manifest."""
  raw = read_manifest_json(root)
  raw["features"] = os.path.relpath(features_file, root)
  write_manifest(root, raw)


def parse_data_spec(spec: str) -> tuple[str, dict[str, str]]:
  """(path, {"meta": ..., "features": ...}) of a `--data` argument.

  "PKL,meta=META,features=FEATURES" names an authors' pickle with its split
  and features files (either option may be left out); a path that exists as
  written is taken whole, commas and all.

  Raises:
    ValueError: an option other than meta= / features=, or one given twice.
  """
  if os.path.exists(spec) or "," not in spec:
    return spec, {}
  path, *opts = spec.split(",")
  out = {}
  for opt in opts:
    key, sep, value = opt.partition("=")
    if not sep or key not in ("meta", "features") or key in out or not value:
      raise ValueError(f"--data {spec!r}: expected PATH[,meta=FILE]"
                       "[,features=FILE]")
    out[key] = value
  return path, out


def load_dataset(path: str | os.PathLike, meta: str | None = None,
                 features: str | None = None
                 ) -> tuple[authors.AuthorsDataset, Manifest]:
  """Loads a dataset of either source.

  Args:
    path: a directory made by `build_dataset` (its manifest names the
      pickle, meta and features files), or an authors' dataset pickle (in
      their humanoid's frames, converted to egokin's on reading:
      `egokin.motion.convention`), or the command line's `--data` form of
      one with its files, "PKL[,meta=META][,features=FEATURES]"
      (`parse_data_spec`).
    meta: the meta file of an authors' pickle (default: none, no splits).
    features: a separate features pickle {take: (T, 512)}; for a directory
      the manifest's (if any) is the default.

  Returns:
    (dataset, manifest). For an authors' pickle the manifest has no files
    (video / flow / camera None) and empty settings.

  Raises:
    FileNotFoundError: naming the missing path.
    FileFormatError: (a ValueError) for invalid content.
  """
  name, opts = parse_data_spec(os.fspath(path))
  meta = opts.get("meta", meta)
  features = opts.get("features", features)
  if not os.path.exists(name):
    raise FileNotFoundError(f"{name}: no such dataset directory or file")
  if os.path.isdir(name):
    manifest = read_manifest(name)
    raw = read_manifest_json(name)
    feats = features if features is not None else manifest.features
    if feats is not None and not os.path.isfile(feats):
      raise FileNotFoundError(f"{feats}: no such features file")
    ds = authors.read_authors_dataset(
        os.path.join(name, raw["dataset"]), os.path.join(name, raw["meta"]),
        features_path=feats,
        convention=_MANIFEST_CONVENTION[raw["version"]])
    _check_manifest(name, ds, manifest)
    return ds, dataclasses.replace(manifest, features=feats)
  ds = authors.read_authors_dataset(name, meta, features_path=features)
  split = {n: "train" for n in ds.train} | {n: "test" for n in ds.test}
  takes = {n: TakeFiles(n, split.get(n, ""), int(t["qpos"].shape[0]))
           for n, t in ds.takes.items()}
  return ds, Manifest(os.path.dirname(os.path.abspath(name)), takes, {},
                      features)


def _check_manifest(root: str, ds: authors.AuthorsDataset,
                    manifest: Manifest) -> None:
  where = os.path.join(root, MANIFEST)
  for n, files in manifest.takes.items():
    if n not in ds.takes:
      raise eio.FileFormatError(f"{where}: take {n!r} is not in the dataset "
                                "pickle")
    t = ds.takes[n]["qpos"].shape[0]
    if t != files.frames:
      raise eio.FileFormatError(f"{where}: take {n!r}: {files.frames} frames "
                                f"in the manifest, {t} in the dataset")


def take_flow(files: TakeFiles) -> np.ndarray:
  """A take's flow (T, H, W, 2) float32 from its manifest entry."""
  if files.flow is None:
    raise ValueError(f"take {files.name!r}: the dataset has no flow file")
  if not os.path.isfile(files.flow):
    raise FileNotFoundError(f"{files.flow}: no such flow file (take "
                            f"{files.name!r})")
  with np.load(files.flow, allow_pickle=False) as z:
    flow = z["flow"]
  if flow.ndim != 4 or flow.shape[0] != files.frames or flow.shape[-1] != 2:
    raise eio.FileFormatError(
        f"{files.flow}: key 'flow': expected shape ({files.frames}, H, W, 2), "
        f"got {flow.shape}")
  return flow


def split_names(ds: authors.AuthorsDataset, split: str,
                names: Sequence[str] | None = None) -> tuple[str, ...]:
  """Take names of a split ("train" / "test"), optionally among `names`."""
  out = ds.split(split)
  return tuple(n for n in out if names is None or n in names)
