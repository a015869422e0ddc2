"""One set of rules for live and replay: a property test.

Seeded random MAVLink streams of a simulated flight, with faults mixed in (link silences, a reboot, bad fields,
late or missing parameters, GNSS before the first IMU sample, out-of-order samples, a bad time stamp), each packed
with pymavlink.  The live path: every packet decoded and pushed into a session as the live source does
(``Session.push_mavlink`` on the sample clock).  The replay path: the same packets written as a telemetry log (the
service's ``--record`` format), read back by the log reader and run through the batch fast path.  The estimates a
live sink is given must be the replay's rows, bit for bit."""
from __future__ import annotations

import struct
import time

import numpy as np
import pytest

from mav_ahrs.core import state as L
from mav_ahrs.io.mavlog import read_log
from mav_ahrs.io.mavmsg import field_problem
from mav_ahrs.params import load_params
from mav_ahrs.session import Session
from mav_ahrs.vehicle import ARDUPILOT_PARAMS
from test_session import Rows  # the sink that keeps what a live sink is given


def stream(seed: int):
    """(packets, what was done): a seeded 24 s flight at 100 Hz with faults."""
    from pymavlink.dialects.v20 import ardupilotmega as m2

    from mav_ahrs.sim.sensors import simulate_sensors
    from mav_ahrs.sim.trajectory import make_trajectory

    rng = np.random.default_rng(seed)
    p = load_params("default")
    sim = simulate_sensors(make_trajectory(("low-dynamic", "high-dynamic")[seed % 2], 24, seed=seed), p.simulation,
                           seed=seed)
    mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
    n = sim.t_imu_s.size
    boot = np.full(n, 5.0) + sim.t_imu_s  # boot time of each sample
    faults = []
    keep = np.ones(n, dtype=bool)
    if rng.random() < 0.7:  # a link silence of 0.5-4 s
        a = int(rng.integers(300, n - 800))
        keep[a:a + int(rng.integers(50, 400))] = False
        faults.append("silence")
    reboot_at = None
    if rng.random() < 0.5:  # a reboot: the clock starts again near 0.5 s
        reboot_at = int(rng.integers(n // 2, n - 400))
        boot[reboot_at:] = boot[reboot_at:] - boot[reboot_at] + 0.5
        faults.append("reboot")
    bad_stamp = None
    if rng.random() < 0.6:  # one sample stamped far away (a damaged or spoofed one)
        bad_stamp = int(rng.integers(200, n - 200))
        boot[bad_stamp] = max(0.001, boot[bad_stamp] + float(rng.choice([-40.0, 0.4, 300.0])))
        faults.append("bad stamp")
    order = np.arange(n)
    for _ in range(int(rng.integers(0, 4))):  # out-of-order pairs
        k = int(rng.integers(100, n - 2))
        order[k], order[k + 1] = order[k + 1], order[k]
        faults.append("out of order")
    param_at = {"early": 5, "late": 700, "missing": None}[str(rng.choice(["early", "late", "missing"]))]
    faults.append(f"params {param_at}")
    gps_every = 20
    out = []

    def gps(i):
        v = sim.vel_n_m_s[i] if hasattr(sim, "vel_n_m_s") else np.zeros(3)
        spd = float(np.hypot(v[0], v[1]))
        cog = (np.degrees(np.arctan2(v[1], v[0])) + 360.0) % 360.0
        return mav.gps_raw_int_encode(int(boot[i] * 1e6), 3, -353632621, 1491652374, 584000, 100, 100,
                                      int(round(spd * 100)), int(round(cog * 100)), 12, vel_acc=200)

    out += [mav.heartbeat_encode(2, 3, 0x81, 0, 4, 3), gps(0), gps(0)]  # GNSS before any IMU sample
    for j, i in enumerate(order):
        if j % 100 == 0:
            out.append(mav.heartbeat_encode(2, 3, 0x81, 0, 4, 3))
        if param_at is not None and j == param_at:
            for name, v in (("COMPASS_DEC", np.radians(12.8)), ("COMPASS_AUTODEC", 0.0), ("AHRS_TRIM_X", 0.01),
                            ("AHRS_TRIM_Y", -0.01)):
                out.append(mav.param_value_encode(name.encode(), float(v), 9, 4, 0))
        if j % 333 == 17:  # bad fields: ignored on both paths
            out.append(mav.param_value_encode(b"COMPASS_DEC", float("inf"), 9, 4, 0))
            out.append(mav.attitude_encode(int(boot[i] * 1e3), float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0))
        if not keep[i]:
            continue
        if j % gps_every == 0 and j > 0:
            out.append(gps(i))
        g, a = sim.gyr_rad_s[i], sim.acc_m_s2[i]
        mg = sim.mag_gauss[min(i, sim.mag_gauss.shape[0] - 1)]
        nan = rng.random() < 0.002
        out.append(mav.highres_imu_encode(int(round(boot[i] * 1e6)), float("nan") if nan else float(a[0]),
                                          float(a[1]), float(a[2]), *map(float, g), *map(float, mg), 1013.0, 0.0,
                                          0.0, 25.0, 0x1FF, 0))
        if j % 10 == 0:
            out.append(mav.attitude_encode(int(boot[i] * 1e3), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    return [m.pack(mav) for m in out], faults


SEEDS = range(10)


@pytest.mark.parametrize("seed", SEEDS)
def test_live_path_equals_the_replay_of_its_recording(tmp_path, seed):
    from pymavlink.dialects.v20 import ardupilotmega as m2

    packets, faults = stream(seed)
    tlog = tmp_path / "rec.tlog"
    now_us = int(time.time() * 1e6)  # the recorder stamps each message with the wall clock: the WMM's date live
    with open(tlog, "wb") as f:
        for k, b in enumerate(packets):
            f.write(struct.pack(">Q", now_us + k * 1000) + b)
    p = load_params("default")
    # live: the source's checks, then the session on the sample clock
    dec = m2.MAVLink(None)
    dec.robust_parsing = True
    sink = Rows()
    live = Session(p, expect=ARDUPILOT_PARAMS, sinks=[sink])
    for k, b in enumerate(packets):
        msg = dec.decode(bytearray(b))
        msg._timestamp = (now_us + k * 1000) * 1e-6  # received when recorded (the wire reader's rule)
        if field_problem(msg) is None:
            live.push_mavlink(msg)
    live.finish()
    # replay of the recording
    log = read_log(tlog)
    rep = Session(p, expect=ARDUPILOT_PARAMS)
    batch, seg = rep.run_log(log)
    ok = (batch.status >= 0) & (batch.status != L.ST_HELD) & (batch.status != L.ST_REINIT)
    a = np.column_stack([batch.t_s[ok], batch.q_nb[ok], batch.status[ok], batch.alpha[ok], batch.gyro_bias[ok],
                         batch.info[ok][:, L.I_PDIAG:L.I_PDIAG + 9]])
    b = np.array(sink.rows)
    assert a.shape == b.shape and a.shape[0] > 500, (faults, a.shape, b.shape)
    assert np.array_equal(a, b), faults
    assert live.n.reboots == rep.n.reboots == sink.reboots and live.n.clock_dropped == rep.n.clock_dropped, faults
    assert live.est.stats == rep.est.stats, faults
    assert live.declination_source == rep.declination_source and live.est.trim_rad == rep.est.trim_rad, faults
    if "reboot" in faults:
        assert rep.n.reboots == 1, faults


def test_the_seeds_cover_every_fault():
    seen = set()
    for seed in SEEDS:
        seen.update(f.split(" ")[0] if not f.startswith("params") else f for f in stream(seed)[1])
    assert {"silence", "reboot", "bad", "out", "params 5", "params 700", "params None"} <= seen, seen
