"""Bounded states and recovery (not in the paper): what keeps the filter from diverging on data it was not tuned on.

* **Innovation gates** (χ² tests): the δf pair is gated on its Mahalanobis distance d² = νᵀ S⁻¹ ν on the full
  2×2 S = H P⁻ Hᵀ + R (2 degrees of freedom; ``acc_gate_sigma`` = √χ², 3.7 ↔ p = 0.001 for white residuals) and
  the heading row on ν²/S (1 degree; ``heading_gate_sigma``, S with the row's full h).  With ``acc_lowpass_s`` τ
  the residual is low-passed: its white sensor noise alone would be only Δt/(2τ + Δt) of the R the update
  assumes, so the δf gate is a test against the update's R (which stands for the slow, unmodelled accelerations
  that pass the low-pass), not a p = 0.001 test of sensor noise.  Gating on the low-passed noise alone was
  measured: BROAD in-sample 2.24 → 2.44°, the translation and magnet trials gated into recoveries.  A gated row is
  counted and leaves the state alone.
* **Recovery** (``recovery_s``, as x-io Fusion's recovery trigger): when the δf rows have been rejected for
  ``recovery_s`` of IMU time — gated, or held off in high-acc mode although |f| ≈ g (then it is the filter's tilt that
  disagrees, not an acceleration) — roll and pitch re-initialise from the accelerometer and their covariance from
  P0; when the heading row has been gated that long, the yaw re-initialises from the compass.  Counted.
* **A lost attitude** (``relevel``): after clipped gyro samples whose hidden rotation could have moved the vertical
  beyond 30° (covariance.saturation_step; ``LOST_STD_RAD``, where the small-angle error model ends) no row is
  used: roll and pitch re-initialise from the mean force of the samples that are gravity by eq. 25's own test
  (| |f| − g | within the non-acceleration bound α₀, and the centripetal force of an IMU ``RELEVEL_ARM_M`` off the
  centre within it too), carried into the newest sample's body frame by the gyro, once a run of them spans the
  alignment's window; their σ is then that bound's lean, α₀ / g, on top of P0.  A heading
  σ beyond 30° likewise re-initialises the yaw from the next compass sample (heading.py), levelled with the
  filter's tilt.  Counted as recoveries.  Not after an IMU gap: an aircraft in a turn after a telemetry gap feels
  1 g in norm leaning with the bank (docs/robustness.md).
* **Bounds**: Ĝ_b stays within ±``gyro_bias_max`` rad/s and Ĝ_s within ±``gyro_scale_max`` per axis (a MEMS gyro's
  turn-on bias and scale error are bounded by its datasheet; an estimate outside is divergence).  Counted.
"""
from __future__ import annotations

import math

from ._jit import njit
from .compass import accel_tilt
from .consider import clear_tilt, heading_from_compass as consider_yaw_reset
from .covariance import clip_state
from .predict import quat_rotate_nav
from .quat import euler_to_quat_into

# time without an accepted δf pair / heading row (s), recoveries, epochs with a bounded Ĝ_b or Ĝ_s (FilterState
# fields this module owns; core/state.py collects them)
STATE_FIELDS = [("acc_rej_t", "f8"), ("head_rej_t", "f8"), ("n_recover", "f8"), ("n_bounded", "f8"),
                ("rl_n", "f8"), ("rl_t0", "f8"), ("rl_f", "f8", 3),  # relevel's window: samples, start (s), Σ f^b
                ("n_relevel", "f8")]  # lost tilts re-levelled (also counted as recoveries)
# coefficients (Coefficients fields this module owns): innovation gates, σ (0 = off); recovery after this long
# rejected (s, 0 = off); bounds of Ĝ_b (rad/s) and Ĝ_s (0 = none)
COEF_FIELDS = [("acc_gate", "f8"), ("head_gate", "f8"), ("gnss_gate", "f8"), ("recovery_s", "f8"),
               ("gb_max", "f8"), ("gs_max", "f8")]


@njit
def accel_mahalanobis2(st, co, x, zn, ze):
    """d² = νᵀ S⁻¹ ν of the δf pair's innovation ν = z − H x (eqs. 17/20: h_N = −g e_1, h_E = g e_0), S on the full
    attitude block with the residual's own noise (module docstring)."""
    g = co.g
    P, R = st.P, st.R
    nu_n = zn + g * x[1]
    nu_e = ze - g * x[0]
    rn, re = R[0], R[1]
    g2 = g * g
    snn = g2 * P[1, 1] + rn
    see = g2 * P[0, 0] + re
    sne = -g2 * P[1, 0]
    det = snn * see - sne * sne
    if not det > 0.0:
        return 0.0
    return (see * nu_n * nu_n - 2.0 * sne * nu_n * nu_e + snn * nu_e * nu_e) / det


@njit
def reset_block(P, i0, i1, var):
    """Rows/columns i0..i1−1 of P: cross terms zeroed, diagonal ``var``."""
    for i in range(i0, i1):
        for j in range(9):
            P[i, j] = 0.0
            P[j, i] = 0.0
        P[i, i] = var


@njit
def recover_tilt(st, co, ax, ay, az):
    """Roll and pitch from the accelerometer (eq. 2), yaw kept; P's tilt block from P0."""
    pitch, roll = accel_tilt(ax, ay, az)
    q = st.q
    yaw = math.atan2(2.0 * (q[0] * q[3] + q[1] * q[2]), 1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3]))
    euler_to_quat_into(roll, pitch, yaw, st.q)
    reset_block(st.P, 0, 2, co.p0_tilt2)
    clear_tilt(st)  # the tilt is the accelerometer's now, P0 its σ (consider.py)
    st.alp_set = 0.0
    st.acc_rej_t = 0.0
    st.n_recover += 1.0


RELEVEL_ARM_M = 0.1  # an IMU this far off the centre of rotation: its centripetal force ω² r must stay within α₀,
#                     the bound whose lean the re-levelled tilt's σ already carries (3.2 rad/s at α₀ = 1 m/s²)


@njit
def relevel(st, co, ax, ay, az, fnorm):
    """With the tilt lost (covariance.saturation_step): re-level from the mean force of the samples that are gravity
    measurements (module docstring) once they span the alignment's window (``init.align_window_s``) in a row.
    ``fnorm`` = |f^b| of this sample (m/s²).  Returns True while the tilt is still lost (the epoch's rows are
    skipped)."""
    w = st.w
    w2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2]
    if abs(fnorm - co.g) > st.alpha0 or w2 * RELEVEL_ARM_M > st.alpha0:
        st.rl_n = 0.0
        return True
    if st.rl_n == 0.0:
        st.rl_t0 = st.t_last
        st.rl_f[0], st.rl_f[1], st.rl_f[2] = 0.0, 0.0, 0.0
    elif w2 > 0.0:
        # the sum so far into this sample's body frame (a fixed vector turns by −ω dt in a body turning by ω dt,
        # Rodrigues): a multirotor spinning at 60 °/s after its flip, or a body rolling at 1 rad/s, no longer smears
        # the mean force by up to half the window's turn
        wn = math.sqrt(w2)
        th = wn * st.dt_last
        kx, ky, kz = w[0] / wn, w[1] / wn, w[2] / wn
        v0, v1, v2 = st.rl_f[0], st.rl_f[1], st.rl_f[2]
        c, sn = math.cos(th), math.sin(th)
        kv = (kx * v0 + ky * v1 + kz * v2) * (1.0 - c)
        st.rl_f[0] = v0 * c - (ky * v2 - kz * v1) * sn + kx * kv
        st.rl_f[1] = v1 * c - (kz * v0 - kx * v2) * sn + ky * kv
        st.rl_f[2] = v2 * c - (kx * v1 - ky * v0) * sn + kz * kv
    st.rl_n += 1.0
    st.rl_f[0] += ax
    st.rl_f[1] += ay
    st.rl_f[2] += az
    if st.t_last - st.rl_t0 < co.align_win:
        return True
    recover_tilt(st, co, st.rl_f[0], st.rl_f[1], st.rl_f[2])
    lean = st.alpha0 / co.g  # a mean force within α₀ of g in norm may still lean by α₀ / g
    st.P[0, 0] += lean * lean
    st.P[1, 1] += lean * lean
    st.tilt_lost = 0.0
    st.rl_n = 0.0
    st.n_relevel += 1.0
    return False


@njit
def accel_rejected(st, co, ax, ay, az):
    """One more IMU step without an accepted δf pair; recovers once that has lasted ``recovery_s``."""
    st.acc_rej_t += st.dt_last
    if co.recovery_s > 0.0 and st.acc_rej_t > co.recovery_s:
        recover_tilt(st, co, ax, ay, az)


@njit
def heading_gated(st, co, dpsi, dt_mag):
    """A gated heading row; after ``recovery_s`` of them, yaw from the compass (ψ̂ − δψ) and P's yaw row from P0."""
    st.head_rej_t += dt_mag
    if co.recovery_s > 0.0 and st.head_rej_t > co.recovery_s:
        heading_from_compass(st, co, dpsi)
        return True
    return False


@njit
def heading_from_compass(st, co, dpsi):
    """Yaw from the compass (ψ̂ − δψ), P's yaw row and column from P0.  Counted as a recovery."""
    quat_rotate_nav(st.q, 0.0, 0.0, -dpsi)
    reset_block(st.P, 2, 3, co.p0_head2)
    consider_yaw_reset(st)  # the reported σ (consider.py)
    st.head_rej_t = 0.0
    st.n_recover += 1.0


@njit
def bound_states(st, co):
    """Keep Ĝ_b and Ĝ_s inside their physical limits, P consistent with the move (covariance.clip_state); count
    the epochs that needed it."""
    hit = False
    for i in range(3):
        st.gb[i], h1 = clip_state(st, st.gb[i], co.gb_max, 3 + i)
        st.gs[i], h2 = clip_state(st, st.gs[i], co.gs_max, 6 + i)
        hit = hit or h1 or h2
    if hit:
        st.n_bounded += 1.0
