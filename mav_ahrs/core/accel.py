"""The accelerometer rows δf_N, δf_E (eqs. 12, 17, 20), their χ² gate (guard.py), and option ``r_from_innovations``.

``r_from_innovations`` (not in the paper) is covariance matching (Mehra 1970, "On the identification of variances
and adaptive Kalman filtering", IEEE TAC 15(2); in INS form Mohamed & Schwarz 1999, J. Geodesy 73): the base R of
each δf row is the windowed mean of its squared innovation minus h P⁻ hᵀ, bounded below by the sensor noise of
eq. 24 and above by ``r_innov_max``; the paper's α modes (eqs. 26, 27) then act on top of it.
"""
from __future__ import annotations

from ._jit import njit
from .consider import tilt_rows
from .guard import accel_mahalanobis2, accel_rejected
from .kalman import W_K, scalar_update
from .state import MODE_HIGH_ACC

# option r_from_innovations: exponentially windowed mean of the δf innovations², (m/s²)² (FilterState fields
# this module owns; core/state.py collects them)
STATE_FIELDS = [("nu2", "f8", 2), ("nu2_set", "f8")]
# coefficients (Coefficients fields this module owns): option r_from_innovations: 0/1, the window's time
# constant s, the ceiling (m/s²)²
COEF_FIELDS = [("r_innov", "f8"), ("r_innov_tau", "f8"), ("r_innov_max", "f8")]


@njit
def innovation_r(st, co, rn0, re0):
    """Base R of the two δf rows from the windowed innovations (covariance matching), inside [R_sensor, max]."""
    if st.nu2_set == 0.0:
        return rn0, re0
    g2 = co.g * co.g
    rn = min(max(st.nu2[0] - g2 * st.P[1, 1], rn0), co.r_innov_max)
    re = min(max(st.nu2[1] - g2 * st.P[0, 0], re0), co.r_innov_max)
    return rn, re


@njit
def track_innovations(st, co, x, zn, ze):
    """Update the windowed mean of the squared innovations ν = z − h x (time constant ``r_innov_tau`` s)."""
    g = co.g
    nu_n = zn + g * x[1]
    nu_e = ze - g * x[0]
    if st.nu2_set == 0.0:
        st.nu2[0], st.nu2[1] = nu_n * nu_n, nu_e * nu_e
        st.nu2_set = 1.0
        return
    dt = st.dt_last
    a = dt / (co.r_innov_tau + dt)
    st.nu2[0] += a * (nu_n * nu_n - st.nu2[0])
    st.nu2[1] += a * (nu_e * nu_e - st.nu2[1])


@njit
def accel_rows(st, co, x, zn, ze, ax, ay, az, fnorm):
    """z_N, z_E = −(C_b^{nc} f^b)_{N,E} (f^n = (0, 0, −g) at rest, eq. 12 with paper-notes' sign);
    δf_N = −g Ψ_E → h = −g e_1, δf_E = g Ψ_N → h = g e_0 (eq. 17/20).  The pair is skipped and counted when its
    Mahalanobis distance is beyond ``acc_gate_sigma`` (a χ² test, guard.py); time without an accepted pair leads to
    the tilt recovery of guard.py."""
    g = co.g
    P, R = st.P, st.R
    if co.r_innov != 0.0:
        track_innovations(st, co, x, zn, ze)
    if st.mode == MODE_HIGH_ACC:
        if abs(fnorm - g) < co.th_acc:
            accel_rejected(st, co, ax, ay, az)  # |f| ≈ g, yet the tilt disagrees beyond Th_acc
        else:
            st.acc_rej_t = 0.0
    gate = co.acc_gate
    d2 = accel_mahalanobis2(st, co, x, zn, ze)
    if st.mode != MODE_HIGH_ACC:
        st.nis_acc += d2
        st.nis_dof += 2.0
    if gate > 0.0 and d2 > gate * gate:
        st.n_gated += 1.0
        if st.mode != MODE_HIGH_ACC:
            accel_rejected(st, co, ax, ay, az)
        return
    if st.mode != MODE_HIGH_ACC:
        st.acc_rej_t = 0.0
    if R[0] >= co.th_l and R[1] >= co.th_l:
        return  # eq. 27's R = Th_L: the gain ≈ 0 of "stand-alone SINS", exactly 0 here (and no work)
    nu_n = zn + g * x[1]  # the pair's innovation: the horizontal force the rows would take as a tilt
    nu_e = ze - g * x[0]
    K = st.work[W_K]
    x0, x1 = x[0], x[1]
    scalar_update(P, x, st.work, 1, -g, zn, R[0])
    kn = -g * K[1]  # the share of the row's residual the tilt takes (K h)
    scalar_update(P, x, st.work, 0, g, ze, R[1])
    tilt_rows(st, 0.5 * (kn + g * K[0]), nu_n, nu_e, g, x[0] - x0, x[1] - x1)  # the reported σ (consider.py)
