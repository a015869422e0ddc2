#!/usr/bin/env python3
"""Speed of the estimator's hot path, side by side with vqf on the same samples (not a test; prints figures).

    python benchmarks/bench_filter.py [--samples N] [--repeat R]

Rows: the batch estimator (``estimate_batch``: the compiled kernel over arrays) with the paper's filter
(``params/xsens_mti.yaml``, every option off) and with the default set (``params/default.yaml``: its notch, spike
test, rest update, compass rejection, GNSS ring and low-passed δf rows on), one live ``Estimator.update_imu`` call
(+ ``update_mag`` where a sample arrived), and ``vqf.VQF.updateBatch`` (9D, C++) on the same gyro/acc/mag.  The
batch rows and vqf's run in turns, repeat by repeat, so a noisy moment of the machine falls on all of them alike;
each row is its best repeat.  Compilation is excluded (warm-up run first).  Needs the bench extra:
``pip install -e .[bench]``.
"""
from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mav_ahrs.core._jit import JIT_ENABLED  # noqa: E402
from mav_ahrs.estimator import Estimator, estimate_batch  # noqa: E402
from mav_ahrs.params import load_params  # noqa: E402
from mav_ahrs.sim.sensors import simulate_sensors  # noqa: E402
from mav_ahrs.sim.trajectory import make_trajectory  # noqa: E402


def data(n_samples: int, params):
    d = simulate_sensors(make_trajectory("high-dynamic", 120.0, seed=9), params.simulation, seed=9)
    reps = int(np.ceil(n_samples / d.t_imu_s.size))
    dt = d.t_imu_s[1] - d.t_imu_s[0]
    t = np.arange(d.t_imu_s.size * reps) * dt
    gyr = np.tile(d.gyr_rad_s, (reps, 1))
    acc = np.tile(d.acc_m_s2, (reps, 1))
    mag = np.tile(d.mag_gauss, (reps, 1))  # the MTi-like sensor: magnetometer with every IMU sample
    return t[:n_samples], gyr[:n_samples], acc[:n_samples], mag[:n_samples], dt


def best_of(fn, repeat):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--live-samples", type=int, default=20_000)
    args = ap.parse_args()
    p = load_params("xsens_mti")
    t, gyr, acc, mag, dt = data(args.samples, p)
    n = t.size
    has = np.ones(n, dtype=bool)
    print(f"# {platform.processor() or platform.machine()}, Python {platform.python_version()}, numpy "
          f"{np.__version__}, numba {'on' if JIT_ENABLED else 'OFF'}, {n} samples at {1 / dt:.0f} Hz "
          f"(high-dynamic, magnetometer every sample), best of {args.repeat}")
    pd = load_params("default")
    estimate_batch(t[:1000], gyr[:1000], acc[:1000], mag[:1000], has[:1000], p)  # compile / warm up
    try:
        import vqf
    except ImportError:
        vqf = None
        print("vqf not installed: pip install -e .[bench] for the side-by-side row")
    g64 = np.ascontiguousarray(gyr, dtype=np.float64)
    a64 = np.ascontiguousarray(acc, dtype=np.float64)
    m64 = np.ascontiguousarray(mag * 100.0, dtype=np.float64)  # µT, although vqf only needs the direction

    def run_vqf():
        v = vqf.VQF(dt)
        v.updateBatch(g64, a64, m64)

    turns = [("mav-ahrs estimate_batch, xsens_mti (the paper's filter)",
              lambda: estimate_batch(t, gyr, acc, mag, has, p)),
             ("mav-ahrs estimate_batch, default set", lambda: estimate_batch(t, gyr, acc, mag, has, pd))]
    if vqf is not None:
        run_vqf()
        turns.append((f"vqf {getattr(vqf, '__version__', '')} VQF.updateBatch (9D, C++)", run_vqf))
    best = [np.inf] * len(turns)
    for _ in range(args.repeat):
        for k, (_, fn) in enumerate(turns):
            best[k] = min(best[k], best_of(fn, 1))
    rows = [(name, best[k] / n * 1e6) for k, (name, _) in enumerate(turns)]

    m = min(args.live_samples, n)
    est = Estimator(p)
    est.update_mag(mag[0])
    est.update_imu(t[0], gyr[0], acc[0])
    gl, al, ml = gyr.tolist(), acc.tolist(), mag.tolist()

    def live():
        e = Estimator(p)
        for i in range(m):
            e.update_mag(ml[i])
            e.update_imu(t[i], gl[i], al[i])

    sec = best_of(live, args.repeat)
    rows.append(("mav-ahrs Estimator.update_mag+update_imu (xsens_mti)", sec / m * 1e6))

    def live_est():
        e = Estimator(p)
        for i in range(m):
            e.update_mag(ml[i])
            e.update_imu(t[i], gl[i], al[i])
            e.estimate()

    sec = best_of(live_est, max(1, args.repeat // 2))
    rows.append(("  ... + estimate() every sample", sec / m * 1e6))
    w = max(len(r[0]) for r in rows)
    print(f"{'':{w}s}  µs/sample")
    for name, us in rows:
        print(f"{name:{w}s}  {us:9.3f}")
    if vqf is not None:
        print(f"ratio batch / vqf: xsens_mti {rows[0][1] / rows[2][1]:.2f}x, default set {rows[1][1] / rows[2][1]:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
