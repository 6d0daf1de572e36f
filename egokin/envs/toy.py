"""A tiny pure-jnp env for trainer tests: a 2-D point mass tracks a target.

Each of `num_clips` "clips" is a circular target trajectory (radius, angular
speed and phase differ per clip) of `clip_length` frames. An episode starts at
one of `starts_per_clip` start frames of a clip (a start slot, as in UHC's
clip / start-frame sampling), on the target and at its velocity. It
terminates when the point is more than `fail_distance` from the target (a
"fall") and is truncated at the clip's last frame or after
`max_episode_steps` steps. A zero action drifts off the circle and fails; a
PD controller on the (relative position, relative velocity) part of the
observation tracks every clip to its end.

Reward terms (weights in the dataclass, each logged as `reward/<name>`):
  track  = exp(-track_k * |p - target|^2)
  effort = exp(-effort_k * |a|^2)
reward = (w_track * track + w_effort * effort) / (w_track + w_effort).

The observation is deliberately badly scaled (target terms x10) so that the
trainer's observation normaliser matters.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from egokin.envs.base import State


@struct.dataclass
class PointData:
  pos: jnp.ndarray  # (2,) m
  vel: jnp.ndarray  # (2,) m/s
  frame: jnp.ndarray  # () int32, frame of the target clip
  clip: jnp.ndarray  # () int32


@dataclasses.dataclass(frozen=True)
class PointTracking:
  """Point mass tracking a moving target (hashable: static floats only)."""

  num_clips: int = 4
  starts_per_clip: int = 4
  clip_length: int = 40  # frames
  max_episode_steps: int = 64
  dt: float = 0.1  # s per step
  force_gain: float = 4.0  # m/s^2 per unit action
  damping: float = 0.5  # 1/s
  fail_distance: float = 0.6  # m
  track_k: float = 10.0
  effort_k: float = 0.5
  w_track: float = 0.8
  w_effort: float = 0.2

  observation_size: int = 9
  action_size: int = 2

  @property
  def num_starts(self) -> int:
    return self.num_clips * self.starts_per_clip

  # Target trajectories -------------------------------------------------------

  def target(self, clip: jnp.ndarray, frame: jnp.ndarray):
    """Target position and velocity, each (2,), of `clip` at `frame`."""
    c = clip.astype(jnp.float32)
    radius = 0.5 + 0.25 * c
    omega = 0.6 + 0.35 * c  # rad/s
    phase = 1.3 * c
    ang = omega * frame.astype(jnp.float32) * self.dt + phase
    pos = radius * jnp.stack([jnp.cos(ang), jnp.sin(ang)])
    vel = radius * omega * jnp.stack([-jnp.sin(ang), jnp.cos(ang)])
    return pos, vel

  def slot_start(self, slot: jnp.ndarray):
    """(clip, start frame) of a start slot; starts cover the first half."""
    clip = slot // self.starts_per_clip
    stride = max(self.clip_length // (2 * self.starts_per_clip), 1)
    return clip, (slot % self.starts_per_clip) * stride

  def _obs(self, d: PointData) -> jnp.ndarray:
    tpos, tvel = self.target(d.clip, d.frame)
    phase = d.frame.astype(jnp.float32) / self.clip_length
    return jnp.concatenate([d.pos - tpos, d.vel - tvel, 10.0 * tpos,
                            10.0 * tvel, phase[None]])

  # Env API -------------------------------------------------------------------

  def _first_state(self, rng: jax.Array, sample_logits) -> State:
    rng, k_slot = jax.random.split(rng)
    if sample_logits is None:
      slot = jax.random.randint(k_slot, (), 0, self.num_starts)
    else:
      slot = jax.random.categorical(k_slot, sample_logits)
    slot = slot.astype(jnp.int32)
    clip, frame = self.slot_start(slot)
    pos, vel = self.target(clip, frame)
    d = PointData(pos=pos, vel=vel, frame=frame.astype(jnp.int32),
                  clip=clip.astype(jnp.int32))
    zero = jnp.zeros(())
    info = {"truncation": zero, "steps": jnp.zeros((), jnp.int32),
            "start_slot": slot, "clip": d.clip, "start_frame": d.frame,
            "rng": rng}
    metrics = {"reward/track": zero, "reward/effort": zero,
               "distance": zero}
    return State(data=d, obs=self._obs(d), reward=zero, done=zero,
                 metrics=metrics, info=info)

  def reset(self, key: jax.Array, sample_logits=None) -> State:
    return self._first_state(key, sample_logits)

  def step(self, state: State, action: jnp.ndarray,
           sample_logits=None) -> State:
    d = state.data
    a = jnp.clip(action, -1.0, 1.0)
    vel = d.vel + self.dt * (self.force_gain * a - self.damping * d.vel)
    pos = d.pos + self.dt * vel
    frame = d.frame + 1
    tpos, _ = self.target(d.clip, frame)
    dist2 = jnp.sum((pos - tpos) ** 2)
    track = jnp.exp(-self.track_k * dist2)
    effort = jnp.exp(-self.effort_k * jnp.sum(a ** 2))
    reward = (self.w_track * track + self.w_effort * effort) / (
        self.w_track + self.w_effort)
    steps = state.info["steps"] + 1
    failed = dist2 > self.fail_distance ** 2
    timeout = ((frame >= self.clip_length - 1)
               | (steps >= self.max_episode_steps))
    done = (failed | timeout).astype(jnp.float32)
    truncation = (timeout & ~failed).astype(jnp.float32)

    nd = PointData(pos=pos, vel=vel, frame=frame, clip=d.clip)
    rng, k_reset = jax.random.split(state.info["rng"])
    info = dict(state.info, steps=steps, rng=rng)
    cont = State(data=nd, obs=self._obs(nd), reward=reward, done=done,
                 metrics=state.metrics, info=info)
    first = self._first_state(k_reset, sample_logits)
    first = first.replace(info=dict(first.info, rng=rng))
    new = jax.tree.map(lambda f, c: jnp.where(done > 0, f, c), first, cont)
    metrics = {"reward/track": track, "reward/effort": effort,
               "distance": jnp.sqrt(dist2)}
    info = dict(new.info, truncation=truncation)
    return new.replace(reward=reward, done=done, metrics=metrics, info=info)

  # Compact checkpoints -----------------------------------------------------

  def save_state(self, state: State) -> dict:
    """What `step` and the trainer read: data, obs and info."""
    return {"data": state.data, "obs": state.obs, "info": state.info}

  def load_state(self, saved: dict) -> State:
    zero = jnp.zeros(())
    metrics = {"reward/track": zero, "reward/effort": zero, "distance": zero}
    return State(data=saved["data"], obs=saved["obs"], reward=zero,
                 done=zero, metrics=metrics, info=dict(saved["info"]))
