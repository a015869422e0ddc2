#!/usr/bin/env python3
"""Log replay speed and memory: pymavlink's readers against the project's (``io.dataflash``, ``io.tlogfile``), in
one run on the same files (not a test; prints figures).

    python benchmarks/bench_replay.py [--seconds 600] [--big-gb 1.0] [--repeat 3] [--no-damage]

1. **Decoding**, records per second: every record of the file through pymavlink (``DFReader.recv_msg`` /
   ``mavlogfile.recv_msg``) against the fast reader (scan + structured decode of every type for dataflash; the scan
   of every packet, CRC-checked, and the decode of the messages the project uses for telemetry).
2. **Replay end to end**, µs per IMU sample: ``read_log`` + the session + scoring (``pipeline.replay_log``), with
   each reader, on a long simulated 400 Hz log (``--seconds``, written to a temporary directory) and the shared
   logs (``../shared/data/logs``, where present).  Compilation excluded (warm-up first); best of ``--repeat``.
3. **Memory**: a dataflash log of ``--big-gb`` GB (the simulated log's records repeated with shifted TimeUS) is
   replayed in a child process; peak anonymous memory (``RssAnon`` sampled every 5 ms: the file is mapped, its
   clean pages are the page cache's, not the process's) against the size of the sample and result arrays.
4. **Damage** (unless ``--no-damage``), the cases of ``tests/test_readers.py`` through both readers: IMU samples
   kept and time taken (a reader that runs over ``DAMAGE_TIMEOUT_S`` is stopped and says so).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mav_ahrs.io.mavlog import read_log  # noqa: E402
from mav_ahrs.params import load_params  # noqa: E402
from mav_ahrs.pipeline import replay_log  # noqa: E402

SHARED = ROOT.parent / "shared" / "data" / "logs"


def best_of(fn, repeat):
    best, out = np.inf, None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def pymavlink_records(path: Path) -> int:
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        if path.suffix == ".bin":
            from pymavlink import DFReader

            r = DFReader.DFReader_binary(str(path), zero_time_base=False)
        else:
            from mav_ahrs.io.mavconn import mavutil

            r = mavutil().mavlink_connection(str(path), robust_parsing=True, notimestamps=False)
        n = 0
        while r.recv_msg() is not None:
            n += 1
    return n


def fast_records(path: Path) -> int:
    if path.suffix == ".bin":
        from mav_ahrs.io.dataflash import DataflashLog

        d = DataflashLog(path, types=None)
        for name in d.formats:
            d.raw(name)
        return d.n_records
    from mav_ahrs.io.mavlog import TLOG_TYPES
    from mav_ahrs.io.tlogfile import TlogFile

    f = TlogFile(path, TLOG_TYPES)
    for name in TLOG_TYPES:
        f.messages(name)
    return f.n_packets


def simulated(path: Path, seconds: float) -> None:
    subprocess.run([sys.executable, "-m", "mav_ahrs.cli", "simulate", "--scenario", "high-dynamic", "--duration",
                    str(seconds), "--rate", "400", "--seed", "5", "--out", str(path)], check=True,
                   stdout=subprocess.DEVNULL, cwd=ROOT)


def tile_log(src: Path, dst: Path, target_bytes: int) -> int:
    """``src``'s records repeated after its FMT/PARM header, each copy's TimeUS shifted past the previous one."""
    from mav_ahrs.io.dataflash import DataflashLog

    d = DataflashLog(src, types=None)
    data = np.fromfile(src, dtype=np.uint8)
    ofs, typ = d._ofs, d._typ
    head_types = {d.formats[n].type_id for n in ("FMT", "PARM") if n in d.formats}
    body_start = int(ofs[~np.isin(typ, list(head_types))][0])
    body = data[body_start:].copy()
    rec = ofs[(ofs >= body_start) & ~np.isin(typ, list(head_types))] - body_start
    idx = rec[:, None] + 3 + np.arange(8)
    t_us = body[idx].copy().view("<u8").reshape(-1)
    span = int(t_us.max() - t_us.min()) + 2500
    copies = max(1, int((target_bytes - body_start) // body.size))
    with open(dst, "wb") as f:
        f.write(data[:body_start].tobytes())
        for k in range(copies):
            b = body.copy()
            b[idx] = (t_us + k * span).astype("<u8").view(np.uint8).reshape(-1, 8)
            f.write(b.tobytes())
    return copies


CHILD = r"""
import json, sys, threading, time
peak = {"anon": 0}
def rss_anon():
    for line in open("/proc/self/status"):
        if line.startswith("RssAnon:"):
            return int(line.split()[1]) * 1024
    return 0
base = rss_anon()
stop = False
def sample():
    while not stop:
        peak["anon"] = max(peak["anon"], rss_anon())
        time.sleep(0.005)
from mav_ahrs.io.mavlog import read_log
from mav_ahrs.params import load_params
from mav_ahrs.pipeline import replay_log
p = load_params("default")
replay_log(read_log(sys.argv[2]), p)  # warm-up on a small log: compilation is not the log's memory
base = rss_anon()
th = threading.Thread(target=sample, daemon=True); th.start()
t0 = time.perf_counter()
log = read_log(sys.argv[1])
res = replay_log(log, p)
dt = time.perf_counter() - t0
stop = True; th.join()
arrays = sum(getattr(log, k).nbytes for k in ("t_s", "gyr_rad_s", "acc_m_s2", "mag_gauss", "has_mag", "gnss",
                                              "has_gnss"))
out = sum(a.nbytes for a in (res.batch.q_nb, res.batch.info))
print(json.dumps({"n": log.n_imu, "s": dt, "peak": peak["anon"] - base, "arrays": arrays, "results": out}))
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="length of the simulated 400 Hz log (s)")
    ap.add_argument("--big-gb", type=float, default=1.0, help="size of the memory test's log (GB); 0 skips it")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-damage", action="store_true", help="skip section 4 (pymavlink takes ≈ 30 s there)")
    args = ap.parse_args()
    import numba
    import pymavlink

    print(f"# bench_replay: Python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
          f"pymavlink {pymavlink.__version__}, {os.cpu_count()} CPUs ({platform.machine()})")
    p = load_params("default")
    with tempfile.TemporaryDirectory() as tmp:
        sim = Path(tmp) / f"sim_400hz_{args.seconds:.0f}s.bin"
        simulated(sim, args.seconds)
        files = [sim] + [SHARED / n for n in ("copter33_log171.bin", "sitl_copter47_guided.bin",
                                              "sitl_plane_vtol.tlog") if (SHARED / n).exists()]
        files.append(ROOT / "sitl_logs" / "high_dynamic.tlog")
        replay_log(read_log(files[0]), p)  # compile
        fast_records(files[0])

        print("\n## 1. decoding, records/s (every record of the file)")
        print(f"{'log':34s} {'MB':>6s} {'records':>8s} {'pymavlink':>12s} {'fast':>12s} {'speed-up':>9s}")
        for f in files:
            tp, n_p = best_of(lambda: pymavlink_records(f), 1)
            tf, n_f = best_of(lambda: fast_records(f), args.repeat)
            print(f"{f.name:34s} {f.stat().st_size / 1e6:6.1f} {n_f:8d} {n_p / tp:12,.0f} {n_f / tf:12,.0f} "
                  f"{(n_f / tf) / (n_p / tp):8.0f}x")

        print("\n## 2. replay end to end (read + session + scoring), µs per IMU sample")
        print(f"{'log':34s} {'IMU':>8s} {'pymavlink':>10s} {'fast':>8s} {'of which read':>14s} {'speed-up':>9s}")
        for f in files:
            tp, _ = best_of(lambda: replay_log(read_log(f, reader="pymavlink"), p), 1)
            tr, log = best_of(lambda: read_log(f), args.repeat)
            tf, _ = best_of(lambda: replay_log(read_log(f), p), args.repeat)
            n = log.n_imu
            print(f"{f.name:34s} {n:8d} {tp / n * 1e6:10.1f} {tf / n * 1e6:8.2f} {tr / n * 1e6:14.2f} "
                  f"{tp / tf:8.0f}x")

        if args.big_gb > 0:
            big = Path(tmp) / "big.bin"
            copies = tile_log(sim, big, int(args.big_gb * 1e9))
            cp = subprocess.run([sys.executable, "-c", CHILD, str(big), str(ROOT / "sitl_logs" / "stationary.bin")],
                                capture_output=True, text=True, cwd=ROOT)
            if cp.returncode != 0:
                print(cp.stderr[-2000:])
                return 1
            r = json.loads(cp.stdout.strip().splitlines()[-1])
            print(f"\n## 3. memory: {big.stat().st_size / 1e9:.2f} GB dataflash ({copies} copies of the simulated "
                  f"log), {r['n']:,} IMU samples")
            print(f"  replay end to end      {r['s']:.1f} s ({r['s'] / r['n'] * 1e6:.2f} µs per IMU sample)")
            print(f"  sample arrays          {r['arrays'] / 1e9:.2f} GB (SensorLog: t, gyr, acc, mag, GNSS rows)")
            print(f"  result arrays          {r['results'] / 1e9:.2f} GB (quaternions and per-sample info)")
            print(f"  peak anonymous memory  {r['peak'] / 1e9:.2f} GB above the warmed-up interpreter "
                  f"({r['peak'] / (r['arrays'] + r['results']):.2f}x the sample + result arrays)")
        if not args.no_damage:
            damage(Path(tmp))
    return 0


DAMAGE_TIMEOUT_S = 120.0
DAMAGE_CHILD = """
import sys, time
from mav_ahrs.io.mavlog import read_log
t0 = time.perf_counter()
log = read_log(sys.argv[1], reader=sys.argv[2])
print(log.n_imu, time.perf_counter() - t0, log.corrupt_bytes)
"""


def damage(tmp: Path) -> None:
    """Section 4: the damaged files of tests/test_readers.py, each reader in a child process (bounded)."""
    hd_bin, hd_tlog = ROOT / "sitl_logs" / "high_dynamic.bin", ROOT / "sitl_logs" / "high_dynamic.tlog"
    c33 = SHARED / "copter33_log171.bin"
    cases = []
    b = bytearray(hd_bin.read_bytes())
    i = b.index(b"\xa3\x95", len(b) // 3)
    b[i + 2] = 0xFE  # a type no FMT defines
    cases.append(("one record's type byte set to an undefined type", hd_bin, bytes(b), ".bin"))
    rng = np.random.default_rng(2)
    d = hd_tlog.read_bytes()
    cases.append(("1.2 MB of random bytes inserted mid-file", hd_tlog, d[: len(d) // 2] + rng.integers(
        0, 256, 1_200_000, dtype=np.uint8).tobytes() + d[len(d) // 2:], ".tlog"))
    if c33.exists():
        b = bytearray(c33.read_bytes())
        k = 0
        while True:
            k = b.index(b"\xa3\x95\x80", k)
            if b[k + 5:k + 8] == b"IMU\x00"[: 3]:
                break
            k += 1
        b[k + 4] = 0  # the IMU FMT's length byte
        cases.append(("the IMU FMT's length byte zeroed", c33, bytes(b), ".bin"))
    print("\n## 4. damaged logs: IMU samples kept (of the undamaged log's), seconds")
    print(f"{'damage':50s} {'log':21s} {'pymavlink':>28s}   {'fast'}")
    for label, src, data, suffix in cases:
        f = tmp / f"damaged{suffix}"
        f.write_bytes(data)
        n0 = read_log(src).n_imu
        row = []
        for reader in ("pymavlink", "fast"):
            try:
                cp = subprocess.run([sys.executable, "-c", DAMAGE_CHILD, str(f), reader], capture_output=True,
                                    text=True, cwd=ROOT, timeout=DAMAGE_TIMEOUT_S)
                out = cp.stdout.split()
                if cp.returncode != 0 or len(out) < 3:
                    last = (cp.stderr.strip().splitlines() or ["?"])[-1]
                    row.append("error: " + last.split(": ")[-1][:44])
                else:
                    n, sec, skipped = int(out[0]), float(out[1]), int(out[2])
                    row.append(f"{n} of {n0}, {sec:.2f} s" + (f", {skipped} B skipped" if reader == "fast" else ""))
            except subprocess.TimeoutExpired:
                row.append(f"stopped after {DAMAGE_TIMEOUT_S:.0f} s")
        print(f"{label:50s} {src.name:21s} {row[0]:>28s}   {row[1]}")


if __name__ == "__main__":
    sys.exit(main())
