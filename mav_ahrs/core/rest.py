"""Option ``rest_bias``: zero-rate updates of the gyro bias at rest (the paper's future work)."""
from __future__ import annotations

import math

from ._jit import njit
from .align import still_scale
from .kalman import scalar_update

# option rest_bias (FilterState fields this module owns; core/state.py collects them)
STATE_FIELDS = [
    ("rest_t0", "f8"), ("rest", "f8"), ("n_rest_upd", "f8"),
    ("rest_sum", "f8", 3), ("rest_n", "f8"),  # the wait for rest_time: its samples' measured rates (rad/s), count
    ("f_ref", "f8"),  # |f| at rest, m/s²: the still alignment window's, else g
]
# coefficients (Coefficients fields this module owns): 0/1, rad/s, m/s², s, (rad/s)²
COEF_FIELDS = [("rest_bias", "f8"), ("rest_gyr", "f8"), ("rest_acc", "f8"), ("rest_time", "f8"), ("rest_r", "f8")]


CHI2_3_P001 = 16.27  # χ² of 3 degrees of freedom at p = 0.001 (the kernel's gates' p)


@njit
def rest_update(st, co, x, dyn):
    """Rest = |ω − Ĝ_b| and | |f| − f_ref | (``dyn``; f_ref the still alignment window's |f|, which carries the
    accelerometer's scale and bias, else g) below their thresholds for ``rest_time`` s; then
    z = ω̃ − Ĝ_b = X_b + noise, H = [0 I 0], one scalar row per axis, R = ``rest_rate_std_rad_s``² per sample at
    ``r_reference_rate_hz`` (× Δt_ref / Δt, ``ratescale.py``): the bias is learnt per second, whatever the rate.
    When rest is first detected, the samples of the ``rest_time`` it waited for are one row per axis, their mean
    with R / n, unless that mean disagrees with the bias so far beyond χ²(3) at p = 0.001 (a slow turn)."""
    t = st.t_last
    wx, wy, wz = st.w[0], st.w[1], st.w[2]
    k = still_scale(st.dt_last)  # rate-aware, as the alignment's stillness test (a 1 kHz gyro's noise alone is
    #                              above 0.03 rad/s per sample)
    still = math.sqrt(wx * wx + wy * wy + wz * wz) * k < co.rest_gyr and dyn * k < co.rest_acc
    if not still:
        st.rest_t0 = math.nan
        st.rest = 0.0
        return
    if math.isnan(st.rest_t0):
        st.rest_t0 = t
        st.rest_n = 0.0
        for i in range(3):
            st.rest_sum[i] = 0.0
    r = co.rest_r
    if co.r_ref_dt > 0.0 and st.dt_last > 0.0:  # rate-aware, as the other rows' R (ratescale.py)
        r *= co.r_ref_dt / st.dt_last
    if t - st.rest_t0 < co.rest_time:
        for i in range(3):  # the measured rate ω̃ = (1 + Ĝ_s) ω + Ĝ_b, whatever the estimates do meanwhile
            st.rest_sum[i] += st.w[i] * (1.0 + st.gs[i]) + st.gb[i]
        st.rest_n += 1.0
        return
    if st.rest == 0.0 and st.rest_n > 0.0:
        # rest is detected: the wait's samples were at rest too, and their mean is one row per axis with R / n
        # (VQF learns its bias from the rest window's low-passed rate).  Used one by one as they come, the first
        # samples' noise moved the bias while its P was still wide, and the attitude integrated that.  A slow
        # turn passes the rest test too: a mean that disagrees with the bias known so far beyond χ²(3) at
        # p = 0.001 was motion, and is not used
        st.rest = 1.0
        n = st.rest_n
        d2 = 0.0
        for i in range(3):
            nu = st.rest_sum[i] / n - st.gb[i] - x[3 + i]
            d2 += nu * nu / (st.P[3 + i, 3 + i] + r / n)
        if d2 <= CHI2_3_P001:
            for i in range(3):
                scalar_update(st.P, x, st.work, 3 + i, 1.0, st.rest_sum[i] / n - st.gb[i], r / n)
            st.n_rest_upd += 1.0
        return
    st.rest = 1.0
    for i in range(3):
        scalar_update(st.P, x, st.work, 3 + i, 1.0, st.w[i] * (1.0 + st.gs[i]), r)
    st.n_rest_upd += 1.0
