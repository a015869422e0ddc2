"""Helpers for driving a live service on 127.0.0.1 from tests and benchmarks: a free port, waiting until the
service has bound its port, and a process's CPU time and RSS from /proc (Linux)."""
from __future__ import annotations

import os
import socket
import time
from pathlib import Path


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _udp_bound(port: int) -> bool | None:
    """Whether some socket has bound UDP ``port`` (any address), from /proc/net/udp without touching the port; None
    where there is no /proc."""
    try:
        text = Path("/proc/net/udp").read_text()
    except OSError:
        return None
    want = f":{port:04X}"
    rows = (line.split() for line in text.splitlines()[1:])
    return any(len(f) > 1 and f[1].endswith(want) for f in rows)  # local_address is the second field


def wait_bound(port: int, timeout: float = 30.0) -> None:
    """Until something has bound UDP ``port`` on 127.0.0.1; AssertionError after timeout.  Read from /proc/net/udp:
    a probe bind held the port for an instant every 20 ms, and a service whose own free-port check (or bind) fell
    in that instant found it busy and stopped (a fresh-clone CI run: "nothing bound within 30 s")."""
    t_end = time.time() + timeout
    while time.time() < t_end:
        bound = _udp_bound(port)
        if bound:
            return
        if bound is None:  # no /proc: the probe bind
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                return
            finally:
                s.close()
        time.sleep(0.02)
    raise AssertionError(f"nothing bound 127.0.0.1:{port} within {timeout:g} s")


def proc_stat(pid: int) -> tuple[float, int]:
    """(CPU seconds, user + system; resident set size, bytes) of a process."""
    f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")
    rss = next(int(line.split()[1]) * 1024 for line in Path(f"/proc/{pid}/status").read_text().splitlines()
               if line.startswith("VmRSS:"))
    return cpu, rss
