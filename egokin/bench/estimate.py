"""`egokin bench estimate`: estimation frames/s, single take on C MuJoCo.

Times the test-time loop of `egokin.estimate.estimate_take` (per frame: T_AC,
the per-step GRU + MLP, T_finite, the UHC MLP, one jitted call; then 15 C
MuJoCo physics steps at 450 Hz) against the bare physics of the same frames
(`estimate.replay`: the controls the loop applied, replayed from the same
first state without the policy), in the same process, after compilation.
The loop's own split (`estimate_take(timings=...)`: the policy call and its
transfers, the physics inside the loop) says where a frame's time goes, and
a held-pose row (15 substeps per frame with the first pose's PD targets
held, the reference of the figures before 2026-12-20) stays for comparison. Speed does not depend on the weights, so the
networks are the FACTS sizes at their initial values unless trained runs
are given (`--kinpoly`, `--uhc`).

MJX batched estimation (`estimate.make_batch_estimator`): frames/s over B
takes at once, on the default JAX device (`--batch`; skipped with 0).

`call_times` (`--calls`): milliseconds per jitted call of the parts of one
frame (the whole per-frame call, pi_step, the UHC action, T_AC, forward
kinematics, an empty call), each compiled alone, on one sample.
"""

from __future__ import annotations

import dataclasses
import platform
import time
from collections import namedtuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from egokin import config_json, estimate, kinematics, physics
from egokin.bench import timing
from egokin.model import build_scene
from egokin.model import smpl_constants as C
from egokin.motion import synthesize_library
from egokin.policies import agent_centric as ac
from egokin.policies import fast
from egokin.policies import kinematic as kin
from egokin.policies import uhc as uhc_lib
from egokin.policies.networks import make_ppo_networks
from egokin.train.config import PPOConfig
from egokin.train.normalize import init_normalizer


def default_models(seed: int = 0, overrides=()) -> estimate.Models:
  """FACTS-size kinematic policy (or `KinPolicyConfig` overrides such as
  "step_gru=512") and UHC at their initial weights."""
  from egokin import config_json  # pylint: disable=import-outside-toplevel
  cfg_k = config_json.replace_from_strings(kin.KinPolicyConfig(), overrides)
  policy = kin.make_kinematic_policy(cfg_k)
  params = policy.init(jax.random.PRNGKey(seed))
  cfg = PPOConfig()
  nets = make_ppo_networks(661, C.NU + 6, cfg)
  ts = namedtuple("TS", "params normaliser")(
      nets.init(jax.random.PRNGKey(seed + 1)), init_normalizer(661))
  return estimate.Models(policy=policy, params=params,
                         uhc=uhc_lib.from_train_state(ts, cfg),
                         source={"kinpoly": "initial weights, "
                                 + (", ".join(overrides) or "FACTS sizes"),
                                 "uhc": "initial weights (FACTS sizes)"})


def take_inputs(lib, clip: int, feature_dim: int, seed: int = 0) -> dict:
  """Inputs of a library clip: ground-truth head as camera, random features."""
  n = int(lib.lengths[clip])
  rng = np.random.default_rng(seed)
  one_hot = np.zeros((n, 4), np.float32)
  if int(lib.action_id[clip]) < 4:
    one_hot[:, int(lib.action_id[clip])] = 1.0
  return {"features": rng.standard_normal((n, feature_dim)).astype(np.float32),
          "cam_pose": np.asarray(lib.head_pose[clip, :n]),
          "obj_pose": np.asarray(lib.obj_pose[clip, :n]),
          "obj_class": np.full((n,), int(lib.obj_class[clip]), np.int32),
          "action": one_hot}


def replay_physics(scene, inputs: dict, qpos0: np.ndarray, result: dict
                   ) -> float:
  """Seconds of `estimate.replay` of an `estimate_take` result: the same
  frames' physics without the policy."""
  t0 = time.perf_counter()
  estimate.replay(scene, inputs, qpos0, result["ctrl"], result["wrench"],
                  result["qvel0"])
  return time.perf_counter() - t0


def bare_physics(scene, qpos: np.ndarray, frames: int) -> float:
  """Seconds for `frames` policy steps of C MuJoCo physics alone, the PD
  targets held at `qpos`'s joints (no object placed)."""
  m = scene.model
  d = mujoco.MjData(m)
  d.qpos[:C.NQ] = qpos
  mujoco.mj_forward(m, d)
  ctrl, wrench = qpos[7:].copy(), np.zeros(6)
  root = int(scene.ids.pelvis)
  t0 = time.perf_counter()
  for _ in range(frames):
    physics.mujoco_policy_step(m, d, ctrl, wrench, root_body=root)
  return time.perf_counter() - t0


def _ms_per_call(f, args, calls: int) -> float:
  """Median milliseconds of `f(*args)` (blocked on), after one warm call."""
  return 1e3 * timing.median_seconds(f, args, calls)


def call_times(models: estimate.Models, inputs: dict, qpos0: np.ndarray,
               calls: int = 200) -> dict:
  """ms per jitted call of one frame's parts (one sample each, frame 0).

  frame: the whole per-frame call of `estimate_take` (inputs on device, the
  state in and the controls out through the host, as there; without the
  GRU's recurrent product, which `estimate_take` overlaps with the physics);
  recurrent: that product (`fast.recurrent_terms`); pi_step:
  `fast.step` (GRU + MLP, the features' share precomputed as in
  `estimate_take`); uhc_action: `fast.uhc_action` (the target's
  forward kinematics, the observation, the MLP); agent_centric: T_AC;
  forward_kinematics: of one pose; empty: a jitted identity (the dispatch
  floor).
  """
  cfg = models.kin_cfg
  p_step, p_uhc, uhc = estimate._packed(models)  # pylint: disable=protected-access
  dev = estimate.device_inputs(models, inputs)
  q = jnp.asarray(qpos0, jnp.float32)
  v = jnp.zeros((C.NV,), jnp.float32)
  nxt = {k: x[1] for k, x in dev.items()}
  nxt["cam_pose_prev"] = dev["cam_pose"][0]
  c_t = ac.agent_centric_input(q, nxt, cfg)
  carry = models.policy.initial_carry(models.params)
  step = estimate._step_fn(models)  # pylint: disable=protected-access
  qv = np.concatenate([qpos0, np.zeros(C.NV)]).astype(np.float32)

  gh = estimate._recurrent_terms(p_step, carry)  # pylint: disable=protected-access

  def frame():
    _, out = step((p_step, p_uhc, uhc), carry, gh, qv, dev, 0)
    return np.asarray(out)

  terms = nxt.get(estimate.FEATURE_TERMS)
  pi = jax.jit(lambda p, h, x, e: fast.step(p, cfg, h, x, e))
  act = jax.jit(lambda p, a, b, t: fast.uhc_action(p, uhc, a, b, t))
  tac = jax.jit(lambda a, i: ac.agent_centric_input(a, i, cfg))
  fk = jax.jit(kinematics.forward_kinematics)
  empty = jax.jit(lambda x: x)
  rec = estimate._recurrent_terms  # pylint: disable=protected-access
  return {"frame": _ms_per_call(frame, (), calls),
          "recurrent": _ms_per_call(rec, (p_step, carry), calls),
          "pi_step": _ms_per_call(pi, (p_step, carry, c_t, terms), calls),
          "uhc_action": _ms_per_call(act, (p_uhc, q, v, q), calls),
          "agent_centric": _ms_per_call(tac, (q, nxt), calls),
          "forward_kinematics": _ms_per_call(fk, (q,), calls),
          "empty": _ms_per_call(empty, (q,), calls)}


def run(frames: int = 300, repeats: int = 3, batch: int = 0,
        models: estimate.Models | None = None, seed: int = 0,
        overrides=(), calls: int = 0, physics_sets=()) -> dict:
  """Frames/s of single-take C MuJoCo estimation and the bare physics (and
  of the estimation without the recurrent product's overlap, `_no_overlap`);
  with `batch`, MJX batched estimation; with `calls`, `call_times` over
  that many calls each (in ms, under "calls_ms")."""
  models = default_models(seed, overrides) if models is None else models
  lib = synthesize_library(1, seed=seed, kinds=("sit",),
                           min_seconds=frames / 30.0 + 0.1,
                           max_seconds=frames / 30.0 + 0.1)
  inputs = take_inputs(lib, 0, models.kin_cfg.feature_dim, seed)
  inputs = {k: v[:frames + 1] for k, v in inputs.items()}  # frames steps
  n = inputs["cam_pose"].shape[0]
  scene = build_scene(["chair"])
  q0 = np.asarray(lib.qpos[0, 0], np.float64)
  estimate.estimate_take(models, inputs, qpos0=q0, scene=scene)  # compile
  pipe, serial, bare, held, split = [], [], [], [], {}
  for _ in range(repeats):  # interleaved, so that load changes hit them all
    t0 = time.perf_counter()
    res = estimate.estimate_take(models, inputs, qpos0=q0, scene=scene,
                                 timings=split)
    pipe.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    estimate.estimate_take(models, inputs, qpos0=q0, scene=scene,
                           overlap=False)
    serial.append(time.perf_counter() - t0)
    bare.append(replay_physics(scene, inputs, q0, res))
    held.append(bare_physics(scene, q0, n - 1))
  t_pipe, t_bare = float(np.median(pipe)), float(np.median(bare))
  t_serial = float(np.median(serial))
  per_frame = 1e3 / (repeats * (n - 1))  # ms per frame of the timed loops
  out = {"machine": f"{platform.machine()} {jax.devices()[0].device_kind}",
         "date": time.strftime("%Y-%m-%d"), "frames": n - 1,
         "models": models.source,
         "cpu_pipeline_fps": (n - 1) / t_pipe,
         "cpu_bare_physics_fps": (n - 1) / t_bare,
         "pipeline_over_physics": t_pipe / t_bare,
         "cpu_pipeline_fps_no_overlap": (n - 1) / t_serial,
         "no_overlap_over_physics": t_serial / t_bare,
         "loop_policy_ms_per_frame": split["policy"] * per_frame,
         "loop_physics_ms_per_frame": split["physics"] * per_frame,
         "bare_physics_ms_per_frame": 1e3 * t_bare / (n - 1),
         "cpu_held_pose_physics_fps": (n - 1) / float(np.median(held))}
  if calls:
    out["calls_ms"] = call_times(models, inputs, q0, calls)
  if batch:
    out.update(_batched(models, lib, inputs, batch, n, physics_sets))
  return out


def _batched(models, lib, inputs, batch: int, n: int,
             physics_sets=()) -> dict:
  """MJX frames/s of `batch` copies of the take; `physics_sets`:
  `PhysicsOptions` overrides (`key=value`), e.g. `mjx_impl=warp`."""
  from egokin.envs.dyna import DynaConfig, DynaEnv
  from egokin.model.scene import PhysicsOptions
  options = config_json.replace_from_strings(
      PhysicsOptions(warp_max_envs=batch), physics_sets)
  take = {k: jnp.asarray(v)[None] for k, v in inputs.items()}
  take["cam_pose_prev"] = jnp.concatenate(
      [take["cam_pose"][:, :1], take["cam_pose"][:, :-1]], 1)
  env = DynaEnv(lib.subset([0]), _pad(take, lib.max_len), models.uhc,
                models.kin_cfg, DynaConfig(objects=("chair",), physics=options))
  runner = estimate.make_batch_estimator(env, models, n - 1)
  clips = jnp.zeros(batch, jnp.int32)
  q0 = jnp.broadcast_to(lib.qpos[0, 0], (batch, C.NQ))
  t0 = time.perf_counter()
  jax.block_until_ready(runner(models.params, clips, q0))
  compile_s = time.perf_counter() - t0
  t0 = time.perf_counter()
  jax.block_until_ready(runner(models.params, clips, q0))
  t = time.perf_counter() - t0
  return {"batch": batch, "batched_fps": batch * (n - 1) / t,
          "batched_compile_s": compile_s,
          "batched_physics": dataclasses.asdict(options)}


def _pad(take, length):
  """(1, T, ...) inputs cut or padded (last frame repeated) to `length`."""
  return {k: jnp.concatenate(
      [v[:, :length], jnp.repeat(v[:, -1:], max(length - v.shape[1], 0), 1)],
      1) for k, v in take.items()}
