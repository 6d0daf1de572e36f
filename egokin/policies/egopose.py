"""EgoPose's policy at test time: the Gaussian policy's mean, its value, and
the fail-safe.

The policy and value are the PPO networks of `egokin.policies.networks`
(MLPs [300, 200], ReLU) over the EgoPose observation (humanoid state + video
context, `egokin.envs.egopose`), normalised by the training run's running
statistics. At test time the action is the mean.

Fail-safe (EgoPose's "value" fail-safe, `failsafe_step`): at every step the
value of the current observation joins a running mean; when the value falls
below `value_ratio` (0.6) times that mean, or the head drops below
`min_head_height` (EgoPose's "naive" fail-safe, 0.3 m), the humanoid has
lost its balance: the simulation is reset to the kinematic estimate of that
frame (PoseReg's prediction, as the authors reset to their state
regressor's), placed at the humanoid's current ground position and heading
(`align_to`, the authors' `align_human_state`), and goes on. Every reset is
counted: a take with a reset fails S_inter (FACTS, Metrics).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from egokin import rotations as rot
from egokin.policies.networks import make_ppo_networks
from egokin.train.normalize import RunningStats, normalize


@dataclasses.dataclass(frozen=True)
class FailSafeConfig:
  """When the test-time fail-safe resets the simulation."""

  enabled: bool = True  # False: never reset
  value_ratio: float = 0.6  # reset when V < ratio x running mean of V
  min_head_height: float = 0.3  # m; reset when the head is lower

  def __post_init__(self):
    if not 0.0 <= self.value_ratio <= 1.0:
      raise ValueError(f"FailSafeConfig.value_ratio must be in [0, 1], got "
                       f"{self.value_ratio}")


class FailSafeState(NamedTuple):
  """Running sum and count of the values seen (the running mean's state)."""

  value_sum: float = 0.0
  count: int = 0


def failsafe_step(state: FailSafeState, value: float, head_height: float,
                  config: FailSafeConfig) -> tuple[FailSafeState, bool]:
  """One step of the fail-safe.

  Args:
    state: the running mean so far.
    value: V of the current observation (rewards are in [0, 1], so values
      are positive).
    head_height: z of the head body (m).
    config: thresholds.

  Returns:
    (new state, reset): the value joins the running mean first (so the
    first step never resets on the value), then reset = value < ratio x
    mean or head_height < min_head_height (always False when disabled).
  """
  state = FailSafeState(state.value_sum + float(value), state.count + 1)
  mean = state.value_sum / state.count
  reset = (float(value) < config.value_ratio * mean
           or float(head_height) < config.min_head_height)
  return state, bool(reset and config.enabled)


def align_to(kin_qpos: np.ndarray, kin_qvel: np.ndarray,
             cur_qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """A kinematic frame placed where the humanoid is now.

  Args:
    kin_qpos, kin_qvel: (76,), (75,) the kinematic estimate of the frame.
    cur_qpos: (76,) the current simulated state.

  Returns:
    (qpos, qvel): the estimate's height, heading-free root orientation,
    joint angles and velocities, with the root moved to the current ground
    position and turned to the current heading (the world-frame root
    linear velocity turned with it; the free joint's angular velocity is in
    the body frame and does not change).
  """
  kq = np.asarray(kin_qpos, np.float32)
  cq = np.asarray(cur_qpos, np.float32)
  dh = float(rot.wrap_angle(rot.get_heading(jnp.asarray(cq[3:7]))
                            - rot.get_heading(jnp.asarray(kq[3:7]))))
  yaw = jnp.array([np.cos(dh / 2), 0.0, 0.0, np.sin(dh / 2)], jnp.float32)
  quat = np.asarray(rot.quat_mul(yaw, jnp.asarray(kq[3:7])))
  qpos = np.concatenate([cq[:2], kq[2:3], quat / np.linalg.norm(quat),
                         kq[7:]])
  qvel = np.array(kin_qvel, np.float32)
  qvel[:3] = np.asarray(rot.quat_rotate(yaw, jnp.asarray(qvel[:3])))
  return qpos, qvel


@dataclasses.dataclass(frozen=True)
class EgoPosePolicy:
  """A trained policy.

  Attributes:
    act: jitted (obs (O,)) -> (69,) mean action.
    value: jitted (obs (O,)) -> () value.
    observation_size: O.
  """

  act: Callable[[jnp.ndarray], jnp.ndarray]
  value: Callable[[jnp.ndarray], jnp.ndarray]
  observation_size: int


def make_policy(params, normaliser: RunningStats, observation_size: int,
                action_size: int, ppo_cfg) -> EgoPosePolicy:
  """The deterministic policy and value of PPO parameters
  {"policy": ..., "value": ...} (as trained by `egokin.train.ppo`)."""
  networks = make_ppo_networks(observation_size, action_size, ppo_cfg)

  def prep(obs):
    obs = jnp.asarray(obs, jnp.float32)
    return (normalize(normaliser, obs, ppo_cfg.obs_clip)
            if ppo_cfg.normalize_observations else obs)

  act = jax.jit(lambda obs: networks.policy_mean(params, prep(obs)))
  value = jax.jit(lambda obs: networks.value(params, prep(obs)))
  return EgoPosePolicy(act, value, observation_size)
