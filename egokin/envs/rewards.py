"""UHC imitation reward terms: pure functions of one env's sim and target.

Each term is exp(-k * d) of a squared distance d; the reward is the
weight-normalised sum (FACTS: sum w * exp(-k d^2) / sum w). Weights and
scales live in `RewardConfig`; every term is logged as `reward/<name>`.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from egokin import rotations as rot


class RewardTerms:
  """Mixin of a frozen dataclass of (weight, scale k) fields, one per term:
  `terms()` maps each field name to its pair, in field order."""

  def terms(self) -> dict[str, tuple[float, float]]:
    return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


@dataclasses.dataclass(frozen=True)
class RewardConfig(RewardTerms):
  """(weight, scale k) per term, FACTS values."""

  joint_rotation: tuple[float, float] = (0.3, 2.0)
  angular_velocity: tuple[float, float] = (0.1, 0.005)
  end_effectors: tuple[float, float] = (0.45, 5.0)
  center_of_mass: tuple[float, float] = (0.1, 100.0)
  residual_force: tuple[float, float] = (0.05, 1.0)


def joint_rotation_distance(sim_local: jnp.ndarray,
                            ref_local: jnp.ndarray) -> jnp.ndarray:
  """Sum over bodies of the squared rotation angle between (B, 4) quats."""
  ang = rot.quat_diff_angle(sim_local, ref_local)
  return jnp.sum(ang * ang)


def squared_distance(a: jnp.ndarray, b: jnp.ndarray) -> jnp.ndarray:
  """Sum of squared differences over all entries."""
  return jnp.sum(jnp.square(a - b))


def center_of_mass(body_pos: jnp.ndarray, body_mass: jnp.ndarray) -> jnp.ndarray:
  """Mass-weighted mean (3,) of (24, 3) body origins."""
  return jnp.sum(body_pos * body_mass[:, None], 0) / jnp.sum(body_mass)


def compute_reward(distances: dict[str, jnp.ndarray], cfg: RewardConfig):
  """Reward () and its named terms from squared distances.

  Args:
    distances: term name -> () squared distance d.
    cfg: weights and scales.

  Returns:
    (reward, terms): the weight-normalised sum of w * exp(-k d) and a dict
    term name -> exp(-k d) (the unweighted term, in [0, 1]).
  """
  terms, total, wsum = {}, 0.0, 0.0
  for name, (w, k) in cfg.terms().items():
    terms[name] = jnp.exp(-k * distances[name])
    total = total + w * terms[name]
    wsum += w
  return total / wsum, terms


def zero_if_diverged(diverged, reward, terms: dict[str, jnp.ndarray]):
  """(reward, terms) with zeros where the step diverged: its stand-in state
  (the reference pose, at rest) would otherwise score a near-perfect
  reward."""
  return (jnp.where(diverged, 0.0, reward),
          {n: jnp.where(diverged, 0.0, t) for n, t in terms.items()})
