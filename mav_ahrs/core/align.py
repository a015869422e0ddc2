"""Initial alignment: the electronic compass (eqs. 2 and 6 + declination) averaged over a window, and the
initial gyro bias when the window was still."""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit
from .compass import accel_tilt, tilt_compensated_heading
from .linefit import LF_N, LF_NI, LF_V, LF_V2, inv3, lf_add, lf_clear, vectors_turned
from .noise import measure_rest_noise
from .quat import euler_to_quat_into
from .state import MODE_NON_ACC, ST_ALIGNED, ST_ALIGNING

# the alignment's accumulators (FilterState fields this module owns; core/state.py collects them)
STATE_FIELDS = [
    ("al_t0", "f8"), ("al_gyr", "f8", 3), ("al_gyr2", "f8", 3),  # the window's start (s), Σω, Σω² (rad/s)
    ("al_mlast", "f8", 3),  # the window's latest magnetometer sample, gauss
    # the force's and the field's line-fit accumulators (linefit.py): their means, spreads and the turn they saw
    ("al_f", "f8", LF_N), ("al_m", "f8", LF_N),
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
    st.al_t0 = 0.0
    lf_clear(st.al_f)
    lf_clear(st.al_m)
    for i in range(3):
        st.al_gyr[i] = 0.0
        st.al_gyr2[i] = 0.0


@njit
def observed_turn(st, w_obs, V) -> bool:
    """Did the body turn during the alignment window? (``vectors_turned`` on its samples.)"""
    return vectors_turned(st.al_f, st.al_m, w_obs, V)


@njit
def _bias_after_turn(st, co, w_obs, V, T):
    """The bias from a window that turned: the measurement z = gyro mean − the turn seen (``st.gb`` holds the mean on
    entry), of covariance R = V + σ²_ARW/T, fused with the prior N(0, P0): b = (P0⁻¹ + R⁻¹)⁻¹ R⁻¹ z into ``st.gb``,
    the posterior covariance into ``V``.  An axis the vectors saw well takes the measurement; one they hardly saw
    keeps the prior (0 ± P0)."""
    if co.p0_bias2 <= 0.0:  # a bias known to be 0 (gyro_bias_init 0): it stays so
        for i in range(3):
            st.gb[i] = 0.0
            for q in range(3):
                V[i, q] = 0.0
        return
    R = np.zeros((3, 3))
    z = np.zeros(3)
    for i in range(3):
        z[i] = st.gb[i] - w_obs[i]
        for q in range(3):
            R[i, q] = V[i, q]
        R[i, i] += st.arw2 / max(T, 1e-3)
    Ri = inv3(R)
    M = np.zeros((3, 3))
    for i in range(3):
        for q in range(3):
            M[i, q] = Ri[i, q]
        M[i, i] += 1.0 / co.p0_bias2
    S = inv3(M)
    for i in range(3):
        st.gb[i] = 0.0
        for q in range(3):
            st.gb[i] += S[i, 0] * Ri[0, q] * z[q] + S[i, 1] * Ri[1, q] * z[q] + S[i, 2] * Ri[2, q] * z[q]
    for i in range(3):
        for q in range(3):
            V[i, q] = 0.5 * (S[i, q] + S[q, i])


@njit
def alignment_attitude(st, co):
    """Attitude of the electronic compass from the window's mean f^b and its latest H^b (eqs. 2 and 6 +
    declination)."""
    f = st.al_f
    n = f[LF_NI]
    ax, ay, az = f[LF_V] / n, f[LF_V + 1] / n, f[LF_V + 2] / n
    pitch, roll = accel_tilt(ax, ay, az)
    yaw = 0.0
    if st.al_m[LF_NI] > 0:  # the latest magnetometer sample: a mean over a turning window would lag
        yaw = tilt_compensated_heading(pitch, roll, st.al_mlast[0], st.al_mlast[1], st.al_mlast[2]) + co.decl
    euler_to_quat_into(roll, pitch, yaw, st.q)


@njit
def align_step(st, co, t, gx, gy, gz, ax, ay, az):
    """Accumulate one sample of the initial alignment; finish when the window is full and a compass sample exists."""
    if st.al_f[LF_NI] == 0.0:
        st.al_t0 = t
    tw = t - st.al_t0
    lf_add(st.al_f, tw, ax, ay, az)
    w = (gx, gy, gz)
    for i in range(3):
        st.al_gyr[i] += w[i]
        st.al_gyr2[i] += w[i] * w[i]
    if st.mag_pending != 0.0:
        st.t_mag_prev = t  # the first heading epoch after alignment measures its interval from here (ratescale.py)
        lf_add(st.al_m, tw, st.mag[0], st.mag[1], st.mag[2])
        for i in range(3):
            st.al_mlast[i] = st.mag[i]
        st.mag_pending = 0.0
    alignment_attitude(st, co)  # provisional attitude, refined as the window fills
    st.w[0] = gx
    st.w[1] = gy
    st.w[2] = gz
    if t - st.al_t0 + 1e-9 < co.align_win or st.al_m[LF_NI] < 1.0:
        return ST_ALIGNING
    n = st.al_f[LF_NI]
    bias_set = False
    moved = False
    V = np.zeros((3, 3))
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
            ma = st.al_f[LF_V + i] / n
            vara = max(st.al_f[LF_V2 + i] / n - ma * ma, 0.0)
            if math.sqrt(vara) * k > co.align_acc_std:
                still = False
        w_obs = np.zeros(3)
        # a slow steady turn passes the spread tests, but its mean rate is no bias (a low-dynamic start: 1.25 °/s of
        # roll taken for bias, the roll 0.5° RMS off for 15 s): when the accelerometer or the magnetometer saw the
        # body turn, the window measures the bias as the gyro's mean less the turn they saw, with that turn's
        # covariance V (+ the mean's own); fused with the bias's prior (P0) that is the bias and its covariance
        moved = still and observed_turn(st, w_obs, V)
        if still:
            if co.noise_from_rest != 0.0 and not moved:  # a turning window's spread is motion, not noise
                measure_rest_noise(st, co, n, t - st.al_t0)
            bias_set = not moved
            # the accelerometer's own |g| (its scale and bias included): the rest test's reference
            st.f_ref = math.sqrt(st.al_f[LF_V] ** 2 + st.al_f[LF_V + 1] ** 2 + st.al_f[LF_V + 2] ** 2) / n
            for i in range(3):
                st.gb[i] = st.al_gyr[i] / n
            if moved:
                _bias_after_turn(st, co, w_obs, V, t - st.al_t0)
            for i in range(3):
                st.w[i] = st.w[i] - st.gb[i]
    P = st.P
    init_covariance(P, co)
    if moved:
        for i in range(3):
            for q in range(3):
                P[3 + i, 3 + q] = V[i, q]  # _bias_after_turn left the posterior covariance here
    if bias_set:
        # the mean over the window leaves an uncertainty of σ_gyro/√n; keep P honest but not over-confident
        for i in range(3, 6):
            P[i, i] = min(co.p0_bias2, max(st.arw2 / max(t - st.al_t0, 1e-3), 1e-10) * 4.0)
    st.aligned = 1.0
    st.mode = MODE_NON_ACC
    return ST_ALIGNED
