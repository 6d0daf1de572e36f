"""The motion kinds: walk, run, crouch (locomotion) and sit, step, push, avoid.

Each `make_<kind>(rng, min_seconds, max_seconds)` samples a style and a scene
layout from the numpy Generator, builds a root track and a `body.Plan`, and
returns a `Motion` (qpos plus the objects and their per-frame poses). All
randomness comes from `rng`, so a seed fixes the clip.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from egokin.model import humanoid
from egokin.model import objects as objs
from egokin.model import smpl_constants as C
from egokin.motion.synth import body, gait, ik

KINDS = ("walk", "run", "crouch", "sit", "step", "push", "avoid")
ACTION_OF = {"walk": "none", "run": "none", "crouch": "none", "sit": "sit",
             "step": "step", "push": "push", "avoid": "avoid"}
# Pelvis keeps this far (m) from the obstacle's surface in `avoid`.
AVOID_BODY_RADIUS = 0.42
SIT_SINK = 0.002  # seated bodies rest 2 mm into the seat (5 mm is free)


@dataclasses.dataclass(frozen=True)
class Motion:
  """A synthesized take before it becomes a MotionClip."""

  kind: str
  qpos: np.ndarray  # (T, 76)
  obj_names: tuple[str, ...] = ()
  obj_pose: np.ndarray | None = None  # (T, K, 7)
  terrain: object = gait.flat_terrain


# ---------------------------------------------------------------------------
# Shared pieces.


def sample_style(rng: np.random.Generator, kind: str) -> gait.Style:
  u = rng.uniform
  if kind == "run":
    return gait.Style(
        cadence=u(1.6, 2.0), step_length=u(0.95, 1.2), v_ref=3.0,
        place=u(0.45, 0.5), duty=u(0.36, 0.42), step_width=u(0.10, 0.15),
        toe_out=u(0.0, 0.08), clearance=u(0.10, 0.15), heel_off=u(0.7, 1.0),
        pelvis_drop=u(0.05, 0.08), bob=u(0.02, 0.035), sway=u(0.005, 0.015),
        pelvis_yaw=u(0.05, 0.1), pelvis_roll=u(0.01, 0.04),
        pelvis_pitch=u(0.08, 0.15), trunk_lean=u(0.05, 0.12),
        arm_swing=u(0.45, 0.7), arm_lower=u(1.30, 1.45), elbow=u(1.2, 1.5),
        elbow_swing=u(0.1, 0.3), running=True)
  slow = kind in ("crouch", "step", "push", "sit")
  return gait.Style(
      cadence=u(1.3, 1.7), step_length=u(0.6, 0.72) if not slow else
      u(0.5, 0.62), place=u(0.38, 0.45), duty=u(0.6, 0.66),
      step_width=u(0.15, 0.24), toe_out=u(0.0, 0.14), clearance=u(0.05, 0.08),
      heel_off=u(0.6, 0.9), pelvis_drop=u(0.02, 0.05), bob=u(0.008, 0.02),
      sway=u(0.01, 0.03), pelvis_yaw=u(0.03, 0.08), pelvis_roll=u(0.01, 0.04),
      pelvis_pitch=u(0.0, 0.08), trunk_lean=u(-0.02, 0.08),
      arm_swing=u(0.1, 0.45), arm_lower=u(1.33, 1.48), elbow=u(0.15, 0.5),
      elbow_swing=u(0.05, 0.35))


def smooth_noise(rng: np.random.Generator, n: int, amp: float,
                 sigma_s: float = 1.0) -> np.ndarray:
  """(n,) smooth zero-mean noise of peak ~amp."""
  x = gait.gaussian_blur(rng.standard_normal(n + 200), sigma_s * gait.FPS)
  x = x[100:100 + n]
  return amp * x / max(np.abs(x).max(), 1e-9)


def arm_swing_from_feet(feet: dict, yaw: np.ndarray, style: gait.Style
                        ) -> dict[str, np.ndarray]:
  """Each arm swings forward with the opposite foot (rad, + forward)."""
  fwd = ik.forward_of(yaw)
  rel = np.sum((feet["R"].ankle[:, :2] - feet["L"].ankle[:, :2]) * fwd, -1)
  ref = 0.35 if not style.running else 0.6
  x = gait.gaussian_blur(np.clip(rel / ref, -1.0, 1.0), 2)
  return {"L": style.arm_swing * x, "R": -style.arm_swing * x}


def locomotion_plan(rng: np.random.Generator, track: gait.RootTrack,
                    style: gait.Style, terrain=gait.flat_terrain, adjust=None,
                    height: np.ndarray | None = None,
                    lean: np.ndarray | None = None) -> body.Plan:
  """Feet, pelvis, trunk, head and arms for a root track."""
  n = track.num_frames
  phase = gait.gait_phase(track, style, rng.uniform(0.0, 2.0))
  stances = gait.plan_footsteps(track, style, phase, terrain, adjust)
  feet = gait.foot_trajectories(stances, style, n, terrain)
  pelvis_pos, pelvis_rot = gait.pelvis_trajectory(
      track, style, phase, feet, height=height,
      extra_pitch=None if lean is None else 0.4 * lean)
  swing = arm_swing_from_feet(feet, track.yaw, style)
  elbow = {s: style.elbow + style.elbow_swing * np.maximum(swing[s], 0.0)
           / max(style.arm_swing, 1e-6) for s in gait.SIDES}
  act = gait.gaussian_blur(np.clip(gait.speed_of(track) / 0.6, 0, 1), 4)
  trunk = style.trunk_lean * (0.5 + 0.5 * act)
  if lean is not None:
    trunk = trunk + 0.6 * lean
  mid = 2.0 * style.duty * style.place
  twist = -0.8 * style.pelvis_yaw * np.sin(np.pi * (phase - mid)) * act
  return body.Plan(
      pelvis_pos=pelvis_pos, pelvis_rot=pelvis_rot, feet=feet,
      trunk_pitch=trunk, trunk_yaw=twist,
      head_pitch=smooth_noise(rng, n, 0.08, 1.5),
      head_yaw=smooth_noise(rng, n, 0.3, 1.5),
      arm_swing=swing, arm_lower=np.full(n, style.arm_lower), elbow=elbow)


def random_waypoints(rng: np.random.Generator, start_xy, yaw: float,
                     n: int, leg: tuple[float, float],
                     max_turn: float) -> np.ndarray:
  """`n` waypoints wandering from `start_xy`, heading `yaw` +- max_turn each."""
  pts, p, h = [], np.asarray(start_xy, np.float64), yaw
  for _ in range(n):
    h = h + rng.uniform(-max_turn, max_turn)
    p = p + rng.uniform(*leg) * ik.forward_of(h)
    pts.append(p)
  return np.asarray(pts)


def _pad_to(track: gait.RootTrack, seconds: float) -> gait.RootTrack:
  return gait.hold(track, max(seconds - track.num_frames / gait.FPS, 0.0))


# ---------------------------------------------------------------------------
# Locomotion.


def make_walk(rng, min_seconds=6.0, max_seconds=12.0, running=False):
  kind = "run" if running else "walk"
  style = sample_style(rng, kind)
  goal = rng.uniform(min_seconds, max_seconds)
  track = gait.start_track(rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi))
  track = gait.hold(track, rng.uniform(0.3, 1.0))
  v_lo, v_hi = (2.0, 3.6) if running else (0.7, 1.7)
  while track.num_frames / gait.FPS < goal - 2.0:
    n_wp = int(rng.integers(2, 5))
    wp = random_waypoints(rng, track.xy[-1], track.yaw[-1], n_wp,
                          (1.5, 4.0) if running else (1.0, 2.5),
                          np.radians(50))
    speeds = rng.uniform(v_lo, v_hi, size=int(rng.integers(1, 4)))
    track = gait.walk(track, wp, speeds, accel=rng.uniform(0.8, 1.6) if not
                      running else rng.uniform(1.5, 2.5),
                      lateral_accel=2.5 if running else 1.2)
    track = gait.hold(track, rng.uniform(0.2, 1.0))
    if rng.uniform() < 0.5:
      track = gait.turn(track, rng.choice([-1, 1]) * rng.uniform(0.5, 2.5),
                        rng.uniform(1.5, 2.5))
      track = gait.hold(track, rng.uniform(0.2, 0.6))
  track = _pad_to(track, min_seconds)
  plan = locomotion_plan(rng, track, style)
  return Motion(kind, body.assemble(plan))


def make_run(rng, min_seconds=6.0, max_seconds=12.0):
  return make_walk(rng, min_seconds, max_seconds, running=True)


def make_crouch(rng, min_seconds=6.0, max_seconds=12.0):
  """Stand, crouch down, crouch-walk a curved path, stop, stand up."""
  style = sample_style(rng, "crouch")
  track = gait.start_track(rng.uniform(-1, 1, 2), rng.uniform(-np.pi, np.pi))
  track = gait.hold(track, rng.uniform(0.8, 1.5))
  down_at = track.num_frames
  track = gait.hold(track, rng.uniform(0.8, 1.2))
  wp = random_waypoints(rng, track.xy[-1], track.yaw[-1],
                        int(rng.integers(2, 4)), (0.8, 1.6), np.radians(45))
  track = gait.walk(track, wp, rng.uniform(0.35, 0.75), accel=0.6)
  track = gait.hold(track, rng.uniform(0.5, 1.0))
  up_at = track.num_frames
  track = gait.hold(track, 1.5)
  track = _pad_to(track, min_seconds)
  n = track.num_frames
  depth = rng.uniform(0.18, 0.34)
  t = np.arange(n)
  w = gait.smoothstep((t - down_at) / 30.0) - gait.smoothstep((t - up_at) / 30.0)
  height = C.STANDING_ROOT_HEIGHT - style.pelvis_drop - depth * w
  lean = rng.uniform(0.25, 0.5) * w
  plan = locomotion_plan(rng, track, style, height=height, lean=lean)
  return Motion("crouch", body.assemble(plan))


# ---------------------------------------------------------------------------
# Objects.


def object_pose(xy, yaw: float, z: float = 0.0) -> np.ndarray:
  """(7,) base pose at `xy` (m) turned by `yaw` (rad) about +z."""
  return np.array([xy[0], xy[1], z, np.cos(yaw / 2), 0.0, 0.0,
                   np.sin(yaw / 2)])


def to_world(center, yaw: float, local) -> np.ndarray:
  """Object-frame xy (..., 2) -> world xy."""
  local = np.asarray(local, np.float64)
  c, s = np.cos(yaw), np.sin(yaw)
  return np.asarray(center) + np.stack(
      [c * local[..., 0] - s * local[..., 1],
       s * local[..., 0] + c * local[..., 1]], -1)


def to_local(center, yaw: float, xy) -> np.ndarray:
  d = np.asarray(xy, np.float64) - np.asarray(center)
  c, s = np.cos(yaw), np.sin(yaw)
  return np.stack([c * d[..., 0] + s * d[..., 1],
                   -s * d[..., 0] + c * d[..., 1]], -1)


def _const_pose(pose: np.ndarray, n: int) -> np.ndarray:
  return np.repeat(pose[None, None], n, 0)


def make_avoid(rng, min_seconds=6.0, max_seconds=12.0):
  """Walk past the obstacle on a path curving around it."""
  style = sample_style(rng, "avoid")
  center = rng.uniform(-1.0, 1.0, 2)
  axis_yaw = rng.uniform(-np.pi, np.pi)
  half = rng.uniform(2.5, 3.5)
  side = rng.choice([-1.0, 1.0])
  sigma = rng.uniform(0.7, 1.1)
  l0, l1 = rng.uniform(-0.3, 0.3, 2)
  need = objs.OBSTACLE_RADIUS + AVOID_BODY_RADIUS + 0.04
  amp = need + 0.05
  for _ in range(8):
    u = np.linspace(-half, half, 41)
    lat = l0 + (l1 - l0) * (u + half) / (2 * half)
    lat = lat + side * amp * np.exp(-0.5 * (u / sigma) ** 2)
    fwd, left = ik.forward_of(axis_yaw), ik.left_of(axis_yaw)
    pts = center + u[:, None] * fwd + lat[:, None] * left
    track = gait.start_track(pts[0], axis_yaw)
    track = gait.hold(track, rng.uniform(0.3, 0.8))
    track = gait.walk(track, pts[1:], rng.uniform(0.8, 1.5, 2),
                      accel=rng.uniform(0.8, 1.4))
    track = _pad_to(gait.hold(track, rng.uniform(0.3, 1.0)), min_seconds)
    plan = locomotion_plan(rng, track, style)
    dist = np.linalg.norm(plan.pelvis_pos[:, :2] - center, axis=-1).min()
    if dist >= need:
      break
    amp += need - dist + 0.03
  qpos = body.assemble(plan)
  pose = object_pose(center, rng.uniform(-np.pi, np.pi))
  return Motion("avoid", qpos, ("obstacle",), _const_pose(pose, len(qpos)))


_GEOMS = humanoid.body_geoms()
_BODY_ID = {n: i for i, n in enumerate(C.MJ_NAMES)}


def capsule_box_clearance(qpos: np.ndarray, bodies, box_center, box_yaw: float,
                          box_half) -> np.ndarray:
  """(T,) smallest signed distance (m, < 0 = penetration) of the capsules of
  `bodies` to a z-aligned box (centre (3,), yaw, half extents (3,)), by 9
  spheres along each capsule axis."""
  pos, mats = ik.forward_kinematics(qpos)
  u = np.linspace(0.0, 1.0, 9)
  half = np.asarray(box_half)
  best = np.full(len(qpos), np.inf)
  for name in bodies:
    g = _GEOMS[name]
    a, b = np.asarray(g.fromto[:3]), np.asarray(g.fromto[3:])
    pts_local = a + u[:, None] * (b - a)
    i = _BODY_ID[name]
    pts = pos[:, i, None] + np.einsum("tij,kj->tki", mats[:, i], pts_local)
    xy = to_local(box_center[:2], box_yaw, pts[..., :2])
    rel = np.abs(np.concatenate([xy, pts[..., 2:] - box_center[2]], -1)) - half
    out = np.linalg.norm(np.maximum(rel, 0.0), axis=-1)
    inside = np.minimum(rel.max(-1), 0.0)
    best = np.minimum(best, (out + inside - g.size[0]).min(-1))
  return best


def _window(n: int, start: int, length: int) -> np.ndarray:
  return gait.smoothstep((np.arange(n) - start) / max(length, 1))


def make_sit(rng, min_seconds=6.0, max_seconds=12.0, stand_up=None):
  """Walk to the chair, turn around, sit down (and maybe stand up)."""
  style = sample_style(rng, "sit")
  stand_up = bool(rng.uniform() < 0.4) if stand_up is None else stand_up
  center, cyaw = rng.uniform(-1.0, 1.0, 2), rng.uniform(-np.pi, np.pi)
  width = style.step_width
  ankle_y = rng.uniform(-0.43, -0.37)
  stand_local = np.array([0.0, ankle_y - gait.ANKLE_BACK])
  seat_local = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.05, -0.02)])
  start_local = np.array([rng.uniform(-2.0, 2.0), rng.uniform(-4.0, -2.5)])
  approach = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-1.4, -1.0)])
  track = gait.start_track(to_world(center, cyaw, start_local),
                           rng.uniform(-np.pi, np.pi))
  track = gait.hold(track, rng.uniform(0.3, 0.8))
  track = gait.walk(track, to_world(center, cyaw, np.stack(
      [approach, stand_local + [0.0, -0.05], stand_local])),
      rng.uniform(0.8, 1.3), accel=rng.uniform(0.7, 1.1))
  dyaw = float(np.angle(np.exp(1j * (cyaw - track.yaw[-1]))))
  dyaw = dyaw if abs(dyaw) < 3.0 else rng.choice([-1.0, 1.0]) * abs(dyaw)
  track = gait.turn(track, dyaw, rng.uniform(1.6, 2.4))
  track = gait.hold(track, rng.uniform(0.3, 0.7))
  t_sit = track.num_frames
  n_sit = int(rng.uniform(1.2, 1.8) * gait.FPS)
  hold_s = rng.uniform(1.5, 3.0)
  track = gait.hold(track, n_sit / gait.FPS + hold_s)
  t_up = track.num_frames
  if stand_up:
    track = gait.hold(track, n_sit / gait.FPS + rng.uniform(0.8, 1.5))
  n = track.num_frames
  style = dataclasses.replace(style, step_width=width)
  plan = locomotion_plan(rng, track, style)
  # Sitting progress: horizontal leads, vertical follows.
  tau = np.arange(n) - t_sit
  w_xy = gait.smoothstep(tau / (0.8 * n_sit))
  w_z = gait.smoothstep((tau - 0.15 * n_sit) / (0.85 * n_sit))
  bend = np.sin(np.pi * np.clip(tau / n_sit, 0, 1)) ** 1.5
  if stand_up:
    tu = np.arange(n) - t_up
    w_xy = w_xy * (1 - gait.smoothstep((tu - 0.2 * n_sit) / (0.8 * n_sit)))
    w_z = w_z * (1 - gait.smoothstep(tu / (0.85 * n_sit)))
    bend = bend + np.sin(np.pi * np.clip(tu / n_sit, 0, 1)) ** 1.5
  seated = np.minimum(w_xy, w_z)
  seat_xy = to_world(center, cyaw, seat_local)
  z_seat = 0.58
  lean = rng.uniform(0.5, 0.8) * bend + rng.uniform(0.0, 0.1) * seated
  seat_center = np.array([*center, objs.CHAIR_SEAT_HALF[2]])
  seat_half = objs.CHAIR_SEAT_HALF
  base_pos, base_rot = plan.pelvis_pos.copy(), plan.pelvis_rot
  yaw = np.arctan2(base_rot[:, 1, 0], base_rot[:, 0, 0])
  rot = gait.pelvis_rotation(yaw, 0.4 * lean + style.pelvis_pitch * 0.5,
                             np.zeros(n))
  dz = np.zeros(n)
  for _ in range(4):
    pos = base_pos.copy()
    pos[:, :2] += w_xy[:, None] * (seat_xy - base_pos[:, :2])
    pos[:, 2] += w_z * (z_seat - base_pos[:, 2]) + dz
    arms = {s: plan.arm_swing[s] * (1 - seated) + 0.45 * seated
            for s in gait.SIDES}
    elbow = {s: plan.elbow[s] * (1 - seated) + 1.1 * seated
             for s in gait.SIDES}
    cur = dataclasses.replace(plan, pelvis_pos=pos, pelvis_rot=rot,
                              trunk_pitch=plan.trunk_pitch + 0.6 * lean,
                              arm_swing=arms, elbow=elbow)
    qpos = body.assemble(cur)
    clear = capsule_box_clearance(qpos, ("Pelvis", "L_Hip", "R_Hip"),
                                  seat_center, cyaw, seat_half)
    # Rest at -SIT_SINK while seated; never below it on the way.
    want = np.where(seated > 0.999, -SIT_SINK - clear,
                    np.maximum(-SIT_SINK - clear, 0.0))
    dz = dz + gait.gaussian_blur(want, 1.0) * (w_z > 0)
    if np.all(np.abs(want[seated > 0.999]) < 2e-4) and want.max() < 2e-4:
      break
  pose = object_pose(center, cyaw)
  return Motion("sit", qpos, ("chair",), _const_pose(pose, n))


PLATFORM_TOP = 2 * objs.PLATFORM_HALF[2]
_HEEL_BACK, _TOE_FRONT = 0.05, 0.175  # foot extent behind / ahead of the ankle


def platform_terrain(center, yaw: float):
  """Terrain function: the platform top inside its footprint, else 0."""
  hx, hy = objs.PLATFORM_HALF[:2]

  def terrain(xy):
    loc = to_local(center, yaw, xy)
    inside = (np.abs(loc[..., 0]) <= hx) & (np.abs(loc[..., 1]) <= hy)
    return np.where(inside, PLATFORM_TOP, 0.0)

  return terrain


def make_step(rng, min_seconds=6.0, max_seconds=12.0):
  """Walk to the platform, step up onto it, cross it and step down."""
  style = sample_style(rng, "step")
  center, pyaw = rng.uniform(-1.0, 1.0, 2), rng.uniform(-np.pi, np.pi)
  direction = rng.choice([-1.0, 1.0])  # cross along the platform's +-y
  lateral = rng.uniform(-0.1, 0.1)
  before, after = rng.uniform(2.0, 3.0), rng.uniform(1.2, 2.0)
  local = np.array([[lateral, -direction * before],
                    [lateral, direction * after]])
  pts = to_world(center, pyaw, local)
  travel = ik.heading_of(pts[1] - pts[0])
  edge = objs.PLATFORM_HALF[1]
  margin = 0.045

  def adjust(ankle_xy, foot_yaw, side):
    loc = to_local(center, pyaw, ankle_xy)
    u = direction * loc[1]
    # Keep the toes well before the up edge (the knee passes over it during
    # the heel roll) and the heel well past the down edge (the shank).
    for e, lo, hi in ((-edge, 0.17, margin), (edge, margin, 0.12)):
      if u + _TOE_FRONT > e - lo and u - _HEEL_BACK < e + hi:
        u_before, u_after = e - lo - _TOE_FRONT, e + hi + _HEEL_BACK
        u = u_before if abs(u - u_before) < abs(u - u_after) else u_after
    return to_world(center, pyaw, np.array([loc[0], direction * u]))

  track = gait.start_track(pts[0], travel + rng.uniform(-1.0, 1.0))
  track = gait.hold(track, rng.uniform(0.3, 0.8))
  track = gait.walk(track, np.linspace(pts[0], pts[1], 8)[1:],
                    rng.uniform(0.6, 1.0), accel=rng.uniform(0.6, 1.0))
  track = _pad_to(gait.hold(track, rng.uniform(0.3, 1.0)), min_seconds)
  terrain = platform_terrain(center, pyaw)
  plan = locomotion_plan(rng, track, style, terrain=terrain, adjust=adjust)
  qpos = body.assemble(plan)
  pose = object_pose(center, pyaw)
  return Motion("step", qpos, ("platform",), _const_pose(pose, len(qpos)),
                terrain)


def make_push(rng, min_seconds=6.0, max_seconds=12.0):
  """Walk to the table, reach the box and push it along with both hands."""
  style = sample_style(rng, "push")
  center, tyaw = rng.uniform(-1.0, 1.0, 2), rng.uniform(-np.pi, np.pi)
  bx, by, bz = objs.PUSH_BOX_HALF
  stand_local = np.array([rng.uniform(-0.05, 0.05),
                          -objs.TABLE_TOP_HALF[1] - rng.uniform(0.17, 0.2)])
  heading = tyaw + np.pi  # facing the table's +y
  start_local = np.array([rng.uniform(-2.0, 2.0), rng.uniform(-4.0, -2.5)])
  track = gait.start_track(to_world(center, tyaw, start_local),
                           rng.uniform(-np.pi, np.pi))
  track = gait.hold(track, rng.uniform(0.3, 0.8))
  track = gait.walk(track, to_world(center, tyaw, np.stack(
      [[stand_local[0], -1.2], stand_local + [0.0, -0.05], stand_local])),
      rng.uniform(0.7, 1.2), accel=rng.uniform(0.7, 1.1))
  dyaw = float(np.angle(np.exp(1j * (heading - track.yaw[-1]))))
  track = gait.turn(track, dyaw, 1.5)
  track = gait.hold(track, rng.uniform(0.2, 0.5))
  t0 = track.num_frames
  n_reach, n_push = int(0.8 * gait.FPS), int(rng.uniform(1.0, 1.6) * gait.FPS)
  n_release = int(0.8 * gait.FPS)
  track = gait.hold(track, (n_reach + n_push + n_release) / gait.FPS
                    + rng.uniform(0.8, 1.5))
  track = _pad_to(track, min_seconds)
  n = track.num_frames
  t = np.arange(n)
  w = (gait.smoothstep((t - t0) / n_reach)
       - gait.smoothstep((t - t0 - n_reach - n_push) / n_release))
  push_dist = rng.uniform(0.13, 0.17)
  s_push = gait.smoothstep((t - t0 - n_reach) / n_push)
  lean = rng.uniform(0.3, 0.4) * gait.smoothstep((t - t0) / n_reach) * (
      1 - gait.smoothstep((t - t0 - n_reach - n_push) / n_release)) + (
          0.15 * s_push * w)
  plan = locomotion_plan(rng, track, style, lean=lean)
  n_hat = np.array([-np.sin(tyaw), np.cos(tyaw), 0.0])  # table +y, world
  box0 = np.array([*center, objs.TABLE_HEIGHT + bz])
  face0 = box0 - by * n_hat
  _, r_hand = body.hand_tip_offset("L")
  z_hand = objs.TABLE_HEIGHT + rng.uniform(0.11, 0.15)
  reach = {}
  for side, sgn in (("L", -1.0), ("R", 1.0)):
    # Humanoid left is table -x when facing table +y.
    lat = sgn * rng.uniform(0.08, 0.12) * np.array(
        [np.cos(tyaw), np.sin(tyaw), 0.0])
    contact = face0 + lat - (r_hand - 0.002) * n_hat
    contact[2] = z_hand
    target = contact + (push_dist * s_push)[:, None] * n_hat
    pole = np.broadcast_to(-0.3 * n_hat - sgn * 0.5 * lat / np.linalg.norm(lat)
                           + np.array([0, 0, -1.0]), (n, 3))
    reach[side] = body.ArmReach(target, np.clip(w, 0, 1), pole)
  plan = dataclasses.replace(plan, reach=reach)
  qpos = body.assemble(plan)
  # The box follows the hands: its near face sits at the hand-tip spheres.
  pos, mats = ik.forward_kinematics(qpos)
  ahead = []
  for side in gait.SIDES:
    (_, _, elbow, _, _), _ = ik.arm_chain(side)
    tip_off, _ = body.hand_tip_offset(side)
    tip = pos[:, elbow] + np.einsum("tij,j->ti", mats[:, elbow], tip_off)
    ahead.append((tip - face0) @ n_hat + r_hand - 0.002)
  contact = np.where(s_push > 0, np.minimum(*ahead), 0.0)
  shift = np.maximum.accumulate(np.maximum(contact, 0.0))
  box = box0 + shift[:, None] * n_hat
  quat = object_pose(center, tyaw)[3:]
  pose = np.concatenate([box, np.repeat(quat[None], n, 0)], -1)
  return Motion("push", qpos, ("box",), pose[:, None])
