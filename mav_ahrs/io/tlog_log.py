"""MAVLink telemetry (.tlog) logs into a ``SensorLog``: through pymavlink's mavlogfile (``_read_tlog``, the
reference) or the compiled reader (``_fast_tlog``, ``io.tlogfile``); ``io.mavlog.read_log`` chooses.

HIGHRES_IMU / SCALED_IMU* / RAW_IMU (``io.mavmsg``); truth SIMSTATE; estimate ATTITUDE (and AHRS2, ArduPilot's
DCM); PARAM_VALUE and GPS_RAW_INT at the IMU row they arrived before (arrival order, as live).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import LogError
from ..samples import (GnssSample, GpsFix, ParamValue, SensorLog,
                        events_on_kept_rows, first_copies, repeat_note)
from ..vehicle import VEHICLE_PARAMS, estimator_of
from .dataflash_log import _FIRMWARE_RE
from .mavlog import _reference
from .mavmsg import (HIGHRES_MAG_BITS, IMU_MESSAGES, INT16_GYRO_LIMIT_RAD_S, INT16_IMU_MESSAGES, MG_TO_M_S2,
                     events_from_msg, gps_raw_int_events, imu_sample_from_msg, param_value_events)


def _read_tlog(path: Path, imu_instance: int, progress) -> SensorLog:
    from .mavconn import mavutil

    conn = mavutil().mavlink_connection(str(path), robust_parsing=True, notimestamps=False)
    # which IMU message: HIGHRES_IMU if present, else SCALED_IMU{n}/RAW_IMU by instance
    prefer = ["HIGHRES_IMU", "RAW_IMU", "SCALED_IMU"] if imu_instance == 0 else [f"SCALED_IMU{imu_instance + 1}"]
    rows = {k: [] for k in IMU_MESSAGES}
    mags = {k: [] for k in IMU_MESSAGES}  # (row, mag) of each IMU message's own magnetometer fields
    att, sim = [], []
    bad = 0
    last_boot_ms = 0
    arrivals = []  # (rows seen of each IMU message, event): placed once the IMU message is chosen
    count = 0
    size = max(path.stat().st_size, 1)
    have_fix = False
    while True:
        m = conn.recv_msg()
        if m is None:
            break
        count += 1
        if progress is not None and count % 2000 == 0:
            progress(conn.f.tell() / size)
        kind = m.get_type()
        if kind == "BAD_DATA":
            bad += 1
            continue
        if kind in rows:
            smp = imu_sample_from_msg(m)
            if smp.mag_gauss is not None:
                mags[kind].append((len(rows[kind]),) + smp.mag_gauss)
            rows[kind].append((smp.t_s,) + smp.gyr_rad_s + smp.acc_m_s2)
        elif kind == "ATTITUDE":
            last_boot_ms = m.time_boot_ms
            att.append((m.time_boot_ms * 1e-3, m.roll, m.pitch, m.yaw))
        elif kind == "SIMSTATE":
            # SIMSTATE has no time field: stamp it with the latest autopilot boot time seen
            sim.append((last_boot_ms * 1e-3, m.roll, m.pitch, m.yaw))
        elif kind in ("PARAM_VALUE", "GPS_RAW_INT"):
            seen = {k: len(v) for k, v in rows.items()}
            for ev in events_from_msg(m):
                if isinstance(ev, GpsFix):
                    if have_fix:
                        continue  # the first fix is the one COMPASS_AUTODEC uses
                    have_fix = True
                elif isinstance(ev, ParamValue) and ev.name not in VEHICLE_PARAMS:
                    continue
                arrivals.append((seen, ev))
    chosen = next((k for k in prefer if rows.get(k)), None)
    if chosen is None:
        have = [k for k in IMU_MESSAGES if rows[k]]
        if imu_instance and have:
            raise LogError(f"log {path}: no {prefer[-1]} for --imu {imu_instance} (the log has "
                           f"{', '.join(have)}): give --imu 0")
        chosen = next(iter(have), prefer[0])
    imu_a = np.array(rows[chosen], dtype=float).reshape(-1, 7)
    n = imu_a.shape[0]
    mag_rows = np.full((n, 3), np.nan)
    has = np.zeros(n, dtype=bool)
    for r, *mg in mags[chosen]:
        mag_rows[r] = mg
        has[r] = True
    log = _tlog_log(path, chosen, imu_a, mag_rows, has, [(seen[chosen], ev) for seen, ev in arrivals], sim, att)
    log.bad_packets = bad  # RAW_IMU/HIGHRES_IMU time_usec and ATTITUDE time_boot_ms share ArduPilot's boot clock
    return log


TLOG_TYPES = IMU_MESSAGES + ("ATTITUDE", "SIMSTATE", "PARAM_VALUE", "GPS_RAW_INT", "AHRS2", "HEARTBEAT", "STATUSTEXT",
                             "AUTOPILOT_VERSION")


def _tlog_meta(f) -> dict:
    """Vehicle (HEARTBEAT type of the autopilot), firmware (AUTOPILOT_VERSION, or the STATUSTEXT banner)."""
    from .mavconn import mavutil

    mav = mavutil().mavlink
    meta = {"vehicle": "", "firmware": "", "autopilot_estimator": ""}
    hb = f.messages("HEARTBEAT")
    if hb.size:
        ap = hb[hb["autopilot"] != mav.MAV_AUTOPILOT_INVALID]  # not a ground station
        if ap.size:
            types, counts = np.unique(ap["type"], return_counts=True)
            t = int(types[np.argmax(counts)])
            name = mav.enums["MAV_TYPE"][t].name if t in mav.enums["MAV_TYPE"] else str(t)
            meta["vehicle"] = name.replace("MAV_TYPE_", "").replace("_", " ").lower()
    for text in f.messages("STATUSTEXT")["text"].tolist():
        s = text.split(b"\x00", 1)[0].decode(errors="replace")
        if _FIRMWARE_RE.match(s):
            meta["firmware"] = s
            break
    av = f.messages("AUTOPILOT_VERSION")
    if not meta["firmware"] and av.size:
        v = int(av["flight_sw_version"][0])
        meta["firmware"] = f"{v >> 24 & 0xFF}.{v >> 16 & 0xFF}.{v >> 8 & 0xFF}"
    return meta


def _tlog_imu(kind: str, m: np.ndarray):
    """IMU rows (N, 7) and magnetometer (N, 3) gauss with a 'has' mask, as ``mavmsg.imu_sample_from_msg``."""
    if kind == "HIGHRES_IMU":
        t = m["time_usec"].astype(np.float64) * 1e-6
        rows = np.column_stack([t] + [m[k].astype(np.float64) for k in
                                      ("xgyro", "ygyro", "zgyro", "xacc", "yacc", "zacc")])
        mag = np.column_stack([m[k].astype(np.float64) for k in ("xmag", "ymag", "zmag")])
        upd = m["fields_updated"].astype(np.int64)
        has = ~((upd != 0) & ((upd & HIGHRES_MAG_BITS) == 0))
        return rows, mag, has
    t = (m["time_usec"].astype(np.float64) * 1e-6 if kind == "RAW_IMU" else
         m["time_boot_ms"].astype(np.float64) * 1e-3)
    rows = np.column_stack([t] + [m[k].astype(np.float64) * 1e-3 for k in ("xgyro", "ygyro", "zgyro")]
                           + [m[k].astype(np.float64) * MG_TO_M_S2 for k in ("xacc", "yacc", "zacc")])
    mag = np.column_stack([m[k].astype(np.float64) * 1e-3 for k in ("xmag", "ymag", "zmag")])
    has = ~(mag == 0.0).all(axis=1)
    return rows, mag, has


def _fast_tlog(path: Path, imu_instance: int) -> SensorLog:
    from .tlogfile import TlogFile

    f = TlogFile(path, TLOG_TYPES)
    prefer = ["HIGHRES_IMU", "RAW_IMU", "SCALED_IMU"] if imu_instance == 0 else [f"SCALED_IMU{imu_instance + 1}"]
    chosen = next((k for k in prefer if f.count(k)), None)
    if chosen is None:
        have = [k for k in IMU_MESSAGES if f.count(k)]
        if imu_instance and have:
            raise LogError(f"log {path}: no {prefer[-1]} for --imu {imu_instance} (the log has "
                           f"{', '.join(have)}): give --imu 0")
        chosen = next(iter(have), prefer[0])
    m = f.messages(chosen)
    imu_ofs = f.offsets(chosen)
    imu_a, mag_a, has = _tlog_imu(chosen, m) if m.size else (np.zeros((0, 7)), np.zeros((0, 3)), np.zeros(0, bool))
    mag_rows = np.where(has[:, None], mag_a, np.nan)
    a = f.messages("ATTITUDE")
    att = np.column_stack([a["time_boot_ms"] * 1e-3] + [a[k].astype(np.float64) for k in ("roll", "pitch", "yaw")])
    s = f.messages("SIMSTATE")
    # SIMSTATE has no time field: the latest autopilot boot time seen before it (0 before any)
    k = np.searchsorted(f.offsets("ATTITUDE"), f.offsets("SIMSTATE")) - 1
    t_sim = np.where(k >= 0, a["time_boot_ms"][np.maximum(k, 0)] * 1e-3 if a.size else 0.0, 0.0)
    sim = np.column_stack([t_sim] + [s[k2].astype(np.float64) for k2 in ("roll", "pitch", "yaw")])
    events = []  # (file offset, event)
    pv = f.messages("PARAM_VALUE")
    all_params = {}
    for o, pid, v in zip(f.offsets("PARAM_VALUE"), pv["param_id"].tolist(), pv["param_value"].tolist()):
        name = pid.split(b"\x00", 1)[0].decode(errors="ignore")
        for ev in param_value_events(name, v):
            all_params.setdefault(name, ev.value)
            if name in VEHICLE_PARAMS:
                events.append((int(o), ev))
    gp = f.messages("GPS_RAW_INT")
    have_fix = False
    vel_acc = gp["vel_acc"].tolist() if gp.dtype.names and "vel_acc" in gp.dtype.names else [0] * gp.shape[0]
    for o, fix_type, lat, lon, alt, vel, cog, vacc in zip(f.offsets("GPS_RAW_INT"), *(gp[k2].tolist() for k2 in (
            "fix_type", "lat", "lon", "alt", "vel", "cog")), vel_acc):
        if fix_type < 3:
            continue
        utc = int.from_bytes(bytes(f._buf[o - 8:o]), "big") * 1e-6 if o >= 8 else math.nan  # the record's time
        for ev in gps_raw_int_events(fix_type, lat, lon, alt, vel, cog, vacc, utc):
            if isinstance(ev, GpsFix):
                if have_fix:
                    continue  # the first fix is the one COMPASS_AUTODEC uses (as the pymavlink path)
                have_fix = True
            events.append((int(o), ev))
    events.sort(key=lambda e: e[0])
    seen = np.searchsorted(imu_ofs, np.array([e[0] for e in events], dtype=np.int64))
    log = _tlog_log(path, chosen, imu_a, mag_rows, has, [(r, ev) for r, (_, ev) in zip(seen.tolist(), events)],
                    sim, att)
    log.corrupt_bytes = int(f.skipped_bytes)
    log.resyncs = int(f.resyncs)
    log.meta = _tlog_meta(f)
    log.meta["autopilot_estimator"] = estimator_of(all_params)
    hb = f.messages("HEARTBEAT")
    if hb.size and imu_a.shape[0]:
        from .phases import MAV_MODE_FLAG_SAFETY_ARMED, intervals

        ap = hb["autopilot"] != 8  # MAV_AUTOPILOT_INVALID: ground stations, companions
        k = np.searchsorted(imu_ofs, f.offsets("HEARTBEAT")[ap]) - 1
        t_hb = np.where(k >= 0, imu_a[np.clip(k, 0, None), 0], imu_a[0, 0])
        armed = (hb["base_mode"][ap] & MAV_MODE_FLAG_SAFETY_ARMED) != 0
        log.flight = intervals(t_hb, armed, float(imu_a[-1, 0]))
    a2 = f.messages("AHRS2")  # ArduPilot's DCM (no time field: the latest ATTITUDE time before it)
    if a2.size and a.size:
        k = np.searchsorted(f.offsets("ATTITUDE"), f.offsets("AHRS2")) - 1
        ok = k >= 0
        log.secondary = _reference("AHRS2", np.column_stack([a["time_boot_ms"][k[ok]] * 1e-3] + [
            a2[c][ok].astype(np.float64) for c in ("roll", "pitch", "yaw")]), deg=False)
    return log


def _tlog_log(path, chosen, imu_a, mag_rows, has, placed, sim, att) -> SensorLog:
    """A telemetry log's SensorLog from its IMU rows and its events, each with the number of IMU rows that arrived
    before it: a GNSS velocity is stamped with the IMU clock at arrival (the row before it, the session's rule),
    parameters and fixes become ``controls``."""
    notes = []
    keep = first_copies(np.column_stack([imu_a, np.where(has[:, None], mag_rows, np.nan)]))
    if not keep.all():  # a repeated chunk: its IMU rows go, and what arrived inside it moves to the rows kept
        placed = events_on_kept_rows(keep, placed, inside=lambda ev: isinstance(ev, GnssSample))
        notes.append(repeat_note(int(keep.size - keep.sum())))
        imu_a, mag_rows, has = imu_a[keep], mag_rows[keep], has[keep]
    n = imu_a.shape[0]
    t = imu_a[:, 0]
    gnss_rows = np.full((n, 5), np.nan)
    has_gnss = np.zeros(n, dtype=bool)
    controls = []
    for r, ev in placed:
        if isinstance(ev, GnssSample):
            if 0 < r < n:
                gnss_rows[r] = (t[r - 1],) + ev.vel_ned_m_s + (ev.speed_acc_m_s,)
                has_gnss[r] = True
        else:
            controls.append((r, ev))
    return SensorLog(path=str(path), kind="tlog", imu_source=chosen, mag_source=chosen + " (magnetometer fields)",
                     gyr_limit_rad_s=INT16_GYRO_LIMIT_RAD_S if chosen in INT16_IMU_MESSAGES else math.inf,
                     t_s=t, gyr_rad_s=imu_a[:, 1:4], acc_m_s2=imu_a[:, 4:7], mag_gauss=mag_rows, has_mag=has,
                     gnss=gnss_rows, has_gnss=has_gnss, controls=controls, notes=notes,
                     truth=_reference("SIMSTATE", sim, deg=False), autopilot=_reference("ATTITUDE", att, deg=False))
