"""Training PoseReg (`egokin.policies.posereg`) by supervised regression.

Data. Each take of a dataset directory (`egokin.dataset.load_dataset`, with
its features pickle) gives per-frame inputs `of_features` (T, 512) and
targets `pose_targets(qpos)` (T, 80). A training example is a window of
`window` consecutive frames of one take (shorter takes: the whole take,
padded and masked), drawn uniformly over all windows of the training split.
Features and targets are standardised with the training split's statistics
(`Stats`, saved with the parameters).

Loss (`compute_loss`): weighted sum of named terms, each a sum over its
dimensions averaged over the valid frames, in physical units:
`root_orientation` (6-D heading-free root rotation), `root_height` (m^2),
`joint_angles` (wrapped hinge differences, rad^2), `root_velocity`
(heading-frame linear m/s and yaw rate rad/s) and `body_positions` (the 24
bodies in the root's heading frame, m^2, through forward kinematics).
Default weights follow the Kin_poly supervised loss (FACTS: root 50, joints
1, velocities 1, bodies 10).

Training. `make_train_chunk` jits `n` Adam steps as one `lax.scan` over
device-resident data; step s draws its batch with `fold_in(key, s)` and the
learning rate is constant, so a run stopped after k steps and resumed takes
exactly the steps of an uninterrupted run. SIGINT / SIGTERM stop the run
after the current chunk with a checkpoint. The host loop logs tqdm,
TensorBoard (`train/<term>`, `eval/<metric>`) and RUN/metrics.jsonl, saves
orbax checkpoints under RUN/checkpoints/<step>/ with RUN/config.json, and
evaluates on the test split: the loss terms and E_root, E_mpjpe, global
MPJPE and E_cam of the decoded qpos (frame-weighted over the takes).

Prediction (`predict_posereg`): a whole take at once (the BiLSTM sees all
frames), padded to a power-of-two length so it compiles once per bucket; the
root path is integrated from the first camera pose (see the policy module).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
import tqdm

from egokin import config_json
from egokin import dataset as dataset_lib
from egokin import io as eio
from egokin import kinematics, metrics
from egokin import rotations as rot
from egokin.features import train as features_train
from egokin.model import smpl_constants as C
from egokin.motion.clip import bucket_size
from egokin.policies import posereg as P
from egokin.policies.networks import load_named_npz, named_leaves
from egokin.train.checkpoint import StopRequest

CONFIG_FILE = "config.json"
EVAL_FILE = "eval.json"
METRICS_FILE = "metrics.jsonl"
EXPORT_FILE = "posereg.npz"  # an exported run's inference weights
EXPORT_META = "export.json"  # its source run, step and eval.json
LOSS_TERMS = ("root_orientation", "root_height", "joint_angles",
              "root_velocity", "body_positions")


@dataclasses.dataclass(frozen=True)
class PoseRegConfig:
  """PoseReg model sizes, loss weights and optimisation."""

  lstm_size: int = 128  # per direction
  mlp_sizes: tuple[int, ...] = (300, 200)
  window: int = 120  # frames per training sequence
  batch_size: int = 32  # sequences per step
  steps: int = 4000
  learning_rate: float = 5e-4  # Adam, constant
  max_grad_norm: float = 10.0
  input_noise: float = 0.0  # std of noise on the standardised features
  weight_root_orientation: float = 50.0
  weight_root_height: float = 50.0
  weight_joint_angles: float = 1.0
  weight_root_velocity: float = 1.0
  weight_body_positions: float = 10.0
  seed: int = 0
  log_every: int = 50  # steps per jitted chunk and log line
  checkpoint_every: int = 500  # steps; also evaluates
  max_to_keep: int = 2

  def __post_init__(self):
    object.__setattr__(self, "mlp_sizes",
                       tuple(int(h) for h in self.mlp_sizes))
    for f in ("lstm_size", "window", "batch_size", "steps", "log_every",
              "checkpoint_every", "max_to_keep"):
      if getattr(self, f) <= 0:
        raise ValueError(f"PoseRegConfig.{f} must be positive, got "
                         f"{getattr(self, f)}")
    if any(h <= 0 for h in self.mlp_sizes):
      raise ValueError(f"PoseRegConfig.mlp_sizes must be positive, got "
                       f"{self.mlp_sizes}")
    if self.learning_rate <= 0 or self.max_grad_norm <= 0:
      raise ValueError("PoseRegConfig: learning_rate and max_grad_norm must "
                       "be > 0")
    if self.input_noise < 0 or min(self.weights().values()) < 0:
      raise ValueError("PoseRegConfig: input_noise and the loss weights must "
                       "be >= 0")

  def weights(self) -> dict[str, float]:
    """Loss term name -> weight."""
    return {t: float(getattr(self, "weight_" + t)) for t in LOSS_TERMS}

  def to_dict(self) -> dict[str, Any]:
    return config_json.to_dict(self)


def load_config(path: str) -> PoseRegConfig:
  """A PoseRegConfig from JSON (a full or partial set of fields)."""
  return config_json.load_json(PoseRegConfig, path)


# ----------------------------------------------------------------------------
# Data.


class Take(NamedTuple):
  """One take's arrays: features (T, D), camera pose (T, 7), qpos (T, 76)."""

  name: str
  features: np.ndarray
  cam_pose: np.ndarray
  qpos: np.ndarray


_targets = jax.jit(P.pose_targets)  # (T, 76) -> (T, 80), once per length


def takes_from_dataset(ds, names: Sequence[str], where: str) -> list[Take]:
  """Takes of an `AuthorsDataset` with features.

  The camera is the take's `cam_pose` (the VIO-like estimate of egokin
  datasets), else its `head_pose` (the authors' data).

  Raises:
    ValueError: naming the take and the missing `of_features`.
  """
  out = []
  for name in names:
    t = ds.takes[name]
    if "of_features" not in t:
      raise ValueError(f"{where}: take {name!r} has no 'of_features'; extract "
                       f"them first (`egokin features --dataset {where}`)")
    cam = t["cam_pose"] if "cam_pose" in t else t["head_pose"]
    out.append(Take(name, np.asarray(t["of_features"], np.float32),
                    np.asarray(cam, np.float32),
                    np.asarray(t["qpos"], np.float32)))
  return out


class Windows(NamedTuple):
  """The training takes packed for batching on device.

  features: (F + W, D) the takes' features one after another (+ W zero rows).
  targets: (F + W, 80) their `pose_targets`.
  starts: (M,) int32 flat index of the first frame of every window.
  lengths: (M,) int32 valid frames of that window (<= W).
  """

  features: np.ndarray
  targets: np.ndarray
  starts: np.ndarray
  lengths: np.ndarray


def pack_windows(takes: Sequence[Take], window: int) -> Windows:
  """Every window of `window` frames (or the whole take if shorter)."""
  if not takes:
    raise ValueError("pack_windows: no takes")
  feats, targets, starts, lengths = [], [], [], []
  offset = 0
  for t in takes:
    n = t.features.shape[0]
    feats.append(t.features)
    targets.append(np.asarray(_targets(t.qpos)))
    s = np.arange(max(n - window, 0) + 1)
    starts.append(offset + s)
    lengths.append(np.full(s.shape, min(n, window)))
    offset += n
  d = feats[0].shape[1]
  return Windows(
      np.concatenate(feats + [np.zeros((window, d), np.float32)]),
      np.concatenate(targets + [np.zeros((window, P.OUT_SIZE), np.float32)]),
      np.concatenate(starts).astype(np.int32),
      np.concatenate(lengths).astype(np.int32))


def stats_of(takes: Sequence[Take]) -> P.Stats:
  return P.fit_stats([t.features for t in takes],
                     [np.asarray(_targets(t.qpos)) for t in takes])


# ----------------------------------------------------------------------------
# Loss and optimisation.


def _masked_mean(x: jnp.ndarray, mask: jnp.ndarray) -> jnp.ndarray:
  return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def compute_loss(pred: jnp.ndarray, target: jnp.ndarray, mask: jnp.ndarray,
                 weights: Mapping[str, float]
                 ) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
  """PoseReg's supervised loss.

  Args:
    pred, target: (..., 80) physical outputs / targets (`pose_targets`).
    mask: (...) 1 for valid frames.
    weights: term name -> weight (`PoseRegConfig.weights()`). A term of
      weight 0 is neither computed nor returned (the body-position term's
      forward kinematics is the slowest part to compile).

  Returns:
    (total, terms): terms name -> () the frame-mean of the term's sum over
    its dimensions (see the module docstring); total = sum of w * term.
  """
  def body_positions(a, b):
    pos = P.local_body_positions(jnp.stack([a, b]))
    return jnp.sum(jnp.square(pos[0] - pos[1]), (-1, -2))

  sq = lambda a, b: jnp.sum(jnp.square(a - b), -1)  # noqa: E731
  per_frame = {
      "root_orientation": lambda a, b: sq(a[..., P.ROT6D], b[..., P.ROT6D]),
      "root_height": lambda a, b: jnp.square(a[..., P.HEIGHT]
                                             - b[..., P.HEIGHT]),
      "joint_angles": lambda a, b: jnp.sum(jnp.square(rot.wrap_angle(
          a[..., P.JOINTS] - b[..., P.JOINTS])), -1),
      "root_velocity": lambda a, b: sq(a[..., 76:80], b[..., 76:80]),
      "body_positions": body_positions,
  }
  terms = {k: _masked_mean(per_frame[k](pred, target), mask)
           for k in LOSS_TERMS if weights[k] > 0}
  total = sum(weights[k] * v for k, v in terms.items())
  return jnp.asarray(total, jnp.float32), terms


def make_model(config: PoseRegConfig) -> P.PoseRegNet:
  return P.PoseRegNet(config.lstm_size, config.mlp_sizes)


def make_optimizer(config: PoseRegConfig) -> optax.GradientTransformation:
  return optax.chain(optax.clip_by_global_norm(config.max_grad_norm),
                     optax.adam(config.learning_rate))


def init_state(config: PoseRegConfig, feature_dim: int) -> dict[str, Any]:
  """{"step", "params", "opt_state"} at step 0."""
  model = make_model(config)
  params = model.init(jax.random.PRNGKey(config.seed),
                      jnp.zeros((1, 2, feature_dim)))["params"]
  return {"step": jnp.asarray(0, jnp.int32), "params": params,
          "opt_state": make_optimizer(config).init(params)}


def _physical(out, stats: P.Stats):
  return out * stats.target_std + stats.target_mean


def make_train_chunk(config: PoseRegConfig, data: Windows, stats: P.Stats):
  """A jitted `chunk(state, key, n) -> (state, terms (n,) per name)`.

  Step s draws `batch_size` windows uniformly with `fold_in(key, s)`; `n` is
  static. Terms hold "loss" (the weighted total) and the named terms. The
  data go to the device once and are passed as arguments (not baked into
  the program), so runs with the same settings share one compilation.
  """
  arrays = {"features": jnp.asarray(P.standardize(
                data.features, stats.feature_mean, stats.feature_std)),
            "targets": jnp.asarray(data.targets),
            "starts": jnp.asarray(data.starts),
            "lengths": jnp.asarray(data.lengths),
            "stats": {k: jnp.asarray(v) for k, v in stats._asdict().items()}}
  run = _chunk_fn(dataclasses.replace(config, steps=1, seed=0, log_every=1,
                                      checkpoint_every=1, max_to_keep=1))
  return lambda state, key, n: run(state, key, n, arrays)


@functools.lru_cache(maxsize=8)
def _chunk_fn(config: PoseRegConfig):
  """The jitted chunk of a config (only its model / optimisation fields)."""
  model, optimizer = make_model(config), make_optimizer(config)
  weights = config.weights()
  frames = jnp.arange(config.window)

  def loss_fn(params, stats, x, y, mask, length):
    out = _physical(model.apply({"params": params}, x, length), stats)
    return compute_loss(out, y, mask, weights)

  def step(state, key, data):
    k_idx, k_noise = jax.random.split(jax.random.fold_in(key, state["step"]))
    idx = jax.random.randint(k_idx, (config.batch_size,), 0,
                             data["starts"].shape[0])
    rows = data["starts"][idx][:, None] + frames[None, :]
    x = data["features"][rows]
    x = x + config.input_noise * jax.random.normal(k_noise, x.shape)
    length = data["lengths"][idx]
    mask = (frames[None, :] < length[:, None]).astype(jnp.float32)
    (loss, terms), grads = jax.value_and_grad(loss_fn, has_aux=True)(
        state["params"], P.Stats(**data["stats"]), x, data["targets"][rows],
        mask, length)
    updates, opt_state = optimizer.update(grads, state["opt_state"],
                                          state["params"])
    return ({"step": state["step"] + 1,
             "params": optax.apply_updates(state["params"], updates),
             "opt_state": opt_state}, {"loss": loss, **terms})

  def chunk(state, key, n, data):
    return jax.lax.scan(lambda s, _: step(s, key, data), state, None,
                        length=n)

  return jax.jit(chunk, static_argnums=2)


# ----------------------------------------------------------------------------
# Prediction.


def model_params(params, stats: P.Stats) -> dict[str, Any]:
  """The inference pytree {"net": network params, "stats": {...}}."""
  return {"net": params, "stats": {k: jnp.asarray(v) for k, v in
                                   stats._asdict().items()}}


@functools.lru_cache(maxsize=None)
def _predict_fn(lstm_size: int, mlp_sizes: tuple[int, ...]):
  model = P.PoseRegNet(lstm_size, mlp_sizes)

  def run(mp, features, length, cam0):
    stats = P.Stats(**mp["stats"])
    x = P.standardize(features, stats.feature_mean, stats.feature_std)
    out = model.apply({"params": mp["net"]}, x[None], length[None])[0]
    out = _physical(out, stats)
    return out, P.decode(out, cam0)

  return jax.jit(run)


def _padded(features: np.ndarray) -> tuple[np.ndarray, int]:
  """(T, D) -> (bucket_size(T), D) zero-padded (one compile per bucket), T."""
  feats = np.asarray(features, np.float32)
  n = feats.shape[0]
  pad = np.zeros((bucket_size(n) - n, feats.shape[1]), np.float32)
  return np.concatenate([feats, pad]), n


def _predict(params, config: PoseRegConfig, features: np.ndarray,
             cam_pose0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  pad, n = _padded(features)
  out, qpos = _predict_fn(config.lstm_size, config.mlp_sizes)(
      params, pad, jnp.asarray(n, jnp.int32),
      jnp.asarray(cam_pose0, jnp.float32))
  return np.asarray(out)[:n], np.asarray(qpos)[:n]


def predict_posereg(params, config: PoseRegConfig,
                    take_inputs: Mapping[str, np.ndarray]) -> np.ndarray:
  """qpos (T, 76) of one take.

  Args:
    params: the inference pytree (`model_params`, or `load_posereg`'s).
    config: the run's PoseRegConfig (network sizes).
    take_inputs: {"features": (T, 512) phi_t, "cam_pose": (T, 7) camera
      (head) poses, of which only frame 0 is used}.

  Raises:
    ValueError: a missing key or a wrong shape, naming it.
  """
  for key in ("features", "cam_pose"):
    if key not in take_inputs:
      raise ValueError(f"take_inputs: missing key {key!r} (expected "
                       "'features' (T, D) and 'cam_pose' (T, 7))")
  feats = np.asarray(take_inputs["features"])
  cam = np.asarray(take_inputs["cam_pose"])
  d = int(params["stats"]["feature_mean"].shape[0])
  if feats.ndim != 2 or feats.shape[1] != d or feats.shape[0] < 1:
    raise ValueError(f"take_inputs['features']: expected shape (T, {d}), got "
                     f"{feats.shape}")
  if cam.ndim != 2 or cam.shape[1] != 7 or cam.shape[0] < 1:
    raise ValueError(f"take_inputs['cam_pose']: expected shape (T, 7), got "
                     f"{cam.shape}")
  return _predict(params, config, feats, cam[0])[1]


def posereg_context(params, config: PoseRegConfig,
                    features: np.ndarray) -> np.ndarray:
  """(T, 2 * lstm_size) BiLSTM outputs of a take's features (the video
  context EgoPose's policy sees)."""
  pad, n = _padded(features)
  return np.asarray(_context_fn(config.lstm_size, config.mlp_sizes)(
      params, pad, jnp.asarray(n, jnp.int32)))[:n]


@functools.lru_cache(maxsize=None)
def _context_fn(lstm_size: int, mlp_sizes: tuple[int, ...]):
  model = P.PoseRegNet(lstm_size, mlp_sizes)

  def run(mp, features, length):
    stats = P.Stats(**mp["stats"])
    x = P.standardize(features, stats.feature_mean, stats.feature_std)
    return model.apply({"params": mp["net"]}, x[None], length[None],
                       method=P.PoseRegNet.context)[0]

  return jax.jit(run)


# ----------------------------------------------------------------------------
# Evaluation.


def evaluate(params, config: PoseRegConfig,
             takes: Sequence[Take]) -> dict[str, Any]:
  """Loss terms and pose metrics of whole-take predictions on `takes`.

  Returns:
    {"frames", "takes", "loss", "loss/<term>" (every term, whatever its
    weight), "root_error", "mpjpe" (mm), "global_mpjpe" (mm), "cam_error"}:
    means over all frames of all takes.
  """
  outs, preds = zip(*(_predict(params, config, t.features, t.cam_pose[0])
                      for t in takes))
  # Targets per take: their root velocities are finite differences, which
  # across two concatenated takes would be a jump of metres in a frame.
  res = _eval_fn(config.weights())(
      np.concatenate(outs), np.concatenate(preds),
      np.concatenate([t.qpos for t in takes]),
      np.concatenate([np.asarray(_targets(t.qpos)) for t in takes]))
  return {"frames": int(sum(o.shape[0] for o in outs)),
          "takes": [t.name for t in takes],
          **{k: float(v) for k, v in res.items()}}


def _eval_fn(weights: Mapping[str, float]):
  return _eval_jit(tuple(sorted(weights.items())))


@functools.lru_cache(maxsize=4)
def _eval_jit(weights: tuple[tuple[str, float], ...]):
  """Jitted (out (F, 80), pred qpos (F, 76), gt qpos (F, 76), gt targets
  (F, 80), each take's `pose_targets`) -> metrics."""
  weights = dict(weights)

  def run(out, pred, gt, targets):
    # One forward-kinematics call for the (prediction, truth) pair keeps the
    # program (and its compile time) small; the body-position term reads
    # the same bodies in each root's heading frame (= local_body_positions).
    ones = jnp.ones(out.shape[0])
    _, terms = compute_loss(out, targets, ones,
                            dict.fromkeys(LOSS_TERMS, 1.0)
                            | {"body_positions": 0.0})
    both = jnp.stack([pred, gt])
    pos, quat = kinematics.forward_kinematics(both)
    floor = both[..., :3].at[..., 2].set(0.0)
    local = rot.quat_rotate_inv(rot.heading_quat(both[..., None, 3:7]),
                                pos - floor[..., None, :])
    terms["body_positions"] = jnp.mean(jnp.sum(
        jnp.square(local[0] - local[1]), (-1, -2)))
    total = sum(weights[k] * terms[k] for k in LOSS_TERMS)
    jpos = kinematics.to_smpl_order(pos)
    head = jnp.concatenate([pos[:, :, C.HEAD_ID], quat[:, :, C.HEAD_ID]], -1)
    return {"loss": total, **{f"loss/{k}": v for k, v in terms.items()},
            "root_error": metrics.root_error(pred[:, :7], gt[:, :7]),
            "mpjpe": metrics.mpjpe(jpos[0], jpos[1]),
            "global_mpjpe": metrics.global_mpjpe(jpos[0], jpos[1]),
            "cam_error": metrics.cam_error(head[0], head[1])}

  return jax.jit(run)


# ----------------------------------------------------------------------------
# Checkpoints.


def save_checkpoint(run_dir: str, config: PoseRegConfig,
                    state: Mapping[str, Any], stats: P.Stats) -> int:
  """Saves state + stats as RUN/checkpoints/<step>/ and RUN/config.json
  (the flow CNN's saver: it only needs `to_dict` / `max_to_keep` and a
  NamedTuple of stats)."""
  return features_train.save_checkpoint(run_dir, config, state, stats)


def restore_checkpoint(run_dir: str, target: Mapping[str, Any] | None = None,
                       step: int | None = None) -> dict[str, Any]:
  """The state dict of RUN/checkpoints/<step> (default latest), "stats" a
  `Stats`. With `target` (an `init_state` plus "stats", arrays or shape
  structs) the tree keeps that structure (the optimizer state's); without,
  a plain tree.

  Raises:
    FileNotFoundError: no such run directory or no checkpoint in it.
  """
  if not os.path.isdir(run_dir):
    raise FileNotFoundError(f"{run_dir}: no such PoseReg run directory")
  step = features_train.latest_step(run_dir) if step is None else step
  if step is None:
    raise FileNotFoundError(f"{run_dir}: no checkpoint under "
                            f"{os.path.join(run_dir, 'checkpoints')}")
  mgr = features_train.checkpoint_manager(run_dir)
  args = (ocp.args.StandardRestore(
      features_train.checkpoint_abstract(run_dir, step))
          if target is None else
          ocp.args.StandardRestore(jax.tree.map(
              ocp.utils.to_shape_dtype_struct, dict(target))))
  raw = dict(mgr.restore(step, args=args))
  mgr.close()
  raw["stats"] = P.Stats(**{k: np.asarray(v, np.float32)
                            for k, v in raw.pop("stats").items()})
  return raw


def load_posereg(run_dir: str, step: int | None = None
                 ) -> tuple[dict[str, Any], PoseRegConfig]:
  """(inference params, config) of a `egokin train posereg` run directory,
  or of a run exported by `export_posereg` (a directory holding
  posereg.npz; `step` must then be None)."""
  config = load_config(os.path.join(run_dir, CONFIG_FILE))
  npz = os.path.join(run_dir, EXPORT_FILE)
  if os.path.isfile(npz):
    if step is not None:
      raise ValueError(f"{run_dir}: an exported PoseReg run holds one step; "
                       f"step={step} needs the training run")
    return load_named_npz(npz, _inference_template(config, npz),
                          f"the PoseReg network of {CONFIG_FILE}"), config
  raw = restore_checkpoint(run_dir, step=step)
  return model_params(raw["params"], raw["stats"]), config


def _inference_template(config: PoseRegConfig, npz: str):
  """Shape structs of `model_params` for `config`; the feature size is the
  stored feature mean's."""
  with np.load(npz, allow_pickle=False) as z:
    if "stats/feature_mean" not in z.files:
      raise eio.FileFormatError(f"{npz}: missing key 'stats/feature_mean' "
                                "(expected shape (D,), the feature size)")
    dim = int(z["stats/feature_mean"].shape[0])
  net = jax.eval_shape(lambda: init_state(config, dim)["params"])
  vec = lambda n: jax.ShapeDtypeStruct((n,), jnp.float32)  # noqa: E731
  return {"net": net, "stats": {"feature_mean": vec(dim),
                                "feature_std": vec(dim),
                                "target_mean": vec(P.OUT_SIZE),
                                "target_std": vec(P.OUT_SIZE)}}


def export_posereg(run_dir: str, out_dir: str) -> dict:
  """Writes a PoseReg run's newest weights and standardisation without the
  optimiser state as OUT/posereg.npz, its config as OUT/config.json and
  OUT/export.json (source run, step, its eval.json); `load_posereg(OUT)`
  and the report's "posereg" method read it. Returns export.json's
  contents."""
  params, config = load_posereg(run_dir)
  os.makedirs(out_dir, exist_ok=True)
  eio.atomic_save_npz(os.path.join(out_dir, EXPORT_FILE), **{
      k: np.asarray(v) for k, v in named_leaves(jax.device_get(params)).items()})
  features_train.save_config(os.path.join(out_dir, CONFIG_FILE), config)
  meta = {"format": 1, "stage": "posereg", "run": os.path.abspath(run_dir),
          "step": features_train.latest_step(run_dir)}
  eval_path = os.path.join(run_dir, EVAL_FILE)
  if os.path.isfile(eval_path):
    with open(eval_path, encoding="utf-8") as f:
      meta["eval"] = json.load(f)
  eio.atomic_write_json(os.path.join(out_dir, EXPORT_META), meta)
  return meta


# ----------------------------------------------------------------------------
# The run.


class _Progress:
  """tqdm bar, TensorBoard scalars and RUN/metrics.jsonl rows."""

  def __init__(self, out_dir: str, total: int, initial: int, enabled: bool):
    self.bar = tqdm.tqdm(total=total, initial=initial, desc="train posereg",
                         unit="step", disable=not enabled)
    self.writer = features_train._summary_writer(out_dir)  # pylint: disable=protected-access
    self.jsonl = open(os.path.join(out_dir, METRICS_FILE), "a",
                      encoding="utf-8")

  def log(self, step: int, values: Mapping[str, float], advance: int = 0):
    for k, v in values.items():
      self.writer.add_scalar(k, v, step)
    clean = {k: (None if not math.isfinite(v) else v)
             for k, v in values.items()}
    self.jsonl.write(json.dumps({"step": step, **clean}) + "\n")
    self.jsonl.flush()
    if advance:
      self.bar.update(advance)
      if "train/loss" in values:
        self.bar.set_postfix(loss=f"{values['train/loss']:.4f}")

  def close(self):
    self.bar.close()
    self.writer.close()
    self.jsonl.close()


def chunk_ends(step: int, config: PoseRegConfig) -> list[int]:
  """The step counts after each jitted chunk of a run now at `step`: chunks
  of `log_every` steps that stop at every multiple of `checkpoint_every`
  and at `steps`."""
  ends = []
  while step < config.steps:
    ckpt = (step // config.checkpoint_every + 1) * config.checkpoint_every
    step = min(step + config.log_every, ckpt, config.steps)
    ends.append(step)
  return ends


def _eval_scalars(ev: Mapping[str, Any]) -> dict[str, float]:
  return {f"eval/{k}": float(v) for k, v in ev.items()
          if isinstance(v, float)}


def train_on_takes(config: PoseRegConfig, train_takes: Sequence[Take],
                   test_takes: Sequence[Take], out_dir: str, *,
                   resume: str | None = None, progress: bool = True,
                   log_fn=None) -> dict[str, Any]:
  """Trains on in-memory takes; see `train` (which loads a dataset)."""
  if resume is None and features_train.latest_step(out_dir) is not None:
    raise ValueError(f"{out_dir}: already holds checkpoints; pass --resume "
                     f"{out_dir} to continue, or choose another --out")
  if not train_takes or not test_takes:
    raise ValueError(f"PoseReg needs train and test takes (has "
                     f"{len(train_takes)} / {len(test_takes)})")
  data = pack_windows(train_takes, config.window)
  state = init_state(config, data.features.shape[1])
  stats = stats_of(train_takes)
  if resume is not None:
    raw = restore_checkpoint(resume, target={**state,
                                             "stats": stats._asdict()})
    stats = raw.pop("stats")
    state = raw
  os.makedirs(out_dir, exist_ok=True)
  features_train.save_config(os.path.join(out_dir, CONFIG_FILE), config)
  chunk = make_train_chunk(config, data, stats)
  key = jax.random.PRNGKey(config.seed + 1)
  step = int(state["step"])
  logger = _Progress(out_dir, config.steps, step, progress)
  try:
    with StopRequest() as stop:
      for end in chunk_ends(step, config):
        state, terms = chunk(state, key, end - step)
        values = {f"train/{k}": float(jnp.mean(v)) for k, v in terms.items()}
        saved = end % config.checkpoint_every == 0 or end == config.steps
        if saved:
          save_checkpoint(out_dir, config, state, stats)
          if end < config.steps:  # the final evaluation follows the loop
            values.update(_eval_scalars(evaluate(
                model_params(state["params"], stats), config, test_takes)))
        logger.log(end, values, advance=end - step)
        if log_fn is not None:
          log_fn(end, values)
        step = end
        if stop.requested:
          if not saved:
            save_checkpoint(out_dir, config, state, stats)
          break
    ev = evaluate(model_params(state["params"], stats), config, test_takes)
    ev["step"] = step
    ev["train_takes"] = [t.name for t in train_takes]
    logger.log(step, _eval_scalars(ev))
  finally:
    logger.close()
  eio.atomic_write_json(os.path.join(out_dir, EVAL_FILE), ev)
  return ev


def train(config: PoseRegConfig, data_dir: str, out_dir: str, *,
          resume: str | None = None, progress: bool = True,
          log_fn=None) -> dict[str, Any]:
  """Trains PoseReg on a dataset directory; returns the final evaluation.

  Args:
    config: the run's settings.
    data_dir: a dataset (`egokin.dataset.build_dataset`) with features
      (`egokin features --dataset DIR`), or an authors' pickle with them.
    out_dir: run directory: config.json, checkpoints/, tb/, metrics.jsonl,
      eval.json (test-split metrics at the last step).
    resume: a run directory whose latest checkpoint to continue from (may be
      `out_dir`); its normalisation stats are reused.
    progress: tqdm bar.
    log_fn: optional `fn(step, scalars)` after every chunk.

  Raises:
    ValueError: out_dir already holds checkpoints and `resume` is not given;
      no train or test takes; takes without features.
  """
  ds, _ = dataset_lib.load_dataset(data_dir)
  train_takes = takes_from_dataset(ds, ds.train, data_dir)
  test_takes = takes_from_dataset(ds, ds.test, data_dir)
  ev = train_on_takes(config, train_takes, test_takes, out_dir,
                      resume=resume, progress=progress, log_fn=log_fn)
  ev["data"] = os.path.abspath(data_dir)
  eio.atomic_write_json(os.path.join(out_dir, EVAL_FILE), ev)
  return ev


def predict_dataset(run_dir: str, data_dir: str, split: str = "test"
                    ) -> dict[str, np.ndarray]:
  """{take: qpos (T, 76)} of a run on a split of a dataset directory."""
  params, config = load_posereg(run_dir)
  ds, _ = dataset_lib.load_dataset(data_dir)
  takes = takes_from_dataset(ds, dataset_lib.split_names(ds, split), data_dir)
  return {t.name: predict_posereg(params, config, {
      "features": t.features, "cam_pose": t.cam_pose}) for t in takes}
