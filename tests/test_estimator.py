"""Estimator API: live per-sensor updates == batch, bad samples skipped and counted, P stays SPD, output unit."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import ROOT, simulate_arrays, still_imu
from mav_ahrs.core import state as L
from mav_ahrs.estimator import Estimator, estimate_batch


def test_live_updates_equal_batch(mti):
    d, mag, has = simulate_arrays("high-dynamic", 5, mti, duration_s=30)
    batch = estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, mti)
    est = Estimator(mti)
    q_live = np.empty_like(batch.q_nb)
    for i in range(d.t_imu_s.size):
        if has[i]:
            est.update_mag(mag[i])
        est.update_imu(d.t_imu_s[i], d.gyr_rad_s[i], d.acc_m_s2[i])
        q_live[i] = est.quaternion
    assert np.array_equal(q_live, batch.q_nb)  # one kernel, bit-identical
    e = est.estimate()
    assert e.aligned and e.mode in ("non-acc", "low-acc", "high-acc")
    assert np.allclose(e.p_diag, batch.info[-1, L.I_PDIAG:L.I_PDIAG + 9])


def test_the_estimate_is_the_state_as_it_is():
    """``estimate()`` reads the state in one compiled call (``akf.snapshot``): it must say what the state's fields
    and the getters say, in plain Python types, with the trim applied."""
    from mav_ahrs.core.cause import cause_text
    from mav_ahrs.params import load_params

    p = load_params("default").replace(**{"sensor.trim_roll_deg": 2.0, "sensor.trim_pitch_deg": -1.0})
    d, mag, has = simulate_arrays("multirotor", 3, p, duration_s=40)
    est = Estimator(p)
    n = d.t_imu_s.size
    gnss = np.full((n, 4), np.nan)
    has_g = np.zeros(n, bool)
    rows = np.minimum(np.searchsorted(d.t_imu_s, d.t_gnss_s), n - 1)  # the simulated receiver's reports
    gnss[rows, 0] = d.t_imu_s[rows]
    gnss[rows, 1:] = d.vel_gnss_n_m_s
    has_g[rows] = True
    estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, estimator=est, gnss=gnss, has_gnss=has_g)
    e, st = est.estimate(), est.st
    assert np.array_equal(e.q_nb, est.vehicle_quaternion(st.q)) and not np.array_equal(e.q_nb, st.q)
    assert np.array_equal(e.gyro_bias_rad_s, st.gb) and np.array_equal(e.gyro_scale, st.gs)
    assert np.array_equal(e.rate_rad_s, st.w) and np.array_equal(e.p_diag, np.diag(st.P))
    assert e.mode == L.MODE_NAMES[int(st.mode)] and e.alpha_m_s2 == st.alpha and e.recoveries == int(st.n_recover)
    assert e.aligned is True and e.rest is est.rest_detected
    assert e.mag_disturbed is est.magnetic_disturbance_detected and e.gnss_aided is est.gnss_aided
    assert e.gnss_state == est.gnss_state and e.cause == cause_text(est.cause_bits)
    assert est.stats["gnss_updates"] > 50 and e.gnss_aided  # GNSS-aided at the end of the run


@pytest.mark.parametrize("why", ["a pair queued", "the span test deciding"])
def test_gnss_aided_is_what_the_kernel_does(why):
    """``gnss_aided`` (and with it ``AHRS_GNSS``) says whether the δf rows are GNSS-aided as the kernel decides it
    (``gnss.gnss_aiding``): a pair waiting in the confirmation queue, or the span test deciding (the tilt coasts),
    hold the accelerometer rows off, and the estimate must say so."""
    from mav_ahrs.params import load_params

    p = load_params("default")
    est = Estimator(p)
    n = 400
    t = np.arange(n) * 0.01
    estimate_batch(t, np.zeros((n, 3)), np.tile([0.0, 0.0, -9.80665], (n, 1)), np.tile([0.2, 0.0, 0.45], (n, 1)),
                   None, estimator=est)
    assert est.aligned and not est.gnss_aided
    est.update_imu(t[-1] + 0.01, [0.0, 0.0, 0.0], [0.0, 0.0, -9.80665])
    assert est.st.nis_dof == 2.0  # not aided: the accelerometer pair was used (no compass sample came)
    st = est.st
    if why == "a pair queued":
        st.gnss_t_queued = st.t_last
    else:
        st.gnss_span_t0 = st.t_last
    est.update_imu(t[-1] + 0.02, [0.0, 0.0, 0.0], [0.0, 0.0, -9.80665])
    assert est.st.nis_dof == 0.0  # the kernel held the accelerometer rows off: aided
    e = est.estimate()
    assert est.gnss_aided and e.gnss_aided and e.gnss_state == 1


def test_output_is_always_a_unit_quaternion_and_P_spd(mti):
    d, mag, has = simulate_arrays("high-dynamic", 6, mti, duration_s=60)
    est = Estimator(mti)
    r = estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, estimator=est)
    assert np.isfinite(r.q_nb).all()
    assert np.allclose(np.linalg.norm(r.q_nb, axis=1), 1.0, atol=1e-12)
    assert np.allclose(est.st.P, est.st.P.T, atol=0.0)
    assert np.linalg.eigvalsh(est.st.P).min() > 0


def test_bad_samples_are_skipped_counted_and_never_reach_the_state(mti):
    d, mag, has = simulate_arrays("low-dynamic", 7, mti, duration_s=20)
    clean = estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, mti)
    t, gyr, acc = d.t_imu_s.copy(), d.gyr_rad_s.copy(), d.acc_m_s2.copy()
    mag2 = mag.copy()
    # insert bad rows: NaN gyro, inf accel, saturated gyro, time going backwards, NaN magnetometer
    bad_rows = []
    for k, (col, val) in enumerate([("gyr", np.nan), ("acc", np.inf), ("gyr", 1e3), ("t", None), ("acc", -np.inf)]):
        i = 500 + 300 * k
        bad_rows.append((i, col, val))
    rows_t, rows_g, rows_a, rows_m, rows_h = list(t), list(gyr), list(acc), list(mag2), list(has)
    for off, (i, col, val) in enumerate(bad_rows):
        j = i + off
        g, a, tt = rows_g[j].copy(), rows_a[j].copy(), rows_t[j]
        if col == "gyr":
            g[1] = val
        elif col == "acc":
            a[2] = val
        else:
            tt = rows_t[j] - 0.5  # backwards
        rows_t.insert(j + 1, tt if col == "t" else rows_t[j])  # duplicate time for the value faults too
        rows_g.insert(j + 1, g)
        rows_a.insert(j + 1, a)
        rows_m.insert(j + 1, np.array([np.nan, 0.0, 0.0]))
        rows_h.insert(j + 1, True)  # a NaN magnetometer sample arrives with each bad row
    r = estimate_batch(np.array(rows_t), np.array(rows_g), np.array(rows_a), np.array(rows_m), np.array(rows_h),
                       mti)
    st = r.stats
    assert st["skipped_nonfinite"] == 3 and st["skipped_saturated"] == 1 and st["skipped_time"] == 1
    assert st["skipped_mag"] == 5
    good = r.status >= 0
    assert good.sum() == clean.q_nb.shape[0]
    assert np.array_equal(r.q_nb[good], clean.q_nb)  # the bad rows changed nothing
    assert np.isfinite(r.q_nb).all()


def test_gap_holds_attitude_and_is_counted(mti):
    d, mag, has = simulate_arrays("stationary", 8, mti, duration_s=20)
    keep = (d.t_imu_s < 8) | (d.t_imu_s > 9)  # a 1 s hole in the IMU stream
    r = estimate_batch(d.t_imu_s[keep], d.gyr_rad_s[keep], d.acc_m_s2[keep], mag[keep], has[keep], mti)
    assert r.stats["imu_gaps"] == 1
    assert np.isfinite(r.q_nb).all()


def test_initial_alignment_within_1deg_on_a_stationary_log(mti):
    from mav_ahrs.core.quat import quat_to_euler, wrap_pi

    for seed in (21, 22, 23):
        d, mag, has = simulate_arrays("stationary", seed, mti, duration_s=5)
        r = estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, mti)
        i = int(np.flatnonzero(r.status == L.ST_ALIGNED)[0])
        assert d.t_imu_s[i] - d.t_imu_s[0] == pytest.approx(mti.init.align_window_s, abs=0.02)
        err = np.degrees(np.abs(wrap_pi(quat_to_euler(r.q_nb[i]) - d.euler_true_rad[i])))
        assert err.max() < 1.0, err
        # the 1 °/s-class gyro bias is taken from the still window (mean of 1 s: σ ≈ 0.05 °/s)
        assert np.abs(np.degrees(r.gyro_bias[i] - d.gyro_bias_rad_s[i])).max() < 0.25


def _turning_start(rate_deg_s, bias_deg_s, seconds=3.0, hz=100.0, seed=4):
    """A level IMU turning at a steady ``rate_deg_s`` (body axes) from t = 0, its gyro with ``bias_deg_s`` and
    noise, the accelerometer and magnetometer the fixed gravity and field seen from the turning body, with noise."""
    from mav_ahrs.core.quat import quat_from_rotvec, quat_to_dcm

    rng = np.random.default_rng(seed)
    n = int(seconds * hz)
    t = np.arange(n) / hz
    w = np.radians(np.asarray(rate_deg_s, float))
    C = quat_to_dcm(quat_from_rotvec(np.outer(t, w)))  # body -> NED, turning at w from level and north
    g_n = np.array([0.0, 0.0, -9.80665])  # specific force at rest, NED
    m_n = np.array([0.22, 0.05, 0.45])  # gauss, a 62° dip (northern hemisphere: down)
    acc = np.einsum("nji,j->ni", C, g_n) + rng.normal(0, 0.03, (n, 3))
    mag = np.einsum("nji,j->ni", C, m_n) + rng.normal(0, 0.002, (n, 3))
    gyr = w + np.radians(np.asarray(bias_deg_s, float)) + rng.normal(0, np.radians(0.3), (n, 3))
    return t, gyr, acc, mag


def test_a_slow_turn_in_the_alignment_window_is_not_taken_for_gyro_bias():
    """A start that turns at 1 °/s passes the window's spread tests (its gyro is as steady as at rest); the gyro's
    mean there is bias plus turn, and the accelerometer and magnetometer saw the turn.  The aligned bias is the
    bias (the turn seen taken off, fused with the prior), not the mean (1 °/s off before); a still start still
    takes the mean."""
    p = load_params_default()
    bias = (0.3, -0.2, 0.1)
    for rate, tol in (((1.0, 0.0, 0.0), 0.3), ((0.0, 0.8, 0.0), 0.3), ((0.0, 0.0, 0.0), 0.1)):
        t, gyr, acc, mag = _turning_start(rate, bias)
        r = estimate_batch(t, gyr, acc, mag, np.ones(t.size, bool), p)
        i = int(np.flatnonzero(r.status == L.ST_ALIGNED)[0])
        err = np.degrees(r.gyro_bias[i]) - bias
        assert np.abs(err).max() < tol, (rate, err)
        sd = np.degrees(np.sqrt(r.info[i, L.I_PDIAG + 3:L.I_PDIAG + 6]))
        assert (np.abs(err) < 3 * sd).all(), (rate, err, sd)  # and P says how well it knows it
    known = p.replace(**{"sensor.gyro_bias_init_rad_s": 0.0})  # a bias declared known (0): it stays 0, finite
    t, gyr, acc, mag = _turning_start((1.0, 0.0, 0.0), bias)
    r = estimate_batch(t, gyr, acc, mag, np.ones(t.size, bool), known)
    assert np.isfinite(r.q_nb).all() and np.abs(np.degrees(r.gyro_bias)).max() < 0.01 and r.stats["reinit"] == 0


def test_the_low_passed_force_starts_as_the_mean_of_its_samples():
    """The δf rows' low-pass (``core/lowpass.py``) is the running mean of its samples for its first time constant:
    started from one sample it followed that sample's noise for a time constant (a parked PX4's pitch 0.3° off its
    EKF2 for 3 s)."""
    from mav_ahrs.core import lowpass

    p = load_params_default()
    est = Estimator(p)
    ks = est._ks  # the kernel's state record (a structured array of one)
    ks["dt_last"][0] = 0.01
    ks["alp_set"][0] = 0.0
    rng = np.random.default_rng(1)
    x = rng.normal(0.0, 0.5, (250, 3)) + (0.1, -0.2, -9.8)
    a = 0.01 / (p.options.acc_lowpass_s + 0.01)
    for k in range(250):
        before = ks["alp"][0].copy()
        lowpass.lowpass_residual(ks[0], est._kc[0], *x[k])
        if k < 200:  # acc_lowpass_s 2 s at 100 Hz: its first 200 samples are a running mean
            assert np.allclose(ks["alp"][0], x[:k + 1].mean(axis=0), atol=1e-12), k
        elif k > 200:  # then the low-pass of time constant acc_lowpass_s
            assert np.allclose(ks["alp"][0], before + a * (x[k] - before), atol=1e-12), k


def load_params_default():
    from mav_ahrs.params import load_params

    return load_params("default")


def test_tilt_is_limited_by_the_accelerometer_bias(mti):
    """A documented physical limit, not a filter property: with Table 2's 2 mg accelerometer bias, the level
    attitude the filter converges to is off by bias/g (≈ 0.11° per 2 mg), as §2 of the paper says."""
    from mav_ahrs.core.quat import quat_to_euler, wrap_pi

    from mav_ahrs.core.compass import accel_tilt

    p = mti.replace(**{"simulation.acc_bias_m_s2": 0.0196})
    d, mag, has = simulate_arrays("stationary", 31, p, duration_s=120)
    r = estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, p)
    err = wrap_pi(quat_to_euler(r.q_nb[500:]) - d.euler_true_rad[500:]).mean(axis=0)  # averages the tilt wander
    pitch_acc, roll_acc = accel_tilt(*d.acc_m_s2.mean(axis=0))  # eq. 2 on the biased accelerometer
    expected = np.array([roll_acc, pitch_acc]) - d.euler_true_rad[-1, :2]
    assert np.abs(np.degrees(expected)).max() > 0.05  # the bias is visible...
    assert np.allclose(err[:2], expected, atol=math.radians(0.04))  # ...and the filter converges onto it


ALL_OPTIONS = {"options.rest_bias": True, "options.mag_reject": True, "options.acc_lowpass_s": 0.5,
               "options.heading_in_high_acc": True,
               "options.gnss_accel": True, "options.heading_tilt": "filter", "options.dynamic_scalar": "residual",
               "adaptive.acc_gate_sigma": 5.0, "adaptive.heading_gate_sigma": 5.0, "options.gnss_gate_sigma": 5.0,
               "environment.earth_rate": True, "environment.latitude_deg": -35.0}


def test_pure_python_kernel_matches_numba(tmp_path):
    """The kernel runs unchanged without numba (MAV_AHRS_NO_NUMBA=1): with every option on, a whole simulated log
    (GNSS included) replays through the session to bit-identical outputs."""
    from mav_ahrs.params import load_params
    from mav_ahrs.tune import params_yaml

    log = tmp_path / "hd.bin"
    cp = subprocess.run([sys.executable, "-m", "mav_ahrs.cli", "simulate", "--scenario", "high-dynamic",
                         "--duration", "12", "--seed", "4", "--out", str(log)], cwd=ROOT, capture_output=True,
                        text=True, timeout=120)
    assert cp.returncode == 0, cp.stderr
    pf = tmp_path / "all.yaml"
    pf.write_text(params_yaml(load_params("xsens_mti").replace(**ALL_OPTIONS), "every option"))
    code = (
        "import sys, numpy as np; from mav_ahrs.params import load_params; from mav_ahrs.io.mavlog import read_log;"
        "from mav_ahrs.pipeline import replay_log; from mav_ahrs.core._jit import JIT_ENABLED;"
        "r = replay_log(read_log(sys.argv[2]), load_params(sys.argv[3]));"
        "np.save(sys.argv[1], np.column_stack([r.batch.q_nb, r.batch.info])); print(JIT_ENABLED, r.batch.stats)"
    )
    outs, stats = {}, {}
    for flag in ("0", "1"):
        path = tmp_path / f"q_{flag}.npy"
        env = dict(os.environ, MAV_AHRS_NO_NUMBA=flag)
        cp = subprocess.run([sys.executable, "-c", code, str(path), str(log), str(pf)], cwd=ROOT, env=env,
                            capture_output=True, text=True, timeout=300)
        assert cp.returncode == 0, cp.stderr
        jit, stats[flag] = cp.stdout.strip().split(" ", 1)
        assert jit == ("True" if flag == "0" else "False")
        outs[flag] = np.load(path)
    assert outs["0"].shape[0] == 1201 and np.array_equal(outs["0"], outs["1"])
    assert stats["0"] == stats["1"] and "'gnss_updates': 0" not in stats["0"] and "'rest_updates': 0" not in \
        stats["0"]


def test_the_tlog_scanner_reads_the_same_without_numba(tmp_path):
    """The fast tlog reader's compiled scan (``io/tlogfile.py``) in plain Python (MAV_AHRS_NO_NUMBA=1) gives the
    same samples: its CRC once did uint8 arithmetic that wrapped there and refused every telemetry log."""
    code = ("import sys, numpy as np; from mav_ahrs.io.mavlog import read_log; L = read_log(sys.argv[2]);"
            "np.save(sys.argv[1], np.column_stack([L.t_s, L.gyr_rad_s, L.acc_m_s2]))")
    out = {}
    for flag in ("0", "1"):
        path = tmp_path / f"imu_{flag}.npy"
        cp = subprocess.run([sys.executable, "-W", "error::RuntimeWarning", "-c", code, str(path),
                             str(ROOT / "sitl_logs" / "low_dynamic_scaled_imu2.tlog")], cwd=ROOT,
                            env=dict(os.environ, MAV_AHRS_NO_NUMBA=flag), capture_output=True, text=True,
                            timeout=120)
        assert cp.returncode == 0, cp.stderr
        out[flag] = np.load(path)
    assert out["0"].shape[0] == 2001 and np.array_equal(out["0"], out["1"])


def test_the_kernel_cache_is_keyed_by_the_sources_even_when_numba_was_imported_first(tmp_path):
    """The numba cache lives in a directory keyed by a hash of every compiled source (``core/_jit.py``: numba alone
    would keep a caller compiled against an edited callee).  numba reads NUMBA_CACHE_DIR when it is imported, so a
    script that imported numba before mav_ahrs had its kernels cached in ``__pycache__`` beside the sources
    instead, with the stale-callee problem; now numba's config is set too.  Both import orders give the same
    directory, under XDG_CACHE_HOME."""
    code = ("import os, sys\n"
            "if sys.argv[1] == 'numba-first':\n    import numba\n"
            "import mav_ahrs.core._jit as j\nimport numba\n"
            "print(os.environ['NUMBA_CACHE_DIR']); print(numba.config.CACHE_DIR)")
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    dirs = []
    for order in ("numba-first", "mav-ahrs-first"):
        cp = subprocess.run([sys.executable, "-c", code, order], cwd=ROOT, env=env, capture_output=True, text=True,
                            timeout=60)
        assert cp.returncode == 0, cp.stderr
        env_dir, config_dir = cp.stdout.split()
        assert env_dir == config_dir and env_dir.startswith(str(tmp_path / "mav-ahrs" / "numba")), cp.stdout
        dirs.append(env_dir)
    assert dirs[0] == dirs[1]


def test_the_zero_rate_updates_learn_the_bias_per_second_whatever_the_imu_rate():
    """The rest update's σ is per sample at the reference rate, as the other rows' R (``ratescale.py``): a gyro at
    rest for 20 s learns its bias as well at 25 Hz as at 400 Hz (its noise of one density: a per-sample σ ∝
    √rate).  Per sample at every rate, the 400 Hz gyro was 4x as sure of its bias (σ ratio 4) as the 25 Hz one."""
    p = load_params_default()
    rng = np.random.default_rng(7)
    sd = {}
    for hz in (25.0, 400.0):
        t, gyr, acc, mag = still_imu(20.0, hz, rng, bias_deg_s=(0.3, -0.2, 0.1), gyr_std_rad_s=np.radians(0.2))
        r = estimate_batch(t, gyr, acc, mag, np.ones(t.size, bool), p)
        assert r.stats["rest_updates"] > 0.9 * 17.0 * hz  # at rest from the alignment + rest_time_s on
        sd[hz] = np.degrees(np.sqrt(r.info[-1, L.I_PDIAG + 3:L.I_PDIAG + 6]))
    ratio = sd[25.0] / sd[400.0]
    assert (np.abs(ratio - 1.0) < 0.25).all(), (sd, ratio)


def test_rest_learns_the_bias_from_its_window_at_once_not_from_its_first_noisy_samples():
    """When rest is detected, the rest_time of still samples it waited for are one row per axis with R / n (as VQF
    learns its bias from the rest window): 0.1 s later the bias is within 0.04 °/s RMS of the truth over 10 still
    starts (gyro noise 0.3 °/s per sample at 100 Hz, as a parked PX4's), and the tilt stays within 0.1° on average.
    Learnt sample by sample from the detection on, the first samples' noise moved the bias by 0.06-0.10 °/s RMS
    while its P was still the alignment's, and the tilt integrated it (0.13° on average)."""
    from mav_ahrs.core.quat import quat_to_euler

    p = load_params_default()
    bias = np.array([0.3, -0.2, 0.1])
    err, tilt = [], []
    for seed in range(10):
        t, gyr, acc, mag = still_imu(6.0, 100.0, np.random.default_rng(100 + seed), bias_deg_s=bias,
                                     gyr_std_rad_s=np.radians(0.3))
        r = estimate_batch(t, gyr, acc, mag, np.ones(t.size, bool), p)
        i = np.searchsorted(t, 1.0 + p.options.rest_time_s + 0.1)  # 0.1 s after rest is detected
        err.append(np.degrees(r.info[i, L.I_GB:L.I_GB + 3]) - bias)
        tilt.append(np.abs(np.degrees(quat_to_euler(r.q_nb[r.valid]))[:, :2]).max())
    rms = np.sqrt(np.mean(np.square(err), axis=0))
    assert (rms < 0.04).all(), rms
    assert np.mean(tilt) < 0.1, tilt


def test_a_slow_turn_after_motion_is_no_rest_window_for_the_bias():
    """A slow turn passes the rest test (0.8 °/s, below its 1.7 °/s).  After a faster turn, rest's wait then holds
    only the slow one: its mean disagrees with the bias learnt so far beyond χ²(3) at p = 0.001 and is not used, so
    the z bias stays within 0.05 °/s of the truth (used, it was 0.11-0.17 °/s off)."""
    p = load_params_default()
    for seed in range(3):
        t, gyr, acc, mag = still_imu(14.0, 100.0, np.random.default_rng(200 + seed), bias_deg_s=(0.3, -0.2, 0.1),
                                     gyr_std_rad_s=np.radians(0.3))
        w = np.where((t >= 7.0) & (t < 8.0), np.radians(5.0), 0.0) + np.where((t >= 8.0) & (t < 9.6),
                                                                              np.radians(0.8), 0.0)
        gyr[:, 2] += w
        psi = np.cumsum(w) / 100.0  # the body turns about z: the field turns the other way in the body
        m = mag.copy()
        mag[:, 0] = np.cos(psi) * m[:, 0] + np.sin(psi) * m[:, 1]
        mag[:, 1] = -np.sin(psi) * m[:, 0] + np.cos(psi) * m[:, 1]
        r = estimate_batch(t, gyr, acc, mag, np.ones(t.size, bool), p)
        after = t >= 9.6
        assert np.abs(np.degrees(r.info[after, L.I_GB + 2]) - 0.1).max() < 0.05, seed


def test_a_slow_rocking_the_gyro_calls_rest_is_not_learnt_as_bias():
    """A body that stays in place but rocks (roll ±3° over 20 s: at most 0.94 °/s, below the rest test's 1.7 °/s,
    as a ground vehicle on its suspension or a boat) passes the gyro's rest test sample by sample, and while the
    bias is still uncertain the wait's mean cannot tell the rocking from a bias.  The accelerometer sees gravity
    turn in the body frame over the wait (the alignment's line-fit test, χ² at p = 0.001), so there is no rest; once
    the bias is known, the low-passed rate shows the rocking against it.
    Taken for rest (the per-sample test alone, before 2026-12-18), the x bias was learnt as the rocking: 0.61-0.64
    °/s off over these seeds, the roll 1.4-1.7° RMS off.  What is left (0.07-0.2 °/s, roll 0.12-0.50°) is rocking
    slower than the accelerometer can see in 1.5 s, near its turning points, where the body is as good as still."""
    from mav_ahrs.core.quat import quat_to_euler

    p = load_params_default()
    hz = 100.0
    for seed in range(4):
        t, gyr, acc, mag = still_imu(40.0, hz, np.random.default_rng(300 + seed), bias_deg_s=(0.1, -0.05, 0.05),
                                     gyr_std_rad_s=np.radians(0.3))
        ph = np.random.default_rng(400 + seed).uniform(0.0, 2.0 * np.pi)
        roll = np.radians(3.0) * np.sin(2.0 * np.pi * t / 20.0 + ph)
        gyr[:, 0] += np.radians(3.0) * 2.0 * np.pi / 20.0 * np.cos(2.0 * np.pi * t / 20.0 + ph)
        c, s = np.cos(roll), np.sin(roll)  # a roll of the body: the fixed vectors turn the other way in it
        a, m = acc.copy(), mag.copy()
        acc[:, 1], acc[:, 2] = c * a[:, 1] + s * a[:, 2], -s * a[:, 1] + c * a[:, 2]
        mag[:, 1], mag[:, 2] = c * m[:, 1] + s * m[:, 2], -s * m[:, 1] + c * m[:, 2]
        r = estimate_batch(t, gyr, acc, mag, np.ones(t.size, bool), p)
        late = t >= 10.0
        assert np.abs(np.degrees(r.info[late, L.I_GB]) - 0.1).max() < 0.3, seed
        e = np.degrees(quat_to_euler(r.q_nb[late & r.valid])[:, 0] - roll[late & r.valid])
        assert np.sqrt(np.mean(e ** 2)) < 0.8, seed
