"""Every JSON config under experiments/ loads with the loader of the command
that reads it, so a renamed or removed field cannot leave a shipped config
that fails only when a user (or a GPU call) runs it."""

import glob
import json
import os

import pytest

EXPERIMENTS = os.path.join(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__))), "experiments")


def _load(path: str):
  # pylint: disable=import-outside-toplevel
  from egokin import config_json
  from egokin.commands.sweep import _load_toy  # `egokin sweep --env toy`
  from egokin.features import train as features
  from egokin.train import egopose, kinpoly_dyna, kinpoly_sl, posereg, sweep
  from egokin.train import uhc
  loaders = (("uhc_", uhc.load_run_config),
             ("egopose_", egopose.load_run_config),
             ("kinpoly_sl_", kinpoly_sl.load_config),
             ("kinpoly_dyna_", lambda p: config_json.load_json(
                 kinpoly_dyna.DynaTrainConfig, p)),
             ("features_", features.load_config),
             ("posereg_", posereg.load_config),
             ("sweep_grid_", sweep.load_grid),
             ("sweep_toy", lambda p: _load_toy(p, [])[1]))
  name = os.path.basename(path)
  for prefix, load in loaders:
    if name.startswith(prefix):
      return load(path)
  raise AssertionError(f"{name}: no loader known for this config; add its "
                       f"prefix to tests/test_experiment_configs.py")


CONFIGS = sorted(glob.glob(os.path.join(EXPERIMENTS, "*.json")))


def test_there_are_configs():
  assert len(CONFIGS) >= 20


@pytest.mark.parametrize("path", CONFIGS, ids=os.path.basename)
def test_config_loads(path):
  cfg = _load(path)
  with open(path, encoding="utf-8") as f:
    raw = json.load(f)
  assert raw and cfg is not None
  # A config's own training length survives the loader (not a default).
  ppo = getattr(cfg, "ppo", cfg)
  for section, loaded in ((raw, cfg), (raw.get("ppo", {}), ppo)):
    for key in ("total_iterations", "steps"):
      if key in section:
        assert getattr(loaded, key) == section[key], (path, key)
