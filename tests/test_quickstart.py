"""examples/quickstart.py runs end to end and computes what it says."""

import importlib.util
import os

import pytest

EXAMPLE = os.path.join(os.path.dirname(os.path.dirname(__file__)), "examples",
                       "quickstart.py")


def test_quickstart(tmp_path, capsys):
  spec = importlib.util.spec_from_file_location("quickstart", EXAMPLE)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  # Estimation (step 6) compiles the full models; the demo tests cover it.
  out = module.main(str(tmp_path), estimate=False)
  assert out["clips"] == ("sit-0000", "walk-0001")
  m = out["metrics"]
  assert m["mpjpe"] > 10.0 and m["root_error"] > 0.0
  assert m["foot_skating"] > m["foot_skating_gt"]
  row = out["evaluation"]
  assert row["action"] == "sit" and row["frames"] == 120
  assert row["root_error"] == pytest.approx(0.0, abs=1e-6)  # root untouched
  if "frames" in out:
    assert os.path.isfile(out["frames"])
  assert "== 6. estimation" in capsys.readouterr().out


def test_lazy_names_resolve():
  import egokin
  assert "evaluate_take" in dir(egokin)
  assert egokin.evaluate_take.__module__ == "egokin.evaluation"
  assert egokin.train_uhc.__module__ == "egokin.train.uhc"
  with pytest.raises(AttributeError, match="no attribute 'nope'"):
    egokin.nope  # noqa: B018
  # Every listed name resolves to the attribute its module defines.
  for name, spec in egokin._LAZY.items():  # pylint: disable=protected-access
    module, _, attr = spec.partition(":")
    value = getattr(egokin, name)
    assert value is getattr(importlib.import_module(module), attr or name)
    assert callable(value), name
  assert egokin.load_kinpoly_policy.__name__ == "load_policy"
