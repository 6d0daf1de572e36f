"""A vmapped sweep against the same members run one after another.

`egokin sweep` trains M members (seeds / hyper-parameters) as one jitted,
vmapped run (`egokin.train.sweep`). Its point is throughput on an
accelerator: one member of a few hundred envs leaves most of a GPU idle.
`bench_sweep` times the vmapped run of M members and one member's run of
the same iterations (jitted alone, the sequential unit), each after its
own compilation, median of `repeats`; sequential time = M x one member.
"""

from __future__ import annotations

import time

import jax

from egokin.bench import timing
from egokin.train import sweep as sweep_lib
from egokin.train.config import PPOConfig


def _timed(fn, arg, repeats: int) -> tuple[float, float]:
  t0 = time.perf_counter()
  compiled = fn.lower(arg).compile()
  compile_s = time.perf_counter() - t0
  return timing.median_seconds(compiled, (arg,), repeats,
                               warmup=False), compile_s


def bench_sweep(env, cfg: PPOConfig, members: int = 8, iterations: int = 2,
                repeats: int = 2) -> dict:
  """Seconds for `members` seeds trained at once (vmapped) and one after
  another (M x one member), `iterations` PPO iterations each."""
  grid = {"seed": list(range(members))}
  ms = sweep_lib.expand_grid(grid)
  sweep_lib.check_members(env, ms)
  train = sweep_lib.make_sweep_train(env, cfg, iterations)
  stacked = sweep_lib.stack_members(ms)
  vmapped_s, vmapped_compile = _timed(jax.jit(jax.vmap(train)), stacked,
                                      repeats)
  one = {k: v[0] for k, v in stacked.items()}
  single_s, single_compile = _timed(jax.jit(train), one, repeats)
  samples = members * iterations * cfg.num_envs * cfg.unroll_length
  sequential_s = members * single_s
  return {"members": members, "iterations": iterations,
          "envs_per_member": cfg.num_envs, "unroll_length": cfg.unroll_length,
          "sweep_s": vmapped_s, "sequential_s": sequential_s,
          "single_member_s": single_s, "speedup": sequential_s / vmapped_s,
          "sweep_policy_steps_per_s": samples / vmapped_s,
          "sequential_policy_steps_per_s": samples / sequential_s,
          "sweep_compile_s": vmapped_compile,
          "single_compile_s": single_compile,
          "ppo": cfg.to_dict()}
