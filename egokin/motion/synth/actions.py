"""The motion kinds: walk, run, crouch (locomotion) and sit, step, push, avoid.

Each `make_<kind>(rng, min_seconds, max_seconds)` samples a style and a scene
layout from the numpy Generator, builds a root track and a `body.Plan`, and
returns a `Motion` (qpos plus the objects and their per-frame poses). All
randomness comes from `rng`, so a seed fixes the clip.
"""

from __future__ import annotations

import dataclasses

import numpy as np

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
