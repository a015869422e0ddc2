"""The autopilot session protocol: which streams and parameters mav-ahrs asks for, how it picks the IMU message,
who it is on the link.  MAVLink numbers appear here once, by name."""
from __future__ import annotations

from ..io.mavmsg import IMU_MSG_IDS
from ..vehicle import VEHICLE_PARAMS

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_DATA_STREAM_RAW_SENSORS = 1
MAV_RESULT_ACCEPTED = 0
MSG_ID_GPS_RAW_INT = 24
GNSS_INTERVAL_US = 200_000  # GPS_RAW_INT at 5 Hz for the GNSS-compensated δf rows (option gnss_accel)
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_SEVERITY_WARNING = 4
STATUSTEXT_LEN = 50
FALLBACK_ORDER = ("HIGHRES_IMU", "SCALED_IMU", "RAW_IMU")  # imu_message auto: tried in this order
RAW_SENSOR_STREAM = ("RAW_IMU", "SCALED_IMU2")  # streamed by REQUEST_DATA_STREAM RAW_SENSORS on old firmware


def is_autopilot_heartbeat(msg) -> bool:
    """A HEARTBEAT from an autopilot (not a ground station or another companion computer)."""
    return msg.autopilot != MAV_AUTOPILOT_INVALID and msg.type not in (MAV_TYPE_GCS, MAV_TYPE_ONBOARD_CONTROLLER)


class AutopilotProtocol:
    """Stream and parameter requests to one autopilot, and the choice of IMU message (``auto``: fall back along
    ``FALLBACK_ORDER`` when one is refused or does not come)."""

    def __init__(self, imu_message: str, imu_rate_hz: float, want_gnss: bool, log):
        self.imu_rate_hz = imu_rate_hz
        self.want_gnss = want_gnss
        self.log = log
        self.imu_type: str | None = None if imu_message == "auto" else imu_message
        self.candidates = list(FALLBACK_ORDER) if imu_message == "auto" else [imu_message]
        self.cand_idx = 0
        self.target_system = 0
        self.target_component = 1
        self.requests = 0
        self.last_request_wall = -1e9
        self.said_refused = False

    def request_streams(self, mav, now: float) -> None:
        """Ask for the IMU stream (and GPS_RAW_INT with gnss_accel) and for the vehicle's parameters."""
        ts, tc = self.target_system, self.target_component
        name = self.imu_type or self.candidates[self.cand_idx]  # the message in use, once one has come
        mav.command_long_send(ts, tc, MAV_CMD_SET_MESSAGE_INTERVAL, 0, IMU_MSG_IDS[name],
                              int(1e6 / self.imu_rate_hz), 0, 0, 0, 0, 0)
        if name in RAW_SENSOR_STREAM:
            mav.request_data_stream_send(ts, tc, MAV_DATA_STREAM_RAW_SENSORS, int(round(self.imu_rate_hz)), 1)
        if self.want_gnss:
            mav.command_long_send(ts, tc, MAV_CMD_SET_MESSAGE_INTERVAL, 0, MSG_ID_GPS_RAW_INT, GNSS_INTERVAL_US,
                                  0, 0, 0, 0, 0)
        for pname in VEHICLE_PARAMS:
            mav.param_request_read_send(ts, tc, pname.encode(), -1)
        self.last_request_wall = now
        self.requests += 1

    def heartbeat(self, mav):
        return mav.heartbeat_encode(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE, 3)

    def accepts_imu(self, kind: str) -> bool:
        """True for the IMU message in use (``auto``: the first candidate that arrives becomes it)."""
        if self.imu_type is None:
            if kind not in self.candidates:
                return False
            self.imu_type = kind
            self.cand_idx = self.candidates.index(kind)  # it may be an earlier candidate than the one last asked
            # for (it came late): the requests from now on ask for it (a rebooted autopilot was asked for the
            # fallback, streamed that, and the service took none of it)
            self.log(f"using {kind}")
        return kind == self.imu_type

    def on_ack(self, msg) -> bool:
        """COMMAND_ACK: True when a refused IMU stream made us move to the next candidate (ask again)."""
        if msg.command == MAV_CMD_SET_MESSAGE_INTERVAL and msg.result != MAV_RESULT_ACCEPTED:
            if self.imu_type is None:
                return self.next_candidate(f"SET_MESSAGE_INTERVAL refused (result {msg.result})")
            if not self.said_refused and len(self.candidates) == 1:
                self.said_refused = True
                self.log(f"the autopilot refused to stream {self.imu_type} (SET_MESSAGE_INTERVAL result "
                         f"{msg.result}): try --imu-message auto, or another message")
        return False

    def next_candidate(self, why: str) -> bool:
        if self.cand_idx + 1 < len(self.candidates):
            self.cand_idx += 1
            self.log(f"{why}; asking for {self.candidates[self.cand_idx]} instead")
            return True
        return False
