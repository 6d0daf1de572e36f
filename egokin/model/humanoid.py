"""MJCF of the SMPL-shaped humanoid, generated from `smpl_constants`.

`humanoid_body_element()` returns the `<body name="Pelvis">` tree (geoms, joints,
the head camera); `humanoid_actuators()` the 69 position actuators. The scene
builder (`egokin.model.scene`) puts them into a full model with floor, lights
and objects.

Geoms. Limbs are capsules from a joint to its child joint (the distal cap ends
at the child joint); pelvis, abdomen and chest are lateral capsules; the head a
sphere; each foot a box from heel to toe joint plus a toe box, with the soles
level. Radii (box widths for the feet) are solved so that every body's mass at
density 1000 equals the authors' mesh humanoid's (`BODY_MASS`).

Limits. Only knees, ankles and toes have joint ranges (FACTS); the +-180 degree
joints are left unlimited, which removes 45 always-present limit rows from the
constraint solver (MJX keeps a row per limited joint).

Control. Each hinge has a MuJoCo position actuator with the FACTS gains
(`kp`, and `kv` for the damping) and `forcerange` = the torque limit. With the
`implicitfast` integrator the damping term is integrated implicitly, which is
what the authors' hand-written "stable PD" approximates; it is stable at
450 Hz with kd = kp / 10 and it costs nothing extra in MJX.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET

import numpy as np

from egokin.model import objects as objs
from egokin.model import smpl_constants as C

# Contact bits (egokin.model.objects): a humanoid geom's contype is the floor
# bit 2 plus the bits of the objects it may touch; its conaffinity 1 meets
# the floor's contype only, so the humanoid does not collide with itself.
HUMAN_CONAFFINITY = 1

# Egocentric camera: in front of the eyes, pitched down like a head-mounted
# camera, 90 degree vertical field of view.
HEAD_CAMERA_NAME = "egocentric"
HEAD_CAMERA_POS = (0.0, -0.125, 0.10)
HEAD_CAMERA_PITCH_DEG = 15.0
HEAD_CAMERA_FOVY = 90.0


@dataclasses.dataclass(frozen=True)
class GeomSpec:
  """One collision / visual geom of a body, in the body frame (metres)."""

  type: str  # "capsule" | "sphere" | "box"
  size: tuple[float, ...]
  fromto: tuple[float, ...] | None = None
  pos: tuple[float, float, float] | None = None

  def volume(self) -> float:
    if self.type == "sphere":
      return 4.0 / 3.0 * np.pi * self.size[0] ** 3
    if self.type == "box":
      return 8.0 * float(np.prod(self.size))
    r = self.size[0]
    a, b = np.asarray(self.fromto[:3]), np.asarray(self.fromto[3:])
    return np.pi * r * r * float(np.linalg.norm(b - a)) + 4.0 / 3.0 * np.pi * r**3


def _solve(volume_of, target_volume: float, lo=1e-3, hi=0.5) -> float:
  """Bisection on a monotone volume(x) = target."""
  for _ in range(80):
    mid = 0.5 * (lo + hi)
    if volume_of(mid) < target_volume:
      lo = mid
    else:
      hi = mid
  return 0.5 * (lo + hi)


def _limb_capsule(child_offset: np.ndarray, volume: float) -> GeomSpec:
  """Capsule from the joint to the child joint, distal cap ending there."""
  length = float(np.linalg.norm(child_offset))
  direction = child_offset / length

  def make(r):
    end = direction * max(length - r, 1e-4)
    return GeomSpec("capsule", (r,), fromto=(0.0, 0.0, 0.0, *end))

  r = _solve(lambda r: make(r).volume(), volume, hi=length)
  return make(r)


def _lateral_capsule(center, half_width: float, volume: float) -> GeomSpec:
  cx, cy, cz = center

  def make(r):
    return GeomSpec(
        "capsule", (r,),
        fromto=(cx - half_width, cy, cz, cx + half_width, cy, cz))

  return make(_solve(lambda r: make(r).volume(), volume))


def _foot_boxes(side: str) -> dict[str, GeomSpec]:
  """Heel-to-toe box on the ankle body and a toe box, soles level."""
  toe = C.MJ_OFFSETS[C.MJ_NAMES.index(f"{side}_Toe")]
  sole_ankle = toe[2] - C.SOLE_BELOW_TOE  # sole height in the ankle frame
  heel_y = 0.05  # heel reaches 5 cm behind the ankle joint (+y is backward)
  hy = 0.5 * (heel_y - toe[1])
  hz = 0.5 * (-0.02 - sole_ankle)  # up to 2 cm below the ankle joint
  vol = C.BODY_MASS[f"{side}_Ankle"] / C.DENSITY
  hx = vol / (8.0 * hy * hz)
  ankle = GeomSpec(
      "box", (hx, hy, hz),
      pos=(0.5 * toe[0], 0.5 * (heel_y + toe[1]), sole_ankle + hz))
  t_hy, t_top = 0.025, 0.015
  t_hz = 0.5 * (t_top + C.SOLE_BELOW_TOE)
  t_hx = C.BODY_MASS[f"{side}_Toe"] / C.DENSITY / (8.0 * t_hy * t_hz)
  toe_box = GeomSpec(
      "box", (t_hx, t_hy, t_hz), pos=(0.0, -t_hy, t_top - t_hz))
  return {f"{side}_Ankle": ankle, f"{side}_Toe": toe_box}


SOLE_CAPSULE_RADIUS = 0.01


def sole_capsules(box: GeomSpec) -> tuple[GeomSpec, GeomSpec]:
  """Two capsules along the inner and outer bottom edges of a foot box.

  They carry the foot's contacts with the floor and objects; the box itself is
  visual and carries the mass. Reason: MJX's plane-box collision keeps only
  the corners within 1 mm of the deepest one, so a tilted box foot gets
  fewer contacts in MJX than in C MuJoCo and the two diverge; capsule-plane
  gives the same two end contacts per capsule in both.
  """
  r = SOLE_CAPSULE_RADIUS
  (cx, cy, cz), (hx, hy, hz) = box.pos, box.size
  z = cz - hz + r
  return tuple(
      GeomSpec("capsule", (r,),
               fromto=(x, cy - hy + r, z, x, cy + hy - r, z))
      for x in (cx - hx + r, cx + hx - r))


def body_geoms() -> dict[str, GeomSpec]:
  """The geom of every body, sized to its target mass."""
  off = {n: C.MJ_OFFSETS[i] for i, n in enumerate(C.MJ_NAMES)}
  vol = {n: m / C.DENSITY for n, m in C.BODY_MASS.items()}
  geoms: dict[str, GeomSpec] = {}
  hip_z = 0.5 * (off["L_Hip"][2] + off["R_Hip"][2])
  geoms["Pelvis"] = _lateral_capsule((0.0, 0.0, 0.4 * hip_z), 0.07, vol["Pelvis"])
  geoms["Torso"] = _lateral_capsule(0.5 * off["Spine"], 0.06, vol["Torso"])
  geoms["Spine"] = _lateral_capsule(0.5 * off["Chest"], 0.06, vol["Spine"])
  geoms["Chest"] = _lateral_capsule(0.45 * off["Neck"], 0.09, vol["Chest"])
  r_head = (3.0 * vol["Head"] / (4.0 * np.pi)) ** (1.0 / 3.0)
  geoms["Head"] = GeomSpec("sphere", (r_head,), pos=(0.0, -0.02, 0.09))
  for side in ("L", "R"):
    chains = (("Hip", "Knee"), ("Knee", "Ankle"), ("Thorax", "Shoulder"),
              ("Shoulder", "Elbow"), ("Elbow", "Wrist"), ("Wrist", "Hand"))
    for body, child in chains:
      geoms[f"{side}_{body}"] = _limb_capsule(
          off[f"{side}_{child}"], vol[f"{side}_{body}"])
    # The hand has no child: continue along the wrist -> hand direction.
    hand_dir = off[f"{side}_Hand"] / np.linalg.norm(off[f"{side}_Hand"])
    geoms[f"{side}_Hand"] = _limb_capsule(0.08 * hand_dir, vol[f"{side}_Hand"])
    geoms.update(_foot_boxes(side))
  geoms["Neck"] = _limb_capsule(off["Head"], vol["Neck"])
  return geoms


def _fmt(values) -> str:
  return " ".join(f"{float(v):.9g}" for v in np.ravel(values))


def _camera_xyaxes(pitch_deg: float) -> str:
  s, c = np.sin(np.radians(pitch_deg)), np.cos(np.radians(pitch_deg))
  # Camera looks along its -z: forward is -y, pitched down; +y_cam is up.
  return _fmt((-1.0, 0.0, 0.0, 0.0, -s, c))


def humanoid_body_element(root_pos=(0.0, 0.0, None),
                          collide_bodies=None) -> ET.Element:
  """The `<body name="Pelvis">` tree with joints, geoms and the head camera.

  Args:
    root_pos: pelvis position; z defaults to the standing height.
    collide_bodies: names of the bodies whose geoms collide with the scene;
      None for all. The others stay visible but take no contacts (fewer
      contact pairs, a speed knob measured in docs/BENCHMARKS.md).
  """
  geoms = body_geoms()
  x, y, z = root_pos
  z = C.STANDING_ROOT_HEIGHT if z is None else z
  elements: list[ET.Element] = []
  for i, name in enumerate(C.MJ_NAMES):
    pos = (x, y, z) if i == 0 else C.MJ_OFFSETS[i]
    body = ET.Element("body", name=name, pos=_fmt(pos))
    if i == 0:
      ET.SubElement(body, "freejoint", name="root")
    else:
      for axis, (lo, hi) in zip(
          C.HINGE_AXES, C.JOINT_RANGE[3 * (i - 1): 3 * i]):
        vec = {"x": "1 0 0", "y": "0 1 0", "z": "0 0 1"}[axis]
        attrs = {}
        if hi - lo < 2 * np.pi - 1e-6:  # +-180 deg joints stay unlimited
          attrs["range"] = _fmt((lo, hi))
        ET.SubElement(body, "joint", name=f"{name}_{axis}", type="hinge",
                      axis=vec, **attrs)
    g = geoms[name]
    collides = collide_bodies is None or name in collide_bodies
    contype = objs.human_contype(name)
    attrs = dict(name=name, type=g.type, size=_fmt(g.size),
                 contype=str(contype if collides else 0),
                 conaffinity=str(HUMAN_CONAFFINITY if collides else 0),
                 material="humanoid")
    if g.fromto is not None:
      attrs["fromto"] = _fmt(g.fromto)
    if g.pos is not None:
      attrs["pos"] = _fmt(g.pos)
    soles = sole_capsules(g) if g.type == "box" else ()
    if soles:  # a foot: the box is mass and looks, the soles take contacts
      attrs.update(contype="0", conaffinity="0")
    ET.SubElement(body, "geom", **attrs)
    for k, sole in enumerate(soles):
      ET.SubElement(
          body, "geom", name=f"{name}_sole{k}", type="capsule",
          size=_fmt(sole.size), fromto=_fmt(sole.fromto), density="0",
          contype=str(contype if collides else 0),
          conaffinity=str(HUMAN_CONAFFINITY if collides else 0),
          group="3", rgba="0.3 0.3 0.3 1")
    if name == "Head":
      ET.SubElement(body, "camera", name=HEAD_CAMERA_NAME,
                    pos=_fmt(HEAD_CAMERA_POS),
                    xyaxes=_camera_xyaxes(HEAD_CAMERA_PITCH_DEG),
                    fovy=_fmt([HEAD_CAMERA_FOVY]))
    if i > 0:
      elements[C.MJ_PARENTS[i]].append(body)
    elements.append(body)
  return elements[0]


def humanoid_actuators() -> ET.Element:
  """69 position actuators with implicit damping and torque limits."""
  act = ET.Element("actuator")
  for j, joint in enumerate(C.JOINT_NAMES):
    lo, hi = C.JOINT_RANGE[j]
    ET.SubElement(
        act, "position", name=joint, joint=joint,
        kp=_fmt([C.KP[j]]), kv=_fmt([C.KD[j]]),
        forcelimited="true",
        forcerange=_fmt((-C.TORQUE_LIMIT[j], C.TORQUE_LIMIT[j])),
        ctrllimited="false")
  return act
