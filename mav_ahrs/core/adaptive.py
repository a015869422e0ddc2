"""Adaptive R (§3.3.2): the dynamic scalar α, the modes and R of eqs. 23–27, and the three strategies.  The one place
the epoch's measurement noise is made (``adaptive_r`` for all three rows, ``heading_variance`` for the heading row's
per-sample compass part); the GNSS rows' own R is ``gnss.py``'s."""
from __future__ import annotations

import math

from ._jit import njit
from .ratescale import EKF_MAG_INTERVAL_S
from .state import MODE_HIGH_ACC, MODE_LOW_ACC, MODE_NON_ACC, STRAT_LIWANG2013, STRAT_MUNGUIA2011, STRAT_WANG2004


@njit
def dynamic_scalar(co, fn, fe, fd, fnorm):
    """α (m/s²): | |f^b| − g | (eq. 25), or with ``dynamic_scalar: residual`` |C_b^{nc} f^b − (0, 0, −g)|, which
    also sees horizontal accelerations."""
    g = co.g
    if co.alpha_mode != 0.0:
        return math.sqrt(fn * fn + fe * fe + (fd + g) * (fd + g))
    return abs(fnorm - g)  # eq. 25 read as | |f^b| − g |


@njit
def accel_variance_nav(C, sa2):
    """σ_fN², σ_fE² = diag(C Σ_b Cᵀ)[N, E] (eq. 24) for per-axis body variances Σ_b = diag(sa2)."""
    sa0, sa1, sa2 = sa2[0], sa2[1], sa2[2]
    rn0 = C[0, 0] * C[0, 0] * sa0 + C[0, 1] * C[0, 1] * sa1 + C[0, 2] * C[0, 2] * sa2
    re0 = C[1, 0] * C[1, 0] * sa0 + C[1, 1] * C[1, 1] * sa1 + C[1, 2] * C[1, 2] * sa2
    return rn0, re0


@njit
def adaptive_r(alpha, rn0, re0, rpsi0, alpha0, co, out, acc_scale=1.0):
    """R diagonal (δf_N, δf_E, δψ) into ``out`` and the mode for the dynamic scalar α (§3.3.2), with ``alpha0`` the
    non-acceleration bound √(σx²+σy²+σz²).  Returns the mode.  This is where the epoch's R is made, once: the δf
    rows are then multiplied by ``acc_scale`` (option ``r_reference_rate_hz``: Δt_ref / Δt, ``ratescale.py``) unless
    eq. 27's Th_L holds them off; the heading row's compass part is ``rpsi0`` (0 when the compass σ comes from a
    magnetometer noise in gauss: ``heading_variance`` adds it from the sample's own field).

    liwang2013 (AKF_III): α ≤ √(σx²+σy²+σz²): R of eqs. 23–24; ≤ Th_acc: eq. 26 (+kα², +kα², +k(α/g)²);
      above: eq. 27, R = Th_L I (gain ≈ 0, stand-alone SINS); with option ``heading_in_high_acc`` and
      ``heading_tilt: filter`` the heading row keeps eq. 23's compass variance there (the paper drops it because
      eq. 2's accelerometer tilt, which levels the field, is wrong under acceleration; the filter's own is not).
    wang2004 (AKF_I): the accelerometer rows switched off above Th_acc (R = Th_L), else eqs. 23–24; the heading row
      keeps the static compass variance whatever the dynamics ("heading not considered").
    munguia2011 (AKF_II): additive kα² on the accelerometer rows at every epoch (no bound, no cut-off); heading
      row static.
    fixed: eqs. 23–24 always.
    """
    strat = int(co.strategy)
    k = co.k
    th = co.th_acc
    thl = co.th_l
    g = co.g
    out[0], out[1], out[2] = rn0, re0, rpsi0
    mode = MODE_NON_ACC
    if strat == STRAT_LIWANG2013:
        if alpha > th:
            mode = MODE_HIGH_ACC
            out[0], out[1], out[2] = thl, thl, thl  # eq. 27
            if co.head_hi != 0.0 and co.head_tilt != 0.0:  # option heading_in_high_acc (with heading_tilt:
                # filter): an acceleration does not disturb the compass,
                out[2] = rpsi0  # only eq. 2's levelling; levelled with the filter's tilt, eq. 23's variance
        elif alpha > alpha0:
            mode = MODE_LOW_ACC
            a2 = k * alpha * alpha  # eq. 26
            out[0] = rn0 + a2
            out[1] = re0 + a2
            out[2] = rpsi0 + k * (alpha / g) * (alpha / g)
    elif strat == STRAT_WANG2004:
        if alpha > th:
            mode = MODE_HIGH_ACC
            out[0], out[1] = thl, thl
    elif strat == STRAT_MUNGUIA2011:
        a2 = k * alpha * alpha  # additive at every epoch: no bound, no cut-off
        out[0] = rn0 + a2
        out[1] = re0 + a2
        if alpha > alpha0:
            mode = MODE_LOW_ACC
    if mode != MODE_HIGH_ACC:  # per-sample σ's at the reference rate (ratescale.py); Th_L is not scaled
        out[0] *= acc_scale
        out[1] *= acc_scale
    return mode


@njit
def heading_variance(st, co, h_horiz2, dt_mag):
    """The heading row's R for this epoch, from ``adaptive_r``'s R[2] (eq. 23, or 26; eq. 27's Th_L keeps the row
    off): with a magnetometer noise σ in gauss (``compass_noise_gauss``, the autopilot's EKF) its compass part is
    σ_ψ² = atan(σ / |H_h|)² (``h_horiz2`` = |H_h|², gauss²) per sample at the EKF's nominal 10 Hz, × 0.1 s / Δt_mag;
    else with ``heading_rate_aware`` all of it × Δt_ref / Δt_mag (``ratescale.py``)."""
    r = st.R[2]
    if r >= co.th_l:
        return r
    if co.mag_noise > 0.0:  # σ in gauss: the heading σ on this sample's horizontal field (R[2] has no compass part)
        sp = math.atan(co.mag_noise / math.sqrt(h_horiz2))
        return r + sp * sp * (EKF_MAG_INTERVAL_S / dt_mag)
    if co.head_rate != 0.0 and co.r_ref_dt > 0.0:  # per sample at the reference rate
        return r * (co.r_ref_dt / dt_mag)
    return r
