"""Option ``gnss_accel``: the ring of the running integral ∫ C_b^{nc} f^b dt (m/s, n_c), so that the mean specific
force over any recent interval [τ0, τ1] is a difference of two interpolated entries (``gnss.py``, ``gnss_lag.py``)."""
from __future__ import annotations

from ._jit import njit
from .state import RING_DT_S, RING_N

FINE_MAX_DT_S = 0.05  # the ring is fine enough for the GNSS span test, the latency term of a pair's R and the latency
#   search only up to this IMU step (a 20 Hz IMU): beyond it the rectangle rule's error in ∫ C f dt (0.3 m/s² median on
#   a 4 Hz telemetry log) is larger than what they resolve (chosen after seeing sitl_plane_vtol.tlog)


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
