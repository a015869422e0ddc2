"""The kernel's data by name: the filter state, the coefficients and the batch output columns.

numba compiles record (structured) types, so the hot path reads ``st.P``, ``st.alpha`` or ``co.th_acc`` instead
of hand-numbered indices.  ``FilterState`` holds *all* mutable filter state (vqf's state object) and the work
space; ``Coefficients`` the values derived once from ``Params`` (``params.derive_coefficients``).  Each concept
lists its own fields next to its code's name; a new option adds its fields here and nowhere else.
Counters are float64 like everything else (the record is one flat block of doubles).
"""
from __future__ import annotations

import numpy as np

# ---- strategies (paper Tables 3/4) ----
STRAT_LIWANG2013 = 0  # AKF_III, the paper's filter
STRAT_WANG2004 = 1  # AKF_I
STRAT_MUNGUIA2011 = 2  # AKF_II
STRAT_FIXED = 3  # no adaptation
STRATEGIES = {"liwang2013": STRAT_LIWANG2013, "wang2004": STRAT_WANG2004, "munguia2011": STRAT_MUNGUIA2011,
              "fixed": STRAT_FIXED}

# ---- adaptive modes (§3.3.2) ----
MODE_ALIGN = -1  # initial alignment, no filter yet
MODE_NON_ACC = 0
MODE_LOW_ACC = 1
MODE_HIGH_ACC = 2
MODE_NAMES = {MODE_ALIGN: "align", MODE_NON_ACC: "non-acc", MODE_LOW_ACC: "low-acc", MODE_HIGH_ACC: "high-acc"}

# ---- status codes returned by process_imu ----
ST_OK = 0
ST_ALIGNING = 1
ST_ALIGNED = 2
ST_GAP = 3  # accepted, but the time step was too long to integrate: attitude held, covariance grown
ST_SKIP_NONFINITE = -1
ST_SKIP_SATURATED = -2
ST_SKIP_TIME = -3
ST_HELD = 4  # accepted but held one sample by the spike test (spike.py): its output comes with the next sample's
ST_SKIP_SPIKE = -4  # a single-sample spike (spike.py): skipped
ST_REINIT = 5  # the state or P went non-finite: re-initialised from the sensors (covariance.py), nothing emitted

RING_N = 512  # option gnss_accel: ring entries (t, ∫C f dt N, E, D), one at most every RING_DT_S
RING_DT_S = 0.01
N_WORK = 13  # rows of the work space (see akf.W_*)

_F = "f8"
STATE_FIELDS = [
    # attitude and the error-state filter (eq. 9): q_nb of the IMU board, P, Ĝ_b (rad/s), Ĝ_s
    ("q", _F, 4), ("P", _F, (9, 9)), ("gb", _F, 3), ("gs", _F, 3),
    ("work", _F, (N_WORK, 9)),  # scratch of the hot path (no allocation): not state, reset needs nothing
    # time and the epoch's outputs
    ("aligned", _F), ("have_t", _F), ("t_last", _F),  # time of the last accepted IMU sample, s
    ("dt_last", _F),  # the last IMU step (capped at max_dt_s; after a gap the last normal one), s
    ("dt_nom", _F),  # the last normal IMU step, s
    ("alpha", _F), ("mode", _F),  # dynamic scalar α (m/s²) and adaptive mode of the epoch
    ("R", _F, 3),  # R diagonal (δf_N, δf_E, δψ) used at the last epoch
    # the sensor noise in use (noise.py): the params' values, or measured at rest (option noise_from_rest)
    ("arw2", _F),  # gyro angle random walk², rad²/s (Q_a, eq. 22)
    ("sa2", _F, 3),  # accelerometer variance per body axis, (m/s²)² (eq. 24)
    ("alpha0", _F),  # non-acceleration bound √(σx²+σy²+σz²), m/s² (§3.3.2)
    ("noise_measured", _F),  # 1 once measured
    ("arw_meas", _F), ("acc_std_meas", _F, 3),  # the measured values (rad/s/√Hz, m/s²), within the bounds
    # option r_from_innovations (accel.py): exponentially windowed mean of the δf innovations², (m/s²)²
    ("nu2", _F, 2), ("nu2_set", _F),
    ("head_res", _F),  # last heading residual δψ, rad (eq. 18)
    ("t_mag_prev", _F),  # option r_reference_rate_hz: IMU time of the previous heading epoch, s (nan = none yet)
    ("w", _F, 3),  # last corrected body rate, rad/s
    # the magnetometer sample waiting for the next IMU epoch (gauss)
    ("mag_pending", _F), ("mag", _F, 3),
    # counters
    ("n_imu", _F), ("n_mag", _F), ("skip_nonfinite", _F), ("skip_saturated", _F), ("skip_time", _F),
    ("skip_mag", _F), ("imu_gaps", _F), ("n_head_upd", _F), ("n_gated", _F),
    # guard.py: time without an accepted δf pair / heading row (s), recoveries, epochs with a bounded Ĝ_b or Ĝ_s
    ("acc_rej_t", _F), ("head_rej_t", _F), ("n_recover", _F), ("n_bounded", _F),
    # alignment accumulators (align.py)
    ("al_n", _F), ("al_t0", _F), ("al_acc", _F, 3), ("al_nmag", _F), ("al_gyr", _F, 3),
    ("al_gyr2", _F, 3), ("al_acc2", _F, 3),
    ("al_mlast", _F, 3),  # the window's latest magnetometer sample, gauss
    # option rest_bias (rest.py)
    ("rest_t0", _F), ("rest", _F), ("n_rest_upd", _F),
    ("f_ref", _F),  # |f| at rest, m/s²: the still alignment window's, else g
    # option mag_reject (magrej.py)
    ("mag_ref_norm", _F), ("mag_ref_dip", _F), ("mag_dist", _F), ("mag_dist_t0", _F), ("n_mag_rej", _F),
    ("mag_cand", _F, 2), ("mag_cand_n", _F),  # candidate new field: mean norm (gauss) and dip (rad), samples
    ("mag_ok_t0", _F),  # start of the undisturbed stretch after a disturbance, s (nan: disturbed now)
    ("mag_ref0_norm", _F), ("mag_ref0_dip", _F), ("mag_soft_var", _F), ("n_mag_soft", _F),  # the first field;
    #   the epoch's extra heading variance (rad²); samples used de-weighted
    # option acc_lowpass_s (lowpass.py): low-passed C f^b in n_c, m/s²
    ("alp", _F, 3), ("alp_set", _F),
    # option gnss_accel (gnss.py): ∫ C_b^{nc} f^b dt (m/s, in n_c), its ring, the pending and previous GNSS velocity
    ("vcum", _F, 3), ("ring_head", _F), ("ring_count", _F), ("ring_t_last", _F), ("ring", _F, (RING_N, 4)),
    ("n_gnss", _F), ("skip_gnss", _F), ("n_gnss_upd", _F), ("gnss_pend", _F), ("gnss_t", _F), ("gnss_v", _F, 3),
    ("gnss_have_prev", _F), ("gnss_t_prev", _F), ("gnss_v_prev", _F, 3),
    ("gnss_t_used", _F),  # IMU time of the last GNSS-compensated update, s
    # gnss.py: trust in GNSS (windowed d² of the pairs, rejected since), counters
    ("gnss_nis", _F), ("gnss_bad", _F), ("gnss_bad_t0", _F), ("n_gnss_rej", _F), ("n_gnss_distrust", _F),
    ("gnss_streak", _F),  # pairs rejected in a row
    ("gnss_sacc", _F),  # the receiver's speed accuracy of the pending sample, m/s
    # the epoch's innovations: Σ d² and its degrees of freedom (sim/consistency.py's NIS)
    ("nis_acc", _F), ("nis_dof", _F),
    # covariance.py: re-initialisations after a non-finite state, P repairs (floors, ceilings, not PD)
    ("n_reinit", _F), ("n_p_repair", _F), ("n_epoch", _F),
    # what the pilot is told (estimator.likely_cause): IMU time of the last GNSS rejection, IMU gap, bad sample, s
    ("t_gnss_rej", _F), ("t_gap", _F), ("t_badsample", _F),
    # spike.py: the last accepted raw sample and a held suspect
    ("raw_g", _F, 3), ("raw_a", _F, 3), ("have_raw", _F), ("sp_hold", _F), ("sp_t", _F), ("sp_g", _F, 3),
    ("sp_a", _F, 3), ("skip_spike", _F),
    # notch.py: the ring of raw rates, the bins' power (scratch), each axis's notch (Hz, 0 = none), its biquad
    ("nt_ring", _F, (128, 3)), ("nt_head", _F), ("nt_count", _F), ("nt_since", _F), ("nt_pow", _F, 64),
    ("nt_f", _F, 3), ("nt_coef", _F, (3, 5)), ("nt_mem", _F, (3, 4)), ("n_notch", _F),
    ("nt_win", _F, 128), ("nt_x", _F, 128),  # the Hann window; the windowed axis (scratch)
]
STATE_DTYPE = np.dtype(STATE_FIELDS, align=True)

COEF_FIELDS = [
    ("g", _F),  # gravity, m/s² (eqs. 1, 17, 25)
    ("strategy", _F),  # STRAT_*
    # process noise Q (eq. 22)
    ("arw2", _F),  # gyro angle random walk², rad²/s
    ("rrw2", _F),  # gyro rate random walk², rad²/s³
    ("sfs2", _F),  # scale-factor stability², 1/s
    # measurement noise R (eqs. 23–24) and its adaptation (eqs. 25–27)
    ("sa2", _F, 3),  # accelerometer variance per body axis, (m/s²)²
    ("spsi2", _F),  # compass heading variance, rad²
    ("alpha0", _F),  # non-acceleration bound √(σx²+σy²+σz²), m/s² (§3.3.2)
    ("k", _F),  # additive-noise scale k (eq. 26)
    ("th_acc", _F),  # Th_acc, m/s² (eqs. 26/27)
    ("th_l", _F),  # Th_L, R in high-acceleration mode (eq. 27)
    ("alpha_mode", _F),  # α: 0 | |f| − g | (eq. 25), 1 |C f − (0, 0, −g)|
    ("decl", _F),  # magnetic declination, rad (east positive)
    ("mag_noise", _F),  # magnetometer noise per axis, gauss: heading σ = atan(mag_noise / |H_h|) (0 = compass_std)
    ("wie", _F, 3),  # earth rate in NED, rad/s (zero when disabled)
    # initial alignment and P0
    ("align_win", _F), ("align_bias", _F), ("align_gyr_std", _F), ("align_acc_std", _F),  # s, 0/1, rad/s, m/s²
    ("p0_tilt2", _F), ("p0_head2", _F), ("p0_bias2", _F), ("p0_scale2", _F),  # rad², rad², (rad/s)², 1
    # sample checks
    ("gyr_range", _F), ("acc_range", _F),  # rad/s, m/s²: at or above is saturated
    ("mag_min", _F), ("mag_max", _F),  # gauss: accepted magnetometer norm range
    ("max_dt", _F),  # s: longer IMU steps are gaps
    # heading row
    ("head_min_horiz", _F),  # minimum horizontal field fraction |H_h|/|H| for a heading update
    ("head_tilt", _F),  # tilt that levels the field: 0 accelerometer (eq. 2), 1 the filter's attitude
    ("head_hi", _F),  # option heading_in_high_acc: 1 = the heading row stays on in high-acc mode (adaptive.py)
    ("head_rate", _F),  # option heading_rate_aware: 1 = the heading R scales with the magnetometer interval
    # innovation gates, σ (0 = off)
    ("acc_gate", _F), ("head_gate", _F), ("gnss_gate", _F),
    # guard.py: recovery after this long rejected (s, 0 = off); bounds of Ĝ_b (rad/s) and Ĝ_s (0 = none)
    ("recovery_s", _F), ("gb_max", _F), ("gs_max", _F),
    # option rest_bias
    ("rest_bias", _F), ("rest_gyr", _F), ("rest_acc", _F), ("rest_time", _F), ("rest_r", _F),  # 0/1, rad/s,
    #                                                           m/s², s, (rad/s)²
    # option mag_reject
    ("mag_reject", _F), ("mag_norm_thr", _F), ("mag_dip_thr", _F), ("mag_new_field", _F),  # 0/1, 1, rad, s
    ("mag_soft_max", _F),  # rad (0 = off)
    # option acc_lowpass_s
    ("acc_lp", _F),  # time constant, s (0 = off)
    ("alpha_lp", _F),  # 1: α from the low-passed force (option alpha_lowpass)
    # option noise_from_rest: bounds of the measured noise
    ("noise_from_rest", _F), ("arw_min", _F), ("arw_max", _F), ("acc_std_min", _F), ("acc_std_max", _F),  # 0/1,
    #                                                                    rad/s/√Hz, rad/s/√Hz, m/s², m/s²
    # option r_from_innovations
    ("r_innov", _F), ("r_innov_tau", _F), ("r_innov_max", _F),  # 0/1, window time constant s, ceiling (m/s²)²
    # option r_reference_rate_hz (ratescale.py)
    ("r_ref_dt", _F),  # 1 / reference rate, s (0 = off: R per sample, the paper)
    # option gnss_accel
    ("gnss", _F), ("gnss_lag", _F), ("gnss_r", _F), ("gnss_timeout", _F), ("gnss_max_dt", _F),  # 0/1, s,
    #                                                                              (m/s²)², s, s
    ("gnss_nis_tau", _F), ("gnss_nis_max", _F), ("gnss_resume_s", _F), ("gnss_sacc_max", _F),  # s, d²/dof, s, m/s
    # heading row: 1 = it may correct the tilt too (full gain); 0 = the tilt is a consider state (Schmidt)
    ("head_tilt_upd", _F),
    # covariance.py: the random walk of the unknown rate over an IMU gap (rad/s/√s); variance floors and ceilings
    ("gap_rate_walk", _F), ("p_att_min", _F), ("p_tilt_max", _F), ("p_head_max", _F),  # rad/s, rad², rad², rad²
    # spike.py: a jump this large and straight back is a spike (0 = off)
    ("spike_gyr", _F), ("spike_acc", _F),  # rad/s, m/s²
    ("rot_noise", _F),  # predict.py: 1σ of each step's rotation as a fraction of it
    ("notch_ratio", _F), ("notch_max_rate", _F),  # notch.py: a line this many times the median bin (0 = off); Hz
]
COEF_DTYPE = np.dtype(COEF_FIELDS, align=True)

# ---- batch output columns (one row per IMU sample) ----
I_STATUS = 0
I_MODE = 1
I_ALPHA = 2
I_GB = 3  # 3..5 gyro bias estimate, rad/s
I_PDIAG = 6  # 6..14 diag(P)
I_RECOV = 15  # recoveries so far (guard.py)
I_POFF = 16  # 16..18 P_NE, P_ND, P_ED (the attitude block's cross terms)
I_NIS = 19  # Σ d² of the epoch's innovations (used or gated)
I_NDOF = 20  # ... and their degrees of freedom
I_CAUSE = 21  # cause.py's bits: what we can see that explains a disagreement with the autopilot
N_INFO = 22


def new_state() -> np.recarray:
    """A zeroed FilterState (a 1-element record array; the kernel works on ``state[0]``)."""
    return np.zeros(1, dtype=STATE_DTYPE).view(np.recarray)


def new_coefficients() -> np.recarray:
    return np.zeros(1, dtype=COEF_DTYPE).view(np.recarray)
