"""Option ``acc_lowpass_s``: low-pass C_b^{nc} f^b in the navigation frame for the δf rows (zero-mean linear
accelerations average out, as in VQF).  Not in the paper."""
from __future__ import annotations

from ._jit import njit

# option acc_lowpass_s: low-passed C f^b in n_c, m/s² (FilterState fields this module owns; core/state.py
# collects them)
STATE_FIELDS = [("alp", "f8", 3), ("alp_set", "f8"), ("alp_n", "f8")]  # alp_n: samples since it started
# coefficients (Coefficients fields this module owns): time constant, s (0 = off); 1: α from the low-passed
# force (option alpha_lowpass)
COEF_FIELDS = [("acc_lp", "f8"), ("alpha_lp", "f8")]


@njit
def lowpass_residual(st, co, fn, fe, fd):
    """Update the low-passed specific force (time constant ``acc_lp`` s) and return the δf residuals (z_N, z_E).

    It starts as the running mean of its samples until they span one time constant, then low-passes (VQF's
    ``filterVec`` starts so): started from one sample, the filter would follow that sample's noise for a time
    constant (a parked PX4's pitch 0.3° off its EKF2 for 3 s after the alignment)."""
    v = st.alp
    if st.alp_set == 0.0:
        v[0], v[1], v[2] = fn, fe, fd
        st.alp_set = 1.0
        st.alp_n = 1.0
    else:
        dt = st.dt_last
        a = dt / (co.acc_lp + dt)
        if st.alp_n * dt < co.acc_lp:  # still within its first time constant: the mean so far
            st.alp_n += 1.0
            a = max(a, 1.0 / st.alp_n)
        v[0] += a * (fn - v[0])
        v[1] += a * (fe - v[1])
        v[2] += a * (fd - v[2])
    return -v[0], -v[1]


@njit
def lowpass_rotate(st, x):
    """The low-passed vector lives in n_c: rotate it with the correction Ψ, (I + [Ψ×]) v."""
    v0, v1, v2 = st.alp[0], st.alp[1], st.alp[2]
    st.alp[0] = v0 + x[1] * v2 - x[2] * v1
    st.alp[1] = v1 + x[2] * v0 - x[0] * v2
    st.alp[2] = v2 + x[0] * v1 - x[1] * v0
