"""The reported σ's consider terms (not in the paper): what the rows may have taken in that P does not know.

A Schmidt consider parameter, fully correlated from epoch to epoch, per attitude part: after rows whose residual the
state takes a share k of (K h), its σ_c ← (1 − k) σ_c + k b, with b the error those rows could be carrying.  Not in
P: the gains, and so every estimate, stay the filter's; the reported σ² is P's plus σ_c² (``state.I_TCON``,
``I_HCON``: `tilt_std_deg`, `heading_std_deg`, `AHRS_TSTD`, `AHRS_HSTD`, the NEES, the likely cause).

* **Tilt** (``tilt_rows``, after the δf rows, accel.py): b is the larger of |ν| / g, ν the pair's innovation, and
  what the rows moved the tilt by lately.  The rows take the horizontal force as the tilt's error: a sustained
  horizontal acceleration (a dash without GNSS, which eq. 25's | |f| − g | hardly sees: 3 m/s² is α = 0.45 m/s²), a
  hand's motion, the low-passed residual of ``acc_lowpass_s`` (correlated over seconds) are taken epoch after epoch
  as if independent, so P shrinks while the error they leave is a slow one.  Where ν is the tilt's own error the
  rows take it out, ν shrinks and σ_c with it; where it is an acceleration, σ_c covers what the rows put in; and as
  the tilt absorbs an acceleration ν shrinks while the error stays, which the moved tilt (the rows' corrections,
  each epoch weighting the ones before by 1 − k) still shows.  With white noise alone ν is the low-passed noise, a
  tenth of a degree.  While the GNSS span test rejects (gnss.py: GNSS and the IMU disagree, the tilt coasts on
  the gyro), σ_c is at least the tilt error that would explain the disagreement (``tilt_disagreement``): a
  receiver's manoeuvre error or a glitch, or a gyro that point-sampled vibration leads astray, cannot be told
  apart until it ends.  The GNSS pairs shrink σ_c with the tilt's variance (``tilt_shrink``); a tilt taken from the
  accelerometer clears it (``clear_tilt``: P from P0 covers it).
* **Heading** (``heading_row``, after a compass row, heading.py): b² = the field's possible bias² (magrej.bias_sd:
  the field in use against the first one) + the rows' innovation low-passed² (with ``acc_lowpass_s``, as the δf
  rows' residual): a compass error that lasts (a calibration residual that changes with the orientation, a
  disturbance inside the rejection's tolerance) is taken row after row as if independent, as the δf rows take an
  acceleration.  A yaw taken from the compass takes the field's bias (``heading_from_compass``).
"""
from __future__ import annotations

import math

from ._jit import njit

# FilterState fields this module owns (core/state.py collects them): each part's consider σ (rad), the tilt the δf
# rows moved lately (rad, Ψ_N and Ψ_E), the heading rows' innovation low-passed (rad)
STATE_FIELDS = [("tilt_con_sd", "f8"), ("tilt_moved", "f8", 2), ("head_con_sd", "f8"), ("head_nu_lp", "f8")]


@njit
def clear_tilt(st):
    st.tilt_con_sd = 0.0
    st.tilt_moved[0] = 0.0
    st.tilt_moved[1] = 0.0


@njit
def clear(st):
    clear_tilt(st)
    st.head_con_sd = 0.0
    st.head_nu_lp = 0.0


@njit
def tilt_rows(st, k, nu_n, nu_e, g, dx0, dx1):
    """After the δf pair: ``k`` the tilt's share of its residual (K h, the mean of the two rows), (``nu_n``,
    ``nu_e``) its innovation (m/s²), (``dx0``, ``dx1``) the tilt correction the pair made (rad)."""
    k = min(max(k, 0.0), 1.0)
    m = st.tilt_moved
    m[0] = (1.0 - k) * m[0] + dx0
    m[1] = (1.0 - k) * m[1] + dx1
    b = max(math.sqrt(nu_n * nu_n + nu_e * nu_e) / g, math.sqrt(m[0] * m[0] + m[1] * m[1]))
    st.tilt_con_sd = (1.0 - k) * st.tilt_con_sd + k * min(b, 0.5 * math.pi)  # no tilt σ beyond a quarter turn


@njit
def tilt_disagreement(st, nu_n, nu_e, g):
    """While GNSS and the IMU disagree (a span test rejecting, gnss.py) the tilt coasts on the gyro and either side
    may be wrong: σ_c covers the tilt error that would explain the span's residual (ν_N, ν_E) (m/s²), |ν| / g (the
    relation the span test's "GNSS is right" rule grows P by)."""
    b = min(math.sqrt(nu_n * nu_n + nu_e * nu_e) / g, 0.5 * math.pi)
    if b > st.tilt_con_sd:
        st.tilt_con_sd = b


@njit
def tilt_shrink(st, ptilt_before):
    """After rows that do not carry the acceleration (the GNSS pairs): σ_c × (P_NN + P_EE after / before)."""
    after = st.P[0, 0] + st.P[1, 1]
    if ptilt_before > 0.0 and after < ptilt_before:
        st.tilt_con_sd *= after / ptilt_before


@njit
def heading_row(st, co, k, nu, dt_mag):
    """After a compass row with gain ``k`` on the heading (K_D), innovation ``nu`` (rad), ``dt_mag`` s since the
    last compass sample."""
    if co.acc_lp > 0.0:
        a = dt_mag / (co.acc_lp + dt_mag)
        st.head_nu_lp += a * (nu - st.head_nu_lp)
    k = min(abs(k), 1.0)
    mb = st.mag_bias_sd
    b = abs(st.head_nu_lp) if mb == 0.0 else math.sqrt(mb * mb + st.head_nu_lp * st.head_nu_lp)
    st.head_con_sd = (1.0 - k) * st.head_con_sd + k * min(b, math.pi)  # no heading σ beyond half a turn


@njit
def heading_from_compass(st):
    """The yaw is the compass's now: its field's possible bias, and no innovation history (it was against another
    yaw)."""
    st.head_con_sd = min(st.mag_bias_sd, math.pi)
    st.head_nu_lp = 0.0


@njit
def tilt_var(st):
    """The tilt's consider variance, rad² (``state.I_TCON``)."""
    return st.tilt_con_sd * st.tilt_con_sd


@njit
def heading_var(st):
    """The heading's consider variance, rad² (``state.I_HCON``)."""
    return st.head_con_sd * st.head_con_sd
