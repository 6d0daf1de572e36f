"""C MuJoCo vs MJX on the same model, state and controls.

Three scenarios with contacts, all in the chair scene so that MJX compiles
once and runs them as one batch:
- `stand`: the rest pose on the floor, PD targets at the rest pose;
- `fall`: standing, pushed forward and pitched, so it topples onto the floor;
- `sit`: hips and knees at 90 degrees, dropped 1 cm onto the chair seat.

`qpos_error` is the max over qpos entries of |q_C - q_MJX| after each policy
step (the root quaternion's sign aligned first). C MuJoCo runs in float64,
MJX in float32, as on an accelerator.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from egokin import kinematics, physics
from egokin.model import build_scene
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.model.scene import PhysicsOptions

SCENARIOS = ("stand", "fall", "sit")
CHAIR_POSE = (0.0, -1.5, 0.0, 1.0, 0.0, 0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class Scenario:
  name: str
  qpos: np.ndarray  # (nq,)
  qvel: np.ndarray  # (nv,)
  ctrl: np.ndarray  # (69,) held for the whole run


def _joint(q: np.ndarray, body: str, axis: str, value: float) -> None:
  q[7 + 3 * (C.MJ_NAMES.index(body) - 1) + "zyx".index(axis)] = value


def make_scenarios(nq: int, nv: int) -> list[Scenario]:
  out = []
  rest = kinematics.rest_qpos().astype(np.float64)
  # stand
  q = np.zeros(nq); q[:76] = rest
  out.append(Scenario("stand", q, np.zeros(nv), rest[7:].copy()))
  # fall: from standing, feet on the floor, pitched forward and pushed; the
  # PD targets hold the rest pose, so it topples onto the floor.
  q = np.zeros(nq); q[:76] = rest
  v = np.zeros(nv); v[1] = -1.0; v[3] = -3.0
  out.append(Scenario("fall", q, v, rest[7:].copy()))
  # sit: pelvis above the seat, thighs forward, shins down
  q = np.zeros(nq); q[:76] = rest
  for side in "LR":
    _joint(q, f"{side}_Hip", "x", -np.pi / 2)
    _joint(q, f"{side}_Knee", "x", np.pi / 2)
    _joint(q, f"{side}_Shoulder", "z", 0.0)
  seat_top = 2 * objs.CHAIR_SEAT_HALF[2]
  # Forward on the seat so that the back clears the backrest.
  q[0:3] = [CHAIR_POSE[0], CHAIR_POSE[1] - 0.06, seat_top + 0.174 + 0.01]
  out.append(Scenario("sit", q, np.zeros(nv), q[7:76].copy()))
  return out


def _align_quat(qc: np.ndarray, qm: np.ndarray) -> np.ndarray:
  qm = qm.copy()
  flip = np.sum(qc[..., 3:7] * qm[..., 3:7], -1) < 0
  qm[flip, 3:7] *= -1
  return qm


def run_c(m: mujoco.MjModel, scenarios, n_steps: int, n_substeps: int):
  """(S, n_steps, nq) qpos trajectories on C MuJoCo."""
  out = np.zeros((len(scenarios), n_steps, m.nq))
  d = mujoco.MjData(m)
  zero = np.zeros(6)
  for s, sc in enumerate(scenarios):
    mujoco.mj_resetData(m, d)
    d.qpos[:], d.qvel[:] = sc.qpos, sc.qvel
    mujoco.mj_forward(m, d)
    for t in range(n_steps):
      physics.mujoco_policy_step(m, d, sc.ctrl, zero, n_substeps=n_substeps)
      out[s, t] = d.qpos
  return out


@functools.lru_cache(maxsize=4)
def _mjx_rollout_fn(n_steps: int, n_substeps: int):
  def rollout(mx, d, ctrl):
    def step(d, _):
      d = physics.mjx_policy_step(mx, d, ctrl, jnp.zeros(6),
                                  n_substeps=n_substeps)
      return d, d.qpos
    _, qs = jax.lax.scan(step, d, None, length=n_steps)
    return qs
  return jax.jit(jax.vmap(rollout, in_axes=(None, 0, 0)))


def run_mjx(m: mujoco.MjModel, scenarios, n_steps: int, n_substeps: int,
            dtype=jnp.float32, options: PhysicsOptions = PhysicsOptions()):
  """MJX's qpos (S, n_steps, nq) of the scenarios, in the implementation
  and with the Warp settings of `options`."""
  mx = physics.put_model_for(m, options)
  d0 = physics.make_mjx_data(mx, m, max_envs=len(scenarios))

  def init(qpos, qvel):
    return d0.replace(qpos=qpos, qvel=qvel)

  qpos = jnp.asarray(np.stack([s.qpos for s in scenarios]), dtype)
  qvel = jnp.asarray(np.stack([s.qvel for s in scenarios]), dtype)
  ctrl = jnp.asarray(np.stack([s.ctrl for s in scenarios]), dtype)
  d = jax.vmap(init)(qpos, qvel)
  return np.asarray(_mjx_rollout_fn(n_steps, n_substeps)(mx, d, ctrl))


def measure(options: PhysicsOptions = PhysicsOptions(), n_steps: int = 30,
            scenarios: tuple[str, ...] = SCENARIOS, dtype=jnp.float32) -> dict:
  """qpos error C vs MJX per scenario and policy step: {name: (n_steps,)}."""
  scene = build_scene(["chair"], {"chair": CHAIR_POSE}, options)
  m = scene.model
  sc = [s for s in make_scenarios(m.nq, m.nv) if s.name in scenarios]
  qc = run_c(m, sc, n_steps, options.n_substeps)
  qm = _align_quat(qc, run_mjx(m, sc, n_steps, options.n_substeps, dtype,
                                   options))
  err = np.abs(qc - qm).max(-1)  # (S, n_steps)
  return {"qpos_error": {s.name: err[i] for i, s in enumerate(sc)},
          "c_qpos": qc, "mjx_qpos": qm, "scenarios": [s.name for s in sc]}


def env_step_error(options: PhysicsOptions = PhysicsOptions(), envs: int = 8,
                   steps: int = 5, clips: int = 4, seed: int = 0) -> dict:
  """The UHC env on MJX against the same env on C MuJoCo (`backend=
  "mujoco"`), from the same episode starts (frames of synthetic walk, run,
  crouch and step clips with their reference velocities, a share of
  standing starts), zero actions (PD targets at the reference's next
  frames): {"qpos_error": (steps, envs) max-abs qpos difference after each
  policy step}. Unlike the scenarios above, these starts put feet at the
  floor's height exactly (the reference's contact frames), where a contact
  is on or off by float rounding, so a step's outcome can differ by
  centimetres between implementations."""
  # pylint: disable=import-outside-toplevel
  from egokin.bench import uhc as bench_uhc
  from egokin.envs.imitation import ImitationConfig
  # pylint: enable=import-outside-toplevel
  options = dataclasses.replace(options, warp_max_envs=envs)
  keys = jax.random.split(jax.random.PRNGKey(seed), envs)
  out = {}
  for name, backend in (("mjx", "mjx"), ("c", "mujoco")):
    env = bench_uhc.make_env((), clips=clips, seed=seed, config=ImitationConfig(
        physics=options, backend=backend))
    s = jax.vmap(env.reset)(keys)
    step = jax.jit(jax.vmap(env.step))
    zero = jnp.zeros((envs, env.action_size))
    qs = []
    for _ in range(steps):
      s = step(s, zero)
      qs.append(np.asarray(s.data.qpos[:, :C.NQ], np.float64))
    out[name] = np.stack(qs)
  return {"qpos_error": np.abs(out["mjx"] - out["c"]).max(-1)}
