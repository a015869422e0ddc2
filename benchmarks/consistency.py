#!/usr/bin/env python3
"""Consistency as a measured property: does the reported σ cover the true error, with and without faults?
(prints a table; not a test)

    python benchmarks/consistency.py [--params default] [--seeds 1,2] [--jobs 2]

Scenarios with truth (the simulator, ``params.simulation`` of the set: ArduPilot-SITL-like, 50 Hz IMU, 10 Hz
compass, 5 Hz GNSS) — the multirotor, the aircraft (high-dynamic), the cart (low-dynamic) — each clean and with
the faults of ``mav_ahrs/sim/faults.py`` edited in.  Per case: RMS tilt |Ψ_NE| and heading |Ψ_D| error (deg, from
5 s after the alignment), the fraction of time within the reported 1σ and 2σ (tilt: √(P_NN + P_EE), expected
63 % / 98 % when consistent; heading √P_DD, 68 % / 95 %), the mean NEES (3 dof: 3 when consistent) and NIS (per
dof: 1), the largest change of tilt against the clean run within 20 s of the fault (|ΔΨ_NE|, the vector), and — for the issue's
targets — the heading error against its σ after an IMU gap and the time it takes to fall below 5°.  Beside each
row, VQF (its defaults, 9D, no GNSS) on the same samples: RMS tilt / heading.  The last lines pool the cases.

Then the same fractions on real recordings with truth, where the BROAD trials are (``--broad DIR``, by default
``../shared/data/broad`` beside the repository; ``--broad ''`` skips them): their IMU and magnetometer, the optical
reference, BROAD's own inclination and heading errors against the reported tilt and heading σ over the trials'
movement samples.  BROAD chose the default's compass σ and accelerometer noise (docs/results.md): in-sample for
those values, but no value was chosen on its coverage.
"""
from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mav_ahrs.core import state as L  # noqa: E402
from mav_ahrs.params import load_params  # noqa: E402
from mav_ahrs.samples import merge_onto_imu  # noqa: E402
from mav_ahrs.sim.consistency import consistency, psi_error, run_sim, simulate_case  # noqa: E402
from mav_ahrs.sim.faults import fault_params  # noqa: E402

CASES = [
    ("multirotor", ()), ("multirotor", (("gps-spike", 40.0),)), ("multirotor", (("gps-step", 40.0),)),
    ("multirotor", (("gps-ramp", 40.0),)), ("multirotor", (("gps-loss", 40.0),)), ("multirotor", (("gps-poor", 40.0),)),
    ("multirotor", (("imu-gap", 31.0),)), ("multirotor", (("imu-gap", 76.5),)),
    ("multirotor", (("gyro-spike", 40.0),)), ("multirotor", (("acc-spike", 40.0),)),
    ("multirotor", (("mag-throttle", 0.0),)), ("multirotor", (("mag-anomaly", 45.0),)),
    ("multirotor", (("log25", 0.0),)), ("multirotor", (("gyro-clip", 50.0),)),  # the flip saturates the gyro
    ("multirotor", (("log25", 0.0), ("gps-spike", 30.0), ("gps-ramp", 60.0), ("gps-spike", 90.0),
                    ("gps-spike", 100.0))),  # repeated glitches with vibration, 25 Hz: the real flight
    ("high-dynamic", ()), ("high-dynamic", (("gps-spike", 40.0),)), ("high-dynamic", (("gps-ramp", 60.0),)),
    ("high-dynamic", (("imu-gap", 20.0),)), ("high-dynamic", (("gyro-spike", 40.0),)),
    ("low-dynamic", ()), ("low-dynamic", (("imu-gap", 50.0),)),
]


def vqf_rms(sim):
    """VQF (defaults, 9D) on the same samples: RMS tilt and heading |Ψ| (deg), or None without vqf."""
    import importlib.util

    if importlib.util.find_spec("vqf") is None:
        return None
    from mav_ahrs.broad import enu_to_ned, vqf_quat_held

    mag, has = merge_onto_imu(sim.t_imu_s, sim.t_mag_s, sim.mag_gauss)
    rate = (sim.t_imu_s.size - 1) / (sim.t_imu_s[-1] - sim.t_imu_s[0])
    q = enu_to_ned(vqf_quat_held(sim.gyr_rad_s, sim.acc_m_s2, mag, has, rate))
    dec = np.array([np.cos(sim.declination_rad / 2), 0.0, 0.0, np.sin(sim.declination_rad / 2)])
    from mav_ahrs.core.quat import quat_mul

    q = quat_mul(np.broadcast_to(dec, q.shape), q)  # VQF's north is magnetic north
    psi = np.degrees(psi_error(q, sim.q_true))[int(6 * rate):]
    return float(np.sqrt(np.mean(psi[:, 0] ** 2 + psi[:, 1] ** 2))), float(np.sqrt(np.mean(psi[:, 2] ** 2)))


def run(case):
    params_name, scen, faults, seed = case
    p = load_params(params_name)
    rate = 1000.0 if any(f == "log25" for f, _ in faults) else None
    sim = simulate_case(p, scen, faults, seed=seed, rate_hz=rate)
    r = run_sim(fault_params(p, faults), sim)
    c = consistency(r, sim)
    out = {"case": case, "c": c, "stats": r.stats, "vqf": vqf_rms(sim)}
    if faults:
        t0 = sim.t_imu_s[0] + faults[0][1]
        clean = simulate_case(load_params(params_name), scen, (), seed=seed)
        rc = run_sim(load_params(params_name), clean)
        e = np.degrees(psi_error(r.q_nb, sim.q_true))
        ec = np.degrees(psi_error(rc.q_nb, clean.q_true))
        tilt = np.hypot(e[:, 0], e[:, 1])
        win = (r.t_s >= t0) & (r.t_s < t0 + 20.0) & r.valid
        if faults[0][0] not in ("log25", "mag-throttle", "imu-gap"):  # same samples as the clean run
            # how far the fault moved roll/pitch: the tilt error's change as a vector (Ψ_N, Ψ_E), not the change
            # of its size (which a move along the clean run's own error hides)
            out["dtilt"] = float(np.hypot(e[:, 0] - ec[:, 0], e[:, 1] - ec[:, 1])[win].max()) if win.any() else np.nan
        head = np.abs(e[:, 2])
        sd = np.degrees(np.sqrt(L.reported_heading_var(r.info)))
        aft = (r.t_s > t0 + 1.0) & r.valid & (r.t_s < t0 + 30.0)
        if aft.any():
            out["head_k"] = float((head[aft] / sd[aft]).max())  # worst heading error in σ after the fault
            below = np.flatnonzero(aft & (head < 5.0))
            out["t5"] = float(r.t_s[below[0]] - (t0 + 1.0)) if below.size else np.inf
            out["tilt_max"] = float(tilt[aft].max())
    return out


def broad_coverage(directory, params_name):
    """Per BROAD trial: RMS inclination and heading error (deg, BROAD's definitions, movement samples) and their
    fractions within the reported 1σ and 2σ."""
    from mav_ahrs.broad import broad_errors_deg, find_trials, load_trial, ned_to_enu
    from mav_ahrs.estimator import estimate_batch

    p = load_params(params_name)
    rows = []
    for path in find_trials(directory):
        tr = load_trial(path)
        t = np.arange(tr.gyr_rad_s.shape[0]) / tr.rate_hz
        mag = tr.mag_ut * 0.01
        r = estimate_batch(t, tr.gyr_rad_s, tr.acc_m_s2, mag, np.isfinite(mag).all(axis=1), p)
        _, head, inc = broad_errors_deg(ned_to_enu(r.q_nb), tr.opt_quat_enu)
        m = tr.movement & np.isfinite(inc) & np.isfinite(head) & r.valid
        ts = np.degrees(np.sqrt(L.reported_tilt_var(r.info)))[m]
        hs = np.degrees(np.sqrt(L.reported_heading_var(r.info)))[m]
        inc, head = inc[m], head[m]
        rows.append((tr.name, float(np.sqrt(np.mean(inc ** 2))), float(np.sqrt(np.mean(head ** 2))),
                     [float(np.mean(inc <= k * ts)) for k in (1, 2)] + [float(np.mean(head <= k * hs)) for k in (1, 2)]))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default="default")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--broad", default=str(Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "broad"))
    a = ap.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    cases = [(a.params, s, f, seed) for seed in seeds for s, f in CASES]
    print(f"# params {a.params}, seeds {a.seeds}: RMS tilt / heading (deg); within 1σ, 2σ (tilt | heading); "
          f"NEES (3); NIS (1); after the fault: max Δtilt vs clean, max tilt, max |heading err|/σ, s to < 5° | "
          f"VQF RMS tilt / heading")
    pooled = {"t1": [], "t2": [], "h1": [], "h2": []}
    with ProcessPoolExecutor(a.jobs) as ex:
        for o in ex.map(run, cases):
            _, scen, faults, seed = o["case"]
            c = o["c"]
            name = f"{scen}+{','.join(f'{n}@{t:g}' for n, t in faults) or 'clean'} s{seed}"
            w = [c.within(1, "tilt"), c.within(2, "tilt"), c.within(1, "head"), c.within(2, "head")]
            for k, v in zip(("t1", "t2", "h1", "h2"), w):
                pooled[k].append(v)
            extra = ""
            if "tilt_max" in o:
                extra = (f"  Δtilt {o.get('dtilt', np.nan):5.2f} max {o['tilt_max']:5.2f} head/σ {o['head_k']:5.1f} "
                         f"t<5° {o['t5']:4.1f}")
            v = o["vqf"]
            peer = f" | VQF {v[0]:5.2f} {v[1]:6.2f}" if v is not None else " | (no vqf)"
            print(f"{name:38s} {c.rms('tilt'):5.2f} {c.rms('head'):6.2f}  {w[0]:4.2f} {w[1]:4.2f} | {w[2]:4.2f} "
                  f"{w[3]:4.2f}  NEES {np.mean(c.nees):6.2f} NIS {c.nis:5.2f}{extra}{peer}", flush=True)
    print(f"# pooled over {len(cases)} cases (mean of per-case fractions): tilt within 1σ {np.mean(pooled['t1']):.3f}, "
          f"2σ {np.mean(pooled['t2']):.3f}; heading within 1σ {np.mean(pooled['h1']):.3f}, 2σ {np.mean(pooled['h2']):.3f}")
    if a.broad and Path(a.broad).is_dir():
        rows = broad_coverage(a.broad, a.params)
        print(f"# BROAD ({a.broad}), real IMU and magnetometer, optical truth: RMS inclination / heading (deg); "
              f"within 1σ, 2σ (tilt | heading)")
        for name, ri, rh, w in rows:
            print(f"{name:38s} {ri:5.2f} {rh:6.2f}  {w[0]:4.2f} {w[1]:4.2f} | {w[2]:4.2f} {w[3]:4.2f}")
        if rows:
            w = np.mean([r[3] for r in rows], axis=0)
            print(f"# pooled over {len(rows)} BROAD trials: tilt within 1σ {w[0]:.3f}, 2σ {w[1]:.3f}; heading within "
                  f"1σ {w[2]:.3f}, 2σ {w[3]:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
