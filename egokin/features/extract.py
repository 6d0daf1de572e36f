"""Per-frame flow features phi_t of any video, or of a whole dataset.

`load_encoder(dir)` reads a checkpoint directory (a training run's, or an
inference export such as the shipped `assets/features/`): config.json and
the latest orbax checkpoint under checkpoints/. `video_features` reads a
video like the training data were made (`egokin.observe.video.read_video`
resized to the config's flow size, resampled to 30 fps), computes its flow
with the config's method and runs the encoder in fixed-size batches. Frame t
gets phi_t (T, D) and the CNN's head velocity (T, 6), describing the motion
from frame t to t+1 (`egokin.features.train.flow_window`).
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


def encode_flow(encoder: Encoder, flow: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
  """Features of one take's flow.

  Args:
    encoder: from `load_encoder`.
    flow: (T, H, W, 2) pixels, at the encoder's flow size
      (`egokin.observe.flow` convention).

  Returns:
    (phi (T, D) float32, head velocity (T, 6) float32 in m/s and rad/s).
  """
  flow = np.asarray(flow)
  fc = encoder.config.flow_config()
  if flow.ndim != 4 or flow.shape[1:] != (fc.height, fc.width, 2):
    raise ValueError(f"flow: expected shape (T, {fc.height}, {fc.width}, 2) "
                     f"(the encoder's flow size), got {flow.shape}")
  windows = train_lib.flow_window(flow.shape[0], encoder.config.flow_stack)
  vel, phi = train_lib.predict(encoder.predict_fn, encoder.params,
                               encoder.stats, flow.astype(np.float16),
                               windows, encoder.config.infer_batch)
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
  flow = flow_lib.video_flow(video, encoder.config.flow_config(), cache_dir)
  phi, vel = encode_flow(encoder, flow)
  out = {"features": phi, "head_vels_pred": vel, "fps": np.float64(FPS)}
  if traj is not None:
    out["camera_time"] = traj.time
    out["camera_pose"] = traj.pose
    out["camera_vels"] = camera_lib.head_velocities(traj.pose)
  return out


def write_video_features(encoder: Encoder, video: str, out: str,
                         camera: str | None = None) -> dict[str, np.ndarray]:
  """`video_features` written atomically to an .npz at `out`."""
  arrays = video_features(encoder, video, camera)
  d = os.path.dirname(os.path.abspath(out))
  os.makedirs(d, exist_ok=True)
  eio.atomic_save_npz(out, **arrays,
                      checkpoint=np.frombuffer(
                          os.path.abspath(encoder.path).encode(), np.uint8))
  return arrays


def write_dataset_features(dataset_dir: str, encoder: Encoder,
                           progress: bool = True) -> str:
  """Extracts every take's features into DIR/features.pkl (authors' separate
  features pickle {take: (T, 512)}) and records it in the manifest.

  Raises:
    ValueError: the encoder's flow settings differ from the dataset's, or
      its embedding is not the authors' 512 wide.
  """
  manifest = dataset_lib.read_manifest(dataset_dir)
  fc = manifest.flow_config()
  if fc is not None and fc != encoder.config.flow_config():
    raise ValueError(f"{encoder.path}: flow settings {encoder.config.flow_config()} "
                     f"differ from the dataset's {fc} ({dataset_dir})")
  from egokin.motion import authors  # pylint: disable=import-outside-toplevel
  if encoder.embed_dim != authors.FEATURE_DIM:
    raise ValueError(f"{encoder.path}: embed_dim {encoder.embed_dim}, but the "
                     f"authors' of_features are {authors.FEATURE_DIM} wide")
  feats = {}
  for name, files in tqdm.tqdm(manifest.takes.items(), desc="features",
                               unit="take", disable=not progress):
    phi, _ = encode_flow(encoder, dataset_lib.take_flow(files))
    feats[name] = phi
  path = os.path.join(dataset_dir, dataset_lib.FEATURES_PICKLE)
  eio.atomic_pickle_dump(path, feats, protocol=4)
  dataset_lib.set_manifest_features(dataset_dir, path)
  return path
