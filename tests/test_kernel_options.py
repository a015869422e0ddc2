"""Each option of the kernel on synthetic input, through the public Estimator (one concept per test)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mav_ahrs.core.adaptive import adaptive_r
from mav_ahrs.core.state import MODE_HIGH_ACC, MODE_LOW_ACC, MODE_NON_ACC, STRATEGIES
from mav_ahrs.estimator import Estimator
from mav_ahrs.params import Params, derive_coefficients

G = 9.80665
LEVEL_F = (0.0, 0.0, -G)
FIELD = (0.25, 0.0, 0.43)  # gauss, north and down (dip 60°), a level board heading north


def params(**changes):
    return Params().replace(**changes)


def feed(est, t0, seconds, rate=100.0, gyr=(0.0, 0.0, 0.0), acc=LEVEL_F, mag=FIELD, mag_every=1):
    n = int(round(seconds * rate))
    for k in range(n):
        if mag is not None and k % mag_every == 0:
            est.update_mag(mag)
        est.update_imu(t0 + k / rate, gyr, acc)
    return t0 + n / rate


@pytest.mark.parametrize("strategy", list(STRATEGIES))
def test_adaptive_r_at_the_mode_boundaries(strategy):
    """α ≤ √Σσ² is non-acceleration, (√Σσ², Th_acc] low (eq. 26), above Th_acc high (eq. 27), per strategy
    (AKF_II: the additive kα² at every epoch, no cut-off)."""
    p = params(strategy=strategy, **{"sensor.acc_std_m_s2": [0.02] * 3, "adaptive.th_acc_m_s2": 1.5,
                                     "adaptive.k": 2.0})
    co = derive_coefficients(p)[0]
    a0 = math.sqrt(3 * 0.02 ** 2)
    out = np.zeros(3)
    rn, re, rpsi = 1e-3, 2e-3, 3e-4
    expect_low = strategy in ("liwang2013", "munguia2011")
    expect_high = strategy in ("liwang2013", "wang2004")
    assert adaptive_r(a0, rn, re, rpsi, co.alpha0, co, out) == MODE_NON_ACC
    if strategy == "munguia2011":  # AKF_II adds kα² at every epoch, below the bound too
        assert out[0] == pytest.approx(rn + 2.0 * a0 * a0) and out[2] == rpsi
    else:
        assert tuple(out) == (rn, re, rpsi)
    a = a0 * 1.0001
    mode = adaptive_r(a, rn, re, rpsi, co.alpha0, co, out)
    if expect_low:
        assert mode == MODE_LOW_ACC and out[0] == pytest.approx(rn + 2.0 * a * a)
        assert out[2] == (pytest.approx(rpsi + 2.0 * (a / G) ** 2) if strategy == "liwang2013" else rpsi)
    else:
        assert mode == MODE_NON_ACC and tuple(out) == (rn, re, rpsi)
    mode = adaptive_r(1.5, rn, re, rpsi, co.alpha0, co, out)  # = Th_acc: still low (or non)
    assert mode == (MODE_LOW_ACC if expect_low else MODE_NON_ACC)
    mode = adaptive_r(1.5001, rn, re, rpsi, co.alpha0, co, out)
    if expect_high:
        assert mode == MODE_HIGH_ACC and out[0] == out[1] == p.adaptive.th_large
        assert out[2] == (p.adaptive.th_large if strategy == "liwang2013" else rpsi)
    elif strategy == "munguia2011":
        assert mode == MODE_LOW_ACC and out[2] == rpsi  # no cut-off, heading row static
    else:
        assert mode == MODE_NON_ACC and tuple(out) == (rn, re, rpsi)


def test_rest_detection_timing():
    """rest_bias: at rest after rest_time_s of stillness, not before; motion ends it at once."""
    est = Estimator(params(**{"options.rest_bias": True, "options.rest_time_s": 2.0}))
    t = feed(est, 0.0, 1.01)  # the alignment window (1 s)
    assert est.aligned and not est.rest_detected
    t = feed(est, t, 1.5)
    assert not est.rest_detected  # still for ~1.5 s of filtering
    t = feed(est, t, 1.0)
    assert est.rest_detected and est.stats["rest_updates"] > 0
    feed(est, t, 0.05, gyr=(0.5, 0.0, 0.0))
    assert not est.rest_detected


def test_magnetic_rejection_accepts_a_new_field():
    """mag_reject: a field of another norm is rejected (heading row skipped) until it has been steady for
    mag_new_field_s, then it becomes the reference and heading updates resume."""
    est = Estimator(params(**{"options.mag_reject": True, "options.mag_new_field_s": 5.0}))
    t = feed(est, 0.0, 3.0)
    assert not est.magnetic_disturbance_detected
    n0 = est.stats["heading_updates"]
    strong = tuple(1.5 * v for v in FIELD)  # a magnet: +50 % norm
    t = feed(est, t, 4.0, mag=strong)
    assert est.magnetic_disturbance_detected and est.stats["heading_updates"] == n0
    assert est.stats["mag_rejected"] >= 390
    t = feed(est, t, 2.0, mag=strong)  # past 5 s: accepted as the new field
    assert not est.magnetic_disturbance_detected and est.stats["heading_updates"] > n0


def test_innovation_gates():
    """acc_gate_sigma / heading_gate_sigma: a residual beyond the gate is counted and leaves the state alone."""
    est = Estimator(params(**{"adaptive.acc_gate_sigma": 3.0, "adaptive.heading_gate_sigma": 3.0,
                              "sensor.acc_std_m_s2": [0.5] * 3, "adaptive.th_acc_m_s2": 50.0}))
    t = feed(est, 0.0, 5.0)
    g0 = est.stats["gated"]
    q0 = est.st.q.copy()
    tilted = (G * math.sin(0.3), 0.0, -G * math.cos(0.3))  # 17° off with |f| = g: α = 0, a pure tilt residual
    est.update_imu(t, (0.0, 0.0, 0.0), tilted)
    assert est.stats["gated"] == g0 + 1
    assert np.abs(est.st.q - q0).max() < 1e-6
    east = (0.0, 0.25, 0.43)  # the field turned by 90°: a heading residual far beyond 3σ
    est.update_mag(east)
    est.update_imu(t + 0.01, (0.0, 0.0, 0.0), LEVEL_F)
    assert est.stats["gated"] == g0 + 2 and abs(math.degrees(est.estimate().yaw_rad)) < 1.0


def test_earth_rate():
    """earth_rate: a still gyro measures the earth's rotation; with the option the attitude stays put, without it
    the heading drifts by ω_ie,D t (no compass updates after the alignment)."""
    lat = 45.0
    w_ie = 7.292115e-5
    w_nav = np.array([w_ie * math.cos(math.radians(lat)), 0.0, -w_ie * math.sin(math.radians(lat))])
    drift = {}
    for on in (False, True):
        est = Estimator(params(**{"environment.earth_rate": on, "environment.latitude_deg": lat,
                                  "init.align_gyro_bias": False, "sensor.gyro_arw_rad_s_sqrt_hz": 1e-6,
                                  "sensor.gyro_rrw_rad_s2_sqrt_hz": 1e-9}))
        t = feed(est, 0.0, 1.0, gyr=tuple(w_nav))  # level, heading north: body = NED
        feed(est, t, 600.0, rate=20.0, gyr=tuple(w_nav), mag=None)
        drift[on] = math.degrees(est.estimate().yaw_rad)
    expected = math.degrees(w_nav[2] * 600.0)  # ≈ −1.8°
    assert abs(drift[False] - expected) < 0.15 * abs(expected)
    assert abs(drift[True]) < 0.05 * abs(expected)


def test_gnss_pairs_older_than_the_ring_and_the_timeout():
    """gnss_accel: a pair whose first sample is older than the ring (5.12-10.24 s) is not differenced; GNSS-aided
    while updates come, back to the paper's per-sample rows gnss_timeout_s after the last one."""
    est = Estimator(params(**{"options.gnss_accel": True, "options.gnss_latency_s": 0.0,
                              "options.gnss_max_pair_s": 20.0, "options.gnss_timeout_s": 1.0}))
    t = feed(est, 0.0, 2.0)
    est.update_gnss(t, (0.0, 0.0, 0.0))
    t = feed(est, t, 12.0)  # 12 s later: the first sample has left the ring (512 entries, ≥ 10 ms apart)
    est.update_gnss(t, (0.0, 0.0, 0.0))
    t = feed(est, t, 0.05)
    assert est.stats["gnss"] == 2 and est.stats["gnss_updates"] == 0 and not est.gnss_aided
    for _ in range(10):  # 5 Hz: pairs inside the ring are used
        t = feed(est, t, 0.2)
        est.update_gnss(t, (0.0, 0.0, 0.0))
    t = feed(est, t, 0.05)
    assert est.stats["gnss_updates"] >= 9 and est.gnss_aided
    p00 = est.st.P[0, 0]
    t = feed(est, t, 1.2)  # no GNSS for longer than the timeout
    assert not est.gnss_aided
    assert est.st.P[0, 0] < p00  # the per-sample δf rows observe the tilt again


@pytest.mark.parametrize("rate", [50.0, 400.0])
def test_rest_noise_estimate_matches_the_simulator(rate):
    """noise_from_rest: a still alignment window measures the simulator's gyro ARW density and accelerometer σ
    within 20 %, at any rate (N² = σ² Δt); the bounds hold; without the option the params' values stay."""
    from mav_ahrs.sim.sensors import simulate_sensors
    from mav_ahrs.sim.trajectory import make_trajectory

    p = params(**{"options.noise_from_rest": True, "init.align_window_s": 2.0})
    sp = p.simulation
    sp.imu_rate_hz = sp.mag_rate_hz = rate
    sp.gyro_arw_rad_s_sqrt_hz, sp.acc_noise_m_s2_sqrt_hz = 1e-3, 4e-3  # 0.02 rad/s per sample at 400 Hz: still
    d = simulate_sensors(make_trajectory("stationary", 10.0, seed=3, imu_rate_hz=rate), sp, seed=3)
    from mav_ahrs.estimator import estimate_batch
    from mav_ahrs.samples import merge_onto_imu

    mag, has = merge_onto_imu(d.t_imu_s, d.t_mag_s, d.mag_gauss)
    for on in (True, False):
        est = Estimator(p.replace(**{"options.noise_from_rest": on}))
        estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, estimator=est)
        if on:
            assert est.st.noise_measured == 1.0
            assert est.st.arw_meas == pytest.approx(1e-3, rel=0.2)
            assert np.allclose(est.st.acc_std_meas, 4e-3 * math.sqrt(rate), rtol=0.2)
            # a measurement raises the set's noise, never lowers it
            assert est.st.arw2 == pytest.approx(max(est.st.arw_meas, p.sensor.gyro_arw_rad_s_sqrt_hz) ** 2)
            want = np.maximum(est.st.acc_std_meas, p.sensor.acc_std_m_s2) ** 2
            assert np.allclose(est.st.sa2, want)
            assert est.st.alpha0 == pytest.approx(float(np.sqrt(np.sum(est.st.sa2))))
        else:
            assert est.st.noise_measured == 0.0
            assert math.sqrt(est.st.arw2) == pytest.approx(p.sensor.gyro_arw_rad_s_sqrt_hz)
    # a noiseless (quantised-flat) window measures the floor, and the set's values stay
    est = Estimator(p)
    feed(est, 0.0, 2.05)
    assert est.st.noise_measured == 1.0
    assert est.st.arw_meas == pytest.approx(p.options.noise_arw_bounds_rad_s_sqrt_hz[0])
    assert np.allclose(est.st.acc_std_meas, p.options.noise_acc_std_bounds_m_s2[0])
    assert math.sqrt(est.st.arw2) == pytest.approx(p.sensor.gyro_arw_rad_s_sqrt_hz)


def test_noise_bounds_must_be_ordered(tmp_path):
    from mav_ahrs.errors import ParamsError
    from mav_ahrs.params import load_params

    f = tmp_path / "p.yaml"
    f.write_text("options:\n  noise_acc_std_bounds_m_s2: [0.5, 0.01]\n")
    with pytest.raises(ParamsError, match="floor <= ceiling"):
        load_params(f)


def test_r_from_innovations_matches_the_residual_and_is_bounded():
    """r_from_innovations: with accelerometer noise of 0.3 m/s² against a params σ of 0.02, the base R of the δf rows
    follows the innovations to ≈ 0.3² (covariance matching); it never leaves [R_sensor, r_innovation_max²]."""
    from mav_ahrs.core.accel import innovation_r

    rng = np.random.default_rng(5)

    def run(sigma, **extra):
        est = Estimator(params(**{"options.r_from_innovations": True, "options.r_innovation_window_s": 5.0,
                                  "adaptive.th_acc_m_s2": 100.0, "adaptive.k": 0.0, **extra}))
        for k in range(6000):
            est.update_mag(FIELD)
            est.update_imu(k * 0.01, (0.0, 0.0, 0.0), tuple(np.array(LEVEL_F) + rng.normal(0.0, sigma, 3)))
        return est, innovation_r.py_func(est.st, est.coef[0], 4e-4, 4e-4)

    est, (rn, re) = run(0.3)
    assert rn == pytest.approx(0.09, rel=0.3) and re == pytest.approx(0.09, rel=0.3)
    _, (rn, re) = run(0.3, **{"options.r_innovation_max_m_s2": 0.1})
    assert rn == re == pytest.approx(0.01)  # the ceiling
    _, (rn, re) = run(1e-4)
    assert rn == re == 4e-4  # never below the sensor's own R


def _heading_step(p, field_before=FIELD, field_after=None, mag_every=10):
    """Aligned heading north, then the field turns by 30° about the vertical: the yaw (rad) every 0.1 s over 10 s
    (IMU at 100 Hz, the magnetometer every ``mag_every``-th sample)."""
    est = Estimator(p)
    t = feed(est, 0.0, 2.0, mag=field_before, mag_every=mag_every)
    c, s = math.cos(math.radians(-30.0)), math.sin(math.radians(-30.0))
    fx, fy, fz = field_after if field_after is not None else field_before
    turned = (c * fx - s * fy, s * fx + c * fy, fz)
    yaw = []
    for _ in range(100):
        t = feed(est, t, 0.1, mag=turned, mag_every=mag_every)
        yaw.append(est.estimate().yaw_rad)
    return np.array(yaw)


def test_compass_noise_in_gauss_is_the_heading_sigma_over_the_horizontal_field():
    """sensor.compass_noise_gauss σ: the heading row's σ is atan(σ / |H_h|) per sample (the same run as that
    compass_std_deg), so a weaker horizontal field (a higher dip) trusts the compass less; 0 leaves compass_std_deg."""
    strong, weak = FIELD, (0.125, 0.0, 0.43)
    yaw_g = _heading_step(params(**{"sensor.compass_noise_gauss": 0.05}), strong)
    yaw_d = _heading_step(params(**{"sensor.compass_std_deg": math.degrees(math.atan(0.05 / 0.25))}), strong)
    assert np.allclose(yaw_g, yaw_d, atol=1e-9)
    assert abs(math.degrees(yaw_g[-1]) - 30.0) < 4.0  # most of the way to the turned field in 10 s at 10 Hz
    yaw_w = _heading_step(params(**{"sensor.compass_noise_gauss": 0.05}), weak)
    assert np.allclose(yaw_w, _heading_step(params(**{"sensor.compass_std_deg": math.degrees(math.atan(0.4))}), weak),
                       atol=1e-9)
    assert yaw_w[5] < yaw_g[5]  # the weaker field pulls the yaw more slowly
    # the σ is per sample at the EKF's nominal 10 Hz: at 100 Hz (every IMU sample here) R × 10 per sample
    yaw_f = _heading_step(params(**{"sensor.compass_noise_gauss": 0.05}), strong, mag_every=1)
    yaw_f10 = _heading_step(params(**{"sensor.compass_std_deg": math.degrees(math.atan(0.2)) * math.sqrt(10.0)}),
                            strong, mag_every=1)
    assert np.allclose(yaw_f, yaw_f10, atol=1e-9)
    est = Estimator(params(**{"sensor.compass_noise_gauss": 0.05}))
    est.set_compass_noise(0.0)  # back to compass_std_deg
    assert est.compass_noise_gauss == 0.0


def test_heading_rate_aware_is_per_sample_at_the_reference_rate():
    """options.heading_rate_aware (with r_reference_rate_hz 100): a compass σ at 100 Hz fused at 10 Hz is the
    same run as a per-sample σ × √(10/100) (R × Δt_ref / Δt_mag); off, the σ is per magnetometer sample."""
    base = {"options.r_reference_rate_hz": 100.0, "sensor.compass_std_deg": 20.0}

    def run(**extra):
        est = Estimator(params(**{**base, **extra}))
        t = feed(est, 0.0, 2.0, mag_every=10)
        c, s = math.cos(math.radians(-30.0)), math.sin(math.radians(-30.0))
        feed(est, t, 5.0, mag=(c * FIELD[0], s * FIELD[0], FIELD[2]), mag_every=10)
        return est.estimate().yaw_rad

    aware = run(**{"options.heading_rate_aware": True})
    assert aware == pytest.approx(run(**{"sensor.compass_std_deg": 20.0 * math.sqrt(0.1)}), abs=1e-9)
    assert abs(aware) > abs(run()) + 0.05  # per sample at 10 Hz the same σ is 10× less information per second
