"""The adaptive Kalman filter of Li & Wang (2013), §3: the compiled hot path, one epoch at a time.

Pure computation, no I/O.  The filter state and the coefficients are records (``state.FilterState`` fields by
name) that numba compiles; without numba the same functions run as plain Python.  Names follow the textbook
(filterpy): Φ (Phi), Q, H, R, P, K, x, z.  One concept per module:

  predict.py   time update (eqs. 7, 10, 22)          adaptive.py  α, modes and R (eqs. 23–27, §3.3.2)
  accel.py     δf_N, δf_E rows (eqs. 12, 17, 20)     heading.py   δψ row (eqs. 2–6, 18, 20)
  kalman.py    scalar updates (P − K bᵀ, Joseph)     align.py     initial alignment, P0
  options, not in the paper: rest.py (rest_bias), magrej.py (mag_reject), lowpass.py (acc_lowpass_s),
  gnss.py (gnss_accel); and what keeps it honest on data nobody tuned it on: guard.py (gates, recovery, bounds),
  covariance.py (IMU gaps, clipping, floors and ceilings, a non-finite state), spike.py (single-sample spikes),
  cause.py (the likely cause of a disagreement with the autopilot), consider.py (the reported σ's consider terms
  beside P).

Error state X = [Ψ_N Ψ_E Ψ_D, G_bx G_by G_bz, G_sx G_sy G_sz] (eq. 9):
  Ψ  rotation vector from the true n frame to the computed n_c frame, rad (C_b^{nc} = (I − [Ψ×]) C_b^n, eq. 16);
  G_b residual gyro bias, rad/s (body);  G_s residual gyro scale-factor error (body, dimensionless).
The gyro model is ω̃ = (1 + s) ω + b, corrected as ω = (ω̃ − Ĝ_b) / (1 + Ĝ_s); the residual rate error
ε ≈ G_b + diag(ω) G_s gives Ψ̇ = Ψ × ω_in − C_b^{nc} ε (eq. 7 with eq. 10's blocks; sign derived in
``paper-notes``: Ψ̇ = −C_b^{nc} ε).
"""
from __future__ import annotations

import math

from ._jit import njit
from .accel import accel_rows, innovation_r
from .adaptive import accel_variance_nav, adaptive_r, dynamic_scalar
from .align import align_step, clear_alignment, init_covariance
from .gnss import gnss_aiding, gnss_rows, gnss_still, process_gnss as _process_gnss, reset_gnss_history
from .heading import heading_row
from .kalman import W_C, W_X
from .lowpass import lowpass_residual, lowpass_rotate
from .noise import use_params_noise
from .predict import predict, quat_rotate_nav
from .quat import quat_to_dcm_into
from .guard import bound_states, relevel
from .ratescale import mag_interval
from .rest import clear_rest, rest_update
from .cause import cause_bits
from .consider import clear as clear_consider, heading_var, tilt_shrink, tilt_var
from .covariance import clear_saturation, condition, finite, gap_step, note_saturation, saturation_step
from .notch import notch_push, notch_reset
from .spike import came_back, hold, jump, remember
from .state import (I_ALPHA, I_CAUSE, I_GB, I_HCON, I_MODE, I_NDOF, I_NIS, I_PDIAG, I_POFF, I_RECOV, I_STATUS,
                    I_TCON, MODE_ALIGN, ST_GAP, ST_HELD, ST_OK, ST_REINIT, ST_SKIP_NONFINITE,
                    ST_SKIP_SATURATED, ST_SKIP_TIME, S_AIDED, S_ALIGNED, S_ALPHA, S_CAUSE, S_GB, S_GS, S_HCON,
                    S_MAG_DIST, S_MODE, S_PDIAG, S_Q, S_RECOV, S_REST, S_TCON, S_W)


@njit
def reset_state(state, coef):
    """Back to 'not aligned': identity attitude, zero bias/scale, initial P, cleared accumulators (not counters)."""
    _reset(state[0], coef[0])


@njit
def _reset(st, co):
    q = st.q
    q[0], q[1], q[2], q[3] = 1.0, 0.0, 0.0, 0.0
    for i in range(3):
        st.gb[i] = 0.0
        st.gs[i] = 0.0
    init_covariance(st.P, co)
    use_params_noise(st, co)
    st.nu2_set = 0.0
    st.aligned = 0.0
    st.have_t = 0.0
    st.mode = MODE_ALIGN
    st.alpha = 0.0
    st.mag_pending = 0.0
    clear_alignment(st)
    clear_rest(st)
    st.mag_ref_norm = 0.0
    st.mag_ref0_norm = 0.0
    st.mag_soft_var = 0.0
    st.mag_first = 0.0
    st.mag_bias_sd = 0.0
    clear_consider(st)
    st.mag_ok_t0 = -math.inf
    st.mag_dist = 0.0
    st.alp_set = 0.0
    reset_gnss_history(st)
    st.gnss_pend = 0.0
    st.gnss_have_prev = 0.0
    st.gnss_t_used = -math.inf
    st.t_mag_prev = math.nan
    st.dt_nom = 0.0
    st.f_ref = co.g
    st.acc_rej_t = 0.0
    st.head_rej_t = 0.0
    st.gnss_nis = 0.0
    st.gnss_bad = 0.0
    st.gnss_bad_t0 = math.nan
    st.t_gnss_rej = -math.inf
    st.t_gap = -math.inf
    st.t_badsample = -math.inf
    st.have_raw = 0.0
    st.sp_hold = 0.0
    clear_saturation(st)
    st.tilt_lost = 0.0
    st.head_lost = 0.0
    st.rl_n = 0.0
    notch_reset(st)


@njit
def measurement_update(st, co, ax, ay, az, use_mag):
    """Measurement update with Z = [δf_N, δf_E, δψ] (eqs. 13–20) and closed-loop correction.

    R comes from the dynamic scalar α (§3.3.2, ``adaptive.py``); then, in this order, the options' rest update,
    the GNSS-compensated δf rows (which replace the per-sample ones while aided, except at rest with GNSS still),
    the per-sample δf rows, and the
    heading row when a new magnetometer sample has arrived (``use_mag``).  After the update Ψ corrects the attitude
    on the navigation side (C_b^n = (I + [Ψ×]) C_b^{nc}, i.e. q ← q{Ψ} ⊗ q), G_b and G_s the gyro, and X resets.
    """
    C = st.work[W_C:W_C + 3, 0:3]
    quat_to_dcm_into(st.q, C)
    fn = C[0, 0] * ax + C[0, 1] * ay + C[0, 2] * az  # C_b^{nc} f^b
    fe = C[1, 0] * ax + C[1, 1] * ay + C[1, 2] * az
    fd = C[2, 0] * ax + C[2, 1] * ay + C[2, 2] * az
    fnorm = math.sqrt(ax * ax + ay * ay + az * az)
    zn = -fn
    ze = -fe
    if co.acc_lp > 0.0:
        zn, ze = lowpass_residual(st, co, fn, fe, fd)
    if co.alpha_lp != 0.0 and co.acc_lp > 0.0:  # α of the low-passed force the δf rows use
        v = st.alp
        alpha = dynamic_scalar(co, v[0], v[1], v[2], math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
    else:
        alpha = dynamic_scalar(co, fn, fe, fd, fnorm)  # eq. 25
    rn0, re0 = accel_variance_nav(C, st.sa2)  # eq. 24
    if co.r_innov != 0.0:
        rn0, re0 = innovation_r(st, co, rn0, re0)
    acc_scale = co.r_ref_dt / st.dt_last if co.r_ref_dt > 0.0 and st.dt_last > 0.0 else 1.0  # ratescale.py
    rpsi0 = 0.0 if co.mag_noise > 0.0 else co.spsi2  # a σ in gauss: heading_variance adds the compass part
    st.mode = adaptive_r(alpha, rn0, re0, rpsi0, st.alpha0, co, st.R, acc_scale)  # eqs. 23, 26, 27: R, once
    st.alpha = alpha
    st.nis_acc = 0.0
    st.nis_dof = 0.0

    x = st.work[W_X]
    for i in range(9):
        x[i] = 0.0
    if st.tilt_lost != 0.0 and relevel(st, co, ax, ay, az, fnorm):  # beyond the small-angle model: no rows (guard.py)
        st.mag_pending = 0.0
        correct(st, co, x)
        return
    if co.rest_bias != 0.0:
        rest_update(st, co, x, abs(fnorm - st.f_ref), ax, ay, az, use_mag)  # |f| at rest is the sensor's g
    aided = False
    if co.gnss != 0.0:
        ptilt = st.P[0, 0] + st.P[1, 1]
        aided = gnss_rows(st, co, x, fn, fe, fd)
        tilt_shrink(st, ptilt)
    # GNSS-aided, the δf rows come from gnss_rows at the GNSS rate, not from f = −g every sample: that is wrong on a
    # vehicle that accelerates.  At rest (rest.py's test) with the GNSS horizontal velocity zero within 3σ of its
    # noise (gnss_vel_std_m_s) the force is gravity, and the per-sample rows hold several times the pairs' tilt
    # information: both are used (a gentle constant acceleration passes the rest test, but not the velocity's)
    if not aided or (st.rest != 0.0 and gnss_still(st, co)):
        accel_rows(st, co, x, zn, ze, ax, ay, az, fnorm)
    if use_mag:
        dt_mag = mag_interval(st)
        heading_row(st, co, x, C, ax, ay, az, dt_mag)
        st.mag_pending = 0.0
    correct(st, co, x)


@njit
def correct(st, co, x):
    """Closed loop: q ← q{Ψ} ⊗ q, Ĝ_b += X_b, Ĝ_s += X_s (X is zeroed at the next epoch)."""
    quat_rotate_nav(st.q, x[0], x[1], x[2])
    for i in range(3):
        st.psi_cum[i] += x[i]  # gnss.py: a waiting pair's residual is moved by the corrections since
    if co.acc_lp > 0.0:
        lowpass_rotate(st, x)
    for i in range(3):
        st.gb[i] += x[3 + i]
        st.gs[i] += x[6 + i]
    bound_states(st, co)
    condition(st, co)


# --------------------------------------------------------------------------------------------- per-sample entry


@njit
def likely_cause_bits(state, coef):
    """``cause.py``'s bits for the state as it is now."""
    return cause_bits(state[0], coef[0])


@njit
def gnss_aided_now(state, coef):
    """Are the δf rows GNSS-aided now (option gnss_accel, ``gnss.gnss_aiding``)?"""
    st, co = state[0], coef[0]
    return co.gnss != 0.0 and gnss_aiding(st, co)


@njit
def snapshot(state, coef, out):
    """One estimate's values into ``out`` (state.S_*, N_SNAP floats) in one call: the live path's estimate at the
    output rate reads them from here instead of one state field at a time."""
    st, co = state[0], coef[0]
    for k in range(4):
        out[S_Q + k] = st.q[k]
    for k in range(3):
        out[S_GB + k] = st.gb[k]
        out[S_GS + k] = st.gs[k]
        out[S_W + k] = st.w[k]
    for k in range(9):
        out[S_PDIAG + k] = st.P[k, k]
    out[S_MODE] = st.mode
    out[S_ALPHA] = st.alpha
    out[S_ALIGNED] = st.aligned
    out[S_REST] = st.rest
    out[S_MAG_DIST] = st.mag_dist
    out[S_AIDED] = 1.0 if co.gnss != 0.0 and gnss_aiding(st, co) else 0.0
    out[S_RECOV] = st.n_recover
    out[S_CAUSE] = cause_bits(st, co)
    out[S_HCON] = heading_var(st)
    out[S_TCON] = tilt_var(st)


@njit
def process_gnss(state, coef, t, vn, ve, vd, sacc):
    """Queue one GNSS velocity (NED, m/s) that arrived at IMU time ``t`` with the receiver's speed accuracy ``sacc``
    (m/s, NaN: none) (option gnss_accel, ``gnss.py``)."""
    return _process_gnss(state[0], coef[0], t, vn, ve, vd, sacc)


@njit
def _process_mag(st, co, mx, my, mz):
    if not (math.isfinite(mx) and math.isfinite(my) and math.isfinite(mz)):
        st.skip_mag += 1.0
        return 0
    n = math.sqrt(mx * mx + my * my + mz * mz)
    if n < co.mag_min or n > co.mag_max:
        st.skip_mag += 1.0
        return 0
    st.mag[0] = mx
    st.mag[1] = my
    st.mag[2] = mz
    st.mag_pending = 1.0
    st.n_mag += 1.0
    return 1


@njit
def process_mag(state, coef, mx, my, mz):
    """Queue one magnetometer sample (gauss, body) for the next IMU epoch.  Returns 1 if accepted, 0 if rejected."""
    return _process_mag(state[0], coef[0], mx, my, mz)


@njit
def _process_imu(st, co, t, gx, gy, gz, ax, ay, az):
    if not (math.isfinite(t) and math.isfinite(gx) and math.isfinite(gy) and math.isfinite(gz)
            and math.isfinite(ax) and math.isfinite(ay) and math.isfinite(az)):
        st.skip_nonfinite += 1.0
        return ST_SKIP_NONFINITE
    gr = co.gyr_range
    ar = co.acc_range
    if abs(gx) >= gr or abs(gy) >= gr or abs(gz) >= gr:
        st.skip_saturated += 1.0
        st.t_badsample = st.t_last
        note_saturation(st, co, t, gx, gy, gz)  # the rotation it held is unknown: P grows (covariance.py)
        return ST_SKIP_SATURATED
    if (abs(ax) >= ar or abs(ay) >= ar or abs(az) >= ar) or (ax == 0.0 and ay == 0.0 and az == 0.0):
        # the accelerometer at its range (a hard landing, clipping vibration) or dead (no specific force at all):
        # its value is skipped and counted; once aligned, and in time order, the rate is still integrated
        # (``_accept`` without the measurement update), as for an accelerometer spike (spike.py)
        if (st.aligned == 0.0 or st.sp_hold != 0.0 or (st.have_t != 0.0 and t <= st.t_last)
                or (co.spike_gyr > 0.0 and jump(st, co, gx, gy, gz, st.raw_a[0], st.raw_a[1], st.raw_a[2]))):
            st.skip_saturated += 1.0  # … not while aligning, nor with a held sample or a rate jump (spike.py)
            return ST_SKIP_SATURATED
        st.n_acc_sat += 1.0
        st.t_badsample = st.t_last
        return _accept(st, co, t, gx, gy, gz, st.raw_a[0], st.raw_a[1], st.raw_a[2], False)
    if st.have_t != 0.0 and t <= st.t_last:
        st.skip_time += 1.0
        return ST_SKIP_TIME
    if co.spike_gyr > 0.0 or co.spike_acc > 0.0:  # spike.py
        if st.sp_hold != 0.0:
            if t <= st.sp_t:
                st.skip_time += 1.0
                return ST_SKIP_TIME
            st.sp_hold = 0.0
            kind = came_back(st, co, gx, gy, gz, ax, ay, az)
            if kind != 0:
                st.skip_spike += 1.0
                st.t_badsample = st.t_last
            if kind == 0:
                _accept(st, co, st.sp_t, st.sp_g[0], st.sp_g[1], st.sp_g[2], st.sp_a[0], st.sp_a[1], st.sp_a[2],
                        True)
            elif kind == 2:  # the accelerometer alone spiked: the rate is used, the force before it stands in
                _accept(st, co, st.sp_t, st.sp_g[0], st.sp_g[1], st.sp_g[2], st.raw_a[0], st.raw_a[1], st.raw_a[2],
                        True)
        if st.aligned != 0.0 and jump(st, co, gx, gy, gz, ax, ay, az):
            hold(st, t, gx, gy, gz, ax, ay, az)
            return ST_HELD
    return _accept(st, co, t, gx, gy, gz, ax, ay, az, True)


@njit
def _accept(st, co, t, gx, gy, gz, ax, ay, az, force):
    """One sample that passed every check: the alignment, or the time update and the measurement update.  With
    ``force`` False (an accelerometer value at its range, ``_process_imu``) the time update only: (ax, ay, az) is
    then the last accepted force, kept for the spike test, and no row is used (a pending compass sample waits)."""
    st.n_imu += 1.0
    st.have_t = 1.0
    t_prev = st.t_last
    st.t_last = t
    remember(st, gx, gy, gz, ax, ay, az)
    if st.aligned == 0.0:
        return align_step(st, co, t, gx, gy, gz, ax, ay, az)
    dt = t - t_prev
    st.dt_last = min(dt, co.max_dt)
    status = ST_OK
    if dt > co.max_dt:
        # too long to integrate one rate over: the mean rate, the covariance grown by the gap (covariance.py).
        # The sample after it is one sample, not the gap's worth of data: the rate-aware R and every other per-step
        # quantity of this epoch use the last normal step, and the next compass interval starts afresh
        if st.dt_nom > 0.0:
            st.dt_last = st.dt_nom
        st.t_mag_prev = math.nan
        st.nt_count = 0.0  # the notch's ring no longer spans contiguous samples
        st.imu_gaps += 1.0
        st.t_gap = t
        reset_gnss_history(st)
        gap_step(st, co, gx, gy, gz, dt)
        status = ST_GAP
    else:
        st.dt_nom = dt
        if co.notch_ratio > 0.0:  # a vibration line in the gyro (notch.py)
            gx, gy, gz = notch_push(st, co, gx, gy, gz)
        predict(st, co, gx, gy, gz, dt)
    if st.sat_pend != 0.0:  # the step spanned skipped saturated gyro samples (covariance.py)
        saturation_step(st)
    if force:
        measurement_update(st, co, ax, ay, az, st.mag_pending != 0.0)
    else:
        condition(st, co)  # P's floors and ceilings, as after an update
    if not finite(st):  # never emitted: a new alignment from the sensors (covariance.py)
        _reset(st, co)
        st.n_reinit += 1.0
        return ST_REINIT
    return status


@njit
def process_imu(state, coef, t, gx, gy, gz, ax, ay, az):
    """One IMU sample (time s, rate rad/s, specific force m/s², body FRD).  Returns a status code (state.ST_*).

    Bad samples (non-finite, saturated, time not increasing) are counted and never reach the state.
    """
    return _process_imu(state[0], coef[0], t, gx, gy, gz, ax, ay, az)


@njit
def run_batch(t, gyr, acc, mag, has_mag, gnss, has_gnss, state, coef, out_q, out_info, lo, hi, t_stop):
    """Offline loop over IMU samples lo..hi: ``has_mag[i]`` says a magnetometer sample ``mag[i]`` arrived before IMU
    sample i, ``has_gnss[i]`` likewise a GNSS velocity ``gnss[i]`` = (arrival time s, v_N, v_E, v_D m/s).  Fills
    rows lo..hi of ``out_q`` (N, 4) and ``out_info`` (N, N_INFO) (state.I_*); the state is advanced, so a batch can
    continue a live run and vice versa (the live fast lane's blocks are such runs).  The loop stops early after the
    first row with ``t[i] >= t_stop`` (the live path's next output is due there; ``inf``: never).  Returns (the last
    row whose sample was accepted and is emitted — not held, not re-initialised —, or −1; the rows skipped as bad
    samples; the end of the rows run, ``hi`` or one past the stop row)."""
    st, co = state[0], coef[0]
    q, P, gb = st.q, st.P, st.gb
    wide = gnss.shape[1] > 4  # a fifth column: the receiver's speed accuracy, m/s
    last = -1
    bad = 0
    for i in range(lo, hi):
        if has_mag[i]:
            _process_mag(st, co, mag[i, 0], mag[i, 1], mag[i, 2])
        if has_gnss[i]:
            _process_gnss(st, co, gnss[i, 0], gnss[i, 1], gnss[i, 2], gnss[i, 3], gnss[i, 4] if wide else math.nan)
        status = _process_imu(st, co, t[i], gyr[i, 0], gyr[i, 1], gyr[i, 2], acc[i, 0], acc[i, 1], acc[i, 2])
        out_q[i, 0] = q[0]
        out_q[i, 1] = q[1]
        out_q[i, 2] = q[2]
        out_q[i, 3] = q[3]
        out_info[i, I_STATUS] = status
        out_info[i, I_MODE] = st.mode
        out_info[i, I_ALPHA] = st.alpha
        for k in range(3):
            out_info[i, I_GB + k] = gb[k]
        for k in range(9):
            out_info[i, I_PDIAG + k] = P[k, k]
        out_info[i, I_RECOV] = st.n_recover
        out_info[i, I_POFF] = P[0, 1]
        out_info[i, I_POFF + 1] = P[0, 2]
        out_info[i, I_POFF + 2] = P[1, 2]
        out_info[i, I_NIS] = st.nis_acc
        out_info[i, I_NDOF] = st.nis_dof
        out_info[i, I_CAUSE] = cause_bits(st, co)
        out_info[i, I_HCON] = heading_var(st)
        out_info[i, I_TCON] = tilt_var(st)
        if status < 0:
            bad += 1
        elif status != ST_HELD and status != ST_REINIT:
            last = i
        if t[i] >= t_stop:
            return last, bad, i + 1
    return last, bad, hi
