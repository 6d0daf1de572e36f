"""The MJX policy step against C MuJoCo on the same model, state and controls.

Tolerance: the issue's bound, qpos error <= 5e-3 after 10 policy steps (CPU
MJX runs float32 against C MuJoCo's float64; measured ~3e-4, see
docs/BENCHMARKS.md).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egokin import physics
from egokin.bench import parity


@pytest.fixture(scope="module")
def parity_result():
  return parity.measure(n_steps=10)


@pytest.mark.timeout(600)
@pytest.mark.parametrize("scenario", parity.SCENARIOS)
def test_qpos_error_within_bound(parity_result, scenario):
  err = parity_result["qpos_error"][scenario]
  assert np.all(np.isfinite(err))
  assert err[0] < 1e-3, err
  assert err[9] <= 5e-3, err


def test_scenarios_have_contacts(parity_result):
  qc = parity_result["c_qpos"]
  names = parity_result["scenarios"]
  sit = qc[names.index("sit")]
  # Seated: the pelvis stays at seat height instead of falling to the floor.
  assert 0.5 < sit[-1, 2] < 0.65
  stand = qc[names.index("stand")]
  assert abs(stand[-1, 2] - stand[0, 2]) < 0.05


def test_heading_wrench_numpy_twin_matches():
  rng = np.random.default_rng(0)
  q = rng.normal(size=(32, 4))
  q /= np.linalg.norm(q, axis=1, keepdims=True)
  w = rng.normal(size=(32, 6))
  got = np.stack([physics.heading_wrench_to_world_np(a, b) for a, b in zip(q, w)])
  ref = np.asarray(physics.heading_wrench_to_world(jnp.asarray(q), jnp.asarray(w)))
  np.testing.assert_allclose(got, ref, atol=1e-5)
  # A yaw of 90 degrees turns a heading-frame x force into world +y.
  yaw90 = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
  np.testing.assert_allclose(
      physics.heading_wrench_to_world_np(yaw90, np.r_[1.0, 0, 0, 0, 0, 0]),
      [0, 1, 0, 0, 0, 0], atol=1e-12)


def test_diverged_flags_nan_and_blowup():
  qpos = jnp.zeros((3, 76)).at[1, 5].set(jnp.nan)
  qvel = jnp.zeros((3, 75)).at[2, 0].set(1e6)
  np.testing.assert_array_equal(physics.diverged(qpos, qvel), [False, True, True])


def test_diverged_np_is_the_envs_rule():
  """The host twin the C MuJoCo loops use flags exactly the states the MJX
  envs' `diverged` flags: NaN or inf anywhere, or a velocity above the bound
  (not at it), batched or for one state."""
  b = physics.MAX_ABS_QVEL
  qpos = np.zeros((6, 76))
  qvel = np.zeros((6, 75))
  qpos[1, 5] = np.nan
  qvel[2, 0] = np.inf
  qvel[3, 74] = -1.001 * b
  qvel[4, 10] = b  # at the bound: sound
  qpos[5, 0] = 1e9  # a far position is not a divergence
  want = [False, True, True, True, False, False]
  np.testing.assert_array_equal(physics.diverged_np(qpos, qvel), want)
  np.testing.assert_array_equal(
      physics.diverged(jnp.asarray(qpos), jnp.asarray(qvel)), want)
  assert [physics.diverged_np(p, v) for p, v in zip(qpos, qvel)] == want
  assert isinstance(physics.diverged_np(qpos[0], qvel[0]), bool)
