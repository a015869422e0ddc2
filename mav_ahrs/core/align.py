"""Initial alignment: the electronic compass (eqs. 2 and 6 + declination) averaged over a window, and the
initial gyro bias when the window was still."""
from __future__ import annotations

import math

import numpy as np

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
    # for the rotation the accelerometer and the magnetometer saw (``observed_rotation``): Σt, Σt², Σt·f of the
    # IMU samples (t from the window's start, s), and Σt, Σt², Σm, Σm², Σt·m of its magnetometer samples
    ("al_st", "f8"), ("al_st2", "f8"), ("al_stf", "f8", 3),
    ("al_mt", "f8"), ("al_mt2", "f8"), ("al_mag", "f8", 3), ("al_mag2", "f8", 3), ("al_mtm", "f8", 3),
]
CHI2_P001 = (0.0, 13.82, 18.47)  # χ² at p = 0.001 for 2 and 4 dof: the window's field vectors turned (``turned``)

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
    st.al_st = 0.0
    st.al_st2 = 0.0
    st.al_mt = 0.0
    st.al_mt2 = 0.0
    for i in range(3):
        st.al_acc[i] = 0.0
        st.al_gyr[i] = 0.0
        st.al_gyr2[i] = 0.0
        st.al_acc2[i] = 0.0
        st.al_stf[i] = 0.0
        st.al_mag[i] = 0.0
        st.al_mag2[i] = 0.0
        st.al_mtm[i] = 0.0


@njit
def turn_rate(n, s_t, s_t2, s_v, s_v2, s_tv, out):
    """The rate (rad/s) at which a vector seen ``n`` times turned in the body frame — a straight line fitted to each
    component over time, ω⊥ = −(v̄ × v̇)/|v̄|² (a fixed vector in a turning body: v̇ = −ω × v) — into ``out``; returns
    the variance of each of its components (rad/s)², from the fit's own residuals, or 0 when it cannot tell."""
    for i in range(3):
        out[i] = 0.0
    if n < 4.0:
        return 0.0
    stt = s_t2 - s_t * s_t / n
    if stt <= 0.0:
        return 0.0
    m = (s_v[0] / n, s_v[1] / n, s_v[2] / n)
    m2 = m[0] * m[0] + m[1] * m[1] + m[2] * m[2]
    if m2 <= 0.0:
        return 0.0
    d = [0.0, 0.0, 0.0]
    res = 0.0
    for i in range(3):
        d[i] = (s_tv[i] - s_t * s_v[i] / n) / stt
        res += max(s_v2[i] - s_v[i] * s_v[i] / n - d[i] * d[i] * stt, 0.0) / (n - 2.0)
    out[0] = -(m[1] * d[2] - m[2] * d[1]) / m2
    out[1] = -(m[2] * d[0] - m[0] * d[2]) / m2
    out[2] = -(m[0] * d[1] - m[1] * d[0]) / m2
    return max(res / 3.0 / stt / m2, 1e-12)


@njit
def vectors_turned(nf, f_t, f_t2, f_s, f_s2, f_tf, nm, m_t, m_t2, m_s, m_s2, m_tm, w_obs, V) -> bool:
    """Did the body turn over a window?  Each of the accelerometer (``nf`` samples: Σt, Σt², Σf, Σf², Σt·f, t from
    the window's start) and the magnetometer (``nm`` samples, the same sums) shows a turn about the axes across it
    (2 dof); its straight-line fit (``turn_rate``, the variance from the fit's own residuals) gives a χ² against no
    turn, the sum tested at p = 0.001 (the kernel's gates' p).  ``w_obs``: the turn rate (rad/s, body axes) the two
    saw, combined by least squares with their variances, and ``V`` its covariance (what neither sees: a huge
    variance about 0).  A force that changes without a turn (an acceleration that begins) is taken for one: the
    rest test then waits (rest.py), which costs it nothing but time."""
    wa = np.zeros(3)
    wm = np.zeros(3)
    va = turn_rate(nf, f_t, f_t2, f_s, f_s2, f_tf, wa)
    vm = turn_rate(nm, m_t, m_t2, m_s, m_s2, m_tm, wm)
    A = np.zeros((3, 3))
    b = np.zeros(3)
    chi2 = 0.0
    k = 0
    for j in range(2):
        v, w = (va, wa) if j == 0 else (vm, wm)
        s_v = f_s if j == 0 else m_s
        if v <= 0.0:
            continue
        k += 1
        un = math.sqrt(s_v[0] * s_v[0] + s_v[1] * s_v[1] + s_v[2] * s_v[2])
        u = (s_v[0] / un, s_v[1] / un, s_v[2] / un)
        for i in range(3):
            b[i] += w[i] / v
            chi2 += w[i] * w[i] / v
            for q in range(3):
                A[i, q] += ((1.0 if i == q else 0.0) - u[i] * u[q]) / v  # the projector across the vector
    for i in range(3):
        w_obs[i] = 0.0
    if k == 0:
        return False
    tr = A[0, 0] + A[1, 1] + A[2, 2]
    for i in range(3):
        A[i, i] += 1e-9 * tr  # what neither vector sees: no turn
    Ai = _inv3(A)
    for i in range(3):
        w_obs[i] = Ai[i, 0] * b[0] + Ai[i, 1] * b[1] + Ai[i, 2] * b[2]
        for q in range(3):
            V[i, q] = Ai[i, q]
    return chi2 > CHI2_P001[k]


@njit
def observed_turn(st, w_obs, V) -> bool:
    """Did the body turn during the alignment window? (``vectors_turned`` on its samples.)"""
    return vectors_turned(st.al_n, st.al_st, st.al_st2, st.al_acc, st.al_acc2, st.al_stf, st.al_nmag, st.al_mt,
                          st.al_mt2, st.al_mag, st.al_mag2, st.al_mtm, w_obs, V)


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
    Ri = _inv3(R)
    M = np.zeros((3, 3))
    for i in range(3):
        for q in range(3):
            M[i, q] = Ri[i, q]
        M[i, i] += 1.0 / co.p0_bias2
    S = _inv3(M)
    for i in range(3):
        st.gb[i] = 0.0
        for q in range(3):
            st.gb[i] += S[i, 0] * Ri[0, q] * z[q] + S[i, 1] * Ri[1, q] * z[q] + S[i, 2] * Ri[2, q] * z[q]
    for i in range(3):
        for q in range(3):
            V[i, q] = 0.5 * (S[i, q] + S[q, i])


@njit
def _inv3(A):
    """The inverse of a symmetric positive definite 3×3 (cofactors; numba's LAPACK would need SciPy)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    out = np.zeros((3, 3))
    out[0, 0] = c00 / det
    out[1, 0] = c01 / det
    out[2, 0] = c02 / det
    out[0, 1] = (A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]) / det
    out[1, 1] = (A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]) / det
    out[2, 1] = (A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]) / det
    out[0, 2] = (A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]) / det
    out[1, 2] = (A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]) / det
    out[2, 2] = (A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]) / det
    return out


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
    tw = t - st.al_t0
    st.al_st += tw
    st.al_st2 += tw * tw
    for i in range(3):
        st.al_acc[i] += f[i]
        st.al_acc2[i] += f[i] * f[i]
        st.al_gyr[i] += w[i]
        st.al_gyr2[i] += w[i] * w[i]
        st.al_stf[i] += tw * f[i]
    if st.mag_pending != 0.0:
        st.t_mag_prev = t  # the first heading epoch after alignment measures its interval from here (ratescale.py)
        st.al_nmag += 1.0
        st.al_mt += tw
        st.al_mt2 += tw * tw
        for i in range(3):
            st.al_mlast[i] = st.mag[i]
            st.al_mag[i] += st.mag[i]
            st.al_mag2[i] += st.mag[i] * st.mag[i]
            st.al_mtm[i] += tw * st.mag[i]
        st.mag_pending = 0.0
    alignment_attitude(st, co)  # provisional attitude, refined as the window fills
    st.w[0] = gx
    st.w[1] = gy
    st.w[2] = gz
    if t - st.al_t0 + 1e-9 < co.align_win or st.al_nmag < 1.0:
        return ST_ALIGNING
    n = st.al_n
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
            ma = st.al_acc[i] / n
            vara = max(st.al_acc2[i] / n - ma * ma, 0.0)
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
            st.f_ref = math.sqrt((st.al_acc[0] / n) ** 2 + (st.al_acc[1] / n) ** 2 + (st.al_acc[2] / n) ** 2)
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
