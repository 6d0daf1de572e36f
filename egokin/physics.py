"""One physics step, two backends: MJX (batched, jitted) and C MuJoCo (CPU).

A policy step applies the PD targets `ctrl` (69 joint angles for the position
actuators) and the root residual wrench (6 numbers in the heading frame:
force then torque, newtons and newton-metres) and advances `n_substeps`
physics steps (15 at 450 Hz = one 30 Hz policy step). Both backends run the
same model and the same arithmetic for the wrench, so that they can be
compared (tests/test_physics_parity.py) and a policy trained on MJX runs on
C MuJoCo unchanged.

Divergence: `diverged(qpos, qvel)` flags non-finite or exploding states; the
envs count and reset them instead of letting NaNs propagate.
"""

from __future__ import annotations

import copy
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from egokin._mjx import mjx

from egokin import rotations as rot

# |qvel| beyond this (rad/s or m/s) is a blown-up simulation.
MAX_ABS_QVEL = 1e3


def put_model(m: mujoco.MjModel, device=None) -> mjx.Model:
  """The MJX (JAX implementation) copy of a compiled model.

  A model whose `jacobian` option is "auto" gets dense constraint Jacobians
  on a GPU (35% more policy steps/s on an H100, docs/BENCHMARKS.md) and keeps
  MuJoCo's choice (sparse for nv = 75) elsewhere: on a 2-core CPU the dense
  MJX step of this model stalled.
  """
  device = device or jax.devices()[0]
  if (device.platform == "gpu"
      and m.opt.jacobian == mujoco.mjtJacobian.mjJAC_AUTO):
    m = copy.copy(m)
    m.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
  return mjx.put_model(m, device=device, impl="jax")


def make_mjx_data(mx: mjx.Model) -> mjx.Data:
  return mjx.make_data(mx, impl="jax")


def heading_wrench_to_world(root_quat: jnp.ndarray,
                            wrench: jnp.ndarray) -> jnp.ndarray:
  """Rotates a (..., 6) force+torque from the root's heading frame to world."""
  yaw = rot.heading_quat(root_quat)
  return jnp.concatenate([rot.quat_rotate(yaw, wrench[..., :3]),
                          rot.quat_rotate(yaw, wrench[..., 3:])], axis=-1)


def heading_wrench_to_world_np(root_quat: np.ndarray,
                               wrench: np.ndarray) -> np.ndarray:
  """numpy twin of `heading_wrench_to_world` for the C MuJoCo path (6,)."""
  w, x, y, z = root_quat
  # World-frame image of the body's forward axis (0, -1, 0), as in rotations.
  fx = -2.0 * (x * y - w * z)
  fy = -(1.0 - 2.0 * (x * x + z * z))
  yaw = np.arctan2(fx, -fy)  # heading 0 when forward is -y
  c, s = np.cos(yaw), np.sin(yaw)
  r = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
  return np.concatenate([r @ wrench[:3], r @ wrench[3:]])


def mjx_policy_step(mx: mjx.Model, d: mjx.Data, ctrl: jnp.ndarray,
                    root_wrench: jnp.ndarray, root_body: int = 1,
                    n_substeps: int = 15) -> mjx.Data:
  """Advances one MJX env by one policy step (pure; jit / vmap at the edge).

  Args:
    mx: the MJX model.
    d: the MJX data of one env.
    ctrl: (nu,) PD targets (joint angles, radians).
    root_wrench: (6,) residual force and torque on the root, heading frame.
    root_body: body id the wrench acts on (the pelvis).
    n_substeps: physics steps per policy step (static).
  """
  world = heading_wrench_to_world(d.qpos[3:7], root_wrench)
  xfrc = jnp.zeros_like(d.xfrc_applied).at[root_body].set(world)
  d = d.replace(ctrl=ctrl, xfrc_applied=xfrc)

  def body(d, _):
    return mjx.step(mx, d), None

  d, _ = jax.lax.scan(body, d, None, length=n_substeps)
  return d


def mujoco_policy_step(m: mujoco.MjModel, d: mujoco.MjData, ctrl: np.ndarray,
                       root_wrench: np.ndarray, root_body: int = 1,
                       n_substeps: int = 15) -> None:
  """The same policy step on C MuJoCo, in place on `d`."""
  d.ctrl[:] = ctrl
  d.xfrc_applied[:] = 0.0
  d.xfrc_applied[root_body] = heading_wrench_to_world_np(
      np.asarray(d.qpos[3:7]), np.asarray(root_wrench, dtype=np.float64))
  mujoco.mj_step(m, d, nstep=n_substeps)


def diverged(qpos: jnp.ndarray, qvel: jnp.ndarray,
             max_abs_qvel: float = MAX_ABS_QVEL) -> jnp.ndarray:
  """True where a state is non-finite or its velocities exploded (...,)."""
  finite = jnp.all(jnp.isfinite(qpos), -1) & jnp.all(jnp.isfinite(qvel), -1)
  return ~finite | jnp.any(jnp.abs(qvel) > max_abs_qvel, -1)


@functools.partial(jax.jit, static_argnames=("root_body", "n_substeps"))
def batched_policy_step(mx: mjx.Model, d: mjx.Data, ctrl: jnp.ndarray,
                        root_wrench: jnp.ndarray, root_body: int = 1,
                        n_substeps: int = 15) -> mjx.Data:
  """`mjx_policy_step` vmapped over a leading batch of envs, jitted."""
  step = functools.partial(mjx_policy_step, root_body=root_body,
                           n_substeps=n_substeps)
  return jax.vmap(step, in_axes=(None, 0, 0, 0))(mx, d, ctrl, root_wrench)
