"""Evaluation metrics of Kin_poly (Table 1 of the paper), as the authors compute them.

Every metric is a pure `jax.numpy` function of ONE sequence (leading axis = frames `T`),
wrapped in `jax.jit` (compiled once per input shape); batch over sequences with
`jax.vmap`. Shapes are checked at the boundary (at trace time), so a wrong input fails
with a `ValueError` that names the argument and the expected shape.

Conventions: MuJoCo world, z up, metres; quaternions wxyz; `jpos` is (T, 24, 3) in SMPL
joint order (0 pelvis, 10 / 11 left / right toe); a pose7 is xyz position + wxyz quaternion.

Metrics (definitions: shared/reference/FACTS.md, section "Metrics"):
  root_error / cam_error   mean Frobenius norm of I - T_pred T_gt^-1 (unitless).
  mpjpe                    pelvis-relative, no rotation alignment, pelvis included (mm).
  global_mpjpe             same without subtracting the pelvis (mm).
  accel_error              second finite differences of world positions (mm / frame^2).
  foot_skating             toe sliding weighted by toe height (mm).
  penetration              humanoid-vs-scene penetration beyond 5 mm, summed per frame (mm).
  *_success                interaction success of the sit / push / avoid / step actions.

The helpers `contact_depths_from_mjdata` (C MuJoCo, numpy) and `contact_depths_from_mjx`
(MJX, jax) turn a simulator state into the per-frame penetration depths `penetration` takes.
"""

from __future__ import annotations

import inspect
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

NUM_JOINTS = 24
PELVIS = 0
TOES = (10, 11)  # L_Toe, R_Toe

FOOT_HEIGHT_THRESHOLD = 0.033  # m; H of the foot-skating weight 2 - 2^(h / H).
ROOT_HEIGHT_THRESHOLD = 0.65  # m; frames with a lower pelvis do not count as skating.
PENETRATION_TOLERANCE = 0.005  # m; penetration below this depth is free.
PUSH_MIN_DISPLACEMENT = 0.1  # m; box displacement (max over frames) for a successful push.
AVOID_MAX_HEAD_ERROR = 0.5  # m; final head position error for a successful avoid.
STEP_MIN_PELVIS_RISE = 0.1  # m; pelvis rise above its first frame for a successful step.

_M_TO_MM = 1000.0


# ---------------------------------------------------------------------------------------
# Input checks (static shapes, so they run once at trace time under jit / vmap).


def _fmt_shape(spec: Sequence[int | str]) -> str:
  return "(" + ", ".join(str(s) for s in spec) + (",)" if len(spec) == 1 else ")")


def _check_shape(name: str, x: Any, spec: Sequence[int | str]) -> jax.Array:
  """Returns `x` as an array after checking its shape against `spec`.

  Args:
    name: argument name used in the error message, e.g. "pred jpos".
    x: array-like.
    spec: expected shape; ints must match exactly, strings (e.g. "T") are free sizes.

  Raises:
    ValueError: "pred jpos: expected (T, 24, 3), got (10, 23, 3)".
  """
  x = jnp.asarray(x)
  ok = x.ndim == len(spec) and all(
      isinstance(s, str) or d == s for d, s in zip(x.shape, spec)
  )
  if not ok:
    raise ValueError(f"{name}: expected {_fmt_shape(spec)}, got {tuple(x.shape)}")
  return x


def _check_frames(name_a: str, a: jax.Array, name_b: str, b: jax.Array, min_frames: int):
  if a.shape[0] != b.shape[0]:
    raise ValueError(
        f"{name_a} and {name_b}: frame counts differ ({a.shape[0]} vs {b.shape[0]})"
    )
  if a.shape[0] < min_frames:
    raise ValueError(f"{name_a}: need at least {min_frames} frames, got {a.shape[0]}")


# ---------------------------------------------------------------------------------------
# Pose errors.


def _quat_to_mat(quat: jax.Array) -> jax.Array:
  """Rotation matrices of quaternions.

  Args:
    quat: (T, 4) quaternions wxyz; normalised here (so non-unit inputs are fine).

  Returns:
    (T, 3, 3) rotation matrices R, with x_world = R @ x_body.
  """
  q = quat / jnp.linalg.norm(quat, axis=-1, keepdims=True)
  w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
  rows = (
      (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
      (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
      (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
  )
  return jnp.stack([jnp.stack(r, axis=-1) for r in rows], axis=-2)


@jax.jit
def pose_to_transform(pose7: jax.Array) -> jax.Array:
  """Homogeneous transforms of poses.

  Args:
    pose7: (T, 7) position xyz (m) + quaternion wxyz (normalised here).

  Returns:
    (T, 4, 4) transforms [[R, p], [0, 0, 0, 1]] mapping body to world coordinates.
  """
  pose7 = _check_shape("pose7", pose7, ("T", 7))
  rot = _quat_to_mat(pose7[:, 3:])
  top = jnp.concatenate([rot, pose7[:, :3, None]], axis=-1)  # (T, 3, 4)
  bottom = jnp.broadcast_to(
      jnp.array([0.0, 0.0, 0.0, 1.0], dtype=top.dtype), (top.shape[0], 1, 4)
  )
  return jnp.concatenate([top, bottom], axis=-2)


def _rigid_inverse(transform: jax.Array) -> jax.Array:
  """Inverse of (T, 4, 4) rigid transforms: [[R^T, -R^T p], [0, 1]] (exact, no solve)."""
  rot_t = jnp.swapaxes(transform[:, :3, :3], -1, -2)
  pos = -jnp.einsum("tij,tj->ti", rot_t, transform[:, :3, 3])
  top = jnp.concatenate([rot_t, pos[:, :, None]], axis=-1)
  return jnp.concatenate([top, transform[:, 3:, :]], axis=-2)


def _pose_error(name: str, pred: jax.Array, gt: jax.Array) -> jax.Array:
  pred = _check_shape(f"pred {name}", pred, ("T", 7))
  gt = _check_shape(f"gt {name}", gt, ("T", 7))
  _check_frames(f"pred {name}", pred, f"gt {name}", gt, 1)
  rel = pose_to_transform(pred) @ _rigid_inverse(pose_to_transform(gt))
  diff = jnp.eye(4, dtype=rel.dtype) - rel
  return jnp.mean(jnp.sqrt(jnp.sum(diff**2, axis=(-1, -2))))


@jax.jit
def root_error(pred_root: jax.Array, gt_root: jax.Array) -> jax.Array:
  """E_root: mean over frames of ||I - T_pred T_gt^-1||_F (unitless).

  T_pred, T_gt are the 4x4 root transforms of `pose_to_transform`; rotation and
  translation errors mix (a pure 0.1 m offset gives 0.1, a pure 90 degree rotation
  gives 2, translations count in metres). T_gt^-1 is the exact rigid inverse.

  Args:
    pred_root: (T, 7) predicted root pose, xyz (m) + quaternion wxyz.
    gt_root: (T, 7) ground-truth root pose.

  Returns:
    () scalar.
  """
  return _pose_error("root", pred_root, gt_root)


@jax.jit
def cam_error(pred_head: jax.Array, gt_head: jax.Array) -> jax.Array:
  """E_cam: `root_error` applied to the head (camera) poses (unitless).

  Args:
    pred_head: (T, 7) predicted head pose, xyz (m) + quaternion wxyz.
    gt_head: (T, 7) ground-truth head pose.

  Returns:
    () scalar.
  """
  return _pose_error("head", pred_head, gt_head)


# ---------------------------------------------------------------------------------------
# Joint-position errors.


def _check_jpos_pair(pred_jpos, gt_jpos, min_frames: int):
  pred_jpos = _check_shape("pred jpos", pred_jpos, ("T", NUM_JOINTS, 3))
  gt_jpos = _check_shape("gt jpos", gt_jpos, ("T", NUM_JOINTS, 3))
  _check_frames("pred jpos", pred_jpos, "gt jpos", gt_jpos, min_frames)
  return pred_jpos, gt_jpos


@jax.jit
def mpjpe(pred_jpos: jax.Array, gt_jpos: jax.Array) -> jax.Array:
  """E_mpjpe: root-relative mean per-joint position error (mm).

  Each sequence has its own pelvis (joint 0) subtracted per frame; no rotation
  alignment; mean of the L2 distance over all 24 joints (the pelvis, always 0, counts)
  and all frames.

  Args:
    pred_jpos: (T, 24, 3) predicted world joint positions (m).
    gt_jpos: (T, 24, 3) ground-truth world joint positions (m).

  Returns:
    () scalar, mm.
  """
  pred_jpos, gt_jpos = _check_jpos_pair(pred_jpos, gt_jpos, 1)
  # (pred - pred_0) - (gt - gt_0) regrouped as diff - diff_0: no cancellation of
  # metre-scale world coordinates in float32.
  diff = pred_jpos - gt_jpos
  diff_rel = diff - diff[:, PELVIS : PELVIS + 1]
  return jnp.mean(jnp.linalg.norm(diff_rel, axis=-1)) * _M_TO_MM


@jax.jit
def global_mpjpe(pred_jpos: jax.Array, gt_jpos: jax.Array) -> jax.Array:
  """Global MPJPE: mean L2 distance of world joint positions, no pelvis subtraction (mm).

  Args:
    pred_jpos: (T, 24, 3) predicted world joint positions (m).
    gt_jpos: (T, 24, 3) ground-truth world joint positions (m).

  Returns:
    () scalar, mm.
  """
  pred_jpos, gt_jpos = _check_jpos_pair(pred_jpos, gt_jpos, 1)
  return jnp.mean(jnp.linalg.norm(pred_jpos - gt_jpos, axis=-1)) * _M_TO_MM


@jax.jit
def accel_error(pred_jpos: jax.Array, gt_jpos: jax.Array) -> jax.Array:
  """E_acc: acceleration error of world joint positions (mm / frame^2).

  a[t] = x[t-1] - 2 x[t] + x[t+1] for t = 1 .. T-2 (second finite difference, no fps
  scaling), for both sequences; mean over the T-2 frames and 24 joints of
  ||a_pred - a_gt||.

  Args:
    pred_jpos: (T, 24, 3) predicted world joint positions (m), T >= 3.
    gt_jpos: (T, 24, 3) ground-truth world joint positions (m).

  Returns:
    () scalar, mm / frame^2.
  """
  pred_jpos, gt_jpos = _check_jpos_pair(pred_jpos, gt_jpos, 3)

  # The second difference is linear: a_pred - a_gt = a(pred - gt), computed that way
  # to avoid cancelling metre-scale coordinates in float32.
  diff = pred_jpos - gt_jpos
  accel_diff = diff[:-2] - 2 * diff[1:-1] + diff[2:]
  return jnp.mean(jnp.linalg.norm(accel_diff, axis=-1)) * _M_TO_MM


def _toe_skating(toe: jax.Array, root_height: jax.Array) -> jax.Array:
  """Foot skating of one toe trajectory (mm); see `foot_skating`.

  Args:
    toe: (T, 3) world toe position (m).
    root_height: (T,) world pelvis height (m).
  """
  height = toe[:, 2] - jnp.mean(toe[:3, 2])  # grounded on the first 3 frames
  disp = jnp.linalg.norm(toe[1:, :2] - toe[:-1, :2], axis=-1)  # (T-1,)
  h = 0.5 * (height[:-1] + height[1:])  # mean toe height of the pair
  counts = (h < FOOT_HEIGHT_THRESHOLD) & (root_height[1:] > ROOT_HEIGHT_THRESHOLD)
  weighted = jnp.abs(disp * (2.0 - 2.0 ** (h / FOOT_HEIGHT_THRESHOLD)))
  return jnp.sum(jnp.where(counts, weighted, 0.0)) / toe.shape[0] * _M_TO_MM


@jax.jit
def foot_skating(jpos: jax.Array) -> jax.Array:
  """FS: foot skating of one sequence (mm), as the authors compute it.

  Per toe (joints 10 and 11), as in the authors' `compute_foot_sliding`:
    1. z = toe height minus the mean toe height of the first 3 frames (the sequence's
       own grounding, per toe; a toe that starts 10 cm up and stays there has z = 0).
    2. For each consecutive pair (t, t+1): h = (z[t] + z[t+1]) / 2, the MEAN height of
       the pair; d = horizontal (xy) toe displacement between t and t+1.
    3. The pair counts if h < H = 0.033 m and the raw world pelvis height at t+1 (the
       later frame) is > 0.65 m; it adds d * (2 - 2^(h / H)) (weight 1 at h = 0,
       0 at h = H, up to 2 below the grounded floor).
    4. Sum over pairs, divided by the number of FRAMES T (not pairs), times 1000.
  The result is the mean of the two toes.

  Args:
    jpos: (T, 24, 3) world joint positions (m), T >= 2.

  Returns:
    () scalar, mm.
  """
  jpos = _check_shape("jpos", jpos, ("T", NUM_JOINTS, 3))
  if jpos.shape[0] < 2:
    raise ValueError(f"jpos: need at least 2 frames, got {jpos.shape[0]}")
  root_height = jpos[:, PELVIS, 2]
  per_toe = [_toe_skating(jpos[:, j], root_height) for j in TOES]
  return 0.5 * (per_toe[0] + per_toe[1])


# ---------------------------------------------------------------------------------------
# Penetration.


@jax.jit
def penetration(depths: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """PT: mean per-frame penetration beyond a 5 mm tolerance (mm).

  Per frame, sum over contacts c of max(0, depth[t, c] - 0.005); mean over frames.

  Args:
    depths: (T, C) penetration depths (m, positive = penetrating) of humanoid-vs-scene
      contacts (ground and objects; self-contacts excluded by the caller). Unused slots
      are padded with zeros (or anything <= 0.005) or masked out.
    mask: optional (T, C) bool, True where `depths` holds a real contact.

  Returns:
    () scalar, mm.
  """
  depths = _check_shape("depths", depths, ("T", "C"))
  excess = jnp.maximum(depths - PENETRATION_TOLERANCE, 0.0)
  if mask is not None:
    mask = _check_shape("mask", mask, depths.shape)
    excess = jnp.where(mask, excess, 0.0)
  return jnp.mean(jnp.sum(excess, axis=-1)) * _M_TO_MM


def _check_geom_masks(ngeom: int, human_geom_mask, scene_geom_mask):
  human = np.asarray(human_geom_mask, dtype=bool)
  scene = np.asarray(scene_geom_mask, dtype=bool)
  for name, mask in (("human_geom_mask", human), ("scene_geom_mask", scene)):
    if mask.shape != (ngeom,):
      raise ValueError(f"{name}: expected (ngeom,) = ({ngeom},), got {mask.shape}")
  if np.any(human & scene):
    raise ValueError(
        "human_geom_mask and scene_geom_mask overlap at geoms "
        f"{np.flatnonzero(human & scene).tolist()}"
    )
  return human, scene


def contact_depths_from_mjdata(m, d, human_geom_mask, scene_geom_mask) -> np.ndarray:
  """Penetration depths of the human-vs-scene contacts of a C MuJoCo state (numpy, CPU).

  Reads the `d.ncon` active contacts of `d.contact` (run `mujoco.mj_forward` or
  `mj_step` first). A contact counts if one geom is human and the other is scene (either
  order) and it penetrates (dist < 0); its depth is -dist. The `exclude` flag is ignored:
  a contact inside the gap still penetrates geometrically.

  Args:
    m: `mujoco.MjModel`.
    d: `mujoco.MjData` after collision detection.
    human_geom_mask: (ngeom,) bool, True for humanoid geoms.
    scene_geom_mask: (ngeom,) bool, True for ground and object geoms; disjoint from
      `human_geom_mask`.

  Returns:
    (n,) float64 depths (m, > 0), n = number of penetrating human-scene contacts.
    Stack frames with `pad_depths`.
  """
  human, scene = _check_geom_masks(m.ngeom, human_geom_mask, scene_geom_mask)
  ncon = int(d.ncon)
  dist = np.asarray(d.contact.dist[:ncon], dtype=np.float64)
  geom = np.asarray(d.contact.geom[:ncon], dtype=np.int64).reshape(ncon, 2)
  g1, g2 = geom[:, 0], geom[:, 1]
  pair = (human[g1] & scene[g2]) | (human[g2] & scene[g1])
  return -dist[pair & (dist < 0)]


def pad_depths(per_frame: Sequence[np.ndarray], num_contacts: int | None = None) -> np.ndarray:
  """Stacks per-frame depth lists into the zero-padded (T, C) array `penetration` takes.

  Args:
    per_frame: T arrays of shape (n_t,), e.g. from `contact_depths_from_mjdata`.
    num_contacts: C; defaults to max n_t (at least 1).

  Returns:
    (T, C) float64, zeros in the unused slots.
  """
  width = max([len(x) for x in per_frame] + [1]) if num_contacts is None else num_contacts
  out = np.zeros((len(per_frame), width))
  for t, x in enumerate(per_frame):
    if len(x) > width:
      raise ValueError(f"per_frame[{t}]: {len(x)} contacts exceed num_contacts={width}")
    out[t, : len(x)] = x
  return out


def _mjx_contact(d):
  """The `Contact` of an mjx Data (mujoco >= 3.3 keeps it on `d._impl`)."""
  impl = getattr(d, "_impl", None)
  contact = getattr(impl, "contact", None) if impl is not None else None
  return d.contact if contact is None else contact


def contact_depths_from_mjx(m, d, human_geom_mask, scene_geom_mask) -> jax.Array:
  """Penetration depths of the human-vs-scene contacts of an MJX state (jax, jit-able).

  MJX holds a fixed number of contact slots; slots that do not collide have
  dist >= 0 (make_data fills 0, collision fills the true distance, put_data pads with
  1e10), and `efc_address` is a static map, so it does not flag activity. A slot counts
  if it penetrates (dist < 0) and pairs a human geom with a scene geom (either order);
  its depth is -dist, other slots give 0.

  Args:
    m: `mujoco.mjx.Model` (or `mujoco.MjModel`), used for `ngeom` only.
    d: `mujoco.mjx.Data` after collision (`mjx.forward` / `mjx.step`, or `mjx.put_data`).
    human_geom_mask: (ngeom,) bool numpy array (static), True for humanoid geoms.
    scene_geom_mask: (ngeom,) bool numpy array (static), True for ground / object geoms.

  Returns:
    (ncon,) depths (m), 0 where the slot does not count; one row of `penetration`'s
    (T, C) input.
  """
  human, scene = _check_geom_masks(m.ngeom, human_geom_mask, scene_geom_mask)
  contact = _mjx_contact(d)
  geom = getattr(contact, "geom", None)
  if geom is None:  # older mjx: only geom1 / geom2
    geom = jnp.stack([contact.geom1, contact.geom2], axis=-1)
  g1, g2 = geom[..., 0], geom[..., 1]
  human, scene = jnp.asarray(human), jnp.asarray(scene)
  pair = (human[g1] & scene[g2]) | (human[g2] & scene[g1])
  dist = contact.dist
  return jnp.where(pair & (dist < 0), -dist, jnp.zeros_like(dist))


# ---------------------------------------------------------------------------------------
# Interaction success. Each returns a () bool array; a fall (or fail-safe reset) is 0.


def _check_fell(fell) -> jax.Array:
  return _check_shape("fell", jnp.asarray(fell, dtype=bool), ())


@jax.jit
def sit_success(chair_touch_pelvis_hips_torso: jax.Array, fell) -> jax.Array:
  """Sit succeeds if the chair touches the pelvis, a hip or the trunk in any frame.

  (`egokin.evaluation.SIT_BODIES`: pelvis, hips, torso and spine, as the
  authors' script counts.)

  Args:
    chair_touch_pelvis_hips_torso: (T,) bool, chair in contact with pelvis / hips /
      torso at frame t.
    fell: () bool, the humanoid fell (or the fail-safe reset fired).

  Returns:
    () bool.
  """
  touch = _check_shape("chair_touch_pelvis_hips_torso", chair_touch_pelvis_hips_torso, ("T",))
  return jnp.any(touch.astype(bool)) & ~_check_fell(fell)


@jax.jit
def push_displacement(box_pos: jax.Array) -> jax.Array:
  """() the box's largest 3-D distance from its first position (m), over
  frames of `box_pos` (T, 3): what `push_success` thresholds."""
  box_pos = _check_shape("box_pos", box_pos, ("T", 3))
  return jnp.max(jnp.linalg.norm(box_pos - box_pos[:1], axis=-1))


@jax.jit
def push_success(box_pos: jax.Array, fell) -> jax.Array:
  """Push succeeds if the box moved more than 0.1 m from where it started.

  Displacement = max over frames of ||box_pos[t] - box_pos[0]|| (3-D), the
  authors' evaluation script's rule: moved away and back still counts.

  Args:
    box_pos: (T, 3) box position (m).
    fell: () bool.

  Returns:
    () bool.
  """
  moved = push_displacement(box_pos)
  return (moved > PUSH_MIN_DISPLACEMENT) & ~_check_fell(fell)


@jax.jit
def final_head_error(pred_head_pos: jax.Array, gt_head_pos: jax.Array
                     ) -> jax.Array:
  """() the 3-D head error at the last frame (m): what `avoid_success`
  thresholds."""
  pred = _check_shape("pred_head_pos", pred_head_pos, ("T", 3))
  gt = _check_shape("gt_head_pos", gt_head_pos, ("T", 3))
  _check_frames("pred_head_pos", pred, "gt_head_pos", gt, 1)
  return jnp.linalg.norm(pred[-1] - gt[-1])


@jax.jit
def avoid_success(
    obstacle_touch: jax.Array, pred_head_pos: jax.Array, gt_head_pos: jax.Array, fell
) -> jax.Array:
  """Avoid succeeds with no obstacle contact and a final 3-D head error below 0.5 m.

  Args:
    obstacle_touch: (T,) bool, humanoid touches the obstacle at frame t.
    pred_head_pos: (T, 3) simulated head position (m).
    gt_head_pos: (T, 3) ground-truth head position (m).
    fell: () bool.

  Returns:
    () bool.
  """
  touch = _check_shape("obstacle_touch", obstacle_touch, ("T",))
  head_error = final_head_error(pred_head_pos, gt_head_pos)
  return ~jnp.any(touch.astype(bool)) & (head_error < AVOID_MAX_HEAD_ERROR) & ~_check_fell(fell)


@jax.jit
def pelvis_rise(pelvis_height: jax.Array) -> jax.Array:
  """() max over frames of pelvis_height (T,) - pelvis_height[0] (m): what
  `step_success` thresholds."""
  height = _check_shape("pelvis_height", pelvis_height, ("T",))
  return jnp.max(height) - height[0]


@jax.jit
def step_success(foot_touch_platform: jax.Array, pelvis_height: jax.Array, fell) -> jax.Array:
  """Step succeeds if a foot touches the platform and the pelvis rises > 0.1 m.

  Rise = max over frames of pelvis_height - pelvis_height[0] (at any frame, so stepping
  up and back down still counts).

  Args:
    foot_touch_platform: (T,) bool, a foot touches the platform at frame t.
    pelvis_height: (T,) pelvis height (m).
    fell: () bool.

  Returns:
    () bool.
  """
  touch = _check_shape("foot_touch_platform", foot_touch_platform, ("T",))
  rise = pelvis_rise(pelvis_height)
  return jnp.any(touch.astype(bool)) & (rise > STEP_MIN_PELVIS_RISE) & ~_check_fell(fell)


SUCCESS_FNS: dict[str, Callable[..., jax.Array]] = {
    "sit": sit_success,
    "push": push_success,
    "avoid": avoid_success,
    "step": step_success,
}


def interaction_success(action: str, **signals) -> jax.Array:
  """Dispatches to the success function of `action` ("sit", "push", "avoid", "step").

  Args:
    action: action name.
    **signals: the keyword arguments of that function, e.g.
      `interaction_success("push", box_pos=pos, fell=False)`.

  Returns:
    () bool.

  Raises:
    ValueError: unknown action, or missing / unexpected signals.
  """
  if action not in SUCCESS_FNS:
    raise ValueError(f"unknown action {action!r}; expected one of {sorted(SUCCESS_FNS)}")
  fn = SUCCESS_FNS[action]
  expected = list(inspect.signature(fn).parameters)
  missing = [k for k in expected if k not in signals]
  unexpected = sorted(set(signals) - set(expected))
  if missing or unexpected:
    raise ValueError(
        f"{action} success: expected signals {expected}; "
        f"missing {missing}, unexpected {unexpected}"
    )
  return fn(**signals)


# ---------------------------------------------------------------------------------------
# All pose metrics of one sequence.


def _all_metrics(pred_root, gt_root, pred_jpos, gt_jpos, pred_head, gt_head):
  out = {
      "root_error": root_error(pred_root, gt_root),
      "mpjpe": mpjpe(pred_jpos, gt_jpos),
      "global_mpjpe": global_mpjpe(pred_jpos, gt_jpos),
      "accel_error": accel_error(pred_jpos, gt_jpos),
      "foot_skating": foot_skating(pred_jpos),
      "foot_skating_gt": foot_skating(gt_jpos),
  }
  if pred_head is not None:
    out["cam_error"] = cam_error(pred_head, gt_head)
  return out


_all_metrics_jit = jax.jit(_all_metrics)


def compute_all(pred: dict, gt: dict) -> dict[str, float]:
  """All pose metrics of one sequence, as Python floats (host function, not jit-able).

  Args:
    pred: {"root": (T, 7), "jpos": (T, 24, 3), optional "head": (T, 7)}, prediction.
    gt: the same keys, ground truth.

  Returns:
    {"root_error", "mpjpe", "global_mpjpe", "accel_error", "foot_skating" (of pred),
    "foot_skating_gt"} plus "cam_error" when both `pred` and `gt` have "head".
    Units as in the metric functions (mm, mm / frame^2, unitless).

  Raises:
    ValueError: a missing key or a wrong shape.
  """
  for name, seq in (("pred", pred), ("gt", gt)):
    for key in ("root", "jpos"):
      if key not in seq:
        raise ValueError(f"{name}: missing key {key!r}")
  has_head = "head" in pred and "head" in gt
  keys = ("root", "jpos", "head") if has_head else ("root", "jpos")
  specs = {"root": ("T", 7), "jpos": ("T", NUM_JOINTS, 3), "head": ("T", 7)}
  # Checked eagerly for clear messages (under jit they would surface inside a trace).
  frames = {}
  for name, seq in (("pred", pred), ("gt", gt)):
    for key in keys:
      frames[f"{name} {key}"] = _check_shape(f"{name} {key}", seq[key], specs[key]).shape[0]
  if len(set(frames.values())) != 1:
    raise ValueError(f"frame counts differ: {frames}")
  if frames["pred root"] < 3:
    raise ValueError(f"need at least 3 frames, got {frames['pred root']}")
  heads = (pred["head"], gt["head"]) if has_head else (None, None)
  out = _all_metrics_jit(pred["root"], gt["root"], pred["jpos"], gt["jpos"], *heads)
  return {k: float(v) for k, v in out.items()}
