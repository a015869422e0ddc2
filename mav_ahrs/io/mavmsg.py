"""MAVLink IMU messages -> SI samples (shared by log replay and the live service).

Units per message (pymavlink 2.4.50 / ArduPilot, see paper-notes):
* HIGHRES_IMU: m/s², rad/s, gauss (floats); ``time_usec``; ``fields_updated`` bits 0-2 acc, 3-5 gyro, 6-8 mag.
* SCALED_IMU / SCALED_IMU2 / SCALED_IMU3: int16 mG, mrad/s, mgauss; ``time_boot_ms``.
* RAW_IMU from ArduPilot: the same calibrated units as SCALED_IMU (not ADC counts); ``time_usec``.
"""
from __future__ import annotations

import math

from ..conventions import GRAVITY_M_S2
from ..samples import AutopilotAttitude, GnssSample, GpsFix, ImuSample, ParamValue

IMU_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
# the messages whose rates are int16 mrad/s: 32 767 mrad/s is the most they can say, so a rate at that limit is a
# saturated sample whatever the gyro's own range (1877 °/s, below a 2000 °/s gyro's); the estimator's range is the
# smaller of the two (``Estimator.limit_gyro_range``), the limit less half a unit so that 32 767 meets it exactly
INT16_IMU_MESSAGES = ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")
INT16_GYRO_LIMIT_RAD_S = 32.7665
IMU_MSG_IDS = {"HIGHRES_IMU": 105, "SCALED_IMU": 26, "SCALED_IMU2": 116, "SCALED_IMU3": 129, "RAW_IMU": 27}
MG_TO_M_S2 = GRAVITY_M_S2 / 1000.0
HIGHRES_MAG_BITS = (1 << 6) | (1 << 7) | (1 << 8)


def imu_sample_from_msg(msg) -> ImuSample | None:
    """Convert one MAVLink IMU message; None for other message types."""
    kind = msg.get_type()
    if kind == "HIGHRES_IMU":
        mag = (float(msg.xmag), float(msg.ymag), float(msg.zmag))
        updated = int(getattr(msg, "fields_updated", 0xFFFF))
        if updated and not (updated & HIGHRES_MAG_BITS):
            mag = None
        return ImuSample(msg.time_usec * 1e-6, (float(msg.xgyro), float(msg.ygyro), float(msg.zgyro)),
                         (float(msg.xacc), float(msg.yacc), float(msg.zacc)), mag)
    if kind in ("SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU"):
        t = msg.time_usec * 1e-6 if kind == "RAW_IMU" else msg.time_boot_ms * 1e-3
        mag = (msg.xmag * 1e-3, msg.ymag * 1e-3, msg.zmag * 1e-3)
        if mag == (0.0, 0.0, 0.0):
            mag = None  # no compass on this instance
        return ImuSample(t, (msg.xgyro * 1e-3, msg.ygyro * 1e-3, msg.zgyro * 1e-3),
                         (msg.xacc * MG_TO_M_S2, msg.yacc * MG_TO_M_S2, msg.zacc * MG_TO_M_S2), mag)
    return None


def param_name(msg) -> str:
    """PARAM_VALUE's param_id as text (pymavlink gives str or bytes, NUL-padded)."""
    pid = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode(errors="ignore")
    return pid.rstrip("\x00")


def gps_raw_velocity(vel_cm_s: int, cog_cdeg: int):
    """(v_N, v_E, v_D) m/s from GPS_RAW_INT's ``vel`` (cm/s) and ``cog`` (cdeg), v_D NaN (not in the message);
    None when unknown (65535) or not physics (a corrupted field).  Every reader of the message uses this."""
    if vel_cm_s == 65535 or cog_cdeg == 65535:
        return None  # unknown
    if vel_cm_s > MAX_GNSS_SPEED_CM_S or cog_cdeg > 36000:
        return None  # not physics (a corrupted field)
    v = vel_cm_s * 0.01
    cog = math.radians(cog_cdeg * 0.01)
    return v * math.cos(cog), v * math.sin(cog), math.nan


def gps_raw_position_damaged(lat_1e7: int, lon_1e7: int) -> bool:
    """GPS_RAW_INT's position off the globe: the whole message is damaged (``field_problem``)."""
    return abs(lat_1e7) > 900_000_000 or abs(lon_1e7) > 1_800_000_000


def gnss_velocity_from_msg(msg):
    """(v_N, v_E, v_D) m/s from GPS_RAW_INT / GPS2_RAW with a 3D fix (v_D NaN: not in the message), or None."""
    if msg.get_type() not in ("GPS_RAW_INT", "GPS2_RAW") or msg.fix_type < 3:
        return None
    return gps_raw_velocity(msg.vel, msg.cog)


MAX_GNSS_SPEED_CM_S = 20000  # 200 m/s: a GPS_RAW_INT vel above this (and not 65535, unknown) is not used
FIX_ALT_RANGE_M = (-1000.0, 100_000.0)  # a fix's altitude outside this is a damaged field


def valid_fix(lat_deg: float, lon_deg: float, alt_m: float = 0.0) -> bool:
    """A position usable as the first fix (declination, WMM): finite, on the globe, not 0/0 (no fix), an altitude
    in ``FIX_ALT_RANGE_M``.  The one check: every reader and the session's vehicle settings use it."""
    lo, hi = FIX_ALT_RANGE_M
    return (math.isfinite(lat_deg) and math.isfinite(lon_deg) and math.isfinite(alt_m) and abs(lat_deg) <= 90.0
            and abs(lon_deg) <= 180.0 and lo <= alt_m <= hi and (lat_deg != 0.0 or lon_deg != 0.0))


def velocity_ne(speed_m_s: float, course_deg: float) -> tuple[float, float]:
    """(v_N, v_E) m/s from a ground speed and a course over ground (dataflash GPS Spd, GCrs); NaN, NaN when either
    field is non-finite or not physics (the session skips a NaN velocity).  ``math`` throughout, so the pymavlink
    path and the fast reader give the same bits."""
    s, c = float(speed_m_s), float(course_deg)
    if not (math.isfinite(s) and math.isfinite(c) and 0.0 <= s <= MAX_GNSS_SPEED_CM_S * 0.01
            and -360.0 <= c <= 720.0):
        return math.nan, math.nan
    cog = math.radians(c)
    return s * math.cos(cog), s * math.sin(cog)


def speed_accuracy(vel_acc_mm_s) -> float:
    """GPS_RAW_INT ``vel_acc`` (mm/s, a MAVLink 2 extension; 0 or absent: unknown) -> m/s, NaN when unknown."""
    try:
        v = float(vel_acc_mm_s)
    except (TypeError, ValueError):
        return math.nan
    return v * 1e-3 if math.isfinite(v) and v > 0 else math.nan
_ANGLE_SLACK = 1e-3  # rad beyond ±π (roll, yaw) and ±π/2 (pitch) still taken as rounding


# One rule per message type, on plain field values: the pymavlink path (``field_problem``, ``events_from_msg``), the
# fast log readers (io/tlog_log.py, io/dataflash_log.py) and the live wire all call these, never their own copies.

def attitude_problem(roll_rad: float, pitch_rad: float, yaw_rad: float) -> str | None:
    """ATTITUDE: why its angles cannot be used (non-finite, out of range), or None."""
    if not all(math.isfinite(x) for x in (roll_rad, pitch_rad, yaw_rad)):
        return "ATTITUDE with a non-finite angle"
    if abs(roll_rad) > math.pi + _ANGLE_SLACK or abs(yaw_rad) > 2 * math.pi + _ANGLE_SLACK or \
            abs(pitch_rad) > math.pi / 2 + _ANGLE_SLACK:
        return "ATTITUDE with an angle out of range"
    return None


def param_value_events(name: str, value: float) -> list:
    """PARAM_VALUE: [ParamValue] when its value is finite, else []."""
    v = float(value)
    return [ParamValue(name, v)] if math.isfinite(v) else []


def gps_raw_int_events(fix_type: int, lat_1e7: int, lon_1e7: int, alt_mm: int, vel_cm_s: int, cog_cdeg: int,
                       vel_acc_mm_s, utc_s: float) -> list:
    """GPS_RAW_INT: the fix (when usable, dated ``utc_s``: a tlog's record time, the receive time live) and the
    velocity (stamped by the session with the IMU clock); [] without a 3-D fix or with a position off the globe
    (the whole message is damaged)."""
    if fix_type < 3 or gps_raw_position_damaged(lat_1e7, lon_1e7):
        return []
    out = []
    if valid_fix(lat_1e7 * 1e-7, lon_1e7 * 1e-7, alt_mm * 1e-3):
        out.append(GpsFix(lat_1e7 * 1e-7, lon_1e7 * 1e-7, alt_mm * 1e-3, utc_s))
    v = gps_raw_velocity(vel_cm_s, cog_cdeg)
    if v is not None:
        out.append(GnssSample(v, None, speed_accuracy(vel_acc_mm_s)))
    return out


def dataflash_gps_velocity(spd_m_s: float, gcrs_deg: float, vz_m_s: float) -> tuple[float, float, float]:
    """Dataflash GPS: (v_N, v_E, v_D) m/s from Spd, GCrs, VZ; NaN where a field is unusable (``velocity_ne``)."""
    vn, ve = velocity_ne(spd_m_s, gcrs_deg)
    vz = float(vz_m_s)
    return vn, ve, vz if math.isfinite(vz) else math.nan


def field_problem(msg) -> str | None:
    """Why a message's fields cannot be used (non-finite, out of range), or None.  For the messages whose fields the
    session uses beyond the IMU ones (those the estimator checks itself: non-finite and saturated samples are
    skipped and counted there)."""
    kind = msg.get_type()
    if kind == "ATTITUDE":
        return attitude_problem(msg.roll, msg.pitch, msg.yaw)
    if kind == "PARAM_VALUE":
        if not math.isfinite(msg.param_value):
            return "PARAM_VALUE with a non-finite value"
    elif kind == "GPS_RAW_INT":
        if msg.fix_type >= 3 and gps_raw_position_damaged(msg.lat, msg.lon):
            return "GPS_RAW_INT with a position out of range"
    return None


def events_from_msg(msg) -> list:
    """The session's events in one non-IMU MAVLink message (PARAM_VALUE, GPS_RAW_INT, ATTITUDE), by the rules
    above.  IMU messages go through ``imu_sample_from_msg`` (the caller picks the IMU stream)."""
    kind = msg.get_type()
    if kind == "PARAM_VALUE":
        return param_value_events(param_name(msg), msg.param_value)
    if kind == "GPS_RAW_INT":
        return gps_raw_int_events(msg.fix_type, msg.lat, msg.lon, msg.alt, msg.vel, msg.cog,
                                  getattr(msg, "vel_acc", 0), float(getattr(msg, "_timestamp", math.nan) or math.nan))
    if kind == "ATTITUDE":
        if attitude_problem(msg.roll, msg.pitch, msg.yaw) is None:
            return [AutopilotAttitude(msg.time_boot_ms * 1e-3, float(msg.roll), float(msg.pitch), float(msg.yaw))]
    return []
