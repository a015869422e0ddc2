"""Electronic compass: tilt from the accelerometer and tilt-compensated heading (paper §2, eqs. 1–6)."""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit


@njit
def accel_tilt(ax, ay, az):
    """Pitch θ and roll γ (rad) from specific force f^b (m/s²), eq. 2.

    θ = asin(f_x / |f|), γ = atan2(−f_y, −f_z).  The paper divides by g; dividing by the measured norm gives the
    same result at rest and stays inside asin's domain under acceleration.  atan2 keeps the quadrant (eq. 1 signs:
    f^b = g (sin θ, −sin γ cos θ, −cos γ cos θ)).
    """
    n = math.sqrt(ax * ax + ay * ay + az * az)
    s = ax / n if n > 0.0 else 0.0
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    return math.asin(s), math.atan2(-ay, -az)


@njit
def tilt_sincos(s, fy, fz):
    """(sin θ, cos θ, sin γ, cos γ) of θ = asin(s) (s clipped to [−1, 1]) and γ = atan2(fy, fz), without the
    trigonometry: cos θ = √(1 − s²) ≥ 0, and (sin γ, cos γ) the unit vector (fy, fz) ((0, 1) when it is 0, as
    atan2(0, 0) = 0)."""
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    rho = math.sqrt(fy * fy + fz * fz)
    if rho > 0.0:
        return s, math.sqrt(1.0 - s * s), fy / rho, fz / rho
    return s, math.sqrt(1.0 - s * s), 0.0, 1.0


@njit
def accel_tilt_sincos(ax, ay, az):
    """``accel_tilt`` (eq. 2) as (sin θ, cos θ, sin γ, cos γ): θ = asin(f_x / |f|), γ = atan2(−f_y, −f_z)."""
    n = math.sqrt(ax * ax + ay * ay + az * az)
    return tilt_sincos(ax / n if n > 0.0 else 0.0, -ay, -az)


@njit
def level_field_sc(sp, cp, sr, cr, mx, my, mz):
    """``level_field`` from the sines and cosines of pitch and roll (eqs. 3, 5)."""
    return cp * mx + sr * sp * my + cr * sp * mz, cr * my - sr * mz


@njit
def level_field(pitch, roll, mx, my, mz):
    """Horizontal components (H^n_x, H^n_y) of the body field H^b levelled by pitch θ and roll γ (eqs. 3, 5):
    H^n = C_{b,pr}^n H^b with C_{b,pr}^n = R_y(θ) R_x(γ)."""
    return level_field_sc(math.sin(pitch), math.cos(pitch), math.sin(roll), math.cos(roll), mx, my, mz)


@njit
def tilt_compensated_heading(pitch, roll, mx, my, mz):
    """Magnetic heading ψ_c (rad) of the body field H^b given pitch θ and roll γ (eqs. 3, 5, 6):
    ψ_c = atan2(−H^n_y, H^n_x) (eq. 6, quadrant kept)."""
    hx, hy = level_field(pitch, roll, mx, my, mz)
    return math.atan2(-hy, hx)


@njit
def compass_heading(ax, ay, az, mx, my, mz):
    """Magnetic heading (rad) of the electronic compass from one accelerometer and one magnetometer sample."""
    pitch, roll = accel_tilt(ax, ay, az)
    return tilt_compensated_heading(pitch, roll, mx, my, mz)


def compass_attitude(acc_m_s2: np.ndarray, mag: np.ndarray, declination_rad: float = 0.0) -> np.ndarray:
    """(roll, pitch, true yaw) in rad of the electronic compass for one sample (eqs. 2 and 6 + declination)."""
    pitch, roll = accel_tilt(float(acc_m_s2[0]), float(acc_m_s2[1]), float(acc_m_s2[2]))
    yaw = tilt_compensated_heading(pitch, roll, float(mag[0]), float(mag[1]), float(mag[2])) + declination_rad
    return np.array([roll, pitch, math.atan2(math.sin(yaw), math.cos(yaw))])
