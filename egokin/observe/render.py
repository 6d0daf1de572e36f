"""Egocentric (head-camera) rendering of motion takes in varied rooms.

A take (qpos (T, 76) at 30 fps plus its objects' poses) is rendered from the
humanoid's "egocentric" head camera, and on request from the scene's
"third_person" camera, with `mujoco.Renderer` on a headless OpenGL backend.

Scenes. `visual_scene_xml` starts from `egokin.model.scene.scene_xml` and adds,
from a seed and a domain palette (`DOMAINS`: "mocap", a grey capture studio,
and "real", brighter homes), a procedurally textured floor, a room of 4
textured walls around the take's path, static clutter (boxes and cylinders)
kept clear of the path and the objects, and 1-3 lights. Added geoms are
visual only (contype = conaffinity = 0): walls in geom group 2, clutter in
group 1. The wearer's head geom is moved to group 3 so the egocentric view,
which disables group 3, is not blocked by it; the third-person preview shows
group 3 and hides the walls (group 2), as its fixed camera may stand outside
the room.

Object poses. For the push box, `obj_pose` is the box body's pose (its centre,
the free joint's qpos); the table is placed under the box's first pose. For
the static objects (chair, obstacle, platform), `obj_pose` is the base pose
(the floor point under the centre) and sets the mocap pose each frame.

GL. `select_gl_backend()` uses MUJOCO_GL when it names egl or osmesa, else
tries EGL then OSMesa, each first in a subprocess (PyOpenGL fixes its platform
on first import, so a failed try would poison this process), and makes
`mujoco.Renderer` use the first that works. It raises `RenderBackendError`
naming the missing library when none does.
"""

from __future__ import annotations

import colorsys
import ctypes.util
import dataclasses
import functools
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator, Sequence

import mujoco
import numpy as np

from egokin.model import objects as objs
from egokin.model import scene as scene_lib
from egokin.model import humanoid
from egokin.observe import video as video_lib

FPS = 30.0
HEAD_GEOM = "Head"
HEAD_GROUP = 3  # geom group of the wearer's head, hidden in the ego view
WALL_GROUP = 2
CLUTTER_GROUP = 1
THIRD_PERSON_CAMERA = "third_person"


class RenderBackendError(RuntimeError):
  """No headless OpenGL backend (EGL or OSMesa) is usable."""


# ----------------------------------------------------------------------------
# Headless GL.

_BACKEND_LIBS = {"egl": ("EGL", "libEGL.so.1 (apt: libegl1 libegl-mesa0 "
                                "libgl1 libgl1-mesa-dri)"),
                 "osmesa": ("OSMesa", "libOSMesa.so (apt: libosmesa6)")}

_PROBE = """
import os, sys
os.environ['MUJOCO_GL'] = sys.argv[1]
os.environ['PYOPENGL_PLATFORM'] = sys.argv[1]
import mujoco
m = mujoco.MjModel.from_xml_string(
    '<mujoco><worldbody><geom type="sphere" size="1"/></worldbody></mujoco>')
r = mujoco.Renderer(m, 8, 8)
r.update_scene(mujoco.MjData(m))
assert r.render().shape == (8, 8, 3)
r.close()
"""


def _backend_module(name: str):
  if name == "egl":
    import mujoco.egl as mod  # pylint: disable=import-outside-toplevel
  else:
    import mujoco.osmesa as mod  # pylint: disable=import-outside-toplevel
  return mod


def _probe(name: str) -> str | None:
  """Why backend `name` cannot render (None when it can)."""
  lib, hint = _BACKEND_LIBS[name]
  if ctypes.util.find_library(lib) is None:
    return f"{name}: library {hint} not found"
  try:
    res = subprocess.run([sys.executable, "-c", _PROBE, name],
                         capture_output=True, text=True, timeout=120)
  except (OSError, subprocess.TimeoutExpired) as e:
    return f"{name}: probe failed ({e})"
  if res.returncode != 0:
    last = (res.stderr.strip().splitlines() or ["unknown error"])[-1]
    return f"{name}: cannot create a context ({last})"
  return None


@functools.lru_cache(maxsize=1)
def select_gl_backend() -> str:
  """Chooses a headless GL backend for `mujoco.Renderer`; returns its name.

  Returns:
    "egl" or "osmesa".

  Raises:
    RenderBackendError: neither works here; the message names what is missing.
  """
  # pylint: disable-next=import-outside-toplevel
  from mujoco.rendering.classic import gl_context
  requested = os.environ.get("MUJOCO_GL", "").strip().lower()
  candidates = [requested] if requested in _BACKEND_LIBS else ["egl", "osmesa"]
  platform = os.environ.get("PYOPENGL_PLATFORM", "").strip().lower()
  if "OpenGL" in sys.modules and platform:
    # PyOpenGL is loaded already; only its platform can work in this process.
    candidates = [c for c in candidates if c == platform] or candidates[:0]
  reasons = []
  for name in candidates:
    why = _probe(name)
    if why is not None:
      reasons.append(why)
      continue
    os.environ.setdefault("PYOPENGL_PLATFORM", name)
    try:
      gl_context.GLContext = _backend_module(name).GLContext
    except ImportError as e:
      reasons.append(f"{name}: {e}")
      continue
    return name
  if not candidates:
    reasons.append(f"PyOpenGL is already loaded for platform {platform!r}; "
                   "set MUJOCO_GL=egl or osmesa before importing mujoco")
  raise RenderBackendError(
      "no headless OpenGL backend for MuJoCo rendering: " + "; ".join(reasons)
      + ". Install Mesa (apt-get install libegl1 libgl1 libegl-mesa0 "
      "libgl1-mesa-dri libosmesa6) or set MUJOCO_GL.")


def make_renderer(m: mujoco.MjModel, height: int, width: int
                  ) -> mujoco.Renderer:
  """A `mujoco.Renderer` on the headless backend; close it when done."""
  select_gl_backend()
  return mujoco.Renderer(m, height=height, width=width)


def scene_option(egocentric: bool) -> mujoco.MjvOption:
  """Geom groups shown: ego view hides the head (group 3), keeps walls;
  third-person view shows the head and hides the walls (group 2)."""
  opt = mujoco.MjvOption()
  opt.geomgroup[:] = 1
  opt.geomgroup[4:] = 0
  if egocentric:
    opt.geomgroup[HEAD_GROUP] = 0
  else:
    opt.geomgroup[WALL_GROUP] = 0
  return opt


# ----------------------------------------------------------------------------
# Scene variation.


@dataclasses.dataclass(frozen=True)
class Palette:
  """Ranges a domain's appearance is drawn from (colours in HSV, [0, 1])."""

  name: str
  floor_textures: tuple[str, ...]
  wall_textures: tuple[str, ...]
  hue: tuple[float, float]
  saturation: tuple[float, float]
  value: tuple[float, float]
  n_clutter: tuple[int, int]  # inclusive
  n_lights: tuple[int, int]  # inclusive, within 1-3
  light_diffuse: tuple[float, float]
  light_warmth: float  # max red-over-blue tint of lights
  speckle: float  # probability of random texture marks (helps optical flow)


DOMAINS: dict[str, Palette] = {
    # A motion-capture studio: grey, dark or blue-grey, even bright light.
    "mocap": Palette("mocap", ("checker", "flat", "gradient"),
                     ("flat", "gradient", "checker"), (0.5, 0.7), (0.0, 0.25),
                     (0.15, 0.7), (2, 6), (2, 3), (0.4, 0.6), 0.05, 0.5),
    # Homes and offices: any hue, warmer and more varied light, more clutter.
    "real": Palette("real", ("checker", "gradient", "flat"),
                    ("gradient", "flat", "checker"), (0.0, 1.0), (0.1, 0.6),
                    (0.25, 0.95), (4, 12), (1, 3), (0.3, 0.8), 0.25, 0.7),
}


@dataclasses.dataclass(frozen=True)
class RoomConfig:
  """Geometry of the generated room (metres)."""

  margin: float = 2.5  # room walls this far beyond the path's bounding box
  min_half_size: float = 3.0
  wall_height: float = 3.0
  wall_thickness: float = 0.1
  clearance: float = 0.8  # clutter keeps this far from the path and objects
  n_clutter: int | None = None  # override the palette's clutter count


def palette(domain: str | Palette) -> Palette:
  if isinstance(domain, Palette):
    return domain
  if domain not in DOMAINS:
    raise ValueError(f"unknown domain {domain!r}: expected one of "
                     f"{sorted(DOMAINS)}")
  return DOMAINS[domain]


def _fmt(values) -> str:
  return " ".join(f"{float(v):.6g}" for v in np.ravel(values))


def _colour(rng: np.random.Generator, pal: Palette,
            hue: float | None = None) -> np.ndarray:
  """An RGB colour in [0, 1] from the palette (near `hue` if given)."""
  h = rng.uniform(*pal.hue) if hue is None else hue + rng.uniform(-0.04, 0.04)
  return np.array(colorsys.hsv_to_rgb(h % 1.0, rng.uniform(*pal.saturation),
                                      rng.uniform(*pal.value)))


def _texture(rng, pal, name, builtin, tex_type="2d") -> ET.Element:
  """A builtin texture whose two colours share a palette hue."""
  hue = rng.uniform(*pal.hue)
  c1, c2 = _colour(rng, pal, hue), _colour(rng, pal, hue)
  attrs = dict(name=name, type=tex_type, builtin=builtin, rgb1=_fmt(c1),
               rgb2=_fmt(c2), width="256", height="256")
  if rng.uniform() < pal.speckle:
    attrs.update(mark="random", random=_fmt([rng.uniform(0.02, 0.1)]),
                 markrgb=_fmt(_colour(rng, pal, hue)))
  return ET.Element("texture", **attrs)


def _room_bounds(keep_out_xy: np.ndarray, room: RoomConfig):
  lo, hi = keep_out_xy.min(0), keep_out_xy.max(0)
  centre = 0.5 * (lo + hi)
  half = np.maximum(0.5 * (hi - lo) + room.margin, room.min_half_size)
  return centre, half


def visual_scene_xml(objects: Sequence[str] = (), poses=None, *,
                     seed: int = 0, domain: str | Palette = "mocap",
                     keep_out_xy: np.ndarray | None = None,
                     room: RoomConfig = RoomConfig()) -> str:
  """MJCF of a scene with a seeded room, clutter and lights for rendering.

  Args:
    objects: object names, as for `scene_xml`.
    poses: object base poses, as for `scene_xml`.
    seed: varies textures, colours, clutter and lights.
    domain: a `DOMAINS` key or a `Palette`.
    keep_out_xy: (N, 2) world xy points (m) the room must enclose and clutter
      avoid: the take's root path and object positions. Default: the origin.
    room: room geometry.

  Returns:
    MJCF text; compiles with `mujoco.MjModel.from_xml_string`.
  """
  pal = palette(domain)
  rng = np.random.default_rng(seed)
  pts = (np.zeros((1, 2)) if keep_out_xy is None or len(keep_out_xy) == 0
         else np.asarray(keep_out_xy, np.float64).reshape(-1, 2))
  root = ET.fromstring(scene_lib.scene_xml(objects, poses))
  asset, world = root.find("asset"), root.find("worldbody")

  # Floor: replace the grid texture in place (the floor material uses it).
  grid = asset.find("texture[@name='grid']")
  new = _texture(rng, pal, "grid", str(rng.choice(pal.floor_textures)))
  grid.attrib.clear()
  grid.attrib.update(new.attrib)
  floor_mat = asset.find("material[@name='floor']")
  rep = rng.uniform(3.0, 12.0)
  floor_mat.set("texrepeat", _fmt((rep, rep)))
  floor_mat.set("texuniform", "false")

  # The wearer's head is hidden from the egocentric camera.
  head = world.find(f".//geom[@name='{HEAD_GEOM}']")
  head.set("group", str(HEAD_GROUP))

  # Lights: replace the default sun by 1-3 spot lights at random positions.
  for light in world.findall("light"):
    world.remove(light)
  centre, half = _room_bounds(pts, room)
  n_lights = int(rng.integers(pal.n_lights[0], pal.n_lights[1] + 1))
  for i in range(max(1, min(3, n_lights))):
    pos = np.r_[centre + rng.uniform(-0.8, 0.8, 2) * half,
                room.wall_height - 0.2]
    target = np.r_[centre + rng.uniform(-0.3, 0.3, 2) * half, 0.0]
    d = rng.uniform(*pal.light_diffuse)
    warm = rng.uniform(0.0, pal.light_warmth)
    ET.SubElement(world, "light", name=f"room_light{i}", pos=_fmt(pos),
                  dir=_fmt(target - pos), directional="false",
                  diffuse=_fmt(np.clip(d * np.r_[1 + warm, 1, 1 - warm], 0, 1)),
                  specular="0.1 0.1 0.1", cutoff="80", exponent="1",
                  castshadow="false")
  root.find("visual/headlight").set(
      "ambient", _fmt([rng.uniform(0.2, 0.4)] * 3))

  # Walls: 4 textured boxes around the path.
  t, hz = room.wall_thickness, 0.5 * room.wall_height
  for i, (axis, sign) in enumerate(((0, 1), (0, -1), (1, 1), (1, -1))):
    asset.append(_texture(rng, pal, f"wall{i}",
                          str(rng.choice(pal.wall_textures)), "cube"))
    r = rng.uniform(0.5, 3.0)
    ET.SubElement(asset, "material", name=f"wall{i}", texture=f"wall{i}",
                  texrepeat=_fmt((r, r)), texuniform="true")
    pos = np.r_[centre, hz]
    pos[axis] += sign * (half[axis] + 0.5 * t)
    size = np.r_[half + t, hz]
    size[axis] = 0.5 * t
    ET.SubElement(world, "geom", name=f"wall{i}", type="box", size=_fmt(size),
                  pos=_fmt(pos), material=f"wall{i}", contype="0",
                  conaffinity="0", group=str(WALL_GROUP))

  # Clutter: static visual boxes and cylinders away from the path.
  n = (room.n_clutter if room.n_clutter is not None
       else int(rng.integers(pal.n_clutter[0], pal.n_clutter[1] + 1)))
  placed = 0
  for _ in range(50 * n):
    if placed >= n:
      break
    kind = "box" if rng.uniform() < 0.6 else "cylinder"
    r = rng.uniform(0.1, 0.4)
    h = rng.uniform(0.05, 0.6)
    xy = centre + rng.uniform(-1, 1, 2) * (half - r - 0.05)
    if np.min(np.linalg.norm(pts - xy, axis=1)) < room.clearance + r:
      continue
    size = (r, rng.uniform(0.1, 0.4), h) if kind == "box" else (r, h)
    yaw = rng.uniform(0, np.pi)
    ET.SubElement(world, "geom", name=f"clutter{placed}", type=kind,
                  size=_fmt(size), pos=_fmt((*xy, h)),
                  euler=_fmt((0, 0, yaw)),
                  rgba=_fmt((*_colour(rng, pal), 1.0)), contype="0",
                  conaffinity="0", group=str(CLUTTER_GROUP))
    placed += 1
  ET.indent(root)
  return ET.tostring(root, encoding="unicode")


# ----------------------------------------------------------------------------
# Takes.


@dataclasses.dataclass(frozen=True)
class Take:
  """What rendering a take needs. T frames at 30 fps, K objects."""

  name: str
  qpos: np.ndarray  # (T, 76)
  obj_names: tuple[str, ...] = ()
  obj_pose: np.ndarray | None = None  # (T, K, 7), see the module docstring

  @property
  def num_frames(self) -> int:
    return int(self.qpos.shape[0])


@dataclasses.dataclass(frozen=True)
class VisualScene:
  xml: str
  model: mujoco.MjModel
  ids: scene_lib.SceneIds
  objects: tuple[str, ...]


def take_from_clip(clip) -> Take:
  """A `Take` of an `egokin.motion.clip.MotionClip`."""
  return Take(clip.name, np.asarray(clip.qpos), tuple(clip.obj_names),
              None if clip.obj_pose is None else np.asarray(clip.obj_pose))


def takes_from_library(lib, limit: int | None = None) -> list[Take]:
  """Unpadded `Take`s of a `MotionLibrary` (its main object, if any)."""
  names_by_class = {o.class_id: o.name for o in objs.OBJECTS.values()}
  n = lib.num_clips if limit is None else min(limit, lib.num_clips)
  out = []
  for i in range(n):
    arrays = lib.clip(i)
    cls = int(lib.obj_class[i])
    if cls in names_by_class:
      out.append(Take(lib.names[i], arrays["qpos"], (names_by_class[cls],),
                      arrays["obj_pose"][:, None]))
    else:
      out.append(Take(lib.names[i], arrays["qpos"]))
  return out


def _base_poses(take: Take) -> dict[str, np.ndarray]:
  """Scene-build poses: the table under the box, static objects at frame 0."""
  poses = {}
  for k, name in enumerate(take.obj_names):
    p = np.array(take.obj_pose[0, k], np.float64)
    if name == "box":
      yaw = 2.0 * np.arctan2(p[6], p[3])  # yaw part of the box orientation
      p = np.r_[p[:2], 0.0, np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
    poses[name] = p
  return poses


def build_take_scene(take: Take, *, seed: int = 0,
                     domain: str | Palette = "mocap",
                     room: RoomConfig = RoomConfig()) -> VisualScene:
  """Compiles the visual scene of a take (room around its root path)."""
  pts = [np.asarray(take.qpos)[:, :2]]
  if take.obj_names:
    pts.append(np.asarray(take.obj_pose)[:, :, :2].reshape(-1, 2))
  xml = visual_scene_xml(take.obj_names, _base_poses(take), seed=seed,
                         domain=domain, keep_out_xy=np.concatenate(pts, 0),
                         room=room)
  return compile_scene(xml, take.obj_names)


def compile_scene(xml: str, objects: Sequence[str] = ()) -> VisualScene:
  """Compiles visual-scene MJCF (e.g. `visual_scene_xml` output, edited)."""
  m = mujoco.MjModel.from_xml_string(xml)
  return VisualScene(xml, m, scene_lib.resolve_ids(m, objects),
                     tuple(objects))


def set_frame(scene: VisualScene, d: mujoco.MjData, qpos_t: np.ndarray,
              obj_pose_t: np.ndarray | None = None) -> None:
  """Writes one frame's humanoid qpos (76,) and object poses (K, 7) into `d`
  and runs `mj_forward` (positions, cameras, lights)."""
  d.qpos[:qpos_t.shape[0]] = qpos_t
  for k, name in enumerate(scene.objects):
    p = obj_pose_t[k]
    if name == "box":
      a = scene.ids.box_qpos_adr
      d.qpos[a:a + 7] = p
    else:
      mid = scene.ids.object_mocap[name]
      d.mocap_pos[mid] = p[:3]
      d.mocap_quat[mid] = p[3:] / np.linalg.norm(p[3:])
  mujoco.mj_forward(scene.model, d)


def render_frames(scene: VisualScene, take: Take, width: int = 224,
                  height: int = 224, third_person: bool = False
                  ) -> Iterator[tuple[np.ndarray, np.ndarray | None]]:
  """Renders a take frame by frame.

  Args:
    scene: from `build_take_scene` / `compile_scene`, with the take's objects.
    take: the motion; T frames.
    width, height: image size, pixels.
    third_person: also render the "third_person" camera.

  Yields:
    T pairs (ego, third): (H, W, 3) uint8 RGB from the egocentric camera, and
    from the third-person camera (None unless `third_person`).
  """
  m = scene.model
  d = mujoco.MjData(m)
  ego_opt, third_opt = scene_option(True), scene_option(False)
  cam = humanoid.HEAD_CAMERA_NAME
  renderer = make_renderer(m, height, width)
  try:
    for t in range(take.num_frames):
      obj = None if take.obj_pose is None else take.obj_pose[t]
      set_frame(scene, d, take.qpos[t], obj)
      renderer.update_scene(d, camera=cam, scene_option=ego_opt)
      ego = renderer.render().copy()
      third = None
      if third_person:
        renderer.update_scene(d, camera=THIRD_PERSON_CAMERA,
                              scene_option=third_opt)
        third = renderer.render().copy()
      yield ego, third
  finally:
    renderer.close()


def render_take(scene: VisualScene, take: Take, width: int = 224,
                height: int = 224, third_person: bool = False
                ) -> tuple[np.ndarray, np.ndarray | None]:
  """All frames at once: ego (T, H, W, 3) uint8 and third (T, H, W, 3) or
  None; see `render_frames`."""
  ego, third = zip(*render_frames(scene, take, width, height, third_person))
  return np.stack(ego), (np.stack(third) if third_person else None)


def safe_filename(name: str) -> str:
  """A take name as a file name (path separators and odd characters -> _)."""
  return re.sub(r"[^A-Za-z0-9._-]+", "_", name).strip("._") or "take"


def write_take_videos(take: Take, out_dir: str, *, seed: int = 0,
                      domain: str | Palette = "mocap", width: int = 224,
                      height: int = 224, preview: bool = False,
                      fps: float = FPS, room: RoomConfig = RoomConfig()
                      ) -> dict:
  """Renders a take to `out_dir/<name>.mp4` (and `<name>_third.mp4`).

  Files are written atomically. Returns a record of what was written:
  name, files, frames, size, seed, domain.
  """
  scene = build_take_scene(take, seed=seed, domain=domain, room=room)
  base = os.path.join(out_dir, safe_filename(take.name))
  ego_path, third_path = base + ".mp4", base + "_third.mp4"
  with video_lib.video_writer(ego_path, fps, (width, height)) as write_ego:
    if preview:
      with video_lib.video_writer(third_path, fps,
                                  (width, height)) as write_third:
        for ego, third in render_frames(scene, take, width, height, True):
          write_ego(ego)
          write_third(third)
    else:
      for ego, _ in render_frames(scene, take, width, height, False):
        write_ego(ego)
  files = [ego_path] + ([third_path] if preview else [])
  return {"name": take.name, "files": files, "frames": take.num_frames,
          "width": width, "height": height, "fps": fps, "seed": int(seed),
          "domain": palette(domain).name}
