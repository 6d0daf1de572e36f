"""The EgoPose env: the MJX humanoid imitates the ground truth from video alone.

EgoPose (Yuan & Kitani, the paper's physics-based baseline) has no kinematic
planner: its policy sees the humanoid's own state and a video context, and
outputs PD targets directly. `EgoPoseEnv` is `ImitationEnv` (scene, MJX
physics, episode starts, objects, auto-reset, divergence handling, compact
checkpoints) with three parts replaced:

- Observation (`egopose_observation`): the humanoid's state in its heading
  frame (`humanoid_state`: the first 151 numbers of the UHC observation:
  root height, heading-free root orientation (6-D), 69 joint angles, root
  linear / angular velocity, 69 joint velocities) followed by the video
  context of the next frame, `context[clip, frame + 1]` (per clip on device,
  like the motion library; e.g. the PoseReg BiLSTM outputs of the take's
  image features, see `egokin.train.egopose`). No ground truth.
- Action (69): the PD targets themselves, `ctrl = action_offset + action`,
  with a constant offset (the training clips' mean hinge angles by default,
  as EgoPose's `a_ref`): no residual on a per-frame target pose, and no
  residual root force (EgoPose has none; FACTS).
- Reward (`tracking_distances`, `EgoPoseRewardConfig`): imitation of the
  ground truth in the heading frame, as EgoPose's `quat_v3`: joint rotations
  (w 0.5, k 2), end effectors relative to the root (0.3, 20), root height +
  heading-free orientation (0.1, 300) and root velocities (0.1, 1; angular
  weighted 0.1). Global position and heading are not rewarded (the policy
  cannot see them); terms are logged as `reward/<name>`.
- Fall: the mean distance between the simulated and reference bodies, each
  in its own root's heading frame over the root's floor point, above
  `fall_distance` (global drift does not count; a fallen or crouched-wrong
  body does). Logged as `body_pos_error`.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from egokin import kinematics
from egokin import rotations as rot
from egokin.envs import rewards
from egokin.envs.imitation import ImitationConfig, ImitationEnv, observe
from egokin.model import smpl_constants as C
from egokin.model.scene import PhysicsOptions, Scene
from egokin.motion.library import MotionLibrary

HUMANOID_STATE_SIZE = 1 + 6 + C.NU + 3 + 3 + C.NU  # 151


@dataclasses.dataclass(frozen=True)
class EgoPoseRewardConfig:
  """(weight, scale k) per term; EgoPose's quat_v3 values (w_p, k_p; w_e,
  k_e; w_rp, k_rh = k_rq; w_rv, k_rl with k_ra / k_rl = 0.1)."""

  pose: tuple[float, float] = (0.5, 2.0)  # joint rotations (w_p, k_p)
  end_effectors: tuple[float, float] = (0.3, 20.0)  # heading-frame (w_e, k_e)
  root_pose: tuple[float, float] = (0.1, 300.0)  # root height, rot (w, k_rh)
  root_velocity: tuple[float, float] = (0.1, 1.0)  # lin., ang. (w, k_rl)

  terms = rewards.RewardConfig.terms  # name -> (w, k), over the fields


@dataclasses.dataclass(frozen=True)
class EgoPoseConfig:
  """Settings of the EgoPose env."""

  objects: tuple[str, ...] = ("chair", "box", "obstacle", "platform")  # scene
  physics: PhysicsOptions = PhysicsOptions()  # simulator settings
  reward: EgoPoseRewardConfig = EgoPoseRewardConfig()  # reward terms
  fall_distance: float = 0.5  # m, mean heading-frame body error
  max_episode_steps: int = 200  # EgoPose's episode length
  slot_stride: int = 30  # frames per start slot
  backend: str = "mjx"  # or "mujoco": C MuJoCo physics (CPU runs, as the UHC)

  def imitation_config(self) -> ImitationConfig:
    """The `ImitationEnv` settings underneath (no standing starts)."""
    return ImitationConfig(
        objects=tuple(self.objects), physics=self.physics,
        fall_distance=self.fall_distance,
        max_episode_steps=self.max_episode_steps, standing_start_prob=0.0,
        slot_stride=self.slot_stride, backend=self.backend)


def humanoid_state(qpos: jnp.ndarray, qvel: jnp.ndarray) -> jnp.ndarray:
  """(76,), (75,) -> (151,) the humanoid's state in its heading frame.

  The "current" block of the UHC observation (`imitation.observe`): root
  height, heading-free root orientation (6-D), joint angles, root linear and
  angular velocity in the heading frame, joint velocities. (The rest of that
  observation, which needs a target, is dead code under jit.)
  """
  unit = jnp.zeros((C.NUM_BODIES, 4), qpos.dtype).at[:, 0].set(1.0)
  full = observe(qpos, qvel, qpos, jnp.zeros((C.NUM_BODIES, 3), qpos.dtype),
                 unit)
  return full[:HUMANOID_STATE_SIZE]


def egopose_observation(qpos: jnp.ndarray, qvel: jnp.ndarray,
                        context: jnp.ndarray) -> jnp.ndarray:
  """(151 + C,): `humanoid_state` then the video context (C,) of the frame
  the action aims at."""
  return jnp.concatenate([humanoid_state(qpos, qvel), context])


def heading_frame_bodies(qpos: jnp.ndarray, origin: str = "floor"
                         ) -> jnp.ndarray:
  """(76,) -> (24, 3) body positions in the root's heading frame, relative
  to the root ("root") or to the floor point under it ("floor")."""
  qpos = jnp.asarray(qpos)
  pos, _ = kinematics.forward_kinematics(qpos)
  base = qpos[:3] if origin == "root" else qpos[:3].at[2].set(0.0)
  return rot.quat_rotate_inv(rot.heading_quat(qpos[3:7]), pos - base)


def tracking_distances(qpos, qvel, ref_qpos, ref_qvel,
                       end_effectors=C.END_EFFECTORS
                       ) -> tuple[dict[str, jnp.ndarray], jnp.ndarray]:
  """Squared distances of the reward terms, and the fall error.

  Args:
    qpos, qvel: (76,), (75,) the simulated humanoid.
    ref_qpos, ref_qvel: the reference (ground-truth) frame.
    end_effectors: body ids (MuJoCo order) of the end-effector term.

  Returns:
    ({"pose": sum over the 23 joints of the squared local rotation angle,
      "end_effectors": sum of squared root-relative heading-frame position
      differences (m^2), "root_pose": height difference^2 + heading-free
      root rotation angle^2, "root_velocity": heading-frame linear velocity
      difference^2 + 0.1 body-frame angular velocity difference^2},
     () mean heading-frame (floor origin) body-position error, m).
  """
  ee = np.asarray(end_effectors)
  sim_local = kinematics.local_rotations(qpos)[1:]
  ref_local = kinematics.local_rotations(ref_qpos)[1:]
  rel, ref_rel = (heading_frame_bodies(q, "root") for q in (qpos, ref_qpos))
  hq, ref_hq = rot.heading_quat(qpos[3:7]), rot.heading_quat(ref_qpos[3:7])
  root_angle = rot.quat_diff_angle(rot.remove_heading(qpos[3:7]),
                                   rot.remove_heading(ref_qpos[3:7]))
  lin = rot.quat_rotate_inv(hq, qvel[:3])
  ref_lin = rot.quat_rotate_inv(ref_hq, ref_qvel[:3])
  dist = {
      "pose": rewards.joint_rotation_distance(sim_local, ref_local),
      "end_effectors": rewards.squared_distance(rel[ee], ref_rel[ee]),
      "root_pose": jnp.square(qpos[2] - ref_qpos[2]) + jnp.square(root_angle),
      "root_velocity": (rewards.squared_distance(lin, ref_lin)
                        + 0.1 * rewards.squared_distance(qvel[3:6],
                                                         ref_qvel[3:6])),
  }
  floor = heading_frame_bodies(qpos) - heading_frame_bodies(ref_qpos)
  return dist, jnp.mean(jnp.linalg.norm(floor, axis=-1))


def mean_joint_angles(library: MotionLibrary) -> np.ndarray:
  """(69,) mean hinge angles over the library's valid frames."""
  q = np.asarray(library.qpos)[..., 7:]
  valid = np.arange(q.shape[1])[None, :] < np.asarray(library.lengths)[:, None]
  return q[valid].mean(0).astype(np.float32)


class EgoPoseEnv(ImitationEnv):
  """`ImitationEnv` with EgoPose's observation, action and reward.

  Args:
    library: the clips to imitate (ground truth).
    context: (N, T, C) video context per clip and frame, aligned with the
      library's padded frames.
    config: `EgoPoseConfig`.
    action_offset: (69,) constant added to the action to form the PD
      targets; default `mean_joint_angles(library)`.
    scene: a prebuilt scene with `config.objects`.
  """

  def __init__(self, library: MotionLibrary, context,
               config: EgoPoseConfig = EgoPoseConfig(),
               action_offset=None, scene: Scene | None = None):
    context = jnp.asarray(context, jnp.float32)
    if context.ndim != 3 or context.shape[:2] != library.qpos.shape[:2]:
      raise ValueError(f"context: expected shape (N, T, C) with (N, T) = "
                       f"{tuple(library.qpos.shape[:2])} (the library's "
                       f"clips, padded frames), got {tuple(context.shape)}")
    self.ego_cfg = config
    self.context = context
    self.action_offset = jnp.asarray(
        mean_joint_angles(library) if action_offset is None
        else action_offset, jnp.float32).reshape(C.NU)
    super().__init__(library, config.imitation_config(), scene)
    self.action_size = C.NU

  @property
  def context_size(self) -> int:
    return int(self.context.shape[-1])

  def _observe_state(self, qpos_h, qvel_h, clip, frame):
    nxt = jnp.minimum(frame + 1, self.library.lengths[clip] - 1)
    return egopose_observation(qpos_h, qvel_h, self.context[clip, nxt])

  def _ctrl_and_wrench(self, action, clip, frame):
    del clip, frame  # the targets come from the action alone
    return self.action_offset + action[:C.NU], jnp.zeros(6)

  def _reward(self, qpos, qvel, action, clip, frame):
    del action
    lib = self.library
    dist, err = tracking_distances(qpos, qvel, lib.qpos[clip, frame],
                                   lib.qvel[clip, frame], self._ee)
    r, terms = rewards.compute_reward(dist, self.ego_cfg.reward)
    return r, terms, err

  def _zero_metrics(self):
    out = {k: v for k, v in super()._zero_metrics().items()
           if not k.startswith("reward/")}
    out.update({"reward/" + n: jnp.zeros(())
                for n in self.ego_cfg.reward.terms()})
    return out
