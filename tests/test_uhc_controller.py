"""The frozen UHC as a controller: same action as in training, round trip."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from egokin import physics
from egokin.envs.imitation import ImitationConfig, ImitationEnv
from egokin.motion import synthesize_library
from egokin.policies import uhc as uhc_lib
from egokin.policies.networks import make_ppo_networks
from egokin.train.config import PPOConfig
from egokin.train.normalize import RunningStats, normalize


@pytest.fixture(scope="module")
def setup():
  lib = synthesize_library(2, seed=3, kinds=("walk", "crouch"),
                           min_seconds=2, max_seconds=2)
  env_cfg = ImitationConfig(objects=(), residual_force_scale=50.0,
                            residual_force_limit=30.0)
  env = ImitationEnv(lib, env_cfg)
  cfg = PPOConfig(policy_hidden_sizes=(16, 8), value_hidden_sizes=(8,))
  nets = make_ppo_networks(env.observation_size, env.action_size, cfg)
  params = nets.init(jax.random.PRNGKey(0))
  # Larger last layer than the init's, so actions are far from zero.
  params["policy"] = jax.tree.map(lambda x: 30.0 * x, params["policy"])
  k1, k2 = jax.random.split(jax.random.PRNGKey(1))
  stats = RunningStats(
      count=jnp.float32(100.0),
      mean=0.1 * jax.random.normal(k1, (env.observation_size,)),
      m2=100.0 * jnp.exp(jax.random.normal(k2, (env.observation_size,))))
  ts = type("TS", (), {"params": params, "normaliser": stats})
  uhc = uhc_lib.from_train_state(ts, cfg, env_cfg, info={"note": "test"})
  return lib, env, cfg, nets, params, stats, uhc


def _state(lib, clip, frame):
  q = lib.qpos[clip, frame] + 0.02 * jnp.sin(jnp.arange(76.0))
  q = q.at[3:7].set(lib.qpos[clip, frame, 3:7])
  return q, lib.qvel[clip, frame]


def test_action_equals_the_training_policy_on_the_env_observation(setup):
  lib, env, cfg, nets, params, stats, uhc = setup
  for clip, frame in ((0, 5), (1, 20)):
    q, v = _state(lib, clip, frame)
    obs = env._observe_state(q, v, jnp.int32(clip), jnp.int32(frame))
    want = nets.policy_mean(params, normalize(stats, obs, cfg.obs_clip))
    got = uhc_lib.uhc_action(uhc, q, v, lib.qpos[clip, frame + 1])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    assert float(jnp.max(jnp.abs(got))) > 0.05  # a non-trivial action
    ctrl_env, wrench_env = env._ctrl_and_wrench(got, jnp.int32(clip),
                                                jnp.int32(frame))
    ctrl, wrench = uhc_lib.uhc_controls(uhc, got, lib.qpos[clip, frame + 1])
    np.testing.assert_array_equal(ctrl, ctrl_env)
    np.testing.assert_array_equal(wrench, wrench_env)
    assert float(jnp.max(jnp.abs(wrench))) <= 30.0


def test_save_load_round_trip_and_vmap(setup, tmp_path):
  lib, _, _, _, _, _, uhc = setup
  uhc_lib.save_uhc(str(tmp_path), uhc, extra={"eval": {"success": 0.5}})
  meta = json.loads((tmp_path / "uhc.json").read_text())
  assert meta["hidden_sizes"] == [16, 8] and meta["info"] == {"note": "test"}
  assert meta["eval"] == {"success": 0.5}
  loaded = uhc_lib.load_uhc(str(tmp_path))
  assert loaded.residual_force_limit == 30.0
  qs, vs, ts = zip(*[(*_state(lib, 0, f), lib.qpos[0, f + 1])
                     for f in (3, 4, 5)])
  qs, vs, ts = jnp.stack(qs), jnp.stack(vs), jnp.stack(ts)
  batched = jax.vmap(uhc_lib.uhc_control, in_axes=(None, 0, 0, 0))
  c1, w1 = batched(uhc, qs, vs, ts)
  c2, w2 = batched(loaded, qs, vs, ts)
  np.testing.assert_array_equal(c1, c2)
  np.testing.assert_array_equal(w1, w2)
  assert c1.shape == (3, 69) and w1.shape == (3, 6)


def test_load_errors_name_the_file_and_key(setup, tmp_path):
  _, _, _, _, _, _, uhc = setup
  with pytest.raises(FileNotFoundError, match="uhc.json"):
    uhc_lib.load_uhc(str(tmp_path))
  uhc_lib.save_uhc(str(tmp_path), uhc)
  meta_path = tmp_path / "uhc.json"
  meta = json.loads(meta_path.read_text())
  meta_path.write_text(json.dumps(dict(meta, format="other")))
  with pytest.raises(ValueError, match="'format'"):
    uhc_lib.load_uhc(str(tmp_path))
  meta_path.write_text(json.dumps(dict(meta, hidden_sizes=[16, 9])))
  with pytest.raises(ValueError, match="do not match"):
    uhc_lib.load_uhc(str(tmp_path))
  meta_path.write_text(json.dumps(meta))
  with np.load(tmp_path / "uhc.npz") as z:
    arrays = {k: z[k] for k in z.files if k != "normaliser/m2"}
  np.savez(tmp_path / "uhc.npz", **arrays)
  with pytest.raises(KeyError, match="normaliser/m2"):
    uhc_lib.load_uhc(str(tmp_path))


def test_eval_reads_a_shipped_controller_dir(setup, tmp_path):
  """`egokin eval uhc --checkpoint DIR` on a save_uhc directory: the run's
  motions come from the provenance; the mujoco backend plays every clip."""
  from egokin.train import uhc as uhc_run
  from egokin.train import uhc_eval
  _, _, cfg, _, _, _, uhc = setup
  spec = {"synth": {"n": 2, "seed": 3, "kinds": ["walk", "crouch"],
                    "min_seconds": 1, "max_seconds": 1}}
  run = uhc_run.RunConfig(motions=spec, env={"objects": [],
                                             "residual_force_scale": 50.0,
                                             "residual_force_limit": 30.0},
                          ppo=cfg)
  shipped = uhc_lib.UHC(**{**uhc.__dict__, "info": (("provenance", json.dumps(
      {"run": run.to_dict(), "iteration": 12})),)})
  uhc_lib.save_uhc(str(tmp_path), shipped)
  policy = uhc_eval.load_policy(str(tmp_path), split="train")
  assert policy.iteration == 12
  assert policy.env.cfg.residual_force_limit == 30.0
  result = uhc_eval.evaluate(policy, "mujoco")
  clips = result["clips"]
  assert len(clips) == policy.env.library.num_clips
  assert all(c["frames"] >= 1 and np.isfinite(c["mpjpe"]) for c in clips)
  # --physics: the evaluation env's simulator settings; a bad key is named.
  warp = uhc_eval.load_policy(str(tmp_path), split="train",
                              physics_sets=["mjx_impl=warp"])
  assert warp.env.cfg.physics.mjx_impl == "warp"
  assert physics.impl_name(warp.env.mx) == "warp"
  assert result["physics"]["mjx_impl"] == "jax"
  with pytest.raises(ValueError, match="nope"):
    uhc_eval.load_policy(str(tmp_path), split="train",
                         physics_sets=["nope=1"])
  (tmp_path / "uhc.json").write_text(json.dumps(dict(
      json.loads((tmp_path / "uhc.json").read_text()), info={})))
  with pytest.raises(ValueError, match="provenance"):
    uhc_eval.load_policy(str(tmp_path), split="train")


def test_init_record_chains_the_warm_start(tmp_path):
  """A warm-started run's provenance names its init.json and the exported
  source controller's own provenance; a run from scratch has none."""
  from egokin.io import atomic_write_json
  from egokin.policies.uhc import init_record
  source = tmp_path / "uhc_prev"
  source.mkdir()
  prev = {"iteration": 71, "run_dir": "/runs/h100"}
  atomic_write_json(str(source / "uhc.json"),
                    {"format": "egokin-uhc-1",
                     "info": {"provenance": json.dumps(prev)}})
  run = tmp_path / "run"
  run.mkdir()
  init = {"source": str(source), "step": 71,
          "fields": ["params/policy", "normaliser"]}
  atomic_write_json(str(run / "init.json"), init)
  assert init_record(str(run)) == {**init, "source_provenance": prev}
  assert init_record(str(tmp_path)) is None
