"""Running mean / std of observations (parallel Welford merge), pure functions.

Statistics are merged batch by batch with Chan et al.'s parallel update, so
updating with chunks of a data set gives the same mean / variance as one pass
over all of it. `normalize` clips the standardised value to +-clip (UHC: 5).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RunningStats:
  count: jnp.ndarray  # () float32, number of samples seen
  mean: jnp.ndarray  # (size,)
  m2: jnp.ndarray  # (size,) sum of squared deviations from the mean

  @property
  def var(self) -> jnp.ndarray:
    return self.m2 / jnp.maximum(self.count, 1.0)

  @property
  def std(self) -> jnp.ndarray:
    """Population std; 1 before any data, floored at 1e-6 for constants."""
    std = jnp.sqrt(self.var)
    return jnp.where(self.count > 0, jnp.clip(std, 1e-6, 1e6), 1.0)


def init_normalizer(size: int) -> RunningStats:
  return RunningStats(count=jnp.zeros((), jnp.float32),
                      mean=jnp.zeros((size,), jnp.float32),
                      m2=jnp.zeros((size,), jnp.float32))


def update_normalizer(stats: RunningStats, batch: jnp.ndarray,
                      mask: jnp.ndarray | None = None) -> RunningStats:
  """Merges `batch` (..., size) into `stats`; `mask` (...) drops samples."""
  x = batch.reshape(-1, stats.mean.shape[0]).astype(jnp.float32)
  w = (jnp.ones(x.shape[0], jnp.float32) if mask is None
       else mask.reshape(-1).astype(jnp.float32))
  n_b = jnp.sum(w)
  mean_b = jnp.sum(x * w[:, None], axis=0) / jnp.maximum(n_b, 1.0)
  m2_b = jnp.sum(w[:, None] * (x - mean_b) ** 2, axis=0)
  n = stats.count + n_b
  delta = mean_b - stats.mean
  frac = n_b / jnp.maximum(n, 1.0)
  mean = stats.mean + delta * frac
  m2 = stats.m2 + m2_b + delta ** 2 * stats.count * frac
  return RunningStats(count=n, mean=mean, m2=m2)


def normalize(stats: RunningStats, x: jnp.ndarray,
              clip: float = 5.0) -> jnp.ndarray:
  """(x - mean) / std, clipped to [-clip, clip]; x is (..., size)."""
  return jnp.clip((x - stats.mean) / stats.std, -clip, clip)
