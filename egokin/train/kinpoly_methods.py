"""The kinematic policies as `egokin report` methods (Tables 1 and 2).

    egokin report ... --checkpoint kinpoly-dyna=RUN --checkpoint kinpoly-sl=RUN

Table 1 ("main"):
  kinpoly-sl     the supervised policy (Alg. 1), kinematic closed loop from
                 pi_init (no physics: no S_inter)
  kinpoly-dyna   the dynamics-regulated policy (Alg. 2), closed loop with the
                 UHC on C MuJoCo (`egokin.estimate.estimate_take`); the
                 shipped one (assets/kinpoly/dyna) is Alg. 2 with the
                 supervised updates only, the best held out (docs/KINPOLY.md)
Table 2 ("ablation"):
  sl+uhc         the supervised policy's kinematic estimate, then tracked by
                 the UHC (physics as post-processing only)
  dyna-sl-only   Alg. 2 with the supervised updates only (a dyna run trained
                 with ppo_epochs=0), closed loop with the UHC
  dyna-no-camera Alg. 2 without the camera-trajectory input (a run whose
                 policy has use_camera=false)
  dyna-full      the full method, PPO and supervised updates (a dyna run
                 trained with the default ppo_epochs)

Defaults are the shipped runs under assets/kinpoly/ (sl; dyna, which is
also dyna-sl-only's; dyna_nocam; dyna_full) and assets/uhc; a missing one
makes the method "skipped" with the reason. Every method that tracks with the UHC (all but kinpoly-sl) uses
the report's one UHC (`egokin report --uhc DIR`), so Table 2's rows differ
only in the kinematic policy. Every method reads only the take's observations: features,
`cam_pose` (else `head_pose` for the authors' data), the estimated
`obj_pose`, `obj_class` and `action_one_hot`.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from egokin import evaluation

ASSETS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "assets")
DEFAULTS = {"kinpoly-sl": os.path.join(ASSETS, "kinpoly", "sl"),
            "kinpoly-dyna": os.path.join(ASSETS, "kinpoly", "dyna"),
            "sl+uhc": os.path.join(ASSETS, "kinpoly", "sl"),
            "dyna-sl-only": os.path.join(ASSETS, "kinpoly", "dyna"),
            "dyna-no-camera": os.path.join(ASSETS, "kinpoly", "dyna_nocam"),
            "dyna-full": os.path.join(ASSETS, "kinpoly", "dyna_full")}


def take_inputs(inputs) -> dict[str, np.ndarray]:
  """The policy's (T, ...) inputs of a report take (`TakeInputs`)."""
  take = inputs.take
  features = (inputs.features if inputs.features is not None
              else take.get("of_features"))
  cam = np.asarray(take["cam_pose"] if "cam_pose" in take
                   else take["head_pose"], np.float32)
  n = cam.shape[0]
  obj = take.get("obj_pose")
  obj = np.zeros((n, 7), np.float32) if obj is None else \
      np.asarray(obj, np.float32)[:, :7]
  out = {"cam_pose": cam, "obj_pose": obj,
         "obj_class": np.full((n,), evaluation.take_object_class(take),
                              np.int32),
         "action": np.asarray(take.get("action_one_hot", np.zeros((n, 4))),
                              np.float32)}
  if features is not None:
    out["features"] = np.asarray(features, np.float32)
  return out


def _unavailable(name: str, path: str, e: Exception):
  from egokin.report import methods  # pylint: disable=import-outside-toplevel
  return methods.MethodUnavailable(
      f"no {name} run at {path} ({type(e).__name__}: {e}); pass "
      f"--checkpoint {name}=RUN")


def _kinematic_rollout(policy, params, inputs: dict) -> np.ndarray:
  import jax  # pylint: disable=import-outside-toplevel
  import jax.numpy as jnp  # pylint: disable=import-outside-toplevel
  from egokin.estimate import with_prev_camera  # pylint: disable=import-outside-toplevel
  from egokin.policies import kinematic as kin  # pylint: disable=import-outside-toplevel
  x = {k: jnp.asarray(v) for k, v in with_prev_camera(inputs).items()}
  q0 = policy.initial_pose(params, x)
  return np.asarray(jax.jit(lambda p, q, i: kin.rollout(policy, p, q, i))(
      params, q0, x))


def _sl(name: str, with_uhc: bool):
  def factory(checkpoint: str | None, uhc: str | None = None):
    # pylint: disable=import-outside-toplevel
    from egokin.estimate import main_object
    from egokin.report import methods
    from egokin.train import kinpoly_sl
    # pylint: enable=import-outside-toplevel
    path = checkpoint or DEFAULTS[name]
    controller, uhc_path = (methods.load_method_uhc(name, uhc) if with_uhc
                            else (None, None))
    try:
      policy, params, _ = kinpoly_sl.load_kinpoly(path)
    except (FileNotFoundError, ValueError, KeyError) as e:
      raise _unavailable(name, path, e) from None
    checkpoints = (path,) + ((uhc_path,) if with_uhc else ())

    def predict(inputs) -> dict[str, Any]:
      x = take_inputs(inputs)
      q = _kinematic_rollout(policy, params, x)
      if controller is None:
        return {"qpos": q, "obj_pose": None, "fell": None, "resets": 0}
      from egokin.report import replay  # pylint: disable=import-outside-toplevel
      obj = main_object(x)
      out = replay.simulate(controller, q, obj, x["obj_pose"] if obj else None)
      return {"qpos": out["qpos"], "obj_pose": out["obj_pose"],
              "fell": out["fell"], "resets": 0}

    return methods.Method(
        name, predict, checkpoints=checkpoints,
        table="ablation" if with_uhc else "main", simulated=with_uhc,
        description=("supervised kinematic policy, then tracked by the UHC "
                     "(physics as post-processing)" if with_uhc else
                     "supervised kinematic policy (Alg. 1), kinematic"))
  return factory


def _without_camera(models) -> str | None:
  if models.kin_cfg.use_camera:
    return ("its policy reads the camera trajectory (use_camera=true); the "
            "ablation needs a run trained with --set policy.use_camera=false")
  return None


def _dyna(name: str, table: str, description: str, check=None):
  """A closed-loop method; check(models) -> a reason the run does not fit
  the method, or None."""
  def factory(checkpoint: str | None, uhc: str | None = None):
    # pylint: disable=import-outside-toplevel
    from egokin import estimate
    from egokin.report import methods
    # pylint: enable=import-outside-toplevel
    path = checkpoint or DEFAULTS[name]
    controller, uhc_path = methods.load_method_uhc(name, uhc)
    try:
      models = estimate.load_models(path, uhc_path, controller=controller)
    except (FileNotFoundError, ValueError, KeyError) as e:
      raise _unavailable(name, path, e) from None
    reason = check(models) if check else None
    if reason:
      raise methods.MethodUnavailable(f"{name}: the run at {path} does not "
                                      f"fit: {reason}")

    def predict(inputs) -> dict[str, Any]:
      x = take_inputs(inputs)
      q0, v0 = estimate.initial_pose(models, x)
      out = estimate.estimate_take(
          models, x, qpos0=methods.perturbed_start(q0, inputs), qvel0=v0)
      obj = out["obj_pose"] if out["object"] else None
      return {"qpos": out["qpos"], "obj_pose": obj, "fell": out["fell"],
              "resets": 0}

    return methods.Method(name, predict,
                          checkpoints=(path, models.source["uhc"]),
                          table=table, simulated=True,
                          description=description, repeatable=True,
                          same_as=("closed loop", os.path.realpath(path),
                                   os.path.realpath(models.source["uhc"])))
  return factory


def register_methods(register) -> None:
  """Called by `egokin.report.methods.load_plugins`."""
  register("kinpoly-sl", _sl("kinpoly-sl", with_uhc=False))
  tracked = lambda name, factory: register(  # noqa: E731
      name, factory, uses_uhc=True)
  tracked("kinpoly-dyna", _dyna(
      "kinpoly-dyna", "main", "dynamics-regulated kinematic policy (Alg. 2) "
      "closed loop with the UHC"))
  tracked("sl+uhc", _sl("sl+uhc", with_uhc=True))
  tracked("dyna-sl-only", _dyna(
      "dyna-sl-only", "ablation", "Alg. 2 with the supervised updates only"))
  tracked("dyna-no-camera", _dyna(
      "dyna-no-camera", "ablation", "Alg. 2 without the camera trajectory",
      check=_without_camera))
  tracked("dyna-full", _dyna("dyna-full", "ablation",
                             "Alg. 2, full: PPO and supervised updates"))
