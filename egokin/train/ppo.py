"""PPO for the UHC: losses and GAE as pure functions, and the jitted iteration.

Time-index convention (as Brax's): in a rollout of T steps over B envs,
`obs[t]` is the observation the action `action[t]` was taken from;
`reward[t]`, `done[t]` and `truncation[t]` describe the transition t -> t+1;
`values[t] = V(obs[t])` and `bootstrap_value = V(obs[T])`, the observation
after the last step. Envs auto-reset, so after `done[t]` the next observation
`obs[t+1]` is a new episode's first: a termination (done, not truncated)
cuts the bootstrap, and a truncated step is masked out of the loss because the
value of its true next observation is unknown (Brax's treatment).

Pieces, each a small module-level factory:
  make_policy_apply -> (policy_params, obs, key) -> (action, log_prob)
  make_rollout      -> lax.scan over time of vmapped env.step
  make_update       -> num_epochs x num_minibatches nested lax.scan of SGD
  make_train_step   -> ONE jitted iteration: rollout -> GAE -> epochs (both
                       with the rollout's normaliser) -> normaliser and
                       sampler updates -> metrics
  make_train        -> a whole run as one function of a key (vmappable)
`make_train_state(key, env, cfg)` is a pure function of the key, so
`jax.vmap(train_step)(jax.vmap(make_train_state...)(keys))` trains seeds at
once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import optax
from flax import struct

from egokin import physics
from egokin.envs.base import State, is_batched, supports_sampling
from egokin.policies.networks import PPONetworks, make_ppo_networks
from egokin.train import sampling
from egokin.train.config import PPOConfig
from egokin.train.normalize import (RunningStats, init_normalizer, normalize,
                                    update_normalizer)

# Losses and GAE ---------------------------------------------------------------


def compute_gae(rewards: jnp.ndarray, values: jnp.ndarray,
                bootstrap_value: jnp.ndarray, dones: jnp.ndarray,
                truncations: jnp.ndarray, gamma: float,
                lam: float) -> tuple[jnp.ndarray, jnp.ndarray]:
  """Generalised advantage estimation with auto-reset envs.

  Args:
    rewards, dones, truncations: (T, B); step t is the transition t -> t+1.
      `dones` is 1.0 for any episode end, `truncations` 1.0 for ends by time
      limit (a subset of dones).
    values: (T, B), V(obs[t]); bootstrap_value: (B,), V(obs[T]).
    gamma, lam: discount and GAE lambda.
  Returns:
    (vs, advantages), each (T, B), gradients stopped. With the TD error
    delta_t = r_t + gamma (1 - term_t) V_{t+1} - V_t, advantages[t] =
    delta_t + gamma lam (1 - done_t) advantages[t+1] (standard GAE, as UHC /
    PureJaxRL; Brax instead uses r_t + gamma vs[t+1] - V_t) and vs = values +
    advantages are the value targets (lambda-returns). At truncated steps both
    carry no information: delta is set to 0 (so vs = values, advantages = 0),
    the recursion restarts, and the losses mask these steps out.
  """
  termination = dones * (1.0 - truncations)
  keep = 1.0 - truncations
  values_t1 = jnp.concatenate([values[1:], bootstrap_value[None]], axis=0)
  deltas = (rewards + gamma * (1.0 - termination) * values_t1 - values) * keep

  def body(acc, x):
    delta, term, k = x
    acc = delta + gamma * lam * (1.0 - term) * k * acc
    return acc, acc

  _, vs_minus_v = jax.lax.scan(body, jnp.zeros_like(bootstrap_value),
                               (deltas, termination, keep), reverse=True)
  vs = vs_minus_v + values
  return jax.lax.stop_gradient(vs), jax.lax.stop_gradient(vs_minus_v)


def _masked_mean(x: jnp.ndarray, mask: jnp.ndarray,
                 axis_name: str | None = None) -> jnp.ndarray:
  total, count = jnp.sum(x * mask), jnp.sum(mask)
  if axis_name is not None:  # over the samples of every device
    total, count = jax.lax.psum((total, count), axis_name)
  return total / jnp.maximum(count, 1.0)


def normalize_advantages(adv: jnp.ndarray, mask: jnp.ndarray,
                         axis_name: str | None = None) -> jnp.ndarray:
  """(N,) advantages standardised over the unmasked samples (masked -> 0);
  with `axis_name`, over the unmasked samples of every device's (N,)."""
  mean = _masked_mean(adv, mask, axis_name)
  std = jnp.sqrt(_masked_mean((adv - mean) ** 2, mask, axis_name))
  return (adv - mean) / (std + 1e-8) * mask


def compute_policy_loss(log_prob: jnp.ndarray, old_log_prob: jnp.ndarray,
                        advantages: jnp.ndarray, mask: jnp.ndarray,
                        clip_eps: float) -> tuple[jnp.ndarray, dict]:
  """Clipped surrogate: -mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A)).

  All inputs (N,); rho = exp(log_prob - old_log_prob); the mean is over
  samples with mask 1. Returns (loss, {'clip_frac', 'approx_kl'}).
  """
  log_ratio = log_prob - old_log_prob
  rho = jnp.exp(log_ratio)
  surrogate = jnp.minimum(rho * advantages,
                          jnp.clip(rho, 1.0 - clip_eps, 1.0 + clip_eps)
                          * advantages)
  loss = -_masked_mean(surrogate, mask)
  clipped = (jnp.abs(rho - 1.0) > clip_eps).astype(jnp.float32)
  # Schulman's low-variance KL(old || new) estimator.
  approx_kl = _masked_mean((rho - 1.0) - log_ratio, mask)
  return loss, {"clip_frac": _masked_mean(clipped, mask),
                "approx_kl": approx_kl}


def kl_early_stop(update: Callable, target_kl: float,
                  kl_key: str = "ppo/kl") -> Callable:
  """A PPO SGD step (carry, xs) -> (carry, metrics) with early stopping.

  The returned step's carry is (carry, stopped); start a scan of it with
  stopped = False. metrics[kl_key] must be the policy's KL from the
  rollout's on the step's minibatch, before the step. With target_kl > 0,
  once that exceeds target_kl the step and every later one of the scan keep
  the carry (params and optimiser state) as it was. "ppo/sgd_steps" (1 or 0
  per step; its mean over the scan is the share taken) joins the metrics.
  """
  def step(carry_stopped, xs):
    carry, stopped = carry_stopped
    new, metrics = update(carry, xs)
    if target_kl > 0.0:
      stopped = stopped | (metrics[kl_key] > target_kl)
      new = jax.tree.map(lambda old, n: jnp.where(stopped, old, n), carry,
                         new)
    return (new, stopped), {
        **metrics, "ppo/sgd_steps": 1.0 - stopped.astype(jnp.float32)}
  return step


def fixed_sigma_kl(mean: jnp.ndarray, old_mean: jnp.ndarray, log_std,
                   mask: jnp.ndarray) -> jnp.ndarray:
  """KL(rollout policy || current) of means (N, D), averaged over the
  samples with mask (N,) 1: exact for Gaussians of one fixed sigma,
  sum_d (mu - mu_old)^2 / (2 sigma^2). No gradient flows through it."""
  kl = jnp.sum(jnp.square(jax.lax.stop_gradient(mean) - old_mean), -1) \
      * 0.5 * jnp.exp(-2.0 * log_std)
  return _masked_mean(kl, mask)


def compute_value_loss(values: jnp.ndarray, targets: jnp.ndarray,
                       mask: jnp.ndarray, old_values: jnp.ndarray | None = None,
                       clip_eps: float = 0.0) -> jnp.ndarray:
  """0.5 * mean((V - target)^2) over masked-in samples, all (N,).

  With clip_eps > 0 and `old_values`, PPO2's pessimistic clipped loss:
  0.5 * mean(max((V - t)^2, (V_old + clip(V - V_old, -eps, eps) - t)^2)).
  """
  err = (values - targets) ** 2
  if clip_eps > 0.0 and old_values is not None:
    v_clip = old_values + jnp.clip(values - old_values, -clip_eps, clip_eps)
    err = jnp.maximum(err, (v_clip - targets) ** 2)
  return 0.5 * _masked_mean(err, mask)


def compute_ppo_loss(log_prob, old_log_prob, values, old_values, targets,
                     advantages, mask, *, clip_eps: float,
                     value_clip_eps: float = 0.0, value_loss_coef: float = 1.0,
                     normalize_adv: bool = True,
                     axis_name: str | None = None) -> tuple[jnp.ndarray, dict]:
  """Policy loss + value_loss_coef * value loss over a minibatch, all (N,).

  No entropy term: the policy's log-std is fixed, so its entropy is a
  constant with zero gradient (logged as 'entropy' by the trainer). With
  `axis_name` the advantages are standardised over every device's
  minibatch (the losses stay this device's means).
  """
  if normalize_adv:
    advantages = normalize_advantages(advantages, mask, axis_name)
  pg_loss, m = compute_policy_loss(log_prob, old_log_prob, advantages, mask,
                                   clip_eps)
  v_loss = compute_value_loss(values, targets, mask, old_values,
                              value_clip_eps)
  total = pg_loss + value_loss_coef * v_loss
  return total, {"loss/total": total, "loss/policy": pg_loss,
                 "loss/value": v_loss, "ppo/clip_frac": m["clip_frac"],
                 "ppo/approx_kl": m["approx_kl"]}


def compute_episode_stats(rewards, dones, truncations, episode_return,
                          episode_length):
  """Completed-episode statistics of a rollout.

  rewards, dones, truncations: (T, B); episode_return / episode_length: (B,)
  running sums carried over from the previous rollout. Returns the carries
  after the rollout and a dict of () scalars: mean return / length of the
  episodes that ended in it (NaN if none), their count and the fraction that
  ended by truncation (success).
  """
  def body(carry, x):
    ret, length = carry
    r, d, tr = x
    ret, length = ret + r, length + 1.0
    return (ret * (1.0 - d), length * (1.0 - d)), (ret * d, length * d, tr * d)

  (ret, length), (ended_ret, ended_len, ended_tr) = jax.lax.scan(
      body, (episode_return, episode_length), (rewards, dones, truncations))
  n = jnp.sum(dones)
  div = lambda x: jnp.where(n > 0, jnp.sum(x) / jnp.maximum(n, 1.0), jnp.nan)
  return ret, length, {"episode/return": div(ended_ret),
                       "episode/length": div(ended_len),
                       "episode/success_rate": div(ended_tr),
                       "episode/count": n}


# Rollout ----------------------------------------------------------------------


@struct.dataclass
class Transition:
  """A rollout, (T, B, ...) leaves; see the module's time-index convention."""
  obs: jnp.ndarray  # (T, B, obs_size) raw
  action: jnp.ndarray  # (T, B, action_size)
  log_prob: jnp.ndarray  # (T, B) behaviour log-probability
  reward: jnp.ndarray  # (T, B)
  done: jnp.ndarray  # (T, B)
  truncation: jnp.ndarray  # (T, B)
  first: jnp.ndarray  # (T, B) 1.0 if obs[t] starts an episode
  start_slot: jnp.ndarray  # (T, B) int32 start slot of obs[t]'s episode
  metrics: dict  # name -> (T, B), env metrics of the step t -> t+1


def normalize_obs(cfg: PPOConfig, stats: RunningStats,
                  obs: jnp.ndarray) -> jnp.ndarray:
  """obs standardised by `stats` (clipped to +-obs_clip), or unchanged when
  the config does not normalise observations."""
  return (normalize(stats, obs, cfg.obs_clip) if cfg.normalize_observations
          else obs)


def make_policy_apply(networks: PPONetworks, cfg: PPOConfig,
                      deterministic: bool = False) -> Callable:
  """(policy_params=(params, normaliser), obs (B, O), key) -> (action, logp)."""
  def policy_apply(policy_params, obs, key):
    params, normaliser = policy_params
    obs = normalize_obs(cfg, normaliser, obs)
    mean = networks.policy_mean(params, obs)
    action = mean if deterministic else networks.sample(key, mean)
    return action, networks.log_prob(mean, action)
  return policy_apply


def make_rollout(env, policy_apply: Callable, unroll_length: int) -> Callable:
  """rollout(policy_params, env_state (B,), key, sample_logits=None)
  -> (env_state after `unroll_length` steps, Transition (T, B)).

  Step t draws the actions with `jax.random.split(key, unroll_length)[t]`.
  `sample_logits` (num_starts,) is passed to every env.step (envs that do not
  support sampling never see it). A batched env (`env.batched`) steps the
  whole batch itself; others are vmapped over envs.
  """
  takes_logits = supports_sampling(env)

  def env_step(state, action, logits):
    if logits is None or not takes_logits:
      return env.step(state, action)
    return env.step(state, action, sample_logits=logits)

  batch_step = (env_step if is_batched(env)
                else jax.vmap(env_step, in_axes=(0, 0, None)))

  def rollout(policy_params, env_state: State, key, sample_logits=None):
    def body(state, k):
      action, log_prob = policy_apply(policy_params, state.obs, k)
      nxt = batch_step(state, action, sample_logits)
      slot = (state.info["start_slot"] if "start_slot" in state.info
              else jnp.zeros(state.reward.shape, jnp.int32))
      tr = Transition(obs=state.obs, action=action, log_prob=log_prob,
                      reward=nxt.reward, done=nxt.done,
                      truncation=nxt.info["truncation"],
                      first=(state.info["steps"] == 0).astype(jnp.float32),
                      start_slot=slot.astype(jnp.int32), metrics=nxt.metrics)
      return nxt, tr
    return jax.lax.scan(body, env_state, jax.random.split(key, unroll_length))

  return rollout


# Update -----------------------------------------------------------------------


@struct.dataclass
class PPOBatch:
  """Flattened samples, (N, ...) leaves."""
  obs: jnp.ndarray
  action: jnp.ndarray
  old_log_prob: jnp.ndarray
  old_value: jnp.ndarray
  target: jnp.ndarray
  advantage: jnp.ndarray
  mask: jnp.ndarray  # 1 - truncation


def make_optimizer(cfg: PPOConfig) -> optax.GradientTransformation:
  """Adam per network with its own learning rate; each network's gradient is
  clipped to global norm `max_grad_norm` (as UHC clips the policy's)."""
  def adam(lr):
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm),
                       optax.adam(lr))
  return optax.multi_transform(
      {"policy": adam(cfg.policy_lr), "value": adam(cfg.value_lr)},
      lambda params: {k: jax.tree.map(lambda _: k, v)
                      for k, v in params.items()})


def make_update(networks: PPONetworks, optimizer, cfg: PPOConfig,
                axis_name: str | None = None) -> Callable:
  """update(params, opt_state, batch (N,), normaliser, key)
  -> (params, opt_state, metrics averaged over all SGD steps).

  num_epochs passes; each shuffles the N samples with its own key and takes
  num_minibatches SGD steps (nested lax.scan). Each step logs `ppo/kl`, the
  policy's exact KL from the rollout's on its minibatch (one fixed sigma);
  with `cfg.target_kl` > 0 the steps after the first one over it are
  skipped (`ppo/sgd_steps`: the fraction taken). With `axis_name` (data
  parallel, `egokin.train.parallel`), advantages are standardised over
  every device's minibatch, each SGD step's gradients and loss metrics are
  `pmean`ed over that axis before the optimiser update, and the local
  (pre-mean) gradient norms are logged as `grad_norm_local/<net>`.
  """
  num_mb = cfg.num_minibatches
  target_kl = float(cfg.target_kl)

  def loss_fn(params, mb: PPOBatch, old_mean, normaliser):
    obs = normalize_obs(cfg, normaliser, mb.obs)
    mean = networks.policy_mean(params, obs)
    log_prob = networks.log_prob(mean, mb.action)
    values = networks.value(params, obs)
    loss, metrics = compute_ppo_loss(
        log_prob, mb.old_log_prob, values, mb.old_value, mb.target,
        mb.advantage, mb.mask, clip_eps=cfg.clip_eps,
        value_clip_eps=cfg.value_clip_eps,
        value_loss_coef=cfg.value_loss_coef,
        normalize_adv=cfg.normalize_advantages, axis_name=axis_name)
    kl = fixed_sigma_kl(mean, old_mean, networks.log_std, mb.mask)
    return loss, dict(metrics, **{"ppo/kl": kl})

  grad_fn = jax.value_and_grad(loss_fn, has_aux=True)

  def update(params, opt_state, batch: PPOBatch, normaliser, key):
    # The rollout policy's means, for the KL of every SGD step (params are
    # still the rollout's here).
    old_means = networks.policy_mean(
        params, normalize_obs(cfg, normaliser, batch.obs))

    def sgd_step(carry, xs):
      params, opt_state = carry
      mb, old_mean = xs
      (_, metrics), grads = grad_fn(params, mb, old_mean, normaliser)
      local_norms = {}
      if axis_name is not None:
        local_norms = {f"grad_norm_local/{k}": optax.global_norm(g)
                       for k, g in grads.items()}
        grads, metrics = jax.lax.pmean((grads, metrics), axis_name)
      updates, opt_state = optimizer.update(grads, opt_state, params)
      params = optax.apply_updates(params, updates)
      metrics = dict(metrics,
                     **{f"grad_norm/{k}": optax.global_norm(g)
                        for k, g in grads.items()}, **local_norms)
      return (params, opt_state), metrics

    # target_kl > 0: once the policy has moved that far from the rollout's
    # (a minibatch's KL, before its step), the iteration's remaining steps
    # are skipped (params and optimiser state kept).
    gated_step = kl_early_stop(sgd_step, target_kl)

    def epoch(carry, k):
      n = batch.mask.shape[0]
      perm = jax.random.permutation(k, n)
      shuffled = jax.tree.map(
          lambda x: x[perm].reshape((num_mb, n // num_mb) + x.shape[1:]),
          (batch, old_means))
      return jax.lax.scan(gated_step, carry, shuffled)

    ((params, opt_state), _), metrics = jax.lax.scan(
        epoch, ((params, opt_state), jnp.zeros((), bool)),
        jax.random.split(key, cfg.num_epochs))
    return params, opt_state, jax.tree.map(jnp.mean, metrics)

  return update


# Train state and iteration -------------------------------------------------


@struct.dataclass
class TrainState:
  params: Any  # {'policy': ..., 'value': ...}
  opt_state: Any
  normaliser: RunningStats
  sampler: sampling.SamplerState
  env_state: State  # batched over cfg.num_envs
  key: jax.Array  # raw uint32 PRNG key
  iteration: jnp.ndarray  # () int32, iterations done
  episode_return: jnp.ndarray  # (num_envs,) running return of each episode
  episode_length: jnp.ndarray  # (num_envs,)


def _uses_sampler(env, cfg: PPOConfig) -> bool:
  return cfg.use_sampler and supports_sampling(env)


def reset_batch(env, keys: jax.Array) -> State:
  """(B,) env states from keys (B, 2): the env's own batched reset when it
  has one (`env.batched`, B must be its num_envs), else vmapped."""
  if is_batched(env):
    if int(env.num_envs) != keys.shape[0]:
      raise ValueError(f"batched env built for num_envs = {env.num_envs}, "
                       f"asked for {keys.shape[0]} envs")
    return env.reset(keys)
  physics.check_env_batch(env, keys.shape[0])
  return jax.vmap(env.reset)(keys)


def make_train_state(key: jax.Array, env, cfg: PPOConfig) -> TrainState:
  """A fresh TrainState: a pure function of `key` (vmappable over seeds)."""
  networks = make_ppo_networks(env.observation_size, env.action_size, cfg)
  k_params, k_env, k_train = jax.random.split(key, 3)
  params = networks.init(k_params)
  env_state = reset_batch(env, jax.random.split(k_env, cfg.num_envs))
  num_starts = int(env.num_starts) if _uses_sampler(env, cfg) else 1
  return TrainState(
      params=params, opt_state=make_optimizer(cfg).init(params),
      normaliser=init_normalizer(env.observation_size),
      sampler=sampling.init_sampler(num_starts), env_state=env_state,
      key=k_train, iteration=jnp.zeros((), jnp.int32),
      episode_return=jnp.zeros((cfg.num_envs,)),
      episode_length=jnp.zeros((cfg.num_envs,)))


def _flatten(x):
  return x.reshape((-1,) + x.shape[2:])


def update_normalizer_across(stats: RunningStats, batch: jnp.ndarray,
                             axis_name: str) -> RunningStats:
  """`update_normalizer` with `batch` (..., size) sharded over `axis_name`:
  the merged statistics equal one update with every device's samples
  (psum of counts and sums, then of squared deviations from the global
  batch mean; Chan et al.'s merge with the running statistics)."""
  x = batch.reshape(-1, stats.mean.shape[0]).astype(jnp.float32)
  n_b = jax.lax.psum(jnp.asarray(x.shape[0], jnp.float32), axis_name)
  mean_b = jax.lax.psum(jnp.sum(x, axis=0), axis_name) / n_b
  m2_b = jax.lax.psum(jnp.sum((x - mean_b) ** 2, axis=0), axis_name)
  n = stats.count + n_b
  delta = mean_b - stats.mean
  frac = n_b / jnp.maximum(n, 1.0)
  return RunningStats(count=n, mean=stats.mean + delta * frac,
                      m2=stats.m2 + m2_b + delta ** 2 * stats.count * frac)


def distinct_buffers(tree):
  """`tree` with every array that appears more than once (the same array
  object at two places, e.g. an env keeping one array in its data and its
  info) copied, so that each leaf owns its buffer: what a donating jitted
  step (`make_train_step(..., donate=True)`) needs of a state built outside
  it. The steps' own outputs already own theirs."""
  seen = set()

  def own(x):
    if not isinstance(x, jax.Array):
      return x
    if id(x) in seen:
      return jnp.array(x, copy=True)
    seen.add(id(x))
    return x
  return jax.tree.map(own, tree)


def make_state_rollout(env, cfg: PPOConfig,
                       networks: PPONetworks | None = None) -> Callable:
  """state_rollout(TrainState, key) -> (env_state, Transition): an
  iteration's rollout from a TrainState, with its policy, observation
  normaliser and (when the config and env use one) start-sampler logits;
  what `make_train_step` runs first, and what `egokin bench uhc --split`
  times alone."""
  if networks is None:
    networks = make_ppo_networks(env.observation_size, env.action_size, cfg)
  rollout = make_rollout(env, make_policy_apply(networks, cfg),
                         cfg.unroll_length)
  use_sampler = _uses_sampler(env, cfg)
  tau, mix = cfg.sampler_temperature, cfg.sampler_uniform_mix

  def state_rollout(ts: TrainState, key):
    logits = sampling.logits(ts.sampler, tau, mix) if use_sampler else None
    return rollout((ts.params, ts.normaliser), ts.env_state, key, logits)
  return state_rollout


def make_train_step(env, cfg: PPOConfig, networks: PPONetworks | None = None,
                    axis_name: str | None = None,
                    donate: bool = False) -> Callable:
  """train_step(TrainState) -> (TrainState, metrics): one jitted iteration.

  Rollout with the current normaliser and sampler -> values, GAE and
  num_epochs of minibatch SGD, all with the rollout's normaliser (so the
  first minibatch's ratio is exactly 1) -> the normaliser updated with the
  rollout's observations, for the next rollout -> sampler update with the
  pre-update values (mode 'value') or episode outcomes (mode 'success') ->
  a flat dict of () metrics. `networks`
  (default: `make_ppo_networks(..., cfg)`) lets sweeps pass networks with a
  traced log-std (`egokin.train.sweep`).

  With `axis_name` (data parallel, `egokin.train.parallel`) the step is one
  device's share, mapped over that axis: `ts` holds this device's
  cfg.num_envs envs; the rollout / shuffle keys are folded with the device
  index; the normaliser is updated with every device's observations, the
  sampler with every device's slots and scores, each minibatch's
  advantages standardised over every device's minibatch and the SGD step's
  gradients `pmean`ed (`make_update`); logged episode statistics and
  rollout means are over all devices' envs.

  With `donate` the jitted step donates its TrainState (as Brax's PPO
  donates its training and env states): XLA may write the new state into
  the old one's buffers, so the env state is not held twice, and the state
  passed in is deleted; call it as `ts, metrics = step(ts)`, the first
  time on `distinct_buffers(ts)`.
  """
  if networks is None:
    networks = make_ppo_networks(env.observation_size, env.action_size, cfg)
  update = make_update(networks, make_optimizer(cfg), cfg, axis_name)
  state_rollout = make_state_rollout(env, cfg, networks)
  use_sampler = _uses_sampler(env, cfg)
  tau, mix = cfg.sampler_temperature, cfg.sampler_uniform_mix

  # Statistics over every device's envs (this device's without axis_name).
  def mean(x):
    m = jnp.mean(x)
    return m if axis_name is None else jax.lax.pmean(m, axis_name)

  def std(x):
    if axis_name is None:
      return jnp.std(x)
    return jnp.sqrt(jnp.maximum(mean(x ** 2) - mean(x) ** 2, 0.0))

  def gather(x, axis):  # envs axis `axis`, devices in order
    return (x if axis_name is None
            else jax.lax.all_gather(x, axis_name, axis=axis, tiled=True))

  def update_norm(stats, obs):
    if axis_name is None:
      return update_normalizer(stats, obs)
    return update_normalizer_across(stats, obs, axis_name)

  def train_step(ts: TrainState):
    key, k_roll, k_update = jax.random.split(ts.key, 3)
    if axis_name is not None:
      idx = jax.lax.axis_index(axis_name)
      k_roll = jax.random.fold_in(k_roll, idx)
      k_update = jax.random.fold_in(k_update, idx)
    env_state, traj = state_rollout(ts, k_roll)
    # The update sees the observations as the rollout's policy saw them
    # (its normaliser), so the first minibatch's ratio is exactly 1; the
    # statistics updated with this rollout serve the next one. (Normalising
    # with the new statistics instead, as Brax does, moved the mean action
    # of a fixed sigma = 0.1 policy by several sigma over 75 dimensions:
    # 94% of the samples clipped from the first iteration, docs/UHC.md.)
    behaviour = ts.normaliser
    normaliser = (update_norm(ts.normaliser, traj.obs)
                  if cfg.normalize_observations else ts.normaliser)
    values = networks.value(ts.params,
                            normalize_obs(cfg, behaviour, traj.obs))
    bootstrap = networks.value(ts.params,
                               normalize_obs(cfg, behaviour, env_state.obs))
    vs, adv = compute_gae(traj.reward, values, bootstrap, traj.done,
                          traj.truncation, cfg.gamma, cfg.lam)
    batch = PPOBatch(obs=traj.obs, action=traj.action,
                     old_log_prob=traj.log_prob, old_value=values, target=vs,
                     advantage=adv, mask=1.0 - traj.truncation)
    params, opt_state, metrics = update(
        ts.params, ts.opt_state, jax.tree.map(_flatten, batch), behaviour,
        k_update)

    sampler = ts.sampler
    if use_sampler:
      if cfg.sampler_mode == "value":
        scores, mask = values, traj.first
      else:
        scores, mask = traj.truncation, traj.done
      sampler = sampling.update_sampler(
          sampler, gather(traj.start_slot, 1), gather(scores, 1),
          gather(mask, 1), cfg.sampler_decay)
      metrics.update(sampling.sampler_summary(sampler, tau, mix))

    ep_ret, ep_len, ep_metrics = compute_episode_stats(
        traj.reward, traj.done, traj.truncation, ts.episode_return,
        ts.episode_length)
    if axis_name is not None:  # the episodes of every device
      _, _, ep_metrics = compute_episode_stats(
          gather(traj.reward, 1), gather(traj.done, 1),
          gather(traj.truncation, 1), gather(ts.episode_return, 0),
          gather(ts.episode_length, 0))
    metrics.update(ep_metrics)
    metrics.update({f"env/{k}": mean(v) for k, v in traj.metrics.items()})
    metrics.update({
        "rollout/reward": mean(traj.reward),
        "rollout/value": mean(values),
        "rollout/advantage_std": std(adv),
        "rollout/truncated_frac": mean(traj.truncation),
        "policy/entropy": networks.entropy(),
        "policy/action_abs": mean(jnp.abs(traj.action)),
        "normalizer/count": normaliser.count,
    })
    new = TrainState(params=params, opt_state=opt_state,
                     normaliser=normaliser, sampler=sampler,
                     env_state=env_state, key=key,
                     iteration=ts.iteration + 1, episode_return=ep_ret,
                     episode_length=ep_len)
    return new, metrics

  return jax.jit(train_step, donate_argnums=(0,) if donate else ())


def make_train(env, cfg: PPOConfig, num_iterations: int) -> Callable:
  """PureJaxRL-style whole run: train(key) -> (TrainState, metrics stacked
  over iterations). One function, so `jax.jit(jax.vmap(train))(keys)` trains
  several seeds at once."""
  train_step = make_train_step(env, cfg)

  def train(key):
    ts = make_train_state(key, env, cfg)
    return jax.lax.scan(lambda s, _: train_step(s), ts, None,
                        length=num_iterations)

  return train


def make_eval(env, cfg: PPOConfig) -> Callable:
  """evaluate(params, normaliser, key) -> metrics of a deterministic (mean
  action) run of cfg.eval_steps steps over cfg.eval_envs freshly reset envs
  with uniform starts. Jitted. A batched env is evaluated as
  `env.with_num_envs(cfg.eval_envs)`."""
  if is_batched(env) and int(env.num_envs) != cfg.eval_envs:
    env = env.with_num_envs(cfg.eval_envs)
  networks = make_ppo_networks(env.observation_size, env.action_size, cfg)
  rollout = make_rollout(env, make_policy_apply(networks, cfg, True),
                         cfg.eval_steps)

  def evaluate(params, normaliser, key):
    k_reset, k_roll = jax.random.split(key)
    state = reset_batch(env, jax.random.split(k_reset, cfg.eval_envs))
    _, traj = rollout((params, normaliser), state, k_roll)
    zeros = jnp.zeros((cfg.eval_envs,))
    _, _, stats = compute_episode_stats(traj.reward, traj.done,
                                        traj.truncation, zeros, zeros)
    out = {"eval/" + k.split("/", 1)[1]: v for k, v in stats.items()}
    out["eval/reward"] = jnp.mean(traj.reward)
    return out

  return jax.jit(evaluate)
