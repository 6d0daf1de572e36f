"""Dense optical flow of egocentric videos (OpenCV DIS or Farneback), cached.

Convention. For frames (T, H, W, 3), `compute_flow` returns (T, H, W, 2)
float32 pixel displacements (dx, dy) (x right, y down, OpenCV's): for t >= 1,
flow[t] maps frame t-1 to frame t, i.e. frame_{t-1}(y, x) ~ frame_t(y + dy,
x + dx). There are only T-1 such flows; flow[0] repeats flow[1] so that the
array aligns with the frames (a single frame gives zeros).

`video_flows(paths, config, cache_dir)` reads each video (`egokin.observe.
video.read_video_indexed`, resized and resampled to 30 fps; the flow of a
video of another rate is the displacement over one 30 fps interval, also
where resampling repeats a frame: `compute_flow`), computes its flow with a
tqdm progress bar over takes and caches it as an .npz (float16 by default)
named by a hash of the video's absolute path, mtime and size and of the flow
settings, so that a changed video or setting is recomputed.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from collections.abc import Iterable, Sequence

import cv2
import numpy as np
import tqdm

from egokin.io import atomic_save_npz
from egokin.observe import video as video_lib

FPS = 30.0
METHODS = ("dis", "farneback")
DIS_PRESETS = {"ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
               "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
               "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM}
_CACHE_VERSION = 3  # 2: resampled videos' flow per output interval; 3: source
# frames timed by their container timestamps (variable-frame-rate video)


@dataclasses.dataclass(frozen=True)
class FlowConfig:
  """How flow is computed; every field is part of the cache key."""

  method: str = "dis"  # "dis" | "farneback"
  preset: str = "medium"  # DIS preset: "ultrafast" | "fast" | "medium"
  width: int = 224  # frames are resized to width x height pixels first
  height: int = 224
  fps: float = FPS  # frames are resampled to this rate first
  dtype: str = "float16"  # storage dtype of cached flow

  def __post_init__(self):
    if self.method not in METHODS:
      raise ValueError(f"FlowConfig.method must be one of {METHODS}, got "
                       f"{self.method!r}")
    if self.preset not in DIS_PRESETS:
      raise ValueError(f"FlowConfig.preset must be one of "
                       f"{sorted(DIS_PRESETS)}, got {self.preset!r}")
    if self.dtype not in ("float16", "float32"):
      raise ValueError(f"FlowConfig.dtype must be float16 or float32, got "
                       f"{self.dtype!r}")
    if self.width <= 0 or self.height <= 0 or self.fps <= 0:
      raise ValueError("FlowConfig: width, height and fps must be positive")


def _gray(frame: np.ndarray) -> np.ndarray:
  frame = np.asarray(frame)
  if frame.ndim == 2:
    return np.ascontiguousarray(frame, np.uint8)
  return cv2.cvtColor(np.ascontiguousarray(frame, np.uint8),
                      cv2.COLOR_RGB2GRAY)


def _pair_flow_fn(config: FlowConfig):
  if config.method == "dis":
    dis = cv2.DISOpticalFlow_create(DIS_PRESETS[config.preset])
    return lambda a, b: dis.calc(a, b, None)
  return lambda a, b: cv2.calcOpticalFlowFarneback(
      a, b, None, pyr_scale=0.5, levels=3, winsize=15, iterations=3,
      poly_n=5, poly_sigma=1.2, flags=0)


def compute_flow(frames: np.ndarray | Sequence[np.ndarray],
                 config: FlowConfig = FlowConfig(),
                 src_index: np.ndarray | None = None,
                 src_time: np.ndarray | None = None) -> np.ndarray:
  """Flow between consecutive frames.

  Args:
    frames: (T, H, W, 3) uint8 RGB or (T, H, W) uint8 gray, at the size and
      rate wanted (no resizing is done here).
    config: method and preset (size, fps and dtype are not used here).
    src_index, src_time: for frames resampled from another rate
      (`egokin.observe.video.read_video_indexed`): the source frame of each
      frame (T,) and its time (T,) in output frame intervals (seconds x
      output fps; i x out_fps / src_fps at a constant rate). Each flow is
      then the displacement over one output interval: the flow between the
      two frames' sources divided by their time gap, and where resampling
      repeated a frame (upsampling), the flow of the source interval ending
      there (else the one starting there) divided by that interval's time,
      rather than the zero flow of a frame with itself.

  Returns:
    (T, H, W, 2) float32 pixel displacements; flow[t] is frame t-1 -> t for
    t >= 1 and flow[0] = flow[1] (zeros for T = 1).
  """
  gray = [_gray(f) for f in frames]
  if not gray:
    raise ValueError("compute_flow: no frames")
  h, w = gray[0].shape
  if len(gray) == 1:
    return np.zeros((1, h, w, 2), np.float32)
  fn = _pair_flow_fn(config)
  if (src_index is None) != (src_time is None):
    raise ValueError("compute_flow: give src_index and src_time together")
  if src_index is None:
    flows = [fn(a, b) for a, b in zip(gray[:-1], gray[1:])]
  else:
    flows = _resampled_flows(gray, np.asarray(src_index),
                             np.asarray(src_time, np.float64), fn)
  flows.insert(0, flows[0])
  return np.stack(flows, 0).astype(np.float32)


def _resampled_flows(gray, src, times, fn):
  """`compute_flow`'s flows 1..T-1 of frames resampled from source frames
  `src` (non-decreasing) taken at `times` (output intervals, increasing with
  the source index)."""
  n = len(gray)
  if (src.shape != (n,) or times.shape != (n,) or np.any(np.diff(src) < 0)
      or np.any(np.diff(times)[np.diff(src) > 0] <= 0)):
    raise ValueError(f"compute_flow: src_index and src_time must be ({n},), "
                     "non-decreasing source frame indices and their times "
                     f"(increasing with the index), got {src} and {times}")
  first = {}  # source index -> its first output frame
  for k, i in enumerate(src):
    first.setdefault(int(i), k)
  raw = {}  # (source a, source b) -> raw flow between them

  def per_interval(a, b):  # the flow a -> b over one output interval
    if (a, b) not in raw:
      raw[(a, b)] = fn(gray[first[a]], gray[first[b]])
    return raw[(a, b)] / (times[first[b]] - times[first[a]])

  flows = []
  for k in range(1, n):
    a, b = int(src[k - 1]), int(src[k])
    if b > a:
      flows.append(per_interval(a, b))
    elif b - 1 in first:
      flows.append(per_interval(b - 1, b))
    elif b + 1 in first:
      flows.append(per_interval(b, b + 1))
    else:  # one source frame repeated: no motion to measure
      flows.append(np.zeros(gray[0].shape + (2,), np.float32))
  return flows


def cache_key(path: str | os.PathLike, config: FlowConfig) -> str:
  """Hex hash of a video's absolute path, mtime, size and the settings."""
  name = os.path.abspath(os.fspath(path))
  st = os.stat(name)
  payload = json.dumps({"path": name, "mtime_ns": st.st_mtime_ns,
                        "size": st.st_size,
                        "config": dataclasses.asdict(config),
                        "version": _CACHE_VERSION}, sort_keys=True)
  return hashlib.sha256(payload.encode()).hexdigest()[:20]


def cache_path(cache_dir: str, path: str | os.PathLike,
               config: FlowConfig) -> str:
  stem = os.path.splitext(os.path.basename(os.fspath(path)))[0]
  return os.path.join(cache_dir, f"{stem}.{cache_key(path, config)}.flow.npz")


def video_flow(path: str | os.PathLike, config: FlowConfig = FlowConfig(),
               cache_dir: str | None = None) -> np.ndarray:
  """Flow (T, H, W, 2) of one video file at the config's size and rate.

  Read from / written to `cache_dir` when given (stored as `config.dtype`;
  the returned array is float32 either way).

  Raises:
    FileNotFoundError / ValueError from `egokin.observe.video.read_video`.
  """
  if not os.path.exists(os.fspath(path)):
    raise FileNotFoundError(f"{os.fspath(path)}: no such video file")
  cached = None if cache_dir is None else cache_path(cache_dir, path, config)
  if cached is not None and os.path.exists(cached):
    try:
      with np.load(cached, allow_pickle=False) as z:
        return z["flow"].astype(np.float32)
    except (OSError, ValueError, KeyError):
      pass  # unreadable cache entry: recompute and overwrite it
  video = video_lib.read_video_indexed(path, (config.width, config.height),
                                       config.fps)
  flow = compute_flow(video.frames, config, video.src_index,
                      video.src_time * config.fps)
  if cached is not None:
    os.makedirs(cache_dir, exist_ok=True)
    atomic_save_npz(cached, flow=flow.astype(config.dtype),
                    fps=np.float64(config.fps),
                    source=np.frombuffer(
                        os.path.abspath(os.fspath(path)).encode(), np.uint8))
  return flow


def video_flows(paths: Iterable[str | os.PathLike],
                config: FlowConfig = FlowConfig(),
                cache_dir: str | None = None,
                progress: bool = True) -> list[np.ndarray]:
  """`video_flow` of many takes, with a tqdm progress bar."""
  paths = list(paths)
  return [video_flow(p, config, cache_dir)
          for p in tqdm.tqdm(paths, desc="optical flow", unit="take",
                             disable=not progress)]


def frames_flows(takes: Iterable[np.ndarray],
                 config: FlowConfig = FlowConfig(),
                 progress: bool = True) -> list[np.ndarray]:
  """`compute_flow` of many in-memory frame arrays (e.g. renders)."""
  takes = list(takes)
  return [compute_flow(f, config)
          for f in tqdm.tqdm(takes, desc="optical flow", unit="take",
                             disable=not progress)]
