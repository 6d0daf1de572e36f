"""EgoPose: observation assembly against scipy, heading-invariant tracking
distances, the fail-safe on a hand-made value sequence, the reset
alignment, the env's observation / action mapping (built, not stepped), run
configs; one slow test trains through the CLI (MJX compile) and predicts a
take on C MuJoCo."""

import argparse
import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egokin import dataset, kinematics
from egokin import rotations as rot
from egokin.envs import egopose as E
from egokin.model import smpl_constants as C
from egokin.motion import library, synth
from egokin.policies import egopose as policy_lib
from egokin.train import egopose as T

HERE = os.path.dirname(os.path.abspath(__file__))
EXPERIMENTS = os.path.join(os.path.dirname(HERE), "experiments")


def _yaw(a):
  return np.array([np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)], np.float32)


def _scipy(q):
  return Rotation.from_quat(np.asarray(q)[[1, 2, 3, 0]])


def _heading(r: Rotation) -> float:
  f = r.apply([0.0, -1.0, 0.0])  # the humanoid faces -y at identity
  return float(np.arctan2(f[0], -f[1]))


def test_humanoid_state_against_scipy():
  rng = np.random.default_rng(0)
  q = np.concatenate([[0.3, -0.2, 0.85], Rotation.random(random_state=1)
                      .as_quat()[[3, 0, 1, 2]], rng.uniform(-1, 1, C.NU)])
  v = rng.normal(size=C.NV)
  s = np.asarray(jax.jit(E.humanoid_state)(jnp.asarray(q, jnp.float32),
                                           jnp.asarray(v, jnp.float32)))
  assert s.shape == (E.HUMANOID_STATE_SIZE,) == (151,)
  r = _scipy(q[3:7])
  rz_inv = Rotation.from_euler("z", -_heading(r))
  local = (rz_inv * r).as_matrix()
  expect = np.concatenate([[q[2]], local[:, 0], local[:, 1], q[7:],
                           rz_inv.apply(v[:3]), rz_inv.apply(r.apply(v[3:6])),
                           v[6:]])
  np.testing.assert_allclose(s, expect, atol=1e-5)
  obs = E.egopose_observation(jnp.asarray(q, jnp.float32),
                              jnp.asarray(v, jnp.float32), jnp.arange(3.0))
  np.testing.assert_allclose(obs[-3:], [0, 1, 2])


def _moved(q, v, dxy, dyaw):
  """The same motion elsewhere: shifted by dxy, turned by dyaw about z."""
  q, v = np.array(q, np.float32), np.array(v, np.float32)
  rz = Rotation.from_euler("z", dyaw)
  q[:3] = rz.apply(q[:3]) + [dxy[0], dxy[1], 0.0]
  q[3:7] = np.asarray(rot.quat_mul(jnp.asarray(_yaw(dyaw)),
                                   jnp.asarray(q[3:7])))
  v[:3] = rz.apply(v[:3])  # world-frame linear velocity; angular is local
  return q, v


def test_tracking_distances_are_heading_invariant():
  clip = synth.synthesize("walk", 2, 1.0, 1.2)
  ref_q, ref_v = clip.qpos[10], clip.qvel[10]
  q, v = _moved(ref_q, ref_v, (1.0, 2.0), 0.7)
  distances = jax.jit(E.tracking_distances)
  dist, err = distances(q, v, ref_q, ref_v)
  for k, d in dist.items():
    assert float(d) < 1e-8, k
  assert float(err) < 1e-5
  q[2] += 0.05  # 5 cm higher: root term and fall error only
  dist, err = distances(q, v, ref_q, ref_v)
  assert float(dist["root_pose"]) == pytest.approx(0.0025, rel=1e-3)
  assert float(dist["end_effectors"]) < 1e-8  # root-relative
  assert float(err) == pytest.approx(0.05, abs=1e-5)
  r, terms = E.rewards.compute_reward(dist, E.EgoPoseRewardConfig())
  assert float(terms["root_pose"]) == pytest.approx(np.exp(-300 * 0.0025),
                                                    rel=1e-3)
  assert float(r) == pytest.approx(
      (0.5 + 0.3 + 0.1 * np.exp(-0.75) + 0.1) / 1.0, rel=1e-4)


def test_failsafe_on_a_hand_made_sequence():
  cfg = policy_lib.FailSafeConfig()
  values = [1.0, 1.0, 1.0, 0.5, 1.0, 0.2, 1.0]
  heads = [1.6, 1.6, 1.6, 1.6, 1.6, 1.6, 0.25]
  state, resets = policy_lib.FailSafeState(), []
  for v, h in zip(values, heads):
    state, r = policy_lib.failsafe_step(state, v, h, cfg)
    resets.append(r)
  # 0.5 < 0.6 * 4.5 / 4 = 0.525; 0.2 < 0.6 * 4.7 / 6 = 0.47; head 0.25 m.
  assert resets == [False, False, False, True, False, True, True]
  assert state.count == 7 and state.value_sum == pytest.approx(5.7)
  off = dataclasses.replace(cfg, enabled=False)
  assert not policy_lib.failsafe_step(state, 0.0, 0.0, off)[1]
  with pytest.raises(ValueError, match="value_ratio"):
    policy_lib.FailSafeConfig(value_ratio=1.5)


def test_align_to_keeps_the_pose_at_the_current_place():
  rng = np.random.default_rng(3)
  kin = np.concatenate([[5.0, 5.0, 0.9], rot.quat_mul(
      jnp.asarray(_yaw(0.3)), jnp.asarray([0.98, 0.1, 0.0, 0.17])),
      rng.uniform(-1, 1, C.NU)]).astype(np.float32)
  kin[3:7] /= np.linalg.norm(kin[3:7])
  kin_v = rng.normal(size=C.NV).astype(np.float32)
  cur = np.concatenate([[1.0, 2.0, 0.5], _yaw(-1.0), np.zeros(C.NU)])
  q, v = policy_lib.align_to(kin, kin_v, cur)
  np.testing.assert_allclose(q[:3], [1.0, 2.0, 0.9])
  assert float(rot.get_heading(jnp.asarray(q[3:7]))) == pytest.approx(-1.0,
                                                                      abs=1e-5)
  np.testing.assert_allclose(rot.remove_heading(jnp.asarray(q[3:7])),
                             rot.remove_heading(jnp.asarray(kin[3:7])),
                             atol=1e-5)
  np.testing.assert_array_equal(q[7:], kin[7:])
  dh = -1.0 - _heading(_scipy(kin[3:7]))
  np.testing.assert_allclose(v[:3], Rotation.from_euler("z", dh).apply(
      kin_v[:3]), atol=1e-5)
  np.testing.assert_array_equal(v[3:], kin_v[3:])


@pytest.fixture(scope="module")
def small_env():
  clips = [synth.synthesize(k, s, 1.0, 1.2).slice(0, 30)
           for k, s in (("walk", 1), ("crouch", 2))]
  lib = library.from_clips(clips, split=("train", "train"))
  ctx = np.random.default_rng(0).normal(size=(2, lib.max_len, 8))
  return E.EgoPoseEnv(lib, ctx, E.EgoPoseConfig(objects=())), lib, ctx


def test_env_observation_and_action_mapping(small_env):
  env, lib, ctx = small_env
  assert env.observation_size == 151 + 8 and env.action_size == 69
  s = env.reset_to(1, 3)
  expect = E.egopose_observation(lib.qpos[1, 3], lib.qvel[1, 3],
                                 jnp.asarray(ctx[1, 4], jnp.float32))
  np.testing.assert_allclose(s.obs, expect, atol=1e-6)
  assert set(s.metrics) == {"reward/pose", "reward/end_effectors",
                            "reward/root_pose", "reward/root_velocity",
                            "body_pos_error", "fell", "diverged",
                            "episode_end"}
  q = np.asarray(lib.qpos)[:, :30, 7:].reshape(-1, C.NU)
  np.testing.assert_allclose(env.action_offset, q.mean(0), atol=1e-5)
  a = jnp.linspace(-1.0, 1.0, 69)
  ctrl, wrench = env._ctrl_and_wrench(a, 0, 0)  # pylint: disable=protected-access
  np.testing.assert_allclose(ctrl, env.action_offset + a, atol=1e-6)
  np.testing.assert_array_equal(wrench, np.zeros(6))
  # The reward of the reference itself is 1 (every term exp(0)).
  r, _, err = env._reward(lib.qpos[0, 5], lib.qvel[0, 5], a, 0, 5)  # pylint: disable=protected-access
  assert float(r) == pytest.approx(1.0) and float(err) < 1e-6
  with pytest.raises(ValueError, match=r"context: expected shape \(N, T, C\)"):
    E.EgoPoseEnv(lib, ctx[:, :5], E.EgoPoseConfig(objects=()),
                 scene=env.scene)


def test_mujoco_backend_steps_c_mujoco(small_env):
  """env.backend "mujoco" (CPU training, as the UHC's): the EgoPose step is
  C MuJoCo's `mujoco_policy_step` with the action's PD targets and no
  residual force."""
  import mujoco

  from egokin import physics
  _, lib, ctx = small_env
  env = E.EgoPoseEnv(lib, ctx, E.EgoPoseConfig(objects=(), backend="mujoco"))
  s = env.reset_to(0, 2)
  a = 0.1 * jax.random.normal(jax.random.PRNGKey(1), (env.action_size,))
  s1 = jax.jit(env.step)(s, a)
  d = mujoco.MjData(env.scene.model)
  d.qpos[:], d.qvel[:] = np.asarray(s.data.qpos), np.asarray(s.data.qvel)
  physics.mujoco_policy_step(env.scene.model, d,
                             np.asarray(env.action_offset + a, np.float64),
                             np.zeros(6), root_body=int(env.scene.ids.pelvis))
  np.testing.assert_allclose(np.asarray(s1.data.qpos), d.qpos, atol=2e-5)
  assert float(jnp.abs(s1.data.qpos - s.data.qpos).max()) > 1e-3  # it moved


def test_run_configs_and_overrides(tmp_path):
  smoke = T.load_run_config(os.path.join(EXPERIMENTS,
                                         "egopose_cpu_smoke.json"))
  h100 = T.load_run_config(os.path.join(EXPERIMENTS, "egopose_h100.json"))
  assert h100.ppo.policy_hidden_sizes == (300, 200) == \
      h100.ppo.value_hidden_sizes
  assert h100.ppo.activation == smoke.ppo.activation == "relu"
  assert h100.failsafe.value_ratio == 0.6
  cfg = T.load_run_config(None, ["data.context=features", "ppo.num_envs=8",
                                 "env.fall_distance=0.4",
                                 "failsafe.min_head_height=0.2"])
  assert (cfg.data.context, cfg.ppo.num_envs, cfg.env.fall_distance,
          cfg.failsafe.min_head_height) == ("features", 8, 0.4, 0.2)
  assert cfg.env.imitation_config().standing_start_prob == 0.0
  partial = tmp_path / "partial.json"
  partial.write_text(json.dumps({"ppo": {"num_envs": 8}, "env": {
      "objects": ["chair"]}}))
  cfg = T.load_run_config(str(partial))
  assert cfg.ppo.num_envs == 8 and cfg.env.objects == ("chair",)
  assert cfg.ppo.policy_hidden_sizes == (300, 200)  # EgoPose's, kept
  assert cfg.ppo.activation == "relu"
  partial.write_text(json.dumps({"ppo": {"num_env": 8}}))
  with pytest.raises(ValueError, match="partial.json.*num_env"):
    T.load_run_config(str(partial))
  with pytest.raises(ValueError, match="unknown EgoPoseConfig key"):
    T.load_run_config(None, ["env.fall_distanse=0.4"])
  with pytest.raises(ValueError, match="context must be one of"):
    T.load_run_config(None, ["data.context=video"])
  with pytest.raises(ValueError, match="data.posereg: no PoseReg run"):
    T.load_posereg_run(cfg.data)


def _hand_made_export(path, obs=7, act=3, shapes=None):
  """An export_egopose folder written by hand: random networks of
  obs / act sizes (`shapes` overrides a key's array)."""
  from egokin import config_json, io as eio
  from egokin.policies.networks import make_ppo_networks, named_leaves
  cfg = T.load_run_config(None, ["data.posereg=../posereg"])
  os.makedirs(path)
  config_json.save_json(os.path.join(path, T.RUN_FILE), cfg)
  eio.atomic_write_json(os.path.join(path, T.INFO_FILE), {
      "observation_size": obs, "action_size": act, "context_size": 0})
  eio.atomic_write_json(os.path.join(path, T.EXPORT_META), {"step": 5})
  params = make_ppo_networks(obs, act, cfg.ppo).init(jax.random.PRNGKey(3))
  rng = np.random.default_rng(0)
  tree = {"params": params, "normaliser": {
      "count": np.float32(9.0), "mean": rng.normal(size=obs),
      "m2": rng.uniform(1, 2, size=obs)}}
  arrays = {k: np.asarray(v, np.float32) for k, v in
            named_leaves(tree).items()}
  arrays.update(shapes or {})
  np.savez(os.path.join(path, T.EXPORT_FILE), **arrays)
  return cfg, arrays


def test_export_folder_round_trip_and_bad_shapes(tmp_path):
  from egokin import io as eio
  from egokin.policies.networks import named_leaves
  path = str(tmp_path / "assets" / "egopose")
  cfg, arrays = _hand_made_export(path)
  assert T.is_export(path) and not T.is_export(str(tmp_path))
  info = json.load(open(os.path.join(path, T.INFO_FILE)))
  params, norm, step = T._load_export(path, info, cfg)
  assert step == 5 and float(norm.count) == 9.0
  np.testing.assert_array_equal(norm.mean, arrays["normaliser/mean"])
  for k, v in named_leaves(params).items():
    np.testing.assert_array_equal(v, arrays[f"params/{k}"])
  # An export's relative data.posereg is relative to the export folder.
  assert T._posereg_path(path, cfg).data.posereg == str(
      tmp_path / "assets" / "posereg")
  bad = str(tmp_path / "bad")
  key = "params/policy/params/hidden_0/kernel"
  assert key in arrays
  _hand_made_export(bad, shapes={key: np.zeros((6, 300), np.float32)})
  with pytest.raises(eio.FileFormatError,
                     match=r"egopose.npz: key .*hidden_0/kernel.* shape "
                     r"\(6, 300\), expected \(7, 300\)"):
    T.load_egopose(bad)


def test_shipped_export_loads_with_the_shipped_posereg():
  from egokin.baselines.methods import DEFAULTS
  model = T.load_egopose(DEFAULTS["egopose"])
  assert model.iteration == 2000
  assert model.config.data.posereg == os.path.normpath(DEFAULTS["posereg"])
  assert model.config.env.backend == "mujoco"
  obs = np.zeros(model.info["observation_size"], np.float32)
  act = np.asarray(model.policy.act(obs))
  assert act.shape == (69,) and np.all(np.isfinite(act))
  assert np.isfinite(float(model.policy.value(obs)))


def test_clip_from_take_and_context_padding(tmp_path):
  from test_posereg import tiny_clips, write_feature_dataset
  root = write_feature_dataset(str(tmp_path / "d"), tiny_clips(),
                               ("train", "train", "test"))
  ds, _ = dataset.load_dataset(root)
  take = ds.takes["walk-00"]
  clip = T.clip_from_take("walk-00", take)
  np.testing.assert_array_equal(clip.body_pos.reshape(-1, 72), take["wbpos"])
  bare = {k: v for k, v in take.items() if k not in ("wbpos", "wbquat")}
  clip2 = T.clip_from_take("walk-00", bare)  # numpy forward kinematics
  np.testing.assert_allclose(clip2.body_pos, clip.body_pos, atol=1e-5)
  assert clip.action == "none" and clip.obj_names == ()
  ctx = T.pad_context([np.ones((3, 2)), 2 * np.ones((5, 2))], 5)
  assert ctx.shape == (2, 5, 2)
  np.testing.assert_array_equal(ctx[0, 3:], 1.0)
  assert T.object_name(0) == "chair" and T.object_name(-1) is None


# ----------------------------------------------------------------------------
# The one test that compiles the MJX env (training) and runs C MuJoCo.


def _train_parser():
  from egokin.commands import train as train_cmd
  parser = argparse.ArgumentParser()
  train_cmd.register(parser.add_subparsers(dest="command"))
  return parser


@pytest.mark.slow
def test_train_and_predict_smoke(tmp_path):
  from egokin.train import posereg
  from test_posereg import TINY, tiny_clips, write_feature_dataset
  root = write_feature_dataset(str(tmp_path / "d"), tiny_clips(),
                               ("train", "train", "test"))
  pr = str(tmp_path / "ship" / "posereg")  # moved with the export below
  posereg.train(dataclasses.replace(TINY, steps=20, checkpoint_every=20),
                root, pr, progress=False)
  out = str(tmp_path / "egopose")
  args = _train_parser().parse_args(
      ["train", "egopose", "--config",
       os.path.join(EXPERIMENTS, "egopose_cpu_smoke.json"), "--set",
       f"data.dataset={root}", "--set", f"data.posereg={pr}", "--out", out])
  assert args.func(args) == 0
  rows = [json.loads(line) for line in open(os.path.join(out,
                                                         "metrics.jsonl"))]
  assert [r["iteration"] for r in rows] == [1, 2]
  for r in rows:
    for k in ("env/reward/pose", "env/body_pos_error", "rollout/reward",
              "loss/value"):
      assert np.isfinite(r[k]), k
    assert r["env/diverged"] == 0.0
  info = json.load(open(os.path.join(out, T.INFO_FILE)))
  assert info["observation_size"] == 151 + 32 and info["action_size"] == 69
  model = T.load_egopose(out)
  assert model.iteration == 2
  ds, _ = dataset.load_dataset(root)
  take = ds.takes["walk-02"]
  res = T.predict_egopose(model, {"features": take["of_features"],
                                  "cam_pose": take["cam_pose"]})
  n = take["qpos"].shape[0]
  assert res["qpos"].shape == (n, 76) and np.all(np.isfinite(res["qpos"]))
  assert res["resets"] == len(res["reset_frames"]) >= 0
  assert res["values"].shape == (n - 1,)
  np.testing.assert_allclose(res["kinematic_qpos"], posereg.predict_posereg(
      *posereg.load_posereg(pr), {"features": take["of_features"],
                                  "cam_pose": take["cam_pose"]}), atol=1e-6)
  # Frame 0 is the kinematic estimate's (the simulation starts there).
  np.testing.assert_allclose(res["qpos"][0], res["kinematic_qpos"][0],
                             atol=1e-5)
  pos = np.asarray(kinematics.forward_kinematics(
      jnp.asarray(res["qpos"], jnp.float32))[0])
  assert pos[:, C.HEAD_ID, 2].max() < 2.5  # no flight to the ceiling
  assert res["obj_pose"] is None  # no object in this take (or scene)
  # The same through `egokin report`'s method registry.
  from egokin.report import methods
  method = methods.make_method("egopose", checkpoint=out)
  assert method.simulated
  inputs = methods.TakeInputs("walk-02", take, take["of_features"])
  pred = methods.check_prediction("egopose", inputs, method.predict(inputs))
  np.testing.assert_allclose(pred["qpos"], res["qpos"], atol=1e-6)
  assert pred["resets"] == res["resets"]
  # The export (no optimiser state) predicts the same, moved with its
  # PoseReg to another folder.
  import shutil
  from egokin import cli
  ship = str(tmp_path / "ship" / "egopose")
  assert cli.main(["export", "egopose", "--run", out, "--out", ship]) == 0
  assert json.load(open(os.path.join(ship, T.EXPORT_META)))["step"] == 2
  assert json.load(open(os.path.join(ship, T.RUN_FILE)))["data"][
      "posereg"] == os.path.join("..", "posereg")
  moved = str(tmp_path / "moved")
  shutil.move(str(tmp_path / "ship"), moved)  # the export and its PoseReg
  exported = T.load_egopose(os.path.join(moved, "egopose"))
  assert exported.iteration == 2
  res2 = T.predict_egopose(exported, {"features": take["of_features"],
                                      "cam_pose": take["cam_pose"]})
  np.testing.assert_allclose(res2["qpos"], res["qpos"], atol=1e-6)
  assert res2["resets"] == res["resets"]


def test_a_take_object_the_training_scene_lacks_joins_the_test_scene():
  """The shipped EgoPose trained with the chair alone; on a step take the
  platform is placed (where the estimate has it), as for every other
  simulated method, instead of being dropped."""
  from egokin.baselines.methods import DEFAULTS
  model = T.load_egopose(DEFAULTS["egopose"])
  assert model.scene.objects == ("chair",)
  assert T._take_scene(model, "chair") is model.scene
  assert T._take_scene(model, None) is model.scene
  scene = T._take_scene(model, "platform")
  assert scene.objects == ("chair", "platform")
  assert T._take_scene(model, "platform") is scene  # built once
  pose = np.tile(np.array([1.0, 0.2, 0.0, 1.0, 0.0, 0.0, 0.0], np.float32),
                 (4, 1))
  env = T._test_env(model, np.tile(kinematics.rest_qpos(), (4, 1)), 3, pose)
  import mujoco
  d = mujoco.MjData(env.scene.model)
  s0 = env.reset_to(0, 0)
  d.mocap_pos[:] = np.asarray(s0.data.mocap_pos)
  d.mocap_quat[:] = np.asarray(s0.data.mocap_quat)
  np.testing.assert_allclose(T._object_pose_fn(env, 3)(d), pose[0], atol=1e-6)
