"""`egokin train uhc` on the CPU smoke config: it trains, logs, checkpoints."""

import json
import pathlib

import numpy as np
import pytest

from egokin.cli import main
from egokin.train import uhc

ROOT = pathlib.Path(__file__).resolve().parents[1]
SMOKE = str(ROOT / "experiments" / "uhc_cpu_smoke.json")


@pytest.mark.timeout(900)
def test_train_uhc_smoke(tmp_path):
  out = tmp_path / "run"
  assert main(["train", "uhc", "--config", SMOKE, "--set",
               "ppo.total_iterations=1", "--out", str(out)]) == 0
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
])
def test_bad_overrides(sets, match):
  with pytest.raises(ValueError, match=match):
    uhc.load_run_config(SMOKE, sets)


def test_missing_config_file(tmp_path):
  with pytest.raises(FileNotFoundError, match="run config not found"):
    uhc.load_run_config(str(tmp_path / "nope.json"))
