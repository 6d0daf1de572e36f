"""The kinematic policy's transforms: T_AC (agent-centric input) and T_finite.

Pure jax.numpy, written for one frame (vmap at the edge). Only the
functions' config flags `use_features`, `use_object`, `use_camera` and
`feature_dim` are read (a `KinPolicyConfig`, or anything with them).

Frames. The agent's heading frame at time t is the root's heading
(`rotations.heading_quat`, a yaw about world +z) placed at the root; the
camera reference of the init model is the heading frame of the first camera
pose placed at its xy (z = 0 on the floor). Positions in a heading frame are
R_yaw^T (p - origin); orientations yaw^-1 q, as 6-D (first two matrix
columns). Everything but the root height is therefore unchanged when the
pose and the whole scene (camera, object) turn about world z and move.

Inputs of one frame (`inputs_next`: the observations of frame t+1):

  features       (D,)   image feature phi_{t+1} (D = cfg.feature_dim)
  cam_pose       (7,)   camera pose at t+1, xyz + wxyz (world)
  cam_pose_prev  (7,)   camera pose at t
  obj_pose       (7,)   main object's estimated pose at t+1 (world)
  obj_class      ()     int32 class id (sit/chair 0, push/box 1, avoid 2,
                        step 3), -1 for none
  action         (4,)   action one-hot (zeros for plain locomotion)

A zero quaternion in a camera or object pose means "absent": its block is
zero. Keys of disabled inputs may be left out.

c_t = agent_centric_input(qpos_t, inputs_next, cfg), in this order:

  [0:6]     root orientation without heading, 6-D
  [6]       root height (m, world z)
  [7:76]    the 69 hinge angles of q_t (rad)
  features  (D)  phi_{t+1}                                  if use_features
  object    (13) class one-hot (4), position (3) and 6-D    if use_object
                 orientation in the agent's heading frame
  camera    (15) next-vs-current camera: linear (3, m/s) and if use_camera
                 angular (3, rad/s) velocity in the current camera frame
                 (displacement / dt, rotation vector / dt); next camera in
                 the agent's heading frame: position (3), 6-D (6)
  action    (4)

The action a_t of the per-step model (D_a = 82, `action_size`):

  [0:3]    root linear velocity, heading frame of q_t (m/s)
  [3:6]    root angular velocity, heading frame of q_t (rad/s)
  [6:12]   next root orientation without heading, 6-D
  [12]     next root height (m)
  [13:82]  next hinge angles (rad)

`integrate` (T_finite) moves the root xy by dt * v, turns the root by the
rotation vector dt * w (on the quaternion) and keeps the heading of the
result, whose tilt and roll come from the 6-D part; height and hinge angles
are taken as they are. The linear z velocity and the tilt part of w do not
move the pose (height and orientation are absolute, so they cannot drift):
they are the finite-difference root velocities, supervised as such. Slices
[6:82] follow the pose part c_t[0:76] of the input (the policy's residual).
"""

from __future__ import annotations

import jax.numpy as jnp

from egokin import rotations as rot
from egokin.model import smpl_constants as C

DT = 1.0 / 30.0  # s, one frame at 30 fps
NUM_HINGES = C.NU  # 69
NUM_CLASSES = len(C.ACTIONS)  # 4
POSE_SIZE = 6 + 1 + NUM_HINGES  # 76: the pose part of c_t and of a_t
OBJECT_SIZE = NUM_CLASSES + 3 + 6  # 13
CAMERA_SIZE = 6 + 3 + 6  # 15
ACTION_SIZE = 6 + POSE_SIZE  # 82
# Init model: per-frame context and output sizes (see `context_input`).
INIT_OUTPUT_SIZE = 3 + 6 + NUM_HINGES + C.NV  # 153

_VALID_QUAT = 1e-6  # quaternions with a smaller norm mean "absent"
_IDENTITY = (1.0, 0.0, 0.0, 0.0)


def action_size(cfg=None) -> int:
  """D_a, the per-step action size (82; no config field changes it)."""
  del cfg
  return ACTION_SIZE


def input_size(cfg) -> int:
  """D_c, the size of `agent_centric_input` under `cfg`'s flags."""
  return (POSE_SIZE + cfg.feature_dim * cfg.use_features
          + OBJECT_SIZE * cfg.use_object + CAMERA_SIZE * cfg.use_camera
          + NUM_CLASSES)


def context_size(cfg) -> int:
  """Per-frame input size of the init model (`context_input`)."""
  return (cfg.feature_dim * cfg.use_features + OBJECT_SIZE * cfg.use_object
          + (9 + 6) * cfg.use_camera + NUM_CLASSES)


# ----------------------------------------------------------------------------
# Frames.


def _valid(q):
  """(...,) bool: the quaternion (..., 4) is present (nonzero)."""
  return jnp.sum(q * q, axis=-1) > _VALID_QUAT**2


def _safe_quat(q):
  """Unit quaternion of q, identity where q is absent."""
  ident = jnp.asarray(_IDENTITY, q.dtype)
  return jnp.where(_valid(q)[..., None], rot.quat_normalize(q), ident)


def heading_frame(qpos):
  """Agent frame of a pose: (origin (..., 3) = root, yaw quat (..., 4))."""
  return qpos[..., 0:3], rot.heading_quat(rot.quat_normalize(qpos[..., 3:7]))


def in_frame(origin, yaw, pose):
  """A world pose (..., 7) in a frame -> (position (..., 3), 6-D (..., 6))."""
  pos = rot.quat_rotate_inv(yaw, pose[..., 0:3] - origin)
  quat = rot.quat_mul(rot.quat_conj(yaw), _safe_quat(pose[..., 3:7]))
  return pos, rot.quat_to_rot6d(quat)


def object_in_agent_frame(qpos, obj_pose):
  """Object pose relative to the agent: (position (..., 3) m, 6-D (..., 6)).

  Position R_yaw^T (p_obj - p_root), orientation yaw^-1 q_obj, with yaw the
  root's heading (the quantities of Eq. 2's object terms).
  """
  origin, yaw = heading_frame(qpos)
  return in_frame(origin, yaw, obj_pose)


def root_rot6d(qpos):
  """6-D (..., 6) of the root orientation without its heading."""
  return rot.quat_to_rot6d(rot.remove_heading(
      rot.quat_normalize(qpos[..., 3:7])))


def _class_one_hot(obj_class):
  return (jnp.arange(NUM_CLASSES) == obj_class[..., None]).astype(jnp.float32)


def _object_block(origin, yaw, obj_pose, obj_class):
  """(..., 13): one-hot, position, 6-D; zeros without an object."""
  present = (obj_class >= 0) & _valid(obj_pose[..., 3:7])
  pos, r6 = in_frame(origin, yaw, obj_pose)
  block = jnp.concatenate([_class_one_hot(obj_class), pos, r6], axis=-1)
  return jnp.where(present[..., None], block, 0.0)


def camera_delta(cam_prev, cam_next, dt=DT):
  """(..., 6) camera motion from cam_prev to cam_next, in cam_prev's frame.

  Linear (p_next - p_prev) / dt rotated into the frame of cam_prev (m/s),
  then the rotation vector of q_prev^-1 q_next over dt (rad/s). Zero when
  either pose is absent.
  """
  q0, q1 = _safe_quat(cam_prev[..., 3:7]), _safe_quat(cam_next[..., 3:7])
  lin = rot.quat_rotate_inv(q0, cam_next[..., 0:3] - cam_prev[..., 0:3]) / dt
  ang = rot.local_angular_velocity(q0, q1, dt)
  present = _valid(cam_prev[..., 3:7]) & _valid(cam_next[..., 3:7])
  return jnp.where(present[..., None], jnp.concatenate([lin, ang], -1), 0.0)


# ----------------------------------------------------------------------------
# T_AC.


def agent_centric_input(qpos_t, inputs_next, cfg):
  """T_AC: the per-step model's input c_t (D_c,) (see the module docstring).

  Args:
    qpos_t: (76,) current pose (kinematic or simulated).
    inputs_next: the observations of frame t+1 (module docstring).
    cfg: flags use_features / use_object / use_camera and feature_dim.

  Returns:
    (D_c,) float32, D_c = `input_size(cfg)`.
  """
  qpos_t = jnp.asarray(qpos_t, jnp.float32)
  origin, yaw = heading_frame(qpos_t)
  parts = [root_rot6d(qpos_t), qpos_t[..., 2:3], qpos_t[..., 7:]]
  if cfg.use_features:
    f = jnp.asarray(inputs_next["features"], jnp.float32)
    if f.shape[-1] != cfg.feature_dim:
      raise ValueError(f"inputs 'features': expected shape (..., "
                       f"{cfg.feature_dim}), got {f.shape}")
    parts.append(f)
  if cfg.use_object:
    parts.append(_object_block(
        origin, yaw, jnp.asarray(inputs_next["obj_pose"], jnp.float32),
        jnp.asarray(inputs_next["obj_class"], jnp.int32)))
  if cfg.use_camera:
    cam = jnp.asarray(inputs_next["cam_pose"], jnp.float32)
    prev = jnp.asarray(inputs_next["cam_pose_prev"], jnp.float32)
    pos, r6 = in_frame(origin, yaw, cam)
    present = _valid(cam[..., 3:7])[..., None]
    parts += [camera_delta(prev, cam), jnp.where(present, pos, 0.0),
              jnp.where(present, r6, 0.0)]
  parts.append(jnp.asarray(inputs_next["action"], jnp.float32))
  return jnp.concatenate(parts, axis=-1)


# ----------------------------------------------------------------------------
# T_finite and its inverse.


def integrate(qpos_t, action, dt=DT):
  """T_finite: the next pose (76,) from the current one and an action (82,).

  See the module docstring for the action layout. The root quaternion of
  the result is canonical (w >= 0).
  """
  qpos_t = jnp.asarray(qpos_t, jnp.float32)
  p, q = qpos_t[..., 0:3], rot.quat_normalize(qpos_t[..., 3:7])
  yaw = rot.heading_quat(q)
  v = rot.quat_rotate(yaw, action[..., 0:3])
  w = rot.quat_rotate(yaw, action[..., 3:6])
  turned = rot.quat_mul(rot.axis_angle_to_quat(dt * w), q)
  tilt = rot.remove_heading(rot.rot6d_to_quat(action[..., 6:12]))
  q_next = rot.quat_normalize(rot.quat_mul(rot.heading_quat(turned), tilt))
  q_next = jnp.where(q_next[..., :1] < 0, -q_next, q_next)
  xy = p[..., 0:2] + dt * v[..., 0:2]
  return jnp.concatenate([xy, action[..., 12:13], q_next, action[..., 13:]],
                         axis=-1)


def action_from_poses(qpos_t, qpos_next, dt=DT):
  """The action (82,) that `integrate` maps from qpos_t to qpos_next.

  Velocities are the forward differences of the root: (p' - p) / dt and the
  world rotation vector of q' q^-1 over dt, both in the heading frame of q.
  """
  p0, q0 = qpos_t[..., 0:3], rot.quat_normalize(qpos_t[..., 3:7])
  p1, q1 = qpos_next[..., 0:3], rot.quat_normalize(qpos_next[..., 3:7])
  yaw = rot.heading_quat(q0)
  v = rot.quat_rotate_inv(yaw, (p1 - p0) / dt)
  w = rot.quat_rotate_inv(yaw, rot.angular_velocity(q0, q1, dt))
  return jnp.concatenate([v, w, root_rot6d(qpos_next), p1[..., 2:3],
                          qpos_next[..., 7:]], axis=-1)


# ----------------------------------------------------------------------------
# The init model's context and output.


def camera_reference(cam_pose0):
  """Init reference frame of the first camera pose: (origin (3,), yaw (4,)).

  Origin (x, y, 0) under the camera, yaw its heading; the world frame when
  the camera pose is absent.
  """
  q = _safe_quat(cam_pose0[..., 3:7])
  origin = jnp.concatenate([cam_pose0[..., 0:2],
                            jnp.zeros_like(cam_pose0[..., 2:3])], -1)
  return origin, rot.heading_quat(q)


def context_input(context, cfg):
  """Per-frame inputs (T, D_init) of the init model from a take's context.

  Args:
    context: the inputs dict with a leading time axis (T, ...).
    cfg: flags as in `agent_centric_input`.

  Returns:
    (T, context_size(cfg)): features; object one-hot, pose in the camera
    reference (3 + 6); camera pose in the reference (3 + 6) and camera
    motion since the previous frame (6, `camera_delta`); action one-hot.
  """
  origin, yaw = camera_reference(
      jnp.asarray(context["cam_pose"], jnp.float32)[0])
  parts = []
  if cfg.use_features:
    parts.append(jnp.asarray(context["features"], jnp.float32))
  if cfg.use_object:
    parts.append(_object_block(
        origin, yaw, jnp.asarray(context["obj_pose"], jnp.float32),
        jnp.asarray(context["obj_class"], jnp.int32)))
  if cfg.use_camera:
    cam = jnp.asarray(context["cam_pose"], jnp.float32)
    prev = jnp.asarray(context["cam_pose_prev"], jnp.float32)
    pos, r6 = in_frame(origin, yaw, cam)
    parts += [pos, r6, camera_delta(prev, cam)]
  parts.append(jnp.asarray(context["action"], jnp.float32))
  return jnp.concatenate(parts, axis=-1)


def init_output_prior():
  """(153,) added to the init MLP's output: the upright rest pose."""
  prior = jnp.zeros(INIT_OUTPUT_SIZE, jnp.float32)
  return prior.at[2].set(C.STANDING_ROOT_HEIGHT).at[3].set(1.0).at[7].set(1.0)


def init_state_from_output(out, cam_pose0):
  """(qpos0 (76,), qvel0 (75,)) in the world from the init output (153,).

  Output layout, in the camera reference (`camera_reference`): root
  position (3), root orientation 6-D (6), hinge angles (69), then qvel as
  in the dataset (root linear velocity, here in the reference axes; root
  angular velocity in the root frame; 69 hinge velocities).
  """
  origin, yaw = camera_reference(cam_pose0)
  pos = origin + rot.quat_rotate(yaw, out[..., 0:3])
  quat = rot.quat_mul(yaw, rot.rot6d_to_quat(out[..., 3:9]))
  quat = jnp.where(quat[..., :1] < 0, -quat, quat)
  qpos = jnp.concatenate([pos, quat, out[..., 9:78]], -1)
  vel = out[..., 78:]
  qvel = jnp.concatenate([rot.quat_rotate(yaw, vel[..., 0:3]), vel[..., 3:]],
                         -1)
  return qpos, qvel
