"""Option ``mag_reject``: magnetic disturbance detection (not in the paper).  While the field's norm or dip is off
its reference, the heading row is skipped; a steady new field is accepted after ``mag_new_field_s``."""
from __future__ import annotations

import math

from ._jit import njit

# option mag_reject (FilterState fields this module owns; core/state.py collects them)
STATE_FIELDS = [
    ("mag_ref_norm", "f8"), ("mag_ref_dip", "f8"), ("mag_dist", "f8"), ("mag_dist_t0", "f8"), ("n_mag_rej", "f8"),
    ("mag_cand", "f8", 2), ("mag_cand_n", "f8"),  # candidate new field: mean norm (gauss) and dip (rad), samples
    ("mag_ok_t0", "f8"),  # start of the undisturbed stretch after a disturbance, s (nan: disturbed now)
    ("mag_ref0_norm", "f8"), ("mag_ref0_dip", "f8"), ("mag_soft_var", "f8"), ("n_mag_soft", "f8"),  # the first
    #   field; the epoch's extra heading variance (rad²); samples used de-weighted
    ("mag_bias_sd", "f8"),  # 1σ of the heading bias the field in use may carry (rad; consider.heading_row)
    ("mag_lp", "f8", 2), ("mag_lp_t", "f8"),  # the used field's norm (gauss) and dip (rad) low-passed, and when
    ("mag_first", "f8"),  # the first field: 0 following the field (nothing moved yet), 1 at the first rest, 2 fixed
    #   (the first rest ended, or a disturbance was seen)
]
# coefficients (Coefficients fields this module owns): 0/1, 1, rad, s; the soft limit, rad (0 = off)
COEF_FIELDS = [("mag_reject", "f8"), ("mag_norm_thr", "f8"), ("mag_dip_thr", "f8"), ("mag_new_field", "f8"),
               ("mag_soft_max", "f8")]

MAG_SETTLE_S = 1.0  # s within tolerance after a disturbance before the heading row is used again
MAG_STEADY_S = 2.0  # option mag_soft: a shifted field steady this long is used, de-weighted
SQRT_HALF = math.sqrt(0.5)
MAG_LP_S = 2.0  # s: the used field's low-pass for its shift from the first field (the δf rows' acc_lowpass_s)


@njit
def field_shift_rad(st, hnorm, dip, h_horiz):
    """The heading error a field shift could cause, rad: |ΔH| / |H_h| with |ΔH|² ≈ Δnorm² + (norm Δdip)² against
    the first reference (the field before anything shifted it: on the ground, motors off; it follows the slowly
    tracked reference until the first disturbance is seen, then stays)."""
    if st.mag_ref0_norm <= 0.0 or h_horiz <= 0.0:
        return 0.0
    dn = hnorm - st.mag_ref0_norm
    dd = st.mag_ref0_norm * (dip - st.mag_ref0_dip)
    return math.sqrt(dn * dn + dd * dd) / h_horiz


@njit
def magnetic_disturbance(st, co, C, mx, my, mz, hnorm):
    """Is the field disturbed?  Its norm and its dip (from the filter's attitude) against a reference taken from the
    first samples.  After a disturbance the field must be back within tolerance for ``MAG_SETTLE_S`` before the
    heading row is used again (a body-fixed magnet passes the test by chance at some orientations).  A *steady* new
    field — one that stays within half the tolerance of its own mean since it appeared, for ``mag_new_field`` s (a
    magnet moved, a new room) — becomes the reference; a field that keeps changing (a magnet on the sensor) never
    does.  ``mag_ok_t0`` starts at −∞ (reset_state): no settling before the first disturbance.

    Option ``mag_soft_max_deg`` (multirotors: the motor current shifts the field in flight, steadily while the
    throttle is steady): a disturbed field whose candidate has been steady for MAG_STEADY_S and whose shift from
    the first reference would move the heading by at most that angle is *used*, with that shift's heading error
    added to the row's variance (``st.mag_soft_var``, rad²) — and so is an accepted new field that is still
    shifted from the first one.  A field that keeps changing, or one shifted further (a magnet), is rejected as
    before."""
    hd = C[2, 0] * mx + C[2, 1] * my + C[2, 2] * mz
    dip = math.asin(max(-1.0, min(1.0, hd / hnorm)))
    t = st.t_last
    st.mag_soft_var = 0.0
    if st.mag_ref_norm <= 0.0:
        st.mag_ref_norm = hnorm
        st.mag_ref_dip = dip
        st.mag_ref0_norm = hnorm
        st.mag_ref0_dip = dip
        st.mag_lp[0], st.mag_lp[1], st.mag_lp_t = hnorm, dip, t
        st.mag_bias_sd = 0.0
        return False
    h_horiz = hnorm * math.cos(dip)
    shift = field_shift_rad(st, hnorm, dip, h_horiz) if co.mag_soft_max > 0.0 else 0.0
    ref = st.mag_ref_norm
    disturbed = (abs(hnorm - ref) > co.mag_norm_thr * ref
                 or abs(dip - st.mag_ref_dip) > co.mag_dip_thr)
    if disturbed:
        st.mag_first = 2.0  # the first field stays what it was
        st.mag_ok_t0 = math.nan
        if st.mag_dist == 0.0 or (abs(hnorm - st.mag_cand[0]) > 0.5 * co.mag_norm_thr * st.mag_cand[0]
                                  or abs(dip - st.mag_cand[1]) > 0.5 * co.mag_dip_thr):
            st.mag_dist = 1.0  # a new candidate field starts here (or restarts: it was not steady)
            st.mag_dist_t0 = t
            st.mag_cand[0] = hnorm
            st.mag_cand[1] = dip
            st.mag_cand_n = 1.0
        else:
            st.mag_cand_n += 1.0  # the candidate is the mean since it started
            st.mag_cand[0] += (hnorm - st.mag_cand[0]) / st.mag_cand_n
            st.mag_cand[1] += (dip - st.mag_cand[1]) / st.mag_cand_n
            if t - st.mag_dist_t0 > co.mag_new_field:
                st.mag_ref_norm = st.mag_cand[0]  # accept the steady new field
                st.mag_ref_dip = st.mag_cand[1]
                st.mag_dist = 0.0
                st.mag_ok_t0 = -math.inf
                st.mag_soft_var = shift * shift
                st.mag_lp[0], st.mag_lp[1], st.mag_lp_t = st.mag_cand[0], st.mag_cand[1], t
                st.mag_bias_sd = bias_sd(st, st.mag_ref_norm, st.mag_ref_dip)
                return False
            if co.mag_soft_max > 0.0 and t - st.mag_dist_t0 >= MAG_STEADY_S and shift <= co.mag_soft_max:
                st.mag_soft_var = shift * shift  # steady and moderate (motor current): used, de-weighted
                st.n_mag_soft += 1.0
                st.mag_bias_sd = bias_sd(st, st.mag_cand[0], st.mag_cand[1])
                return False
        st.n_mag_rej += 1.0
        return True
    st.mag_dist = 0.0
    if math.isnan(st.mag_ok_t0):
        st.mag_ok_t0 = t
    if t - st.mag_ok_t0 < MAG_SETTLE_S:
        st.n_mag_rej += 1.0
        return True
    # follow slow changes of an undisturbed field
    st.mag_ref_norm += 0.001 * (hnorm - ref)
    st.mag_ref_dip += 0.001 * (dip - st.mag_ref_dip)
    # the first field follows the tracked one until a disturbance is seen or the first rest ends (the field the
    # heading was found in, before anything moved); then it stays
    if st.mag_first == 0.0 and st.rest != 0.0:
        st.mag_first = 1.0
    elif st.mag_first == 1.0 and st.rest == 0.0:
        st.mag_first = 2.0
    if st.mag_first < 2.0:
        st.mag_ref0_norm = st.mag_ref_norm
        st.mag_ref0_dip = st.mag_ref_dip
    st.mag_soft_var = shift * shift  # a shift from the first field, accepted earlier, still bounds the heading
    # the field in use, low-passed (a calibration residual shifts it with the orientation), against the first one
    dtl = t - st.mag_lp_t
    if dtl > 0.0:
        a = dtl / (MAG_LP_S + dtl)
        st.mag_lp[0] += a * (hnorm - st.mag_lp[0])
        st.mag_lp[1] += a * (dip - st.mag_lp[1])
        st.mag_lp_t = t
    st.mag_bias_sd = bias_sd(st, st.mag_lp[0], st.mag_lp[1])
    return False


@njit
def bias_sd(st, norm, dip):
    """1σ of the heading bias a field of mean ``norm`` (gauss) and ``dip`` (rad) may carry, shifted from the first
    field (rad).  The shift is a disturbance vector d seen in two of its three components: along the field (the
    norm) and across it in its vertical plane (the dip).  The heading sees only the third, horizontal and across the
    field, which norm and dip cannot show; for a d of any direction its expected square is half the two seen:
    σ = |ΔH| / |H_h| / √2 (``field_shift_rad``'s shift).  The dip is seen through the filter's own tilt, so only its
    change beyond twice the tilt's σ counts (a tilt error is no field shift; the heading row's full Jacobian carries
    the tilt's share of the heading already)."""
    h_horiz = norm * math.cos(dip)
    if st.mag_ref0_norm <= 0.0 or h_horiz <= 0.0:
        return 0.0
    dn = norm - st.mag_ref0_norm
    dd = st.mag_ref0_norm * max(abs(dip - st.mag_ref0_dip) - 2.0 * math.sqrt(st.P[0, 0] + st.P[1, 1]), 0.0)
    return math.sqrt(dn * dn + dd * dd) / h_horiz * SQRT_HALF
