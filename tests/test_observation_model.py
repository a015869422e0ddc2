"""H of eq. 20 against finite-difference Jacobians of the residuals the filter computes (eqs. 13-18)."""
import math

import numpy as np
import pytest

from mav_ahrs.core.compass import compass_heading
from mav_ahrs.core.quat import quat_from_euler, quat_from_rotvec, quat_mul, quat_to_dcm

G = 9.80665
H_N = 0.5 * np.array([math.cos(math.radians(60)), 0.0, math.sin(math.radians(60))])  # declination 0
H_EQ20 = np.array([[0, -G, 0], [G, 0, 0], [0, 0, -1.0]])  # Ψ block; the bias/scale block is zero


def residuals(q_true, psi):
    """Z = [δf_N, δf_E, δψ] for a computed attitude n_c = true rotated by −Ψ (C_b^{nc} = (I − [Ψ×]) C_b^n)."""
    q_nc = quat_mul(quat_from_rotvec(-np.asarray(psi)), q_true)
    C_true, C_nc = quat_to_dcm(q_true), quat_to_dcm(q_nc)
    f_b = C_true.T @ [0, 0, -G]  # at rest (eq. 12 with the sign of paper-notes)
    m_b = C_true.T @ H_N
    f_nc = C_nc @ f_b
    psi_hat = math.atan2(C_nc[1, 0], C_nc[0, 0])
    psi_c = compass_heading(*f_b, *m_b)
    return np.array([-f_nc[0], -f_nc[1], math.remainder(psi_hat - psi_c, 2 * math.pi)])


def jacobian(q, h=1e-6):
    J = np.zeros((3, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = h
        J[:, k] = (residuals(q, d) - residuals(q, -d)) / (2 * h)
    return J


ATTITUDES_DEG = [(0, 0, 0), (10, -5, 30), (-40, 25, 120), (170, -60, -150), (5, 89.5, 40), (-20, -89.5, -100),
                 (30, 89.9, 10)]


@pytest.mark.parametrize("roll,pitch,yaw", ATTITUDES_DEG)
def test_accelerometer_rows_match_eq20_at_any_attitude(roll, pitch, yaw):
    q = quat_from_euler(*np.radians([roll, pitch, yaw]))
    assert np.allclose(residuals(q, np.zeros(3))[:2], 0.0, atol=1e-9)
    J = jacobian(q)
    assert np.allclose(J[:2], H_EQ20[:2], atol=1e-5 * G), J  # no singularity, even at pitch ±89.9°


@pytest.mark.parametrize("roll,pitch,yaw", ATTITUDES_DEG)
def test_heading_row(roll, pitch, yaw):
    """δψ/∂Ψ_D = −1 exactly at every attitude (eq. 18).  The N/E coupling that eq. 20 neglects is
    −tan θ (cos ψ, sin ψ): zero when level, and the approximation paper-notes describes near θ = ±90°."""
    r, p, y = np.radians([roll, pitch, yaw])
    q = quat_from_euler(r, p, y)
    assert abs(residuals(q, np.zeros(3))[2]) < 1e-9
    J = jacobian(q)
    assert J[2, 2] == pytest.approx(-1.0, abs=1e-5)
    expected_ne = -math.tan(p) * np.array([math.cos(y), math.sin(y)])
    assert np.allclose(J[2, :2], expected_ne, atol=1e-4 * max(1.0, abs(math.tan(p))))
    if abs(pitch) < 1:
        assert np.allclose(J[2], H_EQ20[2], atol=1e-5)


def test_kernel_residual_signs_match_H():
    """The kernel's own update moves the attitude towards the truth: a tilted, yawed computed frame corrected by
    one measurement update with a small R recovers the truth (closed loop q ← q{Ψ} ⊗ q)."""
    from mav_ahrs.core import akf
    from mav_ahrs.core.align import init_covariance
    from mav_ahrs.core.state import new_state
    from mav_ahrs.params import Params, derive_coefficients

    p = Params().replace(**{"sensor.acc_std_m_s2": [1e-4] * 3, "sensor.compass_std_deg": 1e-4})
    coef = derive_coefficients(p)
    q_true = quat_from_euler(0.2, -0.3, 1.0)
    psi = np.radians([0.5, -0.4, 0.8])
    state = new_state()
    st = state[0]
    init_covariance(st.P, coef[0])
    st.q[:] = quat_mul(quat_from_rotvec(-psi), q_true)
    C = quat_to_dcm(q_true)
    f_b = C.T @ [0, 0, -G]
    akf.process_mag(state, coef, *(C.T @ H_N))
    akf.measurement_update(st, coef[0], *f_b, True)
    q = st.q
    def angle_deg(qa):
        d = quat_mul(qa, q_true * [1, -1, -1, -1])
        return 2 * math.degrees(math.acos(min(1.0, abs(d[0]))))

    before = angle_deg(quat_mul(quat_from_rotvec(-psi), q_true))
    assert before > 1.0
    assert angle_deg(q) < 0.03 * before  # one update removes > 97 % (the rest: the heading row's N/E coupling)


@pytest.mark.parametrize("tilt_source", ["accelerometer", "filter"])
def test_the_kernels_heading_residual_is_eq18(tilt_source):
    """The kernel forms δψ = ψ̂ − ψ_c (eq. 18) without trigonometry but one atan2 (the field levelled by the tilt's
    sines and cosines, the difference of the two bearings as one angle): it equals the textbook formula with
    atan2, asin, sin and cos (eqs. 2-6, 18) to rounding, at any attitude, tilt source and declination."""
    from mav_ahrs.core import akf
    from mav_ahrs.core.align import init_covariance
    from mav_ahrs.core.compass import accel_tilt, level_field
    from mav_ahrs.core.heading import heading_row
    from mav_ahrs.core.state import new_state
    from mav_ahrs.params import Params, derive_coefficients

    rng = np.random.default_rng(7)
    p = Params().replace(**{"options.heading_tilt": tilt_source, "environment.declination_deg": -13.5})
    coef = derive_coefficients(p)
    co = coef[0]
    worst = 0.0
    for _ in range(200):
        q_true = quat_from_euler(rng.uniform(-3.1, 3.1), rng.uniform(-1.5, 1.5), rng.uniform(-3.1, 3.1))
        q_est = quat_mul(quat_from_rotvec(rng.normal(0.0, 0.2, 3)), q_true)
        C_true, C = quat_to_dcm(q_true), quat_to_dcm(q_est)
        f_b = C_true.T @ [0, 0, -G] + rng.normal(0.0, 0.5, 3)
        m_b = C_true.T @ H_N
        state = new_state()
        st = state[0]
        init_covariance(st.P, co)
        st.q[:] = q_est
        akf.process_mag(state, coef, *m_b)
        heading_row(st, co, np.zeros(9), C, *f_b, 0.01)
        if tilt_source == "filter":
            pitch, roll = math.asin(-C[2, 0]), math.atan2(C[2, 1], C[2, 2])
        else:
            pitch, roll = accel_tilt(*f_b)
        hx, hy = level_field(pitch, roll, *m_b)
        expected = math.remainder(math.atan2(C[1, 0], C[0, 0]) - math.atan2(-hy, hx) - co.decl, 2 * math.pi)
        worst = max(worst, abs(math.remainder(st.head_res - expected, 2 * math.pi)))
    assert worst < 1e-12


def test_the_rotation_vectors_series_is_cos_and_sin_to_the_last_bits():
    """``rotvec_quat`` takes cos(|v|/2) and sin(|v|/2)/|v| from their series below 0.05 rad (the hot path's small
    steps and corrections): within 2 ulp of the trigonometric values, up to and beyond the switch."""
    from mav_ahrs.core.quat import rotvec_quat

    u = np.array([0.6, -0.48, 0.64])
    for ang in np.concatenate([np.geomspace(1e-12, 0.06, 3000), [0.0499999, 0.05, 0.0500001]]):
        got = np.array(rotvec_quat(*(ang * u)))
        ref = np.array([math.cos(ang / 2), *(math.sin(ang / 2) * u)])
        assert np.max(np.abs(got - ref)) <= 2.3e-16, ang


def test_a_row_at_eq27s_th_l_changes_nothing():
    """In high-acceleration mode eq. 27 sets R = Th_L so that the gain is ≈ 0 ("stand-alone SINS"); the kernel skips
    such a row, so the state and P are left exactly as they are (before, a gain of ~1e-7 still moved them)."""
    from mav_ahrs.core.accel import accel_rows
    from mav_ahrs.core.align import init_covariance
    from mav_ahrs.core.state import MODE_HIGH_ACC, new_state
    from mav_ahrs.params import Params, derive_coefficients

    coef = derive_coefficients(Params())
    co = coef[0]
    st = new_state()[0]
    init_covariance(st.P, co)
    st.q[:] = quat_from_euler(0.1, -0.2, 0.3)
    st.mode = MODE_HIGH_ACC
    st.R[:] = co.th_l
    P0 = st.P.copy()
    x = np.zeros(9)
    accel_rows(st, co, x, 0.4, -0.3, 1.0, 0.5, -9.0, 9.1)
    assert np.array_equal(st.P, P0) and not x.any()


def _joseph(P, h, r, K):
    """The textbook Joseph form (I − K h) P (I − K h)ᵀ + K r Kᵀ, in numpy."""
    A = np.eye(9) - np.outer(K, h)
    return A @ P @ A.T + r * np.outer(K, K)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_every_scalar_update_is_the_joseph_form_of_its_gain(seed):
    """kalman.py: the optimal-gain rows (P − K bᵀ) and the consider-tilt heading row (K_N = K_E = 0, P − K wᵀ − w Kᵀ)
    give the Joseph form of the gain they used, exactly symmetric, and the state correction x + K ν."""
    from mav_ahrs.core import kalman as KL

    rng = np.random.default_rng(seed)
    A = rng.normal(size=(9, 9)) * np.logspace(-4, 0, 9)[:, None]
    P0 = A @ A.T + 1e-8 * np.eye(9)
    for kind in ("single", "pair", "dense", "consider"):
        P, x, W = P0.copy(), rng.normal(size=9) * 1e-3, np.zeros((16, 9))
        x0 = x.copy()
        h = np.zeros(9)
        z, r = 0.01 * rng.normal(), 10 ** rng.uniform(-4, 0)
        if kind == "single":
            h[4] = -2.0
            nu_n = KL.scalar_update(P, x, W, 4, -2.0, z, r)
        elif kind == "pair":
            h[1], h[2] = 0.7, -1.3
            nu_n = KL.scalar_update2(P, x, W, 1, 0.7, 2, -1.3, z, r)
        else:
            h[:3] = rng.normal(size=3)
            nu_n = KL.scalar_update_att(P, x, W, h[0], h[1], h[2], z, r, kind == "consider")
        S = h @ P0 @ h + r
        K = P0 @ h / S
        if kind == "consider":
            K[:2] = 0.0  # the tilt a consider state: no gain
        np.testing.assert_allclose(W[KL.W_K], K, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(x, x0 + K * (z - h @ x0), rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(P, _joseph(P0, h, r, K), rtol=1e-9, atol=1e-15)
        assert np.array_equal(P, P.T)
        assert np.linalg.eigvalsh(P).min() > 0
        assert nu_n == pytest.approx((z - h @ x0) / math.sqrt(S), rel=1e-12)
