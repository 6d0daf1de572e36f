"""The baselines as `egokin report` methods: "posereg" and "egopose".

    egokin report ... --checkpoint posereg=runs/posereg \\
                      --checkpoint egopose=runs/egopose

"posereg" runs a `egokin train posereg` run on the take's features and
camera track (purely kinematic: no S_inter). "egopose" runs a `egokin train
egopose` run on C MuJoCo with its fail-safe; its resets are reported (a
reset fails S_inter) and the object's simulated pose is returned (the push
box moves in the simulation). Both read only the observations of a take:
`features` (or the take's `of_features`), `cam_pose` (else `head_pose`, for
the authors' data), and for EgoPose `obj_class` / `obj_pose` (the
estimate).
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np

from egokin import evaluation

# The shipped runs (absolute: the report finds them from any directory).
ASSETS = os.path.join(os.path.dirname(os.path.dirname(os.path.dirname(
    os.path.abspath(__file__)))), "assets")
DEFAULTS = {"posereg": os.path.join(ASSETS, "posereg"),
            "egopose": os.path.join(ASSETS, "egopose")}


def _observations(inputs) -> dict[str, Any]:
  take = inputs.take
  features = (inputs.features if inputs.features is not None
              else take.get("of_features"))
  if features is None:
    raise ValueError(f"take {inputs.name!r}: no image features (extract them "
                     "with `egokin features --dataset DIR`)")
  cam = take["cam_pose"] if "cam_pose" in take else take["head_pose"]
  return {"features": np.asarray(features, np.float32),
          "cam_pose": np.asarray(cam, np.float32),
          "obj_class": evaluation.take_object_class(take),
          "obj_pose": (None if take.get("obj_pose") is None
                       else np.asarray(take["obj_pose"])[:, :7])}


def _unavailable(name: str, path: str, e: Exception):
  from egokin.report import methods  # pylint: disable=import-outside-toplevel
  return methods.MethodUnavailable(
      f"no {name} run at {path} ({type(e).__name__}: {e}); pass "
      f"--checkpoint {name}=RUN (a `egokin train {name}` run directory)")


def _posereg(checkpoint: str | None):
  # pylint: disable=import-outside-toplevel
  from egokin.report import methods
  from egokin.train import posereg
  # pylint: enable=import-outside-toplevel
  path = checkpoint or DEFAULTS["posereg"]
  try:
    params, config = posereg.load_posereg(path)
  except (FileNotFoundError, ValueError) as e:
    raise _unavailable("posereg", path, e) from None

  def predict(inputs) -> dict[str, Any]:
    obs = _observations(inputs)
    return {"qpos": posereg.predict_posereg(params, config, obs),
            "obj_pose": None, "fell": None, "resets": 0}

  return methods.Method(
      "posereg", predict, checkpoints=(path,), simulated=False,
      description="PoseReg: flow features -> BiLSTM -> pose, root "
      "integrated from predicted velocities (kinematic)")


def _egopose(checkpoint: str | None):
  # pylint: disable=import-outside-toplevel
  from egokin import estimate
  from egokin.report import methods
  from egokin.train import egopose
  # pylint: enable=import-outside-toplevel
  path = checkpoint or DEFAULTS["egopose"]
  try:
    model = egopose.load_egopose(path)
  except (FileNotFoundError, ValueError) as e:
    raise _unavailable("egopose", path, e) from None

  def predict(inputs) -> dict[str, Any]:
    obs = _observations(inputs)
    if obs["obj_class"] < 0:
      obs.pop("obj_pose")
    out = egopose.predict_egopose(model, obs)
    # The report's one fall rule (`estimate.fall_frame`, as for the other
    # simulated rows); a fail-safe reset counts as a failure on its own.
    fell = estimate.fall_frame(estimate.head_heights(out["qpos"])) is not None
    return {"qpos": out["qpos"], "obj_pose": out["obj_pose"],
            "fell": fell, "resets": out["resets"]}

  return methods.Method(
      "egopose", predict, checkpoints=(path, model.config.data.posereg),
      simulated=True,
      description="EgoPose: PPO policy from video to PD targets, value / "
      "head-height fail-safe resets to PoseReg (C MuJoCo)")


def register_methods(register) -> None:
  """Called by `egokin.report.methods.load_plugins`."""
  register("posereg", _posereg)
  register("egopose", _egopose)
