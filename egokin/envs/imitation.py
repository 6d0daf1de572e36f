"""The UHC imitation env: the MJX humanoid tracks clips of a motion library.

One env, pure and functional (`reset(key) -> State`, `step(State, action) ->
State`; vmap at the edge), following `egokin.envs.base`:

- Episode start: a start slot (clip, frame window) drawn from `sample_logits`
  (adaptive sampling) or uniformly; the humanoid starts in the clip's pose
  and velocity at that frame, or, with probability `standing_start_prob` at a
  clip's first frame, standing still (legs straight) at the clip's root
  position and heading. Objects of the clip are placed (mocap poses; the push
  box's free joint); absent objects are parked far away.
- Action (75): 69 residuals added to the target's joint angles give the PD
  targets; 6 numbers times `residual_force_scale`, clipped to
  +-`residual_force_limit`, are the root force and torque in the heading
  frame (the authors' implicit residual force control).
- Observation (heading frame of the current root): see `observe`.
- Reward: `egokin.envs.rewards`, each term logged as `reward/<name>`.
- Target noise (`target_noise` > 0, off by default): the target the
  policy sees, tracks and is rewarded against is the clip's pose with its
  69 joint angles moved by a per-env offset, an AR(1) process of
  correlation time `target_noise_tau` frames and stationary std
  `target_noise` x u rad, u ~ U(0, 1) drawn per episode (so some episodes
  are nearly clean). This is the kind of error a kinematic policy's
  proposals carry (the shipped supervised policy's joint angles on
  held-out takes: RMS ~0.1 rad, up to 0.3 rad at the hips and shoulders,
  lag-5 autocorrelation ~0.35; docs/UHC.md): a controller trained with it
  learns to stay up under imperfect targets. The offset and u live in
  `info['target_offset']` / `info['noise_scale']`.
- Termination: mean body-position error to the target > `fall_distance`
  (a fall) or a diverged simulation (counted in `metrics['diverged']`);
  truncation at the clip's last frame or `max_episode_steps`.

Physics backend (`ImitationConfig.backend`): "mjx" steps MJX (any device);
"mujoco" hands each policy step of the whole batch to C MuJoCo through a
host callback (`physics.MujocoBatch`), ~12x faster than MJX on a CPU; the
observation, reward and resets stay jitted either way.

Body positions and orientations of the simulated humanoid come from
`kinematics.forward_kinematics(qpos)`, which is exact for the current qpos
(mjData's xpos lag one substep behind qpos after `mj_step`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from egokin import kinematics, physics
from egokin import rotations as rot
from egokin.envs import rewards
from egokin.envs.base import State
from egokin.model import build_scene
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.model.scene import PhysicsOptions, Scene
from egokin.motion.library import MotionLibrary

PARK_POSITION = (60.0, 60.0, 0.0)  # where absent objects wait
SLOT_STRIDE = 30  # frames per start slot (1 s)


@dataclasses.dataclass(frozen=True)
class ImitationConfig:
  """Settings of the imitation env (FACTS defaults)."""

  objects: tuple[str, ...] = ("chair", "box", "obstacle", "platform")
  physics: PhysicsOptions = PhysicsOptions()
  reward: rewards.RewardConfig = rewards.RewardConfig()
  fall_distance: float = 0.5
  max_episode_steps: int = 300
  standing_start_prob: float = 0.3
  residual_force_scale: float = 100.0
  residual_force_limit: float = 100.0
  slot_stride: int = SLOT_STRIDE
  backend: str = "mjx"  # or "mujoco": C MuJoCo physics (CPU runs)
  target_noise: float = 0.0  # rad, std of the targets' joint-angle offset
  target_noise_tau: float = 5.0  # frames, the offset's correlation time


BACKENDS = ("mjx", "mujoco")


def _slots(lib: MotionLibrary, stride: int) -> tuple[np.ndarray, np.ndarray]:
  """Start slots: (clip, first frame) every `stride` frames of each clip."""
  clip, frame = [], []
  for i, n in enumerate(np.asarray(lib.lengths)):
    for f in range(0, max(int(n) - 1, 1), stride):
      clip.append(i)
      frame.append(f)
  return np.asarray(clip, np.int32), np.asarray(frame, np.int32)


def observe(qpos, qvel, ref_qpos, ref_body_pos, ref_body_quat) -> jnp.ndarray:
  """Agent-centric observation (heading frame of the current root).

  Current: root height, heading-free root orientation (6-D), joint angles
  (69), root linear and angular velocity in the heading frame, joint
  velocities (69). Target: root height, heading-free orientation, joint
  angles, relative heading (sin, cos), root offset in the heading frame.
  Differences (D_diff): wrapped joint angles (69), body positions relative to
  the current root (current, target and their difference, 3 x 72), body
  orientations relative to the current heading (6-D difference, 144).
  """
  root_q = qpos[3:7]
  hq = rot.heading_quat(root_q)
  to_local = lambda v: rot.quat_rotate_inv(hq, v)  # noqa: E731
  pos, quat = kinematics.forward_kinematics(qpos)
  cur = jnp.concatenate([
      qpos[2:3], rot.quat_to_rot6d(rot.remove_heading(root_q)), qpos[7:],
      to_local(qvel[:3]), to_local(rot.quat_rotate(root_q, qvel[3:6])),
      qvel[6:]])
  ref_root_q = ref_qpos[3:7]
  dh = rot.get_heading(ref_root_q) - rot.get_heading(root_q)
  tgt = jnp.concatenate([
      ref_qpos[2:3], rot.quat_to_rot6d(rot.remove_heading(ref_root_q)),
      ref_qpos[7:], jnp.stack([jnp.sin(dh), jnp.cos(dh)]),
      to_local(ref_qpos[:3] - qpos[:3])])
  rel_cur = to_local(pos - qpos[:3])
  rel_ref = to_local(ref_body_pos - qpos[:3])
  hq_inv = rot.quat_conj(hq)
  q_cur = rot.quat_mul(hq_inv, quat)
  q_ref = rot.quat_mul(hq_inv, ref_body_quat)
  q_diff = rot.quat_to_rot6d(rot.quat_mul(q_ref, rot.quat_conj(q_cur)))
  diff = jnp.concatenate([
      rot.wrap_angle(ref_qpos[7:] - qpos[7:]), rel_cur.ravel(),
      rel_ref.ravel(), (rel_ref - rel_cur).ravel(), q_diff.ravel()])
  return jnp.concatenate([cur, tgt, diff])


def residual_controls(action, target_joints, force_scale: float,
                      force_limit: float):
  """The UHC's action mapping: PD targets = target joint angles (69,) + the
  first 69 numbers; root wrench (6,, heading frame) = the last 6 times
  `force_scale`, clipped to +-`force_limit`."""
  ctrl = target_joints + action[:C.NU]
  wrench = jnp.clip(action[C.NU:] * force_scale, -force_limit, force_limit)
  return ctrl, wrench


class ImitationEnv:
  """The UHC env over a `MotionLibrary` (see the module docstring)."""

  def __init__(self, library: MotionLibrary,
               config: ImitationConfig = ImitationConfig(),
               scene: Scene | None = None):
    if config.backend not in BACKENDS:
      raise ValueError(f"ImitationConfig.backend: {config.backend!r}, "
                       f"expected one of {BACKENDS}")
    if config.target_noise < 0 or config.target_noise_tau <= 0:
      raise ValueError(
          "ImitationConfig: target_noise must be >= 0 and target_noise_tau "
          f"> 0, got {config.target_noise} and {config.target_noise_tau}")
    self._noisy = config.target_noise > 0
    # AR(1) factor per policy step for the correlation time (frames).
    self._noise_a = float(np.exp(-1.0 / config.target_noise_tau))
    self.cfg = config
    self.library = library
    self.scene = scene or build_scene(config.objects, options=config.physics)
    m = self.scene.model
    opt = config.physics
    # C MuJoCo physics keeps its state in MJX's JAX data container.
    impl = opt.mjx_impl if config.backend == "mjx" else "jax"
    self.mx = physics.put_model_for(m, opt, impl=impl)
    self._cpu = (physics.MujocoBatch(m, n_substeps=opt.n_substeps)
                 if config.backend == "mujoco" else None)
    self._data0 = physics.make_mjx_data(self.mx, m, opt.warp_max_envs)
    ids = self.scene.ids
    self._root_body = int(ids.pelvis)
    self._body_mass = jnp.asarray(m.body_mass[ids.body], jnp.float32)
    self._ee = np.asarray(C.END_EFFECTORS)
    self._nq_h, self._nv_h = C.NQ, C.NV
    # Objects: mocap slot per present object, class ids, box addresses.
    self._mocap_of_class = np.full(4, -1, np.int32)
    for name in self.scene.objects:
      info = objs.OBJECTS[name]
      self._mocap_of_class[info.class_id] = ids.object_mocap[name]
    self._box_q, self._box_v = ids.box_qpos_adr, ids.box_qvel_adr
    slot_clip, slot_frame = _slots(library, config.slot_stride)
    self._slot_clip = jnp.asarray(slot_clip)
    self._slot_frame = jnp.asarray(slot_frame)
    self.num_starts = int(slot_clip.shape[0])
    self.observation_size = int(self._observe_state(
        jnp.asarray(kinematics.rest_qpos()), jnp.zeros(C.NV),
        jnp.int32(0), jnp.int32(0)).shape[0])
    self.action_size = C.NU + 6

  # --- episode starts -------------------------------------------------------

  def _sample_start(self, key, sample_logits):
    k_slot, k_off, k_first, k_stand = jax.random.split(key, 4)
    if sample_logits is None:
      slot = jax.random.randint(k_slot, (), 0, self.num_starts)
    else:
      slot = jax.random.categorical(k_slot, sample_logits)
    clip = self._slot_clip[slot]
    last = jnp.maximum(self.library.lengths[clip] - 2, 0)
    first = self._slot_frame[slot]
    # Uniform over the slot's own frames: a clip's last slot is shorter than
    # the stride, and clamping an offset drawn over the whole stride would
    # pile its starts on the last frame (one-step episodes).
    span = jnp.clip(last - first + 1, 1, self.cfg.slot_stride)
    frame = first + jax.random.randint(k_off, (), 0, span)
    frame = jnp.where(first == 0,
                      jnp.where(jax.random.uniform(k_first) < 0.5, 0, frame),
                      frame)
    standing = (frame == 0) & (jax.random.uniform(k_stand)
                               < self.cfg.standing_start_prob)
    return slot, clip, frame, standing

  def _object_placement(self, clip, frame, obj_pose=None):
    """mocap_pos / mocap_quat (nmocap, 3/4) and the box's qpos (7,).

    `obj_pose` (7,): the object's pose to place instead of the library's
    (e.g. a detector's first-frame estimate at test time), as its base pose
    and the box's."""
    nm = self.mx.nmocap
    park = jnp.asarray(PARK_POSITION, jnp.float32)
    pos = jnp.tile(park, (nm, 1)) + jnp.arange(nm)[:, None] * jnp.array(
        [3.0, 0.0, 0.0])
    quat = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (nm, 1))
    if nm == 0:  # the humanoid alone
      return pos, quat, jnp.zeros(7)
    cls = self.library.obj_class[clip]
    pose0 = self.library.obj_pose[clip, 0]
    pose_t = self.library.obj_pose[clip, frame]
    if obj_pose is not None:
      pose0 = pose_t = jnp.asarray(obj_pose, jnp.float32)
    box_q = jnp.concatenate([pos[0] + jnp.array([0.0, 5.0, 0.12]),
                             jnp.array([1.0, 0.0, 0.0, 0.0])])
    slot = jnp.asarray(self._mocap_of_class)[jnp.maximum(cls, 0)]
    present = (cls >= 0) & (slot >= 0)
    is_box = cls == objs.OBJECTS["box"].class_id
    # Static objects: their base pose. Push box: the table under the box's
    # first-frame pose (on the floor, the box's yaw); the box at the frame.
    base = jnp.where(is_box, jnp.concatenate(
        [pose0[:2], jnp.zeros(1), rot.heading_quat(pose0[3:7])]), pose0)
    idx = jnp.where(present, slot, nm)  # nm: out of range, dropped
    pos = pos.at[idx].set(base[:3], mode="drop")
    quat = quat.at[idx].set(base[3:], mode="drop")
    box_q = jnp.where(present & is_box, pose_t, box_q)
    return pos, quat, box_q

  def _init_data(self, clip, frame, standing, obj_pose=None):
    ref_q = self.library.qpos[clip, frame]
    ref_v = self.library.qvel[clip, frame]
    stand_q = jnp.concatenate([
        ref_q[:2], jnp.array([C.STANDING_ROOT_HEIGHT]),
        rot.heading_quat(ref_q[3:7]), jnp.zeros(C.NU)])
    q_h = jnp.where(standing, stand_q, ref_q)
    v_h = jnp.where(standing, jnp.zeros_like(ref_v), ref_v)
    mpos, mquat, box_q = self._object_placement(clip, frame, obj_pose)
    d = self._data0
    qpos = d.qpos.at[:C.NQ].set(q_h)
    qvel = d.qvel.at[:C.NV].set(v_h)
    if self._box_q >= 0:
      qpos = qpos.at[self._box_q:self._box_q + 7].set(box_q)
    return d.replace(qpos=qpos, qvel=qvel, mocap_pos=mpos, mocap_quat=mquat,
                     ctrl=q_h[7:], qacc_warmstart=jnp.zeros_like(d.qacc_warmstart),
                     time=jnp.zeros_like(d.time))

  def _ref(self, clip, frame, offset=None):
    """The target at (clip, frame): qpos (76,), qvel (75,), body positions
    and orientations (24, 3 / 4); with a joint-angle `offset` (69,), the
    perturbed pose and its forward kinematics (qvel stays the clip's)."""
    lib = self.library
    q, v = lib.qpos[clip, frame], lib.qvel[clip, frame]
    if offset is None:
      return q, v, lib.body_pos[clip, frame], lib.body_quat[clip, frame]
    q = q.at[7:].add(offset)
    pos, quat = kinematics.forward_kinematics(q)
    return q, v, pos, quat

  def _noise_kw(self, info):
    """{'offset': the target's joint-angle offset} with target noise on,
    else {} (subclasses without noise keep their signatures)."""
    return {"offset": info["target_offset"]} if self._noisy else {}

  def _noise_info(self, key, scale=None):
    """A fresh episode's offset (its stationary draw) and scale u."""
    k_u, k_e = jax.random.split(key)
    u = jax.random.uniform(k_u) if scale is None else scale
    sigma = self.cfg.target_noise * u
    return {"target_offset": sigma * jax.random.normal(k_e, (C.NU,)),
            "noise_scale": jnp.asarray(u, jnp.float32)}

  def _next_offset(self, info, key):
    a = self._noise_a
    sigma = self.cfg.target_noise * info["noise_scale"]
    return (a * info["target_offset"]
            + np.sqrt(1.0 - a * a) * sigma * jax.random.normal(key, (C.NU,)))

  def _observe_state(self, qpos_h, qvel_h, clip, frame, offset=None):
    nxt = jnp.minimum(frame + 1, self.library.lengths[clip] - 1)
    ref_q, _, ref_pos, ref_quat = self._ref(clip, nxt, offset)
    return observe(qpos_h, qvel_h, ref_q, ref_pos, ref_quat)

  def _new_episode(self, key, sample_logits):
    slot, clip, frame, standing = self._sample_start(key, sample_logits)
    data = self._init_data(clip, frame, standing)
    info = {"clip": clip, "frame": frame, "start_slot": slot.astype(jnp.int32),
            "steps": jnp.zeros((), jnp.int32)}
    if self._noisy:
      info.update(self._noise_info(jax.random.fold_in(key, 1)))
    obs = self._observe_state(data.qpos[:C.NQ], data.qvel[:C.NV], clip, frame,
                              **self._noise_kw(info))
    return data, obs, info

  def _zero_metrics(self):
    names = ["reward/" + n for n in self.cfg.reward.terms()]
    names += ["body_pos_error", "fell", "diverged", "episode_end"]
    return {n: jnp.zeros(()) for n in names}

  def reset_to(self, clip, frame, key: jax.Array | None = None) -> State:
    """A state at (clip, frame) in the clip's pose, no standing start (eval;
    with target noise on, the episode's targets are clean: u = 0)."""
    clip, frame = jnp.asarray(clip, jnp.int32), jnp.asarray(frame, jnp.int32)
    data = self._init_data(clip, frame, jnp.zeros((), bool))
    info = {"clip": clip, "frame": frame, "start_slot": jnp.zeros((), jnp.int32),
            "steps": jnp.zeros((), jnp.int32), "truncation": jnp.zeros(()),
            "rng": jax.random.PRNGKey(0) if key is None else key}
    if self._noisy:
      info.update(self._noise_info(jax.random.PRNGKey(0), scale=0.0))
    obs = self._observe_state(data.qpos[:C.NQ], data.qvel[:C.NV], clip, frame,
                              **self._noise_kw(info))
    return State(data=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                 metrics=self._zero_metrics(), info=info)

  def reset(self, key: jax.Array, sample_logits=None) -> State:
    k_ep, k_next = jax.random.split(key)
    data, obs, info = self._new_episode(k_ep, sample_logits)
    info.update(truncation=jnp.zeros(()), rng=k_next)
    return State(data=data, obs=obs, reward=jnp.zeros(()), done=jnp.zeros(()),
                 metrics=self._zero_metrics(), info=info)

  # --- stepping -------------------------------------------------------------

  def _ctrl_and_wrench(self, action, clip, frame, offset=None):
    nxt = jnp.minimum(frame + 1, self.library.lengths[clip] - 1)
    target = self.library.qpos[clip, nxt, 7:]
    if offset is not None:
      target = target + offset
    return residual_controls(action, target,
                             self.cfg.residual_force_scale,
                             self.cfg.residual_force_limit)

  def physics_step(self, data, ctrl, wrench):
    """One policy step of physics (`n_substeps` at 450 Hz) with PD targets
    `ctrl` (69,) and the root wrench (6,, heading frame) held, on the
    config's backend (MJX, or C MuJoCo through a host callback)."""
    if self._cpu is not None:
      return physics.mujoco_callback_policy_step(
          self._cpu, data, ctrl, wrench, root_body=self._root_body)
    return physics.mjx_policy_step(
        self.mx, data, ctrl, wrench, root_body=self._root_body,
        n_substeps=self.cfg.physics.n_substeps)

  def step(self, state: State, action: jnp.ndarray, sample_logits=None) -> State:
    info = state.info
    clip, frame = info["clip"], info["frame"]
    noise = self._noise_kw(info)  # this step's target offset, if any
    ctrl, wrench = self._ctrl_and_wrench(action, clip, frame, **noise)
    data = self.physics_step(state.data, ctrl, wrench)
    frame1 = jnp.minimum(frame + 1, self.library.lengths[clip] - 1)
    qpos, qvel = data.qpos[:C.NQ], data.qvel[:C.NV]
    diverged = physics.diverged(data.qpos, data.qvel)
    # Sanitised copies so that no NaN reaches the reward or the observation.
    qpos = jnp.where(diverged, self.library.qpos[clip, frame1], qpos)
    qvel = jnp.where(diverged, 0.0, qvel)
    r, terms, err = self._reward(qpos, qvel, action, clip, frame1, **noise)
    r, terms = rewards.zero_if_diverged(diverged, r, terms)
    steps = info["steps"] + 1
    fell = (err > self.cfg.fall_distance) | diverged
    truncated = ((frame1 >= self.library.lengths[clip] - 1)
                 | (steps >= self.cfg.max_episode_steps)) & ~fell
    done = fell | truncated
    cont_info = {"clip": clip, "frame": frame1, "start_slot": info["start_slot"],
                 "steps": steps}
    if self._noisy:  # the offset moves on to the next target
      cont_info.update(
          target_offset=self._next_offset(
              info, jax.random.fold_in(info["rng"], 1)),
          noise_scale=info["noise_scale"])
    obs = self._observe_state(qpos, qvel, clip, frame1,
                              **self._noise_kw(cont_info))
    k_ep, k_next = jax.random.split(info["rng"])
    new_data, new_obs, new_info = self._new_episode(k_ep, sample_logits)
    pick = lambda a, b: jnp.where(done, a, b)  # noqa: E731
    # Data.where: MuJoCo Warp's data keeps its shared contact buffer.
    data = data.where(done, new_data)
    obs = pick(new_obs, obs)
    info_out = jax.tree.map(pick, new_info, cont_info)
    info_out.update(truncation=truncated.astype(jnp.float32), rng=k_next)
    metrics = {"reward/" + n: t for n, t in terms.items()}
    metrics.update(body_pos_error=err, fell=fell.astype(jnp.float32),
                   diverged=diverged.astype(jnp.float32),
                   episode_end=done.astype(jnp.float32))
    return State(data=data, obs=obs, reward=r, done=done.astype(jnp.float32),
                 metrics=metrics, info=info_out)

  def _reward(self, qpos, qvel, action, clip, frame, offset=None):
    ref_q, ref_v, ref_pos, _ = self._ref(clip, frame, offset)
    pos, _ = kinematics.forward_kinematics(qpos)
    sim_local = kinematics.local_rotations(qpos)
    ref_local = kinematics.local_rotations(ref_q)
    # The root's term compares heading-free orientations, as the authors do.
    sim_local = sim_local.at[0].set(rot.remove_heading(qpos[3:7]))
    ref_local = ref_local.at[0].set(rot.remove_heading(ref_q[3:7]))
    dist = {
        "joint_rotation": rewards.joint_rotation_distance(sim_local, ref_local),
        "angular_velocity": rewards.squared_distance(qvel[3:], ref_v[3:]),
        "end_effectors": rewards.squared_distance(pos[self._ee],
                                                  ref_pos[self._ee]),
        "center_of_mass": rewards.squared_distance(
            rewards.center_of_mass(pos, self._body_mass),
            rewards.center_of_mass(ref_pos, self._body_mass)),
        "residual_force": jnp.sum(jnp.square(action[C.NU:])),
    }
    r, terms = rewards.compute_reward(dist, self.cfg.reward)
    err = jnp.mean(jnp.linalg.norm(pos - ref_pos, axis=-1))
    return r, terms, err

  # --- compact checkpoints ------------------------------------------------

  def save_state(self, state: State):
    d = state.data
    saved = {"qpos": d.qpos, "qvel": d.qvel,
             "qacc_warmstart": d.qacc_warmstart, "ctrl": d.ctrl,
             "time": d.time, "reward": state.reward,
             "done": state.done, "metrics": state.metrics, "info": state.info}
    if self.mx.nmocap:  # orbax refuses zero-size arrays
      saved.update(mocap_pos=d.mocap_pos, mocap_quat=d.mocap_quat)
    return saved

  def load_state(self, saved) -> State:
    """Rebuilds a saved state; the observation is recomputed from qpos, qvel
    and (clip, frame), as `step` computes it (it is 661 of ~1,000 floats per
    env, so checkpoints are 3x smaller without it)."""
    d = self._data0.replace(
        qpos=saved["qpos"], qvel=saved["qvel"],
        qacc_warmstart=saved["qacc_warmstart"], ctrl=saved["ctrl"],
        time=saved["time"],
        mocap_pos=saved.get("mocap_pos", self._data0.mocap_pos),
        mocap_quat=saved.get("mocap_quat", self._data0.mocap_quat))
    info = saved["info"]
    obs = self._observe_state(d.qpos[:C.NQ], d.qvel[:C.NV], info["clip"],
                              info["frame"], **self._noise_kw(info))
    return State(data=d, obs=obs, reward=saved["reward"],
                 done=saved["done"], metrics=saved["metrics"],
                 info=saved["info"])
