"""Read a flight log into SI sample arrays (``read_log``): ArduPilot dataflash (.bin, ``io.dataflash_log``),
MAVLink telemetry (.tlog, ``io.tlog_log``), PX4 ULog (.ulg, ``io.ulog``); with the compiled readers (``io.dataflash``,
``io.tlogfile``; the default) or through pymavlink (``reader="pymavlink"``, the reference).  What every reader
shares lives here: the file checks, the IMU-instance choice, the assembly of a ``SensorLog`` and its references.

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
import os
import re
from pathlib import Path

import numpy as np

from ..clock import clock_verdicts
from ..core.quat import wrap_pi
from ..errors import LogError
from ..samples import Reference, SensorLog, first_copies, keep_rows, merge_onto_imu, repeat_note, segments_of
from ..vehicle import estimator_of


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
    from .dataflash_log import _fast_dataflash, _read_dataflash
    from .tlog_log import _fast_tlog, _read_tlog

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


def _reference(name: str, rows: list, deg: bool) -> Reference | None:
    """Rows (t, roll, pitch, yaw) in arrival order -> a Reference sorted by time within each boot segment."""
    if rows is None or len(rows) == 0:
        return None
    a = np.asarray(rows, dtype=float).reshape(-1, 4)
    a = keep_rows(a, np.isfinite(a).all(axis=1))
    if a.size == 0:
        return None
    a = keep_rows(a, first_copies(a))
    reboot_at, dropped = clock_verdicts(a[:, 0])  # the session's clock rule: bad time stamps go, reboots split
    seg = np.cumsum(reboot_at[~dropped]).astype(np.int64)
    a = keep_rows(a, ~dropped)
    if a.size == 0:
        return None
    if not (np.all(np.diff(seg) >= 0) and np.all((np.diff(a[:, 0]) >= 0) | (np.diff(seg) > 0))):
        order = np.lexsort((a[:, 0], seg))  # not in time order within a segment
        a, seg = a[order], seg[order]
    e = (np.radians(a[:, 1:4]) if deg else a[:, 1:4]).astype(np.float32)  # float32: 1e-5°, far below any
    e[:, 2] = wrap_pi(e[:, 2])  # reference's accuracy, and a 400 Hz truth track of a long log half the size
    return Reference(name, a[:, 0].copy(), e, seg if seg.any() else None)  # a copy: the (N, 4) rows can go


def _assemble(path, kind, imu_src, mag_src, imu, mag, att, sim, deg, gnss=()) -> SensorLog:
    """``gnss`` rows: (time to merge on, IMU-clock time, v_N, v_E, v_D, speed accuracy m/s or NaN)."""
    imu_a = np.asarray(imu, dtype=float).reshape(-1, 7)
    mag_a = np.asarray(mag, dtype=float).reshape(-1, 4)
    gnss_a = np.asarray(gnss, dtype=float).reshape(-1, 6)
    keep = first_copies(imu_a)
    repeats = int(keep.size - keep.sum())
    imu_a, mag_a, gnss_a = (keep_rows(imu_a, keep), keep_rows(mag_a, first_copies(mag_a)),
                            keep_rows(gnss_a, first_copies(gnss_a)))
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


def __getattr__(name):  # the readers' type lists, where they were before the split
    if name == "TLOG_TYPES":
        from .tlog_log import TLOG_TYPES
        return TLOG_TYPES
    if name == "DATAFLASH_TYPES":
        from .dataflash_log import DATAFLASH_TYPES
        return DATAFLASH_TYPES
    raise AttributeError(name)
