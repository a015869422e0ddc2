"""The live receive path under attack (``live/wire.py``), each case against a running ``mav-ahrs run`` on
127.0.0.1 with real pymavlink packets: signing (wrong key with a far-future timestamp, wrong-key traffic posing as
the autopilot, packets replayed into a fresh service, a spoofed system id, unsigned packets), garbage inside a
datagram, a seeded fuzz of datagrams, a flood, and udpin's reply address.  Each is bounded to a few seconds."""
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import ROOT
from mav_ahrs.sim.loopback import free_port, wait_bound

PY = sys.executable
KEY = bytes(range(32))
KEY_HEX = KEY.hex()
WRONG = bytes(range(1, 33))
IMU_RATE = 200.0




def mav(key=None, sysid=1, ts=None, link_id=0):
    from pymavlink.dialects.v20 import ardupilotmega as m2

    m = m2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    if key is not None:
        m.signing.secret_key = key
        m.signing.link_id = link_id
        m.signing.sign_outgoing = True
        from mav_ahrs.live.wire import signing_now

        m.signing.timestamp = ts if ts is not None else signing_now()
    return m


class Autopilot:
    """A minimal autopilot: heartbeats, the parameters the service asks for, HIGHRES_IMU at IMU_RATE; ``extra(i)``
    returns datagrams to send before IMU sample i (the attack)."""

    def __init__(self, port, key=KEY, seconds=4.0, extra=None, sysid=1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.addr = ("127.0.0.1", port)
        self.m = mav(key, sysid)
        self.seconds, self.extra = seconds, extra
        self.sent = []  # every genuine datagram (for replay)
        self.got = []

    def send(self, msg):
        b = msg.pack(self.m)
        self.sent.append(b)
        self.sock.sendto(b, self.addr)

    def run(self):
        n = int(self.seconds * IMU_RATE)
        t0 = time.perf_counter()
        for i in range(n):
            while time.perf_counter() < t0 + i / IMU_RATE:
                self._drain()
                time.sleep(0.0005)
            if i % int(IMU_RATE / 5) == 0:
                self.send(self.m.heartbeat_encode(2, 3, 0, 0, 4, 3))
                for name, v in ((b"COMPASS_DEC", 0.2234), (b"COMPASS_AUTODEC", 0.0), (b"AHRS_TRIM_X", 0.0),
                                (b"AHRS_TRIM_Y", 0.0)):
                    self.send(self.m.param_value_encode(name, v, 9, 4, 0))
            for d in (self.extra(i) if self.extra else ()):
                self.sock.sendto(d, self.addr)
            self.send(self.m.highres_imu_encode(int((5.0 + i / IMU_RATE) * 1e6), 0.01, 0.02, -9.8, 0.001, 0.002,
                                                0.003, 0.2, 0.0, 0.4, 1013.0, 0, 0, 25.0, 0x1FF, 0))
        self._drain()

    def _drain(self):
        while True:
            try:
                data, _ = self.sock.recvfrom(65535)
            except BlockingIOError:
                return
            self.got.append(data)


def service(port, seconds, *args, env=None):
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.Popen([PY, "-m", "mav_ahrs.cli", "run", "--master", f"udpin:127.0.0.1:{port}", "--duration",
                             str(seconds), "--status-interval", "0", "--declination-timeout", "0.3", "--params",
                             "xsens_mti", "--imu-rate", str(IMU_RATE), *args], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=e)




def stop_service(svc, timeout_s):
    """SIGINT half a second after the autopilot has sent its last datagram (a loaded machine that runs the
    autopilot slowly then changes nothing counted), and the service's output."""
    time.sleep(0.5)
    svc.send_signal(signal.SIGINT)
    return svc.communicate(timeout=timeout_s)


def run_case(tmp_path, extra=None, seconds=4.0, key_args=True, ap_key=KEY, env=None, ap=None, svc_args=()):
    port = free_port()
    keyfile = tmp_path / "key.hex"
    keyfile.write_text(KEY_HEX)
    signing = ("--signing-key", keyfile, "--signing-state", tmp_path / "signing.json") if key_args else ()
    svc = service(port, seconds + 60, *signing, *svc_args, env=env)  # a cap: stopped below, once all is sent
    wait_bound(port)
    time.sleep(0.3)
    ap = ap or Autopilot(port, key=ap_key, seconds=seconds, extra=extra)
    ap.addr = ("127.0.0.1", port)
    ap.run()
    out, err = stop_service(svc, seconds + 30)
    assert svc.returncode == 0, err
    assert "Traceback" not in err
    summary = out.strip().splitlines()[-1]
    return summary, ap, out


def count(summary, label):
    m = re.search(r"(\d+) " + re.escape(label), summary)
    assert m, (label, summary)
    return int(m.group(1))


def imu(summary):
    return count(summary, "IMU samples")


N_GENUINE = int(4.0 * IMU_RATE)


def test_wrong_key_with_a_far_future_timestamp_does_not_block_the_genuine_stream(tmp_path):
    bad = mav(WRONG, sysid=1, ts=2 ** 48 - 10)  # same system, component and link id as the autopilot

    def extra(i):
        return [bad.highres_imu_encode(0, 50, 50, 50, 9, 9, 9, 1, 1, 1, 0, 0, 0, 0, 0x1FF, 0).pack(bad)] \
            if i == 50 else []

    summary, _, _ = run_case(tmp_path, extra)
    assert count(summary, "bad signature") == 1
    assert imu(summary) >= 0.97 * N_GENUINE, summary  # pymavlink's own check stored 2^48-10 first: 290 of 900


def test_wrong_key_traffic_posing_as_the_autopilot_is_refused(tmp_path):
    bad = mav(WRONG, sysid=1)

    def extra(i):
        return [bad.highres_imu_encode(0, 50, 50, 50, 9, 9, 9, 1, 1, 1, 0, 0, 0, 0, 0x1FF, 0).pack(bad),
                bad.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(bad)]

    summary, _, _ = run_case(tmp_path, extra)
    assert count(summary, "bad signature") >= 1.9 * N_GENUINE
    assert imu(summary) >= 0.97 * N_GENUINE, summary


def test_packets_replayed_into_a_fresh_service_are_refused(tmp_path):
    summary, ap, _ = run_case(tmp_path, seconds=3.0)
    assert imu(summary) >= 0.97 * 3.0 * IMU_RATE
    captured = list(ap.sent)

    class Replayer(Autopilot):
        def run(self):
            for d in captured:
                self.sock.sendto(d, self.addr)
                time.sleep(1.0 / IMU_RATE)

    port_holder = Replayer(0, seconds=3.0)
    summary, _, _ = run_case(tmp_path, seconds=3.0, ap=port_holder)  # the same --signing-state file
    assert imu(summary) == 0, summary
    assert count(summary, "replayed") >= 3, summary  # the replayed heartbeats: no autopilot is ever followed


def test_a_spoofed_system_id_and_unsigned_packets_are_refused(tmp_path):
    other = mav(KEY, sysid=77)  # the right key, another system: not followed
    wrong = mav(WRONG, sysid=1)  # the autopilot's id, a wrong key
    plain = mav(None, sysid=1)  # unsigned, posing as the autopilot

    def extra(i):
        return [other.highres_imu_encode(0, 5, 5, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0x1FF, 0).pack(other),
                wrong.param_value_encode(b"COMPASS_DEC", 1.5, 9, 4, 0).pack(wrong),
                plain.highres_imu_encode(0, 5, 5, 5, 1, 1, 1, 1, 1, 1, 0, 0, 0, 0, 0x1FF, 0).pack(plain)]

    summary, _, out = run_case(tmp_path, extra)
    assert count(summary, "from other systems") >= 0.95 * N_GENUINE
    assert count(summary, "bad signature") >= 0.95 * N_GENUINE
    assert count(summary, "unsigned rejected") >= 0.95 * N_GENUINE
    assert imu(summary) >= 0.97 * N_GENUINE and "declination 12.80° from COMPASS_DEC" in out


def test_garbage_inside_a_datagram_costs_no_valid_packet(tmp_path):
    """Unsigned link.  Every IMU datagram carries random bytes and a bad-CRC packet *in front of* the valid one:
    the scanner resyncs at the next magic byte, every sample arrives (pymavlink lost the packet behind garbage).
    All 800: the 7-9 this test used to lose were the samples behind the first heartbeat (the test below)."""
    rng = np.random.default_rng(4)
    ap = Autopilot(0, key=None, seconds=4.0)
    hb = ap.m.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(ap.m)
    broken = bytearray(hb)
    broken[-1] ^= 0xFF

    def send(msg):
        b = msg.pack(ap.m)
        junk = rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8).tobytes()
        ap.sock.sendto(junk + bytes(broken) + b"\xfd\x09" + b, ap.addr)

    ap.send = send
    summary, _, out = run_case(tmp_path, key_args=False, ap=ap)
    assert imu(summary) == N_GENUINE, summary
    assert count(summary, "bad packets") >= 0.9 * N_GENUINE
    assert "declination 12.80° from COMPASS_DEC" in out


def test_a_stop_signal_handles_what_already_arrived(tmp_path):
    """SIGINT is a stop, not a loss: datagrams the kernel already holds for the service are its run's.  The service
    hears the autopilot's heartbeat and parameters, is paused (SIGSTOP) while the autopilot sends 2500 IMU samples,
    more than one wake-up takes (sources.MAX_MESSAGES_PER_PUMP, 2000), then gets SIGINT and SIGCONT: all 2500 are
    counted (without the drain, the loop stopped after the first wake-up's 2000; the 4 MB receive buffer holds them)."""
    port = free_port()
    svc = service(port, 60, "--allow-unsigned")
    wait_bound(port)
    ap = Autopilot(port, key=None)
    try:
        for _ in range(3):
            ap.send(ap.m.heartbeat_encode(2, 3, 0, 0, 4, 3))
            ap.send(ap.m.param_value_encode(b"COMPASS_DEC", 0.2234, 9, 4, 0))
            time.sleep(0.3)
        os.kill(svc.pid, signal.SIGSTOP)
        for i in range(2500):
            ap.send(ap.m.highres_imu_encode(int((5.0 + i / IMU_RATE) * 1e6), 0.01, 0.02, -9.8, 0.001, 0.002, 0.003,
                                            0.2, 0.0, 0.4, 1013.0, 0, 0, 25.0, 0x1FF, 0))
        svc.send_signal(signal.SIGINT)
    finally:
        os.kill(svc.pid, signal.SIGCONT)
    out, err = svc.communicate(timeout=60)
    assert svc.returncode == 0, err
    assert imu(out.strip().splitlines()[-1]) == 2500, out.strip().splitlines()[-1]


def _in_process_service():
    from mav_ahrs.io.mavconn import mavutil
    from mav_ahrs.live.config import RunConfig
    from mav_ahrs.live.service import LiveService
    from mav_ahrs.params import load_params

    port = free_port()
    svc = LiveService(RunConfig(master=f"udpin:127.0.0.1:{port}", status_interval_s=0, declination_timeout_s=0.0),
                      load_params("default"), log=lambda s: None)
    svc.open()
    ap = mavutil().mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1, source_component=1)
    return svc, ap, port


def _follow(svc, ap):
    """The autopilot's heartbeat, read: the service follows system 1."""
    ap.mav.heartbeat_send(2, 3, 0, 0, 4, 3)
    time.sleep(0.05)
    svc.source.pump()


def _send_imu(ap, k0, k):
    for i in range(k0, k0 + k):
        ap.mav.highres_imu_send(int((5.0 + i / IMU_RATE) * 1e6), 0.01, 0.02, -9.8, 0.001, 0.002, 0.003,
                                0.2, 0.0, 0.4, 1013.0, 0, 0, 25.0, 0x1FF, 0)
    time.sleep(0.05)


def test_the_samples_behind_the_first_heartbeat_in_one_wake_up_are_kept():
    """The autopilot's first heartbeat and the samples right behind it arrive in one wake-up (or, after a slow
    start, a backlog): the reader chose the autopilot only once the wake-up's batch was handled, and dropped every
    sample read with the heartbeat (9 of 800 in test_garbage_inside_a_datagram, 570 of 800 behind a cold first
    compile).  Now what follows the heartbeat in the same read is the chosen autopilot's: all 40 are counted, and
    a ground station's heartbeat in front chooses nothing."""
    svc, ap, port = _in_process_service()
    try:
        from mav_ahrs.io.mavconn import mavutil

        gcs = mavutil().mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=255)
        gcs.mav.heartbeat_send(6, 8, 0, 0, 0, 3)  # MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID
        ap.mav.heartbeat_send(2, 3, 0, 0, 4, 3)
        _send_imu(ap, 0, 40)
        svc.source.pump()
        assert svc.proto.target_system == 1
        assert svc.session.n.imu == 40, svc.session.n.imu
    finally:
        svc.close()


def test_an_imu_message_that_comes_late_is_the_one_asked_for_from_then_on():
    """--imu-message auto: HIGHRES_IMU did not come within imu_timeout_s, so the service asked for SCALED_IMU; then
    the HIGHRES_IMU stream came after all (a loaded machine, a slow autopilot), and the service took it.  Its later
    requests (after a reboot, a reconnect) asked for SCALED_IMU still, the autopilot streamed that, and the service
    took none of it: a fresh-clone CI run's test_tcp_link_and_losing_it saw no sample after the reconnect.  Now
    the requests ask for the message in use."""
    from mav_ahrs.io.mavmsg import IMU_MSG_IDS

    svc, ap, _ = _in_process_service()
    try:
        _follow(svc, ap)
        now = time.monotonic()
        svc.source.tick(now + 5.0, now)  # nothing within imu_timeout_s: the next candidate is asked for
        _send_imu(ap, 0, 10)  # ... and the first one comes after all
        svc.source.pump()
        assert svc.proto.imu_type == "HIGHRES_IMU" and svc.session.n.imu == 10
        while ap.recv_match(blocking=False) is not None:
            pass
        svc.request_streams(time.monotonic())
        time.sleep(0.05)
        asked = []
        while (m := ap.recv_match(blocking=False)) is not None:
            if m.get_type() == "COMMAND_LONG" and m.command == 511:  # MAV_CMD_SET_MESSAGE_INTERVAL
                asked.append(int(m.param1))
        assert asked and asked[0] == IMU_MSG_IDS["HIGHRES_IMU"], asked
    finally:
        svc.close()


def test_what_a_stop_leaves_unread_is_counted_and_said():
    """The stop's drain is bounded (sources.DRAIN_S: a flood cannot hold the stop); when it runs out, what is still
    waiting is counted and the summary says so: no silent loss.  In one process: 300 IMU datagrams wait, a drain
    with no time left handles none and counts all 300; the next 200 are all handled by a drain with time."""
    svc, ap, _ = _in_process_service()
    try:
        _follow(svc, ap)
        assert svc.proto.target_system == 1
        _send_imu(ap, 0, 300)
        svc.source.drain(budget_s=0.0)
        assert svc.n.left_at_stop == 300 and svc.session.n.imu == 0
        _send_imu(ap, 300, 200)
        svc.source.drain()
        assert svc.session.n.imu == 200 and svc.n.left_at_stop == 300
        svc.stop_reason = "SIGINT"
        assert "300 datagrams left unread at the stop" in svc.summary_line()
    finally:
        svc.close()


def test_a_silence_is_timed_as_the_link_saw_it_behind_a_stalled_service():
    """A service behind its link (a loaded machine, a stall) read the datagrams from before and after a silence in
    one go, and timed the silence from its reads: 3.3 s for the 5 s of test_faults_silence_garbage_other_systems_nan
    on a loaded CI machine.  UDP datagrams carry the kernel's arrival stamps: here the service does not read while
    the link is silent for 1.2 s and then for 0.6 s more; it reports a 1.2 s gap, and that it read the first
    datagrams about 1.9 s after they arrived (in the summary too); a 1.5 s stall while datagrams keep coming is no
    gap at all."""
    svc, ap, _ = _in_process_service()
    try:
        assert svc.source.reader.stamped  # Linux
        _follow(svc, ap)
        _send_imu(ap, 0, 20)
        time.sleep(1.2)  # the link silent; the service reads nothing
        _send_imu(ap, 20, 20)
        time.sleep(0.6)  # the service stalled: all 40 wait in the socket
        svc.source.drain()
        assert svc.session.n.imu == 40
        assert svc.n.link_gaps == 1 and 1.15 < svc.n.longest_gap_s < 1.4, svc.n.longest_gap_s
        assert 0.6 < svc.source.reader.n.longest_wait_s < 2.5
        # and a stall alone is no silence: 1.5 s of datagrams arriving while the service does not read (it reported
        # the link silent for the stall's length, wrongly, when it timed its reads)
        for k in range(30):
            _send_imu(ap, 40 + 5 * k, 5)
        svc.source.drain()
        assert svc.session.n.imu == 190 and svc.n.link_gaps == 1, (svc.session.n.imu, svc.n.link_gaps)
        svc.stop_reason = "SIGINT"
        assert re.search(r"datagrams read up to (1|2)\.\d\d s after arrival", svc.summary_line()), svc.summary_line()
    finally:
        svc.close()


def test_seeded_fuzz_of_datagrams(tmp_path):
    """Seeded: between the genuine packets, datagrams of random bytes, truncated and bit-flipped copies of real
    packets, oversized lengths, MAVLink 1 and 2 headers with random ids.  The service keeps running, never emits a
    non-finite attitude, and keeps ≥ 95 % of the genuine samples."""
    rng = np.random.default_rng(99)
    src = mav(None, sysid=1)
    templates = [src.highres_imu_encode(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 0, 0, 0, 0, 0x1FF, 0).pack(src),
                 src.attitude_encode(0, 0.1, 0.2, 0.3, 0, 0, 0).pack(src),
                 src.param_value_encode(b"COMPASS_DEC", 0.1, 9, 4, 0).pack(src)]

    def extra(i):
        out = []
        for _ in range(2):
            kind = int(rng.integers(5))
            t = bytearray(templates[int(rng.integers(len(templates)))])
            if kind == 0:
                out.append(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes())
            elif kind == 1:
                out.append(bytes(t[: int(rng.integers(1, len(t)))]))
            elif kind == 2:
                for _ in range(int(rng.integers(1, 4))):
                    t[int(rng.integers(len(t)))] ^= 1 << int(rng.integers(8))
                out.append(bytes(t))
            elif kind == 3:
                t[1] = 255
                out.append(bytes(t))
            else:
                hdr = bytes([0xFE, int(rng.integers(256)), 0, 1, 1, int(rng.integers(256))]) if rng.random() < .5 \
                    else bytes([0xFD, int(rng.integers(256)), 0, 0, 0, 1, 1]) + rng.integers(0, 256, 3,
                                                                                          dtype=np.uint8).tobytes()
                out.append(hdr + rng.integers(0, 256, int(rng.integers(0, 200)), dtype=np.uint8).tobytes())
        return out

    summary, _, _ = run_case(tmp_path, extra, key_args=False, ap=Autopilot(0, key=None, extra=extra))
    assert imu(summary) >= 0.95 * N_GENUINE, summary


def test_udpin_replies_go_to_the_autopilot_only(tmp_path):
    """A second sender on the udpin port (it also sends heartbeats of a ground station and of another autopilot)
    receives none of the service's replies; the autopilot receives them."""
    port = free_port()
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    other.setblocking(False)
    stranger = mav(None, sysid=42)
    got_other = []
    stop = threading.Event()

    def pester():
        while not stop.is_set():
            other.sendto(stranger.heartbeat_encode(6, 8, 0, 0, 4, 3).pack(stranger), ("127.0.0.1", port))
            other.sendto(stranger.heartbeat_encode(2, 3, 0, 0, 4, 3).pack(stranger), ("127.0.0.1", port))
            try:
                while True:
                    got_other.append(other.recvfrom(65535)[0])
            except BlockingIOError:
                pass
            time.sleep(0.01)

    svc = service(port, 60, "--target-system", "1")  # a cap: stopped once the autopilot has sent everything
    wait_bound(port)
    time.sleep(0.3)
    th = threading.Thread(target=pester, daemon=True)
    th.start()
    ap = Autopilot(port, key=None, seconds=4.0)
    ap.run()
    out, err = stop_service(svc, 40)
    stop.set()
    th.join(5)
    other.close()
    assert svc.returncode == 0, err
    assert imu(out.strip().splitlines()[-1]) >= 0.97 * N_GENUINE
    assert len(ap.got) > 100 and got_other == []


def _flood_bench():
    import importlib.util

    spec = importlib.util.spec_from_file_location("flood_bench", ROOT / "benchmarks" / "flood.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("same_address", [False, True], ids=["another-port", "the-autopilots-address"])
def test_flood_of_20000_spoofed_datagrams_per_second(tmp_path, same_address):
    """benchmarks/flood.py's harness, shorter: 20 000 datagrams/s (5 000 from the autopilot's own address) for 2.5 s
    of *valid* packets posing as the autopilot (system 1: HIGHRES_IMU with random time stamps, up to 6 per datagram,
    and heartbeats) against its 200 Hz stream.  From another port (udpin locks the input to the autopilot's address): dropped unread, counted as
    spoofed, nothing fused.  From the autopilot's own address (as behind a router, where no address can tell them
    apart): the clock rule keeps every random time stamp from being a reboot or from making the genuine samples
    look old.  Either way the attitude rate stays ≥ 90 % of what it was, and memory grows ≤ 20 MB."""
    mod = _flood_bench()
    # from the autopilot's own address every packet is parsed and decoded before the clock rule drops it: 20 000
    # datagrams/s (~70 000 packets) take ~80 % of a core here, and with the other tests beside it on 2 cores the
    # service falls behind; the rule itself is shown at 5 000/s (benchmarks/flood.py prints the 20 000/s figure)
    pps = 5000.0 if same_address else 20000.0
    r = mod.run(pps=pps, flood_s=2.5, rate=200.0, lead_s=2.5, tail_s=1.5, seed=3, kind="spoof",
                same_address=same_address)
    s = r["summary"]
    assert r["returncode"] == 0, s
    assert r["att_before"] > 40 and r["att_during"] >= 0.9 * r["att_before"], r
    assert r["rss_growth_mb"] <= 20, r
    assert count(s, "reboots") == 0, s
    sent = int(r["sent"].split()[1])
    if same_address:
        assert count(s, "off-clock") > 0.5 * sent, s  # read, and dropped by the clock rule
    else:
        assert r["att_during"] >= 0.95 * r["att_before"], r
        assert count(s, "spoofed") >= 0.99 * sent, s
        assert imu(s) <= 6.5 * 200 + 50, s  # the genuine samples only: 6.5 s at 200 Hz


def test_own_encoder_packs_what_pymavlink_packs():
    """encode.Outgoing (ATTITUDE_QUATERNION, NAMED_VALUE_FLOAT) == pymavlink's bytes, unsigned and signed, as the
    sequence number and signing timestamp move; pymavlink's parser takes them back."""
    from mav_ahrs.live.encode import attitude_quaternion, named_value_float

    class Sink:
        def __init__(self):
            self.out = []

        def write(self, b):
            self.out.append(bytes(b))

    rng = np.random.default_rng(5)
    for key in (None, KEY):
        ours, ref = mav(key, sysid=7, ts=123456789), mav(key, sysid=7, ts=123456789)
        ours.file, ref.file = Sink(), Sink()
        for i in range(300):
            q = rng.normal(size=4) * (i % 3 != 0)  # every third all zero: the truncation of a zero payload
            w = rng.normal(size=3)
            tb = int(rng.integers(0, 2 ** 32))
            attitude_quaternion(tb, q, w).send(ours)
            ref.send(ref.attitude_quaternion_encode(tb, *map(float, q), *map(float, w), [0.0] * 4))
            name, v = b"AHRS_GBX"[: 1 + i % 8], float(rng.normal()) * (i % 5 != 0)
            named_value_float(tb, name, v).send(ours)
            ref.send(ref.named_value_float_encode(tb, name, v))
        assert ours.file.out == ref.file.out
        assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == \
            (ref.seq, ref.total_packets_sent, ref.total_bytes_sent)
        parser = mav(key, sysid=9, ts=0)
        got = [parser.parse_char(bytearray(b)) for b in ours.file.out]
        assert all(m is not None for m in got)
        assert {m.get_type() for m in got} == {"ATTITUDE_QUATERNION", "NAMED_VALUE_FLOAT"}


def test_single_packet_datagrams_take_the_fast_path_the_scan_agrees_with():
    """WireReader._single (one whole packet per datagram, checked in Python) accepts a datagram exactly when the
    compiled scan finds one good packet spanning all of it, with the same header length and id (seeded fuzz)."""
    from mav_ahrs.live.wire import WireReader, scan_packets

    class Link:
        pass

    r = WireReader(Link())
    rng = np.random.default_rng(11)
    m1 = mav(None)
    from pymavlink.dialects.v10 import ardupilotmega as m10

    v1 = m10.MAVLink(None, srcSystem=1, srcComponent=1)
    good = [m1.highres_imu_encode(i, *([0.5] * 9), 1013.0, 0.0, 0.0, 25.0, 0x1FF, 0).pack(m1) for i in range(20)]
    good += [mav(KEY).heartbeat_encode(2, 3, 0, 0, 4, 3).pack(mav(KEY))]
    good += [v1.attitude_encode(5, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(v1)]
    taken = 0
    rows = np.zeros((64, 5), np.int64)
    for k in range(3000):
        d = bytearray(good[k % len(good)])
        how = k % 5
        if how == 1:
            d[int(rng.integers(0, len(d)))] ^= 1 << int(rng.integers(0, 8))
        elif how == 2:
            d = d[: int(rng.integers(1, len(d)))]
        elif how == 3:
            d = d + good[0]
        elif how == 4:
            d = bytearray(rng.integers(0, 256, int(rng.integers(1, 60)), dtype=np.uint8).tobytes()) + d
        d = bytes(d)
        one = r._single(d)
        arr = np.frombuffer(d, np.uint8)
        n, skipped, _, used = scan_packets(arr, arr.size, r.ids, r.extras, True, rows)
        whole = n == 1 and rows[0, 0] == 0 and rows[0, 1] == len(d) and skipped == 0
        assert (one is not None) == whole, (k, how, d.hex())
        if one is not None:
            taken += 1
            assert one == (int(rows[0, 2]), int(rows[0, 3]))
    assert taken > 600


def test_a_udp_link_asks_the_kernel_for_a_large_receive_buffer():
    """The service wakes once per attitude period; a busy computer stalls it longer.  The link's socket asks for
    4 MB (the kernel caps it at net.core.rmem_max and reports twice what it keeps), not Linux's 212 kB default,
    so a burst or a flood of other traffic does not make the kernel drop the autopilot's datagrams meanwhile."""
    import socket
    from pathlib import Path

    from mav_ahrs.live.links import RECEIVE_BUFFER_BYTES, open_link

    m = open_link(f"udpin:127.0.0.1:{free_port()}", "master", 191, None, True)
    try:
        got = m.port.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    finally:
        m.close()
    cap = int(Path("/proc/sys/net/core/rmem_max").read_text())
    assert got >= 2 * min(RECEIVE_BUFFER_BYTES, cap)
