"""Option ``r_reference_rate_hz``: rate-aware R (not in the paper).

The paper gives R (eqs. 23–24, 26) as per-sample variances at its MTi's 100 Hz.  A per-sample R applied at every
epoch makes the filter's correction time constants depend on the sampling rate: the same σ's trust the
accelerometer 3× more at 285 Hz than at 100 Hz and 4× less at 25 Hz.  With this option the σ's are per-sample
values *at the reference rate*, and each epoch uses R · (Δt_ref / Δt) — the discrete form of one measurement-noise
spectral density, R_c = R Δt_ref (Gelb 1974, §4.3: R_k = R_c / Δt for a sampled continuous measurement).  The
scaling itself is applied where R is made (``adaptive.adaptive_r``, ``adaptive.heading_variance``); this module
keeps the interval bookkeeping.  The δf
rows scale with the IMU step, so the tilt correction's time constant in s is the same at 4 Hz telemetry and at
400 Hz.  Eq. 27's Th_L is not scaled.  With option ``heading_rate_aware`` the heading row's compass_std_deg is
per sample at the reference rate too, R × Δt_ref / Δt_mag over the magnetometer interval (``mag_interval``;
heading.py applies it): the heading's time constant is then in seconds as well (BROAD's magnetometer runs at
286 Hz, an ArduPilot log's at 10 Hz).  On BROAD, leave-one-out over the default's grid, it measured 2.29° against
2.38° per sample.  A σ from ``compass_noise_gauss`` (an autopilot's EKF noise) is per sample at that EKF's nominal
10 Hz (``EKF_MAG_INTERVAL_S``) and scales with the magnetometer interval the same way (``adaptive.heading_variance``).
"""
from __future__ import annotations

import math

from ._jit import njit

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
def mag_interval(st):
    """The IMU-clock interval since the previous magnetometer epoch (s, capped to [IMU step, 1 s]; the alignment's
    magnetometer samples count as epochs; the IMU step when there was none); moves the interval's start to now."""
    t = st.t_last
    dtm = st.dt_last
    if math.isfinite(st.t_mag_prev):
        dtm = min(max(t - st.t_mag_prev, st.dt_last), 1.0)
    st.t_mag_prev = t
    return dtm
