"""A straight line fitted to a vector's samples over a window, and the body turn it shows (not in the paper).

The alignment (align.py) and the rest test (rest.py) each hold an accumulator per sensor — the accelerometer's
force, the magnetometer's field — of LF_N float64: [n, Σt, Σt², Σv (3), Σv² (3), Σt·v (3)], t in s from the window's
start.  A fixed vector in a body turning at ω moves as v̇ = −ω × v: the line's slope shows the turn about the axes
across the vector, and its residuals how well (``turn_rate``); the two sensors together test the body for a turn
(``vectors_turned``).
"""
from __future__ import annotations

import math

import numpy as np

from ._jit import njit

LF_N = 12
LF_NI, LF_T, LF_T2, LF_V, LF_V2, LF_TV = 0, 1, 2, 3, 6, 9  # offsets: count, Σt, Σt², Σv, Σv², Σt·v
CHI2_P001 = (0.0, 13.82, 18.47)  # χ² at p = 0.001 for 2 and 4 dof: the window's field vectors turned


@njit
def lf_clear(a):
    """Empty the accumulator ``a`` (LF_N float64)."""
    for i in range(LF_N):
        a[i] = 0.0


@njit
def lf_add(a, t, x, y, z):
    """One sample (x, y, z) of the vector at ``t`` (s from the window's start) into the accumulator ``a``."""
    a[LF_NI] += 1.0
    a[LF_T] += t
    a[LF_T2] += t * t
    v = (x, y, z)
    for i in range(3):
        a[LF_V + i] += v[i]
        a[LF_V2 + i] += v[i] * v[i]
        a[LF_TV + i] += t * v[i]


@njit
def turn_rate(a, out):
    """The rate (rad/s) at which the vector of accumulator ``a`` turned in the body frame — a straight line fitted to
    each component over time, ω⊥ = −(v̄ × v̇)/|v̄|² (a fixed vector in a turning body: v̇ = −ω × v) — into ``out``;
    returns the variance of each of its components (rad/s)², from the fit's own residuals, or 0 when it cannot
    tell."""
    for i in range(3):
        out[i] = 0.0
    n = a[LF_NI]
    if n < 4.0:
        return 0.0
    s_t = a[LF_T]
    stt = a[LF_T2] - s_t * s_t / n
    if stt <= 0.0:
        return 0.0
    m = (a[LF_V] / n, a[LF_V + 1] / n, a[LF_V + 2] / n)
    m2 = m[0] * m[0] + m[1] * m[1] + m[2] * m[2]
    if m2 <= 0.0:
        return 0.0
    d = [0.0, 0.0, 0.0]
    res = 0.0
    for i in range(3):
        d[i] = (a[LF_TV + i] - s_t * a[LF_V + i] / n) / stt
        res += max(a[LF_V2 + i] - a[LF_V + i] * a[LF_V + i] / n - d[i] * d[i] * stt, 0.0) / (n - 2.0)
    out[0] = -(m[1] * d[2] - m[2] * d[1]) / m2
    out[1] = -(m[2] * d[0] - m[0] * d[2]) / m2
    out[2] = -(m[0] * d[1] - m[1] * d[0]) / m2
    return max(res / 3.0 / stt / m2, 1e-12)


@njit
def vectors_turned(fa, ma, w_obs, V) -> bool:
    """Did the body turn over a window?  Each of the accelerometer (accumulator ``fa``) and the magnetometer (``ma``)
    shows a turn about the axes across it
    (2 dof); its straight-line fit (``turn_rate``, the variance from the fit's own residuals) gives a χ² against no
    turn, the sum tested at p = 0.001 (the kernel's gates' p).  ``w_obs``: the turn rate (rad/s, body axes) the two
    saw, combined by least squares with their variances, and ``V`` its covariance (what neither sees: a huge
    variance about 0).  A force that changes without a turn (an acceleration that begins) is taken for one: the
    rest test then waits (rest.py), which costs it nothing but time."""
    wa = np.zeros(3)
    wm = np.zeros(3)
    va = turn_rate(fa, wa)
    vm = turn_rate(ma, wm)
    A = np.zeros((3, 3))
    b = np.zeros(3)
    chi2 = 0.0
    k = 0
    for j in range(2):
        v, w = (va, wa) if j == 0 else (vm, wm)
        s_v = fa if j == 0 else ma
        if v <= 0.0:
            continue
        k += 1
        un = math.sqrt(s_v[LF_V] ** 2 + s_v[LF_V + 1] ** 2 + s_v[LF_V + 2] ** 2)
        u = (s_v[LF_V] / un, s_v[LF_V + 1] / un, s_v[LF_V + 2] / un)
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
    Ai = inv3(A)
    for i in range(3):
        w_obs[i] = Ai[i, 0] * b[0] + Ai[i, 1] * b[1] + Ai[i, 2] * b[2]
        for q in range(3):
            V[i, q] = Ai[i, q]
    return chi2 > CHI2_P001[k]


@njit
def inv3(A):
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


