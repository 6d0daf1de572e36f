"""Head-camera trajectories: a VIO-like error model, CSV files, head velocities.

Poses are (T, 7) arrays (x, y, z, qw, qx, qy, qz): world position in metres
and a unit quaternion wxyz (MuJoCo convention, z up), at 30 fps unless said.

Error model (`estimate_head_pose`). A visual-inertial odometry estimate starts
aligned with the truth and drifts:

* yaw drift: a random walk theta_t about world z (rad, std
  `yaw_drift * sqrt(t)`); it rotates both the orientation and every later
  displacement, so a yaw error bends the rest of the path, as in VIO;
* position drift: a random walk b_t in world xyz (m, std per axis
  `pos_drift * sqrt(t)`);
* white noise: per-frame position noise (m) and a rotation-vector noise (rad)
  applied in the body frame.

    p_est[t] = p[0] + sum_{s=1..t} Rz(theta_s) (p[s] - p[s-1]) + b_t + n_t
    q_est[t] = qz(theta_t) * q[t] * exp(w_t)

Presets (`CAMERA_ERROR_PRESETS`): "none" returns the ground truth, "vio" a
typical consumer VIO (order of 1-2 % drift over a walking take),
"vio_strong" three times its errors (the real-world test split), "disabled"
all zeros, the "no camera input" ablation (zeros are not a valid pose: they
stand for an absent input; `head_velocities` maps them to zero velocities).

CSV (`write_trajectory` / `read_trajectory`): header `time,x,y,z,qw,qx,qy,qz`,
time in seconds. The reader checks everything and names the file, line and
column of the first problem; a trajectory at another rate is resampled to
30 fps (linear position, slerp orientation) on the grid t0 + k / 30.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import os
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from egokin import rotations as rot
from egokin.io import FileFormatError, atomic_write_text

FPS = 30.0
TRAJECTORY_HEADER = ("time", "x", "y", "z", "qw", "qx", "qy", "qz")
QUAT_TOLERANCE = 1e-3  # allowed | |q| - 1 | in files and strings


@dataclasses.dataclass(frozen=True)
class CameraErrorConfig:
  """VIO-like error of the estimated head pose. All zero = ground truth."""

  pos_drift: float = 0.0  # m / sqrt(s), random walk per axis
  yaw_drift: float = 0.0  # rad / sqrt(s), random walk about world z
  pos_noise: float = 0.0  # m, white, per axis
  rot_noise: float = 0.0  # rad, white rotation vector per axis
  disabled: bool = False  # all-zero output ("no camera input" ablation)

  def __post_init__(self):
    for f in ("pos_drift", "yaw_drift", "pos_noise", "rot_noise"):
      v = getattr(self, f)
      if not np.isfinite(v) or v < 0:
        raise ValueError(f"CameraErrorConfig.{f} must be finite and >= 0, "
                         f"got {v}")


CAMERA_ERROR_PRESETS: dict[str, CameraErrorConfig] = {
    "none": CameraErrorConfig(),
    "vio": CameraErrorConfig(pos_drift=0.01, yaw_drift=0.004,
                             pos_noise=0.003, rot_noise=0.004),
    # 3x "vio": a cheaper headset in a harder scene (the real-world split).
    "vio_strong": CameraErrorConfig(pos_drift=0.03, yaw_drift=0.012,
                                    pos_noise=0.009, rot_noise=0.012),
    "disabled": CameraErrorConfig(disabled=True),
}


def camera_error_preset(name: str) -> CameraErrorConfig:
  if name not in CAMERA_ERROR_PRESETS:
    raise ValueError(f"unknown camera error preset {name!r}: expected one of "
                     f"{sorted(CAMERA_ERROR_PRESETS)}")
  return CAMERA_ERROR_PRESETS[name]


def _np(x) -> np.ndarray:
  return np.asarray(x, np.float64)


# Jitted once per padded size (`rotations.on_host`), not op by op per take.
_rotate_inv = rot.on_host(rot.quat_rotate_inv)
# Rotation vector of q0^-1 q1: the head-frame rotation over one interval.
_angular = rot.on_host(functools.partial(rot.local_angular_velocity, dt=1.0))


def _f32(x) -> np.ndarray:
  """Inputs of `egokin.rotations` (jnp, float32 unless x64 is enabled)."""
  return np.asarray(x, np.float32)


def _yaw_quat(yaw: np.ndarray) -> np.ndarray:
  z = np.zeros_like(yaw)
  return np.stack([np.cos(0.5 * yaw), z, z, np.sin(0.5 * yaw)], -1)


def _check_pose_array(pose, what: str = "head_pose") -> np.ndarray:
  p = np.asarray(pose, np.float64)
  if p.ndim != 2 or p.shape[1] != 7:
    raise ValueError(f"{what}: expected shape (T, 7), got {p.shape}")
  if not np.all(np.isfinite(p)):
    raise ValueError(f"{what}: contains non-finite values")
  return p


def estimate_head_pose(head_pose: np.ndarray, config: CameraErrorConfig,
                       seed: int | np.random.Generator = 0,
                       fps: float = FPS) -> np.ndarray:
  """A VIO-like estimate of a ground-truth head trajectory.

  Args:
    head_pose: (T, 7) ground truth, xyz (m) + unit quaternion wxyz.
    config: the error model; see the module docstring.
    seed: an int or a `np.random.Generator`.
    fps: frame rate of `head_pose`, frames per second.

  Returns:
    (T, 7) float64 estimate; exactly `head_pose` when every error is zero,
    zeros when `config.disabled`.
  """
  p = _check_pose_array(head_pose)
  if config.disabled:
    return np.zeros_like(p)
  if not any((config.pos_drift, config.yaw_drift, config.pos_noise,
              config.rot_noise)):
    return p.copy()
  rng = np.random.default_rng(seed)
  n, dt = p.shape[0], 1.0 / fps

  def walk(sigma, shape):
    steps = rng.normal(0.0, sigma * np.sqrt(dt), (n,) + shape)
    steps[0] = 0.0
    return np.cumsum(steps, 0)

  yaw = walk(config.yaw_drift, ())
  bias = walk(config.pos_drift, (3,))
  qz = _yaw_quat(yaw)
  dp = np.diff(p[:, :3], axis=0)
  dp = _np(rot.quat_rotate(_f32(qz[1:]), _f32(dp)))
  pos = p[0, :3] + np.concatenate([np.zeros((1, 3)), np.cumsum(dp, 0)], 0)
  pos = pos + bias + rng.normal(0.0, config.pos_noise, (n, 3))
  w = _np(rot.axis_angle_to_quat(
      _f32(rng.normal(0.0, config.rot_noise, (n, 3)))))
  quat = _np(rot.quat_mul(rot.quat_mul(_f32(qz), _f32(p[:, 3:])), _f32(w)))
  quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
  return np.concatenate([pos, quat], -1)


def head_velocities(head_pose: np.ndarray, fps: float = FPS,
                    linear_frame: str = "heading") -> np.ndarray:
  """Head linear and angular velocities, the authors' `head_vels`.

  Forward differences, the last frame repeated (as the authors do):

  * linear (m/s): (p[t+1] - p[t]) * fps, expressed in the heading frame of
    q[t] (the authors' heading: q with qx = qy = 0, renormalised), or in
    world axes with `linear_frame="world"`;
  * angular (rad/s): rotation vector of q[t+1] q[t]^-1 (shortest, angle
    <= pi) times fps, expressed in the head frame q[t].

  Args:
    head_pose: (T, 7) xyz + wxyz. Rows with a zero quaternion (the
      "disabled" camera input) give zero velocities.
    fps: frames per second.
    linear_frame: "heading" (the authors') or "world".

  Returns:
    (T, 6) float64: (vx, vy, vz, wx, wy, wz).
  """
  if linear_frame not in ("heading", "world"):
    raise ValueError(f"linear_frame must be 'heading' or 'world', got "
                     f"{linear_frame!r}")
  p = _check_pose_array(head_pose)
  n = p.shape[0]
  if n < 2:
    return np.zeros((n, 6))
  norm = np.linalg.norm(p[:, 3:], axis=-1)
  valid = norm > 1e-6
  q = np.where(valid[:, None], p[:, 3:] / np.maximum(norm, 1e-6)[:, None],
               np.array([1.0, 0, 0, 0]))
  v = np.diff(p[:, :3], axis=0) * fps
  if linear_frame == "heading":
    hq = q[:-1] * np.array([1.0, 0.0, 0.0, 1.0])
    hn = np.linalg.norm(hq, axis=-1, keepdims=True)
    hq = np.where(hn > 1e-9, hq / np.maximum(hn, 1e-9), [1.0, 0, 0, 0])
    v = _rotate_inv(hq, v)
  w = _angular(q[:-1], q[1:]) * fps
  out = np.concatenate([v, w], -1)
  out *= (valid[1:] & valid[:-1])[:, None]
  return np.concatenate([out, out[-1:]], 0)


# ----------------------------------------------------------------------------
# Resampling.


def is_at_rate(times: np.ndarray, fps: float = FPS,
               tolerance: float = 0.01) -> bool:
  """Whether sample times (T,) lie on the grid t0 + k / fps, each within
  `tolerance` of a frame. The offset is checked sample by sample from t0,
  not step by step: a 29.97 Hz track steps within 0.1% of 1 / 30 s, yet
  drifts a frame from the 30 fps grid every 1,000 samples."""
  times = np.asarray(times, np.float64)
  if len(times) < 2:
    return True
  grid = times[0] + np.arange(len(times)) / fps
  return bool(np.all(np.abs(times - grid) * fps < tolerance))


def rate_grid(times: np.ndarray, fps: float = FPS) -> np.ndarray:
  """The times t0 + k / fps covering [times[0], times[-1]]."""
  n = int(np.floor((times[-1] - times[0]) * fps + 1e-6)) + 1
  return times[0] + np.arange(n) / fps


def resample_poses(times: np.ndarray, poses: np.ndarray,
                   new_times: np.ndarray) -> np.ndarray:
  """Poses (T, 7) at increasing `times` (T,) -> poses (M, 7) at `new_times`.

  Positions are interpolated linearly, orientations by slerp between the two
  bracketing samples; outside [times[0], times[-1]] the end pose is held.
  """
  times, poses = _np(times), _np(poses)
  new_times = _np(new_times)
  if len(times) == 1:
    return np.repeat(poses, len(new_times), 0)
  i = np.clip(np.searchsorted(times, new_times, side="right") - 1, 0,
              len(times) - 2)
  f = np.clip((new_times - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)
  pos = (1 - f)[:, None] * poses[i, :3] + f[:, None] * poses[i + 1, :3]
  quat = _np(rot.slerp(_f32(poses[i, 3:]), _f32(poses[i + 1, 3:]), _f32(f)))
  return np.concatenate([pos, quat], -1)


# ----------------------------------------------------------------------------
# CSV.


def _where(path: str, line: int, col: int | None = None,
           header: Sequence[str] = ()) -> str:
  s = f"{path}: line {line}"
  if col is not None:
    s += f", column {col + 1} ({header[col]!r})"
  return s


def read_csv_table(path: str | os.PathLike, header: Sequence[str],
                   text_columns: Sequence[str] = ()
                   ) -> tuple[list[int], list[list]]:
  """Reads a CSV with exactly `header`; cells are floats except
  `text_columns`.

  Blank lines are skipped. Returns (line numbers, rows) of the data rows.

  Raises:
    FileNotFoundError: no such file.
    FileFormatError: wrong header, wrong column count, a cell that is not a
      finite number, or no data row; the message names file, line, column.
  """
  name = os.fspath(path)
  header = tuple(header)
  if not os.path.isfile(name):
    raise FileNotFoundError(f"{name}: no such file")
  try:
    with open(name, newline="", encoding="utf-8-sig") as f:
      lines = list(csv.reader(f))
  except UnicodeDecodeError as e:
    raise FileFormatError(f"{name}: not a text CSV file ({e})") from e
  except csv.Error as e:
    raise FileFormatError(f"{name}: not a valid CSV file ({e})") from e
  if not lines or [c.strip() for c in lines[0]] != list(header):
    got = ",".join(lines[0]) if lines else "an empty file"
    raise FileFormatError(f"{name}: line 1: expected the header "
                          f"'{','.join(header)}', got '{got}'")
  numbers, rows = [], []
  for lineno, cells in enumerate(lines[1:], start=2):
    if not cells or all(not c.strip() for c in cells):
      continue
    if len(cells) != len(header):
      raise FileFormatError(
          f"{_where(name, lineno)}: expected {len(header)} columns "
          f"({','.join(header)}), got {len(cells)}")
    row = []
    for col, cell in enumerate(cells):
      cell = cell.strip()
      if header[col] in text_columns:
        row.append(cell)
        continue
      try:
        v = float(cell)
      except ValueError:
        raise FileFormatError(f"{_where(name, lineno, col, header)}: "
                              f"{cell!r} is not a number") from None
      if not np.isfinite(v):
        raise FileFormatError(f"{_where(name, lineno, col, header)}: "
                              f"non-finite value {cell!r}")
      row.append(v)
    numbers.append(lineno)
    rows.append(row)
  if not rows:
    raise FileFormatError(f"{name}: no data rows after the header")
  return numbers, rows


def check_pose_rows(name: str, lines: Sequence[int], times: np.ndarray,
                    poses: np.ndarray, header: Sequence[str],
                    time_col: int = 0, quat_col: int = 4) -> np.ndarray:
  """Checks increasing times and unit quaternions; returns normalised poses.

  `lines` are the file line numbers of the rows, `quat_col` the column index
  (0-based) of qw in `header`, for the messages.
  """
  for k in range(1, len(times)):
    if not times[k] > times[k - 1]:
      raise FileFormatError(
          f"{_where(name, lines[k], time_col, header)}: time {times[k]:g} is "
          f"not after the previous row's {times[k - 1]:g} (times must "
          "increase)")
  norm = np.linalg.norm(poses[:, 3:], axis=-1)
  bad = np.flatnonzero(np.abs(norm - 1.0) > QUAT_TOLERANCE)
  if bad.size:
    k = int(bad[0])
    cols = ",".join(header[quat_col:quat_col + 4])
    raise FileFormatError(
        f"{_where(name, lines[k])}, columns {quat_col + 1}-{quat_col + 4} "
        f"({cols}): quaternion norm {norm[k]:.4g}, expected 1 (within "
        f"{QUAT_TOLERANCE:g})")
  out = poses.copy()
  out[:, 3:] /= norm[:, None]
  return out


class Trajectory(NamedTuple):
  time: np.ndarray  # (T,) seconds
  pose: np.ndarray  # (T, 7) xyz + wxyz


def write_trajectory(path: str | os.PathLike, pose: np.ndarray,
                     fps: float = FPS,
                     times: np.ndarray | None = None) -> None:
  """Writes a (T, 7) trajectory as CSV `time,x,y,z,qw,qx,qy,qz` (atomic).

  Times are `times` (T,) seconds, or k / fps.
  """
  p = _check_pose_array(pose, os.fspath(path))
  t = np.arange(len(p)) / fps if times is None else _np(times)
  if t.shape != (len(p),):
    raise ValueError(f"{os.fspath(path)}: times: expected shape ({len(p)},), "
                     f"got {t.shape}")
  lines = [",".join(TRAJECTORY_HEADER)]
  # Times with microseconds whatever their size (Unix-epoch stamps too);
  # the pose with 9 significant digits.
  lines += [",".join([f"{ti:.6f}", *(f"{v:.9g}" for v in row)])
            for ti, row in zip(t, p)]
  atomic_write_text(path, "\n".join(lines) + "\n")


def read_trajectory(path: str | os.PathLike, fps: float = FPS) -> Trajectory:
  """Reads a trajectory CSV and resamples it to `fps` if needed.

  Returns:
    `Trajectory(time (T,), pose (T, 7))`, quaternions normalised; times
    t0 + k / fps (t0 the file's first): the file's poses when they are on
    that grid (`is_at_rate`), else resampled onto it.

  Raises:
    FileNotFoundError, FileFormatError (a ValueError) naming the file, line
    and column: header, column count, non-numbers, non-finite values,
    non-increasing time, non-unit quaternions.
  """
  name = os.fspath(path)
  lines, rows = read_csv_table(name, TRAJECTORY_HEADER)
  a = np.array(rows, np.float64)
  times = a[:, 0]
  poses = check_pose_rows(name, lines, times, a[:, 1:], TRAJECTORY_HEADER)
  if is_at_rate(times, fps):
    return Trajectory(times[0] + np.arange(len(times)) / fps, poses)
  grid = rate_grid(times, fps)
  return Trajectory(grid, resample_poses(times, poses, grid))
