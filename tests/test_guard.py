"""What keeps the default from diverging on data it was not tuned on (core/guard.py, magrej.py, ratescale.py):
behaviour on synthetic input, no fitted figures."""
from __future__ import annotations

import math

import numpy as np
import pytest

from mav_ahrs.core.quat import quat_from_euler, quat_to_euler
from mav_ahrs.estimator import Estimator
from mav_ahrs.params import Params, load_params

G = 9.80665
LEVEL_F = (0.0, 0.0, -G)
FIELD_N = np.array([0.25, 0.0, 0.43])  # gauss, NED: north and down (dip 60°)


def run(est, t0, seconds, rate=100.0, yaw_rate=0.0, mag_offset=None, gyr_bias=(0.0, 0.0, 0.0)):
    """A level board turning about D at ``yaw_rate`` rad/s; the field as seen in the body (+ a body-fixed offset)."""
    n = int(round(seconds * rate))
    for k in range(n):
        t = t0 + k / rate
        yaw = yaw_rate * t
        c, s = math.cos(yaw), math.sin(yaw)
        m = np.array([c * FIELD_N[0] + s * FIELD_N[1], -s * FIELD_N[0] + c * FIELD_N[1], FIELD_N[2]])
        if mag_offset is not None:
            m = m + mag_offset
        est.update_mag(m)
        est.update_imu(t, (gyr_bias[0], gyr_bias[1], yaw_rate + gyr_bias[2]), LEVEL_F)
    return t0 + n / rate


def turntable(est, t0, w, r, rate, seconds=20.0, gyr_bias_z=0.0):
    """The board ``r`` m off the axis of a level turntable at ``w`` rad/s for ``seconds``: a centripetal w²r towards
    the axis (body −x), constant in the body and turning in the navigation frame; the gyro reads w + gyr_bias_z.
    Returns (the mode of every epoch, the true yaw at the last one)."""
    modes = []
    yaw = 0.0
    for k in range(int(seconds * rate)):
        tk = t0 + k / rate
        yaw = w * (tk - t0)
        c, s = math.cos(yaw), math.sin(yaw)
        m = np.array([c * FIELD_N[0] + s * FIELD_N[1], -s * FIELD_N[0] + c * FIELD_N[1], FIELD_N[2]])
        est.update_mag(m)
        est.update_imu(tk, (0.0, 0.0, w + gyr_bias_z), (-w * w * r, 0.0, -G))
        modes.append(est.mode)
    return modes, yaw


def true_yaw(t, yaw_rate):
    return math.remainder(yaw_rate * t, 2 * math.pi)


def test_tilt_divergence_is_gated_and_recovered():
    """A filter knocked 30° off in roll (as after a missed disturbance) re-initialises its tilt from the
    accelerometer within recovery_s + the low-pass, counts it, and stays finite and unit."""
    p = load_params("default")
    est = Estimator(p)
    t = run(est, 0.0, 3.0)
    assert est.aligned and est.stats["recoveries"] == 0
    est.st.q[:] = quat_from_euler(math.radians(30.0), 0.0, 0.0)
    t = run(est, t, p.adaptive.recovery_s + 4.0)
    roll, pitch, _ = quat_to_euler(est.quaternion)
    assert est.stats["recoveries"] >= 1
    assert abs(math.degrees(roll)) < 1.0 and abs(math.degrees(pitch)) < 1.0
    assert np.isfinite(est.quaternion).all() and abs(np.linalg.norm(est.quaternion) - 1.0) < 1e-12


def test_heading_divergence_is_gated_and_recovered():
    """Yaw knocked 90° off: the χ² gate rejects the compass rows (no tug-of-war through a 90° residual), then the
    yaw re-initialises from the compass and the recovery is counted."""
    p = load_params("default")
    est = Estimator(p)
    t = run(est, 0.0, 3.0)
    gated0 = est.stats["gated"]
    est.st.q[:] = quat_from_euler(0.0, 0.0, math.radians(90.0))
    t = run(est, t, p.adaptive.recovery_s + 2.0)
    assert est.stats["gated"] > gated0 and est.stats["recoveries"] >= 1
    assert abs(math.degrees(quat_to_euler(est.quaternion)[2])) < 2.0


def test_gyro_bias_and_scale_stay_inside_their_physical_limits():
    """A gyro reading 0.4 rad/s (23°/s) at rest is no MEMS bias: the estimate stops at gyro_bias_max, counted."""
    p = load_params("default")
    est = Estimator(p)
    bmax = p.sensor.gyro_bias_max_rad_s
    run(est, 0.0, 6.0, gyr_bias=(0.4, 0.0, 0.0))
    assert np.all(np.abs(est.st.gb) <= bmax + 1e-12) and np.all(np.abs(est.st.gs) <= p.sensor.gyro_scale_max)
    assert est.stats["bounded"] > 0
    assert np.isfinite(est.quaternion).all()


def test_attached_magnet_is_flagged_and_never_becomes_the_reference():
    """A magnet fixed to the board while it turns: the field's norm and dip keep changing, so most samples are
    rejected for all of 40 s — twice mag_new_field_s — and the field never becomes the reference."""
    p = load_params("default")
    assert p.options.mag_reject
    est = Estimator(p)
    w = 0.3
    t = run(est, 0.0, 5.0, yaw_rate=w)
    rej0, ref0 = est.stats["mag_rejected"], float(est.st.mag_ref_norm)
    for _ in range(8):
        t = run(est, t, 5.0, yaw_rate=w, mag_offset=np.array([0.15, 0.0, 0.0]))
    assert est.stats["mag_rejected"] - rej0 > 0.5 * 4000  # where the offset lines up with the field, it passes
    assert float(est.st.mag_ref_norm) == pytest.approx(ref0, rel=0.02)
    assert np.isfinite(est.quaternion).all() and np.all(np.abs(est.st.gb) <= p.sensor.gyro_bias_max_rad_s)


def test_a_steady_new_field_is_accepted_after_mag_new_field_s():
    """A new room: the field changes once and stays.  Rejected at first, it becomes the reference after
    mag_new_field_s (+ the settling second) and heading updates resume."""
    p = load_params("default")
    est = Estimator(p)
    t = run(est, 0.0, 5.0)
    h0 = est.stats["heading_updates"]
    t = run(est, t, p.options.mag_new_field_s + 3.0, mag_offset=np.array([0.0, 0.0, 0.1]))  # norm +14 %
    assert est.stats["mag_rejected"] > 0
    h1 = est.stats["heading_updates"]
    run(est, t, 2.0, mag_offset=np.array([0.0, 0.0, 0.1]))
    assert est.stats["heading_updates"] - h1 > 150 and not est.magnetic_disturbance_detected
    assert h1 >= h0


@pytest.mark.parametrize("scaled", [True, False])
def test_rate_aware_r_keeps_the_tilt_time_constant_in_seconds(scaled):
    """r_reference_rate_hz: a 5° tilt error decays over the same seconds at 50 Hz and at 400 Hz; with R per sample
    (the paper, option off) the 400 Hz filter corrects several times faster."""
    p = Params().replace(**{"options.r_reference_rate_hz": 100.0 if scaled else 0.0,
                            "sensor.acc_std_m_s2": [0.6, 0.6, 0.6], "sensor.gyro_arw_rad_s_sqrt_hz": 2e-3,
                            "init.align_gyro_bias": False})
    times = []
    for rate in (50.0, 400.0):
        est = Estimator(p)
        t = run(est, 0.0, 1.5, rate=rate)
        est.st.q[:] = quat_from_euler(math.radians(5.0), 0.0, 0.0)
        dt = 1.0 / rate
        k = 0
        while abs(math.degrees(quat_to_euler(est.quaternion)[0])) > 5.0 / math.e and k < 40 * rate:
            est.update_mag(FIELD_N)
            est.update_imu(t + k * dt, (0.0, 0.0, 0.0), LEVEL_F)
            k += 1
        times.append(k * dt)
    ratio = times[0] / times[1]
    if scaled:
        assert 0.75 < ratio < 1.33, times
    else:
        assert ratio > 2.0, times


def test_no_attitude_row_before_the_alignment(tmp_path):
    """The CSV (replay and live alike) starts at the aligned sample: no provisional attitude whose yaw has not
    seen a compass; the first row's yaw is the compass heading."""
    from mav_ahrs.io.sinks import CsvSink

    p = load_params("default")
    est = Estimator(p)
    sink = CsvSink(tmp_path / "a.csv")
    rate = 100.0
    for k in range(300):
        if k >= 20:  # the magnetometer starts late
            est.update_mag(FIELD_N)
        st = est.update_imu(k / rate, (0.0, 0.0, 0.0), LEVEL_F)
        sink.on_estimate(est.estimate(), st)
    sink.close()
    rows = (tmp_path / "a.csv").read_text().splitlines()[1:]
    assert rows and all(",align," not in r for r in rows)
    assert len(rows) < 300 - 100 + 1  # the 1 s window is not written


@pytest.mark.parametrize("rate", [25.0, 100.0, 1000.0])
def test_the_stillness_test_is_rate_aware(rate):
    """A still gyro of 2e-3 rad/s/√Hz (0.063 rad/s per sample at 1 kHz, above the 0.05 threshold as a per-sample
    σ) counts as still at any rate: the initial bias is taken from the window and the noise measured."""
    p = load_params("default")
    rng = np.random.default_rng(1)
    est = Estimator(p)
    bias = np.array([0.01, -0.02, 0.005])
    sd = 2e-3 * math.sqrt(rate)
    for k in range(int(1.5 * rate)):
        est.update_mag(FIELD_N)
        est.update_imu(k / rate, bias + rng.normal(0.0, sd, 3), LEVEL_F)
    assert est.aligned and est.st.noise_measured == 1.0
    assert np.allclose(est.st.gb, bias, atol=5 * sd / math.sqrt(rate))
    assert est.st.arw_meas == pytest.approx(2e-3, rel=0.25)


@pytest.mark.parametrize("lowpassed", [True, False])
def test_alpha_of_the_lowpassed_force_ignores_a_rotations_centripetal_acceleration(lowpassed):
    """A board 0.1 m off the axis of a level 8 rad/s turntable: 6.4 m/s² centripetal, constant in the body, turning
    in the navigation frame.  α of the navigation-frame low-passed force (alpha_lowpass) sees it average out and
    keeps the δf rows; α of the raw force puts nearly every epoch in high-acc mode (eq. 27)."""
    p = load_params("default").replace(**{"options.alpha_lowpass": lowpassed})
    est = Estimator(p)
    rate = 200.0
    modes, _ = turntable(est, run(est, 0.0, 3.0), w=8.0, r=0.1, rate=rate)
    late = modes[int(5 * rate):]
    high = sum(mo == "high-acc" for mo in late) / len(late)
    if lowpassed:
        assert high < 0.05
        roll, pitch, _ = quat_to_euler(est.quaternion)
        assert abs(math.degrees(roll)) < 2.0 and abs(math.degrees(pitch)) < 2.0
    else:
        assert high > 0.9


@pytest.mark.parametrize("keep", [True, False])
def test_the_heading_row_stays_on_in_high_acc_mode_with_heading_in_high_acc(keep):
    """The turntable of the test above (0.12 m off the axis: 7.7 m/s², so ‖f‖ − g > Th_acc and the recovery does not
    count it) with α of the raw force (high-acc mode nearly every epoch) and a gyro z bias of 1.1 °/s the filter
    does not know: with ``heading_in_high_acc`` the compass, levelled with the filter's tilt, keeps the yaw (and
    the bias estimate moves towards the truth); with eq. 27's heading row off the yaw drifts with the bias.  The
    still start is the alignment and no rest: a rest would learn the bias 0 with confidence, which the turntable's
    bias then is not (rest.py uses the rest window's mean at once)."""
    p = load_params("default").replace(**{"options.alpha_lowpass": False, "options.heading_in_high_acc": keep})
    est = Estimator(p)
    w, rate, bias = 8.0, 200.0, 0.02
    start = p.init.align_window_s + 0.5 * p.options.rest_time_s  # aligned, not yet at rest
    modes, yaw = turntable(est, run(est, 0.0, start), w=w, r=0.12, rate=rate, gyr_bias_z=bias)
    assert sum(mo == "high-acc" for mo in modes[int(5 * rate):]) / len(modes[int(5 * rate):]) > 0.9
    yaw_err = math.degrees(abs(math.remainder(quat_to_euler(est.quaternion)[2] - yaw, 2 * math.pi)))
    if keep:
        assert yaw_err < 6.0, yaw_err
        assert est.estimate().gyro_bias_rad_s[2] > 0.2 * bias
    else:
        assert yaw_err > 15.0, yaw_err
    assert est.stats["recoveries"] == 0
