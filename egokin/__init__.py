"""egokin: physics-based egocentric human pose estimation (Kin_poly) on JAX / MJX.

The public names a notebook user calls are re-exported here and from each
subpackage (`egokin.model`, `egokin.motion`, ...). Everything but the scene
builders is imported on first use (module `__getattr__`), so `import egokin`
stays fast and does not import jax:

    import egokin
    scene = egokin.build_scene(["chair"])
    lib = egokin.synthesize_library(4, seed=0)
    row = egokin.evaluate_take(pred_qpos, take)

A name whose stage is not in the checkout yet (e.g. `estimate_video`) raises
AttributeError saying which module is missing. `examples/quickstart.py` walks
through the main ones.
"""

import importlib

__version__ = "0.1.0"

from egokin.model import PhysicsOptions, Scene, build_scene, export  # noqa: E402

# name -> "module" (same attribute name) or "module:attribute".
_LAZY = {
    # Motion data.
    "MotionClip": "egokin.motion", "MotionLibrary": "egokin.motion",
    "synthesize": "egokin.motion", "synthesize_library": "egokin.motion",
    "load_amass": "egokin.motion", "import_amass_dir": "egokin.motion",
    "read_authors_dataset": "egokin.motion",
    "write_authors_dataset": "egokin.motion",
    # Egocentric datasets and observations.
    "DatasetConfig": "egokin.dataset", "build_dataset": "egokin.dataset",
    "load_dataset": "egokin.dataset",
    "Take": "egokin.observe.render",
    "build_take_scene": "egokin.observe.render",
    "render_frames": "egokin.observe.render",
    "render_take": "egokin.observe.render",
    "write_take_videos": "egokin.observe.render",
    "read_video": "egokin.observe.video",
    "read_trajectory": "egokin.observe.camera",
    "load_object_poses": "egokin.observe.objects",
    "forward_kinematics": "egokin.kinematics",
    # Training entry points.
    "FeatureConfig": "egokin.features",
    "train_features": "egokin.features",
    "train_uhc": "egokin.train.uhc:run",
    "load_uhc_config": "egokin.train.uhc:load_run_config",
    "train_kinpoly": "egokin.train.kinpoly_sl:train_sl",
    "train_kinpoly_dyna": "egokin.train.kinpoly_dyna:train_dyna",
    "train_posereg": "egokin.train.posereg:train",
    "load_kinpoly_policy": "egokin.train.kinpoly_sl:load_policy",
    "evaluate_kinpoly": "egokin.train.kinpoly_sl:evaluate_checkpoint",
    # Evaluation, reports, estimation.
    "compute_metrics": "egokin.metrics:compute_all",
    "EvalConfig": "egokin.evaluation", "evaluate_take": "egokin.evaluation",
    "summarize": "egokin.evaluation",
    "run_report": "egokin.report", "register_method": "egokin.report",
    "side_by_side_video": "egokin.report",
    "write_demo_outputs": "egokin.demo", "demo_take": "egokin.demo",
    "load_uhc": "egokin.policies.uhc",
    "estimate_video": "egokin.estimate", "estimate_take": "egokin.estimate",
    "load_models": "egokin.estimate",
}

__all__ = sorted(["PhysicsOptions", "Scene", "build_scene", "export",
                  "__version__", *_LAZY])


def __getattr__(name: str):
  spec = _LAZY.get(name)
  if spec is None:
    raise AttributeError(f"module 'egokin' has no attribute {name!r}")
  module_name, _, attr = spec.partition(":")
  try:
    module = importlib.import_module(module_name)
  except ModuleNotFoundError as e:
    if module_name != e.name and not module_name.startswith(f"{e.name}."):
      raise
    raise AttributeError(f"egokin.{name} needs {module_name}, which is not "
                         "in this checkout yet") from None
  value = getattr(module, attr or name)
  globals()[name] = value  # later look-ups skip __getattr__
  return value


def __dir__():
  return __all__
