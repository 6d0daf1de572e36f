"""Constants of the SMPL-shaped humanoid: names, tree, mean-shape offsets, gains.

Everything the MJCF builder, the kinematics and the motion code need about the
skeleton lives here, as numpy / Python values resolved once at import.

Frames. SMPL's rest pose is y-up (x left, y up, z forward). MuJoCo's world is
z-up; the offsets are rotated by +90 degrees about x, (x, y, z) -> (x, -z, y),
as the authors' converter does. So at the identity root orientation the
humanoid stands along +z, its left is +x and it faces -y.

Orders. SMPL lists joints breadth-first (`SMPL_NAMES`); MuJoCo lists bodies in
the depth-first order of the MJCF tree (`MJ_NAMES`, the authors' order). qpos
follows the MuJoCo order: 7 numbers of the free root, then 3 hinge angles
(z, y, x) per non-root body.
"""

from __future__ import annotations

import json
from importlib import resources

import numpy as np

_DATA = json.loads(
    resources.files("egokin").joinpath("data/smpl_mean_offsets.json").read_text()
)

SMPL_NAMES: tuple[str, ...] = tuple(_DATA["names"])
SMPL_PARENTS: tuple[int, ...] = tuple(_DATA["parents"])
NUM_BODIES = 24

# Rotation taking SMPL's y-up rest frame to MuJoCo's z-up world.
SMPL_TO_MJ_ROT = np.array(
    [[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=np.float64
)

# Child-minus-parent rest offsets, metres, SMPL order.
SMPL_OFFSETS_YUP = np.asarray(_DATA["offsets"], dtype=np.float64)
SMPL_OFFSETS = SMPL_OFFSETS_YUP @ SMPL_TO_MJ_ROT.T
# Position of the SMPL pelvis joint relative to the SMPL model origin (y-up),
# for mean shape; needed to convert SMPL `trans` to the pelvis position.
SMPL_PELVIS_YUP = np.asarray(_DATA["pelvis_global"], dtype=np.float64)

# Depth-first MuJoCo body order (the authors' MJCF order).
MJ_NAMES: tuple[str, ...] = (
    "Pelvis",
    "L_Hip", "L_Knee", "L_Ankle", "L_Toe",
    "R_Hip", "R_Knee", "R_Ankle", "R_Toe",
    "Torso", "Spine", "Chest", "Neck", "Head",
    "L_Thorax", "L_Shoulder", "L_Elbow", "L_Wrist", "L_Hand",
    "R_Thorax", "R_Shoulder", "R_Elbow", "R_Wrist", "R_Hand",
)
# MJ_TO_SMPL[i] is the SMPL index of MuJoCo body i; SMPL_TO_MJ the inverse.
MJ_TO_SMPL = np.array([SMPL_NAMES.index(n) for n in MJ_NAMES], dtype=np.int32)
SMPL_TO_MJ = np.argsort(MJ_TO_SMPL).astype(np.int32)
MJ_PARENTS = np.array(
    [-1 if SMPL_PARENTS[s] < 0 else int(SMPL_TO_MJ[SMPL_PARENTS[s]])
     for s in MJ_TO_SMPL],
    dtype=np.int32,
)
MJ_OFFSETS = SMPL_OFFSETS[MJ_TO_SMPL]

HINGE_AXES = ("z", "y", "x")
NQ = 7 + 3 * (NUM_BODIES - 1)  # 76
NV = 6 + 3 * (NUM_BODIES - 1)  # 75
NU = 3 * (NUM_BODIES - 1)  # 69
JOINT_NAMES: tuple[str, ...] = tuple(
    f"{b}_{a}" for b in MJ_NAMES[1:] for a in HINGE_AXES
)

# PD gains (kp, kd, torque limit), the same for the 3 axes of a joint.
_GAINS_BY_GROUP = {
    "Hip": (500.0, 50.0, 200.0),
    "Knee": (500.0, 50.0, 150.0),
    "Ankle": (400.0, 40.0, 100.0),
    "Toe": (200.0, 20.0, 100.0),
    "Torso": (1000.0, 100.0, 200.0),
    "Spine": (1000.0, 100.0, 200.0),
    "Chest": (1000.0, 100.0, 200.0),
    "Neck": (100.0, 10.0, 50.0),
    "Head": (100.0, 10.0, 50.0),
    "Thorax": (400.0, 40.0, 100.0),
    "Shoulder": (400.0, 40.0, 100.0),
    "Elbow": (300.0, 30.0, 60.0),
    "Wrist": (100.0, 10.0, 50.0),
    "Hand": (100.0, 10.0, 50.0),
}


def _group(body: str) -> str:
  return body.split("_", 1)[-1]


# Per actuated DoF (MuJoCo order, 69): gains and limits.
KP = np.array([_GAINS_BY_GROUP[_group(b)][0] for b in MJ_NAMES[1:] for _ in "zyx"])
KD = np.array([_GAINS_BY_GROUP[_group(b)][1] for b in MJ_NAMES[1:] for _ in "zyx"])
TORQUE_LIMIT = np.array(
    [_GAINS_BY_GROUP[_group(b)][2] for b in MJ_NAMES[1:] for _ in "zyx"]
)

_DEG = np.pi / 180.0
_WIDE = (-180.0, 180.0)
_RANGES_DEG = {
    "Knee": {"z": (-11.25, 11.25), "y": (-11.25, 11.25), "x": (-11.25, 180.0)},
    "Ankle": {"z": (-90.0, 90.0), "y": (-90.0, 90.0), "x": (-90.0, 90.0)},
    "Toe": {"z": (-45.0, 45.0), "y": (-45.0, 45.0), "x": (-90.0, 90.0)},
}
# Joint ranges in radians, (69, 2), MuJoCo order.
JOINT_RANGE = np.array(
    [_RANGES_DEG.get(_group(b), {}).get(a, _WIDE) for b in MJ_NAMES[1:]
     for a in HINGE_AXES]
) * _DEG

ARMATURE = 0.01

# Target body masses (kg) from the authors' mesh humanoid at density 1000.
BODY_MASS = {
    "Pelvis": 16.1, "L_Hip": 8.3, "R_Hip": 8.1, "Torso": 6.1, "L_Knee": 3.6,
    "R_Knee": 3.6, "Spine": 5.5, "L_Ankle": 0.7, "R_Ankle": 0.7, "Chest": 13.2,
    "L_Toe": 0.16, "R_Toe": 0.16, "Neck": 0.6, "L_Thorax": 1.1,
    "R_Thorax": 1.1, "Head": 4.3, "L_Shoulder": 2.0, "R_Shoulder": 2.0,
    "L_Elbow": 1.0, "R_Elbow": 1.0, "L_Wrist": 0.3, "R_Wrist": 0.3,
    "L_Hand": 0.16, "R_Hand": 0.16,
}
DENSITY = 1000.0

# Height of the sole below the toe joint (m). The foot boxes reach down to it,
# so the rest pose stands on the floor with the root at `STANDING_ROOT_HEIGHT`.
SOLE_BELOW_TOE = 0.022


def _rest_positions() -> np.ndarray:
  pos = np.zeros((NUM_BODIES, 3))
  for i in range(1, NUM_BODIES):
    pos[i] = pos[MJ_PARENTS[i]] + MJ_OFFSETS[i]
  return pos


REST_POSITIONS = _rest_positions()  # MuJoCo order, relative to the pelvis
STANDING_ROOT_HEIGHT = float(
    -(REST_POSITIONS[MJ_NAMES.index("L_Toe")][2]) + SOLE_BELOW_TOE
)

# Bodies used by the reward and metrics, MuJoCo ids.
END_EFFECTORS = tuple(
    MJ_NAMES.index(n) for n in ("L_Ankle", "R_Ankle", "L_Wrist", "R_Wrist", "Head")
)
HEAD_ID = MJ_NAMES.index("Head")
TOE_IDS = (MJ_NAMES.index("L_Toe"), MJ_NAMES.index("R_Toe"))

# Action classes: index in the 4-way one-hot (none = all zeros).
ACTIONS = ("sit", "push", "avoid", "step")
# S_inter's classes: the actions and the takes without one (success: no fall).
LOCOMOTION = "locomotion"
SUCCESS_CLASSES = ACTIONS + (LOCOMOTION,)
