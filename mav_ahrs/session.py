"""One session that every source drives: sources → events (``samples``) → Session → Estimator → sinks.

The live service (MAVLink or CAN) calls ``push`` with each event as it arrives and ``poll`` from its loop; replay
calls ``run_log`` on a log in memory, the batch fast path over the same rules.  The session alone owns:

* **the vehicle gate**: samples are held until the autopilot has answered COMPASS_DEC, COMPASS_AUTODEC and
  AHRS_TRIM_X/Y (and, with AUTODEC and COMPASS_DEC 0, until its first 3-D fix), or until ``gate_timeout_s`` has
  passed on the source's clock; then every held sample sees the same declination and trim.  A value that arrives
  later applies from then on.
* **the reboot policy**: IMU time (or the autopilot's ATTITUDE time) going back by more than
  ``REBOOT_BACKSTEP_S`` is a reboot: the held samples are fed, the estimator re-aligns, a new segment starts.
* **GNSS stamping**: a GNSS velocity without an IMU-clock time gets the time of the latest IMU sample of the current
  segment (none yet: dropped and counted).

Sinks read only the public ``Estimate`` (the vehicle's attitude, trim applied): ``sink.on_estimate(e, status)``
for every accepted IMU sample and ``sink.on_reboot()``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .core import state as L
from .estimator import BatchResult, Estimator
from .params import Params
from .samples import (REBOOT_BACKSTEP_S, AutopilotAttitude, GnssSample, GpsFix, ImuSample, ParamValue, Reboot,
                      SensorLog, segments_of)
from .vehicle import ARDUPILOT_PARAMS, VehicleSettings

GATE_TIMEOUT_S = 3.0  # how long the session waits for the autopilot's declination and trim
PROGRESS_ROWS = 200_000  # with a progress callback, rows per compiled batch between two reports


@dataclass
class SessionCounters:
    imu: int = 0  # IMU samples received
    rejected: int = 0  # IMU samples the estimator skipped (non-finite, saturated, time order)
    gnss_unstamped: int = 0  # GNSS velocities dropped: no IMU time to stamp them with yet
    reboots: int = 0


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
        self.vehicle = VehicleSettings(wmm_without_autopilot=not self.expect
                                       and params.environment.declination_deg == 0.0)
        self.n = SessionCounters()
        self.gate_open = not self.expect
        self.deadline: float | None = None
        self.pending: list = []  # samples held while the gate is shut
        self.last_imu_t: float | None = None  # latest IMU time of the current segment
        self.segment = 0
        self.ap_att: AutopilotAttitude | None = None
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
            t = ev.t_s
            if self.last_imu_t is not None and t < self.last_imu_t - REBOOT_BACKSTEP_S:
                self.reboot(f"IMU time {self.last_imu_t:.3f} -> {t:.3f} s")
            if math.isfinite(t):
                self.last_imu_t = t
            self._hold_or_feed(ev)
        elif isinstance(ev, GnssSample):
            t = ev.t_s if ev.t_s is not None else self.last_imu_t
            if t is None:
                self.n.gnss_unstamped += 1
                return
            self._hold_or_feed(GnssSample(ev.vel_ned_m_s, t))
        elif isinstance(ev, (ParamValue, GpsFix)):
            self._apply_vehicle(ev)
            if not self.gate_open and self._gate_ready():
                self._open(timed_out=False)
        elif isinstance(ev, AutopilotAttitude):
            if self.ap_att is not None and ev.t_s < self.ap_att.t_s - REBOOT_BACKSTEP_S:
                self.reboot(f"ATTITUDE time {self.ap_att.t_s:.3f} -> {ev.t_s:.3f} s")
            self.ap_att = ev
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

    def reboot(self, why: str) -> None:
        """The source restarted: feed what is held, re-align, start a new segment."""
        self.n.reboots += 1
        self.log(f"reboot detected ({why}): new alignment")
        if not self.gate_open:
            self._open(timed_out=False)
        self.est.reset()
        self.last_imu_t = None
        self.ap_att = None  # the autopilot's clock restarts with it: its ATTITUDE going back is this reboot too
        self.segment += 1
        for s in self.sinks:
            getattr(s, "on_reboot", lambda: None)()
        if self.on_reboot is not None:
            self.on_reboot(why)

    def finish(self) -> None:
        """End of the source: feed whatever the gate still holds."""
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
        self._out_q = np.empty((n, 4))
        self._out_info = np.empty((n, L.N_INFO))
        self._seg = np.zeros(n, dtype=np.int64)
        self._log = log
        has_g = np.array(log.has_gnss, dtype=bool) if log.has_gnss is not None else np.zeros(n, dtype=bool)
        self._has_g = has_g
        self._gnss = log.gnss if log.gnss is not None else np.zeros((n, 4))
        self._held = 0  # first row not fed yet
        fin = np.isfinite(t)
        reboots = set((np.flatnonzero(np.diff(segments_of(t)) > 0) + 1).tolist())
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
                self.reboot(f"IMU time back to {t[r]:.3f} s")
            i = r
        if not self.gate_open:
            self._open_rows(n, timed_out=False)
        self._batch(n)
        self.n.imu += n
        res = BatchResult(t_s=t, q_nb=self._out_q, info=self._out_info, stats=self.est.stats)
        self.n.rejected += int((res.status < 0).sum())
        seg = self._seg
        del self._out_q, self._out_info, self._seg, self._log, self._has_g, self._gnss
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
            self.est.run_rows(lg.t_s, lg.gyr_rad_s, lg.acc_m_s2, lg.mag_gauss, lg.has_mag, self._gnss, self._has_g,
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
