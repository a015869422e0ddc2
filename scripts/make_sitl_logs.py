#!/usr/bin/env python3
"""Regenerate the simulated logs committed in sitl_logs/ (deterministic: fixed seeds, fixed params).

    python scripts/make_sitl_logs.py            # writes sitl_logs/*.bin, *.tlog

Seeds 1000+ are used here so that tests on fresh seeds (and the tuning seeds 1-4) never coincide with them.
"""
from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mav_ahrs.cli import main  # noqa: E402

LOGS = [
    # scenario, seed, duration s, file, extra args
    ("stationary", 1001, 30, "stationary.bin", []),
    ("low-dynamic", 1002, 120, "low_dynamic.bin", []),
    ("high-dynamic", 1003, 120, "high_dynamic.bin", []),
    ("high-dynamic", 1003, 120, "high_dynamic.tlog", ["--tlog-imu", "HIGHRES_IMU"]),
    ("low-dynamic", 1004, 40, "low_dynamic_scaled_imu2.tlog", ["--tlog-imu", "SCALED_IMU2", "--params",
                                                                "ardupilot_sitl"]),
    # DroneCAN RawIMU + MagneticFieldStrength2 (IMU node 10) + Fix2 (GNSS node 20) candump log, truth in
    # high_dynamic_dronecan.truth.csv
    ("high-dynamic", 1005, 20, "high_dynamic_dronecan.log", ["--format", "dronecan"]),
]


def run() -> int:
    out = ROOT / "sitl_logs"
    out.mkdir(exist_ok=True)
    for scenario, seed, dur, name, extra in LOGS:
        rc = main(["simulate", "--scenario", scenario, "--seed", str(seed), "--duration", str(dur),
                   "--out", str(out / name), *extra])
        if rc:
            return rc
    return 0


if __name__ == "__main__":
    sys.exit(run())
