"""A hostile flooder for tests and benchmarks: ``python -m mav_ahrs.sim.flood PORT PPS SECONDS [SEED [KIND [BIND]]]``
sends UDP datagrams to 127.0.0.1:PORT at PPS for SECONDS.  KIND ``mixed`` (the default): a seeded mix of random
bytes, truncated and bit-flipped MAVLink packets, and valid packets of a foreign system (id 77: heartbeats and
HIGHRES_IMU).  KIND ``spoof``: valid packets posing as the autopilot (system 1, component 1): HIGHRES_IMU with
random time stamps and values, 1 to 6 packed into each datagram, and its heartbeats.  BIND: send from this local
port (SO_REUSEPORT, so it can share the autopilot's own: everything from one address, as behind a router).
Loopback only."""
from __future__ import annotations

import socket
import sys
import time

import numpy as np


def spoof_packets(seed: int, n: int = 256) -> list:
    """Datagrams of valid system-1 packets: HIGHRES_IMU with random time stamps (0..1000 s) and values, 1-6 per
    datagram, every eighth a heartbeat."""
    from pymavlink.dialects.v20 import ardupilotmega as m2

    rng = np.random.default_rng(seed)
    m = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    out = []
    for k in range(n):
        if k % 8 == 0:
            out.append(m.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(m))
            continue
        d = b""
        for _ in range(int(rng.integers(1, 7))):
            v = rng.normal(size=9) * 5.0
            d += m.highres_imu_encode(int(rng.integers(0, 1_000_000_000)), *map(float, v), 1013.0, 0, 0, 25.0,
                                      0x1FF, 0).pack(m)
        out.append(d)
    return out


def packets(seed: int, n: int = 256, kind: str = "mixed") -> list:
    from pymavlink.dialects.v20 import ardupilotmega as m2

    if kind == "spoof":
        return spoof_packets(seed, n)
    rng = np.random.default_rng(seed)
    m = m2.MAVLink(None, srcSystem=77, srcComponent=1)
    good = [m.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(m),
            m.highres_imu_encode(0, 50, 50, 50, 9, 9, 9, 1, 1, 1, 0, 0, 0, 0, 0x1FF, 0).pack(m)]
    out = []
    for k in range(n):
        kind = k % 4
        if kind == 0:
            out.append(rng.integers(0, 256, int(rng.integers(8, 200)), dtype=np.uint8).tobytes())
        elif kind == 1:
            g = good[k % 2]
            out.append(g[: int(rng.integers(1, len(g)))])
        elif kind == 2:
            b = bytearray(good[k % 2])
            b[int(rng.integers(len(b)))] ^= 1 << int(rng.integers(8))
            out.append(bytes(b))
        else:
            out.append(good[k % 2])
    return out


def flood(port: int, pps: float, seconds: float, seed: int = 0, kind: str = "mixed", bind_port: int = 0) -> int:
    """Send for ``seconds`` at ``pps`` (paced in bursts of 1 ms); returns the datagrams sent."""
    pk = packets(seed, kind=kind)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if bind_port:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        s.bind(("127.0.0.1", int(bind_port)))
    addr = ("127.0.0.1", int(port))
    t0 = time.perf_counter()
    sent = 0
    while True:
        now = time.perf_counter()
        if now - t0 >= seconds:
            break
        due = int((now - t0) * pps)
        while sent < due:
            try:
                s.sendto(pk[sent % len(pk)], addr)
            except OSError:
                pass
            sent += 1
        time.sleep(0.0005)
    s.close()
    return sent


if __name__ == "__main__":  # pragma: no cover - a tool
    a = sys.argv[1:]
    n = flood(int(a[0]), float(a[1]), float(a[2]), int(a[3]) if len(a) > 3 else 0, a[4] if len(a) > 4 else "mixed",
              int(a[5]) if len(a) > 5 else 0)
    print(f"flood: {n} datagrams in {float(a[2]):g} s")
