"""A UHC training run: motion source + env settings + PPO settings, from JSON.

A run config is one JSON object with three sections, saved next to the
checkpoints as `run.json`:

    {"motions": {"path": "lib.npz"}             # or {"synth": {...}}
     "env": {"objects": ["chair"], "fall_distance": 0.5, ...},
     "ppo": {"num_envs": 2048, ...}}

`motions.synth` takes the arguments of `egokin.motion.synthesize_library`
(n, seed, kinds, min_seconds, max_seconds). `env` takes the scalar fields of
`ImitationConfig`, `objects` and `grouped` (bool, default false: one MJX
model per object group, `egokin.envs.grouped.GroupedImitationEnv`, instead
of one model holding every object) and `backend` ("mjx", default, or
"mujoco": the physics on C MuJoCo, for CPU runs); `ppo` the fields of
`PPOConfig`. Overrides
`section.key=value` (e.g. `ppo.num_envs=16`, `env.fall_distance=0.4`) are
type-checked; unknown keys are refused.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

import numpy as np

from egokin import config_json, physics
from egokin.envs.grouped import GroupedImitationEnv
from egokin.envs.imitation import BACKENDS, ImitationConfig, ImitationEnv
from egokin.io import atomic_write_json
from egokin.model import objects as objs
from egokin.model.scene import PhysicsOptions
from egokin.motion import library as library_lib
from egokin.motion import synthesize_library
from egokin.train.config import PPOConfig

_ENV_SCALARS = {f.name: f.type for f in dataclasses.fields(ImitationConfig)
                if f.name not in ("physics", "reward", "objects")}


@dataclasses.dataclass(frozen=True)
class RunConfig:
  motions: dict
  env: dict
  ppo: PPOConfig

  def to_dict(self) -> dict:
    return {"motions": self.motions, "env": self.env, "ppo": self.ppo.to_dict()}


def _json_value(item: str, value: str):
  try:
    return json.loads(value)
  except json.JSONDecodeError:
    raise ValueError(f"--set {item!r}: expected a JSON value, e.g. "
                     'env.grouped=true or env.objects=["chair"]') from None


def load_run_config(path: str | None, overrides=()) -> RunConfig:
  """Reads a run config (or the defaults) and applies `section.key=value`."""
  raw = {}
  if path:
    try:
      with open(path) as f:
        raw = json.load(f)
    except FileNotFoundError:
      raise FileNotFoundError(f"{path}: run config not found") from None
    except json.JSONDecodeError as e:
      raise ValueError(f"{path}: not valid JSON ({e})") from None
  unknown = sorted(set(raw) - {"motions", "env", "ppo"})
  if unknown:
    raise ValueError(f"{path}: unknown sections {unknown}; expected motions, "
                     "env, ppo")
  motions = dict(raw.get("motions", {"synth": {"n": 10, "seed": 0}}))
  env = dict(raw.get("env", {}))
  ppo = PPOConfig.from_dict(raw.get("ppo", {}))
  ppo_sets = []
  for item in overrides:
    key, sep, value = item.partition("=")
    section, _, name = key.partition(".")
    if not sep or not name:
      raise ValueError(f"--set {item!r}: expected section.key=value, e.g. "
                       "ppo.num_envs=16")
    if section == "ppo":
      ppo_sets.append(f"{name}={value}")
    elif section == "env" and name.startswith("physics."):
      # env.physics.KEY=VALUE: a PhysicsOptions field (JSON, or a bare word)
      try:
        parsed = json.loads(value)
      except json.JSONDecodeError:
        parsed = value
      env["physics"] = {**env.get("physics", {}),
                        name.partition(".")[2]: parsed}
    elif section == "env":
      env[name] = _json_value(item, value) if name in ("objects",
                                                       "grouped") else value
    elif section == "motions":
      motions.setdefault("synth", {})[name] = json.loads(value)
    else:
      raise ValueError(f"--set {item!r}: unknown section {section!r}")
  ppo = ppo.replace_from_strings(ppo_sets)
  for name, value in env.items():
    if name not in _ENV_KEYS and name not in _ENV_SCALARS:
      raise ValueError(f"env.{name}: unknown env setting; expected one of "
                       f"{sorted(_ENV_SCALARS) + list(_ENV_KEYS)}")
  if "physics" in env:
    _physics_options(env["physics"], f"{path or 'run config'}: env.physics")
  if not isinstance(env.get("grouped", False), bool):
    raise TypeError(f"{path or 'run config'}: env.grouped must be true or "
                    f"false, got {env['grouped']!r}")
  backend = env.get("backend", "mjx")
  if backend not in BACKENDS:
    raise ValueError(f"{path or 'run config'}: env.backend is {backend!r}, "
                     f"expected one of {list(BACKENDS)}")
  if backend == "mujoco" and env.get("grouped", False):
    raise ValueError(f"{path or 'run config'}: env.grouped is an MJX "
                     "setting (fewer constraint rows per model); C MuJoCo "
                     "(env.backend \"mujoco\") needs no grouping")
  return RunConfig(motions=motions, env=env, ppo=ppo)


def is_grouped(env: dict) -> bool:
  """The run config's env.grouped switch (default false)."""
  return bool(env.get("grouped", False))


_ENV_KEYS = ("grouped", "objects", "physics")


def _physics_options(raw, where: str) -> PhysicsOptions:
  if not isinstance(raw, dict):
    raise TypeError(f"{where}: expected an object of PhysicsOptions fields "
                    f"(e.g. {{\"mjx_impl\": \"warp\"}}), got {raw!r}")
  options = config_json.from_dict(PhysicsOptions, raw, where)
  if options.mjx_impl not in physics.IMPLS:
    raise ValueError(f"{where}: mjx_impl {options.mjx_impl!r}, expected one "
                     f"of {list(physics.IMPLS)}")
  return options


def make_env_config(env: dict) -> ImitationConfig:
  kwargs = {}
  for name, value in env.items():
    if name == "grouped":
      continue
    if name == "physics":
      kwargs[name] = _physics_options(value, "env.physics")
    elif name == "objects":
      kwargs[name] = tuple(value)
    else:
      t = str(_ENV_SCALARS[name])
      tp = int if "int" in t else str if "str" in t else float
      kwargs[name] = tp(value)
  return ImitationConfig(**kwargs)


def load_motions(spec: dict):
  """The run's motion library: a saved one, or synthesized (deterministic).

  With the environment variable EGOKIN_CACHE set to a directory, synthesized
  libraries are kept there (`synth-<hash of the spec>.npz`), so evaluating
  or exporting a run does not synthesize its motions again.
  """
  if "path" in spec:
    return library_lib.load(spec["path"])
  if "synth" in spec:
    s = dict(spec["synth"])
    if "kinds" in s:
      s["kinds"] = tuple(s["kinds"])
    cache = os.environ.get("EGOKIN_CACHE")
    if not cache:
      return synthesize_library(**s)
    key = hashlib.sha1(json.dumps(spec["synth"], sort_keys=True).encode()
                       ).hexdigest()[:16]
    path = os.path.join(cache, f"synth-{key}.npz")
    if os.path.isfile(path):
      return library_lib.load(path)
    lib = synthesize_library(**s)
    os.makedirs(cache, exist_ok=True)
    library_lib.save(lib, path)
    return lib
  raise ValueError("motions: expected {'path': LIB.npz} or {'synth': {...}}")


def make_train_env(cfg: RunConfig, library):
  """The training env of a run over `library` (its train clips): an
  `ImitationEnv`, or with env.grouped a `GroupedImitationEnv` over
  ppo.num_envs envs."""
  env_cfg = make_env_config(cfg.env)
  check_objects(library, env_cfg.objects)
  if is_grouped(cfg.env):
    return GroupedImitationEnv(library, env_cfg, num_envs=cfg.ppo.num_envs)
  return ImitationEnv(library, env_cfg)


def check_objects(library, objects, key: str = "env.objects") -> None:
  """A run trains every clip with its object: the env drops an object its
  scene lacks without a word (a step clip on no platform), which is for
  humanoid-only benches, not for a controller's training.

  Raises:
    ValueError: naming the missing objects and a clip that needs them.
  """
  classes = np.asarray(library.obj_class)
  missing = [n for n in objs.names_of_classes(classes) if n not in objects]
  if missing:
    ids = [objs.OBJECTS[n].class_id for n in missing]
    clip = library.names[int(np.flatnonzero(np.isin(classes, ids))[0])]
    raise ValueError(
        f"run config: key {key!r} is {list(objects)}, but clips need "
        f"{missing} (e.g. {clip!r}); add them, or leave those kinds out of "
        "'motions'")


def run(cfg: RunConfig, out_dir: str, resume=None, init=None,
        split: str = "train"):
  """Builds the env on the train split and trains; see `egokin.train.loop`
  (`resume`, and `init`: a fresh run from another run's params and
  normaliser, e.g. a walking run's for a wider motion library)."""
  from egokin.train.loop import check_start, train
  check_start(resume, init)
  lib = load_motions(cfg.motions)
  idx = lib.indices(split)
  if idx.size == 0:  # tiny libraries may have no test clip; train on all
    idx = list(range(lib.num_clips))
  env = make_train_env(cfg, lib.subset(idx))
  os.makedirs(out_dir, exist_ok=True)
  atomic_write_json(os.path.join(out_dir, "run.json"), cfg.to_dict())
  return train(env, cfg.ppo, out_dir, resume=resume, init=init)
