"""Time update: attitude propagation and P ← Φ P Φᵀ + Q (eqs. 7, 10, 22)."""
from __future__ import annotations

import math

from ._jit import njit
from .kalman import W_C, W_M, W_T
from .quat import hamilton, quat_normalize, quat_to_dcm_into, rotvec_quat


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


@njit
def predict(st, co, gx, gy, gz, dt):
    """Time update over dt (s) with the measured rate (gx, gy, gz) rad/s.

    Attitude: q ← q ⊗ q{ω dt} with the bias- and scale-corrected rate (and, if enabled, the earth rate removed on the
    navigation side: q ← q{−ω_ie dt} ⊗ q).  Covariance: P ← Φ P Φᵀ + Q with Φ = I + F dt (eq. 10),
      Φ[Ψ,Ψ] = I − [ω_in×] dt,  Φ[Ψ,G_b] = −C_b^{nc} dt,  Φ[Ψ,G_s] = −C_b^{nc} diag(G), G = ω̃ dt (eq. 10's G),
    and Q = diag(ARW² dt I₃, RRW² dt I₃, SFS² dt I₃) (eq. 22; C Q_a Cᵀ = Q_a for an isotropic ARW).
    Not in the paper: with ``sensor.gyro_rotation_noise`` k each step's rotation |ω| dt is uncertain by k |ω| dt
    (1σ, every axis): the point-sampling error of logged rates (a 25 Hz log samples a 1 kHz gyro; the rectangle
    rule misses the rate's change within the step), gyro misalignment and g-sensitivity — nothing at rest or in
    vibration, most in a fast manoeuvre at a low rate, where it lets the rows pull the tilt back within seconds.
    Only the first block row/column of P changes, which the code exploits (≈ 150 multiply-adds).
    """
    q, P, gb, gs, W = st.q, st.P, st.gb, st.gs, st.work
    wx = (gx - gb[0]) / (1.0 + gs[0])
    wy = (gy - gb[1]) / (1.0 + gs[1])
    wz = (gz - gb[2]) / (1.0 + gs[2])
    st.w[0] = wx
    st.w[1] = wy
    st.w[2] = wz
    quat_rotate_body(q, wx * dt, wy * dt, wz * dt)
    en, ee, ed = co.wie[0], co.wie[1], co.wie[2]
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
    add_process_noise(st, dt, co)
    if co.rot_noise > 0.0:  # the step's rotation is known only to a fraction (sensor.gyro_rotation_noise)
        s = co.rot_noise * math.sqrt(wx * wx + wy * wy + wz * wz) * dt
        for i in range(3):
            P[i, i] += s * s


@njit
def add_process_noise(st, dt, co):
    """P += Q dt (eq. 22); Q_a from the noise in use (``noise.py``)."""
    P = st.P
    qa = st.arw2 * dt
    qb = co.rrw2 * dt
    qs = co.sfs2 * dt
    for i in range(3):
        P[i, i] += qa
        P[3 + i, 3 + i] += qb
        P[6 + i, 6 + i] += qs
