"""`egokin train uhc` on the CPU smoke config: it trains, logs, checkpoints."""

import json
import pathlib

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


def test_missing_config_file(tmp_path):
  with pytest.raises(FileNotFoundError, match="run config not found"):
    uhc.load_run_config(str(tmp_path / "nope.json"))


@pytest.mark.timeout(900)
def test_eval_uhc_mujoco_backend(trained_run, tmp_path):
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
