"""Dynamics-regulated stage (Alg. 2) and estimation: losses, reward, env.

Fast tests use pure functions and the env's reward / observation (no MJX
step is compiled); the slow ones run one training iteration, a resume, and
compare MJX with C MuJoCo estimation.
"""

from collections import namedtuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy import stats

from egokin import kinematics
from egokin.envs import dyna
from egokin.model import smpl_constants as C
from egokin.motion import synthesize_library
from egokin.policies import agent_centric as ac
from egokin.policies import kinematic as kin
from egokin.policies import uhc as uhc_lib
from egokin.policies.networks import make_ppo_networks
from egokin.train import kinpoly_data as kd
from egokin.train import kinpoly_dyna as kdyna
from egokin.train import kinpoly_sl
from egokin.train.config import PPOConfig
from egokin.train.normalize import init_normalizer

FakePolicy = namedtuple("FakePolicy", "step")


def _kin_data(lib) -> kd.KinData:
  """KinData of a library's clips (camera = ground-truth head, no features)."""
  parts = [lib.clip(i) for i in range(lib.num_clips)]
  lengths = np.array([p["qpos"].shape[0] for p in parts], np.int32)
  starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int32)
  cat = lambda k: np.concatenate([p[k] for p in parts]).astype(np.float32)  # noqa: E731
  n = int(lengths.sum())
  cls = np.concatenate([np.full(l, int(lib.obj_class[i]), np.int32)
                        for i, l in enumerate(lengths)])
  action = np.zeros((n, 4), np.float32)
  for i, (s, l) in enumerate(zip(starts, lengths)):
    a = int(lib.action_id[i])
    if a < 4:
      action[s:s + l, a] = 1.0
  prev = np.arange(n, dtype=np.int32) - 1
  prev[starts] = starts
  return kd.KinData(qpos=cat("qpos"), qvel=cat("qvel"),
                    features=np.zeros((n, 0), np.float32),
                    cam_pose=cat("head_pose"), prev=prev,
                    obj_pose=cat("obj_pose"), obj_pose_gt=cat("obj_pose"),
                    obj_class=cls, action=action, start=starts,
                    length=lengths, names=lib.names)


def _random_uhc(obs_size, hidden=(16,)):
  cfg = PPOConfig(policy_hidden_sizes=hidden, value_hidden_sizes=(8,))
  params = make_ppo_networks(obs_size, C.NU + 6, cfg).init(
      jax.random.PRNGKey(0))
  ts = namedtuple("TS", "params normaliser")(params, init_normalizer(obs_size))
  return uhc_lib.from_train_state(ts, cfg)


def _one_epoch_cfg(**kw) -> kdyna.DynaTrainConfig:
  """2 envs x 3 steps, one PPO and one supervised epoch, 2 iterations."""
  return kdyna.DynaTrainConfig(**{
      **dict(num_envs=2, unroll_length=3, num_minibatches=2, ppo_epochs=1,
             sl_epochs=1, init_batch=2, init_length=8,
             value_hidden_sizes=(8,), total_iterations=2,
             objects=("chair",)), **kw})


@pytest.fixture(scope="module")
def setup():
  lib = synthesize_library(2, seed=4, kinds=("walk", "sit"), min_seconds=2,
                           max_seconds=2)
  data = _kin_data(lib)
  lib2, inputs = dyna.from_kin_data(data)
  kin_cfg = kin.KinPolicyConfig(use_features=False, step_gru=16,
                                step_mlp=(16,), init_gru=8, init_mlp=(8,))
  uhc = _random_uhc(661)
  env = dyna.DynaEnv(lib2, inputs, uhc, kin_cfg,
                     dyna.DynaConfig(objects=("chair",)))
  return lib, data, lib2, inputs, kin_cfg, uhc, env


def test_episodes_restart_in_pi_inits_first_state(setup):
  """Alg. 2, lines 6-8 (`init_start_prob`): pi_init's first state of each
  take over its padded whole-take window is the one the estimator computes
  on the take alone, and a restarted env sits at frame 0 in it (its step's
  reward and done kept); an env not picked is untouched."""
  _, data, lib2, _, kin_cfg, _, env = setup
  policy = kin.make_kinematic_policy(kin_cfg)
  params = policy.init(jax.random.PRNGKey(3))
  jdata = jax.tree.map(jnp.asarray, data)
  q0, v0 = jax.jit(lambda p, w: kdyna.init_start_states(policy, p, w))(
      params, kd.whole_takes(jdata))
  assert q0.shape == (2, C.NQ) and v0.shape == (2, C.NV)
  for k in range(2):  # the shorter take is padded in the batch
    n = int(data.length[k])
    alone = kd.whole_takes(jdata, n)
    qk, vk = jax.jit(policy.initial_state)(
        params, jax.tree.map(lambda x, k=k: x[k], alone.inputs))
    np.testing.assert_allclose(q0[k], qk, atol=1e-5)
    np.testing.assert_allclose(v0[k], vk, atol=1e-5)
  # A new episode: with prob 1 at its take's frame 0 in pi_init's state
  # (observation and object from there), with prob 0 the plain reset.
  reset = jax.jit(jax.vmap(env.reset, (0, None)))
  keys = jax.random.split(jax.random.PRNGKey(0), 4)
  first = reset(keys, dyna.EpisodeStarts(q0, v0, jnp.asarray(1.0)))
  plain = jax.jit(jax.vmap(env.reset))(keys)
  for i in range(4):
    c = int(first.info["clip"][i])
    assert c == int(plain.info["clip"][i])
    np.testing.assert_allclose(first.data.qpos[i, :C.NQ], q0[c], atol=1e-6)
    np.testing.assert_allclose(first.data.qvel[i, :C.NV], v0[c], atol=1e-6)
    np.testing.assert_allclose(first.data.ctrl[i], q0[c, 7:], atol=1e-6)
    assert int(first.info["frame"][i]) == 0
    np.testing.assert_allclose(first.obs[i], env.observe(q0[c], c, 0),
                               atol=1e-5)
    np.testing.assert_array_equal(first.data.mocap_pos[i],
                                  env.reset_to(c, 0).data.mocap_pos)
  assert np.any(np.asarray(plain.info["frame"]) > 0)
  none = reset(keys, dyna.EpisodeStarts(q0, v0, jnp.asarray(0.0)))
  jax.tree.map(np.testing.assert_array_equal, none, plain)
  with pytest.raises(ValueError, match="init_start_prob"):
    _one_epoch_cfg(init_start_prob=1.5)


def test_gaussian_log_prob_matches_scipy():
  mean = np.array([[0.1, -0.2, 0.3]])
  a = np.array([[0.12, -0.25, 0.31]])
  got = kdyna.gaussian_log_prob(jnp.asarray(mean), jnp.asarray(a), -3.2)
  want = stats.norm.logpdf(a, mean, np.exp(-3.2)).sum(-1)
  np.testing.assert_allclose(got, want, rtol=1e-5)


def test_supervised_update_moves_only_its_model():
  """After a pi_step step, a pi_init step leaves pi_step bit for bit (one
  Adam over both would move it on its momentum), and vice versa; each step
  is Adam's first step on its own state (-lr * sign(g))."""
  import optax  # pylint: disable=import-outside-toplevel
  opt = optax.adam(0.1)
  params = {"step": {"w": jnp.array([1.0, 2.0])},
            "init": {"w": jnp.array([3.0])}}
  states = {k: opt.init(params[k]) for k in params}
  loss_step = lambda p: (jnp.sum(p["step"]["w"] ** 2) + jnp.sum(p["init"]["w"]), {})  # noqa: E731
  loss_init = lambda p: (jnp.sum(p["init"]["w"] ** 2) + jnp.sum(p["step"]["w"]), {})  # noqa: E731
  (p1, s1), loss, _ = kdyna.supervised_update(opt, params, states, "step",
                                              loss_step)
  assert float(loss) == pytest.approx(1.0 + 4.0 + 3.0)
  np.testing.assert_allclose(p1["step"]["w"], [0.9, 1.9], atol=1e-6)
  assert p1["init"] is params["init"] and s1["init"] is states["init"]
  (p2, s2), _, _ = kdyna.supervised_update(opt, p1, s1, "init", loss_init)
  np.testing.assert_array_equal(p2["step"]["w"], p1["step"]["w"])
  np.testing.assert_allclose(p2["init"]["w"], [2.9], atol=1e-6)
  assert s2["step"] is s1["step"]


def test_visited_sl_loss_hand_values(setup):
  lib = setup[0]
  q = lib.qpos[0, 10:13]
  gt = lib.qpos[0, 11:14]
  exact = jax.vmap(ac.action_from_poses)(q, gt)
  policy = FakePolicy(step=lambda params, h, c: (h, c))
  w = kinpoly_sl.KinSLConfig().weights()
  h = jnp.zeros((3, 1))
  loss, terms = kdyna.compute_visited_sl_loss(policy, None, h, exact, q, q,
                                              gt, w)
  assert float(loss) < 1e-6, terms
  # +0.3 m/s forward in the heading frame: 1 cm more root travel per frame.
  off = exact.at[:, 0].add(0.3)
  loss, terms = kdyna.compute_visited_sl_loss(policy, None, h, off, q, q, gt,
                                              w)
  np.testing.assert_allclose(terms["root_vel"], 0.09, rtol=1e-3)
  np.testing.assert_allclose(terms["root_pos"], 1e-4, rtol=2e-2)
  np.testing.assert_allclose(terms["body_pos"], 24e-4, rtol=2e-2)
  np.testing.assert_allclose(
      loss, 50 * 1e-4 + 10 * 24e-4 + 1 * 0.09, rtol=2e-2)
  # The simulated pose 10 cm to the side of the ground truth (x, then the
  # same heading): the ground truth's own velocity is the root_vel target,
  # not the 3 m/s that would close the gap in one frame; root_pos and each
  # of the 24 bodies keep the 10 cm (body_pos sums their squares).
  sim = q.at[:, 0].add(0.1)
  loss, terms = kdyna.compute_visited_sl_loss(policy, None, h, exact, sim, q,
                                              gt, w)
  assert float(terms["root_vel"]) < 1e-8
  np.testing.assert_allclose(terms["root_pos"], 0.01, rtol=1e-3)
  np.testing.assert_allclose(terms["body_pos"], 24 * 0.01, rtol=1e-3)


def test_library_and_inputs_from_kin_data(setup):
  lib, data, lib2, inputs, *_ = setup
  np.testing.assert_allclose(lib2.qpos[1, :lib.lengths[1]],
                             lib.qpos[1, :lib.lengths[1]], atol=1e-6)
  assert tuple(lib2.obj_class.tolist()) == tuple(lib.obj_class.tolist())
  f = dyna.frame_inputs(inputs, 1, 5)
  np.testing.assert_allclose(f["cam_pose"], lib.head_pose[1, 5], atol=1e-6)
  np.testing.assert_allclose(f["cam_pose_prev"], lib.head_pose[1, 4],
                             atol=1e-6)
  late = dyna.frame_inputs(inputs, 0, 10_000)  # clamped to the last frame
  np.testing.assert_allclose(late["cam_pose"], inputs["cam_pose"][0, -1])


def test_reward_terms_hand_values(setup):
  lib, *_, env = setup
  clip, frame = 1, 20
  gt_q, gt_v = lib.qpos[clip, frame], lib.qvel[clip, frame]
  r, terms, err = env.reward(gt_q, gt_v, gt_q, clip, frame)
  np.testing.assert_allclose(r, 1.0, atol=1e-5)
  assert float(err) < 1e-5
  # The whole body 0.1 m higher; the kinematic target there too.
  up = gt_q.at[2].add(0.1)
  r, terms, err = env.reward(up, gt_v, up, clip, frame)
  np.testing.assert_allclose(terms["head_position"], np.exp(-45 * 0.01),
                             rtol=1e-4)
  # gt_pose compares joint rotations (the authors' pose_gt_diff): a lift
  # leaves it at 1; the fall distance is still the position error.
  np.testing.assert_allclose(terms["gt_pose"], 1.0, atol=1e-5)
  np.testing.assert_allclose(terms["kin_body_position"], 1.0, atol=1e-6)
  np.testing.assert_allclose(err, 0.1, rtol=1e-4)
  w = np.array([0.15, 0.15, 0.2, 0.2, 0.2, 0.1])
  t = np.array([np.exp(-0.45), 1, 1, 1, 1, 1])
  np.testing.assert_allclose(r, (w * t).sum() / w.sum(), rtol=1e-4)
  # The simulated body turned 0.1 rad about the vertical at its root (scipy
  # composes the root rotation), the kinematic target left at the ground
  # truth: every body's world rotation is 0.1 rad off both, so the two
  # rotation terms are exp(-k 0.01) and the kinematic one is against the
  # target (a target turned with the body scores 1).
  from scipy.spatial.transform import Rotation  # pylint: disable=import-outside-toplevel
  root = Rotation.from_quat(np.roll(np.asarray(gt_q[3:7]), -1))
  turned_root = Rotation.from_euler("z", 0.1) * root
  turned = gt_q.at[3:7].set(np.roll(turned_root.as_quat(), 1))
  _, terms, _ = env.reward(turned, gt_v, gt_q, clip, frame)
  np.testing.assert_allclose(terms["head_orientation"], np.exp(-45 * 0.01),
                             rtol=1e-3)
  np.testing.assert_allclose(terms["kin_body_rotation"], np.exp(-50 * 0.01),
                             rtol=1e-3)
  # Against the ground truth, the local rotations (the root's is the one
  # turned): the mean angle over 24, not squared, k = 5.
  np.testing.assert_allclose(terms["gt_pose"], np.exp(-5 * 0.1 / 24),
                             rtol=1e-4)
  bent = gt_q.at[7 + 3 * 2].add(0.3)  # one hinge of the third joint
  _, terms, _ = env.reward(bent, gt_v, bent, clip, frame)
  np.testing.assert_allclose(terms["gt_pose"], np.exp(-5 * 0.3 / 24),
                             rtol=1e-4)
  _, terms, _ = env.reward(turned, gt_v, turned, clip, frame)
  np.testing.assert_allclose(terms["kin_body_rotation"], 1.0, atol=1e-5)
  assert float(terms["head_orientation"]) < 0.7  # still against the truth
  # Every angular velocity (root and joints, qvel[3:], 72 entries) 0.1 rad/s
  # off the ground truth's; the linear root velocity is not in the term.
  fast = gt_v.at[3:].add(0.1).at[:3].add(1.0)
  _, terms, _ = env.reward(gt_q, fast, gt_q, clip, frame)
  np.testing.assert_allclose(terms["gt_angular_velocity"],
                             np.exp(-0.005 * 72 * 0.01), rtol=1e-4)


def test_observation_is_t_ac_of_the_simulated_state(setup):
  lib, data, lib2, inputs, kin_cfg, uhc, env = setup
  s = env.reset_to(0, 7)
  want = ac.agent_centric_input(s.data.qpos[:C.NQ],
                                dyna.frame_inputs(inputs, 0, 8), kin_cfg)
  np.testing.assert_allclose(s.obs, want, atol=1e-6)
  assert s.obs.shape == (env.observation_size,)
  q0 = lib.qpos[0, 3].at[2].add(0.05)
  s = env.reset_to(0, 0, qpos=q0)
  np.testing.assert_allclose(s.data.qpos[:C.NQ], q0)
  np.testing.assert_array_equal(s.data.qvel[:C.NV], 0.0)
  # The sit take's chair: where the library has it (ground truth), or at an
  # estimated pose passed in (what the batched estimator places).
  sit = int(np.flatnonzero(np.asarray(lib2.obj_class) >= 0)[0])
  slot = int(np.argmin(np.linalg.norm(
      np.asarray(env.reset_to(sit, 0).data.mocap_pos)
      - np.asarray(lib2.obj_pose[sit, 0, :3]), axis=-1)))
  est = np.asarray(lib2.obj_pose[sit, 0]) + np.array(
      [0.3, -0.2, 0, 0, 0, 0, 0], np.float32)
  s = env.reset_to(sit, 0, obj_pose=est)
  np.testing.assert_allclose(s.data.mocap_pos[slot], est[:3], atol=1e-6)
  np.testing.assert_allclose(s.data.mocap_quat[slot], est[3:], atol=1e-6)


def test_mujoco_backend_steps_c_mujoco(setup):
  """backend="mujoco": one env step is the frozen UHC's controls on the
  kinematic target integrated from the simulated pose, stepped by C MuJoCo
  (`physics.mujoco_policy_step`, zero warm start) to float32 rounding."""
  from egokin import physics
  _, _, lib2, inputs, kin_cfg, uhc, _ = setup
  env = dyna.DynaEnv(lib2, inputs, uhc, kin_cfg, dyna.DynaConfig(
      objects=("chair",), backend="mujoco"))
  s = jax.vmap(lambda c: env.reset_to(c, 3))(jnp.arange(2))
  a = 0.05 * jax.random.normal(jax.random.PRNGKey(2), (2, ac.ACTION_SIZE))
  s1 = jax.jit(jax.vmap(env.step))(s, a)
  m = env.scene.model
  for i in range(2):
    q, v = s.data.qpos[i, :C.NQ], s.data.qvel[i, :C.NV]
    target = ac.integrate(q, a[i], kin_cfg.dt)
    ctrl, wrench = uhc_lib.uhc_control(uhc, q, v, target)
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(s.data.qpos[i])
    d.qvel[:] = np.asarray(s.data.qvel[i])
    d.mocap_pos[:] = np.asarray(s.data.mocap_pos[i])
    d.mocap_quat[:] = np.asarray(s.data.mocap_quat[i])
    physics.mujoco_policy_step(m, d, np.asarray(ctrl, np.float64),
                               np.asarray(wrench, np.float64),
                               root_body=int(env.scene.ids.pelvis))
    np.testing.assert_allclose(np.asarray(s1.data.qpos[i]), d.qpos,
                               atol=2e-5)
  # An episode that ends (env 0 at its last allowed step) restarts where
  # EpisodeStarts says; the step's reward and done are the ended episode's,
  # and env 1, which goes on, steps as without starts.
  q0 = jnp.asarray(lib2.qpos[:, 5]).at[:, 2].add(0.02)
  v0 = jnp.zeros((2, C.NV))
  s = s.replace(info={**s.info, "steps": jnp.array(
      [env.cfg.max_episode_steps - 1, 0], jnp.int32)})
  s2 = jax.jit(jax.vmap(env.step, (0, 0, None)))(
      s, a, dyna.EpisodeStarts(q0, v0, jnp.asarray(1.0)))
  np.testing.assert_array_equal(s2.done, [1.0, 0.0])
  np.testing.assert_array_equal(s2.reward, s1.reward)
  c = int(s2.info["clip"][0])
  np.testing.assert_allclose(s2.data.qpos[0, :C.NQ], q0[c], atol=1e-6)
  assert int(s2.info["frame"][0]) == 0 and int(s2.info["steps"][0]) == 0
  jax.tree.map(lambda x, y: np.testing.assert_array_equal(x[1], y[1]),
               (s2.data.qpos, s2.obs), (s1.data.qpos, s1.obs))
  assert kdyna.DynaTrainConfig(backend="mujoco").env_config().backend \
      == "mujoco"
  with pytest.raises(ValueError, match="backend"):
    dyna.DynaEnv(lib2, inputs, uhc, kin_cfg,
                 dyna.DynaConfig(objects=(), backend="warp"))


def test_config_round_trip_and_errors():
  cfg = kdyna.DynaTrainConfig(num_envs=8, unroll_length=4, num_minibatches=2)
  assert kdyna.DynaTrainConfig.from_dict(cfg.to_dict()) == cfg
  assert cfg.batch_size == 32
  with pytest.raises(ValueError, match="divisible"):
    kdyna.DynaTrainConfig(num_envs=3, unroll_length=1, num_minibatches=2)
  with pytest.raises(ValueError, match="target_kl"):
    kdyna.DynaTrainConfig(target_kl=-0.1)
  # The CPU run config parses (C MuJoCo physics, the chair alone).
  import os  # pylint: disable=import-outside-toplevel
  from egokin import config_json  # pylint: disable=import-outside-toplevel
  cpu = config_json.load_json(kdyna.DynaTrainConfig, os.path.join(
      os.path.dirname(__file__), "..", "experiments", "kinpoly_dyna_cpu.json"))
  assert cpu.backend == "mujoco" and cpu.objects == ("chair",)
  assert cpu.env_config().backend == "mujoco"


def test_closed_loop_survival_hand_values():
  """Frames up and takes without a fall, against hand counts and
  `estimate.first_fall` (the NumPy rule of the reports) per take."""
  from egokin import estimate
  h = np.array([[1.6, 1.5, 1.4, 1.5, 0.2],   # length 4: the 0.2 is past it
                [1.6, 0.4, 1.6, 1.6, 1.6],   # falls at 1
                [1.6, 1.6, np.nan, 1.6, 1.6],  # diverged at 2: a fall
                [0.49, 1.6, 1.6, 1.6, 1.6]], np.float32)  # falls at 0
  lengths = np.array([4, 5, 5, 3], np.int32)
  got = kdyna.closed_loop_survival(jnp.asarray(h), jnp.asarray(lengths))
  assert float(got["eval/frames_up"]) == pytest.approx((4 + 1 + 2 + 0) / 17)
  assert float(got["eval/no_fall"]) == pytest.approx(0.25)
  up = [n if estimate.first_fall(r[:n]) is None else estimate.first_fall(r[:n])
        for r, n in zip(h, lengths)]
  assert float(got["eval/frames_up"]) == pytest.approx(sum(up) / 17)


def test_perturbed_starts_keep_copy_zero_and_the_root():
  q0 = jax.random.normal(jax.random.PRNGKey(0), (3, C.NQ))
  v0 = jax.random.normal(jax.random.PRNGKey(1), (3, C.NV))
  q, v = kdyna.perturbed_starts(q0, v0, 4, 1e-3, jax.random.PRNGKey(2))
  assert q.shape == (12, C.NQ) and v.shape == (12, C.NV)
  q, v, q0, v0 = map(np.asarray, (q, v, q0, v0))
  np.testing.assert_array_equal(q[:3], q0)  # copy 0: as given
  np.testing.assert_array_equal(v, np.tile(v0, (4, 1)))
  d = q.reshape(4, 3, C.NQ) - q0[None]
  assert np.all(d[:, :, :7] == 0.0)  # the root is kept
  # The joints of copies 1-3 move by ~1e-3 x N(0, 1) (float32 rounding).
  assert 0.5e-3 < np.std(d[1:, :, 7:]) < 1.5e-3
  assert np.all(np.any(np.abs(d[1:, :, 7:]) > 0, axis=-1))
  with pytest.raises(ValueError, match="eval_repeats"):
    kdyna.DynaTrainConfig(eval_repeats=0)


@pytest.mark.slow
def test_train_iteration_resume_and_estimation_backends(setup, tmp_path):
  """One Alg. 2 iteration (finite metrics, params move), exact resume, and
  MJX vs C MuJoCo estimation of the same take agreeing within parity. Its
  episodes (2 steps of 3 per iteration) restart from pi_init's state."""
  from egokin import estimate
  from egokin.train.loop import train
  lib, data, lib2, inputs, kin_cfg, uhc, env = setup
  policy = kin.make_kinematic_policy(kin_cfg)
  params = policy.init(jax.random.PRNGKey(1))
  sl_cfg = kinpoly_sl.KinSLConfig(policy=kin_cfg)
  cfg = _one_epoch_cfg(checkpoint_every=1, init_start_prob=1.0,
                       max_episode_steps=2)
  dev = jax.tree.map(jnp.asarray, data)
  step = kdyna.make_train_step(env, policy, cfg, sl_cfg, dev)
  make = lambda: kdyna.make_train_state(jax.random.PRNGKey(0), env, policy,  # noqa: E731
                                        params, cfg)
  quiet = lambda i, m: None  # noqa: E731
  # The held-out evaluation (here on the training takes) after iteration 2.
  holdout = kdyna.make_holdout_eval(env, policy, data)
  cfg_eval = cfg.__class__(**{**cfg.__dict__, "eval_every": 2})
  ts_full, hist_full = train(env, cfg_eval, str(tmp_path / "a"),
                             progress_fn=quiet, train_step=step,
                             make_state=make,
                             evaluate_fn=lambda ts, k: holdout(ts.params))
  assert "eval/frames_up" not in hist_full[0][1]
  ev = hist_full[1][1]
  # It is `closed_loop_survival` of the batch estimator's closed loop from
  # pi_init's first state, checked here with the NumPy fall rule.
  q0, v0 = kdyna.init_start_states(policy, ts_full.params,
                                   kd.whole_takes(data))
  models = estimate.Models(policy=policy, params=None, uhc=uhc, source={})
  n_max = int(np.max(data.length))
  sim, _ = estimate.make_batch_estimator(env, models, n_max - 1)(
      ts_full.params, jnp.arange(2), q0, v0)
  heights = estimate.head_heights(np.asarray(sim))
  up = [n if estimate.first_fall(hh[:n]) is None else estimate.first_fall(hh[:n])
        for hh, n in zip(heights, np.asarray(data.length))]
  assert ev["eval/frames_up"] == pytest.approx(
      sum(up) / int(np.sum(data.length)), abs=1e-6)
  assert ev["eval/no_fall"] == pytest.approx(
      np.mean([u == n for u, n in zip(up, np.asarray(data.length))]))
  assert ev["eval/frames_up_std"] == 0.0  # one run a take
  m = hist_full[0][1]
  assert all(np.isfinite(v) for k, v in m.items()
             if not k.startswith("episode/")), m
  assert 0.0 <= m["env/reward/head_position"] <= 1.0
  # target_kl 0 (off): every PPO step taken; the KL of the steps is logged.
  assert m["ppo/sgd_steps"] == 1.0 and m["ppo/kl"] >= 0.0
  moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))),
                       ts_full.params["step"], params["step"])
  assert max(jax.tree.leaves(moved)) > 0.0
  half = cfg.__class__(**{**cfg.__dict__, "total_iterations": 1})
  train(env, half, str(tmp_path / "b"), progress_fn=quiet, train_step=step,
        make_state=make)
  ts_b, hist_b = train(env, cfg, str(tmp_path / "b"), resume=True,
                       progress_fn=quiet, train_step=step, make_state=make)
  jax.tree.map(np.testing.assert_array_equal, ts_full.params, ts_b.params)
  # load_dyna reads the newest checkpoint's policy params without a template.
  from egokin.io import atomic_write_json
  atomic_write_json(str(tmp_path / "a" / "dyna.json"),
                    {"kinpoly_sl": sl_cfg.to_dict()})
  _, loaded, loaded_sl, loaded_cfg = kdyna.load_dyna(str(tmp_path / "a"))
  assert loaded_cfg == cfg_eval and loaded_sl == sl_cfg
  want, got = jax.tree.leaves(ts_full.params), jax.tree.leaves(loaded)
  assert len(want) == len(got)
  for a, b in zip(want, got):
    np.testing.assert_array_equal(a, b)
  # load_policy reads the run and its export alike (the supervised config
  # from dyna.json, the stage from export.json).
  # The export names the step its weights are from (read with them), and
  # an export of the export keeps it.
  exported = str(tmp_path / "export")
  meta = kinpoly_sl.export_kinpoly(str(tmp_path / "a"), exported)
  assert meta["stage"] == "dyna"
  assert meta["step"] == int(ts_full.iteration) == cfg.total_iterations
  again = kinpoly_sl.export_kinpoly(exported, str(tmp_path / "export2"))
  assert again["stage"] == "dyna" and again["step"] == meta["step"]
  for path in (str(tmp_path / "a"), exported):
    _, got, got_sl = kinpoly_sl.load_policy(path)
    assert got_sl == sl_cfg
    for a, b in zip(want, jax.tree.leaves(got)):
      np.testing.assert_array_equal(a, b)
  # Estimation: the same take on MJX (batched) and C MuJoCo.
  models = estimate.Models(policy=policy, params=params, uhc=uhc, source={})
  n = 8
  take = {k: np.asarray(v[1, :n]) for k, v in inputs.items()
          if k != "cam_pose_prev"}
  q0 = np.asarray(lib.qpos[1, 0])
  cpu = estimate.estimate_take(models, take, qpos0=q0, scene=env.scene)
  run = estimate.make_batch_estimator(env, models, n - 1)
  mjx_q, _ = run(params, jnp.array([1]), jnp.asarray(q0)[None])
  err = np.max(np.abs(np.asarray(mjx_q[0]) - cpu["qpos"]))
  assert err < 5e-3, err
  pos, _ = kinematics.forward_kinematics(jnp.asarray(cpu["qpos"], jnp.float32))
  assert np.all(np.isfinite(np.asarray(pos)))
  # The fall test's head height is MuJoCo's head body height (8 frames from
  # the clip's standing pose: no fall).
  d = mujoco.MjData(env.scene.model)
  d.qpos[:76] = cpu["qpos"][-1]
  mujoco.mj_kinematics(env.scene.model, d)
  head = int(env.scene.ids.body[C.HEAD_ID])
  assert abs(cpu["head_height"][-1] - d.xpos[head, 2]) < 1e-4
  assert cpu["fell"] is (cpu["fall_frame"] is not None)
  assert not cpu["fell"] and cpu["head_height"].min() > 1.0


@pytest.mark.slow
def test_tiny_cpu_run_learns(setup, tmp_path):
  """A tiny Alg. 2 run on the C MuJoCo backend, driving the shipped UHC,
  improves what it trains over 40 iterations: pi_init's loss on
  ground-truth windows falls, and pi_step, trained on the states visited in
  simulation, predicts the take's ground-truth root velocity better (Eq. 2's
  root_vel, teacher-forced along the take, before and after). (Not
  asserted: the joint terms on the ground truth's own states, which this
  16-unit policy trades for the visited states', whose next ground-truth
  joints it can only partly observe; the visited states' own loss, which
  the policy and the falls change from one iteration to the next.)"""
  from egokin.train.loop import train
  _, data, lib2, inputs, kin_cfg, _, _ = setup
  env = dyna.DynaEnv(lib2, inputs, uhc_lib.load_uhc(), kin_cfg,
                     dyna.DynaConfig(objects=("chair",), backend="mujoco",
                                     max_episode_steps=20))
  policy = kin.make_kinematic_policy(kin_cfg)
  params = kin.set_input_stats(policy.init(jax.random.PRNGKey(1)),
                               *kinpoly_sl.fit_input_stats(policy, data))
  sl_cfg = kinpoly_sl.KinSLConfig(policy=kin_cfg)
  cfg = kdyna.DynaTrainConfig(num_envs=8, unroll_length=10, num_minibatches=2,
                              ppo_epochs=2, sl_epochs=4, init_batch=4,
                              init_length=10, value_hidden_sizes=(16,),
                              policy_lr=3e-4, sl_lr=3e-3, value_lr=1e-3,
                              total_iterations=40, checkpoint_every=40,
                              objects=("chair",), backend="mujoco",
                              max_episode_steps=20)
  step = kdyna.make_train_step(env, policy, cfg, sl_cfg,
                               jax.tree.map(jnp.asarray, data))
  make = lambda: kdyna.make_train_state(jax.random.PRNGKey(0), env, policy,  # noqa: E731
                                        params, cfg)
  ts, hist = train(env, cfg, str(tmp_path), progress_fn=lambda i, m: None,
                   train_step=step, make_state=make)
  # pi_init's loss is on fresh ground-truth windows: it falls steadily.
  init = np.array([m["init/loss"] for _, m in hist])
  assert np.mean(init[-4:]) < 0.5 * np.mean(init[:4]), init
  n = int(lib2.lengths[0]) - 1
  q, nxt = lib2.qpos[0, :n], lib2.qpos[0, 1:n + 1]
  obs = jax.vmap(lambda qt, t: env.observe(qt, 0, t))(q, jnp.arange(n))

  @jax.jit
  def teacher_forced(p):
    def body(h, o):
      return policy.step(p, h, o)[0], h
    _, carry = jax.lax.scan(body, policy.initial_carry(p), obs)
    return kdyna.compute_visited_sl_loss(policy, p, carry, obs, q, q, nxt,
                                         sl_cfg.weights())[1]
  before, after = teacher_forced(params), teacher_forced(ts.params)
  assert after["root_vel"] < 0.7 * before["root_vel"], (before, after)


@pytest.mark.slow
def test_dyna_sweep_member_equals_its_run_alone(setup):
  """Member 1 of a vmapped 2-member Alg. 2 sweep (other seed, rates and
  log-std) computes what `make_train_step` of its config computes alone
  (C MuJoCo backend: the physics callback sees members x envs)."""
  from egokin.train import sweep_kinpoly as sk
  _, data, lib2, inputs, kin_cfg, uhc, _ = setup
  env = dyna.DynaEnv(lib2, inputs, uhc, kin_cfg,
                     dyna.DynaConfig(objects=("chair",), backend="mujoco",
                                     max_episode_steps=20))
  policy = kin.make_kinematic_policy(kin_cfg)
  params = policy.init(jax.random.PRNGKey(1))
  sl_cfg = kinpoly_sl.KinSLConfig(policy=kin_cfg)
  cfg = _one_epoch_cfg(backend="mujoco", max_episode_steps=20)
  members = [{"seed": 0, "policy_lr": 1e-5, "sl_lr": 1e-5, "log_std": -3.2},
             {"seed": 5, "policy_lr": 3e-4, "sl_lr": 1e-3, "log_std": -2.0}]
  states, metrics = sk.run_dyna_sweep(env, policy, params, cfg, sl_cfg, data,
                                      members)
  assert metrics["sl/loss"].shape == (2, 2)
  alone_cfg = sk.member_config(cfg, members[1])
  dev = jax.tree.map(jnp.asarray, data)
  step = kdyna.make_train_step(env, policy, alone_cfg, sl_cfg, dev)
  ts = kdyna.make_train_state(jax.random.PRNGKey(5), env, policy, params,
                              alone_cfg)
  losses = []
  for _ in range(2):
    ts, m = step(ts)
    losses.append(float(m["sl/loss"]))
  # The member's parameter change is the run's, to float rounding. Adam
  # turns an element's near-zero gradient into a step of +-lr whatever its
  # sign's rounding, so a few such elements may differ by ~lr: the check is
  # on the whole update, not element by element (1.1% here on 2026-12-21;
  # a member run with another member's rates would be off by far more).
  flat = lambda t: np.concatenate([np.ravel(x) for x in jax.tree.leaves(t)])  # noqa: E731
  member = flat(jax.tree.map(lambda x: x[1], states.params))
  alone, init = flat(ts.params), flat(params)
  assert np.linalg.norm(member - alone) < 0.05 * np.linalg.norm(alone - init)
  np.testing.assert_allclose(metrics["sl/loss"][1], losses, rtol=1e-3)
  assert not np.allclose(metrics["sl/loss"][0], metrics["sl/loss"][1])
  with pytest.raises(ValueError, match="num_envs: not sweepable in Alg. 2"):
    sk.run_dyna_sweep(env, policy, params, cfg, sl_cfg, data,
                      [{"num_envs": 4}])
