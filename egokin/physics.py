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

import contextlib
import copy
import functools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from egokin._mjx import mjx

from egokin import rotations as rot
from egokin import warp_factor

# |qvel| beyond this (rad/s or m/s) is a blown-up simulation.
MAX_ABS_QVEL = 1e3


IMPLS = ("jax", "warp")


WARP_GRAPH_MODES = ("auto", "WARP", "WARP_STAGED", "WARP_STAGED_EX", "NONE")

# MuJoCo Warp factors the mass matrix per kinematic tree: scalar Cholesky up
# to 6 dofs, tile (dense) Cholesky up to this many, sparse LDL above (its
# types.M_BLOCK_DENSE_MAX). The humanoid is one tree of 75 dofs.
WARP_DENSE_MASS_MAX = 64


@contextlib.contextmanager
def _warp_dense_mass_max(n: int):
  """MuJoCo Warp's dense-factor limit set to `n` while its model or data
  is made (both read the same per-tree layout)."""
  from mujoco.mjx.third_party.mujoco_warp._src import types as wtypes  # pylint: disable=import-outside-toplevel
  old = wtypes.M_BLOCK_DENSE_MAX
  wtypes.M_BLOCK_DENSE_MAX = int(n)
  try:
    yield
  finally:
    wtypes.M_BLOCK_DENSE_MAX = old


def put_model_for(m: mujoco.MjModel, options, impl: str | None = None,
                  device=None) -> mjx.Model:
  """`put_model` with a `PhysicsOptions`' implementation and Warp settings
  (`impl` overrides `options.mjx_impl`)."""
  return put_model(m, device=device, impl=impl or options.mjx_impl,
                   graph_mode=options.warp_graph_mode,
                   graph_conditional=options.warp_graph_conditional,
                   dense_mass_max=options.warp_dense_mass_max,
                   fused_factor=options.warp_fused_factor)


def put_model(m: mujoco.MjModel, device=None, impl: str = "jax",
              graph_mode: str = "auto",
              graph_conditional: bool = True,
              dense_mass_max: int = WARP_DENSE_MASS_MAX,
              fused_factor: int = warp_factor.BLOCK_DIM) -> mjx.Model:
  """The MJX copy of a compiled model, in MJX's JAX or Warp implementation.

  `impl="jax"` (the default everywhere): a model whose `jacobian` option is
  "auto" gets dense constraint Jacobians on a GPU (35% more policy steps/s on
  an H100, docs/BENCHMARKS.md) and keeps MuJoCo's choice (sparse for
  nv = 75) elsewhere: on a 2-core CPU the dense MJX step of this model
  stalled. `impl="warp"`: MuJoCo Warp's kernels behind the same `mjx.step`
  (needs the `warp-lang` package, `pip install egokin[warp]`); its data
  comes from `make_mjx_data(mx, m, max_envs)`, and `graph_mode` (one of
  WARP_GRAPH_MODES, `PhysicsOptions.warp_graph_mode`) picks how its CUDA
  graphs are captured ("auto": MJX's own choice, the only one that runs on
  a CPU), and `graph_conditional` (`PhysicsOptions.warp_graph_conditional`)
  whether the solver loops in a CUDA graph while node (True, MuJoCo Warp's
  default) or runs its `iterations` passes unrolled, and `dense_mass_max`
  (`PhysicsOptions.warp_dense_mass_max`) up to how many dofs a kinematic
  tree's mass matrix is factored densely (tile Cholesky) rather than by
  sparse LDL, and `fused_factor` (`PhysicsOptions.warp_fused_factor`)
  whether that sparse LDL runs as egokin's one fused kernel with this many
  threads a world on a GPU (`egokin.warp_factor`) or, at 0, as MuJoCo
  Warp's kernel per tree depth; the JAX implementation ignores all four.
  """
  _check_impl(impl)
  device = device or jax.devices()[0]
  if impl == "warp":
    if graph_mode not in WARP_GRAPH_MODES:
      raise ValueError(f"Warp graph mode {graph_mode!r}: expected one of "
                       f"{WARP_GRAPH_MODES} (PhysicsOptions.warp_graph_mode)")
    mode = None  # "auto": MJX decides (an explicit WARP fails on a CPU)
    if graph_mode != "auto":
      import warp
      mode = getattr(warp.JaxCallableGraphMode, graph_mode)
    if int(dense_mass_max) < 0:
      raise ValueError(f"dense_mass_max {dense_mass_max}: expected >= 0 "
                       "(PhysicsOptions.warp_dense_mass_max)")
    if int(fused_factor) < 0:
      raise ValueError(f"fused_factor {fused_factor}: expected >= 0 threads "
                       "(PhysicsOptions.warp_fused_factor; 0: MuJoCo Warp's "
                       "own factor)")
    with _warp_dense_mass_max(dense_mass_max):
      mx = mjx.put_model(m, device=device, impl="warp", graph_mode=mode)
    mx = _quiet_iterations(mx)
    warp_factor.install(mx, m, threads=int(fused_factor), device=device)
    if not graph_conditional:
      mx = mx.replace(opt=mx.opt.replace(
          _impl=mx.opt._impl.replace(graph_conditional=False)))
    return mx
  if (device.platform == "gpu"
      and m.opt.jacobian == mujoco.mjtJacobian.mjJAC_AUTO):
    m = copy.copy(m)
    m.opt.jacobian = mujoco.mjtJacobian.mjJAC_DENSE
  return mjx.put_model(m, device=device, impl="jax")


def _quiet_iterations(mx: mjx.Model) -> mjx.Model:
  """MuJoCo Warp prints a line whenever Newton or its line search stops at
  its iteration cap; egokin's 4 / 8 iterations are deliberate caps (C MuJoCo
  and MJX's JAX implementation stop there silently), so those two warnings
  are turned off. Its overflow warnings (contacts, constraint rows) stay on."""
  from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
  opt = mx.opt
  caps = int(OverflowType.ITERATIONS) | int(OverflowType.LS_ITERATIONS)
  flags = int(opt._impl.warn_overflow) & ~caps
  return mx.replace(opt=opt.replace(_impl=opt._impl.replace(
      warn_overflow=flags)))


def _check_impl(impl: str) -> None:
  if impl not in IMPLS:
    raise ValueError(f"MJX implementation {impl!r}: expected one of {IMPLS}")
  if impl == "warp":
    try:
      import warp  # noqa: F401
    except ImportError as e:
      raise ImportError(
          "impl='warp' needs the warp-lang package (pip install "
          "'egokin[warp]', warp-lang==1.18.0 for mujoco-mjx 3.17)") from e


def jax_data_sizes(model) -> dict:
  """{'contacts': candidate contacts, 'rows': constraint rows} that MJX's
  JAX implementation allocates for `model` (a compiled `mujoco.MjModel` or
  a JAX-implementation `mjx.Model`): the shapes its solver works on, and an
  upper bound on what any step of this model can need."""
  if not isinstance(model, mujoco.MjModel) and impl_name(model) != "jax":
    raise ValueError("jax_data_sizes: expected a mujoco.MjModel or a JAX "
                     f"mjx.Model, got a {impl_name(model)!r} mjx.Model; "
                     "pass the compiled mujoco.MjModel instead")
  impl = mjx.make_data(model, impl="jax")._impl  # mjx 3.17: arrays on _impl
  return {"contacts": int(impl.contact.dist.shape[0]),
          "rows": int(impl.efc_J.shape[0])}


def make_mjx_data(mx: mjx.Model, m: mujoco.MjModel | None = None,
                  max_envs: int = 1) -> mjx.Data:
  """One env's MJX data at the model's qpos0, to be broadcast over envs.

  The Warp implementation sizes its buffers when the data is made: contacts
  for up to `max_envs` envs together (a batch shares one contact buffer,
  which `vmap` leaves unbatched; `check_batch` guards it) and constraint
  rows per env. Both are set to `jax_data_sizes(m)` (MJX's JAX
  implementation's candidate contacts and rows, an upper bound), so no
  contact is ever dropped; it needs the compiled model `m`.
  """
  if impl_name(mx) == "jax":
    return mjx.make_data(mx, impl="jax")
  if m is None:
    raise ValueError("make_mjx_data: the Warp implementation needs the "
                     "compiled mujoco.MjModel (argument m)")
  sizes = jax_data_sizes(m)
  with _warp_dense_mass_max(_dense_mass_max_of(mx, m)):
    return mjx.make_data(m, impl="warp",
                         naconmax=max(1, sizes["contacts"] * max_envs),
                         njmax=max(1, sizes["rows"]))


def _dense_mass_max_of(mx: mjx.Model, m: mujoco.MjModel) -> int:
  """The dense-factor limit `put_model` made the Warp model `mx` with: its
  largest factor tile (every tree up to the limit got one, so the layout of
  this value is the model's), checked against the model's layout; the
  data's factor buffer must follow it."""
  from mujoco.mjx.third_party.mujoco_warp._src import io as wio  # pylint: disable=import-outside-toplevel
  n = max([int(t.size) for t in mx._impl.M_tiles] + [0])
  with _warp_dense_mass_max(n):
    layout = wio.m_block_layout(m)
  if not np.array_equal(layout["dof_adr"],
                        np.asarray(mx._impl.qLD_block_adr)):
    raise ValueError("make_mjx_data: the Warp model's mass-matrix layout "
                     "is not one m's trees give; make the model with "
                     "physics.put_model from this m")
  return n


def check_batch(options, num_envs: int) -> None:
  """Refuses a batch larger than a Warp model's contact buffer was sized
  for (`PhysicsOptions.warp_max_envs`): MuJoCo Warp would drop the contacts
  that do not fit. Nothing to check for the JAX implementation."""
  if (options.mjx_impl == "warp"
      and int(num_envs) > int(options.warp_max_envs)):
    raise ValueError(
        f"{num_envs} envs in one batch, but physics.warp_max_envs is "
        f"{options.warp_max_envs} (MuJoCo Warp's shared contact buffer); "
        f"raise it, e.g. --set env.physics.warp_max_envs={num_envs}")


def check_env_batch(env, num_envs: int) -> None:
  """`check_batch` for an env with a `cfg.physics` (the imitation, Alg. 2
  and EgoPose envs); other envs pass."""
  options = getattr(getattr(env, "cfg", None), "physics", None)
  if options is not None and hasattr(options, "mjx_impl"):
    check_batch(options, num_envs)


def impl_name(x) -> str:
  """"jax" or "warp": the implementation of an MJX model or data."""
  return getattr(x.impl, "value", x.impl)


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


def root_xfrc(d: mjx.Data, root_wrench: jnp.ndarray,
              root_body: int) -> jnp.ndarray:
  """xfrc_applied (nbody, 6) of a policy step: the heading-frame root wrench
  in world coordinates on `root_body`, zero elsewhere (held for the step's
  substeps)."""
  world = heading_wrench_to_world(d.qpos[3:7], root_wrench)
  return jnp.zeros_like(d.xfrc_applied).at[root_body].set(world)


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
  d = d.replace(ctrl=ctrl,
                xfrc_applied=root_xfrc(d, root_wrench, root_body))

  def body(d, _):
    return mjx.step(mx, d), None

  d, _ = jax.lax.scan(body, d, None, length=n_substeps)
  return d


def mujoco_policy_step(m: mujoco.MjModel, d: mujoco.MjData, ctrl: np.ndarray,
                       root_wrench: np.ndarray, root_body: int = 1,
                       n_substeps: int = 15) -> None:
  """The same policy step on C MuJoCo, in place on `d`.

  C MuJoCo resets a state whose positions, velocities or accelerations it
  finds bad (its mj_checkPos / Vel / Acc, with a warning) to the model's
  rest pose and time 0: a blow-up would come back as a humanoid standing
  at the origin. So a step during which C MuJoCo warned of such a state
  leaves NaN in qpos and qvel instead, which every caller's divergence
  check (`diverged_np`) counts.
  """
  before = _bad_state_warnings(d)
  d.ctrl[:] = ctrl
  d.xfrc_applied[:] = 0.0
  d.xfrc_applied[root_body] = heading_wrench_to_world_np(
      np.asarray(d.qpos[3:7]), np.asarray(root_wrench, dtype=np.float64))
  mujoco.mj_step(m, d, nstep=n_substeps)
  if _bad_state_warnings(d) > before:
    d.qpos[:] = np.nan
    d.qvel[:] = np.nan


_BAD_STATE = (mujoco.mjtWarning.mjWARN_BADQPOS,
              mujoco.mjtWarning.mjWARN_BADQVEL,
              mujoco.mjtWarning.mjWARN_BADQACC)
# MujocoBatch steps its states this far ahead on the clock, so that C
# MuJoCo's reset (to time 0) shows in the time it returns.
_CLOCK_OFFSET = 1.0e4


def _bad_state_warnings(d: mujoco.MjData) -> int:
  return sum(int(d.warning[w].number) for w in _BAD_STATE)


def diverged(qpos: jnp.ndarray, qvel: jnp.ndarray,
             max_abs_qvel: float = MAX_ABS_QVEL) -> jnp.ndarray:
  """True where a state is non-finite or its velocities exploded (...,)."""
  finite = jnp.all(jnp.isfinite(qpos), -1) & jnp.all(jnp.isfinite(qvel), -1)
  return ~finite | jnp.any(jnp.abs(qvel) > max_abs_qvel, -1)


def diverged_np(qpos: np.ndarray, qvel: np.ndarray,
                max_abs_qvel: float = MAX_ABS_QVEL) -> np.ndarray | bool:
  """`diverged` on the host, for the C MuJoCo loops (estimation, replay,
  evaluation): the same rule, so both backends call the same state a
  divergence."""
  qpos, qvel = np.asarray(qpos), np.asarray(qvel)
  finite = np.all(np.isfinite(qpos), -1) & np.all(np.isfinite(qvel), -1)
  out = ~finite | np.any(np.abs(qvel) > max_abs_qvel, -1)
  return bool(out) if out.ndim == 0 else out


@functools.partial(jax.jit, static_argnames=("root_body", "n_substeps"))
def batched_policy_step(mx: mjx.Model, d: mjx.Data, ctrl: jnp.ndarray,
                        root_wrench: jnp.ndarray, root_body: int = 1,
                        n_substeps: int = 15) -> mjx.Data:
  """`mjx_policy_step` vmapped over a leading batch of envs, jitted."""
  step = functools.partial(mjx_policy_step, root_body=root_body,
                           n_substeps=n_substeps)
  return jax.vmap(step, in_axes=(None, 0, 0, 0))(mx, d, ctrl, root_wrench)


class MujocoBatch:
  """Policy steps of a batch of envs on C MuJoCo, for jitted code.

  The CPU backend of the envs (`ImitationConfig.backend = "mujoco"`): on a
  CPU, C MuJoCo steps this humanoid ~12x faster than MJX does (911 against
  73 policy steps/s on 2 cores, `egokin bench physics`, docs/BENCHMARKS.md),
  so the envs keep their jitted, vmapped form and hand
  only the physics to C MuJoCo through `jax.pure_callback`
  (`mujoco_callback_policy_step`). The envs of a call are stepped on a
  `mujoco.rollout` thread pool (the GIL released), `nthread` threads.

  The state crosses in float32 (the envs' precision) and is stepped in
  float64. Each policy step starts the constraint solver cold
  (`qacc_warmstart` zero, as `mujoco.rollout` returns no final warm start);
  with that the result equals `mujoco_policy_step` from a zero warm start
  (tests/test_imitation_env.py::test_mujoco_backend_is_c_mujoco).
  """

  def __init__(self, m: mujoco.MjModel, nthread: int | None = None,
               n_substeps: int = 15):
    import os  # pylint: disable=import-outside-toplevel
    from mujoco import rollout  # pylint: disable=import-outside-toplevel
    self.model = m
    self.n_substeps = int(n_substeps)
    self.nthread = int(nthread or os.cpu_count() or 1)
    self._datas = [mujoco.MjData(m) for _ in range(self.nthread)]
    self._pool = rollout.Rollout(nthread=self.nthread)
    s = mujoco.mjtState
    self._state_spec = s.mjSTATE_FULLPHYSICS
    self._nstate = mujoco.mj_stateSize(m, self._state_spec)
    # Offsets of time, qpos, qvel in a full-physics state (bit order).
    self._qpos_at = mujoco.mj_stateSize(m, s.mjSTATE_TIME)
    self._qvel_at = self._qpos_at + m.nq
    self._control_spec = (s.mjSTATE_CTRL | s.mjSTATE_XFRC_APPLIED
                          | s.mjSTATE_MOCAP_POS | s.mjSTATE_MOCAP_QUAT)

  def __del__(self):
    pool = getattr(self, "_pool", None)
    if pool is not None:
      pool.close()

  def step(self, time, qpos, qvel, ctrl, xfrc, mocap_pos, mocap_quat):
    """numpy (B, ...) state and controls -> (qpos (B, nq), qvel (B, nv)),
    float32, after `n_substeps` physics steps with the controls held."""
    m = self.model
    b = qpos.shape[0]
    state = np.zeros((b, self._nstate))
    state[:, 0] = np.asarray(time) + _CLOCK_OFFSET  # see below
    state[:, self._qpos_at:self._qvel_at] = qpos
    state[:, self._qvel_at:self._qvel_at + m.nv] = qvel
    control = np.concatenate(
        [ctrl.reshape(b, -1), xfrc.reshape(b, -1),
         mocap_pos.reshape(b, -1), mocap_quat.reshape(b, -1)],
        axis=1).astype(np.float64)[:, None]
    out, _ = self._pool.rollout(
        m, self._datas, state, control,
        control_spec=self._control_spec, nstep=self.n_substeps,
        initial_warmstart=np.zeros((b, m.nv)))
    last = out[:, -1]
    q = last[:, self._qpos_at:self._qvel_at].astype(np.float32)
    v = last[:, self._qvel_at:self._qvel_at + m.nv].astype(np.float32)
    # A state C MuJoCo reset (`mujoco_policy_step`) restarted its clock at
    # 0, far below the offset: it comes back NaN.
    bad = last[:, 0] < _CLOCK_OFFSET
    q[bad], v[bad] = np.nan, np.nan
    return q, v


def mujoco_callback_policy_step(batch: MujocoBatch, d: mjx.Data,
                                ctrl: jnp.ndarray, root_wrench: jnp.ndarray,
                                root_body: int = 1) -> mjx.Data:
  """`mjx_policy_step` with the physics on C MuJoCo (`MujocoBatch`).

  Pure from JAX's side (`jax.pure_callback`); under `vmap` the callback
  receives the whole batch at once. Only qpos, qvel, ctrl, xfrc_applied,
  time and a zeroed qacc_warmstart of `d` change.
  """
  xfrc = root_xfrc(d, root_wrench, root_body)
  shapes = (jax.ShapeDtypeStruct(d.qpos.shape, jnp.float32),
            jax.ShapeDtypeStruct(d.qvel.shape, jnp.float32))

  def host(time, qpos, qvel, ctrl, xfrc, mpos, mquat):
    # Any leading batch dims (none, envs, seeds x envs, ...) -> one.
    lead = np.shape(qpos)[:-1]
    n = int(np.prod(lead))
    rows = [np.asarray(x, np.float64).reshape(n, -1)
            for x in (time, qpos, qvel, ctrl, xfrc, mpos, mquat)]
    q, v = batch.step(rows[0][:, 0], *rows[1:])
    return q.reshape(lead + q.shape[1:]), v.reshape(lead + v.shape[1:])

  qpos, qvel = jax.pure_callback(
      host, shapes, d.time, d.qpos, d.qvel, ctrl, xfrc, d.mocap_pos,
      d.mocap_quat, vmap_method="broadcast_all")
  dt = batch.model.opt.timestep * batch.n_substeps
  return d.replace(qpos=qpos, qvel=qvel, ctrl=ctrl, xfrc_applied=xfrc,
                   time=d.time + dt,
                   qacc_warmstart=jnp.zeros_like(d.qacc_warmstart))
