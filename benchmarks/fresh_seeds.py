#!/usr/bin/env python3
"""Fresh simulated flights, written as logs and replayed, beside VQF on the same samples (prints a table; not a test).

    python benchmarks/fresh_seeds.py [--seeds 41,42,43,44] [--sensors xsens_mti,default] [--rates 100]
                                     [--scenarios stationary,low-dynamic,high-dynamic,multirotor] [--jobs 2]

Each case is ``mav-ahrs simulate --scenario S --seed N --duration 60 --rate R --params SENSOR --out x.bin``, read
back by the dataflash reader and replayed with the default set, exactly as ``mav-ahrs compare x.bin --peers vqf``
does: yaw / pitch / roll RMS (deg) against the truth in the log, VQF (9D, its defaults) on the same samples. The
sensor is the simulation section of a params set: ``xsens_mti`` an MTi-like IMU (ARW 8.7e-4 rad/s/√Hz), ``default``
an ArduPilot-SITL-like one (ARW 2e-3, noisier than the rest test's threshold). No value of the default set was
chosen on these seeds (the committed logs are seeds 1001-1005, the consistency cases 1-14). Printed per scenario
and sensor: the mean over the seeds and rates, and in how many cases VQF's pitch or roll is better than ours by
more than 5 % + 0.02°.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def run(case):
    scen, seed, rate, sensor, tmp = case
    from mav_ahrs.cli import main as cli
    from mav_ahrs.io.mavlog import read_log
    from mav_ahrs.params import load_params
    from mav_ahrs.peers import peer_on_log
    from mav_ahrs.pipeline import replay_log

    out = Path(tmp) / f"{scen}_{seed}_{int(rate)}_{sensor}.bin"
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        rc = cli(["simulate", "--scenario", scen, "--seed", str(seed), "--duration", "60", "--rate", str(rate),
                  "--params", sensor, "--out", str(out)])
    if rc:
        return case, None, None
    res = replay_log(read_log(out), load_params("default"))
    ours = np.asarray(res.primary.yaw_pitch_roll, float)
    vqf = np.asarray(peer_on_log("vqf", res, (None, None)).yaw_pitch_roll, float)
    out.unlink()
    return case, ours, vqf


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", default="41,42,43,44")
    ap.add_argument("--sensors", default="xsens_mti,default")
    ap.add_argument("--rates", default="100")
    ap.add_argument("--scenarios", default="stationary,low-dynamic,high-dynamic,multirotor")
    ap.add_argument("--jobs", type=int, default=2)
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    rates = [float(r) for r in a.rates.split(",")]
    with tempfile.TemporaryDirectory(prefix="mav-ahrs-fresh-") as tmp:
        cases = [(s, n, r, k, tmp) for s, k, n, r in itertools.product(a.scenarios.split(","), a.sensors.split(","),
                                                                       seeds, rates)]
        with ProcessPoolExecutor(max_workers=a.jobs) as ex:
            results = list(ex.map(run, cases))
    print("# fresh seeds, default set, yaw / pitch / roll RMS vs truth (deg); VQF (9D, defaults) on the same samples")
    groups: dict = {}
    for (scen, seed, rate, sensor, _), ours, vqf in results:
        if ours is None:
            print(f"{scen:12s} {sensor:9s} seed {seed} {rate:5.0f} Hz: simulate failed")
            continue
        worse = bool(ours[1] > vqf[1] * 1.05 + 0.02 or ours[2] > vqf[2] * 1.05 + 0.02)
        print(f"{scen:12s} {sensor:9s} seed {seed} {rate:5.0f} Hz   ours {ours[0]:6.3f} {ours[1]:6.3f} {ours[2]:6.3f}"
              f"   VQF {vqf[0]:6.3f} {vqf[1]:6.3f} {vqf[2]:6.3f}{'   VQF tilt better' if worse else ''}")
        groups.setdefault((scen, sensor), []).append((ours, vqf, worse))
    print("# means per scenario and sensor")
    for (scen, sensor), rows in groups.items():
        o = np.mean([r[0] for r in rows], axis=0)
        v = np.mean([r[1] for r in rows], axis=0)
        print(f"{scen:12s} {sensor:9s} ours {o[0]:6.3f} {o[1]:6.3f} {o[2]:6.3f}   VQF {v[0]:6.3f} {v[1]:6.3f} {v[2]:6.3f}"
              f"   VQF's tilt better in {sum(r[2] for r in rows)} of {len(rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
