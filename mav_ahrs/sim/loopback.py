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


def wait_bound(port: int, timeout: float = 30.0) -> None:
    """Until something has bound UDP ``port`` on 127.0.0.1 (a probe bind fails); AssertionError after timeout."""
    t_end = time.time() + timeout
    while time.time() < t_end:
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
