"""Rotation utilities in pure jax.numpy (and `on_host`, their jitted numpy
wrapper for host-side data code).

Conventions used throughout:
  * Quaternions are ``(..., 4)`` arrays in MuJoCo's scalar-first ``wxyz`` order,
    Hamilton product, active rotations: ``quat_rotate(q, v) = q v q^*``.
    (scipy uses ``xyzw``: convert with ``q[..., [1, 2, 3, 0]]`` and back with
    ``q[..., [3, 0, 1, 2]]``.)
  * Rotation matrices are ``(..., 3, 3)`` acting on column vectors: ``R v``.
  * Axis-angle (rotation vector) ``aa = axis * angle`` has shape ``(..., 3)``.
  * Every function accepts arbitrary leading batch dimensions ``...`` and
    broadcasts them where it takes several arrays. Nothing branches on array
    values, so everything is safe under ``jax.jit`` and ``jax.vmap``.
  * Functions returning a "canonical" quaternion return the one with ``w >= 0``.
  * The egokin humanoid faces ``FORWARD = (0, -1, 0)`` at identity: SMPL's
    forward ``+z`` maps to MuJoCo's ``-y`` under the 90 deg rotation about ``x``
    that turns SMPL's y-up into MuJoCo's z-up. Headings are yaw angles about
    world ``+z`` measured from ``FORWARD``.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

# World-frame facing direction of the humanoid at identity orientation.
FORWARD = (0.0, -1.0, 0.0)
# World up axis; headings are rotations about it.
UP = (0.0, 0.0, 1.0)

_NORM_EPS = 1e-9  # Norms below this are treated as zero when normalising.
_SMALL_ANGLE2 = 1e-6  # Squared (half-)angle below which Taylor series are used.
_GIMBAL_EPS = 1e-6  # quat_to_euler_zyx: distance measure to +-90 deg pitch.


def _safe_norm(x, keepdims=False):
  """Euclidean norm over the last axis, with a zero (not NaN) gradient at 0."""
  n2 = jnp.sum(x * x, axis=-1, keepdims=keepdims)
  pos = n2 > 0
  return jnp.where(pos, jnp.sqrt(jnp.where(pos, n2, 1.0)), 0.0)


def _normalize(x):
  """Unit vector along the last axis; zero vectors stay (close to) zero."""
  return x / jnp.maximum(_safe_norm(x, keepdims=True), _NORM_EPS)


def _canonicalize(q):
  """Returns ``q`` or ``-q`` (..., 4), whichever has ``w >= 0``."""
  return jnp.where(q[..., :1] < 0, -q, q)


def _concat_wv(w, v):
  """Concatenates scalar part ``w`` (..., 1) and vector part ``v`` (..., 3)."""
  shape = jnp.broadcast_shapes(w.shape[:-1], v.shape[:-1])
  return jnp.concatenate([jnp.broadcast_to(w, shape + (1,)),
                          jnp.broadcast_to(v, shape + (3,))], axis=-1)


def wrap_angle(a):
  """Wraps angles (any shape, radians) to the interval (-pi, pi]."""
  r = jnp.pi - jnp.mod(jnp.pi - a, 2 * jnp.pi)
  return jnp.where(r <= -jnp.pi, r + 2 * jnp.pi, r)


# ----------------------------------------------------------------------------
# Quaternion algebra.


def quat_identity(shape=(), dtype=jnp.float32):
  """Identity quaternions ``(1, 0, 0, 0)`` of shape ``shape + (4,)``."""
  shape = (shape,) if isinstance(shape, int) else tuple(shape)
  return jnp.broadcast_to(jnp.array([1.0, 0.0, 0.0, 0.0], dtype), shape + (4,))


def quat_mul(a, b):
  """Hamilton product ``a * b`` of (..., 4) wxyz quaternions (broadcasting).

  As rotations, ``quat_mul(a, b)`` applies ``b`` first, then ``a``.
  """
  aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
  bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
  return jnp.stack([
      aw * bw - ax * bx - ay * by - az * bz,
      aw * bx + ax * bw + ay * bz - az * by,
      aw * by - ax * bz + ay * bw + az * bx,
      aw * bz + ax * by - ay * bx + az * bw,
  ], axis=-1)


def quat_conj(q):
  """Conjugate ``(w, -x, -y, -z)`` of (..., 4) quaternions."""
  return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def quat_inv(q):
  """Inverse ``conj(q) / |q|^2`` of (..., 4) quaternions (need not be unit)."""
  n2 = jnp.sum(q * q, axis=-1, keepdims=True)
  return quat_conj(q) / jnp.maximum(n2, _NORM_EPS**2)


def quat_normalize(q):
  """Unit quaternions (..., 4); a zero input stays zero (no NaN)."""
  return _normalize(q)


def quat_rotate(q, v):
  """Rotates vectors v (..., 3) by unit quaternions q (..., 4): ``q v q^*``."""
  w, u = q[..., :1], q[..., 1:]
  t = 2.0 * jnp.cross(u, v)
  return v + w * t + jnp.cross(u, t)


def quat_rotate_inv(q, v):
  """Rotates v (..., 3) by the inverse of unit quaternions q (..., 4)."""
  return quat_rotate(quat_conj(q), v)


def quat_angle(q):
  """Rotation angle in [0, pi] of (..., 4) quaternions (any norm) -> (...,)."""
  return 2.0 * jnp.arctan2(_safe_norm(q[..., 1:]), jnp.abs(q[..., 0]))


def quat_diff_angle(a, b):
  """Angle (...,) in [0, pi] of the relative rotation ``a^-1 b``, (..., 4)."""
  return quat_angle(quat_mul(quat_conj(a), b))


def slerp(a, b, t):
  """Shortest-path spherical interpolation of (..., 4) quaternions.

  Args:
    a: (..., 4) quaternions returned at ``t = 0``.
    b: (..., 4) quaternions, at ``t = 1`` (up to sign: ``-b`` is used when it is
      closer to ``a``, so the path never exceeds 180 deg of rotation).
    t: interpolation fraction, scalar or broadcastable to ``a.shape[:-1]``.

  Returns:
    (..., 4) unit quaternions. Nearly equal inputs fall back to normalised lerp.
  """
  a, b = _normalize(a), _normalize(b)
  t = jnp.asarray(t)[..., None]
  b = jnp.where(jnp.sum(a * b, axis=-1, keepdims=True) < 0, -b, b)
  # Angle between the 4-vectors; atan2 form is accurate for small angles.
  theta = 2.0 * jnp.arctan2(_safe_norm(a - b, keepdims=True),
                            _safe_norm(a + b, keepdims=True))
  small = theta < 1e-3
  sin_theta = jnp.sin(jnp.where(small, 1.0, theta))
  wa = jnp.where(small, 1.0 - t, jnp.sin((1.0 - t) * theta) / sin_theta)
  wb = jnp.where(small, t, jnp.sin(t * theta) / sin_theta)
  return _normalize(wa * a + wb * b)


def quat_from_two_vectors(u, v):
  """Minimal rotation (..., 4) taking direction u (..., 3) onto direction v.

  For exactly opposite vectors a 180 deg rotation about an axis orthogonal to
  ``u`` is returned.
  """
  u, v = _normalize(u), _normalize(v)
  h = u + v
  h2 = jnp.sum(h * h, axis=-1, keepdims=True)
  # (1 + u.v, u x v) with 1 + u.v = |u + v|^2 / 2, exact near anti-parallel.
  q = _concat_wv(0.5 * h2, jnp.cross(u, v))
  other = jnp.where(jnp.abs(u[..., :1]) < 0.9,
                    jnp.array([1.0, 0.0, 0.0], u.dtype),
                    jnp.array([0.0, 1.0, 0.0], u.dtype))
  flip = _concat_wv(jnp.zeros_like(h2), _normalize(jnp.cross(u, other)))
  return _normalize(jnp.where(h2 < 1e-10, flip, q))


# ----------------------------------------------------------------------------
# Axis-angle.


def quat_from_axis_angle(axis, angle):
  """Quaternion (..., 4) turning by ``angle`` (...,) rad about axis (..., 3).

  The axis is normalised; a zero axis gives the identity.
  """
  half = 0.5 * jnp.asarray(angle)[..., None]
  return _concat_wv(jnp.cos(half), jnp.sin(half) * _normalize(axis))


def axis_angle_to_quat(aa):
  """Rotation vectors ``axis * angle`` (..., 3) -> unit quaternions (..., 4).

  Uses a Taylor expansion near zero, so gradients are finite at ``aa = 0``.
  """
  theta2 = jnp.sum(aa * aa, axis=-1, keepdims=True)
  small = theta2 < _SMALL_ANGLE2
  theta = jnp.sqrt(jnp.where(small, 1.0, theta2))
  w = jnp.where(small, 1.0 - theta2 / 8.0, jnp.cos(0.5 * theta))
  k = jnp.where(small, 0.5 - theta2 / 48.0, jnp.sin(0.5 * theta) / theta)
  return _concat_wv(w, k * aa)


def quat_to_axis_angle(q):
  """Quaternions (..., 4), any norm -> rotation vectors (..., 3).

  The sign is canonicalised (``w >= 0``), so the angle ``|aa|`` lies in
  [0, pi] and ``q`` and ``-q`` map to the same vector. Gradients are finite at
  the identity.
  """
  q = _canonicalize(_normalize(q))
  w, v = q[..., :1], q[..., 1:]
  s2 = jnp.sum(v * v, axis=-1, keepdims=True)
  small = s2 < _SMALL_ANGLE2
  s = jnp.sqrt(jnp.where(small, 1.0, s2))
  w_safe = jnp.where(small, w, 1.0)
  # 2 atan2(s, w) / s, and its series 2 / w (1 - s^2 / (3 w^2)) for small s.
  k = jnp.where(small, 2.0 / w_safe * (1.0 - s2 / (3.0 * w_safe**2)),
                2.0 * jnp.arctan2(s, w) / s)
  return k * v


# ----------------------------------------------------------------------------
# Matrices and the 6D representation.


def quat_to_matrix(q):
  """Quaternions (..., 4), any nonzero norm -> rotation matrices (..., 3, 3)."""
  w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
  s = 2.0 / jnp.maximum(jnp.sum(q * q, axis=-1), _NORM_EPS**2)
  return jnp.stack([
      jnp.stack([1 - s * (y * y + z * z), s * (x * y - z * w),
                 s * (x * z + y * w)], axis=-1),
      jnp.stack([s * (x * y + z * w), 1 - s * (x * x + z * z),
                 s * (y * z - x * w)], axis=-1),
      jnp.stack([s * (x * z - y * w), s * (y * z + x * w),
                 1 - s * (x * x + y * y)], axis=-1),
  ], axis=-2)


def matrix_to_quat(m):
  """Rotation matrices (..., 3, 3) -> canonical unit quaternions (..., 4).

  Branchless Shepperd method: of the four rows ``4 q_i q`` that can be formed
  from ``m``, the one with the largest ``q_i^2`` is normalised, which is well
  conditioned for every rotation, 180 deg turns included.
  """
  m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
  m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
  m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
  d0 = 1 + m00 + m11 + m22  # 4 w^2
  d1 = 1 + m00 - m11 - m22  # 4 x^2
  d2 = 1 - m00 + m11 - m22  # 4 y^2
  d3 = 1 - m00 - m11 + m22  # 4 z^2
  rows = jnp.stack([
      jnp.stack([d0, m21 - m12, m02 - m20, m10 - m01], axis=-1),
      jnp.stack([m21 - m12, d1, m10 + m01, m02 + m20], axis=-1),
      jnp.stack([m02 - m20, m10 + m01, d2, m12 + m21], axis=-1),
      jnp.stack([m10 - m01, m02 + m20, m12 + m21, d3], axis=-1),
  ], axis=-2)
  best = jnp.argmax(jnp.stack([d0, d1, d2, d3], axis=-1), axis=-1)
  q = jnp.take_along_axis(rows, best[..., None, None], axis=-2)[..., 0, :]
  return _canonicalize(_normalize(q))


def axis_angle_to_matrix(aa):
  """Rotation vectors (..., 3) -> rotation matrices (..., 3, 3)."""
  return quat_to_matrix(axis_angle_to_quat(aa))


def matrix_to_axis_angle(m):
  """Rotation matrices (..., 3, 3) -> rotation vectors (..., 3), angle <= pi."""
  return quat_to_axis_angle(matrix_to_quat(m))


def matrix_to_rot6d(m):
  """Rotation matrices (..., 3, 3) -> 6D representation (..., 6).

  The 6D vector is the first two COLUMNS of ``m`` concatenated:
  ``(m[..., :, 0], m[..., :, 1])`` (Zhou et al. 2019).
  """
  return jnp.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def rot6d_to_matrix(x):
  """6D vectors (..., 6) -> rotation matrices (..., 3, 3) by Gram-Schmidt.

  Column 0 is ``x[..., :3]`` normalised, column 1 the normalised part of
  ``x[..., 3:]`` orthogonal to it, column 2 their cross product. Inverse of
  ``matrix_to_rot6d`` on rotation matrices.
  """
  b1 = _normalize(x[..., :3])
  a2 = x[..., 3:]
  b2 = _normalize(a2 - jnp.sum(b1 * a2, axis=-1, keepdims=True) * b1)
  return jnp.stack([b1, b2, jnp.cross(b1, b2)], axis=-1)


def quat_to_rot6d(q):
  """Quaternions (..., 4) -> 6D representation (..., 6); see matrix_to_rot6d."""
  return matrix_to_rot6d(quat_to_matrix(q))


def rot6d_to_quat(x):
  """6D vectors (..., 6) -> canonical unit quaternions (..., 4)."""
  return matrix_to_quat(rot6d_to_matrix(x))


# ----------------------------------------------------------------------------
# Euler angles, intrinsic z-y-x.


def euler_zyx_to_quat(angles):
  """Intrinsic ZYX Euler angles (..., 3) -> unit quaternions (..., 4).

  ``angles[..., 0:3] = (z, y, x)`` and the rotation is
  ``R = Rz(z) @ Ry(y) @ Rx(x)``, i.e. scipy's ``from_euler('ZYX', [z, y, x])``.
  This is how a MuJoCo body with three world-aligned hinges ordered z, y, x
  composes its orientation.
  """
  c, s = jnp.cos(0.5 * angles), jnp.sin(0.5 * angles)
  cz, cy, cx = c[..., 0], c[..., 1], c[..., 2]
  sz, sy, sx = s[..., 0], s[..., 1], s[..., 2]
  return jnp.stack([
      cz * cy * cx + sz * sy * sx,
      cz * cy * sx - sz * sy * cx,
      cz * sy * cx + sz * cy * sx,
      sz * cy * cx - cz * sy * sx,
  ], axis=-1)


def quat_to_euler_zyx(q):
  """Quaternions (..., 4) -> intrinsic ZYX Euler angles ``(z, y, x)`` (..., 3).

  Inverse of ``euler_zyx_to_quat``: ``y`` in [-pi/2, pi/2], ``z`` and ``x`` in
  (-pi, pi]. ``q`` and ``-q`` give the same angles. Uses the half-angle sums of
  Bernardes & Viollet (2022), accurate at every pitch. In gimbal lock
  (``|y| = pi/2`` to within ~1e-6 rad) only ``z - x`` (y = +pi/2) or ``z + x``
  (y = -pi/2) is defined; then ``x = 0`` and ``z`` carries the whole yaw, as in
  scipy's ``as_euler('ZYX')``. ``euler_zyx_to_quat`` of the result gives back
  ``q`` to round-off (to ~4e-6 rad inside the lock band). Gradients are
  undefined in gimbal lock.
  """
  q = _normalize(q)
  w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
  # w + y = A cos((z-x)/2), z - x = A sin((z-x)/2), A = sqrt(1 + sin(pitch));
  # w - y = B cos((z+x)/2), z + x = B sin((z+x)/2), B = sqrt(1 - sin(pitch)).
  half_diff = jnp.arctan2(z - x, w + y)
  half_sum = jnp.arctan2(z + x, w - y)
  a = jnp.hypot(w + y, z - x)
  b = jnp.hypot(w - y, z + x)
  pitch = 2.0 * jnp.arctan2(a, b) - 0.5 * jnp.pi
  lock_up, lock_down = b < _GIMBAL_EPS, a < _GIMBAL_EPS
  yaw = jnp.where(lock_up, 2.0 * half_diff,
                  jnp.where(lock_down, 2.0 * half_sum, half_sum + half_diff))
  roll = jnp.where(lock_up | lock_down, 0.0, half_sum - half_diff)
  return jnp.stack([wrap_angle(yaw), pitch, wrap_angle(roll)], axis=-1)


# ----------------------------------------------------------------------------
# Heading (yaw about world +z, measured from FORWARD).


def _yaw_quat(yaw):
  """Rotations by ``yaw`` (...,) about world +z -> quaternions (..., 4)."""
  half = 0.5 * yaw
  zero = jnp.zeros_like(half)
  return _canonicalize(
      jnp.stack([jnp.cos(half), zero, zero, jnp.sin(half)], axis=-1))


def get_heading(q):
  """Heading (...,) in [-pi, pi] of unit quaternions (..., 4).

  The heading is the signed angle about world +z from ``FORWARD`` to the xy
  projection of the rotated forward axis ``quat_rotate(q, FORWARD)``. It is 0 at
  identity, and ``get_heading(quat_from_axis_angle(UP, a)) == a`` (mod 2 pi).
  Undefined (returns 0) when the forward axis points straight up or down.
  """
  f = quat_rotate(q, jnp.asarray(FORWARD, q.dtype))
  fx, fy = FORWARD[0], FORWARD[1]
  return jnp.arctan2(fx * f[..., 1] - fy * f[..., 0],
                     fx * f[..., 0] + fy * f[..., 1])


def heading_quat(q):
  """Canonical pure-yaw quaternions (..., 4) of the heading of q (..., 4)."""
  return _yaw_quat(get_heading(q))


def remove_heading(q):
  """Heading-free orientations ``heading_quat(q)^-1 * q`` (..., 4).

  The result has heading 0, and ``quat_mul(heading_quat(q), remove_heading(q))``
  equals ``q``.
  """
  return quat_mul(quat_conj(heading_quat(q)), q)


# ----------------------------------------------------------------------------
# Finite differences.


def quat_to_rotvec_delta(q0, q1):
  """World-frame rotation vector (..., 3) of ``q1 * q0^-1`` (shortest path).

  ``q1 = axis_angle_to_quat(delta) * q0`` (up to sign). Inputs: unit (..., 4).
  """
  return quat_to_axis_angle(quat_mul(q1, quat_conj(q0)))


def angular_velocity(q0, q1, dt):
  """World-frame angular velocity (..., 3) going from q0 to q1 in ``dt``.

  Args:
    q0: (..., 4) unit quaternions at time t.
    q1: (..., 4) unit quaternions at time t + dt.
    dt: time step in seconds, scalar or (...,).

  Returns:
    ``quat_to_rotvec_delta(q0, q1) / dt`` in rad/s.
  """
  return quat_to_rotvec_delta(q0, q1) / jnp.asarray(dt)[..., None]


def local_angular_velocity(q0, q1, dt):
  """Body-frame angular velocity (..., 3): rotation vector of ``q0^-1 q1`` / dt.

  Same convention as MuJoCo's free / ball joint ``qvel`` (``mju_subQuat(q1,
  q0) / dt``). Shapes as in ``angular_velocity``.
  """
  delta = quat_to_axis_angle(quat_mul(quat_conj(q0), q1))
  return delta / jnp.asarray(dt)[..., None]


# ----------------------------------------------------------------------------
# Host (numpy) use.


def on_host(fn):
  """A numpy version of a rotation function of (..., k) arrays, jitted.

  Called eagerly on numpy arrays, each jnp function dispatches and, for
  every new array shape, compiles its ops one by one: a take's conversion
  cost seconds per take. The wrapper flattens the leading dimensions of its
  arguments (broadcast to one shape), pads the rows to a power of two (at
  least 256, repeating the last row) and calls one jitted `fn`, so takes of
  any length share a few compilations; float32 in, float64 numpy out.
  """
  jitted = jax.jit(fn)

  @functools.wraps(fn)
  def call(*arrays):
    arrays = [np.asarray(a, np.float32) for a in arrays]
    lead = np.broadcast_shapes(*(a.shape[:-1] for a in arrays))
    n = int(np.prod(lead, dtype=np.int64))
    rows = max(256, 1 << max(n - 1, 0).bit_length())
    flat = []
    for a in arrays:
      a = np.broadcast_to(a, lead + a.shape[-1:]).reshape(n, a.shape[-1])
      pad = np.repeat(a[-1:] if n else np.zeros((1, a.shape[-1]), np.float32),
                      rows - n, 0)
      flat.append(np.concatenate([a, pad], 0))
    out = np.asarray(jitted(*flat), np.float64)[:n]
    return out.reshape(lead + out.shape[1:])

  return call
