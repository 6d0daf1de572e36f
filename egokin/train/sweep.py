"""Sweeps: whole training runs vmapped over seeds and numeric hyper-parameters.

A grid maps names to lists of values; its members are the cartesian product
(first key slowest). Every member is the same program with different traced
numbers, so `jax.vmap` trains them all at once on one device (PureJaxRL's
lever), compiled once:

  seed                      the run's PRNG seed (PPOConfig.seed)
  policy_lr, value_lr       Adam learning rates (traced into optax.adam)
  log_std                   the policy's fixed log-std (traced networks)
  clip_eps, value_loss_coef, max_grad_norm
  env.<field>               a float field of a dataclass env, e.g. the toy's
                            env.w_track / env.w_effort reward weights

Settings that change shapes or Python control flow (num_envs, hidden sizes,
num_minibatches, value_clip_eps, ...) cannot be vmapped: run one sweep per
value. Member m of a sweep computes the same as `ppo.make_train(env,
member_config(cfg, members[m]), iters)` run alone, up to float reassociation
in batched matmuls.

    grid = {"policy_lr": [1e-3, 3e-3], "seed": [0, 1]}
    members = expand_grid(grid)
    ts, metrics = run_sweep(env, cfg, members, num_iterations=50)
    table = summarize(members, metrics)  # final return per member
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os

import jax
import jax.numpy as jnp
import numpy as np

from egokin.io import atomic_write_json, atomic_write_text
from egokin.policies.networks import PPONetworks, make_ppo_networks
from egokin.train.config import PPOConfig
from egokin.train.ppo import make_train_state, make_train_step

PPO_SWEEPABLE = ("seed", "policy_lr", "value_lr", "log_std", "clip_eps",
                 "value_loss_coef", "max_grad_norm")
ENV_PREFIX = "env."


# Grids ------------------------------------------------------------------------


def load_grid(path: str) -> dict[str, list]:
  """Reads a grid from JSON, or YAML (.yaml / .yml) when pyyaml is there."""
  with open(path, encoding="utf-8") as f:
    text = f.read()
  if path.endswith((".yaml", ".yml")):
    try:
      import yaml
    except ImportError:
      raise ValueError(f"{path}: YAML grids need pyyaml; use JSON") from None
    grid = yaml.safe_load(text)
  else:
    try:
      grid = json.loads(text)
    except json.JSONDecodeError as e:
      raise ValueError(f"{path}: not valid JSON ({e})") from None
  if not isinstance(grid, dict) or not grid:
    raise ValueError(f"{path}: a grid is a non-empty mapping name -> values")
  return {k: (list(v) if isinstance(v, (list, tuple)) else [v])
          for k, v in grid.items()}


def expand_grid(grid: dict[str, list]) -> list[dict]:
  """The cartesian product of the grid's value lists, first key slowest."""
  names = list(grid)
  return [dict(zip(names, values))
          for values in itertools.product(*(grid[n] for n in names))]


def check_members(env, members: list[dict]) -> None:
  """Raises ValueError for a name that cannot be swept (see module doc)."""
  for name in members[0]:
    if name.startswith(ENV_PREFIX):
      field = name[len(ENV_PREFIX):]
      ok = (dataclasses.is_dataclass(env) and
            isinstance(getattr(env, field, None), float))
      if not ok:
        raise ValueError(f"{name}: the env has no float field {field!r} to "
                         "sweep")
    elif name not in PPO_SWEEPABLE:
      raise ValueError(f"{name}: not sweepable; expected one of "
                       f"{list(PPO_SWEEPABLE)} or env.<float field>")
  check_same_names(members)


def check_same_names(members: list[dict]) -> None:
  """Raises ValueError unless every member sets the same names."""
  for m in members:
    if set(m) != set(members[0]):
      raise ValueError("every member must set the same names")


def member_config(cfg: PPOConfig, member: dict) -> PPOConfig:
  """The PPOConfig a member runs with (its PPO values as Python numbers)."""
  ppo = {k: (int(v) if k == "seed" else float(v)) for k, v in member.items()
         if not k.startswith(ENV_PREFIX)}
  return dataclasses.replace(cfg, **ppo)


def member_env(env, member: dict):
  """The env a member runs with (its env.<field> values applied)."""
  fields = {k[len(ENV_PREFIX):]: float(v) for k, v in member.items()
            if k.startswith(ENV_PREFIX)}
  return dataclasses.replace(env, **fields) if fields else env


# Traced log-std ----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _TracedStdNetworks(PPONetworks):
  """PPONetworks whose log_std may be a traced () array (jnp, not math)."""

  def log_prob(self, mean, action):
    z = (action - mean) * jnp.exp(-self.log_std)
    per_dim = -0.5 * z ** 2 - self.log_std - 0.5 * math.log(2.0 * math.pi)
    return jnp.sum(per_dim, axis=-1)

  def sample(self, key, mean):
    return mean + jnp.exp(self.log_std) * jax.random.normal(
        key, mean.shape, mean.dtype)

  def entropy(self):
    return jnp.asarray(self.action_size * (
        0.5 + 0.5 * math.log(2.0 * math.pi) + self.log_std), jnp.float32)


# The vmapped run -------------------------------------------------------------


def stack_members(members: list[dict], seed_dtype=jnp.uint32
                  ) -> dict[str, jnp.ndarray]:
  """{name: (M,) array} of M members' {name: value}: float32, the seed
  `seed_dtype` (uint32 for PPO's PRNG keys; the kinematic-policy sweeps
  pass int32)."""
  return {name: jnp.asarray([m[name] for m in members],
                            seed_dtype if name == "seed" else jnp.float32)
          for name in members[0]}


def make_sweep_train(env, cfg: PPOConfig, num_iterations: int):
  """train(hparams: dict name -> () array) -> (TrainState, metrics
  stacked over iterations): one member's whole run, to be vmapped."""
  def train(hp):
    ppo = {k: v for k, v in hp.items()
           if k not in ("seed", "log_std") and not k.startswith(ENV_PREFIX)}
    cfg_m = dataclasses.replace(cfg, **ppo)
    env_m = dataclasses.replace(env, **{
        k[len(ENV_PREFIX):]: v for k, v in hp.items()
        if k.startswith(ENV_PREFIX)}) if any(
            k.startswith(ENV_PREFIX) for k in hp) else env
    base = make_ppo_networks(env.observation_size, env.action_size, cfg)
    log_std = hp.get("log_std", cfg.log_std)
    networks = _TracedStdNetworks(**{
        f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
        | {"log_std": log_std})
    step = make_train_step(env_m, cfg_m, networks)
    seed = hp.get("seed", cfg.seed)
    key = jax.random.PRNGKey(seed)
    ts = make_train_state(key, env_m, cfg_m)
    return jax.lax.scan(lambda s, _: step(s), ts, None, length=num_iterations)
  return train


def run_sweep(env, cfg: PPOConfig, members: list[dict], num_iterations: int):
  """Trains every member at once; returns (TrainState with a leading member
  axis, metrics dict name -> (M, num_iterations) numpy)."""
  check_members(env, members)
  train = jax.jit(jax.vmap(make_sweep_train(env, cfg, num_iterations)))
  ts, metrics = train(stack_members(members))
  return ts, {k: np.asarray(v) for k, v in jax.device_get(metrics).items()}


def final_return(returns: np.ndarray, last: int | None = None) -> float:
  """Mean episode return over the last `last` iterations (default: the last
  fifth, at least 1) that completed episodes; NaN if none did."""
  n = returns.shape[0]
  last = max(1, n // 5) if last is None else last
  tail = returns[-last:]
  tail = tail[np.isfinite(tail)]
  return float(tail.mean()) if tail.size else float("nan")


def summarize(members: list[dict], metrics: dict) -> list[dict]:
  """One row per member: its values, final return and last-iteration
  success rate / episode length."""
  rows = []
  for i, m in enumerate(members):
    row = {"member": i, **m,
           "final_return": final_return(metrics["episode/return"][i])}
    for k in ("episode/success_rate", "episode/length"):
      row[k] = final_return(metrics[k][i])
    rows.append(row)
  return rows


# Outputs ------------------------------------------------------------------


def _clean(v):
  v = float(v)
  return None if math.isnan(v) else v


def write_results(out_dir: str, cfg: PPOConfig, grid: dict,
                  members: list[dict], metrics: dict) -> list[dict]:
  """Writes DIR/config.json, grid.json, metrics.jsonl (one row per member
  and iteration, with a `member` column), results.json and results.md."""
  rows = summarize(members, metrics)
  write_table(out_dir, cfg.to_dict(), grid, members, metrics, rows,
              "final_return: mean episode return over the last fifth of the "
              "iterations (-: no episode ended in them).")
  return rows


def write_table(out_dir: str, config: dict, grid: dict, members: list[dict],
                metrics: dict, rows: list[dict], note: str) -> None:
  """A sweep's outputs: DIR/config.json, grid.json, metrics.jsonl (every
  (M, iterations) metric, one row per member and iteration), results.json
  and results.md (`rows`, one per member, under `note`)."""
  os.makedirs(out_dir, exist_ok=True)
  atomic_write_json(os.path.join(out_dir, "config.json"), config)
  atomic_write_json(os.path.join(out_dir, "grid.json"), grid)
  series = {k: v for k, v in metrics.items() if np.ndim(v) == 2}
  num_iterations = next(iter(series.values())).shape[1] if series else 0
  jsonl = []
  for i, m in enumerate(members):
    for it in range(num_iterations):
      row = {"member": i, "iteration": it + 1, **m,
             **{k: _clean(v[i, it]) for k, v in series.items()}}
      jsonl.append(json.dumps(row) + "\n")
  atomic_write_text(os.path.join(out_dir, "metrics.jsonl"), "".join(jsonl))
  atomic_write_json(os.path.join(out_dir, "results.json"),
                    [{k: (_clean(v) if isinstance(v, float) else v)
                      for k, v in r.items()} for r in rows])
  cols = list(rows[0])
  lines = ["| " + " | ".join(cols) + " |",
           "|" + "|".join("---" for _ in cols) + "|"]
  def cell(v):
    if not isinstance(v, float):
      return str(v)
    return "-" if math.isnan(v) else f"{v:.4g}"

  for r in rows:
    lines.append("| " + " | ".join(cell(r[c]) for c in cols) + " |")
  atomic_write_text(
      os.path.join(out_dir, "results.md"),
      f"# Sweep: {len(rows)} members, {num_iterations} iterations\n\n"
      f"{note}\n\n" + "\n".join(lines) + "\n")
