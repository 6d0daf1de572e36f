"""The generated humanoid MJCF, checked against the SMPL numbers and FACTS."""

import json
import pathlib

import mujoco
import numpy as np
import pytest

from egokin.model import build_scene, export
from egokin.model import smpl_constants as C

SHARED = pathlib.Path(__file__).resolve().parents[1] / "egokin" / "data"


def _smpl_json():
  return json.loads((SHARED / "smpl_mean_offsets.json").read_text())


def test_sizes(humanoid_scene):
  m = humanoid_scene.model
  assert (m.nq, m.nv, m.nu) == (76, 75, 69)
  assert m.nbody == 25  # world + 24
  names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, 25)]
  assert sorted(names) == sorted(_smpl_json()["names"])
  assert names == list(C.MJ_NAMES)  # depth-first, the authors' order
  assert m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
  assert all(m.jnt_type[1:] == mujoco.mjtJoint.mjJNT_HINGE)
  # Hinges ordered z, y, x with world-aligned axes.
  np.testing.assert_array_equal(
      m.jnt_axis[1:4], [[0, 0, 1], [0, 1, 0], [1, 0, 0]])
  assert m.opt.timestep == pytest.approx(1 / 450)


def test_bone_lengths_match_smpl_mean_shape(humanoid_scene):
  m = humanoid_scene.model
  data = _smpl_json()
  for i, name in enumerate(data["names"]):
    if data["parents"][i] < 0:
      continue
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, name)
    assert m.body_parentid[b] == mujoco.mj_name2id(
        m, mujoco.mjtObj.mjOBJ_BODY, data["names"][data["parents"][i]])
    x, y, z = data["offsets"][i]
    # y-up (x left, y up, z forward) -> z-up: (x, -z, y).
    np.testing.assert_allclose(m.body_pos[b], [x, -z, y], atol=5e-3)
    assert abs(np.linalg.norm(m.body_pos[b]) - np.linalg.norm([x, y, z])) < 5e-3


def test_rest_pose_upright_on_floor(humanoid_scene):
  m = humanoid_scene.model
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  z = {n: d.xpos[i + 1][2] for i, n in enumerate(C.MJ_NAMES)}
  assert z["Head"] > z["Neck"] > z["Chest"] > z["Pelvis"] > z["L_Knee"] > z["L_Ankle"]
  assert z["Head"] - z["L_Toe"] > 1.4  # about 1.5 m toe to head joint
  # The soles touch the floor: lowest geom point at z = 0 (within 1 mm).
  low = []
  for g in range(m.ngeom):
    if m.geom_bodyid[g] == 0:
      continue
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
      corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).reshape(3, -1).T
      pts = d.geom_xpos[g] + (d.geom_xmat[g].reshape(3, 3) @ (corners * m.geom_size[g]).T).T
      low.append(pts[:, 2].min())
  assert abs(min(low)) < 1e-3
  assert d.ncon > 0  # feet touch the floor at rest


def test_masses_near_facts(humanoid_scene):
  m = humanoid_scene.model
  masses = m.body_mass[humanoid_scene.ids.body]
  assert 60 < masses.sum() < 90
  for name, target in C.BODY_MASS.items():
    got = masses[C.MJ_NAMES.index(name)]
    assert got == pytest.approx(target, rel=0.3), name


def test_actuators_are_pd_with_facts_gains(humanoid_scene):
  m = humanoid_scene.model
  facts = {"Hip": (500, 50, 200), "Knee": (500, 50, 150), "Ankle": (400, 40, 100),
           "Toe": (200, 20, 100), "Torso": (1000, 100, 200), "Neck": (100, 10, 50),
           "Shoulder": (400, 40, 100), "Elbow": (300, 30, 60), "Wrist": (100, 10, 50)}
  for a in range(m.nu):
    joint = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, m.actuator_trnid[a, 0])
    group = joint.split("_")[-2] if "_" in joint[2:] else joint.split("_")[0]
    if group not in facts:
      continue
    kp, kd, lim = facts[group]
    assert m.actuator_gainprm[a, 0] == kp, joint
    assert m.actuator_biasprm[a, 1] == -kp and m.actuator_biasprm[a, 2] == -kd, joint
    np.testing.assert_array_equal(m.actuator_forcerange[a], [-lim, lim])
  assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST


def test_knee_range_and_camera(humanoid_scene):
  m = humanoid_scene.model
  j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "L_Knee_x")
  np.testing.assert_allclose(np.degrees(m.jnt_range[j]), [-11.25, 180.0])
  cam = humanoid_scene.ids.head_camera
  assert m.cam_bodyid[cam] == mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "Head")
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  look = -d.cam_xmat[cam].reshape(3, 3)[:, 2]  # cameras look along -z
  assert look[1] < -0.9 and look[2] < 0  # forward (-y), tilted down


@pytest.mark.parametrize("objects", [["chair"], ["box"], ["obstacle"], ["platform"],
                                     ["chair", "box", "obstacle", "platform"]])
def test_scenes_load_and_rest(objects):
  scene = build_scene(objects)
  m = scene.model
  assert m.nq == 76 + (7 if "box" in objects else 0)
  d = mujoco.MjData(m)
  mujoco.mj_forward(m, d)
  for o in objects:
    assert scene.ids.object_geoms[o].size > 0
    assert all(m.geom_bodyid[g] == scene.ids.object_body[o]
               for g in scene.ids.object_geoms[o])
  # No object starts inside another or inside the humanoid.
  for c in d.contact[:d.ncon]:
    pair = {c.geom1, c.geom2}
    assert scene.ids.floor_geom in pair or "box" in objects, pair
    assert c.dist > -1e-3


def test_object_pose_sets_mocap():
  pose = [1.0, -2.0, 0.0, np.cos(0.3), 0.0, 0.0, np.sin(0.3)]
  scene = build_scene(["chair"], {"chair": pose})
  d = scene.make_data()
  np.testing.assert_allclose(d.xpos[scene.ids.object_body["chair"]], pose[:3], atol=1e-9)
  np.testing.assert_allclose(d.xquat[scene.ids.object_body["chair"]], pose[3:], atol=1e-6)


@pytest.mark.parametrize("objects,poses,match", [
    (["sofa"], None, "unknown object 'sofa'"),
    (["chair"], {"chair": [0, 0, 0]}, r"expected shape \(7,\)"),
    (["chair"], {"chair": [0, 0, 0, 2, 0, 0, 0]}, "unit length"),
    (["chair"], {"chair": [0, 0, np.nan, 1, 0, 0, 0]}, "non-finite"),
    (["chair"], {"box": [0, 0, 0, 1, 0, 0, 0]}, "not in the scene"),
])
def test_bad_objects_raise(objects, poses, match):
  with pytest.raises(ValueError, match=match):
    build_scene(objects, poses)


def test_export_cli(tmp_path):
  from egokin.cli import main
  out = tmp_path / "scene.xml"
  assert main(["model", "export", str(out), "--objects", "chair,platform"]) == 0
  m = mujoco.MjModel.from_xml_path(str(out))
  assert m.nq == 76 and m.nmocap == 2
  assert main(["model", "export", str(out), "--objects", "sofa"]) == 2
  export(str(out))  # the default humanoid alone
  assert mujoco.MjModel.from_xml_path(str(out)).nq == 76


def _collides(m, g1, g2) -> bool:
  """MuJoCo's contype / conaffinity filter for a geom pair."""
  return bool((m.geom_contype[g1] & m.geom_conaffinity[g2])
              or (m.geom_contype[g2] & m.geom_conaffinity[g1]))


def test_objects_collide_only_with_their_contact_bodies():
  import mujoco
  from egokin.model import build_scene
  from egokin.model import objects as objs
  scene = build_scene(["chair", "box", "obstacle", "platform"])
  m = scene.model
  name = lambda i, t: mujoco.mj_id2name(m, t, i)  # noqa: E731
  body_of = {g: name(int(m.geom_bodyid[g]), mujoco.mjtObj.mjOBJ_BODY)
             for g in range(m.ngeom)}
  human = [g for g in range(m.ngeom) if m.geom_contype[g]
           and body_of[g] in C.MJ_NAMES]
  floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
  assert all(_collides(m, g, floor) for g in human)
  for obj in objs.OBJECTS:
    for gname in objs.object_geom_names(obj):
      g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, gname)
      touching = {body_of[h] for h in human if _collides(m, g, h)}
      assert touching == set(objs.CONTACT_BODIES[obj]), (obj, touching)
  gid = lambda n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
  assert _collides(m, gid("box"), gid("table_top"))
  assert _collides(m, gid("box"), floor)
  assert not _collides(m, gid("table_leg"), human[0])
  assert m.geom_type[gid("obstacle")] == mujoco.mjtGeom.mjGEOM_CYLINDER
  np.testing.assert_allclose(m.geom_size[gid("obstacle")][:2],
                             [objs.OBSTACLE_RADIUS, objs.OBSTACLE_HALF_HEIGHT])
  assert not any(_collides(m, a, b) for a in human for b in human)
