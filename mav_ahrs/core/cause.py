"""What we can see that explains an attitude unlike the autopilot's (not in the paper): a bit per likely cause,
from the kernel's own state, for the live STATUSTEXT (``estimator.likely_cause``) and the fleet's events
(``state.I_CAUSE`` per batch row) alike."""
from __future__ import annotations

from ._jit import njit
from .consider import tilt_var

# IMU time of the last GNSS rejection, IMU gap, bad sample, s (FilterState fields this module owns;
# core/state.py collects them)
STATE_FIELDS = [("t_gnss_rej", "f8"), ("t_gap", "f8"), ("t_badsample", "f8")]

CAUSE_WINDOW_S = 10.0  # an event this recent (IMU time) is a likely cause
CAUSE_GAP = 1  # an IMU gap (a step longer than timing.max_dt_s)
CAUSE_GNSS = 2  # GNSS rejected: a pair gated, a receiver that reports a poor speed accuracy, GNSS distrusted
CAUSE_MAG = 4  # the compass disturbed (option mag_reject)
CAUSE_VIBE = 8  # vibration or clipping: saturated or spiking samples
CAUSE_ACCEL = 16  # an acceleration the δf rows took for a tilt: their consider σ beyond P's (consider.py)
CAUSE_NAMES = ((CAUSE_GAP, "IMU gap"), (CAUSE_GNSS, "GNSS rejected"), (CAUSE_ACCEL, "unaided acceleration"),
               (CAUSE_MAG, "compass disturbed"), (CAUSE_VIBE, "vibration/clipping"))  # most telling first


@njit
def cause_bits(st, co):
    t = st.t_last
    b = 0
    if t - st.t_gap < CAUSE_WINDOW_S:
        b |= CAUSE_GAP
    if co.gnss != 0.0 and (st.gnss_bad != 0.0 or t - st.t_gnss_rej < CAUSE_WINDOW_S):
        b |= CAUSE_GNSS
    if tilt_var(st) > st.P[0, 0] + st.P[1, 1]:
        b |= CAUSE_ACCEL
    if st.mag_dist != 0.0 or st.mag_bias_sd * st.mag_bias_sd > st.P[2, 2]:  # … or the field in use is shifted by
        b |= CAUSE_MAG  # more than the heading's σ without it (magrej.bias_sd)
    if t - st.t_badsample < CAUSE_WINDOW_S:
        b |= CAUSE_VIBE
    return b


def cause_text(bits: int, max_len: int = 30) -> str:
    """The causes of ``bits``, most telling first, joined with ', ' within ``max_len`` characters."""
    out = ""
    for bit, name in CAUSE_NAMES:
        if bits & bit:
            cand = name if not out else f"{out}, {name}"
            if len(cand) > max_len:
                break
            out = cand
    return out
