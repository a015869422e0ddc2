"""A simulated autopilot: streams the simulator's IMU over MAVLink as ArduPilot would.

It sends HEARTBEAT (1 Hz), ATTITUDE (its own Mahony estimate, 10 Hz), SIMSTATE (the truth, 10 Hz, as SITL does),
and the IMU messages it was asked for (MAV_CMD_SET_MESSAGE_INTERVAL, answered with COMMAND_ACK, or
REQUEST_DATA_STREAM for RAW_SENSORS); PARAM_VALUE for PARAM_REQUEST_READ of COMPASS_DEC, COMPASS_AUTODEC,
AHRS_TRIM_X/Y, and AHRS_EKF_TYPE / EK3_MAG_M_NSE at ArduPilot's defaults (3, 0.05 gauss).  With a trim, ATTITUDE
and SIMSTATE are the vehicle's attitude (board ⊗ trim⁻¹), as ArduPilot's.  Units as ArduPilot
sends them: HIGHRES_IMU in SI and gauss, SCALED_IMU*/RAW_IMU in mG, mrad/s, mgauss.

Faults for tests: a silent link, a reboot (time_boot_ms restarts, streams must be asked for again), garbage bytes,
packets with a bad CRC, traffic from another system, NaN fields.  Every loop is bounded by the scenario duration.
"""
from __future__ import annotations

import random
import time
from dataclasses import dataclass, field

import numpy as np

from ..conventions import GRAVITY_M_S2
from ..core.quat import quat_conj, quat_from_euler, quat_mul, quat_to_euler
from ..io.mavmsg import IMU_MSG_IDS as IMU_IDS
from ..io.mavmsg import param_name
from .logs import BOOT_OFFSET_S, autopilot_estimate, gnss_rows, gps_raw_int
from .sensors import SimData


@dataclass
class Faults:
    silence_at_s: float | None = None  # sim time (s from start) at which the link goes silent
    silence_for_s: float = 5.0
    reboot_at_s: float | None = None  # sim time of a reboot
    garbage_every: int = 0  # every N IMU samples: random bytes, a bad-CRC packet
    other_system_every: int = 0  # every N IMU samples: an IMU message from system 77
    nan_every: int = 0  # every N IMU samples: an IMU message with NaN fields (HIGHRES_IMU only)
    bad_fields_every: int = 0  # every N IMU samples: valid packets with hostile fields (ATTITUDE yaw inf / roll
    # 1e30, PARAM_VALUE COMPASS_DEC NaN / 1e30, AHRS_TRIM_X 3 rad, EK3_MAG_M_NSE 1e30, AHRS_EKF_TYPE NaN, GPS_RAW_INT
    # off the globe at 900 m/s)


@dataclass
class AutopilotStats:
    sent: dict = field(default_factory=dict)
    requests: list = field(default_factory=list)
    reboots: int = 0


class SimAutopilot:
    def __init__(self, sim: SimData, conn, system_id: int = 1, speed: float = 1.0,
                 supported=("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU"),
                 faults: Faults | None = None, seed: int = 0, log=print, trim_deg=(0.0, 0.0), autodec: bool = False):
        self.sim = sim
        self.conn = conn
        self.mav = conn.mav
        from ..io.mavconn import mavutil

        self.ml = mavutil().mavlink  # constants
        self.mav.srcSystem = system_id
        self.mav.srcComponent = 1
        self.system_id = system_id
        self.speed = max(speed, 1e-3)
        self.supported = set(supported)
        self.faults = faults or Faults()
        self.rng = random.Random(seed)
        self.log = log
        self.stats = AutopilotStats()
        self.intervals: dict[int, float] = {}  # msg id -> interval s
        self.last_sent: dict[int, float] = {}
        self.boot_t0 = sim.t_imu_s[0] - BOOT_OFFSET_S  # sim time at which the autopilot booted
        self.trim_rad = tuple(float(np.radians(v)) for v in trim_deg)
        # the parameters it answers (rad for the angles), in index order
        self.params = {"COMPASS_DEC": 0.0 if autodec else float(sim.declination_rad),
                       "COMPASS_AUTODEC": 1.0 if autodec else 0.0,
                       "AHRS_TRIM_X": self.trim_rad[0], "AHRS_TRIM_Y": self.trim_rad[1],
                       "AHRS_EKF_TYPE": 3.0, "EK3_MAG_M_NSE": 0.05}
        q_trim_inv = quat_conj(quat_from_euler(self.trim_rad[0], self.trim_rad[1], 0.0))
        q_ap = autopilot_estimate(sim)
        self.euler_ap = quat_to_euler(quat_mul(q_ap, q_trim_inv))  # the vehicle's attitude, as ArduPilot's ATTITUDE
        et = sim.euler_true_rad
        self.euler_true = quat_to_euler(quat_mul(quat_from_euler(et[:, 0], et[:, 1], et[:, 2]), q_trim_inv))
        self.mag_idx = set(np.searchsorted(sim.t_imu_s, sim.t_mag_s).tolist())
        self.last_mag = sim.mag_gauss[0]
        self._mag_iter = iter(sim.mag_gauss)
        self.answer_params = True  # False: an autopilot that never answers PARAM_REQUEST_READ (--no-params)
        self.gnss = gnss_rows(sim)  # IMU index -> GNSS report, sent as GPS_RAW_INT (5 Hz, as ArduPilot streams it)

    # ------------------------------------------------------------------ helpers
    def _count(self, name):
        self.stats.sent[name] = self.stats.sent.get(name, 0) + 1

    def _send(self, msg):
        self.conn.mav.send(msg)
        self._count(msg.get_type())

    def _boot_s(self, t_sim):
        return t_sim - self.boot_t0

    # ------------------------------------------------------------------ requests
    def _handle(self, msg, t_sim):
        m = self.mav
        kind = msg.get_type()
        if kind == "COMMAND_LONG" and msg.command == self.ml.MAV_CMD_SET_MESSAGE_INTERVAL:
            mid = int(msg.param1)
            name = next((k for k, v in IMU_IDS.items() if v == mid), None)
            ok = name is None or name in self.supported
            if ok:
                if msg.param2 < 0:
                    self.intervals.pop(mid, None)
                else:
                    self.intervals[mid] = (msg.param2 * 1e-6) if msg.param2 > 0 else 0.02
            self.stats.requests.append(("SET_MESSAGE_INTERVAL", mid, msg.param2, ok))
            result = self.ml.MAV_RESULT_ACCEPTED if ok else self.ml.MAV_RESULT_DENIED
            self._send(m.command_ack_encode(msg.command, result, progress=0, result_param2=0,
                                            target_system=msg.get_srcSystem(),
                                            target_component=msg.get_srcComponent()))
        elif kind == "REQUEST_DATA_STREAM":
            if msg.req_stream_id in (self.ml.MAV_DATA_STREAM_ALL, self.ml.MAV_DATA_STREAM_RAW_SENSORS):
                for name in ("RAW_IMU", "SCALED_IMU2"):
                    if name in self.supported:
                        if msg.start_stop and msg.req_message_rate > 0:
                            self.intervals[IMU_IDS[name]] = 1.0 / msg.req_message_rate
                        else:
                            self.intervals.pop(IMU_IDS[name], None)
            self.stats.requests.append(("REQUEST_DATA_STREAM", msg.req_stream_id, msg.req_message_rate, True))
        elif kind == "PARAM_REQUEST_READ" and self.answer_params:
            name = param_name(msg) if msg.param_index < 0 else ("COMPASS_DEC" if msg.param_index == 0 else "")
            if name in self.params:
                self._send(m.param_value_encode(name.encode(), self.params[name], self.ml.MAV_PARAM_TYPE_REAL32,
                                                len(self.params), list(self.params).index(name)))

    def _silent(self, t_sim) -> bool:
        f = self.faults
        rel = t_sim - self.sim.t_imu_s[0]
        return f.silence_at_s is not None and f.silence_at_s <= rel < f.silence_at_s + f.silence_for_s

    def _poll(self, t_sim) -> int:
        """Answer what the ground station sent; returns how many messages were handled."""
        n = 0
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                return n
            if msg.get_type() != "BAD_DATA" and not self._silent(t_sim):  # a silent link answers nothing
                self._handle(msg, t_sim)
                n += 1

    def wait_for_gcs(self, timeout_s: float) -> bool:
        """Send only heartbeats (1 Hz) until a ground station speaks, at most ``timeout_s`` wall seconds; the
        simulation's clock starts after that, so a slow client misses none of it.  Returns whether one spoke."""
        t0 = self.sim.t_imu_s[0]
        end = time.monotonic() + timeout_s
        next_hb = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 1.0
                self._send(self.mav.heartbeat_encode(self.ml.MAV_TYPE_QUADROTOR, self.ml.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                     0x81, 0, self.ml.MAV_STATE_ACTIVE, 3))
            if self._poll(t0):
                return True
            time.sleep(0.01)
        return False

    # ------------------------------------------------------------------ streaming
    def _imu_msg(self, name, i, t_sim, nan=False):
        m = self.mav
        g, a, mg = self.sim.gyr_rad_s[i], self.sim.acc_m_s2[i], self.last_mag
        tb = self._boot_s(t_sim)
        if name == "HIGHRES_IMU":
            vals = [*a, *g, *mg]
            if nan:
                vals[0] = float("nan")
                vals[4] = float("inf")
            return m.highres_imu_encode(int(round(tb * 1e6)), *vals, 1013.0, 0.0, 0.0, 25.0,
                                        0x3F | (0x1C0 if i in self.mag_idx else 0), 0)
        acc_mg = [int(np.clip(round(v / GRAVITY_M_S2 * 1000.0), -32768, 32767)) for v in a]
        gyr = [int(np.clip(round(v * 1000.0), -32768, 32767)) for v in g]
        mag = [int(np.clip(round(v * 1000.0), -32768, 32767)) for v in mg]
        if name == "RAW_IMU":
            return m.raw_imu_encode(int(round(tb * 1e6)), *acc_mg, *gyr, *mag)
        enc = {"SCALED_IMU": m.scaled_imu_encode, "SCALED_IMU2": m.scaled_imu2_encode,
               "SCALED_IMU3": m.scaled_imu3_encode}[name]
        return enc(int(round(tb * 1e3)), *acc_mg, *gyr, *mag)

    def _inject_faults(self, i):
        f = self.faults
        m = self.mav
        if f.garbage_every and i % f.garbage_every == 0:
            self.conn.write(bytes(self.rng.getrandbits(8) for _ in range(40)))
            hb = m.heartbeat_encode(self.ml.MAV_TYPE_QUADROTOR, self.ml.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3)
            pkt = bytearray(hb.pack(m))
            pkt[-1] ^= 0xFF  # bad CRC
            self.conn.write(bytes(pkt))
            self._count("GARBAGE")
        if f.bad_fields_every and i % f.bad_fields_every == 0:
            tb = int(round(self._boot_s(self.sim.t_imu_s[i]) * 1e3))
            inf, nan = float("inf"), float("nan")
            self._send(m.attitude_encode(tb, 0.0, 0.0, inf, 0.0, 0.0, 0.0))
            self._send(m.attitude_encode(tb, 1e30, 0.0, 0.0, 0.0, 0.0, 0.0))
            self._send(m.param_value_encode(b"COMPASS_DEC", nan, 9, 0, 9))
            self._send(m.param_value_encode(b"COMPASS_DEC", 1e30, 9, 0, 9))
            self._send(m.param_value_encode(b"AHRS_TRIM_X", 3.0, 9, 0, 9))
            self._send(m.param_value_encode(b"EK3_MAG_M_NSE", 1e30, 9, 0, 9))
            self._send(m.param_value_encode(b"AHRS_EKF_TYPE", nan, 9, 0, 9))
            self._send(m.gps_raw_int_encode(tb * 1000, 3, 2_000_000_000, 2_100_000_000, 0, 100, 100, 65000, 1000,
                                            10))
            self._count("BAD_FIELDS")
        if f.other_system_every and i % f.other_system_every == 0:
            src = m.srcSystem
            m.srcSystem = 77
            self.conn.mav.send(m.highres_imu_encode(0, 50.0, 50.0, 50.0, 9.0, 9.0, 9.0, 1, 1, 1, 0, 0, 0, 0,
                                                    0x1FF, 0))
            m.srcSystem = src
            self._count("OTHER_SYSTEM")

    def run(self, max_wall_s: float | None = None) -> AutopilotStats:
        """Stream the whole simulation (paced at ``speed`` x real time).  Returns the statistics."""
        m = self.mav
        sim = self.sim
        t0 = sim.t_imu_s[0]
        wall0 = time.monotonic()
        next_hb = -1.0
        next_att = -1.0
        f = self.faults
        rebooted = False
        for i in range(sim.t_imu_s.size):
            t = sim.t_imu_s[i]
            if i in self.mag_idx:
                self.last_mag = next(self._mag_iter)
            target = wall0 + (t - t0) / self.speed
            while True:
                now = time.monotonic()
                if max_wall_s is not None and now - wall0 > max_wall_s:
                    return self.stats
                self._poll(t)
                if now >= target:
                    break
                time.sleep(min(target - now, 0.002))
            rel = t - t0
            if self._silent(t):
                continue
            if f.reboot_at_s is not None and not rebooted and rel >= f.reboot_at_s:
                rebooted = True
                self.stats.reboots += 1
                self.boot_t0 = t - 0.5  # booted half a second ago
                self.intervals.clear()
                self.last_sent.clear()
                self.log(f"sim-autopilot: reboot at {rel:.1f} s")
            if rel >= next_hb:
                next_hb = rel + 1.0
                self._send(m.heartbeat_encode(self.ml.MAV_TYPE_QUADROTOR, self.ml.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                              0x81, 0, self.ml.MAV_STATE_ACTIVE, 3))
            tb = self._boot_s(t)
            if rel >= next_att:
                next_att = rel + 0.1
                e = self.euler_ap[i]
                g = sim.gyr_rad_s[i]
                self._send(m.attitude_encode(int(round(tb * 1e3)), float(e[0]), float(e[1]), float(e[2]),
                                             float(g[0]), float(g[1]), float(g[2])))
                et = self.euler_true[i]
                a = sim.acc_m_s2[i]
                self._send(m.simstate_encode(float(et[0]), float(et[1]), float(et[2]), *map(float, a),
                                             *map(float, g), 0, 0))
            for name, mid in IMU_IDS.items():
                iv = self.intervals.get(mid)
                if iv is None:
                    continue
                last = self.last_sent.get(mid)
                if last is None or tb - last >= iv - 1e-6:
                    self.last_sent[mid] = tb
                    nan = name == "HIGHRES_IMU" and f.nan_every and i % f.nan_every == 0
                    self._send(self._imu_msg(name, i, t, nan=nan))
            if i in self.gnss:
                self._send(gps_raw_int(self.ml, tb, self.gnss[i]))
            self._inject_faults(i)
        return self.stats

