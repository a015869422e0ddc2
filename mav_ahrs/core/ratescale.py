"""Option ``r_reference_rate_hz``: rate-aware R (not in the paper).

The paper gives R (eqs. 23–24, 26) as per-sample variances at its MTi's 100 Hz.  A per-sample R applied at every
epoch makes the filter's correction time constants depend on the sampling rate: the same σ's trust the
accelerometer 3× more at 285 Hz than at 100 Hz and 4× less at 25 Hz.  With this option the σ's are per-sample
values *at the reference rate*, and each epoch uses R · (Δt_ref / Δt) — the discrete form of one measurement-noise
spectral density, R_c = R Δt_ref (Gelb 1974, §4.3: R_k = R_c / Δt for a sampled continuous measurement).  The δf
rows scale with the IMU step, so the tilt correction's time constant in s is the same at 4 Hz telemetry and at
400 Hz.  Eq. 27's Th_L is not scaled.  With option ``heading_rate_aware`` the heading row's compass_std_deg is
per sample at the reference rate too, R × Δt_ref / Δt_mag over the magnetometer interval (``mag_interval``;
heading.py applies it): the heading's time constant is then in seconds as well (BROAD's magnetometer runs at
286 Hz, an ArduPilot log's at 10 Hz).  On BROAD, leave-one-out over the default's grid, it measured 2.29° against
2.38° per sample.  A σ from ``compass_noise_gauss`` (an autopilot's EKF noise) is per sample at that EKF's nominal
10 Hz (``EKF_MAG_INTERVAL_S``) and scales with the magnetometer interval the same way (``heading_r``).
"""
from __future__ import annotations

import math

from ._jit import njit
from .state import MODE_HIGH_ACC

# option r_reference_rate_hz (FilterState fields this module owns; core/state.py collects them)
STATE_FIELDS = [
    ("t_mag_prev", "f8"),  # IMU time of the previous heading epoch, s (nan = none yet)
]
# coefficients (Coefficients fields this module owns): 1 / the reference rate, s (0 = off: R per sample, the
# paper)
COEF_FIELDS = [("r_ref_dt", "f8")]

# ArduPilot's EKF fuses the compass at a nominal 10 Hz (NavEKF2/3_core::readMagData: "do not accept new compass data
# faster than 14Hz (nominal rate is 10Hz)"): its magnetometer noise is a per-sample value at that rate
EKF_MAG_INTERVAL_S = 0.1


@njit
def scale_accel_r(st, co):
    """R[0], R[1] (δf rows) × Δt_ref / Δt for the epoch's IMU step."""
    if st.mode == MODE_HIGH_ACC:
        return
    dt = st.dt_last
    if dt > 0.0:
        s = co.r_ref_dt / dt
        st.R[0] *= s
        st.R[1] *= s


@njit
def heading_r(st, co, h_horiz, dt_mag):
    """The heading row's R for this epoch: R[2] (eq. 23, or 26) as adaptive.py set it, unless eq. 27's Th_L keeps the
    row off.  With ``compass_noise_gauss`` σ its compass part becomes σ_ψ² = atan(σ / |H_h|)² (``h_horiz`` = |H_h|,
    gauss) × EKF_MAG_INTERVAL_S / Δt_mag; else with ``heading_rate_aware`` all of it × Δt_ref / Δt_mag."""
    r = st.R[2]
    if r >= co.th_l:
        return r
    if co.mag_noise > 0.0:  # σ in gauss: the heading σ on this sample's horizontal field
        sp = math.atan(co.mag_noise / h_horiz)
        return r - co.spsi2 + sp * sp * (EKF_MAG_INTERVAL_S / dt_mag)
    if co.head_rate != 0.0 and co.r_ref_dt > 0.0:  # per sample at the reference rate
        return r * (co.r_ref_dt / dt_mag)
    return r


@njit
def mag_interval(st):
    """The IMU-clock interval since the previous magnetometer epoch (s, capped to [IMU step, 1 s]; the alignment's
    magnetometer samples count as epochs; the IMU step when there was none); moves the interval's start to now."""
    t = st.t_last
    dtm = st.dt_last
    if math.isfinite(st.t_mag_prev):
        dtm = min(max(t - st.t_mag_prev, st.dt_last), 1.0)
    st.t_mag_prev = t
    return dtm
