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
2.38° per sample.  A σ from ``compass_noise_gauss`` (an autopilot's EKF noise) is per sample as that EKF fuses it
and is not scaled.
"""
from __future__ import annotations

import math

from ._jit import njit
from .state import MODE_HIGH_ACC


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
def mag_interval(st):
    """The IMU-clock interval since the previous magnetometer epoch (s, capped to [IMU step, 1 s]; the alignment's
    magnetometer samples count as epochs; the IMU step when there was none); moves the interval's start to now."""
    t = st.t_last
    dtm = st.dt_last
    if math.isfinite(st.t_mag_prev):
        dtm = min(max(t - st.t_mag_prev, st.dt_last), 1.0)
    st.t_mag_prev = t
    return dtm
