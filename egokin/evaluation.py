"""Every Table-1 / Table-2 metric of one take, from any method's prediction.

    row = evaluate_take(pred_qpos, take, pred_obj_pose, fell=False, resets=0)
    table = summarize([row, ...])

`evaluate_take` turns a predicted humanoid motion (qpos (T, 76), 30 fps) and,
optionally, the predicted pose of the take's object into the paper's numbers
(definitions: shared/reference/FACTS.md, "Metrics"; code: `egokin.metrics`):

  root_error    E_root, ||I - T_pred T_gt^-1||_F of the root (unitless)
  cam_error     E_cam, the same on the head body pose (unitless)
  mpjpe         E_mpjpe, pelvis-relative, mm (also global_mpjpe)
  accel_error   E_acc, mm / frame^2
  foot_skating  FS of the prediction, mm (foot_skating_gt: of the ground truth)
  penetration   PT, humanoid-vs-scene penetration beyond 5 mm, mm / frame
  success       S_inter of the take's action (sit / push / avoid / step); of
                a plain locomotion take, no fall and no reset (simulated
                methods only); None where it cannot be measured

One C MuJoCo pass does the scene work: per frame the predicted qpos and object
pose are written into the take's scene (`egokin.model.build_scene` with the
object placed as at frame 0; the push box's table under the box's first pose),
`mj_forward` runs, and the contacts give the penetration depths (humanoid vs
floor / objects, self-contacts excluded) and the touch signals. The same pass
gives the body poses (mjData `xpos` / `xquat`, the forward kinematics of
`egokin.kinematics`), so nothing is jit-compiled per take but the metric
functions of `egokin.metrics` (once per take length).

Touching. A kinematic prediction rarely penetrates exactly, and a simulated one
rests a little inside what it touches. A contact counts as a touch when its
signed distance is below `EvalConfig.touch_distance` (5 mm, the free tolerance
of PT): the object's geoms get that collision margin in a private copy of the
model, so MuJoCo reports contacts up to 5 mm apart. PT counts only contacts
with negative distance, so the margin does not change it.

S_inter signals (FACTS, with the bodies and displacement of the authors'
evaluation script): sit = the chair touches the pelvis, a hip, the torso or
the spine in some frame; push = the box moved > 0.1 m from its first-frame
position in some frame (3-D); avoid = no obstacle touch by a leg or trunk
body (`AVOID_BODIES`, pelvis to chest) and a final head position error
< 0.5 m;
step = a foot (ankle or toe body) touches the platform and the pelvis rises
> 0.1 m above its first frame. A fall (`fell=True`) or any fail-safe reset
(`resets > 0`) makes it a failure. `fell=None` means the method does not
simulate (kinematic methods), read as no fall. A take without an interaction
(locomotion) succeeds when a simulated humanoid neither fell nor was reset,
as in the authors' evaluation, and counts in S_inter like any other (the
paper's overall rates are over every take: EgoPose's real-world 9.3% is
above each of its per-class rates); a kinematic method gets None there.

Object poses. `pred_obj_pose` is the object's pose per frame as the method
placed it (for a simulated method: where the simulator had it). Static objects
(chair, obstacle, platform) have their base pose on the floor; the push box its
centre. Without it, the ground-truth pose (`obj_pose_gt`, else `obj_pose`) is
used for the static objects, which do not move; the box then stays at its
first ground-truth pose, and push success is None (not measurable without a
box trajectory) rather than a failure, unless the take failed anyway (a fall
or a reset makes it 0, as for every class).
"""

from __future__ import annotations

import copy
import dataclasses
import functools
from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from egokin import kinematics, metrics
from egokin.io import check_array, require_keys
from egokin.model import objects as objs
from egokin.model import scene as scene_lib
from egokin.model import smpl_constants as C
from egokin.motion.synth.quality import scene_poses
from egokin.observe.render import set_frame

# Pose-error keys of `metrics.compute_all`, then the scene ones, table order.
METRIC_KEYS = ("root_error", "cam_error", "mpjpe", "global_mpjpe",
               "accel_error", "foot_skating", "foot_skating_gt", "penetration")
# The bodies whose contact with the object counts, as in the authors'
# evaluation script (their geoms 1, 2, 6, 10, 11 for sit and 1-12 for
# avoid, one geom per body in this body order; arms and head brushing the
# obstacle do not fail an avoid take).
SIT_BODIES = ("Pelvis", "L_Hip", "R_Hip", "Torso", "Spine")
AVOID_BODIES = C.MJ_NAMES[:12]  # Pelvis .. Chest: legs and trunk
LOCOMOTION = C.LOCOMOTION  # the per-class key of the takes without an action
SUCCESS_CLASSES = C.SUCCESS_CLASSES
FOOT_BODIES = ("L_Ankle", "L_Toe", "R_Ankle", "R_Toe")
_OBJECT_OF_ACTION = {o.action: o.name for o in objs.OBJECTS.values()}
_OBJECT_OF_CLASS = {o.class_id: o.name for o in objs.OBJECTS.values()}


@dataclasses.dataclass(frozen=True)
class EvalConfig:
  """Settings of the evaluation (the metric constants live in egokin.metrics).

  Attributes:
    touch_distance: m; a humanoid-object contact closer than this touches
      (sit, step, avoid). 0 counts only penetrating contacts.
  """

  touch_distance: float = 0.005

  def __post_init__(self):
    if not self.touch_distance >= 0.0:
      raise ValueError(f"EvalConfig.touch_distance must be >= 0, got "
                       f"{self.touch_distance}")


@dataclasses.dataclass(frozen=True)
class GroundTruth:
  """What `evaluate_take` reads from a take (authors' layout, see below)."""

  qpos: np.ndarray  # (T, 76)
  head_pose: np.ndarray  # (T, 7)
  action: str | None  # "sit", "push", "avoid", "step"; None: locomotion
  object: str | None  # the main object's name, None without one
  obj_pose: np.ndarray | None  # (T, 7) its true pose, None without one


@dataclasses.dataclass(frozen=True)
class FrameSignals:
  """Per-frame quantities of one C MuJoCo pass over a motion (T frames)."""

  body_pos: np.ndarray  # (T, 24, 3) world, MuJoCo body order
  body_quat: np.ndarray  # (T, 24, 4) wxyz
  depths: np.ndarray  # (T, C) humanoid-vs-scene penetration depths, m
  sit_touch: np.ndarray  # (T,) bool: object touches pelvis / hips / torso / spine
  object_touch: np.ndarray  # (T,) bool: object touches a leg or trunk geom (AVOID_BODIES)
  foot_touch: np.ndarray  # (T,) bool: object touches an ankle / toe geom


def ground_truth(take: Mapping[str, Any], name: str = "take") -> GroundTruth:
  """Reads a take dict of the authors' layout (`egokin.dataset` keys).

  Uses `qpos` (T, 76), `head_pose` (T, 7), `action_one_hot` (T, 4) (all zeros:
  locomotion), `obj_class` (int, -1 none; default: the action's object) and
  `obj_pose_gt` (T, 7) or, for the authors' files, the first 7 columns of
  `obj_pose` (T, 7K). Raises `FileFormatError` naming `name` and the key.
  """
  require_keys(name, take, ("qpos", "head_pose"))
  dims: dict[str, int] = {}
  qpos = check_array(name, "qpos", np.asarray(take["qpos"], np.float64),
                     ("T", C.NQ), dims=dims)
  head = check_array(name, "head_pose",
                     np.asarray(take["head_pose"], np.float64), ("T", 7),
                     dims=dims)
  one_hot = np.asarray(take.get("action_one_hot", np.zeros((len(qpos), 4))))
  check_array(name, "action_one_hot", one_hot, ("T", len(C.ACTIONS)), None,
              dims)
  action = _action_of(one_hot)
  obj = _OBJECT_OF_CLASS.get(take_object_class(take))
  pose = None
  if obj is not None:
    key = "obj_pose_gt" if "obj_pose_gt" in take else "obj_pose"
    raw = np.asarray(take[key], np.float64)
    check_array(name, key, raw, ("T", None), dims=dims)
    pose = raw[:, :7]
    if pose.shape[1] != 7 or np.any(np.linalg.norm(pose[:, 3:], axis=-1)
                                    < 1e-6):
      raise ValueError(f"{name}: key {key!r}: expected (T, 7K) object poses "
                       f"with unit quaternions for object {obj!r}")
  return GroundTruth(qpos, head, action, obj, pose)


def _action_of(one_hot: np.ndarray) -> str | None:
  one_hot = np.asarray(one_hot)
  if one_hot.size == 0 or not np.any(one_hot.max(0) > 0.5):
    return None
  return C.ACTIONS[int(np.argmax(one_hot.sum(0)))]


def take_object_class(take: Mapping[str, Any]) -> int:
  """A take's object class: its `obj_class`, else the object of its action
  (the authors' files have no `obj_class`; FACTS: the category is known),
  else -1 (none). Every method and the evaluation read it from here, so a
  method simulates the object it is judged against."""
  if "obj_class" in take:
    return int(np.asarray(take["obj_class"]).reshape(-1)[0])
  one_hot = take.get("action_one_hot")
  name = None if one_hot is None else _OBJECT_OF_ACTION.get(_action_of(one_hot))
  return objs.OBJECTS[name].class_id if name is not None else -1


def take_scene(obj: str | None, obj_pose: np.ndarray | None
               ) -> scene_lib.Scene:
  """The evaluation scene of a take: humanoid, floor and its object placed as
  at frame 0 (the box's table under the box)."""
  if obj is None:
    return scene_lib.build_scene()
  return scene_lib.build_scene((obj,), scene_poses((obj,), obj_pose[:1]))


def _body_geom_mask(m: mujoco.MjModel, ids, names: Sequence[str]) -> np.ndarray:
  bodies = ids.body[[C.MJ_NAMES.index(n) for n in names]]
  return np.isin(m.geom_bodyid, bodies)


def _touch_model(scene, obj: str | None, touch_distance: float):
  """A copy of the scene whose object geoms have the touch margin."""
  m = copy.deepcopy(scene.model)
  if obj is not None and touch_distance > 0:
    m.geom_margin[scene.ids.object_geoms[obj]] = touch_distance
  return dataclasses.replace(scene, model=m)


def frame_signals(qpos: np.ndarray, obj: str | None,
                  obj_pose: np.ndarray | None, scene=None,
                  touch_distance: float = EvalConfig.touch_distance
                  ) -> FrameSignals:
  """One C MuJoCo pass over a motion: body poses, depths and touches.

  Args:
    qpos: (T, 76) humanoid motion.
    obj: the take's object, or None.
    obj_pose: (T, 7) its pose per frame (None without an object).
    scene: an `egokin.model.Scene` (or render `VisualScene`) holding `obj`;
      default `take_scene(obj, obj_pose)`. Not modified.
    touch_distance: m, see `EvalConfig`.

  Returns:
    A `FrameSignals`; touches are all False without an object.
  """
  scene = take_scene(obj, obj_pose) if scene is None else scene
  if obj is not None and obj not in scene.objects:
    raise ValueError(f"the scene has objects {list(scene.objects)}, not the "
                     f"take's object {obj!r}")
  scene = _touch_model(scene, obj, touch_distance)
  m, ids = scene.model, scene.ids
  d = mujoco.MjData(m)
  human, floor_and_objects = ids.human_geom_mask, ids.scene_geom_mask
  target = np.zeros(m.ngeom, bool)
  if obj is not None:
    target[ids.object_geoms[obj]] = True
  groups = {"sit": _body_geom_mask(m, ids, SIT_BODIES),
            "all": _body_geom_mask(m, ids, AVOID_BODIES),
            "foot": _body_geom_mask(m, ids, FOOT_BODIES)}
  # `set_frame` places all K objects of the scene each frame: the take's from
  # `obj_pose`, the others (a user's scene may hold more) where they were built.
  k = scene.objects.index(obj) if obj is not None else -1
  base = np.zeros((len(scene.objects), 7))
  for j, o in enumerate(scene.objects):
    if o == "box":
      base[j] = d.qpos[ids.box_qpos_adr:ids.box_qpos_adr + 7]
    else:
      base[j, :3] = d.mocap_pos[ids.object_mocap[o]]
      base[j, 3:] = d.mocap_quat[ids.object_mocap[o]]
  n = len(qpos)
  pos, quat = np.zeros((n, C.NUM_BODIES, 3)), np.zeros((n, C.NUM_BODIES, 4))
  touch = {g: np.zeros(n, bool) for g in groups}
  per_frame = []
  for t in range(n):
    poses = base.copy()
    if k >= 0:
      poses[k] = obj_pose[t]
    set_frame(scene, d, qpos[t], poses)
    pos[t], quat[t] = d.xpos[ids.body], d.xquat[ids.body]
    per_frame.append(metrics.contact_depths_from_mjdata(
        m, d, human, floor_and_objects))
    nc = int(d.ncon)
    g = np.asarray(d.contact.geom[:nc], np.int64).reshape(nc, 2)
    close = np.asarray(d.contact.dist[:nc]) < touch_distance
    for name, mask in groups.items():
      pair = ((mask[g[:, 0]] & target[g[:, 1]])
              | (mask[g[:, 1]] & target[g[:, 0]]))
      touch[name][t] = bool(np.any(pair & close))
  width = max([len(x) for x in per_frame] + [1])
  width = 1 << (width - 1).bit_length()  # a few shapes for the jitted PT
  return FrameSignals(pos, quat, metrics.pad_depths(per_frame, width),
                      touch["sit"], touch["all"], touch["foot"])


def _check_motion(name: str, x, frames: int, width: int) -> np.ndarray:
  """(frames, width) float64 array; columns 3:7 hold a quaternion."""
  x = check_array("prediction", name, np.asarray(x, np.float64),
                  (frames, width))
  if np.any(np.linalg.norm(x[:, 3:7], axis=-1) < 1e-6):
    raise ValueError(f"prediction: key {name!r}: zero quaternion (columns "
                     "3:7)")
  return x


def _head(body_pos: np.ndarray, body_quat: np.ndarray) -> np.ndarray:
  return np.concatenate([body_pos[:, C.HEAD_ID], body_quat[:, C.HEAD_ID]], -1)


def _interaction(gt: GroundTruth, sig: FrameSignals, pred_qpos, box_pose,
                 failed: bool, simulated: bool
                 ) -> tuple[bool | None, dict[str, Any]]:
  """(success or None, the signals it was decided on)."""
  if gt.action is None:  # locomotion: it stayed up (simulated methods only)
    return (not failed if simulated else None), {}
  if gt.action == "sit":
    info = {"touch_frames": int(sig.sit_touch.sum())}
    ok = metrics.sit_success(sig.sit_touch, failed)
  elif gt.action == "push":
    if box_pose is None:  # a fall or reset still fails the take
      return (False if failed else None), {
          "note": "no predicted box trajectory"}
    info = {"box_displacement": float(metrics.push_displacement(
        box_pose[:, :3]))}
    ok = metrics.push_success(box_pose[:, :3], failed)
  elif gt.action == "avoid":
    head = sig.body_pos[:, C.HEAD_ID]
    info = {"touch_frames": int(sig.object_touch.sum()),
            "final_head_error": float(metrics.final_head_error(
                head, gt.head_pose[:, :3]))}
    ok = metrics.avoid_success(sig.object_touch, head, gt.head_pose[:, :3],
                               failed)
  else:  # step
    info = {"touch_frames": int(sig.foot_touch.sum()),
            "pelvis_rise": float(metrics.pelvis_rise(pred_qpos[:, 2]))}
    ok = metrics.step_success(sig.foot_touch, pred_qpos[:, 2], failed)
  return bool(ok), info


def evaluate_take(pred_qpos, take: Mapping[str, Any],
                  pred_obj_pose=None, *, fell: bool | None = None,
                  resets: int = 0, scene=None,
                  config: EvalConfig = EvalConfig(),
                  name: str = "take") -> dict[str, Any]:
  """All Table-1 metrics of one take (see the module docstring).

  Args:
    pred_qpos: (T, 76) predicted humanoid motion, 30 fps, T >= 3.
    take: the take in the authors' layout (`ground_truth` lists the keys).
    pred_obj_pose: (T, 7) predicted pose of the take's object, or None.
    fell: the simulated humanoid fell (None: not simulated).
    resets: number of fail-safe resets (EgoPose); > 0 fails S_inter.
    scene: the scene to measure contacts in (default `take_scene`).
    config: `EvalConfig`.
    name: what to call the take in error messages.

  Returns:
    A JSON-ready dict: `METRIC_KEYS` (floats), "success" (bool or None),
    "action", "object", "frames", "fell", "resets" and "signals" (what the
    success was decided on: touch frames, box displacement, head error,
    pelvis rise, in m).

  Raises:
    ValueError / FileFormatError: wrong shapes or frame counts, naming the key.
  """
  gt = ground_truth(take, name)
  n = gt.qpos.shape[0]
  if n < 3:
    raise ValueError(f"{name}: need at least 3 frames, got {n}")
  pred_qpos = _check_motion("qpos", pred_qpos, n, C.NQ)
  box_pose = None
  obj_pose = gt.obj_pose
  if pred_obj_pose is not None and gt.object is not None:
    obj_pose = _check_motion("obj_pose", pred_obj_pose, n, 7)
    box_pose = obj_pose if gt.object == "box" else None
  elif gt.object == "box":
    obj_pose = np.repeat(gt.obj_pose[:1], n, 0)  # nobody moved it
  sig = frame_signals(pred_qpos, gt.object, obj_pose, scene,
                      config.touch_distance)
  gt_pos, _ = body_poses(gt.qpos)
  pose = metrics.compute_all(
      {"root": pred_qpos[:, :7], "head": _head(sig.body_pos, sig.body_quat),
       "jpos": kinematics.to_smpl_order(sig.body_pos)},
      {"root": gt.qpos[:, :7], "head": gt.head_pose,
       "jpos": kinematics.to_smpl_order(gt_pos)})
  failed = bool(fell) or int(resets) > 0
  success, info = _interaction(gt, sig, pred_qpos, box_pose, failed,
                               simulated=fell is not None or int(resets) > 0)
  row = {k: pose[k] for k in METRIC_KEYS if k in pose}
  row["penetration"] = float(metrics.penetration(sig.depths))
  row.update(success=success, action=gt.action, object=gt.object, frames=n,
             fell=None if fell is None else bool(fell), resets=int(resets),
             signals=info)
  return row


@functools.lru_cache(maxsize=1)
def _humanoid_scene() -> scene_lib.Scene:
  return scene_lib.build_scene()


def body_poses(qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
  """World body positions (T, 24, 3) and quaternions (T, 24, 4), MuJoCo
  order, of a motion (C MuJoCo `mj_kinematics` of the humanoid alone)."""
  humanoid = _humanoid_scene()
  m, ids = humanoid.model, humanoid.ids
  d = mujoco.MjData(m)
  q = np.asarray(qpos, np.float64)
  pos, quat = np.zeros((len(q), C.NUM_BODIES, 3)), np.zeros(
      (len(q), C.NUM_BODIES, 4))
  for t in range(len(q)):
    d.qpos[:C.NQ] = q[t]
    mujoco.mj_kinematics(m, d)
    pos[t], quat[t] = d.xpos[ids.body], d.xquat[ids.body]
  return pos, quat


# ---------------------------------------------------------------------------
# Summaries.


def _mean(values) -> float | None:
  vals = [float(v) for v in values if v is not None]
  return float(np.mean(vals)) if vals else None


def summarize(rows: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
  """Means over takes and success rates (what a table row shows).

  Args:
    rows: `evaluate_take` results (extra keys are ignored).

  Returns:
    {"takes": N, <each METRIC_KEYS>: mean over the takes that have it (None
    if none), "success_rate": S_inter over the takes with a success value
    (None if none), "interaction_takes": their number, "falls": takes
    whose humanoid fell, "per_class":
    {class: {"takes", "success_rate"}} for each of `SUCCESS_CLASSES`
    present (LOCOMOTION: the takes without an action)}.
  """
  out: dict[str, Any] = {"takes": len(rows)}
  for k in METRIC_KEYS:
    out[k] = _mean(r.get(k) for r in rows)
  out["falls"] = sum(1 for r in rows if r.get("fell"))
  judged = [r for r in rows if r.get("success") is not None]
  out["interaction_takes"] = len(judged)
  out["success_rate"] = _mean(float(r["success"]) for r in judged)
  per_class = {}
  for action in SUCCESS_CLASSES:
    want = None if action == LOCOMOTION else action
    of = [r for r in rows if r.get("action", "") == want]
    if of:
      ok = [float(r["success"]) for r in of if r.get("success") is not None]
      per_class[action] = {"takes": len(of), "success_rate": _mean(ok)}
  out["per_class"] = per_class
  return out
