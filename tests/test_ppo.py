"""PPO pieces: GAE, losses, normaliser, sampler, networks, rollout."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egokin.envs import PointTracking
from egokin.policies import make_ppo_networks
from egokin.train import PPOConfig, compute_gae, make_rollout
from egokin.train import normalize as nz  # the module
from egokin.train import ppo, sampling


# GAE ------------------------------------------------------------------------


def test_gae_hand_computed():
  # T = 3, B = 1, gamma = lam = 0.5 (gamma * lam = 0.25).
  # step 0: ordinary; step 1: termination (done, not truncated);
  # step 2: truncation (done and truncated).
  # rewards r = [1, 2, 3], values V = [0.5, 1.0, 1.5], bootstrap V(obs_3) = 2.
  # deltas: d0 = 1 + 0.5 * V1 - V0 = 1 + 0.5 - 0.5 = 1.0
  #         d1 = 2 + 0 (terminated: no bootstrap) - 1.0 = 1.0
  #         d2 = 0 (truncated step: masked)
  # advantages (backwards): A2 = 0; A1 = d1 = 1.0 (episode ended at 1);
  #         A0 = d0 + 0.25 * A1 = 1.25
  # vs = V + A = [1.75, 2.0, 1.5]
  r = jnp.array([[1.0], [2.0], [3.0]])
  v = jnp.array([[0.5], [1.0], [1.5]])
  boot = jnp.array([2.0])
  dones = jnp.array([[0.0], [1.0], [1.0]])
  trunc = jnp.array([[0.0], [0.0], [1.0]])
  vs, adv = compute_gae(r, v, boot, dones, trunc, 0.5, 0.5)
  np.testing.assert_allclose(adv[:, 0], [1.25, 1.0, 0.0], rtol=1e-6)
  np.testing.assert_allclose(vs[:, 0], [1.75, 2.0, 1.5], rtol=1e-6)


def _gae_loop(r, v, boot, dones, trunc, gamma, lam):
  """Plain Python GAE, one env at a time."""
  T, B = r.shape
  adv = np.zeros((T, B))
  for b in range(B):
    a_next = 0.0
    for t in reversed(range(T)):
      if trunc[t, b]:
        a_next = 0.0
        adv[t, b] = 0.0
        continue
      v_next = boot[b] if t == T - 1 else v[t + 1, b]
      if dones[t, b]:
        delta = r[t, b] - v[t, b]
        a = delta
      else:
        delta = r[t, b] + gamma * v_next - v[t, b]
        a = delta + gamma * lam * a_next
      adv[t, b] = a
      a_next = a
  return v + adv, adv


def test_gae_matches_python_loop():
  rng = np.random.default_rng(0)
  T, B = 17, 5
  r = rng.normal(size=(T, B))
  v = rng.normal(size=(T, B))
  boot = rng.normal(size=(B,))
  dones = (rng.random((T, B)) < 0.2).astype(np.float64)
  trunc = dones * (rng.random((T, B)) < 0.5)
  vs, adv = compute_gae(*map(jnp.asarray, (r, v, boot, dones, trunc)),
                        0.95, 0.9)
  vs_ref, adv_ref = _gae_loop(r, v, boot, dones, trunc, 0.95, 0.9)
  np.testing.assert_allclose(adv, adv_ref, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(vs, vs_ref, rtol=1e-5, atol=1e-5)


# Losses ---------------------------------------------------------------------


@pytest.mark.parametrize("ratios, adv, loss, clip_frac, grad", [
    # rho 1.5, A +1: min(1.5, 1.2) = 1.2 (clipped, no gradient);
    # rho 0.5, A -1: min(-0.5, -0.8) = -0.8 (clipped, no gradient).
    ((1.5, 0.5), (1.0, -1.0), -(1.2 - 0.8) / 2, 1.0, (0.0, 0.0)),
    # rho 1.1, A +2: 2.2 (inside); rho 0.7, A +1: min(0.7, 0.8) = 0.7
    # (outside, but the unclipped term is the pessimistic one: gradient
    # -rho A / N = -0.35).
    ((1.1, 0.7), (2.0, 1.0), -(2.2 + 0.7) / 2, 0.5, (-1.1, -0.35)),
    # rho 1.5, A -1: min(-1.5, -1.2) = -1.5 (unclipped, gradient 0.75);
    # rho 0.9, A -1: -0.9 (inside, gradient 0.45).
    ((1.5, 0.9), (-1.0, -1.0), (1.5 + 0.9) / 2, 0.5, (0.75, 0.45)),
])
def test_policy_loss_hand_computed(ratios, adv, loss, clip_frac, grad):
  old = jnp.array([-1.0, 0.3])
  new = old + jnp.log(jnp.array(ratios))
  mask = jnp.ones(2)
  fn = lambda lp: ppo.compute_policy_loss(lp, old, jnp.array(adv), mask, 0.2)
  got, metrics = fn(new)
  np.testing.assert_allclose(got, loss, rtol=1e-6)
  np.testing.assert_allclose(metrics["clip_frac"], clip_frac)
  g = jax.grad(lambda lp: fn(lp)[0])(new)
  np.testing.assert_allclose(g, grad, rtol=1e-5, atol=1e-7)


def test_value_loss_hand_computed():
  v = jnp.array([1.0, 2.0])
  t = jnp.array([2.0, 2.0])
  # 0.5 * mean([1, 0]) = 0.25
  np.testing.assert_allclose(ppo.compute_value_loss(v, t, jnp.ones(2)), 0.25)
  # mask drops the second sample: 0.5 * 1 = 0.5
  np.testing.assert_allclose(
      ppo.compute_value_loss(v, t, jnp.array([1.0, 0.0])), 0.5)
  # clipped: old [0, 2.5], eps 0.2 -> V_clip = [0.2, 2.3],
  # errors max([1, 0], [3.24, 0.09]) -> 0.5 * (3.24 + 0.09) / 2 = 0.8325
  got = ppo.compute_value_loss(v, t, jnp.ones(2), jnp.array([0.0, 2.5]), 0.2)
  np.testing.assert_allclose(got, 0.8325, rtol=1e-6)


def test_advantage_normalisation_and_total_loss():
  adv = jnp.array([1.0, 3.0, 100.0])
  mask = jnp.array([1.0, 1.0, 0.0])
  np.testing.assert_allclose(ppo.normalize_advantages(adv, mask),
                             [-1.0, 1.0, 0.0], atol=1e-6)
  lp = jnp.zeros(3)
  total, m = ppo.compute_ppo_loss(
      lp, lp, jnp.array([1.0, 2.0, 0.0]), jnp.zeros(3),
      jnp.array([2.0, 2.0, 5.0]), adv, mask, clip_eps=0.2,
      value_loss_coef=0.5)
  # ratio 1, normalised advantages (-1, 1): policy loss 0; value 0.25.
  np.testing.assert_allclose(m["loss/policy"], 0.0, atol=1e-6)
  np.testing.assert_allclose(m["loss/value"], 0.25)
  np.testing.assert_allclose(total, 0.125, rtol=1e-6)


def test_episode_stats():
  # env 0: rewards 1, 1 | 1 (ends at t=1, by truncation); env 1 carries a
  # return of 5 over 2 steps in and fails at t=2.
  r = jnp.ones((3, 2))
  d = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
  tr = jnp.array([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
  ret, length, s = ppo.compute_episode_stats(r, d, tr, jnp.array([0.0, 5.0]),
                                             jnp.array([0.0, 2.0]))
  np.testing.assert_allclose(ret, [1.0, 0.0])
  np.testing.assert_allclose(length, [1.0, 0.0])
  np.testing.assert_allclose(s["episode/return"], (2.0 + 8.0) / 2)
  np.testing.assert_allclose(s["episode/length"], (2.0 + 5.0) / 2)
  np.testing.assert_allclose(s["episode/success_rate"], 0.5)


# Normaliser -----------------------------------------------------------------


def test_normalizer_matches_numpy_in_chunks():
  rng = np.random.default_rng(1)
  x = rng.normal(size=(250, 4)) * [1.0, 10.0, 0.1, 3.0] + [0.0, 5.0, -2.0, 1e3]
  stats = nz.init_normalizer(4)
  for lo, hi in [(0, 1), (1, 40), (40, 41), (41, 180), (180, 250)]:
    stats = nz.update_normalizer(stats, jnp.asarray(x[lo:hi]))
  np.testing.assert_allclose(stats.count, 250)
  np.testing.assert_allclose(stats.mean, x.mean(0), rtol=1e-5)
  np.testing.assert_allclose(stats.std, x.std(0), rtol=1e-4)
  y = nz.normalize(stats, jnp.asarray(x), clip=5.0)
  ref = np.clip((x - x.mean(0)) / x.std(0), -5, 5)
  np.testing.assert_allclose(y, ref, rtol=1e-3, atol=1e-3)
  assert float(jnp.max(jnp.abs(nz.normalize(stats, 1e6 * jnp.ones(4))))) == 5.0


def test_normalizer_mask_and_empty():
  stats = nz.init_normalizer(2)
  np.testing.assert_allclose(stats.std, [1.0, 1.0])  # identity before data
  x = jnp.array([[1.0, 2.0], [3.0, 6.0], [100.0, 100.0]])
  stats = nz.update_normalizer(stats, x, mask=jnp.array([1.0, 1.0, 0.0]))
  np.testing.assert_allclose(stats.mean, [2.0, 4.0])
  np.testing.assert_allclose(stats.std, [1.0, 2.0])


# Sampler --------------------------------------------------------------------


def test_sampler_favours_failing_slots():
  s = sampling.init_sampler(4)
  np.testing.assert_allclose(sampling.probs(s, 0.1), 0.25)  # uniform at start
  # Slot 0 succeeds, slot 1 fails; slots 2, 3 unseen.
  s = sampling.update_sampler(s, jnp.array([0, 0, 1, 3]),
                              jnp.array([1.0, 1.0, 0.0, 9.0]),
                              jnp.array([1.0, 1.0, 1.0, 0.0]))
  np.testing.assert_allclose(s.count, [2, 1, 0, 0])
  np.testing.assert_allclose(s.score, [1.0, 0.0, 0.0, 0.0])
  np.testing.assert_allclose(s.scale, 2.0 / 3.0, rtol=1e-6)
  p = np.asarray(sampling.probs(s, temperature=0.2, uniform_mix=0.5))
  # adaptive part: softmax(-[1, 0, 0, 0] / (2/3) / 0.2) = exp(-7.5) vs 1.
  e = math.exp(-7.5)
  ref = 0.5 / 4 + 0.5 * np.array([e, 1, 1, 1]) / (e + 3)
  np.testing.assert_allclose(p, ref, rtol=1e-5)
  np.testing.assert_allclose(jnp.exp(sampling.logits(s, 0.2)), p, rtol=1e-5)
  # EMA: decay 0.9 on slot 1's next score.
  s = sampling.update_sampler(s, jnp.array([1]), jnp.array([1.0]))
  np.testing.assert_allclose(s.score[1], 0.1, rtol=1e-6)
  summary = sampling.sampler_summary(s, 0.2, 0.5, top_k=2)
  assert 0 < float(summary["sampler/entropy"]) <= math.log(4) + 1e-6
  assert int(summary["sampler/top0_slot"]) in (1, 2, 3)  # tied at 0.1
  np.testing.assert_allclose(summary["sampler/coverage"], 0.5)


# Networks -------------------------------------------------------------------


def test_networks_fixed_log_std():
  cfg = PPOConfig(policy_hidden_sizes=(8,), value_hidden_sizes=(8,))
  net = make_ppo_networks(3, 2, cfg)
  params = net.init(jax.random.PRNGKey(0))
  leaves = jax.tree_util.tree_leaves_with_path(params)
  assert not any("std" in jax.tree_util.keystr(p) for p, _ in leaves)
  obs = jnp.ones((5, 3))
  mean = net.policy_mean(params, obs)
  assert mean.shape == (5, 2) and net.value(params, obs).shape == (5,)
  a = net.sample(jax.random.PRNGKey(1), mean)
  sigma = math.exp(-2.3)
  ref = np.sum(-0.5 * ((a - mean) / sigma) ** 2 - math.log(sigma)
               - 0.5 * math.log(2 * math.pi), axis=-1)
  # atol: float32 sums of terms ~ +-1 that cancel to ~0.
  np.testing.assert_allclose(net.log_prob(mean, a), ref, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(
      net.entropy(), 2 * (0.5 + 0.5 * math.log(2 * math.pi) - 2.3), rtol=1e-6)


# Rollout: lax.scan equals a Python loop ------------------------------------


def test_rollout_scan_equals_python_loop():
  env = PointTracking()
  cfg = PPOConfig(num_envs=6, unroll_length=12, num_minibatches=1,
                  policy_hidden_sizes=(8,), value_hidden_sizes=(8,))
  net = make_ppo_networks(env.observation_size, env.action_size, cfg)
  params = net.init(jax.random.PRNGKey(0))
  stats = nz.update_normalizer(nz.init_normalizer(env.observation_size),
                               jnp.ones((3, env.observation_size)))
  policy = ppo.make_policy_apply(net, cfg)
  state0 = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(1), 6))
  logits = jnp.log(jnp.linspace(0.1, 1.0, env.num_starts))
  key = jax.random.PRNGKey(2)

  rollout = jax.jit(make_rollout(env, policy, cfg.unroll_length))
  final, traj = rollout((params, stats), state0, key, logits)

  policy_j = jax.jit(policy)
  step_j = jax.jit(jax.vmap(lambda s, a: env.step(s, a, sample_logits=logits)))
  state = state0
  for t, k in enumerate(jax.random.split(key, cfg.unroll_length)):
    action, logp = policy_j((params, stats), state.obs, k)
    np.testing.assert_array_equal(traj.obs[t], state.obs)
    np.testing.assert_array_equal(traj.action[t], action)
    np.testing.assert_array_equal(traj.log_prob[t], logp)
    np.testing.assert_array_equal(traj.start_slot[t], state.info["start_slot"])
    np.testing.assert_array_equal(traj.first[t], state.info["steps"] == 0)
    state = step_j(state, action)
    np.testing.assert_array_equal(traj.reward[t], state.reward)
    np.testing.assert_array_equal(traj.done[t], state.done)
    np.testing.assert_array_equal(traj.truncation[t],
                                  state.info["truncation"])
    for name, v in state.metrics.items():
      np.testing.assert_array_equal(traj.metrics[name][t], v)
  jax.tree.map(np.testing.assert_array_equal, final, state)
  assert float(jnp.sum(traj.done)) > 0  # the rollout crossed auto-resets


def test_toy_env_contract():
  env = PointTracking()
  s = jax.jit(env.reset)(jax.random.PRNGKey(0))
  assert s.obs.shape == (env.observation_size,)
  assert int(s.info["steps"]) == 0 and "start_slot" in s.info
  step = jax.jit(env.step)
  ends = []
  for _ in range(80):
    prev = s
    s = step(s, jnp.zeros(env.action_size))
    if s.done:
      ends.append(float(s.info["truncation"]))
      assert int(s.info["steps"]) == 0  # already the new episode
    else:
      assert int(s.info["steps"]) == int(prev.info["steps"]) + 1
  assert ends and 0.0 in ends  # a zero action fails (termination)
  # Start sampling follows the logits.
  logits = jnp.full(env.num_starts, -1e9).at[5].set(0.0)
  keys = jax.random.split(jax.random.PRNGKey(3), 8)
  slots = jax.vmap(lambda k: env.reset(k, sample_logits=logits))(keys)
  np.testing.assert_array_equal(slots.info["start_slot"], 5)
  clip, frame = env.slot_start(jnp.int32(5))
  np.testing.assert_array_equal(slots.data.clip, clip)
  np.testing.assert_array_equal(slots.info["start_frame"], frame)
  restored = env.load_state(env.save_state(s))
  assert (jax.tree.structure(restored) == jax.tree.structure(s))
  a = jnp.full(env.action_size, 0.3)
  jax.tree.map(np.testing.assert_array_equal, step(restored, a).obs,
               step(s, a).obs)


def test_make_train_vmapped_over_seeds_success_sampler():
  """The PureJaxRL lever: a whole run (init + 2 iterations) as one jitted,
  seed-vmapped function; also exercises the 'success' sampler mode."""
  env = PointTracking()
  cfg = PPOConfig(num_envs=8, unroll_length=8, num_minibatches=2,
                  num_epochs=2, policy_hidden_sizes=(8,),
                  value_hidden_sizes=(8,), sampler_mode="success")
  run = jax.jit(jax.vmap(ppo.make_train(env, cfg, 2)))
  ts, metrics = run(jax.random.split(jax.random.PRNGKey(0), 2))
  np.testing.assert_array_equal(ts.iteration, [2, 2])
  assert metrics["loss/total"].shape == (2, 2)
  assert np.all(np.isfinite(metrics["loss/total"]))
  assert np.all(ts.sampler.count.sum(-1) > 0)  # episode outcomes recorded
  assert np.all(metrics["sampler/coverage"] > 0)


def test_update_sees_the_rollouts_normaliser():
  """One epoch of one minibatch: the SGD step's loss is taken at the
  rollout's parameters and observation statistics, so the ratio is 1 up
  to rounding (approx_kl ~0, nothing clipped), however much the rollout moves the
  statistics; they are updated for the next rollout all the same."""
  env = PointTracking()
  cfg = PPOConfig(num_envs=8, unroll_length=8, num_minibatches=1,
                  num_epochs=1, policy_hidden_sizes=(8,),
                  value_hidden_sizes=(8,))
  ts = ppo.make_train_state(jax.random.PRNGKey(0), env, cfg)
  # Statistics far from the rollout's: the old (Brax-like) order, which
  # normalised the update with the updated statistics, gave a ratio != 1.
  ts = ts.replace(normaliser=nz.RunningStats(
      count=jnp.asarray(3.0), mean=ts.normaliser.mean + 2.0,
      m2=ts.normaliser.m2 * 0.0 + 0.3))
  new, metrics = ppo.make_train_step(env, cfg)(ts)
  assert abs(float(metrics["ppo/approx_kl"])) < 1e-6  # float rounding
  assert float(metrics["ppo/clip_frac"]) == 0.0
  assert float(new.normaliser.count) == 3.0 + cfg.num_envs * cfg.unroll_length


def test_donated_train_step_computes_the_same_and_frees_its_input():
  """`donate=True` only changes buffer ownership: the same new state and
  metrics as the plain step, and the state passed in is deleted."""
  env = PointTracking()
  cfg = PPOConfig(num_envs=8, unroll_length=8, num_minibatches=2,
                  num_epochs=1, policy_hidden_sizes=(8,),
                  value_hidden_sizes=(8,))
  make = lambda: ppo.make_train_state(jax.random.PRNGKey(3), env, cfg)  # noqa: E731
  step = ppo.make_train_step(env, cfg)
  plain, m_plain = step(step(make())[0])  # two iterations
  # The toy env keeps one array in its data and its info: donating it twice
  # is refused, so a state built outside the step is made distinct first.
  ts = make()
  assert ts.env_state.data.clip is ts.env_state.info["clip"]
  ts = ppo.distinct_buffers(ts)
  assert ts.env_state.data.clip is not ts.env_state.info["clip"]
  donating = ppo.make_train_step(env, cfg, donate=True)
  once, _ = donating(ts)
  assert all(x.is_deleted() for x in jax.tree.leaves(ts.params))
  donated, m_donated = donating(once)  # a step's output owns its buffers
  for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(donated)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert float(m_plain["loss/total"]) == float(m_donated["loss/total"])


def test_target_kl_skips_the_remaining_sgd_steps():
  """ppo/kl is 0 before the first step (the rollout's own policy) and > 0
  after it; with a tiny target_kl only that first of the 2 x 2 steps is
  taken, with target_kl 0 (off) or a loose one all of them."""
  env = PointTracking()
  base = dict(num_envs=8, unroll_length=8, num_minibatches=2, num_epochs=2,
              policy_hidden_sizes=(8,), value_hidden_sizes=(8,))
  ts = ppo.make_train_state(jax.random.PRNGKey(0), env, PPOConfig(**base))
  taken = {}
  for target in (0.0, 1e-12, 1e6):
    cfg = PPOConfig(**base, target_kl=target)
    new, m = ppo.make_train_step(env, cfg)(ts)
    taken[target] = float(m["ppo/sgd_steps"])
    assert float(m["ppo/kl"]) > 0.0
    moved = jax.tree.map(lambda a, b: float(jnp.max(jnp.abs(a - b))),
                         new.params, ts.params)
    assert max(jax.tree.leaves(moved)) > 0.0
  assert taken == {0.0: 1.0, 1e-12: 0.25, 1e6: 1.0}
  with pytest.raises(ValueError, match="target_kl"):
    PPOConfig(**base, target_kl=-1.0)


def test_kl_early_stop_keeps_the_carry_from_the_first_step_over_target():
  """A counter whose KL metric is 0.1 x its value: with target 0.25 the
  steps at 0, 1, 2 are taken (KL 0, 0.1, 0.2), the one at 3 (0.3) and
  every later one keep the carry; target 0 takes all six."""
  def update(c, x):
    return c + x, {"ppo/kl": 0.1 * c}
  xs = jnp.ones(6)
  for target, want, steps in ((0.25, 3.0, [1, 1, 1, 0, 0, 0]),
                              (0.0, 6.0, [1] * 6)):
    (c, stopped), m = jax.lax.scan(ppo.kl_early_stop(update, target),
                                   (jnp.float32(0.0), jnp.zeros((), bool)),
                                   xs)
    assert float(c) == want and bool(stopped) == (target > 0)
    np.testing.assert_array_equal(np.asarray(m["ppo/sgd_steps"]), steps)


def test_fixed_sigma_kl_hand_value():
  """Means differing by (0.1, 0.2) at sigma e^-1: KL = (0.01 + 0.04) e^2 / 2;
  a masked-out sample does not count."""
  old = jnp.zeros((2, 2))
  new = jnp.array([[0.1, 0.2], [5.0, 5.0]])
  kl = ppo.fixed_sigma_kl(new, old, -1.0, jnp.array([1.0, 0.0]))
  np.testing.assert_allclose(float(kl), 0.05 * np.e ** 2 / 2, rtol=1e-6)
