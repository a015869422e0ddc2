#!/usr/bin/env python3
"""The default on the simulator across rates, gyro noise, turn-on bias and GNSS aiding: what a set that must hold on
data nobody tuned it on meets outside the shared files (prints a table; not a test).

    python benchmarks/stress_sim.py [--params default] [--seed 3] [--jobs 2]

Scenarios low-dynamic (cart), high-dynamic (aircraft, coordinated turns) and high-dynamic-ground (car); IMU at
25 / 100 / 250 / 1000 Hz (the magnetometer at min(rate, 100 Hz)); the simulated gyro's ARW 2e-3 or 1e-2
rad/s/√Hz; turn-on bias 0.1 or 1 °/s; GNSS velocity at 5 Hz or none.  RMS and max error (roll, pitch, yaw, deg)
against the truth over the aligned samples, recoveries and bound hits; ``<<<`` marks a maximum above 10°.  Beside
each row, VQF (its defaults; it takes no GNSS, so its figures are the same with and without) on the same samples.
"""
from __future__ import annotations

import argparse
import itertools
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mav_ahrs.core.quat import quat_to_euler, wrap_pi  # noqa: E402
from mav_ahrs.estimator import estimate_batch  # noqa: E402
from mav_ahrs.params import load_params  # noqa: E402
from mav_ahrs.samples import merge_onto_imu  # noqa: E402
from mav_ahrs.sim.sensors import simulate_sensors  # noqa: E402
from mav_ahrs.sim.trajectory import make_trajectory  # noqa: E402

SCENARIOS = ("low-dynamic", "high-dynamic", "high-dynamic-ground")
RATES_HZ = (25.0, 100.0, 250.0, 1000.0)  # rates the simulator's 1 kHz grid divides exactly
ARW = (2e-3, 1e-2)
BIAS_DEG_S = (0.1, 1.0)


def run(case):
    params_name, scen, rate, arw, bias, gnss, seed = case
    p = load_params(params_name)
    sp = p.simulation
    sp.imu_rate_hz, sp.mag_rate_hz = rate, min(rate, 100.0)
    sp.gyro_arw_rad_s_sqrt_hz, sp.gyro_bias_deg_s = arw, bias
    sp.gnss_rate_hz = 5.0 if gnss else 0.0
    sp.declination_deg = p.environment.declination_deg  # no log here to carry COMPASS_DEC
    d = simulate_sensors(make_trajectory(scen, seed=seed, imu_rate_hz=rate), sp, seed=seed)
    mag, has = merge_onto_imu(d.t_imu_s, d.t_mag_s, d.mag_gauss)
    gv = hg = None
    if gnss and d.t_gnss_s is not None and d.t_gnss_s.size:
        gv, hg = merge_onto_imu(d.t_imu_s, d.t_gnss_s, np.column_stack([d.t_gnss_s, d.vel_gnss_n_m_s]))
    r = estimate_batch(d.t_imu_s, d.gyr_rad_s, d.acc_m_s2, mag, has, p, gnss=gv, has_gnss=hg)
    e = abs_error_deg(r.q_nb, d, r.valid)
    return (case, np.sqrt(np.mean(e ** 2, axis=0)), e.max(axis=0), r.stats, bool(np.isfinite(r.q_nb).all()),
            vqf_rms(d, mag, has, rate, r.valid))


def abs_error_deg(q_nb, d, valid):
    """|roll, pitch, yaw error| (deg) of body -> NED quaternions against the simulation's truth, on ``valid`` rows."""
    return np.degrees(np.abs(wrap_pi(quat_to_euler(q_nb) - d.euler_true_rad)))[valid]


def vqf_rms(d, mag, has, rate, valid):
    """VQF (its defaults, 9D; it takes no GNSS) on the same samples and rows: RMS roll, pitch, yaw (deg), or None
    without the vqf package."""
    import importlib.util

    if importlib.util.find_spec("vqf") is None:
        return None
    from mav_ahrs.broad import enu_to_ned, vqf_quat_held

    e = abs_error_deg(enu_to_ned(vqf_quat_held(d.gyr_rad_s, d.acc_m_s2, mag, has, rate)), d, valid)
    return np.sqrt(np.mean(e ** 2, axis=0))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default="default")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args(argv)
    cases = [(a.params, *c, a.seed) for c in itertools.product(SCENARIOS, RATES_HZ, ARW, BIAS_DEG_S, (True, False))]
    print(f"# params {a.params}, seed {a.seed}: RMS roll / pitch / yaw, max (deg), recoveries, bound hits | VQF (its "
          f"defaults, no GNSS input) RMS roll / pitch / yaw on the same samples")
    with ProcessPoolExecutor(a.jobs) as ex:
        for (_, scen, rate, arw, bias, gnss, _), rms, mx, st, finite, v in ex.map(run, cases):
            flag = "  <<<" if mx.max() > 10.0 or not finite else ""
            peer = f"{v[0]:6.2f} {v[1]:6.2f} {v[2]:7.2f}" if v is not None else "   (no vqf)"
            print(f"{scen:20s} {rate:5.0f} Hz  ARW {arw:.0e}  bias {bias:3.1f}°/s  GNSS {'yes' if gnss else 'no ':3s}  "
                  f"{rms[0]:5.2f} {rms[1]:5.2f} {rms[2]:6.2f}  max {mx.max():5.1f}  "
                  f"rec {st['recoveries']}  bnd {st['bounded']} | {peer}{flag}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
