"""Supervised training of the kinematic policy (paper Sec. 3.2, Alg. 1).

Each update draws `batch_size` random windows of the training takes
(`kinpoly_data.sample_windows`), estimates the first pose and velocity with
pi_init from the window's context, rolls the per-step model out over the
window (`policies.kinematic.rollout`: from the ground-truth first pose, or
pi_init's with `rollout_from_init`; scheduled sampling feeds the ground
truth with probability p, input noise sigma on the pose fed back), and
takes one Adam step on Eq. 2 plus the initial-pose loss, differentiated
end to end through the rollout.

Schedules (FACTS "Kinematic policy"): lr 5e-4, 256 windows, noise 0.01,
scheduled sampling p = 0.3 -> 0 over `teacher_steps`, window length
80 -> 150 frames over `length_steps` in steps of `length_quantum` (each
length compiles once).

Losses (pure, for any leading batch shape; terms are masked means over
valid frames of per-frame squared norms, logged one by one):

  compute_sl_loss   Eq. 2: root position (50), root orientation as 6-D (50),
                    hinge angles (1), root velocities (1: the action's
                    linear and angular velocity vs the ground-truth finite
                    differences), body positions of all 24 bodies by
                    forward kinematics (10), the object's position (1) and
                    6-D orientation (10) in the agent's heading frame
                    (ground-truth object pose, frames with an object).
  compute_init_loss pi_init's first pose (same pose weights) and velocity
                    (qvel, `w_init_vel`).

The host loop (`train_sl`) logs (tqdm, TensorBoard, metrics.jsonl) through
one `progress_fn(step, metrics)`, checkpoints with orbax every
`checkpoint_every` steps (`egokin.train.checkpoint`, OUT/ckpt_<step>/ with
the config; OUT/config.json), stops cleanly on SIGINT / SIGTERM with a
checkpoint, and resumes exactly: step s uses the key
fold_in(PRNGKey(seed + 1), s), so a resumed run takes the same steps as one
never stopped.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from egokin import config_json
from egokin import io as eio
from egokin import kinematics
from egokin import rotations as rot
from egokin.model import smpl_constants as C
from egokin.policies import agent_centric as ac
from egokin.policies import kinematic as kin
from egokin.policies.networks import load_named_npz, named_leaves
from egokin.train import kinpoly_data as kd
from egokin.train.checkpoint import Checkpointer, StopRequest, restore_latest

CONFIG_FILE = "config.json"
EVAL_FILE = "eval.json"
METRICS_FILE = "metrics.jsonl"
SL_TERMS = ("root_pos", "root_rot", "joint", "root_vel", "body_pos",
            "obj_pos", "obj_rot")
INIT_TERMS = ("root_pos", "root_rot", "joint", "body_pos", "vel")
_STD_FLOOR = 0.1  # input std below this is raised to it (see fit_input_stats)


@dataclasses.dataclass(frozen=True)
class KinSLConfig(config_json.JsonConfig):
  """A supervised run: model, data, optimisation, schedules, loss weights."""

  policy: kin.KinPolicyConfig = dataclasses.field(
      default_factory=kin.KinPolicyConfig)
  camera_key: str = "cam_pose"  # per-take camera track ("head_pose": GT)
  # Optimisation.
  batch_size: int = 256
  steps: int = 10000
  learning_rate: float = 5e-4
  max_grad_norm: float = 10.0
  seed: int = 0
  # Schedules (0 steps: over the whole run).
  noise_std: float = 0.01
  teacher_start: float = 0.3
  teacher_end: float = 0.0
  teacher_steps: int = 0
  length_start: int = 80
  length_end: int = 150
  length_steps: int = 0
  length_quantum: int = 10
  rollout_from_init: bool = False
  # Eq. 2 weights, then pi_init's.
  w_root_pos: float = 50.0
  w_root_rot: float = 50.0
  w_joint: float = 1.0
  w_root_vel: float = 1.0
  w_body_pos: float = 10.0
  w_obj_pos: float = 1.0
  w_obj_rot: float = 10.0
  w_init: float = 1.0
  w_init_vel: float = 0.1  # qvel0: 75 numbers in rad/s, m/s
  # Run.
  log_every: int = 10
  checkpoint_every: int = 500
  keep_checkpoints: int = 3
  eval_every: int = 0  # 0: evaluate only at the end
  eval_length: int = 300  # frames of each held-out take rolled out

  def __post_init__(self):
    for f in ("batch_size", "steps", "length_start", "length_end",
              "length_quantum", "log_every", "checkpoint_every",
              "keep_checkpoints", "eval_length"):
      if getattr(self, f) < 1:
        raise ValueError(f"KinSLConfig.{f} must be >= 1, got "
                         f"{getattr(self, f)}")
    if self.length_start < 2 or self.length_end < self.length_start:
      raise ValueError("KinSLConfig: need 2 <= length_start <= length_end, "
                       f"got {self.length_start}, {self.length_end}")
    for f in ("teacher_start", "teacher_end"):
      if not 0.0 <= getattr(self, f) <= 1.0:
        raise ValueError(f"KinSLConfig.{f} must be in [0, 1]")
    for f in ("teacher_steps", "length_steps", "eval_every"):
      if getattr(self, f) < 0:
        raise ValueError(f"KinSLConfig.{f} must be >= 0")
    if self.learning_rate <= 0 or self.max_grad_norm <= 0 or \
        self.noise_std < 0:
      raise ValueError("KinSLConfig: learning_rate and max_grad_norm must be "
                       "> 0, noise_std >= 0")

  def weights(self) -> dict[str, float]:
    """Loss weights by term name (`SL_TERMS`, then init_*)."""
    w = {k: getattr(self, f"w_{k}") for k in SL_TERMS}
    w.update(init=self.w_init, init_vel=self.w_init_vel)
    return w


def load_config(path: str | None, overrides=()) -> KinSLConfig:
  """A KinSLConfig from JSON (None: defaults) with `key=value` overrides
  (`policy.<field>=...` for the model)."""
  cfg = KinSLConfig() if path is None else config_json.load_json(
      KinSLConfig, path)
  return config_json.replace_from_strings(cfg, overrides)


# ----------------------------------------------------------------------------
# Schedules.


def _fraction(step: int, steps: int) -> float:
  return min(max(step / max(steps, 1), 0.0), 1.0)


def teacher_prob(cfg: KinSLConfig, step: int) -> float:
  """Scheduled-sampling probability at `step`: linear start -> end."""
  f = _fraction(step, cfg.teacher_steps or cfg.steps)
  return cfg.teacher_start + (cfg.teacher_end - cfg.teacher_start) * f


def window_length(cfg: KinSLConfig, step: int) -> int:
  """Window length at `step`: length_start -> length_end, in whole
  `length_quantum`s (the last step of the schedule reaches length_end)."""
  f = _fraction(step, cfg.length_steps or cfg.steps)
  grow = cfg.length_end - cfg.length_start
  n = int(math.floor(grow * f / cfg.length_quantum + 1e-9))
  return min(cfg.length_start + n * cfg.length_quantum, cfg.length_end) \
      if f < 1.0 else cfg.length_end


# ----------------------------------------------------------------------------
# Losses.


def _masked_mean(x, mask):
  m = mask.astype(jnp.float32)
  return jnp.sum(x * m) / jnp.maximum(jnp.sum(m), 1.0)


def _tree_levels() -> tuple[np.ndarray, ...]:
  """Body ids (MuJoCo order) by depth in the tree, depth 1 first."""
  depth = np.zeros(C.NUM_BODIES, np.int32)
  for i in range(1, C.NUM_BODIES):
    depth[i] = depth[C.MJ_PARENTS[i]] + 1
  return tuple(np.flatnonzero(depth == d) for d in range(1, depth.max() + 1))


_LEVELS = _tree_levels()


def body_positions(qpos):
  """World positions (..., 24, 3) of the bodies, MuJoCo order.

  The same numbers as `kinematics.forward_kinematics(qpos)[0]`, computed a
  tree level at a time (8 vectorised steps instead of 23), which compiles
  about 7x faster under grad (~3 s vs ~20 s on CPU).
  """
  offsets = jnp.asarray(C.MJ_OFFSETS, qpos.dtype)
  local = rot.euler_zyx_to_quat(kinematics.joint_angles(qpos))
  quat = jnp.concatenate([rot.quat_normalize(qpos[..., None, 3:7]), local],
                         -2)
  pos = jnp.broadcast_to(qpos[..., None, 0:3],
                         qpos.shape[:-1] + (C.NUM_BODIES, 3))
  for ids in _LEVELS:
    parent = quat[..., C.MJ_PARENTS[ids], :]
    pos = pos.at[..., ids, :].set(pos[..., C.MJ_PARENTS[ids], :]
                                  + rot.quat_rotate(parent, offsets[ids]))
    quat = quat.at[..., ids, :].set(rot.quat_mul(parent, quat[..., ids, :]))
  return pos


def pose_errors(qpos, gt_qpos) -> dict[str, jnp.ndarray]:
  """Per-frame squared errors (...,) of poses (..., 76).

  root_pos: |p - p*|^2 (m^2); root_rot: |6d(q) - 6d(q*)|^2 of the root
  orientation; joint: |j - j*|^2 over the 69 hinges (rad^2); body_pos: sum
  over the 24 bodies of |x_b - x_b*|^2 (forward kinematics, m^2).
  """
  pos, gt_pos = body_positions(qpos), body_positions(gt_qpos)
  sq = lambda a, b: jnp.sum(jnp.square(a - b), -1)
  r6 = lambda q: rot.quat_to_rot6d(rot.quat_normalize(q[..., 3:7]))
  return {"root_pos": sq(qpos[..., :3], gt_qpos[..., :3]),
          "root_rot": sq(r6(qpos), r6(gt_qpos)),
          "joint": sq(qpos[..., 7:], gt_qpos[..., 7:]),
          "body_pos": jnp.sum(sq(pos, gt_pos), -1)}


def compute_sl_loss(pred: Mapping[str, jnp.ndarray],
                    gt: Mapping[str, jnp.ndarray],
                    weights: Mapping[str, float]
                    ) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
  """Eq. 2 over rolled-out sequences (any leading batch shape `...`).

  Args:
    pred: "qpos" (..., T, 76) the rollout; "action" (..., T-1, 82) its
      action means (step t moves frame t to t+1).
    gt: "qpos" (..., T, 76); "obj_pose" (..., T, 7) ground-truth object
      pose (world); "obj_class" (..., T) int (-1: no object); "mask"
      (..., T) valid frames.
    weights: a weight per name of `SL_TERMS`.

  Returns:
    (sum of weight * term, {term: value}). Each term is the mean over valid
    frames (the velocity term over transitions into a valid frame, the
    object terms over valid frames with an object) of a squared norm: see
    `pose_errors`; root_vel |a[0:6] - a*[0:6]|^2 with a* =
    `action_from_poses` of consecutive ground-truth frames; obj_pos /
    obj_rot the squared errors of the object's position / 6-D in the
    agent's heading frame (`agent_centric.object_in_agent_frame`).
  """
  q, g, mask = pred["qpos"], gt["qpos"], gt["mask"]
  per_frame = pose_errors(q, g)
  target = ac.action_from_poses(g[..., :-1, :], g[..., 1:, :])
  per_frame_vel = jnp.sum(jnp.square(pred["action"][..., :6]
                                     - target[..., :6]), -1)
  obj = gt["obj_pose"]
  pos_p, r6_p = ac.object_in_agent_frame(q, obj)
  pos_g, r6_g = ac.object_in_agent_frame(g, obj)
  has_obj = mask & (gt["obj_class"] >= 0) & (
      jnp.sum(jnp.square(obj[..., 3:7]), -1) > 1e-12)
  terms = {k: _masked_mean(v, mask) for k, v in per_frame.items()}
  terms["root_vel"] = _masked_mean(per_frame_vel, mask[..., 1:])
  terms["obj_pos"] = _masked_mean(jnp.sum(jnp.square(pos_p - pos_g), -1),
                                  has_obj)
  terms["obj_rot"] = _masked_mean(jnp.sum(jnp.square(r6_p - r6_g), -1),
                                  has_obj)
  loss = sum(weights[k] * terms[k] for k in SL_TERMS)
  return loss, terms


def compute_init_loss(qpos0, qvel0, gt_qpos0, gt_qvel0,
                      weights: Mapping[str, float]
                      ) -> tuple[jnp.ndarray, dict[str, jnp.ndarray]]:
  """pi_init's loss: first pose (..., 76) and velocity (..., 75).

  Terms (means over the leading axes): `pose_errors`' four, weighted as in
  Eq. 2 (root_pos, root_rot, joint, body_pos), and vel = |qvel0 -
  qvel0*|^2 weighted by weights["init_vel"].
  """
  terms = {k: jnp.mean(v) for k, v in pose_errors(qpos0, gt_qpos0).items()}
  terms["vel"] = jnp.mean(jnp.sum(jnp.square(qvel0 - gt_qvel0), -1))
  loss = sum(weights[k] * terms[k] for k in INIT_TERMS if k != "vel")
  return loss + weights["init_vel"] * terms["vel"], terms


# ----------------------------------------------------------------------------
# The update.


@struct.dataclass
class TrainState:
  iteration: Any  # () int32, updates done
  params: Any
  opt_state: Any


def make_optimizer(cfg: KinSLConfig) -> optax.GradientTransformation:
  """Adam with gradient-norm clipping, for pi_step and pi_init apart (so
  one model's large gradients do not shrink the other's steps)."""
  def one():
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                       optax.adam(cfg.learning_rate))
  def labels(params):
    return {k: jax.tree.map(lambda _, k=k: k, v) for k, v in params.items()}
  return optax.multi_transform({"step": one(), "init": one()}, labels)


def make_train_state(policy: kin.KinematicPolicy, cfg: KinSLConfig,
                     params=None) -> TrainState:
  params = policy.init(jax.random.PRNGKey(cfg.seed)) if params is None \
      else params
  return TrainState(jnp.asarray(0, jnp.int32), params,
                    make_optimizer(cfg).init(params))


def initial_train_state(policy: kin.KinematicPolicy, cfg: KinSLConfig,
                        input_stats) -> TrainState:
  """A run's first state: its seed's init with `input_stats`
  (`fit_input_stats` of the training data) set, Adam at zero."""
  params = kin.set_input_stats(policy.init(jax.random.PRNGKey(cfg.seed)),
                               *input_stats)
  return make_train_state(policy, cfg, params)


def compute_batch_loss(policy: kin.KinematicPolicy, params, windows, key,
                       teacher_p, cfg: KinSLConfig):
  """Loss of one batch of windows: Eq. 2 + w_init * init loss.

  Returns (loss, metrics) with every term under "sl/<term>" and
  "init/<term>".
  """
  w = cfg.weights()
  mask = windows.mask
  q0, v0 = jax.vmap(policy.initial_state, (None, 0, 0))(
      params, windows.inputs, mask)
  init_loss, init_terms = compute_init_loss(
      q0, v0, windows.qpos[:, 0], windows.qvel[:, 0], w)
  start = q0 if cfg.rollout_from_init else windows.qpos[:, 0]
  keys = jax.random.split(key, mask.shape[0])

  def one(q_start, inputs, gt, k):
    return kin.rollout(policy, params, q_start, inputs, key=k, gt_qpos=gt,
                       teacher_prob=teacher_p, noise_std=cfg.noise_std,
                       return_actions=True)

  qpos, actions = jax.vmap(one)(start, windows.inputs, windows.qpos, keys)
  sl_loss, terms = compute_sl_loss(
      {"qpos": qpos, "action": actions},
      {"qpos": windows.qpos, "obj_pose": windows.obj_pose_gt,
       "obj_class": windows.obj_class, "mask": mask}, w)
  loss = sl_loss + cfg.w_init * init_loss
  metrics = {"loss": loss, "sl/loss": sl_loss, "init/loss": init_loss,
             **{f"sl/{k}": v for k, v in terms.items()},
             **{f"init/{k}": v for k, v in init_terms.items()}}
  return loss, metrics


# Fields the update does not read: runs differing only in them share it.
RUN_FIELDS = ("steps", "teacher_start", "teacher_end", "teacher_steps",
               "length_start", "length_end", "length_steps",
               "length_quantum", "log_every", "checkpoint_every",
               "keep_checkpoints", "eval_every", "eval_length")


def update_config(cfg: KinSLConfig) -> KinSLConfig:
  """`cfg` with the fields the update does not read (RUN_FIELDS) at their
  defaults: the key under which runs share one compiled update."""
  defaults = KinSLConfig()
  return dataclasses.replace(
      cfg, **{f: getattr(defaults, f) for f in RUN_FIELDS})


def make_update(cfg: KinSLConfig) -> Callable:
  """Jitted `update(state, data, teacher_p, length) -> (state, metrics)`:
  one Adam step on a fresh batch of `length`-frame windows (static), drawn
  with the key fold_in(PRNGKey(seed + 1), iteration), scheduled-sampling
  probability `teacher_p` (traced). Runs whose configs differ only in
  schedule / run fields share one compilation."""
  return _make_update(update_config(cfg))


@functools.lru_cache(maxsize=8)
def _make_update(cfg: KinSLConfig) -> Callable:
  policy = kin.make_kinematic_policy(cfg.policy)
  return jax.jit(functools.partial(sl_update, policy, cfg), static_argnums=3)


def sl_update(policy: kin.KinematicPolicy, cfg, state: TrainState,
              data: kd.KinData, teacher_p, length: int):
  """One Adam step of Alg. 1, unjitted: `make_update`'s body. `cfg` is a
  KinSLConfig, or a `TracedSLConfig` whose seed, rates, noise and loss
  weights are traced arrays (a vmapped sweep's member)."""
  optimizer = make_optimizer(cfg)
  key = jax.random.fold_in(jax.random.PRNGKey(cfg.seed + 1), state.iteration)
  k_batch, k_roll = jax.random.split(key)
  windows = kd.sample_windows(k_batch, data, cfg.batch_size, length)
  grad_fn = jax.value_and_grad(
      lambda prm: compute_batch_loss(policy, prm, windows, k_roll,
                                     teacher_p, cfg), has_aux=True)
  (_, metrics), grads = grad_fn(state.params)
  updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
  params = optax.apply_updates(state.params, updates)
  metrics = dict(metrics, **{
      "train/grad_norm_step": optax.global_norm(grads["step"]),
      "train/grad_norm_init": optax.global_norm(grads["init"])})
  return TrainState(state.iteration + 1, params, opt_state), metrics


# Numeric fields of KinSLConfig that a vmapped sweep may trace.
SL_SWEEPABLE = ("seed", "learning_rate", "max_grad_norm", "noise_std",
                *(f"w_{k}" for k in SL_TERMS), "w_init", "w_init_vel")


class TracedSLConfig:
  """A KinSLConfig's values with some (SL_SWEEPABLE) replaced by arrays,
  possibly traced: what `sl_update` reads, without KinSLConfig's checks
  (which need Python numbers)."""

  def __init__(self, cfg: KinSLConfig, values: Mapping[str, Any]):
    bad = sorted(set(values) - set(SL_SWEEPABLE))
    if bad:
      raise ValueError(f"{bad}: not sweepable in a supervised run; expected "
                       f"some of {list(SL_SWEEPABLE)}")
    self._cfg, self._values = cfg, dict(values)

  def __getattr__(self, name):
    if name.startswith("_"):
      raise AttributeError(name)
    values = self.__dict__["_values"]
    return values[name] if name in values else getattr(self._cfg, name)

  weights = KinSLConfig.weights


# ----------------------------------------------------------------------------
# Input statistics and evaluation.


def _masked_moments(x, mask):
  """Per-dimension mean and std of x (..., D) over entries where mask."""
  x = np.asarray(x, np.float64).reshape(-1, x.shape[-1])
  m = np.asarray(mask, bool).reshape(-1)
  x = x[m]
  return x.mean(0), np.maximum(x.std(0), _STD_FLOOR)


@functools.lru_cache(maxsize=8)
def _model_inputs(cfg: kin.KinPolicyConfig) -> Callable:
  """Jitted windows -> (c_t (B, L-1, D_c), context (B, L, D_i))."""
  def inputs(w):
    c = jax.vmap(jax.vmap(lambda q, i: ac.agent_centric_input(q, i, cfg)))(
        w.qpos[:, :-1], jax.tree.map(lambda x: x[:, 1:], w.inputs))
    return c, jax.vmap(lambda i: ac.context_input(i, cfg))(w.inputs)
  return jax.jit(inputs)


def fit_input_stats(policy: kin.KinematicPolicy, data: kd.KinData
                    ) -> tuple[np.ndarray, ...]:
  """(step mean, step std, init mean, init std) of the models' inputs on
  ground truth: c_t of every transition, the context of every take (from
  its first frame). Std at least `_STD_FLOOR`."""
  takes = kd.whole_takes(jax.tree.map(jnp.asarray, data))
  c, ctx = _model_inputs(policy.cfg)(takes)
  step_mean, step_std = _masked_moments(c, takes.mask[:, 1:])
  init_mean, init_std = _masked_moments(ctx, takes.mask)
  return step_mean, step_std, init_mean, init_std


@functools.lru_cache(maxsize=8)
def make_evaluate(policy_cfg: kin.KinPolicyConfig) -> Callable:
  """Jitted `evaluate(params, windows) -> metrics` of whole-take rollouts
  from the ground-truth first pose (no noise, no teacher):
  eval/root_pos_m (mean root position error), eval/mpjpe_mm (pelvis-
  relative), eval/global_mpjpe_mm, eval/init_root_pos_m (pi_init)."""
  policy = kin.make_kinematic_policy(policy_cfg)

  def evaluate(params, windows):
    qpos = jax.vmap(lambda q, i: kin.rollout(policy, params, q, i))(
        windows.qpos[:, 0], windows.inputs)
    q0 = jax.vmap(policy.initial_pose, (None, 0, 0))(
        params, windows.inputs, windows.mask)
    pos, gt = body_positions(qpos), body_positions(windows.qpos)
    d = pos - gt
    rel = d - d[..., :1, :]
    m = windows.mask
    return {
        "eval/root_pos_m": _masked_mean(
            jnp.linalg.norm(d[..., 0, :], axis=-1), m),
        "eval/mpjpe_mm": 1e3 * _masked_mean(
            jnp.mean(jnp.linalg.norm(rel, axis=-1), -1), m),
        "eval/global_mpjpe_mm": 1e3 * _masked_mean(
            jnp.mean(jnp.linalg.norm(d, axis=-1), -1), m),
        "eval/init_root_pos_m": jnp.mean(jnp.linalg.norm(
            q0[:, :3] - windows.qpos[:, 0, :3], axis=-1))}

  return jax.jit(evaluate)


# ----------------------------------------------------------------------------
# The run.


ProgressFn = Callable[[int, dict], None]


class RunProgress:
  """Default progress_fn: tqdm bar, TensorBoard scalars, OUT/metrics.jsonl."""

  def __init__(self, out_dir: str, total: int, initial: int):
    from tensorboardX import SummaryWriter  # pylint: disable=import-outside-toplevel
    from tqdm.auto import tqdm  # pylint: disable=import-outside-toplevel
    self._bar = tqdm(total=total, initial=initial, desc="kinpoly sl",
                     unit="step")
    self._last = initial
    self._writer = SummaryWriter(os.path.join(out_dir, "tb"))
    self._rows = open(os.path.join(out_dir, METRICS_FILE), "a",
                      encoding="utf-8")

  def __call__(self, step: int, metrics: dict) -> None:
    for k, v in metrics.items():
      self._writer.add_scalar(k, v, step)
    self._rows.write(json.dumps({"step": step, **metrics}) + "\n")
    self._rows.flush()
    self._bar.update(step - self._last)
    self._last = step
    self._bar.set_postfix(loss=f"{metrics.get('loss', math.nan):.4g}",
                          refresh=False)

  def close(self) -> None:
    self._bar.close()
    self._writer.close()
    self._rows.close()


def feature_width(cfg: KinSLConfig) -> int | None:
  """The per-frame feature width the policy of `cfg` reads from a dataset
  (None: it reads no features)."""
  return cfg.policy.feature_dim if cfg.policy.use_features else None


def load_train_test(dataset, cfg: KinSLConfig
                    ) -> tuple[kd.KinData, kd.KinData | None]:
  """(train data, held-out data or None) of a path / AuthorsDataset /
  KinData, loaded as `cfg` needs. Without a train split every take
  trains; the test split (if any) is held out."""
  if isinstance(dataset, kd.KinData):
    return dataset, None
  dataset, name = kd.open_dataset(dataset)
  load = functools.partial(kd.load_kin_data, dataset, source_name=name,
                           camera_key=cfg.camera_key,
                           feature_dim=feature_width(cfg))
  train = load(dataset.train or None)
  return train, (load(dataset.test) if dataset.test else None)


def _initial_state(policy, cfg, data, out_dir, resume, ckpt) -> TrainState:
  # Committed to one device, as restored arrays are, so both compile alike.
  device = jax.local_devices()[0]
  if resume is None or resume is False:
    if ckpt.latest_step() is not None:
      raise FileExistsError(
          f"{out_dir} already holds checkpoints (latest ckpt_"
          f"{ckpt.latest_step()}); pass resume to continue or choose another "
          "out_dir")
    return jax.device_put(initial_train_state(
        policy, cfg, fit_input_stats(policy, data)), device)
  source = out_dir if resume is True else os.fspath(resume)
  restored = restore_latest(source, make_train_state(policy, cfg))
  if restored is None:
    raise FileNotFoundError(f"{source}: no checkpoint to resume from")
  state, saved = restored
  if saved != cfg.to_dict():
    changed = sorted(k for k in set(saved) | set(cfg.to_dict())
                     if saved.get(k) != cfg.to_dict().get(k))
    warnings.warn(f"resuming {source} with a changed config: {changed}")
  return jax.device_put(state, device)


def _mean_metrics(rows: list[dict]) -> dict[str, float]:
  host = jax.device_get(rows)
  return {k: float(np.mean([r[k] for r in host])) for k in host[0]}


def train_sl(dataset, cfg: KinSLConfig, out_dir: str, resume=None,
             progress_fn: ProgressFn | None = None
             ) -> tuple[TrainState, list[tuple[int, dict]]]:
  """Trains pi_init and pi_step with Alg. 1 until cfg.steps updates.

  Args:
    dataset: a dataset directory / authors' pickle path, an
      `AuthorsDataset` (trains on its train split, or every take without
      one; evaluates on its test split), or a `KinData` (trains on it).
    cfg: the run's config, saved as out_dir/config.json and in every
      checkpoint.
    out_dir: run directory: ckpt_<step>/, config.json, eval.json and, with
      the default progress, tb/ and metrics.jsonl.
    resume: None: start fresh (refuses a directory with checkpoints); True:
      continue from out_dir's newest checkpoint; a path: from that run's.
    progress_fn: `fn(step, metrics)` every `log_every` steps (metrics the
      means over those steps, host floats). Default `RunProgress`.

  Returns:
    (final TrainState, [(step, metrics), ...] of the steps run here).
  """
  policy = kin.make_kinematic_policy(cfg.policy)
  train_data, test_data = load_train_test(dataset, cfg)
  os.makedirs(out_dir, exist_ok=True)
  ckpt = Checkpointer(out_dir, cfg.keep_checkpoints)
  own_progress = progress_fn is None
  history: list[tuple[int, dict]] = []
  try:
    state = _initial_state(policy, cfg, train_data, out_dir, resume, ckpt)
    config_json.save_json(os.path.join(out_dir, CONFIG_FILE), cfg)
    data = jax.device_put(jax.tree.map(jnp.asarray, train_data))
    held_out = None if test_data is None else kd.whole_takes(
        jax.tree.map(jnp.asarray, test_data), cfg.eval_length)
    update, evaluate = make_update(cfg), make_evaluate(cfg.policy)
    step = int(state.iteration)
    if own_progress:
      progress_fn = RunProgress(out_dir, cfg.steps, step)
    rows, t_last = [], time.perf_counter()
    with StopRequest() as stop:
      while step < cfg.steps:
        length, p = window_length(cfg, step), teacher_prob(cfg, step)
        state, metrics = update(state, data, jnp.float32(p), length)
        step += 1
        rows.append(dict(metrics, **{"schedule/length": length,
                                     "schedule/teacher_prob": p}))
        last = step == cfg.steps or stop.requested
        if step % cfg.log_every == 0 or last:
          m = _mean_metrics(rows)
          m["time/step_s"] = (time.perf_counter() - t_last) / len(rows)
          if held_out is not None and (last or (
              cfg.eval_every and step % cfg.eval_every == 0)):
            m.update({k: float(v) for k, v in
                      evaluate(state.params, held_out).items()})
          history.append((step, m))
          progress_fn(step, m)
          rows, t_last = [], time.perf_counter()
        if step % cfg.checkpoint_every == 0 or stop.requested:
          ckpt.save(state, cfg)
        if stop.requested:
          break
      ckpt.save(state, cfg)
  finally:
    ckpt.close()
    if own_progress and isinstance(progress_fn, RunProgress):
      progress_fn.close()
  evals = {k: v for k, v in (history[-1][1] if history else {}).items()
           if k.startswith("eval/")}
  if evals:
    eio.atomic_write_json(os.path.join(out_dir, EVAL_FILE),
                          {"step": step, **evals})
  return state, history


EXPORT_FILE = "kinpoly.npz"  # an exported policy's weights
EXPORT_META = "export.json"  # its stage and provenance
DYNA_META = "dyna.json"  # a dyna run: its supervised config and source
EXPORT_FORMAT = 1


def load_kinpoly(run_dir: str
                 ) -> tuple[kin.KinematicPolicy, Any, KinSLConfig]:
  """(policy, params, config) of a run's newest checkpoint, or of a policy
  exported by `export_kinpoly` (a directory holding kinpoly.npz), for the
  later stages (dynamics-regulated training, estimation)."""
  return _load_kinpoly_step(run_dir)[:3]


def _load_kinpoly_step(run_dir: str):
  """`load_kinpoly` and the step its params are from (an export's
  export.json step)."""
  cfg = config_json.load_json(KinSLConfig,
                              os.path.join(run_dir, CONFIG_FILE))
  policy = kin.make_kinematic_policy(cfg.policy)
  if os.path.isfile(os.path.join(run_dir, EXPORT_FILE)):
    meta_path = os.path.join(run_dir, EXPORT_META)
    step = None
    if os.path.isfile(meta_path):
      with open(meta_path) as f:
        step = json.load(f).get("step")
    return policy, _load_exported(run_dir, policy), cfg, step
  restored = restore_latest(run_dir, make_train_state(policy, cfg))
  if restored is None:
    raise FileNotFoundError(f"{run_dir}: no kinematic-policy checkpoint "
                            "(ckpt_<step>/)")
  return policy, restored[0].params, cfg, int(restored[0].iteration)


def load_policy(path: str
                ) -> tuple[kin.KinematicPolicy, Any, KinSLConfig]:
  """(policy, params, KinSLConfig) of any kinematic-policy directory: an sl
  run, a dyna run (its newest checkpoint, with the supervised config it
  started from) or an `export_kinpoly` export of either. `load_kinpoly`
  reads sl runs and exports only."""
  return _load_policy_step(path)[:3]


def _load_policy_step(path: str):
  """`load_policy` and the checkpoint step its params were read from, in
  one read (a run that checkpoints meanwhile cannot mismatch the two)."""
  if os.path.isfile(os.path.join(path, DYNA_META)):
    from egokin.train import kinpoly_dyna  # pylint: disable=import-outside-toplevel
    policy, params, cfg, _, step = kinpoly_dyna.load_dyna_step(path)
    return policy, params, cfg, step
  return _load_kinpoly_step(path)


def evaluate_checkpoint(path: str, dataset, split: str = "test",
                        length: int | None = None) -> dict[str, Any]:
  """The held-out rollout metrics of a kinematic policy (what a supervised
  run writes to eval.json, `make_evaluate`) on a dataset's split.

  Args:
    path: an sl or dyna run, or an `export_kinpoly` directory.
    dataset: a dataset directory, an authors' pickle or an AuthorsDataset.
    split: "test", "train" or "all" (every take).
    length: frames per take from the first (default the config's
      eval_length; shorter takes are masked).

  Returns:
    {"checkpoint", "data", "split", "takes", "length", "eval/...": float}.

  Raises:
    ValueError: an unknown split, or a split the dataset does not have.
  """
  if split not in ("test", "train", "all"):
    raise ValueError(f"split must be 'test', 'train' or 'all', got {split!r}")
  ds, name = kd.open_dataset(dataset)
  names = None if split == "all" else getattr(ds, split)
  if names is not None and not names:
    raise ValueError(f"{name}: no {split} split (its meta file lists no "
                     f"{split} takes); use split 'all'")
  policy, params, cfg = load_policy(path)
  data = kd.load_kin_data(ds, names, camera_key=cfg.camera_key,
                          feature_dim=feature_width(cfg), source_name=name)
  length = int(length or cfg.eval_length)
  windows = kd.whole_takes(jax.tree.map(jnp.asarray, data), length)
  metrics = make_evaluate(policy.cfg)(params, windows)
  return {"checkpoint": path, "data": name, "split": split,
          "takes": int(np.asarray(data.length).shape[0]), "length": length,
          **{k: float(v) for k, v in metrics.items()}}


def run_stage(run_dir: str) -> str:
  """"sl" or "dyna": the stage of a kinematic-policy run (a dyna run has
  dyna.json) or of an `export_kinpoly` directory (its export.json)."""
  meta = os.path.join(run_dir, EXPORT_META)
  if os.path.isfile(meta):
    with open(meta) as f:
      return json.load(f).get("stage", "sl")
  return "dyna" if os.path.isfile(os.path.join(run_dir, DYNA_META)) \
      else "sl"


def _load_exported(path: str, policy: kin.KinematicPolicy):
  """The params in PATH/kinpoly.npz, checked leaf by leaf against the
  structure `policy` (built from PATH/config.json) initialises."""
  return load_named_npz(os.path.join(path, EXPORT_FILE),
                        jax.eval_shape(policy.init, jax.random.PRNGKey(0)),
                        f"the policy of {CONFIG_FILE}")


def export_kinpoly(run_dir: str, out_dir: str) -> dict:
  """Writes a trained kinematic policy as a small inference asset: the
  weights of the newest checkpoint of an Alg. 1 (`sl`) or Alg. 2 (`dyna`)
  run as OUT/kinpoly.npz (no optimiser state), its policy config as
  OUT/config.json and OUT/export.json (stage, source run, its eval.json).
  `load_kinpoly(OUT)` and `egokin.estimate.load_models(OUT)` read it.
  Returns the export.json contents."""
  stage = run_stage(run_dir)
  _, params, cfg, step = _load_policy_step(run_dir)
  os.makedirs(out_dir, exist_ok=True)
  weights = named_leaves(jax.device_get(params))
  eio.atomic_save_npz(os.path.join(out_dir, EXPORT_FILE),
                      **{k: np.asarray(v) for k, v in weights.items()})
  config_json.save_json(os.path.join(out_dir, CONFIG_FILE), cfg)
  meta = {"format": EXPORT_FORMAT, "stage": stage,
          "run": os.path.abspath(run_dir), "step": step}
  eval_path = os.path.join(run_dir, "eval.json")
  if os.path.isfile(eval_path):
    with open(eval_path) as f:
      meta["eval"] = json.load(f)
  meta.update(_lineage(run_dir))
  eio.atomic_write_json(os.path.join(out_dir, EXPORT_META), meta)
  return meta


def dyna_sources(run_dir: str) -> dict:
  """What a dyna run started from, read from its dyna.json: {"sl_run":
  the supervised run or export of its --init, "uhc": the controller it
  trains against} (keys it lacks left out). {} for a directory that is no
  dyna run (no dyna.json)."""
  meta = os.path.join(run_dir, DYNA_META)
  if not os.path.isfile(meta):
    return {}
  with open(meta, encoding="utf-8") as f:
    dyna = json.load(f)
  return {k: dyna[k] for k in ("sl_run", "uhc") if dyna.get(k)}


def _lineage(run_dir: str) -> dict:
  """What a dyna run started from, for its export.json: "init" (the path
  of its --init, dyna.json's sl_run), "uhc" (the controller it trained
  against) and, where the init is itself an export, "init_export" (that
  folder's export.json, so a chain of continued runs stays readable: each
  link names its run, step and what it came from). {} for an sl run."""
  sources = dyna_sources(run_dir)
  out = {"uhc": sources["uhc"]} if "uhc" in sources else {}
  init = sources.get("sl_run")
  if init:
    out["init"] = init
    init_meta = os.path.join(init, EXPORT_META)
    if os.path.isfile(init_meta):
      with open(init_meta) as f:
        out["init_export"] = json.load(f)
  return out
