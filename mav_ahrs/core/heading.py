"""The compass heading row δψ (eqs. 2–6, 18, 20)."""
from __future__ import annotations

import math

from ._jit import njit
from .compass import accel_tilt_sincos, level_field_sc, tilt_sincos
from .consider import heading_row as consider_heading
from .guard import heading_from_compass, heading_gated
from .kalman import W_K, att_form, scalar_update, scalar_update_att
from .magrej import magnetic_disturbance
from .adaptive import heading_variance


@njit
def heading_row(st, co, x, C, ax, ay, az, dt_mag):
    """δψ = ψ̂ − ψ_c (eq. 18): ψ̂ from C_b^{nc}, ψ_c the tilt-compensated compass heading of the pending
    magnetometer sample plus declination, wrapped to (−π, π]; h = −e_2 (eq. 20: δψ = −Ψ_D).

    Levelled with the filter's own tilt (``heading_tilt: filter``) the residual depends on the tilt error too:
    ψ̂ − ψ_c is the bearing of the field in n_c, m^{nc} = C_b^{nc} m^b = (I − [Ψ×]) m^n, less the declination,
    and linearised δψ = −Ψ_D + (m_D / |m_h|²)(m_N Ψ_N + m_E Ψ_E), i.e. h = (m_D m_N/|m_h|², m_D m_E/|m_h|², −1)
    (tan(dip) along the field's horizontal direction: 2.1 at 65° dip).  That row is used in full: S, the χ² test
    and the cross-covariances carry the tilt's share; with ``heading_corrects_tilt: false`` the tilt is a consider
    state (its gain zeroed, kalman.scalar_update_att), so a magnetic error can never tilt the attitude.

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
        sp, cp, sr, cr = tilt_sincos(-C[2, 0], C[2, 1], C[2, 2])  # the filter's pitch and roll
    else:
        sp, cp, sr, cr = accel_tilt_sincos(ax, ay, az)  # eq. 2
    hx, hy = level_field_sc(sp, cp, sr, cr, mx, my, mz)  # eqs. 3, 5
    hnorm2 = mx * mx + my * my + mz * mz
    h_horiz2 = hx * hx + hy * hy
    if not h_horiz2 > co.head_min_horiz * co.head_min_horiz * hnorm2:  # |H_h| > head_min_horiz |H|, squared
        return
    if co.mag_reject != 0.0 and magnetic_disturbance(st, co, C, mx, my, mz, math.sqrt(hnorm2)):
        return
    # eq. 18, δψ = ψ̂ − ψ_c with ψ̂ = atan2(C_10, C_00) and ψ_c = atan2(−H_y, H_x) + declination (eq. 6): the angle
    # from the field's levelled bearing to the estimate's heading, in one atan2 of their products, wrapped
    cd, sd = co.decl_cos, co.decl_sin
    c = C[0, 0] * hx - C[1, 0] * hy  # cos(ψ̂ − ψ_c0) |…|
    s = C[1, 0] * hx + C[0, 0] * hy  # sin(ψ̂ − ψ_c0) |…|
    dpsi = math.atan2(s * cd - c * sd, c * cd + s * sd)
    if dpsi == -math.pi:
        dpsi = math.pi
    st.head_res = dpsi
    r_psi = heading_variance(st, co, h_horiz2, dt_mag)
    if co.mag_reject != 0.0:
        r_psi += st.mag_soft_var  # a steady field shift's possible heading error (magrej.py, mag_soft_max_deg)
    P = st.P
    h0 = h1 = 0.0
    if co.head_tilt != 0.0:  # the full row (docstring): the field in n_c
        mn = C[0, 0] * mx + C[0, 1] * my + C[0, 2] * mz
        me = C[1, 0] * mx + C[1, 1] * my + C[1, 2] * mz
        md = C[2, 0] * mx + C[2, 1] * my + C[2, 2] * mz
        mh2 = mn * mn + me * me
        h0 = md * mn / mh2
        h1 = md * me / mh2
    # S = h P hᵀ + R on the full attitude block (h2 = −1)
    hph = att_form(P, h0, h1, -1.0, h0, h1, -1.0)
    nu = dpsi - (h0 * x[0] + h1 * x[1] - x[2])
    S = hph + r_psi
    d2 = nu * nu / S
    st.nis_acc += d2
    st.nis_dof += 1.0
    if st.head_lost != 0.0:  # beyond the small-angle model (covariance.saturation_step): the yaw from this sample
        heading_from_compass(st, co, dpsi)
        st.head_lost = 0.0
        return
    gate = co.head_gate
    if gate > 0.0 and d2 > gate * gate:  # χ², 1 degree of freedom
        st.n_gated += 1.0
        heading_gated(st, co, dpsi, dt_mag)
        return
    st.head_rej_t = 0.0
    if r_psi >= co.th_l:
        return  # eq. 27's R = Th_L (high-acc mode without heading_in_high_acc): gain 0, as in accel_rows
    if co.head_tilt != 0.0:
        scalar_update_att(P, x, st.work, h0, h1, -1.0, dpsi, r_psi, co.head_tilt_upd == 0.0)
    else:
        scalar_update(P, x, st.work, 2, -1.0, dpsi, r_psi)
    consider_heading(st, co, st.work[W_K, 2], nu, dt_mag)  # the reported σ (consider.py)
    st.n_head_upd += 1.0
