#!/usr/bin/env python3
"""The paper's accuracy claims on simulated MTi-like logs over many fresh seeds (prints a table; not a test).

    python benchmarks/paper_claims.py [--seeds 10-21] [--params xsens_mti]

For each scenario and strategy: the mean and the worst (over seeds) RMS roll/pitch/yaw error, and how many seeds
meet the paper's claim (stationary < 0.1°, low dynamic < 0.5°, high dynamic < 1° on every axis).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mav_ahrs.core.quat import quat_to_euler, wrap_pi  # noqa: E402
from mav_ahrs.estimator import estimate_batch  # noqa: E402
from mav_ahrs.params import load_params  # noqa: E402
from mav_ahrs.samples import merge_onto_imu  # noqa: E402
from mav_ahrs.sim.sensors import simulate_sensors  # noqa: E402
from mav_ahrs.sim.trajectory import make_trajectory  # noqa: E402

LIMITS = {"stationary": 0.1, "low-dynamic": 0.5, "high-dynamic": 1.0, "high-dynamic-ground": 1.0}


def rms(scenario, seed, p):
    d = simulate_sensors(make_trajectory(scenario, seed=seed), p.simulation, seed=seed)
    mag, has = merge_onto_imu(d.t_imu_s, d.t_mag_s, d.mag_gauss)
    r = estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, p)
    e = np.degrees(wrap_pi(quat_to_euler(r.q_nb) - d.euler_true_rad))[r.valid]
    return np.sqrt(np.mean(e ** 2, axis=0))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="10-21")
    ap.add_argument("--params", default="xsens_mti")
    ap.add_argument("--strategies", default="liwang2013,wang2004,munguia2011,fixed")
    args = ap.parse_args()
    a, b = (int(v) for v in args.seeds.split("-"))
    seeds = range(a, b + 1)
    base = load_params(args.params)
    print(f"# params {args.params}, seeds {a}-{b}; RMS error (deg) roll / pitch / yaw")
    print(f"{'scenario':19s} {'strategy':12s} {'mean':>22s} {'worst':>22s}  meets claim")
    for scen, lim in LIMITS.items():
        for strat in args.strategies.split(","):
            rows = np.array([rms(scen, s, base.replace(strategy=strat)) for s in seeds])
            ok = int((rows.max(axis=1) < lim).sum())
            m, w = rows.mean(axis=0), rows.max(axis=0)
            print(f"{scen:19s} {strat:12s} {m[0]:6.3f} {m[1]:6.3f} {m[2]:7.3f}   {w[0]:6.3f} {w[1]:6.3f} {w[2]:7.3f}"
                  f"  {ok}/{len(rows)} (< {lim}°)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
