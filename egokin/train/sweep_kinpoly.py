"""Sweeps of the kinematic-policy stages, vmapped over members on one device.

The UHC's sweeps are `egokin.train.sweep`; these are Alg. 1 (supervised,
`kinpoly_sl`) and Alg. 2 (dynamics-regulated, `kinpoly_dyna`) trained for
M members at once: one program, the members' seeds and numeric
hyper-parameters traced, every member's state with a leading member axis.

  Alg. 1: seed, learning_rate, max_grad_norm, noise_std, the Eq. 2 weights
          w_<term>, w_init, w_init_vel  (`kinpoly_sl.SL_SWEEPABLE`)
  Alg. 2: seed, policy_lr, value_lr, sl_lr, clip_eps, log_std, sl_weight,
          max_grad_norm  (`DYNA_SWEEPABLE`)

Members start from states built one at a time on the host (the orthogonal
init of a member's networks is not batched: see `PPONetworks.init`); only
the training is vmapped. Alg. 1's window length follows the run's schedule,
so its steps run in segments of one length, each one compiled program over
all members. Member m computes what a run of `member_config(cfg, m)` alone
does, up to float reassociation in batched matmuls (tested).

    data, held_out = kinpoly_sl.load_train_test("data/synth", cfg)
    members = sweep.expand_grid({"learning_rate": [1e-4, 5e-4], "seed": [0, 1]})
    states, metrics = run_sl_sweep(data, cfg, members, held_out=held_out)
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from egokin.policies import kinematic as kin
from egokin.train import kinpoly_data as kd
from egokin.train import kinpoly_dyna, kinpoly_sl
from egokin.train import sweep
from egokin.train.sweep import check_same_names, final_return

DYNA_SWEEPABLE = ("seed", "policy_lr", "value_lr", "sl_lr", "clip_eps",
                  "log_std", "sl_weight", "max_grad_norm")


def check_members(members: list[dict], allowed, stage: str) -> None:
  """Raises ValueError for a name `stage` cannot sweep, or members that do
  not all set the same names."""
  if not members:
    raise ValueError("a sweep needs at least one member")
  for name in members[0]:
    if name not in allowed:
      raise ValueError(f"{name}: not sweepable in {stage}; expected one of "
                       f"{list(allowed)}")
  check_same_names(members)


def member_config(cfg, member: dict):
  """The config (KinSLConfig or DynaTrainConfig) member `member` runs."""
  return dataclasses.replace(cfg, **{
      k: (int(v) if k == "seed" else float(v)) for k, v in member.items()})


def _stack(trees):
  return jax.tree.map(lambda *x: jnp.stack(x), *trees)


def _segments(cfg: kinpoly_sl.KinSLConfig, steps: int):
  """[(length, [teacher_p, ...]), ...]: the schedule's steps grouped into
  runs of one window length."""
  out = []
  for step in range(steps):
    length = kinpoly_sl.window_length(cfg, step)
    p = kinpoly_sl.teacher_prob(cfg, step)
    if out and out[-1][0] == length:
      out[-1][1].append(p)
    else:
      out.append((length, [p]))
  return out


# Alg. 1 ----------------------------------------------------------------------


def sl_initial_states(policy, cfg: kinpoly_sl.KinSLConfig, data: kd.KinData,
                      members: list[dict]) -> kinpoly_sl.TrainState:
  """The members' fresh states, stacked: each as `train_sl` starts one
  (its seed's init, the input statistics of `data`, Adam at zero)."""
  stats = kinpoly_sl.fit_input_stats(policy, data)
  return _stack([kinpoly_sl.initial_train_state(
      policy, member_config(cfg, m), stats) for m in members])


def make_sl_segment(cfg: kinpoly_sl.KinSLConfig) -> Callable:
  """Jitted segment(hp, states, data, teacher_ps, length) -> (states,
  metrics (M, n)): n = len(teacher_ps) updates of every member at one
  window length (static). Sweeps whose configs differ only in schedule /
  run fields share it."""
  return _make_sl_segment(kinpoly_sl.update_config(cfg))


@functools.lru_cache(maxsize=4)
def _make_sl_segment(cfg: kinpoly_sl.KinSLConfig) -> Callable:
  policy = kin.make_kinematic_policy(cfg.policy)

  def one(hp, state, data, teacher_ps, length):
    traced = kinpoly_sl.TracedSLConfig(cfg, hp)
    return jax.lax.scan(
        lambda s, p: kinpoly_sl.sl_update(policy, traced, s, data, p, length),
        state, teacher_ps)
  return jax.jit(jax.vmap(one, in_axes=(0, 0, None, None, None)),
                 static_argnums=4)


def run_sl_sweep(data: kd.KinData, cfg: kinpoly_sl.KinSLConfig,
                 members: list[dict], steps: int | None = None,
                 held_out: kd.KinData | None = None, progress=None):
  """Trains every member for `steps` (default cfg.steps) Alg. 1 updates.

  Returns (states with a leading member axis, metrics name -> (M, steps)
  numpy; with `held_out`, also the `kinpoly_sl.make_evaluate` metrics of
  the final params, name -> (M,)). `progress(steps_done)` after each
  segment."""
  check_members(members, kinpoly_sl.SL_SWEEPABLE, "a supervised run")
  steps = cfg.steps if steps is None else steps
  policy = kin.make_kinematic_policy(cfg.policy)
  states = sl_initial_states(policy, cfg, data, members)
  hp = sweep.stack_members(members, jnp.int32)
  device_data = jax.tree.map(jnp.asarray, data)
  segment = make_sl_segment(cfg)
  parts, done = [], 0
  for length, ps in _segments(cfg, steps):
    states, m = segment(hp, states, device_data,
                        jnp.asarray(ps, jnp.float32), length)
    parts.append(jax.device_get(m))
    done += len(ps)
    if progress is not None:
      progress(done)
  metrics = {k: np.concatenate([np.asarray(p[k]) for p in parts], axis=1)
             for k in parts[0]} if parts else {}
  if held_out is not None:
    windows = kd.whole_takes(jax.tree.map(jnp.asarray, held_out),
                             cfg.eval_length)
    evaluate = kinpoly_sl.make_evaluate(cfg.policy)
    final = jax.jit(jax.vmap(evaluate, in_axes=(0, None)))(states.params,
                                                           windows)
    metrics.update({k: np.asarray(v) for k, v in final.items()})
  return states, metrics


# Alg. 2 ----------------------------------------------------------------------


def dyna_initial_states(env, policy, params, cfg, members: list[dict]):
  """The members' fresh Alg. 2 states, stacked (each from `params`, the
  supervised policy, as `train_dyna` starts one)."""
  return _stack([kinpoly_dyna.make_train_state(
      jax.random.PRNGKey(int(m.get("seed", cfg.seed))), env, policy, params,
      member_config(cfg, m)) for m in members])


def make_dyna_sweep_train(env, policy, cfg, sl_cfg, data,
                          num_iterations: int) -> Callable:
  """train(hp, state) -> (state, metrics stacked over iterations): one
  member's Alg. 2 run, to be vmapped."""
  def train(hp, state):
    c = dataclasses.replace(cfg, **{k: v for k, v in hp.items()
                                    if k != "seed"})
    step = kinpoly_dyna.make_train_step(env, policy, c, sl_cfg, data)
    return jax.lax.scan(lambda s, _: step(s), state, None,
                        length=num_iterations)
  return train


def run_dyna_sweep(env, policy, params, cfg, sl_cfg, data: kd.KinData,
                   members: list[dict], num_iterations: int | None = None):
  """Trains every member for `num_iterations` (default
  cfg.total_iterations) Alg. 2 iterations from the supervised `params`.
  Returns (states with a leading member axis, metrics name -> (M, iters)
  numpy)."""
  check_members(members, DYNA_SWEEPABLE, "Alg. 2")
  iters = cfg.total_iterations if num_iterations is None else num_iterations
  states = dyna_initial_states(env, policy, params, cfg, members)
  device_data = jax.tree.map(jnp.asarray, data)
  train = jax.jit(jax.vmap(make_dyna_sweep_train(
      env, policy, cfg, sl_cfg, device_data, iters)))
  states, metrics = train(sweep.stack_members(members, jnp.int32), states)
  return states, {k: np.asarray(v)
                  for k, v in jax.device_get(metrics).items()}


# Results ---------------------------------------------------------------------


def _tail_mean(x: np.ndarray) -> float:
  """Mean over the last fifth (at least 1) of finite values; NaN if none."""
  return final_return(np.asarray(x, np.float64))


def summarize_sl(members: list[dict], metrics: dict) -> list[dict]:
  """One row per member: its values, the training loss over the last fifth
  of the steps and, where evaluated, the held-out metrics."""
  rows = []
  for i, m in enumerate(members):
    row = {"member": i, **m, "final_loss": _tail_mean(metrics["loss"][i])}
    row.update({k: float(v[i]) for k, v in metrics.items()
                if k.startswith("eval/")})
    rows.append(row)
  return rows


def summarize_dyna(members: list[dict], metrics: dict) -> list[dict]:
  """One row per member: its values, the episode return and length and the
  supervised loss of visited states over the last fifth of the
  iterations."""
  rows = []
  for i, m in enumerate(members):
    row = {"member": i, **m}
    for k in ("episode/return", "episode/length", "sl/loss"):
      if k in metrics:
        row[k] = _tail_mean(metrics[k][i])
    rows.append(row)
  return rows
