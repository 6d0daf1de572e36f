"""MJX's Warp implementation (`PhysicsOptions.mjx_impl = "warp"`) on the CPU.

MuJoCo Warp runs on the CPU too (slower than on a GPU, but it compiles its
kernels in seconds), so its physics is checked here against C MuJoCo with
the same bound as the JAX implementation (tests/test_physics_parity.py),
and the env paths that differ for it (the shared contact buffer, `Data.where`
at resets, the batch-size guard) are checked against the JAX
implementation. Skipped where warp-lang is not installed.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

pytest.importorskip("warp")

from egokin import physics  # noqa: E402
from egokin.bench import parity  # noqa: E402
from egokin.bench import uhc as bench_uhc  # noqa: E402
from egokin.envs.imitation import ImitationConfig  # noqa: E402
from egokin.model import PhysicsOptions, build_scene  # noqa: E402
from egokin.train import uhc as uhc_run  # noqa: E402

WARP = PhysicsOptions(mjx_impl="warp", warp_max_envs=4)


@pytest.fixture(scope="module")
def warp_parity():
  return parity.measure(WARP, n_steps=10)


@pytest.mark.parametrize("scenario", parity.SCENARIOS)
def test_warp_matches_c_mujoco(warp_parity, scenario):
  err = warp_parity["qpos_error"][scenario]
  assert np.all(np.isfinite(err))
  assert err[0] < 1e-3, err
  assert err[9] <= 5e-3, err


def test_warp_graph_mode_reaches_the_model():
  import warp
  from mujoco import mjx
  scene_model = build_scene(()).model
  # "auto" keeps MJX's own choice (an explicit WARP does not run on a CPU).
  assert (physics.put_model(scene_model, impl="warp").opt._impl.graph_mode
          == mjx.put_model(scene_model, impl="warp").opt._impl.graph_mode)
  staged = physics.put_model(scene_model, impl="warp",
                             graph_mode="WARP_STAGED")
  assert staged.opt._impl.graph_mode == warp.JaxCallableGraphMode.WARP_STAGED
  with pytest.raises(ValueError, match="warp_graph_mode"):
    physics.put_model(scene_model, impl="warp", graph_mode="staged")
  # The env passes PhysicsOptions.warp_graph_mode on.
  cfg = ImitationConfig(objects=(), physics=dataclasses.replace(
      WARP, warp_graph_mode="NONE"))
  env = bench_uhc.make_env((), clips=1, kinds=("walk",), min_seconds=2,
                           max_seconds=2, config=cfg)
  assert env.mx.opt._impl.graph_mode == warp.JaxCallableGraphMode.NONE


def test_warp_graph_conditional_reaches_the_model():
  """PhysicsOptions.warp_graph_conditional=False turns MuJoCo Warp's
  solver while node into unrolled passes, in the model and through the env;
  the default keeps MuJoCo Warp's own choice."""
  from mujoco import mjx
  scene_model = build_scene(()).model
  assert (physics.put_model(scene_model, impl="warp")
          .opt._impl.graph_conditional
          == mjx.put_model(scene_model, impl="warp")
          .opt._impl.graph_conditional)
  assert not physics.put_model(scene_model, impl="warp",
                               graph_conditional=False
                               ).opt._impl.graph_conditional
  cfg = ImitationConfig(objects=(), physics=dataclasses.replace(
      WARP, warp_graph_conditional=False))
  env = bench_uhc.make_env((), clips=1, kinds=("walk",), min_seconds=2,
                           max_seconds=2, config=cfg)
  assert env.mx.opt._impl.graph_conditional is False


@pytest.fixture(scope="module")
def dense_parity():
  return parity.measure(dataclasses.replace(WARP, warp_dense_mass_max=80),
                        n_steps=10)


@pytest.mark.parametrize("scenario", parity.SCENARIOS)
def test_dense_mass_factor_matches_c_mujoco(dense_parity, warp_parity,
                                            scenario):
  """The humanoid's 75-dof mass matrix factored densely (tile Cholesky)
  instead of by sparse LDL: the same physics, within the parity bound and
  close to the sparse factor's own trajectory."""
  err = dense_parity["qpos_error"][scenario]
  assert np.all(np.isfinite(err)) and err[9] <= 5e-3, err
  i = parity.SCENARIOS.index(scenario)
  np.testing.assert_allclose(dense_parity["mjx_qpos"][i],
                             warp_parity["mjx_qpos"][i], atol=1e-3)


def test_warp_dense_mass_max_reaches_the_model_and_data():
  """PhysicsOptions.warp_dense_mass_max picks the humanoid's factor: sparse
  LDL at MuJoCo Warp's default (64 < 75 dofs), one dense 75 x 75 tile at
  80, in the model and in the data's factor buffer, through the env too."""
  scene_model = build_scene(()).model
  assert scene_model.nv == 75
  sparse = physics.put_model(scene_model, impl="warp")
  assert sparse._impl.qLD_block_total == 0
  assert [t.size for t in sparse._impl.M_tiles] == []
  cfg = ImitationConfig(objects=(), physics=dataclasses.replace(
      WARP, warp_dense_mass_max=80))
  env = bench_uhc.make_env((), clips=1, kinds=("walk",), min_seconds=2,
                           max_seconds=2, config=cfg)
  assert env.mx._impl.qLD_block_total == 75 * 75
  assert [t.size for t in env.mx._impl.M_tiles] == [75]
  assert env._data0._impl.qLD.shape[-1] == 75 * 75  # no LDL region
  assert physics.make_mjx_data(sparse, scene_model)._impl.qLD.shape[-1] \
      == scene_model.nC  # the LDL region only
  # MuJoCo Warp's own limit is left as it was.
  from mujoco.mjx.third_party.mujoco_warp._src import types as wtypes
  assert wtypes.M_BLOCK_DENSE_MAX == physics.WARP_DENSE_MASS_MAX == 64
  with pytest.raises(ValueError, match="warp_dense_mass_max"):
    physics.put_model(scene_model, impl="warp", dense_mass_max=-1)
  with pytest.raises(ValueError, match="mass-matrix layout"):
    physics.make_mjx_data(env.mx, build_scene(["box"]).model)


def test_warp_data_shares_one_contact_buffer():
  scene_model = build_scene(()).model
  mx = physics.put_model(scene_model, impl="warp")
  assert physics.impl_name(mx) == "warp"
  from mujoco.mjx.third_party.mujoco_warp._src.types import OverflowType
  flags = int(mx.opt._impl.warn_overflow)
  assert not flags & int(OverflowType.ITERATIONS | OverflowType.LS_ITERATIONS)
  assert flags & int(OverflowType.NARROWPHASE)  # contact overflows still warn
  sizes = physics.make_mjx_data(physics.put_model(scene_model))._impl
  d0 = physics.make_mjx_data(mx, scene_model, max_envs=3)
  per_env = sizes.contact.dist.shape[0]
  assert d0._impl.contact__dist.shape == (3 * per_env,)
  assert d0._impl.njmax == sizes.efc_J.shape[0]
  expected = {"contacts": per_env, "rows": sizes.efc_J.shape[0]}
  assert physics.jax_data_sizes(scene_model) == expected
  assert physics.jax_data_sizes(physics.put_model(scene_model)) == expected
  with pytest.raises(ValueError, match="compiled mujoco.MjModel"):
    physics.make_mjx_data(mx)
  with pytest.raises(ValueError, match="'warp' mjx.Model"):
    physics.jax_data_sizes(mx)
  with pytest.raises(ValueError, match="expected one of"):
    physics.put_model(scene_model, impl="cuda")


def test_check_batch_refuses_more_envs_than_the_buffer():
  physics.check_batch(WARP, 4)
  physics.check_batch(PhysicsOptions(), 10**6)  # JAX: nothing to size
  with pytest.raises(ValueError, match="warp_max_envs is 4"):
    physics.check_batch(WARP, 5)


@pytest.fixture(scope="module")
def envs():
  out = {}
  for impl in ("jax", "warp"):
    cfg = ImitationConfig(physics=dataclasses.replace(WARP, mjx_impl=impl))
    out[impl] = bench_uhc.make_env((), clips=2, config=cfg)
  return out


def test_warp_env_resets_like_jax(envs):
  """Both envs start the same episodes (the starts do not depend on the
  physics); a Warp step whose episode ends puts the fresh start into the
  data (`Data.where`, which keeps the shared contact buffer)."""
  keys = jax.random.split(jax.random.PRNGKey(0), 4)
  states = {k: jax.vmap(e.reset)(keys) for k, e in envs.items()}
  np.testing.assert_array_equal(states["jax"].data.qpos,
                                states["warp"].data.qpos)
  env, s = envs["warp"], states["warp"]
  # Force the end of every episode: the last frame of its clip.
  last = env.library.lengths[s.info["clip"]] - 2
  s = s.replace(info=dict(s.info, frame=last))
  out = jax.jit(jax.vmap(env.step))(s, jnp.zeros((4, env.action_size)))
  assert np.all(np.asarray(out.done) == 1.0)
  # The new episode's data is the fresh start's (the key chain of `step`).
  fresh = jax.vmap(env.reset)(jax.vmap(lambda k: jax.random.split(k)[1])(
      keys))
  np.testing.assert_allclose(out.data.qpos, fresh.data.qpos, atol=1e-6)
  assert out.data._impl.contact__dist.shape == (
      s.data._impl.contact__dist.shape)


def test_warp_env_step_tracks_c_mujoco():
  """The UHC env's policy steps on Warp against the same env on C MuJoCo
  (`backend="mujoco"`) from the same episode starts: within the parity
  bound (measured <= 1e-3 over 8 starts, docs/BENCHMARKS.md; MJX's JAX
  implementation is up to 9e-2 off from such starts)."""
  err = parity.env_step_error(WARP, envs=4, steps=2, clips=2)["qpos_error"]
  assert err.shape == (2, 4)
  assert np.all(np.isfinite(err)) and err.max() <= 5e-3, err


def test_run_config_sets_physics_options(tmp_path):
  cfg = uhc_run.load_run_config(
      None, ["env.physics.mjx_impl=warp", "env.physics.iterations=2",
             "env.objects=[]"])
  env_cfg = uhc_run.make_env_config(cfg.env)
  assert env_cfg.physics.mjx_impl == "warp"
  assert env_cfg.physics.iterations == 2
  assert env_cfg.physics.n_substeps == 15  # the rest stays at the defaults
  with pytest.raises(ValueError, match="unknown PhysicsOptions keys"):
    uhc_run.load_run_config(None, ["env.physics.substeps=3"])
  with pytest.raises(ValueError, match="mjx_impl 'cuda'"):
    uhc_run.load_run_config(None, ["env.physics.mjx_impl=cuda"])
