"""Option ``rest_bias``: zero-rate updates of the gyro bias at rest (the paper's future work).

Rest means the body does not turn.  Three tests, each at the kernel's p = 0.001 where it is a statistical one:

* **every sample**: the rate |ω − Ĝ_b| and the force | |f| − f_ref | below their thresholds (``rest_gyro_rad_s``,
  ``rest_acc_m_s2``, per sample at STILL_REF_HZ), which fast motion fails at once;
* **the mean rate**: the corrected rate low-passed over a third of ``rest_time`` (0.5 s, VQF's restFilterTau), on
  every sample, below the rate threshold and within χ²(3) of zero against its own noise (R low-passed) and the
  bias's variance.  Once the bias is known, a rocking or a slow drift shows there within a fraction of a second;
* **the turn over each window** of ``rest_time`` s of such samples: the accelerometer's and the magnetometer's
  samples fitted with straight lines (``linefit.vectors_turned``, the alignment's test).  While the bias is still
  uncertain, the gyro cannot tell a rocking below its threshold (a ground vehicle on its suspension, a boat, a
  hovering multirotor drifting by a degree a second) from a bias; gravity and the field turning in the body can.

The first window that passes is rest: its mean rate is one zero-rate row per axis with R / n (as VQF learns its
bias from a rest window's low-passed rate), unless it disagrees with the bias so far beyond χ²(3) (a slow turn
neither vector sees); from then on every sample is a row, while the next windows are tested as they fill.  Rest
holds until a sample or the mean fails, or a window shows a turn.  With the per-sample test alone (until
2026-12-18) a rocking body's samples taught the bias the rocking, 0.3-0.6 °/s, and the tilt followed it
(``tests/test_estimator.py::test_a_slow_rocking_the_gyro_calls_rest_is_not_learnt_as_bias``).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .align import still_scale
from .linefit import LF_N, LF_NI, lf_add, lf_clear, vectors_turned
from .kalman import scalar_update

# option rest_bias (FilterState fields this module owns; core/state.py collects them)
STATE_FIELDS = [
    ("rest_t0", "f8"), ("rest", "f8"), ("n_rest_upd", "f8"),
    ("rest_sum", "f8", 3),  # the window: its samples' measured rates (rad/s)
    ("rest_wm", "f8", 3),  # the corrected rate low-passed over REST_MEAN_FRACTION of rest_time, rad/s
    # ... its force's and field's line-fit accumulators (linefit.py; the force's count is the window's), for the
    # turn test
    ("rest_f", "f8", LF_N), ("rest_m", "f8", LF_N),
    ("f_ref", "f8"),  # |f| at rest, m/s²: the still alignment window's, else g
]
# coefficients (Coefficients fields this module owns): 0/1, rad/s, m/s², s, (rad/s)²
COEF_FIELDS = [("rest_bias", "f8"), ("rest_gyr", "f8"), ("rest_acc", "f8"), ("rest_time", "f8"), ("rest_r", "f8")]


CHI2_3_P001 = 16.27  # χ² of 3 degrees of freedom at p = 0.001 (the kernel's gates' p)
REST_MEAN_FRACTION = 1.0 / 3.0  # the mean rate's low-pass at rest: 0.5 s of a 1.5 s rest_time (VQF's restFilterTau)


@njit
def clear_rest(st):
    """No rest, no window, no mean rate (a reset)."""
    st.rest_t0 = math.nan
    st.rest = 0.0
    for i in range(3):
        st.rest_wm[i] = 0.0


@njit
def _start_window(st, t):
    st.rest_t0 = t
    lf_clear(st.rest_f)
    lf_clear(st.rest_m)
    for i in range(3):
        st.rest_sum[i] = 0.0


@njit
def _window_turned(st) -> bool:
    w = np.zeros(3)
    V = np.zeros((3, 3))
    return vectors_turned(st.rest_f, st.rest_m, w, V)


@njit
def rest_update(st, co, x, dyn, ax, ay, az, use_mag):
    """One sample of the rest test (``dyn`` = | |f| − f_ref |, f_ref the still alignment window's |f|, which carries
    the accelerometer's scale and bias, else g; (ax, ay, az) the force, m/s²; ``use_mag``: st.mag is a new
    magnetometer sample).  At rest z = ω̃ − Ĝ_b = X_b + noise, H = [0 I 0], one scalar row per axis, R =
    ``rest_rate_std_rad_s``² per sample at ``r_reference_rate_hz`` (× Δt_ref / Δt, ``ratescale.py``): the bias is
    learnt per second, whatever the rate; the first window's mean is one row with R / n."""
    t = st.t_last
    wx, wy, wz = st.w[0], st.w[1], st.w[2]
    k = still_scale(st.dt_last)  # rate-aware, as the alignment's stillness test (a 1 kHz gyro's noise alone is
    #                              above 0.03 rad/s per sample)
    still = math.sqrt(wx * wx + wy * wy + wz * wz) * k < co.rest_gyr and dyn * k < co.rest_acc
    r = co.rest_r
    if co.r_ref_dt > 0.0 and st.dt_last > 0.0:  # rate-aware, as the other rows' R (ratescale.py)
        r *= co.r_ref_dt / st.dt_last
    # the mean rate, low-passed over every sample (after a motion it still holds it), against its noise (R
    # low-passed: a / (2 − a) of it) and the bias's: once the bias is known a rocking or a drift is told from it long
    # before a window's end, and a mean of 1.7 °/s (rest_gyro_rad_s) is no rest, whatever the bias's P
    a = st.dt_last / (REST_MEAN_FRACTION * co.rest_time + st.dt_last) if st.dt_last > 0.0 else 1.0
    m = st.rest_wm
    m[0] += a * (wx - m[0])
    m[1] += a * (wy - m[1])
    m[2] += a * (wz - m[2])
    if still:
        vm = r * a / (2.0 - a)
        d2m = m[0] * m[0] / (st.P[3, 3] + vm) + m[1] * m[1] / (st.P[4, 4] + vm) + m[2] * m[2] / (st.P[5, 5] + vm)
        still = d2m < CHI2_3_P001 and m[0] * m[0] + m[1] * m[1] + m[2] * m[2] < co.rest_gyr * co.rest_gyr
    if not still:
        st.rest_t0 = math.nan
        st.rest = 0.0
        return
    if math.isnan(st.rest_t0):
        _start_window(st, t)
    tw = t - st.rest_t0
    lf_add(st.rest_f, tw, ax, ay, az)
    for i in range(3):  # the measured rate ω̃ = (1 + Ĝ_s) ω + Ĝ_b, whatever the estimates do meanwhile
        st.rest_sum[i] += st.w[i] * (1.0 + st.gs[i]) + st.gb[i]
    if use_mag:
        lf_add(st.rest_m, tw, st.mag[0], st.mag[1], st.mag[2])
    if st.rest != 0.0:  # at rest: every sample is a row (until this window's test says otherwise)
        for i in range(3):
            scalar_update(st.P, x, st.work, 3 + i, 1.0, st.w[i] * (1.0 + st.gs[i]), r)
        st.n_rest_upd += 1.0
    if tw + 1e-9 < co.rest_time:
        return
    # the window is full: the next sample starts the next one
    st.rest_t0 = math.nan
    if _window_turned(st):
        st.rest = 0.0
        return
    if st.rest == 0.0:
        # rest is detected: the window's samples were at rest, and their mean is one row per axis with R / n (VQF
        # learns its bias from the rest window's low-passed rate).  Used one by one as they came, the first
        # samples' noise moved the bias while its P was still wide, and the attitude integrated that.  A slow turn
        # that neither vector sees passes too: a mean that disagrees with the bias known so far beyond χ²(3) at
        # p = 0.001 was motion, and is not used
        st.rest = 1.0
        n = st.rest_f[LF_NI]
        d2 = 0.0
        for i in range(3):
            nu = st.rest_sum[i] / n - st.gb[i] - x[3 + i]
            d2 += nu * nu / (st.P[3 + i, 3 + i] + r / n)
        if d2 <= CHI2_3_P001:
            for i in range(3):
                scalar_update(st.P, x, st.work, 3 + i, 1.0, st.rest_sum[i] / n - st.gb[i], r / n)
            st.n_rest_upd += 1.0
