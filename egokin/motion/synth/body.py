"""Whole-body assembly: legs by IK, trunk / head / arms in joint space or by
arm IK, packed into qpos (T, 76) in the MuJoCo layout.

Arms. The rest pose is a T-pose, so each shoulder is first lowered by
`arm_lower` about y (left +, right -), then swung about x (negative = forward);
``Rx(swing) @ Ry(lower)`` stays away from the (z, y, x) gimbal lock because
`arm_lower` < 90 deg. Where a `Plan` gives hand targets with a weight, the
hand-capsule tip is moved by arm IK from where the swinging arm would hold it
(weight 0) to the target (weight 1), with the elbow pole blended the same way,
so the switch is continuous.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from egokin.model import humanoid
from egokin.model import smpl_constants as C
from egokin.motion.synth import gait, ik

_ID = {n: i for i, n in enumerate(C.MJ_NAMES)}


def _slot(name: str) -> slice:
  i = _ID[name]
  return slice(7 + 3 * (i - 1), 7 + 3 * i)


def hand_tip_offset(side: str) -> tuple[np.ndarray, float]:
  """Hand-capsule tip centre in the elbow frame (wrist, hand angles 0), and
  the capsule radius (m)."""
  g = humanoid.body_geoms()[f"{side}_Hand"]
  tip = (C.MJ_OFFSETS[_ID[f"{side}_Wrist"]] + C.MJ_OFFSETS[_ID[f"{side}_Hand"]]
         + np.asarray(g.fromto[3:]))
  return tip, float(g.size[0])


@dataclasses.dataclass(frozen=True)
class ArmReach:
  """Hand-tip targets of one arm: (T, 3) world points, (T,) weight in [0, 1],
  (T, 3) world elbow pole direction."""

  target: np.ndarray
  weight: np.ndarray
  pole: np.ndarray


@dataclasses.dataclass(frozen=True)
class Plan:
  """Everything that determines a clip's poses, per frame (T)."""

  pelvis_pos: np.ndarray  # (T, 3)
  pelvis_rot: np.ndarray  # (T, 3, 3)
  feet: dict  # side -> gait.FootTrack
  trunk_pitch: np.ndarray  # (T,) forward lean of torso + spine + chest (rad)
  trunk_yaw: np.ndarray  # (T,) twist of the spine relative to the pelvis
  head_pitch: np.ndarray  # (T,) extra head nod (rad, + down)
  head_yaw: np.ndarray  # (T,) head turn (rad)
  arm_swing: dict  # side -> (T,) rad, + forward
  arm_lower: np.ndarray  # (T,) rad
  elbow: dict  # side -> (T,) flexion (rad, >= 0)
  reach: dict = dataclasses.field(default_factory=dict)  # side -> ArmReach


def assemble(plan: Plan) -> np.ndarray:
  """qpos (T, 76) float64 of a plan."""
  n = plan.pelvis_pos.shape[0]
  q = np.zeros((n, C.NQ))
  q[:, :3] = plan.pelvis_pos
  q[:, 3:7] = ik.matrix_to_quat(plan.pelvis_rot)
  for side in gait.SIDES:
    f = plan.feet[side]
    ang = ik.solve_leg(side, plan.pelvis_pos, plan.pelvis_rot, f.ankle, f.rot,
                       f.toe)
    for j, b in enumerate(("Hip", "Knee", "Ankle", "Toe")):
      q[:, _slot(f"{side}_{b}")] = ang[:, j]
  # Trunk: lean and twist split over torso, spine, chest.
  for name, w in (("Torso", 0.3), ("Spine", 0.35), ("Chest", 0.35)):
    q[:, _slot(name)][:, 0] = 0.0
    s = _slot(name)
    q[:, s.start] = w * plan.trunk_yaw
    q[:, s.start + 2] = w * plan.trunk_pitch
  # Head: undo most of the lean so the gaze stays ahead, plus look-around.
  pelvis_pitch = np.arctan2(-plan.pelvis_rot[:, 1, 2], plan.pelvis_rot[:, 2, 2])
  nod = -0.8 * (plan.trunk_pitch + pelvis_pitch) + plan.head_pitch
  for name in ("Neck", "Head"):
    s = _slot(name)
    q[:, s.start] = 0.5 * (plan.head_yaw - plan.trunk_yaw)
    q[:, s.start + 2] = 0.5 * nod
  lean = plan.trunk_pitch + pelvis_pitch
  for side in gait.SIDES:
    sign = 1.0 if side == "L" else -1.0
    r = (ik.rot_axis("x", -(plan.arm_swing[side] - 0.7 * lean))
         @ ik.rot_axis("y", sign * plan.arm_lower))
    q[:, _slot(f"{side}_Shoulder")] = ik.matrix_to_euler_zyx(r)
    q[:, _slot(f"{side}_Elbow")][:, 0] = 0.0
    q[:, _slot(f"{side}_Elbow").start] = -sign * plan.elbow[side]
  if plan.reach:
    q = _apply_reach(q, plan.reach)
  return q


def _apply_reach(q: np.ndarray, reach: dict) -> np.ndarray:
  q = q.copy()
  pos, mats = ik.forward_kinematics(q)
  for side, rc in reach.items():
    active = rc.weight > 0
    if not active.any():
      continue
    (thorax, shoulder, elbow, _, _), _ = ik.arm_chain(side)
    tip, _ = hand_tip_offset(side)
    natural = pos[:, elbow] + np.einsum("tij,j->ti", mats[:, elbow], tip)
    pole_js = np.einsum("tij,j->ti", mats[:, shoulder], [0.0, 1.0, 0.0])
    w = rc.weight[:, None]
    target = natural + w * (rc.target - natural)
    pole = pole_js + w * (rc.pole / np.linalg.norm(rc.pole, axis=-1,
                                                  keepdims=True) - pole_js)
    ang, theta = ik.solve_arm(side, mats[:, thorax], pos[:, shoulder], target,
                              pole, tip)
    s, e = _slot(f"{side}_Shoulder"), _slot(f"{side}_Elbow")
    q[active, s] = ang[active]
    q[active, e.start] = theta[active]
    q[active, e.start + 1:e.stop] = 0.0
  return q
