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
