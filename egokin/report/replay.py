"""A target motion tracked by the UHC on C MuJoCo (the `uhc-replay` row).

`simulate(uhc, target_qpos, ...)` starts the humanoid in the target's first
pose and velocity, in the take's scene (`egokin.evaluation.take_scene`, the
object placed as at frame 0), and for t = 0 .. T-2 asks the controller
(`egokin.policies.uhc.uhc_control`, jitted once) for the PD targets and root
wrench that track `target_qpos[t + 1]`, then advances one 30 Hz policy step
(`egokin.physics.mujoco_policy_step`, 15 substeps). The simulated motion has
T frames (frame 0 = the start). A fall is judged as for every closed-loop
row of the report (`egokin.estimate.estimate_take`): the simulated head
below `estimate.FALL_HEAD_HEIGHT` (0.5 m) in some frame, or a diverged state
(`physics.diverged_np`, the envs' rule). The simulation runs to the take's
end after a fall, as `estimate_take` does, so a fallen humanoid's motion
counts in E_acc, FS and PT; only a diverged state stops it, its last sound
pose held from there. The frame where the mean body-position error to the
target first exceeds `ImitationConfig.fall_distance` (0.5 m, the training
env's termination) is returned too, as `tracking_lost_frame`.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import mujoco
import numpy as np

from egokin import estimate, evaluation, physics
from egokin.envs.imitation import ImitationConfig
from egokin.model import smpl_constants as C
from egokin.motion.synth import compute_qvel
from egokin.observe.render import set_frame
from egokin.policies import uhc as uhc_lib

FALL_DISTANCE = ImitationConfig.fall_distance


@functools.lru_cache(maxsize=1)
def _control():
  return jax.jit(uhc_lib.uhc_control)


def simulate(uhc, target_qpos: np.ndarray, obj: str | None = None,
             obj_pose: np.ndarray | None = None,
             qvel0: np.ndarray | None = None) -> dict[str, Any]:
  """Tracks `target_qpos` (T, 76) with the controller; see the module doc.

  Args:
    uhc: an `egokin.policies.uhc.UHC`.
    target_qpos: (T, 76) the motion to track, T >= 2.
    obj: the take's object name, or None.
    obj_pose: (T, 7) its pose (frame 0 places it).
    qvel0: (75,) starting velocity (default: finite differences).

  Returns:
    {"qpos": (T, 76), "obj_pose": (T, 7) the object's simulated pose (None
    without an object), "fell": bool, "fall_frame": int | None,
    "tracking_lost_frame": int | None}.
  """
  target = np.asarray(target_qpos, np.float64)
  n = target.shape[0]
  scene = evaluation.take_scene(obj, obj_pose)
  m, d = scene.model, mujoco.MjData(scene.model)
  set_frame(scene, d, target[0], None if obj is None else obj_pose[:1])
  d.qvel[:C.NV] = compute_qvel(target[:2])[0] if qvel0 is None else qvel0
  ref_pos, _ = evaluation.body_poses(target)
  control = _control()
  qpos = np.repeat(target[:1], n, 0)
  box = scene.ids.box_qpos_adr if obj == "box" else -1
  obj_out = None if obj is None else np.repeat(obj_pose[:1], n, 0)
  diverged, lost, last = None, None, 0  # last: the last frame written
  for t in range(n - 1):
    ctrl, wrench = control(uhc, d.qpos[:C.NQ].astype(np.float32),
                           d.qvel[:C.NV].astype(np.float32),
                           target[t + 1].astype(np.float32))
    physics.mujoco_policy_step(m, d, np.asarray(ctrl, np.float64),
                               np.asarray(wrench, np.float64),
                               root_body=int(scene.ids.pelvis),
                               n_substeps=scene.options.n_substeps)
    if physics.diverged_np(d.qpos, d.qvel):
      diverged = t + 1
      break
    last = t + 1
    qpos[last] = d.qpos[:C.NQ]
    if box >= 0:
      obj_out[last] = d.qpos[box:box + 7]
    if lost is None:
      pos, _ = evaluation.body_poses(qpos[last:last + 1])
      if np.mean(np.linalg.norm(pos[0] - ref_pos[last], axis=-1)) \
          > FALL_DISTANCE:
        lost = last
  qpos[last + 1:] = qpos[last]  # after a divergence: the last sound pose
  if obj_out is not None:
    obj_out[last + 1:] = obj_out[last]
  fall = estimate.fall_frame(estimate.head_heights(qpos), diverged)
  return {"qpos": qpos, "obj_pose": obj_out, "fell": fall is not None,
          "fall_frame": fall, "tracking_lost_frame": lost}


def replay_take(uhc, inputs) -> dict[str, Any]:
  """`Method.predict` of `uhc-replay`: the take's ground truth tracked."""
  take = inputs.take
  gt = evaluation.ground_truth(take, inputs.name)
  qvel = take.get("qvel")
  out = simulate(uhc, gt.qpos, gt.object, gt.obj_pose,
                 None if qvel is None else np.asarray(qvel)[0])
  return {"qpos": out["qpos"], "obj_pose": out["obj_pose"],
          "fell": out["fell"], "resets": 0}
