"""Sequential scalar Kalman updates (filterpy's names: P, x, h, r, S, K), Joseph form."""
from __future__ import annotations

import math

from ._jit import njit

# rows of the work space W (FilterState.work, N_WORK x 9): the hot path allocates nothing
W_T = 0  # rows 0..2: T of the prediction
W_M = 3  # rows 3..5: first block row of Φ P
W_C = 6  # rows 6..8, cols 0..2: C_b^{nc}
W_B = 9  # P hᵀ of a scalar update
W_K = 10  # Kalman gain
W_U = 11  # (I − K h) P hᵀ
W_X = 12  # error state X of the epoch
W_H = 13  # a dense row h (``scalar_update_h``)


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


@njit  # not inlined at numba's IR level (inline="always"): the same speed, and the first compile 8 % shorter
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
def att_form(P, a0, a1, a2, b0, b1, b2):
    """a P_ΨΨ bᵀ for two rows a, b over the attitude errors (h P hᵀ when a = b): an S, or a cross term of one."""
    return (a0 * (P[0, 0] * b0 + P[0, 1] * b1 + P[0, 2] * b2) + a1 * (P[1, 0] * b0 + P[1, 1] * b1 + P[1, 2] * b2)
            + a2 * (P[2, 0] * b0 + P[2, 1] * b1 + P[2, 2] * b2))


@njit
def scalar_update_att(P, x, W, h0, h1, h2, z, r, consider_tilt):
    """``scalar_update`` with a row over the attitude errors, h = (h0, h1, h2, 0, …) (the heading row levelled
    with the filter's tilt, eq. 18 linearised in full).  With ``consider_tilt`` Ψ_N and Ψ_E are consider states
    (Schmidt): their gain is zeroed, so the row corrects yaw (and the states correlated with it) but never the
    tilt, while S and the cross-covariances still carry the tilt's share of the residual.  The Joseph form
    P ← P − K bᵀ − b Kᵀ + S K Kᵀ (b = P hᵀ) holds for any gain, so P stays the covariance of what was done."""
    h = W[W_H]
    h[0], h[1], h[2] = h0, h1, h2
    return scalar_update_h(P, x, W, 3, z, r, consider_tilt)


@njit
def scalar_update_h(P, x, W, n_h, z, r, consider_tilt=False):
    """``scalar_update`` with a dense row h = W[W_H] over the first ``n_h`` states (the rest 0): the heading row
    (``scalar_update_att``), a delayed GNSS pair's rows, which see the gyro bias errors through the delay
    (core/gnss.py).  ``consider_tilt``: Ψ_N and Ψ_E get no gain (``scalar_update_att``)."""
    n = 9
    h = W[W_H]
    b = W[W_B]
    K = W[W_K]
    u = W[W_U]
    for i in range(n):
        v = 0.0
        for j in range(n_h):
            v += P[i, j] * h[j]
        b[i] = v
    hb = 0.0
    hx = 0.0
    for j in range(n_h):
        hb += h[j] * b[j]
        hx += h[j] * x[j]
    S = hb + r
    inv = 1.0 / S
    for i in range(n):
        K[i] = b[i] * inv
    if consider_tilt:
        K[0] = 0.0
        K[1] = 0.0
    innov = z - hx
    for i in range(n):
        x[i] += K[i] * innov
    for i in range(n):
        u[i] = b[i] - K[i] * hb
    joseph(P, b, K, u, r)
    return innov / math.sqrt(S)
