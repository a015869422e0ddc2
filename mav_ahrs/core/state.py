"""The kernel's data by name: the filter state, the coefficients and the batch output columns.

numba compiles record (structured) types, so the hot path reads ``st.P``, ``st.alpha`` or ``co.th_acc`` instead
of hand-numbered indices.  ``FilterState`` holds *all* mutable filter state (vqf's state object) and the work
space; ``Coefficients`` the values derived once from ``Params`` (``params.derive_coefficients``).  The record is
grouped by concern: the core filter's fields here (``CORE_FIELDS``), each option's in its own module
(``STATE_FIELDS`` beside its code, collected in ``OWNERS`` order).  Counters and flags are float64 like everything
else (the record is one flat block of doubles, which numba compiles as one record type).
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


def valid_status(status):
    """Rows that are real filter outputs (an array of ST_* codes): sample accepted and filter aligned; not
    ST_ALIGNING, ST_HELD, ST_REINIT nor a skipped sample."""
    return (status == ST_OK) | (status == ST_ALIGNED) | (status == ST_GAP)

RING_N = 512  # option gnss_accel: ring entries (t, ∫C f dt N, E, D), one at most every RING_DT_S
RING_DT_S = 0.01
N_WORK = 14  # rows of the work space (see kalman.W_*)

_F = "f8"
# The core filter's own state.  Each option's state is declared in its own module (``STATE_FIELDS`` there, beside the
# code that uses it) and collected below, in ``OWNERS`` order: adding an option touches its module, its params
# section (params.py: the dataclass and ``derive_coefficients``) and the one line in akf.py that calls it.
CORE_FIELDS = [
    # attitude and the error-state filter (eq. 9): q_nb of the IMU board, P, Ĝ_b (rad/s), Ĝ_s
    ("q", _F, 4), ("P", _F, (9, 9)), ("gb", _F, 3), ("gs", _F, 3),
    # time and the epoch's outputs
    ("aligned", _F), ("have_t", _F), ("t_last", _F),  # time of the last accepted IMU sample, s
    ("dt_last", _F),  # the last IMU step (capped at max_dt_s; after a gap the last normal one), s
    ("dt_nom", _F),  # the last normal IMU step, s
    ("alpha", _F), ("mode", _F),  # dynamic scalar α (m/s²) and adaptive mode of the epoch
    ("R", _F, 3),  # R diagonal (δf_N, δf_E, δψ) used at the last epoch
    ("head_res", _F),  # last heading residual δψ, rad (eq. 18)
    ("w", _F, 3),  # last corrected body rate, rad/s
    ("nis_acc", _F), ("nis_dof", _F),  # the epoch's innovations: Σ d² and its degrees of freedom (the NIS)
    # the sensor noise in use (noise.py): the params' values, or measured at rest (option noise_from_rest)
    ("arw2", _F),  # gyro angle random walk², rad²/s (Q_a, eq. 22)
    ("sa2", _F, 3),  # accelerometer variance per body axis, (m/s²)² (eq. 24)
    ("alpha0", _F),  # non-acceleration bound √(σx²+σy²+σz²), m/s² (§3.3.2)
    # the magnetometer sample waiting for the next IMU epoch (gauss)
    ("mag_pending", _F), ("mag", _F, 3),
    # counters
    ("n_imu", _F), ("n_mag", _F), ("skip_nonfinite", _F), ("skip_saturated", _F), ("skip_time", _F),
    ("skip_mag", _F), ("imu_gaps", _F), ("n_head_upd", _F), ("n_gated", _F),
    # scratch of the hot path (no allocation): not state, reset needs nothing
    ("work", _F, (N_WORK, 9)),
]
# the modules that own a part of the record (each its ``STATE_FIELDS``)
OWNERS = ("align", "noise", "accel", "ratescale", "guard", "rest", "magrej", "lowpass", "gnss", "gnss_lag", "covariance",
          "cause", "spike", "notch", "consider")


def _collect_state() -> tuple[list, np.dtype]:
    import importlib

    fields = list(CORE_FIELDS)
    for name in OWNERS:
        fields += importlib.import_module(f"{__package__}.{name}").STATE_FIELDS
    names = [f[0] for f in fields]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:  # pragma: no cover - a programming error, caught by any test
        raise RuntimeError(f"core/state.py: FilterState fields declared twice: {', '.join(dup)}")
    return fields, np.dtype(fields, align=True)


def __getattr__(name):
    """``STATE_FIELDS`` / ``STATE_DTYPE`` and ``COEF_FIELDS`` / ``COEF_DTYPE``: collected from the owning modules on
    first use (they import this module for its constants, so it cannot import them while it loads)."""
    if name in ("STATE_FIELDS", "STATE_DTYPE"):
        fields, dtype = _collect_state()
        globals().update(STATE_FIELDS=fields, STATE_DTYPE=dtype)
        return globals()[name]
    if name in ("COEF_FIELDS", "COEF_DTYPE"):
        fields, dtype = _collect_coef()
        globals().update(COEF_FIELDS=fields, COEF_DTYPE=dtype)
        return globals()[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

CORE_COEF_FIELDS = [  # the core filter's coefficients; each option's are in its module (``COEF_FIELDS``)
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
    ("decl_cos", _F), ("decl_sin", _F),  # … its cosine and sine (heading.py)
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
    ("head_tilt_upd", _F),  # 1 = the heading row may correct the tilt too; 0 = the tilt is a consider state
    ("rot_noise", _F),  # predict.py: 1σ of each step's rotation as a fraction of it
]


def _collect_coef() -> tuple[list, np.dtype]:
    import importlib

    fields = list(CORE_COEF_FIELDS)
    for name in OWNERS:
        fields += getattr(importlib.import_module(f"{__package__}.{name}"), "COEF_FIELDS", [])
    return fields, np.dtype(fields, align=True)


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
I_HCON = 22  # the heading's consider variance, rad² (consider.py): the reported heading σ² is P_DD + it
I_TCON = 23  # the tilt's consider variance, rad² (consider.py): the reported tilt σ² is P_NN + P_EE + it
N_INFO = 24


def reported_tilt_var(info):
    """The reported tilt variance of info rows (N, N_INFO), rad²: P_NN + P_EE + the tilt's consider variance
    (``tilt_std_deg`` squared; consider.py)."""
    return info[:, I_PDIAG] + info[:, I_PDIAG + 1] + info[:, I_TCON]


def reported_heading_var(info):
    """The reported heading variance of info rows, rad²: P_DD + the heading's consider variance
    (``heading_std_deg`` squared)."""
    return info[:, I_PDIAG + 2] + info[:, I_HCON]


# ---- one estimate's values (``akf.snapshot``, for ``Estimator.estimate``) ----
S_Q = 0  # 0..3 the board's q_nb
S_GB = 4  # 4..6 gyro bias estimate, rad/s
S_GS = 7  # 7..9 gyro scale estimate
S_W = 10  # 10..12 the corrected body rate, rad/s
S_PDIAG = 13  # 13..21 diag(P)
S_MODE = 22
S_ALPHA = 23  # dynamic scalar α, m/s²
S_ALIGNED = 24
S_REST = 25
S_MAG_DIST = 26
S_AIDED = 27  # 1: the δf rows are GNSS-aided (gnss.gnss_aiding, with option gnss_accel)
S_RECOV = 28
S_CAUSE = 29  # cause.py's bits
S_HCON = 30  # the heading's consider variance, rad² (I_HCON)
S_TCON = 31  # the tilt's consider variance, rad² (I_TCON)
N_SNAP = 32


def new_state() -> np.recarray:
    """A zeroed FilterState (a 1-element record array; the kernel works on ``state[0]``)."""
    return np.zeros(1, dtype=__getattr__("STATE_DTYPE")).view(np.recarray)


def new_coefficients() -> np.recarray:
    return np.zeros(1, dtype=__getattr__("COEF_DTYPE")).view(np.recarray)
