"""Optical flow on synthetic shifts, video reading / resampling, flow cache."""

import os
import struct

import cv2
import numpy as np
import pytest

from egokin.observe import flow as flow_lib
from egokin.observe import video as video_lib


def _texture(size=96, seed=0):
  """Smooth random texture, uint8 RGB (H, W, 3)."""
  rng = np.random.default_rng(seed)
  noise = rng.uniform(0, 255, (size, size)).astype(np.float32)
  img = cv2.GaussianBlur(noise, (0, 0), 2.0)
  img = (img - img.min()) / (img.max() - img.min()) * 255
  return np.repeat(img.astype(np.uint8)[..., None], 3, -1)


@pytest.mark.parametrize("method", ["dis", "farneback"])
@pytest.mark.parametrize("shift, axis", [(3, 1), (-3, 1), (2, 0)])
def test_flow_recovers_a_numpy_shift(method, shift, axis):
  a = _texture()
  b = np.roll(a, shift, axis=axis)  # content moves by +shift along axis
  f = flow_lib.compute_flow(np.stack([a, b]),
                            flow_lib.FlowConfig(method=method))
  assert f.shape == (2, 96, 96, 2) and f.dtype == np.float32
  np.testing.assert_array_equal(f[0], f[1])  # padded by repeating the first
  inner = f[1, 12:-12, 12:-12]  # away from the wrapped border
  want = np.zeros(2)
  want[1 - axis] = shift  # flow is (dx, dy): x is axis 1
  np.testing.assert_allclose(np.median(inner.reshape(-1, 2), 0), want,
                             atol=1.0)


def test_flow_of_a_single_frame_is_zero():
  f = flow_lib.compute_flow(_texture()[None])
  assert f.shape == (1, 96, 96, 2) and not f.any()


def _write_video(path, n, fps, size=32, shift=1):
  base = _texture(size, seed=1)
  with video_lib.video_writer(path, fps, (size, size)) as write:
    for i in range(n):
      write(np.roll(base, shift * i, axis=1))


def test_missing_and_non_video_files(tmp_path):
  with pytest.raises(FileNotFoundError, match="nope.mp4"):
    video_lib.read_video(tmp_path / "nope.mp4")
  bad = tmp_path / "notes.mp4"
  bad.write_text("this is not a video")
  with pytest.raises(ValueError, match="notes.mp4.*cannot be read as a video"):
    video_lib.read_video(bad)
  with pytest.raises(ValueError, match="is a directory"):
    video_lib.read_video(tmp_path)
  with pytest.raises(FileNotFoundError, match="nope.mp4"):
    flow_lib.video_flow(tmp_path / "nope.mp4")


def test_resampling_60fps_gives_half_the_frames(tmp_path):
  path = tmp_path / "v60.mp4"
  _write_video(path, 20, 60.0)
  info = video_lib.video_info(path)
  assert info.src_frames == 20 and info.src_fps == pytest.approx(60.0)
  frames = video_lib.read_video(path, size=(24, 16))
  assert frames.shape == (10, 16, 24, 3) and frames.dtype == np.uint8
  native = video_lib.read_video(path, fps=60.0)
  assert native.shape == (20, 32, 32, 3)
  # Nearest frame in time: output k is source frame 2k.
  np.testing.assert_array_equal(video_lib.read_video(path), native[::2])
  # Upsampling 15 -> 30 fps repeats frames.
  path15 = tmp_path / "v15.mp4"
  _write_video(path15, 5, 15.0)
  assert video_lib.read_video(path15).shape[0] == 10


def test_resampled_flow_is_per_output_interval():
  """Frames of source indices [0, 1, 1, 2, 4] (a 4 px/source-frame pan) at
  ratio 0.5 (15 -> 30 fps): a repeated frame gets the motion of its source
  interval, a gap of two source frames is halved, all scaled to 2 px."""
  base = _texture(seed=3)
  src = np.array([0, 1, 1, 2, 4])
  frames = np.stack([np.roll(base, 4 * i, axis=1) for i in src])
  f = flow_lib.compute_flow(frames, src_index=src, src_time=src * 2.0)
  dx = np.median(f[:, 12:-12, 12:-12, 0].reshape(5, -1), 1)
  np.testing.assert_allclose(dx, [2.0] * 5, atol=0.5)
  plain = flow_lib.compute_flow(frames)  # without the indices: 0 at the repeat
  assert abs(np.median(plain[2, 12:-12, 12:-12, 0])) < 0.5
  with pytest.raises(ValueError, match="non-decreasing"):
    flow_lib.compute_flow(frames, src_index=src[::-1], src_time=src * 2.0)
  with pytest.raises(ValueError, match="non-decreasing"):  # time runs back
    flow_lib.compute_flow(frames, src_index=src, src_time=-src * 2.0)
  with pytest.raises(ValueError, match="together"):
    flow_lib.compute_flow(frames, src_index=src)


def _set_frame_rates(path, rates):
  """Rewrites an mp4's video sample durations (its `stts` box) to 1 /
  `rates` (fps per frame): a variable-frame-rate file made from OpenCV's
  constant-rate one. FFmpeg writes `moov` after `mdat`, so a longer `stts`
  moves no sample data (asserted); only the sizes of the boxes that hold it
  change."""
  data = bytearray(open(path, "rb").read())
  holders = (b"moov", b"trak", b"mdia", b"minf", b"stbl")
  found = {}

  def walk(start, end, parents):
    pos = start
    while pos < end:
      size = struct.unpack(">I", data[pos:pos + 4])[0]
      kind = bytes(data[pos + 4:pos + 8])
      found.setdefault(kind, (pos, size, parents))
      if kind in holders:
        walk(pos + 8, pos + size, parents + (pos,))
      pos += size
  walk(0, len(data), ())
  assert found[b"mdat"][0] < found[b"moov"][0]
  mdhd = found[b"mdhd"][0]
  assert data[mdhd + 8] == 0  # version 0: 32-bit times
  scale = struct.unpack(">I", data[mdhd + 20:mdhd + 24])[0]
  assert all(scale % r == 0 for r in rates)  # whole ticks
  pos, size, parents = found[b"stts"]
  body = struct.pack(">II", 0, len(rates)) + b"".join(
      struct.pack(">II", 1, scale // r) for r in rates)
  box = struct.pack(">I", 8 + len(body)) + b"stts" + body
  grow = len(box) - size
  data[pos:pos + size] = box
  for p in parents:
    old = struct.unpack(">I", data[p:p + 4])[0]
    data[p:p + 4] = struct.pack(">I", old + grow)
  open(path, "wb").write(bytes(data))


def test_variable_frame_rate_video_is_resampled_by_its_timestamps(tmp_path):
  """12 frames, the first 8 taken at 60 fps and the last 4 at 15 fps (same
  duration as 12 at 30 fps), panning 2 px a frame: read at 30 fps by time,
  frames 0, 2, 4, 6, 8, 8, 9, 9, 10, 10, 11 (nearest, ties to the earlier)
  where the nominal rate would give every frame once; the flow per output
  interval is the pan's speed, 4 px then 1 px."""
  path = tmp_path / "vfr.mp4"
  _write_video(path, 12, 30.0, size=64, shift=2)
  _set_frame_rates(path, [60] * 8 + [15] * 4)
  video = video_lib.read_video_indexed(path, 64)
  want = [0, 2, 4, 6, 8, 8, 9, 9, 10, 10, 11]
  np.testing.assert_array_equal(video.src_index, want)
  t = np.r_[np.arange(8) / 60.0, 8 / 60.0 + np.arange(4) / 15.0]
  np.testing.assert_allclose(video.src_time, t[want], atol=1e-6)
  # The caller's rate overrides the timestamps: every frame once.
  fixed = video_lib.read_video_indexed(path, 64, src_fps=30.0)
  np.testing.assert_array_equal(fixed.src_index, np.arange(12))
  f = flow_lib.video_flow(path, flow_lib.FlowConfig(width=64, height=64))
  dx = np.median(f[1:, 8:-8, 8:-8, 0].reshape(len(want) - 1, -1), 1)
  np.testing.assert_allclose(dx, [4.0] * 4 + [1.0] * 6, atol=0.4)


def test_constant_rate_timestamps_are_index_over_rate(tmp_path):
  path = tmp_path / "v24.mp4"
  _write_video(path, 10, 24.0)
  video = video_lib.read_video_indexed(path, fps=24.0)
  np.testing.assert_array_equal(video.src_index, np.arange(10))
  np.testing.assert_allclose(video.src_time, np.arange(10) / 24.0, atol=1e-6)
  assert video.src_fps == pytest.approx(24.0)


@pytest.mark.parametrize("src_fps, shift", [(24.0, 2), (60.0, 1)])
def test_video_flow_of_other_rates_has_no_zero_frames(tmp_path, src_fps,
                                                      shift):
  """A pan of `shift` px per source frame read at 30 fps moves
  shift * src_fps / 30 px per output frame, in every frame (a 24 fps video's
  repeated frames used to give zero flow every fifth frame)."""
  path = tmp_path / f"pan{int(src_fps)}.mp4"
  _write_video(path, 24, src_fps, size=64, shift=shift)
  cfg = flow_lib.FlowConfig(width=64, height=64)
  f = flow_lib.video_flow(path, cfg)
  assert f.shape[0] == len(video_lib.read_video(path, 64))
  dx = np.median(f[1:, 8:-8, 8:-8, 0].reshape(f.shape[0] - 1, -1), 1)
  np.testing.assert_allclose(dx, shift * src_fps / 30.0, atol=0.4)


def test_video_flows_are_cached_by_file_and_settings(tmp_path):
  path = tmp_path / "take.mp4"
  _write_video(path, 6, 30.0, size=48, shift=2)
  cache = tmp_path / "cache"
  cfg = flow_lib.FlowConfig(width=48, height=48, preset="fast")
  (f,) = flow_lib.video_flows([path], cfg, str(cache), progress=False)
  assert f.shape == (6, 48, 48, 2)
  files = os.listdir(cache)
  assert len(files) == 1
  with np.load(cache / files[0]) as z:
    assert z["flow"].dtype == np.float16
  again = flow_lib.video_flow(path, cfg, str(cache))
  np.testing.assert_array_equal(again, f.astype(np.float16).astype(np.float32))
  assert np.median(f[1:, 8:-8, 8:-8, 0]) == pytest.approx(2.0, abs=1.0)
  flow_lib.video_flow(path, flow_lib.FlowConfig(width=48, height=48,
                                                method="farneback"),
                      str(cache))
  assert len(os.listdir(cache)) == 2  # new settings, new entry
  st = os.stat(path)
  os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
  assert flow_lib.cache_path(str(cache), path, cfg) != str(cache / files[0])
  with pytest.raises(ValueError, match="method"):
    flow_lib.FlowConfig(method="raft")
