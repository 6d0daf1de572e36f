"""The authors' frames <-> egokin's, against C MuJoCo models of both.

The reference for the authors' frames is a humanoid built here the way
their MJCF is (UHC's humanoid_smpl_neutral_mesh.xml): SMPL's y-up rest
offsets as they are, hinges z, y, x about the rest axes. The same physical
pose must come out of both models: every body at the same place, turning
at the same world angular velocity.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from egokin import dataset
from egokin.model import build_scene
from egokin.model import smpl_constants as C
from egokin.motion import authors
from egokin.motion import convention as conv


def _authors_mjcf() -> str:
  """The humanoid in the authors' frames (bodies nested in MuJoCo order)."""
  children = {i: [] for i in range(C.NUM_BODIES)}
  for i, p in enumerate(C.MJ_PARENTS):
    if p >= 0:
      children[int(p)].append(i)
  off = C.SMPL_OFFSETS_YUP[C.MJ_TO_SMPL]

  def body(i: int) -> str:
    name = C.MJ_NAMES[i]
    if i == 0:
      pos, joints = C.SMPL_PELVIS_YUP, '<freejoint name="root"/>'
    else:
      pos = off[i]
      joints = "".join(
          f'<joint name="{name}_{a}" type="hinge" axis="{ax}"/>'
          for a, ax in zip("zyx", ("0 0 1", "0 1 0", "1 0 0")))
    inner = "".join(body(c) for c in children[i])
    return (f'<body name="{name}" pos="{pos[0]} {pos[1]} {pos[2]}">{joints}'
            f'<geom type="sphere" size="0.03"/>{inner}</body>')

  return ('<mujoco><option gravity="0 0 0"/><worldbody>' + body(0)
          + "</worldbody></mujoco>")


@pytest.fixture(scope="module", name="models")
def _models():
  a = mujoco.MjModel.from_xml_string(_authors_mjcf())
  e = build_scene([]).model
  assert a.nq == e.nq == C.NQ and a.nv == e.nv == C.NV
  return a, e


def _state(m, qpos, qvel=None):
  d = mujoco.MjData(m)
  d.qpos[:] = qpos
  if qvel is not None:
    d.qvel[:] = qvel
  mujoco.mj_forward(m, d)
  ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in C.MJ_NAMES]
  vel = np.zeros((len(ids), 6))
  for k, i in enumerate(ids):
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, i, vel[k], 0)
  # At the body's origin, not its centre of mass (the models' masses differ).
  vel[:, 3:] += np.cross(vel[:, :3], d.xpos[ids] - d.xipos[ids])
  return d.xpos[ids].copy(), d.xquat[ids].copy(), vel


def _local_quats(states):
  """(T, 24, 4) parent-relative body quaternions, by C MuJoCo's algebra."""
  out = np.zeros((len(states), C.NUM_BODIES, 4))
  for t, (_, x, _) in enumerate(states):
    for k, p in enumerate(C.MJ_PARENTS):
      if p < 0:
        out[t, k] = x[k]
      else:
        neg = np.zeros(4)
        mujoco.mju_negQuat(neg, x[p])
        mujoco.mju_mulQuat(out[t, k], neg, x[k])
  return out


def _random_pose(rng, n):
  q = np.zeros((n, C.NQ))
  q[:, :3] = rng.normal(size=(n, 3)) + [0, 0, 1]
  quat = rng.normal(size=(n, 4))
  q[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
  q[:, 7:] = rng.uniform(-1.2, 1.2, size=(n, 69))
  return q


def _same_rotation(a, b, atol=2e-5):
  """Quaternions equal up to sign."""
  dot = np.abs(np.sum(a * b, -1))
  np.testing.assert_allclose(dot, 1.0, atol=atol)


def test_an_authors_pose_reads_as_the_same_body(models):
  """A pose in the authors' frames, converted, puts every body of egokin's
  humanoid where the authors' humanoid has it, turned by the rest-frame
  change (Q_E = Q_A R^T), moving at the same velocities."""
  m_a, m_e = models
  rng = np.random.default_rng(0)
  qa = _random_pose(rng, 6)
  va = rng.normal(size=(6, C.NV))
  qe = conv.convert_qpos(qa)
  ve = conv.convert_qvel(va, qa, qe)
  r = C.SMPL_TO_MJ_ROT
  for t in range(len(qa)):
    pa, xa, wa = _state(m_a, qa[t], va[t])
    pe, xe, we = _state(m_e, qe[t], ve[t])
    np.testing.assert_allclose(pe, pa, atol=2e-5)
    for k in range(C.NUM_BODIES):
      ra = np.zeros(9)
      mujoco.mju_quat2Mat(ra, xa[k])
      re = np.zeros(9)
      mujoco.mju_quat2Mat(re, xe[k])
      np.testing.assert_allclose(re.reshape(3, 3),
                                 ra.reshape(3, 3) @ r.T, atol=2e-5)
    np.testing.assert_allclose(we, wa, atol=2e-4)  # world angular, linear
  # And back: the authors' qpos again (up to the Euler angles' 2 pi).
  back = conv.convert_qpos(qe, to_egokin=False)
  np.testing.assert_allclose(back[:, :7], qa[:, :7], atol=2e-6)
  np.testing.assert_allclose(np.angle(np.exp(1j * (back[:, 7:] - qa[:, 7:]))),
                             0.0, atol=2e-5)
  np.testing.assert_allclose(conv.convert_qvel(ve, qe, back, to_egokin=False),
                             va, atol=2e-4)


def test_take_poses_and_relative_poses(models):
  """The head pose, body quaternions and head-relative object poses of a
  take in the authors' frames read as egokin computes them for the same
  bodies; zero (absent) rows stay zero."""
  m_a, m_e = models
  rng = np.random.default_rng(1)
  n = 5
  qa = _random_pose(rng, n)
  qe = conv.convert_qpos(qa)
  head = C.MJ_NAMES.index("Head")
  obj = np.concatenate([rng.normal(size=(n, 3)), rng.normal(size=(n, 4))], -1)
  obj[:, 3:] /= np.linalg.norm(obj[:, 3:], axis=1, keepdims=True)
  sa = [_state(m_a, q) for q in qa]
  se = [_state(m_e, q) for q in qe]

  def pose(states, k):
    return np.stack([np.r_[p[k], x[k]] for p, x, _ in states])

  head_a, head_e = pose(sa, head), pose(se, head)
  rel_a = dataset.relative_pose(head_a, obj)
  rel_a[2] = 0.0  # an absent object at frame 2
  wbquat_a = np.stack([x for _, x, _ in sa]).reshape(n, -1)
  local = _local_quats(sa)
  take = {"qpos": qa, "head_pose": head_a, "obj_head_relative_poses": rel_a,
          "wbquat": wbquat_a, "bquat": local.reshape(n, -1),
          "obj_pose": obj, "extra": "kept"}
  got = conv.take_from_authors(take)
  np.testing.assert_allclose(got["head_pose"][:, :3], head_e[:, :3],
                             atol=2e-5)
  _same_rotation(got["head_pose"][:, 3:], head_e[:, 3:])
  want_rel = dataset.relative_pose(head_e, obj)
  want_rel[2] = 0.0
  np.testing.assert_allclose(got["obj_head_relative_poses"], want_rel,
                             atol=5e-5)
  _same_rotation(got["wbquat"].reshape(n, -1, 4),
                 np.stack([x for _, x, _ in se]))
  _same_rotation(got["bquat"].reshape(n, -1, 4), _local_quats(se))
  np.testing.assert_array_equal(got["obj_pose"], obj)
  assert got["extra"] == "kept"
  assert "qvel" not in got


def test_files_hold_the_authors_frames(models, tmp_path):
  """write_authors_dataset writes the authors' frames (the authors' model
  puts the bodies where egokin's does), read_authors_dataset converts back;
  convention="egokin" reads and writes the frames as they are."""
  m_a, m_e = models
  rng = np.random.default_rng(2)
  n = 4
  qe = _random_pose(rng, n)
  ve = rng.normal(size=(n, C.NV))
  head = C.MJ_NAMES.index("Head")
  head_e = np.stack([np.r_[p[head], x[head]] for p, x, _ in
                     (_state(m_e, q) for q in qe)])
  take = {"qpos": qe, "qvel": ve, "head_pose": head_e,
          "head_vels": np.zeros((n, 6)), "obj_pose": np.zeros((n, 7)),
          "obj_head_relative_poses": np.zeros((n, 7)),
          "action_one_hot": authors.make_action_one_hot("sit", n)}
  path = tmp_path / "data.pkl"
  authors.write_authors_dataset(path, {"sit-01": take})
  from egokin import io as eio
  stored = eio.safe_pickle_load(path)["sit-01"]
  for t in range(n):
    np.testing.assert_allclose(_state(m_a, stored["qpos"][t])[0],
                               _state(m_e, qe[t])[0], atol=2e-5)
  read = authors.read_authors_dataset(path).takes["sit-01"]
  np.testing.assert_allclose(read["qpos"][:, :7], qe[:, :7], atol=2e-6)
  for t in range(n):
    np.testing.assert_allclose(_state(m_e, read["qpos"][t])[0],
                               _state(m_e, qe[t])[0], atol=2e-5)
  np.testing.assert_allclose(read["qvel"], ve, atol=2e-4)
  np.testing.assert_allclose(read["head_pose"], head_e, atol=2e-6)
  # head_vels: the authors' rule on the poses of each file's frames.
  from egokin.observe import camera
  np.testing.assert_allclose(read["head_vels"],
                             camera.head_velocities(head_e), atol=1e-4)
  raw = tmp_path / "raw.pkl"
  authors.write_authors_dataset(raw, {"sit-01": take}, convention="egokin")
  np.testing.assert_array_equal(eio.safe_pickle_load(raw)["sit-01"]["qpos"],
                                qe)
  np.testing.assert_array_equal(
      authors.read_authors_dataset(raw, convention="egokin")
      .takes["sit-01"]["qpos"], qe)
  with pytest.raises(ValueError, match="convention must be one of"):
    authors.read_authors_dataset(raw, convention="y-up")
