#!/usr/bin/env python3
"""The live service under a flood (not a test; prints figures).

    python benchmarks/flood.py [--pps 20000] [--flood-s 4] [--rate 200]

An "autopilot" streams HIGHRES_IMU at --rate to ``mav-ahrs run`` (udpin, 127.0.0.1; attitude out at 50 Hz to a
listener); after 3 s a flooder process (``mav_ahrs.sim.flood``: random bytes, broken packets, a foreign system's
valid packets) sends --pps datagrams per second for --flood-s.  Printed: the ATTITUDE_QUATERNION rate before,
during and after the flood, the service's RSS growth, and its CPU in the second before the flood and in the
first second after it.
"""
from __future__ import annotations

import argparse
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mav_ahrs.sim.loopback import free_port, proc_stat, wait_bound  # noqa: E402


def run(pps=20000.0, flood_s=4.0, rate=200.0, lead_s=3.0, tail_s=3.0, seed=0, kind="mixed", same_address=False):
    """Returns a dict of the figures (see the module docstring).  ``kind``: the flooder's (``mav_ahrs.sim.flood``);
    ``same_address``: the flooder sends from the autopilot's own address (SO_REUSEPORT), as behind a router."""
    from pymavlink.dialects.v20 import ardupilotmega as m2

    port, out_port = free_port(), free_port()
    total = lead_s + flood_s + tail_s
    svc = subprocess.Popen([sys.executable, "-m", "mav_ahrs.cli", "run", "--master", f"udpin:127.0.0.1:{port}",
                            "--out", f"udpout:127.0.0.1:{out_port}", "--attitude-rate", "50", "--imu-rate",
                            str(rate), "--duration", str(total + 4), "--status-interval", "0",
                            "--declination-timeout", "0.3", "--params", "xsens_mti", "--target-system", "1"],
                           cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    wait_bound(port)
    lis = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lis.bind(("127.0.0.1", out_port))
    lis.settimeout(0.05)
    arrivals = []
    stop = threading.Event()
    dec = m2.MAVLink(None)

    def listen():
        while not stop.is_set():
            try:
                data = lis.recv(65535)
            except socket.timeout:
                continue
            try:
                msgs = dec.parse_buffer(data) or []
            except Exception:
                continue
            for m in msgs:
                if m.get_type() == "ATTITUDE_QUATERNION":
                    arrivals.append(time.perf_counter())

    th = threading.Thread(target=listen, daemon=True)
    th.start()
    ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ap_port = 0
    if same_address:
        ap.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        ap.bind(("127.0.0.1", 0))
        ap_port = ap.getsockname()[1]
    m = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    addr = ("127.0.0.1", port)
    n = int(total * rate)
    t0 = time.perf_counter()
    marks = {}
    flooder = None
    for i in range(n):
        target = t0 + i / rate
        while time.perf_counter() < target:
            time.sleep(0.0003)
        now = time.perf_counter() - t0
        if flooder is None and now >= lead_s:
            marks["before"] = proc_stat(svc.pid), time.perf_counter()
            flooder = subprocess.Popen([sys.executable, "-m", "mav_ahrs.sim.flood", str(port), str(pps), str(flood_s),
                                        str(seed), kind, str(ap_port)], cwd=ROOT, stdout=subprocess.PIPE, text=True)
            marks["flood_start"] = time.perf_counter()
        if flooder is not None and "flood_end" not in marks and flooder.poll() is not None:
            marks["flood_end"] = time.perf_counter()
            marks["end_stat"] = proc_stat(svc.pid)
        if "flood_end" in marks and "after" not in marks and time.perf_counter() - marks["flood_end"] >= 1.0:
            marks["after"] = proc_stat(svc.pid)
        if lead_s - 1.0 <= now and "pre" not in marks:
            marks["pre"] = proc_stat(svc.pid), time.perf_counter()
        if i % int(rate / 5) == 0:
            ap.sendto(m.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(m), addr)
            ap.sendto(m.param_value_encode(b"COMPASS_DEC", 0.2234, 9, 4, 0).pack(m), addr)
        ap.sendto(m.highres_imu_encode(int((5.0 + i / rate) * 1e6), 0.01, 0.02, -9.8, 0.001, 0.002, 0.003, 0.2, 0.0,
                                       0.4, 1013.0, 0, 0, 25.0, 0x1FF, 0).pack(m), addr)
    flood_out = flooder.communicate(timeout=30)[0] if flooder is not None else ""
    out, err = svc.communicate(timeout=60)
    stop.set()
    th.join(2)
    lis.close()
    fs, fe = marks["flood_start"], marks.get("flood_end", marks["flood_start"] + flood_s)
    import numpy as np

    a = np.array(arrivals)

    def rate_in(lo, hi):
        return float(((a >= lo) & (a < hi)).sum() / max(hi - lo, 1e-9))

    (cpu_pre, _), t_pre = marks["pre"]
    (cpu_b, rss_b), t_b = marks["before"]
    cpu_e, rss_e = marks["end_stat"]
    cpu_a, _ = marks.get("after", marks["end_stat"])
    return {"sent": flood_out.strip(), "summary": out.strip().splitlines()[-1] if out.strip() else err, "out": out,
            "att_before": rate_in(fs - 1.0, fs), "att_during": rate_in(fs + 0.2, fe),
            "att_after": rate_in(fe + 1.0, fe + 2.0), "rss_growth_mb": (rss_e - rss_b) / 1e6,
            "cpu_before": (cpu_b - cpu_pre) / max(t_b - t_pre, 1e-9), "cpu_after_1s": cpu_a - cpu_e,
            "cpu_during": (cpu_e - cpu_b) / max(fe - fs, 1e-9),
            "returncode": svc.returncode}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pps", type=float, default=20000.0)
    ap.add_argument("--flood-s", type=float, default=4.0)
    ap.add_argument("--rate", type=float, default=200.0)
    ap.add_argument("--kind", default="all", choices=("all", "mixed", "spoof", "spoof-same-address"),
                    help="mixed: garbage and a foreign system; spoof: valid system-1 packets with random times from "
                         "another port; spoof-same-address: the same from the autopilot's own address (a router)")
    a = ap.parse_args()
    kinds = ("mixed", "spoof", "spoof-same-address") if a.kind == "all" else (a.kind,)
    for kind in kinds:
        r = run(a.pps, a.flood_s, a.rate, kind=kind.replace("-same-address", ""),
                same_address=kind.endswith("same-address"))
        print(f"# {kind}: flood of {a.pps:g} datagrams/s for {a.flood_s:g} s ({r['sent']}); IMU {a.rate:g} Hz, "
              f"attitude 50 Hz")
        print(f"ATTITUDE_QUATERNION/s: before {r['att_before']:.1f}, during {r['att_during']:.1f} "
              f"({r['att_during'] / max(r['att_before'], 1e-9) * 100:.0f} %), after {r['att_after']:.1f}")
        print(f"service RSS growth over the flood: {r['rss_growth_mb']:.1f} MB")
        print(f"service CPU: {r['cpu_during'] * 100:.0f} % of a core during the flood, {r['cpu_before'] * 100:.0f} % "
              f"before it, {r['cpu_after_1s'] * 100:.0f} % in the second after it")
        print(r["summary"])
        print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
