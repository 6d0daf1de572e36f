"""An egokin env seen as a `brax.envs.base.Env`, for Brax's own trainers.

`BraxAdapter(env)` wraps one egokin env (e.g. `ImitationEnv`) without
changing it. Its Brax `State` carries the simulator state as
`pipeline_state`, the raw observation, reward, done and metrics, and the
egokin env's own `info` under one key, `info['egokin']`, so that Brax's
wrappers (which write `info['steps']`, `info['truncation']`, ...) never
collide with it. Other `info` keys are passed through untouched, as Brax's
own envs do with `state.replace`.

Episode ends. The egokin env auto-resets inside `step` (see
`egokin.envs.base`), so:

* `wrap_for_training` (pass it as `ppo.train(wrap_env_fn=...)`) is the
  matching Brax wrapper: vmap, then `EgokinEpisodeWrapper`, which copies the
  egokin env's own `truncation` into `info['truncation']` and keeps the
  `episode_metrics` / `episode_done` that `ppo.train` reads. There is no
  Brax time limit and no `AutoResetWrapper`: the egokin env's
  `max_episode_steps` and clip ends end episodes, as in egokin's trainer.
* Under Brax's default `envs.training.wrap` (Episode + AutoReset wrappers)
  the adapter is harmless too: when `info` holds AutoResetWrapper's
  `first_pipeline_state` / `first_obs`, `step` overwrites them with the
  state it returns, so the wrapper's reset is a no-op and the egokin env's
  own reset (new clip, consistent `info['egokin']`) stands. Brax's time
  limit then only restarts Brax's step counter; egokin's truncations reach
  Brax's loss as terminations (Brax's `truncation` is its own time limit).

Optional egokin features are not exposed: starts are drawn uniformly
(`sample_logits=None`).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from brax.envs import base as brax_base
from brax.envs.wrappers import training as brax_training

from egokin.envs.base import State

_AUTO_RESET_KEYS = ("first_pipeline_state", "first_obs")


class BraxAdapter(brax_base.Env):
  """An egokin env (`reset(key)` / `step(state, action)`) as a Brax Env."""

  def __init__(self, env: Any, backend: str = "mjx"):
    self.env = env
    self._backend = backend

  @property
  def observation_size(self) -> int:
    return int(self.env.observation_size)

  @property
  def action_size(self) -> int:
    return int(self.env.action_size)

  @property
  def backend(self) -> str:
    return self._backend

  def to_egokin(self, state: brax_base.State) -> State:
    """The egokin `State` inside a Brax state (one env)."""
    return State(data=state.pipeline_state, obs=state.obs,
                 reward=state.reward, done=state.done, metrics=state.metrics,
                 info=state.info["egokin"])

  def _to_brax(self, s: State, info: dict) -> brax_base.State:
    info = dict(info, egokin=s.info)
    for k in _AUTO_RESET_KEYS:  # make Brax's AutoResetWrapper a no-op
      if k in info:
        info[k] = s.data if k == "first_pipeline_state" else s.obs
    return brax_base.State(pipeline_state=s.data, obs=s.obs, reward=s.reward,
                           done=s.done, metrics=dict(s.metrics), info=info)

  def reset(self, rng: jax.Array) -> brax_base.State:
    return self._to_brax(self.env.reset(rng), {})

  def step(self, state: brax_base.State,
           action: jax.Array) -> brax_base.State:
    s = self.env.step(self.to_egokin(state), action)
    return self._to_brax(s, state.info)


class EgokinEpisodeWrapper(brax_base.Wrapper):
  """Brax's episode bookkeeping for a batched, self-resetting egokin env.

  Sets `info['truncation']` from the egokin env's own truncation flag and
  keeps `info['episode_done']` and `info['episode_metrics']` (running sums of
  reward, length and each metric, restarted after an episode end) as
  `brax.envs.wrappers.training.EpisodeWrapper` does, without a time limit
  of its own and without resetting anything (the env resets itself).
  """

  def reset(self, rng: jax.Array) -> brax_base.State:
    state = self.env.reset(rng)
    zeros = jnp.zeros(rng.shape[:-1])
    episode_metrics = {"sum_reward": zeros, "length": zeros}
    episode_metrics.update({k: zeros for k in state.metrics})
    info = dict(state.info, truncation=zeros, episode_done=zeros,
                episode_metrics=episode_metrics)
    return state.replace(info=info)

  def step(self, state: brax_base.State,
           action: jax.Array) -> brax_base.State:
    nstate = self.env.step(state, action)
    keep = 1.0 - state.info["episode_done"]
    old = state.info["episode_metrics"]
    episode_metrics = {
        "sum_reward": old["sum_reward"] * keep + nstate.reward,
        "length": old["length"] * keep + 1.0,
    }
    episode_metrics.update({k: old[k] * keep + v
                            for k, v in nstate.metrics.items()})
    info = dict(nstate.info,
                truncation=nstate.info["egokin"]["truncation"],
                episode_done=nstate.done, episode_metrics=episode_metrics)
    return nstate.replace(info=info)


def wrap_for_training(env: brax_base.Env, episode_length: int = 1000,
                      action_repeat: int = 1,
                      randomization_fn=None) -> brax_base.Wrapper:
  """`ppo.train(wrap_env_fn=...)` for a `BraxAdapter`: vmap + episode info.

  `episode_length` is unused (the egokin env has its own time limit); only
  `action_repeat=1` and no domain randomisation are supported.
  """
  del episode_length
  if action_repeat != 1:
    raise ValueError("wrap_for_training: action_repeat must be 1 (an egokin "
                     "policy step already holds n_substeps physics steps)")
  if randomization_fn is not None:
    raise ValueError("wrap_for_training: domain randomisation is not "
                     "supported")
  return EgokinEpisodeWrapper(brax_training.VmapWrapper(env))
