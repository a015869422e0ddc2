"""``mav-ahrs fleet``: a results row per log (unreadable ones too), an events table, a summary PNG; locally and on
a real Dask scheduler and worker on 127.0.0.1, with the same results."""
import csv
import os
import shutil
import socket
import subprocess
import sys
import time

import pytest

from conftest import ROOT, run_cli, shared_log
from mav_ahrs.fleet import EVENT_COLUMNS, RESULT_COLUMNS


@pytest.fixture(scope="module")
def fleet_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet")
    for name in ("stationary.bin", "low_dynamic_scaled_imu2.tlog", "high_dynamic.bin"):
        shutil.copy(ROOT / "sitl_logs" / name, d / name)
    shutil.copy(shared_log("sitl_copter47_guided.bin"), d / "copter47.bin")
    (d / "sub").mkdir()
    (d / "sub" / "junk.tlog").write_bytes(b"this is not a telemetry log" * 100)
    (d / "notes.txt").write_text("not a log suffix: ignored")
    return d


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_fleet_local(fleet_dir, tmp_path):
    out, ev, png = tmp_path / "r.csv", tmp_path / "e.csv", tmp_path / "r.png"
    cp = run_cli("fleet", fleet_dir, "--out", out, "--events", ev, "--jobs", "2", "--threshold", "10")
    assert cp.returncode == 0, cp.stderr
    rows = {os.path.basename(r["log"]): r for r in read_csv(out)}
    assert set(rows) == {"stationary.bin", "low_dynamic_scaled_imu2.tlog", "high_dynamic.bin", "copter47.bin",
                         "junk.tlog"}
    assert list(read_csv(out)[0].keys()) == list(RESULT_COLUMNS)
    assert "no IMU samples" in rows["junk.tlog"]["error"] and rows["junk.tlog"]["rms_yaw_deg"] == ""
    for name in ("stationary.bin", "high_dynamic.bin", "copter47.bin", "low_dynamic_scaled_imu2.tlog"):
        r = rows[name]
        assert r["error"] == "" and r["reference"] in ("SIM", "SIMSTATE")
        assert 0 <= float(r["rms_roll_deg"]) < 5 and float(r["imu_rate_hz"]) > 0 and float(r["duration_s"]) > 20
    c47 = rows["copter47.bin"]
    assert c47["vehicle"].startswith("Copter") and "V4.7" in c47["firmware"] and c47["autopilot_estimator"] == "EKF3"
    assert float(c47["ekf_vs_dcm_deg"]) > 0  # ATT against AHR2
    # the simulated autopilot (a plain Mahony filter) loses its yaw in the high-dynamic run: events, and the truth
    # says it was the autopilot that went wrong
    events = read_csv(ev)
    assert list(events[0].keys()) == list(EVENT_COLUMNS)
    hd = [e for e in events if e["log"].endswith("high_dynamic.bin")]
    assert hd and int(rows["high_dynamic.bin"]["events"]) == len(hd)
    assert all(e["wrong"] == "autopilot" and float(e["peak_deg"]) > 10 for e in hd)
    assert png.exists() and png.stat().st_size > 10_000
    assert "junk.tlog" in cp.stdout  # the unreadable log is named with its reason


def test_fleet_parquet_and_bad_arguments(fleet_dir, tmp_path):
    pq = pytest.importorskip("pyarrow.parquet")
    out = tmp_path / "r.parquet"
    cp = run_cli("fleet", fleet_dir / "stationary.bin", fleet_dir / "sub" / "junk.tlog", "--out", out,
                 "--jobs", "1", "--summary", "none", "--no-progress")
    assert cp.returncode == 0, cp.stderr
    t = pq.read_table(out).to_pylist()
    assert [os.path.basename(r["log"]) for r in t] == ["stationary.bin", "junk.tlog"]
    assert t[0]["rms_yaw_deg"] < 1 and t[1]["error"]
    cp = run_cli("fleet", fleet_dir, "--out", tmp_path / "r.xlsx")
    assert cp.returncode == 2 and "give a .csv or .parquet" in cp.stderr and "Traceback" not in cp.stderr
    cp = run_cli("fleet", tmp_path / "nothing-*.bin", "--out", tmp_path / "r.csv")
    assert cp.returncode == 2 and "matches no file" in cp.stderr


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_port(port, timeout):
    t_end = time.time() + timeout
    while time.time() < t_end:
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return True
        time.sleep(0.2)
    return False


def test_fleet_on_a_dask_cluster(fleet_dir, tmp_path):
    pytest.importorskip("distributed")
    port = free_port()
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched = subprocess.Popen(dask + ["--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                             stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        assert wait_port(port, 60), "the Dask scheduler did not start"
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}",
                                   "--nworkers", "1", "--nthreads", "1", "--no-dashboard", "--host", "127.0.0.1"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        local, remote = tmp_path / "local.csv", tmp_path / "dask.csv"
        cp = run_cli("fleet", fleet_dir, "--out", local, "--jobs", "1", "--summary", "none", "--no-progress")
        assert cp.returncode == 0, cp.stderr
        cp = run_cli("fleet", fleet_dir, "--out", remote, "--scheduler", f"tcp://127.0.0.1:{port}",
                     "--no-progress", timeout=240)
        assert cp.returncode == 0, cp.stderr
        assert "Dask cluster" in cp.stderr
        skip = {"seconds"}
        a = [{k: v for k, v in r.items() if k not in skip} for r in read_csv(local)]
        b = [{k: v for k, v in r.items() if k not in skip} for r in read_csv(remote)]
        assert a == b
        assert (tmp_path / "dask.png").exists()
    finally:
        for p in (worker, sched):
            if p is not None:
                p.terminate()
                try:
                    p.wait(10)
                except subprocess.TimeoutExpired:
                    p.kill()


def test_fleet_scores_a_window_and_records_which():
    """--start/--end and --in-flight per log; the row says what was scored (a simulated log has no flight phases:
    scored whole, and said)."""
    from mav_ahrs.fleet import evaluate_log
    from mav_ahrs.params import load_params

    p = load_params("default")
    r = evaluate_log(shared_log("copter33_log171.bin"), p, in_flight=True)["row"]
    assert r["score_window"] == "in flight" and 80 < r["score_start_s"] < 90 and r["score_end_s"] > 200, r
    r = evaluate_log(ROOT / "sitl_logs" / "stationary.bin", p, in_flight=True)["row"]
    assert r["score_window"] == "whole (no flight phases in the log)" and not r["error"], r
    r = evaluate_log(ROOT / "sitl_logs" / "stationary.bin", p, start=10.0, end=20.0)["row"]
    assert r["score_window"] == "given" and r["score_start_s"] == 10.0 and 900 < r["n_reference"] < 1100, r  # 10 s
