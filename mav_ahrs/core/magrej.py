"""Option ``mag_reject``: magnetic disturbance detection (not in the paper).  While the field's norm or dip is off
its reference, the heading row is skipped; a steady new field is accepted after ``mag_new_field_s``."""
from __future__ import annotations

import math

from ._jit import njit


@njit
def magnetic_disturbance(st, co, C, mx, my, mz, hnorm):
    """Is the field disturbed?  Its norm and its dip (from the filter's attitude) against a reference taken from the
    first samples; a steady new field is accepted after ``mag_new_field`` s (a magnet moved, a new room)."""
    hd = C[2, 0] * mx + C[2, 1] * my + C[2, 2] * mz
    dip = math.asin(max(-1.0, min(1.0, hd / hnorm)))
    t = st.t_last
    if st.mag_ref_norm <= 0.0:
        st.mag_ref_norm = hnorm
        st.mag_ref_dip = dip
        return False
    ref = st.mag_ref_norm
    disturbed = (abs(hnorm - ref) > co.mag_norm_thr * ref
                 or abs(dip - st.mag_ref_dip) > co.mag_dip_thr)
    if disturbed:
        if st.mag_dist == 0.0:
            st.mag_dist = 1.0
            st.mag_dist_t0 = t
        elif t - st.mag_dist_t0 > co.mag_new_field:
            st.mag_ref_norm = hnorm  # accept the new field
            st.mag_ref_dip = dip
            st.mag_dist = 0.0
            return False
        st.n_mag_rej += 1.0
        return True
    st.mag_dist = 0.0
    # follow slow changes of an undisturbed field
    st.mag_ref_norm += 0.001 * (hnorm - ref)
    st.mag_ref_dip += 0.001 * (dip - st.mag_ref_dip)
    return False
