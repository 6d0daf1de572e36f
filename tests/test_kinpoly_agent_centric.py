"""T_AC, T_finite and the kinematic policy's models: invariances under a
turn about z and a move of the whole scene, the action round trip, values
against scipy rotations, shapes under vmap, the scan rollout against a
Python loop, the config's JSON / --set."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation as R

from egokin import config_json
from egokin.kinematics import rest_qpos
from egokin.policies import agent_centric as ac
from egokin.policies import kinematic as kin

TINY = kin.KinPolicyConfig(feature_dim=8, step_gru=16, step_mlp=(16,),
                           init_gru=16, init_mlp=(16,))


def _wxyz(r):
  return r.as_quat()[..., [3, 0, 1, 2]].astype(np.float32)


def _scipy(q_wxyz):
  return R.from_quat(np.asarray(q_wxyz, np.float64)[..., [1, 2, 3, 0]])


def _random_qpos(rng, tilt=0.3):
  q = np.zeros(76, np.float32)
  q[:2] = rng.uniform(-2, 2, 2)
  q[2] = rng.uniform(0.5, 1.0)
  yaw = R.from_euler("z", rng.uniform(-np.pi, np.pi))
  q[3:7] = _wxyz(yaw * R.from_rotvec(rng.normal(scale=tilt, size=3)))
  q[7:] = rng.normal(scale=0.4, size=69)
  return q


def _random_pose(rng, z=1.0):
  p = np.zeros(7, np.float32)
  p[:3] = rng.normal(size=3) + [0, 0, z]
  p[3:] = _wxyz(R.random(random_state=int(rng.integers(1 << 30))))
  return p


def _random_inputs(rng, cfg=TINY, obj_class=1):
  cam_prev = _random_pose(rng, 1.6)
  cam = cam_prev.copy()
  cam[:3] += rng.normal(scale=0.03, size=3)
  cam[3:] = _wxyz(R.from_rotvec(rng.normal(scale=0.05, size=3))
                  * _scipy(cam_prev[3:]))
  return {"features": rng.normal(size=cfg.feature_dim).astype(np.float32),
          "cam_pose": cam, "cam_pose_prev": cam_prev,
          "obj_pose": _random_pose(rng, 0.4),
          "obj_class": np.int32(obj_class),
          "action": np.eye(4, dtype=np.float32)[obj_class]}


def _move_pose(pose, turn, shift):
  """A pose7 / qpos's root moved by the world rotation `turn` then `shift`."""
  out = np.array(pose, np.float32)
  out[:3] = turn.apply(pose[:3]) + shift
  out[3:7] = _wxyz(turn * _scipy(pose[3:7]))
  return out


def _move_inputs(inputs, turn, shift):
  out = dict(inputs)
  for k in ("cam_pose", "cam_pose_prev", "obj_pose"):
    out[k] = _move_pose(inputs[k], turn, shift)
  return out


@pytest.fixture(scope="module")
def policy():
  return kin.make_kinematic_policy(TINY)


@pytest.fixture(scope="module")
def params(policy):
  return jax.jit(policy.init)(jax.random.PRNGKey(0))


@pytest.fixture(scope="module")
def c_fn():
  return jax.jit(lambda q, i: ac.agent_centric_input(q, i, TINY))


def test_sizes_and_disabled_inputs():
  assert ac.action_size(TINY) == 82
  assert ac.input_size(TINY) == 76 + 8 + 13 + 15 + 4
  rng = np.random.default_rng(0)
  q, inp = _random_qpos(rng), _random_inputs(rng)
  for flag, key, size in (("use_camera", "cam_pose", 15),
                          ("use_features", "features", 8),
                          ("use_object", "obj_pose", 13)):
    cfg = dataclasses.replace(TINY, **{flag: False})
    sub = {k: v for k, v in inp.items()
           if k != key and not (key == "cam_pose" and k == "cam_pose_prev")}
    c = ac.agent_centric_input(q, sub, cfg)
    assert c.shape == (ac.input_size(TINY) - size,) == (ac.input_size(cfg),)


def test_invariant_to_turning_and_moving_the_scene(c_fn):
  rng = np.random.default_rng(1)
  for _ in range(4):
    q, inp = _random_qpos(rng), _random_inputs(rng)
    turn = R.from_euler("z", rng.uniform(-np.pi, np.pi))
    shift = np.array([*rng.uniform(-3, 3, 2), 0.0])
    c0 = np.asarray(c_fn(q, inp))
    c1 = np.asarray(c_fn(_move_pose(q, turn, shift),
                         _move_inputs(inp, turn, shift)))
    np.testing.assert_allclose(c1, c0, atol=2e-5)
    # A vertical move changes only the root height.
    up = np.array([0.0, 0.0, 0.25])
    c2 = np.asarray(c_fn(_move_pose(q, R.identity(), up),
                         _move_inputs(inp, R.identity(), up)))
    np.testing.assert_allclose(np.delete(c2, 6), np.delete(c0, 6), atol=2e-5)
    assert c2[6] == pytest.approx(c0[6] + 0.25, abs=1e-6)


def test_components_against_scipy(c_fn):
  rng = np.random.default_rng(2)
  q, inp = _random_qpos(rng), _random_inputs(rng, obj_class=2)
  c = np.asarray(c_fn(q, inp))
  root = _scipy(q[3:7])
  # Heading: the yaw of the rotated forward axis (0, -1, 0).
  f = root.apply([0.0, -1.0, 0.0])
  yaw = R.from_euler("z", np.arctan2(f[1], f[0]) + np.pi / 2)
  m = (yaw.inv() * root).as_matrix()
  np.testing.assert_allclose(c[0:6], np.r_[m[:, 0], m[:, 1]], atol=1e-5)
  assert c[6] == pytest.approx(q[2])
  np.testing.assert_allclose(c[7:76], q[7:], atol=1e-6)
  np.testing.assert_allclose(c[76:84], inp["features"])
  obj = c[84:97]
  np.testing.assert_array_equal(obj[:4], [0, 0, 1, 0])
  np.testing.assert_allclose(obj[4:7], yaw.inv().apply(inp["obj_pose"][:3]
                                                        - q[:3]), atol=1e-5)
  mo = (yaw.inv() * _scipy(inp["obj_pose"][3:])).as_matrix()
  np.testing.assert_allclose(obj[7:], np.r_[mo[:, 0], mo[:, 1]], atol=1e-5)
  cam = c[97:112]
  prev, nxt = _scipy(inp["cam_pose_prev"][3:]), _scipy(inp["cam_pose"][3:])
  np.testing.assert_allclose(
      cam[0:3], prev.inv().apply(inp["cam_pose"][:3] - inp["cam_pose_prev"]
                                 [:3]) * 30.0, rtol=1e-4, atol=1e-4)
  np.testing.assert_allclose(cam[3:6], (prev.inv() * nxt).as_rotvec() * 30.0,
                             rtol=1e-4, atol=1e-4)
  np.testing.assert_allclose(cam[6:9], yaw.inv().apply(inp["cam_pose"][:3]
                                                        - q[:3]), atol=1e-5)
  np.testing.assert_allclose(c[112:], inp["action"])


def test_absent_object_and_camera_give_zero_blocks(c_fn):
  rng = np.random.default_rng(3)
  q, inp = _random_qpos(rng), _random_inputs(rng)
  none = dict(inp, obj_class=np.int32(-1))
  assert np.all(np.asarray(c_fn(q, none))[84:97] == 0)
  no_cam = dict(inp, cam_pose=np.zeros(7, np.float32),
                cam_pose_prev=np.zeros(7, np.float32))
  c = np.asarray(c_fn(q, no_cam))
  assert np.all(c[97:112] == 0) and np.all(np.isfinite(c))


def test_integrate_round_trip():
  rng = np.random.default_rng(4)
  q0 = np.stack([_random_qpos(rng) for _ in range(16)])
  q1 = q0.copy()
  q1[:, :3] += rng.normal(scale=0.05, size=(16, 3))
  turns = R.from_rotvec(rng.normal(scale=0.1, size=(16, 3)))
  q1[:, 3:7] = _wxyz(turns * _scipy(q0[:, 3:7]))
  q1[:, 7:] += rng.normal(scale=0.05, size=(16, 69))
  a = jax.vmap(ac.action_from_poses)(q0, q1)
  back = np.asarray(jax.vmap(ac.integrate)(q0, a))
  sign = np.sign(np.sum(back[:, 3:7] * q1[:, 3:7], -1, keepdims=True))
  np.testing.assert_allclose(back[:, :3], q1[:, :3], atol=1e-4)
  np.testing.assert_allclose(back[:, 3:7] * sign, q1[:, 3:7], atol=1e-4)
  np.testing.assert_allclose(back[:, 7:], q1[:, 7:], atol=1e-5)
  assert np.all(back[:, 3] >= 0)


def test_integrate_by_hand():
  # Facing +x (heading +90 deg), moving 1.5 m/s forward and turning at
  # 3 rad/s about z for one frame: 5 cm along +x, heading +0.1 rad.
  q = rest_qpos((1.0, 2.0, 0.9))
  q[3:7] = _wxyz(R.from_euler("z", np.pi / 2))
  a = np.zeros(82, np.float32)
  a[0:3] = [0.0, -1.5, 0.0]  # heading frame: forward is -y
  a[3:6] = [0.0, 0.0, 3.0]
  a[6:12] = [1, 0, 0, 0, 1, 0]
  a[12] = 0.85
  a[13:] = 0.2
  out = np.asarray(ac.integrate(q, a))
  np.testing.assert_allclose(out[:3], [1.05, 2.0, 0.85], atol=1e-6)
  np.testing.assert_allclose(
      _scipy(out[3:7]).as_matrix(),
      R.from_euler("z", np.pi / 2 + 0.1).as_matrix(), atol=1e-6)
  np.testing.assert_allclose(out[7:], 0.2)


def test_policy_shapes_under_vmap(policy, params):
  rng = np.random.default_rng(5)
  b, t = 3, 5
  qs = np.stack([_random_qpos(rng) for _ in range(b)])
  ins = [_random_inputs(rng) for _ in range(b)]
  batch = jax.tree.map(lambda *x: np.stack(x), *ins)
  carry = jnp.broadcast_to(policy.initial_carry(params), (b, TINY.step_gru))
  carry, q_next, a = jax.jit(jax.vmap(policy.predict_next, (None, 0, 0, 0)))(
      params, carry, qs, batch)
  assert carry.shape == (b, 16) and q_next.shape == (b, 76)
  assert a.shape == (b, 82)
  context = jax.tree.map(
      lambda x: np.broadcast_to(x[:, None], (b, t) + x.shape[1:]), batch)
  q0, v0 = jax.jit(jax.vmap(policy.initial_state, (None, 0)))(params, context)
  assert q0.shape == (b, 76) and v0.shape == (b, 75)
  assert np.all(np.isfinite(np.asarray(q0)))


def test_untrained_residual_policy_about_holds_the_pose(policy, params):
  rng = np.random.default_rng(6)
  q, inp = _random_qpos(rng, tilt=0.1), _random_inputs(rng)
  _, q_next, _ = policy.predict_next(params, policy.initial_carry(params), q,
                                     inp)
  np.testing.assert_allclose(np.asarray(q_next)[7:], q[7:], atol=0.1)
  assert abs(float(q_next[2]) - q[2]) < 0.1


def _take_inputs(rng, t, cfg=TINY):
  frames = [_random_inputs(rng, cfg) for _ in range(t)]
  out = jax.tree.map(lambda *x: np.stack(x), *frames)
  out["cam_pose_prev"] = np.concatenate([out["cam_pose"][:1],
                                         out["cam_pose"][:-1]])
  return out


def test_scan_rollout_equals_python_loop(policy, params):
  rng = np.random.default_rng(7)
  t = 6
  inputs = _take_inputs(rng, t)
  q0 = _random_qpos(rng, tilt=0.1)
  gt = np.stack([_random_qpos(rng, tilt=0.1) for _ in range(t)])
  qs = np.asarray(jax.jit(lambda p, q, i: kin.rollout(policy, p, q, i))(
      params, q0, inputs))
  step = jax.jit(policy.predict_next)
  h, q, loop, teach = policy.initial_carry(params), q0, [q0], [q0]
  h2 = h
  for k in range(t - 1):
    nxt = jax.tree.map(lambda x: x[k + 1], inputs)
    h, q, _ = step(params, h, q, nxt)
    loop.append(np.asarray(q))
    h2, q2, _ = step(params, h2, gt[k], nxt)
    teach.append(np.asarray(q2))
  np.testing.assert_allclose(qs, np.stack(loop), atol=1e-5)
  # Teacher forcing with probability 1 (no noise) feeds the truth each step.
  forced = kin.rollout(policy, params, q0, inputs, key=jax.random.PRNGKey(1),
                       gt_qpos=gt, teacher_prob=1.0, noise_std=0.0)
  np.testing.assert_allclose(np.asarray(forced), np.stack(teach), atol=1e-5)
  assert not np.allclose(np.asarray(forced), qs, atol=1e-3)


def test_initial_state_follows_the_camera(policy, params):
  rng = np.random.default_rng(8)
  inputs = _take_inputs(rng, 4)
  turn = R.from_euler("z", 1.1)
  shift = np.array([0.7, -2.0, 0.0])
  moved = dict(inputs)
  for k in ("cam_pose", "cam_pose_prev", "obj_pose"):
    moved[k] = np.stack([_move_pose(p, turn, shift) for p in inputs[k]])
  f = jax.jit(policy.initial_state)
  q0, v0 = map(np.asarray, f(params, inputs))
  q1, v1 = map(np.asarray, f(params, moved))
  want = _move_pose(q0, turn, shift)
  np.testing.assert_allclose(q1[:3], want[:3], atol=1e-4)
  np.testing.assert_allclose(_scipy(q1[3:7]).as_matrix(),
                             _scipy(want[3:7]).as_matrix(), atol=1e-4)
  np.testing.assert_allclose(q1[7:], q0[7:], atol=1e-4)
  np.testing.assert_allclose(v1[:3], turn.apply(v0[:3]), atol=1e-4)
  np.testing.assert_allclose(v1[3:], v0[3:], atol=1e-4)


def test_config_json_and_overrides():
  d = TINY.to_dict()
  assert d["step_mlp"] == [16]
  assert kin.KinPolicyConfig.from_dict(d) == TINY
  cfg = config_json.replace_from_strings(
      TINY, ["step_mlp=32,8", "use_camera=false", "out_scale=0.1"])
  assert cfg.step_mlp == (32, 8) and not cfg.use_camera
  assert cfg.out_scale == 0.1
  with pytest.raises(ValueError, match="unknown KinPolicyConfig key"):
    config_json.replace_from_strings(TINY, ["step_gruu=3"])
  with pytest.raises(ValueError, match="expected int"):
    config_json.replace_from_strings(TINY, ["step_gru=1.5"])
  with pytest.raises(ValueError, match="unknown KinPolicyConfig keys"):
    kin.KinPolicyConfig.from_dict({"nope": 1})
  with pytest.raises(ValueError, match="activation"):
    kin.KinPolicyConfig(activation="sigmoidish")
