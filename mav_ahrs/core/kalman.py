"""Sequential scalar Kalman updates (filterpy's names: P, x, h, r, S, K): P − K S Kᵀ for the optimal gain, the
Joseph form for a consider state's."""
from __future__ import annotations

import math

from ._jit import njit

# rows of the work space W (FilterState.work, N_WORK x 9): the hot path allocates nothing
W_T = 0  # rows 0..2: T of the prediction
W_M = 3  # rows 3..5: first block row of Φ P
W_C = 6  # rows 6..8, cols 0..2: C_b^{nc}
W_B = 9  # P hᵀ of a scalar update
W_K = 10  # Kalman gain
# row 11: free
W_X = 12  # error state X of the epoch
W_H = 13  # a dense row h (``scalar_update_h``)


@njit
def scalar_update(P, x, W, j, c, z, r):
    """Sequential scalar update with the row h = c·e_j (every row of eq. 20 has a single non-zero).

    S = h P hᵀ + r, K = P hᵀ / S, x ← x + K (z − h x), P ← P − K S Kᵀ = P − b bᵀ / S (b = P hᵀ).  For the optimal
    gain that is the Joseph form P ← (I − K h) P (I − K h)ᵀ + K r Kᵀ exactly, at a third of its cost; computed on
    one triangle and mirrored, P stays exactly symmetric, and ``covariance.condition``'s floors and periodic
    Cholesky test keep it positive definite (as EKF2's and EKF3's covariance updates do).  Returns the innovation
    normalised by √S.  The one non-zero keeps this hot path short; ``scalar_update2`` takes two.
    """
    n = 9
    b = W[W_B]
    K = W[W_K]
    for i in range(n):
        b[i] = c * P[i, j]
    S = c * b[j] + r
    inv = 1.0 / S
    innov = z - c * x[j]
    gain(x, b, K, inv, innov)
    optimal_downdate(P, b, K)
    return innov / math.sqrt(S)


@njit
def gain(x, b, K, inv, innov):
    """K = b / S (``inv`` = 1/S; W[W_K] holds it afterwards for the callers' consider terms), x ← x + K ν."""
    for i in range(9):
        k = b[i] * inv
        K[i] = k
        x[i] += k * innov


@njit
def optimal_downdate(P, b, K):
    """P ← P − K bᵀ (= P − b bᵀ / S): the covariance after a scalar update with the optimal gain, symmetric."""
    for i in range(9):
        ki = K[i]
        for l in range(i, 9):
            v = P[i, l] - ki * b[l]
            P[i, l] = v
            P[l, i] = v


@njit  # not inlined at numba's IR level (inline="always"): the same speed, and the first compile 8 % shorter
def joseph(P, b, K, S):
    """P ← P − K bᵀ − b Kᵀ + S K Kᵀ (b = P hᵀ, S = h P hᵀ + r): the Joseph form (I − K h) P (I − K h)ᵀ + K r Kᵀ
    for any gain K (a consider state's zeroed one), written P − K wᵀ − w Kᵀ with w = b − S K / 2; symmetric."""
    w = b  # overwritten in place: b is not needed after this
    hs = 0.5 * S
    for i in range(9):
        w[i] = b[i] - hs * K[i]
    for i in range(9):
        ki, wi = K[i], w[i]
        for l in range(i, 9):
            v = P[i, l] - ki * w[l] - wi * K[l]
            P[i, l] = v
            P[l, i] = v


@njit
def scalar_update2(P, x, W, j1, c1, j2, c2, z, r):
    """``scalar_update`` with the row h = c1·e_j1 + c2·e_j2 (the GNSS-compensated δf rows)."""
    n = 9
    b = W[W_B]
    K = W[W_K]
    for i in range(n):
        b[i] = c1 * P[i, j1] + c2 * P[i, j2]
    S = c1 * b[j1] + c2 * b[j2] + r
    inv = 1.0 / S
    innov = z - (c1 * x[j1] + c2 * x[j2])
    gain(x, b, K, inv, innov)
    optimal_downdate(P, b, K)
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
    innov = z - hx
    if not consider_tilt:
        gain(x, b, K, inv, innov)
        optimal_downdate(P, b, K)
        return innov / math.sqrt(S)
    for i in range(n):
        K[i] = b[i] * inv
    K[0] = 0.0
    K[1] = 0.0
    for i in range(n):
        x[i] += K[i] * innov
    joseph(P, b, K, S)
    return innov / math.sqrt(S)
