"""Scenes: the humanoid, a floor, lights and any set of objects, as one model.

`build_scene(objects, poses)` returns a `Scene`: the MJCF text, the compiled
`mujoco.MjModel` and a `SceneIds` of every id the envs and metrics need,
resolved once here, so traced code never looks a name up.

Physics options (`PhysicsOptions`) are part of the model: 450 Hz, implicitfast
integration, Newton solver with few iterations (chosen by measurement, see
docs/BENCHMARKS.md), 15 substeps per 30 Hz policy step.
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence

import mujoco
import numpy as np

from egokin.model import humanoid, objects as objs
from egokin.model import smpl_constants as C


@dataclasses.dataclass(frozen=True)
class PhysicsOptions:
  """Simulator settings. `n_substeps` physics steps make one policy step."""

  timestep: float = 1.0 / 450.0
  n_substeps: int = 15
  integrator: str = "implicitfast"
  solver: str = "Newton"
  iterations: int = 4
  ls_iterations: int = 8
  cone: str = "pyramidal"
  jacobian: str = "auto"
  floor_friction: float = 1.0
  # Bodies whose geoms take contacts (None: all 24). See humanoid.py.
  collide_bodies: tuple[str, ...] | None = None
  # MJX implementation of the batched envs: "jax" or "warp" (MuJoCo Warp;
  # needs warp-lang). C MuJoCo paths ignore it.
  mjx_impl: str = "jax"
  # Warp only: the most envs one batch of a model may run. Its contact
  # buffer, shared by the batch, is sized for this many envs.
  warp_max_envs: int = 16384
  # Warp only: how MuJoCo Warp captures its CUDA graphs. "auto": MJX's own
  # choice (WARP on a GPU; the CPU takes no graph mode). Else a member of
  # warp.JaxCallableGraphMode: "WARP" replays a captured graph only for the
  # buffer addresses it was captured with, so a jitted call whose buffers
  # moved captures again; "WARP_STAGED" captures once against staging
  # buffers (copies in and out inside the graph), reused for any addresses;
  # "NONE" launches the kernels without a graph.
  warp_graph_mode: str = "auto"
  # Warp only: whether the solver's loop is a CUDA graph conditional (while)
  # node, which stops when every env has converged (MuJoCo Warp's default),
  # or `iterations` unrolled passes whose kernels skip converged envs. The
  # results are the same. On an H100 a profile shows a ~2 ms wait at the
  # node's entry in most physics steps; unrolled, it turns into as much GPU
  # work, at the same speed (docs/BENCHMARKS.md).
  warp_graph_conditional: bool = True
  # Warp only: up to how many dofs a kinematic tree's mass matrix is
  # factored densely (tile Cholesky); larger trees take sparse LDL, one
  # kernel per tree depth. 64 is MuJoCo Warp's own limit; the humanoid is
  # one tree of 75 dofs, so >= 75 factors it densely. The physics is the
  # same either way (tests/test_warp.py); dense, the physics ran 35% slower
  # on an H100 (52,830 against 81,568 policy steps/s at 32,768 envs;
  # docs/BENCHMARKS.md), so the default stays sparse.
  warp_dense_mass_max: int = 64
  # Warp only: the sparse LDL factor as one fused kernel a factorization
  # (egokin/warp_factor.py: one thread block a world, this many threads on a
  # GPU, a barrier between tree depths, no atomics) instead of MuJoCo Warp's
  # kernel per depth; 0: MuJoCo Warp's own. The same factor up to float32
  # rounding (tests against C MuJoCo in tests/test_warp_factor.py). On an
  # H200 the physics ran 1.24x MuJoCo Warp's factor's at 32 threads (111,694
  # against 90,026 policy steps/s, 32,768 envs; 64: 1.15x, 128: 1.03x;
  # docs/BENCHMARKS.md).
  warp_fused_factor: int = 32

  @property
  def control_dt(self) -> float:
    return self.timestep * self.n_substeps


@dataclasses.dataclass(frozen=True)
class SceneIds:
  """Static ids of a scene, numpy / Python only."""

  body: np.ndarray  # (24,) MuJoCo body ids of the humanoid, MuJoCo order
  human_geoms: np.ndarray  # (24,) the geom named as each body, MuJoCo order
  floor_geom: int
  head_camera: int
  pelvis: int
  # Per object present: its main body id, geom ids and support geom ids.
  object_body: Mapping[str, int]
  object_geoms: Mapping[str, np.ndarray]
  support_geoms: Mapping[str, np.ndarray]
  object_mocap: Mapping[str, int]  # mocap index of each static body
  box_qpos_adr: int  # qpos address of the push box (-1 if absent)
  box_qvel_adr: int
  human_geom_mask: np.ndarray  # (ngeom,) bool
  scene_geom_mask: np.ndarray  # (ngeom,) bool: floor and object geoms


@dataclasses.dataclass(frozen=True)
class Scene:
  xml: str
  model: mujoco.MjModel
  ids: SceneIds
  objects: tuple[str, ...]
  options: PhysicsOptions

  def make_data(self) -> mujoco.MjData:
    """A `MjData` at the standing rest pose with the objects placed."""
    d = mujoco.MjData(self.model)
    mujoco.mj_forward(self.model, d)
    return d


def default_pose(name: str) -> np.ndarray:
  """A default placement around the humanoid (which faces -y), apart from
  each other so that any set of objects can share a scene."""
  x, y = {"chair": (0.0, -1.5), "box": (1.6, -1.4), "obstacle": (-1.6, -1.5),
          "platform": (0.0, 1.8)}[name]
  return np.array([x, y, 0.0, 1.0, 0.0, 0.0, 0.0])


def scene_xml(objects: Sequence[str] = (),
              poses: Mapping[str, Sequence[float]] | None = None,
              options: PhysicsOptions = PhysicsOptions(),
              name: str = "egokin") -> str:
  """The MJCF text of a scene. Raises ValueError on bad names or poses."""
  objects = tuple(objects)
  poses = dict(poses or {})
  for o in objects:
    objs.check_name(o)
  if len(set(objects)) != len(objects):
    raise ValueError(f"objects listed twice: {list(objects)}")
  for o in poses:
    if o not in objects:
      raise ValueError(f"pose given for object '{o}' not in the scene "
                       f"{list(objects)}")

  root = ET.Element("mujoco", model=name)
  ET.SubElement(root, "compiler", angle="radian", autolimits="true")
  ET.SubElement(
      root, "option", timestep=f"{options.timestep:.10g}",
      integrator=options.integrator, solver=options.solver,
      iterations=str(options.iterations),
      ls_iterations=str(options.ls_iterations), cone=options.cone,
      jacobian=options.jacobian)
  ET.SubElement(root, "size", memory="16M")
  visual = ET.SubElement(root, "visual")
  ET.SubElement(visual, "global", offwidth="1280", offheight="960")
  ET.SubElement(visual, "headlight", ambient="0.3 0.3 0.3",
                diffuse="0.5 0.5 0.5")
  default = ET.SubElement(root, "default")
  ET.SubElement(default, "joint", armature=f"{C.ARMATURE}", damping="0")
  ET.SubElement(default, "geom", density=f"{C.DENSITY}", condim="3",
                friction=f"{options.floor_friction} 0.005 0.0001")

  asset = ET.SubElement(root, "asset")
  ET.SubElement(asset, "texture", name="grid", type="2d", builtin="checker",
                rgb1="0.35 0.35 0.38", rgb2="0.55 0.55 0.58", width="512",
                height="512", mark="edge", markrgb="0.2 0.2 0.2")
  ET.SubElement(asset, "material", name="floor", texture="grid",
                texrepeat="8 8", reflectance="0.05")
  ET.SubElement(asset, "texture", name="sky", type="skybox",
                builtin="gradient", rgb1="0.6 0.7 0.8", rgb2="0.1 0.1 0.15",
                width="256", height="256")
  ET.SubElement(asset, "material", name="humanoid", rgba="0.8 0.6 0.5 1")
  for el in objs.asset_elements():
    asset.append(el)

  world = ET.SubElement(root, "worldbody")
  ET.SubElement(world, "light", name="sun", directional="true",
                pos="0 0 5", dir="-0.3 0.3 -1", diffuse="0.6 0.6 0.6",
                castshadow="false")
  ET.SubElement(world, "geom", name="floor", type="plane", size="0 0 0.1",
                material="floor", contype=str(objs.SCENE_CONTYPE),
                conaffinity=str(objs.FLOOR_CONAFFINITY))
  ET.SubElement(world, "camera", name="third_person", mode="targetbody",
                target="Pelvis", pos="2.5 2.5 1.8")
  world.append(humanoid.humanoid_body_element(
      collide_bodies=options.collide_bodies))
  for o in objects:
    for body in objs.object_bodies(o, poses.get(o, default_pose(o))):
      world.append(body)
  root.append(humanoid.humanoid_actuators())
  ET.indent(root)
  return ET.tostring(root, encoding="unicode")


def resolve_ids(m: mujoco.MjModel, objects: Sequence[str]) -> SceneIds:
  def bid(n):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)

  def gid(n):
    return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)

  body = np.array([bid(n) for n in C.MJ_NAMES], dtype=np.int32)
  human_geoms = np.array([gid(n) for n in C.MJ_NAMES], dtype=np.int32)
  object_body, object_geoms, support, mocap = {}, {}, {}, {}
  for o in objects:
    info = objs.OBJECTS[o]
    object_body[o] = bid(info.main_body)
    object_geoms[o] = np.array([gid(g) for g in objs.object_geom_names(o)],
                               dtype=np.int32)
    support[o] = np.array([gid(g) for g in objs.SUPPORT_GEOMS.get(o, ())],
                          dtype=np.int32)
    static_body = "table" if o == "box" else info.main_body
    mocap[o] = int(m.body_mocapid[bid(static_body)])
  box_q = box_v = -1
  if "box" in objects:
    j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "box_root")
    box_q, box_v = int(m.jnt_qposadr[j]), int(m.jnt_dofadr[j])
  # Every geom on a humanoid body (the feet's sole capsules included).
  human_mask = np.isin(m.geom_bodyid, body)
  floor = gid("floor")
  scene_mask = ~human_mask
  return SceneIds(
      body=body, human_geoms=human_geoms, floor_geom=floor,
      head_camera=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA,
                                    humanoid.HEAD_CAMERA_NAME),
      pelvis=int(body[0]), object_body=object_body, object_geoms=object_geoms,
      support_geoms=support, object_mocap=mocap, box_qpos_adr=box_q,
      box_qvel_adr=box_v, human_geom_mask=human_mask,
      scene_geom_mask=scene_mask)


def build_scene(objects: Sequence[str] = (),
                poses: Mapping[str, Sequence[float]] | None = None,
                options: PhysicsOptions = PhysicsOptions()) -> Scene:
  """Builds and compiles a scene; see `scene_xml` for the arguments."""
  xml = scene_xml(objects, poses, options)
  m = mujoco.MjModel.from_xml_string(xml)
  return Scene(xml=xml, model=m, ids=resolve_ids(m, objects),
               objects=tuple(objects), options=options)


def export(path: str, objects: Sequence[str] = (),
           poses: Mapping[str, Sequence[float]] | None = None,
           options: PhysicsOptions = PhysicsOptions()) -> Scene:
  """Writes a scene's MJCF (atomically) and returns the compiled scene."""
  import os  # pylint: disable=import-outside-toplevel
  from egokin.io import atomic_write_text  # pylint: disable=import-outside-toplevel
  scene = build_scene(objects, poses, options)
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  atomic_write_text(path, scene.xml)
  return scene
