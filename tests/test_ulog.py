"""PX4 ULog replay through pyulog: replay, compare and fleet read the shared PX4 log, scored against PX4's own
vehicle_attitude."""
import csv
import json

import pytest

from conftest import SHARED, run_cli

ULG = SHARED / "data" / "ulog" / "px4_sample_tagged.ulg"


def test_replay_and_compare_a_px4_ulog(tmp_path):
    assert ULG.exists(), f"{ULG} missing: the tests need ../shared beside the clone (as CI has)"
    cp = run_cli("replay", ULG, "--csv", tmp_path / "u.csv", "--json", tmp_path / "u.json")
    assert cp.returncode == 0, cp.stderr
    assert "ulog" in cp.stdout and "sensor_combined" in cp.stdout and "vehicle_magnetometer" in cp.stdout
    assert "vs the autopilot's estimate (vehicle_attitude" in cp.stdout
    assert "declination 2.98° (EKF2_MAG_DECL)" in cp.stdout  # PX4's parameter, named as such
    # EKF2_MAG_NOISE sizes the heading row (compass_noise_from_autopilot), in the summary and the JSON
    assert "heading σ from 0.05 gauss (EKF2_MAG_NOISE)" in cp.stdout, cp.stdout
    assert json.loads((tmp_path / "u.json").read_text())["compass_noise_gauss"] == pytest.approx(0.05)
    rows = list(csv.DictReader(open(tmp_path / "u.csv")))
    assert len(rows) > 1500 and float(rows[0]["time_s"]) > 0  # the ULog timestamp in seconds
    line = next(x for x in cp.stdout.splitlines() if "RMS yaw" in x)
    yaw = float(line.split("RMS yaw ")[1].split("°")[0])
    assert yaw < 5.0, line  # a bound, not a tuned figure: a parked SITL vehicle, the default set
    cp = run_cli("replay", ULG, "--imu", "1")  # vehicle_imu instance 1: delta angles and velocities
    assert cp.returncode == 0 and "vehicle_imu instance 1" in cp.stdout, cp.stderr
    cp = run_cli("compare", ULG)
    assert cp.returncode == 0 and "vehicle_attitude" in cp.stdout, cp.stderr


def test_fleet_reads_ulog(tmp_path):
    out = tmp_path / "r.csv"
    cp = run_cli("fleet", ULG.parent, "--out", out, "--jobs", "1", "--summary", "none", "--no-progress")
    assert cp.returncode == 0, cp.stderr
    (row,) = list(csv.DictReader(open(out)))
    assert row["kind"] == "ulog" and row["reference"] == "vehicle_attitude" and row["error"] == ""
    assert row["vehicle"].startswith("PX4") and row["firmware"].startswith("PX4 v")

