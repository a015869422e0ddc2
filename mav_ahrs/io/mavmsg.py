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


def field_problem(msg) -> str | None:
    """Why a message's fields cannot be used (non-finite, out of range), or None.  For the messages whose fields the
    session uses beyond the IMU ones (those the estimator checks itself: non-finite and saturated samples are
    skipped and counted there)."""
    kind = msg.get_type()
    if kind == "ATTITUDE":
        r, pch, y = msg.roll, msg.pitch, msg.yaw
        if not all(math.isfinite(x) for x in (r, pch, y)):
            return "ATTITUDE with a non-finite angle"
        if abs(r) > math.pi + _ANGLE_SLACK or abs(y) > 2 * math.pi + _ANGLE_SLACK or \
                abs(pch) > math.pi / 2 + _ANGLE_SLACK:
            return "ATTITUDE with an angle out of range"
    elif kind == "PARAM_VALUE":
        if not math.isfinite(msg.param_value):
            return "PARAM_VALUE with a non-finite value"
    elif kind == "GPS_RAW_INT":
        if msg.fix_type >= 3 and gps_raw_position_damaged(msg.lat, msg.lon):
            return "GPS_RAW_INT with a position out of range"
    return None


def events_from_msg(msg) -> list:
    """The session's events in one non-IMU MAVLink message (PARAM_VALUE, GPS_RAW_INT, ATTITUDE); fields that are
    non-finite or out of range (``field_problem``) are dropped.  IMU messages go through ``imu_sample_from_msg``
    (the caller picks the IMU stream)."""
    if field_problem(msg) is not None:
        return []
    kind = msg.get_type()
    if kind == "PARAM_VALUE":
        v = float(msg.param_value)
        return [ParamValue(param_name(msg), v)] if math.isfinite(v) else []
    if kind == "GPS_RAW_INT":
        if msg.fix_type < 3:
            return []
        out = []
        if valid_fix(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3):  # dated by its arrival (a tlog's record
            out.append(GpsFix(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,  # time; the receive time live)
                              float(getattr(msg, "_timestamp", math.nan) or math.nan)))
        v = gnss_velocity_from_msg(msg)
        if v is not None:
            out.append(GnssSample(v, None, speed_accuracy(getattr(msg, "vel_acc", 0))))  # stamped by the session
            #                                                                              with the IMU clock
        return out
    if kind == "ATTITUDE":
        vals = (msg.roll, msg.pitch, msg.yaw)
        if all(math.isfinite(x) for x in vals):
            return [AutopilotAttitude(msg.time_boot_ms * 1e-3, *map(float, vals))]
    return []
