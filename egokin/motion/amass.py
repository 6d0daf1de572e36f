"""AMASS motion files -> 30 fps clips and a motion library.

An AMASS file is an .npz with, per frame, SMPL-family pose parameters and the
translation of the body model's origin, in AMASS's z-up world:

* `poses` (T, 72) SMPL, (T, 156) SMPL-H (root 3, 21 body joints 63, 30
  finger joints 90) or (T, 165) SMPL-X (root 3, body 63, jaw 3, eyes 6,
  fingers 90); or, in AMASS's newer SMPL-X files, the
  split keys `root_orient` (T, 3) + `pose_body` (T, 63) (+ `pose_hand`,
  unused). `poses` wins when both are present.
* `trans` (T, 3), metres.
* `mocap_framerate` (SMPL-H releases) or `mocap_frame_rate` (SMPL-X), Hz.
* `betas` and `gender`: read and kept as metadata on `AmassMotion`.

Only the mean SMPL shape is used: the humanoid's offsets are the mean-shape
SMPL offsets (`smpl_constants`), whatever `betas` and `gender` say, so a
subject's limb lengths are not reproduced. SMPL-H and SMPL-X replace SMPL's
L_Hand / R_Hand joints (22, 23) by finger chains; the first 22 joints
(root + 21 body joints) are the same as SMPL's, and joints 22 and 23 are set
to zero rotation.

Frames are resampled to 30 fps (`egokin.motion.resample`) and converted with
`smpl_to_qpos(..., up_axis="z")`.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Sequence

import numpy as np

from egokin.io import FileFormatError, check_array
from egokin.motion import library as library_lib
from egokin.motion import resample as resample_lib
from egokin.motion import smpl
from egokin.motion.clip import bucket_size, pad_frames
from egokin.motion.clip import FPS, MotionClip

# Pose widths per body model, and how many leading entries are SMPL's first
# 22 joints (root + 21 body joints).
POSE_WIDTHS = {72: "smpl", 156: "smplh", 165: "smplx"}
_BODY = 66
_FRAMERATE_KEYS = ("mocap_framerate", "mocap_frame_rate")


@dataclasses.dataclass(frozen=True, eq=False)
class AmassMotion:
  """One AMASS file as read, before resampling (SMPL layout, z-up world)."""

  path: str
  pose_aa: np.ndarray  # (T, 72) SMPL axis-angle (rad); joints 22, 23 zero
  trans: np.ndarray  # (T, 3) model-origin translation (m), z-up
  fps: float  # Hz
  body_model: str  # "smpl", "smplh" or "smplx"
  betas: np.ndarray | None  # shape coefficients (unused: mean shape)
  gender: str | None  # unused: mean shape

  @property
  def num_frames(self) -> int:
    return int(self.pose_aa.shape[0])


def _open(path: str):
  """np.load without pickle; every failure becomes a FileFormatError."""
  try:
    npz = np.load(path, allow_pickle=False)
  except FileNotFoundError:
    raise
  except IsADirectoryError:
    raise FileFormatError(f"{path}: is a directory, not an .npz file")
  except Exception as e:  # BadZipFile (truncated), pickled data, ...
    raise FileFormatError(
        f"{path}: not a readable .npz file ({type(e).__name__}: {e})") from e
  if not isinstance(npz, np.lib.npyio.NpzFile):
    raise FileFormatError(f"{path}: a single .npy array, not an .npz archive "
                          "of AMASS keys ('poses', 'trans', ...)")
  return npz


def _get(path: str, npz, key: str) -> np.ndarray:
  """Reads one member; a truncated or corrupt member names the key."""
  try:
    return npz[key]
  except Exception as e:  # zlib.error, EOFError, BadZipFile, object arrays
    raise FileFormatError(f"{path}: key {key!r}: unreadable "
                          f"({type(e).__name__}: {e})") from e


def _missing(path: str, npz, keys: str) -> FileFormatError:
  found = ", ".join(repr(k) for k in sorted(npz.files)) or "none"
  return FileFormatError(f"{path}: missing key {keys} (found: {found})")


def _read_pose(path: str, npz, dims: dict) -> tuple[np.ndarray, str]:
  if "poses" in npz.files:
    poses = _get(path, npz, "poses")
    check_array(path, "poses", poses, ("T", None), dims=dims)
    if poses.shape[1] not in POSE_WIDTHS:
      raise FileFormatError(
          f"{path}: key 'poses': expected shape (T, 72) (SMPL), (T, 156) "
          f"(SMPL-H) or (T, 165) (SMPL-X), got {tuple(poses.shape)}")
    return poses[:, :_BODY], POSE_WIDTHS[poses.shape[1]]
  if "root_orient" not in npz.files and "pose_body" not in npz.files:
    raise _missing(path, npz, "'poses' (or 'root_orient' + 'pose_body')")
  parts = []
  for key, width in (("root_orient", 3), ("pose_body", 63)):
    if key not in npz.files:
      raise _missing(path, npz, f"{key!r} (split pose keys need both "
                     "'root_orient' (T, 3) and 'pose_body' (T, 63))")
    parts.append(check_array(path, key, _get(path, npz, key), ("T", width),
                             dims=dims))
  return np.concatenate(parts, axis=1), "smplx"


def _read_fps(path: str, npz) -> float:
  key = next((k for k in _FRAMERATE_KEYS if k in npz.files), None)
  if key is None:
    raise _missing(path, npz, "'mocap_framerate' (or 'mocap_frame_rate'), "
                   "the frame rate in Hz")
  value = _get(path, npz, key)
  if value.size != 1 or value.dtype.kind not in "fiu":
    raise FileFormatError(f"{path}: key {key!r}: expected a scalar frame rate "
                          f"(Hz), got shape {value.shape} dtype {value.dtype}")
  fps = float(value.reshape(()))
  if not math.isfinite(fps) or fps <= 0:
    raise FileFormatError(f"{path}: key {key!r}: expected a positive finite "
                          f"frame rate (Hz), got {fps}")
  return fps


def _read_metadata(path: str, npz) -> tuple[np.ndarray | None, str | None]:
  """betas and gender, best effort: they are not used (mean shape)."""
  betas = gender = None
  if "betas" in npz.files:
    raw = np.asarray(_get(path, npz, "betas"))
    if raw.ndim == 2 and raw.shape[0] == 1:  # (1, N), as some exports store
      raw = raw[0]
    betas = check_array(path, "betas", raw, (None,))
  if "gender" in npz.files:
    try:
      g = npz["gender"]
    except Exception:  # e.g. a pickled object array: metadata only, skip it
      g = None
    if g is not None and g.dtype.kind in "US" and g.size == 1:
      g = g.reshape(()).item()
      gender = g.decode() if isinstance(g, bytes) else str(g)
  return betas, gender


def read_amass(path: str | os.PathLike) -> AmassMotion:
  """Reads and validates one AMASS .npz (no resampling).

  Args:
    path: the .npz file.

  Returns:
    The motion in SMPL layout (T, 72), see the module docstring.

  Raises:
    FileNotFoundError: no such file.
    FileFormatError (a ValueError): unreadable / truncated file, missing key,
      wrong shape, non-finite values or a missing / non-positive frame rate;
      the message names the file, the key and the expected shape.
  """
  path = os.fspath(path)
  with _open(path) as npz:
    dims: dict = {}
    body, model = _read_pose(path, npz, dims)
    if "trans" not in npz.files:
      raise _missing(path, npz, "'trans' (T, 3), the root translation (m)")
    trans = check_array(path, "trans", _get(path, npz, "trans"), ("T", 3),
                        dims=dims)
    fps = _read_fps(path, npz)
    betas, gender = _read_metadata(path, npz)
  if body.shape[0] < 1:
    raise FileFormatError(f"{path}: key 'poses': no frames")
  pose = np.zeros((body.shape[0], 72), np.float64)
  pose[:, :_BODY] = body
  return AmassMotion(path=path, pose_aa=pose, trans=trans.astype(np.float64),
                     fps=fps, body_model=model, betas=betas, gender=gender)


def motion_to_clip(motion: AmassMotion, *, name: str, action: str = "none",
                   min_frames: int = 2) -> MotionClip:
  """Resamples an `AmassMotion` to 30 fps and builds its clip."""
  pose, trans = resample_lib.resample_smpl(motion.pose_aa, motion.trans,
                                           motion.fps, FPS)
  n = pose.shape[0]
  if n < min_frames:
    raise FileFormatError(
        f"{motion.path}: key 'poses': too short: {motion.num_frames} frames "
        f"at {motion.fps:g} fps give {n} frame(s) at {FPS:g} fps, need at "
        f"least {min_frames}")
  size = bucket_size(n)
  qpos = np.asarray(smpl.smpl_to_qpos(
      pad_frames(pose, size), pad_frames(trans, size),
      up_axis="z"))[:n]
  return MotionClip.from_qpos(name, qpos, action=action)


def load_amass(path: str | os.PathLike, *, name: str | None = None,
               action: str = "none", min_frames: int = 2) -> MotionClip:
  """Loads one AMASS .npz as a 30 fps clip of the mean-shape humanoid.

  `betas` and `gender` are read (see `read_amass`) but not used: the clip is
  the mean SMPL shape driven by the file's joint rotations and translation.

  Args:
    path: AMASS .npz (SMPL, SMPL-H or SMPL-X layout, see the module doc).
    name: clip name; defaults to the file name without ".npz".
    action: the clip's action label (one of `clip.ACTIONS`).
    min_frames: fewest frames at 30 fps accepted.

  Returns:
    A clip with `qpos` (T', 76) in MuJoCo's z-up world and `fps == 30`, T' =
    floor((T - 1) * 30 / fps_in) + 1.

  Raises:
    FileNotFoundError: no such file.
    ValueError: see `read_amass`; also a clip shorter than `min_frames`.
  """
  motion = read_amass(path)
  if name is None:
    name = os.path.basename(motion.path)
    name = name[:-4] if name.endswith(".npz") else name
  return motion_to_clip(motion, name=name, action=action,
                        min_frames=min_frames)


def find_npz_files(src_dir: str | os.PathLike,
                   exclude: Sequence[str | os.PathLike] = ()) -> list[str]:
  """Sorted .npz paths under `src_dir` (hidden files and dirs skipped)."""
  src = os.fspath(src_dir)
  if not os.path.exists(src):
    raise FileNotFoundError(f"{src}: no such directory")
  if not os.path.isdir(src):
    raise FileNotFoundError(f"{src}: not a directory")
  excluded = {os.path.realpath(os.fspath(p)) for p in exclude}
  out = []
  for root, dirs, files in os.walk(src):
    dirs[:] = sorted(d for d in dirs if not d.startswith("."))
    for f in sorted(files):
      p = os.path.join(root, f)
      if (f.endswith(".npz") and not f.startswith(".")
          and os.path.realpath(p) not in excluded):
        out.append(p)
  return out


def import_amass_dir(src_dir: str | os.PathLike, out_path: str | os.PathLike,
                     *, test_fraction: float = 0.2, seed: int = 0,
                     min_frames: int = 2, progress: bool = True
                     ) -> tuple[library_lib.MotionLibrary,
                                list[tuple[str, str]]]:
  """Imports every AMASS .npz under `src_dir` into one motion library file.

  Files are visited in sorted order (deterministic). A file that cannot be
  read (no pose keys, e.g. AMASS's `shape.npz`; corrupt or truncated; bad
  values; too short) is skipped and listed with the reason. Clip names are
  paths relative to `src_dir` without ".npz"; actions are "none". The
  library is split train / test by clip (`library.from_clips`) and written
  atomically with `library.save`.

  Args:
    src_dir: directory tree of AMASS .npz files.
    out_path: the library .npz to write (its directory is created).
    test_fraction: fraction of clips in the test split.
    seed: split seed.
    min_frames: fewest frames at 30 fps for a clip to be kept.
    progress: show a tqdm progress bar (stderr).

  Returns:
    (library, skipped): skipped is a list of (path, reason).

  Raises:
    FileNotFoundError: `src_dir` missing, not a directory, or without .npz.
    ValueError: no file could be imported (the reasons are in the message).
  """
  from tqdm import tqdm
  if not 0.0 <= test_fraction <= 1.0:
    raise ValueError(f"test_fraction must be in [0, 1], got {test_fraction}")
  src = os.fspath(src_dir)
  files = find_npz_files(src, exclude=[out_path])
  if not files:
    raise FileNotFoundError(f"{src}: no .npz files found")
  clips, skipped = [], []
  for path in tqdm(files, desc="import-amass", unit="file",
                   disable=not progress):
    name = os.path.relpath(path, src)[:-4]
    try:
      clips.append(motion_to_clip(read_amass(path), name=name,
                                  min_frames=min_frames))
    except (ValueError, OSError) as e:
      reason = str(e)
      if reason.startswith(path + ": "):  # the path is listed next to it
        reason = reason[len(path) + 2:]
      skipped.append((path, reason))
  if not clips:
    shown = "; ".join(f"{path}: {reason}" for path, reason in skipped[:3])
    more = f" (and {len(skipped) - 3} more)" if len(skipped) > 3 else ""
    raise ValueError(f"{src}: none of the {len(files)} .npz files could be "
                     f"imported: {shown}{more}")
  lib = library_lib.from_clips(clips, test_fraction=test_fraction, seed=seed)
  out = os.fspath(out_path)
  os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
  library_lib.save(lib, out)
  return lib, skipped
