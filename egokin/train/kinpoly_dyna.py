"""Dynamics-regulated training of the kinematic policy (Alg. 2).

One jitted iteration (`make_train_step`):

1. Rollout: `unroll_length` steps of `num_envs` takes in MJX (`DynaEnv`), as
   one `lax.scan` over vmapped env steps. The per-step model pi_step is a
   Gaussian policy around its mean action (fixed log-std, FACTS -3.2); its
   GRU state is carried here (reset to zeros at episode starts) and stored
   with each transition, so the update can re-evaluate the same step.
2. PPO on pi_step (clipped surrogate over the stored (h_t, c_t), GAE from a
   value MLP over c_t; `egokin.train.ppo`'s pure losses), `ppo_epochs`
   epochs of minibatches.
3. Supervised epochs on the visited states (`sl_epochs`): from the
   SIMULATED pose q_t and the stored (h_t, c_t), the mean action integrated
   (T_finite) must give the ground-truth next pose (Eq. 2's pose terms,
   `kinpoly_sl.pose_errors`, and its root-velocity term); and pi_init's loss
   on fresh ground-truth windows (`kinpoly_sl.compute_init_loss`).

The host loop is `egokin.train.loop.train` (progress bar, TensorBoard,
metrics.jsonl, orbax checkpoints, exact resume, SIGINT / SIGTERM).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from egokin import config_json, physics
from egokin.envs.dyna import DynaConfig, DynaEnv, EpisodeStarts
from egokin.model import smpl_constants as C
from egokin.policies import agent_centric as ac
from egokin.policies import kinematic as kin
from egokin.policies.networks import MLP
from egokin.train import kinpoly_data as kd
from egokin.train import kinpoly_sl
from egokin.train.ppo import (compute_episode_stats, compute_gae,
                              compute_policy_loss, compute_value_loss,
                              fixed_sigma_kl, kl_early_stop,
                              normalize_advantages)


@dataclasses.dataclass(frozen=True)
class DynaTrainConfig:
  """An Alg. 2 run (FACTS, Kinematic policy: RL schedule)."""

  # Batch: num_envs * unroll_length samples per iteration (FACTS ~10,000).
  num_envs: int = 256
  unroll_length: int = 40
  num_minibatches: int = 4
  ppo_epochs: int = 10  # 0: supervised updates only (ablation)
  sl_epochs: int = 10
  init_batch: int = 64  # ground-truth windows per pi_init step
  init_length: int = 80
  gamma: float = 0.95
  lam: float = 0.95
  clip_eps: float = 0.2
  # > 0: an iteration's PPO steps stop at the first minibatch whose KL from
  # the rollout's policy (`ppo/kl`) exceeds this, as the UHC's PPOConfig
  # (`ppo.kl_early_stop`); 0 (FACTS): all epochs run. The shipped
  # assets/kinpoly/dyna ran with 0.02 (docs/KINPOLY.md).
  target_kl: float = 0.0
  log_std: float = -3.2
  policy_lr: float = 1e-5
  value_lr: float = 3e-4
  sl_lr: float = 1e-5
  max_grad_norm: float = 40.0
  value_hidden_sizes: tuple[int, ...] = (512, 256)
  sl_weight: float = 1.0  # scales the supervised loss of visited states
  # Episode starts (Alg. 2, lines 6-8): with this probability a new episode
  # starts at its take's first frame in pi_init's estimate of the first
  # pose and velocity (the current params', over the whole take, as at test
  # time); otherwise at a random frame in the ground-truth state.
  init_start_prob: float = 0.0
  # Env.
  fall_distance: float = 0.5
  max_episode_steps: int = 150
  objects: tuple[str, ...] = ("chair", "box", "obstacle", "platform")
  backend: str = "mjx"  # or "mujoco": C MuJoCo physics (CPU runs)
  # Run.
  seed: int = 0
  total_iterations: int = 500
  checkpoint_every: int = 25
  keep_checkpoints: int = 2
  # > 0: every eval_every iterations, the closed loop on the dataset's
  # held-out (test) takes (`make_holdout_eval`: eval/frames_up,
  # eval/no_fall); 0: none.
  eval_every: int = 0
  # Each held-out take runs from pi_init's state and eval_repeats - 1 more
  # times with its joint angles moved by eval_perturb x N(0, 1) rad (the
  # loop is chaotic: one run of a take is a noisy figure); the means count.
  eval_repeats: int = 4
  eval_perturb: float = 1e-6

  def __post_init__(self):
    for f in ("num_envs", "unroll_length", "num_minibatches",
              "init_batch", "init_length", "total_iterations",
              "checkpoint_every", "keep_checkpoints", "max_episode_steps"):
      if getattr(self, f) < 1:
        raise ValueError(f"DynaTrainConfig.{f} must be >= 1, got "
                         f"{getattr(self, f)}")
    if (self.num_envs * self.unroll_length) % self.num_minibatches:
      raise ValueError("DynaTrainConfig: num_envs * unroll_length must be "
                       "divisible by num_minibatches")
    if self.target_kl < 0:
      raise ValueError("DynaTrainConfig.target_kl must be >= 0 (0: off), "
                       f"got {self.target_kl}")
    if self.eval_repeats < 1 or self.eval_perturb < 0:
      raise ValueError("DynaTrainConfig: eval_repeats must be >= 1 and "
                       "eval_perturb >= 0")
    if self.sl_epochs < 0 or self.eval_every < 0 or self.ppo_epochs < 0:
      raise ValueError("DynaTrainConfig: ppo_epochs, sl_epochs and "
                       "eval_every must be >= 0")
    if not 0.0 <= self.init_start_prob <= 1.0:
      raise ValueError("DynaTrainConfig.init_start_prob must be in [0, 1], "
                       f"got {self.init_start_prob}")
    if self.ppo_epochs == 0 and self.sl_epochs == 0:
      raise ValueError("DynaTrainConfig: ppo_epochs and sl_epochs are both 0 "
                       "(nothing would train)")

  @property
  def batch_size(self) -> int:
    return self.num_envs * self.unroll_length

  def env_config(self) -> DynaConfig:
    return DynaConfig(objects=tuple(self.objects),
                      fall_distance=self.fall_distance,
                      max_episode_steps=self.max_episode_steps,
                      backend=self.backend)

  def to_dict(self) -> dict:
    return config_json.to_dict(self)

  @classmethod
  def from_dict(cls, d: Mapping[str, Any], where: str = "config"
                ) -> "DynaTrainConfig":
    return config_json.from_dict(cls, d, where)


@struct.dataclass
class DynaTrainState:
  params: Any  # kinematic policy {'init': ..., 'step': ...}
  value_params: Any
  opt_policy: Any
  opt_value: Any
  opt_sl: Any  # {'step': ..., 'init': ...}: one Adam state per model
  env_state: Any  # batched DynaEnv State
  carry: jnp.ndarray  # (num_envs, H) GRU state of each env's pi_step
  key: jax.Array
  iteration: jnp.ndarray
  episode_return: jnp.ndarray
  episode_length: jnp.ndarray


@struct.dataclass
class DynaTransition:
  obs: jnp.ndarray  # (T, B, D_c) c_t
  carry: jnp.ndarray  # (T, B, H) GRU state before step t
  action: jnp.ndarray  # (T, B, 82)
  mean: jnp.ndarray  # (T, B, 82) the rollout policy's mean action
  log_prob: jnp.ndarray
  reward: jnp.ndarray
  done: jnp.ndarray
  truncation: jnp.ndarray
  qpos: jnp.ndarray  # (T, B, 76) simulated q_t
  gt_now: jnp.ndarray  # (T, B, 76) ground truth of frame t
  gt_next: jnp.ndarray  # (T, B, 76) ground truth of frame t + 1
  metrics: Any


def gaussian_log_prob(mean, action, log_std: float):
  """Sum over the last axis of log N(action; mean, exp(log_std)^2)."""
  z = (action - mean) * jnp.exp(-log_std)
  return jnp.sum(-0.5 * z * z - log_std - 0.5 * math.log(2 * math.pi), -1)


def _adam(lr, clip):
  return optax.chain(optax.clip_by_global_norm(clip), optax.adam(lr))


def compute_visited_sl_loss(policy, params, carry, obs, qpos, gt_now,
                            gt_next, weights: Mapping[str, float]):
  """Eq. 2's per-frame terms on visited states, all (N, ...) leading axes.

  The mean action of pi_step at (h_t, c_t), integrated from the simulated
  q_t, against the ground-truth next pose; root_vel compares the action's
  velocities with the ground truth's own (`action_from_poses` of frames t
  and t + 1, as Alg. 1's loss has it). (Those that take the simulated q_t
  to the ground truth in one frame were the target until 2026-12-21: a
  drift of 0.2 m asks for 6 m/s, a term that dominated the loss; in a tiny
  CPU run the policy then overshot on the ground truth's own states.)
  """
  _, mean = jax.vmap(policy.step, (None, 0, 0))(params, carry, obs)
  pred = jax.vmap(ac.integrate)(qpos, mean)
  terms = {k: jnp.mean(v) for k, v in
           kinpoly_sl.pose_errors(pred, gt_next).items()}
  target = jax.vmap(ac.action_from_poses)(gt_now, gt_next)
  terms["root_vel"] = jnp.mean(jnp.sum(jnp.square(mean[:, :6]
                                                  - target[:, :6]), -1))
  loss = sum(weights[k] * terms[k] for k in
             ("root_pos", "root_rot", "joint", "body_pos", "root_vel"))
  return loss, terms


def init_start_states(policy, params, windows: kd.Windows):
  """(q0 (K, 76), qd0 (K, 75)) pi_init's first state of every take from its
  whole-take window (`kinpoly_data.whole_takes`), without gradient: where
  Alg. 2's episodes start (`init_start_prob`, `dyna.EpisodeStarts`)."""
  q0, v0 = jax.vmap(policy.initial_state, (None, 0, 0))(
      params, windows.inputs, windows.mask)
  return jax.lax.stop_gradient(q0), jax.lax.stop_gradient(v0)


def closed_loop_survival(head_height: jnp.ndarray, lengths: jnp.ndarray
                         ) -> dict[str, jnp.ndarray]:
  """Survival of K simulated takes from their head heights (K, T) and
  lengths (K,) (frames past a take's length are ignored): a take falls at
  its first frame whose head is below `estimate.FALL_HEAD_HEIGHT` or not
  finite (`estimate.first_fall`). {"eval/frames_up": frames before each
  take's fall (its length without one) over all frames, "eval/no_fall":
  the share of takes without a fall} (what
  experiments/closed_loop_survival.py prints)."""
  up = frames_up(head_height, lengths)
  return {"eval/frames_up": jnp.sum(up) / jnp.sum(lengths),
          "eval/no_fall": jnp.mean((up == lengths).astype(jnp.float32))}


def frames_up(head_height: jnp.ndarray, lengths: jnp.ndarray) -> jnp.ndarray:
  """(K,) each take's first fall frame, or its length without a fall
  (`closed_loop_survival`'s rule)."""
  from egokin.estimate import FALL_HEAD_HEIGHT  # pylint: disable=import-outside-toplevel
  t = jnp.arange(head_height.shape[1])
  low = ~(head_height >= FALL_HEAD_HEIGHT) & (t[None, :] < lengths[:, None])
  return jnp.where(jnp.any(low, axis=1), jnp.argmax(low, axis=1), lengths)


def perturbed_starts(q0: jnp.ndarray, v0: jnp.ndarray, repeats: int,
                     perturb: float, key) -> tuple[jnp.ndarray, jnp.ndarray]:
  """(q0, v0) of K takes (K, 76), (K, 75) tiled `repeats` times (R * K
  rows, repeat-major): copy 0 as given, each other one with every joint
  angle (qpos[7:]) moved by `perturb` x N(0, 1) rad; the root and the
  velocities are kept. The closed loop is chaotic on the sit takes (1e-6
  rad moves a take's first fall by a hundred frames and more,
  docs/KINPOLY.md), so survival is a mean over such copies."""
  k = q0.shape[0]
  noise = perturb * jax.random.normal(key, (repeats, k, q0.shape[1] - 7))
  noise = noise.at[0].set(0.0)
  q = jnp.broadcast_to(q0, (repeats,) + q0.shape)
  q = q.at[..., 7:].add(noise)
  v = jnp.broadcast_to(v0, (repeats,) + v0.shape)
  return q.reshape((-1, q0.shape[1])), v.reshape((-1, v0.shape[1]))


def make_holdout_eval(env: DynaEnv, policy, data: kd.KinData,
                      repeats: int = 1, perturb: float = 0.0, seed: int = 0,
                      per_take: bool = False):
  """evaluate(params) -> `closed_loop_survival` metrics of the policy's
  mean action closed loop with `env`'s frozen UHC and physics backend on
  every take of `data` (held-out takes in a `DynaEnv` like `env`), each
  from pi_init's first pose and velocity over the whole take, as at test
  time (`estimate.make_batch_estimator`, jitted; `estimate_take` is its C
  MuJoCo twin), and `repeats` - 1 more times from that state perturbed
  (`perturbed_starts`, the same perturbations at every call): the means
  over the repeats, and eval/frames_up_std, their spread. per_take adds
  "up": (repeats, K) `frames_up` of every run (not a logged metric)."""
  from egokin import estimate  # pylint: disable=import-outside-toplevel
  from egokin import kinematics  # pylint: disable=import-outside-toplevel
  from egokin.envs.dyna import from_kin_data  # pylint: disable=import-outside-toplevel
  if repeats < 1 or perturb < 0:
    raise ValueError(f"make_holdout_eval: repeats must be >= 1 and perturb "
                     f">= 0, got {repeats}, {perturb}")
  lib, inputs = from_kin_data(data)
  held = DynaEnv(lib, inputs, env.uhc, env.kin_cfg, env.cfg)
  whole = kd.whole_takes(data)
  lengths = jnp.asarray(data.length, jnp.int32)
  k = int(lengths.shape[0])
  steps = int(whole.mask.shape[1]) - 1
  run = estimate.make_batch_estimator(
      held, estimate.Models(policy=policy, params=None, uhc=env.uhc,
                            source={}), steps)
  clips = jnp.tile(jnp.arange(k), repeats)
  key = jax.random.PRNGKey(seed)

  @jax.jit
  def evaluate(params):
    q0, v0 = init_start_states(policy, params, whole)
    q0, v0 = perturbed_starts(q0, v0, repeats, perturb, key)
    qpos, _ = run(params, clips, q0, v0)
    pos, _ = kinematics.forward_kinematics(qpos)
    heads = pos[..., C.HEAD_ID, 2].reshape((repeats, k, -1))
    per = jax.vmap(closed_loop_survival, (0, None))(heads, lengths)
    out = jax.tree.map(jnp.mean, per)
    out["eval/frames_up_std"] = jnp.std(per["eval/frames_up"])
    if per_take:
      out["up"] = jax.vmap(frames_up, (0, None))(heads, lengths)
    return out

  return evaluate


def make_value(cfg: DynaTrainConfig) -> MLP:
  return MLP(tuple(cfg.value_hidden_sizes), 1, "tanh", out_scale=1.0)


def make_train_state(key, env: DynaEnv, policy, params,
                     cfg: DynaTrainConfig) -> DynaTrainState:
  """A fresh state: `params` are the supervised policy's (Alg. 2 starts
  from Alg. 1)."""
  k_v, k_env, k_run = jax.random.split(key, 3)
  value = make_value(cfg)
  value_params = value.init(k_v, jnp.zeros((1, env.observation_size)))
  physics.check_env_batch(env, cfg.num_envs)
  env_state = jax.vmap(env.reset)(jax.random.split(k_env, cfg.num_envs))
  carry = jnp.broadcast_to(policy.initial_carry(params),
                           (cfg.num_envs,) + policy.initial_carry(params).shape)
  return DynaTrainState(
      params=params, value_params=value_params,
      opt_policy=_adam(cfg.policy_lr, cfg.max_grad_norm).init(params["step"]),
      opt_value=_adam(cfg.value_lr, cfg.max_grad_norm).init(value_params),
      opt_sl={part: _adam(cfg.sl_lr, cfg.max_grad_norm).init(params[part])
              for part in ("step", "init")},
      env_state=env_state, carry=jnp.asarray(carry), key=k_run,
      iteration=jnp.zeros((), jnp.int32),
      episode_return=jnp.zeros(cfg.num_envs),
      episode_length=jnp.zeros(cfg.num_envs))


def supervised_update(opt, params, opt_states, part: str, loss_fn):
  """One supervised step of one model of the kinematic policy (`part`:
  "step" or "init"): loss_fn(params) -> (loss, terms) differentiated with
  respect to params[part] only, which `opt` updates with its own state
  opt_states[part]. (One Adam over the whole tree would move the other model
  too: its zero gradient still applies its stale momentum.) Returns
  ((params, opt_states), loss, terms)."""
  (loss, terms), g = jax.value_and_grad(
      lambda q: loss_fn({**params, part: q}), has_aux=True)(params[part])
  u, state = opt.update(g, opt_states[part], params[part])
  return ({**params, part: optax.apply_updates(params[part], u)},
          {**opt_states, part: state}), loss, terms


def make_train_step(env: DynaEnv, policy, cfg: DynaTrainConfig,
                    sl_cfg: kinpoly_sl.KinSLConfig, data: kd.KinData):
  """train_step(DynaTrainState) -> (state, metrics), jitted; `data` (the
  training takes' frames) feeds pi_init's supervised steps."""
  value_net = make_value(cfg)
  opt_p = _adam(cfg.policy_lr, cfg.max_grad_norm)
  opt_v = _adam(cfg.value_lr, cfg.max_grad_norm)
  opt_s = _adam(cfg.sl_lr, cfg.max_grad_norm)
  weights = sl_cfg.weights()
  lib = env.library
  step_v = jax.vmap(policy.step, (None, 0, 0))
  sigma = jnp.exp(cfg.log_std)  # traced in a sweep
  whole = kd.whole_takes(data) if cfg.init_start_prob > 0 else None

  def value(vp, obs):
    return value_net.apply(vp, obs)[..., 0]

  def rollout(ts, key):
    starts = None
    if whole is not None:  # pi_init's first states under the current params
      starts = EpisodeStarts(*init_start_states(policy, ts.params, whole),
                             prob=jnp.asarray(cfg.init_start_prob))
    env_step = jax.vmap(env.step, (0, 0, None))

    def body(c, k):
      s, h = c
      h_new, mean = step_v(ts.params, h, s.obs)
      a = mean + sigma * jax.random.normal(k, mean.shape)
      logp = gaussian_log_prob(mean, a, cfg.log_std)
      clip, frame = s.info["clip"], s.info["frame"]
      nxt = jnp.minimum(frame + 1, lib.lengths[clip] - 1)
      s2 = env_step(s, a, starts)
      h0 = policy.initial_carry(ts.params)
      h_new = jnp.where(s2.done[:, None] > 0, h0[None], h_new)
      tr = DynaTransition(obs=s.obs, carry=h, action=a, mean=mean,
                          log_prob=logp,
                          reward=s2.reward, done=s2.done,
                          truncation=s2.info["truncation"],
                          qpos=s.data.qpos[:, :C.NQ],
                          gt_now=lib.qpos[clip, frame],
                          gt_next=lib.qpos[clip, nxt], metrics=s2.metrics)
      return (s2, h_new), tr
    keys = jax.random.split(key, cfg.unroll_length)
    (s, h), traj = jax.lax.scan(body, (ts.env_state, ts.carry), keys)
    return s, h, traj

  def ppo_loss(step_params, vp, params, mb):
    full = {**params, "step": step_params}
    _, mean = step_v(full, mb["carry"], mb["obs"])
    logp = gaussian_log_prob(mean, mb["action"], cfg.log_std)
    adv = normalize_advantages(mb["adv"], mb["mask"])
    pg, m = compute_policy_loss(logp, mb["log_prob"], adv, mb["mask"],
                                cfg.clip_eps)
    vl = compute_value_loss(value(vp, mb["obs"]), mb["target"], mb["mask"])
    kl = fixed_sigma_kl(mean, mb["old_mean"], cfg.log_std, mb["mask"])
    return pg + vl, {"loss/policy": pg, "loss/value": vl,
                     "ppo/clip_frac": m["clip_frac"],
                     "ppo/approx_kl": m["approx_kl"], "ppo/kl": kl}

  def epochs(fn, carry, batch, key, n_epochs):
    n = cfg.batch_size
    mb_size = n // cfg.num_minibatches

    def epoch(c, k):
      perm = jax.random.permutation(k, n)
      shuffled = jax.tree.map(
          lambda x: x[perm].reshape((cfg.num_minibatches, mb_size)
                                    + x.shape[1:]), batch)
      return jax.lax.scan(fn, c, shuffled)
    c, metrics = jax.lax.scan(epoch, carry, jax.random.split(key, n_epochs))
    return c, jax.tree.map(jnp.mean, metrics)

  def ppo_mb(c, mb):
    step_params, vp, o_p, o_v, params = c
    (_, m), (g_p, g_v) = jax.value_and_grad(ppo_loss, argnums=(0, 1),
                                            has_aux=True)(
        step_params, vp, params, mb)
    u_p, o_p = opt_p.update(g_p, o_p, step_params)
    u_v, o_v = opt_v.update(g_v, o_v, vp)
    return (optax.apply_updates(step_params, u_p),
            optax.apply_updates(vp, u_v), o_p, o_v, params), m

  sl_update = functools.partial(supervised_update, opt_s)

  def sl_mb(c, mb):
    def loss_fn(p):
      loss, terms = compute_visited_sl_loss(policy, p, mb["carry"], mb["obs"],
                                            mb["qpos"], mb["gt_now"],
                                            mb["gt_next"],
                                            weights)
      return cfg.sl_weight * loss, terms
    c, loss, terms = sl_update(*c, "step", loss_fn)
    return c, {"sl/loss": loss, **{f"sl/{k}": v for k, v in terms.items()}}

  def init_step(c, k):
    w = kd.sample_windows(k, data, cfg.init_batch, cfg.init_length)

    def loss_fn(p):
      q0, v0 = jax.vmap(policy.initial_state, (None, 0, 0))(
          p, w.inputs, w.mask)
      return kinpoly_sl.compute_init_loss(q0, v0, w.qpos[:, 0], w.qvel[:, 0],
                                          weights)
    c, loss, terms = sl_update(*c, "init", loss_fn)
    return c, {"init/loss": loss,
               **{f"init/{k}": v for k, v in terms.items()}}

  def train_step(ts: DynaTrainState):
    key, k_roll, k_ppo, k_sl, k_init = jax.random.split(ts.key, 5)
    env_state, carry, traj = rollout(ts, k_roll)
    values = value(ts.value_params, traj.obs)
    bootstrap = value(ts.value_params, env_state.obs)
    vs, adv = compute_gae(traj.reward, values, bootstrap, traj.done,
                          traj.truncation, cfg.gamma, cfg.lam)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
    batch = {"obs": flat(traj.obs), "carry": flat(traj.carry),
             "action": flat(traj.action), "log_prob": flat(traj.log_prob),
             "adv": flat(adv), "target": flat(vs),
             "mask": flat(1.0 - traj.truncation), "qpos": flat(traj.qpos),
             "gt_now": flat(traj.gt_now), "gt_next": flat(traj.gt_next)}
    if cfg.ppo_epochs:  # 0: the "supervised part only" ablation (Table 2)
      batch["old_mean"] = flat(traj.mean)  # for each step's KL (`ppo/kl`)
      ((step_params, vp, o_p, o_v, _), _), ppo_m = epochs(
          kl_early_stop(ppo_mb, cfg.target_kl),
          ((ts.params["step"], ts.value_params, ts.opt_policy, ts.opt_value,
            ts.params), jnp.zeros((), bool)), batch, k_ppo, cfg.ppo_epochs)
    else:
      step_params, vp, o_p, o_v, ppo_m = (ts.params["step"], ts.value_params,
                                          ts.opt_policy, ts.opt_value, {})
    params = {**ts.params, "step": step_params}
    metrics = dict(ppo_m)
    o_s = ts.opt_sl
    if cfg.sl_epochs:
      (params, o_s), sl_m = epochs(sl_mb, (params, o_s), batch, k_sl,
                                   cfg.sl_epochs)
      (params, o_s), init_m = jax.lax.scan(
          init_step, (params, o_s), jax.random.split(k_init, cfg.sl_epochs))
      metrics.update(sl_m)
      metrics.update(jax.tree.map(jnp.mean, init_m))
    ep_ret, ep_len, ep_m = compute_episode_stats(
        traj.reward, traj.done, traj.truncation, ts.episode_return,
        ts.episode_length)
    metrics.update(ep_m)
    metrics.update({f"env/{k}": jnp.mean(v) for k, v in traj.metrics.items()})
    metrics.update({"rollout/reward": jnp.mean(traj.reward),
                    "rollout/value": jnp.mean(values),
                    "nonfinite/params": 1.0 - jnp.all(jnp.asarray(
                        [jnp.all(jnp.isfinite(x))
                         for x in jax.tree.leaves(params)]))})
    new = ts.replace(params=params, value_params=vp, opt_policy=o_p,
                     opt_value=o_v, opt_sl=o_s, env_state=env_state,
                     carry=carry, key=key, iteration=ts.iteration + 1,
                     episode_return=ep_ret, episode_length=ep_len)
    return new, metrics

  return jax.jit(train_step)


# ----------------------------------------------------------------------------
# The run.


def build(dataset, sl_run: str, cfg: DynaTrainConfig,
          uhc_path: str | None = None):
  """(env, policy, params, sl_cfg, train KinData, held-out KinData or
  None) of an Alg. 2 run: the
  supervised run `sl_run`'s policy and config, the training takes of
  `dataset` (a dataset directory, authors' pickle or AuthorsDataset) in a
  `DynaEnv` driving the UHC at `uhc_path` (default: the shipped one)."""
  from egokin.envs.dyna import from_kin_data
  from egokin.policies.uhc import load_uhc
  policy, params, sl_cfg = kinpoly_sl.load_kinpoly(sl_run)
  train_data, held = kinpoly_sl.load_train_test(dataset, sl_cfg)
  from egokin.train.uhc import check_objects
  lib, inputs = from_kin_data(train_data)
  check_objects(lib, cfg.objects, key="objects")
  env = DynaEnv(lib, inputs, load_uhc(uhc_path), sl_cfg.policy,
                cfg.env_config())
  return env, policy, params, sl_cfg, train_data, held


def train_dyna(dataset, sl_run: str, cfg: DynaTrainConfig, out_dir: str,
               uhc_path: str | None = None, resume=None, progress_fn=None):
  """Alg. 2 from the supervised run `sl_run` until cfg.total_iterations.

  out_dir gets ckpt_<iteration>/ (orbax, resumable exactly), config.json
  (this config), dyna.json (the supervised run, UHC and data it started
  from), metrics.jsonl and tb/. With cfg.eval_every, every eval_every-th
  iteration's metrics add the closed loop on the dataset's held-out takes
  (`make_holdout_eval`). Returns (state, history) as
  `egokin.train.loop.train`.
  """
  import os  # pylint: disable=import-outside-toplevel
  from egokin.io import atomic_write_json
  from egokin.policies.uhc import DEFAULT_DIR as uhc_default_dir
  from egokin.train.loop import train
  env, policy, params, sl_cfg, data, held = build(dataset, sl_run, cfg,
                                                  uhc_path)
  os.makedirs(out_dir, exist_ok=True)
  atomic_write_json(os.path.join(out_dir, kinpoly_sl.DYNA_META), {
      "sl_run": os.path.abspath(sl_run),
      "uhc": os.path.abspath(uhc_path or uhc_default_dir),
      "dataset": str(dataset) if isinstance(dataset, (str, os.PathLike))
      else type(dataset).__name__,
      "takes": list(env.library.names), "kinpoly_sl": sl_cfg.to_dict()})
  evaluate_fn = None
  if cfg.eval_every:
    if held is None:
      raise ValueError(
          f"{dataset}: DynaTrainConfig.eval_every={cfg.eval_every} needs "
          "held-out takes (the dataset's test split, e.g. the meta file's "
          "\"test\" list); it has none")
    holdout = make_holdout_eval(env, policy, held, cfg.eval_repeats,
                                cfg.eval_perturb, cfg.seed)
    evaluate_fn = lambda ts, _key: holdout(ts.params)  # noqa: E731
  device_data = jax.device_put(jax.tree.map(jnp.asarray, data))
  step = make_train_step(env, policy, cfg, sl_cfg, device_data)
  make_state = lambda: make_train_state(  # noqa: E731
      jax.random.PRNGKey(cfg.seed), env, policy, params, cfg)
  return train(env, cfg, out_dir, resume=resume, progress_fn=progress_fn,
               train_step=step, make_state=make_state,
               evaluate_fn=evaluate_fn)


def load_dyna(run_dir: str):
  """(policy, params, KinSLConfig, DynaTrainConfig) of a dyna run's newest
  checkpoint: the supervised config is the one the run started from
  (dyna.json), the policy is built from it."""
  return load_dyna_step(run_dir)[:4]


def load_dyna_step(run_dir: str):
  """`load_dyna` and the step of the checkpoint it read (fifth)."""
  import json  # pylint: disable=import-outside-toplevel
  import os  # pylint: disable=import-outside-toplevel
  from egokin.train.checkpoint import Checkpointer
  with open(os.path.join(run_dir, kinpoly_sl.DYNA_META)) as f:
    meta = json.load(f)
  sl_cfg = kinpoly_sl.KinSLConfig.from_dict(meta["kinpoly_sl"], run_dir)
  policy = kin.make_kinematic_policy(sl_cfg.policy)
  ckpt = Checkpointer(run_dir, max_to_keep=None, read_only=True)
  try:
    step = ckpt.latest_step()
    if step is None:
      raise FileNotFoundError(f"{run_dir}: no checkpoint (ckpt_<i>/)")
    state, config = ckpt.restore_raw(step)
  finally:
    ckpt.close()
  cfg = DynaTrainConfig.from_dict(config, run_dir)
  return policy, state["params"], sl_cfg, cfg, int(step)
