"""End-to-end PPO throughput on the UHC imitation env: egokin's trainer and
Brax's own `ppo.train` on the same env.

A policy step is `n_substeps` (15) physics steps. Throughput counts the
whole PPO iteration (rollout, normaliser, GAE, all epochs of SGD): policy
steps/s = num_envs * unroll_length * iterations / time. Every result is a
flat dict so that `egokin bench uhc --json` can record it.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from egokin.bench import profile, timing
from egokin.envs.imitation import ImitationConfig, ImitationEnv
from egokin.motion import synthesize_library
from egokin.train.config import PPOConfig

BRAX_EPOCHS = 3  # Brax training epochs per measurement; the last is timed

# Kinds that need no object: a humanoid-only scene still tracks them well.
DEFAULT_KINDS = ("walk", "run", "crouch", "step")


def device_memory_gib() -> float | None:
  """Peak device memory in use since the process started (GiB), or None
  where the backend does not report it (CPU)."""
  try:
    stats = jax.devices()[0].memory_stats()
    return stats["peak_bytes_in_use"] / 2**30 if stats else None
  except Exception:  # backends without memory_stats
    return None


def make_env(objects=(), clips: int = 8, seed: int = 0, kinds=DEFAULT_KINDS,
             min_seconds: float = 4.0, max_seconds: float = 8.0,
             config: ImitationConfig | None = None, grouped: bool = False,
             num_envs: int | None = None):
  """An ImitationEnv on a small synthetic library (objects: scene objects).

  With `grouped`, a `GroupedImitationEnv` over `num_envs` envs instead (one
  MJX model per object group, as `env.grouped` in a run config); its clips
  then need kinds with objects (sit, push, step, avoid) to fill the groups.
  """
  lib = synthesize_library(clips, seed, kinds=tuple(kinds),
                           min_seconds=min_seconds, max_seconds=max_seconds)
  cfg = dataclasses.replace(config or ImitationConfig(),
                            objects=tuple(objects))
  if grouped:
    from egokin.envs.grouped import GroupedImitationEnv
    if num_envs is None:
      raise ValueError("make_env(grouped=True) needs num_envs")
    return GroupedImitationEnv(lib, cfg, num_envs=num_envs)
  return ImitationEnv(lib, cfg)


def _rates(env, samples: int, seconds: float) -> dict:
  n_sub = env.cfg.physics.n_substeps
  return {"policy_steps_per_s": samples / seconds,
          "physics_steps_per_s": samples * n_sub / seconds}


def rollout_seconds(env, cfg: PPOConfig, ts, repeats: int = 3) -> float:
  """Median seconds of one iteration's rollout alone on `ts`
  (`ppo.make_state_rollout`, the trainer's own, jitted by itself, its whole
  Transition returned as the update would consume it); one untimed
  warm-up call after compiling."""
  from egokin.train.ppo import make_state_rollout
  state_rollout = make_state_rollout(env, cfg)
  compiled = jax.jit(lambda ts: state_rollout(ts, ts.key)).lower(ts).compile()
  return timing.median_seconds(compiled, (ts,), repeats)


def brax_training_env(env, default_wrap: bool = False):
  """`BraxAdapter(env)` wrapped as `bench_brax`'s `ppo.train` wraps it:
  `brax_adapter.wrap_for_training`, or with `default_wrap` Brax's default
  `envs.training.wrap` with episode_length = the env's max_episode_steps."""
  from brax import envs as brax_envs
  from egokin.envs import brax_adapter
  adapter = brax_adapter.BraxAdapter(env)
  if default_wrap:
    return brax_envs.training.wrap(
        adapter, episode_length=env.cfg.max_episode_steps)
  return brax_adapter.wrap_for_training(adapter)


def brax_rollout_seconds(env, cfg: PPOConfig, repeats: int = 3,
                         seed: int = 0, default_wrap: bool = False,
                         advance: int = 0, init: str = "egokin") -> float:
  """Median seconds of Brax's own training rollout alone: one
  `acting.generate_unroll` of `cfg.unroll_length` steps at `cfg.num_envs`
  envs on `brax_training_env(env, default_wrap)`, with the policy of
  `brax_train_kwargs(cfg)`'s networks at initial weights and the extra
  fields Brax's PPO collects, jitted by itself (the counterpart of
  `rollout_seconds`). The timed state is the reset one advanced by
  `advance` unrolls of that policy (as `rollout_seconds` times the state
  egokin's trainer reached, mid-episode, not a fresh reset); one untimed
  warm-up call after compiling."""
  from brax.training import acting
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.ppo import networks as ppo_networks
  wrapped = brax_training_env(env, default_wrap)
  nets = brax_train_kwargs(cfg, 1, init=init)["network_factory"](
      env.observation_size, env.action_size,
      preprocess_observations_fn=running_statistics.normalize)
  k_pol, k_val, k_env, k_roll = jax.random.split(jax.random.PRNGKey(seed), 4)
  params = (running_statistics.init_state(
      specs.Array((env.observation_size,), jnp.dtype("float32"))),
            nets.policy_network.init(k_pol), nets.value_network.init(k_val))
  policy = ppo_networks.make_inference_fn(nets)(params)
  state = jax.jit(wrapped.reset)(jax.random.split(k_env, cfg.num_envs))

  def run(state, key):
    return acting.generate_unroll(
        wrapped, state, policy, key, cfg.unroll_length,
        extra_fields=("truncation", "episode_metrics", "episode_done"))

  compiled = jax.jit(run).lower(state, k_roll).compile()
  for k in jax.random.split(jax.random.fold_in(k_roll, 1), advance):
    state, _ = compiled(state, k)
  return timing.median_seconds(compiled, (state, k_roll), repeats)


def brax_timed_from(iterations: int) -> int:
  """The first PPO iteration (1-based) of Brax's timed epoch (`bench_brax`:
  the last of BRAX_EPOCHS epochs of `iterations` training steps each)."""
  return (BRAX_EPOCHS - 1) * iterations + 1


def aligned_warmup(iterations: int, scan: bool = False) -> int:
  """egokin's untimed calls before its timed ones such that its timed
  iterations are the ones Brax times (`brax_timed_from`): one call an
  iteration, or with `scan` one call of `iterations`. The cost of an
  iteration follows the states training has reached (on MuJoCo Warp the
  solver stops when it converges), so both trainers are timed at the same
  point of their runs."""
  before = brax_timed_from(iterations) - 1  # iterations Brax runs first
  return before // iterations if scan else before


def bench_egokin(env: ImitationEnv, cfg: PPOConfig, iterations: int = 3,
                 warmup: int | None = None, seed: int = 0,
                 donate: bool = False, split: bool = False, scan: bool = False,
                 profile_dir: str | None = None) -> dict:
  """egokin's trainer: `make_train_state` + `make_train_step` (one jitted
  PPO iteration) at `cfg.num_envs` envs.

  compile_s is `lower().compile()` of the iteration (the train state's own
  jitted construction is timed apart as init_s); `warmup` calls run
  untimed (default `aligned_warmup`: as many iterations as Brax's row runs
  before its timed epoch), then `iterations` are timed one by one (each
  blocked on; `iteration_times`) and the median gives the rates;
  `timed_from` is the first timed iteration (1-based). `donate`: the
  iteration donates its TrainState (`make_train_step(..., donate=True)`, as
  Brax's epoch donates its states).
  `split`: also `rollout_s` (`rollout_seconds`, the rollout compiled alone)
  and `rest_s` = iteration_s - rollout_s (GAE, the SGD epochs, the
  normaliser / sampler updates and the metrics). `scan`: the `iterations`
  run as one compiled `lax.scan` of the iteration, timed as a whole (as
  Brax times its training epoch), instead of one call each. `profile_dir`:
  one more call after the timed ones runs under `jax.profiler`
  (`bench.profile.trace` into that folder), summarised in the row's
  `profile` (`bench.profile.summarize`).
  """
  from egokin.train.ppo import (distinct_buffers, make_train_state,
                                make_train_step)
  t0 = time.perf_counter()
  ts = jax.jit(lambda k: make_train_state(k, env, cfg))(
      jax.random.PRNGKey(seed))
  jax.block_until_ready(ts)
  init_s = time.perf_counter() - t0
  train_step = make_train_step(env, cfg, donate=donate)
  if scan:
    one = train_step

    def epoch(ts):
      ts, metrics = jax.lax.scan(lambda t, _: one(t), ts, None,
                                 length=iterations)
      return ts, jax.tree.map(lambda m: m[-1], metrics)
    train_step = jax.jit(epoch, donate_argnums=(0,) if donate else ())
  if donate:
    ts = distinct_buffers(ts)
  if warmup is None:
    warmup = aligned_warmup(iterations, scan)
  t0 = time.perf_counter()
  compiled = train_step.lower(ts).compile()
  compile_s = time.perf_counter() - t0
  for _ in range(warmup):
    ts, metrics = compiled(ts)
  jax.block_until_ready(ts)
  times = []
  for _ in range(1 if scan else iterations):
    t0 = time.perf_counter()
    ts, metrics = compiled(ts)
    jax.block_until_ready((ts, metrics))
    times.append(time.perf_counter() - t0)
  dt = float(np.median(times)) / (iterations if scan else 1)
  reward = float(metrics["rollout/reward"])
  parts = {}
  if profile_dir:
    with profile.trace(profile_dir):
      ts, _ = compiled(ts)
      jax.block_until_ready(ts)
    parts["profile"] = profile.summarize(profile_dir)
  if split:
    roll = rollout_seconds(env, cfg, ts, repeats=iterations)
    parts.update(rollout_s=roll, rest_s=dt - roll)
  return {"trainer": "egokin", "envs": cfg.num_envs,
          "unroll_length": cfg.unroll_length, "iterations": iterations,
          **_rates(env, cfg.batch_size, dt), "iteration_s": dt,
          "compile_s": compile_s, "init_s": init_s,
          "device_mem_gib": device_memory_gib(),
          "rollout_reward": reward if math.isfinite(reward) else None,
          "iteration_times": [float(t) for t in times],
          "timed_from": warmup * (iterations if scan else 1) + 1,
          **parts, "donate": donate, "scan": scan, "ppo": cfg.to_dict()}


BRAX_INITS = ("egokin", "brax")


def brax_train_kwargs(cfg: PPOConfig, iterations: int,
                      epochs: int = BRAX_EPOCHS, init: str = "egokin") -> dict:
  """Brax `ppo.train` settings matching `cfg`, for `iterations` PPO
  iterations per training epoch, `epochs` epochs (the first compiles).

  One Brax training step = one egokin iteration: batch_size =
  num_envs / num_minibatches sequences of unroll_length steps per minibatch,
  so a minibatch holds num_envs * unroll_length / num_minibatches samples,
  as egokin's; num_updates_per_batch = num_epochs. Networks: the same hidden
  sizes and activation, a plain Normal policy (no tanh) with a learned log
  std starting at exp(log_std) (egokin's is fixed). One Adam rate
  (policy_lr; egokin has one per network); no entropy term (egokin has
  none). Differences in the maths, not in the work per step.

  `init`: "egokin" (default) initialises Brax's networks as egokin's
  (`policies.networks.MLP`): orthogonal hidden layers of gain sqrt(2) and
  a policy mean layer of gain 0.01, so at its first iterations (or with
  the learning rates 0) Brax's policy moves the humanoid as egokin's does
  and their rollouts visit like states; "brax": Brax's own default (LeCun
  uniform), as the rows before 2026-12-25 ran. (Brax gives the value
  network's last layer its hidden layers' init; egokin's has gain 1.)
  """
  from brax.training.agents.ppo import networks as ppo_networks
  from flax import linen
  if cfg.num_envs % cfg.num_minibatches:
    raise ValueError(f"Brax needs num_envs ({cfg.num_envs}) divisible by "
                     f"num_minibatches ({cfg.num_minibatches})")
  activation = {"tanh": linen.tanh, "relu": linen.relu, "silu": linen.silu,
                "elu": linen.elu}[cfg.activation]
  if init not in BRAX_INITS:
    raise ValueError(f"Brax network init {init!r}: expected one of "
                     f"{BRAX_INITS}")
  inits = {}
  if init == "egokin":
    ortho = jax.nn.initializers.orthogonal
    hidden = {"scale": float(np.sqrt(2.0))}
    inits = dict(policy_network_kernel_init_fn=ortho,
                 policy_network_kernel_init_kwargs=hidden,
                 mean_kernel_init_fn=ortho,
                 mean_kernel_init_kwargs={"scale": 0.01},
                 value_network_kernel_init_fn=ortho,
                 value_network_kernel_init_kwargs=hidden)
  network_factory = functools.partial(
      ppo_networks.make_ppo_networks,
      policy_hidden_layer_sizes=tuple(cfg.policy_hidden_sizes),
      value_hidden_layer_sizes=tuple(cfg.value_hidden_sizes),
      activation=activation, distribution_type="normal",
      noise_std_type="log", init_noise_std=float(np.exp(cfg.log_std)),
      **inits)
  steps_per_iteration = cfg.num_envs * cfg.unroll_length
  return dict(
      num_timesteps=epochs * iterations * steps_per_iteration,
      num_evals=epochs + 1,  # progress_fn after each training epoch
      run_evals=False, num_eval_envs=1, num_envs=cfg.num_envs,
      unroll_length=cfg.unroll_length,
      batch_size=cfg.num_envs // cfg.num_minibatches,
      num_minibatches=cfg.num_minibatches,
      num_updates_per_batch=cfg.num_epochs, learning_rate=cfg.policy_lr,
      entropy_cost=0.0, discounting=cfg.gamma, gae_lambda=cfg.lam,
      clipping_epsilon=cfg.clip_eps, max_grad_norm=cfg.max_grad_norm,
      normalize_observations=cfg.normalize_observations,
      vf_loss_coefficient=cfg.value_loss_coef,
      normalize_advantage=cfg.normalize_advantages,
      network_factory=network_factory, seed=cfg.seed,
      # ppo.train refuses None even where wrap_env_fn ignores it.
      episode_length=1000)


def _device_put_replicated(x, devices):
  """jax.device_put_replicated (removed in jax 0.10) from public APIs.

  The mesh axis is named as Brax's pmap axis ('i'), so the arrays carry the
  sharding that the pmapped training epoch returns: its second call then
  reuses the first call's compilation (with another name it compiled again).
  """
  mesh = jax.sharding.Mesh(np.array(devices), ("i",))
  sharding = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("i"))
  return jax.tree.map(lambda a: jax.device_put(
      jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x)


@contextlib.contextmanager
def brax_jax_compat():
  """Brax 0.14's ppo.train calls `jax.device_put_replicated`, which jax 0.10
  removed: provide it for the duration of the `with` block only."""
  try:
    jax.device_put_replicated  # noqa: B018
    present = True
  except AttributeError:
    present = False
  if present:
    yield
    return
  jax.device_put_replicated = _device_put_replicated
  try:
    yield
  finally:
    del jax.device_put_replicated


def bench_brax(env: ImitationEnv, cfg: PPOConfig, iterations: int = 3,
               default_wrap: bool = False, split: bool = False,
               profile_dir: str | None = None,
               init: str = "egokin") -> dict:
  """Brax's own `ppo.train` on `BraxAdapter(env)` with matching settings.

  Timing: `brax_train_kwargs` makes ppo.train run BRAX_EPOCHS (3) training
  epochs of `iterations` training steps each (num_evals=4,
  run_evals=False), each epoch one pmapped `lax.scan` timed by Brax itself
  (`training_epoch_with_timing`, blocked on its metrics; reported through
  progress_fn as `training/sps` and `training/walltime`). The first epoch
  compiles; the last is the steady state: its `training/sps` (env steps per
  second, = policy steps/s, the update included) gives the rates.
  compile_s is the time of the epochs before the last beyond their steady
  cost (so it also counts a recompilation, should the second epoch
  compile again); epoch_s lists every epoch's time. total_s is the whole
  `ppo.train` call (setup, reset, all epochs). With `default_wrap` the
  adapter runs under Brax's default Episode + AutoReset wrappers
  (episode_length = the env's max_episode_steps) instead of
  `brax_adapter.wrap_for_training`. `split`: also `rollout_s`
  (`brax_rollout_seconds`: Brax's rollout compiled alone, under the same
  wrappers, from a state advanced as far as the timed epochs') and `rest_s` =
  iteration_s - rollout_s, as egokin's row has them. `profile_dir`: one
  more epoch after the timed ones runs under `jax.profiler` (traced from
  the progress report before it to the end of `ppo.train`), summarised in
  the row's `profile` as egokin's; the rates are of the epochs before it.
  `timed_from`: the first timed iteration (`brax_timed_from`). `init`:
  how Brax's networks start (`brax_train_kwargs`), recorded as
  `brax_init`.
  """
  from brax.training.agents.ppo import train as ppo_train
  from egokin.envs import brax_adapter
  epochs = BRAX_EPOCHS + (1 if profile_dir else 0)
  kwargs = brax_train_kwargs(cfg, iterations, epochs, init=init)
  if default_wrap:
    kwargs["episode_length"] = env.cfg.max_episode_steps
  else:
    kwargs["wrap_env_fn"] = brax_adapter.wrap_for_training
  reports = []

  def progress(step, metrics):
    reports.append((int(step), {k: float(v) for k, v in metrics.items()
                                if k.startswith("training/")}))
    if profile_dir and len(reports) == BRAX_EPOCHS:
      profile.start(profile_dir)

  t0 = time.perf_counter()
  try:
    with brax_jax_compat():
      ppo_train.train(environment=brax_adapter.BraxAdapter(env),
                      progress_fn=progress, **kwargs)
  finally:
    if profile_dir and len(reports) >= BRAX_EPOCHS:
      profile.stop()
  total_s = time.perf_counter() - t0
  if len(reports) != epochs:
    raise RuntimeError(f"expected {epochs} Brax progress reports, got "
                       f"{reports}")
  traced = reports[BRAX_EPOCHS:]
  reports = reports[:BRAX_EPOCHS]
  walltimes = [m["training/walltime"] for _, m in reports]
  epoch_s = list(np.diff([0.0] + walltimes))
  steady = epoch_s[-1]
  sps = reports[-1][1]["training/sps"]
  n_sub = env.cfg.physics.n_substeps
  parts = {}
  if traced:
    parts["profile"] = {**profile.summarize(profile_dir),
                        "epoch_s": traced[0][1]["training/walltime"]
                        - walltimes[-1]}
  if split:
    # From the state Brax's training would have reached by now.
    roll = brax_rollout_seconds(env, cfg, repeats=iterations,
                                default_wrap=default_wrap,
                                advance=len(reports) * iterations,
                                init=init)
    parts.update(rollout_s=roll, rest_s=steady / iterations - roll)
  return {"trainer": "brax", "envs": cfg.num_envs,
          "unroll_length": cfg.unroll_length, "iterations": iterations,
          "policy_steps_per_s": sps, "physics_steps_per_s": sps * n_sub,
          "iteration_s": steady / iterations,
          "compile_s": max(walltimes[-2] - (BRAX_EPOCHS - 1) * steady, 0.0),
          "epoch_s": [float(t) for t in epoch_s], "total_s": total_s,
          "timed_from": brax_timed_from(iterations),
          "device_mem_gib": device_memory_gib(),
          "wrap": "default" if default_wrap else "egokin",
          "brax_init": init, **parts,
          "ppo": cfg.to_dict(),
          "brax_kwargs": {k: v for k, v in kwargs.items()
                          if isinstance(v, (int, float, str, bool))}}
