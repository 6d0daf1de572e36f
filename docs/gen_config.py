"""Writes docs/CONFIG.md from the config dataclasses themselves.

    python docs/gen_config.py           # rewrite docs/CONFIG.md
    python docs/gen_config.py --check   # exit 1 if it is out of date

Each table lists a dataclass's fields with their type, default and meaning
(the field's trailing `# comment`, else its line under "Attributes:" in the
class docstring). `tests/test_config_doc.py` checks that the tables in
docs/CONFIG.md match the code. A config whose module is not in the checkout
keeps a placeholder; add new configs to `CONFIGS`.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import inspect
import os
import re
import sys
import typing

DOC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "CONFIG.md")

# (module, class, where it is set). Order = order in the document.
CONFIGS = (
    ("egokin.model.scene", "PhysicsOptions",
     "Simulator settings of every scene (`build_scene(options=...)`); "
     "`ImitationConfig.physics`, `DynaConfig.physics`."),
    ("egokin.envs.rewards", "RewardConfig",
     "UHC reward terms, (weight, scale) each; `ImitationConfig.reward`."),
    ("egokin.envs.imitation", "ImitationConfig",
     "The UHC env; its scalar fields, `objects` and `physics` (an object of "
     "PhysicsOptions fields) are the `env` section of `egokin train uhc` run "
     "configs (`--set env.fall_distance=0.4`, `--set "
     "env.physics.mjx_impl=warp`)."),
    ("egokin.train.config", "PPOConfig",
     "PPO of the UHC: the `ppo` section of `egokin train uhc` run configs "
     "(`--set ppo.num_envs=16`); also `egokin sweep`, `egokin bench uhc`."),
    ("egokin.dataset", "DatasetConfig",
     "`egokin synth dataset` (its flags), `build_dataset(config=...)`."),
    ("egokin.observe.flow", "FlowConfig",
     "Optical flow; set from `DatasetConfig` (flow_method, flow_preset)."),
    ("egokin.observe.camera", "CameraErrorConfig",
     "The VIO error model of camera tracks; named presets in "
     "`CAMERA_ERROR_PRESETS` (`DatasetConfig.camera_noise`)."),
    ("egokin.observe.objects", "ObjectNoiseConfig",
     "The detector error model of object poses; named presets in "
     "`OBJECT_NOISE_PRESETS` (`DatasetConfig.object_noise`)."),
    ("egokin.observe.render", "RoomConfig",
     "Geometry of the rendered rooms (`build_take_scene(room=...)`)."),
    ("egokin.features.train", "FeatureConfig",
     "`egokin train features --config FILE --set key=value`."),
    ("egokin.policies.kinematic", "KinPolicyConfig",
     "The kinematic policy's model; `KinSLConfig.policy` "
     "(`--set policy.step_gru=256`)."),
    ("egokin.train.kinpoly_sl", "KinSLConfig",
     "`egokin train kinpoly --stage sl --config FILE --set key=value`."),
    ("egokin.envs.dyna", "DynaRewardConfig",
     "Eq. 3 reward terms of dynamics-regulated training, (weight, scale)."),
    ("egokin.envs.dyna", "DynaConfig",
     "The dynamics-regulated training env."),
    ("egokin.train.kinpoly_dyna", "DynaTrainConfig",
     "Dynamics-regulated training (Alg. 2)."),
    ("egokin.train.posereg", "PoseRegConfig",
     "`egokin train posereg --config FILE --set key=value`."),
    ("egokin.train.egopose", "EgoPoseData",
     "The `data` section of `egokin train egopose` run configs."),
    ("egokin.envs.egopose", "EgoPoseRewardConfig",
     "EgoPose's reward terms, (weight, scale); `EgoPoseConfig.reward`."),
    ("egokin.envs.egopose", "EgoPoseConfig",
     "The EgoPose env: the `env` section of `egokin train egopose` run "
     "configs (`--set env.fall_distance=0.4`)."),
    ("egokin.policies.egopose", "FailSafeConfig",
     "EgoPose's test-time fail-safe: the `failsafe` section of its run "
     "configs."),
    ("egokin.splits", "SplitConfig",
     "One dataset of `egokin synth splits` (`MOCAP`, `REAL` in "
     "egokin/splits.py)."),
    ("egokin.evaluation", "EvalConfig",
     "`evaluate_take(config=...)`: the evaluation's own settings (the "
     "metrics' constants are in `egokin.metrics`)."),
    ("egokin.report.runner", "ReportConfig",
     "`egokin report` (its flags), `run_report(config=...)`."),
)

HEADER = """\
# Configuration reference

Every stage is configured by one frozen dataclass; a run saves its config as
JSON next to its checkpoints (`config.json`, `run.json`), and a resumed run
reads it back. The tables below are generated from the code by
`python docs/gen_config.py` (a test checks they match); the defaults follow
the paper and the authors' code (shared/reference/FACTS.md) unless a field
says otherwise.

## Setting values

* **JSON file** (`--config FILE`): a JSON object with any subset of the
  fields; missing fields keep their defaults, unknown fields are refused
  with the list of known ones. Nested configs are nested objects
  (`{"policy": {"step_gru": 256}}`). `egokin train uhc` run configs have
  three sections, `motions` (a library path or `synth` arguments), `env`
  (`ImitationConfig`) and `ppo` (`PPOConfig`), see
  `experiments/uhc_*.json`.
* **`--set key=value`** (repeatable), applied after the file and
  type-checked against the field: `int` refuses fractions, `bool` takes
  true/false/1/0/yes/no, tuples take `1024,512` or `[1024, 512]`,
  `X | None` takes `none` / `null`. Nested fields use dots:
  `--set policy.step_gru=256`; UHC run configs name the section:
  `--set ppo.num_envs=16 --set env.fall_distance=0.4 --set motions.n=20`.
  An unknown key is an error that suggests the closest names.
* **Python**: `dataclasses.replace(cfg, field=value)`, or
  `egokin.config_json.replace_from_strings(cfg, ["a=1", "b.c=2"])` and
  `from_dict(Config, d)` for any config.

Where a command has flags instead of `--set` (`egokin synth dataset`,
`egokin report`), the flags are the fields of its config.
"""


def _type_name(tp) -> str:
  if isinstance(tp, str):
    return tp
  if isinstance(tp, type) and typing.get_origin(tp) is None:
    return tp.__name__
  text = str(tp).replace("typing.", "")
  return re.sub(r"<class '([\w.]+)'>", lambda m: m.group(1).split(".")[-1],
                text).replace("NoneType", "None")


def _default(f: dataclasses.Field) -> str:
  if f.default is not dataclasses.MISSING:
    value = f.default
  elif f.default_factory is not dataclasses.MISSING:  # type: ignore[misc]
    value = f.default_factory()  # type: ignore[misc]
  else:
    return "(required)"
  if dataclasses.is_dataclass(value):
    same = value == type(value)()
    return f"`{type(value).__name__}()`" + ("" if same else f" = `{value!r}`")
  return f"`{value!r}`"


def _docstring_attributes(cls) -> dict[str, str]:
  doc = inspect.getdoc(cls) or ""
  out, current = {}, None
  in_attrs = False
  for line in doc.splitlines():
    if line.strip() == "Attributes:":
      in_attrs = True
      continue
    if not in_attrs:
      continue
    m = re.match(r"^\s{2}(\w+): (.*)$", line)
    if m:
      current = m.group(1)
      out[current] = m.group(2).strip()
    elif current and line.startswith("    ") and line.strip():
      out[current] += " " + line.strip()
    elif not line.strip():
      current = None
  return out


def _comments(cls) -> tuple[dict[str, str], dict[str, str]]:
  """(trailing `# comment` of each field, the standalone comment lines just
  above a field: a group heading) from the class body."""
  try:
    src = inspect.getsource(cls)
  except (OSError, TypeError):
    return {}, {}
  names = {f.name for f in dataclasses.fields(cls)}
  trailing, groups, pending = {}, {}, []
  for line in src.splitlines()[1:]:
    text = line.strip()
    if text.startswith("#"):
      pending.append(text.lstrip("# ").strip())
      continue
    m = re.match(r"^\s+(\w+)\s*:", line)
    if m and m.group(1) in names:
      if pending:
        groups[m.group(1)] = " ".join(pending)
      c = re.search(r"#\s*(.*)$", line)
      if c:
        trailing.setdefault(m.group(1), c.group(1).strip())
    if text:
      pending = []
  return trailing, groups


def _cell(text: str) -> str:
  return text.replace("|", "\\|").replace("\n", " ")


def table(cls) -> str:
  """The markdown block of one config class (markers included)."""
  try:
    hints = typing.get_type_hints(cls)
  except Exception:  # noqa: BLE001 - fall back to the annotations' text
    hints = {}
  doc = _docstring_attributes(cls)
  comments, groups = _comments(cls)
  rows = ["| field | type | default | meaning |", "|---|---|---|---|"]
  for f in dataclasses.fields(cls):
    if f.name in groups:
      rows.append(f"| _{_cell(groups[f.name])}_ | | | |")
    meaning = comments.get(f.name) or doc.get(f.name, "")
    kind = _cell(_type_name(hints.get(f.name, f.type)))
    rows.append(f"| `{f.name}` | `{kind}` | {_cell(_default(f))} | "
                f"{_cell(meaning)} |")
  name = cls.__name__
  return (f"<!-- BEGIN {name} -->\n" + "\n".join(rows)
          + f"\n<!-- END {name} -->")


def load(module: str, name: str):
  """The class, or None when its module is not in the checkout."""
  try:
    return getattr(importlib.import_module(module), name)
  except ModuleNotFoundError as e:
    if module == e.name or module.startswith(f"{e.name}."):
      return None
    raise


def sections(existing: str = "") -> str:
  """The whole document; configs whose module is missing keep the block of
  `existing` (or a placeholder)."""
  out = [HEADER]
  for module, name, where in CONFIGS:
    cls = load(module, name)
    out.append(f"## `{name}` (`{module}`)\n\n{where}\n")
    if cls is not None:
      summary = (cls.__doc__ or "").strip().split("\n\n")[0].strip()
      if summary and not summary.startswith(f"{name}("):  # not the auto one
        out.append(summary.replace("\n", " ") + "\n")
      out.append(table(cls) + "\n")
    else:
      m = re.search(rf"<!-- BEGIN {name} -->.*?<!-- END {name} -->",
                    existing, re.S)
      out.append((m.group(0) if m else
                  f"<!-- BEGIN {name} -->\n_{module} is not in this "
                  f"checkout._\n<!-- END {name} -->") + "\n")
  return "\n".join(out)


def main(argv=None) -> int:
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--check", action="store_true",
                 help="exit 1 if docs/CONFIG.md is out of date")
  args = p.parse_args(argv)
  old = open(DOC, encoding="utf-8").read() if os.path.isfile(DOC) else ""
  new = sections(old)
  if args.check:
    if new != old:
      print(f"{DOC} is out of date: run python docs/gen_config.py",
            file=sys.stderr)
      return 1
    return 0
  from egokin.io import atomic_write_text  # pylint: disable=C0415
  atomic_write_text(DOC, new)
  print(f"wrote {DOC}")
  return 0


if __name__ == "__main__":
  raise SystemExit(main())
