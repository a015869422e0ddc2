"""Read ArduPilot dataflash (.bin) and telemetry (.tlog) logs through pymavlink into SI sample arrays.

Dataflash: IMU (rad/s, m/s²) and MAG (milligauss, offsets applied) with ``TimeUS`` (Copter ≥ 3.4) or ``TimeMS``
(≤ 3.3); several sensors come as an instance field ``I`` (4.x) or as IMU2/IMU3, MAG2/MAG3 messages (3.3).
Truth: SIM (Roll/Pitch/Yaw deg, ArduPilot SITL); the autopilot's estimate: ATT.  Declination: PARM COMPASS_DEC.
Telemetry: HIGHRES_IMU / SCALED_IMU* / RAW_IMU (``io.mavmsg``); truth SIMSTATE; estimate ATTITUDE; PARAM_VALUE.
"""
from __future__ import annotations

import contextlib
import io
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import LogError
from .mavmsg import IMU_MESSAGES, gnss_velocity_from_msg, imu_sample_from_msg, param_name


@dataclass
class Reference:
    """A reference attitude track: truth (SIM/SIMSTATE) or the autopilot's own estimate (ATT/ATTITUDE)."""

    name: str  # message name it came from
    t_s: np.ndarray  # (M,) on the same clock as the IMU samples
    euler_rad: np.ndarray  # (M, 3) roll, pitch, yaw


@dataclass
class SensorLog:
    """IMU rows with the magnetometer samples merged in (``has_mag[i]``: a new mag sample before IMU row i)."""

    path: str
    kind: str  # dataflash | tlog | can
    imu_source: str
    mag_source: str
    t_s: np.ndarray
    gyr_rad_s: np.ndarray
    acc_m_s2: np.ndarray
    mag_gauss: np.ndarray
    has_mag: np.ndarray
    gnss: np.ndarray | None = None  # (N, 4) GNSS velocity merged like MAG: arrival time s, v_N, v_E, v_D m/s
    has_gnss: np.ndarray | None = None
    truth: Reference | None = None
    autopilot: Reference | None = None
    declination_rad: float | None = None
    declination_source: str = ""
    trim_rad: tuple | None = None  # AHRS_TRIM_X, AHRS_TRIM_Y from the log's parameters (board -> vehicle)
    notes: list = field(default_factory=list)
    corrupt_bytes: int = 0
    bad_packets: int = 0

    @property
    def n_imu(self) -> int:
        return int(self.t_s.size)

    @property
    def n_mag(self) -> int:
        return int(self.has_mag.sum())

    @property
    def n_gnss(self) -> int:
        return 0 if self.has_gnss is None else int(self.has_gnss.sum())


def _merge_onto_imu(t_imu: np.ndarray, t_mag: np.ndarray, mag: np.ndarray):
    """Attach each magnetometer (or GNSS) sample to the first IMU sample at or after it (the latest one wins)."""
    n = t_imu.size
    out = np.full((n, mag.shape[1]), np.nan)
    has = np.zeros(n, dtype=bool)
    if t_mag.size and n:
        idx = np.searchsorted(t_imu, t_mag, side="left")
        ok = idx < n
        out[idx[ok]] = mag[ok]
        has[idx[ok]] = True
    return out, has


def _check_file(path: Path) -> None:
    if not path.exists():
        raise LogError(f"log {path} not found: check the path")
    if path.is_dir():
        raise LogError(f"log {path} is a directory: give a .bin or .tlog file")
    if path.stat().st_size == 0:
        raise LogError(f"log {path} is empty (0 bytes): nothing to replay")
    if path.suffix.lower() not in (".bin", ".tlog"):
        raise LogError(f"log {path}: unknown log type '{path.suffix}' (expected .bin dataflash or .tlog telemetry)")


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


def read_log(path: str | os.PathLike, imu_instance=0, mag_instance: int = 0, progress=None) -> SensorLog:
    """Read a .bin or .tlog file; ``imu_instance`` / ``mag_instance`` pick the sensor where several are logged
    (instance field I, or IMU2/MAG2 for instance 1 in old logs, SCALED_IMU2 for 1 in tlogs).  Several IMU
    instances (``(0, 1)`` or ``"0,1"``, dataflash only) are averaged sample by sample at their common timestamps:
    independent sensors' noise and vibration partly cancel (ArduPilot's EKF1 blends its IMUs the same way)."""
    path = Path(path)
    _check_file(path)
    instances = imu_instances(imu_instance)
    if len(instances) > 1 and path.suffix.lower() != ".bin":
        raise LogError(f"log {path}: averaging IMU instances {instances} needs a dataflash log (.bin); a telemetry "
                       f"log's IMU messages do not share timestamps: give one --imu instance")
    try:
        with _captured_output() as captured:
            if path.suffix.lower() == ".bin":
                log = _read_dataflash(path, instances, mag_instance, progress)
            else:
                log = _read_tlog(path, instances[0], progress)
    except LogError:
        raise
    except Exception as e:  # pymavlink raises assorted errors on garbage
        raise LogError(f"log {path} cannot be parsed ({type(e).__name__}: {e}): is it a complete "
                       f"{'dataflash' if path.suffix.lower() == '.bin' else 'telemetry'} log?") from None
    log.corrupt_bytes += _count_corrupt(captured.text)
    if log.corrupt_bytes:
        log.notes.append(f"skipped {log.corrupt_bytes} bytes of corrupt data")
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


def _average_imus(rows: dict, instances: tuple) -> list:
    """Rows (t, gyr, acc) of several instances -> their mean at the timestamps all of them have."""
    common = set.intersection(*(set(r[0] for r in rows[i]) for i in instances))
    out = {}
    for i in instances:
        for r in rows[i]:
            if r[0] in common:
                acc = out.setdefault(r[0], [0.0] * 6)
                for k in range(6):
                    acc[k] += r[1 + k] / len(instances)
    return [(t,) + tuple(v) for t, v in sorted(out.items())]


def _read_dataflash(path: Path, instances: tuple, mag_instance: int, progress) -> SensorLog:
    from pymavlink import DFReader

    r = DFReader.DFReader_binary(str(path), zero_time_base=False)
    imu_names = {"IMU"} | {f"IMU{i + 1}" for i in instances if i > 0}
    mag_names = {"MAG"} | ({f"MAG{mag_instance + 1}"} if mag_instance > 0 else set())
    types = sorted(imu_names | mag_names | {"ATT", "SIM", "PARM", "GPS"})
    imu_rows = {i: [] for i in instances}
    mag, att, sim, gnss = [], [], [], []
    trim = {}
    decl = None
    autodec = False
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
                if str(m.Name) == "COMPASS_DEC":
                    decl = float(m.Value)
                elif str(m.Name) == "COMPASS_AUTODEC":
                    autodec = float(m.Value) != 0.0
                elif str(m.Name) in ("AHRS_TRIM_X", "AHRS_TRIM_Y"):
                    trim[str(m.Name)] = float(m.Value)
            elif kind == "GPS" and getattr(m, "I", 0) == 0 and getattr(m, "Status", 0) >= 3:
                if fix is None and (m.Lat != 0 or m.Lng != 0):
                    fix = (float(m.Lat), float(m.Lng), float(getattr(m, "Alt", 0.0)))
                # boot time: TimeUS, or T (ms) in old logs, where TimeMS is the GPS week time
                t_gps = m.TimeUS * 1e-6 if hasattr(m, "TimeUS") else (m.T * 1e-3 if hasattr(m, "T") else None)
                if t_gps is not None:
                    cog = math.radians(m.GCrs)
                    gnss.append((t_gps, t_gps, m.Spd * math.cos(cog), m.Spd * math.sin(cog), m.VZ))
        except AttributeError:
            continue  # a record whose format lacks the fields (corrupt FMT)
    if len(instances) == 1:
        imu = imu_rows[instances[0]]
        imu_src = "IMU" + (f" instance {instances[0]}" if instances[0] else "")
    else:
        missing = [i for i in instances if not imu_rows[i]]
        imu = [] if missing else _average_imus(imu_rows, instances)
        imu_src = f"IMU instances {', '.join(map(str, instances))} averaged" + (
            f" (instance {', '.join(map(str, missing))} not in the log)" if missing else "")
    mag_src = "MAG" + (f" instance {mag_instance}" if mag_instance else "")
    log = _assemble(path, "dataflash", imu_src, mag_src, imu, mag, att, sim, decl, deg=True, gnss=gnss)
    _set_trim(log, trim)
    _auto_declination(log, autodec, fix)
    return log


def _auto_declination(log: SensorLog, autodec: bool, fix) -> None:
    """COMPASS_AUTODEC: the autopilot took the declination from its position, not from COMPASS_DEC (logged as 0
    before the GPS fix).  Do the same with the World Magnetic Model at the log's first 3D fix."""
    if log.declination_rad is not None:
        log.declination_source = "log COMPASS_DEC"
    if not autodec or fix is None or (log.declination_rad not in (None, 0.0)):
        return
    try:
        from ahrs.utils import WMM

        d = math.radians(WMM(latitude=fix[0], longitude=fix[1], height=fix[2] / 1000.0).D)
    except Exception as e:  # no ahrs package, or a model error: keep COMPASS_DEC and say so
        log.notes.append(f"COMPASS_AUTODEC is set but the declination at the GPS fix could not be computed ({e})")
        return
    log.declination_rad = d
    log.declination_source = (f"WMM at the first GPS fix {fix[0]:.4f}, {fix[1]:.4f} (COMPASS_AUTODEC; "
                              f"COMPASS_DEC is 0)")


def _set_trim(log: SensorLog, trim: dict) -> None:
    if trim:
        x, y = trim.get("AHRS_TRIM_X", 0.0), trim.get("AHRS_TRIM_Y", 0.0)
        if math.isfinite(x) and math.isfinite(y):
            log.trim_rad = (x, y)


def _reference(name: str, rows: list, deg: bool) -> Reference | None:
    if not rows:
        return None
    a = np.array(rows, dtype=float)
    a = a[np.isfinite(a).all(axis=1)]
    if a.size == 0:
        return None
    order = np.argsort(a[:, 0], kind="stable")
    a = a[order]
    e = np.radians(a[:, 1:4]) if deg else a[:, 1:4]
    e[:, 2] = np.angle(np.exp(1j * e[:, 2]))
    return Reference(name, a[:, 0], e)


def _assemble(path, kind, imu_src, mag_src, imu, mag, att, sim, decl, deg, gnss=()) -> SensorLog:
    """``gnss`` rows: (time to merge on, arrival time, v_N, v_E, v_D)."""
    imu_a = np.array(imu, dtype=float).reshape(-1, 7)
    mag_a = np.array(mag, dtype=float).reshape(-1, 4)
    gnss_a = np.array(gnss, dtype=float).reshape(-1, 5)
    t = imu_a[:, 0]
    mag_rows, has = _merge_onto_imu(t, mag_a[:, 0], mag_a[:, 1:4])
    gnss_rows, has_gnss = _merge_onto_imu(t, gnss_a[:, 0], gnss_a[:, 1:5])
    return SensorLog(
        path=str(path), kind=kind, imu_source=imu_src, mag_source=mag_src, t_s=t,
        gyr_rad_s=imu_a[:, 1:4], acc_m_s2=imu_a[:, 4:7], mag_gauss=mag_rows, has_mag=has,
        gnss=gnss_rows, has_gnss=has_gnss,
        truth=_reference("SIM" if kind == "dataflash" else "SIMSTATE", sim, deg),
        autopilot=_reference("ATT" if kind == "dataflash" else "ATTITUDE", att, deg),
        declination_rad=decl,
    )


# ------------------------------------------------------------------------------------------------------ telemetry


def _read_tlog(path: Path, imu_instance: int, progress) -> SensorLog:
    from .mavconn import mavutil

    conn = mavutil().mavlink_connection(str(path), robust_parsing=True, notimestamps=False)
    # which IMU message: HIGHRES_IMU if present, else SCALED_IMU{n}/RAW_IMU by instance
    prefer = ["HIGHRES_IMU"] + (["RAW_IMU", "SCALED_IMU"] if imu_instance == 0 else [f"SCALED_IMU{imu_instance + 1}"])
    rows = {k: [] for k in IMU_MESSAGES}
    mags = {k: [] for k in IMU_MESSAGES}
    att, sim = [], []
    decl = None
    bad = 0
    autodec = False
    fix = None
    last_boot_ms = 0
    trim = {}
    gnss_raw = []
    last_imu_t = {}  # IMU message -> its latest sample time
    count = 0
    size = max(path.stat().st_size, 1)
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
            s = imu_sample_from_msg(m)
            rows[kind].append((s.t_s,) + s.gyr_rad_s + s.acc_m_s2)
            last_imu_t[kind] = s.t_s
            if s.mag_gauss is not None:
                mags[kind].append((s.t_s,) + s.mag_gauss)
        elif kind == "ATTITUDE":
            last_boot_ms = m.time_boot_ms
            att.append((m.time_boot_ms * 1e-3, m.roll, m.pitch, m.yaw))
        elif kind == "SIMSTATE":
            # SIMSTATE has no time field: stamp it with the latest autopilot boot time seen
            sim.append((last_boot_ms * 1e-3, m.roll, m.pitch, m.yaw))
        elif kind == "PARAM_VALUE":
            pid = param_name(m)
            if pid == "COMPASS_DEC":
                decl = float(m.param_value)
            elif pid == "COMPASS_AUTODEC":
                autodec = float(m.param_value) != 0.0
            elif pid in ("AHRS_TRIM_X", "AHRS_TRIM_Y"):
                trim[pid] = float(m.param_value)
        elif kind == "GPS_RAW_INT" and m.fix_type >= 3:
            if fix is None and (m.lat or m.lon):
                fix = (m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
            v = gnss_velocity_from_msg(m)
            if v is not None and last_imu_t:
                # time_usec may be GNSS (UTC) time: stamp it with the IMU clock at arrival instead, as the live
                # service does (the IMU message is chosen at the end, so keep the time of each)
                gnss_raw.append((dict(last_imu_t), v))
    chosen = next((k for k in prefer if rows.get(k)), None)
    if chosen is None:
        chosen = next((k for k in IMU_MESSAGES if rows[k]), prefer[0])
    # a GNSS velocity that arrived after IMU sample k is used before sample k + 1 (merge just after t_k)
    gnss = [(t + 1e-9, t) + v for t, v in ((d[chosen], v) for d, v in gnss_raw if chosen in d)]
    log = _assemble(path, "tlog", chosen, chosen + " (magnetometer fields)", rows[chosen], mags[chosen], att, sim,
                    decl, deg=False, gnss=gnss)
    _set_trim(log, trim)
    log.bad_packets = bad  # RAW_IMU/HIGHRES_IMU time_usec and ATTITUDE time_boot_ms share ArduPilot's boot clock
    _auto_declination(log, autodec, fix)
    return log


def describe(log: SensorLog) -> str:
    dur = log.t_s[-1] - log.t_s[0] if log.n_imu > 1 else 0.0
    rate = (log.n_imu - 1) / dur if dur > 0 else float("nan")
    return (f"{log.path}: {log.kind}, {log.n_imu} IMU samples ({log.imu_source}, {rate:.0f} Hz, {dur:.1f} s), "
            f"{log.n_mag} magnetometer samples ({log.mag_source})")
