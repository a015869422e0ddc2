"""The one session: its batch fast path (replay) gives exactly what the same events give pushed one at a time
(live), on logs with trim, AUTODEC, GNSS and a reboot."""
from __future__ import annotations

import copy

import numpy as np
import pytest

from conftest import ROOT, shared_log
from mav_ahrs.core import state as L
from mav_ahrs.io.mavlog import read_log
from mav_ahrs.params import load_params
from mav_ahrs.samples import GnssSample, ImuSample, ParamValue, Reboot
from mav_ahrs.session import Session, drive_events
from mav_ahrs.vehicle import ARDUPILOT_PARAMS


class Rows:
    """A session sink keeping what the live sinks read (the public estimate)."""

    def __init__(self):
        self.rows = []
        self.reboots = 0

    def on_estimate(self, e, status):
        self.rows.append((e.time_s, *e.q_nb, status, e.alpha_m_s2, *e.gyro_bias_rad_s, *e.p_diag))

    def on_reboot(self):
        self.reboots += 1


def both_paths(log, params):
    expect = ARDUPILOT_PARAMS if log.autopilot_params else ()
    fast = Session(params, expect=expect)
    b, seg = fast.run_log(log)
    sink = Rows()
    slow = Session(params, expect=expect, sinks=[sink])
    drive_events(slow, log.events())
    ok = (b.status >= 0) & (b.status != L.ST_HELD) & (b.status != L.ST_REINIT)  # what a live sink is given
    a = np.column_stack([b.t_s[ok], b.q_nb[ok], b.status[ok], b.alpha[ok], b.gyro_bias[ok], b.info[ok][:, L.I_PDIAG:L.I_PDIAG + 9]])
    return a, np.array(sink.rows), fast, slow, seg, sink


def reboot_log():
    """The committed high-dynamic log twice, the second copy on a restarted clock, with a trim change and a
    parameter in the middle of each part: a reboot, trim, GNSS and declination in one log."""
    a = read_log(ROOT / "sitl_logs" / "high_dynamic.bin")
    n = 4000
    t2 = a.t_s[:n] - a.t_s[0] + 0.5  # the clock restarts near 0
    lg = copy.copy(a)
    lg.t_s = np.concatenate([a.t_s[:n], t2])
    lg.gyr_rad_s = np.concatenate([a.gyr_rad_s[:n]] * 2)
    lg.acc_m_s2 = np.concatenate([a.acc_m_s2[:n]] * 2)
    lg.mag_gauss = np.concatenate([a.mag_gauss[:n]] * 2)
    lg.has_mag = np.concatenate([a.has_mag[:n]] * 2)
    g2 = a.gnss[:n].copy()
    g2[:, 0] = g2[:, 0] - a.t_s[0] + 0.5
    lg.gnss = np.concatenate([a.gnss[:n], g2])
    lg.has_gnss = np.concatenate([a.has_gnss[:n]] * 2)
    lg.has_gnss[n] = True  # a GNSS velocity arriving just before the sample that shows the reboot
    lg.gnss[n] = (a.t_s[n - 1], 1.0, 0.0, 0.0, np.nan)
    lg.controls = list(a.controls) + [(1500, ParamValue("AHRS_TRIM_X", 0.05)), (n + 700, ParamValue("AHRS_TRIM_Y",
                                                                                                    -0.03))]
    return lg


def spike_gap_log():
    """The committed high-dynamic log with a 30 rad/s gyro spike, a real rate step (held, then used) and a 1 s IMU
    gap: the spike test's held samples and the gap path, in both paths."""
    a = read_log(ROOT / "sitl_logs" / "high_dynamic.bin")
    lg = copy.copy(a)
    g = a.gyr_rad_s.copy()
    g[5000, 0] = 30.0  # out and back
    g[6000:6003, 2] += 12.0  # a step that lasts: held one sample, then used
    keep = np.ones(a.n_imu, dtype=bool)
    keep[7000:7100] = False
    for f in ("t_s", "acc_m_s2", "mag_gauss", "has_mag", "gnss", "has_gnss"):
        setattr(lg, f, getattr(a, f)[keep])
    lg.gyr_rad_s = g[keep]
    lg.controls = [(r - (100 if r >= 7100 else 0), c) for r, c in a.controls]
    return lg


def bad_stamps_log():
    """The committed high-dynamic log with what must not be a reboot: one sample stamped 50 s back (a spoofed
    packet), one 1000 s ahead, a run of 3 samples 30 s back (shorter than the confirmation), and a 3 s gap that is
    real; then a genuine reboot 500 rows from the end (the clock restarts near 0)."""
    a = read_log(ROOT / "sitl_logs" / "high_dynamic.bin")
    lg = copy.copy(a)
    t = a.t_s.copy()
    t[3000] -= 50.0
    t[4000] += 1000.0
    t[5000:5003] -= 30.0
    t[6000:] += 3.0  # a gap: the clock runs on, the link was silent
    n = t.size
    t[n - 500:] = t[n - 500:] - t[n - 500] + 0.5
    lg.t_s = t
    g = a.gnss.copy()
    g[6000:, 0] += 3.0
    g[n - 500:, 0] = g[n - 500:, 0] - a.t_s[n - 500] - 3.0 + 0.5 + 3.0
    lg.gnss = g
    return lg


def test_the_clock_rule():
    from mav_ahrs.clock import clock_verdicts

    t = np.arange(100) * 0.01 + 10.0
    for bad in (-50.0, 1000.0):  # one bad stamp either way: dropped, no reboot
        u = t.copy()
        u[40] += bad
        reboot, dropped = clock_verdicts(u)
        assert not reboot.any() and np.flatnonzero(dropped).tolist() == [40]
    u = t.copy()
    u[40] += 0.3  # a little ahead (30 sample intervals): used at once it would make 30 genuine samples "old"
    reboot, dropped = clock_verdicts(u)
    assert not reboot.any() and np.flatnonzero(dropped).tolist() == [40]
    u = t.copy()
    u[40:] += 0.3  # a real 0.3 s gap: confirmed, used
    reboot, dropped = clock_verdicts(u)
    assert not reboot.any() and not dropped.any()
    u = t.copy()
    u[40:44] -= 30.0  # four in a row: still one short of confirming
    reboot, dropped = clock_verdicts(u)
    assert not reboot.any() and np.flatnonzero(dropped).tolist() == [40, 41, 42, 43]
    u = t.copy()
    u[40:] -= 9.0  # a restart: confirmed at the fifth, the segment starts at the first
    reboot, dropped = clock_verdicts(u)
    assert np.flatnonzero(reboot).tolist() == [40] and not dropped.any()
    u = t.copy()
    u[40:] += 9.0  # a gap: used, no reboot
    reboot, dropped = clock_verdicts(u)
    assert not reboot.any() and not dropped.any()
    u = t.copy()
    u[97:] -= 9.0  # the stream ends inside a run: never confirmed
    reboot, dropped = clock_verdicts(u)
    assert not reboot.any() and np.flatnonzero(dropped).tolist() == [97, 98, 99]
    u = t.copy()
    u[20] = np.nan  # a NaN stamp is no jump (the estimator skips it), and within a run it travels with the run
    u[40:] -= 9.0
    u[42] = np.nan
    reboot, dropped = clock_verdicts(u)
    assert np.flatnonzero(reboot).tolist() == [40] and not dropped.any()


@pytest.mark.parametrize("name", ["high_dynamic.bin", "high_dynamic.tlog", "high_dynamic_dronecan.log", "reboot",
                                  "copter33", "spike_gap", "bad_stamps"])
def test_batch_equals_events_one_at_a_time(name):
    if name == "spike_gap":
        log, p = spike_gap_log(), load_params("default")
    elif name == "bad_stamps":
        log, p = bad_stamps_log(), load_params("default")
    elif name == "reboot":
        log, p = reboot_log(), load_params("xsens_mti").replace(**{"options.gnss_accel": True})
    elif name == "copter33":  # trim, COMPASS_AUTODEC (the fix 34 s in), GNSS, an IMU gap, a saturated sample
        log, p = read_log(shared_log("copter33_log171.bin"), imu_instance=(0, 1)), load_params("default")
    elif name.endswith(".log"):  # CAN: no autopilot to wait for
        from mav_ahrs.io.can import read_can_log

        log, p = read_can_log(ROOT / "sitl_logs" / name), load_params("default")
        assert not log.autopilot_params
    else:
        log, p = read_log(ROOT / "sitl_logs" / name), load_params("default")
    a, b, fast, slow, seg, sink = both_paths(log, p)
    assert a.shape == b.shape and a.shape[0] > 1000
    assert np.array_equal(a, b)
    assert fast.est.stats == slow.est.stats and fast.n == slow.n
    assert fast.declination_source == slow.declination_source and fast.est.trim_rad == slow.est.trim_rad
    if name == "reboot":
        assert fast.n.reboots == 1 and sink.reboots == 1 and seg[-1] == 1 and seg[3999] == 0
        assert fast.est.trim_rad == (0.05, -0.03)
    if name == "copter33":
        assert "WMM" in fast.declination_source and fast.est.trim_rad != (0.0, 0.0)
    if name == "bad_stamps":
        assert fast.n.reboots == 1 and seg[-1] == 1 and seg[-501] == 0  # the genuine one only
        assert fast.n.clock_dropped == 1 + 1 + 3 and fast.est.stats["skipped_time"] == 0
        assert fast.est.stats["imu_gaps"] == 1  # the 3 s gap
    if name == "spike_gap":
        st = fast.est.stats
        assert st["skipped_spike"] == 1 and st["imu_gaps"] == 1  # the step's onset and end were held, then used


def test_gate_holds_samples_until_the_vehicle_is_known():
    """Samples wait for COMPASS_DEC / AUTODEC / AHRS_TRIM; the first one fed already sees them.  Without answers
    the gate opens after its timeout on the source clock; a GNSS velocity with no IMU time yet is dropped."""
    p = load_params("xsens_mti")
    sink = Rows()
    s = Session(p, sinks=[sink], gate_timeout_s=3.0)
    s.push(GnssSample((1.0, 0.0, 0.0)))
    assert s.n.gnss_unstamped == 1
    mag = (0.25, 0.0, 0.43)
    for k in range(100):
        s.push(ImuSample(10.0 + 0.01 * k, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665), mag), 10.0 + 0.01 * k)
    assert not sink.rows and len(s.pending) == 100
    for name, v in (("COMPASS_DEC", 0.2), ("COMPASS_AUTODEC", 0.0), ("AHRS_TRIM_X", np.radians(5.0))):
        s.push(ParamValue(name, v))
    assert not sink.rows
    s.push(ParamValue("AHRS_TRIM_Y", 0.0))
    assert len(sink.rows) == 100 and s.est.declination_rad == 0.2
    roll = np.degrees(s.est.estimate().roll_rad)
    assert roll == pytest.approx(-5.0, abs=0.05)  # a level board, 5° of roll trim: the vehicle rolls -5°
    # no answers at all: the gate opens 3 s (source clock) after the first sample
    t = Session(p, sinks=[Rows()], gate_timeout_s=3.0)
    for k in range(400):
        t.push(ImuSample(10.0 + 0.01 * k, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665), mag), 10.0 + 0.01 * k)
    assert t.gate_open and not t.pending and len(t.sinks[0].rows) == 400
    # a source that knows it restarted says so: the same reboot policy
    t.push(Reboot("sensor power cycle"))
    assert t.n.reboots == 1 and t.segment == 1 and not t.est.aligned


def test_progress_chunks_give_the_same_rows(monkeypatch):
    """With a progress callback the batch runs in chunks; the kernel's state carries over: identical rows."""
    import mav_ahrs.session as S
    from mav_ahrs.pipeline import replay_log

    log, p = read_log(ROOT / "sitl_logs" / "high_dynamic.bin"), load_params("default")
    plain = replay_log(log, p)
    monkeypatch.setattr(S, "PROGRESS_ROWS", 997)
    seen = []
    chunked = replay_log(log, p, progress=seen.append)
    assert np.array_equal(plain.batch.q_nb, chunked.batch.q_nb)
    assert np.array_equal(plain.batch.info, chunked.batch.info, equal_nan=True)
    assert len(seen) > 10 and seen == sorted(seen) and seen[-1] == 1.0


def test_the_autopilots_compass_noise_sizes_the_heading_row():
    """compass_noise_from_autopilot: the EKF of AHRS_EKF_TYPE gives the magnetometer noise (gauss) the heading row
    uses, whenever it arrives (the gate does not wait for it); a value ArduPilot would not accept is ignored and
    counted; without the option the params' value stays."""
    p = load_params("default")
    assert p.options.compass_noise_from_autopilot
    lines = []
    s = Session(p, sinks=[Rows()], log=lines.append)
    for name, v in (("EK3_MAG_M_NSE", 0.03), ("EK2_MAG_M_NSE", 0.07)):
        s.push(ParamValue(name, v))
    assert s.est.compass_noise_gauss == pytest.approx(0.03)  # no AHRS_EKF_TYPE: EKF3's first
    s.push(ParamValue("AHRS_EKF_TYPE", 2.0))
    assert s.est.compass_noise_gauss == pytest.approx(0.07)
    assert any("0.07 gauss from EK2_MAG_M_NSE" in ln for ln in lines)
    s.push(ParamValue("EK2_MAG_M_NSE", 5.0))  # outside ArduPilot's 0.01-0.5
    assert s.est.compass_noise_gauss == pytest.approx(0.07) and s.vehicle.rejected == 1
    assert not s.gate_open  # still waiting for COMPASS_DEC and the trim
    off = Session(p.replace(**{"options.compass_noise_from_autopilot": False}), sinks=[Rows()])
    off.push(ParamValue("EKF_MAG_NOISE", 0.05))
    assert off.est.compass_noise_gauss == 0.0
