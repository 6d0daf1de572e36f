"""Adaptive start sampling (UHC): favour the start slots the policy fails at.

A start slot is one (clip, start frame) pair of the env (`env.num_starts`
slots; the env reports the slot of the current episode as
`info['start_slot']`). The trainer keeps a `SamplerState` with a per-slot
score EMA, where a HIGHER score means "handled better":

* mode 'value': the score is the value estimate V(s_0) of the episode's first
  observation (the paper: P(j) ~ exp(-V_j / tau));
* mode 'success': the score is 1 for an episode that reached its time limit
  and 0 for one that failed (the recent success rate).

`logits` turns scores into P(j) = mix / N + (1 - mix) * softmax(-s_j / tau),
where s_j is the score divided by its running scale (the EMA of the mean
|score| of the updates) so that tau (0.1-0.2) does not depend on the reward
scale. Slots never seen yet take the lowest seen score, so they are tried.
All functions are pure and jit-safe.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class SamplerState:
  score: jnp.ndarray  # (num_starts,) EMA of the slot's score
  count: jnp.ndarray  # (num_starts,) float32 number of samples seen
  scale: jnp.ndarray  # () EMA of mean |score| of the updates (0 = no data)


def init_sampler(num_starts: int) -> SamplerState:
  return SamplerState(score=jnp.zeros((num_starts,), jnp.float32),
                      count=jnp.zeros((num_starts,), jnp.float32),
                      scale=jnp.zeros((), jnp.float32))


def update_sampler(state: SamplerState, slots: jnp.ndarray,
                   scores: jnp.ndarray, mask: jnp.ndarray | None = None,
                   decay: float = 0.9) -> SamplerState:
  """Merges per-sample scores into the slots' EMAs.

  slots: (...) int slot of each sample; scores: (...) its score (higher =
  better); mask: (...) 1.0 for samples to use. The samples of one slot are
  averaged first; a slot's first data replaces its initial zero score.
  """
  n = state.score.shape[0]
  slots = slots.reshape(-1)
  scores = scores.reshape(-1).astype(jnp.float32)
  w = (jnp.ones_like(scores) if mask is None
       else mask.reshape(-1).astype(jnp.float32))
  cnt = jax.ops.segment_sum(w, slots, num_segments=n)
  total = jax.ops.segment_sum(w * scores, slots, num_segments=n)
  batch_mean = total / jnp.maximum(cnt, 1.0)
  seen_now = cnt > 0
  ema = jnp.where(state.count > 0,
                  decay * state.score + (1 - decay) * batch_mean, batch_mean)
  score = jnp.where(seen_now, ema, state.score)
  n_all = jnp.sum(w)
  abs_mean = jnp.sum(w * jnp.abs(scores)) / jnp.maximum(n_all, 1.0)
  scale = jnp.where(n_all > 0,
                    jnp.where(state.scale > 0,
                              decay * state.scale + (1 - decay) * abs_mean,
                              abs_mean),
                    state.scale)
  return SamplerState(score=score, count=state.count + cnt, scale=scale)


def probs(state: SamplerState, temperature: float,
          uniform_mix: float = 0.5) -> jnp.ndarray:
  """(num_starts,) sampling probabilities; uniform until any data."""
  n = state.score.shape[0]
  seen = state.count > 0
  lowest = jnp.min(jnp.where(seen, state.score, jnp.inf))
  score = jnp.where(seen, state.score, lowest)
  scale = jnp.maximum(state.scale, 1e-6)
  adaptive = jax.nn.softmax(-score / scale / temperature)
  adaptive = jnp.where(jnp.any(seen), adaptive, 1.0 / n)
  return uniform_mix / n + (1.0 - uniform_mix) * adaptive


def logits(state: SamplerState, temperature: float,
           uniform_mix: float = 0.5) -> jnp.ndarray:
  """log P(j) for `jax.random.categorical` in the env's reset."""
  return jnp.log(probs(state, temperature, uniform_mix))


def sampler_summary(state: SamplerState, temperature: float,
                    uniform_mix: float = 0.5, top_k: int = 3) -> dict:
  """Scalars for logging: entropy (nats), its max (log N), the largest
  probability, the fraction of slots seen, and the `top_k` most sampled slots
  with their probabilities."""
  p = probs(state, temperature, uniform_mix)
  n = p.shape[0]
  k = min(top_k, n)
  top_p, top_i = jax.lax.top_k(p, k)
  out = {"sampler/entropy": -jnp.sum(p * jnp.log(p)),
         "sampler/max_entropy": jnp.log(jnp.float32(n)),
         "sampler/max_prob": jnp.max(p),
         "sampler/coverage": jnp.mean((state.count > 0).astype(jnp.float32)),
         "sampler/scale": state.scale}
  for i in range(k):
    out[f"sampler/top{i}_slot"] = top_i[i]
    out[f"sampler/top{i}_prob"] = top_p[i]
  return out
