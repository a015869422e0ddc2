"""``mav-ahrs run``: the estimator beside an autopilot, over MAVLink or from a CAN bus.

A thin loop around the one ``Session`` (the same as replay's): sources (the autopilot link, a CAN bus) →
events (``samples``, ``io.mavmsg.events_from_msg``) → ``Session`` (vehicle gate, reboots, GNSS stamping) →
sinks (``TelemetrySink`` to the autopilot link and every ``--out``, ``CsvSink``), plus the ``--record`` tlog.
The autopilot protocol (requests, IMU message choice) is ``protocol``, links and signing ``links``.
"""
from __future__ import annotations

import math
import signal
import struct
import threading
import time
from dataclasses import dataclass, field

from ..errors import MavAhrsError
from ..io.mavmsg import IMU_MESSAGES, events_from_msg, imu_sample_from_msg
from ..params import Params
from ..session import Session
from ..vehicle import ARDUPILOT_PARAMS
from .config import RunConfig
from .links import open_link, signing_key
from .protocol import AutopilotProtocol, is_autopilot_heartbeat
from .telemetry import TelemetrySink

MAX_MESSAGES_PER_PUMP = 2000  # messages handled before the loop looks at its timers again
SELECT_TIMEOUT_S = 0.005
REOPEN_DELAY_S = 0.5


@dataclass
class LinkCounters:
    """What the service saw on its links (the estimator's own counters are ``Session.n`` / ``Estimator.stats``)."""

    bad_packets: int = 0
    unsigned_rejected: int = 0
    other_system: int = 0
    link_gaps: int = 0  # the autopilot link silent for longer than silence_report_s
    longest_gap_s: float = 0.0
    link_errors: int = 0
    sent: dict = field(default_factory=dict)
    warnings: int = 0


class LiveService:
    def __init__(self, cfg: RunConfig, params: Params, log=None):
        self.cfg = cfg
        self.params = params
        out = log or (lambda s: print(s, flush=True))
        self.log = lambda s: out(f"mav-ahrs run: {s}")
        self.n = LinkCounters()
        self.session = Session(params, expect=() if cfg.can else ARDUPILOT_PARAMS,
                               gate_timeout_s=cfg.declination_timeout_s, log=self.log, on_reboot=self._on_reboot)
        self.proto = AutopilotProtocol(cfg.imu_message, cfg.imu_rate_hz, params.options.gnss_accel, self.log)
        self.proto.target_system = cfg.target_system
        self.stop_reason: str | None = None
        self.links = []
        self.master = None
        self.mav = None
        self.bus = None
        self.decoder = None
        self.record_f = None
        self.csv = None
        self.telemetry = None
        self.last_imu_wall = 0.0
        self.last_msg_wall = None
        self.stop_flag = {"sig": None}
        self.key = signing_key(cfg.signing_key_file, cfg.signing_passphrase)

    @property
    def est(self):
        return self.session.est

    # ------------------------------------------------------------------ links and sinks
    def open(self) -> None:
        c = self.cfg
        if c.can:
            from pymavlink.dialects.v20 import ardupilotmega as mavlink2

            from ..io.can import make_decoder, open_bus

            self.decoder = make_decoder(c.can_profile, c.can_node)
            self.bus = open_bus(c.can)
            self.proto.target_system = c.system_id
        else:
            self.master = open_link(c.master, "--master", c.component_id, self.key, c.allow_unsigned)
            self.links = [self.master]
        for o in c.out:
            self.links.append(open_link(o, "--out", c.component_id, self.key, True))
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
            self.mav = mavlink2.MAVLink(None, srcSystem=c.system_id, srcComponent=c.component_id)  # an encoder
            self._set_identity(c.system_id)
        else:
            self.mav = self.master.mav
            if c.target_system:
                self._set_identity(c.target_system)
        self.telemetry = TelemetrySink(self.mav, self.send, c, self.session, self.n)
        self.session.sinks.append(self.telemetry)

    def close(self) -> None:
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:
                pass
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
        kind = msg.get_type()
        for link in self.links:
            try:
                link.mav.send(msg)
            except OSError:
                pass  # a ground station that is not there yet (udpout) must not stop the service
        self.n.sent[kind] = self.n.sent.get(kind, 0) + 1

    def _set_identity(self, sysid: int) -> None:
        for link in self.links:
            link.mav.srcSystem = sysid
            link.mav.srcComponent = self.cfg.component_id

    def request_streams(self, now: float) -> None:
        if self.master is not None:
            self.proto.request_streams(self.master.mav, now)

    def _on_reboot(self, why: str) -> None:
        """The session saw the source restart: over MAVLink the streams and parameters are asked for again."""
        self.request_streams(time.monotonic())

    # ------------------------------------------------------------------ MAVLink messages -> events
    def handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")).lower():
                self.n.unsigned_rejected += 1
            else:
                self.n.bad_packets += 1
            return
        src = msg.get_srcSystem()
        p = self.proto
        if p.target_system == 0:
            if kind == "HEARTBEAT" and is_autopilot_heartbeat(msg):
                p.target_system = src
                p.target_component = msg.get_srcComponent()
                self._set_identity(src)
                self.log(f"following autopilot system {src} component {p.target_component}")
                self.session.start_clock(now)
                self.request_streams(now)
            return
        if src != p.target_system:
            self.n.other_system += 1
            return
        if self.record_f is not None:
            self.record_f.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())
        if self.last_msg_wall is not None:
            silent = now - self.last_msg_wall
            if silent > self.cfg.silence_report_s:
                self.n.link_gaps += 1
                self.n.longest_gap_s = max(self.n.longest_gap_s, silent)
                self.log(f"link silent for {silent:.1f} s, data again")
        self.last_msg_wall = now
        if kind == "HEARTBEAT":
            self.session.start_clock(now)
        elif kind == "COMMAND_ACK":
            if p.on_ack(msg):
                self.request_streams(now)
        elif kind in IMU_MESSAGES:
            if p.accepts_imu(kind):
                self.last_imu_wall = now
                self.session.push(imu_sample_from_msg(msg), now)
        else:
            for ev in events_from_msg(msg):
                self.session.push(ev, now)

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        c = self.cfg
        stop = {"sig": None}

        def on_signal(signum, frame):
            stop["sig"] = signal.Signals(signum).name

        old = ({s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
               if threading.current_thread() is threading.main_thread() else {})
        self.stop_flag = stop
        start = time.monotonic()
        next_hb = start
        next_status = start + c.status_interval_s if c.status_interval_s > 0 else float("inf")
        if self.bus is not None:
            self.log(f"reading {c.can_profile} IMU frames on CAN bus {c.can}")
        else:
            self.log(f"waiting for an autopilot heartbeat on {c.master}"
                     + (f" (system {c.target_system})" if c.target_system else ""))
        try:
            while True:
                now = time.monotonic()
                if stop["sig"]:
                    self.stop_reason = stop["sig"]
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
                if (self.master is not None and self.proto.target_system
                        and now - max(self.last_imu_wall, self.proto.last_request_wall) > c.imu_timeout_s):
                    if self.proto.imu_type is None and self.proto.last_request_wall > start - 1:
                        self.proto.next_candidate(
                            f"no {self.proto.candidates[self.proto.cand_idx]} within {c.imu_timeout_s:g} s")
                    self.request_streams(now)
                self.session.poll(now)
                if now >= next_status:
                    next_status = now + c.status_interval_s
                    self.log(self.status_line())
                if self.bus is not None:
                    self._pump_can()
                else:
                    self._pump_mavlink()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            self.session.finish()
            self.close()
        self.log(self.summary_line())
        return 0

    def _pump_mavlink(self) -> None:
        got = 0
        try:
            while got < MAX_MESSAGES_PER_PUMP:
                msg = self.master.recv_msg()
                if msg is None:
                    break
                got += 1
                self.handle(msg, time.monotonic())
            if not got:
                self.master.select(SELECT_TIMEOUT_S)
        except (OSError, EOFError) as e:  # a TCP autopilot went away, a serial adapter was unplugged, ...
            self._reopen_master(e)

    def _reopen_master(self, err) -> None:
        """Report a lost autopilot link and try to open it again (at most twice a second); never raise."""
        self.n.link_errors += 1
        if self.n.link_errors == 1 or self.n.link_errors % 20 == 0:
            self.log(f"autopilot link {self.cfg.master} lost ({err}); reconnecting")
        time.sleep(REOPEN_DELAY_S)
        try:
            self.master.close()
        except Exception:
            pass
        try:
            m = open_link(self.cfg.master, "--master", self.cfg.component_id, self.key, self.cfg.allow_unsigned)
        except MavAhrsError:
            return
        m.mav.srcSystem = self.links[0].mav.srcSystem
        m.mav.srcComponent = self.cfg.component_id
        self.master = self.links[0] = m
        self.mav = self.telemetry.mav = m.mav
        self.log(f"autopilot link {self.cfg.master} open again")
        if self.proto.target_system:
            self.request_streams(time.monotonic())

    def _pump_can(self) -> None:
        import can

        for _ in range(MAX_MESSAGES_PER_PUMP):
            try:
                msg = self.bus.recv(timeout=SELECT_TIMEOUT_S)
            except (can.CanError, OSError) as e:
                self.decoder.stats.bus_errors += 1
                self.log(f"CAN bus error on {self.cfg.can}: {e}; reopening")
                self._reopen_bus()
                return
            if msg is None:
                return
            now = time.monotonic()
            if msg.is_error_frame:
                self.decoder.stats.error_frames += 1
                if self.decoder.stats.error_frames % 100 == 1:
                    self.log(f"CAN error frame on {self.cfg.can} ({self.decoder.stats.error_frames} so far)")
                continue
            sample = self.decoder.feed(msg)
            if sample is not None:
                if self.proto.imu_type is None:
                    self.proto.imu_type = f"CAN {self.cfg.can_profile}"
                    self.log(f"using {self.proto.imu_type} IMU frames")
                self.last_imu_wall = now
                self.session.push(sample, now)

    def _reopen_bus(self) -> None:
        from ..io.can import open_bus

        try:
            self.bus.shutdown()
        except Exception:
            pass
        for k in range(20):  # bounded: at once, then 19 x 0.25 s; the loop tries again on the next error
            if self.stop_flag.get("sig"):
                return
            if k:
                time.sleep(0.25)
            try:
                self.bus = open_bus(self.cfg.can)
                self.decoder.stats.reopened += 1
                self.log(f"CAN bus {self.cfg.can} reopened")
                return
            except MavAhrsError as e:
                self.log(str(e))

    # ------------------------------------------------------------------ status
    def status_line(self) -> str:
        e = self.est.estimate()
        r, p, y = e.euler_deg
        diff = self.telemetry.att_diff[0] if self.telemetry else math.nan
        return (f"{self.session.n.imu} IMU samples ({self.proto.imu_type or 'none yet'}), mode {e.mode}, "
                f"roll {r:.1f}° pitch {p:.1f}° yaw {y:.1f}°, diff to autopilot {diff:.2f}°")

    def summary_line(self) -> str:
        n, sn = self.n, self.session.n
        st = self.est.stats
        sent = ", ".join(f"{v} {k}" for k, v in sorted(n.sent.items()))
        return (f"stopped ({self.stop_reason}): {sn.imu} IMU samples ({self.proto.imu_type or 'none'}), "
                f"sent {sent or 'nothing'}; skipped {st['skipped_nonfinite']} non-finite, "
                f"{st['skipped_saturated']} saturated, {st['skipped_time']} out-of-order samples; "
                f"{n.bad_packets} bad packets, {n.unsigned_rejected} unsigned rejected, {n.other_system} from other "
                f"systems; {n.link_gaps} link gaps (longest {n.longest_gap_s:.1f} s), {n.link_errors} link errors, "
                f"{st['imu_gaps']} IMU time jumps, "
                f"{sn.reboots} reboots, {st['gnss']} GNSS velocities ({st['gnss_updates']} used), "
                f"{self.proto.requests} stream requests, {n.warnings} warnings"
                + (f"; CAN: {self.decoder.stats.describe()}" if self.decoder is not None else ""))


def run_service(cfg: RunConfig, params: Params) -> int:
    svc = LiveService(cfg, params)
    svc.open()
    return svc.run()
