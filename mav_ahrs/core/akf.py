"""The adaptive Kalman filter of Li & Wang (2013), §3: the compiled hot path.

Pure computation, no I/O.  Everything here works on flat float64 arrays (layout in ``layout.py``) so that numba
compiles it; without numba the same functions run as plain Python.  Names follow the textbook (filterpy): Φ (Phi),
Q, H, R, P, K, x, z.

Error state X = [Ψ_N Ψ_E Ψ_D, G_bx G_by G_bz, G_sx G_sy G_sz] (eq. 9):
  Ψ  rotation vector from the true n frame to the computed n_c frame, rad (C_b^{nc} = (I − [Ψ×]) C_b^n, eq. 16);
  G_b residual gyro bias, rad/s (body);  G_s residual gyro scale-factor error (body, dimensionless).
The gyro model is ω̃ = (1 + s) ω + b, corrected as ω = (ω̃ − Ĝ_b) / (1 + Ĝ_s); the residual rate error
ε ≈ G_b + diag(ω) G_s gives Ψ̇ = Ψ × ω_in − C_b^{nc} ε (eq. 7 with eq. 10's blocks; sign derived in
``paper-notes``: Ψ̇ = −C_b^{nc} ε).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit, njit_inline
from .compass import accel_tilt, tilt_compensated_heading
from .layout import (
    C_ALPHA_MODE, C_MAG_DIP_THR, C_MAG_NEW_FIELD, C_MAG_NORM_THR, C_MAG_REJECT, C_REST_ACC, C_REST_BIAS,
    C_REST_GYR, C_REST_R, C_REST_TIME, S_MAG_DIST, S_MAG_DIST_T0, S_MAG_REF_DIP, S_MAG_REF_NORM, S_N_MAG_REJ,
    S_N_REST_UPD, S_REST, S_REST_T0, C_ACC_LP, S_ALP, S_ALP_SET, S_DT_LAST,
    C_GNSS, C_GNSS_GATE, C_GNSS_LAG, C_GNSS_MAX_DT, C_GNSS_R, C_GNSS_TIMEOUT, RING_DT_S, RING_N,
    S_GNSS_HAVE_PREV, S_GNSS_PEND, S_GNSS_T, S_GNSS_T_PREV, S_GNSS_T_USED, S_GNSS_V, S_GNSS_V_PREV,
    S_N_GNSS, S_N_GNSS_UPD, S_RING, S_RING_COUNT, S_RING_HEAD, S_RING_T_LAST, S_SKIP_GNSS, S_TMP0, S_TMP1, S_VCUM,
    C_ACC_GATE, C_ACC_RANGE, C_ALIGN_ACC_STD, C_ALIGN_BIAS, C_ALIGN_GYR_STD, C_ALIGN_WIN, C_ALPHA0, C_ARW2,
    C_DECL, C_G, C_GYR_RANGE, C_HEAD_GATE, C_HEAD_MIN_HORIZ, C_HEAD_TILT, C_K, C_MAG_MAX, C_MAG_MIN, C_MAX_DT, C_P0_BIAS2,
    C_P0_HEAD2, C_P0_SCALE2, C_P0_TILT2, C_RRW2, C_SA2, C_SFS2, C_SPSI2, C_STRATEGY, C_THACC, C_THL, C_WIE,
    I_ALPHA, I_GB, I_MODE, I_PDIAG, I_STATUS, MODE_ALIGN, MODE_HIGH_ACC, MODE_LOW_ACC,
    MODE_NON_ACC, N_STATE, S_AL_ACC, S_AL_ACC2, S_AL_GYR, S_AL_GYR2, S_AL_MAG, S_AL_N, S_AL_NMAG, S_AL_T0,
    S_ALIGNED, S_ALPHA, S_IMU_GAPS, S_HAVE_T, S_HEAD_RES, S_MAG, S_MAG_PENDING, S_MODE, S_N_GATED, S_N_HEAD_UPD,
    S_N_IMU, S_N_MAG, S_R, S_SKIP_MAG, S_SKIP_NONFINITE, S_SKIP_SATURATED, S_SKIP_TIME, S_T_LAST, S_W,
    ST_ALIGNED, ST_ALIGNING, ST_GAP, ST_OK, ST_SKIP_NONFINITE, ST_SKIP_SATURATED, ST_SKIP_TIME,
    STRAT_LIWANG2013, STRAT_MUNGUIA2011, STRAT_WANG2004,
)
from .quat import euler_to_quat_into, hamilton, quat_normalize, quat_to_dcm_into, rotvec_quat


# ------------------------------------------------------------------------------------------- allocation-free helpers
# The hot path allocates nothing: small temporaries live in the work array W (N_WORK x 9), see new_state_arrays.
W_T = 0  # rows 0..2: T of the prediction
W_M = 3  # rows 3..5: first block row of Φ P
W_C = 6  # rows 6..8, cols 0..2: C_b^{nc}
W_B = 9  # P hᵀ of a scalar update
W_K = 10  # Kalman gain
W_U = 11  # (I − K h) P hᵀ
W_X = 12  # error state X of the epoch
N_WORK = 13


@njit
def quat_rotate_body(q, vx, vy, vz):
    """q ← q ⊗ q{v} (rotation vector v in the body frame, rad), normalised."""
    bw, bx, by, bz = rotvec_quat(vx, vy, vz)
    q[0], q[1], q[2], q[3] = hamilton(q[0], q[1], q[2], q[3], bw, bx, by, bz)
    quat_normalize(q)


@njit
def quat_rotate_nav(q, vx, vy, vz):
    """q ← q{v} ⊗ q (rotation vector v in the navigation frame, rad), normalised."""
    aw, ax, ay, az = rotvec_quat(vx, vy, vz)
    q[0], q[1], q[2], q[3] = hamilton(aw, ax, ay, az, q[0], q[1], q[2], q[3])
    quat_normalize(q)


# --------------------------------------------------------------------------------------------------- state set-up


@njit
def reset_state(q, P, gb, gs, s, coef):
    """Back to 'not aligned': identity attitude, zero bias/scale, initial P, cleared accumulators (not counters)."""
    q[0], q[1], q[2], q[3] = 1.0, 0.0, 0.0, 0.0
    for i in range(3):
        gb[i] = 0.0
        gs[i] = 0.0
    init_covariance(P, coef)
    s[S_ALIGNED] = 0.0
    s[S_HAVE_T] = 0.0
    s[S_MODE] = MODE_ALIGN
    s[S_ALPHA] = 0.0
    s[S_MAG_PENDING] = 0.0
    for i in range(S_AL_N, S_AL_ACC2 + 3):
        s[i] = 0.0
    s[S_REST_T0] = math.nan
    s[S_REST] = 0.0
    s[S_MAG_REF_NORM] = 0.0
    s[S_MAG_DIST] = 0.0
    s[S_ALP_SET] = 0.0
    reset_gnss_history(s)
    s[S_GNSS_PEND] = 0.0
    s[S_GNSS_HAVE_PREV] = 0.0
    s[S_GNSS_T_USED] = -math.inf


@njit
def reset_gnss_history(s):
    """Forget ∫ C f dt and its ring (after a reset or an IMU gap: the integral no longer spans real time)."""
    for i in range(3):
        s[S_VCUM + i] = 0.0
    s[S_RING_HEAD] = 0.0
    s[S_RING_COUNT] = 0.0
    s[S_RING_T_LAST] = -math.inf


@njit
def init_covariance(P, coef):
    """P0 = diag(tilt², tilt², heading², bias² ×3, scale² ×3)."""
    for i in range(9):
        for j in range(9):
            P[i, j] = 0.0
    P[0, 0] = coef[C_P0_TILT2]
    P[1, 1] = coef[C_P0_TILT2]
    P[2, 2] = coef[C_P0_HEAD2]
    for i in range(3, 6):
        P[i, i] = coef[C_P0_BIAS2]
    for i in range(6, 9):
        P[i, i] = coef[C_P0_SCALE2]


# ---------------------------------------------------------------------------------------------------- prediction


@njit
def predict(q, P, gb, gs, s, W, gx, gy, gz, dt, coef):
    """Time update over dt (s) with the measured rate (gx, gy, gz) rad/s.

    Attitude: q ← q ⊗ q{ω dt} with the bias- and scale-corrected rate (and, if enabled, the earth rate removed on the
    navigation side: q ← q{−ω_ie dt} ⊗ q).  Covariance: P ← Φ P Φᵀ + Q with Φ = I + F dt (eq. 10),
      Φ[Ψ,Ψ] = I − [ω_in×] dt,  Φ[Ψ,G_b] = −C_b^{nc} dt,  Φ[Ψ,G_s] = −C_b^{nc} diag(G), G = ω̃ dt (eq. 10's G),
    and Q = diag(ARW² dt I₃, RRW² dt I₃, SFS² dt I₃) (eq. 22; C Q_a Cᵀ = Q_a for an isotropic ARW).
    Only the first block row/column of P changes, which the code exploits (≈ 150 multiply-adds).
    """
    wx = (gx - gb[0]) / (1.0 + gs[0])
    wy = (gy - gb[1]) / (1.0 + gs[1])
    wz = (gz - gb[2]) / (1.0 + gs[2])
    s[S_W] = wx
    s[S_W + 1] = wy
    s[S_W + 2] = wz
    quat_rotate_body(q, wx * dt, wy * dt, wz * dt)
    en, ee, ed = coef[C_WIE], coef[C_WIE + 1], coef[C_WIE + 2]
    earth = en != 0.0 or ee != 0.0 or ed != 0.0
    if earth:
        quat_rotate_nav(q, -en * dt, -ee * dt, -ed * dt)

    C = W[W_C:W_C + 3, 0:3]
    quat_to_dcm_into(q, C)
    d0, d1, d2 = gx * dt, gy * dt, gz * dt  # eq. 10's G: the measured angular increment
    # Φ00 = I − [ω_ie×] dt  (f_ij: off-diagonal terms, zero without earth rate)
    f01, f02, f10, f12, f20, f21 = ed * dt, -ee * dt, -ed * dt, en * dt, ee * dt, -en * dt
    # T = dt P[3:6, :] + diag(G) P[6:9, :]   (so that A P1 + B P2 = −C T)
    T = W[W_T:W_T + 3]
    for c in range(9):
        T[0, c] = dt * P[3, c] + d0 * P[6, c]
        T[1, c] = dt * P[4, c] + d1 * P[7, c]
        T[2, c] = dt * P[5, c] + d2 * P[8, c]
    # M = first block row of Φ P = Φ00 P[0:3, :] − C T
    M = W[W_M:W_M + 3]
    for i in range(3):
        ci0, ci1, ci2 = C[i, 0], C[i, 1], C[i, 2]
        for c in range(9):
            M[i, c] = P[i, c] - ci0 * T[0, c] - ci1 * T[1, c] - ci2 * T[2, c]
    if earth:
        for c in range(9):
            p0, p1, p2 = P[0, c], P[1, c], P[2, c]
            M[0, c] += f01 * p1 + f02 * p2
            M[1, c] += f10 * p0 + f12 * p2
            M[2, c] += f20 * p0 + f21 * p1
    # P'[0:3, 3:9] = M[:, 3:9];  P'[0:3, 0:3] = M[:, 0:3] Φ00ᵀ − V Cᵀ with V = dt M[:,3:6] + M[:,6:9] diag(G)
    for i in range(3):
        v0 = dt * M[i, 3] + d0 * M[i, 6]
        v1 = dt * M[i, 4] + d1 * M[i, 7]
        v2 = dt * M[i, 5] + d2 * M[i, 8]
        m0, m1, m2 = M[i, 0], M[i, 1], M[i, 2]
        for j in range(3):
            a = M[i, j]  # (M Φ00ᵀ)[i, j] = M[i, j] + Σ_{l≠j} M[i, l] f_jl
            if earth:
                if j == 0:
                    a += m1 * f01 + m2 * f02
                elif j == 1:
                    a += m0 * f10 + m2 * f12
                else:
                    a += m0 * f20 + m1 * f21
            P[i, j] = a - v0 * C[j, 0] - v1 * C[j, 1] - v2 * C[j, 2]
        for c in range(3, 9):
            P[i, c] = M[i, c]
            P[c, i] = M[i, c]
    for i in range(3):  # exact symmetry of the attitude block
        for j in range(i + 1, 3):
            m = 0.5 * (P[i, j] + P[j, i])
            P[i, j] = m
            P[j, i] = m
    add_process_noise(P, dt, coef)


@njit
def add_process_noise(P, dt, coef):
    """P += Q dt (eq. 22)."""
    qa = coef[C_ARW2] * dt
    qb = coef[C_RRW2] * dt
    qs = coef[C_SFS2] * dt
    for i in range(3):
        P[i, i] += qa
        P[3 + i, 3 + i] += qb
        P[6 + i, 6 + i] += qs


# ------------------------------------------------------------------------------------------------ measurement update


@njit
def scalar_update(P, x, W, j, c, z, r):
    """Sequential scalar update with the row h = c·e_j (every row of eq. 20 has a single non-zero).

    S = h P hᵀ + r, K = P hᵀ / S, x ← x + K (z − h x), and the Joseph form
    P ← (I − K h) P (I − K h)ᵀ + K r Kᵀ, which keeps P symmetric positive definite.  Returns the innovation
    normalised by √S.  The one non-zero keeps this hot path short; ``scalar_update2`` takes two.
    """
    n = 9
    b = W[W_B]
    K = W[W_K]
    u = W[W_U]
    for i in range(n):
        b[i] = c * P[i, j]
    S = c * b[j] + r
    inv = 1.0 / S
    for i in range(n):
        K[i] = b[i] * inv
    innov = z - c * x[j]
    for i in range(n):
        x[i] += K[i] * innov
    # U = P − K bᵀ (= (I − K h) P);  P' = U − (U hᵀ) Kᵀ + r K Kᵀ with U hᵀ = c U[:, j]
    bj = b[j]
    for i in range(n):
        u[i] = c * (P[i, j] - K[i] * bj)
    joseph(P, b, K, u, r)
    return innov / math.sqrt(S)


@njit_inline
def joseph(P, b, K, u, r):
    """P ← P − K bᵀ − u Kᵀ + r K Kᵀ (the Joseph form with b = P hᵀ, u = (I − K h) P hᵀ), kept symmetric."""
    for i in range(9):
        ki, ui = K[i], u[i]
        rki = r * ki
        for l in range(i, 9):
            v = P[i, l] - ki * b[l] - ui * K[l] + rki * K[l]
            P[i, l] = v
            P[l, i] = v


@njit
def scalar_update2(P, x, W, j1, c1, j2, c2, z, r):
    """``scalar_update`` with the row h = c1·e_j1 + c2·e_j2 (the GNSS-compensated δf rows)."""
    n = 9
    b = W[W_B]
    K = W[W_K]
    u = W[W_U]
    for i in range(n):
        b[i] = c1 * P[i, j1] + c2 * P[i, j2]
    S = c1 * b[j1] + c2 * b[j2] + r
    inv = 1.0 / S
    for i in range(n):
        K[i] = b[i] * inv
    innov = z - (c1 * x[j1] + c2 * x[j2])
    for i in range(n):
        x[i] += K[i] * innov
    # U = P − K bᵀ (= (I − K h) P);  P' = U − (U hᵀ) Kᵀ + r K Kᵀ with U hᵀ = c1 U[:, j1] + c2 U[:, j2]
    b1 = b[j1]
    b2 = b[j2]
    for i in range(n):
        u[i] = c1 * (P[i, j1] - K[i] * b1) + c2 * (P[i, j2] - K[i] * b2)
    joseph(P, b, K, u, r)
    return innov / math.sqrt(S)


@njit
def adaptive_r(alpha, rn0, re0, rpsi0, coef, out):
    """R diagonal (δf_N, δf_E, δψ) and mode for the dynamic scalar α (§3.3.2).  Returns the mode.

    liwang2013 (AKF_III): α ≤ √(σx²+σy²+σz²): R of eqs. 23–24; ≤ Th_acc: eq. 26 (+kα², +kα², +k(α/g)²);
      above: eq. 27, R = Th_L I (gain ≈ 0, stand-alone SINS).
    wang2004 (AKF_I): the accelerometer rows switched off above Th_acc (R = Th_L), else eqs. 23–24; the heading row
      keeps the static compass variance whatever the dynamics ("heading not considered").
    munguia2011 (AKF_II): additive kα² on the accelerometer rows only, no cut-off; heading row static.
    fixed: eqs. 23–24 always.
    """
    strat = int(coef[C_STRATEGY])
    k = coef[C_K]
    th = coef[C_THACC]
    thl = coef[C_THL]
    g = coef[C_G]
    out[0], out[1], out[2] = rn0, re0, rpsi0
    mode = MODE_NON_ACC
    if strat == STRAT_LIWANG2013:
        if alpha > th:
            mode = MODE_HIGH_ACC
            out[0], out[1], out[2] = thl, thl, thl  # eq. 27
        elif alpha > coef[C_ALPHA0]:
            mode = MODE_LOW_ACC
            a2 = k * alpha * alpha  # eq. 26
            out[0] = rn0 + a2
            out[1] = re0 + a2
            out[2] = rpsi0 + k * (alpha / g) * (alpha / g)
    elif strat == STRAT_WANG2004:
        if alpha > th:
            mode = MODE_HIGH_ACC
            out[0], out[1] = thl, thl
    elif strat == STRAT_MUNGUIA2011:
        if alpha > coef[C_ALPHA0]:
            mode = MODE_LOW_ACC
            a2 = k * alpha * alpha
            out[0] = rn0 + a2
            out[1] = re0 + a2
    return mode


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
def measurement_update(q, P, gb, gs, s, W, ax, ay, az, use_mag, coef):
    """Measurement update with Z = [δf_N, δf_E, δψ] (eqs. 13–20) and closed-loop correction.

    z_N, z_E = −(C_b^{nc} f^b)_{N,E}, since f^n = (0, 0, −g) at rest (eq. 12 with the sign of paper-notes);
    H rows [0 −g 0 | 0], [g 0 0 | 0], [0 0 −1 | 0] (eq. 20).  δψ = ψ̂ − ψ_c (eq. 18) with ψ̂ from C_b^{nc} and ψ_c the
    tilt-compensated compass heading plus declination, wrapped to (−π, π]; used only when a new magnetometer sample
    has arrived (``use_mag``).  After the update Ψ corrects the attitude on the navigation side
    (C_b^n = (I + [Ψ×]) C_b^{nc}, i.e. q ← q{Ψ} ⊗ q), G_b and G_s the gyro, and X resets to zero.
    """
    g = coef[C_G]
    C = W[W_C:W_C + 3, 0:3]
    quat_to_dcm_into(q, C)
    fn = C[0, 0] * ax + C[0, 1] * ay + C[0, 2] * az
    fe = C[1, 0] * ax + C[1, 1] * ay + C[1, 2] * az
    fd = C[2, 0] * ax + C[2, 1] * ay + C[2, 2] * az
    fnorm = math.sqrt(ax * ax + ay * ay + az * az)
    if coef[C_ALPHA_MODE] != 0.0:
        # option: the specific-force residual |C_b^{nc} f^b − (0, 0, −g)|, which also sees horizontal accelerations
        alpha = math.sqrt(fn * fn + fe * fe + (fd + g) * (fd + g))
    else:
        alpha = abs(fnorm - g)  # eq. 25 read as | |f^b| − g |
    # eq. 24: σ_fN², σ_fE² = diag(C Σ_b Cᵀ)[N, E]
    sa0, sa1, sa2 = coef[C_SA2], coef[C_SA2 + 1], coef[C_SA2 + 2]
    rn0 = C[0, 0] * C[0, 0] * sa0 + C[0, 1] * C[0, 1] * sa1 + C[0, 2] * C[0, 2] * sa2
    re0 = C[1, 0] * C[1, 0] * sa0 + C[1, 1] * C[1, 1] * sa1 + C[1, 2] * C[1, 2] * sa2
    R = s[S_R:S_R + 3]  # the R diagonal of this epoch, kept for diagnostics
    mode = adaptive_r(alpha, rn0, re0, coef[C_SPSI2], coef, R)
    s[S_ALPHA] = alpha
    s[S_MODE] = mode

    x = W[W_X]
    for i in range(9):
        x[i] = 0.0
    if coef[C_REST_BIAS] != 0.0:
        rest_update(P, gs, s, W, x, abs(fnorm - g), coef)
    aided = False
    if coef[C_GNSS] != 0.0:
        # option gnss_accel: integrate C f, and when a GNSS velocity pair spans history we hold, use it
        dt = s[S_DT_LAST]
        s[S_VCUM] += fn * dt
        s[S_VCUM + 1] += fe * dt
        s[S_VCUM + 2] += fd * dt
        ring_push(s, s[S_T_LAST])
        if s[S_GNSS_PEND] != 0.0 and s[S_GNSS_T] <= s[S_T_LAST]:
            gnss_update(P, x, W, s, coef)
        aided = s[S_T_LAST] - s[S_GNSS_T_USED] < coef[C_GNSS_TIMEOUT]
    acc_gate = coef[C_ACC_GATE]
    # δf_N = −g Ψ_E  → h = −g e_1 ;  δf_E = g Ψ_N → h = g e_0   (eq. 17)
    zn = -fn
    ze = -fe
    tau = coef[C_ACC_LP]
    if tau > 0.0:
        # option: low-pass C_b^{nc} f^b in the navigation frame (zero-mean linear accelerations average out, as in
        # VQF); the δf rows then measure the low-passed residual
        if s[S_ALP_SET] == 0.0:
            s[S_ALP], s[S_ALP + 1], s[S_ALP + 2] = fn, fe, fd
            s[S_ALP_SET] = 1.0
        else:
            dt = s[S_DT_LAST]
            a = dt / (tau + dt)
            s[S_ALP] += a * (fn - s[S_ALP])
            s[S_ALP + 1] += a * (fe - s[S_ALP + 1])
            s[S_ALP + 2] += a * (fd - s[S_ALP + 2])
        zn = -s[S_ALP]
        ze = -s[S_ALP + 1]
    gated = acc_gate > 0.0 and (abs(zn) > acc_gate * math.sqrt(g * g * P[1, 1] + R[0])
                                or abs(ze) > acc_gate * math.sqrt(g * g * P[0, 0] + R[1]))
    if aided:
        pass  # GNSS-aided: the δf rows come from gnss_update at the GNSS rate, not from f = −g at every sample
    elif gated:
        s[S_N_GATED] += 1.0
    else:
        scalar_update(P, x, W, 1, -g, zn, R[0])
        scalar_update(P, x, W, 0, g, ze, R[1])

    if use_mag:
        mx, my, mz = s[S_MAG], s[S_MAG + 1], s[S_MAG + 2]
        if coef[C_HEAD_TILT] != 0.0:
            # option: level the field with the filter's own tilt (C_b^{nc}) instead of the accelerometer's
            pitch = math.asin(max(-1.0, min(1.0, -C[2, 0])))
            roll = math.atan2(C[2, 1], C[2, 2])
        else:
            pitch, roll = accel_tilt(ax, ay, az)  # eq. 2
        # horizontal part of the field after levelling: too small (near a magnetic pole, or pitch ±90° with the
        # field along the body's x axis) makes eq. 6 meaningless
        cp, sp = math.cos(pitch), math.sin(pitch)
        cr, sr = math.cos(roll), math.sin(roll)
        hx = cp * mx + sr * sp * my + cr * sp * mz
        hy = cr * my - sr * mz
        hnorm = math.sqrt(mx * mx + my * my + mz * mz)
        use_heading = math.sqrt(hx * hx + hy * hy) > coef[C_HEAD_MIN_HORIZ] * hnorm
        if use_heading and coef[C_MAG_REJECT] != 0.0:
            use_heading = not magnetic_disturbance(C, s, mx, my, mz, hnorm, coef)
        if use_heading:
            psi_c = tilt_compensated_heading(pitch, roll, mx, my, mz) + coef[C_DECL]  # eqs. 3–6
            psi_hat = math.atan2(C[1, 0], C[0, 0])
            dpsi = wrap_angle(psi_hat - psi_c)  # eq. 18
            s[S_HEAD_RES] = dpsi
            gate = coef[C_HEAD_GATE]
            if gate > 0.0 and abs(dpsi) > gate * math.sqrt(P[2, 2] + R[2]):
                s[S_N_GATED] += 1.0
            else:
                scalar_update(P, x, W, 2, -1.0, dpsi, R[2])
                s[S_N_HEAD_UPD] += 1.0
        s[S_MAG_PENDING] = 0.0

    # closed loop: q ← q{Ψ} ⊗ q, Ĝ_b += X_b, Ĝ_s += X_s, X = 0
    quat_rotate_nav(q, x[0], x[1], x[2])
    if tau > 0.0:  # the low-passed vector lives in n_c: rotate it with the correction, (I + [Ψ×]) v
        v0, v1, v2 = s[S_ALP], s[S_ALP + 1], s[S_ALP + 2]
        s[S_ALP] = v0 + x[1] * v2 - x[2] * v1
        s[S_ALP + 1] = v1 + x[2] * v0 - x[0] * v2
        s[S_ALP + 2] = v2 + x[0] * v1 - x[1] * v0
    for i in range(3):
        gb[i] += x[3 + i]
        gs[i] += x[6 + i]


@njit
def ring_push(s, t):
    """Record (t, ∫ C f dt) in the ring, at most one entry every RING_DT_S (older entries are overwritten)."""
    if s[S_RING_COUNT] > 0.0 and t - s[S_RING_T_LAST] < RING_DT_S:
        return
    k = int(s[S_RING_HEAD])
    base = S_RING + 4 * k
    s[base] = t
    s[base + 1] = s[S_VCUM]
    s[base + 2] = s[S_VCUM + 1]
    s[base + 3] = s[S_VCUM + 2]
    s[S_RING_HEAD] = float((k + 1) % RING_N)
    s[S_RING_COUNT] = min(s[S_RING_COUNT] + 1.0, float(RING_N))
    s[S_RING_T_LAST] = t


@njit
def ring_interp(s, tau, out):
    """∫ C f dt at time tau (linear between ring entries; the newest point is the current integral at S_T_LAST)
    into s[out:out+3].  False if tau is outside the history held."""
    n = int(s[S_RING_COUNT])
    if n == 0:
        return False
    t_new = s[S_T_LAST]
    if tau > t_new:
        return False
    # walk back from the current integral towards older entries
    t_hi = t_new
    v_hi0, v_hi1, v_hi2 = s[S_VCUM], s[S_VCUM + 1], s[S_VCUM + 2]
    head = int(s[S_RING_HEAD])
    for j in range(n):
        base = S_RING + 4 * ((head - 1 - j) % RING_N)
        t_lo = s[base]
        if t_lo <= tau:
            w = 0.0 if t_hi <= t_lo else (tau - t_lo) / (t_hi - t_lo)
            s[out] = s[base + 1] + w * (v_hi0 - s[base + 1])
            s[out + 1] = s[base + 2] + w * (v_hi1 - s[base + 2])
            s[out + 2] = s[base + 3] + w * (v_hi2 - s[base + 3])
            return True
        t_hi = t_lo
        v_hi0, v_hi1, v_hi2 = s[base + 1], s[base + 2], s[base + 3]
    return False


@njit
def gnss_update(P, x, W, s, coef):
    """Option gnss_accel: the δf rows of eq. 17 with the vehicle's own acceleration taken out.

    The paper's rows assume f^n = (0, 0, −g) (eq. 12), false for a multirotor that tilts to accelerate: its
    accelerometer reads ≈ (0, 0, −T/m) at any tilt.  With two GNSS velocities v0 @ τ0 and v1 @ τ1 the mean
    acceleration is a = (v1 − v0)/(τ1 − τ0), and the mean specific force over the same interval is
    f̄^n = [∫ C_b^{nc} f^b dt]_{τ0}^{τ1} / (τ1 − τ0) (from the ring), so f̄^n − a = (0, 0, −g) + (attitude error) and
    the residuals are z_N = −(f̄_N − a_N), z_E = −(f̄_E − a_E), with eq. 20's rows extended by the Ψ_D terms below.
    A pair further apart than ``gnss_max_pair_s``, or older than the ring, is not used (the second sample then
    starts the next pair).
    """
    s[S_GNSS_PEND] = 0.0
    tau1 = s[S_GNSS_T]
    if s[S_GNSS_HAVE_PREV] != 0.0:
        tau0 = s[S_GNSS_T_PREV]
        span = tau1 - tau0
        if span > 1e-3 and span <= coef[C_GNSS_MAX_DT] and ring_interp(s, tau0, S_TMP0) \
                and ring_interp(s, tau1, S_TMP1):
            g = coef[C_G]
            an = (s[S_GNSS_V] - s[S_GNSS_V_PREV]) / span
            ae = (s[S_GNSS_V + 1] - s[S_GNSS_V_PREV + 1]) / span
            fbn = (s[S_TMP1] - s[S_TMP0]) / span
            fbe = (s[S_TMP1 + 1] - s[S_TMP0 + 1]) / span
            fbd = (s[S_TMP1 + 2] - s[S_TMP0 + 2]) / span
            zn = -(fbn - an)
            ze = -(fbe - ae)
            r = coef[C_GNSS_R]
            gate = coef[C_GNSS_GATE]
            if gate > 0.0 and (abs(zn) > gate * math.sqrt(g * g * P[1, 1] + r)
                               or abs(ze) > gate * math.sqrt(g * g * P[0, 0] + r)):
                s[S_N_GATED] += 1.0
            else:
                # z = −(f^n × Ψ) (from C_b^{nc} = (I − [Ψ×]) C_b^n): h_N = [0, f_D, −f_E], h_E = [−f_D, 0, f_N];
                # with f = (0, 0, −g) these are eq. 20's rows, and a horizontal acceleration makes Ψ_D observable
                scalar_update2(P, x, W, 1, fbd, 2, -fbe, zn, r)
                scalar_update2(P, x, W, 0, -fbd, 2, fbn, ze, r)
                s[S_N_GNSS_UPD] += 1.0
            s[S_GNSS_T_USED] = s[S_T_LAST]
    gnss_shift(s)


@njit
def gnss_shift(s):
    """The pending GNSS sample becomes the first of the next pair."""
    s[S_GNSS_T_PREV] = s[S_GNSS_T]
    for i in range(3):
        s[S_GNSS_V_PREV + i] = s[S_GNSS_V + i]
    s[S_GNSS_HAVE_PREV] = 1.0


@njit
def rest_update(P, gs, s, W, x, dyn, coef):
    """Option: zero-rate updates of the gyro bias at rest (the paper's future work).  Rest = |ω − Ĝ_b| and
    | |f| − g | below their thresholds for ``rest_time``; then z = ω̃ − Ĝ_b = X_b + noise, H = [0 I 0]."""
    t = s[S_T_LAST]
    wx, wy, wz = s[S_W], s[S_W + 1], s[S_W + 2]
    still = math.sqrt(wx * wx + wy * wy + wz * wz) < coef[C_REST_GYR] and dyn < coef[C_REST_ACC]
    if not still:
        s[S_REST_T0] = math.nan
        s[S_REST] = 0.0
        return
    if math.isnan(s[S_REST_T0]):
        s[S_REST_T0] = t
    if t - s[S_REST_T0] < coef[C_REST_TIME]:
        return
    s[S_REST] = 1.0
    r = coef[C_REST_R]
    for i in range(3):
        scalar_update(P, x, W, 3 + i, 1.0, s[S_W + i] * (1.0 + gs[i]), r)
    s[S_N_REST_UPD] += 1.0


@njit
def magnetic_disturbance(C, s, mx, my, mz, hnorm, coef):
    """Option: is the field disturbed?  Its norm and its dip (from the filter's attitude) against a reference taken
    from the first samples; a steady new field is accepted after ``mag_new_field_s`` (a magnet moved, a new room)."""
    hd = C[2, 0] * mx + C[2, 1] * my + C[2, 2] * mz
    dip = math.asin(max(-1.0, min(1.0, hd / hnorm)))
    t = s[S_T_LAST]
    if s[S_MAG_REF_NORM] <= 0.0:
        s[S_MAG_REF_NORM] = hnorm
        s[S_MAG_REF_DIP] = dip
        return False
    ref = s[S_MAG_REF_NORM]
    disturbed = (abs(hnorm - ref) > coef[C_MAG_NORM_THR] * ref
                 or abs(dip - s[S_MAG_REF_DIP]) > coef[C_MAG_DIP_THR])
    if disturbed:
        if s[S_MAG_DIST] == 0.0:
            s[S_MAG_DIST] = 1.0
            s[S_MAG_DIST_T0] = t
        elif t - s[S_MAG_DIST_T0] > coef[C_MAG_NEW_FIELD]:
            s[S_MAG_REF_NORM] = hnorm  # accept the new field
            s[S_MAG_REF_DIP] = dip
            s[S_MAG_DIST] = 0.0
            return False
        s[S_N_MAG_REJ] += 1.0
        return True
    s[S_MAG_DIST] = 0.0
    # follow slow changes of an undisturbed field
    s[S_MAG_REF_NORM] += 0.001 * (hnorm - ref)
    s[S_MAG_REF_DIP] += 0.001 * (dip - s[S_MAG_REF_DIP])
    return False


# ------------------------------------------------------------------------------------------------------ alignment


@njit
def alignment_attitude(q, s, coef):
    """Attitude of the electronic compass from the window's mean f^b and H^b (eqs. 2 and 6 + declination)."""
    n = s[S_AL_N]
    ax, ay, az = s[S_AL_ACC] / n, s[S_AL_ACC + 1] / n, s[S_AL_ACC + 2] / n
    pitch, roll = accel_tilt(ax, ay, az)
    yaw = 0.0
    if s[S_AL_NMAG] > 0:
        nm = s[S_AL_NMAG]
        yaw = tilt_compensated_heading(pitch, roll, s[S_AL_MAG] / nm, s[S_AL_MAG + 1] / nm,
                                       s[S_AL_MAG + 2] / nm) + coef[C_DECL]
    euler_to_quat_into(roll, pitch, yaw, q)


@njit
def align_step(q, P, gb, gs, s, t, gx, gy, gz, ax, ay, az, coef):
    """Accumulate one sample of the initial alignment; finish when the window is full and a compass sample exists."""
    if s[S_AL_N] == 0.0:
        s[S_AL_T0] = t
    s[S_AL_N] += 1.0
    s[S_AL_ACC] += ax
    s[S_AL_ACC + 1] += ay
    s[S_AL_ACC + 2] += az
    s[S_AL_ACC2] += ax * ax
    s[S_AL_ACC2 + 1] += ay * ay
    s[S_AL_ACC2 + 2] += az * az
    s[S_AL_GYR] += gx
    s[S_AL_GYR + 1] += gy
    s[S_AL_GYR + 2] += gz
    s[S_AL_GYR2] += gx * gx
    s[S_AL_GYR2 + 1] += gy * gy
    s[S_AL_GYR2 + 2] += gz * gz
    if s[S_MAG_PENDING] != 0.0:
        s[S_AL_MAG] += s[S_MAG]
        s[S_AL_MAG + 1] += s[S_MAG + 1]
        s[S_AL_MAG + 2] += s[S_MAG + 2]
        s[S_AL_NMAG] += 1.0
        s[S_MAG_PENDING] = 0.0
    alignment_attitude(q, s, coef)  # provisional attitude, refined as the window fills
    s[S_W] = gx
    s[S_W + 1] = gy
    s[S_W + 2] = gz
    if t - s[S_AL_T0] + 1e-9 < coef[C_ALIGN_WIN] or s[S_AL_NMAG] < 1.0:
        return ST_ALIGNING
    n = s[S_AL_N]
    bias_set = False
    if coef[C_ALIGN_BIAS] != 0.0 and n >= 2.0:
        still = True
        for i in range(3):
            m = s[S_AL_GYR + i] / n
            var = max(s[S_AL_GYR2 + i] / n - m * m, 0.0)
            if math.sqrt(var) > coef[C_ALIGN_GYR_STD]:
                still = False
            ma = s[S_AL_ACC + i] / n
            vara = max(s[S_AL_ACC2 + i] / n - ma * ma, 0.0)
            if math.sqrt(vara) > coef[C_ALIGN_ACC_STD]:
                still = False
        if still:
            bias_set = True
            for i in range(3):
                gb[i] = s[S_AL_GYR + i] / n
                s[S_W + i] = s[S_W + i] - gb[i]
    init_covariance(P, coef)
    if bias_set:
        # the mean over the window leaves an uncertainty of σ_gyro/√n; keep P honest but not over-confident
        for i in range(3, 6):
            P[i, i] = min(coef[C_P0_BIAS2], max(coef[C_ARW2] / max(t - s[S_AL_T0], 1e-3), 1e-10) * 4.0)
    s[S_ALIGNED] = 1.0
    s[S_MODE] = MODE_NON_ACC
    return ST_ALIGNED


# --------------------------------------------------------------------------------------------- per-sample entry


@njit
def process_gnss(s, t, vn, ve, vd, coef):
    """Queue one GNSS velocity (NED, m/s; ``vd`` may be NaN) that arrived at IMU time ``t`` (s).  It is valid at
    t − latency and used once the IMU clock passes that time.  Returns 1 if accepted, 0 if rejected."""
    if not (math.isfinite(t) and math.isfinite(vn) and math.isfinite(ve)):
        s[S_SKIP_GNSS] += 1.0
        return 0
    tau = t - coef[C_GNSS_LAG]
    if s[S_GNSS_PEND] != 0.0:
        if tau <= s[S_GNSS_T]:
            s[S_SKIP_GNSS] += 1.0
            return 0
        # the previous one was never used (the IMU clock did not pass it): it becomes the pair's first sample
        gnss_shift(s)
    elif s[S_GNSS_HAVE_PREV] != 0.0 and tau <= s[S_GNSS_T_PREV]:
        s[S_SKIP_GNSS] += 1.0
        return 0
    s[S_GNSS_T] = tau
    s[S_GNSS_V] = vn
    s[S_GNSS_V + 1] = ve
    s[S_GNSS_V + 2] = vd if math.isfinite(vd) else 0.0
    s[S_GNSS_PEND] = 1.0
    s[S_N_GNSS] += 1.0
    return 1


@njit
def process_mag(s, mx, my, mz, coef):
    """Queue one magnetometer sample (gauss, body) for the next IMU epoch.  Returns 1 if accepted, 0 if rejected."""
    if not (math.isfinite(mx) and math.isfinite(my) and math.isfinite(mz)):
        s[S_SKIP_MAG] += 1.0
        return 0
    n = math.sqrt(mx * mx + my * my + mz * mz)
    if n < coef[C_MAG_MIN] or n > coef[C_MAG_MAX]:
        s[S_SKIP_MAG] += 1.0
        return 0
    s[S_MAG] = mx
    s[S_MAG + 1] = my
    s[S_MAG + 2] = mz
    s[S_MAG_PENDING] = 1.0
    s[S_N_MAG] += 1.0
    return 1


@njit
def process_imu(q, P, gb, gs, s, W, t, gx, gy, gz, ax, ay, az, coef):
    """One IMU sample (time s, rate rad/s, specific force m/s², body FRD).  Returns a status code (layout.ST_*).

    Bad samples (non-finite, saturated, time not increasing) are counted and never reach the state.
    """
    if not (math.isfinite(t) and math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz)
            and math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
        s[S_SKIP_NONFINITE] += 1.0
        return ST_SKIP_NONFINITE
    gr = coef[C_GYR_RANGE]
    ar = coef[C_ACC_RANGE]
    if abs(gx) >= gr or abs(gy) >= gr or abs(gz) >= gr or abs(ax) >= ar or abs(ay) >= ar or abs(az) >= ar:
        s[S_SKIP_SATURATED] += 1.0
        return ST_SKIP_SATURATED
    if ax == 0.0 and ay == 0.0 and az == 0.0:
        s[S_SKIP_SATURATED] += 1.0  # a dead accelerometer: no specific force at all
        return ST_SKIP_SATURATED
    if s[S_HAVE_T] != 0.0 and t <= s[S_T_LAST]:
        s[S_SKIP_TIME] += 1.0
        return ST_SKIP_TIME
    s[S_N_IMU] += 1.0
    s[S_HAVE_T] = 1.0
    t_prev = s[S_T_LAST]
    s[S_T_LAST] = t
    if s[S_ALIGNED] == 0.0:
        return align_step(q, P, gb, gs, s, t, gx, gy, gz, ax, ay, az, coef)
    dt = t - t_prev
    s[S_DT_LAST] = min(dt, coef[C_MAX_DT])
    if dt > coef[C_MAX_DT]:
        # too long to integrate one rate over: hold the attitude, grow the covariance, count the gap
        s[S_IMU_GAPS] += 1.0
        reset_gnss_history(s)
        add_process_noise(P, dt, coef)
        measurement_update(q, P, gb, gs, s, W, ax, ay, az, s[S_MAG_PENDING] != 0.0, coef)
        return ST_GAP
    predict(q, P, gb, gs, s, W, gx, gy, gz, dt, coef)
    measurement_update(q, P, gb, gs, s, W, ax, ay, az, s[S_MAG_PENDING] != 0.0, coef)
    return ST_OK


@njit
def run_batch(t, gyr, acc, mag, has_mag, gnss, has_gnss, q, P, gb, gs, s, W, coef, out_q, out_info):
    """Offline loop over N IMU samples: ``has_mag[i]`` says a magnetometer sample ``mag[i]`` arrived before IMU
    sample i, ``has_gnss[i]`` likewise a GNSS velocity ``gnss[i]`` = (arrival time s, v_N, v_E, v_D m/s).  Fills
    ``out_q`` (N, 4) and ``out_info`` (N, N_INFO) (layout.I_*); the state arrays are advanced, so a batch can
    continue a live run and vice versa."""
    n = t.shape[0]
    for i in range(n):
        if has_mag[i]:
            process_mag(s, mag[i, 0], mag[i, 1], mag[i, 2], coef)
        if has_gnss[i]:
            process_gnss(s, gnss[i, 0], gnss[i, 1], gnss[i, 2], gnss[i, 3], coef)
        st = process_imu(q, P, gb, gs, s, W, t[i], gyr[i, 0], gyr[i, 1], gyr[i, 2], acc[i, 0], acc[i, 1], acc[i, 2],
                         coef)
        out_q[i, 0] = q[0]
        out_q[i, 1] = q[1]
        out_q[i, 2] = q[2]
        out_q[i, 3] = q[3]
        out_info[i, I_STATUS] = st
        out_info[i, I_MODE] = s[S_MODE]
        out_info[i, I_ALPHA] = s[S_ALPHA]
        for k in range(3):
            out_info[i, I_GB + k] = gb[k]
        for k in range(9):
            out_info[i, I_PDIAG + k] = P[k, k]


def new_state_arrays():
    """Fresh (q, P, gb, gs, s, W) arrays: attitude, covariance, gyro bias, gyro scale, scalar state, work space."""
    return (np.array([1.0, 0.0, 0.0, 0.0]), np.zeros((9, 9)), np.zeros(3), np.zeros(3), np.zeros(N_STATE),
            np.zeros((N_WORK, 9)))
