"""Training the flow CNN to regress head velocities; checkpoints; evaluation.

Data. Every frame t of a take gives one example: the flow window
`flow_window` (flow[t+2-k .. t+1], k = `flow_stack`, clamped) as input and
the take's `head_vels[t]` (heading-frame linear velocity m/s, head-frame
angular velocity rad/s, `egokin.observe.camera.head_velocities`) as target.
Targets are standardized by the training split's per-dimension mean / std,
flow is divided by its training RMS (`Stats`); both are saved with the
parameters so the encoder can be used alone.

Training. `make_train_chunk` builds one jitted function running `n` adam
steps as a `lax.scan` over device-resident data; step s samples its batch
with `fold_in(key, s)`, so a run resumed from a checkpoint takes the same
steps as one never stopped. The host loop (`train`) only logs (tqdm,
TensorBoard scalars `train/loss`, `train/lr`, `eval/*`), saves orbax
checkpoints every `checkpoint_every` steps under OUT/checkpoints/<step>/
(with the config as OUT/config.json beside them) and evaluates.

Camera fusion (`camera_window` = n > 0): the network also sees the
take's camera track (`cam_vels`, the VIO-like estimate a deployed system
has): its velocities over the n intervals ending with the current one, and
the `camera_lookahead` = m intervals after it (`camera_window_index`),
standardized with the target statistics (`camera_input`). m = 0 keeps the
encoder causal (a streaming system); m > 0 is for offline estimation from
a recorded video and track, where the track after frame t is known (the
features then lag the video by m frames in a live system). A monocular flow field fixes the translation only up to
the scene's depth; the track gives the metric scale and the flow the
current interval's detail, so the two together can be more precise than
either.

Augmentation (`mirror`): each training example is flipped left-right with
probability 1/2 (`mirror_example`): the image columns reversed, the
horizontal flow negated, and the targets of the mirrored motion, the
heading-frame lateral velocity, head roll rate and yaw rate negated
(`MIRROR_SIGN`; the head camera's image x is the head's lateral axis), and
so are the camera-track inputs.

Evaluation (`evaluate`) on held-out takes (the dataset's test split):
head-velocity RMSE of the CNN against three baselines that see ground
truth: constant velocity (v_t = v_{t-1}), zero velocity and the training
mean; and, for takes with a camera track (`cam_vels`, the VIO-like
estimate), two baselines a deployed system could run: the camera track's
own velocity over the same interval, and its constant-velocity
extrapolation (cam_vels[t-1]), and a linear filter of the track
(`camera_window_linear`: ridge regression from the track's velocities over
the camera branch's window, to the head velocity, fit on the training
split; n = `camera_window` and m = `camera_lookahead`, or n =
`CAMERA_FILTER_WINDOW`, m = 0 for a flow-only model), what the track alone gives. Frame 0 of each take is left out for all of
them (the constant velocity baselines have no previous frame there). RMSEs are reported in
physical units: `linear` over the 3 linear components (m/s), `angular`
over the 3 angular ones (rad/s), and `standardized` over all 6 in units of
the training std (so both kinds count alike).
"""

from __future__ import annotations

import dataclasses
import os
import typing
from collections.abc import Iterable, Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
import tqdm

from egokin import dataset as dataset_lib
from egokin import io as eio
from egokin.features import model as model_lib
from egokin.train.checkpoint import saved_abstract

CONFIG_FILE = "config.json"
EVAL_FILE = "eval.json"
CHECKPOINT_DIR = "checkpoints"
TB_DIR = "tb"
VEL_DIM = 6
# Head velocities of the left-right mirrored motion: (vx, vy, vz, wx, wy, wz)
# times this (x is the head's and heading frame's lateral axis; angular
# velocity is a pseudo-vector, so its components in the mirror plane flip).
MIRROR_SIGN = np.array([-1.0, 1.0, 1.0, 1.0, -1.0, -1.0], np.float32)
# Intervals of the camera-track linear-filter baseline of a flow-only model.
CAMERA_FILTER_WINDOW = 8


@dataclasses.dataclass(frozen=True)
class FeatureConfig:
  """Feature CNN: model sizes, optimisation, flow settings.

  The flow settings (method, preset, size) must be those of the dataset's
  flow files; None takes them from the dataset's manifest at training time
  (the saved config.json has them filled in), and `egokin features`
  computes the flow of a new video with them.
  """

  widths: tuple[int, ...] = (16, 32, 64, 128)  # stem + residual stages
  embed_dim: int = 512  # D of phi_t (the authors' of_features are 512)
  stem_stride: int = 2  # 2: 3x3 conv stem; k > 2: k x k patchify stem
  flow_stack: int = 1  # consecutive flows per input (1 or 2)
  mirror: bool = False  # left-right mirror augmentation (probability 1/2)
  camera_window: int = 0  # camera-track intervals fed with the flow (0: flow only)
  camera_lookahead: int = 0  # track intervals after the current one (0: causal)
  learning_rate: float = 1e-3  # adamw peak, warmup + cosine decay
  warmup_steps: int = 100
  weight_decay: float = 1e-4
  batch_size: int = 64
  steps: int = 3000
  seed: int = 0
  log_every: int = 50  # steps per jitted chunk, and per log line
  checkpoint_every: int = 500
  max_to_keep: int = 2
  infer_batch: int = 256  # frames per encoder call at inference
  flow_method: str | None = None
  flow_preset: str | None = None
  flow_width: int | None = None
  flow_height: int | None = None

  def __post_init__(self):
    object.__setattr__(self, "widths", tuple(int(w) for w in self.widths))
    for f in ("embed_dim", "stem_stride", "flow_stack", "batch_size", "steps", "log_every",
              "checkpoint_every", "max_to_keep", "infer_batch"):
      if getattr(self, f) <= 0:
        raise ValueError(f"FeatureConfig.{f} must be positive, got "
                         f"{getattr(self, f)}")
    if not self.widths or any(w <= 0 for w in self.widths):
      raise ValueError(f"FeatureConfig.widths must be positive, got "
                       f"{self.widths}")
    if self.camera_window < 0 or self.camera_lookahead < 0:
      raise ValueError(f"FeatureConfig.camera_window and camera_lookahead "
                       f"must be >= 0, got {self.camera_window}, "
                       f"{self.camera_lookahead}")
    if self.camera_lookahead and not self.camera_window:
      raise ValueError("FeatureConfig.camera_lookahead needs a camera-fused "
                       "encoder (camera_window > 0)")
    if self.learning_rate <= 0 or self.weight_decay < 0:
      raise ValueError("FeatureConfig: learning_rate must be > 0 and "
                       "weight_decay >= 0")

  @property
  def camera_intervals(self) -> int:
    """Track intervals per example: camera_window + camera_lookahead."""
    return self.camera_window + self.camera_lookahead

  def to_dict(self) -> dict[str, Any]:
    d = dataclasses.asdict(self)
    d["widths"] = list(self.widths)
    return d

  @classmethod
  def from_dict(cls, d: Mapping[str, Any], where: str = "config"
                ) -> "FeatureConfig":
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
      raise ValueError(f"{where}: unknown FeatureConfig fields {unknown}; "
                       f"expected some of {sorted(names)}")
    return cls(**d)

  def flow_config(self):
    """The `FlowConfig` of the inputs (flow fields must be resolved)."""
    from egokin.observe.flow import FlowConfig  # pylint: disable=import-outside-toplevel
    if None in (self.flow_method, self.flow_preset, self.flow_width,
                self.flow_height):
      raise ValueError("FeatureConfig: flow settings are not resolved (train "
                       "on a dataset, or set flow_method, flow_preset, "
                       "flow_width, flow_height)")
    return FlowConfig(method=self.flow_method, preset=self.flow_preset,
                      width=self.flow_width, height=self.flow_height)


def save_config(path: str, config: FeatureConfig) -> None:
  eio.atomic_write_json(path, config.to_dict(), sort_keys=True)


def load_config(path: str) -> FeatureConfig:
  """Reads a FeatureConfig JSON (a full or partial set of fields)."""
  from egokin.config_json import read_json_object  # pylint: disable=import-outside-toplevel
  return FeatureConfig.from_dict(read_json_object(path), path)


def _parse_value(text: str, annotation: Any, key: str) -> Any:
  """Parses `text` as a field of type `annotation` (int, float, str, bool,
  tuple[int, ...], X | None)."""
  args = typing.get_args(annotation)
  if type(None) in args:
    if text.strip().lower() in ("none", "null", ""):
      return None
    annotation = next(a for a in args if a is not type(None))
  origin = typing.get_origin(annotation)
  try:
    if origin is tuple:
      elem = typing.get_args(annotation)[0]
      return tuple(elem(s) for s in text.replace(" ", "").strip("()[]")
                   .split(",") if s)
    if annotation is bool:
      if text.lower() not in ("true", "false", "1", "0"):
        raise ValueError(text)
      return text.lower() in ("true", "1")
    return annotation(text)
  except ValueError:
    raise ValueError(f"--set {key}={text}: expected a value of type "
                     f"{getattr(annotation, '__name__', annotation)}") from None


def apply_overrides(config: FeatureConfig,
                    overrides: Iterable[str]) -> FeatureConfig:
  """`config` with "key=value" overrides (the CLI's --set) applied."""
  hints = typing.get_type_hints(FeatureConfig)
  changes = {}
  for item in overrides:
    key, sep, value = item.partition("=")
    key = key.strip()
    if not sep:
      raise ValueError(f"--set {item!r}: expected key=value")
    if key not in hints:
      raise ValueError(f"--set {item!r}: unknown field {key!r}; expected one "
                       f"of {sorted(hints)}")
    changes[key] = _parse_value(value.strip(), hints[key], key)
  return dataclasses.replace(config, **changes)


def resolve_flow(config: FeatureConfig,
                 manifest: dataset_lib.Manifest) -> FeatureConfig:
  """Fills unset flow settings from the dataset; refuses a mismatch."""
  fc = manifest.flow_config()
  if fc is None:
    raise ValueError(f"{manifest.root}: the dataset records no flow settings "
                     "(is it an egokin dataset directory?)")
  want = {"flow_method": fc.method, "flow_preset": fc.preset,
          "flow_width": fc.width, "flow_height": fc.height}
  for k, v in want.items():
    if getattr(config, k) is not None and getattr(config, k) != v:
      raise ValueError(f"FeatureConfig.{k}={getattr(config, k)!r} but the "
                       f"dataset {manifest.root} has flow {k[5:]}={v!r}")
  return dataclasses.replace(config, **want)


# ----------------------------------------------------------------------------
# Data.


class Stats(NamedTuple):
  """Input / target normalisation, fit on the training split."""

  target_mean: np.ndarray  # (6,)
  target_std: np.ndarray  # (6,)
  flow_scale: np.ndarray  # () pixels: RMS of the training flow


class FlowData(NamedTuple):
  """Frames of several takes, ready for batching.

  flows: (F, H, W, 2) float16, the takes' flows one after another.
  windows: (M, k) int32 indices into `flows`, the input of each example.
  targets: (M, 6) float32 head velocities.
  take: (M,) int32 index of the example's take in `names`.
  frame: (M,) int32 frame index in its take.
  names: take names.
  camera: (M, 6) float32 the camera track's velocities (`cam_vels`) over
    the same intervals, or None when a take has none.
  """

  flows: np.ndarray
  windows: np.ndarray
  targets: np.ndarray
  take: np.ndarray
  frame: np.ndarray
  names: tuple[str, ...]
  camera: np.ndarray | None = None


def flow_window(num_frames: int, stack: int) -> np.ndarray:
  """Flow indices (T, k) of each frame's input: t+2-k .. t+1, clamped.

  flow[t+1] is the motion of frame t -> t+1, the interval of the forward-
  difference head velocity at t (the last frame reuses flow[T-1], as
  head_vels[T-1] repeats head_vels[T-2]).
  """
  t = np.arange(num_frames)[:, None]
  offsets = np.arange(2 - stack, 2)[None, :]
  return np.clip(t + offsets, 0, num_frames - 1).astype(np.int32)


def load_split(ds, manifest: dataset_lib.Manifest, names: Sequence[str],
               stack: int, progress: bool = False) -> FlowData:
  """Flows and head-velocity targets of the takes `names`."""
  flows, windows, targets, take, frame, camera = [], [], [], [], [], []
  offset = 0
  for i, name in enumerate(tqdm.tqdm(names, desc="loading flow", unit="take",
                                     disable=not progress)):
    f = dataset_lib.take_flow(manifest.takes[name])
    v = np.asarray(ds.takes[name]["head_vels"], np.float32)
    n = f.shape[0]
    if v.shape[0] != n:
      raise ValueError(f"take {name!r}: {n} flow frames but {v.shape[0]} "
                       "head_vels rows")
    cam = ds.takes[name].get("cam_vels")
    if cam is not None and np.shape(cam) == v.shape:
      camera.append(np.asarray(cam, np.float32))
    flows.append(f.astype(np.float16))
    windows.append(flow_window(n, stack) + offset)
    targets.append(v)
    take.append(np.full(n, i, np.int32))
    frame.append(np.arange(n, dtype=np.int32))
    offset += n
  if not flows:
    raise ValueError("load_split: no takes")
  return FlowData(np.concatenate(flows), np.concatenate(windows),
                  np.concatenate(targets), np.concatenate(take),
                  np.concatenate(frame), tuple(names),
                  np.concatenate(camera) if len(camera) == len(names)
                  else None)


def camera_window_index(frame: np.ndarray, n: int,
                        lookahead: int = 0) -> np.ndarray:
  """Rows (M, n + lookahead) of each example's camera-track window.

  Args:
    frame: (M,) frame index of each example in its take; the examples of a
      take are consecutive rows with frames 0, 1, ... (as `load_split` lays
      them out).
    n: intervals up to and including the current one.
    lookahead: intervals after the current one.

  Returns:
    int32 row indices i-n+1 .. i+lookahead of the same take (clamped at its
    first and last frame), oldest first.
  """
  frame = np.asarray(frame, np.int64)
  m = frame.shape[0]
  rows = np.arange(m)
  first = rows - frame
  # A take's last row: the row before the next take's frame 0.
  starts = np.flatnonzero(frame == 0)
  ends = np.append(starts[1:], m) - 1
  last = ends[np.searchsorted(starts, rows, side="right") - 1]
  offsets = np.arange(1 - n, 1 + lookahead)[None, :]
  return np.clip(rows[:, None] + offsets, first[:, None],
                 last[:, None]).astype(np.int32)


def camera_input(camera: jnp.ndarray, rows: jnp.ndarray, stats: Stats,
                 sign: jnp.ndarray | None = None) -> jnp.ndarray:
  """The camera branch's input of a batch.

  Args:
    camera: (M, 6) camera-track velocities, m/s and rad/s.
    rows: (B, n) rows of each example's window (`camera_window_index`).
    stats: the target statistics standardize the velocities.
    sign: optional (B, 6) per-example factor (the mirror's `MIRROR_SIGN`,
      or ones).

  Returns:
    (B, 6n) float32: the window's standardized velocities, oldest first.
  """
  v = jnp.asarray(camera, jnp.float32)[rows]  # (B, n, 6)
  if sign is not None:
    v = v * sign[:, None, :]
  v = (v - jnp.asarray(stats.target_mean)) / jnp.asarray(stats.target_std)
  return v.reshape(v.shape[0], -1)


def require_camera(data: FlowData, camera_window: int, what: str) -> None:
  """Raises unless `data` has the camera track a camera-fused encoder
  (`camera_window` > 0) needs."""
  if camera_window and data.camera is None:
    raise ValueError(
        f"{what}: FeatureConfig.camera_window={camera_window} needs "
        "every take's camera track (the dataset key 'cam_vels', shape "
        "(T, 6), as `egokin synth dataset --camera-noise vio` writes); "
        "some takes have none")


def fit_stats(data: FlowData) -> Stats:
  mean = data.targets.mean(0)
  std = np.maximum(data.targets.std(0), 1e-3)
  rms = np.sqrt(np.mean(np.square(data.flows.astype(np.float32))))
  return Stats(mean.astype(np.float32), std.astype(np.float32),
               np.float32(max(float(rms), 1e-3)))


def make_input(flows: jnp.ndarray, windows: jnp.ndarray,
               flow_scale: jnp.ndarray) -> jnp.ndarray:
  """Network input of a batch.

  Args:
    flows: (F, H, W, 2) flow, pixels.
    windows: (B, k) indices into `flows`.
    flow_scale: () pixels.

  Returns:
    (B, H, W, 2k) float32, flows of the window stacked on channels, scaled.
  """
  x = jnp.asarray(flows)[windows].astype(jnp.float32)  # (B, k, H, W, 2)
  b, k, h, w, c = x.shape
  x = jnp.transpose(x, (0, 2, 3, 1, 4)).reshape(b, h, w, k * c)
  return x / flow_scale


def mirror_example(x: jnp.ndarray, velocity: jnp.ndarray
                   ) -> tuple[jnp.ndarray, jnp.ndarray]:
  """The left-right mirror of network inputs and their head velocities.

  Args:
    x: (..., H, W, 2k) flows stacked on channels (u, v, u, v, ...).
    velocity: (..., 6) head velocities in physical units.

  Returns:
    x with its columns reversed and every u channel negated; velocity times
    `MIRROR_SIGN`.
  """
  sign = jnp.tile(jnp.array([-1.0, 1.0], x.dtype), x.shape[-1] // 2)
  return x[..., :, ::-1, :] * sign, velocity * MIRROR_SIGN


# ----------------------------------------------------------------------------
# Optimisation.


def make_optimizer(config: FeatureConfig) -> optax.GradientTransformation:
  schedule = optax.warmup_cosine_decay_schedule(
      0.0, config.learning_rate, min(config.warmup_steps, config.steps),
      config.steps, end_value=0.05 * config.learning_rate)
  return optax.adamw(schedule, weight_decay=config.weight_decay)


def learning_rate(config: FeatureConfig, step: int) -> float:
  schedule = optax.warmup_cosine_decay_schedule(
      0.0, config.learning_rate, min(config.warmup_steps, config.steps),
      config.steps, end_value=0.05 * config.learning_rate)
  return float(schedule(step))


def make_model(config: FeatureConfig) -> model_lib.FlowNet:
  return model_lib.make_model(config.widths, config.embed_dim, VEL_DIM,
                              config.stem_stride,
                              VEL_DIM * config.camera_intervals)


def init_state(config: FeatureConfig, model: model_lib.FlowNet,
               optimizer: optax.GradientTransformation,
               input_shape: tuple[int, int, int]) -> dict[str, Any]:
  """{"step", "params", "opt_state"} at step 0; input_shape (H, W, C)."""
  cam = (jnp.zeros((1, VEL_DIM * config.camera_intervals))
         if config.camera_window else None)
  params = model.init(jax.random.PRNGKey(config.seed),
                      jnp.zeros((1,) + tuple(input_shape)), cam)["params"]
  return {"step": jnp.asarray(0, jnp.int32), "params": params,
          "opt_state": optimizer.init(params)}


def compute_loss(params, model: model_lib.FlowNet, x: jnp.ndarray,
                 y: jnp.ndarray, camera: jnp.ndarray | None = None
                 ) -> jnp.ndarray:
  """MSE of standardized head velocities.

  Args:
    params: FlowNet parameters.
    model: the FlowNet.
    x: (B, H, W, C) network input (`make_input`).
    y: (B, 6) standardized targets.
    camera: (B, 6n) camera input (`camera_input`) of a camera-fused model.

  Returns:
    () mean over batch and dimensions of (prediction - y)^2.
  """
  pred, _ = model.apply({"params": params}, x, camera)
  return jnp.mean(jnp.square(pred - y))


def make_train_chunk(model: model_lib.FlowNet,
                     optimizer: optax.GradientTransformation,
                     config: FeatureConfig, data: FlowData, stats: Stats):
  """A jitted `chunk(state, key, n) -> (state, losses (n,))` of n steps.

  The training data live on the device; step s draws `batch_size` examples
  uniformly with `fold_in(key, s)`. `n` is static (one compile per chunk
  length).
  """
  require_camera(data, config.camera_window, "training data")
  flows = jnp.asarray(data.flows)
  windows = jnp.asarray(data.windows)
  v_all = jnp.asarray(data.targets, jnp.float32)
  if config.camera_window:
    cam_all = jnp.asarray(data.camera, jnp.float32)
    cam_rows = jnp.asarray(camera_window_index(
        data.frame, config.camera_window, config.camera_lookahead))
  mean = jnp.asarray(stats.target_mean)
  std = jnp.asarray(stats.target_std)
  scale = jnp.asarray(stats.flow_scale)
  m = windows.shape[0]

  def step(state, key):
    k = jax.random.fold_in(key, state["step"])
    k_idx, k_flip = jax.random.split(k)
    idx = jax.random.randint(k_idx, (config.batch_size,), 0, m)
    x = make_input(flows, windows[idx], scale)
    v = v_all[idx]
    sign = jnp.ones((config.batch_size, VEL_DIM), jnp.float32)
    if config.mirror:
      flip = jax.random.bernoulli(k_flip, 0.5, (config.batch_size,))
      xm, vm = mirror_example(x, v)
      x = jnp.where(flip[:, None, None, None], xm, x)
      v = jnp.where(flip[:, None], vm, v)
      sign = jnp.where(flip[:, None], jnp.asarray(MIRROR_SIGN), sign)
    cam = (camera_input(cam_all, cam_rows[idx], stats, sign)
           if config.camera_window else None)
    loss, grads = jax.value_and_grad(compute_loss)(state["params"], model, x,
                                                   (v - mean) / std, cam)
    updates, opt_state = optimizer.update(grads, state["opt_state"],
                                          state["params"])
    params = optax.apply_updates(state["params"], updates)
    return {"step": state["step"] + 1, "params": params,
            "opt_state": opt_state}, loss

  def chunk(state, key, n):
    return jax.lax.scan(lambda s, _: step(s, key), state, None, length=n)

  return jax.jit(chunk, static_argnums=2)


# ----------------------------------------------------------------------------
# Prediction and evaluation.


def make_predict(model: model_lib.FlowNet):
  """Jitted (params, x (B, H, W, C)[, camera (B, 6n)]) ->
  (velocity std (B, 6), phi (B, D))."""
  return jax.jit(lambda params, x, camera=None: model.apply(
      {"params": params}, x, camera))


def predict(predict_fn, params, stats: Stats, flows: np.ndarray,
            windows: np.ndarray, batch: int, camera: np.ndarray | None = None,
            camera_rows: np.ndarray | None = None
            ) -> tuple[np.ndarray, np.ndarray]:
  """Head velocities (M, 6) in m/s, rad/s and embeddings (M, D).

  A camera-fused encoder also takes `camera` (the (M', 6) track velocities)
  and `camera_rows` ((M, n) rows of each example's window,
  `camera_window_index`). Batches are padded to `batch` so the encoder
  compiles once.
  """
  flows = jnp.asarray(flows)
  if (camera is None) != (camera_rows is None):
    raise ValueError("predict: pass both camera and camera_rows, or neither")
  vel, phi = [], []
  m = windows.shape[0]
  for s in range(0, m, batch):
    w = windows[s:s + batch]
    n = w.shape[0]
    rows = None if camera_rows is None else camera_rows[s:s + batch]
    if n < batch:
      w = np.concatenate([w, np.repeat(w[-1:], batch - n, 0)])
      if rows is not None:
        rows = np.concatenate([rows, np.repeat(rows[-1:], batch - n, 0)])
    cam = (None if rows is None else
           camera_input(camera, jnp.asarray(rows), stats))
    v, p = predict_fn(params, make_input(flows, jnp.asarray(w),
                                         stats.flow_scale), cam)
    vel.append(np.asarray(v)[:n])
    phi.append(np.asarray(p)[:n])
  vel = np.concatenate(vel) * stats.target_std + stats.target_mean
  return vel.astype(np.float32), np.concatenate(phi).astype(np.float32)


def compute_rmse(pred: np.ndarray, target: np.ndarray,
                 std: np.ndarray) -> dict[str, Any]:
  """RMSEs of (M, 6) head velocities.

  Returns:
    {"linear": m/s over dims 0-2, "angular": rad/s over dims 3-5,
     "standardized": over all 6 after dividing by `std` (6,),
     "per_dim": [6] in physical units}.
  """
  e = np.asarray(pred, np.float64) - np.asarray(target, np.float64)
  return {"linear": float(np.sqrt(np.mean(e[:, :3] ** 2))),
          "angular": float(np.sqrt(np.mean(e[:, 3:] ** 2))),
          "standardized": float(np.sqrt(np.mean((e / std) ** 2))),
          "per_dim": np.sqrt(np.mean(e ** 2, 0)).tolist()}


BASELINES = ("constant_velocity", "zero_velocity", "mean_velocity",
             "camera_velocity", "camera_constant_velocity",
             "camera_window_linear")


class CameraFilter(NamedTuple):
  """A linear filter of the camera track: head velocity (6,) =
  [window (6(n + m),), 1] @ weights."""

  weights: np.ndarray  # (6(n + m) + 1, 6)
  window: int  # n, up to the current interval
  lookahead: int = 0  # m, after it


def _camera_design(data: FlowData, n: int, lookahead: int) -> np.ndarray:
  rows = camera_window_index(data.frame, n, lookahead)
  x = np.asarray(data.camera, np.float64)[rows].reshape(rows.shape[0], -1)
  return np.concatenate([x, np.ones((x.shape[0], 1))], axis=1)


def fit_camera_filter(data: FlowData, n: int, lookahead: int = 0,
                      ridge: float = 1e-3) -> CameraFilter | None:
  """Ridge regression of the targets on the camera track's velocities over
  the last n intervals and the `lookahead` after them (frames t >= 1); None
  when `data` has no camera track."""
  if data.camera is None:
    return None
  keep = data.frame >= 1
  x = _camera_design(data, n, lookahead)[keep]
  y = np.asarray(data.targets, np.float64)[keep]
  a = x.T @ x + ridge * x.shape[0] * np.eye(x.shape[1])
  return CameraFilter(np.linalg.solve(a, x.T @ y).astype(np.float32), n,
                      lookahead)


def baseline_camera_filter(train_data: FlowData, config: FeatureConfig
                           ) -> CameraFilter | None:
  """The `camera_window_linear` baseline of an evaluation, fitted on the
  training split: over the encoder's own track window and look-ahead for a
  camera-fused encoder, else over CAMERA_FILTER_WINDOW intervals."""
  if config.camera_window:
    return fit_camera_filter(train_data, config.camera_window,
                             config.camera_lookahead)
  return fit_camera_filter(train_data, CAMERA_FILTER_WINDOW)


def apply_camera_filter(f: CameraFilter, data: FlowData) -> np.ndarray:
  """(M, 6) the filter's head velocities for every example of `data`."""
  return (_camera_design(data, f.window, f.lookahead) @ f.weights
          ).astype(np.float32)


def _previous(x: np.ndarray, frame: np.ndarray) -> np.ndarray:
  """x[t-1] within each take (frame 0 keeps x[0])."""
  prev = np.roll(x, 1, axis=0)
  first = frame == 0
  prev[first] = x[first]
  return prev


def baseline_predictions(data: FlowData, train_mean: np.ndarray
                         ) -> dict[str, np.ndarray]:
  """Baselines (M, 6). Ground truth: constant velocity (v_t = v_{t-1},
  frame 0 keeps v_0), zero velocity, the training mean. With a camera
  track: its velocity over the same interval (`camera_velocity`) and its
  previous one (`camera_constant_velocity`)."""
  out = {"constant_velocity": _previous(data.targets, data.frame),
         "zero_velocity": np.zeros_like(data.targets),
         "mean_velocity": np.broadcast_to(train_mean,
                                          data.targets.shape).copy()}
  if data.camera is not None:
    out["camera_velocity"] = np.asarray(data.camera, np.float32)
    out["camera_constant_velocity"] = _previous(out["camera_velocity"],
                                                data.frame)
  return out


def evaluate(predict_fn, params, stats: Stats, data: FlowData,
             batch: int, camera_window: int = 0,
             camera_filter: CameraFilter | None = None,
             camera_lookahead: int = 0) -> dict[str, Any]:
  """RMSE of the CNN and of the baselines on `data` (frames t >= 1).

  `camera_window` > 0: the encoder is camera-fused and sees `data.camera`
  over that many intervals up to the current one and `camera_lookahead`
  after it. `camera_filter` (`fit_camera_filter` on the training split)
  adds the `camera_window_linear` baseline."""
  require_camera(data, camera_window, "evaluate")
  cam = rows = None
  if camera_window:
    cam, rows = data.camera, camera_window_index(data.frame, camera_window,
                                                 camera_lookahead)
  pred, _ = predict(predict_fn, params, stats, data.flows, data.windows,
                    batch, cam, rows)
  keep = data.frame >= 1
  out = {"frames": int(keep.sum()), "takes": list(data.names),
         "cnn": compute_rmse(pred[keep], data.targets[keep],
                             stats.target_std)}
  preds = baseline_predictions(data, stats.target_mean)
  if camera_filter is not None and data.camera is not None:
    preds["camera_window_linear"] = apply_camera_filter(camera_filter, data)
  for k, v in preds.items():
    out[k] = compute_rmse(v[keep], data.targets[keep], stats.target_std)
  return out


def evaluate_checkpoint(checkpoint: str, data_dir: str, split: str = "test",
                        progress: bool = True) -> dict[str, Any]:
  """`evaluate` of any feature checkpoint (a run or an export) on any
  dataset's split: the numbers `train` writes to eval.json at its end, for
  a trained encoder without retraining it (`egokin eval features`). The
  checkpoint's own statistics standardize; the camera-track linear
  baseline is fitted on the dataset's train split, as in `train`, when it
  has one.

  Raises:
    FileNotFoundError: no such checkpoint or dataset.
    ValueError: the dataset records no flow settings or other ones than
      the encoder's (`resolve_flow`), or the split holds no take.
  """
  from egokin.features import extract  # pylint: disable=import-outside-toplevel
  enc = extract.load_encoder(checkpoint)
  ds, manifest = dataset_lib.load_dataset(data_dir)
  config = resolve_flow(enc.config, manifest)  # refuses other flow settings
  names = {"test": ds.test, "train": ds.train,
           "all": list(ds.takes)}[split]
  if not names:
    raise ValueError(f"{data_dir}: no {split} takes")
  data = load_split(ds, manifest, names, config.flow_stack, progress)
  require_camera(data, config.camera_window, f"{data_dir} ({split} split)")
  camera_filter = None
  if ds.train:
    train_data = data if split == "train" else load_split(
        ds, manifest, ds.train, config.flow_stack, progress)
    camera_filter = baseline_camera_filter(train_data, config)
  ev = evaluate(enc.predict_fn, enc.params, enc.stats, data,
                config.infer_batch, config.camera_window, camera_filter,
                config.camera_lookahead)
  ev.update(checkpoint=os.path.abspath(enc.path), step=enc.step,
            data=os.path.abspath(data_dir), split=split)
  return ev


# ----------------------------------------------------------------------------
# Checkpoints.


def checkpoint_manager(run_dir: str, config: FeatureConfig | None = None
                       ) -> ocp.CheckpointManager:
  """The orbax manager of run_dir/checkpoints (keeping config.max_to_keep)."""
  keep = None if config is None else config.max_to_keep
  return ocp.CheckpointManager(
      os.path.abspath(os.path.join(run_dir, CHECKPOINT_DIR)),
      options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True))


def latest_step(run_dir: str) -> int | None:
  """The latest checkpoint step under run_dir/checkpoints (None if none)."""
  d = os.path.join(run_dir, CHECKPOINT_DIR)
  if not os.path.isdir(d):
    return None
  steps = [int(s) for s in os.listdir(d) if s.isdigit()
           and os.path.isdir(os.path.join(d, s))]
  return max(steps) if steps else None


def checkpoint_abstract(run_dir: str, step: int):
  """The saved tree of run_dir/checkpoints/<step> as shape structs on the
  local device: the template of a restore without one, so a checkpoint
  written on a GPU restores on a CPU (`checkpoint.saved_abstract`)."""
  return saved_abstract(os.path.join(run_dir, CHECKPOINT_DIR, str(step),
                                     "default"))


def _stats_tree(stats: Stats) -> dict[str, np.ndarray]:
  return {k: np.asarray(v, np.float32) for k, v in stats._asdict().items()}


def save_checkpoint(run_dir: str, config: FeatureConfig,
                    state: Mapping[str, Any], stats: Stats) -> int:
  """Saves state (+ stats) as checkpoints/<step>/ and config.json beside."""
  step = int(state["step"])
  save_config(os.path.join(run_dir, CONFIG_FILE), config)
  mgr = checkpoint_manager(run_dir, config)
  mgr.save(step, args=ocp.args.StandardSave(
      {**dict(state), "stats": _stats_tree(stats)}), force=True)
  mgr.wait_until_finished()
  mgr.close()
  return step


def restore_checkpoint(run_dir: str, target: Mapping[str, Any] | None = None,
                       step: int | None = None) -> dict[str, Any]:
  """Restores checkpoints/<step> (default the latest) of a run directory.

  With `target` (a state like `init_state`'s, arrays or shape structs) the
  full training state is restored with its structure; without, a plain
  dict. The result has a `Stats` under "stats".

  Raises:
    FileNotFoundError: no such directory or no checkpoint in it.
  """
  if not os.path.isdir(run_dir):
    raise FileNotFoundError(f"{run_dir}: no such checkpoint directory")
  step = latest_step(run_dir) if step is None else step
  if step is None:
    raise FileNotFoundError(f"{run_dir}: no checkpoint in "
                            f"{os.path.join(run_dir, CHECKPOINT_DIR)}")
  mgr = checkpoint_manager(run_dir)
  if target is None:
    raw = mgr.restore(step, args=ocp.args.StandardRestore(
        checkpoint_abstract(run_dir, step)))
  else:
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct,
                            {**dict(target), "stats": _stats_tree(
                                Stats(np.zeros(VEL_DIM), np.ones(VEL_DIM),
                                      np.float32(1)))})
    raw = mgr.restore(step, args=ocp.args.StandardRestore(abstract))
  mgr.close()
  raw = dict(raw)
  s = raw.pop("stats")
  raw["stats"] = Stats(np.asarray(s["target_mean"], np.float32),
                       np.asarray(s["target_std"], np.float32),
                       np.asarray(s["flow_scale"], np.float32))
  return raw


def export_checkpoint(run_dir: str, out_dir: str,
                      step: int | None = None) -> str:
  """Writes an inference-only copy (params + stats, no optimizer state) of a
  run's checkpoint to out_dir, with config.json (and eval.json if any)."""
  config = load_config(os.path.join(run_dir, CONFIG_FILE))
  raw = restore_checkpoint(run_dir, step=step)
  mgr = checkpoint_manager(out_dir,
                           dataclasses.replace(config, max_to_keep=1))
  mgr.save(int(raw["step"]), args=ocp.args.StandardSave(
      {"step": np.asarray(raw["step"]), "params": raw["params"],
       "stats": _stats_tree(raw["stats"])}), force=True)
  mgr.wait_until_finished()
  mgr.close()
  save_config(os.path.join(out_dir, CONFIG_FILE), config)
  ev = os.path.join(run_dir, EVAL_FILE)
  if os.path.isfile(ev):
    with open(ev, encoding="utf-8") as f:
      eio.atomic_write_text(os.path.join(out_dir, EVAL_FILE), f.read())
  return out_dir


# ----------------------------------------------------------------------------
# The run.


def _summary_writer(run_dir: str):
  from tensorboardX import SummaryWriter  # pylint: disable=import-outside-toplevel
  return SummaryWriter(os.path.join(run_dir, TB_DIR))


def _log_eval(writer, step: int, ev: Mapping[str, Any]) -> None:
  for method in ("cnn",) + BASELINES:
    if method not in ev:
      continue
    for k in ("linear", "angular", "standardized"):
      writer.add_scalar(f"eval/{method}/rmse_{k}", ev[method][k], step)


def train(config: FeatureConfig, data_dir: str, out_dir: str, *,
          resume: str | None = None, progress: bool = True,
          log_fn=None) -> dict[str, Any]:
  """Trains the flow CNN on a dataset directory; returns the final eval.

  Args:
    config: the run's settings (flow fields resolved from the dataset).
    data_dir: a dataset made by `egokin.dataset.build_dataset`.
    out_dir: run directory: config.json, checkpoints/, tb/, eval.json.
    resume: a run directory whose latest checkpoint to continue from (may
      be `out_dir`); its stats are reused.
    progress: tqdm bar.
    log_fn: optional `fn(step, metrics)` called after every chunk.

  Returns:
    The evaluation dict written to out_dir/eval.json (with "step").

  Raises:
    ValueError: out_dir already has checkpoints and `resume` is not given,
      or the data has no train / test takes.
  """
  ds, manifest = dataset_lib.load_dataset(data_dir)
  config = resolve_flow(config, manifest)
  if resume is None and latest_step(out_dir) is not None:
    raise ValueError(f"{out_dir}: already holds checkpoints; pass --resume "
                     f"{out_dir} to continue, or choose another --out")
  if not ds.train or not ds.test:
    raise ValueError(f"{data_dir}: needs train and test takes (has "
                     f"{len(ds.train)} / {len(ds.test)})")
  train_data = load_split(ds, manifest, ds.train, config.flow_stack, progress)
  test_data = load_split(ds, manifest, ds.test, config.flow_stack, progress)
  require_camera(train_data, config.camera_window,
                 f"{data_dir} (train split)")
  require_camera(test_data, config.camera_window, f"{data_dir} (test split)")
  camera_filter = baseline_camera_filter(train_data, config)
  model = make_model(config)
  optimizer = make_optimizer(config)
  h, w = train_data.flows.shape[1:3]
  state = init_state(config, model, optimizer, (h, w, 2 * config.flow_stack))
  stats = fit_stats(train_data)
  if resume is not None:
    raw = restore_checkpoint(resume, target=state)
    stats = raw.pop("stats")
    state = raw
  os.makedirs(out_dir, exist_ok=True)
  save_config(os.path.join(out_dir, CONFIG_FILE), config)
  chunk = make_train_chunk(model, optimizer, config, train_data, stats)
  predict_fn = make_predict(model)
  key = jax.random.PRNGKey(config.seed + 1)
  writer = _summary_writer(out_dir)
  step = int(state["step"])
  bar = tqdm.tqdm(total=config.steps, initial=step, desc="train features",
                  unit="step", disable=not progress)
  last_saved = step
  try:
    while step < config.steps:
      n = min(config.log_every, config.steps - step,
              config.checkpoint_every - step % config.checkpoint_every)
      state, losses = chunk(state, key, n)
      step = int(state["step"])
      loss = float(jnp.mean(losses))
      writer.add_scalar("train/loss", loss, step)
      writer.add_scalar("train/lr", learning_rate(config, step), step)
      bar.update(n)
      bar.set_postfix(loss=f"{loss:.4f}")
      if log_fn is not None:
        log_fn(step, {"train/loss": loss})
      if step % config.checkpoint_every == 0 or step == config.steps:
        save_checkpoint(out_dir, config, state, stats)
        last_saved = step
        ev = evaluate(predict_fn, state["params"], stats, test_data,
                      config.infer_batch, config.camera_window,
                      camera_filter, config.camera_lookahead)
        _log_eval(writer, step, ev)
  finally:
    bar.close()
  if last_saved != step:
    save_checkpoint(out_dir, config, state, stats)
  ev = evaluate(predict_fn, state["params"], stats, test_data,
                config.infer_batch, config.camera_window, camera_filter,
                config.camera_lookahead)
  ev["step"] = step
  ev["data"] = os.path.abspath(data_dir)
  ev["train_takes"] = list(ds.train)
  _log_eval(writer, step, ev)
  writer.close()
  eio.atomic_write_json(os.path.join(out_dir, EVAL_FILE), ev)
  return ev
