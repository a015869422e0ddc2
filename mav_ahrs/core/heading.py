"""The compass heading row δψ (eqs. 2–6, 18, 20)."""
from __future__ import annotations

import math

from ._jit import njit
from .compass import accel_tilt, level_field
from .guard import heading_gated
from .kalman import scalar_update
from .magrej import magnetic_disturbance
from .ratescale import heading_r


@njit
def wrap_angle(a):
    """Wrap to (−π, π]."""
    two_pi = 2.0 * math.pi
    w = a - two_pi * math.floor((a + math.pi) / two_pi)
    if w <= -math.pi:
        w += two_pi
    elif w > math.pi:
        w -= two_pi
    return w


@njit
def heading_row(st, co, x, C, ax, ay, az, dt_mag):
    """δψ = ψ̂ − ψ_c (eq. 18): ψ̂ from C_b^{nc}, ψ_c the tilt-compensated compass heading of the pending
    magnetometer sample plus declination, wrapped to (−π, π]; h = −e_2 (eq. 20: δψ = −Ψ_D).

    The field is levelled with the accelerometer's tilt (eq. 2, the paper) or, with ``heading_tilt: filter``, the
    filter's own.  ``dt_mag`` is the interval since the previous magnetometer sample (s).  R is eq. 23's (or eq.
    26's) variance from compass_std_deg, per sample at the reference rate with ``heading_rate_aware``
    (ratescale.py); with ``compass_noise_gauss`` σ its σ_ψ = atan(σ / |H_h|) replaces compass_std_deg's part: the
    heading error a per-axis field noise σ makes on the horizontal field H_h that gives the heading (eq. 6), per
    sample at the EKF's nominal 10 Hz (``ratescale.EKF_MAG_INTERVAL_S``) and scaled with the magnetometer interval as the
    rate-aware R is: the heading has the weight per second the autopilot's EKF gives it, whether the log or link
    carries the compass at 4 Hz (telemetry) or 75 Hz.

    Skipped when too little of the field is horizontal (near a magnetic pole, or pitch ±90° with the field along
    the body's x axis, eq. 6 is meaningless), while ``mag_reject`` sees a disturbance, or beyond
    ``heading_gate_sigma`` (a χ² test; sustained, it leads to the yaw recovery of guard.py)."""
    mx, my, mz = st.mag[0], st.mag[1], st.mag[2]
    if co.head_tilt != 0.0:
        pitch = math.asin(max(-1.0, min(1.0, -C[2, 0])))
        roll = math.atan2(C[2, 1], C[2, 2])
    else:
        pitch, roll = accel_tilt(ax, ay, az)  # eq. 2
    hx, hy = level_field(pitch, roll, mx, my, mz)  # eqs. 3, 5
    hnorm = math.sqrt(mx * mx + my * my + mz * mz)
    h_horiz = math.sqrt(hx * hx + hy * hy)
    if not h_horiz > co.head_min_horiz * hnorm:
        return
    if co.mag_reject != 0.0 and magnetic_disturbance(st, co, C, mx, my, mz, hnorm):
        return
    psi_c = math.atan2(-hy, hx) + co.decl  # eq. 6 + declination
    psi_hat = math.atan2(C[1, 0], C[0, 0])
    dpsi = wrap_angle(psi_hat - psi_c)  # eq. 18
    st.head_res = dpsi
    r_psi = heading_r(st, co, h_horiz, dt_mag)
    gate = co.head_gate
    if gate > 0.0 and dpsi * dpsi > gate * gate * (st.P[2, 2] + r_psi):  # χ², 1 degree of freedom
        st.n_gated += 1.0
        heading_gated(st, co, dpsi, dt_mag)
        return
    st.head_rej_t = 0.0
    scalar_update(st.P, x, st.work, 2, -1.0, dpsi, r_psi)
    st.n_head_upd += 1.0
