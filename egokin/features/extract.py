"""Per-frame flow features phi_t of any video, or of a whole dataset.

`load_encoder(dir)` reads a checkpoint directory (a training run's, or an
inference export such as the shipped `assets/features/`): config.json and
the latest orbax checkpoint under checkpoints/. `video_features` reads a
video like the training data were made (`egokin.observe.video.read_video`
resized to the config's flow size, resampled to 30 fps), computes its flow
with the config's method and runs the encoder in fixed-size batches. Frame t
gets phi_t (T, D) and the CNN's head velocity (T, 6), describing the motion
from frame t to t+1 (`egokin.features.train.flow_window`). A camera-fused
encoder (`FeatureConfig.camera_window` > 0) also needs the take's camera
track: `encode_flow(..., camera_vels)`, `video_features(..., camera=CSV)`,
and for a dataset its takes' `cam_vels`.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from typing import Any

import numpy as np
import tqdm

from egokin import dataset as dataset_lib
from egokin import io as eio
from egokin.features import train as train_lib

FPS = 30.0
DEFAULT_CHECKPOINT = os.path.join(
    os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(
        __file__)))), "assets", "features")


@dataclasses.dataclass(frozen=True, eq=False)
class Encoder:
  """A loaded feature CNN.

  Attributes:
    config: its FeatureConfig (flow settings resolved).
    params: FlowNet parameters.
    stats: input / target normalisation.
    path: the checkpoint directory.
    step: the training step of the checkpoint.
    predict_fn: jitted (params, x) -> (standardized velocity, phi).
  """

  config: train_lib.FeatureConfig
  params: Any
  stats: train_lib.Stats
  path: str
  step: int
  predict_fn: Callable

  @property
  def embed_dim(self) -> int:
    return self.config.embed_dim


def default_checkpoint() -> str | None:
  """The repository's shipped checkpoint (assets/features/), if present."""
  if os.path.isfile(os.path.join(DEFAULT_CHECKPOINT, train_lib.CONFIG_FILE)):
    return DEFAULT_CHECKPOINT
  return None


def load_encoder(path: str | os.PathLike | None = None) -> Encoder:
  """Loads a feature checkpoint directory (default: `default_checkpoint()`).

  Raises:
    FileNotFoundError: the directory, its config.json or its checkpoints
      are missing (or no path is given and none is shipped).
  """
  if path is None:
    path = default_checkpoint()
    if path is None:
      raise FileNotFoundError(
          f"{DEFAULT_CHECKPOINT}: no shipped feature checkpoint; pass "
          "--checkpoint DIR (a run of `egokin train features`)")
  name = os.fspath(path)
  if not os.path.isdir(name):
    raise FileNotFoundError(f"{name}: no such checkpoint directory")
  config = train_lib.load_config(os.path.join(name, train_lib.CONFIG_FILE))
  config.flow_config()  # flow settings must be resolved
  raw = train_lib.restore_checkpoint(name)
  model = train_lib.make_model(config)
  return Encoder(config, raw["params"], raw["stats"], name,
                 int(np.asarray(raw["step"])),
                 train_lib.make_predict(model))


def align_camera(camera_vels: np.ndarray, num_frames: int,
                 what: str = "camera track") -> np.ndarray:
  """A camera track's (M, 6) velocities cut or edge-padded to the video's
  T frames (a track at most one frame short, e.g. a missing last pose, is
  padded; a longer one is cut).

  Raises:
    ValueError: not (M, 6), or more than one frame shorter than the video.
  """
  v = np.asarray(camera_vels, np.float32)
  if v.ndim != 2 or v.shape[1] != train_lib.VEL_DIM:
    raise ValueError(f"{what}: expected camera velocities of shape (T, 6), "
                     f"got {v.shape}")
  if v.shape[0] < num_frames - 1 or v.shape[0] == 0:
    raise ValueError(f"{what}: {v.shape[0]} frames at 30 fps, but the video "
                     f"has {num_frames}; the camera-fused encoder needs the "
                     "track over the whole video")
  if v.shape[0] < num_frames:
    v = np.concatenate([v, v[-1:]])
  return v[:num_frames]


def encode_flow(encoder: Encoder, flow: np.ndarray,
                camera_vels: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
  """Features of one take's flow.

  Args:
    encoder: from `load_encoder`.
    flow: (T, H, W, 2) pixels, at the encoder's flow size
      (`egokin.observe.flow` convention).
    camera_vels: (T, 6) the take's camera-track velocities
      (`egokin.observe.camera.head_velocities` of the track, the dataset's
      `cam_vels`); needed by a camera-fused encoder, ignored otherwise.

  Returns:
    (phi (T, D) float32, head velocity (T, 6) float32 in m/s and rad/s).

  Raises:
    ValueError: a flow of another size, or a camera-fused encoder without
      `camera_vels`.
  """
  flow = np.asarray(flow)
  fc = encoder.config.flow_config()
  if flow.ndim != 4 or flow.shape[1:] != (fc.height, fc.width, 2):
    raise ValueError(f"flow: expected shape (T, {fc.height}, {fc.width}, 2) "
                     f"(the encoder's flow size), got {flow.shape}")
  n = encoder.config.camera_window
  cam = rows = None
  if n:
    if camera_vels is None:
      raise ValueError(
          f"{encoder.path}: this encoder fuses the camera track "
          f"(camera_window={n}); pass the take's camera trajectory "
          "(`egokin features VIDEO --camera traj.csv`)")
    cam = align_camera(camera_vels, flow.shape[0])
    rows = train_lib.camera_window_index(np.arange(flow.shape[0]), n,
                                         encoder.config.camera_lookahead)
  windows = train_lib.flow_window(flow.shape[0], encoder.config.flow_stack)
  vel, phi = train_lib.predict(encoder.predict_fn, encoder.params,
                               encoder.stats, flow.astype(np.float16),
                               windows, encoder.config.infer_batch, cam, rows)
  return phi, vel


def video_features(encoder: Encoder, video: str | os.PathLike,
                   camera: str | os.PathLike | None = None,
                   cache_dir: str | None = None) -> dict[str, np.ndarray]:
  """Features of a video file (and its camera track, if given).

  Args:
    encoder: from `load_encoder`.
    video: any video OpenCV decodes; resized and resampled to 30 fps.
    camera: optional trajectory CSV (`egokin.observe.camera` format).
    cache_dir: optional flow cache directory.

  Returns:
    {"features": (T, D), "head_vels_pred": (T, 6), "fps": (), and with
    `camera`: "camera_time" (M,) s, "camera_pose" (M, 7), "camera_vels"
    (M, 6) (`head_velocities` of the track, resampled to 30 fps)}.

  Raises:
    FileNotFoundError: a missing video or camera file.
    ValueError: a file that cannot be decoded / parsed, naming it.
  """
  # pylint: disable=import-outside-toplevel
  from egokin.observe import camera as camera_lib
  from egokin.observe import flow as flow_lib
  # pylint: enable=import-outside-toplevel
  traj = None if camera is None else camera_lib.read_trajectory(camera)
  track_vels = (None if traj is None
                else camera_lib.head_velocities(traj.pose))
  flow = flow_lib.video_flow(video, encoder.config.flow_config(), cache_dir)
  cam_vels = track_vels
  if track_vels is not None and encoder.config.camera_window:
    # Aligned here so that a length error names the CSV.
    cam_vels = align_camera(track_vels, flow.shape[0], os.fspath(camera))
  phi, vel = encode_flow(encoder, flow, cam_vels)
  out = {"features": phi, "head_vels_pred": vel, "fps": np.float64(FPS)}
  if traj is not None:
    out["camera_time"] = traj.time
    out["camera_pose"] = traj.pose
    out["camera_vels"] = track_vels
  return out


def write_video_features(encoder: Encoder, video: str, out: str,
                         camera: str | None = None,
                         cache_dir: str | None = None
                         ) -> dict[str, np.ndarray]:
  """`video_features` written atomically to an .npz at `out`."""
  arrays = video_features(encoder, video, camera, cache_dir)
  d = os.path.dirname(os.path.abspath(out))
  os.makedirs(d, exist_ok=True)
  eio.atomic_save_npz(out, **arrays,
                      checkpoint=np.frombuffer(
                          os.path.abspath(encoder.path).encode(), np.uint8))
  return arrays


def write_videos_features(encoder: Encoder, videos, out_dir: str,
                          camera_dir: str | None = None,
                          cache_dir: str | None = None,
                          progress: bool = True) -> list[str]:
  """`write_video_features` of each of `videos` (files or folders,
  `egokin.observe.video.list_videos`) into OUT_DIR/<stem>.npz, with the
  camera track CAMERA_DIR/<stem>.csv of each when a folder is given and the
  flows cached in `cache_dir`. Returns the paths written, in order.

  Raises:
    FileNotFoundError: a missing video, folder or camera CSV (named, before
      anything is computed).
    ValueError: a video that cannot be decoded (the takes before it stay
      written).
  """
  from egokin.observe import video as video_lib  # pylint: disable=import-outside-toplevel
  files = video_lib.list_videos(videos)
  stems = [os.path.splitext(os.path.basename(v))[0] for v in files]
  cams = [None] * len(files)
  if camera_dir is not None:
    cams = [os.path.join(camera_dir, s + ".csv") for s in stems]
    missing = [c for c in cams if not os.path.isfile(c)]
    if missing:
      raise FileNotFoundError(f"{camera_dir}: no camera track "
                              f"{', '.join(map(os.path.basename, missing))} "
                              "for the video of the same name")
  outs = [os.path.join(out_dir, s + ".npz") for s in stems]
  for video, cam, out in tqdm.tqdm(list(zip(files, cams, outs)),
                                   desc="features", unit="video",
                                   disable=not progress):
    write_video_features(encoder, video, out, cam, cache_dir)
  return outs


def write_dataset_features(dataset_dir: str, encoder: Encoder,
                           progress: bool = True) -> str:
  """Extracts every take's features into DIR/features.pkl (authors' separate
  features pickle {take: (T, 512)}) and records it in the manifest.

  Raises:
    ValueError: the encoder's flow settings differ from the dataset's, or
      its embedding is not the authors' 512 wide.
  """
  manifest = dataset_lib.read_manifest(dataset_dir)
  try:
    train_lib.resolve_flow(encoder.config, manifest)
  except ValueError as e:
    raise ValueError(f"{encoder.path}: {e}") from None
  from egokin.motion import authors  # pylint: disable=import-outside-toplevel
  if encoder.embed_dim != authors.FEATURE_DIM:
    raise ValueError(f"{encoder.path}: embed_dim {encoder.embed_dim}, but the "
                     f"authors' of_features are {authors.FEATURE_DIM} wide")
  ds = None
  if encoder.config.camera_window:
    ds, _ = dataset_lib.load_dataset(dataset_dir)
  feats = {}
  for name, files in tqdm.tqdm(manifest.takes.items(), desc="features",
                               unit="take", disable=not progress):
    cam = None
    if ds is not None:
      cam = ds.takes[name].get("cam_vels")
      if cam is None:
        raise ValueError(f"{dataset_dir}: take {name!r} has no 'cam_vels' "
                         f"(T, 6), which the camera-fused encoder "
                         f"{encoder.path} needs")
    phi, _ = encode_flow(encoder, dataset_lib.take_flow(files), cam)
    feats[name] = phi
  path = os.path.join(dataset_dir, dataset_lib.FEATURES_PICKLE)
  eio.atomic_pickle_dump(path, feats, protocol=4)
  dataset_lib.set_manifest_features(dataset_dir, path)
  return path
