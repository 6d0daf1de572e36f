"""Tests of egokin.rotations against scipy.spatial.transform.Rotation.

Inputs are float32 (the library's working precision), references are float64.
Quaternion comparisons are up to sign unless a canonical sign is promised.
"""

import inspect
import types
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from egokin import rotations


def _jit_to_numpy(fn):
  jitted = jax.jit(fn)
  return lambda *args: np.asarray(jitted(*args))


# Functions are called jitted, with numpy outputs: one compile per function
# and shape keeps the test fast (eager mode, or indexing jax arrays, compiles
# every primitive separately).
rot = types.SimpleNamespace(**{
    name: _jit_to_numpy(fn) for name, fn in vars(rotations).items()
    if inspect.isfunction(fn) and not name.startswith("_")})
rot.quat_identity = rotations.quat_identity
rot.FORWARD = rotations.FORWARD

ATOL = 1e-5  # float32 round-off on unit-scale outputs.
ATOL_ANGLE = 1e-4  # Angles through atan2 / long compositions in float32.
N = 300
BATCH = (5, 7)


def _xyzw(q):
  return np.asarray(q)[..., [1, 2, 3, 0]]


def _wxyz(q):
  return np.asarray(q)[..., [3, 0, 1, 2]]


def _f32(x):
  return np.asarray(x, np.float32)


def _scipy(q):
  """scipy Rotation of (..., 4) wxyz quaternions, flattened."""
  return Rotation.from_quat(_xyzw(np.asarray(q, np.float64)).reshape(-1, 4))


def _assert_same_quat(a, b, atol=ATOL):
  """a, b equal up to the sign of each quaternion."""
  a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
  assert a.shape == b.shape
  sign = np.where(np.sum(a * b, axis=-1, keepdims=True) < 0, -1.0, 1.0)
  np.testing.assert_allclose(a, sign * b, atol=atol)


def _assert_same_angle(a, b, atol=ATOL_ANGLE):
  """Angles equal modulo 2 pi."""
  d = np.angle(np.exp(1j * (np.asarray(a, np.float64) - np.asarray(b))))
  np.testing.assert_allclose(d, 0.0, atol=atol)


def _edge_quats():
  """Identity, 180 deg turns, tiny angles and negative-w quaternions (wxyz)."""
  axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0], [1, -1, 1],
                   [0, 1, -1], [-1, 0, 0]], np.float64)
  axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
  quats = [[1.0, 0, 0, 0], [-1.0, 0, 0, 0]]
  for angle in (np.pi, np.pi - 1e-4, 1e-8, 1e-4, 2.0):
    rv = axes * angle
    quats += list(_wxyz(Rotation.from_rotvec(rv).as_quat()))
  quats = np.array(quats)
  return np.concatenate([quats, -quats[2:]])  # Also w < 0 versions.


@pytest.fixture(scope="module")
def quats():
  """(N,) random unit quaternions, wxyz, float64, both signs of w."""
  q = _wxyz(Rotation.random(N, random_state=0).as_quat())
  flip = np.random.default_rng(1).random(N) < 0.5
  return np.where(flip[:, None], -q, q)


@pytest.fixture(scope="module")
def all_quats(quats):
  return np.concatenate([quats, _edge_quats()])


@pytest.fixture(scope="module")
def batched():
  """Two independent (5, 7, 4) quaternion batches, wxyz, float64."""
  qa, qb = (_wxyz(Rotation.random(35, random_state=s).as_quat())
            .reshape(BATCH + (4,)) for s in (2, 3))
  return qa, qb


def test_quat_mul_conj_inv(batched):
  qa, qb = batched
  got = rot.quat_mul(_f32(qa), _f32(qb))
  want = _wxyz((_scipy(qa) * _scipy(qb)).as_quat()).reshape(got.shape)
  _assert_same_quat(got, want)
  # Broadcasting of leading dims.
  assert rot.quat_mul(_f32(qa[:, :1]), _f32(qb[:1])).shape == BATCH + (4,)
  ident = np.broadcast_to([1.0, 0, 0, 0], BATCH + (4,))
  np.testing.assert_allclose(rot.quat_mul(_f32(qa), rot.quat_conj(_f32(qa))),
                             ident, atol=ATOL)
  scaled = 3.0 * qa
  np.testing.assert_allclose(
      rot.quat_mul(_f32(scaled), rot.quat_inv(_f32(scaled))), ident, atol=ATOL)
  normed = rot.quat_normalize(_f32(scaled))
  np.testing.assert_allclose(normed, qa, atol=ATOL)
  assert not np.any(np.isnan(rot.quat_normalize(jnp.zeros(4))))


def test_quat_identity():
  assert rot.quat_identity().shape == (4,)
  q = rot.quat_identity((2, 3))
  assert q.shape == (2, 3, 4) and q.dtype == jnp.float32
  np.testing.assert_array_equal(q[1, 2], [1, 0, 0, 0])


def test_quat_rotate(all_quats):
  v = np.random.default_rng(4).normal(size=(len(all_quats), 3))
  r = _scipy(all_quats)
  np.testing.assert_allclose(rot.quat_rotate(_f32(all_quats), _f32(v)),
                             r.apply(v), atol=ATOL_ANGLE)  # |v| up to ~4.
  np.testing.assert_allclose(rot.quat_rotate_inv(_f32(all_quats), _f32(v)),
                             r.inv().apply(v), atol=ATOL_ANGLE)
  # One vector broadcast against a batch of quaternions.
  got = rot.quat_rotate(_f32(all_quats), _f32(v[0]))
  np.testing.assert_allclose(got, r.apply(v[0]), atol=ATOL_ANGLE)


def test_matrix_round_trip(all_quats):
  r = _scipy(all_quats)
  m = rot.quat_to_matrix(_f32(all_quats))
  np.testing.assert_allclose(m, r.as_matrix(), atol=ATOL)
  # Non-unit quaternions give the matrix of their normalisation.
  np.testing.assert_allclose(rot.quat_to_matrix(_f32(2.5 * all_quats)),
                             r.as_matrix(), atol=ATOL)
  q = rot.matrix_to_quat(_f32(r.as_matrix()))
  assert np.all(np.asarray(q)[:, 0] >= 0)
  _assert_same_quat(q, all_quats)
  np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=ATOL)
  # Batched shapes.
  mb = rot.quat_to_matrix(_f32(all_quats[:35].reshape(BATCH + (4,))))
  assert mb.shape == BATCH + (3, 3)
  _assert_same_quat(rot.matrix_to_quat(mb),
                    all_quats[:35].reshape(BATCH + (4,)))


def test_axis_angle(all_quats):
  rng = np.random.default_rng(5)
  axis = rng.normal(size=(N, 3))
  axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
  angle = rng.uniform(-np.pi, np.pi, size=N)
  angle[:10] = [0.0, 1e-9, 1e-7, 1e-5, 1e-3, -1e-4, 3.0, -3.1, 0.5, 2.0]
  want = _wxyz(Rotation.from_rotvec(axis * angle[:, None]).as_quat())
  _assert_same_quat(rot.quat_from_axis_angle(_f32(axis), _f32(angle)), want)
  _assert_same_quat(rot.axis_angle_to_quat(_f32(axis * angle[:, None])), want)
  np.testing.assert_allclose(
      rot.axis_angle_to_matrix(_f32(axis * angle[:, None])),
      Rotation.from_rotvec(axis * angle[:, None]).as_matrix(), atol=ATOL)

  aa = np.asarray(rot.quat_to_axis_angle(_f32(all_quats)))
  ref = _scipy(all_quats).as_rotvec()
  angles = np.linalg.norm(ref, axis=-1)
  assert np.all(np.linalg.norm(aa, axis=-1) <= np.pi + 1e-6)
  # The sign of a 180 deg rotation vector is arbitrary: compare away from pi
  # directly, and everywhere as rotations.
  away = angles < np.pi - 1e-3
  np.testing.assert_allclose(aa[away], ref[away], atol=ATOL_ANGLE)
  _assert_same_quat(rot.axis_angle_to_quat(_f32(aa)), all_quats)
  np.testing.assert_allclose(
      rot.matrix_to_axis_angle(_f32(_scipy(all_quats[away]).as_matrix())),
      ref[away], atol=ATOL_ANGLE)
  # Tiny angles keep their relative precision.
  tiny = _wxyz(Rotation.from_rotvec([[1e-7, -2e-7, 3e-7]]).as_quat())
  np.testing.assert_allclose(rot.quat_to_axis_angle(_f32(tiny)),
                             [[1e-7, -2e-7, 3e-7]], rtol=1e-5, atol=0)


def test_q_and_minus_q_equivalent(all_quats):
  q, mq = _f32(all_quats), _f32(-all_quats)
  away = np.linalg.norm(_scipy(all_quats).as_rotvec(), axis=-1) < np.pi - 1e-3
  np.testing.assert_allclose(rot.quat_to_axis_angle(q)[away],
                             rot.quat_to_axis_angle(mq)[away], atol=ATOL)
  np.testing.assert_allclose(rot.quat_to_matrix(q), rot.quat_to_matrix(mq),
                             atol=ATOL)
  np.testing.assert_allclose(rot.quat_angle(q), rot.quat_angle(mq), atol=ATOL)
  _assert_same_angle(rot.get_heading(q), rot.get_heading(mq), atol=ATOL)
  _assert_same_angle(rot.quat_to_euler_zyx(q), rot.quat_to_euler_zyx(mq))


def test_rot6d(all_quats):
  m = _scipy(all_quats).as_matrix()
  x = rot.matrix_to_rot6d(_f32(m))
  np.testing.assert_allclose(x, np.concatenate([m[:, :, 0], m[:, :, 1]], -1),
                             atol=1e-7)
  np.testing.assert_allclose(rot.rot6d_to_matrix(x), m, atol=ATOL)
  np.testing.assert_allclose(rot.quat_to_rot6d(_f32(all_quats)), x, atol=ATOL)
  _assert_same_quat(rot.rot6d_to_quat(x), all_quats)
  # Arbitrary (non-orthonormal) inputs give proper rotations whose first
  # column is the normalised first 3-vector.
  y = np.random.default_rng(6).normal(size=BATCH + (6,))
  r = np.asarray(rot.rot6d_to_matrix(_f32(y)), np.float64)
  eye = np.broadcast_to(np.eye(3), BATCH + (3, 3))
  np.testing.assert_allclose(np.swapaxes(r, -1, -2) @ r, eye, atol=ATOL)
  np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=ATOL)
  np.testing.assert_allclose(
      r[..., :, 0],
      y[..., :3] / np.linalg.norm(y[..., :3], axis=-1, keepdims=True),
      atol=ATOL)


def test_euler_zyx(quats):
  rng = np.random.default_rng(7)
  ang = np.stack([rng.uniform(-np.pi, np.pi, N),
                  rng.uniform(-np.pi / 2, np.pi / 2, N),
                  rng.uniform(-np.pi, np.pi, N)], axis=-1)
  q = rot.euler_zyx_to_quat(_f32(ang))
  _assert_same_quat(q, _wxyz(Rotation.from_euler("ZYX", ang).as_quat()))

  def basic(axis, a):
    return Rotation.from_rotvec(np.eye(3)[axis] * a[:, None]).as_matrix()
  mats = basic(2, ang[:, 0]) @ basic(1, ang[:, 1]) @ basic(0, ang[:, 2])
  np.testing.assert_allclose(rot.quat_to_matrix(q), mats, atol=ATOL)

  # Inverse on random rotations (scipy's pitch is in [-pi/2, pi/2] too).
  got = np.asarray(rot.quat_to_euler_zyx(_f32(quats)))
  want = _scipy(quats).as_euler("ZYX")
  _assert_same_angle(got, want)
  assert np.all(np.abs(got[:, 1]) <= np.pi / 2 + 1e-6)
  assert np.all(np.abs(got[:, [0, 2]]) <= np.pi + 1e-6)
  _assert_same_quat(rot.euler_zyx_to_quat(_f32(got)), quats)


def test_euler_zyx_gimbal_lock():
  rng = np.random.default_rng(8)
  n = 50
  pitch = np.where(np.arange(n) % 2 == 0, np.pi / 2, -np.pi / 2)
  ang = np.stack([rng.uniform(-3, 3, n), pitch, rng.uniform(-3, 3, n)], -1)
  q = rot.euler_zyx_to_quat(_f32(ang))
  got = np.asarray(rot.quat_to_euler_zyx(q))
  np.testing.assert_array_equal(got[:, 2], 0.0)  # x is zeroed, as scipy does.
  np.testing.assert_allclose(got[:, 1], pitch, atol=ATOL_ANGLE)
  _assert_same_quat(rot.euler_zyx_to_quat(_f32(got)), q)
  with warnings.catch_warnings():
    warnings.simplefilter("ignore", UserWarning)  # scipy's gimbal lock warning.
    want = _scipy(q).as_euler("ZYX")
  _assert_same_angle(got[:, 0], want[:, 0])
  # Close to (but not in) gimbal lock the round trip stays accurate.
  ang[:, 1] = pitch * (1 - 1e-5)
  q = rot.euler_zyx_to_quat(_f32(ang))
  _assert_same_quat(rot.euler_zyx_to_quat(rot.quat_to_euler_zyx(q)), q)


def test_angles_and_slerp(batched):
  qa, qb = batched
  ra, rb = _scipy(qa), _scipy(qb)
  np.testing.assert_allclose(rot.quat_angle(_f32(qa)).ravel(), ra.magnitude(),
                             atol=ATOL_ANGLE)
  np.testing.assert_allclose(rot.quat_diff_angle(_f32(qa), _f32(qb)).ravel(),
                             (ra.inv() * rb).magnitude(), atol=ATOL_ANGLE)
  np.testing.assert_allclose(rot.quat_angle(rot.quat_identity(3)), 0.0)

  t = np.random.default_rng(9).uniform(size=BATCH)
  got = rot.slerp(_f32(qa), _f32(qb), _f32(t))
  rel = (ra.inv() * rb).as_rotvec()
  want = ra * Rotation.from_rotvec(t.reshape(-1, 1) * rel)
  _assert_same_quat(got, _wxyz(want.as_quat()).reshape(got.shape))
  _assert_same_quat(rot.slerp(_f32(qa), _f32(qb), 0.0), qa)
  _assert_same_quat(rot.slerp(_f32(qa), _f32(qb), 1.0), qb)
  # Shortest path: -b is the same rotation, so the result is unchanged.
  _assert_same_quat(rot.slerp(_f32(qa), _f32(-qb), _f32(t)), got)
  # Nearly equal and equal quaternions.
  near = _wxyz((ra * Rotation.from_rotvec([[1e-6, 0, 0]] * len(ra))).as_quat())
  got = rot.slerp(_f32(qa), _f32(near.reshape(qa.shape)), 0.5)
  _assert_same_quat(got, qa)
  assert not np.any(np.isnan(rot.slerp(_f32(qa), _f32(qa), _f32(t))))


def test_quat_from_two_vectors():
  rng = np.random.default_rng(10)
  u = rng.normal(size=(N, 3))
  v = rng.normal(size=(N, 3))
  v[0], v[1], v[2] = u[0], -u[1], -2 * u[2]  # Parallel and anti-parallel.
  u[3], v[3] = [1, 0, 0], [-1, 0, 0]
  q = rot.quat_from_two_vectors(_f32(u), _f32(v))
  un = u / np.linalg.norm(u, axis=-1, keepdims=True)
  vn = v / np.linalg.norm(v, axis=-1, keepdims=True)
  np.testing.assert_allclose(rot.quat_rotate(q, _f32(un)), vn, atol=ATOL)
  # Minimal rotation: angle equals the angle between u and v.
  np.testing.assert_allclose(rot.quat_angle(q),
                             np.arccos(np.clip(np.sum(un * vn, -1), -1, 1)),
                             atol=1e-3)  # arccos is ill-conditioned near 0/pi.


def test_heading(all_quats):
  yaw = np.linspace(-np.pi + 1e-3, np.pi, 41)
  z = np.array([0.0, 0.0, 1.0])
  qz = rot.quat_from_axis_angle(_f32(z), _f32(yaw))
  _assert_same_angle(rot.get_heading(qz), yaw, atol=ATOL)  # pi may be -pi.
  np.testing.assert_allclose(rot.get_heading(rot.quat_identity()), 0.0)
  np.testing.assert_allclose(rot.get_heading(rot.quat_from_axis_angle(
      _f32(z), 2 * np.pi + 0.3)), 0.3, atol=ATOL)
  # Tilting about x (pitching a -y facing body) or about y (the forward axis)
  # does not change the heading.
  tilt = np.random.default_rng(11).uniform(-1.5, 1.5, 41)
  for axis in ([1.0, 0, 0], [0, 1.0, 0]):
    qt = rot.quat_from_axis_angle(_f32(axis), _f32(tilt))
    _assert_same_angle(rot.get_heading(rot.quat_mul(qz, qt)), yaw)
  # Independent reference: angle of the rotated forward axis, from -y.
  f = _scipy(all_quats).apply(rot.FORWARD)
  keep = np.hypot(f[:, 0], f[:, 1]) > 1e-3  # Heading undefined when vertical.
  q = _f32(all_quats)
  _assert_same_angle(rot.get_heading(q)[keep],
                     np.arctan2(f[keep, 0], -f[keep, 1]))
  # heading_quat is a pure yaw; remove_heading leaves heading 0.
  hq = np.asarray(rot.heading_quat(q))
  np.testing.assert_allclose(hq[:, 1:3], 0.0)
  assert np.all(hq[:, 0] >= 0)
  free = rot.remove_heading(q)
  np.testing.assert_allclose(rot.get_heading(free)[keep], 0.0, atol=ATOL_ANGLE)
  _assert_same_quat(rot.quat_mul(rot.heading_quat(q), free), all_quats)


def test_wrap_angle():
  a = np.array([0.0, np.pi, -np.pi, 3 * np.pi, -3 * np.pi, 2 * np.pi, 7.0,
                -7.0, 1e-8, -1e-8, 100.0])
  got = np.asarray(rot.wrap_angle(_f32(a)))
  assert np.all(got > -np.pi) and np.all(got <= np.pi + 1e-6)
  np.testing.assert_allclose(got[[1, 2]], np.pi, atol=1e-6)
  _assert_same_angle(got, a, atol=1e-5)


def test_rotvec_delta_and_angular_velocity(batched):
  qa, qb = batched
  ra, rb = _scipy(qa), _scipy(qb)
  dt = 0.02
  delta = rot.quat_to_rotvec_delta(_f32(qa), _f32(qb))
  np.testing.assert_allclose(delta.reshape(-1, 3), (rb * ra.inv()).as_rotvec(),
                             atol=ATOL_ANGLE)
  _assert_same_quat(rot.quat_mul(rot.axis_angle_to_quat(delta), _f32(qa)), qb)
  np.testing.assert_allclose(rot.angular_velocity(_f32(qa), _f32(qb), dt),
                             delta / dt, rtol=1e-6)
  local = rot.local_angular_velocity(_f32(qa), _f32(qb), dt)
  np.testing.assert_allclose(local.reshape(-1, 3) * dt,
                             (ra.inv() * rb).as_rotvec(), atol=ATOL_ANGLE)
  # Parity with MuJoCo's mju_subQuat (free / ball joint qvel convention).
  for q0, q1, w in zip(qa.reshape(-1, 4), qb.reshape(-1, 4),
                       np.asarray(local).reshape(-1, 3)):
    res = np.zeros(3)
    mujoco.mju_subQuat(res, q1, q0)
    np.testing.assert_allclose(w * dt, res, atol=ATOL_ANGLE)


def test_float32_dtypes(batched):
  q = _f32(batched[0])
  for out in (rot.quat_to_axis_angle(q), rot.quat_to_matrix(q),
              rot.matrix_to_quat(rot.quat_to_matrix(q)), rot.get_heading(q),
              rot.quat_to_euler_zyx(q), rot.slerp(q, q, 0.3),
              rot.local_angular_velocity(q, q, 0.1)):
    assert out.dtype == jnp.float32


def _jit_vmap_cases(qa, qb):
  """(function, args) pairs; compositions of these functions are left out."""
  r = rotations
  v = np.random.default_rng(12).normal(size=qa.shape[:-1] + (3,))
  qa, qb, v = (np.asarray(x, np.float32) for x in (qa, qb, v))
  m = rot.quat_to_matrix(qa)
  return [
      (r.quat_mul, (qa, qb)),
      (r.quat_inv, (qa,)),
      (r.quat_rotate, (qa, v)),
      (r.quat_from_axis_angle, (v, v[..., 0])),
      (r.axis_angle_to_quat, (v,)),
      (r.quat_to_axis_angle, (qa,)),
      (r.quat_to_matrix, (qa,)),
      (r.matrix_to_quat, (m,)),
      (r.rot6d_to_matrix, (np.concatenate([m[..., 0], m[..., 1]], -1),)),
      (r.euler_zyx_to_quat, (v,)),
      (r.quat_to_euler_zyx, (qa,)),
      (r.quat_angle, (qa,)),
      (r.slerp, (qa, qb, np.full(qa.shape[:-1], 0.3, np.float32))),
      (r.quat_from_two_vectors, (v, v[..., ::-1])),
      (r.remove_heading, (qa,)),
      (r.wrap_angle, (10 * v,)),
      (r.local_angular_velocity, (qa, qb, 0.1)),
  ]


def test_jit_and_vmap_match(batched):
  cases = _jit_vmap_cases(*batched)
  fns = [fn for fn, _ in cases]
  # One program per mode keeps compilation cheap. Eager mode is not compared:
  # it compiles every primitive separately (seconds) and traces the same code.
  jitted = jax.jit(lambda arg_lists: [f(*a) for f, a in zip(fns, arg_lists)])

  def vmapped(arg_lists):
    return [jax.vmap(f, in_axes=tuple(0 if np.ndim(x) else None for x in a))(*a)
            for f, a in zip(fns, arg_lists)]

  arg_lists = [args for _, args in cases]
  for fn, a, b in zip(fns, jitted(arg_lists), jax.jit(vmapped)(arg_lists)):
    np.testing.assert_allclose(b, a, atol=ATOL, err_msg=fn.__name__)


def test_gradients_finite_at_zero():
  zero, ident = jnp.zeros(3), rot.quat_identity()
  round_trip = lambda aa: rotations.quat_to_axis_angle(
      rotations.axis_angle_to_quat(aa))
  scalar_fns = [
      rotations.quat_angle,
      lambda q: rotations.quat_diff_angle(q, ident),
      lambda q: rotations.matrix_to_quat(rotations.quat_to_matrix(q)).sum(),
      lambda q: rotations.slerp(q, ident, 0.3).sum(),
      rotations.get_heading,
      lambda q: rotations.remove_heading(q).sum(),
  ]

  @jax.jit
  def derivatives():
    return (jax.jacobian(rotations.axis_angle_to_quat)(zero),
            jax.jacobian(rotations.quat_to_axis_angle)(ident),
            [jax.jacobian(round_trip)(aa) for aa in
             (zero, jnp.full(3, 1e-8), jnp.array([1e-3, 0.0, 0.0]))],
            [jax.grad(f)(ident) for f in scalar_fns])

  jac_aa, jac_q, jac_round_trip, grads = derivatives()
  np.testing.assert_allclose(
      jac_aa, np.vstack([np.zeros((1, 3)), 0.5 * np.eye(3)]))
  np.testing.assert_allclose(
      jac_q, np.hstack([np.zeros((3, 1)), 2.0 * np.eye(3)]))
  for jac in jac_round_trip:
    np.testing.assert_allclose(jac, np.eye(3), atol=1e-5)
  for g in grads:
    assert np.all(np.isfinite(g))


def test_on_host_matches_scipy_on_any_rows():
  """The host wrapper gives the rotation's values (scipy as the reference)
  for any leading shape, broadcast arguments and no rows at all, with a
  few compilations for many lengths."""
  from scipy.spatial.transform import Rotation
  rng = np.random.default_rng(3)
  mul = rotations.on_host(rotations.quat_mul)
  for shape in [(1,), (5,), (257,), (3, 7)]:
    a = rng.normal(size=shape + (4,))
    b = rng.normal(size=(4,))
    a /= np.linalg.norm(a, axis=-1, keepdims=True)
    b /= np.linalg.norm(b)
    got = mul(a, b)
    assert got.shape == shape + (4,) and got.dtype == np.float64
    ra = Rotation.from_quat(a.reshape(-1, 4)[:, [1, 2, 3, 0]])
    want = (ra * Rotation.from_quat(b[[1, 2, 3, 0]])).as_quat()[:, [3, 0, 1, 2]]
    got = got.reshape(-1, 4)
    want *= np.sign(np.sum(want * got, -1, keepdims=True))
    np.testing.assert_allclose(got, want, atol=1e-5)
  assert mul(np.zeros((0, 4)), np.zeros((0, 4))).shape == (0, 4)
  to_euler = rotations.on_host(rotations.quat_to_euler_zyx)
  q = Rotation.from_euler("ZYX", [[0.3, -0.2, 0.1]]).as_quat()[:, [3, 0, 1, 2]]
  np.testing.assert_allclose(to_euler(q), [[0.3, -0.2, 0.1]], atol=1e-5)
