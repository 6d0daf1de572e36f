"""The transposed-weight inference path equals the Flax modules."""

import jax
import jax.numpy as jnp
import numpy as np

from egokin.bench import estimate as bench_estimate
from egokin.policies import agent_centric as ac
from egokin.policies import fast
from egokin.policies import uhc as uhc_lib


def test_fast_step_and_uhc_equal_the_modules():
  models = bench_estimate.default_models(
      seed=3, overrides=("step_gru=32", "step_mlp=16,8", "init_gru=8",
                         "init_mlp=8"))
  policy, params, uhc = models.policy, models.params, models.uhc
  # Non-trivial input statistics and a non-zero carry.
  d = policy.input_size
  k1, k2, k3, k4 = jax.random.split(jax.random.PRNGKey(0), 4)
  params["step"]["mean"] = 0.1 * jax.random.normal(k1, (d,))
  params["step"]["std"] = jnp.exp(0.3 * jax.random.normal(k2, (d,)))
  c_t = jax.random.normal(k3, (d,))
  h = 0.5 * jax.random.normal(k4, (32,))
  h_want, a_want = policy.step(params, h, c_t)
  h_got, a_got = fast.step(fast.pack_step(params), policy.cfg, h, c_t)
  np.testing.assert_allclose(h_got, h_want, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(a_got, a_want, rtol=1e-5, atol=1e-5)
  assert a_got.shape == (ac.ACTION_SIZE,)
  # The features' share precomputed apart (estimate_take's path), from the
  # frame's features or computed inside step: the same numbers.
  cfg = policy.cfg
  assert cfg.use_features
  split = fast.pack_step(params, cfg)
  assert split["w_i"].shape[1] == d - cfg.feature_dim
  phi = c_t[ac.POSE_SIZE:ac.POSE_SIZE + cfg.feature_dim]
  # And the recurrent product passed in (computed apart, as estimate_take
  # overlaps it with the physics) or computed inside step.
  for terms, gh in ((fast.feature_terms(split, phi), None),
                    (None, None), (None, fast.recurrent_terms(split, h))):
    h_s, a_s = fast.step(split, cfg, h, c_t, terms, gh)
    np.testing.assert_allclose(h_s, h_want, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(a_s, a_want, rtol=1e-5, atol=1e-5)
  q = jnp.zeros(76).at[2].set(0.93).at[3].set(1.0).at[10].set(0.3)
  v = 0.1 * jnp.ones(75)
  target = ac.integrate(q, a_want)
  want = uhc_lib.uhc_action(uhc, q, v, target)
  got = fast.uhc_action(fast.pack_uhc(uhc), uhc, q, v, target)
  np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_bench_estimate_reports_each_part_of_a_frame():
  """`egokin bench estimate --calls`: every part of the per-frame call is
  timed (positive, finite ms) next to the frames/s of the whole loop."""
  models = bench_estimate.default_models(
      overrides=("step_gru=16", "step_mlp=8", "init_gru=8", "init_mlp=8"))
  r = bench_estimate.run(frames=5, repeats=1, models=models, calls=3)
  assert r["frames"] == 5
  assert set(r["calls_ms"]) == {"frame", "recurrent", "pi_step", "uhc_action",
                                "agent_centric", "forward_kinematics",
                                "empty"}
  for k, v in r["calls_ms"].items():
    assert np.isfinite(v) and v > 0.0, (k, v)
  assert r["cpu_pipeline_fps"] > 0 and r["pipeline_over_physics"] > 0
  # The loop's split is a part of the timed loop (one repeat: its time).
  split = r["loop_policy_ms_per_frame"] + r["loop_physics_ms_per_frame"]
  assert 0 < r["loop_policy_ms_per_frame"] and 0 < r["loop_physics_ms_per_frame"]
  assert split <= 1e3 / r["cpu_pipeline_fps"] * (1 + 1e-9)
  assert r["bare_physics_ms_per_frame"] > 0 and r["cpu_held_pose_physics_fps"] > 0


def test_estimate_pads_takes_to_shared_lengths(monkeypatch):
  """Takes of different lengths share the per-frame call's compilation
  (inputs padded to a power of two) and the padding is never read: a
  take's first frames estimate alike as a take of their own."""
  from egokin import estimate
  from egokin.model import build_scene
  from egokin.motion import synthesize_library
  assert [estimate.padded_length(n) for n in (1, 2, 64, 65, 300, 513)] == [
      64, 64, 64, 128, 512, 1024]
  models = bench_estimate.default_models(
      overrides=("step_gru=16", "step_mlp=8", "init_gru=8", "init_mlp=8"))
  lib = synthesize_library(1, seed=2, kinds=("sit",), min_seconds=2.5,
                           max_seconds=2.5)
  inputs = bench_estimate.take_inputs(lib, 0, models.kin_cfg.feature_dim)
  scene = build_scene(["chair"])
  q0 = np.asarray(lib.qpos[0, 0], np.float64)
  run = lambda n: estimate.estimate_take(  # noqa: E731
      models, {k: v[:n] for k, v in inputs.items()}, qpos0=q0, scene=scene)
  short = run(8)
  jitted = estimate._step_fn(models)  # pylint: disable=protected-access
  compiled = jitted._cache_size()  # pylint: disable=protected-access
  longer = run(20)  # the same bucket (64): no new compilation
  assert jitted._cache_size() == compiled  # pylint: disable=protected-access
  np.testing.assert_allclose(longer["qpos"][:8], short["qpos"], atol=1e-6)
  np.testing.assert_allclose(longer["target"][:8], short["target"],
                             atol=1e-6)
  # The controls it applied, replayed without the policy, are its physics:
  # the same poses, bit for bit (C MuJoCo is deterministic).
  assert longer["ctrl"].shape == (19, 69) and longer["wrench"].shape == (19, 6)
  again = estimate.replay(scene, {k: v[:20] for k, v in inputs.items()}, q0,
                          longer["ctrl"], longer["wrench"])
  np.testing.assert_array_equal(again, longer["qpos"])
  np.testing.assert_array_equal(longer["qvel0"], 0.0)  # a given pose: at rest
  # Without a first pose, pi_init gives the first state, pose and velocity
  # (Alg. 2, lines 7-8); the replay from that state is the loop's physics.
  short_in = {k: v[:8] for k, v in inputs.items()}
  own = estimate.estimate_take(models, short_in, scene=scene)
  p0, v0 = estimate.initial_pose(models, short_in)
  np.testing.assert_array_equal(own["qpos"][0], p0)
  np.testing.assert_array_equal(own["qvel0"], v0)
  assert np.any(v0 != 0.0)
  np.testing.assert_array_equal(
      estimate.replay(scene, short_in, p0, own["ctrl"], own["wrench"],
                      own["qvel0"]), own["qpos"])
  # A simulation that diverges at frame k is a fall there: the frames
  # before it are the loop's own, the last sound one is held after it, the
  # controls from the diverging step on are zero, and nothing is NaN. A NaN
  # position and an exploded (finite) velocity alike: the envs' rule.
  real_step = estimate.physics.mujoco_policy_step
  assert longer["diverged"] is None
  for k, spoil in ((5, lambda d: d.qpos.__setitem__(2, np.nan)),
                   (7, lambda d: d.qvel.__setitem__(
                       9, 2 * estimate.physics.MAX_ABS_QVEL))):
    calls = []

    def diverging_step(m, d, *args, k=k, spoil=spoil, **kwargs):
      real_step(m, d, *args, **kwargs)
      calls.append(1)
      if len(calls) == k:
        spoil(d)

    monkeypatch.setattr(estimate.physics, "mujoco_policy_step",
                        diverging_step)
    bad = run(20)
    monkeypatch.undo()
    assert bad["diverged"] == k and bad["fell"] and bad["fall_frame"] == k
    np.testing.assert_array_equal(bad["qpos"][:k], longer["qpos"][:k])
    np.testing.assert_array_equal(bad["qpos"][k:], np.repeat(
        longer["qpos"][k - 1:k], 20 - k, 0))
    assert np.all(bad["ctrl"][k - 1:] == 0)
    assert np.all(bad["wrench"][k - 1:] == 0)
    np.testing.assert_array_equal(bad["ctrl"][:k - 1],
                                  longer["ctrl"][:k - 1])
    assert all(np.all(np.isfinite(bad[key])) for key in
               ("qpos", "target", "obj_pose", "ctrl", "wrench",
                "head_height"))
