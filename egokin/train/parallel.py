"""Data-parallel PPO: one run's envs and batches sharded over local devices.

A run with D devices and `cfg.num_envs` = N envs in total gives each device
n = N / D envs. Every device rolls out its n envs, computes GAE on them and
runs the same num_epochs x num_minibatches SGD steps on its own samples; at
every SGD step the gradients (and the loss metrics) are `pmean`ed over the
device axis "data" before the optimiser update, so params and optimiser
state stay identical on all devices. Batch sizes:

  samples per iteration  = N * unroll_length           (as single device)
  per-device samples     = n * unroll_length
  SGD steps per epoch    = cfg.num_minibatches          (as single device)
  per-device minibatch   = n * unroll_length / num_minibatches
  global minibatch       = per-device minibatch * D     = cfg.minibatch_size

Each device shuffles its own samples with its own key (the iteration's key
folded with the device index); everything else that needs all data is
merged across devices: the observation normaliser (psum of counts, sums and
squared deviations, the same statistics as one update with all N envs'
observations), each minibatch's advantage standardisation (the mean and std
of the global minibatch, psum of masked sums), the start sampler
(all-gathered slots / scores) and the logged episode statistics. The step
is `ppo.make_train_step(..., axis_name="data")` of the per-device config.

The TrainState of a data-parallel run is the `ppo.TrainState` of one device
(n envs) STACKED over a leading device axis (D, ...): replicated leaves
(params, opt_state, normaliser, sampler, key, iteration) hold D equal copies,
env_state / episode_* the device's envs. One per-device function
`make_local_train_step` is mapped two ways, which are the same computation:

  make_sharded_train_step(env, cfg, mesh): `shard_map` over D real devices;
  make_reference_train_step(env, cfg, D):  `jax.vmap(..., axis_name="data")`
      over D virtual devices on one device (the unsharded reference).

With D = 1 the run is the single-device run of `ppo.make_train_step` up to
key handling (the rollout / shuffle keys are folded with the device index).
Multi-host: call `init_distributed()` first; `jax.devices()` then lists every
host's devices and the mesh spans them (docs/SCALING.md).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from egokin.train.config import PPOConfig
from egokin.train.ppo import TrainState, make_train_state, make_train_step
from egokin.train.ppo import update_normalizer_across  # noqa: F401 (public)

AXIS = "data"
_PER_ENV = ("env_state", "episode_return", "episode_length")

try:  # jax >= 0.6 exports shard_map at the top level.
  _shard_map = jax.shard_map
except AttributeError:  # pragma: no cover - older jax
  from jax.experimental.shard_map import shard_map as _shard_map


# Multi-host -------------------------------------------------------------------


def init_distributed() -> bool:
  """Calls `jax.distributed.initialize()` when a multi-process launch is
  detected (JAX_COORDINATOR_ADDRESS, or Slurm with several tasks); returns
  whether it did. Without those variables it is a no-op (one process).

  `initialize()` reads JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES /
  JAX_PROCESS_ID, or under Slurm SLURM_STEP_NODELIST, SLURM_NTASKS,
  SLURM_PROCID and SLURM_LOCALID itself. Call it before any other jax call.
  """
  env = os.environ
  multi_slurm = int(env.get("SLURM_NTASKS", "1") or 1) > 1 and (
      "SLURM_STEP_NODELIST" in env or "SLURM_JOB_NODELIST" in env)
  if "JAX_COORDINATOR_ADDRESS" not in env and not multi_slurm:
    return False
  jax.distributed.initialize()
  return True


def make_mesh(devices=None) -> Mesh:
  """A 1-D mesh with axis "data" over `devices` (default: all devices, of
  every process after `init_distributed`)."""
  devices = jax.devices() if devices is None else list(devices)
  return Mesh(np.asarray(devices), (AXIS,))


# Config and state -------------------------------------------------------------


def local_config(cfg: PPOConfig, num_devices: int) -> PPOConfig:
  """The per-device config: num_envs / D envs, the same num_minibatches (so
  the per-device minibatch is cfg.minibatch_size / D)."""
  if cfg.num_envs % num_devices:
    raise ValueError(f"num_envs = {cfg.num_envs} is not divisible by the "
                     f"{num_devices} devices")
  n = cfg.num_envs // num_devices
  if (n * cfg.unroll_length) % cfg.num_minibatches:
    raise ValueError(
        f"per-device batch {n} envs x {cfg.unroll_length} steps is not "
        f"divisible by num_minibatches = {cfg.num_minibatches}")
  return dataclasses.replace(cfg, num_envs=n)


def make_parallel_train_state(key: jax.Array, env, cfg: PPOConfig,
                              num_devices: int) -> TrainState:
  """The run's TrainState stacked over devices: (D, ...) leaves.

  Built from `ppo.make_train_state(key, env, cfg)` with all N envs, whose
  envs are split into D consecutive chunks; other leaves are replicated.
  Pure in `key`.
  """
  local_config(cfg, num_devices)  # validates the split
  ts = make_train_state(key, env, cfg)
  d = num_devices

  def stack(name, x):
    if name in _PER_ENV:
      return x.reshape((d, x.shape[0] // d) + x.shape[1:])
    return jnp.broadcast_to(x, (d,) + x.shape)

  return ts.replace(**{f.name: jax.tree.map(
      lambda x, n=f.name: stack(n, x), getattr(ts, f.name))
      for f in dataclasses.fields(ts)})


def shard_train_state(ts: TrainState, mesh: Mesh) -> TrainState:
  """Places a stacked TrainState with its device axis over the mesh."""
  return jax.device_put(ts, NamedSharding(mesh, P(AXIS)))


def unstack(ts: TrainState) -> TrainState:
  """The single-device view: replicated leaves from device 0, envs of all
  devices concatenated (N, ...). Loadable by the single-device tools."""
  def get(name, x):
    return x.reshape((-1,) + x.shape[2:]) if name in _PER_ENV else x[0]
  return ts.replace(**{f.name: jax.tree.map(
      lambda x, n=f.name: get(n, x), getattr(ts, f.name))
      for f in dataclasses.fields(ts)})


# The per-device iteration -----------------------------------------------------


def make_local_train_step(env, cfg: PPOConfig, num_devices: int,
                          axis_name: str = AXIS) -> Callable:
  """step(TrainState of ONE device, n envs) -> (TrainState, metrics), to be
  mapped over `axis_name` (shard_map or vmap): `ppo.make_train_step` of the
  per-device config with that axis (`update_normalizer_across` merges the
  normaliser). `cfg` is the run's config (num_envs = N total). Metrics are
  the same on every device except `grad_norm_local/*` (the device's own
  gradient norms before the mean)."""
  return make_train_step(env, local_config(cfg, num_devices),
                         axis_name=axis_name)


def make_sharded_train_step(env, cfg: PPOConfig,
                            mesh: Mesh | None = None) -> Callable:
  """Jitted step(stacked TrainState sharded over `mesh`) -> (TrainState,
  metrics (D,) per name): one iteration on every device of the mesh."""
  mesh = make_mesh() if mesh is None else mesh
  local = make_local_train_step(env, cfg, mesh.shape[AXIS])

  def body(ts):
    ts, metrics = local(jax.tree.map(lambda x: x[0], ts))
    return jax.tree.map(lambda x: x[None], (ts, metrics))

  return jax.jit(_shard_map(body, mesh=mesh, in_specs=P(AXIS),
                            out_specs=P(AXIS), check_vma=False))


def make_reference_train_step(env, cfg: PPOConfig,
                              num_devices: int) -> Callable:
  """The same iteration as `make_sharded_train_step` on ONE device: D
  virtual devices as `jax.vmap(..., axis_name="data")`."""
  return jax.jit(jax.vmap(make_local_train_step(env, cfg, num_devices),
                          axis_name=AXIS))


def _first_local(x: jax.Array) -> float:
  """The value on this process's first device (all devices hold the same
  replicated value; on several hosts only local shards are readable)."""
  return float(np.asarray(x.addressable_data(0)).reshape(-1)[0])


def train_parallel(env, cfg: PPOConfig, num_iterations: int,
                   mesh: Mesh | None = None, progress_fn=None
                   ) -> tuple[TrainState, list[tuple[int, dict]]]:
  """A minimal host loop: `num_iterations` sharded iterations from seed
  cfg.seed; progress_fn(iteration, metrics as host floats) after each.
  Returns (stacked TrainState, history). No checkpoints: `unstack` the state
  and save it with `egokin.train.checkpoint` to keep one."""
  mesh = make_mesh() if mesh is None else mesh
  step = make_sharded_train_step(env, cfg, mesh)
  ts = shard_train_state(make_parallel_train_state(
      jax.random.PRNGKey(cfg.seed), env, cfg, mesh.shape[AXIS]), mesh)
  history = []
  for _ in range(num_iterations):
    ts, metrics = step(ts)
    host = {k: _first_local(v) for k, v in metrics.items()
            if not k.startswith("grad_norm_local/")}
    it = int(_first_local(ts.iteration))
    history.append((it, host))
    if progress_fn is not None:
      progress_fn(it, host)
  return ts, history
