"""Physics throughput: C MuJoCo (one thread, all cores) and MJX (batched).

A policy step is `n_substeps` (15) physics steps at 450 Hz. The controller is
the rest pose held by the PD actuators plus small random targets, from the
standing rest pose, so contacts (feet on the floor) are present throughout.
Every result is a flat dict so that `egokin bench physics --json` can record it.
"""

from __future__ import annotations

import dataclasses
import os
import platform
import time

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from egokin import kinematics, physics
from egokin.model import build_scene
from egokin.model.scene import PhysicsOptions

# A reduced contact set for the "contact pairs" knob: feet, shins, pelvis,
# hands and head (what touches the floor or the objects most).
LIMB_CONTACTS = ("Pelvis", "L_Ankle", "R_Ankle", "L_Toe", "R_Toe", "L_Knee",
                 "R_Knee", "L_Hip", "R_Hip", "L_Hand", "R_Hand", "Head")


def device_name() -> str:
  d = jax.devices()[0]
  kind = getattr(d, "device_kind", d.platform)
  if d.platform == "cpu":
    return f"CPU {platform.processor() or platform.machine()} x{os.cpu_count()}"
  return str(kind)


def _controls(rng, n: int, steps: int, nu: int) -> np.ndarray:
  rest = kinematics.rest_qpos()[7:]
  return (rest + 0.05 * rng.standard_normal((n, steps, nu))).astype(np.float64)


def bench_c_single(options: PhysicsOptions, objects=(), policy_steps=300,
                   seed=0) -> dict:
  """One thread of C MuJoCo, one env."""
  scene = build_scene(objects, options=options)
  m = scene.model
  d = mujoco.MjData(m)
  ctrl = _controls(np.random.default_rng(seed), 1, policy_steps, m.nu)[0]
  zero = np.zeros(6)
  physics.mujoco_policy_step(m, d, ctrl[0], zero, n_substeps=options.n_substeps)
  t0 = time.perf_counter()
  for t in range(policy_steps):
    physics.mujoco_policy_step(m, d, ctrl[t], zero,
                               n_substeps=options.n_substeps)
  dt = time.perf_counter() - t0
  return {"backend": "mujoco", "threads": 1, "envs": 1,
          "policy_steps_per_s": policy_steps / dt,
          "physics_steps_per_s": policy_steps * options.n_substeps / dt}


def bench_c_rollout(options: PhysicsOptions, objects=(), envs=None,
                    policy_steps=100, seed=0) -> dict:
  """C MuJoCo over all cores through `mujoco.rollout`."""
  from mujoco import rollout
  nthread = os.cpu_count() or 1
  envs = envs or 4 * nthread
  scene = build_scene(objects, options=options)
  m = scene.model
  datas = [mujoco.MjData(m) for _ in range(nthread)]
  state = np.zeros(mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS))
  mujoco.mj_getState(m, datas[0], state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
  init = np.tile(state, (envs, 1))
  nstep = policy_steps * options.n_substeps
  ctrl = np.repeat(_controls(np.random.default_rng(seed), envs, policy_steps,
                             m.nu), options.n_substeps, axis=1)
  with rollout.Rollout(nthread=nthread) as r:
    r.rollout([m] * envs, datas, init, ctrl[:, :2], nstep=2)  # warm up
    t0 = time.perf_counter()
    r.rollout([m] * envs, datas, init, ctrl, nstep=nstep)
    dt = time.perf_counter() - t0
  return {"backend": "mujoco.rollout", "threads": nthread, "envs": envs,
          "policy_steps_per_s": envs * policy_steps / dt,
          "physics_steps_per_s": envs * nstep / dt}


def _device_memory() -> float | None:
  try:
    stats = jax.devices()[0].memory_stats()
    return stats.get("peak_bytes_in_use", 0) / 2**30
  except Exception:  # CPU backends may not report
    return None


def bench_mjx(options: PhysicsOptions, envs: int, objects=(),
              policy_steps: int = 20, repeats: int = 3, seed: int = 0) -> dict:
  """MJX, `envs` envs, `policy_steps` policy steps per jitted call. A Warp
  model's contact buffer is sized for `envs` (the row's `warp_max_envs`,
  whatever `options.warp_max_envs` says)."""
  scene = build_scene(objects, options=options)
  m = scene.model
  mx = physics.put_model_for(m, options)
  n_sub = options.n_substeps
  root = int(scene.ids.pelvis)

  def one_env(d, ctrl):
    def step(d, c):
      d = physics.mjx_policy_step(mx, d, c, jnp.zeros(6), root_body=root,
                                  n_substeps=n_sub)
      return d, None
    d, _ = jax.lax.scan(step, d, ctrl)
    return d

  run = jax.jit(jax.vmap(one_env))
  d0 = physics.make_mjx_data(mx, m, max_envs=envs)
  qpos0 = jnp.asarray(np.asarray(mujoco.MjData(m).qpos), jnp.float32)
  d = jax.vmap(lambda _: d0.replace(qpos=qpos0))(jnp.arange(envs))
  rng = np.random.default_rng(seed)
  ctrl = jnp.asarray(_controls(rng, envs, policy_steps, m.nu), jnp.float32)
  t0 = time.perf_counter()
  compiled = run.lower(d, ctrl).compile()
  compile_s = time.perf_counter() - t0
  out = compiled(d, ctrl)
  jax.block_until_ready(out.qpos)
  times = []
  for _ in range(repeats):
    t0 = time.perf_counter()
    out = compiled(out, ctrl)
    jax.block_until_ready(out.qpos)
    times.append(time.perf_counter() - t0)
  dt = float(np.median(times))
  n_div = int(jnp.sum(physics.diverged(out.qpos, out.qvel)))
  return {"backend": f"mjx-{options.mjx_impl}", "envs": envs,
          "warp_max_envs": envs if options.mjx_impl == "warp" else None,
          "compile_s": compile_s,
          "policy_steps_per_s": envs * policy_steps / dt,
          "physics_steps_per_s": envs * policy_steps * n_sub / dt,
          "device_mem_gib": _device_memory(), "diverged": n_div}


def variants(base: PhysicsOptions) -> dict[str, PhysicsOptions]:
  """The knobs measured in docs/BENCHMARKS.md, each alone against `base`."""
  r = dataclasses.replace
  return {
      "base": base,
      "iterations=1": r(base, iterations=1, ls_iterations=4),
      "iterations=10": r(base, iterations=10, ls_iterations=20),
      "default solver (100/50)": r(base, iterations=100, ls_iterations=50),
      "ls_iterations=4": r(base, ls_iterations=4),
      "limb contacts only": r(base, collide_bodies=LIMB_CONTACTS),
      "jacobian=sparse": r(base, jacobian="sparse"),
      "jacobian=dense": r(base, jacobian="dense"),
      "cone=elliptic": r(base, cone="elliptic"),
      "solver=CG": r(base, solver="CG"),
  }
