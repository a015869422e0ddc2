"""The live fast lane (``mav_ahrs/live/fastlane.py``): the plain IMU datagrams decoded in compiled code and fed to
the estimator in blocks must give what the per-datagram path gives, bit for bit, whatever else the link carries."""
from __future__ import annotations

import socket
import time

import numpy as np
import pytest

from mav_ahrs.io.mavmsg import field_problem, imu_sample_from_msg
from mav_ahrs.io.sinks import CsvSink
from mav_ahrs.live import fastlane
from mav_ahrs.params import load_params
from mav_ahrs.session import Session
from mav_ahrs.sim.loopback import free_port
from mav_ahrs.vehicle import ARDUPILOT_PARAMS
from test_live_equals_replay import stream

pytestmark = pytest.mark.skipif(not fastlane.available(), reason="the fast lane needs recvmmsg on 64-bit Linux")


class Every:
    """A sink like the telemetry's: an estimate every ``period`` s of sensor time (``next_due_s``), kept."""

    def __init__(self, period: float = 0.05):
        self.period = period
        self.next = -1e18
        self.rows = []
        self.reboots = 0

    def next_due_s(self) -> float:
        return self.next

    def due(self, t: float) -> bool:
        return t >= self.next

    def on_estimate(self, e, status):
        self.rows.append((e.time_s, *e.q_nb, status, e.alpha_m_s2, *e.gyro_bias_rad_s, *e.p_diag, e.aligned))
        self.next = e.time_s + self.period

    def on_reboot(self):
        self.reboots += 1
        self.next = -1e18


@pytest.mark.parametrize("seed", range(6))
def test_blocks_give_what_samples_give_on_faulty_streams(tmp_path, seed):
    """The seeded faulty streams of test_live_equals_replay (silences, a reboot, bad stamps, out-of-order and NaN
    samples, late or missing parameters, GNSS, bad fields): once per sample (``push_mavlink``), and with every run
    of up to 20 consecutive IMU messages as one block (``push_imu_block``, the lane's entry) — the estimates the
    telemetry is given, the CSV's bytes, the counters and the estimator's statistics are the same."""
    from pymavlink.dialects.v20 import ardupilotmega as m2

    packets, faults = stream(seed)
    p = load_params("default")
    out = {}
    for mode in ("sample", "block"):
        dec = m2.MAVLink(None)
        dec.robust_parsing = True
        tel, csv = Every(), CsvSink(tmp_path / f"{mode}.csv")
        ses = Session(p, expect=ARDUPILOT_PARAMS, sinks=[tel, csv])
        run = []

        def flush():
            if not run:
                return
            t = np.array([s.t_s for s in run])
            gyr = np.array([s.gyr_rad_s for s in run])
            acc = np.array([s.acc_m_s2 for s in run])
            mag = np.array([s.mag_gauss if s.mag_gauss is not None else (0.0, 0.0, 0.0) for s in run])
            has = np.array([s.mag_gauss is not None for s in run])
            ses.push_imu_block(t, gyr, acc, mag, has, len(run))
            run.clear()

        for k, b in enumerate(packets):
            msg = dec.decode(bytearray(b))
            msg._timestamp = 1.7e9 + k * 1e-3
            if field_problem(msg) is not None:
                continue
            if mode == "block" and msg.get_type() == "HIGHRES_IMU":
                run.append(imu_sample_from_msg(msg))
                if len(run) == 20:
                    flush()
                continue
            flush()
            ses.push_mavlink(msg)
        flush()
        ses.finish()
        csv.close()
        out[mode] = (np.array(tel.rows), (tmp_path / f"{mode}.csv").read_bytes(), ses)
    a, b = out["sample"], out["block"]
    assert a[0].shape == b[0].shape and a[0].shape[0] > 100, (faults, a[0].shape, b[0].shape)
    assert np.array_equal(a[0], b[0], equal_nan=True), faults
    assert a[1].count(b"\n") > 500, faults
    assert a[1] == b[1], faults
    sa, sb = a[2], b[2]
    assert sa.n == sb.n and sa.est.stats == sb.est.stats and sa.segment == sb.segment, faults


def _service(port, fast: bool, csv):
    from mav_ahrs.live.config import RunConfig
    from mav_ahrs.live.service import LiveService

    svc = LiveService(RunConfig(master=f"udpin:127.0.0.1:{port}", status_interval_s=0, declination_timeout_s=0.0,
                                csv=str(csv), fast_lane=fast, latency_s=0.02), load_params("default"),
                      log=lambda s: None)
    svc.open()
    return svc


def test_the_lane_takes_the_plain_imu_datagrams_and_the_full_path_everything_else(tmp_path):
    """Over real UDP, one in-process service with the lane and one without, fed the same datagrams in the same
    wake-ups: HIGHRES_IMU at 200 Hz with heartbeats, parameters, ATTITUDE, a GPS fix, garbage, a datagram of two
    packets, an unsigned MAVLink 1 sample, another system's samples and spoofed ones from another address among
    them.  The CSVs are byte for byte the same, so are the counters; the lane took the plain samples (and only
    those)."""
    spoof_at = set(range(300, 2000, 97))
    first, per_sample = _traffic(spoof_at)
    wakes = [first] + [sum(per_sample[20 * w:20 * w + 20], []) for w in range(100)]  # 20 samples per wake-up
    res = {}
    for fast in (False, True):
        port = free_port()
        svc = _service(port, fast, tmp_path / f"{fast}.csv")
        try:
            ap = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            ap.bind(("127.0.0.1", 0))
            sp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sp.bind(("127.0.0.1", 0))
            for w in wakes:
                for d in w:
                    if d.startswith(b"SPOOF"):
                        sp.sendto(d[5:], ("127.0.0.1", port))
                    else:
                        ap.sendto(d, ("127.0.0.1", port))
                time.sleep(0.01)
                svc.source.pump()
            svc.session.finish()
            r = svc.source.reader
            res[fast] = (svc.session.n, svc.est.stats, svc.n.bad_fields, r.n.spoofed, r.n.bad_packets,
                         r.n.other_system, r.n.bytes_skipped, r.chunks_read, r.n.fast_lane)
        finally:
            svc.close()
            ap.close()
            sp.close()
    slow, lane = res[False], res[True]
    assert slow[8] == 0 and lane[8] >= 1900, (slow[8], lane[8])  # the plain samples went through the lane
    assert slow[:8] == lane[:8], (slow, lane)
    assert slow[0].imu >= 2000 and slow[3] == len(spoof_at) and slow[5] > 0 and slow[4] > 0
    a, b = (tmp_path / "False.csv").read_bytes(), (tmp_path / "True.csv").read_bytes()
    assert a == b and a.count(b"\n") > 1500


def _traffic(spoof_at=()):
    """(the first packets: a heartbeat and COMPASS_DEC; per sample i of 2000, the byte strings sent with it):
    HIGHRES_IMU at 200 Hz of system 1 with ATTITUDE, heartbeats, garbage, a cut packet followed by a whole one,
    another system's samples and unsigned MAVLink 1 samples among them; at ``spoof_at`` a sample marked b"SPOOF"
    (the UDP test sends it from another address)."""
    from mav_ahrs.io.mavconn import mavutil

    mv = mavutil().mavlink
    enc = mv.MAVLink(None, srcSystem=1, srcComponent=1)
    enc1 = mv.MAVLink(None, srcSystem=1, srcComponent=1)
    enc1.WIRE_PROTOCOL_VERSION = "1.0"
    other = mv.MAVLink(None, srcSystem=7, srcComponent=1)

    def imu(e, i):  # the field new every fourth sample
        return e.highres_imu_encode(int((5.0 + i / 200.0) * 1e6), 0.01 * np.sin(i / 30), 0.02, -9.8,
                                    0.001, 0.3 * np.sin(i / 50), 0.003, 0.2, 0.0, 0.4, 1013.0, 0, 0, 25.0,
                                    0x1FF if i % 4 == 0 else 0x3F, 0).pack(e)

    first = [mv.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(enc),
             enc.param_value_encode(b"COMPASS_DEC", 0.2234, 9, 1, 0).pack(enc)]
    per_sample = []
    for i in range(2000):  # something else with most of the samples
        d = [imu(enc, i)]
        if i % 50 == 7:
            d.append(enc.attitude_encode(int((5.0 + i / 200.0) * 1e3), 0.01, 0.0, 0.1, 0, 0, 0).pack(enc))
        if i % 200 == 11:
            d.append(mv.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3).pack(enc))
        if i % 333 == 5:
            d.append(b"\xfd\x03garbage" + imu(enc, i)[:20])
        if i % 250 == 3:
            d.append(imu(enc, 100000 + i)[:30] + imu(enc, 100001 + i))  # a cut packet, then a whole one
        if i % 410 == 9:
            d.append(imu(other, i))  # another system
        if i % 290 == 13:
            d.append(imu(enc1, 200000 + i))  # MAVLink 1
        if i in spoof_at:
            d.append(b"SPOOF" + imu(enc, 300000 + i))  # marker: sent from another address
        per_sample.append(d)
    return first, per_sample


class _Tcp:
    """The autopilot's end of a TCP link on 127.0.0.1: the service connects (``tcp:``), the test writes."""

    def __init__(self):
        self.srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.srv.bind(("127.0.0.1", 0))
        self.srv.listen(1)
        self.master = f"tcp:127.0.0.1:{self.srv.getsockname()[1]}"
        self.peer = None

    def connected(self):
        self.peer, _ = self.srv.accept()

    def write(self, b: bytes, pump):
        self.peer.sendall(b)

    def drain(self):
        pass  # the service's telemetry waits in the socket's large buffer

    def close(self):
        for s in (self.peer, self.srv):
            if s is not None:
                s.close()


class _Pty:
    """The autopilot's end of a serial link: a pseudo-terminal in raw mode, the service on its other side."""

    def __init__(self):
        import os
        import tty

        self.m, self.s = os.openpty()
        tty.setraw(self.m)
        tty.setraw(self.s)
        os.set_blocking(self.m, False)  # a terminal's input queue holds 4 KiB: the service must read to take more
        self.master = f"{os.ttyname(self.s)},921600"

    def connected(self):
        pass

    def write(self, b: bytes, pump):
        import os

        for _ in range(1000):  # bounded: the service reads 4 KiB per pump
            self.drain()
            try:
                b = b[os.write(self.m, b):]
            except BlockingIOError:
                pass
            if not b:
                return
            time.sleep(0.001)
            pump()
        raise AssertionError("the service does not read its serial link")

    def drain(self):
        """Take what the service sent (its telemetry): a terminal's output queue is 4 KiB too."""
        import os

        try:
            while os.read(self.m, 65536):
                pass
        except (BlockingIOError, OSError):
            pass

    def close(self):
        import os

        os.close(self.m)
        os.close(self.s)


@pytest.mark.parametrize("link", ["tcp", "serial"])
def test_the_lane_on_a_stream_gives_what_the_per_packet_path_gives(tmp_path, link):
    """Over a real TCP connection on 127.0.0.1 and a real pseudo-terminal (pyserial's), one service with the lane
    and one without, fed the same byte stream in the same pieces — cut anywhere, packets split across reads —: the
    CSVs are byte for byte the same, so are the counters; the lane took the plain samples."""
    from mav_ahrs.live.config import RunConfig
    from mav_ahrs.live.service import LiveService

    first, per_sample = _traffic()  # (no spoofing from another address: a stream has one peer)
    stream_bytes = b"".join(first + sum(per_sample, []))
    rng = np.random.default_rng(5)
    cuts = np.sort(rng.choice(np.arange(1, len(stream_bytes)), size=len(stream_bytes) // 700, replace=False))
    pieces = [stream_bytes[a:b] for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(stream_bytes)])]
    res = {}
    for fast in (False, True):
        end = _Tcp() if link == "tcp" else _Pty()
        svc = LiveService(RunConfig(master=end.master, status_interval_s=0, declination_timeout_s=0.0,
                                    csv=str(tmp_path / f"{fast}.csv"), fast_lane=fast, latency_s=0.02),
                          load_params("default"), log=lambda s: None)
        svc.open()
        try:
            end.connected()
            for k, piece in enumerate(pieces):
                end.write(piece, svc.source.pump)
                if k % 3 == 2:  # three pieces per read or so: the reads' borders fall anywhere in a packet
                    time.sleep(0.002)
                    svc.source.pump()
                    end.drain()
            for _ in range(20):
                time.sleep(0.005)
                svc.source.pump()
                end.drain()
            svc.session.finish()
            r = svc.source.reader
            # (not the resyncs, ``bad_packets``: a run of garbage split by a read's end counts twice, and where the
            # kernel ends a read is up to it, not the same in the two runs; the bytes skipped are the same)
            res[fast] = (svc.session.n, svc.est.stats, svc.n.bad_fields, r.n.other_system, r.n.bytes_skipped,
                         r.n.bad_packets > 0, r.n.fast_lane)
        finally:
            svc.close()
            end.close()
    slow, lane = res[False], res[True]
    assert slow[6] == 0 and lane[6] >= 1900, (slow[6], lane[6])  # the plain samples went through the lane
    assert slow[:6] == lane[:6], (slow, lane)
    assert slow[0].imu >= 2000 and slow[3] > 0 and slow[4] > 0 and slow[5]
    a, b = (tmp_path / "False.csv").read_bytes(), (tmp_path / "True.csv").read_bytes()
    assert a == b and a.count(b"\n") > 1500


def test_sockaddr_bytes_is_what_the_kernel_writes():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.setsockopt(socket.SOL_SOCKET, fastlane.SO_TIMESTAMPNS, 1)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx.bind(("127.0.0.1", 0))
    try:
        for _ in range(3):
            tx.sendto(b"x" * 10, rx.getsockname())
        time.sleep(0.05)
        r = fastlane.MmsgReceiver(rx)
        assert r.recv(64) == 3
        assert r.recv(64) == 0  # nothing more: no block
        assert r.address(0) == tx.getsockname() and r.datagram(2) == b"x" * 10
        assert np.array_equal(r.names[0], fastlane.sockaddr_bytes(tx.getsockname()))
        t = np.zeros(3)
        now = time.monotonic()
        last, wait = fastlane.arrivals(r.ctl, r.flags, 3, now, now - time.time(), 0.0, t)
        assert 0.0 < wait < 5.0 and np.all(np.diff(t) >= 0.0) and np.all(t <= now) and last == t[2]
    finally:
        rx.close()
        tx.close()
