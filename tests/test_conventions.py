"""Frames and quaternion conventions: NED / FRD, Hamilton scalar-first, body -> NED."""
import math

import numpy as np

from mav_ahrs.core.compass import accel_tilt, compass_attitude
from mav_ahrs.core.quat import quat_from_euler, quat_mul, quat_to_dcm, quat_to_euler, quat_to_rotvec, \
    quat_from_rotvec


def test_yaw_90_maps_body_forward_to_east():
    q = quat_from_euler(0.0, 0.0, math.pi / 2)
    C = quat_to_dcm(q)  # C_b^n
    assert np.allclose(C @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_pitch_up_maps_body_forward_to_up():
    q = quat_from_euler(0.0, math.radians(90), 0.0)
    assert np.allclose(quat_to_dcm(q) @ [1, 0, 0], [0, 0, -1], atol=1e-12)  # NED: up is -D


def test_roll_right_maps_body_right_to_down():
    q = quat_from_euler(math.radians(90), 0.0, 0.0)
    assert np.allclose(quat_to_dcm(q) @ [0, 1, 0], [0, 0, 1], atol=1e-12)


def test_hamilton_product_composes_rotations():
    a = quat_from_euler(0.1, -0.2, 0.3)
    b = quat_from_euler(-0.4, 0.25, 1.0)
    assert np.allclose(quat_to_dcm(quat_mul(a, b)), quat_to_dcm(a) @ quat_to_dcm(b), atol=1e-12)


def test_euler_roundtrip_and_rotvec_roundtrip():
    rng = np.random.default_rng(0)
    e = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-1.5, 1.5, 50), rng.uniform(-3, 3, 50)])
    assert np.allclose(quat_to_euler(quat_from_euler(e[:, 0], e[:, 1], e[:, 2])), e, atol=1e-9)
    v = rng.normal(0, 0.8, (50, 3))
    v = v[np.linalg.norm(v, axis=1) < 3.1]
    assert np.allclose(quat_to_rotvec(quat_from_rotvec(v)), v, atol=1e-9)


def test_eq1_eq2_tilt_from_specific_force():
    """f^b = C_n^b (0, 0, -g) = g (sin θ, -sin γ cos θ, -cos γ cos θ) and eq. 2 inverts it in every quadrant."""
    g = 9.80665
    for roll in np.radians([-170, -100, -30, 0, 45, 135, 179]):
        for pitch in np.radians([-80, -20, 0, 35, 85]):
            C = quat_to_dcm(quat_from_euler(roll, pitch, 0.7))
            f_b = C.T @ [0, 0, -g]
            assert np.allclose(f_b, g * np.array([math.sin(pitch), -math.sin(roll) * math.cos(pitch),
                                                  -math.cos(roll) * math.cos(pitch)]), atol=1e-12)
            p, r = accel_tilt(*f_b)
            assert abs(p - pitch) < 1e-9 and abs(math.remainder(r - roll, 2 * math.pi)) < 1e-9


def test_eq6_compass_heading_with_declination():
    """Tilt-compensated heading (eqs. 3-6) + declination recovers the true heading at any tilt."""
    dip, dec = math.radians(60), math.radians(12.8)
    h_n = np.array([math.cos(dip) * math.cos(dec), math.cos(dip) * math.sin(dec), math.sin(dip)])
    for roll, pitch, yaw in [(0, 0, 0), (0.3, -0.2, 2.0), (-0.8, 0.6, -2.5), (1.2, 1.0, 3.1)]:
        C = quat_to_dcm(quat_from_euler(roll, pitch, yaw))
        att = compass_attitude(C.T @ [0, 0, -9.81], C.T @ h_n, dec)
        assert np.allclose(att, [roll, pitch, math.remainder(yaw, 2 * math.pi)], atol=1e-9)
