"""One session that every source drives: sources → events (``samples``) → Session → Estimator → sinks.

The live service (MAVLink or CAN) calls ``push`` with each event as it arrives and ``poll`` from its loop; replay
calls ``run_log`` on a log in memory, the batch fast path over the same rules.  The session alone owns:

* **the vehicle gate**: samples are held until the autopilot has answered COMPASS_DEC, COMPASS_AUTODEC and
  AHRS_TRIM_X/Y (and, with AUTODEC and COMPASS_DEC 0, until its first 3-D fix), or until ``gate_timeout_s`` has
  passed on the source's clock; then every held sample sees the same declination and trim.  A value that arrives
  later applies from then on.
* **the clock rule** (``clock``): IMU time jumping by more than ``clock.JUMP_S`` is acted on only once
  ``clock.CONFIRM_SAMPLES`` samples in a row hold the new time base: back, a reboot (the gate's held samples are fed,
  the estimator re-aligns, a new segment starts); ahead, a gap.  Otherwise the samples of the jump are bad time
  stamps: skipped and counted (``clock_dropped``).  (The autopilot's ATTITUDE time is not a second rule: ArduPilot
  and PX4 restart their IMU clock with it, and a replay has no ATTITUDE events to apply it to.)
* **one clock for every rule**: the gate's timeout, the clock rule and GNSS stamping run on the sample clock (the
  IMU time passed to ``push``), live as in replay; wall-clock time never enters the session.
* **GNSS stamping**: a GNSS velocity without an IMU-clock time gets the time of the latest IMU sample that arrived
  (the log readers' rule; none yet: dropped and counted).

Sinks read only the public ``Estimate`` (the vehicle's attitude, trim applied): ``sink.on_estimate(e, status)``
for every accepted IMU sample and ``sink.on_reboot()``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import clock
from .core import state as L
from .estimator import BatchResult, Estimator
from .io.mavmsg import INT16_GYRO_LIMIT_RAD_S, INT16_IMU_MESSAGES, IMU_MESSAGES, events_from_msg, imu_sample_from_msg
from .params import Params
from .samples import AutopilotAttitude, GnssSample, GpsFix, ImuSample, ParamValue, Reboot, SensorLog
from .vehicle import ARDUPILOT_PARAMS, VehicleSettings

GATE_TIMEOUT_S = 3.0  # how long the session waits for the autopilot's declination and trim
PROGRESS_ROWS = 200_000  # with a progress callback, rows per compiled batch between two reports


@dataclass
class SessionCounters:
    imu: int = 0  # IMU samples received
    rejected: int = 0  # IMU samples the estimator skipped (non-finite, saturated, time order)
    gnss_unstamped: int = 0  # GNSS velocities dropped: no IMU time to stamp them with yet
    reboots: int = 0
    clock_dropped: int = 0  # IMU samples with a time stamp off the clock that no run of samples confirmed (``clock``)


class Session:
    """The estimator between sources and sinks (see the module docstring)."""

    def __init__(self, params: Params, sinks=(), expect=ARDUPILOT_PARAMS, gate_timeout_s: float = GATE_TIMEOUT_S,
                 log=None, on_reboot=None, progress=None):
        self.params = params
        self.progress = progress  # run_log: called with the fraction of rows done
        self.est = Estimator(params)
        self.sinks = list(sinks)
        self.expect = tuple(expect)
        self.gate_timeout_s = float(gate_timeout_s)
        self.log = log or (lambda s: None)
        self.on_reboot = on_reboot
        self.vehicle = VehicleSettings(wmm_when_no_declination=params.environment.declination_deg == 0.0)
        self.n = SessionCounters()
        self.gate_open = not self.expect
        self.deadline: float | None = None
        self.pending: list = []  # samples held while the gate is shut
        self.latest_imu_t: float | None = None  # latest finite IMU time that arrived (GNSS stamps: the readers' rule)
        self._clk = clock.new_state()  # the clock rule (``clock``) on the IMU time stamps
        self._run: list = []  # events held while the clock rule decides on a run of IMU time stamps
        self.segment = 0
        self.ap_att: AutopilotAttitude | None = None
        self._block = None  # ``push_imu_block``'s output arrays (``_Block``)
        self._kinds = None  # ``_sink_kinds``' answer and the sinks it was for
        self._gyr_limited = False  # the gyro range limited to an int16 message's (push_mavlink)
        self.declination_source = "params environment.declination_deg"
        self.compass_noise_source = "params"  # where the heading row's σ came from (vehicle.py)

    # ------------------------------------------------------------------ the vehicle gate
    def start_clock(self, now: float) -> None:
        """Start the gate's timeout (live: when the autopilot is found; logs: at the first event)."""
        if self.deadline is None:
            self.deadline = now + self.gate_timeout_s

    def _gate_ready(self) -> bool:
        return self.vehicle.has_all(self.expect) and not self.vehicle.autodec_pending()

    def poll(self, now: float) -> None:
        """Open the gate once its timeout has passed on the source's clock."""
        if not self.gate_open and self.deadline is not None and now >= self.deadline:
            self._open(timed_out=True)

    def _open(self, timed_out: bool) -> None:
        self.gate_open = True
        if timed_out:
            missing = [n for n in self.expect if n not in self.vehicle.values]
            what = ", ".join(missing) if missing else "a GPS fix for COMPASS_AUTODEC"
            d = self.vehicle.declination()
            self.log(f"no {what} within {self.gate_timeout_s:g} s: declination "
                     f"{math.degrees(self.est.declination_rad):.2f}° from "
                     f"{d[1] if d else 'the params'}")
        pending, self.pending = self.pending, []
        for ev in pending:
            self._feed(ev)

    def _apply_vehicle(self, ev) -> None:
        changed = self.vehicle.apply(ev)
        if not changed:
            for note in self.vehicle.notes[:1]:  # a rejected value: say so (once per batch of notes)
                self.log(note)
            self.vehicle.notes.clear()
            return
        d = self.vehicle.declination()
        if d is not None and d[0] != self.est.declination_rad:
            self.est.set_declination(d[0])
            self.declination_source = d[1]
            self.log(f"declination {math.degrees(d[0]):.2f}° from {d[1]}")
        t = self.vehicle.trim()
        if t is not None and tuple(t) != self.est.trim_rad:
            self.est.set_trim(*t)
            self.log(f"vehicle trim roll {math.degrees(t[0]):.2f}°, pitch {math.degrees(t[1]):.2f}° from "
                     f"AHRS_TRIM_X/Y")
        n = self.vehicle.compass_noise()
        if n is not None and self.params.options.compass_noise_from_autopilot and n[0] != self.est.compass_noise_gauss:
            self.est.set_compass_noise(n[0])
            self.compass_noise_source = n[1]
            self.log(f"compass noise {n[0]:g} gauss from {n[1]}")
        for note in self.vehicle.notes:
            self.log(note)
        self.vehicle.notes.clear()

    # ------------------------------------------------------------------ events
    def push(self, ev, now: float | None = None) -> None:
        """One event from a source, in arrival order; ``now`` is the source's clock (for the gate timeout)."""
        if now is not None and math.isfinite(now):
            self.start_clock(now)
            self.poll(now)
        if isinstance(ev, ImuSample):
            self.n.imu += 1
            if math.isfinite(ev.t_s):
                self.latest_imu_t = ev.t_s
            before = self._clk[0]
            v = clock.clock_step(self._clk, ev.t_s, clock.JUMP_S, clock.CONFIRM_SAMPLES)
            self._verdict(ev, v, before)
            return
        if isinstance(ev, GnssSample):  # stamped at arrival: the latest IMU time seen (the readers' rule)
            t = ev.t_s if ev.t_s is not None else self.latest_imu_t
            if t is None:
                self.n.gnss_unstamped += 1
                return
            ev = GnssSample(ev.vel_ned_m_s, t, ev.speed_acc_m_s)
        if self._run:  # a run of IMU samples is held: what arrives meanwhile keeps its place after them
            self._run.append(ev)
        else:
            self._dispatch(ev)

    def _verdict(self, ev: ImuSample, v: int, before: float) -> None:
        """What the clock rule's verdict ``v`` on sample ``ev`` means (``before``: the accepted clock before it)."""
        if v == clock.ACCEPT:
            self._imu(ev)
        elif v == clock.HOLD:
            self._run.append(ev)
        elif v in (clock.CONFIRM_REBOOT, clock.CONFIRM_GAP):
            run, self._run = self._run + [ev], []
            if v == clock.CONFIRM_REBOOT:
                first = next(e.t_s for e in run if isinstance(e, ImuSample) and math.isfinite(e.t_s))
                self.reboot(f"IMU time {before:.3f} -> {first:.3f} s", from_imu_clock=True)
            for e in run:
                self._dispatch(e)
        else:  # REJECT_*: the held run had bad time stamps: its samples are skipped (NaN time), counted
            run, self._run = self._run, []
            for e in run:
                self._dispatch(e, drop=True)
            if v == clock.REJECT_HOLD:
                self._run.append(ev)
            else:
                self._imu(ev)

    # ------------------------------------------------------------------ live blocks (the fast lane)
    def blocks_ok(self) -> bool:
        """May ``push_imu_block`` take samples now?  The gate is open, no run of IMU samples is held by the clock rule,
        and every sink says when it next wants an estimate (``next_due_s``) or takes rows (``on_rows``)."""
        return self.gate_open and self.deadline is not None and not self._run and self._sink_kinds()[2]

    def _sink_kinds(self) -> tuple:
        """(the sinks that say when they want an estimate, those that take rows, may every sink take blocks?),
        worked out again only when the sinks change."""
        key = tuple(map(id, self.sinks))
        if self._kinds is None or self._kinds[0] != key:
            est = [s for s in self.sinks if hasattr(s, "next_due_s")]
            rows = [s for s in self.sinks if hasattr(s, "on_rows") and not hasattr(s, "next_due_s")]
            self._kinds = (key, (est, rows, len(est) + len(rows) == len(self.sinks)))
        return self._kinds[1]

    def push_imu_block(self, t, gyr, acc, mag, has_mag, n: int) -> None:
        """IMU samples 0..n of arrays (sensor time s, rad/s, m/s², gauss, whether the field is new), exactly as
        ``push`` of each would handle them: while ``blocks_ok`` holds, the clock rule in one compiled pass and the
        accepted run through the estimator's compiled loop (``_feed_block``); a sample the rule does not simply
        accept, and every sample from where blocks may not be taken, goes ``push``'s own way."""
        if self._block is None or self._block.q.shape[0] < n:
            self._block = _Block(max(n, 64))
        i = 0
        while i < n:
            if not self.blocks_ok():
                for k in range(i, n):
                    self.push(_sample(t, gyr, acc, mag, has_mag, k), float(t[k]))
                return
            j, v, before, last = clock.clock_run(self._clk, t, i, n, clock.JUMP_S, clock.CONFIRM_SAMPLES)
            m = j if v == clock.ACCEPT else j + 1  # samples whose step ran (the last one's verdict is v)
            self.n.imu += m - i
            if math.isfinite(last):
                self.latest_imu_t = last
            self._feed_block(t, gyr, acc, mag, has_mag, i, j)
            if v != clock.ACCEPT:
                self._verdict(_sample(t, gyr, acc, mag, has_mag, j), v, before)
            i = m

    def _feed_block(self, t, gyr, acc, mag, has_mag, lo: int, hi: int) -> None:
        """Rows lo..hi (accepted by the clock rule) into the estimator, as ``_feed`` one at a time: each run ends at
        the first row at or past the time a sink wants its next estimate (``next_due_s``), whose estimate then goes
        out; row sinks (``on_rows``) get every row."""
        if hi <= lo:
            return
        b, est = self._block, self.est
        est_sinks, row_sinks, _ = self._sink_kinds()
        while lo < hi:
            t_due = min([s.next_due_s() for s in est_sinks]) if est_sinks else math.inf
            last, bad, end = est.update_block(t, gyr, acc, mag, has_mag, b.gnss, b.has_gnss, lo, hi, b.q, b.info,
                                              t_due)
            self.n.rejected += bad
            for s in row_sinks:
                s.on_rows(t[lo:end], est.vehicle_quaternion(b.q[lo:end]), b.info[lo:end])
            if last == end - 1 and t[last] >= t_due:
                st = int(b.info[last, L.I_STATUS])
                due = [s for s in est_sinks if s.due(est.time_s)]
                if due:
                    e = est.estimate()
                    for s in due:
                        s.on_estimate(e, st)
            lo = end

    def push_mavlink(self, msg) -> None:
        """One MAVLink message of the followed autopilot (after the link's own checks): an IMU message's sample on
        its own clock, else the message's events (``io.mavmsg``).  The live source calls this; a replay of the
        recording reads the same messages into the same events (``tests/test_live_equals_replay.py``)."""
        kind = msg.get_type()
        if kind in IMU_MESSAGES:
            if kind in INT16_IMU_MESSAGES and not self._gyr_limited:  # as a replay of the recording (run_log)
                self.est.limit_gyro_range(INT16_GYRO_LIMIT_RAD_S)
                self._gyr_limited = True
            smp = imu_sample_from_msg(msg)
            self.push(smp, smp.t_s)
            return
        for ev in events_from_msg(msg):
            self.push(ev)

    def _imu(self, ev: ImuSample, drop: bool = False) -> None:
        if drop:
            self.n.clock_dropped += 1
            ev = ImuSample(math.nan, ev.gyr_rad_s, ev.acc_m_s2, ev.mag_gauss)
        self._hold_or_feed(ev)

    def _dispatch(self, ev, drop: bool = False) -> None:
        """An event whose turn has come (after the clock rule)."""
        if isinstance(ev, ImuSample):
            self._imu(ev, drop)
        elif isinstance(ev, GnssSample):
            self._hold_or_feed(ev)
        elif isinstance(ev, (ParamValue, GpsFix)):
            self._apply_vehicle(ev)
            if not self.gate_open and self._gate_ready():
                self._open(timed_out=False)
        elif isinstance(ev, AutopilotAttitude):
            self.ap_att = ev  # for the comparison only: reboots are the IMU clock's (ArduPilot restarts both)
        elif isinstance(ev, Reboot):
            self.reboot(ev.why)

    def _hold_or_feed(self, ev) -> None:
        if self.gate_open:
            self._feed(ev)
        else:
            self.pending.append(ev)

    def _feed(self, ev) -> None:
        est = self.est
        if isinstance(ev, GnssSample):
            est.update_gnss(ev.t_s, ev.vel_ned_m_s, ev.speed_acc_m_s)
            return
        if ev.mag_gauss is not None:
            est.update_mag(ev.mag_gauss)
        st = est.update_imu(ev.t_s, ev.gyr_rad_s, ev.acc_m_s2)
        if st < 0:
            self.n.rejected += 1
            return
        if st == L.ST_HELD or st == L.ST_REINIT:  # nothing new to emit: held by the spike test (its estimate
            return  # comes with the next sample's), or re-initialised from the sensors
        if self.sinks:  # the public estimate is built only when a sink will use it (``due(t_s)``, default always)
            t = est.time_s
            due = [s for s in self.sinks if getattr(s, "due", None) is None or s.due(t)]
            if due:
                e = est.estimate()
                for s in due:
                    s.on_estimate(e, st)

    def reboot(self, why: str, from_imu_clock: bool = False) -> None:
        """The source restarted: feed what is held, re-align, start a new segment.  (Events that arrive while the
        clock rule holds a run of IMU samples wait behind it, so this never runs with a run held.)"""
        self.n.reboots += 1
        self.log(f"reboot detected ({why}): new alignment")
        if not self.gate_open:
            self._open(timed_out=False)
        self.est.reset()
        self.ap_att = None  # the autopilot's clock restarts with it: its ATTITUDE going back is this reboot too
        if not from_imu_clock:  # the source said so (``Reboot``): the IMU clock starts over too (the clock rule
            self._clk = clock.new_state()  # would otherwise take the new IMU time for a second reboot)
        self.segment += 1
        for s in self.sinks:
            getattr(s, "on_reboot", lambda: None)()
        if self.on_reboot is not None:
            self.on_reboot(why)

    def finish(self) -> None:
        """End of the source: a run of IMU samples still held was never confirmed (dropped, counted); feed whatever
        the gate still holds."""
        run, self._run = self._run, []
        self._clk[1:] = 0.0
        for e in run:
            self._dispatch(e, drop=True)
        if not self.gate_open:
            self._open(timed_out=False)

    # ------------------------------------------------------------------ the batch fast path
    def run_log(self, log: SensorLog) -> tuple[BatchResult, np.ndarray]:
        """Replay a whole log by the rules of ``push`` (driven by ``drive_events``), with the IMU rows between two
        control events (a parameter or fix, the gate's timeout, a reboot) in one compiled batch.  Returns the
        batch (one row per IMU row) and each row's segment number; ``tests/test_session.py`` checks it equals the
        events pushed one at a time."""
        n = log.n_imu
        t = log.t_s
        if math.isfinite(log.gyr_limit_rad_s):  # what the encoding can say (an int16 telemetry message)
            self.est.limit_gyro_range(log.gyr_limit_rad_s)
        self._out_q = np.empty((n, 4))
        self._out_info = np.empty((n, L.N_INFO))
        self._seg = np.zeros(n, dtype=np.int32)  # boot segment of each row
        self._log = log
        has_g = np.array(log.has_gnss, dtype=bool) if log.has_gnss is not None else np.zeros(n, dtype=bool)
        self._has_g = has_g
        self._gnss = log.gnss if log.gnss is not None else np.zeros((n, 4))
        self._held = 0  # first row not fed yet
        fin = np.isfinite(t)
        reboot_at, dropped = clock.clock_verdicts(t)  # the clock rule, as push applies it sample by sample
        reboots = set(np.flatnonzero(reboot_at).tolist())
        self._t_kernel = np.where(dropped, np.nan, t) if dropped.any() else t  # rejected runs: skipped, counted
        self.n.clock_dropped += int(dropped.sum())
        by_row: dict = {}
        for r, ev in log.controls:
            by_row.setdefault(min(int(r), n), []).append(ev)
        special = sorted(set(by_row) | reboots) + [n]
        if fin.any():
            self.start_clock(float(t[np.argmax(fin)]))
        i = 0
        for r in special:
            if not self.gate_open and self.deadline is not None and r > i:
                late = np.flatnonzero(t[i:r] >= self.deadline)
                if late.size:
                    self._open_rows(int(i + late[0]), timed_out=True)
            if self.gate_open:
                self._batch(r)
            if r >= n:
                for ev in by_row.get(n, ()):
                    self._apply_vehicle(ev)
                break
            for ev in by_row.get(r, ()):  # controls arrive before the IMU sample of their row
                self._apply_vehicle(ev)
                if not self.gate_open and self._gate_ready():
                    self._open_rows(r, timed_out=False)
            if not self.gate_open and self.deadline is not None and t[r] >= self.deadline:
                self._open_rows(r, timed_out=True)  # the poll of row r's sample
            if r in reboots:
                if not self.gate_open:
                    self._open_rows(r, timed_out=False)
                if has_g[r]:  # it arrived before the sample that shows the reboot: it goes to the old state
                    g = self._gnss[r]
                    self.est.update_gnss(g[0], g[1:4], g[4] if g.shape[0] > 4 else float("nan"))
                    has_g[r] = False
                self.reboot(f"IMU time back to {t[r]:.3f} s", from_imu_clock=True)
            i = r
        if not self.gate_open:
            self._open_rows(n, timed_out=False)
        self._batch(n)
        self.n.imu += n
        res = BatchResult(t_s=t, q_nb=self._out_q, info=self._out_info, stats=self.est.stats)
        self.n.rejected += int((res.status < 0).sum())
        seg = self._seg
        del self._out_q, self._out_info, self._seg, self._log, self._has_g, self._gnss, self._t_kernel
        return res, seg

    def _open_rows(self, row: int, timed_out: bool) -> None:
        """The gate opens before ``row``: feed the held rows."""
        self._open(timed_out)
        self._batch(row)

    def _batch(self, hi: int) -> None:
        lo = self._held
        if hi <= lo:
            return
        lg = self._log
        n = lg.n_imu
        step = PROGRESS_ROWS if self.progress is not None else hi - lo
        a = lo
        while a < hi:  # in chunks when someone watches: the kernel's state carries over, the rows are the same
            b = min(a + step, hi)
            self.est.run_rows(self._t_kernel, lg.gyr_rad_s, lg.acc_m_s2, lg.mag_gauss, lg.has_mag, self._gnss, self._has_g,
                              a, b, self._out_q, self._out_info)
            if self.progress is not None:
                self.progress(b / max(n, 1))
            a = b
        self._seg[lo:hi] = self.segment
        self._held = hi


def drive_events(session: Session, events) -> None:
    """Push a log's events one at a time (the per-event path; the clock is the IMU time)."""
    for ev in events:
        session.push(ev, ev.t_s if isinstance(ev, ImuSample) and math.isfinite(ev.t_s) else None)
    session.finish()


def _sample(t, gyr, acc, mag, has_mag, k: int) -> ImuSample:
    """Row k of ``push_imu_block``'s arrays as the ``ImuSample`` ``push`` takes."""
    return ImuSample(float(t[k]), (float(gyr[k, 0]), float(gyr[k, 1]), float(gyr[k, 2])),
                     (float(acc[k, 0]), float(acc[k, 1]), float(acc[k, 2])),
                     (float(mag[k, 0]), float(mag[k, 1]), float(mag[k, 2])) if has_mag[k] else None)


class ImuRun:
    """A source's consecutive IMU samples of one wake-up (``add``), handed to the session as one block
    (``push_imu_block``, the estimator's compiled loop) by ``flush`` — which the source calls before any other event,
    so the order is kept, and at the end of its wake-up.  Where blocks may not be taken now (``blocks_ok``: the
    gate closed, a run held by the clock rule), ``push_imu_block`` sends each sample through ``push``.  The
    CAN source's path (``live/sources.py``); the same estimates and counters as per-sample pushes
    (``tests/test_can.py::test_can_blocks_give_what_samples_give``)."""

    def __init__(self, n: int = 256):
        self.t = np.zeros(n)
        self.gyr = np.zeros((n, 3))
        self.acc = np.zeros((n, 3))
        self.mag = np.zeros((n, 3))
        self.has_mag = np.zeros(n, dtype=bool)
        self.k = 0

    def add(self, session: "Session", ev: ImuSample) -> None:
        k = self.k
        self.t[k] = ev.t_s
        self.gyr[k] = ev.gyr_rad_s
        self.acc[k] = ev.acc_m_s2
        if ev.mag_gauss is not None:
            self.mag[k] = ev.mag_gauss
        self.has_mag[k] = ev.mag_gauss is not None
        self.k = k + 1
        if self.k == self.t.size:
            self.flush(session)

    def flush(self, session: "Session") -> None:
        n, self.k = self.k, 0
        if n:
            session.push_imu_block(self.t, self.gyr, self.acc, self.mag, self.has_mag, n)


class _Block:
    """``push_imu_block``'s arrays: the compiled loop's outputs, and no GNSS rows (a GNSS velocity is no plain IMU
    datagram: it ends the lane's run and goes in on its own)."""

    def __init__(self, n: int):
        self.gnss = np.zeros((n, 5))
        self.has_gnss = np.zeros(n, dtype=bool)
        self.q = np.zeros((n, 4))
        self.info = np.zeros((n, L.N_INFO))
