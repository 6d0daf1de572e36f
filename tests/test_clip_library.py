"""MotionClip's derived arrays against C MuJoCo, and the padded MotionLibrary.

All clips come from qpos of 64 frames (sliced for other lengths), so
MotionClip.from_qpos jit-compiles once (shared with test_amass's bucket).
"""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egokin import rotations as rot
from egokin.model import smpl_constants as C
from egokin.motion import library
from egokin.motion.clip import ACTIONS, MotionClip

T = 64
DT = 1.0 / 30.0
WRAPPING_HINGE = 5  # this hinge crosses +-pi


def _smooth_qpos(seed):
  """(T, 76) smooth qpos: moving root, tumbling root quaternion, sinusoidal
  hinges, and one hinge turning steadily through +pi (stored wrapped)."""
  rng = np.random.default_rng(seed)
  t = np.arange(T)[:, None] * DT
  q = np.zeros((T, C.NQ))
  q[:, :3] = [0.0, 0.0, 0.9] + np.sin(t * rng.uniform(0.5, 2.0, 3)) * 0.3
  omega = rng.normal(size=3)  # rad/s, plus a slowly turning axis
  aa = np.cumsum(DT * (omega + np.sin(t * [1.0, 2.0, 3.0])), axis=0)
  q[:, 3:7] = Rotation.from_rotvec(aa).as_quat()[:, [3, 0, 1, 2]]
  hinge = (rng.uniform(-1.0, 1.0, 69)
           + 0.8 * np.sin(2 * np.pi * rng.uniform(0.2, 1.0, 69) * t
                          + rng.uniform(0, 2 * np.pi, 69)))
  hinge[:, WRAPPING_HINGE] = 2.5 + 3.0 * t[:, 0]  # 2.5 -> 8.8 rad
  q[:, 7:] = np.asarray(rot.wrap_angle(hinge))
  return q


@pytest.fixture(scope="module")
def base_clips():
  return [MotionClip.from_qpos(f"clip{s}", _smooth_qpos(s)) for s in (0, 1)]


def test_qvel_matches_mj_differentiate_pos(base_clips, humanoid_scene):
  m = humanoid_scene.model
  clip = base_clips[0]
  q = clip.qpos.astype(np.float64)  # the clip's own (normalised) qpos
  jumps = np.abs(np.diff(q[:, 7 + WRAPPING_HINGE]))
  assert jumps.max() > np.pi  # the stored angle really wraps
  # MuJoCo differentiates hinges without wrapping: give it the same
  # configurations with the hinge angles unwrapped in time.
  q_ref = q.copy()
  q_ref[:, 7:] = np.unwrap(q[:, 7:], axis=0)
  ref = np.zeros((T - 1, m.nv))
  for k in range(T - 1):
    mujoco.mj_differentiatePos(m, ref[k], DT, q_ref[k], q_ref[k + 1])
  # float32 qpos differences divided by dt = 1/30: ~1e-5 rad/s of rounding.
  np.testing.assert_allclose(clip.qvel[:-1], ref, atol=5e-4, rtol=1e-4)
  np.testing.assert_array_equal(clip.qvel[-1], clip.qvel[-2])
  assert clip.qvel.shape == (T, C.NV) and clip.qvel.dtype == np.float32


def test_body_pose_matches_mj_kinematics(base_clips, humanoid_scene):
  m, ids = humanoid_scene.model, humanoid_scene.ids
  d = mujoco.MjData(m)
  clip = base_clips[1]
  for k in range(0, T, 7):
    d.qpos[:] = clip.qpos[k]
    mujoco.mj_kinematics(m, d)
    np.testing.assert_allclose(clip.body_pos[k], d.xpos[ids.body], atol=2e-5)
    quat = clip.body_quat[k]
    sign = np.sign(np.sum(quat * d.xquat[ids.body], -1, keepdims=True))
    np.testing.assert_allclose(quat * sign, d.xquat[ids.body], atol=2e-5)
    head = ids.body[C.HEAD_ID]
    np.testing.assert_allclose(clip.head_pose[k, :3], d.xpos[head], atol=2e-5)
    s = np.sign(np.dot(clip.head_pose[k, 3:], d.xquat[head]))
    np.testing.assert_allclose(clip.head_pose[k, 3:] * s, d.xquat[head],
                               atol=2e-5)


# ----------------------------------------------------------------------------
# MotionLibrary.

_LENGTHS = (64, 40, 17, 5, 2, 1, 33, 64, 12, 50)


@pytest.fixture(scope="module")
def clips(base_clips):
  out = []
  for i, n in enumerate(_LENGTHS):
    c = base_clips[i % 2].slice(i, i + n) if i + n <= T else (
        base_clips[i % 2].slice(0, n))
    out.append(dataclasses.replace(c, name=f"c{i}",
                                   action=("sit", "none", "step")[i % 3]))
  return out


@pytest.fixture(scope="module")
def lib(clips):
  return library.from_clips(clips, test_fraction=0.3, seed=3)


def test_lengths_and_padding_repeat_last_frame(lib, clips):
  assert lib.num_clips == len(clips) and lib.max_len == max(_LENGTHS)
  np.testing.assert_array_equal(lib.lengths, _LENGTHS)
  assert lib.names == tuple(c.name for c in clips)
  np.testing.assert_array_equal(lib.action_id,
                                [ACTIONS.index(c.action) for c in clips])
  for i, c in enumerate(clips):
    n = c.num_frames
    for field in ("qpos", "qvel", "body_pos", "body_quat", "head_pose"):
      arr = np.asarray(getattr(lib, field)[i])
      np.testing.assert_array_equal(arr[:n], getattr(c, field))
      np.testing.assert_array_equal(
          arr[n:], np.broadcast_to(getattr(c, field)[-1], arr[n:].shape))
    got = lib.clip(i)
    np.testing.assert_array_equal(got["qpos"], c.qpos)
    np.testing.assert_array_equal(got["obj_pose"], 0.0)  # no object
  assert np.all(np.asarray(lib.obj_class) == -1)


def test_frame_clamps_past_the_end(lib, clips):
  f = lib.frame(jnp.int32(3), jnp.int32(100))
  np.testing.assert_array_equal(f["qpos"], clips[3].qpos[-1])


def test_split_by_clip_deterministic_and_disjoint(lib, clips):
  again = library.from_clips(clips, test_fraction=0.3, seed=3)
  assert again.split == lib.split
  train, test = set(lib.indices("train")), set(lib.indices("test"))
  assert not train & test
  assert train | test == set(range(len(clips)))
  assert len(test) == round(0.3 * len(clips))
  splits = {library.from_clips(clips, test_fraction=0.3, seed=s).split
            for s in range(6)}
  assert len(splits) > 1  # the seed matters
  one = library.from_clips(clips[:1], test_fraction=0.5)
  assert one.split == ("train",)  # a single clip always trains


def test_save_load_round_trip(lib, tmp_path):
  path = str(tmp_path / "lib.npz")
  library.save(lib, path)
  back = library.load(path)
  assert back.names == lib.names and back.split == lib.split
  for a, b in zip(jax.tree_util.tree_leaves(lib),
                  jax.tree_util.tree_leaves(back)):
    assert a.dtype == b.dtype
    np.testing.assert_array_equal(a, b)


def _saved_arrays(lib, tmp_path):
  path = str(tmp_path / "lib.npz")
  library.save(lib, path)
  with np.load(path) as npz:
    return {k: npz[k] for k in npz.files}


def test_load_missing_key(lib, tmp_path):
  arrays = _saved_arrays(lib, tmp_path)
  del arrays["qvel"]
  path = str(tmp_path / "missing.npz")
  np.savez(path, **arrays)
  with pytest.raises(ValueError, match=r"missing\.npz: missing key 'qvel'"):
    library.load(path)


def test_load_wrong_shape(lib, tmp_path):
  arrays = _saved_arrays(lib, tmp_path)
  arrays["qpos"] = arrays["qpos"][..., :75]
  path = str(tmp_path / "shape.npz")
  np.savez(path, **arrays)
  with pytest.raises(ValueError, match=r"shape\.npz: key 'qpos': expected "
                     r"shape \(N, T, 76\), got \(10, 64, 75\)"):
    library.load(path)


def test_sample_start_under_jit(lib):
  """Uniform clips (clip_probs=None) and one-hot clip_probs, many keys."""
  min_frames = 2
  keys = jax.random.split(jax.random.PRNGKey(0), 4096)
  lengths = np.asarray(lib.lengths)
  uniform = jax.jit(jax.vmap(
      lambda k: library.sample_start(lib, k, min_frames)))
  clip, frame = (np.asarray(x) for x in uniform(keys))
  assert clip.min() >= 0 and clip.max() < lib.num_clips
  assert len(np.unique(clip)) == lib.num_clips  # every clip gets sampled
  assert np.all(frame >= 0)
  assert np.all(frame <= np.maximum(lengths[clip] - min_frames, 0))
  assert np.all(frame < lengths[clip])
  # The 64-frame clip's starts reach the last allowed one.
  assert frame[clip == 0].max() == lengths[0] - min_frames
  weighted = jax.jit(jax.vmap(
      lambda k, p: library.sample_start(lib, k, min_frames, p),
      in_axes=(0, None)))
  for j in (3, 5, 0):  # 5 frames, 1 frame (start 0 only), 64 frames
    one_hot = jnp.zeros(lib.num_clips).at[j].set(1.0)
    clip_j, frame_j = (np.asarray(x) for x in weighted(keys, one_hot))
    assert np.all(clip_j == j)
    assert np.all(frame_j >= 0)
    assert np.all(frame_j <= max(lengths[j] - min_frames, 0))
