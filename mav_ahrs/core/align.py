"""Initial alignment: the electronic compass (eqs. 2 and 6 + declination) averaged over a window, and the
initial gyro bias when the window was still."""
from __future__ import annotations

import math

from ._jit import njit
from .compass import accel_tilt, tilt_compensated_heading
from .noise import measure_rest_noise
from .quat import euler_to_quat_into
from .state import MODE_NON_ACC, ST_ALIGNED, ST_ALIGNING

# the alignment's accumulators (FilterState fields this module owns; core/state.py collects them)
STATE_FIELDS = [
    ("al_n", "f8"), ("al_t0", "f8"), ("al_acc", "f8", 3), ("al_nmag", "f8"), ("al_gyr", "f8", 3),
    ("al_gyr2", "f8", 3), ("al_acc2", "f8", 3),
    ("al_mlast", "f8", 3),  # the window's latest magnetometer sample, gauss
]

STILL_REF_HZ = 100.0  # init.still_* and options.rest_* thresholds are per-sample values at this rate


@njit
def still_scale(dt):
    """Factor that turns a per-sample σ at step ``dt`` (s) into one at STILL_REF_HZ: white noise of one density has a
    per-sample σ ∝ √rate, so a 1 kHz sensor's σ is scaled by √(Δt / Δt_ref) before it meets a threshold."""
    return math.sqrt(max(dt, 1e-6) * STILL_REF_HZ)


@njit
def init_covariance(P, co):
    """P0 = diag(tilt², tilt², heading², bias² ×3, scale² ×3)."""
    for i in range(9):
        for j in range(9):
            P[i, j] = 0.0
    P[0, 0] = co.p0_tilt2
    P[1, 1] = co.p0_tilt2
    P[2, 2] = co.p0_head2
    for i in range(3, 6):
        P[i, i] = co.p0_bias2
    for i in range(6, 9):
        P[i, i] = co.p0_scale2


@njit
def clear_alignment(st):
    st.al_n = 0.0
    st.al_t0 = 0.0
    st.al_nmag = 0.0
    for i in range(3):
        st.al_acc[i] = 0.0
        st.al_gyr[i] = 0.0
        st.al_gyr2[i] = 0.0
        st.al_acc2[i] = 0.0


@njit
def alignment_attitude(st, co):
    """Attitude of the electronic compass from the window's mean f^b and its latest H^b (eqs. 2 and 6 +
    declination)."""
    n = st.al_n
    ax, ay, az = st.al_acc[0] / n, st.al_acc[1] / n, st.al_acc[2] / n
    pitch, roll = accel_tilt(ax, ay, az)
    yaw = 0.0
    if st.al_nmag > 0:  # the latest magnetometer sample: a mean over a turning window would lag
        yaw = tilt_compensated_heading(pitch, roll, st.al_mlast[0], st.al_mlast[1], st.al_mlast[2]) + co.decl
    euler_to_quat_into(roll, pitch, yaw, st.q)


@njit
def align_step(st, co, t, gx, gy, gz, ax, ay, az):
    """Accumulate one sample of the initial alignment; finish when the window is full and a compass sample exists."""
    if st.al_n == 0.0:
        st.al_t0 = t
    st.al_n += 1.0
    f = (ax, ay, az)
    w = (gx, gy, gz)
    for i in range(3):
        st.al_acc[i] += f[i]
        st.al_acc2[i] += f[i] * f[i]
        st.al_gyr[i] += w[i]
        st.al_gyr2[i] += w[i] * w[i]
    if st.mag_pending != 0.0:
        st.t_mag_prev = t  # the first heading epoch after alignment measures its interval from here (ratescale.py)
        st.al_nmag += 1.0
        for i in range(3):
            st.al_mlast[i] = st.mag[i]
        st.mag_pending = 0.0
    alignment_attitude(st, co)  # provisional attitude, refined as the window fills
    st.w[0] = gx
    st.w[1] = gy
    st.w[2] = gz
    if t - st.al_t0 + 1e-9 < co.align_win or st.al_nmag < 1.0:
        return ST_ALIGNING
    n = st.al_n
    bias_set = False
    if co.align_bias != 0.0 and n >= 2.0:
        still = True
        k = still_scale((t - st.al_t0) / (n - 1.0))  # rate-aware thresholds
        for i in range(3):
            m = st.al_gyr[i] / n
            var = max(st.al_gyr2[i] / n - m * m, 0.0)
            if math.sqrt(var) * k > co.align_gyr_std:
                still = False
            if co.gb_max > 0.0 and abs(m) > co.gb_max:
                still = False  # a steady rotation, not a bias: no MEMS bias is that large
            ma = st.al_acc[i] / n
            vara = max(st.al_acc2[i] / n - ma * ma, 0.0)
            if math.sqrt(vara) * k > co.align_acc_std:
                still = False
        if still:
            if co.noise_from_rest != 0.0:
                measure_rest_noise(st, co, n, t - st.al_t0)
            bias_set = True
            # the accelerometer's own |g| (its scale and bias included): the rest test's reference
            st.f_ref = math.sqrt((st.al_acc[0] / n) ** 2 + (st.al_acc[1] / n) ** 2 + (st.al_acc[2] / n) ** 2)
            for i in range(3):
                st.gb[i] = st.al_gyr[i] / n
                st.w[i] = st.w[i] - st.gb[i]
    P = st.P
    init_covariance(P, co)
    if bias_set:
        # the mean over the window leaves an uncertainty of σ_gyro/√n; keep P honest but not over-confident
        for i in range(3, 6):
            P[i, i] = min(co.p0_bias2, max(st.arw2 / max(t - st.al_t0, 1e-3), 1e-10) * 4.0)
    st.aligned = 1.0
    st.mode = MODE_NON_ACC
    return ST_ALIGNED
