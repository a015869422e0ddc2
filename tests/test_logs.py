"""Simulated logs are real ArduPilot logs: pymavlink's own readers and mavlogdump.py accept them; replay reads them
and the shared real logs."""
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from conftest import ROOT, run_cli, shared_log
from mav_ahrs.io.mavlog import read_log
from mav_ahrs.params import load_params
from mav_ahrs.pipeline import replay_log


def mavlogdump():
    p = shutil.which("mavlogdump.py") or str(Path(sysconfig.get_path("scripts")) / "mavlogdump.py")
    assert Path(p).exists(), "pymavlink's mavlogdump.py not installed"
    return p


@pytest.fixture(scope="module")
def sim_logs(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim")
    out = {}
    for name, extra in [("hd.bin", []), ("hd.tlog", []), ("hd_raw.tlog", ["--tlog-imu", "RAW_IMU"]),
                        ("hd_scaled3.tlog", ["--tlog-imu", "SCALED_IMU3"])]:
        cp = run_cli("simulate", "--scenario", "high-dynamic", "--duration", "20", "--seed", "77", "--out", d / name,
                     *extra)
        assert cp.returncode == 0, cp.stderr
        out[name] = d / name
    return out


def test_dataflash_is_read_by_pymavlink(sim_logs):
    m = mavutil.mavlink_connection(str(sim_logs["hd.bin"]))
    counts = {}
    dec = None
    while (msg := m.recv_match()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
        if msg.get_type() == "PARM" and msg.Name == "COMPASS_DEC":
            dec = msg.Value
    assert counts["IMU"] == 2001 and counts["MAG"] == 2001 and counts["SIM"] == 2001 and counts["ATT"] > 150
    assert dec == pytest.approx(np.radians(12.8), rel=1e-6)


@pytest.mark.parametrize("name,imu", [("hd.tlog", "HIGHRES_IMU"), ("hd_raw.tlog", "RAW_IMU"),
                                      ("hd_scaled3.tlog", "SCALED_IMU3")])
def test_tlog_is_read_by_pymavlink(sim_logs, name, imu):
    m = mavutil.mavlink_connection(str(sim_logs[name]))
    counts = {}
    while (msg := m.recv_match()) is not None:
        counts[msg.get_type()] = counts.get(msg.get_type(), 0) + 1
    assert counts[imu] == 2001 and counts["SIMSTATE"] > 150 and counts["ATTITUDE"] > 150
    assert counts.get("BAD_DATA", 0) == 0


@pytest.mark.parametrize("name,types", [("hd.bin", "IMU,MAG,SIM,ATT,PARM"), ("hd.tlog", "HIGHRES_IMU,SIMSTATE")])
def test_mavlogdump_reads_them(sim_logs, name, types):
    cp = subprocess.run([sys.executable, mavlogdump(), "--types", types, str(sim_logs[name])], capture_output=True,
                        text=True, timeout=120)
    assert cp.returncode == 0, cp.stderr
    first = types.split(",")[0]
    assert cp.stdout.count(f"{first} {{") == 2001


def test_units_survive_the_round_trip(sim_logs):
    """IMU in the .bin equals the simulator's SI values; MAG in milligauss reads back as gauss (1 mG steps); the
    RAW_IMU tlog carries mG / mrad/s / mgauss and converts back within its quantisation."""
    a = read_log(sim_logs["hd.bin"])
    b = read_log(sim_logs["hd_raw.tlog"])
    assert a.n_imu == b.n_imu == 2001
    assert np.allclose(a.gyr_rad_s, b.gyr_rad_s, atol=0.6e-3)
    assert np.allclose(a.acc_m_s2, b.acc_m_s2, atol=0.6e-3 * 9.81)
    m = a.mag_gauss[a.has_mag]
    assert np.allclose(m * 1000, np.round(m * 1000))
    assert 0.45 < np.linalg.norm(m, axis=1).mean() < 0.55
    assert a.truth.name == "SIM" and b.truth.name == "SIMSTATE"
    assert a.param("COMPASS_DEC") == pytest.approx(b.param("COMPASS_DEC"), rel=1e-6)


def test_replay_csv_json_plot(sim_logs, tmp_path):
    csv, js, png = tmp_path / "o.csv", tmp_path / "o.json", tmp_path / "o.png"
    cp = run_cli("replay", sim_logs["hd.bin"], "--params", "xsens_mti", "--csv", csv, "--json", js, "--plot", png)
    assert cp.returncode == 0, cp.stderr
    assert "vs truth (SIM)" in cp.stdout and "declination 12.80° (COMPASS_DEC)" in cp.stdout
    import csv as csvmod
    import json

    rows = list(csvmod.DictReader(open(csv)))
    assert len(rows) == 2001 - 100  # from the aligned sample on: the 1 s alignment window is not written
    for col in ("time_s", "qw", "qx", "qy", "qz", "roll_deg", "pitch_deg", "yaw_deg", "mode", "alpha", "recoveries"):
        assert col in rows[0]
    assert float(rows[0]["time_s"]) == pytest.approx(6.0)  # the log's TimeUS * 1e-6: 5 s + the 1 s window
    assert float(rows[-1]["time_s"]) == pytest.approx(25.0)
    assert {r["mode"] for r in rows} >= {"non-acc", "high-acc"} and "align" not in {r["mode"] for r in rows}
    q = np.array([[float(r[c]) for c in ("qw", "qx", "qy", "qz")] for r in rows])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-7)
    j = json.load(open(js))
    assert j["vs_truth"]["reference"] == "SIM" and j["samples"]["imu"] == 2001
    assert png.stat().st_size > 10_000


def test_tlog_time_is_time_usec(sim_logs, tmp_path):
    csv = tmp_path / "t.csv"
    cp = run_cli("replay", sim_logs["hd_scaled3.tlog"], "--params", "xsens_mti", "--csv", csv)
    assert cp.returncode == 0, cp.stderr
    lines = csv.read_text().splitlines()
    assert lines[1].startswith("6.000000,")  # SCALED_IMU3 time_boot_ms * 1e-3 (first aligned sample: 5 s + 1 s)


def test_committed_logs_are_reproducible(tmp_path):
    """sitl_logs/ is exactly what scripts/make_sitl_logs.py writes (deterministic seeds)."""
    cp = run_cli("simulate", "--scenario", "stationary", "--seed", "1001", "--duration", "30", "--out",
                 tmp_path / "s.bin")
    assert cp.returncode == 0, cp.stderr
    assert (tmp_path / "s.bin").read_bytes() == (ROOT / "sitl_logs" / "stationary.bin").read_bytes()


# ------------------------------------------------------------------------------------------------ real logs

def test_copter47_sitl_against_sim_truth():
    """ArduCopter 4.7 SITL: roll and pitch <= 1.0°, yaw <= 2.0° against SIM, with params/ardupilot_sitl.yaml."""
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay

    r = replay(shared_log("sitl_copter47_guided.bin"), load_params("ardupilot_sitl"))
    roll, pitch, yaw = r.vs_truth.rms_deg
    assert r.vs_truth.reference == "SIM" and r.vs_truth.n > 300
    assert roll <= 1.0 and pitch <= 1.0 and yaw <= 2.0, r.vs_truth.rms_deg
    # the paper-faithful compass (accelerometer tilt, eq. 2) passes too, with less margin on yaw
    r2 = replay(shared_log("sitl_copter47_guided.bin"),
                load_params("ardupilot_sitl").replace(**{"options.heading_tilt": "accelerometer"}))
    assert max(r2.vs_truth.rms_deg[:2]) <= 1.0 and r2.vs_truth.rms_deg[2] <= 2.0, r2.vs_truth.rms_deg
    assert r.declination_source == "COMPASS_DEC"


def test_copter47_imu_instance_is_selectable():
    a = read_log(shared_log("sitl_copter47_guided.bin"), imu_instance=0)
    b = read_log(shared_log("sitl_copter47_guided.bin"), imu_instance=1, mag_instance=1)
    assert a.n_imu > 800 and b.n_imu > 800
    assert not np.array_equal(a.gyr_rad_s[:100], b.gyr_rad_s[:100])


def test_copter33_timems_and_imu2_mag2():
    a = read_log(shared_log("copter33_log171.bin"), imu_instance=0)
    b = read_log(shared_log("copter33_log171.bin"), imu_instance=1, mag_instance=1)
    assert a.imu_source == "IMU" and b.imu_source == "IMU instance 1"
    assert a.n_imu == b.n_imu == 11916 and a.n_mag > 2000 and b.n_mag > 2000
    assert a.t_s[0] == pytest.approx(11.46)  # TimeMS * 1e-3
    assert a.truth is None and a.autopilot.name == "ATT"
    cp = run_cli("replay", shared_log("copter33_log171.bin"), "--params", "ardupilot_sitl", "--imu", "1",
                 "--mag", "1", "--end", "200")
    assert cp.returncode == 0, cp.stderr
    assert "vs the autopilot's estimate (ATT; no truth in this log)" in cp.stdout


def test_copter33_autodec_declination_from_the_gps_fix():
    """COMPASS_DEC is logged as 0 with COMPASS_AUTODEC = 1: the autopilot used the declination at its position
    (Canberra, ≈ 12.7° E); so does the session, from the World Magnetic Model at the first 3D fix, from the fix
    on (as live: the first 34 s of the log, before the fix, run on the params' declination)."""
    from mav_ahrs.samples import GpsFix

    a = read_log(shared_log("copter33_log171.bin"))
    fix_row = next(r for r, ev in a.controls if isinstance(ev, GpsFix))
    assert a.t_s[fix_row] == pytest.approx(45.1, abs=0.1)
    r = replay_log(a, load_params("default"))
    assert r.declination_rad == pytest.approx(np.radians(12.69), abs=np.radians(0.05))
    assert "WMM" in r.declination_source and "COMPASS_AUTODEC" in r.declination_source


def test_plane_tlog_raw_imu_and_scaled_imu2():
    a = read_log(shared_log("sitl_plane_vtol.tlog"))
    b = read_log(shared_log("sitl_plane_vtol.tlog"), imu_instance=1)
    assert a.imu_source == "RAW_IMU" and b.imu_source == "SCALED_IMU2"
    assert a.n_imu > 700 and b.n_imu > 700 and a.truth.name == "SIMSTATE"
    cp = run_cli("compare", shared_log("sitl_plane_vtol.tlog"), "--params", "ardupilot_sitl")
    assert cp.returncode == 0, cp.stderr
    assert "liwang2013 (AKF_III)" in cp.stdout and "autopilot (ATTITUDE)" in cp.stdout


def test_imu_instances_are_averaged_sample_by_sample():
    a = read_log(shared_log("copter33_log171.bin"), imu_instance=0)
    b = read_log(shared_log("copter33_log171.bin"), imu_instance=1)
    ab = read_log(shared_log("copter33_log171.bin"), imu_instance="0,1")
    assert ab.imu_source == "IMU instances 0, 1 averaged" and ab.n_imu == a.n_imu
    assert np.allclose(ab.gyr_rad_s, (a.gyr_rad_s + b.gyr_rad_s) / 2) and np.allclose(ab.acc_m_s2,
                                                                                    (a.acc_m_s2 + b.acc_m_s2) / 2)
    # the default, --imu auto: the IMUs the autopilot's estimator uses (Copter 3.3's EKF1 blends 0 and 1)
    auto = read_log(shared_log("copter33_log171.bin"))
    assert auto.imu_source == "IMU instances 0, 1 averaged (--imu auto: EKF1 blends IMUs 0 and 1)"
    assert np.array_equal(auto.gyr_rad_s, ab.gyr_rad_s)
    c47 = read_log(shared_log("sitl_copter47_guided.bin"))
    assert c47.imu_source == "IMU (--imu auto: EKF3's primary core runs on IMU 0)"
    from mav_ahrs.io.mavlog import auto_imu_instances

    ek3 = {"AHRS_EKF_TYPE": 3.0, "EK3_IMU_MASK": 6.0, "EK3_PRIMARY": 1.0}  # cores on IMUs 1 and 2, the second primary
    assert auto_imu_instances(ek3, [0, 1, 2])[0] == (2,)
    assert auto_imu_instances({"AHRS_EKF_TYPE": 2.0}, [0, 1])[0] == (0,)  # EK2_IMU_MASK's default 3, primary 0
    assert auto_imu_instances({"AHRS_EKF_TYPE": 0.0}, [1, 2])[0] == (1,)  # DCM: the first IMU in the log
    assert auto_imu_instances({}, [0])[0] == (0,)
    cp = run_cli("compare", shared_log("sitl_plane_vtol.tlog"), "--imu", "0,1")
    assert cp.returncode == 2 and "dataflash" in cp.stderr and len(cp.stderr.strip().splitlines()) == 1
    cp = run_cli("compare", shared_log("copter33_log171.bin"), "--imu", "zero")
    assert cp.returncode == 2 and "comma list" in cp.stderr


def test_copter33_gnss_and_trim_are_read():
    log = read_log(shared_log("copter33_log171.bin"))
    assert log.n_gnss > 1000  # GPS at 5 Hz with a 3D fix, stamped with T (boot ms), not TimeMS (GPS week ms)
    v = log.gnss[log.has_gnss]
    assert np.all(np.abs(v[:, 0] - log.t_s[log.has_gnss]) < 0.03) and np.abs(v[:, 1:3]).max() < 25.0
    assert (log.param("AHRS_TRIM_X"), log.param("AHRS_TRIM_Y")) == pytest.approx((0.020520, 0.005282), abs=1e-5)


def test_copter33_stays_with_arducopters_ekf():
    """The real Copter 3.3 flight, Loiter 80-200 s, default params (not tuned on this log), IMUs 0 and 1 averaged:
    behaviour, not a figure (the figures are in benchmarks/generalization.py): the estimate never leaves the
    neighbourhood of ArduPilot's EKF (ATT) — no sample beyond 10° roll/pitch or 20° yaw — every quaternion is finite
    and unit, and the GNSS acceleration is what keeps the tilt of the accelerating multirotor.  The flight ends in a
    crash at 239 s (ATT rolls through 137° to 177° and stays inverted): there the GNSS pairs stop agreeing with the
    IMU (rejected) and the tilt recovers from the accelerometer; no recovery before it."""
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay

    r = replay(shared_log("copter33_log171.bin"), load_params("default"), imu_instance=(0, 1), window=(80, 200))
    s = r.vs_autopilot
    assert s.n > 1000 and np.all(s.max_deg[:2] < 10.0) and s.max_deg[2] < 20.0, (s.rms_deg, s.max_deg)
    q = r.batch.q_nb[r.batch.valid]
    assert np.isfinite(q).all() and np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    from mav_ahrs.core.state import I_RECOV

    rec = r.batch.info[:, I_RECOV]
    assert r.batch.stats["gnss_updates"] > 500 and (rec[r.batch.t_s < 238.0] == 0).all()
    r0 = replay(shared_log("copter33_log171.bin"), load_params("default").replace(**{"options.gnss_accel": False}),
                imu_instance=(0, 1), window=(80, 200))
    assert r0.vs_autopilot.rms_deg[0] > 1.3 * s.rms_deg[0]


def test_copter47_against_sim_beside_the_ekf():
    """Copter 4.7 SITL against SIM, default params: yaw and pitch at least as good as ArduPilot's EKF on the same
    log.  Roll is not: the 25 Hz logged gyro x carries an aliased ±0.5 rad/s oscillation (README)."""
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay

    r = replay(shared_log("sitl_copter47_guided.bin"), load_params("default"), imu_instance=(0, 1))
    ours, ekf = r.vs_truth.rms_deg, r.autopilot_vs_truth.rms_deg
    assert ours[1] <= ekf[1] and ours[2] <= ekf[2], (ours, ekf)
    assert ekf[0] < 0.2 and ours[0] < 0.5, (ours, ekf)  # a bound: roll is the known shortfall (README)


@pytest.mark.parametrize("path", sorted((ROOT / "sitl_logs").glob("*.bin")), ids=lambda p: p.name)
def test_committed_dataflash_logs_read_without_a_complaint(path):
    """pymavlink's DFReader reads every committed simulated log without printing anything (the real formats of
    ArduPilot Copter 4.7: GPS with GMS/GWk, FMTU units), and mavlogdump.py exits 0."""
    import contextlib
    import io

    from pymavlink import DFReader

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        r = DFReader.DFReader_binary(str(path), zero_time_base=False)
        n = 0
        while r.recv_msg() is not None:
            n += 1
    assert n > 1000 and buf.getvalue() == "", buf.getvalue()[:300]
    sim = r.formats[r.name_to_id["SIM"]] if hasattr(r, "name_to_id") else None
    assert sim is None or sim.units[1] == "deg"
    cp = subprocess.run([sys.executable, mavlogdump(), "--types", "GPS", str(path)], capture_output=True, text=True,
                        timeout=120)
    assert cp.returncode == 0 and "bad msg" not in cp.stdout + cp.stderr


def test_a_tlog_without_compass_dec_takes_the_wmm_at_its_first_fix(tmp_path):
    """A telemetry log with no COMPASS_DEC (and no AUTODEC): as ArduPilot's COMPASS_AUTODEC default does, the
    declination is the World Magnetic Model's at the first 3-D fix, on the log's own date (the record time), and
    the summary says so.  Without it the yaw carries the whole declination (12.8° here) as an error."""
    import struct

    src = mavutil.mavlink_connection(str(ROOT / "sitl_logs" / "high_dynamic.tlog"))
    out = tmp_path / "nodec.tlog"
    dropped = 0
    with open(out, "wb") as f:
        while (m := src.recv_match()) is not None:
            if m.get_type() == "PARAM_VALUE" and m.param_id.rstrip("\x00") in ("COMPASS_DEC", "COMPASS_AUTODEC"):
                dropped += 1
                continue
            f.write(struct.pack(">Q", int(m._timestamp * 1e6)) + m.get_msgbuf())
    assert dropped > 0
    p = load_params("default")
    r = replay_log(read_log(out), p)
    assert r.declination_source.startswith("WMM at the first GPS fix"), r.declination_source
    assert "model date 2026-01-01" in r.declination_source, r.declination_source
    assert abs(np.degrees(r.declination_rad) - 12.8) < 0.5  # the simulator's field: 12.8° east
    with_dec = replay_log(read_log(ROOT / "sitl_logs" / "high_dynamic.tlog"), p)
    assert r.vs_truth.rms_deg[2] < with_dec.vs_truth.rms_deg[2] + 0.5, (r.vs_truth.rms_deg, with_dec.vs_truth.rms_deg)
    zero = replay_log(read_log(out), p.replace(**{"environment.declination_deg": 0.001}))  # the params say: no WMM
    assert zero.vs_truth.rms_deg[2] > 3 * r.vs_truth.rms_deg[2] + 5.0, (zero.vs_truth.rms_deg, r.vs_truth.rms_deg)


def test_a_replay_keeps_no_per_sample_errors_until_they_are_asked_for():
    """Memory (issue 23): the score holds its RMS and maximum, and computes the per-sample errors again when the fleet
    or a plot first reads ``err_deg`` — the same numbers the RMS came from."""
    r = replay_log(read_log(ROOT / "sitl_logs" / "high_dynamic.bin"), load_params("default"))
    s = r.vs_truth
    assert s.n > 1000 and s._err is None
    e = s.err_deg
    assert e.shape == (s.n, 3) and e.dtype == np.float32 and s._err is e
    np.testing.assert_allclose(np.sqrt(np.mean(e.astype(float) ** 2, axis=0)), s.rms_deg, rtol=1e-5)
    np.testing.assert_allclose(np.abs(e).max(axis=0), s.max_deg, rtol=1e-5)
    assert r.log.truth.euler_rad.dtype == np.float32  # a 400 Hz truth track of a long log: half the size
