"""Single-sample spikes (not in the paper): a sample that jumps and comes straight back is not physics.

A gyro sample whose rate differs from the last accepted one by more than ``sensor.spike_gyro_rad_s`` (or an
accelerometer sample by more than ``spike_acc_m_s2``) is held, not used.  The next sample decides:
* back within half that jump of the sample before — the held one was a spike, counted (``skipped_spike``): a gyro
  spike skips the sample (the next step integrates over both intervals); an accelerometer spike alone keeps the
  sample's rate and replaces its specific force by the one before (a tap must not cost the gyro integration);
* anything else — the rate really changed (a flip's onset, an impact that lasted): the held sample is used first,
  then the new one, one sample late.
A real rotation therefore always passes; only an out-and-back of one sample is removed.  A 30 rad/s spike on a
gyro at rest is 30 rad/s of angular acceleration × Δt: at 400 Hz 12 000 rad/s², physically impossible one sample
later, and it would have turned the attitude by 30 Δt rad (4° at 400 Hz, 69° at 25 Hz).
"""
from __future__ import annotations

import math

from ._jit import njit

# the last accepted raw sample and a held suspect (FilterState fields this module owns; core/state.py collects
# them)
STATE_FIELDS = [
    ("raw_g", "f8", 3), ("raw_a", "f8", 3), ("have_raw", "f8"), ("sp_hold", "f8"), ("sp_t", "f8"), ("sp_g", "f8", 3),
    ("sp_a", "f8", 3), ("skip_spike", "f8"),
]
# coefficients (Coefficients fields this module owns): a jump this large and straight back is a spike (rad/s,
# m/s²; 0 = off)
COEF_FIELDS = [("spike_gyr", "f8"), ("spike_acc", "f8")]


@njit
def _dist(x0, x1, x2, ref):
    """|x − ref| of a 3-vector given as scalars."""
    return math.sqrt((x0 - ref[0]) ** 2 + (x1 - ref[1]) ** 2 + (x2 - ref[2]) ** 2)


@njit
def jump(st, co, gx, gy, gz, ax, ay, az):
    """Does this sample jump beyond the thresholds from the last accepted one?  (False before the first.)"""
    if st.have_raw == 0.0:
        return False
    if co.spike_gyr > 0.0 and _dist(gx, gy, gz, st.raw_g) > co.spike_gyr:
        return True
    return co.spike_acc > 0.0 and _dist(ax, ay, az, st.raw_a) > co.spike_acc


@njit
def came_back(st, co, gx, gy, gz, ax, ay, az):
    """With a sample held: 0 when this one is not back near the sample before the held one (the held one is real),
    1 when the held one was a gyro spike (or both), 2 when only its accelerometer spiked."""
    dhg = _dist(st.sp_g[0], st.sp_g[1], st.sp_g[2], st.raw_g)  # the held sample's jumps
    dha = _dist(st.sp_a[0], st.sp_a[1], st.sp_a[2], st.raw_a)
    gyro_spike = co.spike_gyr > 0.0 and dhg > co.spike_gyr
    acc_spike = co.spike_acc > 0.0 and dha > co.spike_acc
    if gyro_spike and _dist(gx, gy, gz, st.raw_g) > 0.5 * dhg:
        return 0
    if acc_spike and _dist(ax, ay, az, st.raw_a) > 0.5 * dha:
        return 0
    return 1 if gyro_spike else 2


@njit
def hold(st, t, gx, gy, gz, ax, ay, az):
    st.sp_hold = 1.0
    st.sp_t = t
    st.sp_g[0], st.sp_g[1], st.sp_g[2] = gx, gy, gz
    st.sp_a[0], st.sp_a[1], st.sp_a[2] = ax, ay, az


@njit
def remember(st, gx, gy, gz, ax, ay, az):
    """The last accepted raw sample."""
    st.raw_g[0], st.raw_g[1], st.raw_g[2] = gx, gy, gz
    st.raw_a[0], st.raw_a[1], st.raw_a[2] = ax, ay, az
    st.have_raw = 1.0
