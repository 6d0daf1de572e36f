"""`egokin train uhc` on the CPU smoke config: it trains, logs, checkpoints,
warm-starts."""

import json
import pathlib

import jax
import numpy as np
import pytest

from egokin.cli import main
from egokin.train import uhc

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMOKE = str(ROOT / "experiments" / "uhc_cpu_smoke.json")


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
  out = tmp_path_factory.mktemp("uhc") / "run"
  assert main(["train", "uhc", "--config", SMOKE, "--set",
               "ppo.total_iterations=1", "--out", str(out)]) == 0
  return out


@pytest.mark.timeout(900)
def test_train_uhc_smoke(trained_run):
  out = trained_run
  assert (out / "ckpt_1").is_dir()
  run = json.loads((out / "run.json").read_text())
  assert run["ppo"]["total_iterations"] == 1 and run["env"]["objects"] == []
  rows = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
  m = rows[-1]
  for term in ("joint_rotation", "end_effectors", "center_of_mass"):
    v = next(v for k, v in m.items() if k.endswith(f"reward/{term}"))
    assert 0.0 < v <= 1.0, (term, v)
  assert np.isfinite([v for k, v in m.items() if k.startswith("loss")
                      or k.startswith("ppo/")]).all()
  # A fresh run refuses a directory that already has checkpoints.
  assert main(["train", "uhc", "--config", SMOKE, "--out", str(out)]) == 2


def _smoke_env(cfg):
  """The training env `uhc.run` builds for `cfg`."""
  lib = uhc.load_motions(cfg.motions)
  idx = lib.indices("train")
  return uhc.make_train_env(cfg, lib.subset(idx if idx.size
                                            else list(range(lib.num_clips))))


def _first_state(calls):
  """A stand-in train step that records the states it gets: the loop runs
  without compiling PPO."""
  def step(ts):
    calls.append(ts)
    return ts.replace(iteration=ts.iteration + 1), {}
  return step


@pytest.mark.timeout(900)
def test_init_copies_params_and_normaliser_into_a_fresh_run(
    trained_run, tmp_path, capsys):
  from egokin.train.checkpoint import Checkpointer
  from egokin.train.loop import train
  from egokin.train.ppo import make_optimizer
  src = Checkpointer(str(trained_run), None, read_only=True)
  saved, _ = src.restore_raw(1)
  saved_shapes = src.saved_shapes(1)
  src.close()
  # Wider motions (3 clips, another seed) and another seed: the sampler and
  # env states differ from the checkpoint's; only params / normaliser move.
  cfg = uhc.load_run_config(SMOKE, ["motions.n=3", "motions.seed=1",
                                    "ppo.seed=7", "ppo.total_iterations=1"])
  env = _smoke_env(cfg)
  assert (int(env.num_starts),) != saved_shapes["sampler/score"]
  calls, out = [], tmp_path / "init"
  train(env, cfg.ppo, str(out), init=str(trained_run),
        progress_fn=lambda i, m: None, train_step=_first_state(calls))
  ts = calls[0]
  assert int(ts.iteration) == 0
  jax.tree.map(np.testing.assert_array_equal, ts.params, saved["params"])
  assert float(saved["normaliser"]["count"]) > 0  # the source has data
  for k in ("count", "mean", "m2"):
    np.testing.assert_array_equal(getattr(ts.normaliser, k),
                                  saved["normaliser"][k])
  # The optimiser starts over: Adam's count and moments are zero (the
  # source's are not after an iteration).
  jax.tree.map(np.testing.assert_array_equal, ts.opt_state,
               make_optimizer(cfg.ppo).init(ts.params))
  assert all(not np.any(x) for x in jax.tree.leaves(ts.opt_state))
  assert any(np.any(x) for x in jax.tree.leaves(saved["opt_state"]))
  assert not np.array_equal(ts.key, saved["key"])
  assert not np.any(ts.episode_length) and not np.any(ts.sampler.count)
  info = json.loads((out / "init.json").read_text())
  assert info["source"] == str(trained_run) and info["step"] == 1
  assert capsys.readouterr().out.count(f"{trained_run} (ckpt_1)") == 1
  # An init on a directory that already has checkpoints is refused.
  with pytest.raises(FileExistsError, match="already holds checkpoints"):
    train(env, cfg.ppo, str(out), init=str(trained_run),
          progress_fn=lambda i, m: None, train_step=_first_state([]))


@pytest.mark.timeout(900)
def test_init_from_a_shipped_controller(trained_run, tmp_path, capsys):
  """`--init` on an `egokin export uhc` directory: its policy weights and
  normaliser, the value network as a fresh run of this seed has it."""
  from egokin.policies import uhc as uhc_lib
  from egokin.train.loop import train
  from egokin.train.ppo import make_optimizer, make_train_state
  shipped = tmp_path / "shipped"
  uhc_lib.save_uhc(str(shipped), uhc_lib.from_run(str(trained_run)))
  exported = uhc_lib.load_uhc(str(shipped))
  cfg = uhc.load_run_config(SMOKE, ["ppo.seed=7", "ppo.total_iterations=1"])
  env = _smoke_env(cfg)
  fresh = make_train_state(jax.random.PRNGKey(cfg.ppo.seed), env, cfg.ppo)
  calls, out = [], tmp_path / "init"
  train(env, cfg.ppo, str(out), init=str(shipped),
        progress_fn=lambda i, m: None, train_step=_first_state(calls))
  ts = calls[0]
  jax.tree.map(np.testing.assert_array_equal, ts.params["policy"],
               exported.params)
  jax.tree.map(np.testing.assert_array_equal, ts.params["value"],
               fresh.params["value"])
  assert float(exported.normaliser.count) > 0
  for k in ("count", "mean", "m2"):
    np.testing.assert_array_equal(getattr(ts.normaliser, k),
                                  getattr(exported.normaliser, k))
  jax.tree.map(np.testing.assert_array_equal, ts.opt_state,
               make_optimizer(cfg.ppo).init(ts.params))
  info = json.loads((out / "init.json").read_text())
  assert info == {"source": str(shipped), "step": 1,
                  "fields": ["params/policy", "normaliser"]}
  assert "value network fresh" in capsys.readouterr().out
  # Other network sizes: the error names the file and both shapes.
  small = uhc.load_run_config(SMOKE, ["ppo.policy_hidden_sizes=32,32"])
  with pytest.raises(ValueError) as e:
    uhc.run(small, str(tmp_path / "small"), init=str(shipped))
  assert str(shipped / "uhc.npz") in str(e.value)
  assert "params/policy" in str(e.value) and "[32, 32]" in str(e.value)


@pytest.mark.timeout(900)
def test_init_with_other_network_sizes_names_the_parameter(trained_run,
                                                            tmp_path):
  cfg = uhc.load_run_config(SMOKE, ["ppo.policy_hidden_sizes=32,32"])
  with pytest.raises(ValueError) as e:
    uhc.run(cfg, str(tmp_path / "run"), init=str(trained_run))
  msg = str(e.value)
  assert str(trained_run) in msg and "ckpt_1" in msg
  assert "params/policy/params/hidden_0/kernel is (" in msg
  assert "params/policy/params/hidden_0/bias is (64,) in the checkpoint, " \
         "(32,) in this run" in msg
  assert "params/value" not in msg  # the value net still fits
  assert not (tmp_path / "run" / "init.json").exists()


def test_init_and_resume_together_are_refused(tmp_path, capsys):
  with pytest.raises(SystemExit) as e:
    main(["train", "uhc", "--config", SMOKE, "--out", str(tmp_path / "a"),
          "--resume", str(tmp_path / "b"), "--init", str(tmp_path / "c")])
  assert e.value.code == 2
  assert "not allowed with argument" in capsys.readouterr().err
  with pytest.raises(ValueError, match="pass one"):
    uhc.run(uhc.load_run_config(SMOKE), str(tmp_path / "a"), resume=True,
            init=str(tmp_path / "c"))
  assert not (tmp_path / "a").exists()


@pytest.mark.parametrize("sets,match", [
    (["ppo.num_envz=3"], "num_envz"),
    (["env.fall_dist=0.3"], "unknown env setting"),
    (["num_envs=3"], "section.key=value"),
    (["gpu.x=1"], "unknown section"),
    (["env.backend=warp"], "env.backend"),
    (["env.backend=mujoco", "env.grouped=true"], "needs no grouping"),
])
def test_bad_overrides(sets, match):
  with pytest.raises(ValueError, match=match):
    uhc.load_run_config(SMOKE, sets)


def test_backend_setting_reaches_the_env_config():
  cfg = uhc.load_run_config(SMOKE, ["env.backend=mujoco"])
  assert uhc.make_env_config(cfg.env).backend == "mujoco"
  assert uhc.make_env_config(uhc.load_run_config(SMOKE).env).backend == "mjx"


def test_a_run_whose_clips_need_absent_objects_is_refused():
  import types
  lib = types.SimpleNamespace(obj_class=np.array([-1, 0, 3, 0]),
                              names=("walk-0", "sit-1", "step-2", "sit-3"))
  uhc.check_objects(lib, ("chair", "platform"))
  uhc.check_objects(lib, ("platform", "chair", "box"))
  with pytest.raises(ValueError, match=r"'env.objects' is \['chair'\], but "
                     r"clips need \['platform'\] \(e.g. 'step-2'\)"):
    uhc.check_objects(lib, ("chair",))
  with pytest.raises(ValueError, match=r"need \['chair', 'platform'\] "
                     r"\(e.g. 'sit-1'\)"):
    uhc.check_objects(lib, ())
  cfg = uhc.load_run_config(SMOKE, ['motions.kinds=["walk","sit"]'])
  with pytest.raises(ValueError, match="clips need \\['chair'\\]"):
    _smoke_env(cfg)


def test_missing_config_file(tmp_path):
  with pytest.raises(FileNotFoundError, match="run config not found"):
    uhc.load_run_config(str(tmp_path / "nope.json"))


@pytest.mark.timeout(900)
def test_eval_uhc_mujoco_backend(trained_run, tmp_path, monkeypatch):
  from egokin.train import uhc_eval
  made = []  # the jitted host functions are made once per evaluation
  host_fns = uhc_eval._host_fns  # pylint: disable=protected-access
  monkeypatch.setattr(uhc_eval, "_host_fns",
                      lambda env: made.append(1) or host_fns(env))
  out = tmp_path / "eval.json"
  assert main(["eval", "uhc", "--checkpoint", str(trained_run), "--split",
               "train", "--backend", "mujoco", "--json", str(out)]) == 0
  r = json.loads(out.read_text())
  assert r["iteration"] == 1 and r["backend"] == "mujoco"
  s = r["summary"]["all"]
  assert s["clips"] == len(r["clips"]) >= 1
  assert 0.0 <= s["success_rate"] <= 1.0
  for clip in r["clips"]:
    assert clip["mpjpe"] > 0 and np.isfinite(clip["mpjpe"])
    assert clip["global_mpjpe"] >= 0.5 * clip["mpjpe"]
  assert main(["eval", "uhc", "--checkpoint", str(tmp_path)]) == 2
  # Other motions than the run's (its sampler state has the run library's
  # shapes): only the networks and the normaliser are restored.
  other = tmp_path / "other"
  assert main(["synth", "motions", "--n", "3", "--seed", "9", "--kinds",
               "walk,step", "--min-seconds", "1", "--max-seconds", "1",
               "--test-fraction", "1", "--out", str(other)]) == 0
  out2 = tmp_path / "eval_other.json"
  assert main(["eval", "uhc", "--checkpoint", str(trained_run), "--backend",
               "mujoco", "--motions", str(other / "motions.npz"),
               "--json", str(out2)]) == 0
  r2 = json.loads(out2.read_text())
  assert r2["iteration"] == 1 and r2["summary"]["all"]["clips"] == 3
  # The run has no objects; its step clips are judged with their platform.
  assert r["objects"] == [] and r2["objects"] == ["platform"]
  assert r2["summary"]["step"]["clips"] == 1
  assert len(made) == 2  # two evaluations, not one per clip


def test_export_uhc_records_its_evaluation(trained_run, tmp_path, capsys):
  from egokin.policies import uhc as uhc_lib
  ev = tmp_path / "eval.json"
  summary = {"all": {"clips": 2, "success_rate": 0.5, "mpjpe": 80.0}}
  ev.write_text(json.dumps({"iteration": 1, "backend": "mujoco",
                            "split": "test", "summary": summary}))
  out = tmp_path / "asset"
  assert main(["export", "uhc", "--run", str(trained_run), "--out", str(out),
               "--eval", str(ev)]) == 0
  meta = json.loads((out / "uhc.json").read_text())
  assert meta["eval"]["summary"] == summary and meta["eval"]["iteration"] == 1
  shipped = uhc_lib.load_uhc(str(out))
  assert shipped.hidden_sizes == (64, 64)
  # The exported weights and normaliser are the checkpoint's (read here
  # through the whole-TrainState restore, export reads only those fields).
  from egokin.train import uhc_eval
  ts, _ = uhc_eval.restore_run(str(trained_run))
  jax.tree.map(np.testing.assert_array_equal,
               jax.tree.map(np.asarray, shipped.params),
               jax.tree.map(np.asarray, ts.params["policy"]))
  np.testing.assert_array_equal(shipped.normaliser.mean, ts.normaliser.mean)
  # An evaluation of another checkpoint than the one exported is refused.
  ev.write_text(json.dumps({"iteration": 7, "summary": summary}))
  assert main(["export", "uhc", "--run", str(trained_run), "--out",
               str(tmp_path / "asset2"), "--eval", str(ev)]) == 2
  assert "key 'iteration' is 7" in capsys.readouterr().err
  assert not (tmp_path / "asset2").exists()


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_eval_backends_agree_over_parity_horizon(trained_run):
  from egokin.train import uhc_eval
  policy = uhc_eval.load_policy(str(trained_run), split="train")
  q_mjx, _, _ = uhc_eval._rollout_mjx(policy, 10)
  q_c, _, _ = uhc_eval._rollout_mujoco(policy, 0, 10)
  a, b = q_mjx[0], q_c
  b[:, 3:7] *= np.sign(np.sum(a[:, 3:7] * b[:, 3:7], -1, keepdims=True))
  assert np.abs(a - b).max() <= 5e-3


def test_synthesized_motions_are_cached_under_egokin_cache(tmp_path,
                                                            monkeypatch):
  from egokin.train.uhc import load_motions
  spec = {"synth": {"n": 2, "seed": 5, "kinds": ["walk"], "min_seconds": 1,
                    "max_seconds": 1}}
  monkeypatch.setenv("EGOKIN_CACHE", str(tmp_path))
  first = load_motions(spec)
  files = list(tmp_path.glob("synth-*.npz"))
  assert len(files) == 1
  second = load_motions(spec)  # read back from the cache
  np.testing.assert_array_equal(first.qpos, second.qpos)
  assert first.names == second.names and first.split == second.split
  load_motions({"synth": dict(spec["synth"], seed=6)})
  assert len(list(tmp_path.glob("synth-*.npz"))) == 2
