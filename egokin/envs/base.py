"""The env contract every egokin env implements, and the `State` it returns.

An env is a pure `reset(key) -> State` / `step(State, action) -> State` pair
over one `State` pytree, written for ONE env (batch with `jax.vmap`), as in
MuJoCo Playground. The trainer (`egokin.train`) relies on these rules:

* `step` auto-resets: when the step ends the episode (`done == 1`), the
  returned state's `data` / `obs` / `info['steps']` / `info['start_slot']` are
  the NEW episode's first, while `reward`, `done`, `info['truncation']` and
  `metrics` describe the step that just ended.
* `done` is 1.0 for any end (failure or time limit); `info['truncation']` is
  1.0 only for a time-limit / end-of-clip end. Termination (no bootstrap) is
  `done * (1 - truncation)`.
* `info['steps']` counts policy steps in the current episode: 0 right after a
  (re)set. The trainer reads `steps == 0` as "this obs starts an episode".
* `metrics` maps names (e.g. `reward/<term>`) to () arrays; the trainer logs
  the rollout mean of each as `env/<name>`.
* The pytree structure (keys, shapes, dtypes) of a state never changes:
  `reset`, `step` and `load_state` return the same structure.
* Randomness the env needs after `reset` (auto-reset, noise) lives in the
  state (e.g. `info['rng']`), so `step` is a pure function of its inputs.

Optional parts, detected with `hasattr`:

* Adaptive start sampling: an int attribute `num_starts` (number of start
  slots: clip / start-frame pairs), `reset(key, sample_logits=None)` and
  `step(state, action, sample_logits=None)` take an optional (num_starts,)
  array of logits over slots used whenever an episode start is drawn (None =
  the env's own default, e.g. uniform), and `info['start_slot']` () int32 is
  the slot of the current episode.
* Compact exact checkpoints: `save_state(state) -> pytree` keeps what `step`
  and the trainer read (for MJX: qpos, qvel, qacc_warmstart, act, ctrl, time,
  plus info, and obs unless it can be recomputed from them);
  `load_state(saved) -> State` rebuilds a state that steps
  exactly like the saved one. Both are written for one env; the trainer vmaps
  them.
* Batched envs (e.g. `egokin.envs.grouped.GroupedImitationEnv`): an env with
  `batched = True` is written for the WHOLE batch instead of one env and the
  trainer calls it without vmap: an int attribute `num_envs`, `reset(keys
  (num_envs, 2), sample_logits=None) -> State` and `step(state, actions
  (num_envs, action_size), sample_logits=None) -> State`, whose obs / reward
  / done / metrics / info leaves have the leading axis num_envs (`data` may
  be any pytree, e.g. a tuple of sub-batches); `save_state` / `load_state`,
  if present, take and return the whole batch too; `with_num_envs(n)` gives
  the same env over n envs (for evaluation with `eval_envs`). All the rules
  above hold per env (row).
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class State:
  """One env's state. Every leaf is an array; batch dims come from vmap."""

  data: Any  # simulator state pytree (mjx.Data for MJX envs)
  obs: jnp.ndarray  # (obs_size,) raw, un-normalised observation
  reward: jnp.ndarray  # () reward of the step that produced this state
  done: jnp.ndarray  # () 1.0 if that step ended the episode
  metrics: dict[str, jnp.ndarray] = struct.field(default_factory=dict)
  # 'truncation' () float, 'steps' () int32, optionally 'start_slot', 'rng'.
  info: dict[str, Any] = struct.field(default_factory=dict)


@runtime_checkable
class Env(Protocol):
  """What `egokin.train` needs from an env (see the module docstring)."""

  observation_size: int
  action_size: int

  def reset(self, key: jax.Array) -> State:
    ...

  def step(self, state: State, action: jnp.ndarray) -> State:
    ...


def supports_sampling(env: Any) -> bool:
  """True if `env` takes `sample_logits` and reports `info['start_slot']`."""
  return int(getattr(env, "num_starts", 0) or 0) > 0


def is_batched(env: Any) -> bool:
  """True if `env` takes and returns whole batches (no vmap by the trainer)."""
  return bool(getattr(env, "batched", False))


def supports_save_state(env: Any) -> bool:
  """True if `env` has the compact `save_state` / `load_state` pair."""
  return hasattr(env, "save_state") and hasattr(env, "load_state")
