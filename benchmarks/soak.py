#!/usr/bin/env python3
"""Soak: 1 kHz HIGHRES_IMU into ``mav-ahrs run`` for N minutes (not a test; prints figures).

    python benchmarks/soak.py [--minutes 5] [--rate 1000] [--period 60]

Per period (default a minute): IMU messages sent, ATTITUDE_QUATERNION answered (attitude rate = IMU rate, every
sample answered), drops, latency from sending an IMU message to receiving its ATTITUDE_QUATERNION (matched by
time_boot_ms) p50 / p99 / max, the service's CPU per IMU message and its RSS.  At the end: the RSS slope (MB per
hour, least squares over the periods after the first) and the totals.  Targets on an idle machine (issue 12): p99
≤ 1 ms, 0 drops, flat memory, CPU ≤ 50 µs per IMU message.
"""
from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mav_ahrs.sim.loopback import free_port, proc_stat, wait_bound  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=5.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--period", type=float, default=60.0, help="seconds per printed row")
    a = ap.parse_args()
    from pymavlink.dialects.v20 import ardupilotmega as m2

    port = free_port()
    total = a.minutes * 60.0
    svc = subprocess.Popen([sys.executable, "-m", "mav_ahrs.cli", "run", "--master", f"udpin:127.0.0.1:{port}",
                            "--attitude-rate", str(a.rate), "--imu-rate", str(a.rate), "--duration",
                            str(total + 15), "--status-interval", "0", "--declination-timeout", "0.2", "--params",
                            "xsens_mti"], cwd=ROOT, stdout=subprocess.PIPE, text=True)
    wait_bound(port)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setblocking(False)
    addr = ("127.0.0.1", port)
    m = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = m2.MAVLink(None)
    for _ in range(3):
        sock.sendto(m.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(m), addr)
        time.sleep(0.1)
    sock.sendto(m.param_value_encode(b"COMPASS_DEC", 0.2234, 9, 4, 0).pack(m), addr)
    time.sleep(0.3)
    sent_at, recv_at = {}, {}

    def drain():
        while True:
            try:
                data = sock.recv(65535)
            except BlockingIOError:
                return
            try:
                for msg in dec.parse_buffer(data) or []:
                    if msg.get_type() == "ATTITUDE_QUATERNION":
                        recv_at.setdefault(msg.time_boot_ms, time.perf_counter())
            except Exception:
                pass

    print(f"# soak: HIGHRES_IMU at {a.rate:g} Hz for {a.minutes:g} min; a row per {a.period:g} s")
    print(f"{'t/min':>6s} {'sent':>7s} {'answered':>8s} {'drops':>6s} {'p50/ms':>7s} {'p99/ms':>7s} {'max/ms':>7s} "
          f"{'CPU µs/msg':>10s} {'RSS/MB':>7s}")
    n = int(total * a.rate)
    t0 = time.perf_counter()
    next_hb = t0
    row_start, row_i = t0, 0
    cpu_row, _ = proc_stat(svc.pid)
    rows = []
    for i in range(n):
        target = t0 + i / a.rate
        while True:
            now = time.perf_counter()
            drain()
            if now >= target:
                break
            if target - now > 0.0004:
                time.sleep(0.0002)
        if now >= next_hb:
            next_hb = now + 1.0
            sock.sendto(m.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(m), addr)
        tb_us = int(round((5.0 + i / a.rate) * 1e6))
        sock.sendto(m.highres_imu_encode(tb_us, 0.01, 0.02, -9.8, 0.001, 0.002, 0.003, 0.2, 0.0, 0.4, 1013.0, 0, 0,
                                         25.0, 0x1FF, 0).pack(m), addr)
        sent_at[tb_us // 1000] = time.perf_counter()
        if now - row_start >= a.period or i == n - 1:
            if i == n - 1:  # the last answers
                t_stop = time.perf_counter() + 0.05
                while time.perf_counter() < t_stop:
                    drain()
                    time.sleep(0.0002)
            keys_all = list(sent_at)[row_i:]
            settled = time.perf_counter() - 0.02 if i < n - 1 else float("inf")  # answers still in flight: next row
            keys = [k for k in keys_all if sent_at[k] < settled]
            lat = np.array([recv_at[k] - sent_at[k] for k in keys if k in recv_at]) * 1e3
            cpu, rss = proc_stat(svc.pid)
            cnt = len(keys)
            ans = lat.size
            drops = cnt - ans if row_i > 0 else max(cnt - ans - int(a.rate), 0)  # the first second aligns
            rows.append((now - t0, rss, drops))
            print(f"{(now - t0) / 60:6.1f} {cnt:7d} {ans:8d} {drops:6d} "
                  f"{np.percentile(lat, 50) if ans else np.nan:7.3f} {np.percentile(lat, 99) if ans else np.nan:7.3f} "
                  f"{lat.max() if ans else np.nan:7.3f} {(cpu - cpu_row) / max(cnt, 1) * 1e6:10.1f} "
                  f"{rss / 1e6:7.1f}", flush=True)
            row_start, row_i, cpu_row = now, row_i + len(keys), cpu
    svc.terminate()
    svc.communicate(timeout=30)
    if len(rows) >= 3:
        t = np.array([r[0] for r in rows[1:]]) / 3600.0
        y = np.array([r[1] for r in rows[1:]]) / 1e6
        slope = np.polyfit(t, y, 1)[0]
        print(f"RSS slope {slope:+.1f} MB/h over the rows after the first; drops in all {sum(r[2] for r in rows)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
