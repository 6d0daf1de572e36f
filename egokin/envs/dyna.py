"""Dynamics-regulated env (Alg. 2): the kinematic policy drives the frozen UHC.

One env is one take being estimated in simulation. Its action is the
kinematic policy's per-step action a_t (82,: `egokin.policies.agent_centric`):

    q~_{t+1} = integrate(q_t, a_t)             T_finite from the SIMULATED q_t
    ctrl, wrench = uhc_control(uhc, q_t, qd_t, q~_{t+1})     the frozen UHC
    (q_{t+1}, qd_{t+1}) = 15 physics steps at 450 Hz
    obs = c_{t+1} = agent_centric_input(q_{t+1}, inputs of frame t+2)

(physics on MJX, or with `DynaConfig.backend = "mujoco"` on C MuJoCo
through a host callback, the CPU backend of `ImitationEnv`), so the
observation is the kinematic policy's next input, built from the
simulated state, not from the kinematic estimate (the point of Alg. 2). The
policy's GRU state lives with the trainer, not here.

Reward (Eq. 3, weights / scales in `DynaRewardConfig`, FACTS), each term
exp(-k d) logged as `reward/<name>`:
  head_position      |p_head(q) - p_head(gt)|^2                 (m^2)
  head_orientation   angle(q_head(q), q_head(gt))^2              (rad^2)
  kin_body_rotation  mean over bodies of angle(sim, q~)^2        (rad^2)
  kin_body_position  mean over bodies of |x(q) - x(q~)|^2        (m^2)
  gt_pose            mean over the 24 local rotations (root orientation,
                     then each joint relative to its parent) of
                     angle(sim, gt), not squared (rad; the authors'
                     `pose_gt_diff`, Eq. 3's j_rot against the ground truth)
  gt_angular_velocity |qd_t[3:] - qd_gt[3:]|^2
(the kinematic terms are the dynamics self-supervision: the UHC can follow
q~; the head and GT terms tie the result to the egocentric evidence.)

Episodes start at a random frame of a random take in the take's pose and
velocity with the take's object placed (reusing `ImitationEnv`'s scene,
start and object machinery; `reset_to` for evaluation), or, given
`EpisodeStarts` (Alg. 2, lines 6-8), with its probability at the take's
first frame in a given state (pi_init's estimate); they end on a fall
(mean body-position error to the ground truth > `fall_distance`), a
diverged simulation, the take's end or `max_episode_steps`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from egokin import kinematics, physics
from egokin import rotations as rot
from egokin.envs import rewards
from egokin.envs.base import State
from egokin.envs.imitation import ImitationConfig, ImitationEnv
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.model.scene import PhysicsOptions
from egokin.motion.library import MotionLibrary
from egokin.policies import agent_centric as ac
from egokin.policies.uhc import UHC, uhc_control


@dataclasses.dataclass(frozen=True)
class DynaRewardConfig(rewards.RewardTerms):
  """(weight, scale k) per Eq. 3 term (FACTS, Kinematic policy)."""

  head_position: tuple[float, float] = (0.15, 45.0)
  head_orientation: tuple[float, float] = (0.15, 45.0)
  kin_body_rotation: tuple[float, float] = (0.2, 50.0)
  kin_body_position: tuple[float, float] = (0.2, 50.0)
  gt_pose: tuple[float, float] = (0.2, 5.0)
  gt_angular_velocity: tuple[float, float] = (0.1, 0.005)


@dataclasses.dataclass(frozen=True)
class DynaConfig:
  objects: tuple[str, ...] = ("chair", "box", "obstacle", "platform")
  physics: PhysicsOptions = PhysicsOptions()
  reward: DynaRewardConfig = DynaRewardConfig()
  fall_distance: float = 0.5
  max_episode_steps: int = 150
  backend: str = "mjx"  # or "mujoco": C MuJoCo physics (CPU runs)


@struct.dataclass
class EpisodeStarts:
  """Where new episodes may start besides the ground truth (Alg. 2, lines
  6-8): with probability `prob` a new episode of take k starts at its frame
  0 in (qpos[k], qvel[k]) (pi_init's estimate of the first state), else at
  a random frame in the ground-truth state. Passed to `DynaEnv.reset` /
  `DynaEnv.step` (unbatched: every env of a vmapped batch shares it)."""

  qpos: jnp.ndarray  # (K, 76)
  qvel: jnp.ndarray  # (K, 75)
  prob: jnp.ndarray  # ()


def frame_inputs(inputs: Mapping[str, jnp.ndarray], clip, t
                 ) -> dict[str, jnp.ndarray]:
  """`inputs_next` of frame t of take `clip`, from per-take inputs (K, L,
  ...) (`agent_centric`'s keys, e.g. `kinpoly_data.whole_takes(...).inputs`);
  t is clamped into [0, L - 1]."""
  length = jax.tree.leaves(inputs)[0].shape[1]
  t = jnp.clip(t, 0, length - 1)
  return {k: v[clip, t] for k, v in inputs.items()}


def from_kin_data(data, split=None, test_fraction: float = 0.0):
  """(MotionLibrary of the ground truth, inputs (K, L, ...)) of `KinData`.

  The library's clips carry the takes' ground-truth object (class from
  `obj_class`, pose `obj_pose_gt`), so the env places it; the inputs are
  the estimates the policy sees (`kinpoly_data.whole_takes`).
  """
  from egokin.motion import library as library_lib
  from egokin.motion.clip import ACTIONS, MotionClip
  from egokin.train import kinpoly_data as kd
  by_class = {o.class_id: name for name, o in objs.OBJECTS.items()}
  clips = []
  for i, name in enumerate(data.names):
    s, n = int(data.start[i]), int(data.length[i])
    cls = int(np.asarray(data.obj_class[s]))
    one_hot = np.asarray(data.action[s])
    action = ACTIONS[int(np.argmax(one_hot))] if one_hot.any() else "none"
    kw = {}
    if cls >= 0:
      kw = {"obj_names": (by_class[cls],),
            "obj_pose": np.asarray(data.obj_pose_gt[s:s + n])[:, None]}
    clips.append(MotionClip.from_qpos(name, np.asarray(data.qpos[s:s + n]),
                                      action=action, **kw))
  lib = library_lib.from_clips(
      clips, test_fraction=test_fraction,
      split=split if split is not None else ("train",) * len(clips))
  inputs = kd.whole_takes(data, lib.max_len).inputs
  return lib, inputs


class DynaEnv:
  """The Alg. 2 env over takes (ground truth `library`, observations
  `inputs`), driving a frozen `uhc`; `kin_cfg` gives T_AC's input flags."""

  def __init__(self, library: MotionLibrary, inputs: Mapping[str, jnp.ndarray],
               uhc: UHC, kin_cfg, config: DynaConfig = DynaConfig(),
               scene=None):
    for key, value in inputs.items():
      if tuple(value.shape[:2]) != tuple(library.qpos.shape[:2]):
        raise ValueError(f"inputs[{key!r}]: leading axes {value.shape[:2]} "
                         f"do not match the library's (takes, frames) "
                         f"{library.qpos.shape[:2]}")
    self.cfg = config
    self.kin_cfg = kin_cfg
    self.library = library
    self.inputs = {k: jnp.asarray(v) for k, v in inputs.items()}
    self.uhc = uhc
    self._sim = ImitationEnv(library, ImitationConfig(
        objects=config.objects, physics=config.physics,
        fall_distance=config.fall_distance, backend=config.backend),
        scene=scene)
    self.scene = self._sim.scene
    self.mx = self._sim.mx
    self.observation_size = ac.input_size(kin_cfg)
    self.action_size = ac.ACTION_SIZE

  # --- observation ----------------------------------------------------------

  def observe(self, qpos_h, clip, frame):
    """c_t for the humanoid at `frame` (its inputs are frame + 1's)."""
    return ac.agent_centric_input(
        qpos_h, frame_inputs(self.inputs, clip, frame + 1), self.kin_cfg)

  # --- starts ---------------------------------------------------------------

  def _zero_metrics(self):
    names = ["reward/" + n for n in self.cfg.reward.terms()]
    names += ["body_pos_error", "fell", "diverged", "episode_end"]
    return {n: jnp.zeros(()) for n in names}

  def _state(self, data, clip, frame, rng):
    obs = self.observe(data.qpos[:C.NQ], clip, frame)
    info = {"clip": clip, "frame": frame, "steps": jnp.zeros((), jnp.int32),
            "truncation": jnp.zeros(()), "rng": rng}
    return State(data=data, obs=obs, reward=jnp.zeros(()),
                 done=jnp.zeros(()), metrics=self._zero_metrics(), info=info)

  def reset_to(self, clip, frame, qpos=None, key=None,
               obj_pose=None, qvel=None) -> State:
    """A state at (clip, frame) in the take's pose (or `qpos`, e.g. the init
    model's estimate, at rest velocity or `qvel`), its object where the
    library has it (or at `obj_pose` (7,), e.g. the estimated first-frame
    pose)."""
    clip = jnp.asarray(clip, jnp.int32)
    frame = jnp.asarray(frame, jnp.int32)
    data = self._sim._init_data(clip, frame, jnp.zeros((), bool), obj_pose)
    if qpos is not None:
      data = data.replace(qpos=data.qpos.at[:C.NQ].set(qpos),
                          qvel=data.qvel.at[:C.NV].set(
                              0.0 if qvel is None else qvel),
                          ctrl=jnp.asarray(qpos)[7:])
    return self._state(data, clip, frame,
                       jax.random.PRNGKey(0) if key is None else key)

  def _sample_start(self, key):
    kc, kf = jax.random.split(key)
    clip = jax.random.randint(kc, (), 0, self.library.num_clips)
    last = jnp.maximum(self.library.lengths[clip] - 2, 0)
    frame = jax.random.randint(kf, (), 0, last + 1)
    return clip, frame

  def reset(self, key: jax.Array, starts: EpisodeStarts | None = None
            ) -> State:
    """A new episode at a random (take, frame) in the ground-truth state;
    with `starts`, at the take's frame 0 in its given state with
    probability `starts.prob`."""
    k_ep, k_next = jax.random.split(key)
    clip, frame = self._sample_start(k_ep)
    if starts is None:
      return self.reset_to(clip, frame, key=k_next)
    first = jax.random.uniform(jax.random.fold_in(k_ep, 1)) < starts.prob
    frame = jnp.where(first, 0, frame)
    lib = self.library
    qpos = jnp.where(first, starts.qpos[clip], lib.qpos[clip, frame])
    qvel = jnp.where(first, starts.qvel[clip], lib.qvel[clip, frame])
    return self.reset_to(clip, frame, qpos=qpos, key=k_next, qvel=qvel)

  # --- stepping -------------------------------------------------------------

  def kinematic_target(self, qpos_h, action):
    return ac.integrate(qpos_h, action, getattr(self.kin_cfg, "dt", ac.DT))

  def simulate(self, data, action):
    """(data after one policy step, kinematic target (76,)): the target
    integrated from the simulated pose, followed by the UHC in MJX."""
    q, v = data.qpos[:C.NQ], data.qvel[:C.NV]
    target = self.kinematic_target(q, action)
    ctrl, wrench = uhc_control(self.uhc, q, v, target)
    return self._sim.physics_step(data, ctrl, wrench), target

  def step(self, state: State, action: jnp.ndarray,
           starts: EpisodeStarts | None = None) -> State:
    """One policy step; an ended episode is replaced by `reset(.., starts)`
    (the step's reward, done and metrics are the ended episode's)."""
    info, lib = state.info, self.library
    clip, frame = info["clip"], info["frame"]
    data, target = self.simulate(state.data, action)
    frame1 = jnp.minimum(frame + 1, lib.lengths[clip] - 1)
    q1, v1 = data.qpos[:C.NQ], data.qvel[:C.NV]
    diverged = physics.diverged(data.qpos, data.qvel)
    q1 = jnp.where(diverged, target, q1)
    v1 = jnp.where(diverged, 0.0, v1)
    r, terms, err = self.reward(q1, v1, target, clip, frame1)
    r, terms = rewards.zero_if_diverged(diverged, r, terms)
    steps = info["steps"] + 1
    fell = (err > self.cfg.fall_distance) | diverged
    truncated = ((frame1 >= lib.lengths[clip] - 1)
                 | (steps >= self.cfg.max_episode_steps)) & ~fell
    done = fell | truncated
    k_ep, k_next = jax.random.split(info["rng"])
    fresh = self.reset(k_ep, starts)
    cont = State(data=data, obs=self.observe(q1, clip, frame1), reward=r,
                 done=done.astype(jnp.float32), metrics=state.metrics,
                 info={"clip": clip, "frame": frame1, "steps": steps,
                       "truncation": truncated.astype(jnp.float32),
                       "rng": k_next})
    pick = lambda a, b: jnp.where(done, a, b)  # noqa: E731
    out_data = cont.data.where(done, fresh.data)  # see ImitationEnv.step
    out_obs = pick(fresh.obs, cont.obs)
    out_info = {k: pick(fresh.info[k], cont.info[k])
                for k in ("clip", "frame", "steps")}
    out_info.update(truncation=truncated.astype(jnp.float32), rng=k_next)
    metrics = {"reward/" + n: t for n, t in terms.items()}
    metrics.update(body_pos_error=err, fell=fell.astype(jnp.float32),
                   diverged=diverged.astype(jnp.float32),
                   episode_end=done.astype(jnp.float32))
    return State(data=out_data, obs=out_obs, reward=r,
                 done=done.astype(jnp.float32), metrics=metrics,
                 info=out_info)

  # --- compact checkpoints (the imitation env's, plus the observation) ----

  def save_state(self, state: State):
    # c_t is kept (not recomputed) so that a resumed run is bit-identical:
    # recomputing it outside the step's fused program rounds differently.
    return dict(self._sim.save_state(state), obs=state.obs)

  def load_state(self, saved) -> State:
    rest = {k: v for k, v in saved.items() if k != "obs"}
    return self._sim.load_state(rest).replace(obs=saved["obs"])

  def reward(self, qpos, qvel, target, clip, frame):
    """(reward, terms, mean body-position error to the ground truth)."""
    lib = self.library
    pos, quat = kinematics.forward_kinematics(qpos)
    kin_pos, kin_quat = kinematics.forward_kinematics(target)
    gt_pos, gt_quat = lib.body_pos[clip, frame], lib.body_quat[clip, frame]
    h = C.HEAD_ID
    ang = lambda a, b: rot.quat_diff_angle(a, b)  # noqa: E731
    gt_err = jnp.linalg.norm(pos - gt_pos, axis=-1)
    dist = {
        "head_position": jnp.sum(jnp.square(pos[h] - gt_pos[h])),
        "head_orientation": jnp.square(ang(quat[h], gt_quat[h])),
        "kin_body_rotation": jnp.mean(jnp.square(ang(quat, kin_quat))),
        "kin_body_position": jnp.mean(jnp.sum(jnp.square(pos - kin_pos), -1)),
        "gt_pose": jnp.mean(ang(kinematics.local_rotations(qpos),
                                kinematics.local_rotations(
                                    lib.qpos[clip, frame]))),
        "gt_angular_velocity": rewards.squared_distance(
            qvel[3:], lib.qvel[clip, frame, 3:]),
    }
    r, terms = rewards.compute_reward(dist, self.cfg.reward)
    return r, terms, jnp.mean(gt_err)
