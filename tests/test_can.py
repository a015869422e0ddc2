"""CAN input: DroneCAN (dronecan's own encoder) and plain frames, live on python-can's virtual bus and from candump
logs, with broken transfers mixed in; accuracy as on the MAVLink path for the same simulated motion."""
from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from conftest import ROOT, run_cli
from test_live import Listener, free_port, rms_vs_truth

FAULTS = dict(bad_crc_every=23, missing_frame_every=29, toggle_every=31, stale_every=37, unknown_every=41,
              other_node_every=43, interleave_every=47)


def sim(scenario="high-dynamic", duration=60, seed=12):
    from mav_ahrs.params import load_params
    from mav_ahrs.sim.sensors import simulate_sensors
    from mav_ahrs.sim.trajectory import make_trajectory

    p = load_params("xsens_mti")
    return simulate_sensors(make_trajectory(scenario, duration, seed=seed), p.simulation, seed=seed)


@pytest.fixture(scope="module")
def mavlink_reference(tmp_path_factory):
    """RMS of the MAVLink (.bin) path on the same motion: the accuracy the CAN paths must reach."""
    d = tmp_path_factory.mktemp("ref")
    cp = run_cli("simulate", "--scenario", "high-dynamic", "--duration", 60, "--seed", 12, "--out", d / "r.bin")
    assert cp.returncode == 0, cp.stderr
    cp = run_cli("replay", d / "r.bin", "--params", "xsens_mti", "--json", d / "r.json")
    assert cp.returncode == 0, cp.stderr
    r = json.load(open(d / "r.json"))["vs_truth"]["rms_deg"]
    return np.array([r["roll"], r["pitch"], r["yaw"]])


def close_to(rms, ref):
    return (rms <= np.maximum(ref * 1.15, ref + 0.05)).all()


def test_fast_encoder_equals_dronecans():
    """The simulator's RawIMU and MagneticFieldStrength2 frames (``sim/canlog.py``: numpy and ``struct``) are
    dronecan's own encoder's, byte for byte, with every fault of the stream, integrated or not; and its float16
    recipe (saturated, libuavcan's rounding) gives dronecan's bits on values it meets at the edges."""
    import dronecan

    from mav_ahrs.sim.canlog import CanFaults, dronecan_messages, f16_bits

    s = sim(duration=4)
    for integrate in (True, False):
        a = [(m.arbitration_id, bytes(m.data), m.timestamp)
             for m in dronecan_messages(s, faults=CanFaults(**FAULTS), integrate=integrate)]
        b = [(m.arbitration_id, bytes(m.data), m.timestamp)
             for m in dronecan_messages(s, faults=CanFaults(**FAULTS), integrate=integrate, dsdl=True)]
        assert len(a) > 2000 and a == b
    rng = np.random.default_rng(3)
    edge = np.concatenate([[0.0, -0.0, 1e-8, -1e-8, 6e-5, 6.1e-5, 65504.0, 65519.0, 65520.0, 1e6, -1e6, np.inf,
                            -np.inf, np.nan, 2049.0, 2051.0, 0.1, 1 / 3], rng.normal(0, 30, 2000),
                           10.0 ** rng.uniform(-9, 6, 2000) * rng.choice([-1, 1], 2000)])
    ref = [dronecan.transport.f16_from_f32(dronecan.transport.cast(float(v), _F16_TYPE)) for v in edge]
    assert f16_bits(edge).tolist() == ref


class _F16Type:  # what dronecan's ``cast`` reads of a saturated float16 field
    from dronecan.dsdl import PrimitiveType as _P

    cast_mode = _P.CAST_MODE_SATURATED
    kind = _P.KIND_FLOAT
    value_range = (-65504.0, 65504.0)


_F16_TYPE = _F16Type()


def test_fast_decoder_equals_dronecans():
    """RawIMU and the magnetometer decoded with ``struct`` and ``binascii.crc_hqx`` (``io/can.py::_fast_payload``)
    against dronecan's own transport and DSDL, frame for frame: the seeded faulty stream, then the same frames
    damaged at random (bits flipped anywhere — tail bytes, CRC, payload —, frames cut short, lost or repeated,
    float16 NaN and infinity) — the same events, to the last bit, and the same drops by reason."""
    import random

    import can

    from mav_ahrs.io.can import DroneCanDecoder
    from mav_ahrs.sim.canlog import CanFaults, dronecan_messages

    s = sim(duration=6)
    frames = list(dronecan_messages(s, faults=CanFaults(**FAULTS)))
    rng = random.Random(7)
    damaged = []
    for m in frames:
        d = bytearray(m.data)
        r = rng.random()
        if r < 0.03:
            d[rng.randrange(len(d))] ^= 1 << rng.randrange(8)
        elif r < 0.04:
            d = d[:rng.randrange(1, len(d) + 1)]
        elif r < 0.05:
            continue
        elif r < 0.06:
            damaged.append(m)
        elif r < 0.07 and len(d) > 3:
            d[rng.randrange(len(d) - 2)] = 0x7C  # a float16 high byte of NaN / infinity
        damaged.append(can.Message(arbitration_id=m.arbitration_id, data=bytes(d), is_extended_id=True,
                                   timestamp=m.timestamp))
    for stream, least in ((frames, 550), (damaged, 300)):
        fast, ref = DroneCanDecoder(), DroneCanDecoder(fast=False)
        a = [fast.events(m) for m in stream]
        b = [ref.events(m) for m in stream]
        assert repr(a) == repr(b)  # repr: NaN equal to NaN, every float to the last bit
        assert fast.stats == ref.stats, (fast.stats, ref.stats)
        assert fast.stats.imu > least
    assert fast.stats.dropped_total > ref.stats.imu // 20  # the damage was seen


@pytest.mark.parametrize("wake", [7, 61, 500])
def test_can_blocks_give_what_samples_give(tmp_path, wake, monkeypatch):
    """The CAN source's path (``session.ImuRun``: a wake-up's IMU samples as one block through the compiled loop, any
    other event flushing the run before it) against ``push`` of each event: the seeded faulty DroneCAN stream with
    GNSS fixes, the wake-ups every ``wake`` frames — the estimates a telemetry-like sink gets, the CSV's bytes, the
    counters and the estimator's statistics are the same."""
    from mav_ahrs.io.can import DroneCanDecoder
    from mav_ahrs.io.sinks import CsvSink
    from mav_ahrs.params import load_params
    from mav_ahrs.samples import ImuSample
    from mav_ahrs.session import ImuRun, Session
    from mav_ahrs.sim.canlog import CanFaults, dronecan_messages
    from test_fastlane import Every

    frames = list(dronecan_messages(sim(duration=20), faults=CanFaults(**FAULTS)))
    p = load_params("default")
    out = {}
    in_blocks = [0]  # rows run through the compiled block loop (not push's per-sample way)
    feed_block = Session._feed_block

    def counted(self, t, gyr, acc, mag, has_mag, lo, hi):
        in_blocks[0] += max(hi - lo, 0)
        return feed_block(self, t, gyr, acc, mag, has_mag, lo, hi)

    monkeypatch.setattr(Session, "_feed_block", counted)
    for mode in ("sample", "block"):
        dec, run = DroneCanDecoder(), ImuRun(64)
        tel, csv = Every(), CsvSink(tmp_path / f"{mode}.csv")
        ses = Session(p, sinks=[tel, csv])
        for k, m in enumerate(frames):
            for ev in dec.events(m):
                if mode == "sample":
                    ses.push(ev, ev.t_s if isinstance(ev, ImuSample) else None)
                elif isinstance(ev, ImuSample):
                    run.add(ses, ev)
                else:
                    run.flush(ses)
                    ses.push(ev)
            if mode == "block" and k % wake == wake - 1:
                run.flush(ses)
        run.flush(ses)
        ses.finish()
        csv.close()
        out[mode] = (tel.rows, vars(ses.n), ses.est.stats)
    assert len(out["sample"][0]) > 300 and out["sample"][1]["imu"] > 1900
    assert in_blocks[0] > 1500  # the block path was taken (no sample went through it in the per-sample run)
    assert repr(out["block"]) == repr(out["sample"])
    a, b = (tmp_path / "sample.csv").read_bytes(), (tmp_path / "block.csv").read_bytes()
    assert a == b and a.count(b"\n") > 1900


def test_decoder_drops_and_counts_every_broken_transfer():
    from mav_ahrs.io.can import DroneCanDecoder
    from mav_ahrs.sim.canlog import CanFaults, dronecan_messages

    s = sim(duration=10)
    clean = DroneCanDecoder()
    good = [x for m in dronecan_messages(s) if (x := clean.feed(m)) is not None]
    dec = DroneCanDecoder()
    got = [x for m in dronecan_messages(s, faults=CanFaults(**FAULTS)) if (x := dec.feed(m)) is not None]
    st = dec.stats
    assert len(got) == len(good) == s.t_imu_s.size  # every good transfer still decodes
    for a, b in zip(got, good):
        assert a == b
    for reason in ("bad CRC", "toggle error", "stale transfer id", "unknown id", "other node"):
        assert st.dropped.get(reason, 0) > 0, (reason, st.dropped)
    assert st.dropped["bad CRC"] == len([i for i in range(s.t_imu_s.size) if i % 23 == 3])
    # integrals (float32) are used when integration_interval > 0: closer to the truth than float16 'latest'
    assert np.abs(np.array(good[100].gyr_rad_s) - s.gyr_rad_s[100]).max() < 1e-6


def test_latest_rates_used_without_integration_interval():
    from mav_ahrs.io.can import DroneCanDecoder
    from mav_ahrs.sim.canlog import dronecan_messages

    s = sim(duration=3)
    dec = DroneCanDecoder()
    got = [x for m in dronecan_messages(s, integrate=False) if (x := dec.feed(m)) is not None]
    err = np.abs(np.array([g.gyr_rad_s for g in got]) - s.gyr_rad_s).max()
    assert 0 < err < 2e-3  # float16 precision


def test_candump_replay_with_broken_transfers(tmp_path, mavlink_reference):
    from mav_ahrs.sim.canlog import CanFaults, write_can_log

    s = sim()
    log = tmp_path / "imu.log"
    write_can_log(s, log, faults=CanFaults(**FAULTS))
    assert (tmp_path / "imu.truth.csv").exists()
    import can

    assert sum(1 for _ in can.LogReader(str(log))) > 48_000  # python-can's own reader accepts the file
    cp = run_cli("replay", log, "--params", "xsens_mti", "--csv", tmp_path / "o.csv", "--json", tmp_path / "o.json")
    assert cp.returncode == 0, cp.stderr
    assert "dropped:" in cp.stdout and "bad CRC" in cp.stdout
    j = json.load(open(tmp_path / "o.json"))
    r = j["vs_truth"]["rms_deg"]
    rms = np.array([r["roll"], r["pitch"], r["yaw"]])
    assert close_to(rms, mavlink_reference), (rms, mavlink_reference)
    rows = (tmp_path / "o.csv").read_text().splitlines()
    assert rows[0].startswith("time_s,qw,qx,qy,qz,roll_deg,pitch_deg,yaw_deg,mode,alpha")
    assert rows[1].startswith("6.000000,")  # the RawIMU timestamp, in s: the first aligned sample (5 s + 1 s window)
    assert len(rows) == 1 + s.t_imu_s.size - int(round(1.0 / np.median(np.diff(s.t_imu_s))))


@pytest.mark.parametrize("suffix", [".asc", ".blf"])
def test_other_log_formats(tmp_path, suffix):
    from mav_ahrs.sim.canlog import write_can_log

    s = sim(duration=8)
    write_can_log(s, tmp_path / f"imu{suffix}")
    cp = run_cli("replay", tmp_path / f"imu{suffix}", "--params", "xsens_mti")
    assert cp.returncode == 0, cp.stderr
    assert f"{s.t_imu_s.size} IMU samples" in cp.stdout


@pytest.mark.parametrize("suffix", [".log", ".asc"])
def test_a_bad_line_per_thousand_loses_only_those_lines(tmp_path, suffix):
    """python-can's readers end at the first line they cannot parse; one garbled line in a thousand (a '?' in a
    data byte, a truncated line, bytes that are not UTF-8) must cost those lines, not the rest of the log."""
    from mav_ahrs.io.can import read_can_log
    from mav_ahrs.sim.canlog import write_can_log

    s = sim(duration=14)
    clean = tmp_path / f"clean{suffix}"
    write_can_log(s, clean)
    lines = clean.read_bytes().split(b"\n")
    first = next(i for i, ln in enumerate(lines) if b"#" in ln or b" Rx " in ln)  # the first frame line
    broken = 0
    for i in range(first + 500, len(lines) - 1, 1000):
        kind = broken % 3
        if suffix == ".log":
            lines[i] = (lines[i].replace(b"#", b"#?", 1) if kind == 0 else lines[i][: len(lines[i]) // 3] if kind == 1
                        else lines[i][:8] + b"\xff\xfe" + lines[i][8:])
        else:  # ASC: a data byte that is not hex, a missing field, undecodable bytes
            lines[i] = (lines[i][:-6] + b" zz zz" if kind == 0 else lines[i][:12] + b" 1 " if kind == 1
                        else lines[i][:4] + b"\xff\xfe" + lines[i][4:])
        broken += 1
    bad = tmp_path / f"bad{suffix}"
    bad.write_bytes(b"\n".join(lines))
    assert broken >= 10
    ref = read_can_log(clean, truth_csv=tmp_path / "none.csv")
    got = read_can_log(bad, truth_csv=tmp_path / "none.csv")
    assert got.t_s.size >= 0.99 * ref.t_s.size, (got.t_s.size, ref.t_s.size)
    assert any("unreadable log line" in n for n in got.notes), got.notes


def test_plain_profile_candump_replay(tmp_path, mavlink_reference):
    from mav_ahrs.sim.canlog import CanFaults, write_can_log

    s = sim()
    write_can_log(s, tmp_path / "p.log", fmt="plain", faults=CanFaults(unknown_every=41))
    cp = run_cli("replay", tmp_path / "p.log", "--params", "xsens_mti", "--can-profile",
                 ROOT / "params" / "can_plain_example.yaml", "--json", tmp_path / "o.json")
    assert cp.returncode == 0, cp.stderr
    j = json.load(open(tmp_path / "o.json"))
    r = j["vs_truth"]["rms_deg"]
    assert close_to(np.array([r["roll"], r["pitch"], r["yaw"]]), mavlink_reference)
    assert "unknown id" in " ".join(j["notes"])


def test_committed_can_log_and_truth():
    cp = run_cli("replay", ROOT / "sitl_logs" / "high_dynamic_dronecan.log", "--params", "xsens_mti")
    assert cp.returncode == 0, cp.stderr
    assert "vs truth (truth CSV high_dynamic_dronecan.truth.csv)" in cp.stdout


def test_fix2_gives_the_gnss_velocity_and_the_first_fix():
    """A GNSS node's Fix2 (another node than the IMU's) decodes to the simulated GNSS velocity, one GpsFix at the
    first 3-D fix; a fix that is not 3-D, or a velocity that is not finite or not physics, is dropped and counted."""
    import dronecan

    from mav_ahrs.io.can import DroneCanDecoder
    from mav_ahrs.samples import GnssSample, GpsFix, ImuSample
    from mav_ahrs.sim.canlog import GNSS_NODE, _message, dronecan_messages

    s = sim(duration=10)
    dec = DroneCanDecoder()
    ev = [e for m in dronecan_messages(s) for e in dec.events(m)]
    g = [e for e in ev if isinstance(e, GnssSample)]
    fixes = [e for e in ev if isinstance(e, GpsFix)]
    assert len(g) == s.t_gnss_s.size == dec.stats.gnss
    assert len(fixes) == 1 and abs(fixes[0].lat_deg + 35.3633) < 0.01 and abs(fixes[0].lon_deg - 149.165) < 0.01
    np.testing.assert_allclose(np.array([x.vel_ned_m_s for x in g]), s.vel_gnss_n_m_s, atol=1e-4)  # float32
    assert sum(isinstance(e, ImuSample) for e in ev) == s.t_imu_s.size
    assert dec.node_id != GNSS_NODE

    import can

    def fix2(status, vel, tid):
        f = dronecan.uavcan.equipment.gnss.Fix2()
        f.status, f.ned_velocity = status, vel
        fr = dronecan.transport.Transfer(transfer_id=tid, source_node_id=GNSS_NODE, payload=f).to_frames()
        return [_message(can, x.message_id, x.bytes, 5.0 + 0.1 * tid) for x in fr]

    bad = DroneCanDecoder()
    out = [e for k, (st, v) in enumerate([(2, [1.0, 0, 0]), (3, [float("nan"), 0, 0]), (3, [900.0, 0, 0])])
           for m in fix2(st, v, k) for e in bad.events(m)]
    assert out == []
    assert bad.stats.dropped == {"GNSS without a 3-D fix": 1, "bad GNSS velocity": 2}


def test_committed_can_log_is_gnss_aided_through_a_sustained_acceleration():
    """The committed DroneCAN log's 5 s straight acceleration: with its Fix2 frames the default's δf rows are
    GNSS-aided and hold the tilt (the accelerometer alone cannot tell that acceleration from tilt); the declination
    comes from the WMM at the first fix.  Behaviour, not a tuned figure: against the same log without its GNSS."""
    import dataclasses
    import math

    from mav_ahrs.io.can import read_can_log
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay_log

    log = read_can_log(ROOT / "sitl_logs" / "high_dynamic_dronecan.log")
    p = load_params("default")
    r = replay_log(log, p)
    r0 = replay_log(dataclasses.replace(log, gnss=None, has_gnss=None, controls=[]), p)
    assert log.n_gnss > 50 and r.batch.stats["gnss_updates"] > 50
    assert r.declination_source.startswith("WMM") and abs(math.degrees(r.declination_rad) - 12.8) < 0.5
    assert r0.declination_source.startswith("params")
    tilt, tilt0 = r.vs_truth.rms_deg[:2].max(), r0.vs_truth.rms_deg[:2].max()
    assert tilt < tilt0 / 3, (tilt, tilt0)


def test_bad_can_inputs(tmp_path):
    cp = run_cli("replay", tmp_path / "none.log")
    assert cp.returncode == 2 and "not found" in cp.stderr and len(cp.stderr.strip().splitlines()) == 1
    (tmp_path / "junk.log").write_text("this is not a candump file\n" * 50)
    cp = run_cli("replay", tmp_path / "junk.log")
    assert cp.returncode == 2 and "no IMU samples" in cp.stderr and "Traceback" not in cp.stderr
    bad = tmp_path / "bad.yaml"
    bad.write_text("frames:\n  - id: 0x100\n    fields:\n      - {name: a, offset: 0, type: int24}\n")
    (tmp_path / "x.log").write_text("(1.0) can0 100#0011\n")
    cp = run_cli("replay", tmp_path / "x.log", "--can-profile", bad)
    assert cp.returncode == 2 and "type must be one of" in cp.stderr and "bad.yaml" in cp.stderr
    cp = run_cli("run", "--can", "socketcan:nonexistent0", "--duration", 1)
    assert cp.returncode == 2 and "cannot open CAN bus socketcan:nonexistent0" in cp.stderr
    assert len(cp.stderr.strip().splitlines()) == 1


# ------------------------------------------------------------------------------------------------ live, virtual bus

def run_live_can(tmp_path, channel, messages, profile="dronecan", duration_s=90.0, pace_s=0.0005, extra=None,
                 drain_s=0.5):
    """The service in this process on python-can's virtual bus; a sender thread writes every frame, then, once the
    service has had ``drain_s`` to read the queue, stops it (as SIGINT would). ``duration_s`` is only a cap, so what
    the service sees does not depend on how loaded the machine is. A pymavlink listener on UDP collects the
    telemetry."""
    import can

    from mav_ahrs.live.config import RunConfig
    from mav_ahrs.live.service import LiveService
    from mav_ahrs.params import load_params

    port = free_port()
    lis = Listener(port, duration_s + 2)
    lis.start()
    cfg = RunConfig(can=f"virtual:{channel}", can_profile=profile, out=[f"udpout:127.0.0.1:{port}"],
                    duration_s=duration_s, status_interval_s=0, params="xsens_mti", csv=str(tmp_path / "live.csv"))
    lines = []
    svc = LiveService(cfg, load_params("xsens_mti"), log=lines.append)
    svc.open()
    sender_bus = can.Bus(interface="virtual", channel=channel)
    stop = threading.Event()

    def send():
        last_ts = None
        for m in messages:
            if stop.is_set():
                break
            if pace_s and last_ts is not None and m.timestamp != last_ts:
                time.sleep(pace_s)  # one IMU epoch
            last_ts = m.timestamp
            sender_bus.send(m)
            if extra is not None:
                extra(m, sender_bus, svc)
        time.sleep(drain_s)
        svc.stop_flag["sig"] = "sender done"

    th = threading.Thread(target=send, daemon=True)
    th.start()
    try:
        svc.run()
    finally:
        stop.set()
        th.join(timeout=10)
        sender_bus.shutdown()
    time.sleep(0.3)  # the last datagrams on loopback
    lis.done.set()
    lis.join(timeout=5)
    return svc, lis, lines


def test_live_dronecan_virtual_bus(tmp_path, mavlink_reference):
    from mav_ahrs.sim.canlog import CanFaults, dronecan_messages

    s = sim()
    errors = {"n": 0}

    def inject(m, bus, svc):
        import can

        # an error frame, and once a failing receive (bus-off) that the service must survive (while still)
        rel = m.timestamp - 1_700_000_000.0
        if rel in (7.0,) and errors["n"] == 1:
            errors["n"] = 2
            bus.send(can.Message(is_error_frame=True, arbitration_id=0x20000080, data=b"\x00" * 8))
        if m.arbitration_id & 0x7F == 10 and rel in (5.0,):
            if errors["n"] == 0:
                errors["n"] = 1
                # the bus fails once the service has read what was sent, and nothing is sent until it is open
                # again: the frames a reopen loses were a matter of timing (9-63 IMU samples; with 63 the pitch
                # missed the reference's bound by 0.007° in a loaded fresh-clone run)
                deadline = time.monotonic() + 10.0
                while not svc.bus.queue.empty() and time.monotonic() < deadline:
                    time.sleep(0.001)
                real = svc.bus.recv

                def failing(timeout=None):
                    svc.bus.recv = real
                    raise can.CanOperationError("bus-off")

                svc.bus.recv = failing
                while svc.decoder.stats.reopened == 0 and time.monotonic() < deadline:
                    time.sleep(0.001)

    svc, lis, lines = run_live_can(tmp_path, "dc1", dronecan_messages(s, faults=CanFaults(**FAULTS)),
                                   extra=inject)
    att = lis.of("ATTITUDE_QUATERNION")
    assert len(att) > 2800, len(att)  # 60 s at 50 Hz, all of it now
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == 191 for m in att)
    rms = rms_vs_truth(att, s)
    assert close_to(rms, mavlink_reference), (rms, mavlink_reference)
    st = svc.decoder.stats
    assert st.dropped.get("bad CRC", 0) > 0 and st.dropped.get("other node", 0) > 0
    assert st.bus_errors == 1 and st.reopened == 1 and st.error_frames >= 1
    assert any("reopening" in line for line in lines) and any("reopened" in line for line in lines)
    names = {m.name for m in lis.of("NAMED_VALUE_FLOAT")}
    assert {"AHRS_MODE", "AHRS_ALPHA", "AHRS_HSTD"} <= names
    assert lis.of("HEARTBEAT")


def test_live_plain_profile_virtual_bus(tmp_path, mavlink_reference):
    from mav_ahrs.sim.canlog import CanFaults, plain_messages

    s = sim()
    svc, lis, lines = run_live_can(tmp_path, "pl1", plain_messages(s, CanFaults(unknown_every=41)),
                                   profile=str(ROOT / "params" / "can_plain_example.yaml"))
    att = lis.of("ATTITUDE_QUATERNION")
    assert len(att) > 2800
    assert close_to(rms_vs_truth(att, s), mavlink_reference)
    assert svc.decoder.stats.dropped.get("unknown id", 0) > 0


def test_can_sensor_clock_restart_realigns():
    """A CAN IMU whose timestamp restarts (power cycle) is treated as a reboot: new alignment, no stream requests
    (there is no autopilot to ask), and the estimator takes the new samples instead of skipping them as old."""
    from mav_ahrs.live.config import RunConfig
    from mav_ahrs.live.service import LiveService
    from mav_ahrs.params import load_params
    from mav_ahrs.samples import ImuSample

    svc = LiveService(RunConfig(can="virtual:restart1", params="xsens_mti"), load_params("xsens_mti"),
                      log=lambda line: None)
    svc.open()
    try:
        mag = (0.25, 0.0, 0.43)
        for k in range(300):
            svc.session.push(ImuSample(20.0 + k * 0.01, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81), mag), 0.0)
        assert svc.est.aligned
        for k in range(50):
            svc.session.push(ImuSample(1.0 + k * 0.01, (0.0, 0.0, 0.0), (0.0, 0.0, -9.81), mag), 0.0)
        assert svc.session.n.reboots == 1 and svc.proto.requests == 0
        assert svc.est.stats["skipped_time"] == 0 and svc.est.stats["imu"] == 350
    finally:
        svc.close()


def test_live_can_across_processes_with_sim_can():
    """`mav-ahrs sim-can` (a simulated DroneCAN IMU node) on python-can's udp_multicast bus, read by `mav-ahrs run
    --can` in another process: the CAN path end to end on one machine."""
    import random
    import subprocess
    import sys
    import time

    from conftest import ROOT

    group = f"239.74.{random.randint(1, 254)}.{random.randint(1, 254)}"
    import signal

    svc = subprocess.Popen([sys.executable, "-m", "mav_ahrs.cli", "run", "--can", f"udp_multicast:{group}",
                            "--duration", "60", "--params", "xsens_mti", "--status-interval", "0",
                            "--set", "environment.declination_deg=0"], cwd=ROOT,  # the WMM's at the fix instead
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(2.0)  # the bus is joined at open
        cp = subprocess.run([sys.executable, "-m", "mav_ahrs.cli", "sim-can", "--bus", f"udp_multicast:{group}",
                             "--scenario", "low-dynamic", "--duration", "20", "--speed", "5"], cwd=ROOT,
                            capture_output=True, text=True, timeout=60)
        assert cp.returncode == 0, cp.stderr
        time.sleep(0.5)  # the last frames in flight; then stopped (a fixed duration ends early on a busy machine)
        svc.send_signal(signal.SIGINT)
        out, err = svc.communicate(timeout=60)
    finally:
        if svc.poll() is None:
            svc.kill()
    assert svc.returncode == 0, err
    summary = out.strip().splitlines()[-1]
    n = int(summary.split(" IMU samples")[0].split()[-1])
    att = int(summary.split(" ATTITUDE_QUATERNION")[0].split()[-1])
    assert n > 1500 and att > 300 and "CAN dronecan" in summary, summary
    gnss = int(summary.split(" GNSS velocities")[0].split()[-1])  # sim-can's GNSS node (Fix2 at 5 Hz)
    assert gnss > 50, summary
    assert "declination 12." in out and "from WMM at the first GPS fix" in out, out[-2000:]
