"""Option gnss_accel: the δf rows against the GNSS-velocity acceleration (kernel rows, a constant acceleration the
paper's f = −g cannot see, the simulator's GNSS, the log readers) and the board -> vehicle trim."""
import math

import numpy as np
import pytest

from conftest import ROOT, run_cli, still_imu
from mav_ahrs.core.quat import quat_from_euler, quat_from_rotvec, quat_mul, quat_to_dcm, quat_to_euler
from mav_ahrs.estimator import Estimator, estimate_batch
from mav_ahrs.io.mavlog import read_log
from mav_ahrs.params import load_params

G = 9.80665


def gnss_residual(q_true, psi, a_n):
    """z = −(C_b^{nc} f^b − a)_{N,E} with f^b the true specific force of acceleration a^n (n_c = true rotated by −Ψ)."""
    q_nc = quat_mul(quat_from_rotvec(-np.asarray(psi)), q_true)
    f_n = np.asarray(a_n) - [0.0, 0.0, G]
    f_b = quat_to_dcm(q_true).T @ f_n
    f_nc = quat_to_dcm(q_nc) @ f_b
    return -(f_nc[:2] - np.asarray(a_n)[:2])


@pytest.mark.parametrize("a_n", [(0, 0, 0), (3.0, -2.0, 0.5), (-6.0, 4.0, -1.0)])
@pytest.mark.parametrize("roll,pitch,yaw", [(0, 0, 0), (20, -15, 70), (-35, 30, -140)])
def test_gnss_rows_include_the_heading_coupling(a_n, roll, pitch, yaw):
    """The kernel's GNSS rows (``gnss._pair_update``) are the Jacobian of the residual model: h_N = [0, f_D, −f_E],
    h_E = [−f_D, 0, f_N]; with f = (0, 0, −g) eq. 20's rows, with a horizontal acceleration Ψ_D enters, which is
    what makes heading observable from GNSS.  The rows are read back from the kernel's own update: from x = 0 with
    P = p I and a large r, one residual z_N (z_E = 0) moves the attitude error by ≈ p h_Nᵀ z_N / r."""
    from mav_ahrs.core.gnss import _pair_update
    from mav_ahrs.core.state import new_coefficients, new_state

    q = quat_from_euler(*np.radians([roll, pitch, yaw]))
    f = np.asarray(a_n, float) - [0, 0, G]
    J = np.zeros((2, 3))
    for k in range(3):
        d = np.zeros(3)
        d[k] = 1e-6
        J[:, k] = (gnss_residual(q, d, a_n) - gnss_residual(q, -d, a_n)) / 2e-6
    H_kernel = np.zeros((2, 3))
    p, r, z, span = 1e-4, 1e4, 0.3, 0.2
    for row in range(2):
        state, coef = new_state(), new_coefficients()
        st, co = state[0], coef[0]
        co.g, co.gnss_r = G, r
        for i in range(9):
            st.P[i, i] = p
        st.gnss_v_prev[:] = 0.0
        st.gnss_v[:2] = (f[:2] + (z if row == 0 else 0.0, z if row == 1 else 0.0)) * span  # a = f̄ + z on one row
        x = np.zeros(9)
        _pair_update.py_func(st, co, x, span, *(f * span))  # f̄ = f over the pair
        H_kernel[row] = x[:3] / (p * z / r)
        assert st.n_gnss_upd == 1.0
    assert np.allclose(H_kernel, J, atol=1e-3 * max(1.0, np.abs(J).max())), (H_kernel, J)
    assert np.allclose(J, [[0.0, f[2], -f[1]], [-f[2], 0.0, f[0]]], atol=1e-4)


H_N = 0.5 * np.array([math.cos(math.radians(60)), 0.0, math.sin(math.radians(60))])


def accelerating_run(gnss: bool, latency_s=0.1, assumed_latency_s=None, a=2.0, seconds=60.0, rate=100.0,
                     base="xsens_mti"):
    """A multirotor heading north pitches nose down over 5-6 s and holds it: its thrust, along body z, then
    accelerates it north at ``a`` = g tan|θ| m/s².  Its accelerometer reads (0, 0, −g/cos θ) at any tilt, which the
    paper's δf rows (f = −g) take for level flight.  GNSS velocity at 5 Hz, ``latency_s`` late."""
    t = np.arange(0.0, seconds, 1.0 / rate)
    theta_end = -math.atan(a / G)
    ramp = np.clip(t - 5.0, 0.0, 1.0)
    theta = theta_end * ramp
    q = quat_from_euler(np.zeros_like(t), theta, np.zeros_like(t))
    C = quat_to_dcm(q)
    acc_n = np.column_stack([-G * np.tan(theta), np.zeros_like(t), np.zeros_like(t)])
    f_n = acc_n - [0.0, 0.0, G]
    acc = np.einsum("nji,nj->ni", C, f_n)
    gyr = np.zeros_like(acc)
    gyr[:, 1] = np.where((t > 5.0) & (t <= 6.0), theta_end, 0.0)  # θ̇ during the ramp, rad/s
    mag = np.einsum("nji,j->ni", C, H_N)
    v_true = np.cumsum(acc_n[:, 0]) / rate
    gv = np.full((t.size, 4), np.nan)
    has = np.zeros(t.size, bool)
    for i in range(0, t.size, int(rate / 5)):
        j = max(i - int(round(latency_s * rate)), 0)
        gv[i] = (t[i], v_true[j], 0.0, 0.0)
        has[i] = True
    p = load_params(base).replace(**{
        "adaptive.th_acc_m_s2": 50.0, "adaptive.k": 1.0,  # keep the δf rows on (no high-acceleration mode)
        "options.heading_tilt": "filter",  # eq. 2 would level the field with the "level" specific force
        "environment.declination_deg": 0.0,
        "options.gnss_accel": gnss, "options.gnss_acc_std_m_s2": 0.1,
        "options.gnss_latency_s": latency_s if assumed_latency_s is None else assumed_latency_s})
    est = Estimator(p)
    res = estimate_batch(t, gyr, acc, mag, None, estimator=est, gnss=gv, has_gnss=has)
    err = np.degrees(quat_to_euler(res.q_nb)) - np.degrees(np.column_stack([0 * t, theta, 0 * t]))
    return t, err, est


def test_constant_acceleration_is_not_taken_for_tilt():
    t, e_paper, _ = accelerating_run(gnss=False)
    t, e_gnss, est = accelerating_run(gnss=True)
    late = t > 40.0
    # the paper's rows pull the pitch onto the specific force's "level": the 11.5° tilt is lost
    assert np.abs(e_paper[late, 1]).mean() > 8.0, np.abs(e_paper[late, 1]).mean()
    assert np.abs(e_gnss[late, :2]).max() < 0.2, np.abs(e_gnss[late, :2]).max()
    st = est.stats
    assert st["gnss"] == 300 and st["gnss_updates"] > 250 and est.gnss_aided


def test_the_gnss_latency_matters():
    """The averaged specific force and the velocity difference must cover the same interval: with the latency
    assumed 0.4 s off, the error while the acceleration changes grows."""
    t, good, _ = accelerating_run(gnss=True)
    t, bad, _ = accelerating_run(gnss=True, assumed_latency_s=0.5)
    w = (t > 5.0) & (t < 8.0)
    assert np.abs(bad[w, 1]).max() > 2.0 * np.abs(good[w, 1]).max(), (np.abs(bad[w, 1]).max(),
                                                                     np.abs(good[w, 1]).max())


def test_bad_gnss_samples_are_counted_and_ignored():
    p = load_params("xsens_mti").replace(**{"options.gnss_accel": True})
    est = Estimator(p)
    assert not est.update_gnss(1.0, (math.nan, 0.0, 0.0))
    assert est.update_gnss(1.0, (1.0, 0.0, math.nan))  # v_D is optional (GPS_RAW_INT has none)
    assert not est.update_gnss(0.5, (1.0, 0.0, 0.0))  # older than the pending one
    assert est.stats["skipped_gnss"] == 2 and est.stats["gnss"] == 1


def test_without_the_option_gnss_samples_change_nothing():
    """GNSS rows fed with the option off are counted and never used: the latency they carry does not matter."""
    t, a, est = accelerating_run(gnss=False)
    t2, b, _ = accelerating_run(gnss=False, latency_s=0.3)
    assert np.array_equal(a, b) and est.stats["gnss"] == 300 and est.stats["gnss_updates"] == 0


def test_simulated_logs_carry_gnss_velocity():
    """GPS (dataflash) and GPS_RAW_INT (tlog) at 5 Hz, the truth 0.1 s earlier plus 0.05 m/s noise."""
    from mav_ahrs.sim.sensors import simulate_sensors
    from mav_ahrs.sim.trajectory import make_trajectory

    for name in ("high_dynamic.bin", "high_dynamic.tlog"):
        log = read_log(ROOT / "sitl_logs" / name)
        assert 590 <= log.n_gnss <= 602, (name, log.n_gnss)
    sim = simulate_sensors(make_trajectory("high-dynamic", 30, seed=3), load_params("xsens_mti").simulation, seed=3)
    i = np.searchsorted(sim.t_imu_s, sim.t_gnss_s - 0.1)
    err = sim.vel_gnss_n_m_s - sim.vel_n_m_s[i]
    assert 0.03 < err.std() < 0.07


def test_gnss_accel_helps_in_the_simulated_high_dynamic_log():
    p = load_params("xsens_mti")
    from mav_ahrs.pipeline import replay

    base = replay(ROOT / "sitl_logs" / "high_dynamic.bin", p).vs_truth.rms_deg
    aided = replay(ROOT / "sitl_logs" / "high_dynamic.bin",
                   p.replace(**{"options.gnss_accel": True, "options.gnss_latency_s": 0.1})).vs_truth.rms_deg
    assert aided[0] < 0.7 * base[0] and aided[1] < 0.7 * base[1], (base, aided)


def test_trim_turns_the_board_attitude_into_the_vehicle_attitude():
    est = Estimator(load_params("xsens_mti"))
    est.set_trim(math.radians(1.2), math.radians(-0.5))
    est.st.q[:] = quat_from_euler(0.0, 0.0, 0.3)  # the board is level
    roll, pitch, yaw = est.estimate().euler_deg
    assert roll == pytest.approx(-1.2, abs=1e-3) and pitch == pytest.approx(0.5, abs=1e-2)
    assert np.linalg.norm(est.quaternion) == pytest.approx(1.0)


def test_tune_window_syntax(tmp_path):
    from mav_ahrs.errors import MavAhrsError
    from mav_ahrs.tune import split_window

    assert split_window("a.bin@80:200")[1] == (80.0, 200.0)
    assert split_window("a.bin@:200")[1] == (None, 200.0)
    assert split_window("a.bin")[1] is None
    with pytest.raises(MavAhrsError, match="LOG@START:END"):
        split_window("a.bin@80-200")
    cp = run_cli("tune", "sitl_logs/stationary.bin@x:y", "--budget", "2")
    assert cp.returncode == 2 and "LOG@START:END" in cp.stderr and "Traceback" not in cp.stderr


def _still_run(gnss: bool, seconds=40.0, rate=100.0, seed=3):
    """A level vehicle standing still (noisy gyro, accelerometer, magnetometer), GNSS velocity 0 ± 0.05 m/s at 5 Hz:
    (tilt error, reported tilt σ) in deg over the last 10 s, with the default set."""
    rng = np.random.default_rng(seed)
    t, gyr, acc, mag = still_imu(seconds, rate, rng, field_gauss=H_N)
    n = t.size
    gv = np.full((n, 4), np.nan)
    has = np.zeros(n, bool)
    k = np.arange(0, n, int(rate / 5))
    gv[k, 0] = t[k]
    gv[k, 1:] = rng.normal(0.0, 0.05, (k.size, 3))
    has[k] = True
    p = load_params("default").replace(**{"options.gnss_accel": gnss, "environment.declination_deg": 0.0})
    res = estimate_batch(t, gyr, acc, mag, None, params=p, gnss=gv, has_gnss=has)
    late = res.valid & (t > seconds - 10.0)
    e = np.degrees(quat_to_euler(res.q_nb[late]))[:, :2]
    sd = np.degrees(np.sqrt(res.info[late, 6] + res.info[late, 7]))
    return np.sqrt(np.mean(np.sum(e ** 2, axis=1))), sd.mean(), res.stats


def test_at_rest_gnss_does_not_take_the_accelerometer_rows_away():
    """At rest the specific force is gravity: the accelerometer rows hold, and their tilt information is several
    times the GNSS pairs' (velocity noise / 0.2 s).  While GNSS-aided and at rest with the GNSS horizontal velocity
    zero within 3σ of its noise they are used beside the pairs.  Before, the pairs replaced them there too, and the
    filter was less sure of a still vehicle's tilt with GNSS than without it."""
    err_g, sd_g, st = _still_run(gnss=True)
    err_n, sd_n, _ = _still_run(gnss=False)
    assert st["gnss_updates"] > 100 and st["rest_updates"] > 0
    assert sd_g <= 1.05 * sd_n, (sd_g, sd_n)
    assert err_g < 0.1 and err_g < 2.0 * sd_g, (err_g, sd_g)


def test_a_gentle_constant_acceleration_is_no_rest_for_the_tilt():
    """A multirotor accelerating at 1 m/s² at a constant 5.8° pitch passes the rest test (no rotation, |f| within
    0.05 m/s² of g) after its 1 s tilt ramp; its GNSS velocity grows past 0.3 m/s within 0.3 s, so the accelerometer
    rows (which would take the tilt for level) stay off."""
    t, err, est = accelerating_run(gnss=True, a=1.0, base="default")
    assert est.stats["rest_updates"] > 0  # the rest test passed (its zero-rate rows are right: nothing turns)
    late = t > 20.0
    assert np.abs(err[late, :2]).max() < 0.3, np.abs(err[late, :2]).max()
