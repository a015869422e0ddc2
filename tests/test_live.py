"""The live service over real UDP sockets on 127.0.0.1: mav-ahrs sim-autopilot -> mav-ahrs run -> listeners.

Every process is bounded (--duration, timeouts) and killed in a finally block."""
from __future__ import annotations

import csv
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import ROOT

PY = sys.executable


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def spawn(*args):
    return subprocess.Popen([PY, "-m", "mav_ahrs.cli", *map(str, args)], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def finish(p, timeout=60):
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        out, err = p.communicate()
    return p.returncode, out, err


class Listener(threading.Thread):
    """A third-party pymavlink ground station on udpin:127.0.0.1:PORT collecting what it receives."""

    def __init__(self, port, seconds, key=None):
        super().__init__(daemon=True)
        from mav_ahrs.io.mavconn import mavutil

        self.conn = mavutil().mavlink_connection(f"udpin:127.0.0.1:{port}", robust_parsing=True)
        if key is not None:
            self.conn.setup_signing(key, sign_outgoing=False)
        self.seconds = seconds
        self.msgs = []
        self.bad = 0
        self.done = threading.Event()  # set to stop listening before ``seconds`` are up
        self.arrivals = {}  # message type -> local arrival times (monotonic s)

    def run(self):
        end = time.monotonic() + self.seconds
        while time.monotonic() < end and not self.done.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.1)
            if m is None:
                continue
            if m.get_type() == "BAD_DATA":
                self.bad += 1
            else:
                self.msgs.append(m)
                self.arrivals.setdefault(m.get_type(), []).append(time.monotonic())
        self.conn.close()

    def of(self, kind):
        return [m for m in self.msgs if m.get_type() == kind]


def run_pair(tmp_path, scenario="low-dynamic", duration=24, speed=4.0, seed=5, run_s=None, ap_args=(),
             run_args=(), listen=True, key=None, wait_gcs=True):
    """The service (``run``) and a simulated autopilot as two processes on 127.0.0.1.  With ``wait_gcs`` the
    autopilot's clock starts once the service answers its heartbeat, and SIGINT stops the service half a second
    after the autopilot has finished: what the service sees does not depend on how loaded the machine is
    (``run_s`` is only a cap).  Without it (a service that must not answer) both run on their own clocks."""
    port, out_port = free_port(), free_port()
    run_s = run_s or duration / speed + (40 if wait_gcs else 4)
    listener = Listener(out_port, run_s + 1, key=key) if listen else None
    if listener:
        listener.start()
    svc = spawn("run", "--master", f"udpin:127.0.0.1:{port}", "--out", f"udpout:127.0.0.1:{out_port}",
                "--duration", run_s, "--status-interval", 0, "--params", "xsens_mti", "--imu-rate", 100,
                "--record", tmp_path / "rec.tlog", "--csv", tmp_path / "live.csv", *run_args)
    if not wait_gcs:
        time.sleep(0.8)  # the service binds its port first
    ap = spawn("sim-autopilot", "--out", f"udpout:127.0.0.1:{port}", "--scenario", scenario, "--duration", duration,
               "--speed", speed, "--seed", seed, *(("--wait-gcs", 30) if wait_gcs else ()), *ap_args)
    try:
        rc_ap, out_ap, err_ap = finish(ap, timeout=duration / speed + 40)
        if wait_gcs:
            time.sleep(0.5)  # the last datagrams
            svc.send_signal(signal.SIGINT)
        rc, out, err = finish(svc, timeout=run_s + 30)
    finally:
        for p in (ap, svc):
            if p.poll() is None:
                p.kill()
    if listener:
        time.sleep(0.3)
        listener.done.set()
        listener.join(timeout=5)
    assert rc_ap == 0, err_ap
    assert "no ground station within" not in out_ap, out_ap
    return rc, out, err, listener


def truth(scenario, duration, seed):
    from mav_ahrs.params import load_params
    from mav_ahrs.sim.sensors import simulate_sensors
    from mav_ahrs.sim.trajectory import make_trajectory

    p = load_params("xsens_mti")
    return simulate_sensors(make_trajectory(scenario, duration, seed=seed), p.simulation, seed=seed)


def rms_vs_truth(att_msgs, sim):
    from mav_ahrs.core.quat import quat_to_euler, wrap_pi
    from mav_ahrs.sim.logs import BOOT_OFFSET_S

    t = np.array([m.time_boot_ms * 1e-3 - BOOT_OFFSET_S + sim.t_imu_s[0] for m in att_msgs])
    q = np.array([[m.q1, m.q2, m.q3, m.q4] for m in att_msgs])
    idx = np.clip(np.searchsorted(sim.t_imu_s, t - 1e-4), 0, sim.t_imu_s.size - 1)
    assert np.abs(sim.t_imu_s[idx] - t).max() < 1e-3
    e = np.degrees(wrap_pi(quat_to_euler(q) - sim.euler_true_rad[idx]))
    return np.sqrt(np.mean(e ** 2, axis=0))


def test_live_attitude_matches_truth_and_replay(tmp_path):
    rc, out, err, lis = run_pair(tmp_path, scenario="high-dynamic", duration=60, speed=8.0, seed=5)
    assert rc == 0, err
    assert "stopped (SIGINT)" in out and "Traceback" not in err
    att = lis.of("ATTITUDE_QUATERNION")
    assert len(att) > 2500  # 50 Hz over ~59 s of sensor time
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 191 for m in att)
    q = np.array([[m.q1, m.q2, m.q3, m.q4] for m in att])
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6)
    rms_live = rms_vs_truth(att, truth("high-dynamic", 60, 5))
    # the same stream recorded and replayed: identical estimates (one code path) and the same accuracy
    from conftest import run_cli

    cp = run_cli("replay", tmp_path / "rec.tlog", "--params", "xsens_mti", "--csv", tmp_path / "replay.csv",
                 "--json", tmp_path / "replay.json")
    assert cp.returncode == 0, cp.stderr
    live_rows = list(csv.DictReader(open(tmp_path / "live.csv")))
    replay_rows = list(csv.DictReader(open(tmp_path / "replay.csv")))
    assert len(live_rows) == len(replay_rows) > 5000
    for a, b in zip(live_rows, replay_rows):
        assert a == b
    import json

    rep = json.load(open(tmp_path / "replay.json"))["vs_truth"]["rms_deg"]
    rms_replay = np.array([rep["roll"], rep["pitch"], rep["yaw"]])
    assert (rms_live < np.maximum(1.25 * rms_replay, rms_replay + 0.1)).all(), (rms_live, rms_replay)
    assert (rms_live < 1.0).all(), rms_live  # the paper's high-dynamic claim holds live too
    # telemetry
    names = {m.name for m in lis.of("NAMED_VALUE_FLOAT")}
    assert {"AHRS_MODE", "AHRS_ALPHA", "AHRS_GBX", "AHRS_GBY", "AHRS_GBZ", "AHRS_HSTD", "AHRS_TSTD", "AHRS_DATT",
            "AHRS_DYAW"} <= names
    modes = {m.value for m in lis.of("NAMED_VALUE_FLOAT") if m.name == "AHRS_MODE"}
    assert {0.0, 2.0} <= modes
    hb = [m for m in lis.of("HEARTBEAT") if m.get_srcComponent() == 191]
    assert hb and hb[0].type == 18 and hb[0].autopilot == 8
    # the simulated autopilot's Mahony filter is far off in the turns: the second-opinion warning fires
    warn = [m for m in lis.of("STATUSTEXT") if "off autopilot" in m.text or " deg off AP: " in m.text]
    assert 1 <= len(warn) <= 60 / 5 / 10 + 2  # rate-limited (10 s wall interval)
    # whole in STATUSTEXT; with the likely cause when one is seen ("... deg off AP: GNSS rejected")
    assert all(len(m.text) <= 50 and (m.text.endswith("deg off autopilot") or " deg off AP: " in m.text)
               for m in warn)


def test_the_warm_up_compiles_every_kernel_entry_the_service_calls():
    """The service compiles (or loads) its kernels before the autopilot's first sample, GNSS included: a fresh
    interpreter's dispatchers are empty until called, and after ``warm_up`` the IMU, compass and GNSS entry points
    all hold their machine code (the GNSS one was compiled on the first GPS fix: a 0.6 s stall in flight)."""
    code = ("import json; from mav_ahrs.live.service import LiveService; from mav_ahrs.live.config import RunConfig;"
            "from mav_ahrs.params import load_params; import mav_ahrs.core.akf as akf;"
            "from mav_ahrs.core._jit import JIT_ENABLED;"
            "LiveService(RunConfig(), load_params('default')).warm_up();"
            "print(json.dumps([JIT_ENABLED] + [len(getattr(f, 'signatures', [1])) for f in "
            "(akf.process_imu, akf.process_mag, akf.process_gnss)]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr
    import json

    jit, *compiled = json.loads(out.stdout.strip().splitlines()[-1])
    assert jit and all(n >= 1 for n in compiled), (jit, compiled)  # numba is a runtime dependency


def test_live_gnss_aided_matches_replay(tmp_path):
    """GPS_RAW_INT from the autopilot feeds the GNSS-compensated δf rows live (AHRS_GNSS = 1), and the recorded
    tlog replays to the same rows: a GNSS sample is used between the same two IMU samples in both.  The autopilot
    has COMPASS_AUTODEC set: live and replay take the same WMM declination at the same sample, and the same
    EK3_MAG_M_NSE."""
    from conftest import run_cli
    from mav_ahrs.params import load_params
    from mav_ahrs.tune import params_yaml

    pf = tmp_path / "gnss.yaml"
    pf.write_text(params_yaml(load_params("xsens_mti").replace(**{"options.gnss_accel": True,
                                                                   "options.gnss_latency_s": 0.1,
                                                                   "options.compass_noise_from_autopilot": True}),
                              "gnss test"))
    rc, out, err, lis = run_pair(tmp_path, scenario="high-dynamic", duration=30, speed=5.0, seed=6,
                                 run_args=("--params", pf), ap_args=("--autodec",))
    assert rc == 0, err
    # COMPASS_AUTODEC with COMPASS_DEC 0: the declination of the World Magnetic Model at the first fix, live too
    assert "from WMM at the first GPS fix" in out, out
    # the autopilot's EKF3 magnetometer noise sizes the heading row, live and in the replay of the recording
    assert "compass noise 0.05 gauss from EK3_MAG_M_NSE" in out, out
    used = int(out.split(" GNSS velocities (")[1].split(" used")[0])
    assert used > 100, out
    gnss = [m.value for m in lis.of("NAMED_VALUE_FLOAT") if m.name == "AHRS_GNSS"]
    assert gnss and gnss[-1] == 1.0
    cp = run_cli("replay", tmp_path / "rec.tlog", "--params", pf, "--csv", tmp_path / "replay.csv")
    assert cp.returncode == 0, cp.stderr
    live_rows = list(csv.DictReader(open(tmp_path / "live.csv")))
    replay_rows = list(csv.DictReader(open(tmp_path / "replay.csv")))
    assert len(live_rows) == len(replay_rows) > 2500
    assert all(a == b for a, b in zip(live_rows, replay_rows))
    rms_live = rms_vs_truth(lis.of("ATTITUDE_QUATERNION"), truth("high-dynamic", 30, 6))
    assert (rms_live < 1.0).all(), rms_live


def test_faults_silence_garbage_other_systems_nan(tmp_path):
    rc, out, err, lis = run_pair(tmp_path, scenario="low-dynamic", duration=40, speed=4.0, seed=6,
                                 ap_args=("--silence-at", 12, "--silence-for", 20, "--garbage-every", 50,
                                          "--other-system-every", 40, "--nan-every", 60, "--bad-fields-every", 45),
                                 run_args=("--set", "options.compass_noise_from_autopilot=true"))
    assert rc == 0, err
    assert "Traceback" not in err
    # ATTITUDE yaw inf / roll 1e30, COMPASS_DEC NaN / 1e30, AHRS_TRIM_X 3 rad, EK3_MAG_M_NSE 1e30, AHRS_EKF_TYPE
    # NaN, a GPS fix off the globe: ignored and counted; the genuine COMPASS_DEC (12.8°), EK3_MAG_M_NSE (0.05 gauss)
    # and no trim stand
    assert "declination 12.80° from COMPASS_DEC" in out and "vehicle trim" not in out
    assert "compass noise 0.05 gauss from EK3_MAG_M_NSE" in out and "compass noise 1e+30" not in out, out
    bad_fields = int(out.strip().splitlines()[-1].split(" bad fields")[0].split()[-1])
    assert bad_fields > 20, out.strip().splitlines()[-1]
    summary = out.strip().splitlines()[-1]
    assert "link silent for" in out
    gaps = int(summary.split(" link gaps")[0].split()[-1])
    longest = float(summary.split("longest ")[1].split(" s)")[0])
    assert gaps >= 1 and 4.0 < longest < 7.0, summary
    bad = int(summary.split(" bad packets")[0].split()[-1])
    other = int(summary.split(" from other systems")[0].split()[-1])
    nonfinite = int(summary.split(" non-finite")[0].split()[-1])
    assert bad > 10 and other > 10 and nonfinite > 10, summary
    # still running after the silence: attitude keeps coming with sensor time past the gap
    att = lis.of("ATTITUDE_QUATERNION")
    tb = np.array([m.time_boot_ms for m in att]) * 1e-3 - 5.0
    assert (tb > 35).any() and (tb < 10).any()
    q = np.array([[m.q1, m.q2, m.q3, m.q4] for m in att])
    assert np.isfinite(q).all()


def test_reboot_and_trim_live_equals_replay(tmp_path):
    """An autopilot with 5° of roll trim (AHRS_TRIM_X) that reboots 12 s in.  Live re-aligns and carries on; the
    ATTITUDE_QUATERNION, the live CSV and the replay of the recorded tlog agree sample for sample, all in the
    vehicle frame (a level board reads roll −5°), and AHRS_DATT compares vehicle with vehicle."""
    from conftest import run_cli

    rc, out, err, lis = run_pair(tmp_path, scenario="stationary", duration=30, speed=5.0, seed=7,
                                 ap_args=("--reboot-at", 12, "--trim-roll", 5))
    assert rc == 0, err
    assert "reboot detected" in out and "vehicle trim roll 5.00°" in out
    summary = out.strip().splitlines()[-1]
    assert " 1 reboots" in summary
    att = lis.of("ATTITUDE_QUATERNION")
    tb = np.array([m.time_boot_ms for m in att]) * 1e-3
    back = np.flatnonzero(np.diff(tb) < -1.0)
    assert back.size == 1  # time_boot_ms restarted once
    after = tb[back[0] + 1:]
    assert after.size > 200 and after[0] < 3.0  # re-aligned and streaming again on the new time base
    # the recording replays to the very same rows, across the reboot
    cp = run_cli("replay", tmp_path / "rec.tlog", "--params", "xsens_mti", "--csv", tmp_path / "replay.csv")
    assert cp.returncode == 0, cp.stderr
    assert "1 reboots" in cp.stdout and "scores are per boot segment" in cp.stdout
    live_rows = list(csv.DictReader(open(tmp_path / "live.csv")))
    replay_rows = list(csv.DictReader(open(tmp_path / "replay.csv")))
    assert len(live_rows) == len(replay_rows) > 2000
    assert all(a == b for a, b in zip(live_rows, replay_rows))
    # every ATTITUDE_QUATERNION is the CSV row of its sample (float32 on the wire)
    k = 0
    for m in att:
        while round(float(live_rows[k]["time_s"]) * 1e3) != m.time_boot_ms:
            k += 1
        q = np.array([float(live_rows[k][c]) for c in ("qw", "qx", "qy", "qz")])
        assert np.allclose([m.q1, m.q2, m.q3, m.q4], q, atol=2e-7)
    roll = np.array([float(r["roll_deg"]) for r in live_rows[-500:]])
    board_roll = np.degrees(truth("stationary", 30, 7).euler_true_rad[:, 0]).mean()  # the board is not level
    assert np.abs(roll - (board_roll - 5.0)).max() < 0.5  # the vehicle's roll, trim applied
    datt = np.array([m.value for m in lis.of("NAMED_VALUE_FLOAT") if m.name == "AHRS_DATT"])
    datt = datt[np.isfinite(datt)]
    assert datt.size > 20 and np.median(datt) < 2.5  # like with like (untrimmed it would sit at ≈ 5°)
    vs_truth = float(cp.stdout.split("vs truth (SIMSTATE): RMS yaw ")[1].split("°")[0])
    assert vs_truth < 1.0  # scored per boot segment against the vehicle-frame SIMSTATE


def test_an_autopilot_that_never_answers_and_reboots_live_equals_replay(tmp_path):
    """The gate's timeout path live: no parameter ever answered, so after 3 s of sample time the samples run on the
    params' declination; a reboot 12 s in.  The live CSV and the replay of the recorded tlog agree row for row."""
    from conftest import run_cli

    rc, out, err, lis = run_pair(tmp_path, scenario="low-dynamic", duration=24, speed=6.0, seed=11,
                                 ap_args=("--no-params", "--reboot-at", 12))
    assert rc == 0, err
    assert "no COMPASS_DEC, COMPASS_AUTODEC, AHRS_TRIM_X, AHRS_TRIM_Y within 3 s" in out, out
    assert " 1 reboots" in out.strip().splitlines()[-1], out
    cp = run_cli("replay", tmp_path / "rec.tlog", "--params", "xsens_mti", "--csv", tmp_path / "replay.csv")
    assert cp.returncode == 0, cp.stderr
    assert "1 reboots" in cp.stdout
    live_rows = list(csv.DictReader(open(tmp_path / "live.csv")))
    replay_rows = list(csv.DictReader(open(tmp_path / "replay.csv")))
    assert len(live_rows) == len(replay_rows) > 1500
    assert all(a == b for a, b in zip(live_rows, replay_rows))


def test_auto_falls_back_to_raw_imu(tmp_path):
    rc, out, err, lis = run_pair(tmp_path, scenario="stationary", duration=20, speed=5.0, seed=8,
                                 ap_args=("--supported", "RAW_IMU,SCALED_IMU2"), run_args=("--params", "xsens_mti"))
    assert rc == 0, err
    assert "refused" in out and "using RAW_IMU" in out
    assert len(lis.of("ATTITUDE_QUATERNION")) > 100


def test_signing(tmp_path):
    import hashlib

    key = hashlib.sha256(b"mav-ahrs test").digest()
    # unsigned autopilot, signing service: every message refused, nothing estimated
    rc, out, err, lis = run_pair(tmp_path, scenario="stationary", duration=12, speed=6.0, seed=9,
                                 run_args=("--signing-passphrase", "mav-ahrs test", "--heartbeat-timeout", 0),
                                 listen=False, wait_gcs=False)  # the service must not answer it
    assert rc == 0, err
    summary = out.strip().splitlines()[-1]
    assert " 0 IMU samples" in summary and int(summary.split(" unsigned rejected")[0].split()[-1]) > 50
    # ... unless allowed
    rc, out, err, lis = run_pair(tmp_path, scenario="stationary", duration=12, speed=6.0, seed=9,
                                 run_args=("--signing-passphrase", "mav-ahrs test", "--allow-unsigned"), key=key)
    assert rc == 0, err
    assert len(lis.of("ATTITUDE_QUATERNION")) > 100
    # signed autopilot: accepted; the listener with the key verifies the service's signatures
    rc, out, err, lis = run_pair(tmp_path, scenario="stationary", duration=12, speed=6.0, seed=9,
                                 ap_args=("--signing-passphrase", "mav-ahrs test"),
                                 run_args=("--signing-passphrase", "mav-ahrs test"), key=key)
    assert rc == 0, err
    att = lis.of("ATTITUDE_QUATERNION")
    assert len(att) > 100 and all(m._signed for m in att)
    assert lis.bad == 0


@pytest.mark.parametrize("reuse", [False, True], ids=["plain", "SO_REUSEADDR"])
def test_busy_udp_port_is_a_one_line_error(reuse):
    """Also when the holder shares the port with SO_REUSEADDR, as MAVProxy and pymavlink do (the second program
    would otherwise start and starve)."""
    port = free_port()
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if reuse:
        blocker.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    blocker.bind(("127.0.0.1", port))
    try:
        cp = subprocess.run([PY, "-m", "mav_ahrs.cli", "run", "--master", f"udpin:127.0.0.1:{port}", "--duration",
                             "3"], cwd=ROOT, capture_output=True, text=True, timeout=60)
    finally:
        blocker.close()
    assert cp.returncode == 2, (cp.stdout, cp.stderr)
    assert len(cp.stderr.strip().splitlines()) == 1 and "Traceback" not in cp.stderr
    assert "in use" in cp.stderr and f"127.0.0.1:{port}" in cp.stderr


def test_unreachable_serial_port_is_a_one_line_error():
    cp = subprocess.run([PY, "-m", "mav_ahrs.cli", "run", "--master", "/dev/ttyNOPE0,921600", "--duration", "3"],
                        cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert cp.returncode == 2, (cp.stdout, cp.stderr)
    assert len(cp.stderr.strip().splitlines()) == 1 and "Traceback" not in cp.stderr
    assert "/dev/ttyNOPE0" in cp.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_stops_cleanly_with_a_summary(sig):
    """Also a signal during startup (the kernels' warm-up): the handlers are in place before the link opens, so
    the service still stops with its summary.  The signal is sent as soon as the port is bound, not after a guess."""
    port = free_port()
    p = spawn("run", "--master", f"udpin:127.0.0.1:{port}", "--duration", 30)
    try:
        from mav_ahrs.sim.loopback import wait_bound

        wait_bound(port)
        p.send_signal(sig)
        rc, out, err = finish(p, timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
    assert rc == 0, err
    assert f"stopped ({sig.name})" in out and "Traceback" not in err


def test_mavproxy_as_ground_station(tmp_path):
    """The README's recipe, with MAVProxy (PyPI MAVProxy) as the ground station: the simulated autopilot sends to
    the service, the service's telemetry goes to MAVProxy, started as the README says (`--target-system 1
    --target-component 191`); its `status NAMED_VALUE_FLOAT*` and `status ATTITUDE_QUATERNION` show our values, and
    its tlog holds our telemetry.  (Free ports stand in for the README's 14551 / 14550.)"""
    mavproxy = shutil.which("mavproxy.py")
    assert mavproxy, "MAVProxy is not installed (pip install MAVProxy)"
    port, gcs_port = free_port(), free_port()
    gcs = subprocess.Popen([PY, mavproxy, "--master", f"udpin:127.0.0.1:{gcs_port}", "--target-system", "1",
                            "--target-component", "191", "--logfile", str(tmp_path / "gcs.tlog"),
                            "--default-modules", "", "--state-basedir", str(tmp_path)], cwd=tmp_path,
                           stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    svc = spawn("run", "--master", f"udpin:127.0.0.1:{port}", "--out", f"udpout:127.0.0.1:{gcs_port}", "--duration",
                60, "--status-interval", 0)
    ap = spawn("sim-autopilot", "--out", f"udpout:127.0.0.1:{port}", "--scenario", "low-dynamic", "--duration", 24,
               "--speed", 3, "--wait-gcs", 30)
    try:
        finish(ap, timeout=40)
        gcs.stdin.write("status NAMED_VALUE_FLOAT*\nstatus ATTITUDE_QUATERNION\n")
        gcs.stdin.flush()
        time.sleep(1.5)
        svc.send_signal(signal.SIGINT)
        rc, out, err = finish(svc, timeout=40)
        assert rc == 0, err
    finally:
        for p in (ap, svc):
            if p.poll() is None:
                p.kill()
        gcs.send_signal(signal.SIGTERM)
        try:
            shown, _ = gcs.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            gcs.kill()
            shown, _ = gcs.communicate()
    for name in ("AHRS_MODE", "AHRS_DATT", "AHRS_HSTD", "AHRS_TSTD"):
        assert f"name : {name}" in shown, shown[-3000:]
    assert "ATTITUDE_QUATERNION {" in shown, shown[-3000:]
    from mav_ahrs.io.mavconn import mavutil

    m = mavutil().mavlink_connection(str(tmp_path / "gcs.tlog"))
    counts = {}
    names = set()
    while (x := m.recv_match()) is not None:
        counts[x.get_type()] = counts.get(x.get_type(), 0) + 1
        if x.get_type() == "NAMED_VALUE_FLOAT":
            names.add(x.name)
    assert counts.get("ATTITUDE_QUATERNION", 0) > 200, counts
    assert {"AHRS_MODE", "AHRS_ALPHA", "AHRS_HSTD", "AHRS_DATT"} <= names


def test_config_file_and_flag_override(tmp_path):
    from mav_ahrs.live.config import load_run_config

    cfg = load_run_config(str(ROOT / "deploy" / "mav-ahrs.yaml"))
    assert cfg.master == "udpin:127.0.0.1:14551" and cfg.out == ["udpout:127.0.0.1:14550"]
    assert cfg.component_id == 191 and cfg.imu_message == "auto"
    bad = tmp_path / "c.yaml"
    bad.write_text("master: udpin:127.0.0.1:1\nimu_rate: 5\n")
    cp = subprocess.run([PY, "-m", "mav_ahrs.cli", "run", "--config", str(bad)], cwd=ROOT, capture_output=True,
                        text=True, timeout=60)
    assert cp.returncode == 2 and "unknown key 'imu_rate'" in cp.stderr and "c.yaml" in cp.stderr
    assert len(cp.stderr.strip().splitlines()) == 1
    # a flag overrides the file: the --master given on the command line is the one that is opened
    good = tmp_path / "g.yaml"
    port = free_port()
    good.write_text(f"master: udpin:127.0.0.1:{port}\nduration_s: 30\n")
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", port))
    try:
        port2 = free_port()
        cp = subprocess.run([PY, "-m", "mav_ahrs.cli", "run", "--config", str(good), "--master",
                             f"udpin:127.0.0.1:{port2}", "--duration", "1"], cwd=ROOT, capture_output=True,
                            text=True, timeout=60)
    finally:
        blocker.close()
    assert cp.returncode == 0, cp.stderr
    assert f"udpin:127.0.0.1:{port2}" in cp.stdout and "stopped (duration 1 s)" in cp.stdout


def test_tcp_link_and_losing_it():
    """--master tcp:HOST:PORT to an autopilot listening on TCP; when it goes away the service reports it and keeps
    trying; when an autopilot listens there again (rebooted: its time starts over) the service reconnects, re-aligns
    and streams again; SIGINT once the second autopilot has finished stops it cleanly.  Nothing here waits on a fixed
    wall-clock budget (the service's --duration is only a cap), so a loaded machine changes nothing asserted."""
    port, out_port = free_port(), free_port()
    lis = Listener(out_port, 60)
    lis.start()
    ap_args = ("--out", f"tcpin:127.0.0.1:{port}", "--scenario", "stationary", "--duration", 16, "--speed", 8,
               "--wait-gcs", 20)  # each autopilot's clock starts once the service speaks
    ap = spawn("sim-autopilot", *ap_args)
    ap.stdout.readline()  # its first line comes once it listens (a fixed sleep lost the race on a loaded machine)
    svc = spawn("run", "--master", f"tcp:127.0.0.1:{port}", "--out", f"udpout:127.0.0.1:{out_port}", "--duration",
                40, "--status-interval", 0, "--params", "xsens_mti")
    ap2 = None
    try:
        finish(ap, timeout=40)
        time.sleep(1.5)  # the service finds the link gone and keeps reconnecting
        ap2 = spawn("sim-autopilot", *ap_args)
        finish(ap2, timeout=40)
        time.sleep(0.5)
        svc.send_signal(signal.SIGINT)
        rc, out, err = finish(svc, timeout=20)
    finally:
        for p in (ap, ap2, svc):
            if p is not None and p.poll() is None:
                p.kill()
    time.sleep(0.3)
    lis.done.set()
    lis.join(timeout=5)
    assert rc == 0, err
    assert "Traceback" not in err + out
    assert "lost" in out and "open again" in out and "stopped (SIGINT)" in out, out
    assert "reboot detected" in out and " 1 reboots" in out, out  # its IMU and ATTITUDE times: one reboot
    att = lis.of("ATTITUDE_QUATERNION")
    tb = np.array([m.time_boot_ms for m in att]) * 1e-3
    back = np.flatnonzero(np.diff(tb) < -1.0)
    assert back.size == 1, tb  # the second autopilot's time starts over
    assert back[0] > 40 and tb.size - back[0] > 40  # streaming before the loss and after the reconnect


def test_stdout_never_read_never_blocks_the_loop(tmp_path):
    """`mav-ahrs run` with its stdout a pipe nobody reads (shrunk to one page, so it fills within a second): status
    lines every 0.1 s and an autopilot whose parameters are garbage (a line each, before the limit).  The attitude
    keeps coming with no gap over 100 ms, the run ends on time, and stderr says how many lines were dropped."""
    import fcntl

    port, out_port = free_port(), free_port()
    lis = Listener(out_port, 30)
    lis.start()
    r, w = os.pipe()
    fcntl.fcntl(w, 1031, 4096)  # F_SETPIPE_SZ: the smallest pipe Linux makes
    t0 = time.monotonic()
    svc = subprocess.Popen([PY, "-m", "mav_ahrs.cli", "run", "--master", f"udpin:127.0.0.1:{port}", "--out",
                            f"udpout:127.0.0.1:{out_port}", "--duration", "8", "--status-interval", "0.1",
                            "--params", "xsens_mti", "--imu-rate", "100"], cwd=ROOT, stdout=w,
                           stderr=subprocess.PIPE, text=True)
    os.close(w)
    ap = spawn("sim-autopilot", "--out", f"udpout:127.0.0.1:{port}", "--scenario", "stationary", "--duration", 20,
               "--speed", 1, "--bad-fields-every", 3, "--wait-gcs", 30)
    try:
        err = svc.communicate(timeout=40)[1]  # stderr only: stdout is never read
        elapsed = time.monotonic() - t0
    finally:
        for p in (ap, svc):
            if p.poll() is None:
                p.kill()
        os.close(r)
    lis.done.set()
    lis.join(timeout=5)
    assert svc.returncode == 0, err
    assert "Traceback" not in err and "output lines dropped: stdout was not being read" in err, err
    assert elapsed < 8 + 15, elapsed  # the kernel's start-up, then its 8 s: it did not hang on the pipe
    t = np.array([m.time_boot_ms for m in lis.of("ATTITUDE_QUATERNION")]) * 1e-3
    assert t.size > 150, t.size
    arrivals = np.array(lis.arrivals["ATTITUDE_QUATERNION"])
    assert np.diff(arrivals).max() < 0.1, np.sort(np.diff(arrivals))[-5:]
