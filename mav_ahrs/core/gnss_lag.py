"""Option ``gnss_latency_search_s``: the GNSS velocity's latency behind the IMU clock, estimated in flight (not in
the paper).

The δf rows of ``gnss.py`` compare a pair's mean acceleration (v1 − v0)/(τ1 − τ0) with the mean specific force over
[τ0, τ1], τ = arrival − latency.  A wrong latency L shifts that window: the residual then holds ≈ δL · da/dt, 1.5
m/s² at the onset of a pull-up with L 0.1 s off, three times the pair's noise.  The latency is not known on a
companion computer: it is the receiver's own (u-blox 0.1-0.2 s), plus the autopilot's GPS driver, plus the MAVLink
path to us; ArduPilot's EKF is told it (GPS_DELAY_MS), we are not.

So every pair that passed its tests is also evaluated at candidate latencies L_k on a grid over the search range:
z_k = a − f̄(τ0 − L_k, τ1 − L_k) (N, E), from the same ring of ∫ C f dt.  J_k is an exponential mean of |z_k|² over
``gnss_latency_window_s`` of pairs.  The tilt error adds the same g Ψ to every z_k, so the argmin of J is where the
window lines up with the receiver's.  The estimate moves to the argmin only when J there is lower than at the
current estimate by more than LAG_MARGIN (a flat J, straight and level flight, says nothing, and then the latency
does not matter either: nothing in the residual depends on it).  Until it moves, the configured
``gnss_latency_s`` is used.
"""
from __future__ import annotations

import math

from ._jit import njit
from .ring import FINE_MAX_DT_S, ring_interp

LAG_N = 17  # candidate latencies on the search range (0.025 s apart on the default 0-0.4 s)
LAG_MARGIN = 0.03  # J at the argmin must be this fraction below J at the current estimate for the estimate to move
LAG_MIN_PAIRS = 50.0  # … and J must hold at least this many pairs (10 s at 5 Hz)

STATE_FIELDS = [
    ("lag_j", "f8", LAG_N),  # J_k: the exponential mean of |z_k|² (m/s²)² at each candidate latency
    ("lag_n", "f8"),  # pairs in J
    ("lag_hat", "f8"),  # the latency in use, s
    ("lag_moves", "f8"),  # times the estimate moved
    ("gnss_t_arr", "f8"), ("gnss_t_arr_prev", "f8"),  # IMU arrival times of the pending and the previous sample, s
    ("lag_pend", "f8"), ("lag_p", "f8", 4),  # a pair waiting to be evaluated: arrival times t0, t1 s, a_N, a_E m/s²
]
# the search range's low and high ends, s (equal: no search, the configured latency), J's window, s
COEF_FIELDS = [("lag_lo", "f8"), ("lag_hi", "f8"), ("lag_tau", "f8")]


@njit
def lag_candidate(co, k):
    """The k-th candidate latency, s."""
    return co.lag_lo + (co.lag_hi - co.lag_lo) * k / (LAG_N - 1)


@njit
def lag_std(st, co):
    """σ of the latency error, s: ``gnss_latency_std_s`` once J holds LAG_MIN_PAIRS pairs; until then nothing is
    known beyond the search range, and it is the RMS distance of a latency uniform on the range from the one in
    use, if larger (0.115 s for 0.2 s on 0-0.4 s).  Search off, below a 20 Hz IMU, or ``gnss_latency_std_s`` 0 (no
    latency term): ``gnss_latency_std_s``.  (Whether J is flat, straight and level flight, was tried as a second
    condition: at rest J's candidates differ by more than the 3 % margin from the accelerometer's noise alone, so
    it told nothing.)"""
    lo = co.lag_lo
    hi = co.lag_hi
    if not hi > lo or st.dt_nom > FINE_MAX_DT_S or st.lag_n >= LAG_MIN_PAIRS or co.gnss_lag_std == 0.0:
        return co.gnss_lag_std
    a = max(hi - st.lag_hat, 0.0)
    b = max(st.lag_hat - lo, 0.0)
    return max(co.gnss_lag_std, math.sqrt((a * a * a + b * b * b) / (3.0 * (hi - lo))))


@njit
def lag_queue(st, co):
    """The pair [previous, pending] passed its tests: hold it (its arrival times and acceleration) until the IMU
    clock has passed every candidate window, the newest ending at the pending arrival − the range's low end.
    Returns what ``lag_due`` returns for the pair held before, if this evaluated it."""
    if not co.lag_hi > co.lag_lo or st.dt_nom > FINE_MAX_DT_S:  # no search below a 20 Hz IMU (ring.py: a 4 Hz
        # telemetry log's estimate ran to the range's end)
        return 0.0
    t0 = st.gnss_t_arr_prev
    t1 = st.gnss_t_arr
    span = t1 - t0
    if not span > 1e-3:
        return 0.0
    moved = 0.0
    if st.lag_pend != 0.0:
        moved = lag_due(st, co)  # the one held before, if it can be evaluated now (else it is dropped)
    p = st.lag_p
    p[0] = t0
    p[1] = t1
    p[2] = (st.gnss_v[0] - st.gnss_v_prev[0]) / span
    p[3] = (st.gnss_v[1] - st.gnss_v_prev[1]) / span
    st.lag_pend = 1.0
    return moved


@njit
def lag_due(st, co):
    """Add the pair held to J once the IMU clock has passed its newest window, and move the estimate when J says
    so (module docstring).  Returns the move (new − old latency, s; 0 when it stayed): the caller re-times the GNSS
    samples it holds (``gnss.retime``)."""
    p = st.lag_p
    t0, t1, an, ae = p[0], p[1], p[2], p[3]
    if st.t_last < t1 - co.lag_lo:
        return 0.0
    st.lag_pend = 0.0
    span = t1 - t0
    if not (ring_interp(st, t0 - co.lag_hi)[0] and ring_interp(st, t1 - co.lag_lo)[0]):
        return 0.0  # a window older than the ring (after an IMU gap or a reset): the pair says nothing
    a = max(min(span / co.lag_tau, 1.0), 1.0 / (st.lag_n + 1.0))  # a running mean at first, then exponential
    for k in range(LAG_N):
        L = lag_candidate(co, k)
        _, a0, a1, _ = ring_interp(st, t0 - L)
        _, b0, b1, _ = ring_interp(st, t1 - L)
        zn = an - (b0 - a0) / span
        ze = ae - (b1 - a1) / span
        st.lag_j[k] += a * (zn * zn + ze * ze - st.lag_j[k])
    st.lag_n += 1.0
    if st.lag_n < LAG_MIN_PAIRS:
        return 0.0
    best = 0
    for k in range(1, LAG_N):
        if st.lag_j[k] < st.lag_j[best]:
            best = k
    # J at the estimate in use, interpolated between its grid neighbours
    u = (st.lag_hat - co.lag_lo) / (co.lag_hi - co.lag_lo) * (LAG_N - 1)
    u = min(max(u, 0.0), LAG_N - 1.0)
    i = min(int(math.floor(u)), LAG_N - 2)
    w = u - i
    j_now = (1.0 - w) * st.lag_j[i] + w * st.lag_j[i + 1]
    if st.lag_j[best] < (1.0 - LAG_MARGIN) * j_now:
        old = st.lag_hat
        st.lag_hat = lag_candidate(co, best)
        st.lag_moves += 1.0
        return st.lag_hat - old
    return 0.0
