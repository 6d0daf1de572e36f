"""Reading user videos and writing rendered ones (OpenCV, host side).

`read_video(path, size, fps)` decodes any video OpenCV can open, resizes every
frame to `size` and resamples it to `fps` (30 by default) by nearest frame in
time: output frame k (time k / fps after the first frame) is the source frame
whose time is nearest (ties to the earlier), so a 60 fps video gives every
second frame, a 15 fps one every frame twice, and n source frames give
floor((n - 1/2) * fps / src_fps) + 1 output frames (every output time up to
half a source interval past the last frame; 120 frames at 60 fps give 60,
3 at 24 fps give 4). A source frame's time is its timestamp in the container
(a phone's variable-frame-rate video is resampled by when its frames were
taken), or i / src_fps where the container gives none that increases, and
always when `src_fps` is passed (the caller's rate overrides the file's).
Frames are RGB uint8.

`video_writer(path, fps, size)` is a context manager for writing a video
atomically: frames go to a temporary file next to `path`, which replaces
`path` only when the block exits cleanly. The codec follows the extension:
".mp4" is MPEG-4 part 2 ('mp4v', what every OpenCV build writes and desktop
players read; browsers mostly do not play it), ".webm" is VP9 (else VP8),
which browsers play (OpenCV's pip wheels write it; `can_write(".webm")`
says whether this one does).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import os
import tempfile
from collections.abc import Callable, Iterator
from typing import NamedTuple

import cv2
import numpy as np

from egokin.io import new_file_mode

FPS = 30.0
# What `list_videos` takes from a folder (lower-case extensions).
VIDEO_EXTENSIONS = (".mp4", ".mov", ".m4v", ".avi", ".mkv", ".webm")


@dataclasses.dataclass(frozen=True)
class VideoInfo:
  """What a source video holds, before resampling."""

  path: str
  src_fps: float  # frames per second the container reports
  src_frames: int  # frames decoded
  src_size: tuple[int, int]  # (width, height) in pixels


def _as_size(size: int | tuple[int, int] | None) -> tuple[int, int] | None:
  """An int (square) or (width, height) -> (width, height)."""
  if size is None:
    return None
  if isinstance(size, (int, np.integer)):
    size = (int(size), int(size))
  w, h = (int(s) for s in size)
  if w <= 0 or h <= 0:
    raise ValueError(f"video size must be positive, got {size}")
  return w, h


def _open(path: str | os.PathLike) -> tuple[cv2.VideoCapture, str]:
  name = os.fspath(path)
  if not os.path.exists(name):
    raise FileNotFoundError(f"{name}: no such video file")
  if os.path.isdir(name):
    raise ValueError(f"{name}: is a directory, expected a video file")
  cap = cv2.VideoCapture(name)
  if not cap.isOpened():
    cap.release()
    raise ValueError(
        f"{name}: cannot be read as a video (OpenCV could not open it; is it "
        "a video file in a format FFmpeg decodes?)")
  return cap, name


def iter_video(path: str | os.PathLike,
               size: int | tuple[int, int] | None = None,
               fps: float = FPS,
               src_fps: float | None = None) -> Iterator[np.ndarray]:
  """Streams a video's frames resized and resampled to `fps`.

  Args:
    path: any video file OpenCV (FFmpeg) can decode.
    size: output (width, height) in pixels, or an int for a square; None keeps
      the source size.
    fps: output frame rate (frames per second).
    src_fps: the source frame rate, if the container does not say (or says
      something wrong); by default the container's value.

  Yields:
    (H, W, 3) uint8 RGB frames, output frame k being the source frame nearest
    in time to k / fps.

  Raises:
    FileNotFoundError: `path` does not exist.
    ValueError: the file cannot be decoded, holds no frame, or has no frame
      rate and `src_fps` is not given.
  """
  for _, _, frame in iter_video_indexed(path, size, fps, src_fps)[1]:
    yield frame


def iter_video_indexed(path: str | os.PathLike,
                       size: int | tuple[int, int] | None = None,
                       fps: float = FPS, src_fps: float | None = None):
  """(source rate, iterator of (source index, source time, frame)):
  `iter_video` that also says which source frame each output frame is and
  when it was taken (seconds after the first frame), for consumers that must
  know the time between frames (optical flow of a resampled video). The file
  is opened (and its rate checked) before this returns."""
  if fps <= 0:
    raise ValueError(f"fps must be positive, got {fps}")
  wh = _as_size(size)
  cap, name = _open(path)
  try:
    rate = float(src_fps) if src_fps else float(cap.get(cv2.CAP_PROP_FPS))
    if not np.isfinite(rate) or rate <= 0:
      raise ValueError(f"{name}: the video does not state its frame rate; "
                       "pass src_fps")
  except Exception:
    cap.release()
    raise
  stamped = not src_fps

  def convert(frame):
    if wh is not None and (frame.shape[1], frame.shape[0]) != wh:
      frame = cv2.resize(frame, wh, interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

  def frames():
    k = 0  # next output frame

    def emit(src, until):  # the outputs at or before `until` are `src`
      nonlocal k
      out = None
      while _at_or_before(k / fps, until):
        out = convert(src[2]) if out is None else out
        yield src[0], src[1], out
        k += 1

    prev = None  # (index, time, decoded frame) of the last source frame
    try:
      for cur in _source_frames(cap, rate, stamped):
        if prev is not None:  # the outputs nearer prev than cur
          yield from emit(prev, 0.5 * (prev[1] + cur[1]))
        prev = cur
      if prev is None:
        raise ValueError(f"{name}: the video holds no decodable frame")
      yield from emit(prev, prev[1] + 0.5 / rate)  # half an interval past
    finally:
      cap.release()

  return rate, frames()


def _at_or_before(t: float, limit: float) -> bool:
  # 1 us: containers round timestamps to their time base (ties go to the
  # earlier frame, as with exact times).
  return t <= limit + 1e-6


def _source_frames(cap: cv2.VideoCapture, rate: float, stamped: bool):
  """(index, seconds after the first frame, BGR frame) of each decoded
  frame: the container's timestamp where it increases, else the last time
  plus 1 / rate."""
  i, t0, last = 0, 0.0, None
  while True:
    ok, frame = cap.read()
    if not ok:
      return
    t = cap.get(cv2.CAP_PROP_POS_MSEC) / 1000.0 if stamped else i / rate
    if last is None:
      t0, t = (t if np.isfinite(t) else 0.0), 0.0
    else:
      t -= t0
      if not (np.isfinite(t) and t > last):
        t = last + 1.0 / rate
    yield i, t, frame
    last, i = t, i + 1


class IndexedVideo(NamedTuple):
  """A video read at a rate, with where each output frame came from."""

  frames: np.ndarray  # (T, H, W, 3) uint8 RGB
  src_index: np.ndarray  # (T,) int64 source frame of each
  src_time: np.ndarray  # (T,) float64 its time, seconds after the first
  src_fps: float  # the source rate (the container's or the caller's)


def read_video(path: str | os.PathLike,
               size: int | tuple[int, int] | None = None,
               fps: float = FPS,
               src_fps: float | None = None) -> np.ndarray:
  """A whole video as (T, H, W, 3) uint8 RGB at `fps`; see `iter_video`."""
  return read_video_indexed(path, size, fps, src_fps).frames


def read_video_indexed(path: str | os.PathLike,
                       size: int | tuple[int, int] | None = None,
                       fps: float = FPS,
                       src_fps: float | None = None) -> IndexedVideo:
  """A whole video at `fps` with its frames' source indices and times; see
  `iter_video_indexed`."""
  rate, it = iter_video_indexed(path, size, fps, src_fps)
  rows = list(it)
  return IndexedVideo(np.stack([f for _, _, f in rows], 0),
                      np.array([i for i, _, _ in rows], np.int64),
                      np.array([t for _, t, _ in rows], np.float64), rate)


def list_videos(paths) -> list[str]:
  """Video files of `paths` (files, and folders for the files in them with
  a `VIDEO_EXTENSIONS` extension, sorted), in order.

  Raises:
    FileNotFoundError: a path that does not exist.
    ValueError: a folder without videos, or two videos of the same file name
      stem (their outputs would collide).
  """
  out = []
  for p in map(os.fspath, paths):
    if os.path.isdir(p):
      found = sorted(os.path.join(p, n) for n in os.listdir(p)
                     if n.lower().endswith(VIDEO_EXTENSIONS))
      if not found:
        raise ValueError(f"{p}: no video file ({', '.join(VIDEO_EXTENSIONS)})")
      out.extend(found)
    elif os.path.exists(p):
      out.append(p)
    else:
      raise FileNotFoundError(f"{p}: no such video file or folder")
  stems = {}
  for v in out:
    stem = os.path.splitext(os.path.basename(v))[0]
    if stem in stems:
      raise ValueError(f"{stems[stem]} and {v}: two videos named {stem!r}")
    stems[stem] = v
  return out


def video_info(path: str | os.PathLike) -> VideoInfo:
  """Frame rate, decoded frame count and size of a video (decodes it all)."""
  cap, name = _open(path)
  try:
    n = 0
    while cap.grab():
      n += 1
    if n == 0:
      raise ValueError(f"{name}: the video holds no decodable frame")
    return VideoInfo(
        path=name, src_fps=float(cap.get(cv2.CAP_PROP_FPS)), src_frames=n,
        src_size=(int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
                  int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))))
  finally:
    cap.release()


# Codecs tried in order per extension (OpenCV fourcc codes).
CODECS = {".mp4": ("mp4v",), ".webm": ("VP90", "VP80")}


def _codecs(name: str) -> tuple[str, ...]:
  ext = os.path.splitext(name)[1].lower()
  if ext not in CODECS:
    raise ValueError(f"{name}: video extension must be one of "
                     f"{', '.join(CODECS)}, got {ext!r}")
  return CODECS[ext]


def _open_writer(tmp: str, codecs: tuple[str, ...], fps: float,
                 size: tuple[int, int]):
  for code in codecs:
    writer = cv2.VideoWriter(tmp, cv2.VideoWriter_fourcc(*code), float(fps),
                             size)
    if writer.isOpened():
      return writer
    writer.release()
  return None


@functools.lru_cache(maxsize=None)
def can_write(ext: str) -> bool:
  """Whether this OpenCV build writes videos with extension `ext` (".mp4",
  ".webm"), tried once on a 16 x 16 frame in a temporary folder."""
  codecs = _codecs("x" + ext)
  with tempfile.TemporaryDirectory() as d:
    tmp = os.path.join(d, "probe" + ext)
    writer = _open_writer(tmp, codecs, 30.0, (16, 16))
    if writer is None:
      return False
    writer.write(np.zeros((16, 16, 3), np.uint8))
    writer.release()
    return os.path.getsize(tmp) > 0


@contextlib.contextmanager
def video_writer(path: str | os.PathLike, fps: float,
                 size: tuple[int, int]) -> Iterator[Callable[[np.ndarray],
                                                             None]]:
  """Writes a video atomically, codec by extension (module docstring).

  Args:
    path: destination file (its directory must exist), ".mp4" or ".webm".
    fps: frame rate stored in the container.
    size: (width, height) of every frame, pixels.

  Yields:
    `write(frame)`, taking (H, W, 3) uint8 RGB frames.

  Raises:
    ValueError: another extension.
    RuntimeError: OpenCV cannot open a writer for it (no FFmpeg backend, or
      no encoder for the codec).
  """
  name = os.fspath(path)
  codecs = _codecs(name)
  ext = os.path.splitext(name)[1].lower()
  directory = os.path.dirname(os.path.abspath(name))
  w, h = _as_size(size)
  # OpenCV picks the container from the extension, so keep it last.
  fd, tmp = tempfile.mkstemp(dir=directory,
                             prefix=f".{os.path.basename(name)}.",
                             suffix=".tmp" + ext)
  os.close(fd)
  writer = _open_writer(tmp, codecs, fps, (w, h))
  try:
    if writer is None:
      raise RuntimeError(f"{name}: OpenCV cannot open a video writer with "
                         f"codec {' or '.join(codecs)}")

    def write(frame: np.ndarray) -> None:
      frame = np.asarray(frame)
      if frame.shape != (h, w, 3) or frame.dtype != np.uint8:
        raise ValueError(f"{name}: expected a ({h}, {w}, 3) uint8 frame, got "
                         f"{frame.shape} {frame.dtype}")
      writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))

    yield write
    writer.release()
    os.chmod(tmp, new_file_mode(name))  # not mkstemp's 0o600
    os.replace(tmp, name)
  finally:
    if writer is not None:
      writer.release()
    with contextlib.suppress(FileNotFoundError):
      os.unlink(tmp)
