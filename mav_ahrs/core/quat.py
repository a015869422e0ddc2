"""Quaternion and rotation helpers (Hamilton, scalar first, body -> NED; see ``mav_ahrs.conventions``).

Scalar-level functions here are numba-compilable and used by the kernel; the ``*_array`` variants are vectorised
numpy for offline work (evaluation, simulation, plotting).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit
def hamilton(aw, ax, ay, az, bw, bx, by, bz):
    """Hamilton product a ⊗ b of two quaternions given as scalars; returns (w, x, y, z)."""
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


@njit
def quat_normalize(q):
    """Normalise in place, with a positive scalar part (q and -q are the same rotation).  A zero or non-finite q
    becomes NaN, never a plausible attitude: the kernel then re-initialises from the sensors (covariance.py)."""
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if not (n > 1e-12) or not math.isfinite(n):
        q[0], q[1], q[2], q[3] = math.nan, math.nan, math.nan, math.nan
        return
    inv = 1.0 / n if q[0] >= 0.0 else -1.0 / n
    q[0] *= inv
    q[1] *= inv
    q[2] *= inv
    q[3] *= inv


@njit
def rotvec_quat(vx, vy, vz):
    """Quaternion (w, x, y, z) of the rotation vector v (rad): (cos(|v|/2), sin(|v|/2) v/|v|).  Below 0.05 rad
    (every IMU step under 5 rad/s at 100 Hz, every correction) both from their series in a = |v|², to the a⁴
    term: the first term left out is below 1e-22, so they are cos and sin to the last bit, without the square root
    and the two trigonometric calls of the hot path."""
    a = vx * vx + vy * vy + vz * vz
    if a < 2.5e-3:
        c = 1.0 - a * (1.0 / 8.0 - a * (1.0 / 384.0 - a * (1.0 / 46080.0 - a * (1.0 / 10321920.0))))
        sn = 0.5 - a * (1.0 / 48.0 - a * (1.0 / 3840.0 - a * (1.0 / 645120.0 - a * (1.0 / 185794560.0))))
        return c, sn * vx, sn * vy, sn * vz
    ang = math.sqrt(a)
    sn = math.sin(0.5 * ang) / ang
    return math.cos(0.5 * ang), sn * vx, sn * vy, sn * vz


@njit
def quat_to_dcm_into(q, C):
    """C = C_b^n (3x3, body -> NED) of the unit quaternion q."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    C[0, 0] = 1.0 - 2.0 * (y * y + z * z)
    C[0, 1] = 2.0 * (x * y - w * z)
    C[0, 2] = 2.0 * (x * z + w * y)
    C[1, 0] = 2.0 * (x * y + w * z)
    C[1, 1] = 1.0 - 2.0 * (x * x + z * z)
    C[1, 2] = 2.0 * (y * z - w * x)
    C[2, 0] = 2.0 * (x * z - w * y)
    C[2, 1] = 2.0 * (y * z + w * x)
    C[2, 2] = 1.0 - 2.0 * (x * x + y * y)


@njit
def euler_to_quat_into(roll, pitch, yaw, out):
    """q_nb of ZYX Euler angles (rad): C_b^n = R_z(yaw) R_y(pitch) R_x(roll)."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    out[0] = cr * cp * cy + sr * sp * sy
    out[1] = sr * cp * cy - cr * sp * sy
    out[2] = cr * sp * cy + sr * cp * sy
    out[3] = cr * cp * sy - sr * sp * cy
    quat_normalize(out)


# ----------------------------------------------------------------------------------------------- vectorised numpy


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ⊗ b for arrays of shape (..., 4)."""
    a = np.asarray(a, float)
    b = np.asarray(b, float)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    q = np.array(q, float, copy=True)
    q[..., 1:] *= -1.0
    return q


def quat_from_euler(roll, pitch, yaw) -> np.ndarray:
    """q_nb (..., 4) from ZYX Euler angles in rad (arrays broadcast)."""
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(v, float) for v in (roll, pitch, yaw)))
    cr, sr = np.cos(0.5 * roll), np.sin(0.5 * roll)
    cp, sp = np.cos(0.5 * pitch), np.sin(0.5 * pitch)
    cy, sy = np.cos(0.5 * yaw), np.sin(0.5 * yaw)
    q = np.stack(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ],
        axis=-1,
    )
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def quat_to_euler(q: np.ndarray) -> np.ndarray:
    """(..., 3) roll, pitch, yaw in rad (ZYX) of q_nb (..., 4); yaw in (-pi, pi]."""
    q = np.asarray(q, float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    roll = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.stack([roll, pitch, yaw], axis=-1)


def quat_to_dcm(q: np.ndarray) -> np.ndarray:
    """(..., 3, 3) C_b^n of q_nb (..., 4)."""
    q = np.asarray(q, float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    C = np.empty(q.shape[:-1] + (3, 3))
    C[..., 0, 0] = 1 - 2 * (y * y + z * z)
    C[..., 0, 1] = 2 * (x * y - w * z)
    C[..., 0, 2] = 2 * (x * z + w * y)
    C[..., 1, 0] = 2 * (x * y + w * z)
    C[..., 1, 1] = 1 - 2 * (x * x + z * z)
    C[..., 1, 2] = 2 * (y * z - w * x)
    C[..., 2, 0] = 2 * (x * z - w * y)
    C[..., 2, 1] = 2 * (y * z + w * x)
    C[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return C


def quat_from_rotvec(v: np.ndarray) -> np.ndarray:
    """(..., 4) quaternion of rotation vectors (..., 3) in rad."""
    v = np.asarray(v, float)
    ang = np.linalg.norm(v, axis=-1, keepdims=True)
    small = ang < 1e-9
    safe = np.where(small, 1.0, ang)
    s = np.where(small, 0.5, np.sin(0.5 * safe) / safe)
    return np.concatenate([np.cos(0.5 * ang), s * v], axis=-1)


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """(..., 3) rotation vector (rad) of unit quaternions (..., 4), angle in [0, pi]."""
    q = np.asarray(q, float)
    q = q * np.where(q[..., :1] < 0, -1.0, 1.0)
    vn = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    ang = 2.0 * np.arctan2(vn, q[..., :1])
    scale = np.where(vn < 1e-12, 2.0, ang / np.where(vn < 1e-12, 1.0, vn))
    return scale * q[..., 1:]


def wrap_pi(a):
    """Wrap angles (rad) to (-pi, pi]."""
    a = np.asarray(a, float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)
