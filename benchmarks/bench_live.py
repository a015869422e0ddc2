#!/usr/bin/env python3
"""Live service throughput and latency over UDP on 127.0.0.1 (not a test; prints figures).

    python benchmarks/bench_live.py [--rate 1000] [--seconds 10] [--latency S] [--repeat 3] [--matrix]

A pymavlink "autopilot" in this process streams HIGHRES_IMU at --rate to ``mav-ahrs run`` (a subprocess, with
--attitude-rate equal to the IMU rate so that every sample is answered) and receives its ATTITUDE_QUATERNION on
the same socket.  Printed: samples sent / estimated (drops), latency from sending an IMU message to receiving its
ATTITUDE_QUATERNION (matched by time_boot_ms), p50/p99/max, and the service's CPU time per message.

Then the same path in one process without the wake-ups (``in_process``: a datagram sent, ``pump()`` at once),
and the machine's floor: a bare Python receiver (select + recvfrom, one 60-byte answer per datagram, nothing
else) fed by the same sender loop at the same rate.  What it costs per datagram is the price of one wake-up, two
system calls and an answer on this machine (≈ 64 µs on the 2-core Firecracker VM the project is developed on),
which no work in the service can remove; the service's own share is the difference.  ``--burst K`` sends K
messages back to back every K periods (as a serial link or a batching autopilot delivers them): one wake-up per K.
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

from mav_ahrs.io.mavconn import mavutil  # noqa: E402
from mav_ahrs.params import load_params  # noqa: E402
from mav_ahrs.sim.sensors import simulate_sensors  # noqa: E402
from mav_ahrs.sim.trajectory import make_trajectory  # noqa: E402


WARM_S = 2.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    """CPU seconds the process has run, all its threads: the scheduler's own nanosecond account
    (``/proc/PID/task/*/schedstat``), else utime + stime in clock ticks (sampled: biased for a process that wakes
    briefly and periodically)."""
    import os

    try:
        return sum(int(p.read_text().split()[0]) for p in Path(f"/proc/{pid}/task").glob("*/schedstat")) * 1e-9
    except (OSError, ValueError, IndexError):
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def measure(rate: float, seconds: float, attitude_rate: float, latency: float | None, burst: int = 1,
            fast_lane: bool = True) -> dict:
    """One run of ``mav-ahrs run`` fed HIGHRES_IMU at ``rate``: sent, received, answered, latency (ms) and CPU µs
    per IMU message after the warm-up.  ``latency``: the service's --latency (None: its default)."""
    p = load_params("xsens_mti")
    p.simulation.imu_rate_hz = p.simulation.mag_rate_hz = rate
    sim = simulate_sensors(make_trajectory("high-dynamic", seconds + 2, seed=3, imu_rate_hz=rate), p.simulation,
                           seed=3)
    port = free_port()
    svc = subprocess.Popen([sys.executable, "-m", "mav_ahrs.cli", "run", "--master", f"udpin:127.0.0.1:{port}",
                            "--attitude-rate", str(attitude_rate), "--imu-rate", str(rate),
                            "--duration", str(seconds + 8), "--status-interval", "0", "--declination-timeout", "0.2",
                            "--params", "xsens_mti"] + ([] if latency is None else ["--latency", str(latency)])
                           + ([] if fast_lane else ["--no-fast-lane"]),
                           cwd=ROOT, stdout=subprocess.PIPE, text=True)
    time.sleep(1.5)
    mu = mavutil()
    conn = mu.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    m = conn.mav
    for _ in range(3):
        m.heartbeat_send(2, 3, 0, 0, 4, 3)
        time.sleep(0.1)
    m.param_value_send(b"COMPASS_DEC", 0.2234, 9, 1, 0)
    time.sleep(0.5)
    sent_at = {}
    recv_at = {}
    n = min(int(seconds * rate), sim.t_imu_s.size)
    period = 1.0 / rate
    warm = int(rate * WARM_S)  # the first samples (alignment) are not measured
    cpu0 = None
    t0 = time.perf_counter()
    next_hb = t0
    for i in range(n):
        target = t0 + (i // burst) * burst * period
        while True:
            now = time.perf_counter()
            while (msg := conn.recv_msg()) is not None:
                if msg.get_type() == "ATTITUDE_QUATERNION":
                    recv_at.setdefault(msg.time_boot_ms, time.perf_counter())
            if now >= target:
                break
        if now >= next_hb:
            next_hb = now + 1.0
            m.heartbeat_send(2, 3, 0, 0, 4, 3)
        tb_us = int(round((5.0 + i * period) * 1e6))
        g, a, mg = sim.gyr_rad_s[i], sim.acc_m_s2[i], sim.mag_gauss[min(i, sim.mag_gauss.shape[0] - 1)]
        if i == warm:
            cpu0, t_meas = cpu_seconds(svc.pid), time.perf_counter()
        m.highres_imu_send(tb_us, *map(float, a), *map(float, g), *map(float, mg), 1013.0, 0, 0, 25.0, 0x1FF, 0)
        if i >= warm:
            sent_at[tb_us // 1000] = time.perf_counter()
    send_wall = time.perf_counter() - t0
    meas_wall = time.perf_counter() - t_meas
    end = time.perf_counter() + 1.0
    while time.perf_counter() < end:
        while (msg := conn.recv_msg()) is not None:
            if msg.get_type() == "ATTITUDE_QUATERNION":
                recv_at.setdefault(msg.time_boot_ms, time.perf_counter())
        time.sleep(0.001)
    cpu1 = cpu_seconds(svc.pid)
    svc.terminate()
    out, _ = svc.communicate(timeout=20)
    summary = out.strip().splitlines()[-1] if out.strip() else ""
    est = int(summary.split(" IMU samples")[0].split()[-1]) if " IMU samples" in summary else -1
    lat = np.array([recv_at[k] - sent_at[k] for k in sent_at if k in recv_at]) * 1e3
    return {"n": n, "achieved_hz": n / send_wall, "received": est, "lat_ms": lat, "summary": summary,
            "cpu_us": (cpu1 - cpu0) / max(n - warm, 1) * 1e6, "core": (cpu1 - cpu0) / meas_wall}


def matrix(seconds: float) -> int:
    """Issue 23's table, one run: per input rate, per-sample mode (every sample answered), the default batched
    mode at 50 Hz (and the same without the fast lane) and at 200 Hz output, and the floor: a bare receiver woken
    per datagram beside per-sample mode,
    one waking once per the service's wake period and draining the socket beside the batched modes."""
    print(f"# service CPU per IMU message, µs (after the first {WARM_S:g} s), HIGHRES_IMU over UDP on 127.0.0.1; "
          f"latency IMU sent -> its ATTITUDE_QUATERNION received, ms")
    print(f"{'input':>6s} {'mode':34s} {'CPU µs':>7s} {'drops':>6s} {'p50':>7s} {'p99':>7s} {'floor µs':>9s}")
    for rate in (1000.0, 400.0, 200.0):
        for label, att, latency, lane in (("per sample (--latency 0), every sample answered", rate, 0.0, True),
                                          ("batched (default), 50 Hz output", 50.0, None, True),
                                          ("  the same, --no-fast-lane", 50.0, None, False),
                                          ("batched (default), 200 Hz output", 200.0, None, True)):
            if att > rate:
                continue
            r = measure(rate, seconds, att, latency, fast_lane=lane)
            lat = r["lat_ms"]
            every = max(1, int(round(rate / att)))
            # per sample: the receiver woken per datagram, answering every one; batched: the receiver waking once per
            # the service's wake period (one output period, at most 0.05 s) and answering once
            f = floor(rate, seconds, 1, every) if latency == 0.0 else floor(rate, seconds, 1, every,
                                                                             min(1.0 / att, 0.05))
            p50, p99 = (np.percentile(lat, 50), np.percentile(lat, 99)) if lat.size else (np.nan, np.nan)
            print(f"{rate:6.0f} {label:34s} {r['cpu_us']:7.1f} {r['n'] - r['received']:6d} {p50:7.2f} {p99:7.2f} "
                  f"{f:9.1f}", flush=True)
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--burst", type=int, default=1, help="messages sent back to back every --burst periods")
    ap.add_argument("--attitude-rate", type=float, default=0.0,
                    help="the service's ATTITUDE_QUATERNION rate, Hz (default: --rate, every sample answered)")
    ap.add_argument("--latency", type=float, default=0.0,
                    help="the service's --latency, s (default 0: per sample; -1: the service's default)")
    ap.add_argument("--matrix", action="store_true",
                    help="the whole table: 1000/400/200 Hz input, per sample and batched at 50/200 Hz, the floor")
    ap.add_argument("--floor-rx", type=int, default=0, help=argparse.SUPPRESS)  # internal: the bare receiver
    ap.add_argument("--floor-every", type=int, default=1, help=argparse.SUPPRESS)  # ... answering every k-th
    ap.add_argument("--floor-period", type=float, default=0.0, help=argparse.SUPPRESS)  # ... or batched
    ap.add_argument("--no-floor", action="store_true", help="skip the bare-receiver floor measurement")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs of the service (each beside a floor run); the median run is printed (CPU time of a "
                         "process that wakes 50 times a second varies by ±25 %% between runs on a shared VM)")
    args = ap.parse_args()
    if args.floor_rx:
        return floor_receiver(args.floor_rx, args.seconds + 3, args.floor_every, args.floor_period)
    if args.matrix:
        return matrix(args.seconds)
    latency = None if args.latency < 0 else args.latency
    att = args.attitude_rate or args.rate
    every = max(1, int(round(args.rate / att)))
    period = 0.0 if args.latency == 0.0 else args.latency if args.latency > 0 else min(1.0 / att, 0.05)
    runs, floors = [], []
    for k in range(max(1, args.repeat)):  # the service and the floor in turns: a noisy moment falls on both
        runs.append(measure(args.rate, args.seconds, att, latency, args.burst))
        if not args.no_floor:
            floors.append(floor(args.rate, args.seconds, args.burst, every, period))
        if args.repeat > 1:
            print(f"run {k + 1}: service CPU {runs[-1]['cpu_us']:.1f} µs per IMU message"
                  + (f", floor {floors[-1]:.1f} µs per datagram" if floors else ""), flush=True)
    r = runs[int(np.argsort([x["cpu_us"] for x in runs])[len(runs) // 2])]  # the median run's figures
    n, est, lat = r["n"], r["received"], r["lat_ms"]
    print(f"# {n} HIGHRES_IMU at {args.rate:g} Hz sent ({r['achieved_hz']:.0f} Hz achieved)"
          + (f"; the median of {len(runs)} runs" if len(runs) > 1 else ""))
    print(f"samples received by the service: {est} of {n} ({n - est} dropped)")
    print(f"ATTITUDE_QUATERNION answered: {lat.size} (the first second is the alignment window)")
    if lat.size:
        print(f"latency IMU sent -> ATTITUDE_QUATERNION received (ms): p50 {np.percentile(lat, 50):.3f}  "
              f"p99 {np.percentile(lat, 99):.3f}  max {lat.max():.3f}")
    cpus = sorted(x["cpu_us"] for x in runs)
    spread = f" (runs: {', '.join(f'{c:.1f}' for c in cpus)})" if len(runs) > 1 else ""
    print(f"service CPU (after the first {WARM_S:g} s): {r['cpu_us']:.1f} µs per IMU message "
          f"({r['core'] * 100:.0f} % of one core){spread}")
    print(r["summary"])
    print(f"in one process, without the wake-ups: {in_process():.1f} µs per IMU message (every sample answered)")
    if floors:
        f = float(np.median(floors))
        how = (f"waking every {period * 1e3:g} ms and answering once" if period > 0
               else f"woken per datagram, answering every {every}. datagram")
        print(f"floor, a bare Python receiver {how}: {f:.1f} µs per datagram"
              + (f" (median of {len(floors)})" if len(floors) > 1 else "")
              + f"; the service's own share: {r['cpu_us'] - f:.1f} µs per IMU message")
    return 0


def in_process(n: int = 20000) -> float:
    """The service's hot path without the wake-ups: a LiveService in this process, each HIGHRES_IMU datagram sent to
    it and ``pump()`` called at once (receive → decode → session → estimator → ATTITUDE_QUATERNION to every sample,
    NAMED_VALUE_FLOAT at 5 Hz); the answers are drained outside the timing.  Wall µs per message."""
    from mav_ahrs.live.config import RunConfig
    from mav_ahrs.live.service import LiveService

    port = free_port()
    cfg = RunConfig(master=f"udpin:127.0.0.1:{port}", attitude_rate_hz=1000.0, imu_rate_hz=1000.0,
                    status_interval_s=0, declination_timeout_s=0.0, latency_s=0.0)
    svc = LiveService(cfg, load_params("xsens_mti"), log=lambda s: None)
    svc.open()
    mu = mavutil()
    ap = mu.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    ap.mav.heartbeat_send(2, 3, 0, 0, 4, 3)
    ap.mav.param_value_send(b"COMPASS_DEC", 0.2234, 9, 1, 0)
    time.sleep(0.05)
    svc.source.pump()
    enc = mu.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    pk = [enc.highres_imu_encode(int(5e6 + i * 1000), 0.01, 0.02, -9.8, 0.001, 0.002, 0.003, 0.2, 0.01, 0.4,
                                 1013.0, 0, 0, 25.0, 0x1FF, 0).pack(enc) for i in range(n)]
    spent = 0.0
    for i, b in enumerate(pk):
        ap.port.sendto(b, ("127.0.0.1", port))  # from the autopilot's own address: the service locks onto it
        t0 = time.perf_counter()
        svc.source.pump()
        if i >= 2000:  # after the alignment
            spent += time.perf_counter() - t0
        while True:
            try:
                ap.port.recvfrom(65535)
            except BlockingIOError:
                break
    got = svc.session.n.imu
    svc.close()
    if got != n:
        raise SystemExit(f"in-process: {got} of {n} messages reached the session")
    return spent / (n - 2000) * 1e6


def floor_receiver(port: int, seconds: float, every: int = 1, period: float = 0.0) -> int:
    """The floor's receiver: select + recvfrom until empty, a 60-byte answer to every ``every``-th datagram; with
    ``period`` > 0 the batched floor instead: a sleep of ``period``, recvfrom until empty, one answer per wake-up
    (what the service's default does, minus all its work).  Prints CPU µs per datagram."""
    import select

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    n, n0, c0 = 0, 0, None
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if period > 0.0:
            time.sleep(period)
            ready, last = True, None
        else:
            ready = bool(select.select([s], [], [], 0.005)[0])
        if ready:
            while True:
                try:
                    d, a = s.recvfrom(65535)
                except BlockingIOError:
                    break
                n += 1
                if period > 0.0:
                    last = (d, a)
                elif n % every == 0:
                    s.sendto(d[:60], a)
            if period > 0.0 and last is not None:
                s.sendto(last[0][:60], last[1])
        if c0 is None and n >= 1000:
            c0, n0 = time.process_time(), n
    print(f"{(time.process_time() - c0) / max(n - n0, 1) * 1e6:.2f}" if c0 is not None else "nan", flush=True)
    return 0


def floor(rate: float, seconds: float, burst: int, every: int = 1, period: float = 0.0) -> float:
    """CPU µs per datagram of the bare receiver, fed as the service is (same loop, same answers read); ``period``:
    the batched receiver (``floor_receiver``)."""
    port = free_port()
    rx = subprocess.Popen([sys.executable, __file__, "--floor-rx", str(port), "--seconds", str(seconds),
                           "--floor-every", str(every), "--floor-period", str(period)],
                          stdout=subprocess.PIPE, text=True)
    time.sleep(0.5)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.setblocking(False)
    payload = bytes(range(62))
    period = 1.0 / rate
    t0 = time.perf_counter()
    for i in range(int(seconds * rate)):
        target = t0 + (i // burst) * burst * period
        while time.perf_counter() < target:
            try:
                tx.recvfrom(65535)
            except BlockingIOError:
                pass
        tx.sendto(payload, ("127.0.0.1", port))
    out, _ = rx.communicate(timeout=seconds + 10)
    return float(out.strip() or "nan")


if __name__ == "__main__":
    sys.exit(main())
