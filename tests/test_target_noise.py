"""Target noise of the UHC env (`ImitationConfig.target_noise`): the target
the policy sees, tracks and is rewarded against is the clip's pose moved by
an AR(1) joint-angle offset; checked against C MuJoCo's forward kinematics
and the process's own statistics."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from egokin.envs.imitation import ImitationConfig, ImitationEnv, observe
from egokin.model import smpl_constants as C
from egokin.motion import synthesize_library

SIGMA, TAU = 0.2, 5.0


@pytest.fixture(scope="module")
def library():
  return synthesize_library(2, seed=3, kinds=("walk",), min_seconds=2,
                            max_seconds=2)


@pytest.fixture(scope="module")
def env(library):
  return ImitationEnv(library, ImitationConfig(
      objects=(), target_noise=SIGMA, target_noise_tau=TAU))


def _perturbed(library, clip, frame, offset):
  q = np.array(library.qpos[clip, frame], np.float64)
  q[7:] += np.asarray(offset, np.float64)
  return q


def test_observation_and_reward_use_the_perturbed_target(env, library):
  s = jax.jit(env.reset)(jax.random.PRNGKey(0))
  off, u = np.asarray(s.info["target_offset"]), float(s.info["noise_scale"])
  assert off.shape == (C.NU,) and 0.0 <= u <= 1.0
  assert np.any(off != 0.0)
  clip, frame = int(s.info["clip"]), int(s.info["frame"])
  nxt = min(frame + 1, int(library.lengths[clip]) - 1)
  q_t = _perturbed(library, clip, nxt, off)
  # Body poses of the perturbed target from C MuJoCo (independent FK).
  m = env.scene.model
  d = mujoco.MjData(m)
  d.qpos[:C.NQ] = q_t
  mujoco.mj_kinematics(m, d)
  ids = np.asarray(env.scene.ids.body)
  expected = observe(s.data.qpos[:C.NQ], s.data.qvel[:C.NV],
                     jnp.asarray(q_t, jnp.float32),
                     jnp.asarray(d.xpos[ids], jnp.float32),
                     jnp.asarray(d.xquat[ids], jnp.float32))
  np.testing.assert_allclose(s.obs, expected, atol=2e-4)
  clean = env._observe_state(s.data.qpos[:C.NQ], s.data.qvel[:C.NV],
                             s.info["clip"], s.info["frame"])
  assert float(jnp.max(jnp.abs(clean - s.obs))) > 1e-3
  # Standing exactly in the perturbed target: the joint-rotation distance
  # to it is zero (the reward is against the perturbed pose), not to the
  # clip's own pose.
  q = jnp.asarray(q_t, jnp.float32)
  _, terms, err = env._reward(q, library.qvel[clip, nxt], jnp.zeros(75),
                              clip, nxt, offset=jnp.asarray(off))
  assert float(terms["joint_rotation"]) == pytest.approx(1.0, abs=1e-4)
  assert float(err) < 1e-4
  _, clean_terms, _ = env._reward(q, library.qvel[clip, nxt], jnp.zeros(75),
                                  clip, nxt)
  assert float(clean_terms["joint_rotation"]) < 0.999


def test_offset_is_an_ar1_process(env):
  a = np.exp(-1.0 / TAU)
  n, steps = 512, 40
  keys = jax.random.split(jax.random.PRNGKey(1), n)
  info = jax.vmap(lambda k: env._noise_info(k, scale=1.0))(keys)
  np.testing.assert_allclose(np.std(info["target_offset"]), SIGMA, rtol=0.03)

  def body(info, k):
    nxt = jax.vmap(env._next_offset)(info, jax.random.split(k, n))
    return dict(info, target_offset=nxt), nxt
  _, offs = jax.lax.scan(jax.jit(body), info,
                         jax.random.split(jax.random.PRNGKey(2), steps))
  offs = np.asarray(offs)  # (steps, n, 69)
  np.testing.assert_allclose(np.std(offs[-1]), SIGMA, rtol=0.03)
  lag1 = np.mean(offs[1:] * offs[:-1]) / np.mean(offs[:-1] ** 2)
  assert lag1 == pytest.approx(a, abs=0.02)
  lag5 = np.mean(offs[5:] * offs[:-5]) / np.mean(offs[:-5] ** 2)
  assert lag5 == pytest.approx(a ** 5, abs=0.03)


def test_step_carries_the_offset_and_eval_starts_clean(env):
  s = jax.jit(env.reset)(jax.random.PRNGKey(4))
  s1 = jax.jit(env.step)(s, jnp.zeros(75))
  assert not bool(s1.done)
  assert float(s1.info["noise_scale"]) == float(s.info["noise_scale"])
  # The new offset is a*old + innovation: correlated, not equal.
  o0, o1 = np.asarray(s.info["target_offset"]), np.asarray(s1.info["target_offset"])
  assert not np.array_equal(o0, o1)
  assert np.corrcoef(o0, o1)[0, 1] > 0.5
  r = env.reset_to(0, 0)
  assert float(r.info["noise_scale"]) == 0.0
  np.testing.assert_array_equal(r.info["target_offset"], 0.0)


def test_noise_settings_are_checked(library):
  with pytest.raises(ValueError, match="target_noise"):
    ImitationEnv(library, ImitationConfig(objects=(), target_noise=-0.1))
  with pytest.raises(ValueError, match="target_noise_tau"):
    ImitationEnv(library, ImitationConfig(objects=(), target_noise_tau=0.0))


def test_noise_off_keeps_the_state_layout(library):
  env = ImitationEnv(library, ImitationConfig(objects=()))
  s = env.reset_to(0, 0)
  assert "target_offset" not in s.info and "noise_scale" not in s.info
