"""ArduPilot dataflash (.bin) logs into a ``SensorLog``: through pymavlink's DFReader (``_read_dataflash``, the
reference) or the compiled reader (``_fast_dataflash``, ``io.dataflash``); ``io.mavlog.read_log`` chooses.

IMU (rad/s, m/s²) and MAG (milligauss, offsets applied) with ``TimeUS`` (Copter ≥ 3.4) or ``TimeMS`` (≤ 3.3);
several sensors come as an instance field ``I`` (4.x) or as IMU2/IMU3, MAG2/MAG3 messages (3.3).  Truth: SIM
(Roll/Pitch/Yaw deg, ArduPilot SITL); the autopilot's estimate: ATT (and AHR2, its DCM).  PARM records and the
first GPS fix become the log's ``controls`` (the session resolves COMPASS_DEC / AUTODEC / AHRS_TRIM, ``vehicle``).
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from ..samples import GpsFix, ParamValue, SensorLog, angle_spikes, gps_week_utc_s, time_spikes
from ..vehicle import VEHICLE_PARAMS, estimator_of
from .dataflash import FORMAT_TYPES
from .mavlog import _assemble, _reference, auto_imu_instances
from .mavmsg import dataflash_gps_velocity, valid_fix


def _time_s(m) -> float:
    us = getattr(m, "TimeUS", None)
    if us is not None:
        return us * 1e-6
    return m.TimeMS * 1e-3


def _read_dataflash(path: Path, instances: tuple, mag_instance: int, progress, auto: bool = False) -> SensorLog:
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path), zero_time_base=False)
    imu_names = {"IMU"} | {f"IMU{i + 1}" for i in instances if i > 0}
    mag_names = {"MAG"} | ({f"MAG{mag_instance + 1}"} if mag_instance > 0 else set())
    types = sorted(imu_names | mag_names | {"ATT", "SIM", "PARM", "GPS", "GPA"})
    imu_rows = {i: [] for i in instances}
    mag, att, sim, gnss = [], [], [], []
    gpa = {}  # TimeUS -> SAcc m/s
    controls = []  # (time s, ParamValue | GpsFix): placed on the IMU rows by time
    all_params = {}
    fix = None
    count = 0
    while True:
        m = r.recv_match(type=types)
        if m is None:
            break
        count += 1
        if progress is not None and count % 2000 == 0:
            progress(r.offset / max(r.data_len, 1))
        kind = m.get_type()
        try:
            if kind in imu_names:
                # instance field I, or the name in old logs (IMU2 is instance 1)
                inst = getattr(m, "I", 0 if kind == "IMU" else int(kind[3:]) - 1)
                if inst in imu_rows:
                    imu_rows[inst].append((_time_s(m), m.GyrX, m.GyrY, m.GyrZ, m.AccX, m.AccY, m.AccZ))
            elif kind in mag_names:
                inst = getattr(m, "I", 0 if kind == "MAG" else mag_instance)
                if mag_instance > 0 and kind == "MAG" and not hasattr(m, "I"):
                    continue
                if inst != mag_instance:
                    continue
                mag.append((_time_s(m), m.MagX * 1e-3, m.MagY * 1e-3, m.MagZ * 1e-3))  # milligauss -> gauss
            elif kind == "ATT":
                att.append((_time_s(m), m.Roll, m.Pitch, m.Yaw))
            elif kind == "SIM":
                sim.append((_time_s(m), m.Roll, m.Pitch, m.Yaw))
            elif kind == "PARM":
                all_params.setdefault(str(m.Name), float(m.Value))
                if str(m.Name) in VEHICLE_PARAMS:
                    t_parm = _time_s(m) if hasattr(m, "TimeUS") or hasattr(m, "TimeMS") else -math.inf
                    controls.append((t_parm, ParamValue(str(m.Name), float(m.Value))))
            elif kind == "GPA" and getattr(m, "I", 0) == 0 and hasattr(m, "SAcc") and hasattr(m, "TimeUS"):
                gpa[int(m.TimeUS)] = float(m.SAcc)
            elif kind == "GPS" and getattr(m, "I", 0) == 0 and getattr(m, "Status", 0) >= 3:
                # boot time: TimeUS, or T (ms) in old logs, where TimeMS is the GPS week time
                t_gps = m.TimeUS * 1e-6 if hasattr(m, "TimeUS") else (m.T * 1e-3 if hasattr(m, "T") else None)
                if fix is None and valid_fix(float(m.Lat), float(m.Lng), float(getattr(m, "Alt", 0.0))):
                    fix = GpsFix(float(m.Lat), float(m.Lng), float(getattr(m, "Alt", 0.0)),
                                 gps_week_utc_s(getattr(m, "GWk", 0), getattr(m, "GMS", 0)))
                    controls.append((t_gps if t_gps is not None else -math.inf, fix))
                if t_gps is not None:
                    gnss.append((t_gps, t_gps) + dataflash_gps_velocity(m.Spd, m.GCrs, m.VZ)
                                + (int(m.TimeUS) if hasattr(m, "TimeUS") else -1,))
        except AttributeError:
            continue  # a record whose format lacks the fields (corrupt FMT)
    gnss = [g[:5] + (gpa.get(g[5], math.nan),) for g in gnss]  # a GPA carries its GPS record's TimeUS
    imu_rows = {i: np.asarray(r, dtype=float).reshape(-1, 7) for i, r in imu_rows.items()}
    instances, why = _resolve_auto(instances, imu_rows, all_params, auto)
    log = _dataflash_log(path, instances, mag_instance, imu_rows, mag, att, sim, gnss, controls)
    _label_auto(log, why)
    return log


def _resolve_auto(instances, imu_rows, params, auto):
    """``--imu auto``: the instances the autopilot's estimator uses among those in the log (else as asked)."""
    if not auto:
        return instances, ""
    return auto_imu_instances(params, [i for i, r in imu_rows.items() if len(r)])


def _label_auto(log, why: str) -> None:
    if why:
        log.imu_source += f" (--imu auto: {why})"


def _dataflash_log(path, instances, mag_instance, imu_rows: dict, mag, att, sim, gnss, controls) -> SensorLog:
    """A dataflash log's SensorLog (both readers): the IMU instance asked for, or several averaged at their common
    timestamps, with the parameters and fixes ``controls`` (time s, event) placed on the IMU rows."""
    if len(instances) == 1:
        imu = imu_rows[instances[0]]
        imu_src = "IMU" + (f" instance {instances[0]}" if instances[0] else "")
    else:
        missing = [i for i in instances if not len(imu_rows[i])]
        imu = np.zeros((0, 7)) if missing else _average_imu_arrays(imu_rows, instances)
        imu_src = f"IMU instances {', '.join(map(str, instances))} averaged" + (
            f" (instance {', '.join(map(str, missing))} not in the log)" if missing else "")
    mag_src = "MAG" + (f" instance {mag_instance}" if mag_instance else "")
    log = _assemble(path, "dataflash", imu_src, mag_src, imu, mag, att, sim, deg=True, gnss=gnss)
    # a parameter or fix at time t applies from the first IMU row at or after t (the log's own clock)
    ts = np.array([c[0] for c in controls], dtype=float)
    rows = np.searchsorted(log.t_s, ts, side="left") if log.n_imu else np.zeros(len(controls), int)
    log.controls = sorted(((int(r), c[1]) for r, c in zip(rows, controls)), key=lambda rc: rc[0])
    return log


DATAFLASH_TYPES = ("IMU", "IMU2", "IMU3", "MAG", "MAG2", "MAG3", "ATT", "SIM", "PARM", "GPS", "GPA", "AHR2", "MSG",
                   "VER", "EV")
_FIRMWARE_RE = re.compile(r"^((?:Ardu|APM:)\w+|ArduPilot|PX4\w*|Rover|Blimp|AP_Periph)\s+V?\d[\w.\-]*")


def _vehicle_of(firmware: str) -> str:
    """'ArduCopter V4.7.0-dev (fb8f3488)' / 'APM:Copter V3.3' -> 'Copter'."""
    m = re.match(r"^(?:Ardu|APM:)(\w+)", firmware)
    return m.group(1) if m else firmware.split(" ")[0]


def _dataflash_meta(df, params: dict) -> dict:
    """Vehicle, firmware and the autopilot's estimator from VER / MSG / PARM records."""
    meta = {}
    if df.count("VER"):
        fws = df.columns("VER").get("FWS")
        if fws is not None and len(fws) and fws[0]:
            meta["firmware"] = str(fws[0])
    msgs = list(df.columns("MSG").get("Message", [])) if df.count("MSG") else []
    if "firmware" not in meta:
        meta["firmware"] = next((str(m) for m in msgs if _FIRMWARE_RE.match(str(m))), "")
    frame = next((str(m)[7:].strip() for m in msgs if str(m).startswith("Frame: ")), "")
    vehicle = _vehicle_of(meta["firmware"]) if meta["firmware"] else ""
    meta["vehicle"] = f"{vehicle} {frame}".strip()
    meta["autopilot_estimator"] = estimator_of(params)
    return meta


def _df_time_s(c) -> np.ndarray | None:
    names = c.dtype.names if isinstance(c, np.ndarray) else c
    if "TimeUS" in names:
        return c["TimeUS"] * 1e-6
    if "TimeMS" in names:
        return c["TimeMS"] * 1e-3
    return None


def _df_rows(df, name: str, cols: tuple, scale: float = 1.0) -> np.ndarray | None:
    """(N, 1 + len(cols)) float rows (time s first, then the columns x ``scale``) of one type, straight from its
    records (as ``DataflashLog.columns`` scales them), or None when the type or a column is missing."""
    f = df.formats.get(name)
    if f is None:
        return None
    names = f.dtype.names or ()
    if not ("TimeUS" in names or "TimeMS" in names) or any(k not in names for k in cols):
        return None
    n = df.count(name)
    out = np.empty((n, 1 + len(cols)))
    out[:, 0] = df.field(name, "TimeUS") * 1e-6 if "TimeUS" in names else df.field(name, "TimeMS") * 1e-3
    for j, k in enumerate(cols):
        mult = FORMAT_TYPES[f.format[names.index(k)]][1]
        out[:, 1 + j] = df.field(name, k)
        if mult is not None:
            out[:, 1 + j] /= 1.0 / mult  # as pymavlink: divide by 1/multiplier
        if scale != 1.0:
            out[:, 1 + j] *= scale
    return out


def _drop_time_spikes(rows, counter: list, angles: bool = False):
    """Rows (time first) without the samples whose timestamp is damaged (``samples.time_spikes``), and for a
    reference track (``angles``: roll, pitch, yaw deg) those whose angle is (``samples.angle_spikes``)."""
    if rows is None or len(rows) < 3:
        return rows
    bad = time_spikes(rows[:, 0])
    if angles:  # a non-finite angle is damaged too (and would make the spike test's wrap warn)
        fin = np.isfinite(rows[:, 1:4]).all(axis=1)
        bad |= ~fin
        bad[np.flatnonzero(fin)] |= angle_spikes(np.radians(rows[fin, 1:4]))
    if bad.any():
        counter[0] += int(bad.sum())
        return rows[~bad]
    return rows


def _average_imu_arrays(rows: dict, instances: tuple) -> np.ndarray:
    """The mean of several IMU instances' rows (t, gyr, acc) at the timestamps all of them have (a timestamp logged
    twice by one instance counts once)."""
    firsts = []
    for i in instances:
        _, first = np.unique(rows[i][:, 0], return_index=True)
        firsts.append(rows[i][np.sort(first)])
    common = firsts[0][:, 0]
    for r in firsts[1:]:
        common = np.intersect1d(common, r[:, 0])
    out = np.zeros((common.size, 7))
    out[:, 0] = common
    for r in firsts:
        sel = r[np.isin(r[:, 0], common)]
        sel = sel[np.argsort(sel[:, 0], kind="stable")]
        out[:, 1:] += sel[:, 1:] / len(instances)
    return out


def _fast_dataflash(path: Path, instances: tuple, mag_instance: int, auto: bool = False) -> SensorLog:
    from .dataflash import DataflashLog

    df = DataflashLog(path, DATAFLASH_TYPES)
    spikes = [0]
    imu_cols = ("GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ")
    imu_rows = {i: np.zeros((0, 7)) for i in instances}
    for name in ("IMU", "IMU2", "IMU3"):
        r = _df_rows(df, name, imu_cols)
        if r is None:
            continue
        names = df.formats[name].columns
        inst = (df.field(name, "I").astype(int) if "I" in names else
                np.full(len(r), 0 if name == "IMU" else int(name[3:]) - 1))
        for i in instances:
            sel = inst == i
            if sel.all() and not imu_rows[i].size:
                imu_rows[i] = _drop_time_spikes(r, spikes)
            elif sel.any():
                ri = _drop_time_spikes(r[sel], spikes)
                imu_rows[i] = np.concatenate([imu_rows[i], ri]) if imu_rows[i].size else ri
    mag = np.zeros((0, 4))
    for name in ("MAG", "MAG2", "MAG3"):
        r = _df_rows(df, name, ("MagX", "MagY", "MagZ"))
        if r is None:
            continue
        if "I" in df.formats[name].columns:
            keep = df.field(name, "I").astype(int) == mag_instance
        elif name == "MAG":
            keep = np.full(len(r), mag_instance == 0)
        else:
            keep = np.full(len(r), name == f"MAG{mag_instance + 1}")
        r = _drop_time_spikes(r[keep], spikes)
        r[:, 1:] *= 1e-3  # milligauss -> gauss (as the pymavlink path: value * 1e-3)
        mag = np.concatenate([mag, r]) if mag.size else r
    att = _drop_time_spikes(_df_rows(df, "ATT", ("Roll", "Pitch", "Yaw")), spikes, angles=True)
    sim = _drop_time_spikes(_df_rows(df, "SIM", ("Roll", "Pitch", "Yaw")), spikes, angles=True)
    controls = []
    c = df.columns("PARM")
    all_params = {}
    if c and "Name" in c and "Value" in c:
        t = _df_time_s(c)
        for k, (nm, v) in enumerate(zip(c["Name"], c["Value"])):
            all_params.setdefault(nm, float(v))
            if nm in VEHICLE_PARAMS:
                controls.append((float(t[k]) if t is not None else -math.inf, ParamValue(nm, float(v))))
    gnss = np.zeros((0, 6))
    c = df.columns("GPS")
    if c and all(k in c for k in ("Status", "Lat", "Lng", "Spd", "GCrs", "VZ")):
        ok = c["Status"] >= 3
        if "I" in c:
            ok &= c["I"] == 0
        t_gps = (c["TimeUS"] * 1e-6 if "TimeUS" in c else c["T"] * 1e-3 if "T" in c else None)
        idx = np.flatnonzero(ok)
        alt = c["Alt"] if "Alt" in c else np.zeros(c["Lat"].size)
        has_pos = np.array([valid_fix(float(a), float(b), float(h)) for a, b, h in
                            zip(c["Lat"][idx], c["Lng"][idx], alt[idx])], dtype=bool)
        if has_pos.any():
            k = idx[np.argmax(has_pos)]
            fix = GpsFix(float(c["Lat"][k]), float(c["Lng"][k]), float(c["Alt"][k]) if "Alt" in c else 0.0,
                         gps_week_utc_s(c["GWk"][k], c["GMS"][k]) if "GWk" in c and "GMS" in c else math.nan)
            controls.append((float(t_gps[k]) if t_gps is not None else -math.inf, fix))
        if t_gps is not None and idx.size:
            tg = t_gps[idx].astype(np.float64)
            ne = np.array([dataflash_gps_velocity(v, a, z) for v, a, z in zip(
                c["Spd"][idx].tolist(), c["GCrs"][idx].tolist(), c["VZ"][idx].tolist())],
                dtype=np.float64).reshape(-1, 3)  # the pymavlink path's rule, in math: same bits
            sacc = np.full(idx.size, np.nan)
            ca = df.columns("GPA")
            if ca and "SAcc" in ca and "TimeUS" in ca and "TimeUS" in c:  # a GPA carries its GPS record's TimeUS
                ia = np.flatnonzero(ca["I"] == 0) if "I" in ca else np.arange(ca["TimeUS"].size)
                ta = ca["TimeUS"][ia]
                order = np.argsort(ta, kind="stable")
                ta = ta[order]
                if ta.size:
                    k = np.clip(np.searchsorted(ta, c["TimeUS"][idx]), 0, ta.size - 1)
                    hit = ta[k] == c["TimeUS"][idx]
                    sacc = np.where(hit, ca["SAcc"][ia][order][k].astype(np.float64), np.nan)
            gnss = np.column_stack([tg, tg, ne, sacc])
            gnss = _drop_time_spikes(gnss, spikes)
    instances, why = _resolve_auto(instances, imu_rows, all_params, auto)
    log = _dataflash_log(path, instances, mag_instance, imu_rows, mag, att, sim, gnss, controls)
    _label_auto(log, why)
    log.corrupt_bytes = int(df.skipped_bytes)
    log.resyncs = 0
    log.meta = _dataflash_meta(df, all_params)
    log.secondary = _reference("AHR2", _drop_time_spikes(_df_rows(df, "AHR2", ("Roll", "Pitch", "Yaw")), spikes,
                                                         angles=True), deg=True)
    if spikes[0]:
        log.notes.append(f"dropped {spikes[0]} samples with a damaged timestamp or reference angle (a lone jump "
                         f"away and back)")
    if df.count("EV") and log.n_imu:
        from .phases import from_events

        ev_ids = df.field("EV", "Id")
        if "TimeUS" in df.formats["EV"].columns or "TimeMS" in df.formats["EV"].columns:
            t_ev = _df_rows(df, "EV", ())[:, 0]
        else:  # old logs: the time of the IMU record before the event in the file
            imu_name = next(n for n in ("IMU", "IMU2", "IMU3") if df.count(n))
            io_, it = df.offsets(imu_name), _df_rows(df, imu_name, ())[:, 0]
            k = np.clip(np.searchsorted(io_, df.offsets("EV")) - 1, 0, len(it) - 1)
            t_ev = it[k]
        log.flight = from_events(t_ev, ev_ids, float(np.nanmax(log.t_s)))
    if df.bad_formats:
        log.notes.append(f"ignored {df.bad_formats} damaged FMT records")
    return log
