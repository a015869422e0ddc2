"""A covariance that tells the truth (not in the paper): what P must do where the paper's model does not reach.

* **IMU gaps** (``gap_step``).  A step longer than ``timing.max_dt_s`` has no rate to integrate.  The attitude
  turns by the mean of the corrected rates before and after the gap (a spin that went on is carried through) and
  P's attitude block grows by what could have happened in it, per body axis over a gap of T:
  σ² = (Δω T)²/12 + q² T³/12, rotated into the navigation frame (C diag(σ²) Cᵀ).  The first term is a rate that
  stepped from ω_before to ω_after at an unknown instant (the mean-rate rule is then off by up to |Δω| T/2,
  uniformly); the second a rate that wandered between the two known ends as a random walk of intensity
  q = ``timing.gap_rate_walk_rad_s_sqrt_s`` (the integral of a Brownian bridge).  1 s at q = 0.5 rad/s/√s is 8°.
  The first rows after the gap are then accepted instead of gated, and σ covers the error.
* **A saturated gyro** (``note_saturation``, ``saturation_step``).  A gyro sample at its range is skipped (its
  rate is only known to be at least the range), and the next sample's rate is integrated over both intervals.
  The rotation about each axis that saturated is then unknown by up to the range's worth of rate over the time
  the sample covers: σ = range × Δt (40° at 2000 °/s and 50 Hz), added up linearly over a burst (a rate beyond
  the range lasts; its errors do not average out) and rotated into the navigation frame as over a gap.  Without
  it a tumble that clipped the gyro left the attitude tens of degrees off with the σ of a level hover, every row
  after it gated away as an outlier.  Where that σ could have moved the vertical beyond the small-angle model
  (``LOST_STD_RAD``), the attitude is re-levelled from the sensors instead of updated (guard.relevel).
* **Bounds of the estimates** (``bound_states``): a bias or scale clipped to its physical limit moved by δ without
  a measurement, so its variance grows by δ² and its cross terms stay as they were (P stays positive definite).
* **Floors and ceilings** (``condition``): every epoch the attitude variances stay in [``p_att_min``, ceilings
  of π²/4 for the tilt and π² for the heading], gyro bias and scale variances within [1e-14, the larger of P0
  and their bound²]; every 64 epochs a cross term is kept within the product of its standard deviations and a
  Cholesky test runs: a P that is not positive definite is re-initialised from P0.  Counted as ``p_repairs``: an
  attitude ceiling, a variance that was not positive, a clipped cross term, a P0 reset; not a floor, nor a bias or
  scale variance capped at its prior (a well-observed bias sits on its floor, an unobservable scale factor at rest
  on its ceiling, every epoch).
* **Non-finite state** (``finite``): a NaN or inf in q, Ĝ_b, Ĝ_s or P re-initialises the filter from the sensors
  (a new alignment), is counted (``reinit``) and is never emitted: the epoch's status is ``ST_REINIT``.
"""
from __future__ import annotations

import math

from ._jit import njit
from .align import init_covariance
from .kalman import W_B, W_C
from .predict import add_process_noise, quat_rotate_body
from .quat import quat_to_dcm_into

# re-initialisations after a non-finite state, P repairs, epochs since the last full check (FilterState fields
# this module owns; core/state.py collects them)
STATE_FIELDS = [("n_reinit", "f8"), ("n_p_repair", "f8"), ("n_epoch", "f8"),
                ("sat_sig", "f8", 3), ("sat_pend", "f8"),  # the rotation missed in skipped saturated gyro samples
                ("sat_t", "f8"),  # … and the time of the last of them, s
                ("tilt_lost", "f8"), ("head_lost", "f8"),  # 1: beyond the small-angle error model (guard.relevel)
                ("n_sat_burst", "f8"),  # clipped-gyro bursts whose hidden rotation grew P
                ("n_acc_sat", "f8")]  # samples whose accelerometer was at its range (or dead), used for the rate only
# coefficients (Coefficients fields this module owns): the random walk of the unknown rate over an IMU gap
# (rad/s/√s); the attitude variance floor and the tilt and heading ceilings (rad²)
COEF_FIELDS = [("gap_rate_walk", "f8"), ("p_att_min", "f8"), ("p_tilt_max", "f8"), ("p_head_max", "f8"),
               ("p_lo", "f8", 9), ("p_hi", "f8", 9)]  # … and every variance's floor and ceiling (``p_bounds``)

# Beyond a 30° σ the error state's small-angle model (C^{nc} = (I − [Ψ×]) C, sin Ψ ≈ Ψ) no longer holds: the linear
# rows cannot take such an error out (upside down, the δf rows see no horizontal residual at all), so the attitude
# is re-levelled from the sensors instead (guard.relevel)
LOST_STD_RAD = math.radians(30.0)
P_GB_MIN = 1e-14  # (rad/s)²: a bias variance floor (1e-7 rad/s, far below any gyro's instability)
P_GS_MIN = 1e-14
CHOLESKY_EVERY = 64  # epochs between positive-definiteness tests


@njit
def gap_step(st, co, gx, gy, gz, dt):
    """An IMU step of ``dt`` s longer than max_dt: turn by the mean rate, grow P by the gap's uncertainty."""
    gb, gs = st.gb, st.gs
    wa0 = (gx - gb[0]) / (1.0 + gs[0])
    wa1 = (gy - gb[1]) / (1.0 + gs[1])
    wa2 = (gz - gb[2]) / (1.0 + gs[2])
    wb0, wb1, wb2 = st.w[0], st.w[1], st.w[2]
    quat_rotate_body(st.q, 0.5 * (wa0 + wb0) * dt, 0.5 * (wa1 + wb1) * dt, 0.5 * (wa2 + wb2) * dt)
    st.w[0], st.w[1], st.w[2] = wa0, wa1, wa2
    walk = co.gap_rate_walk * co.gap_rate_walk * dt * dt * dt / 12.0
    s0 = ((wa0 - wb0) * dt) ** 2 / 12.0 + walk
    s1 = ((wa1 - wb1) * dt) ** 2 / 12.0 + walk
    s2 = ((wa2 - wb2) * dt) ** 2 / 12.0 + walk
    grow_attitude(st, s0, s1, s2)
    add_process_noise(st, dt, co)
    st.alp_set = 0.0  # the low-passed force no longer describes the attitude


@njit
def grow_attitude(st, s0, s1, s2):
    """P_ΨΨ += C diag(s0, s1, s2) Cᵀ: rotation variances about the body axes (rad²) into the navigation frame, C the
    attitude as it is now (left in the work rows W_C for the caller)."""
    P = st.P
    C = st.work[W_C:W_C + 3, 0:3]
    quat_to_dcm_into(st.q, C)
    for i in range(3):
        for j in range(3):
            P[i, j] += C[i, 0] * C[j, 0] * s0 + C[i, 1] * C[j, 1] * s1 + C[i, 2] * C[j, 2] * s2


@njit
def note_saturation(st, co, t, gx, gy, gz):
    """A skipped gyro sample at its range (``akf._process_imu``) at time ``t``: the rotation it held is unknown by up
    to range × the time it covers (since the last sample, accepted or clipped; at most max_dt, nothing for a
    repeated time stamp) about each axis that saturated, once aligned.  Only where the sample before (the last
    accepted, or one the spike test holds) already turned at half the range or more about that axis: a rate ramps up
    to its range, and a value beyond it straight after a slow turn is a damaged sample (a flipped bit, a glitch),
    which hides no rotation."""
    if st.aligned == 0.0:
        return
    t_ref = max(st.t_last, st.sat_t)
    if not t > t_ref:
        return
    gr = co.gyr_range
    d = gr * min(t - t_ref, co.max_dt)
    held = st.sp_hold != 0.0  # the sample before may be one the spike test holds (spike.py)
    for k in range(3):
        g = gx if k == 0 else (gy if k == 1 else gz)
        before = max(abs(st.raw_g[k]), abs(st.sp_g[k]) if held else 0.0)
        if abs(g) >= gr and before >= 0.5 * gr:
            st.sat_sig[k] += d
            st.sat_pend = 1.0
    if st.sat_pend != 0.0:
        st.sat_t = t


@njit
def saturation_step(st):
    """After the time update that spanned skipped saturated gyro samples: P_ΨΨ += C diag(σ²) Cᵀ with σ per body axis
    from ``note_saturation``.

    Then is the attitude lost, beyond the small-angle model (``LOST_STD_RAD``)?  The heading when its σ is.  The tilt
    when the rotations could have moved the vertical that far: a turn by θ about a body axis b moves the down
    direction by 2 asin(sin(θ/2) |b × e_D|) — nothing about a vertical axis, however large θ (a yaw spin keeps the
    tilt), θ itself about a horizontal one (a flip) — with θ = min(σ, π) per axis, added in quadrature."""
    sg = st.sat_sig
    grow_attitude(st, sg[0] * sg[0], sg[1] * sg[1], sg[2] * sg[2])
    C = st.work[W_C:W_C + 3, 0:3]
    tilt2 = 0.0
    for k in range(3):
        horiz = math.sqrt(C[0, k] * C[0, k] + C[1, k] * C[1, k])  # |b_k × e_D|: body axis k's horizontal part
        v = math.sin(0.5 * min(st.sat_sig[k], math.pi)) * horiz
        tau = 2.0 * math.asin(min(v, 1.0))
        tilt2 += tau * tau
    lim = LOST_STD_RAD * LOST_STD_RAD
    if tilt2 > lim:
        st.tilt_lost = 1.0
    if st.P[2, 2] > lim:
        st.head_lost = 1.0
    st.n_sat_burst += 1.0
    clear_saturation(st)


@njit
def clear_saturation(st):
    st.sat_sig[0] = 0.0
    st.sat_sig[1] = 0.0
    st.sat_sig[2] = 0.0
    st.sat_pend = 0.0
    st.sat_t = -math.inf


@njit
def clip_state(st, v, vmax, k):
    """Clip estimate ``v`` (P index ``k``) to ±vmax; returns the clipped value and grows P[k, k] by the move²."""
    if vmax > 0.0 and abs(v) > vmax:
        c = math.copysign(vmax, v)
        d = v - c
        st.P[k, k] += d * d
        return c, True
    return v, False


def p_bounds(c) -> None:
    """Fill the coefficients' floor and ceiling of each variance (``condition``): the attitude's p_att_min and its
    tilt / heading ceilings; the gyro bias and scale variances' floors, and their ceilings at their prior or their
    bound², whichever is larger (rad², (rad/s)², 1)."""
    lo = [c.p_att_min] * 3 + [P_GB_MIN] * 3 + [P_GS_MIN] * 3
    hi = ([c.p_tilt_max] * 2 + [c.p_head_max] + [max(c.p0_bias2, c.gb_max * c.gb_max)] * 3
          + [max(c.p0_scale2, c.gs_max * c.gs_max)] * 3)
    c.p_lo[:] = lo
    c.p_hi[:] = hi


@njit
def condition(st, co):
    """Floors and ceilings of P's variances every epoch; every CHOLESKY_EVERY epochs the cross terms within their
    bounds (symmetric) and a Cholesky test.  The scalar updates keep P exactly symmetric (kalman.py) and, with
    these floors, positive definite, so the full check need not run on every sample's hot path."""
    P = st.P
    repaired = False
    for i in range(9):
        lo, hi = co.p_lo[i], co.p_hi[i]
        v = P[i, i]
        if v < lo or v > hi:
            nv = min(max(v, lo), hi)
            if v > 0.0 and nv < v:  # a ceiling: scale the row and column so the correlations stay
                f = math.sqrt(nv / v)
                for j in range(9):
                    P[i, j] *= f
                    P[j, i] *= f
            P[i, i] = nv
            if v <= 0.0 or (i < 3 and v > hi):  # a repair, counted: an attitude ceiling, a variance not positive;
                repaired = True  # a floor (a well-observed state) or a bias/scale ceiling at its prior (an
                #                  unobservable one, a scale factor at rest) is business as usual
    st.n_epoch += 1.0
    if st.n_epoch >= CHOLESKY_EVERY:
        st.n_epoch = 0.0
        sd = st.work[W_B]  # scratch: the epoch's updates are done
        for i in range(9):
            sd[i] = math.sqrt(P[i, i]) * 0.999999
        for i in range(9):
            for j in range(i + 1, 9):
                m = 0.5 * (P[i, j] + P[j, i])
                lim = sd[i] * sd[j]
                if m > lim:
                    m = lim
                    repaired = True
                elif m < -lim:
                    m = -lim
                    repaired = True
                P[i, j] = m
                P[j, i] = m
        if not positive_definite(P, st.work):
            init_covariance(P, co)  # P0: the repair of last resort
            repaired = True
    if repaired:
        st.n_p_repair += 1.0


@njit
def positive_definite(P, W):
    """Cholesky of the 9×9 P in the work rows 0..8 (overwritten, the epoch is over); False if it fails."""
    L = W[0:9, 0:9]
    for j in range(9):
        s = P[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, 9):
            s = P[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / d
    return True


@njit
def finite(st):
    """Are q, Ĝ_b, Ĝ_s, P's diagonal and the consider σ's finite (a NaN anywhere in P reaches its diagonal within an
    epoch)?  One test on their sum: a NaN or an infinity in any of them makes it non-finite (so does an overflow,
    which is no state either)."""
    s = st.q[0] + st.q[1] + st.q[2] + st.q[3] + st.tilt_con_sd + st.head_con_sd  # … and the σ reported beside P
    for i in range(3):
        s += st.gb[i] + st.gs[i]
    for i in range(9):
        s += st.P[i, i]
    return math.isfinite(s)
