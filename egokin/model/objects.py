"""The interaction objects: chair, push box on a table, obstacle, step platform.

Sizes and masses are the authors' (FACTS). Each object has a class id (its
index in the 4-way action one-hot) and a pose: (x, y, z, qw, qx, qy, qz) of its
base frame, the point on the floor under its centre.

Dynamics. The chair, the table, the obstacle and the platform are mocap bodies:
immovable, and their pose is per-environment data (`mjData.mocap_pos/quat`), so
one compiled model serves every sampled placement. The authors' obstacle and
platform weigh 40 kg and their chair is "fixed / very heavy"; a person can
barely move them, so this loses little. The 1 kg push box is a free body
(7 qpos, 6 qvel after the humanoid's) resting on the table top.

The obstacle is a MuJoCo cylinder (MJX collides it with capsules; the feet's
contacts go through sole capsules, and box-cylinder pairs are excluded).

Contacts. MJX evaluates every candidate geom pair at every step (there is no
dynamic broad phase), and the constraint solver's size follows the number of
candidate contacts, so each object collides only with the humanoid bodies
its interaction needs (`CONTACT_BODIES`) through its own contact bit
(`CONTACT_BIT`): with all four objects in one model this cuts the constraint
rows from 2,194 to the numbers in docs/BENCHMARKS.md. An object's geoms have
contype = conaffinity = its bit; a humanoid geom's contype holds the bits of
the objects it may touch (`human_contype`); the floor's conaffinity holds the
push box's bit (the box may fall off its table); the table shares the box's
bit (the box rests on it).
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET

import numpy as np

from egokin.model import smpl_constants as C

# Half-extents (m) and masses (kg), FACTS.
CHAIR_SEAT_HALF = (0.209, 0.165, 0.2)
CHAIR_BACK_HALF = (0.209, 0.02, 0.25)
PUSH_BOX_HALF = (0.15, 0.19, 0.12)
PUSH_BOX_MASS = 1.0
TABLE_TOP_HALF = (0.45, 0.35, 0.02)
TABLE_HEIGHT = 0.72  # top surface above the floor
TABLE_LEG_HALF = (0.06, 0.06)
OBSTACLE_RADIUS = 0.279
OBSTACLE_HALF_HEIGHT = 0.345
PLATFORM_HALF = (0.4, 0.4, 0.17)

SCENE_CONTYPE, SCENE_CONAFFINITY = 1, 3  # the floor (with the box bit below)
HUMAN_CONTYPE = 2  # every humanoid geom: collides with the floor
CONTACT_BIT = {"chair": 4, "box": 8, "obstacle": 16, "platform": 32}
CONTACT_BODIES = {
    # Sitting: seat and backrest against pelvis, thighs, back; shins.
    "chair": ("Pelvis", "L_Hip", "R_Hip", "Torso", "Spine", "Chest",
              "L_Knee", "R_Knee"),
    # Pushing the box on its table: forearms and hands; hips at the edge.
    "box": ("Pelvis", "L_Hip", "R_Hip", "L_Elbow", "R_Elbow", "L_Wrist",
            "R_Wrist", "L_Hand", "R_Hand"),
    # Walking around the obstacle: legs, hips, trunk, forearms.
    "obstacle": ("Pelvis", "L_Hip", "R_Hip", "L_Knee", "R_Knee", "L_Ankle",
                 "R_Ankle", "Torso", "Chest", "L_Elbow", "R_Elbow"),
    # Stepping up: feet (soles), toes, shins.
    "platform": ("L_Knee", "R_Knee", "L_Ankle", "R_Ankle", "L_Toe", "R_Toe"),
}
FLOOR_CONAFFINITY = SCENE_CONAFFINITY | CONTACT_BIT["box"]


def human_contype(body: str) -> int:
  """contype of a humanoid body's collision geoms: the floor bit plus the
  bits of the objects whose `CONTACT_BODIES` include the body."""
  bits = HUMAN_CONTYPE
  for name, bodies in CONTACT_BODIES.items():
    if body in bodies:
      bits |= CONTACT_BIT[name]
  return bits


@dataclasses.dataclass(frozen=True)
class ObjectInfo:
  name: str
  action: str  # the interaction it affords
  class_id: int  # index in the action one-hot
  free: bool  # has a free joint (pushable)
  main_body: str  # the body whose pose is the object state o_t


OBJECTS: dict[str, ObjectInfo] = {
    "chair": ObjectInfo("chair", "sit", 0, False, "chair"),
    "box": ObjectInfo("box", "push", 1, True, "box"),
    "obstacle": ObjectInfo("obstacle", "avoid", 2, False, "obstacle"),
    "platform": ObjectInfo("platform", "step", 3, False, "platform"),
}
assert all(C.ACTIONS[o.class_id] == o.action for o in OBJECTS.values())


def _fmt(values) -> str:
  return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


def check_pose(name: str, pose) -> np.ndarray:
  """Validates a 6-DoF pose (7,) = xyz + unit quaternion wxyz."""
  p = np.asarray(pose, dtype=np.float64)
  if p.shape != (7,):
    raise ValueError(
        f"pose of object '{name}': expected shape (7,) = (x, y, z, qw, qx, qy, "
        f"qz), got {p.shape}")
  if not np.all(np.isfinite(p)):
    raise ValueError(f"pose of object '{name}': non-finite values {p.tolist()}")
  n = np.linalg.norm(p[3:])
  if abs(n - 1.0) > 1e-3:
    raise ValueError(
        f"pose of object '{name}': quaternion (qw, qx, qy, qz) must be unit "
        f"length, got norm {n:.4f}")
  p[3:] /= n
  return p


def names_of_classes(class_ids) -> tuple[str, ...]:
  """The objects of class ids (-1: none, skipped), in `OBJECTS` order."""
  ids = {int(c) for c in np.ravel(class_ids)}
  return tuple(o.name for o in OBJECTS.values() if o.class_id in ids)


def check_name(name: str) -> ObjectInfo:
  if name not in OBJECTS:
    raise ValueError(
        f"unknown object '{name}': expected one of {sorted(OBJECTS)}")
  return OBJECTS[name]


def _geom(parent, name, obj, **attrs):
  bit = str(CONTACT_BIT[obj])
  return ET.SubElement(parent, "geom", name=name, contype=bit,
                       conaffinity=bit, **attrs)


def asset_elements() -> list[ET.Element]:
  mats = [ET.Element("material", name=f"obj_{n}", rgba=rgba) for n, rgba in (
      ("chair", "0.55 0.35 0.2 1"), ("table", "0.45 0.42 0.38 1"),
      ("box", "0.85 0.6 0.2 1"), ("obstacle", "0.2 0.45 0.75 1"),
      ("platform", "0.5 0.55 0.5 1"))]
  return mats


def object_bodies(name: str, pose) -> list[ET.Element]:
  """Worldbody children for one object at `pose` (base on the floor)."""
  check_name(name)
  p = check_pose(name, pose)
  pos, quat = _fmt(p[:3]), _fmt(p[3:])
  if name == "chair":
    b = ET.Element("body", name="chair", mocap="true", pos=pos, quat=quat)
    sx, sy, sz = CHAIR_SEAT_HALF
    _geom(b, "chair_seat", "chair", type="box", size=_fmt(CHAIR_SEAT_HALF),
          pos=_fmt((0, 0, sz)), material="obj_chair")
    # Backrest at the +y edge: a person sits facing -y of the chair frame.
    bx, by, bz = CHAIR_BACK_HALF
    _geom(b, "chair_back", "chair", type="box", size=_fmt(CHAIR_BACK_HALF),
          pos=_fmt((0, sy - by, 2 * sz + bz)), material="obj_chair")
    return [b]
  if name == "box":
    t = ET.Element("body", name="table", mocap="true", pos=pos, quat=quat)
    tx, ty, tz = TABLE_TOP_HALF
    _geom(t, "table_top", "box", type="box", size=_fmt(TABLE_TOP_HALF),
          pos=_fmt((0, 0, TABLE_HEIGHT - tz)), material="obj_table")
    leg_h = 0.5 * (TABLE_HEIGHT - 2 * tz)
    # The leg is under the top, out of the interaction: visual only.
    ET.SubElement(t, "geom", name="table_leg", type="box", contype="0",
                  conaffinity="0", size=_fmt((*TABLE_LEG_HALF, leg_h)),
                  pos=_fmt((0, 0, leg_h)), material="obj_table")
    # The box starts on the table top, above the base point.
    box_pos = p[:3] + np.array([0.0, 0.0, TABLE_HEIGHT + PUSH_BOX_HALF[2]])
    b = ET.Element("body", name="box", pos=_fmt(box_pos), quat=quat)
    ET.SubElement(b, "freejoint", name="box_root")
    _geom(b, "box", "box", type="box", size=_fmt(PUSH_BOX_HALF),
          mass=_fmt([PUSH_BOX_MASS]), material="obj_box")
    return [t, b]
  if name == "obstacle":
    b = ET.Element("body", name="obstacle", mocap="true", pos=pos, quat=quat)
    _geom(b, "obstacle", "obstacle", type="cylinder",
          size=_fmt((OBSTACLE_RADIUS, OBSTACLE_HALF_HEIGHT)),
          pos=_fmt((0, 0, OBSTACLE_HALF_HEIGHT)), material="obj_obstacle")
    return [b]
  b = ET.Element("body", name="platform", mocap="true", pos=pos, quat=quat)
  _geom(b, "platform", "platform", type="box", size=_fmt(PLATFORM_HALF),
        pos=_fmt((0, 0, PLATFORM_HALF[2])), material="obj_platform")
  return [b]


def object_geom_names(name: str) -> tuple[str, ...]:
  return {"chair": ("chair_seat", "chair_back"), "box": ("box",),
          "obstacle": ("obstacle",), "platform": ("platform",)}[name]


# Geoms that are part of an object's scene but not the object of interest.
SUPPORT_GEOMS = {"box": ("table_top", "table_leg")}
