"""Root paths, footstep planning, foot and pelvis trajectories (numpy, 30 fps).

Pipeline. An action builds a `RootTrack` (ground-plane pelvis path and
heading per frame) from `hold`, `turn` and `walk` segments; walking starts and
stops at rest with bounded acceleration and slows down in curves.
`plan_footsteps` places alternating stances on a gait phase: each stance's
ankle goes where the pelvis will be at mid-stance, offset sideways by half the
step width; stances that would move a foot by less than 2 cm (standing, tiny
steps) are merged, so the foot stays planted. `foot_trajectories` then gives
the ankle-body pose of each foot per frame: flat and exactly still in stance,
heel rolling about the (fixed) toe joint before lift-off, and a swing that
lifts before it moves forward and lands flat, lifted where needed so that no
foot-box corner goes below the terrain. `pelvis_trajectory` adds the vertical
bob, lateral sway and pelvis rotation of the style and lowers the pelvis where
a leg could not reach its foot (min-filter then blur, which never exceeds the
limit).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from egokin.model import humanoid
from egokin.model import smpl_constants as C
from egokin.motion.synth import ik

FPS = 30.0
DT = 1.0 / FPS
SIDES = ("L", "R")
_ANKLE = {s: C.MJ_NAMES.index(f"{s}_Ankle") for s in SIDES}
_TOE = {s: C.MJ_NAMES.index(f"{s}_Toe") for s in SIDES}
_HIP = {s: C.MJ_NAMES.index(f"{s}_Hip") for s in SIDES}
ANKLE_IDS, TOE_IDS = _ANKLE, _TOE
# Ankle joint height above the sole of a flat foot (m), per side.
ANKLE_HEIGHT = {s: float(-C.MJ_OFFSETS[_TOE[s]][2] + C.SOLE_BELOW_TOE)
                for s in SIDES}
# Rest ankle position behind the pelvis along the heading (m).
ANKLE_BACK = float(C.REST_POSITIONS[_ANKLE["L"]][1])

Terrain = Callable[[np.ndarray], np.ndarray]  # (..., 2) xy -> (...,) height


def flat_terrain(xy: np.ndarray) -> np.ndarray:
  return np.zeros(np.shape(xy)[:-1])


def smoothstep(x) -> np.ndarray:
  """Quintic ease 0 -> 1 on [0, 1] (zero velocity and acceleration at ends)."""
  x = np.clip(x, 0.0, 1.0)
  return x * x * x * (x * (6 * x - 15) + 10)


def gaussian_blur(x: np.ndarray, sigma_frames: float) -> np.ndarray:
  """Blur along axis 0 with edge padding."""
  if sigma_frames <= 0:
    return x
  r = int(np.ceil(3 * sigma_frames))
  k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_frames) ** 2)
  k /= k.sum()
  pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
  out = np.zeros_like(x, dtype=np.float64)
  for i, w in enumerate(k):
    out = out + w * pad[i:i + len(x)]
  return out


def soft_upper_bound(limit: np.ndarray, radius: int = 5) -> np.ndarray:
  """A smooth curve <= `limit` (T,): min-filter of radius r, then a blur
  whose support is r (so every average only sees values <= the limit)."""
  t = len(limit)
  pad = np.concatenate([np.full(radius, limit[0]), limit,
                        np.full(radius, limit[-1])])
  win = np.lib.stride_tricks.sliding_window_view(pad, 2 * radius + 1)
  eroded = win.min(-1)
  k = 1.0 - np.abs(np.arange(-radius, radius + 1)) / (radius + 1)
  k /= k.sum()
  pad2 = np.concatenate([np.full(radius, eroded[0]), eroded,
                         np.full(radius, eroded[-1])])
  win2 = np.lib.stride_tricks.sliding_window_view(pad2, 2 * radius + 1)
  return (win2 * k).sum(-1)[:t]


# ---------------------------------------------------------------------------
# Root track.


@dataclasses.dataclass(frozen=True)
class RootTrack:
  """Ground-plane pelvis path: xy (T, 2) m and heading yaw (T,) rad."""

  xy: np.ndarray
  yaw: np.ndarray

  @property
  def num_frames(self) -> int:
    return len(self.yaw)

  def append(self, xy: np.ndarray, yaw: np.ndarray) -> "RootTrack":
    return RootTrack(np.concatenate([self.xy, xy]),
                     np.concatenate([self.yaw, yaw]))


def start_track(xy, yaw: float) -> RootTrack:
  return RootTrack(np.asarray(xy, np.float64)[None], np.array([float(yaw)]))


def hold(track: RootTrack, seconds: float) -> RootTrack:
  n = max(int(round(seconds * FPS)), 0)
  return track.append(np.repeat(track.xy[-1:], n, 0),
                      np.repeat(track.yaw[-1:], n))


def turn(track: RootTrack, dyaw: float, yaw_rate: float = 2.0) -> RootTrack:
  """Turns in place by `dyaw` rad (smooth, peak rate ~1.9 * mean rate)."""
  n = max(int(np.ceil(abs(dyaw) / yaw_rate * FPS)), 1)
  s = smoothstep(np.arange(1, n + 1) / n)
  return track.append(np.repeat(track.xy[-1:], n, 0), track.yaw[-1] + dyaw * s)


def _wrap(a):
  return (a + np.pi) % (2 * np.pi) - np.pi


def smooth_polyline(points: np.ndarray, iterations: int = 5) -> np.ndarray:
  """Chaikin corner cutting (endpoints kept), then resampled every 2 cm."""
  p = np.asarray(points, np.float64)
  for _ in range(iterations):
    q = 0.75 * p[:-1] + 0.25 * p[1:]
    r = 0.25 * p[:-1] + 0.75 * p[1:]
    mid = np.stack([q, r], 1).reshape(-1, 2)
    p = np.concatenate([p[:1], mid[1:-1] if len(p) > 2 else mid, p[-1:]])
  seg = np.linalg.norm(np.diff(p, axis=0), axis=-1)
  s = np.concatenate([[0.0], np.cumsum(seg)])
  n = max(int(s[-1] / 0.02), 2)
  u = np.linspace(0.0, s[-1], n + 1)
  return np.stack([np.interp(u, s, p[:, 0]), np.interp(u, s, p[:, 1])], -1)


def walk(track: RootTrack, waypoints, speed, accel: float = 1.0,
         lateral_accel: float = 1.2, yaw_rate: float = 2.0) -> RootTrack:
  """Turns towards the path, then walks through `waypoints` and stops.

  Args:
    track: the track so far (its last frame is the start).
    waypoints: (N, 2) points after the current position (m).
    speed: target speed (m/s), scalar or a (K,) profile over the arc length.
    accel: start / stop acceleration (m/s^2).
    lateral_accel: speed limit in curves, v <= sqrt(a / curvature).
    yaw_rate: turn-in-place rate before starting (rad/s).
  """
  path = smooth_polyline(np.concatenate([track.xy[-1:], waypoints]))
  d = np.diff(path, axis=0)
  seg = np.linalg.norm(d, axis=-1)
  s = np.concatenate([[0.0], np.cumsum(seg)])
  heading = np.unwrap(ik.heading_of(np.concatenate([d, d[-1:]])))
  dyaw = _wrap(heading[0] - track.yaw[-1])
  heading = heading - heading[0] + track.yaw[-1] + dyaw
  if abs(dyaw) > 1e-3:
    track = turn(track, dyaw, yaw_rate)
  curv = np.abs(np.gradient(heading, s, edge_order=1))
  curv = gaussian_blur(curv, 10)
  prof = np.atleast_1d(np.asarray(speed, np.float64))
  v_target = np.interp(s / s[-1], np.linspace(0, 1, len(prof)), prof)
  v_target = np.minimum(v_target, np.sqrt(lateral_accel / np.maximum(curv, 1e-6)))
  v_target = np.maximum(v_target, 0.15)
  length = s[-1]
  pos, v, out = 0.0, 0.0, []
  while pos < length - 1e-4 and len(out) < 100000:
    vt = float(np.interp(pos, s, v_target))
    v_brake = np.sqrt(max(2.0 * accel * (length - pos), 0.0))
    v = min(vt, v + accel * DT, v_brake)
    v = max(v, 0.02)
    pos = min(pos + v * DT, length)
    out.append(pos)
  u = np.asarray(out)
  vel = gaussian_blur(np.diff(np.concatenate([[0.0], u, [length]])), 3)
  u = np.cumsum(vel)[:-1]
  u = u * (length / u[-1])
  xy = np.stack([np.interp(u, s, path[:, 0]), np.interp(u, s, path[:, 1])], -1)
  return track.append(xy, np.interp(u, s, heading))


def speed_of(track: RootTrack) -> np.ndarray:
  """(T,) ground speed (m/s) by central differences."""
  if track.num_frames < 2:
    return np.zeros(track.num_frames)
  return np.linalg.norm(np.gradient(track.xy, axis=0), axis=-1) * FPS


# ---------------------------------------------------------------------------
# Style and footsteps.


@dataclasses.dataclass(frozen=True)
class Style:
  """Per-clip gait style (sampled per seed by `actions`)."""

  cadence: float = 1.6  # steps per second when stepping in place / turning
  step_length: float = 0.68  # m per step at speed v_ref (grows as sqrt(v))
  v_ref: float = 1.3  # m/s
  place: float = 0.42  # stance fraction at which the pelvis passes the foot
  duty: float = 0.62  # stance fraction of the gait cycle (< 0.5: flight)
  step_width: float = 0.18  # lateral distance of the ankles (m)
  toe_out: float = 0.08  # rad, per foot
  clearance: float = 0.07  # swing lift of the toe joint (m)
  heel_off: float = 0.45  # rad, heel roll about the toe before lift-off
  pelvis_drop: float = 0.03  # pelvis below the straight-leg height (m)
  bob: float = 0.015  # vertical pelvis oscillation (m), + peaks mid-stance
  sway: float = 0.02  # lateral pelvis sway (m)
  pelvis_yaw: float = 0.06  # pelvis yaw oscillation (rad)
  pelvis_roll: float = 0.03
  pelvis_pitch: float = 0.05  # forward tilt (rad)
  trunk_lean: float = 0.04  # extra forward lean of the spine (rad)
  arm_swing: float = 0.35  # rad, peak shoulder swing
  arm_lower: float = 1.40  # rad, shoulder adduction from the T-pose
  elbow: float = 0.30  # rad, resting elbow flexion
  elbow_swing: float = 0.25  # rad, extra flexion when the arm is forward
  running: bool = False


@dataclasses.dataclass(frozen=True)
class Stances:
  """Stances of one foot: times (s), ankle positions (K, 3), yaws (K,)."""

  t_on: np.ndarray
  t_off: np.ndarray
  pos: np.ndarray
  yaw: np.ndarray


def gait_phase(track: RootTrack, style: Style, phase0: float) -> np.ndarray:
  """(T,) gait phase in steps. Cadence sqrt(v v_ref) / step_length (step
  length ~ sqrt(v)), at least `style.cadence` (turning, stepping in place)."""
  v = gaussian_blur(speed_of(track), 3)
  c = np.maximum(np.sqrt(v * style.v_ref) / style.step_length, style.cadence)
  return phase0 + np.concatenate([[0.0], np.cumsum(c[:-1]) * DT])


def plan_footsteps(track: RootTrack, style: Style, phase: np.ndarray,
                   terrain: Terrain = flat_terrain,
                   adjust: Callable[[np.ndarray, float, str], np.ndarray]
                   | None = None,
                   min_move: float = 0.02) -> dict[str, Stances]:
  """Stances of both feet on the gait phase (see module docstring).

  Args:
    track: the root track.
    style: gait style.
    phase: (T,) gait phase from `gait_phase`.
    terrain: ground height of a point.
    adjust: optional (ankle_xy (2,), yaw, side) -> ankle_xy moving a stance
      (e.g. off a platform edge).
    min_move: a stance moving its foot less than this (m, or 3 deg) is merged.

  Returns:
    {"L": Stances, "R": Stances}, covering frames 0 .. T-1.
  """
  t_frames = np.arange(track.num_frames) * DT
  slope = np.gradient(phase)[[0, -1]] * FPS

  def time_of(ph):
    t = np.interp(ph, phase, t_frames)
    t = np.where(ph < phase[0], (ph - phase[0]) / slope[0], t)
    return np.where(ph > phase[-1], t_frames[-1] + (ph - phase[-1]) / slope[1],
                    t)

  out = {}
  for j, side in enumerate(SIDES):
    k0 = int(np.floor((phase[0] - 2 - j) / 2)) - 1
    k1 = int(np.ceil((phase[-1] + 2 - j) / 2)) + 1
    starts = 2.0 * np.arange(k0, k1 + 1) + j
    t_on, t_off = time_of(starts), time_of(starts + 2 * style.duty)
    mid = np.clip((t_on + style.place * (t_off - t_on)) * FPS, 0,
                  track.num_frames - 1)
    xy = np.stack([np.interp(mid, np.arange(track.num_frames), track.xy[:, i])
                   for i in range(2)], -1)
    yaw = np.interp(mid, np.arange(track.num_frames), track.yaw)
    lat = (0.5 if side == "L" else -0.5) * style.step_width
    ankle = (xy + lat * ik.left_of(yaw) - ANKLE_BACK * ik.forward_of(yaw))
    foot_yaw = yaw + (style.toe_out if side == "L" else -style.toe_out)
    keep_on, keep_off, keep_pos, keep_yaw = [t_on[0]], [t_off[0]], [], []
    first = ankle[0] if adjust is None else adjust(ankle[0], foot_yaw[0], side)
    keep_pos.append(first)
    keep_yaw.append(foot_yaw[0])
    for k in range(1, len(t_on)):
      a = ankle[k] if adjust is None else adjust(ankle[k], foot_yaw[k], side)
      moved = (np.linalg.norm(a - keep_pos[-1]) > min_move
               or abs(foot_yaw[k] - keep_yaw[-1]) > np.radians(3.0))
      if moved:
        keep_on.append(t_on[k])
        keep_off.append(t_off[k])
        keep_pos.append(a)
        keep_yaw.append(foot_yaw[k])
      else:
        keep_off[-1] = t_off[k]
    pos = np.asarray(keep_pos)
    z = terrain(pos) + ANKLE_HEIGHT[side]
    out[side] = Stances(np.asarray(keep_on), np.asarray(keep_off),
                        np.concatenate([pos, z[:, None]], -1),
                        np.asarray(keep_yaw))
  return out


# ---------------------------------------------------------------------------
# Foot trajectories.


@dataclasses.dataclass(frozen=True)
class FootTrack:
  """Per-frame pose of one foot."""

  ankle: np.ndarray  # (T, 3) ankle joint (m)
  rot: np.ndarray  # (T, 3, 3) ankle body rotation
  toe: np.ndarray  # (T,) toe hinge x angle (rad)
  stance: np.ndarray  # (T,) bool: flat or rolling on the ground
  ground: np.ndarray  # (T,) support height under the foot (m)


def _foot_boxes():
  g = humanoid.body_geoms()
  out = {}
  for s in SIDES:
    for body in ("Ankle", "Toe"):
      spec = g[f"{s}_{body}"]
      h = np.asarray(spec.size)
      signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1)
                        for k in (-1, 1)], np.float64)
      out[(s, body)] = np.asarray(spec.pos) + signs * h
  return out


FOOT_CORNERS = _foot_boxes()  # {(side, "Ankle"|"Toe"): (8, 3) body frame}


def foot_corners(side: str, ankle: np.ndarray, rot: np.ndarray,
                 toe: np.ndarray) -> np.ndarray:
  """World corners (T, 16, 3) of a foot's two boxes."""
  toe_rot = rot @ ik.rot_axis("x", toe)
  toe_pos = ankle + rot @ C.MJ_OFFSETS[_TOE[side]]
  a = ankle[:, None] + np.einsum("tij,kj->tki", rot, FOOT_CORNERS[(side, "Ankle")])
  b = toe_pos[:, None] + np.einsum("tij,kj->tki", toe_rot,
                                   FOOT_CORNERS[(side, "Toe")])
  return np.concatenate([a, b], 1)


def _pose_from_toe(side, toe_pt, yaw, pitch):
  rot = ik.yaw_matrix(yaw) @ ik.rot_axis("x", pitch)
  ankle = toe_pt - rot @ C.MJ_OFFSETS[_TOE[side]]
  return ankle, rot


def foot_trajectories(stances: dict[str, Stances], style: Style,
                      num_frames: int, terrain: Terrain = flat_terrain,
                      lift_first: float = 0.12) -> dict[str, FootTrack]:
  """Per-frame foot poses from the stances (see module docstring)."""
  t = np.arange(num_frames) * DT
  out = {}
  for side in SIDES:
    st = stances[side]
    off_toe = C.MJ_OFFSETS[_TOE[side]]
    flat_rot = ik.yaw_matrix(st.yaw)
    toe_pts = st.pos + flat_rot @ off_toe  # (K, 3) toe joint of each stance
    k = np.clip(np.searchsorted(st.t_on, t, side="right") - 1, 0,
                len(st.t_on) - 1)
    in_stance = t <= st.t_off[k]
    nxt = np.minimum(k + 1, len(st.t_on) - 1)
    step = np.linalg.norm(st.pos[nxt, :2] - st.pos[k, :2], axis=-1)
    has_next = nxt > k
    pitch0 = style.heel_off * np.clip(step / 0.45, 0.0, 1.0) * has_next
    # Stance: flat, then heel rolls about the toe joint before lift-off.
    regular = 2.0 * style.duty / (style.v_ref / style.step_length)
    h_dur = 0.45 * regular
    roll = pitch0 * smoothstep((t - (st.t_off[k] - h_dur)) / h_dur)
    # Swing.
    t0, t1 = st.t_off[k], st.t_on[nxt]
    tau = np.clip((t - t0) / np.maximum(t1 - t0, 1e-6), 0.0, 1.0)
    s = smoothstep((tau - lift_first) / (1.0 - 2.0 * lift_first))
    a, b = toe_pts[k], toe_pts[nxt]
    up = b[:, 2] > a[:, 2] + 0.05
    down = b[:, 2] < a[:, 2] - 0.05
    ramp = np.where(up, smoothstep(tau / 0.5),
                    np.where(down, smoothstep((tau - 0.45) / 0.5), s))
    bump = 1.0 - (1.0 - 2.0 * tau) ** 4
    clear = style.clearance * np.clip(step / 0.3, 0.4, 1.0)
    clear = clear + np.where(up | down, 0.06, 0.0)
    swing_pt = a + s[:, None] * (b - a)
    swing_pt[:, 2] = a[:, 2] + ramp * (b[:, 2] - a[:, 2]) + clear * bump
    yaw_sw = st.yaw[k] + s * _wrap(st.yaw[nxt] - st.yaw[k])
    pitch_sw = pitch0 * (1.0 - smoothstep(tau / 0.5))
    toe_sw = -pitch0 * (1.0 - smoothstep(tau / 0.35))
    toe_pt = np.where(in_stance[:, None], toe_pts[k], swing_pt)
    yaw = np.where(in_stance, st.yaw[k], yaw_sw)
    pitch = np.where(in_stance, roll, pitch_sw)
    toe = np.where(in_stance, -roll, toe_sw)
    ankle, rot = _pose_from_toe(side, toe_pt, yaw, pitch)
    # Lift swing frames whose box corners would dip below the terrain.
    swing = ~in_stance
    if swing.any():
      corners = foot_corners(side, ankle, rot, toe)
      need = terrain(corners[..., :2]) + 0.003 - corners[..., 2]
      deficit = np.where(swing, np.maximum(need.max(-1), 0.0), 0.0)
      if deficit.max() > 0:
        lift = -soft_upper_bound(-deficit, 3)
        ankle = ankle + np.where(swing, lift, 0.0)[:, None] * np.array([0, 0, 1.0])
    ground = np.where(in_stance, st.pos[k, 2],
                      st.pos[k, 2] + tau * (st.pos[nxt, 2] - st.pos[k, 2]))
    out[side] = FootTrack(ankle, rot, toe, in_stance,
                          ground - ANKLE_HEIGHT[side])
  return out


# ---------------------------------------------------------------------------
# Pelvis.


def pelvis_rotation(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray
                    ) -> np.ndarray:
  """(T, 3, 3) = Rz(yaw) Rx(pitch) Ry(roll); positive pitch tilts forward."""
  return ik.yaw_matrix(yaw) @ ik.rot_axis("x", pitch) @ ik.rot_axis("y", roll)


def reach_limit(pelvis_xy: np.ndarray, pelvis_rot: np.ndarray,
                feet: dict[str, FootTrack], margin: float = 0.0) -> np.ndarray:
  """(T,) highest pelvis z at which both stance legs reach their ankles.

  Swing legs do not lower the pelvis: a swing target out of reach is pulled
  towards the hip by the IK (the foot passes a little higher).
  """
  lim = np.full(len(pelvis_xy), np.inf)
  for side in SIDES:
    off = np.einsum("tij,j->ti", pelvis_rot, C.MJ_OFFSETS[_HIP[side]])
    dxy = np.linalg.norm(pelvis_xy + off[:, :2] - feet[side].ankle[:, :2],
                         axis=-1)
    reach = ik.leg_reach(side) - margin
    dz = np.sqrt(np.maximum(reach ** 2 - dxy ** 2, 0.0))
    leg_lim = feet[side].ankle[:, 2] - off[:, 2] + dz
    lim = np.minimum(lim, np.where(feet[side].stance, leg_lim, np.inf))
  return lim


def pelvis_trajectory(track: RootTrack, style: Style, phase: np.ndarray,
                      feet: dict[str, FootTrack],
                      height: np.ndarray | None = None,
                      extra_pitch: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
  """Pelvis positions (T, 3) and rotations (T, 3, 3).

  Args:
    track: root track (ground-plane path and heading).
    style: bob / sway / tilt amplitudes.
    phase: (T,) gait phase.
    feet: foot tracks (for the support height and the reach limit).
    height: optional (T,) pelvis height above the support (m); default the
      standing height minus `style.pelvis_drop`.
    extra_pitch: optional (T,) additional forward pelvis tilt (rad).
  """
  n = track.num_frames
  act = gaussian_blur(np.clip(speed_of(track) / 0.6, 0.0, 1.0), 4)
  ground = gaussian_blur(0.5 * (feet["L"].ground + feet["R"].ground), 6)
  h = (C.STANDING_ROOT_HEIGHT - style.pelvis_drop if height is None
       else height)
  mid = 2.0 * style.duty * style.place  # phase of the left mid-stance
  cyc = np.cos(2 * np.pi * (phase - mid))
  bob = style.bob * (-cyc if style.running else cyc) * act
  half = np.cos(np.pi * (phase - mid))
  xy = track.xy + (style.sway * half * act)[:, None] * ik.left_of(track.yaw)
  yaw = track.yaw + style.pelvis_yaw * np.sin(np.pi * (phase - mid)) * act
  pitch = style.pelvis_pitch * (0.5 + 0.5 * act) + (
      0.0 if extra_pitch is None else extra_pitch)
  roll = style.pelvis_roll * half * act
  rot = pelvis_rotation(yaw, np.broadcast_to(pitch, (n,)), roll)
  z = ground + h + bob
  lim = reach_limit(xy, rot, feet)
  z = np.minimum(z, lim)
  z = soft_upper_bound(z, 5)
  return np.concatenate([xy, z[:, None]], -1), rot
