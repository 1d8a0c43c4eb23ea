"""Hamilton quaternions [w, x, y, z]; ``q_nb`` rotates FRD body vectors into NED.

All functions accept a single quaternion (shape (4,)) or a stack (shape (N, 4)).
"""

from __future__ import annotations

import numpy as np

_CONJ = np.array([1.0, -1.0, -1.0, -1.0])


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    out = np.empty(a.shape if a.shape == b.shape else np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = aw * bw - ax * bx - ay * by - az * bz
    out[..., 1] = aw * bx + ax * bw + ay * bz - az * by
    out[..., 2] = aw * by - ax * bz + ay * bw + az * bx
    out[..., 3] = aw * bz + ax * by - ay * bx + az * bw
    return out


def conjugate(q: np.ndarray) -> np.ndarray:
    return np.asarray(q, dtype=float) * _CONJ


def normalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return q / np.sqrt(np.einsum("...i,...i->...", q, q))[..., None]


def canonical(q: np.ndarray) -> np.ndarray:
    """Same rotation with w >= 0."""
    q = np.asarray(q, dtype=float)
    return np.where(q[..., :1] < 0.0, -q, q)


def to_dcm(q: np.ndarray) -> np.ndarray:
    """Rotation matrix R(q) with v_ned = R @ v_frd."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    r = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return r.reshape(r.shape[:-1] + (3, 3))


def body_z_ned(q: np.ndarray) -> np.ndarray:
    """Third column of R(q): the body z axis (down through the belly) expressed in NED."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3,))
    out[..., 0] = 2 * (x * z + w * y)
    out[..., 1] = 2 * (y * z - w * x)
    out[..., 2] = 1 - 2 * (x * x + y * y)
    return out


def rotate(q: np.ndarray, v_frd: np.ndarray) -> np.ndarray:
    """v_ned = R(q) v_frd for stacks of quaternions and vectors."""
    return np.einsum("...ij,...j->...i", to_dcm(q), v_frd)


def from_euler(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """ZYX (yaw, pitch, roll) Euler angles to q_nb."""
    cr, sr = np.cos(np.asarray(roll_rad) / 2), np.sin(np.asarray(roll_rad) / 2)
    cp, sp = np.cos(np.asarray(pitch_rad) / 2), np.sin(np.asarray(pitch_rad) / 2)
    cy, sy = np.cos(np.asarray(yaw_rad) / 2), np.sin(np.asarray(yaw_rad) / 2)
    return np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )


def to_euler(q: np.ndarray) -> np.ndarray:
    """q_nb to ZYX Euler angles [roll, pitch, yaw] in radians."""
    q = np.asarray(q, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for stacks of 3-vectors (much cheaper than np.cross on small arrays)."""
    sa, sb = np.shape(a), np.shape(b)
    out = np.empty(sa if sa == sb else np.broadcast_shapes(sa, sb))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def from_two_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Shortest-arc rotation taking unit vector ``src`` onto unit vector ``dst``.

    Antiparallel inputs yield a 180 degree rotation about an axis orthogonal to ``src``.
    """
    src = np.asarray(src, dtype=float)
    dst = np.asarray(dst, dtype=float)
    q = np.empty((src.shape if src.shape == dst.shape else np.broadcast_shapes(src.shape, dst.shape))[:-1] + (4,))
    dt = np.einsum("...i,...i->...", src, dst)
    q[..., 0] = 1.0 + dt
    q[..., 1:] = cross(src, dst)
    anti = dt < -1.0 + 1e-9
    if np.any(anti):
        # any axis orthogonal to src
        alt = cross(src, np.array([1.0, 0.0, 0.0]))
        small = np.linalg.norm(alt, axis=-1, keepdims=True) < 1e-6
        alt = np.where(small, cross(src, np.array([0.0, 1.0, 0.0])), alt)
        q_anti = np.concatenate([np.zeros(dt.shape)[..., None], alt], axis=-1)
        q = np.where(anti[..., None], q_anti, q)
    return normalize(q)


def exp_map(rotvec: np.ndarray) -> np.ndarray:
    """Quaternion of the rotation vector ``rotvec`` (axis * angle)."""
    rotvec = np.asarray(rotvec, dtype=float)
    angle = np.sqrt(np.einsum("...i,...i->...", rotvec, rotvec))
    half = 0.5 * angle
    # sin(half)/angle -> 1/2 as angle -> 0
    safe = np.where(angle > 1e-12, angle, 1.0)
    k = np.where(angle > 1e-12, np.sin(half) / safe, 0.5)
    out = np.empty(rotvec.shape[:-1] + (4,))
    out[..., 0] = np.cos(half)
    out[..., 1:] = k[..., None] * rotvec
    return out


def from_dcm(r: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) to unit quaternions with w >= 0 (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=-1)
    which = np.argmax(cand, axis=-1)
    q = np.empty(r.shape[:-2] + (4,))
    s0 = np.sqrt(np.maximum(1.0 + tr, 1e-30)) * 2
    s1 = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 1e-30)) * 2
    s2 = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 1e-30)) * 2
    s3 = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 1e-30)) * 2
    q0 = np.stack([0.25 * s0, (r[..., 2, 1] - r[..., 1, 2]) / s0, (r[..., 0, 2] - r[..., 2, 0]) / s0,
                   (r[..., 1, 0] - r[..., 0, 1]) / s0], axis=-1)
    q1 = np.stack([(r[..., 2, 1] - r[..., 1, 2]) / s1, 0.25 * s1, (r[..., 0, 1] + r[..., 1, 0]) / s1,
                   (r[..., 0, 2] + r[..., 2, 0]) / s1], axis=-1)
    q2 = np.stack([(r[..., 0, 2] - r[..., 2, 0]) / s2, (r[..., 0, 1] + r[..., 1, 0]) / s2, 0.25 * s2,
                   (r[..., 1, 2] + r[..., 2, 1]) / s2], axis=-1)
    q3 = np.stack([(r[..., 1, 0] - r[..., 0, 1]) / s3, (r[..., 0, 2] + r[..., 2, 0]) / s3,
                   (r[..., 1, 2] + r[..., 2, 1]) / s3, 0.25 * s3], axis=-1)
    sel = which[..., None]
    q = np.where(sel == 0, q0, np.where(sel == 1, q1, np.where(sel == 2, q2, q3)))
    return canonical(normalize(q))


def from_body_z_and_yaw(body_z_ned: np.ndarray, yaw_rad) -> np.ndarray:
    """Attitude whose FRD z axis points along ``body_z_ned`` (unit) with heading ``yaw_rad``."""
    z_b = np.asarray(body_z_ned, dtype=float)
    yaw = np.asarray(yaw_rad, dtype=float)
    # PX4 bodyzToAttitude: y_C is the heading's east-ish axis, x_B = y_C x z_B
    y_c = np.stack([-np.sin(yaw), np.cos(yaw), np.zeros_like(yaw)], axis=-1)
    x_b = cross(y_c, z_b)
    n = np.linalg.norm(x_b, axis=-1, keepdims=True)
    x_b = np.where(n > 1e-9, x_b / np.where(n > 1e-9, n, 1.0), np.array([1.0, 0.0, 0.0]))
    y_b = cross(z_b, x_b)
    r = np.stack([x_b, y_b, z_b], axis=-1)
    return from_dcm(r)
