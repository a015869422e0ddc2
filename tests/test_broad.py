"""BROAD benchmark: the metric on hand-computed cases, the frame conversions, a short slice of a shared trial, and
bad input."""
import math

import h5py
import numpy as np
import pytest

from conftest import SHARED, run_cli
from mav_ahrs.broad import Q_ENU_NED, broad_errors_deg, broad_rmse, enu_to_ned, load_trial, ned_to_enu
from mav_ahrs.core.quat import quat_from_euler, quat_from_rotvec, quat_to_dcm

BROAD = SHARED / "data" / "broad"
TRIAL = BROAD / "02_undisturbed_slow_rotation_B.hdf5"


def test_metric_identity():
    q = quat_from_euler(np.full(5, 0.3), np.full(5, -0.2), np.linspace(-3, 3, 5))
    tot, head, inc = broad_errors_deg(q, q)
    assert np.allclose(tot, 0, atol=1e-6) and np.allclose(head, 0, atol=1e-6) and np.allclose(inc, 0, atol=1e-4)


def test_metric_pure_heading_error():
    ref = quat_from_euler(np.full(4, 0.2), np.full(4, 0.1), np.array([0.0, 1.0, 2.0, -2.5]))
    # a rotation about the earth's vertical of 7° applied on the earth side: pure heading error
    est = np.array([__import__("mav_ahrs.core.quat", fromlist=["quat_mul"]).quat_mul(
        quat_from_rotvec([0, 0, math.radians(7)]), r) for r in ref])
    tot, head, inc = broad_errors_deg(est, ref)
    assert np.allclose(head, 7.0, atol=1e-9) and np.allclose(tot, 7.0, atol=1e-9) and np.allclose(inc, 0, atol=1e-4)


def test_metric_pure_tilt_error():
    from mav_ahrs.core.quat import quat_mul

    ref = quat_from_euler(np.zeros(3), np.zeros(3), np.array([0.0, 1.0, -1.0]))
    est = np.array([quat_mul(quat_from_rotvec([math.radians(4), 0, 0]), r) for r in ref])  # about earth x
    tot, head, inc = broad_errors_deg(est, ref)
    assert np.allclose(inc, 4.0, atol=1e-9) and np.allclose(tot, 4.0, atol=1e-9) and np.allclose(head, 0, atol=1e-6)


def test_rmse_over_movement_drops_nan_rows():
    from mav_ahrs.broad import Trial
    from mav_ahrs.core.quat import quat_mul

    n = 6
    ref = np.tile([1.0, 0, 0, 0], (n, 1))
    ref[1] = np.nan  # cameras lost the body
    est = np.array([quat_from_rotvec([0, 0, math.radians(d)]) for d in (1, 50, 2, 3, 100, 4)])
    mov = np.array([True, True, True, True, False, True])
    tr = Trial("t", "t", 100.0, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3)), ref, mov)
    s = broad_rmse(est, tr)
    assert s.n == 4  # row 1 NaN, row 4 not movement
    assert s.total_deg == pytest.approx(math.sqrt((1 + 4 + 9 + 16) / 4), abs=1e-9)
    assert s.heading_deg == pytest.approx(s.total_deg, abs=1e-9)
    del quat_mul


def test_frame_conversions():
    # NED -> ENU swaps x/y and flips z
    C = quat_to_dcm(Q_ENU_NED)
    assert np.allclose(C @ [1, 0, 0], [0, 1, 0]) and np.allclose(C @ [0, 0, 1], [0, 0, -1])
    q = quat_from_euler(np.array([0.1, -0.5]), np.array([0.3, 0.2]), np.array([1.0, -2.0]))
    assert np.allclose(enu_to_ned(ned_to_enu(q)), q)
    # a body pointing north (yaw 0 in NED) has its x axis along ENU's y
    Cb = quat_to_dcm(ned_to_enu(quat_from_euler(0.0, 0.0, 0.0)))
    assert np.allclose(Cb @ [1, 0, 0], [0, 1, 0])


def test_benchmark_on_a_short_slice(tmp_path):
    cp = run_cli("benchmark", "broad", TRIAL, "--params", "default", "--params", "xsens_mti", "--limit", 20000,
                 "--peers", "vqf", "--json", tmp_path / "b.json", "--save-quats", tmp_path / "q", "--no-progress")
    assert cp.returncode == 0, cp.stderr
    assert "02_undisturbed_slow_rotation_B" in cp.stdout and "mean" in cp.stdout
    import json

    j = json.load(open(tmp_path / "b.json"))
    row = j["trials"]["02_undisturbed_slow_rotation_B"]
    assert set(row) == {"mav-ahrs default", "mav-ahrs xsens_mti", "vqf"}
    assert row["vqf"]["total_deg"] < 5 and row["mav-ahrs default"]["total_deg"] < 5
    q = np.loadtxt(tmp_path / "q" / "02_undisturbed_slow_rotation_B.csv", delimiter=",", skiprows=1)
    assert q.shape == (20000, 4) and np.allclose(np.linalg.norm(q, axis=1), 1, atol=1e-6)


def test_save_quats_has_one_row_per_hdf5_sample(tmp_path):
    cp = run_cli("benchmark", "broad", TRIAL, "--params", "default", "--save-quats", tmp_path, "--no-progress")
    assert cp.returncode == 0, cp.stderr
    n = load_trial(TRIAL).gyr_rad_s.shape[0]
    assert (tmp_path / "02_undisturbed_slow_rotation_B.csv").read_text().count("\n") == n + 1


def _h5(path, **over):
    n = 100
    data = {"imu_gyr": np.zeros((n, 3)), "imu_acc": np.tile([0, 0, 9.81], (n, 1)), "imu_mag": np.tile([20, 0, -40],
                                                                                                      (n, 1)),
            "opt_quat": np.tile([1.0, 0, 0, 0], (n, 1)), "movement": np.ones(n, bool)}
    data.update(over)
    with h5py.File(path, "w") as f:
        for k, v in data.items():
            if v is not None:
                f[k] = v
        f.attrs["sampling_rate"] = 100.0


def test_bad_trials_are_one_line_errors_and_others_still_run(tmp_path):
    import shutil

    d = tmp_path / "trials"
    d.mkdir()
    shutil.copy(TRIAL, d / "02_undisturbed_slow_rotation_B.hdf5")
    (d / "90_garbage.hdf5").write_bytes(b"not hdf5 at all" * 100)
    _h5(d / "91_missing.hdf5", opt_quat=None)
    _h5(d / "92_mismatch.hdf5", imu_mag=np.zeros((50, 3)))
    cp = run_cli("benchmark", "broad", d, "--params", "default", "--limit", 20000, "--no-progress")
    assert cp.returncode == 2
    err = cp.stderr.strip().splitlines()
    assert len(err) == 3 and "Traceback" not in cp.stderr
    assert any("90_garbage.hdf5" in e and "cannot be read" in e for e in err)
    assert any("91_missing.hdf5" in e and "missing dataset(s) opt_quat" in e for e in err)
    assert any("92_mismatch.hdf5" in e and "mismatched lengths" in e for e in err)
    row = next(line for line in cp.stdout.splitlines() if line.startswith("02_undisturbed"))
    assert float(row.split()[1]) < 10  # the good trial still ran
    cp = run_cli("benchmark", "broad", tmp_path / "nope", "--no-progress")
    assert cp.returncode == 2 and "not found" in cp.stderr


def test_tune_needs_a_reference(tmp_path):
    cp = run_cli("tune", LOGS_NO_TRUTH, "--budget", 2)
    assert cp.returncode == 2 and "no truth" in cp.stderr and "--reference autopilot" in cp.stderr


LOGS_NO_TRUTH = SHARED / "data" / "logs" / "copter33_log171.bin"


def test_metric_and_frames_reproduce_the_published_vqf_figures():
    """Our metric and frame handling applied to VQF 9D give the figures BROAD's authors' code gives (shared/README:
    trial 02 1.4°, 11 0.9°, 34 3.4°)."""
    from mav_ahrs.broad import run_peer

    for name, expected in (("02_undisturbed_slow_rotation_B", 1.4), ("11_undisturbed_slow_translation_B", 0.9),
                           ("34_disturbed_attached_magnet_3cm", 3.4)):
        tr = load_trial(BROAD / f"{name}.hdf5")
        assert broad_rmse(run_peer("vqf", tr), tr).total_deg == pytest.approx(expected, abs=0.05)


