"""Rotations and quaternions in the nearbit (industry/ISCWSA) conventions.

Frames (docs/conventions.md, binding):

* navigation frame n: North-East-Down, north = true north;
* tool frame b: z along the tool axis pointing downhole, y at the high side when the
  gravity toolface T = 0, x completing a right-handed frame.

Attitude: ``C_bn = Rz(A) @ Ry(I) @ Rz(T - 90°)`` maps tool-frame vectors to the navigation
frame. Quaternions are Hamilton, scalar first ``(q0, q1, q2, q3)``, and rotate tool to
navigation, so ``C_bn(q)`` is the matrix of the seed's eq. (1). Kinematics:
``q̇ = ½ q ⊗ (0, ω_b)``.

Every function is vectorised: angles of shape ``(...)`` give matrices ``(..., 3, 3)`` and
quaternions ``(..., 4)``. Angles are radians here; files carry degrees.
"""
from __future__ import annotations

import numpy as np

HALF_PI = 0.5 * np.pi


def rot_z(a):
    """Rz(a) = [[cos a, -sin a, 0], [sin a, cos a, 0], [0, 0, 1]], shape (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 1] = -s
    out[..., 1, 0] = s
    out[..., 1, 1] = c
    out[..., 2, 2] = 1.0
    return out


def rot_y(a):
    """Ry(a) = [[cos a, 0, sin a], [0, 1, 0], [-sin a, 0, cos a]], shape (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = c
    out[..., 0, 2] = s
    out[..., 1, 1] = 1.0
    out[..., 2, 0] = -s
    out[..., 2, 2] = c
    return out


def rot_x(a):
    """Rx(a) = [[1, 0, 0], [0, cos a, -sin a], [0, sin a, cos a]], shape (..., 3, 3)."""
    a = np.asarray(a, dtype=float)
    c, s = np.cos(a), np.sin(a)
    out = np.zeros(a.shape + (3, 3))
    out[..., 0, 0] = 1.0
    out[..., 1, 1] = c
    out[..., 1, 2] = -s
    out[..., 2, 1] = s
    out[..., 2, 2] = c
    return out


def dcm_from_angles(inclination, azimuth, toolface):
    """C_bn = Rz(A) Ry(I) Rz(T − 90°) from inclination I, azimuth A, gravity toolface T (rad)."""
    return rot_z(azimuth) @ rot_y(inclination) @ rot_z(np.asarray(toolface, float) - HALF_PI)


def angles_from_dcm(dcm):
    """(I, A, T) in radians from C_bn: cos I = C[2,2], A = atan2(C[1,2], C[0,2]),
    T = atan2(−C[2,0], −C[2,1]). I in [0, π], A and T in [0, 2π).

    I is taken as atan2(√(C02² + C12²), C22), which equals acos(C22) but keeps full precision
    near vertical, where acos loses half its digits.
    """
    c = np.asarray(dcm, dtype=float)
    from .formulas import wrap_2pi  # [0, 2π): np.mod alone can return 2π for −1e-17

    inc = np.arctan2(np.hypot(c[..., 0, 2], c[..., 1, 2]), c[..., 2, 2])
    azi = wrap_2pi(np.arctan2(c[..., 1, 2], c[..., 0, 2]))
    tf = wrap_2pi(np.arctan2(-c[..., 2, 0], -c[..., 2, 1]))
    return inc, azi, tf


def quat_multiply(p, q):
    """Hamilton product p ⊗ q, scalar first, shape (..., 4)."""
    p = np.asarray(p, dtype=float)
    q = np.asarray(q, dtype=float)
    p0, p1, p2, p3 = np.moveaxis(p, -1, 0)
    q0, q1, q2, q3 = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            p0 * q0 - p1 * q1 - p2 * q2 - p3 * q3,
            p0 * q1 + p1 * q0 + p2 * q3 - p3 * q2,
            p0 * q2 - p1 * q3 + p2 * q0 + p3 * q1,
            p0 * q3 + p1 * q2 - p2 * q1 + p3 * q0,
        ],
        axis=-1,
    )


def quat_conjugate(q):
    """Conjugate (inverse of a unit quaternion)."""
    q = np.array(q, dtype=float, copy=True)
    q[..., 1:] *= -1.0
    return q


def quat_normalize(q):
    """Unit quaternion with non-negative scalar part (q and −q are the same rotation)."""
    q = np.asarray(q, dtype=float)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    q = q / n
    return np.where(q[..., :1] < 0.0, -q, q)


def dcm_from_quat(q):
    """C_bn(q), the seed's eq. (1), for a unit quaternion rotating tool to navigation."""
    q = np.asarray(q, dtype=float)
    q0, q1, q2, q3 = np.moveaxis(q, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    out[..., 0, 1] = 2.0 * (q1 * q2 - q0 * q3)
    out[..., 0, 2] = 2.0 * (q1 * q3 + q0 * q2)
    out[..., 1, 0] = 2.0 * (q1 * q2 + q0 * q3)
    out[..., 1, 1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    out[..., 1, 2] = 2.0 * (q2 * q3 - q0 * q1)
    out[..., 2, 0] = 2.0 * (q1 * q3 - q0 * q2)
    out[..., 2, 1] = 2.0 * (q2 * q3 + q0 * q1)
    out[..., 2, 2] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
    return out


def quat_from_dcm(dcm):
    """Unit quaternion (scalar first, q0 >= 0) of a rotation matrix, by Shepperd's method
    (largest-pivot branch, so it stays accurate for rotations near 180°)."""
    c = np.asarray(dcm, dtype=float)
    shape = c.shape[:-2]
    c = c.reshape(-1, 3, 3)
    tr = c[:, 0, 0] + c[:, 1, 1] + c[:, 2, 2]
    diag = np.stack([tr, c[:, 0, 0], c[:, 1, 1], c[:, 2, 2]], axis=-1)
    k = np.argmax(diag, axis=-1)
    q = np.empty((c.shape[0], 4))
    # branch 0: q0 largest
    s = np.sqrt(np.maximum(1.0 + tr, 0.0)) * 2.0
    b = k == 0
    q[b, 0] = 0.25 * s[b]
    q[b, 1] = (c[b, 2, 1] - c[b, 1, 2]) / s[b]
    q[b, 2] = (c[b, 0, 2] - c[b, 2, 0]) / s[b]
    q[b, 3] = (c[b, 1, 0] - c[b, 0, 1]) / s[b]
    b = k == 1
    s = np.sqrt(np.maximum(1.0 + c[:, 0, 0] - c[:, 1, 1] - c[:, 2, 2], 0.0)) * 2.0
    q[b, 0] = (c[b, 2, 1] - c[b, 1, 2]) / s[b]
    q[b, 1] = 0.25 * s[b]
    q[b, 2] = (c[b, 0, 1] + c[b, 1, 0]) / s[b]
    q[b, 3] = (c[b, 0, 2] + c[b, 2, 0]) / s[b]
    b = k == 2
    s = np.sqrt(np.maximum(1.0 - c[:, 0, 0] + c[:, 1, 1] - c[:, 2, 2], 0.0)) * 2.0
    q[b, 0] = (c[b, 0, 2] - c[b, 2, 0]) / s[b]
    q[b, 1] = (c[b, 0, 1] + c[b, 1, 0]) / s[b]
    q[b, 2] = 0.25 * s[b]
    q[b, 3] = (c[b, 1, 2] + c[b, 2, 1]) / s[b]
    b = k == 3
    s = np.sqrt(np.maximum(1.0 - c[:, 0, 0] - c[:, 1, 1] + c[:, 2, 2], 0.0)) * 2.0
    q[b, 0] = (c[b, 1, 0] - c[b, 0, 1]) / s[b]
    q[b, 1] = (c[b, 0, 2] + c[b, 2, 0]) / s[b]
    q[b, 2] = (c[b, 1, 2] + c[b, 2, 1]) / s[b]
    q[b, 3] = 0.25 * s[b]
    return quat_normalize(q).reshape(shape + (4,))


def quat_from_angles(inclination, azimuth, toolface):
    """Quaternion of C_bn(I, A, T), built as a product of axis rotations (exact, no matrix)."""
    a = 0.5 * np.asarray(azimuth, float)
    i = 0.5 * np.asarray(inclination, float)
    t = 0.5 * (np.asarray(toolface, float) - HALF_PI)
    zeros = np.zeros(np.broadcast(a, i, t).shape)
    qa = np.stack([np.cos(a) + zeros, zeros, zeros, np.sin(a) + zeros], axis=-1)
    qi = np.stack([np.cos(i) + zeros, zeros, np.sin(i) + zeros, zeros], axis=-1)
    qt = np.stack([np.cos(t) + zeros, zeros, zeros, np.sin(t) + zeros], axis=-1)
    return quat_normalize(quat_multiply(quat_multiply(qa, qi), qt))


def angles_from_quat(q):
    """(I, A, T) in radians of a quaternion, via C_bn(q) and the ISCWSA read-back."""
    return angles_from_dcm(dcm_from_quat(q))


def quat_from_rotvec(rv):
    """Exact exponential: the quaternion of a rotation by |rv| about rv/|rv| (rad)."""
    rv = np.asarray(rv, dtype=float)
    angle = np.linalg.norm(rv, axis=-1, keepdims=True)
    half = 0.5 * angle
    # sin(x/2)/x without the 0/0 at x = 0 (Taylor to x^4 below 1e-4 rad)
    small = angle < 1e-4
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(half) / safe)
    return np.concatenate([np.cos(half), k * rv], axis=-1)


def rotvec_from_quat(q):
    """Logarithm: rotation vector (rad) of a unit quaternion, angle in [0, π]."""
    q = quat_normalize(q)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, q[..., :1])
    small = s < 1e-12
    k = np.where(small, 2.0, angle / np.where(small, 1.0, s))
    return k * v


def skew(v):
    """[v×], the cross-product matrix, shape (..., 3, 3)."""
    v = np.asarray(v, dtype=float)
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1] = -v[..., 2]
    out[..., 0, 2] = v[..., 1]
    out[..., 1, 0] = v[..., 2]
    out[..., 1, 2] = -v[..., 0]
    out[..., 2, 0] = -v[..., 1]
    out[..., 2, 1] = v[..., 0]
    return out


def tool_axis(inclination, azimuth):
    """Unit vector of the tool axis in n: (sin I cos A, sin I sin A, cos I)."""
    inc = np.asarray(inclination, float)
    azi = np.asarray(azimuth, float)
    return np.stack(
        [np.sin(inc) * np.cos(azi), np.sin(inc) * np.sin(azi), np.cos(inc)], axis=-1
    )


def earth_field_ned(total, dip, declination=0.0):
    """Earth magnetic field in n: F·(cos θ cos D, cos θ sin D, sin θ), dip θ down positive."""
    total = np.asarray(total, float)
    dip = np.asarray(dip, float)
    dec = np.asarray(declination, float)
    return np.stack(
        [total * np.cos(dip) * np.cos(dec), total * np.cos(dip) * np.sin(dec), total * np.sin(dip)],
        axis=-1,
    )
