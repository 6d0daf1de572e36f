"""Wall-clock timing shared by the benchmarks."""

import time

import jax
import numpy as np


def median_seconds(f, args, repeats: int, warmup: bool = True) -> float:
  """Median wall seconds of `repeats` calls of `f(*args)`, each blocked on,
  after one untimed warm-up call (none with `warmup=False`: for `f`
  compiled ahead of time)."""
  if warmup:
    jax.block_until_ready(f(*args))
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    jax.block_until_ready(f(*args))
    times.append(time.perf_counter() - t0)
  return float(np.median(times))
