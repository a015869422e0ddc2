"""Bad input: one-line error naming what and where, exit code 2, no traceback; readable parts still replay."""
import random

import numpy as np
import pytest

from conftest import ROOT, run_cli
from mav_ahrs.io.writers import DataflashWriter


def one_line_error(cp, *needles):
    assert cp.returncode == 2, (cp.returncode, cp.stdout, cp.stderr)
    err = cp.stderr.strip()
    assert "Traceback" not in cp.stderr and len(err.splitlines()) == 1, cp.stderr
    assert err.startswith("mav-ahrs: error: ")
    for n in needles:
        assert n in err, err
    return err


def test_missing_log(tmp_path):
    one_line_error(run_cli("replay", tmp_path / "nope.bin"), "nope.bin", "not found")


def test_empty_log(tmp_path):
    (tmp_path / "e.bin").write_bytes(b"")
    one_line_error(run_cli("replay", tmp_path / "e.bin"), "e.bin", "empty")


@pytest.mark.parametrize("suffix", [".bin", ".tlog"])
def test_random_bytes(tmp_path, suffix):
    f = tmp_path / f"r{suffix}"
    f.write_bytes(random.Random(5).randbytes(100_000))
    one_line_error(run_cli("replay", f), f.name, "no IMU samples")


def test_unknown_extension(tmp_path):
    f = tmp_path / "x.csv"
    f.write_text("a,b\n")
    one_line_error(run_cli("replay", f), "x.csv", "unknown log type")


@pytest.mark.parametrize("name,cut", [("low_dynamic.bin", 400_000), ("high_dynamic.tlog", 300_123)])
def test_truncated_log_replays_what_is_there(tmp_path, name, cut):
    f = tmp_path / name
    f.write_bytes((ROOT / "sitl_logs" / name).read_bytes()[:cut])
    cp = run_cli("replay", f, "--params", "xsens_mti")
    assert cp.returncode == 0, cp.stderr
    assert "vs truth" in cp.stdout


@pytest.mark.parametrize("name", ["low_dynamic.bin", "high_dynamic.tlog"])
def test_corrupt_records_are_skipped_and_reported(tmp_path, name):
    d = bytearray((ROOT / "sitl_logs" / name).read_bytes())
    rng = random.Random(3)
    for _ in range(40):
        i = rng.randrange(20_000, len(d) - 100)
        d[i:i + 16] = rng.randbytes(16)
    f = tmp_path / name
    f.write_bytes(bytes(d))
    cp = run_cli("replay", f, "--params", "xsens_mti", "--json", tmp_path / "o.json")
    assert cp.returncode == 0, cp.stderr
    assert "Traceback" not in cp.stderr and "bad header" not in cp.stderr + cp.stdout
    assert ("bytes of corrupt data" in cp.stdout) or ("corrupt packets" in cp.stdout)
    import json

    j = json.load(open(tmp_path / "o.json"))
    assert j["samples"]["imu"] > 9000  # most of the 12001 samples still replay
    assert j["vs_truth"]["samples"] > 900


def _write_log(path, imu=True, mag=True, bad_values=False):
    with DataflashWriter(path) as w:
        w.add_format("IMU", "QBffffff", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ")
        w.add_format("MAG", "QBhhhhhh", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ")
        for i in range(400):
            t = 1_000_000 + i * 10_000
            if mag and i % 10 == 0:
                w.write("MAG", t, 0, 250, 0, 430, 0, 0, 0)
            if imu:
                g = [0.001, -0.002, 0.0005]
                a = [0.0, 0.0, -9.81]
                if bad_values and i in (100, 200, 300):
                    g[0] = float("nan")
                if bad_values and i == 250:
                    a[2] = float("inf")
                w.write("IMU", t, 0, *g, *a)


def test_log_without_mag_says_so(tmp_path):
    _write_log(tmp_path / "nomag.bin", mag=False)
    one_line_error(run_cli("replay", tmp_path / "nomag.bin"), "nomag.bin", "no magnetometer samples", "MAG")


def test_log_without_imu_says_so(tmp_path):
    _write_log(tmp_path / "noimu.bin", imu=False)
    one_line_error(run_cli("replay", tmp_path / "noimu.bin"), "noimu.bin", "no IMU samples", "IMU")


def test_nan_and_inf_samples_in_a_log_are_skipped_and_counted(tmp_path):
    _write_log(tmp_path / "nan.bin", bad_values=True)
    cp = run_cli("replay", tmp_path / "nan.bin", "--csv", tmp_path / "o.csv")
    assert cp.returncode == 0, cp.stderr
    assert "skipped samples: 4 non-finite" in cp.stdout
    rows = (tmp_path / "o.csv").read_text().splitlines()
    assert len(rows) == 1 + 396 - 100  # from the aligned sample on (the 1 s alignment window at 100 Hz is not written)
    assert "nan" not in (tmp_path / "o.csv").read_text().lower()


# ------------------------------------------------------------------------------------------------ params files

@pytest.mark.parametrize("text,needles", [
    ("sensor: [1, 2", ["not valid YAML", "line"]),
    ("sensor:\n  bogus_key: 1\n", ["unknown key 'sensor.bogus_key'"]),
    ("nonsense: 1\n", ["unknown key 'nonsense'"]),
    ("adaptive:\n  k: fast\n", ["adaptive.k", "must be a number"]),
    ("sensor:\n  compass_std_deg: -0.5\n", ["sensor.compass_std_deg", "must not be negative"]),
    ("sensor:\n  acc_std_m_s2: [0.1, -0.1, 0.1]\n", ["sensor.acc_std_m_s2", "must not be negative"]),
    ("init:\n  align_gyro_bias: 3\n", ["init.align_gyro_bias", "true or false"]),
    ("strategy: kalman\n", ["strategy must be one of"]),
    ("options:\n  heading_tilt: gps\n", ["options.heading_tilt", "accelerometer, filter"]),
    ("options:\n  gnss_acc_std_m_s2: 0\n", ["options.gnss_acc_std_m_s2", "must be positive"]),
    ("options:\n  gnss_accel: yes please\n", ["options.gnss_accel", "true or false"]),
    ("- 1\n- 2\n", ["top level must be a mapping"]),
])
def test_bad_params_file(tmp_path, text, needles):
    f = tmp_path / "p.yaml"
    f.write_text(text)
    one_line_error(run_cli("replay", ROOT / "sitl_logs" / "stationary.bin", "--params", f), "p.yaml", *needles)


def test_missing_params_file(tmp_path):
    one_line_error(run_cli("replay", ROOT / "sitl_logs" / "stationary.bin", "--params", tmp_path / "none.yaml"),
                   "none.yaml", "not found")


def test_shipped_params_load():
    from mav_ahrs.params import load_params

    for name in ("default", "xsens_mti", "ardupilot_sitl"):
        p = load_params(name)
        assert p.strategy == "liwang2013"
    assert load_params("xsens_mti").simulation.gyro_bias_deg_s == 1.0  # Table 2


def test_unwritable_output_is_one_line(tmp_path):
    one_line_error(run_cli("replay", ROOT / "sitl_logs" / "stationary.bin", "--csv", "/proc/nope/o.csv"),
                   "/proc/nope/o.csv")


@pytest.mark.parametrize("args,expect", [
    (("replay", "sitl_logs/stationary.bin", "--start", "100", "--end", "50"), "is not before --end"),
    (("tune", "sitl_logs/stationary.bin@200:80"), "after its end"),
    (("sim-autopilot", "--out", "udpout:127.0.0.1:9", "--speed", "0"), "--speed 0"),
    (("sim-autopilot", "--out", "udpout:127.0.0.1:9", "--supported", "FOO_IMU"), "unknown IMU message FOO_IMU"),
    (("simulate", "--scenario", "stationary", "--out", "x.bin", "--format", "plain"), "is for CAN logs"),
    (("replay", "sitl_logs/low_dynamic_scaled_imu2.tlog", "--imu", "3"), "a telemetry log has IMU instances"),
    (("replay", "sitl_logs/high_dynamic.tlog", "--imu", "2"), "no SCALED_IMU3 for --imu 2"),
    (("replay", "sitl_logs/stationary.bin", "--csv", "/nonexistent/dir/x.csv"), "does not exist"),
])
def test_nonsense_arguments_are_one_line_errors(args, expect):
    cp = run_cli(*args, timeout=60)
    assert cp.returncode == 2, (cp.stdout, cp.stderr)
    assert expect in cp.stderr and len(cp.stderr.strip().splitlines()) == 1 and "Traceback" not in cp.stderr


def test_version_and_module_entry_point():
    import subprocess
    import sys

    cp = subprocess.run([sys.executable, "-m", "mav_ahrs", "--version"], capture_output=True, text=True, cwd=ROOT)
    assert cp.returncode == 0 and cp.stdout.startswith("mav-ahrs ")


def test_a_folder_does_not_shadow_a_shipped_params_set(tmp_path):
    import subprocess
    import sys

    (tmp_path / "default").mkdir()
    (tmp_path / "xsens_mti").mkdir()
    cp = subprocess.run([sys.executable, "-m", "mav_ahrs", "replay", str(ROOT / "sitl_logs" / "stationary.bin"),
                         "--params", "xsens_mti"], capture_output=True, text=True, cwd=tmp_path)
    assert cp.returncode == 0, cp.stderr


def test_benchmark_peers_limit_and_compare_tables(tmp_path):
    import json

    from conftest import SHARED

    trial = SHARED / "data" / "broad" / "02_undisturbed_slow_rotation_B.hdf5"
    cp = run_cli("benchmark", "broad", trial, "--peers", "ekf", "--no-progress")
    assert cp.returncode == 2 and "unknown peer 'ekf'" in cp.stderr and "Traceback" not in cp.stderr
    cp = run_cli("benchmark", "broad", "--help")
    assert "ekf" not in cp.stdout
    cp = run_cli("benchmark", "broad", trial, "--limit", "5000", "--no-progress")
    assert cp.returncode == 0 and "no movement samples in the first 5000 samples" in cp.stdout, cp.stdout
    cp = run_cli("compare", "sitl_logs/stationary.bin", "--params", "xsens_mti", "--json", tmp_path / "c.json",
                 "--csv", tmp_path / "c.csv")
    assert cp.returncode == 0, cp.stderr
    rows = json.loads((tmp_path / "c.json").read_text())
    assert len(rows) == 5 and rows[0]["reference"] == "SIM" and rows[0]["rms_yaw_deg"] < 0.1
    assert (tmp_path / "c.csv").read_text().splitlines()[0].startswith("log,row,reference")


def test_compare_runs_the_peers_on_the_same_samples(tmp_path, monkeypatch, capsys):
    """``compare --peers``: a row per peer filter, scored against the log's reference as our rows are; an unknown
    peer or a missing package is one line before any work; the peers get the rows the estimator would use, from
    the first magnetometer sample on (VQF's heading before it is its start, not an estimate)."""
    import importlib.util
    import json
    from types import SimpleNamespace

    from mav_ahrs import cli
    from mav_ahrs.peers import peer_rows

    cp = run_cli("compare", "sitl_logs/stationary.bin", "--strategies", "liwang2013", "--peers", "vqf,ekf")
    assert cp.returncode == 2 and "unknown peer 'ekf'" in cp.stderr and "Traceback" not in cp.stderr
    cp = run_cli("compare", "sitl_logs/stationary.bin", "--strategies", "liwang2013", "--peers", "vqf,madgwick",
                 "--json", tmp_path / "c.json")
    assert cp.returncode == 0, cp.stderr
    rows = {r["row"]: r for r in json.loads((tmp_path / "c.json").read_text())}
    vqf = rows["VQF (9D, defaults)"]
    assert vqf["reference"] == "SIM" and vqf["n_reference"] > 100 and "Madgwick (β 0.1)" in rows
    assert all(0 < vqf[f"rms_{a}_deg"] < 20 for a in ("roll", "pitch", "yaw")), vqf
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "vqf" else real(name, *a))
    assert cli.main(["compare", str(ROOT / "sitl_logs" / "stationary.bin"), "--peers", "vqf"]) == 2
    err = capsys.readouterr()
    assert "needs the 'vqf' package: pip install 'mav-ahrs[bench]'" in err.err and "RMS" not in err.out
    nan = float("nan")
    log = SimpleNamespace(t_s=np.array([0.0, 0.1, 0.2, 0.05, 0.3, 0.4, 0.5]),
                          gyr_rad_s=np.array([[0, 0, 0], [0, 0, 0], [nan, 0, 0], [0, 0, 0], [0, 0, 0], [0, 0, 0],
                                              [0, 0, 0]], float), acc_m_s2=np.zeros((7, 3)),
                          mag_gauss=np.full((7, 3), 0.3), has_mag=np.array([0, 1, 0, 0, 0, 1, 0], bool))
    assert peer_rows(log).tolist() == [False, True, False, False, True, True, True]


def test_plot_path_is_checked_before_the_replay(tmp_path):
    for bad in ("out.pgn", "noext"):
        cp = run_cli("replay", "sitl_logs/stationary.bin", "--plot", tmp_path / bad)
        assert cp.returncode == 2 and "give a .png, .pdf, .svg file" in cp.stderr and "Traceback" not in cp.stderr
        assert not (tmp_path / bad).exists() and not (tmp_path / f"{bad}.png").exists()
    cp = run_cli("replay", "sitl_logs/high_dynamic.bin", "--plot", tmp_path / "p.png", "--start", "20", "--end", "80")
    assert cp.returncode == 0 and (tmp_path / "p.png").stat().st_size > 20_000, cp.stderr


def test_every_flag_has_a_help_text():
    import argparse

    from mav_ahrs.cli import build_parser

    ap = build_parser()
    for name, sp in ap._subparsers._group_actions[0].choices.items():
        missing = [a.dest for a in sp._actions if not a.help and not isinstance(a, argparse._HelpAction)]
        assert not missing, (name, missing)
    cp = run_cli("tune", "--help")
    assert "LOG@START:END" in cp.stdout and "(default: 200)" in cp.stdout


@pytest.mark.parametrize("conn,expect", [("foo:bar", "not a connection string"),
                                         ("udpin:127.0.0.1:0x", "with a port 1-65535"),
                                         ("tcp:127.0.0.1:1", "nothing listens there")])
def test_connection_string_errors_are_sentences(conn, expect):
    cp = run_cli("run", "--master", conn, "--duration", "1", timeout=60)
    assert cp.returncode == 2 and expect in cp.stderr and "Traceback" not in cp.stderr
    assert len(cp.stderr.strip().splitlines()) == 1 and "sleeping" not in cp.stdout + cp.stderr


def test_a_log_is_read_as_what_it_is_not_what_it_is_named(tmp_path):
    """A dataflash log named .log went to the CAN reader ("0 CAN frames"); a tlog named .bin was "957331 bytes of
    corrupt data".  The content decides, and the summary says the name was wrong."""
    import shutil

    shutil.copy(ROOT / "sitl_logs" / "stationary.bin", tmp_path / "flight.log")
    shutil.copy(ROOT / "sitl_logs" / "low_dynamic_scaled_imu2.tlog", tmp_path / "flight.bin")
    for name, kind in (("flight.log", "dataflash"), ("flight.bin", "tlog")):
        cp = run_cli("replay", tmp_path / name, "--params", "xsens_mti")
        assert cp.returncode == 0, cp.stderr
        assert f"{name}: {kind}," in cp.stdout and "read as one" in cp.stdout, cp.stdout
        assert "corrupt" not in cp.stdout and "CAN frames" not in cp.stdout


def test_missing_extras_are_one_line_errors_before_any_work(tmp_path, monkeypatch, capsys):
    import importlib.util

    from mav_ahrs import cli

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name in ("matplotlib", "optuna") else real(name, *a))
    assert cli.main(["fleet", str(ROOT / "sitl_logs"), "--out", str(tmp_path / "f.csv")]) == 2
    assert "needs matplotlib" in capsys.readouterr().err and not (tmp_path / "f.csv").exists()
    assert cli.main(["tune", str(ROOT / "sitl_logs" / "stationary.bin"), "--budget", "1"]) == 2
    assert "tune needs optuna" in capsys.readouterr().err


def test_compare_in_flight_over_logs_with_and_without_phases(tmp_path):
    """A log that says nothing of its flight (a simulated one) is scored whole, said so, and the table is written."""
    cp = run_cli("compare", ROOT / "sitl_logs" / "stationary.bin", ROOT / "sitl_logs" / "low_dynamic.bin",
                 "--in-flight", "--params", "xsens_mti", "--json", tmp_path / "c.json")
    assert cp.returncode == 0, cp.stderr
    assert cp.stdout.count("--in-flight: the log says nothing of its flight phases") == 2, cp.stdout
    assert (tmp_path / "c.json").exists()


def test_the_command_ends_quickly_with_its_outputs_whole_and_its_exit_code(tmp_path):
    """``replay`` and ``compare`` end the process with os._exit after flushing (cli.entry): what they printed and
    wrote is all there, an error keeps its exit code, and a reader that goes away early is not a traceback."""
    import json
    import subprocess
    import sys

    log = ROOT / "sitl_logs" / "stationary.bin"
    cp = subprocess.run([sys.executable, "-m", "mav_ahrs", "replay", str(log), "--csv", str(tmp_path / "r.csv"),
                         "--json", str(tmp_path / "r.json")], capture_output=True, text=True, cwd=ROOT)
    assert cp.returncode == 0, cp.stderr
    rows = int(cp.stdout.split("wrote " + str(tmp_path / "r.csv") + " (")[1].split(" rows")[0])
    lines = (tmp_path / "r.csv").read_text().splitlines()
    assert len(lines) == rows + 1 and lines[-1].count(",") == lines[0].count(",")
    assert json.loads((tmp_path / "r.json").read_text())
    assert cp.stdout.rstrip().endswith(f"wrote {tmp_path / 'r.json'}")
    cp = subprocess.run([sys.executable, "-m", "mav_ahrs", "replay", str(tmp_path / "none.bin")],
                        capture_output=True, text=True, cwd=ROOT)
    assert cp.returncode not in (0, 1) and cp.stderr.startswith("mav-ahrs: error:") and "Traceback" not in cp.stderr
    p = subprocess.Popen([sys.executable, "-m", "mav_ahrs", "compare", str(log)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, cwd=ROOT)
    p.stdout.close()  # the reader went away before anything was printed
    err = p.stderr.read().decode()
    p.wait(timeout=120)
    assert "Traceback" not in err, err


def test_cached_kernels_load_without_numbas_compile_registries():
    """A warm start loads the cached machine code without refreshing numba's CPU target (core._jit._LazyCache): none
    of the implementation modules only a compile needs is imported, and the estimate is the one compiled code
    gives.  (The first run may compile: it warms the cache.)"""
    import subprocess
    import sys

    code = ("import sys, numpy as np\n"
            "from mav_ahrs.estimator import estimate_batch\n"
            "t = np.arange(400) * 0.01\n"
            "g = np.zeros((400, 3)); a = np.tile([0.0, 0.0, -9.80665], (400, 1))\n"
            "m = np.tile([0.2, 0.0, 0.4], (400, 1))\n"
            "r = estimate_batch(t, g, a, m)\n"
            "assert np.isfinite(r.q_nb).all() and r.valid.any()\n"
            "print(*[int(k in sys.modules) for k in ('numba.np.linalg', 'numba.np.polynomial.polynomial_core', 'numba.cpython.cmathimpl')])\n")
    for _ in range(2):
        cp = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
        assert cp.returncode == 0, cp.stderr
    assert cp.stdout.split() == ["0", "0", "0"], cp.stdout
