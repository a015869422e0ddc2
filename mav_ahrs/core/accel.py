"""The accelerometer rows δf_N, δf_E (eqs. 12, 17, 20) and their innovation gate."""
from __future__ import annotations

import math

from ._jit import njit
from .kalman import scalar_update


@njit
def accel_rows(st, co, x, zn, ze):
    """z_N, z_E = −(C_b^{nc} f^b)_{N,E} (f^n = (0, 0, −g) at rest, eq. 12 with paper-notes' sign);
    δf_N = −g Ψ_E → h = −g e_1, δf_E = g Ψ_N → h = g e_0 (eq. 17/20).  Skipped and counted when either residual
    is beyond ``acc_gate_sigma``."""
    g = co.g
    P, R = st.P, st.R
    gate = co.acc_gate
    if gate > 0.0 and (abs(zn) > gate * math.sqrt(g * g * P[1, 1] + R[0])
                       or abs(ze) > gate * math.sqrt(g * g * P[0, 0] + R[1])):
        st.n_gated += 1.0
        return
    scalar_update(P, x, st.work, 1, -g, zn, R[0])
    scalar_update(P, x, st.work, 0, g, ze, R[1])
