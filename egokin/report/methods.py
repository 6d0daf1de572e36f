"""The method registry of `egokin report`: who predicts what from a take.

A method turns one take's inputs into a predicted motion:

    method = make_method("uhc-replay", checkpoint="runs/uhc")
    out = method.predict(inputs)
    # {"qpos": (T, 76), "obj_pose": (T, 7) | None, "fell": bool | None,
    #  "resets": int}

Registering one (owners of the kinematic policies and baselines do this):

    from egokin.report import methods

    def _factory(checkpoint: str | None) -> methods.Method:
      path = checkpoint or "assets/kinpoly"
      if not os.path.isdir(path):
        raise methods.MethodUnavailable(f"no checkpoint at {path}")
      model = load(path)
      return methods.Method("kinpoly-dyna", lambda inputs: model.run(inputs),
                            checkpoints=(path,), simulated=True)

    def register_methods(register):        # called by `load_plugins`
      register("kinpoly-dyna", _factory)

and add the module's name to `METHOD_MODULES` below (a module that does not
exist yet is skipped). A factory gets the checkpoint path the user gave
(`egokin report --checkpoint NAME=PATH`), or None for its default, and
raises `MethodUnavailable` (with the reason) when what it needs is missing:
the report then lists the method as skipped, saying why.

`predict` gets a `TakeInputs`. Estimators read only the observations of
`inputs.take` (`cam_pose`, `cam_vels`, `obj_pose`, `obj_head_relative_poses`,
`action_one_hot`), `inputs.features` and the files; the ground-truth keys
(`qpos`, `qvel`, `head_pose`, `obj_pose_gt`, `wbpos`, ...) are there for the
sanity rows (`ground-truth`, `uhc-replay`) only.

Built in:
  ground-truth  the ground-truth motion itself (all errors 0, S_inter of the
                data: a check of the evaluation).
  uhc-replay    the ground-truth motion as the target of the shipped UHC,
                simulated on C MuJoCo (`egokin.policies.uhc`; default
                checkpoint the report's `uhc`, else assets/uhc: a
                `save_uhc` folder or a `egokin train uhc` run directory).
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import zlib
from collections.abc import Callable, Hashable, Mapping
from typing import Any

import numpy as np

from egokin import evaluation
from egokin.model import smpl_constants as C

# Modules with a `register_methods(register)` function, imported when present.
METHOD_MODULES: tuple[str, ...] = (
    "egokin.train.kinpoly_methods",
    "egokin.baselines.methods",
)
TABLES = ("main", "ablation")


class MethodUnavailable(RuntimeError):
  """A method cannot run here (a checkpoint or module is missing)."""


@dataclasses.dataclass(frozen=True)
class TakeInputs:
  """What a method gets for one take (T frames at 30 fps).

  Attributes:
    name: the take's name.
    take: its arrays in the authors' layout (`egokin.dataset`), ground truth
      included (see the module docstring for what estimators may read).
    features: (T, 512) image features `of_features`, or None.
    video, camera, flow: the take's egocentric mp4, camera CSV and flow
      file, or None.
    split: "train" / "test".
    dataset: the dataset's directory.
    run: which run of a repeated evaluation (`ReportConfig.repeats`); a
      `repeatable` method starts run r > 0 from its own first state with
      every joint angle moved by `perturb` x N(0, 1) rad (`perturbed_start`).
    perturb: that perturbation's scale (run 0 is never perturbed).
  """

  name: str
  take: Mapping[str, Any]
  features: np.ndarray | None = None
  video: str | None = None
  camera: str | None = None
  flow: str | None = None
  split: str = "test"
  dataset: str = ""
  run: int = 0
  perturb: float = 0.0


def perturbed_start(qpos0: np.ndarray, inputs: TakeInputs) -> np.ndarray:
  """qpos0 (76,) for run `inputs.run`: unchanged for run 0, else its joint
  angles (qpos[7:]) plus `inputs.perturb` x N(0, 1), seeded by the take's
  name and the run (the same start every time); the root is kept."""
  q = np.array(qpos0, np.float64)
  if inputs.run == 0 or inputs.perturb == 0.0:
    return q
  seed = [inputs.run, zlib.crc32(inputs.name.encode())]
  q[7:] += inputs.perturb * np.random.default_rng(seed).standard_normal(
      q.shape[0] - 7)
  return q


@dataclasses.dataclass(frozen=True)
class Method:
  """A registered method, ready to predict.

  Attributes:
    name: as in the tables.
    predict: TakeInputs -> {"qpos": (T, 76), optional "obj_pose" (T, 7) |
      None, "fell": bool | None, "resets": int}.
    checkpoints: the files / folders its numbers come from (results.json).
    table: "main" (Table 1) or "ablation" (Table 2).
    simulated: physics-based, so S_inter is shown (the paper shows none for
      purely kinematic methods); the ground-truth row shows it as a check.
    description: one line for the report.
    repeatable: its predict honours `TakeInputs.run` / `perturb` (the closed
      loops, whose outcome is chaotic in the start: `ReportConfig.repeats`
      runs them again from perturbed starts).
    same_as: None, or a key shared by methods whose predictions are equal
      on every take (one policy, one UHC, one start: the shipped Alg. 2 run
      is both kinpoly-dyna and dyna-sl-only); a report runs the first of
      them and gives its rows to the rest.
  """

  name: str
  predict: Callable[[TakeInputs], Mapping[str, Any]]
  checkpoints: tuple[str, ...] = ()
  table: str = "main"
  simulated: bool = False
  description: str = ""
  repeatable: bool = False
  same_as: Hashable | None = None

  def __post_init__(self):
    if self.table not in TABLES:
      raise ValueError(f"method {self.name!r}: table must be one of "
                       f"{TABLES}, got {self.table!r}")


MethodFactory = Callable[..., Method]
_REGISTRY: dict[str, MethodFactory] = {}
_USES_UHC: set[str] = set()


def register_method(name: str, factory: MethodFactory, *,
                    replace: bool = False, uses_uhc: bool = False) -> None:
  """Registers `factory(checkpoint: str | None) -> Method` under `name`.

  uses_uhc: the method tracks its motion with the UHC, and its factory is
  called as `factory(checkpoint, uhc=DIR_or_None)` (None: the shipped
  assets/uhc), so that one report runs every simulated row with the same
  controller (`egokin report --uhc DIR`).

  Raises:
    ValueError: `name` is taken (unless `replace`).
  """
  if name in _REGISTRY and not replace:
    raise ValueError(f"method {name!r} is registered already")
  _REGISTRY[name] = factory
  if uses_uhc:
    _USES_UHC.add(name)
  else:
    _USES_UHC.discard(name)


@functools.lru_cache(maxsize=1)
def load_plugins() -> None:
  """Imports `METHOD_MODULES` and calls their `register_methods(register)`.

  A module that does not exist (nor its package) is skipped; any other
  import error propagates.
  """
  for name in METHOD_MODULES:
    try:
      module = importlib.import_module(name)
    except ModuleNotFoundError as e:
      if name == e.name or name.startswith(f"{e.name}."):
        continue
      raise
    module.register_methods(functools.partial(register_method, replace=True))


def registered_methods() -> tuple[str, ...]:
  """Names of all registered methods, built-ins first."""
  load_plugins()
  return tuple(_REGISTRY)


def tracks_with_uhc(name: str) -> bool:
  """Whether the registered method `name` tracks with the UHC."""
  load_plugins()
  return name in _USES_UHC


def make_method(name: str, checkpoint: str | None = None,
                uhc: str | None = None) -> Method:
  """The method `name`, built by its factory; `uhc` (a UHC folder or run)
  replaces the shipped controller of the methods that track with one (and
  is ignored by the others).

  Raises:
    KeyError: unknown name (the message lists the known ones).
    MethodUnavailable: what it needs is missing.
  """
  load_plugins()
  if name not in _REGISTRY:
    raise KeyError(f"unknown method {name!r}; registered: "
                   f"{', '.join(_REGISTRY)}")
  method = (_REGISTRY[name](checkpoint, uhc=uhc) if name in _USES_UHC
            else _REGISTRY[name](checkpoint))
  if method.name != name:
    method = dataclasses.replace(method, name=name)
  return method


def check_prediction(method: str, inputs: TakeInputs,
                     out: Mapping[str, Any]) -> dict[str, Any]:
  """A method's output with defaults filled in and shapes checked.

  Returns:
    {"qpos": (T, 76) float64, "obj_pose": (T, 7) float64 | None,
     "fell": bool | None, "resets": int}.

  Raises:
    ValueError: naming the method, the take, the key and the shape.
  """
  n = int(np.asarray(inputs.take["qpos"]).shape[0])
  where = f"method {method!r}, take {inputs.name!r}"
  if "qpos" not in out:
    raise ValueError(f"{where}: the prediction has no 'qpos'")
  qpos = np.asarray(out["qpos"], np.float64)
  if qpos.shape != (n, C.NQ):
    raise ValueError(f"{where}: 'qpos' expected shape ({n}, {C.NQ}), got "
                     f"{qpos.shape}")
  obj = out.get("obj_pose")
  if obj is not None:
    obj = np.asarray(obj, np.float64)
    if obj.shape != (n, 7):
      raise ValueError(f"{where}: 'obj_pose' expected shape ({n}, 7), got "
                       f"{obj.shape}")
  fell = out.get("fell")
  return {"qpos": qpos, "obj_pose": obj,
          "fell": None if fell is None else bool(fell),
          "resets": int(out.get("resets", 0))}


# ---------------------------------------------------------------------------
# Built-in methods.


def _ground_truth(checkpoint: str | None) -> Method:
  del checkpoint

  def predict(inputs: TakeInputs) -> dict[str, Any]:
    take = inputs.take
    obj = take.get("obj_pose_gt")
    has_obj = obj is not None and evaluation.take_object_class(take) >= 0
    return {"qpos": np.asarray(take["qpos"]),
            "obj_pose": np.asarray(obj)[:, :7] if has_obj else None,
            "fell": None, "resets": 0}

  return Method("ground-truth", predict, simulated=True,
                description="the ground-truth motion (checks the evaluation)")


def load_method_uhc(name: str, path: str | None = None,
                    flag: str = "--uhc DIR"):
  """(controller, path): the UHC a method tracks with (default assets/uhc),
  or MethodUnavailable naming the method, the path, the error and `flag`,
  the option that picks another."""
  from egokin.policies import uhc as uhc_lib  # pylint: disable=import-outside-toplevel
  path = path or uhc_lib.DEFAULT_DIR
  try:
    return uhc_lib.load_uhc(path), path
  except FileNotFoundError as e:
    raise MethodUnavailable(
        f"{name}: no UHC at {path} ({e}); pass {flag}") from None
  except (ValueError, KeyError) as e:  # e.g. an older checkpoint layout
    raise MethodUnavailable(f"{name}: cannot load the UHC at {path} "
                            f"({type(e).__name__}: {e}); pass {flag}") \
        from None


def _uhc_replay(checkpoint: str | None, uhc: str | None = None) -> Method:
  from egokin.report import replay
  controller, path = load_method_uhc(
      "uhc-replay", checkpoint or uhc,
      "--uhc DIR or --checkpoint uhc-replay=DIR")
  return Method(
      "uhc-replay", functools.partial(replay.replay_take, controller),
      checkpoints=(path,), simulated=True,
      description="ground-truth motion tracked by the UHC on C MuJoCo")


register_method("ground-truth", _ground_truth)
register_method("uhc-replay", _uhc_replay, uses_uhc=True)
