"""The sensor noise the filter assumes, and option ``noise_from_rest``: measure it from the data (not in the paper).

Without the option the params' values are used (gyro ARW for Q_a of eq. 22, accelerometer σ for R of eq. 24 and
the non-acceleration bound of §3.3.2).  With it, a still alignment window measures them: per-axis sample
variances σ² of the gyro and the accelerometer.  A white rate noise of density N gives samples of variance N²/Δt
whether the sensor reports point samples filtered to its Nyquist band or Δθ/Δt averages over the interval, so
N² = mean σ_gyro² · Δt (rate-aware); the accelerometer's σ is used per sample as it is, or, with
``r_reference_rate_hz``, converted to a per-sample σ at the reference rate (σ √(Δt / Δt_ref)) like the set's.  Both are kept inside
documented bounds (``noise_arw_bounds_rad_s_sqrt_hz``, ``noise_acc_std_bounds_m_s2``): a window that was not
quite still, or a quantised sensor reading exactly constant, cannot size the filter absurdly.  A measurement raises
the set's values (a noisier IMU than the set assumes), never lowers them: the set's σ's also cover what a still
window cannot see (vibration in flight, linear accelerations).
"""
from __future__ import annotations

import math

from ._jit import njit
from .linefit import LF_V, LF_V2

# option noise_from_rest (FilterState fields this module owns; core/state.py collects them)
STATE_FIELDS = [
    ("noise_measured", "f8"),  # 1 once measured
    ("arw_meas", "f8"), ("acc_std_meas", "f8", 3),  # the measured values (rad/s/√Hz, m/s²), within the bounds
]
# coefficients (Coefficients fields this module owns): 0/1, bounds of the measured noise: rad/s/√Hz (min, max),
# m/s² (min, max)
COEF_FIELDS = [("noise_from_rest", "f8"), ("arw_min", "f8"), ("arw_max", "f8"), ("acc_std_min", "f8"),
               ("acc_std_max", "f8")]


@njit
def use_params_noise(st, co):
    """The params' noise (reset)."""
    st.arw2 = co.arw2
    for i in range(3):
        st.sa2[i] = co.sa2[i]
    st.alpha0 = co.alpha0
    st.noise_measured = 0.0


@njit
def measure_rest_noise(st, co, n, span_s):
    """From a still alignment window of ``n`` samples over ``span_s`` s (the accumulators of align.py)."""
    if n < 10.0 or span_s <= 0.0:
        return
    dt = span_s / (n - 1.0)
    g2 = 0.0
    for i in range(3):
        m = st.al_gyr[i] / n
        g2 += max(st.al_gyr2[i] / n - m * m, 0.0) * n / (n - 1.0)
    arw = math.sqrt(g2 / 3.0 * dt)
    arw = min(max(arw, co.arw_min), co.arw_max)
    st.arw_meas = arw
    st.arw2 = max(arw * arw, co.arw2)  # raise, never lower, the set's value
    s = 0.0
    for i in range(3):
        m = st.al_f[LF_V + i] / n
        sd = math.sqrt(max(st.al_f[LF_V2 + i] / n - m * m, 0.0) * n / (n - 1.0))
        if co.r_ref_dt > 0.0:
            sd *= math.sqrt(dt / co.r_ref_dt)  # rate-aware R: the set's σ is per sample at the reference rate
        sd = min(max(sd, co.acc_std_min), co.acc_std_max)
        st.acc_std_meas[i] = sd
        st.sa2[i] = max(sd * sd, co.sa2[i])  # raise, never lower, the set's value
        s += st.sa2[i]
    st.alpha0 = math.sqrt(s)
    st.noise_measured = 1.0
