"""Option ``gnss_accel``: the δf rows of eq. 17 with the vehicle's own acceleration taken out (not in the paper).

The paper's rows assume f^n = (0, 0, −g) (eq. 12), false for a multirotor that tilts to accelerate: its
accelerometer reads ≈ (0, 0, −T/m) at any tilt.  With two GNSS velocities v0 @ τ0 and v1 @ τ1 (τ = arrival time −
latency) the mean acceleration is a = (v1 − v0)/(τ1 − τ0); the mean specific force over the very same interval,
f̄^n = [∫ C_b^{nc} f^b dt]_{τ0}^{τ1} / (τ1 − τ0), comes from a ring of the running integral; f̄^n − a =
(0, 0, −g) + the attitude error.  While aided these rows replace the per-sample rows of ``accel.py``.
"""
from __future__ import annotations

import math

from ._jit import njit
from .kalman import scalar_update2
from .state import RING_DT_S, RING_N

GNSS_MAX_ACC_M_S2 = 60.0  # horizontal acceleration between two GNSS velocities beyond which the pair is not physics
# (6 g; a multirotor manages < 3 g, an aerobatic aircraft 9 g only briefly): a damaged sample, never used


@njit
def reset_gnss_history(st):
    """Forget ∫ C f dt and its ring (after a reset or an IMU gap: the integral no longer spans real time)."""
    for i in range(3):
        st.vcum[i] = 0.0
    st.ring_head = 0.0
    st.ring_count = 0.0
    st.ring_t_last = -math.inf


@njit
def ring_push(st, t):
    """Record (t, ∫ C f dt) in the ring, at most one entry every RING_DT_S (older entries are overwritten)."""
    if st.ring_count > 0.0 and t - st.ring_t_last < RING_DT_S:
        return
    k = int(st.ring_head)
    e = st.ring[k]
    e[0] = t
    e[1] = st.vcum[0]
    e[2] = st.vcum[1]
    e[3] = st.vcum[2]
    st.ring_head = float((k + 1) % RING_N)
    st.ring_count = min(st.ring_count + 1.0, float(RING_N))
    st.ring_t_last = t


@njit
def ring_interp(st, tau):
    """(ok, ∫ C f dt at time tau): linear between ring entries, the newest point being the current integral at
    t_last; ok is False when tau is outside the history held."""
    n = int(st.ring_count)
    if n == 0:
        return False, 0.0, 0.0, 0.0
    t_new = st.t_last
    if tau > t_new:
        return False, 0.0, 0.0, 0.0
    # walk back from the current integral towards older entries
    t_hi = t_new
    v_hi0, v_hi1, v_hi2 = st.vcum[0], st.vcum[1], st.vcum[2]
    head = int(st.ring_head)
    for j in range(n):
        e = st.ring[(head - 1 - j) % RING_N]
        t_lo = e[0]
        if t_lo <= tau:
            w = 0.0 if t_hi <= t_lo else (tau - t_lo) / (t_hi - t_lo)
            return True, e[1] + w * (v_hi0 - e[1]), e[2] + w * (v_hi1 - e[2]), e[3] + w * (v_hi2 - e[3])
        t_hi = t_lo
        v_hi0, v_hi1, v_hi2 = e[1], e[2], e[3]
    return False, 0.0, 0.0, 0.0


@njit
def gnss_rows(st, co, x, fn, fe, fd):
    """Integrate C f over this step, and when a pending GNSS velocity is due, update with the pair (eq. 17's rows
    extended by the Ψ_D terms).  Returns True while aided (a GNSS update younger than ``gnss_timeout_s``)."""
    dt = st.dt_last
    st.vcum[0] += fn * dt
    st.vcum[1] += fe * dt
    st.vcum[2] += fd * dt
    ring_push(st, st.t_last)
    if st.gnss_pend != 0.0 and st.gnss_t <= st.t_last:
        gnss_update(st, co, x)
    return st.t_last - st.gnss_t_used < co.gnss_timeout


@njit
def gnss_update(st, co, x):
    """The residuals z_N = −(f̄_N − a_N), z_E = −(f̄_E − a_E) of the pair [previous, pending].  A pair further apart
    than ``gnss_max_pair_s``, or older than the ring, is not used (the second sample then starts the next pair)."""
    st.gnss_pend = 0.0
    tau1 = st.gnss_t
    if st.gnss_have_prev != 0.0:
        tau0 = st.gnss_t_prev
        span = tau1 - tau0
        if span > 1e-3 and span <= co.gnss_max_dt:
            ok0, a0, a1, a2 = ring_interp(st, tau0)
            if ok0:
                ok1, b0, b1, b2 = ring_interp(st, tau1)
                if ok1:
                    _pair_update(st, co, x, span, b0 - a0, b1 - a1, b2 - a2)
                    st.gnss_t_used = st.t_last
    gnss_shift(st)


@njit
def _pair_update(st, co, x, span, d0, d1, d2):
    P = st.P
    g = co.g
    an = (st.gnss_v[0] - st.gnss_v_prev[0]) / span
    ae = (st.gnss_v[1] - st.gnss_v_prev[1]) / span
    if an * an + ae * ae > GNSS_MAX_ACC_M_S2 * GNSS_MAX_ACC_M_S2:
        st.skip_gnss += 1.0
        return
    fbn = d0 / span
    fbe = d1 / span
    fbd = d2 / span
    zn = -(fbn - an)
    ze = -(fbe - ae)
    r = co.gnss_r
    gate = co.gnss_gate
    if gate > 0.0 and (abs(zn) > gate * math.sqrt(g * g * P[1, 1] + r)
                       or abs(ze) > gate * math.sqrt(g * g * P[0, 0] + r)):
        st.n_gated += 1.0
        return
    # z = −(f^n × Ψ) (from C_b^{nc} = (I − [Ψ×]) C_b^n): h_N = [0, f_D, −f_E], h_E = [−f_D, 0, f_N];
    # with f = (0, 0, −g) these are eq. 20's rows, and a horizontal acceleration makes Ψ_D observable
    scalar_update2(P, x, st.work, 1, fbd, 2, -fbe, zn, r)
    scalar_update2(P, x, st.work, 0, -fbd, 2, fbn, ze, r)
    st.n_gnss_upd += 1.0


@njit
def gnss_shift(st):
    """The pending GNSS sample becomes the first of the next pair."""
    st.gnss_t_prev = st.gnss_t
    for i in range(3):
        st.gnss_v_prev[i] = st.gnss_v[i]
    st.gnss_have_prev = 1.0


@njit
def process_gnss(st, co, t, vn, ve, vd):
    """Queue one GNSS velocity (NED, m/s; ``vd`` may be NaN) that arrived at IMU time ``t`` (s).  It is valid at
    t − latency and used once the IMU clock passes that time.  Returns 1 if accepted, 0 if rejected."""
    if not (math.isfinite(t) and math.isfinite(vn) and math.isfinite(ve)):
        st.skip_gnss += 1.0
        return 0
    tau = t - co.gnss_lag
    if st.gnss_pend != 0.0:
        if tau <= st.gnss_t:
            st.skip_gnss += 1.0
            return 0
        # the previous one was never used (the IMU clock did not pass it): it becomes the pair's first sample
        gnss_shift(st)
    elif st.gnss_have_prev != 0.0 and tau <= st.gnss_t_prev:
        st.skip_gnss += 1.0
        return 0
    st.gnss_t = tau
    st.gnss_v[0] = vn
    st.gnss_v[1] = ve
    st.gnss_v[2] = vd if math.isfinite(vd) else 0.0
    st.gnss_pend = 1.0
    st.n_gnss += 1.0
    return 1
