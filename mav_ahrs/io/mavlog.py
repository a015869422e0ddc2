"""Read ArduPilot dataflash (.bin) and telemetry (.tlog) logs into SI sample arrays: with the compiled readers
(``io.dataflash``, ``io.tlogfile``; the default) or through pymavlink (``reader="pymavlink"``, the reference).

Dataflash: IMU (rad/s, m/s²) and MAG (milligauss, offsets applied) with ``TimeUS`` (Copter ≥ 3.4) or ``TimeMS``
(≤ 3.3); several sensors come as an instance field ``I`` (4.x) or as IMU2/IMU3, MAG2/MAG3 messages (3.3).
Truth: SIM (Roll/Pitch/Yaw deg, ArduPilot SITL); the autopilot's estimate: ATT.  PARM records and the first GPS
fix become the log's ``controls`` (the session resolves COMPASS_DEC / AUTODEC / AHRS_TRIM, ``vehicle``).
Telemetry: HIGHRES_IMU / SCALED_IMU* / RAW_IMU (``io.mavmsg``); truth SIMSTATE; estimate ATTITUDE; PARAM_VALUE and
GPS_RAW_INT at the IMU row they arrived before (arrival order, as live).
"""
from __future__ import annotations

import contextlib
import io
import math
import os
import re
from pathlib import Path

import numpy as np

from ..clock import clock_verdicts
from ..core.quat import wrap_pi
from ..errors import LogError
from ..samples import (GnssSample, GpsFix, ParamValue, Reference, SensorLog, angle_spikes, first_copies,
                       gps_week_utc_s, merge_onto_imu, repeat_note, segments_of, time_spikes)
from ..vehicle import VEHICLE_PARAMS, estimator_of
from .dataflash import FORMAT_TYPES
from .mavmsg import (HIGHRES_MAG_BITS, IMU_MESSAGES, MAX_GNSS_SPEED_CM_S, MG_TO_M_S2, events_from_msg,
                     imu_sample_from_msg, speed_accuracy, valid_fix, velocity_ne)


def _check_file(path: Path, kind: str | None = None) -> None:
    from .formats import ACCEPTED

    if not path.exists():
        raise LogError(f"log {path} not found: check the path")
    if path.is_dir():
        raise LogError(f"log {path} is a directory: give a log file ({ACCEPTED})")
    if path.stat().st_size == 0:
        raise LogError(f"log {path} is empty (0 bytes): nothing to replay")
    if (kind or path.suffix.lower().lstrip(".")) not in ("bin", "tlog", "ulg"):
        raise LogError(f"log {path}: unknown log type '{path.suffix}' (expected {ACCEPTED})")


class _Captured:
    text = ""


@contextlib.contextmanager
def _captured_output():
    """Capture what pymavlink prints about corrupt data (Python-level and C-level writes to fd 1/2)."""
    import sys
    import tempfile

    cap = _Captured()
    sys.stdout.flush()
    sys.stderr.flush()
    with tempfile.TemporaryFile(mode="w+b") as tmp:
        saved = []
        try:
            for fd in (1, 2):
                try:
                    saved.append((fd, os.dup(fd)))
                    os.dup2(tmp.fileno(), fd)
                except OSError:
                    pass
            buf = io.StringIO()
            with contextlib.redirect_stderr(buf), contextlib.redirect_stdout(buf):
                yield cap
        finally:
            for fd, old in saved:
                os.dup2(old, fd)
                os.close(old)
            tmp.seek(0)
            cap.text = tmp.read().decode(errors="replace") + buf.getvalue()


_SKIP_RE = re.compile(r"Skipped (\d+) bad bytes")


def _count_corrupt(text: str) -> int:
    n = sum(int(m) for m in _SKIP_RE.findall(text))
    n += text.count("bad header")
    return n


AUTO_IMU = "auto"  # the IMU(s) the autopilot's own estimator runs on (``auto_imu_instances``)


def is_auto_imu(imu_instance) -> bool:
    return isinstance(imu_instance, str) and imu_instance.strip().lower() == AUTO_IMU


def auto_imu_instances(params: dict, available) -> tuple[tuple, str]:
    """``--imu auto`` on a dataflash log: the IMU(s) the estimator behind ATT runs on, by the autopilot's parameters,
    and why.  EKF2 / EKF3 (AHRS_EKF_TYPE 2 / 3): one core per IMU of EKn_IMU_MASK, ATT from the primary core
    (EKn_PRIMARY, an index into the mask's IMUs).  Copter ≤ 3.4's EKF1 blends its first two IMUs, so both are
    averaged.  DCM, SITL and logs without parameters: the first IMU in the log."""
    avail = sorted(int(i) for i in available)
    est = estimator_of(params)
    if est == "EKF1" and 0 in avail and 1 in avail:
        return (0, 1), "EKF1 blends IMUs 0 and 1"
    if est in ("EKF2", "EKF3"):
        pre = "EK3_" if est == "EKF3" else "EK2_"
        mask = int(params.get(pre + "IMU_MASK", 3))
        lanes = [i for i in range(8) if mask >> i & 1 and i in avail]
        if lanes:
            k = min(max(int(params.get(pre + "PRIMARY", 0)), 0), len(lanes) - 1)
            return (lanes[k],), f"{est}'s primary core runs on IMU {lanes[k]}"
    first = avail[0] if avail else 0
    return (first,), f"{est or 'no estimator parameters'}: IMU {first}"


def imu_instances(imu_instance) -> tuple:
    """An instance number, a sequence of them, or a text like ``"0,1"`` -> a tuple of distinct instances."""
    if isinstance(imu_instance, str):
        try:
            vals = [int(v) for v in imu_instance.split(",") if v.strip()]
        except ValueError:
            vals = []
        if not vals or min(vals) < 0:
            raise LogError(f"IMU instance {imu_instance!r}: give an instance number or a comma list like 0,1")
        imu_instance = vals
    if isinstance(imu_instance, int):
        return (imu_instance,)
    return tuple(dict.fromkeys(int(v) for v in imu_instance))


READERS = ("fast", "pymavlink")


def read_log(path: str | os.PathLike, imu_instance=AUTO_IMU, mag_instance: int = 0, progress=None,
             reader: str = "fast", kind: str | None = None) -> SensorLog:
    """Read a .bin or .tlog file; ``imu_instance`` / ``mag_instance`` pick the sensor where several are logged
    (instance field I, or IMU2/MAG2 for instance 1 in old logs, SCALED_IMU2 for 1 in tlogs).  Several IMU
    instances (``(0, 1)`` or ``"0,1"``, dataflash only) are averaged sample by sample at their common timestamps:
    independent sensors' noise and vibration partly cancel (ArduPilot's EKF1 blends its IMUs the same way).
    ``"auto"`` (the default): on a dataflash log the IMU(s) the autopilot's own estimator uses
    (``auto_imu_instances``), elsewhere instance 0.

    ``reader``: ``fast`` (the project's compiled readers, ``io.dataflash`` / ``io.tlogfile``: resync on damage)
    or ``pymavlink`` (DFReader / mavlogfile, the reference); both give the same arrays on an undamaged log."""
    path = Path(path)
    _check_file(path, kind)
    suffix = f".{kind}" if kind else path.suffix.lower()  # what the file is (``formats.kind_of``), else its name
    if reader not in READERS:
        raise LogError(f"reader {reader!r}: choose one of {', '.join(READERS)}")
    auto = is_auto_imu(imu_instance)
    instances = (0, 1, 2) if auto and suffix == ".bin" else (0,) if auto else imu_instances(imu_instance)
    if suffix == ".ulg":
        from .ulog import read_ulog

        if len(instances) > 1:
            raise LogError(f"log {path}: averaging IMU instances needs a dataflash log; give one --imu instance")
        log = read_ulog(path, instances[0])
        if progress is not None:
            progress(1.0)
        return log
    if suffix == ".tlog" and instances[0] > 2:
        raise LogError(f"log {path}: --imu {instances[0]}: a telemetry log has IMU instances 0 (HIGHRES_IMU, "
                       f"RAW_IMU, SCALED_IMU), 1 (SCALED_IMU2) and 2 (SCALED_IMU3)")
    if len(instances) > 1 and suffix != ".bin":
        raise LogError(f"log {path}: averaging IMU instances {instances} needs a dataflash log (.bin); a telemetry "
                       f"log's IMU messages do not share timestamps: give one --imu instance")
    dataflash = suffix == ".bin"
    try:
        if reader == "fast":
            log = (_fast_dataflash(path, instances, mag_instance, auto) if dataflash else
                   _fast_tlog(path, instances[0]))
            if progress is not None:
                progress(1.0)
        else:
            with _captured_output() as captured:
                log = (_read_dataflash(path, instances, mag_instance, progress, auto) if dataflash else
                       _read_tlog(path, instances[0], progress))
            log.corrupt_bytes += _count_corrupt(captured.text)
    except LogError:
        raise
    except MemoryError:
        raise LogError(f"log {path}: out of memory while reading it: replay it on a machine with more memory") from None
    except Exception as e:  # pymavlink raises assorted errors on garbage
        raise LogError(f"log {path} cannot be parsed ({type(e).__name__}: {e}): is it a complete "
                       f"{'dataflash' if dataflash else 'telemetry'} log?") from None
    if log.corrupt_bytes:
        log.notes.append(f"skipped {log.corrupt_bytes} bytes of corrupt data"
                         + (f" in {log.resyncs} places" if log.resyncs else ""))
    if log.bad_packets:
        log.notes.append(f"skipped {log.bad_packets} corrupt packets")
    if log.n_imu == 0:
        raise LogError(f"log {path} has no IMU samples ({log.imu_source}): nothing to estimate from"
                       + (f"; {log.notes[-1]}" if log.notes else ""))
    if log.n_mag == 0:
        raise LogError(f"log {path} has no magnetometer samples ({log.mag_source}): the heading cannot be "
                       f"observed; use a log with MAG data")
    return log


# ------------------------------------------------------------------------------------------------------ dataflash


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
                    vn, ve = velocity_ne(m.Spd, m.GCrs)
                    gnss.append((t_gps, t_gps, vn, ve, float(m.VZ) if math.isfinite(m.VZ) else math.nan,
                                 int(m.TimeUS) if hasattr(m, "TimeUS") else -1))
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


def _reference(name: str, rows: list, deg: bool) -> Reference | None:
    """Rows (t, roll, pitch, yaw) in arrival order -> a Reference sorted by time within each boot segment."""
    if rows is None or len(rows) == 0:
        return None
    a = np.asarray(rows, dtype=float).reshape(-1, 4)
    fin = np.isfinite(a).all(axis=1)
    if not fin.all():
        a = a[fin]
    if a.size == 0:
        return None
    a = a[first_copies(a)]
    reboot_at, dropped = clock_verdicts(a[:, 0])  # the session's clock rule: bad time stamps go, reboots split
    seg = np.cumsum(reboot_at[~dropped]).astype(np.int64)
    a = a[~dropped]
    if a.size == 0:
        return None
    if not (np.all(np.diff(seg) >= 0) and np.all((np.diff(a[:, 0]) >= 0) | (np.diff(seg) > 0))):
        order = np.lexsort((a[:, 0], seg))  # not in time order within a segment
        a, seg = a[order], seg[order]
    e = np.radians(a[:, 1:4]) if deg else a[:, 1:4].copy()
    e[:, 2] = wrap_pi(e[:, 2])
    return Reference(name, a[:, 0], e, seg if seg.any() else None)


def _assemble(path, kind, imu_src, mag_src, imu, mag, att, sim, deg, gnss=()) -> SensorLog:
    """``gnss`` rows: (time to merge on, IMU-clock time, v_N, v_E, v_D, speed accuracy m/s or NaN)."""
    imu_a = np.asarray(imu, dtype=float).reshape(-1, 7)
    mag_a = np.asarray(mag, dtype=float).reshape(-1, 4)
    gnss_a = np.asarray(gnss, dtype=float).reshape(-1, 6)
    keep = first_copies(imu_a)
    repeats = int(keep.size - keep.sum())
    imu_a, mag_a, gnss_a = imu_a[keep], mag_a[first_copies(mag_a)], gnss_a[first_copies(gnss_a)]
    t = imu_a[:, 0]
    mag_rows, has = merge_onto_imu(t, mag_a[:, 0], mag_a[:, 1:4])
    gnss_rows, has_gnss = merge_onto_imu(t, gnss_a[:, 0], gnss_a[:, 1:6])
    return SensorLog(notes=[repeat_note(repeats)] if repeats else [],
        path=str(path), kind=kind, imu_source=imu_src, mag_source=mag_src, t_s=t,
        gyr_rad_s=imu_a[:, 1:4], acc_m_s2=imu_a[:, 4:7], mag_gauss=mag_rows, has_mag=has,
        gnss=gnss_rows, has_gnss=has_gnss,
        truth=_reference("SIM" if kind == "dataflash" else "SIMSTATE", sim, deg),
        autopilot=_reference("ATT" if kind == "dataflash" else "ATTITUDE", att, deg),
    )


# ------------------------------------------------------------------------------------------------------ telemetry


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


# ------------------------------------------------------------------------------------------------------ fast readers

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
            ne = np.array([velocity_ne(v, a) for v, a in zip(c["Spd"][idx].tolist(), c["GCrs"][idx].tolist())],
                          dtype=np.float64).reshape(-1, 2)  # math, as the pymavlink path: same bits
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
            vz = c["VZ"][idx].astype(np.float64)
            gnss = np.column_stack([tg, tg, ne[:, 0], ne[:, 1], np.where(np.isfinite(vz), vz, np.nan), sacc])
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
        if math.isfinite(v):
            all_params.setdefault(name, float(v))
        if name in VEHICLE_PARAMS and math.isfinite(v):
            events.append((int(o), ParamValue(name, float(v))))
    gp = f.messages("GPS_RAW_INT")
    have_fix = False
    vel_acc = gp["vel_acc"].tolist() if gp.dtype.names and "vel_acc" in gp.dtype.names else [0] * gp.shape[0]
    for o, fix_type, lat, lon, alt, vel, cog, vacc in zip(f.offsets("GPS_RAW_INT"), *(gp[k2].tolist() for k2 in (
            "fix_type", "lat", "lon", "alt", "vel", "cog")), vel_acc):
        if fix_type < 3:
            continue
        if abs(lat) > 900_000_000 or abs(lon) > 1_800_000_000:
            continue  # mavmsg.field_problem: the whole message is damaged
        if not have_fix and valid_fix(lat * 1e-7, lon * 1e-7, alt * 1e-3):
            have_fix = True
            utc = int.from_bytes(bytes(f._buf[o - 8:o]), "big") * 1e-6 if o >= 8 else math.nan  # the record's time
            events.append((int(o), GpsFix(lat * 1e-7, lon * 1e-7, alt * 1e-3, utc)))
        if vel != 65535 and cog != 65535 and vel <= MAX_GNSS_SPEED_CM_S and cog <= 36000:  # as mavmsg
            v, c = vel * 0.01, math.radians(cog * 0.01)
            events.append((int(o), GnssSample((v * math.cos(c), v * math.sin(c), math.nan), None,
                                              speed_accuracy(vacc))))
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
        kept_before = np.concatenate([[0], np.cumsum(keep)])  # rows kept among the first r
        placed = [(int(kept_before[min(r, keep.size)]), ev) for r, ev in placed
                  if not (isinstance(ev, GnssSample) and 0 < r <= keep.size and not keep[r - 1])]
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
                     t_s=t, gyr_rad_s=imu_a[:, 1:4], acc_m_s2=imu_a[:, 4:7], mag_gauss=mag_rows, has_mag=has,
                     gnss=gnss_rows, has_gnss=has_gnss, controls=controls, notes=notes,
                     truth=_reference("SIMSTATE", sim, deg=False), autopilot=_reference("ATTITUDE", att, deg=False))


def describe(log: SensorLog) -> str:
    """One line: kind, samples, rate and duration (summed over boot segments), magnetometer samples."""
    seg = segments_of(log.t_s)
    dur, steps = 0.0, 0
    for k in range(int(seg[-1]) + 1 if seg.size else 0):
        ts = log.t_s[seg == k]
        ts = ts[np.isfinite(ts)]
        if ts.size > 1:
            dur += float(ts.max() - ts.min())
            steps += ts.size - 1
    rate = steps / dur if dur > 0 else float("nan")
    reboots = f", {int(seg[-1])} reboots" if seg.size and seg[-1] else ""
    return (f"{log.path}: {log.kind}, {log.n_imu} IMU samples ({log.imu_source}, {rate:.0f} Hz, {dur:.1f} s"
            f"{reboots}), {log.n_mag} magnetometer samples ({log.mag_source})")
