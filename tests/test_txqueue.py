"""A stream link that does not take what the service sends (``mav_ahrs/live/txqueue.py``): the service keeps reading
and estimating, drops the oldest whole packets and counts them, and the far end only ever sees whole packets.
(Before, pyserial's blocking write froze the service once a terminal's 4 KiB output queue was full, and a full TCP
send buffer cut packets in the middle.)"""
from __future__ import annotations

import os
import socket
import threading
import time
import tty

from mav_ahrs.live.config import RunConfig
from mav_ahrs.live.encode import attitude_quaternion
from mav_ahrs.live.links import open_link
from mav_ahrs.live.service import LinkCounters, LiveService
from mav_ahrs.params import load_params
from test_fastlane import _traffic


def _parse_all(data: bytes):
    """Every MAVLink packet in ``data`` (pymavlink's parser), and how many bytes it could not use."""
    from pymavlink.dialects.v20 import ardupilotmega as m2

    dec = m2.MAVLink(None)
    dec.robust_parsing = True
    every = dec.parse_buffer(data) or []
    msgs = [m for m in every if m.get_type() != "BAD_DATA"]
    return msgs, len(every) - len(msgs), dec


def test_a_serial_link_nobody_reads_does_not_stop_the_service():
    """A real pseudo-terminal whose far end writes the autopilot's stream and never reads what the service sends:
    every byte is taken, every IMU sample estimated (as when the far end reads), the dropped packets are counted and
    said, and what the far end finally reads is whole packets only."""
    m, s = os.openpty()
    tty.setraw(m)
    tty.setraw(s)
    os.set_blocking(m, False)
    lines = []
    svc = LiveService(RunConfig(master=f"{os.ttyname(s)},921600", status_interval_s=0, declination_timeout_s=0.0,
                                attitude_rate_hz=200.0, latency_s=0.0), load_params("default"), log=lines.append)
    svc.open()
    first, per_sample = _traffic()
    data = b"".join(first + sum(per_sample, []))
    fed = {"n": 0}
    stop = threading.Event()

    def pump():
        while not stop.is_set():
            svc.source.pump()

    th = threading.Thread(target=pump, daemon=True)
    th.start()
    try:
        deadline = time.monotonic() + 30.0
        while fed["n"] < len(data) and time.monotonic() < deadline:
            try:
                fed["n"] += os.write(m, data[fed["n"]:fed["n"] + 512])
            except BlockingIOError:
                time.sleep(0.001)  # the terminal's input queue is full: the service must read to take more
        time.sleep(0.3)
        stop.set()
        th.join(10.0)
        assert not th.is_alive(), "the service is stuck writing to a link nobody reads"
        assert fed["n"] == len(data), (fed["n"], len(data))
        svc.session.finish()
        assert svc.session.n.imu >= 2000, svc.session.n.imu
        assert svc.n.tx_dropped > 0
        svc.waiting_hints(time.monotonic(), time.monotonic())
        assert any("not taking what we send" in line for line in lines), lines
        assert f"{svc.n.tx_dropped} packets dropped" in svc.summary_line()
        out = b""
        try:
            while True:
                chunk = os.read(m, 65536)
                if not chunk:
                    break
                out += chunk
        except (BlockingIOError, OSError):
            pass
        msgs, bad, _ = _parse_all(out)
        assert len(msgs) > 30 and bad == 0, (len(msgs), bad)
    finally:
        stop.set()
        svc.close()
        os.close(m)
        os.close(s)


def test_a_full_tcp_send_buffer_never_cuts_a_packet():
    """A real TCP connection on 127.0.0.1 with small buffers and a ground station that reads nothing for a while:
    the packets it then reads are all whole (none cut by a short send), and those it does not get are exactly the
    ones counted as dropped."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    srv.bind(("127.0.0.1", 0))
    srv.listen(1)
    n = LinkCounters()
    link = open_link(f"tcp:127.0.0.1:{srv.getsockname()[1]}", "--out", 191, None, True, retries=1, counters=n)
    peer, _ = srv.accept()
    try:
        link.port.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        sent = 3000
        for k in range(sent):
            attitude_quaternion(k, (1.0, 0.0, 0.0, 0.0), (0.01 * k, 0.0, 0.0)).send(link.mav)
        assert n.tx_dropped > 0  # 3000 × 48 bytes do not fit in the buffers
        out = b""
        peer.settimeout(0.2)
        for _ in range(200):
            link.tx.flush()
            try:
                chunk = peer.recv(65536)
            except socket.timeout:
                if not link.tx.q:
                    break
                continue
            out += chunk
        assert not link.tx.q
        msgs, bad, _ = _parse_all(out)
        assert bad == 0
        assert len(msgs) + n.tx_dropped == sent, (len(msgs), n.tx_dropped)
        stamps = [m.time_boot_ms for m in msgs]
        assert stamps == sorted(stamps) and stamps[-1] == sent - 1  # in order, the newest kept
    finally:
        link.close()
        peer.close()
        srv.close()
