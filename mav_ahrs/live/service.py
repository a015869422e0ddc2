"""``mav-ahrs run``: the estimator beside an autopilot, over MAVLink or from a CAN bus.

A thin loop around the one ``Session`` (the same as replay's):

  source (``sources.MavlinkSource`` | ``sources.CanSource``) → events (``samples``) → ``Session`` (vehicle gate,
  reboots, GNSS stamping) → sinks (``telemetry.TelemetrySink`` to the autopilot link and every ``--out``,
  ``io.sinks.CsvSink``)

plus the ``--record`` tlog.  The autopilot protocol (requests, IMU message choice, MAVLink constants) is
``protocol``, links and signing ``links``.
"""
from __future__ import annotations

import math
import os
import signal
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import MavAhrsError
from ..params import Params
from ..session import Session
from ..vehicle import ARDUPILOT_PARAMS
from .config import RunConfig, wake_period_s
from .console import Console, LineLimiter
from .encode import Outgoing
from .links import open_link, signing_key
from .protocol import AutopilotProtocol
from .sources import DRAIN_S, CanSource, MavlinkSource
from .telemetry import TelemetrySink


@dataclass
class LinkCounters:
    """What the service saw on its links beyond the receive path's own counters (``wire.WireCounters``); the
    estimator's are ``Session.n`` / ``Estimator.stats``."""

    bad_fields: int = 0  # messages whose fields are non-finite or out of range (``mavmsg.field_problem``)
    link_gaps: int = 0  # the autopilot link silent for longer than silence_report_s
    longest_gap_s: float = 0.0
    left_at_stop: int = 0  # datagrams (CAN frames) still waiting when a stop signal's drain ran out of time
    link_errors: int = 0
    tx_dropped: int = 0  # packets a serial or TCP link did not take (``txqueue``): dropped whole, oldest first
    sent: dict = field(default_factory=dict)
    warnings: int = 0


class LiveService:
    def __init__(self, cfg: RunConfig, params: Params, log=None):
        self.cfg = cfg
        self.params = params
        self.console = Console() if log is None else None  # stdout that can never block the loop
        out = log or self.console.line
        self.say = lambda s: out(f"mav-ahrs run: {s}")  # status lines and the summary: as asked for
        self.log = LineLimiter(self.say)  # everything else: one line per kind every few seconds at most
        self.n = LinkCounters()
        self.session = Session(params, expect=() if cfg.can else ARDUPILOT_PARAMS,
                               gate_timeout_s=cfg.declination_timeout_s, log=self.log, on_reboot=self._on_reboot)
        self.proto = AutopilotProtocol(cfg.imu_message, cfg.imu_rate_hz, params.options.gnss_accel, self.log)
        self.proto.target_system = cfg.target_system
        self.stop_reason: str | None = None
        self.stop_flag = {"sig": None}
        self.wake_period_s = wake_period_s(cfg)  # one wake-up handles what arrived in this long (``latency_s``)
        self._signals_installed = False
        self.said: set = set()  # the one-time hints already given
        self.key = signing_key(cfg.signing_key_file, cfg.signing_passphrase)
        self.signing = None  # live.wire.SigningCheck of the autopilot link (with a key)
        self.links = []  # the autopilot link (MAVLink sources) first, then every --out
        self.source = None
        self.mav = None  # the MAVLink encoder of what we send
        self.record_f = None
        self.csv = None
        self.telemetry = None

    @property
    def est(self):
        return self.session.est

    @property
    def decoder(self):
        return getattr(self.source, "decoder", None)

    @property
    def bus(self):
        return getattr(self.source, "bus", None)

    # ------------------------------------------------------------------ links and sinks
    def warm_up(self) -> None:
        """Compile (or load from numba's cache) the kernels now, on a throwaway estimator and a dummy packet, not on
        the autopilot's first samples (a second's stall there, and a backlog to drain)."""
        from ..estimator import Estimator
        from .wire import scan_packets
        from ..io.tlogfile import crc_table

        est = Estimator(self.params)
        for k in range(300):
            if k % 10 == 0:
                est.update_mag((0.2, 0.0, 0.4))
            if k % 20 == 0:  # and the GNSS entry point: else compiled on the first GPS fix, a 0.6 s stall mid-flight
                est.update_gnss(k * 0.01, (0.0, 0.0, 0.0))
            est.update_imu(k * 0.01, (0.0, 0.0, 0.0), (0.0, 0.0, -self.params.environment.gravity_m_s2))
            est.estimate()
        import numpy as np

        ids, extras = crc_table()
        scan_packets(np.zeros(16, np.uint8), 16, ids, extras, True, np.zeros((4, 5), np.int64))
        from . import fastlane  # the fast lane's kernels, and its blocks through replay's compiled loop
        from ..session import _Block
        from .. import clock

        fastlane.warm_up()
        clock.clock_run(clock.new_state(), np.zeros(2), 0, 2, clock.JUMP_S, clock.CONFIRM_SAMPLES)
        b = _Block(4)
        acc = np.zeros((4, 3))
        acc[:, 2] = -self.params.environment.gravity_m_s2
        est.update_block(3.0 + 0.01 * np.arange(4), np.zeros((4, 3)), acc, np.zeros((4, 3)), np.zeros(4, bool),
                         b.gnss, b.has_gnss, 0, 4, b.q, b.info)
        import gc

        gc.collect()
        gc.freeze()  # the ≈ 80 000 objects of numba, numpy and pymavlink's dialect leave the collector's sight: a full
        # collection (≈ 57 ms here, a few per minute at 1 kHz) then walks only what the service made since

    def open(self) -> None:
        c = self.cfg
        if not c.can and self.key is not None:  # first: a bad state path is an error before anything is bound
            from .wire import SigningCheck

            self.signing = SigningCheck(self.key, c.allow_unsigned, Path(c.signing_state) if c.signing_state else None,
                                        reset=c.reset_signing_state)
            self.log(f"signing state {self.signing.state_file}" + (" (started afresh)" if c.reset_signing_state else ""))
        self.warm_up()
        if c.can:
            self.source = CanSource(self)
            self.proto.target_system = c.system_id
        else:
            self.links = [open_link(c.master, "--master", c.component_id, self.key, c.allow_unsigned,
                                    counters=self.n)]
            if self.signing is not None:
                self.links[0].mav.signing.timestamp = self.signing.outgoing_timestamp()
            self.source = MavlinkSource(self)
        for o in c.out:
            self.links.append(open_link(o, "--out", c.component_id, self.key, True, counters=self.n))
        if c.record:
            try:
                self.record_f = open(c.record, "wb")
            except OSError as e:
                raise MavAhrsError(f"cannot write --record {c.record}: {e.strerror}: choose a writable path") from None
        if c.csv:
            from ..io.sinks import CsvSink

            self.csv = CsvSink(c.csv)
            self.session.sinks.append(self.csv)
        if c.can:
            from pymavlink.dialects.v20 import ardupilotmega as mavlink2

            self.mav = mavlink2.MAVLink(None, srcSystem=c.system_id, srcComponent=c.component_id)  # an encoder
            self.set_identity(c.system_id)
        else:
            self.mav = self.links[0].mav
            if c.target_system:
                self.set_identity(c.target_system)
        self.telemetry = TelemetrySink(self.mav, self.send, c, self.session, self.n)
        if self.signing is not None:
            self.telemetry.signing_rejected = self.signing_rejected
        self.session.sinks.append(self.telemetry)

    def close(self) -> None:
        self.flush_links()  # a last try, without waiting
        if isinstance(self.source, CanSource):
            self.source.close()
        if self.signing is not None:
            self.signing.save(force=True)
        for link in self.links:
            try:
                link.close()
            except Exception:
                pass
        if self.record_f:
            self.record_f.close()
        if self.csv:
            self.csv.close()

    def send(self, msg) -> None:
        """To every link: a pymavlink message, or an ``encode.Outgoing`` (the hot messages, packed here)."""
        kind = msg.get_type()
        own = isinstance(msg, Outgoing)
        for link in self.links:
            try:
                if own:
                    msg.send(link.mav)
                else:
                    link.mav.send(msg)
            except OSError:
                pass  # a ground station that is not there yet (udpout) must not stop the service
        self.n.sent[kind] = self.n.sent.get(kind, 0) + 1

    def flush_links(self) -> None:
        """What a serial or TCP link did not take yet (``txqueue``): as far as it takes it now, never waiting."""
        for link in self.links:
            tx = getattr(link, "tx", None)
            if tx is not None and tx.q:
                tx.flush()

    def set_identity(self, sysid: int) -> None:
        for link in self.links:
            link.mav.srcSystem = sysid
            link.mav.srcComponent = self.cfg.component_id

    def set_encoder(self, mav) -> None:
        """The autopilot link was reopened: encode with its new MAVLink object."""
        self.mav = mav
        if self.telemetry is not None:
            self.telemetry.mav = mav

    def request_streams(self, now: float) -> None:
        if isinstance(self.source, MavlinkSource):
            self.proto.request_streams(self.links[0].mav, now)

    def _on_reboot(self, why: str) -> None:
        """The session saw the source restart: over MAVLink the streams and parameters are asked for again."""
        self.request_streams(time.monotonic())

    # ------------------------------------------------------------------ main loop
    def install_signals(self) -> dict:
        """SIGINT/SIGTERM set the stop flag (from the very start: a signal during open still ends with the summary);
        returns the previous handlers."""
        stop = self.stop_flag

        def on_signal(signum, frame):
            stop["sig"] = signal.Signals(signum).name

        return ({s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
                if threading.current_thread() is threading.main_thread() else {})

    def run(self) -> int:
        c = self.cfg
        stop = self.stop_flag
        old = {} if self._signals_installed else self.install_signals()
        start = time.monotonic()
        next_hb = start
        next_status = start + c.status_interval_s if c.status_interval_s > 0 else float("inf")
        self.log(self.source.describe())
        try:
            while True:
                now = time.monotonic()
                if stop["sig"]:
                    self.stop_reason = stop["sig"]
                    self.source.drain()  # what already arrived is the run's (bounded: sources.DRAIN_S)
                    break
                if c.duration_s and now - start >= c.duration_s:
                    self.stop_reason = f"duration {c.duration_s:g} s"
                    break
                if self.proto.target_system == 0 and c.heartbeat_timeout_s and now - start > c.heartbeat_timeout_s:
                    raise MavAhrsError(f"no autopilot heartbeat on {c.master} within {c.heartbeat_timeout_s:g} s: "
                                       f"check the link and the connection string")
                if now >= next_hb:
                    next_hb = now + 1.0 / c.heartbeat_rate_hz
                    if self.proto.target_system:
                        self.send(self.proto.heartbeat(self.mav))
                self.source.tick(now, start)
                self.flush_links()
                self.waiting_hints(now, start)
                if now >= next_status:
                    next_status = now + c.status_interval_s
                    self.say(self.status_line())
                self.source.pump()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.session.finish()
            self.close()
        self.say(self.summary_line())
        return 0

    # ------------------------------------------------------------------ status
    def hint_once(self, key: str, text: str) -> None:
        """Say ``text`` once per run (what the service is waiting for, and the remedy)."""
        if key not in self.said:
            self.said.add(key)
            self.log(text)

    def waiting_hints(self, now: float, start: float) -> None:
        c = self.cfg
        if isinstance(self.source, MavlinkSource) and not self.proto.target_system and now - start > 5.0:
            self.hint_once("no-heartbeat", f"no autopilot heartbeat on {c.master} after 5 s: check the link and the "
                                           f"connection string (heartbeats of ground stations and companion computers"
                                           + (f", and of systems other than {c.target_system}" if c.target_system
                                              else "") + " do not count)")
        if self.n.tx_dropped:
            self.hint_once("tx", f"a link is not taking what we send ({self.n.tx_dropped} packets dropped so far, "
                                 f"oldest first; the IMU is still read): check that its far end reads, its flow "
                                 f"control and baud rate, or lower --attitude-rate")
        g = self.signing.n if self.signing is not None else None
        if g is not None and g.unsigned:
            self.hint_once("unsigned", f"refusing unsigned MAVLink on {c.master} ({g.unsigned} packets so far): "
                                       f"sign the autopilot's link with the same key, or pass --allow-unsigned")
        if g is not None and g.bad_signature:
            self.hint_once("badsig", f"refusing packets signed with another key on {c.master} "
                                     f"({g.bad_signature} so far): check --signing-key / --signing-passphrase")

    def status_line(self) -> str:
        if isinstance(self.source, MavlinkSource) and not self.proto.target_system:
            return f"waiting for an autopilot heartbeat on {self.cfg.master}"
        e = self.est.estimate()
        r, p, y = e.euler_deg
        diff = self.telemetry.att_diff[0] if self.telemetry else math.nan
        versus = f"diff to autopilot {diff:.2f}°" if math.isfinite(diff) else "no autopilot attitude to compare"
        return (f"{self.session.n.imu} IMU samples ({self.proto.imu_type or 'none yet'}), mode {e.mode}, "
                f"roll {r:.1f}° pitch {p:.1f}° yaw {y:.1f}°, {versus}")

    def wire_counts(self) -> tuple[int, int]:
        """(bad packets, packets from other systems) of the autopilot link (the receive path counts them; a CAN
        source has none)."""
        r = getattr(self.source, "reader", None)
        return (r.n.bad_packets, r.n.other_system) if r is not None else (0, 0)

    def spoof_counts(self) -> str:
        """udpin: what came from other addresses than the autopilot's once it was heard (dropped unread)."""
        r = getattr(self.source, "reader", None)
        if r is None:
            return "0 spoofed"
        return f"{r.n.spoofed} spoofed, {r.n.other_address} from other addresses"

    def signing_rejected(self) -> int:
        return self.signing.n.rejected() if self.signing is not None else 0

    def signing_summary(self) -> str:
        if self.signing is None:
            return "no signing"
        g = self.signing.n
        return (f"signing: {g.bad_signature} bad signature, {g.replayed} replayed, {g.too_old} too old, "
                f"{g.unsigned} unsigned rejected" + (f", {g.unsigned_accepted} unsigned accepted"
                                                     if g.unsigned_accepted else ""))

    def read_wait(self) -> str:
        """The summary's clause on how far behind its link the service read (UDP with the kernel's arrival stamps)
        and how many samples the fast lane took (any MAVLink link)."""
        r = getattr(self.source, "reader", None)
        if r is None:
            return ""
        lane = f"{r.n.fast_lane} IMU samples through the fast lane, "
        if not getattr(r, "stamped", False):
            return lane
        return f"datagrams read up to {r.n.longest_wait_s:.2f} s after arrival, " + lane

    def summary_line(self) -> str:
        n, sn = self.n, self.session.n
        st = self.est.stats
        bad_packets, other_systems = self.wire_counts()
        sent = ", ".join(f"{v} {k}" for k, v in sorted(n.sent.items()))
        return (f"stopped ({self.stop_reason}): {sn.imu} IMU samples ({self.proto.imu_type or 'none'}), "
                f"sent {sent or 'nothing'}; skipped {st['skipped_nonfinite'] - sn.clock_dropped} non-finite, "
                f"{sn.clock_dropped} off-clock, "
                f"{st['skipped_saturated']} saturated, {st['skipped_time']} out-of-order samples, "
                f"{st['acc_saturated']} accelerometer values at their range (rate used); "
                f"{bad_packets} bad packets, {n.bad_fields + self.session.vehicle.rejected} bad fields, "
                f"{self.signing_summary()}, {other_systems} from other "
                f"systems, {self.spoof_counts()}; {n.link_gaps} link gaps (longest {n.longest_gap_s:.1f} s), "
                f"{self.read_wait()}{n.link_errors} link errors, "
                f"{st['imu_gaps']} IMU time jumps, "
                f"{sn.reboots} reboots, {st['gnss']} GNSS velocities ({st['gnss_updates']} used, "
                f"{st['gnss_rejected']} rejected), {st['skipped_spike']} spikes, "
                f"{st['gyro_clip_bursts']} clipped-gyro bursts ({st['relevels']} re-levelled), "
                f"{st['reinit']} re-initialisations, "
                f"{self.proto.requests} stream requests, {n.warnings} warnings, "
                f"{self.log.held_back} repeated lines held back"
                + (f", {n.left_at_stop} {'CAN frames' if self.decoder is not None else 'datagrams'} left unread at "
                   f"the stop (the drain's {DRAIN_S:g} s ran out)" if n.left_at_stop else "")
                + (f", {n.tx_dropped} packets dropped (a link did not take them)" if n.tx_dropped else "")
                + (f", {self.console.dropped} output lines dropped (stdout not read)"
                   if self.console is not None and self.console.dropped else "")
                + (f"; CAN: {self.decoder.stats.describe()}" if self.decoder is not None else ""))


def run_service(cfg: RunConfig, params: Params) -> int:
    svc = LiveService(cfg, params)
    try:
        return _run_service(svc)
    finally:
        done = svc.console.close()
        if svc.console.dropped or not done:
            stderr_line(f"mav-ahrs run: {svc.console.dropped} output lines dropped: stdout was not being read"
                        + ("" if done else " (and some still unwritten at the end)"))


def stderr_line(text: str, timeout_s: float = 0.5) -> None:
    """One line on stderr without waiting on a reader that never reads (a thread, abandoned after ``timeout_s``)."""
    th = threading.Thread(target=lambda: os.write(2, (text + "\n").encode()), daemon=True)
    th.start()
    th.join(timeout_s)


def _run_service(svc: LiveService) -> int:
    old = svc.install_signals()
    svc._signals_installed = True
    try:
        if not svc.stop_flag.get("sig"):
            svc.open()
        if svc.stop_flag.get("sig") and svc.source is None:
            svc.stop_reason = svc.stop_flag["sig"]
            svc.log(f"stopped ({svc.stop_reason}) before the link was open")
            return 0
        return svc.run()
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
