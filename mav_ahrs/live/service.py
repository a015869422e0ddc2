"""``mav-ahrs run``: the estimator beside an autopilot, over MAVLink.

source (the autopilot's IMU stream) -> samples (``io.mavmsg``, SI, the sensor's own timestamps) -> ``Estimator``
(the same kernel as replay) -> sinks: ATTITUDE_QUATERNION, NAMED_VALUE_FLOAT, STATUSTEXT to the autopilot link and
every ``--out``, plus the optional CSV and tlog recording.

Telemetry names (NAMED_VALUE_FLOAT, at ``telemetry_rate_hz``), see README:
  AHRS_MODE  adaptive mode (-1 align, 0 non-acc, 1 low-acc, 2 high-acc)     AHRS_ALPHA dynamic scalar α, m/s²
  AHRS_GBX/Y/Z gyro bias estimate, rad/s                                       AHRS_HSTD  heading 1σ, deg
  AHRS_DATT  attitude difference to the autopilot's ATTITUDE, deg (total)    AHRS_DYAW  its yaw part, deg
  AHRS_SKIP  samples skipped so far (non-finite, saturated, time order)       AHRS_GAPS  link gaps so far
  AHRS_GNSS  1 while the δf rows are GNSS-aided (option gnss_accel), else 0
"""
from __future__ import annotations

import hashlib
import math
import signal
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path

from ..core import layout as L
from ..errors import MavAhrsError
from ..estimator import Estimator
from ..io.mavmsg import IMU_MESSAGES, IMU_MSG_IDS, gnss_velocity_from_msg, imu_sample_from_msg, param_name
from ..params import Params
from .config import RunConfig

FALLBACK_ORDER = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")
REBOOT_BACKSTEP_S = 1.0  # IMU time going back by more than this is an autopilot reboot


def signing_key(cfg: RunConfig) -> bytes | None:
    """The 32-byte MAVLink 2 key: from a key file (32 raw bytes or 64 hex digits) or SHA-256 of a passphrase."""
    if cfg.signing_key_file:
        p = Path(cfg.signing_key_file)
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise MavAhrsError(f"signing key file {p}: {e.strerror}: give a readable 32-byte key file") from None
        text = raw.strip()
        if len(raw) == 32:
            return raw
        try:
            key = bytes.fromhex(text.decode())
        except (ValueError, UnicodeDecodeError):
            key = b""
        if len(key) != 32:
            raise MavAhrsError(f"signing key file {p}: expected 32 raw bytes or 64 hex digits, got {len(raw)} bytes")
        return key
    if cfg.signing_passphrase:
        return hashlib.sha256(cfg.signing_passphrase.encode("utf-8")).digest()
    return None


def open_link(conn: str, role: str, component_id: int, key: bytes | None, allow_unsigned: bool):
    """Open a pymavlink connection; failures become one-line errors (exit 2)."""
    from ..io.mavconn import mavutil

    try:
        m = mavutil().mavlink_connection(conn, source_system=255, source_component=component_id,
                                       robust_parsing=True, autoreconnect=True, retries=2)
    except ImportError as e:
        raise MavAhrsError(f"{role} {conn}: {e}: install pyserial for serial links (pip install pyserial)") from None
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        hint = ("another program (MAVProxy, mavlink-router, a second mav-ahrs) holds the port: stop it or pick "
                "another" if "in use" in reason.lower() else "check the connection string, device and permissions")
        raise MavAhrsError(f"cannot open {role} {conn}: {reason}: {hint}") from None
    except Exception as e:  # serial.SerialException and friends
        raise MavAhrsError(f"cannot open {role} {conn}: {e}: check the device and permissions") from None
    if key is not None:
        m.setup_signing(key, sign_outgoing=True,
                        allow_unsigned_callback=(lambda mav, msg_id: True) if allow_unsigned else None)
    return m


@dataclass
class Counters:
    imu: int = 0
    imu_by_type: dict = field(default_factory=dict)
    bad_packets: int = 0
    unsigned_rejected: int = 0
    other_system: int = 0
    skipped: int = 0
    gaps: int = 0
    longest_gap_s: float = 0.0
    reboots: int = 0
    link_errors: int = 0
    stream_requests: int = 0
    sent: dict = field(default_factory=dict)
    warnings: int = 0
    gnss: int = 0  # GPS_RAW_INT velocities passed to the estimator


class LiveService:
    def __init__(self, cfg: RunConfig, params: Params, log=None):
        self.cfg = cfg
        self.params = params
        self.log = log or (lambda s: print(s, flush=True))
        self.est = Estimator(params)
        self.n = Counters()
        self.stop_reason: str | None = None
        self.links = []
        self.master = None
        self.target_system = cfg.target_system
        self.target_component = 1
        self.imu_type: str | None = None if cfg.imu_message == "auto" else cfg.imu_message
        self.candidates = list(FALLBACK_ORDER) if cfg.imu_message == "auto" else [cfg.imu_message]
        self.cand_idx = 0
        self.declination_known = False
        self.decl_deadline = 0.0
        self.pending = []  # IMU samples buffered until the declination is known
        self.last_imu_wall = 0.0
        self.last_request_wall = -1e9
        self.last_msg_wall = None
        self.last_imu_t = None
        self.next_att_t = -1e18
        self.next_nvf_t = -1e18
        self.ap_att = None  # (time_boot_s, roll, pitch, yaw) of the autopilot's ATTITUDE
        self.att_diff = (float("nan"), float("nan"))
        self.last_warn_wall = -1e9
        self.record_f = None
        self.csv = None
        self.bus = None
        self.decoder = None
        self.mav = None
        self.stop_flag = {"sig": None}
        self.key = signing_key(cfg)

    # ------------------------------------------------------------------ links
    def open(self) -> None:
        c = self.cfg
        if c.can:
            from ..io.can import make_decoder, open_bus

            self.decoder = make_decoder(c.can_profile, c.can_node)
            self.bus = open_bus(c.can)
            self.links = []
            self.target_system = c.system_id
            self.declination_known = True  # no autopilot parameters on a CAN bus: the params' declination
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
        if c.can:
            from pymavlink.dialects.v20 import ardupilotmega as mavlink2

            self.mav = mavlink2.MAVLink(None, srcSystem=c.system_id, srcComponent=c.component_id)  # an encoder
            self._set_identity(c.system_id)
        else:
            self.mav = self.master.mav
            if c.target_system:
                self._set_identity(c.target_system)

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

    # ------------------------------------------------------------------ requests to the autopilot
    def request_streams(self, now: float) -> None:
        m = self.master.mav
        name = self.candidates[self.cand_idx]
        interval_us = int(1e6 / self.cfg.imu_rate_hz)
        m.command_long_send(self.target_system, self.target_component, 511, 0,  # MAV_CMD_SET_MESSAGE_INTERVAL
                            IMU_MSG_IDS[name], interval_us, 0, 0, 0, 0, 0)
        if name in ("RAW_IMU", "SCALED_IMU2"):
            m.request_data_stream_send(self.target_system, self.target_component, 1,  # MAV_DATA_STREAM_RAW_SENSORS
                                       int(round(self.cfg.imu_rate_hz)), 1)
        if self.params.options.gnss_accel:  # GPS_RAW_INT (id 24) at 5 Hz for the GNSS-compensated δf rows
            m.command_long_send(self.target_system, self.target_component, 511, 0, 24, 200_000, 0, 0, 0, 0, 0)
        m.param_request_read_send(self.target_system, self.target_component, b"COMPASS_DEC", -1)
        for name in (b"AHRS_TRIM_X", b"AHRS_TRIM_Y"):
            m.param_request_read_send(self.target_system, self.target_component, name, -1)
        self.last_request_wall = now
        self.n.stream_requests += 1

    def heartbeat(self) -> None:
        m = self.mav
        self.send(m.heartbeat_encode(18, 8, 0, 0, 4, 3))  # MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID

    # ------------------------------------------------------------------ message handling
    def handle(self, msg, now: float) -> None:
        kind = msg.get_type()
        if kind == "BAD_DATA":
            reason = str(getattr(msg, "reason", ""))
            if "signature" in reason.lower():
                self.n.unsigned_rejected += 1
            else:
                self.n.bad_packets += 1
            return
        src = msg.get_srcSystem()
        if self.target_system == 0:
            if kind == "HEARTBEAT" and msg.autopilot != 8 and msg.type not in (6, 18):  # not GCS / companion
                self.target_system = src
                self.target_component = msg.get_srcComponent()
                self._set_identity(src)
                self.log(f"mav-ahrs run: following autopilot system {src} component {self.target_component}")
                self.decl_deadline = now + self.cfg.declination_timeout_s
                self.request_streams(now)
            return
        if src != self.target_system:
            self.n.other_system += 1
            return
        if self.record_f is not None:
            self.record_f.write(struct.pack(">Q", int(time.time() * 1e6)) + msg.get_msgbuf())
        if self.last_msg_wall is not None:
            silent = now - self.last_msg_wall
            if silent > self.cfg.silence_report_s:
                self.n.gaps += 1
                self.n.longest_gap_s = max(self.n.longest_gap_s, silent)
                self.log(f"mav-ahrs run: link silent for {silent:.1f} s, data again")
        self.last_msg_wall = now
        if kind == "HEARTBEAT":
            if self.decl_deadline == 0.0:
                self.decl_deadline = now + self.cfg.declination_timeout_s
        elif kind == "PARAM_VALUE":
            pid = param_name(msg)
            if pid == "COMPASS_DEC" and math.isfinite(msg.param_value):
                if not self.declination_known:
                    self.log(f"mav-ahrs run: declination {math.degrees(msg.param_value):.2f}° from COMPASS_DEC")
                self.est.set_declination(float(msg.param_value))
                self.declination_known = True
            elif pid in ("AHRS_TRIM_X", "AHRS_TRIM_Y") and math.isfinite(msg.param_value):
                roll, pitch = self.est.trim_rad
                if pid == "AHRS_TRIM_X":
                    roll = float(msg.param_value)
                else:
                    pitch = float(msg.param_value)
                if (roll, pitch) != self.est.trim_rad:
                    self.log(f"mav-ahrs run: vehicle trim roll {math.degrees(roll):.2f}°, pitch "
                             f"{math.degrees(pitch):.2f}° from AHRS_TRIM_X/Y")
                    self.est.set_trim(roll, pitch)
        elif kind == "COMMAND_ACK":
            if msg.command == 511 and msg.result not in (0,) and self.imu_type is None:
                self._next_candidate(now, f"SET_MESSAGE_INTERVAL refused (result {msg.result})")
        elif kind == "ATTITUDE":
            tb = msg.time_boot_ms * 1e-3
            if self.ap_att is not None and tb < self.ap_att[0] - REBOOT_BACKSTEP_S:
                self.on_reboot(now, f"ATTITUDE time {self.ap_att[0]:.3f} -> {tb:.3f} s")
            self.ap_att = (tb, msg.roll, msg.pitch, msg.yaw)
        elif kind == "GPS_RAW_INT":
            v = gnss_velocity_from_msg(msg)
            if v is not None and self.last_imu_t is not None:
                self.n.gnss += 1
                # stamped with the IMU clock at arrival, queued behind the IMU samples already buffered
                self.pending.append(("gnss", self.last_imu_t, v))
                self.flush_pending(now)
        elif kind in IMU_MESSAGES:
            if self.imu_type is None:
                if kind not in self.candidates:
                    return
                self.imu_type = kind
                self.log(f"mav-ahrs run: using {kind}")
            if kind != self.imu_type:
                return
            self.on_imu(imu_sample_from_msg(msg), now)
        if self.cfg.forward and kind in self.cfg.forward:
            for link in self.links[1:]:
                link.write(msg.get_msgbuf())

    def _next_candidate(self, now: float, why: str) -> None:
        if self.cand_idx + 1 < len(self.candidates):
            self.cand_idx += 1
            self.log(f"mav-ahrs run: {why}; asking for {self.candidates[self.cand_idx]} instead")
            self.request_streams(now)

    def on_imu(self, s, now: float) -> None:
        self.last_imu_wall = now
        self.n.imu += 1
        if self.last_imu_t is not None and s.t_s < self.last_imu_t - REBOOT_BACKSTEP_S:
            self.on_reboot(now, f"IMU time {self.last_imu_t:.3f} -> {s.t_s:.3f} s")
        self.last_imu_t = s.t_s
        self.pending.append(s)
        self.flush_pending(now)

    def on_reboot(self, now: float, why: str) -> None:
        """The autopilot's (or the CAN sensor's) clock restarted: new alignment; over MAVLink the streams and
        COMPASS_DEC are asked for again at once."""
        self.n.reboots += 1
        self.log(f"mav-ahrs run: autopilot reboot detected ({why}): new alignment, streams asked for again")
        self.flush_pending(now, force=True)
        self.est.reset()
        self.last_imu_t = None
        self.next_att_t = self.next_nvf_t = -1e18
        if self.master is not None:  # a CAN sensor has no streams to ask for
            self.request_streams(now)

    def flush_pending(self, now: float, force: bool = False) -> None:
        """Feed the buffered samples once the declination is known (or its wait is over), so that every sample —
        the alignment's first ones included — sees the same declination as a replay of the recorded log."""
        if not self.pending or (not force and not self.declination_known and now < self.decl_deadline):
            return
        if not self.declination_known:
            self.log(f"mav-ahrs run: no COMPASS_DEC within {self.cfg.declination_timeout_s:g} s: declination "
                     f"{math.degrees(self.est.declination_rad):.2f}° from the params")
            self.declination_known = True
        pending, self.pending = self.pending, []
        for p in pending:
            self.feed(p)

    def feed(self, s) -> None:
        est = self.est
        if isinstance(s, tuple):  # ("gnss", IMU time of arrival, (v_N, v_E, v_D))
            est.update_gnss(s[1], s[2])
            return
        if s.mag_gauss is not None:
            est.update_mag(s.mag_gauss)
        st = est.update_imu(s.t_s, s.gyr_rad_s, s.acc_m_s2)
        if st < 0:
            self.n.skipped += 1
            return
        if self.csv is not None:
            self.csv.write(s.t_s, est.quaternion, est.s[L.S_MODE], est.s[L.S_ALPHA], est.gb, est.P[2, 2], st)
        if not est.aligned:
            return
        if s.t_s >= self.next_att_t:
            self.next_att_t = max(self.next_att_t + 1.0 / self.cfg.attitude_rate_hz, s.t_s - 0.5 / self.cfg.attitude_rate_hz)
            self.send_attitude(s.t_s)
        if s.t_s >= self.next_nvf_t:
            self.next_nvf_t = max(self.next_nvf_t + 1.0 / self.cfg.telemetry_rate_hz, s.t_s)
            self.send_telemetry(s.t_s)

    # ------------------------------------------------------------------ telemetry
    def send_attitude(self, t_s: float) -> None:
        m = self.mav
        q = self.est.q
        w = self.est.s[L.S_W:L.S_W + 3]
        self.send(m.attitude_quaternion_encode(int(round(t_s * 1e3)) & 0xFFFFFFFF, float(q[0]), float(q[1]),
                                               float(q[2]), float(q[3]), float(w[0]), float(w[1]), float(w[2]),
                                               [0.0, 0.0, 0.0, 0.0]))

    def _attitude_difference(self):
        if self.ap_att is None:
            return float("nan"), float("nan")
        from ..core.quat import quat_from_euler, quat_mul

        _, r, p, y = self.ap_att
        qa = quat_from_euler(r, p, y)
        q = self.est.q
        d = quat_mul(q, qa * [1, -1, -1, -1])
        total = math.degrees(2.0 * math.acos(min(1.0, abs(float(d[0])))))
        e = self.est.estimate()
        dyaw = math.degrees(math.remainder(e.yaw_rad - y, 2 * math.pi))
        return total, dyaw

    def send_telemetry(self, t_s: float) -> None:
        m = self.mav
        e = self.est
        tb = int(round(t_s * 1e3)) & 0xFFFFFFFF
        total, dyaw = self._attitude_difference()
        self.att_diff = (total, dyaw)
        values = [("AHRS_MODE", float(e.s[L.S_MODE])), ("AHRS_ALPHA", e.alpha_m_s2),
                  ("AHRS_GBX", float(e.gb[0])), ("AHRS_GBY", float(e.gb[1])), ("AHRS_GBZ", float(e.gb[2])),
                  ("AHRS_HSTD", math.degrees(math.sqrt(max(float(e.P[2, 2]), 0.0)))),
                  ("AHRS_DATT", total), ("AHRS_DYAW", dyaw),
                  ("AHRS_SKIP", float(self.n.skipped)), ("AHRS_GAPS", float(self.n.gaps)),
                  ("AHRS_GNSS", 1.0 if e.gnss_aided else 0.0)]
        for name, v in values:
            self.send(m.named_value_float_encode(tb, name.encode(), float(v)))
        now = time.monotonic()
        if (math.isfinite(total) and total > self.cfg.warn_threshold_deg
                and now - self.last_warn_wall >= self.cfg.warn_interval_s):
            self.last_warn_wall = now
            self.n.warnings += 1
            text = f"mav-ahrs: attitude differs from autopilot by {total:.1f} deg"
            self.send(m.statustext_encode(4, text.encode()[:50]))  # MAV_SEVERITY_WARNING

    # ------------------------------------------------------------------ main loop
    def run(self) -> int:
        c = self.cfg
        stop = {"sig": None}

        def on_signal(signum, frame):
            stop["sig"] = signal.Signals(signum).name

        import threading

        old = ({s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
               if threading.current_thread() is threading.main_thread() else {})
        self.stop_flag = stop
        start = time.monotonic()
        next_hb = start
        next_status = start + c.status_interval_s if c.status_interval_s > 0 else float("inf")
        if self.bus is not None:
            self.log(f"mav-ahrs run: reading {c.can_profile} IMU frames on CAN bus {c.can}")
        else:
            self.log(f"mav-ahrs run: waiting for an autopilot heartbeat on {c.master}"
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
                if self.target_system == 0 and c.heartbeat_timeout_s and now - start > c.heartbeat_timeout_s:
                    raise MavAhrsError(f"no autopilot heartbeat on {c.master} within {c.heartbeat_timeout_s:g} s: "
                                       f"check the link and the connection string")
                if now >= next_hb:
                    next_hb = now + 1.0 / c.heartbeat_rate_hz
                    if self.target_system:
                        self.heartbeat()
                if (self.master is not None and self.target_system
                        and now - max(self.last_imu_wall, self.last_request_wall) > c.imu_timeout_s):
                    if self.imu_type is None and self.last_request_wall > start - 1:
                        self._next_candidate(now, f"no {self.candidates[self.cand_idx]} within {c.imu_timeout_s:g} s")
                    self.request_streams(now)
                self.flush_pending(now)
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
            self.close()
        self.log(self.summary_line())
        return 0

    def _pump_mavlink(self) -> None:
        got = 0
        try:
            while got < 2000:
                msg = self.master.recv_msg()
                if msg is None:
                    break
                got += 1
                self.handle(msg, time.monotonic())
            if not got:
                self.master.select(0.005)
        except (OSError, EOFError) as e:  # a TCP autopilot went away, a serial adapter was unplugged, ...
            self._reopen_master(e)

    def _reopen_master(self, err) -> None:
        """Report a lost autopilot link and try to open it again (at most twice a second); never raise."""
        self.n.link_errors += 1
        if self.n.link_errors == 1 or self.n.link_errors % 20 == 0:
            self.log(f"mav-ahrs run: autopilot link {self.cfg.master} lost ({err}); reconnecting")
        time.sleep(0.5)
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
        self.mav = m.mav
        self.log(f"mav-ahrs run: autopilot link {self.cfg.master} open again")
        if self.target_system:
            self.request_streams(time.monotonic())

    def _pump_can(self) -> None:
        import can

        for _ in range(2000):
            try:
                msg = self.bus.recv(timeout=0.005)
            except (can.CanError, OSError) as e:
                self.decoder.stats.bus_errors += 1
                self.log(f"mav-ahrs run: CAN bus error on {self.cfg.can}: {e}; reopening")
                self._reopen_bus()
                return
            if msg is None:
                return
            now = time.monotonic()
            if msg.is_error_frame:
                self.decoder.stats.error_frames += 1
                if self.decoder.stats.error_frames % 100 == 1:
                    self.log(f"mav-ahrs run: CAN error frame on {self.cfg.can} ({self.decoder.stats.error_frames} "
                             f"so far)")
                continue
            sample = self.decoder.feed(msg)
            if sample is not None:
                if self.imu_type is None:
                    self.imu_type = f"CAN {self.cfg.can_profile}"
                    self.log(f"mav-ahrs run: using {self.imu_type} IMU frames")
                self.on_imu(sample, now)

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
                self.log(f"mav-ahrs run: CAN bus {self.cfg.can} reopened")
                return
            except MavAhrsError as e:
                self.log(f"mav-ahrs run: {e}")

    def status_line(self) -> str:
        e = self.est.estimate()
        r, p, y = e.euler_deg
        return (f"mav-ahrs run: {self.n.imu} IMU samples ({self.imu_type or 'none yet'}), mode {e.mode}, "
                f"roll {r:.1f}° pitch {p:.1f}° yaw {y:.1f}°, diff to autopilot {self.att_diff[0]:.2f}°")

    def summary_line(self) -> str:
        n = self.n
        st = self.est.stats
        sent = ", ".join(f"{v} {k}" for k, v in sorted(n.sent.items()))
        return (f"mav-ahrs run: stopped ({self.stop_reason}): {n.imu} IMU samples ({self.imu_type or 'none'}), "
                f"sent {sent or 'nothing'}; skipped {st['skipped_nonfinite']} non-finite, "
                f"{st['skipped_saturated']} saturated, {st['skipped_time']} out-of-order samples; "
                f"{n.bad_packets} bad packets, {n.unsigned_rejected} unsigned rejected, {n.other_system} from other "
                f"systems; {n.gaps} link gaps (longest {n.longest_gap_s:.1f} s), {n.link_errors} link errors, "
                f"{st['gaps']} IMU time jumps, "
                f"{n.reboots} reboots, {n.gnss} GNSS velocities ({st['gnss_updates']} used), "
                f"{n.stream_requests} stream requests, {n.warnings} warnings"
                + (f"; CAN: {self.decoder.stats.describe()}" if self.decoder is not None else ""))


def run_service(cfg: RunConfig, params: Params) -> int:
    svc = LiveService(cfg, params)
    svc.open()
    return svc.run()
