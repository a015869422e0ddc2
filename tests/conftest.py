"""Shared test helpers: paths, simulated runs through the public API."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared"
LOGS = SHARED / "data" / "logs"


def shared_log(name: str) -> Path:
    p = LOGS / name
    assert p.exists(), f"{p} missing: the tests need ../shared/data/logs beside the clone (as CI has)"
    return p


def run_cli(*args, env=None, timeout=300):
    """Run ``python -m mav_ahrs.cli`` as a user would; returns CompletedProcess (text)."""
    e = dict(os.environ)
    if env:
        e.update(env)
    return subprocess.run([sys.executable, "-m", "mav_ahrs.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, env=e, timeout=timeout)


def simulate_arrays(scenario: str, seed: int, params, duration_s=None):
    """(SimData, mag rows merged onto IMU rows, has_mag) for a scenario."""
    from mav_ahrs.sim.sensors import simulate_sensors
    from mav_ahrs.sim.trajectory import make_trajectory

    from mav_ahrs.samples import merge_onto_imu

    d = simulate_sensors(make_trajectory(scenario, duration_s, seed=seed), params.simulation, seed=seed)
    mag, has = merge_onto_imu(d.t_imu_s, d.t_mag_s, d.mag_gauss)
    return d, mag, has


def still_imu(seconds: float, hz: float, rng, bias_deg_s=(0.05, -0.03, 0.02), field_gauss=(0.22, 0.05, 0.45),
              gyr_std_rad_s=0.003, acc_std_m_s2=0.02, mag_std_gauss=0.002):
    """A level IMU standing still: (t, gyr, acc, mag) with the gyro's bias (deg/s), each sensor's noise of one
    density (the σ's per sample at 100 Hz, × √(hz / 100)), the field fixed (gauss, NED = body)."""
    n = int(round(seconds * hz))
    t = np.arange(n) / hz
    k = np.sqrt(hz / 100.0)
    gyr = np.radians(np.asarray(bias_deg_s, float)) + rng.normal(0.0, gyr_std_rad_s * k, (n, 3))
    acc = np.array([0.0, 0.0, -9.80665]) + rng.normal(0.0, acc_std_m_s2 * k, (n, 3))
    mag = np.asarray(field_gauss, float) + rng.normal(0.0, mag_std_gauss * k, (n, 3))
    return t, gyr, acc, mag


def rms_errors_deg(scenario: str, seed: int, params, duration_s=None):
    """RMS roll, pitch, yaw error (deg) of the batch estimator on a fresh simulation, over aligned samples."""
    from mav_ahrs.core.quat import quat_to_euler, wrap_pi
    from mav_ahrs.estimator import estimate_batch

    d, mag, has = simulate_arrays(scenario, seed, params, duration_s)
    r = estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, params)
    e = np.degrees(wrap_pi(quat_to_euler(r.q_nb) - d.euler_true_rad))[r.valid]
    return np.sqrt(np.mean(e ** 2, axis=0))


@pytest.fixture(scope="session")
def mti():
    from mav_ahrs.params import load_params

    return load_params("xsens_mti")


def pytest_configure(config):
    """Compile the kernels into numba's cache once, in the controlling process, before any worker starts: the live
    tests spawn services with short durations, which must not spend them compiling (a fresh clone's first run)."""
    if hasattr(config, "workerinput"):  # an xdist worker: the controller did it
        return
    from mav_ahrs.core._jit import cache_is_cold

    if not cache_is_cold():
        return
    subprocess.run([sys.executable, "-c", (
        "from mav_ahrs.live.service import LiveService; from mav_ahrs.live.config import RunConfig;"
        "from mav_ahrs.params import load_params; from mav_ahrs.pipeline import replay_log;"
        "from mav_ahrs.io.mavlog import read_log;"
        "[LiveService(RunConfig(), load_params(n)).warm_up() for n in ('default', 'xsens_mti')];"
        f"replay_log(read_log(r'{ROOT / 'sitl_logs' / 'stationary.bin'}'), load_params('default'))")],
        cwd=ROOT, timeout=600, check=False)
