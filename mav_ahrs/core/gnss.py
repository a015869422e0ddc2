"""Option ``gnss_accel``: the δf rows of eq. 17 with the vehicle's own acceleration taken out (not in the paper).

The paper's rows assume f^n = (0, 0, −g) (eq. 12), false for a multirotor that tilts to accelerate: its
accelerometer reads ≈ (0, 0, −T/m) at any tilt.  With two GNSS velocities v0 @ τ0 and v1 @ τ1 (τ = arrival time −
latency) the mean acceleration is a = (v1 − v0)/(τ1 − τ0); the mean specific force over the very same interval,
f̄^n = [∫ C_b^{nc} f^b dt]_{τ0}^{τ1} / (τ1 − τ0), comes from a ring of the running integral; f̄^n − a =
(0, 0, −g) + the attitude error.  While aided these rows replace the per-sample rows of ``accel.py``.

GNSS that can fail (a glitching receiver, spoofing, multipath):
* **Per pair**: the two rows are tested together on d² = νᵀ S⁻¹ ν with the full 2×2 S = H P Hᵀ + R
  (``gnss_gate_sigma``, χ²₂), and a pair whose mean acceleration is beyond GNSS_MAX_ACC_M_S2 is not physics.  A
  rejected pair does not advance the pair's first sample: one bad velocity is then skipped, the next pair spans
  the good sample before it and the one after; when that pair is rejected too, the pair moves on.
* **Over time**: the pairs' d² per degree of freedom, windowed (``gnss_nis_window_s``), must stay near its
  expectation 1.  Beyond ``gnss_nis_max`` GNSS is distrusted (a ramp too slow for any one pair's gate, a
  receiver that drifts): its rows stop, the accelerometer rows with their adaptive R take over, and the pairs are
  still tested; once the window is back below half the limit for ``gnss_resume_s`` GNSS is used again.
* **Over a longer span** (``gnss_span_s``): a velocity error that grows slowly (a ramp, SITL's SIM_GPS_GLITCH
  drifting) passes every pair's gate, and the tilt absorbs it: one pair's acceleration is as noisy as two
  velocities 0.2 s apart.  But velocity noise does not add up: the mean acceleration over 1 s is ten times
  cleaner than one pair's.  So each pair is also tested over the span back to the newest velocity at least ``gnss_span_s``
  older that passed its own pair's tests, on its own S (P's tilt, two velocities' noise ``gnss_vel_std_m_s``, the
  integration error and a latency error times the change of acceleration).  Beyond
  ``gnss_span_gate_sigma`` the pair is not used (gnss_span_rejected), and once rejecting the test goes on
  rejecting until d² is back within half the gate in σ (hysteresis, while its noise model holds: learnt scale ≤ 1):
  a ramp whose first second pulled the tilt a little then passes just under the gate for seconds (d² 7-9 of 9 on
  the aircraft), and used, those pairs pulled it by 2°.  A receiver cannot keep an acceleration
  error for long — its velocity would run away —, so after ``gnss_span_max_s`` of disagreement GNSS is right:
  the tilt variance grows by what the span's residual says and the pairs are used again.  The S is scaled by
  the test's own recent d² (real pairs are noisier than the model), and there is no span test below a 20 Hz IMU.
  Meanwhile the tilt coasts on the gyro (no δf rows: the accelerometer rows are wrong on a vehicle that
  accelerates), and the reported tilt σ covers the tilt error that would explain the residual
  (consider.tilt_disagreement; P unchanged).
* **At rest the accelerometer rows come back** beside the pairs (``akf.measurement_update``): with rest detected
  (``rest.py``) and the GNSS horizontal velocities (the newest and the next pair's first) zero within 3σ of their
  noise (``gnss_still``) the force is gravity, and one second of 100 Hz rows holds several times the tilt information of five pairs (a pair's
  acceleration is two velocities' noise over 0.2 s).  The velocity test keeps a gentle constant acceleration, which
  passes the rest test (no rotation, |f| ≈ g), off them.
* **A doubt waits for its confirmation** (``gnss_confirm_s``, with the span test): a ramp's first second passes the
  span test — the span back from its start holds little of it — but beyond half its gate (SPAN_DOUBT); used at
  once, those pairs pull the tilt by a degree, after which the residual later spans see is smaller by what was
  absorbed.  So, when a doubt begins (the last clean pass less than ``gnss_confirm_s`` ago) and the test's noise
  model holds (its learnt scale ≤ 1: on a flight whose pairs are noisier than the model a doubt tells nothing),
  the pair waits: it is used once the span tests of the next ``gnss_confirm_s`` passed, or as soon as one passes
  clean, and dropped if one rejects (gnss_unconfirmed).  A doubt that lasts longer is no ramp's start: its pairs
  are used as they come.  A pair used late saw the error then: its residual is moved by the Ψ corrections made
  since (z − H ΔΨ, ``psi_cum``), and its row also sees the gyro bias error through the delay (Ψ_then = Ψ_now +
  M X_b, M = ∫ C dt since, ``cint``; a dense row, kalman.scalar_update_h).  The tilt coasts on the gyro while
  pairs wait.  A fixed delay for every pair was tried: it costs a clean flight what the gyro's random walk does in
  the delay (docs/robustness.md).
* **The latency**: a pair's R holds a latency error of ``gnss_latency_std_s`` times da/dt (from the pair before),
  and the latency itself is estimated in flight (``gnss_lag.py``, ``gnss_latency_search_s``); until the search
  holds its 50 pairs the error is the search range's spread instead (``gnss_lag.lag_std``).
* **The receiver's own word**: a sample whose reported speed accuracy (GPS_RAW_INT vel_acc, dataflash GPA SAcc,
  ULog s_variance_m_s, DroneCAN Fix2's velocity covariance) is worse than ``gnss_max_speed_acc_m_s`` is not used
  (ArduPilot's GPS speed-accuracy check, 1 m/s).
All of it is counted: gnss_rejected (pairs), gnss_distrusted (episodes).
"""
from __future__ import annotations

import math

from ._jit import njit
from .consider import tilt_disagreement
from .kalman import W_C, W_H, att_form, scalar_update2, scalar_update_h
from .gnss_lag import lag_due, lag_queue, lag_std
from .ring import FINE_MAX_DT_S, ring_interp, ring_push
from .state import RING_N

GQ_N = 64  # pairs waiting for their confirmation (``gnss_confirm_s``: 1 s at up to 50 Hz GNSS)
GQ_W = 20  # … each τ1 s, z_N, z_E m/s², f̄_N, f̄_E, f̄_D m/s², R_N, R_E (m/s²)², Σ Ψ corrections then (3, rad),
#   ∫ C dt then (9, s)
GL_N = 64  # GNSS velocities that passed their pair's tests, held as the span test's references (12 s at 5 Hz)

# option gnss_accel (FilterState fields this module owns; core/state.py collects them): ∫ C_b^{nc} f^b dt (m/s,
# in n_c), its ring, the pending and previous GNSS velocity; trust in GNSS (windowed d² of the pairs, rejected
# since), counters
STATE_FIELDS = [
    ("vcum", "f8", 3), ("ring_head", "f8"), ("ring_count", "f8"), ("ring_t_last", "f8"), ("ring", "f8", (RING_N, 4)),
    ("n_gnss", "f8"), ("skip_gnss", "f8"), ("n_gnss_upd", "f8"), ("gnss_pend", "f8"), ("gnss_t", "f8"),
    ("gnss_v", "f8", 3), ("gnss_have_prev", "f8"), ("gnss_t_prev", "f8"), ("gnss_v_prev", "f8", 3),
    ("gnss_t_used", "f8"),  # IMU time of the last GNSS-compensated update, s
    ("gnss_nis", "f8"), ("gnss_bad", "f8"), ("gnss_bad_t0", "f8"), ("n_gnss_rej", "f8"), ("n_gnss_distrust", "f8"),
    ("gnss_streak", "f8"),  # pairs rejected in a row
    ("gnss_sacc", "f8"),  # the receiver's speed accuracy of the pending sample, m/s
    ("gl", "f8", (GL_N, 5)), ("gl_head", "f8"), ("gl_count", "f8"),  # the span test's references (τ s, v_N, v_E
    #   m/s, the acceleration of the pair that ended there a_N, a_E m/s²)
    ("gnss_span_t0", "f8"),  # IMU time the span test started rejecting (NaN: it is not), s
    ("gnss_span_nis", "f8"),  # the span test's recent d² per degree of freedom (its noise scale, ≥ 1)
    ("n_gnss_span", "f8"),  # pairs the span test rejected
    ("gq", "f8", (GQ_N, GQ_W)), ("gq_head", "f8"), ("gq_count", "f8"),  # pairs waiting for their confirmation (below)
    ("gnss_t_queued", "f8"),  # IMU time a pair last joined that queue, s
    ("psi_cum", "f8", 3),  # Σ of the Ψ corrections applied so far (rad, n): a waiting pair's residual is moved by
    #   what was corrected after it was measured
    ("gnss_t_clean", "f8"),  # τ of the last pair the span test passed without doubt, s
    ("cint", "f8", 9),  # ∫ C_b^{nc} dt (s, row-major): a waiting pair sees the gyro bias error through the delay
    ("n_gnss_unconf", "f8"),  # pairs dropped unconfirmed (a span test failed while they waited)
    ("gnss_a_prev", "f8", 2), ("gnss_t_a", "f8"),  # the previous pair's acceleration (a_N, a_E m/s²) and its end τ, s
]
# coefficients (Coefficients fields this module owns): 0/1, latency s, R (m/s²)², timeout s, longest pair s; the
# d² window s, its ceiling per dof, the time to resume s, the largest usable speed accuracy m/s
COEF_FIELDS = [("gnss", "f8"), ("gnss_lag", "f8"), ("gnss_r", "f8"), ("gnss_timeout", "f8"), ("gnss_max_dt", "f8"),
               ("gnss_nis_tau", "f8"), ("gnss_nis_max", "f8"), ("gnss_resume_s", "f8"), ("gnss_sacc_max", "f8"),
               ("gnss_span", "f8"), ("gnss_span_gate", "f8"), ("gnss_vel_var", "f8"), ("gnss_span_max", "f8"),
               ("gnss_lag_std", "f8"), ("gnss_confirm", "f8")]  # the span test: s (0 = off), σ, (m/s)², s, s;
#   how long a doubt's pairs wait for their confirmation, s (0: never)

SPAN_DOUBT_D2 = 0.25  # a span d² beyond this fraction of its gate (half the gate in σ) is a doubt; a rejection
#   lasts until d² is back below it (hysteresis)
SPAN_NIS_TAU_S = 30.0  # the span test learns how noisy real pairs are over this time constant, s
SPAN_NIS_START = 1.0  # … starting from the model (it only ever widens the gate)
SPAN_REJECT, SPAN_PASS, SPAN_DOUBT = 0, 1, 2  # the span test's verdicts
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
    st.gl_head = 0.0
    st.gl_count = 0.0
    st.gnss_span_t0 = math.nan
    st.gnss_span_nis = SPAN_NIS_START
    st.gq_head = 0.0
    st.gq_count = 0.0
    st.gnss_t_a = -math.inf


@njit
def gnss_rows(st, co, x, fn, fe, fd):
    """Integrate C f over this step, and when a pending GNSS velocity is due, update with the pair (eq. 17's rows
    extended by the Ψ_D terms).  Returns True while aided (a GNSS update younger than ``gnss_timeout_s``)."""
    dt = st.dt_last
    if co.gnss_confirm > 0.0:  # ∫ C dt: only a waiting pair reads it
        C = st.work[W_C:W_C + 3, 0:3]
        for i in range(3):
            for j in range(3):
                st.cint[3 * i + j] += C[i, j] * dt
    st.vcum[0] += fn * dt
    st.vcum[1] += fe * dt
    st.vcum[2] += fd * dt
    ring_push(st, st.t_last)
    if st.lag_pend != 0.0:
        retime(st, lag_due(st, co))
    if st.gnss_pend != 0.0 and st.gnss_t <= st.t_last:
        gnss_update(st, co, x)
    return gnss_aiding(st, co)


@njit
def gnss_still(st, co):
    """Do the GNSS velocities say the vehicle stands still: the newest one that arrived (``gnss_v``, used or not yet)
    and the first of the next pair (``gnss_v_prev``, which a rejected pair keeps) both with a horizontal speed
    within 3σ of one velocity's noise (``gnss_vel_std_m_s``)?"""
    if st.gnss_have_prev == 0.0:
        return False
    lim = 3.0 * math.sqrt(co.gnss_vel_var)
    return math.hypot(st.gnss_v[0], st.gnss_v[1]) < lim and math.hypot(st.gnss_v_prev[0], st.gnss_v_prev[1]) < lim


@njit
def gnss_aiding(st, co):
    """``gnss_rows``' verdict for the state as it is: do the GNSS rows stand in for the accelerometer rows?  (A GNSS
    update or a queued pair younger than ``gnss_timeout_s``, GNSS not distrusted; or the span test deciding.)"""
    if math.isfinite(st.gnss_span_t0) and st.t_last - st.gnss_span_t0 <= co.gnss_span_max:
        return True  # the span test suspects GNSS: coast on the gyro (no δf rows at all) until it decides — the
        # accelerometer rows assume f = −g, wrong on any vehicle that is accelerating
    return st.gnss_bad == 0.0 and st.t_last - max(st.gnss_t_used, st.gnss_t_queued) < co.gnss_timeout


@njit
def gnss_update(st, co, x):
    """The residuals z_N = −(f̄_N − a_N), z_E = −(f̄_E − a_E) of the pair [previous, pending].  A pair further apart
    than ``gnss_max_pair_s``, or older than the ring, is not used (the second sample then starts the next pair)."""
    st.gnss_pend = 0.0
    tau1 = st.gnss_t
    if co.gnss_sacc_max > 0.0 and st.gnss_sacc > co.gnss_sacc_max:
        st.t_gnss_rej = st.t_last
        st.n_gnss_rej += 1.0  # the receiver says its velocity is poor: not used, and not a pair's first sample
        return
    if st.gnss_have_prev != 0.0:
        tau0 = st.gnss_t_prev
        span = tau1 - tau0
        if span > 1e-3 and span <= co.gnss_max_dt:
            ok0, a0, a1, a2 = ring_interp(st, tau0)
            if ok0:
                ok1, b0, b1, b2 = ring_interp(st, tau1)
                if ok1:
                    if _pair_update(st, co, x, span, b0 - a0, b1 - a1, b2 - a2):
                        st.gnss_streak = 0.0
                    else:
                        st.gnss_streak += 1.0
                        if st.gnss_streak == 1.0:
                            return  # a rejected pair: keep its first sample for the next one (once: a second
                            # rejection in a row says the first sample, or the situation, was the problem)
    gnss_shift(st)


@njit
def _pair_update(st, co, x, span, d0, d1, d2):
    """Test and use one pair; False when it was rejected (module docstring)."""
    P = st.P
    an = (st.gnss_v[0] - st.gnss_v_prev[0]) / span
    ae = (st.gnss_v[1] - st.gnss_v_prev[1]) / span
    if an * an + ae * ae > GNSS_MAX_ACC_M_S2 * GNSS_MAX_ACC_M_S2:
        st.skip_gnss += 1.0
        st.n_gnss_rej += 1.0
        st.t_gnss_rej = st.t_last
        return False
    fbn = d0 / span
    fbe = d1 / span
    fbd = d2 / span
    zn = -(fbn - an)
    ze = -(fbe - ae)
    # R: the velocity-difference noise, the discretisation of ∫ C f dt at the IMU step, and a latency error δ
    # (``gnss_latency_std_s``): the pair's window is then off by δ and its mean acceleration by δ da/dt, da/dt from
    # the pair before (the span test's S has the same term; at the onset of a pull-up a 0.1 s latency error is
    # a 1.5 m/s² residual, three times the velocity-difference noise)
    e_int = _integration_error(st, co)
    rn = co.gnss_r + e_int * e_int
    re = rn
    jn, je = _jerk(st, an, ae, span)
    fine = st.dt_nom <= FINE_MAX_DT_S  # no latency term, no span test below a 20 Hz IMU (ring.py)
    if fine:  # a telemetry log's arrival times jitter, and da/dt from two pairs is then noise (a 4 Hz VTOL tlog:
        # 4.9 / 4.9 / 5.5° with the term, 4.1 / 4.6 / 5.2 without)
        sl = lag_std(st, co)
        rn += (sl * jn) ** 2
        re += (sl * je) ** 2
    _, _, d2m = _pair_d2(P, x, fbn, fbe, fbd, zn, ze, rn, re)
    st.nis_acc += d2m
    st.nis_dof += 2.0
    gate = co.gnss_gate
    if gate > 0.0 and d2m > gate * gate:
        st.n_gated += 1.0
        st.n_gnss_rej += 1.0
        st.t_gnss_rej = st.t_last
        return False
    span_on = co.gnss_span > 0.0 and fine
    verdict = SPAN_PASS
    if span_on:
        verdict = _span_ok(st, co, x, an, ae)
        _gl_push(st, an, ae)  # every velocity that passed the pair's tests is a later span's reference
        if verdict == SPAN_REJECT:
            st.n_gnss_unconf += st.gq_count  # the pairs waiting saw the same span: dropped
            st.gq_count = 0.0
            return False
    retime(st, lag_queue(st, co))  # a pair that passed its tests also tells the latency (gnss_lag.py)
    # the window of d² per degree of freedom: trust, distrust, resume
    a = min(span / co.gnss_nis_tau, 1.0) if co.gnss_nis_tau > 0.0 else 1.0
    st.gnss_nis += a * (0.5 * d2m - st.gnss_nis)
    if co.gnss_nis_max > 0.0:
        if st.gnss_bad == 0.0 and st.gnss_nis > co.gnss_nis_max:
            st.gnss_bad = 1.0
            st.n_gnss_distrust += 1.0
        if st.gnss_bad != 0.0:
            if st.gnss_nis < 0.5 * co.gnss_nis_max:
                if not math.isfinite(st.gnss_bad_t0):
                    st.gnss_bad_t0 = st.t_last
                if st.t_last - st.gnss_bad_t0 >= co.gnss_resume_s:
                    st.gnss_bad = 0.0
                    st.gnss_bad_t0 = math.nan
            else:
                st.gnss_bad_t0 = math.nan
        if st.gnss_bad != 0.0:
            return True  # consistent pair by pair, so it moves on; but not used while distrusted
    if span_on and co.gnss_confirm > 0.0:
        if verdict == SPAN_PASS:
            st.gnss_t_clean = st.gnss_t
        elif st.gnss_span_nis <= 1.0 and st.gnss_t - st.gnss_t_clean <= co.gnss_confirm:
            _gq_push(st, x, zn, ze, fbn, fbe, fbd, rn, re)  # a doubt that began less than confirm_s ago: it waits
            _gq_release(st, x, st.gnss_t - co.gnss_confirm)
            return True
        _gq_release(st, x, math.inf)  # a clean pass, or a doubt too long to be a ramp's start: the waiting pairs
        # were confirmed, and this one is used now
    _use_pair(st, x, zn, ze, fbn, fbe, fbd, rn, re)
    return True


@njit
def _use_pair(st, x, zn, ze, fbn, fbe, fbd, rn, re):
    """The update with one pair's two rows (h_N = [0, f_D, −f_E], h_E = [−f_D, 0, f_N], ``_pair_d2``)."""
    scalar_update2(st.P, x, st.work, 1, fbd, 2, -fbe, zn, rn)
    scalar_update2(st.P, x, st.work, 0, -fbd, 2, fbn, ze, re)
    st.n_gnss_upd += 1.0
    st.gnss_t_used = st.t_last


@njit
def _gq_push(st, x, zn, ze, fbn, fbe, fbd, rn, re):
    """A pair that passed its tests waits for its confirmation; when the queue is full its oldest is used."""
    n = int(st.gq_count)
    if n == GQ_N:
        e = st.gq[int(st.gq_head) % GQ_N]
        _use_waiting(st, x, e)
        st.gq_head = float((int(st.gq_head) + 1) % GQ_N)
        n -= 1
    e = st.gq[(int(st.gq_head) + n) % GQ_N]
    e[0] = st.gnss_t
    e[1] = zn
    e[2] = ze
    e[3] = fbn
    e[4] = fbe
    e[5] = fbd
    e[6] = rn
    e[7] = re
    e[8] = st.psi_cum[0]
    e[9] = st.psi_cum[1]
    e[10] = st.psi_cum[2]
    for i in range(9):
        e[11 + i] = st.cint[i]
    st.gq_count = float(n + 1)
    st.gnss_t_queued = st.t_last


@njit
def _gq_release(st, x, tau):
    """Use the waiting pairs that ended at or before ``tau`` (every span test since passed them)."""
    while st.gq_count > 0.0:
        e = st.gq[int(st.gq_head)]
        if e[0] > tau:
            break
        _use_waiting(st, x, e)
        st.gq_head = float((int(st.gq_head) + 1) % GQ_N)
        st.gq_count -= 1.0


@njit
def _use_waiting(st, x, e):
    """A waiting pair's update, its residual moved by the corrections since it was measured: it saw the error then,
    Ψ_then = Ψ_now + ΔΨ, so z_now = z − H ΔΨ."""
    d0 = st.psi_cum[0] - e[8]
    d1 = st.psi_cum[1] - e[9]
    d2 = st.psi_cum[2] - e[10]
    fbn, fbe, fbd = e[3], e[4], e[5]
    zn = e[1] - (fbd * d1 - fbe * d2)
    ze = e[2] - (-fbd * d0 + fbn * d2)
    # and Ψ_then = Ψ_now + M X_b with M = ∫ C dt over the delay (Φ[Ψ, G_b] = −C dt): h = [h_Ψ, h_Ψ M]
    h = st.work[W_H]
    for row in range(2):
        a0, a1, a2 = (0.0, fbd, -fbe) if row == 0 else (-fbd, 0.0, fbn)
        h[0], h[1], h[2] = a0, a1, a2
        for j in range(3):
            h[3 + j] = (a0 * (st.cint[j] - e[11 + j]) + a1 * (st.cint[3 + j] - e[14 + j])
                        + a2 * (st.cint[6 + j] - e[17 + j]))
        scalar_update_h(st.P, x, st.work, 6, zn if row == 0 else ze, e[6] if row == 0 else e[7])
    st.n_gnss_upd += 1.0
    st.gnss_t_used = st.t_last


@njit
def _jerk(st, an, ae, span):
    """da/dt (N, E; m/s³) from the previous pair's acceleration to this one's, and remember this one (0 when the
    previous pair did not end where this one starts: after a rejection or a gap)."""
    jn = je = 0.0
    if abs(st.gnss_t_a - st.gnss_t_prev) < 1e-6:
        jn = (an - st.gnss_a_prev[0]) / span
        je = (ae - st.gnss_a_prev[1]) / span
    st.gnss_a_prev[0] = an
    st.gnss_a_prev[1] = ae
    st.gnss_t_a = st.gnss_t
    return jn, je


@njit
def _integration_error(st, co):
    """The discretisation of ∫ C f dt at the IMU step, m/s²: over one step of Δt the specific force turns by |ω| Δt,
    so the rectangle rule misses about |f| |ω| Δt / 2 of its mean (0.4 m/s² in a 0.3 rad/s turn at 4 Hz
    telemetry, nothing at 400 Hz)."""
    w2 = st.w[0] * st.w[0] + st.w[1] * st.w[1] + st.w[2] * st.w[2]
    return co.g * math.sqrt(w2) * st.dt_last * 0.5


@njit
def _pair_d2(P, x, fbn, fbe, fbd, zn, ze, rn, re):
    """(ν_N, ν_E, d²) of the two δf rows z = (zn, ze) at the mean specific force f̄ = (fbn, fbe, fbd), on the full
    2×2 S = H P Hᵀ + diag(rn, re).  z = −(f^n × Ψ) (from C_b^{nc} = (I − [Ψ×]) C_b^n): h_N = [0, f_D, −f_E],
    h_E = [−f_D, 0, f_N]; with f = (0, 0, −g) these are eq. 20's rows, and a horizontal acceleration makes Ψ_D
    observable."""
    nu_n = zn - (fbd * x[1] - fbe * x[2])
    nu_e = ze - (-fbd * x[0] + fbn * x[2])
    snn = att_form(P, 0.0, fbd, -fbe, 0.0, fbd, -fbe) + rn
    see = att_form(P, -fbd, 0.0, fbn, -fbd, 0.0, fbn) + re
    sne = att_form(P, 0.0, fbd, -fbe, -fbd, 0.0, fbn)
    det = snn * see - sne * sne
    d2m = (see * nu_n * nu_n - 2.0 * sne * nu_n * nu_e + snn * nu_e * nu_e) / det if det > 0.0 else 0.0
    return nu_n, nu_e, d2m


@njit
def _gl_push(st, an, ae):
    """Hold the pending velocity and its pair's acceleration for later span tests."""
    k = int(st.gl_head)
    e = st.gl[k]
    e[0] = st.gnss_t
    e[1] = st.gnss_v[0]
    e[2] = st.gnss_v[1]
    e[3] = an
    e[4] = ae
    st.gl_head = float((k + 1) % GL_N)
    st.gl_count = min(st.gl_count + 1.0, float(GL_N))


@njit
def _span_ok(st, co, x, an, ae):
    """The span test of the pending velocity (module docstring): SPAN_REJECT, SPAN_PASS or SPAN_DOUBT (passed, but
    beyond half the gate in σ: the start of a ramp looks like this)."""
    tau1 = st.gnss_t
    head = int(st.gl_head)
    k = -1
    for j in range(int(st.gl_count)):
        i = (head - 1 - j) % GL_N
        if st.gl[i, 0] <= tau1 - co.gnss_span:
            k = i
            break
    if k < 0:
        return SPAN_PASS  # no reference old enough yet
    e = st.gl[k]
    span = tau1 - e[0]
    if span > 2.0 * co.gnss_span:
        return SPAN_PASS  # no reference near enough (GNSS was missing): nothing to test against
    ok0, a0, a1, a2 = ring_interp(st, e[0])
    if not ok0:
        return SPAN_PASS  # older than the ∫ C f dt held (after a gap or a reset)
    ok1, b0, b1, b2 = ring_interp(st, tau1)
    if not ok1:
        return SPAN_PASS
    fbn = (b0 - a0) / span
    fbe = (b1 - a1) / span
    fbd = (b2 - a2) / span
    zn = -(fbn - (st.gnss_v[0] - e[1]) / span)
    ze = -(fbe - (st.gnss_v[1] - e[2]) / span)
    # S over the span: P's tilt; two velocities' noise (``gnss_vel_std_m_s``, not the receiver's speed accuracy:
    # receivers report it pessimistically, a u-blox in the open 0.2-0.5 m/s for a noise of 0.05); the integration
    # error of the pair; a latency error δ moves the span's mean acceleration by δ Δa / span
    e_int = _integration_error(st, co)
    r0 = 2.0 * co.gnss_vel_var / (span * span) + e_int * e_int
    sl = lag_std(st, co)
    ln = sl * (an - e[3]) / span
    le = sl * (ae - e[4]) / span
    nu_n, nu_e, d2m = _pair_d2(st.P, x, fbn, fbe, fbd, zn, ze, r0 + ln * ln, r0 + le * le)
    if math.isfinite(st.gnss_span_t0) and st.t_last - st.gnss_span_t0 > co.gnss_span_max:
        # GNSS has disagreed with the IMU for longer than a receiver can hold an acceleration error: it is right,
        # and the tilt is not what P said.  Grow the tilt variance by what the span's residual says (ν_N ≈ g Ψ_E,
        # ν_E ≈ −g Ψ_N), and use the pair.
        g2 = co.g * co.g
        st.P[0, 0] += nu_e * nu_e / g2
        st.P[1, 1] += nu_n * nu_n / g2
        st.gnss_span_t0 = math.nan
        return SPAN_PASS
    # real pairs are noisier than this S (latency jitter, vibration, a 4 Hz telemetry IMU): the test is on d²
    # over its own recent level per dof (never below the model's 1), learnt from what it saw, clipped at the gate
    g2 = co.gnss_span_gate * co.gnss_span_gate
    scale = max(st.gnss_span_nis, 1.0)
    a = min((tau1 - st.gnss_t_prev) / SPAN_NIS_TAU_S, 1.0) if st.gnss_have_prev != 0.0 else 0.0
    st.gnss_span_nis += a * (min(0.5 * d2m, 0.5 * g2 * scale) - st.gnss_span_nis)
    rejecting = math.isfinite(st.gnss_span_t0)
    hold = SPAN_DOUBT_D2 if rejecting and st.gnss_span_nis <= 1.0 else 1.0  # hysteresis (module docstring)
    if d2m > hold * g2 * scale:
        tilt_disagreement(st, nu_n, nu_e, co.g)  # the reported σ covers the disagreement (consider.py)
        if not rejecting:
            st.gnss_span_t0 = st.t_last
        st.n_gnss_span += 1.0
        st.n_gnss_rej += 1.0
        st.t_gnss_rej = st.t_last
        return SPAN_REJECT
    st.gnss_span_t0 = math.nan
    return SPAN_DOUBT if d2m > SPAN_DOUBT_D2 * g2 * scale else SPAN_PASS  # it may be a ramp's start


@njit
def retime(st, d):
    """The latency in use moved by ``d`` s (gnss_lag.py): every GNSS time held as τ = arrival − latency moves by −d
    (the pending and the previous sample, the span test's references, the last clean pass, the last pair's end, the
    waiting pairs), so no pair spans two latencies."""
    if d == 0.0:
        return
    st.gnss_t -= d
    st.gnss_t_prev -= d
    st.gnss_t_clean -= d
    st.gnss_t_a -= d
    for i in range(GL_N):
        st.gl[i, 0] -= d
    for i in range(GQ_N):
        st.gq[i, 0] -= d


@njit
def gnss_shift(st):
    """The pending GNSS sample becomes the first of the next pair."""
    st.gnss_t_prev = st.gnss_t
    st.gnss_t_arr_prev = st.gnss_t_arr
    for i in range(3):
        st.gnss_v_prev[i] = st.gnss_v[i]
    st.gnss_have_prev = 1.0


@njit
def process_gnss(st, co, t, vn, ve, vd, sacc):
    """Queue one GNSS velocity (NED, m/s; ``vd`` may be NaN) that arrived at IMU time ``t`` (s), with the receiver's
    speed accuracy ``sacc`` (m/s, NaN when the source has none).  It is valid at t − latency and used once the IMU
    clock passes that time.  Returns 1 if accepted, 0 if rejected."""
    if not (math.isfinite(t) and math.isfinite(vn) and math.isfinite(ve)):
        st.skip_gnss += 1.0
        return 0
    tau = t - st.lag_hat  # the configured latency until the estimate moves (gnss_lag.py)
    if st.gnss_pend != 0.0:
        if tau <= st.gnss_t:
            st.skip_gnss += 1.0
            return 0
        # the previous one was never used (the IMU clock did not pass it): it becomes the pair's first sample
        if not (co.gnss_sacc_max > 0.0 and st.gnss_sacc > co.gnss_sacc_max):
            gnss_shift(st)
    elif st.gnss_have_prev != 0.0 and tau <= st.gnss_t_prev:
        st.skip_gnss += 1.0
        return 0
    st.gnss_t = tau
    st.gnss_t_arr = t
    st.gnss_v[0] = vn
    st.gnss_v[1] = ve
    st.gnss_v[2] = vd if math.isfinite(vd) else 0.0
    st.gnss_sacc = sacc if math.isfinite(sacc) else 0.0
    st.gnss_pend = 1.0
    st.n_gnss += 1.0
    return 1
