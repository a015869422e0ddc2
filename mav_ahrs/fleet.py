"""``mav-ahrs fleet``: every log of a fleet through the one replay pipeline, in local processes or on a Dask
cluster, into a results table (one row per log), an events table and a summary plot.

* **Results** (``RESULT_COLUMNS``): the log, its kind and reference (SIM / SIMSTATE truth, else the autopilot's
  ATT / ATTITUDE), RMS roll/pitch/yaw against it, what the log says of itself (vehicle, firmware, the autopilot's
  estimator), duration and IMU rate, the autopilot's EKF against its DCM (AHR2 / AHRS2), the fraction of
  magnetometer samples mav-ahrs found disturbed, a vibration level and an aliasing indicator, the final gyro bias,
  the divergence guard's counts and the events found.  A log that cannot be read still gets its row, with the
  one-line reason in ``error``.
* **Events** (``EVENT_COLUMNS``): the intervals where mav-ahrs and the autopilot (the truth where the log has no
  autopilot estimate) disagree by more than ``threshold_deg`` on some axis for at least ``min_event_s``; gaps
  shorter than ``merge_gap_s`` are closed.  Each is where one of the two estimators went wrong; ``cause`` names
  what we could see over it (IMU gap, GNSS rejected, compass disturbed, vibration/clipping: ``core/cause.py``).
* Work runs in ``concurrent.futures`` processes (``jobs``) or, given a scheduler address, on an existing
  ``dask.distributed`` cluster (the workers need mav-ahrs installed).  Each log is read on the worker that
  evaluates it; only the rows travel back.
"""
from __future__ import annotations

import glob
import math
import os
import time
from pathlib import Path

import numpy as np

from .errors import MavAhrsError

LOG_SUFFIXES = (".bin", ".tlog", ".ulg", ".log", ".asc", ".blf")
RESULT_COLUMNS = (
    "log", "kind", "reference", "rms_roll_deg", "rms_pitch_deg", "rms_yaw_deg", "max_err_deg", "n_reference",
    "error", "vehicle", "firmware", "autopilot_estimator", "duration_s", "imu_rate_hz", "imu_samples",
    "mag_samples", "autopilot_rms_roll_deg", "autopilot_rms_pitch_deg", "autopilot_rms_yaw_deg",
    "ekf_vs_dcm_deg", "mag_disturbed_frac", "vibe_m_s2", "alias_frac", "gyro_bias_x_deg_s",
    "gyro_bias_y_deg_s", "gyro_bias_z_deg_s", "recoveries", "bounded", "gated", "rejected_samples", "reboots",
    "corrupt_bytes", "events", "score_window", "score_start_s", "score_end_s", "seconds",
)
EVENT_COLUMNS = ("log", "reference", "segment", "start_s", "end_s", "duration_s", "peak_deg", "peak_axis",
                 "rms_deg", "mav_ahrs_vs_truth_deg", "autopilot_vs_truth_deg", "wrong", "cause")
AXES = ("roll", "pitch", "yaw")


def expand_inputs(items) -> list[Path]:
    """Files, directories (searched recursively for log suffixes) and globs -> distinct log paths, in order.
    Sidecar files (``*.truth.csv``) are not logs."""
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in LOG_SUFFIXES)
        elif p.exists():
            found = [p]
        else:
            found = sorted(Path(q) for q in glob.glob(str(item), recursive=True) if Path(q).is_file())
            if not found:
                raise MavAhrsError(f"fleet: {item} matches no file: give log files, directories or globs")
        out.extend(found)
    seen, uniq = set(), []
    for p in out:
        k = p.resolve()
        if k not in seen:
            seen.add(k)
            uniq.append(p)
    return uniq


# ------------------------------------------------------------------------------------------------ per log


def _span(t: np.ndarray, seg: np.ndarray) -> tuple[float, float]:
    """(duration s summed over boot segments, mean IMU rate Hz)."""
    dur, steps = 0.0, 0
    for k in np.unique(seg):
        ts = t[seg == k]
        ts = ts[np.isfinite(ts)]
        if ts.size > 1:
            dur += float(ts.max() - ts.min())
            steps += ts.size - 1
    return dur, (steps / dur if dur > 0 else math.nan)


def vibration(acc_m_s2: np.ndarray, rate_hz: float) -> tuple[float, float]:
    """(vibration m/s², aliasing fraction) of the accelerometer.  Vibration: the largest per-axis RMS of the
    accelerometer about its 0.2 s moving average (ArduPilot's VIBE is the same idea about a 5 Hz low-pass).
    Aliasing: the share of that high-passed power in the top fifth of the band (0.4-0.5 of the sample rate),
    Welch-averaged over 1024-sample blocks of the z axis; motor vibration folded down by a too-low sample rate or a
    weak anti-alias filter shows up there.  NaN below 20 Hz or with fewer than 4 blocks."""
    if not (rate_hz >= 20) or acc_m_s2.shape[0] < 4096:
        return math.nan, math.nan
    a = acc_m_s2[np.isfinite(acc_m_s2).all(axis=1)]
    w = max(int(0.2 * rate_hz), 2)
    c = np.cumsum(np.vstack([np.zeros((1, 3)), a]), axis=0)
    ma = (c[w:] - c[:-w]) / w
    hp = a[w // 2: w // 2 + ma.shape[0]] - ma
    vibe = float(np.sqrt(np.mean(hp ** 2, axis=0)).max())
    nb = hp.shape[0] // 1024
    if nb < 4:
        return vibe, math.nan
    blocks = hp[: nb * 1024, 2].reshape(nb, 1024)
    blocks = blocks - blocks.mean(axis=1, keepdims=True)
    psd = (np.abs(np.fft.rfft(blocks * np.hanning(1024), axis=1)) ** 2).mean(axis=0)
    f = np.fft.rfftfreq(1024, 1.0 / rate_hz)
    band = f >= 5.0
    tot = psd[band].sum()
    return vibe, float(psd[f >= 0.4 * rate_hz].sum() / tot) if tot > 0 else math.nan


def disagreement_events(sc, log_name: str, threshold_deg: float, min_event_s: float, merge_gap_s: float) -> list:
    """Intervals of a Score's per-sample error above ``threshold_deg`` on any axis (see the module docstring)."""
    if sc is None or sc.n == 0:
        return []
    t, err = sc.t_s, np.abs(sc.err_deg)
    worst = err.max(axis=1)
    seg = np.concatenate([[0], np.cumsum(np.diff(t) < 0)])  # segments restart their clock
    out = []
    for k in np.unique(seg):
        m = np.flatnonzero(seg == k)
        over = worst[m] > threshold_deg
        if not over.any():
            continue
        idx = m[over]
        # runs of samples above the threshold, joined across gaps shorter than merge_gap_s
        breaks = np.flatnonzero(np.diff(t[idx]) > merge_gap_s)
        starts = np.concatenate([[0], breaks + 1])
        ends = np.concatenate([breaks, [idx.size - 1]])
        for a, b in zip(starts, ends):
            i0, i1 = idx[a], idx[b]
            if t[i1] - t[i0] < min_event_s:
                continue
            sl = slice(i0, i1 + 1)
            j = int(np.argmax(err[sl].max(axis=0)))
            out.append({"log": log_name, "reference": sc.reference, "segment": int(k), "start_s": float(t[i0]),
                        "end_s": float(t[i1]), "duration_s": float(t[i1] - t[i0]),
                        "peak_deg": float(err[sl, j].max()), "peak_axis": AXES[j],
                        "rms_deg": float(np.sqrt(np.mean(worst[sl] ** 2)))})
    return out


def _name_causes(events: list, b) -> None:
    """Each event's ``cause``: the likely causes we could see (``core.cause``) over its span, as the live
    STATUSTEXT names them."""
    from .core.cause import cause_text
    from .core.state import I_CAUSE

    for ev in events:
        m = b.valid & (b.t_s >= ev["start_s"]) & (b.t_s <= ev["end_s"])
        bits = int(np.bitwise_or.reduce(b.info[m, I_CAUSE].astype(np.int64))) if m.any() else 0
        ev["cause"] = cause_text(bits, max_len=50)


def _worst_rms(sc, t0: float, t1: float) -> float:
    """RMS over [t0, t1] of a Score's per-sample worst-axis error (NaN without samples there)."""
    m = (sc.t_s >= t0) & (sc.t_s <= t1)
    return float(np.sqrt(np.mean(np.abs(sc.err_deg[m]).max(axis=1) ** 2))) if m.any() else math.nan


def _read(path: Path):
    from .io.can import read_can_log
    from .io.formats import kind_of
    from .io.mavlog import read_log

    kind, note = kind_of(path)  # what its bytes say it is, as replay reads it
    log = read_can_log(path, kind=kind) if kind in ("log", "asc", "blf") else read_log(path, kind=kind)
    if note:
        log.notes.insert(0, note)
    return log


def score_window(log, start=None, end=None, in_flight: bool = False) -> tuple:
    """(start, end, what) of a log's score: --start/--end, narrowed to the flight (first take-off to last landing)
    with ``in_flight``; a log that says nothing of its flight is scored within start/end and says so."""
    what = "whole" if start is None and end is None else "given"
    if in_flight:
        from .io.phases import clip

        flight = clip(log.flight, start, end)
        if flight:
            return flight[0][0], flight[-1][1], "in flight"
        what += " (no flight phases in the log)"
    return start, end, what


def evaluate_log(path, params, threshold_deg: float = 10.0, min_event_s: float = 1.0,
                 merge_gap_s: float = 1.0, start=None, end=None, in_flight: bool = False) -> dict:
    """One log -> {"row": {...}, "events": [...]}.  Never raises: a bad log gets a row with ``error``.  The score
    (and the events) cover ``score_window`` (recorded in the row)."""
    from .evaluate import score_reference_against
    from .pipeline import replay_log

    path = Path(path)
    row = {c: None for c in RESULT_COLUMNS}
    row.update(log=str(path), kind=path.suffix.lower().lstrip("."), error="")
    t0 = time.perf_counter()
    events: list = []
    try:
        log = _read(path)
        lo, hi, what = score_window(log, start, end, in_flight)
        row.update(score_window=what, score_start_s=math.nan if lo is None else float(lo),
                   score_end_s=math.nan if hi is None else float(hi))
        res = replay_log(log, params, (lo, hi))
        b, st = res.batch, res.batch.stats
        seg = res.segment if res.segment is not None else np.zeros(log.n_imu, dtype=np.int64)
        dur, rate = _span(log.t_s, seg)
        meta = getattr(log, "meta", {}) or {}
        row.update(kind=log.kind, vehicle=meta.get("vehicle", ""), firmware=meta.get("firmware", ""),
                   autopilot_estimator=meta.get("autopilot_estimator", ""), duration_s=dur, imu_rate_hz=rate,
                   imu_samples=log.n_imu, mag_samples=log.n_mag, corrupt_bytes=int(log.corrupt_bytes),
                   recoveries=int(st["recoveries"]), bounded=int(st["bounded"]), gated=int(st["gated"]),
                   rejected_samples=int((b.status < 0).sum()), reboots=int(seg.max()) if seg.size else 0,
                   mag_disturbed_frac=(st["mag_rejected"] / st["mag"]) if st["mag"] else math.nan)
        sc = res.primary
        if sc is not None and sc.n:
            row.update(reference=sc.reference, n_reference=sc.n, rms_roll_deg=float(sc.rms_deg[0]),
                       rms_pitch_deg=float(sc.rms_deg[1]), rms_yaw_deg=float(sc.rms_deg[2]),
                       max_err_deg=float(sc.max_deg.max()))
        elif sc is not None:
            row.update(reference=sc.reference, n_reference=0, error="no overlap between the estimate and the "
                       "reference")
        else:
            row.update(reference="", error="no reference attitude in the log (no SIM/SIMSTATE or ATT/ATTITUDE)")
        if res.autopilot_vs_truth is not None and res.autopilot_vs_truth.n:
            a = res.autopilot_vs_truth.rms_deg
            row.update(autopilot_rms_roll_deg=float(a[0]), autopilot_rms_pitch_deg=float(a[1]),
                       autopilot_rms_yaw_deg=float(a[2]))
        sec = getattr(log, "secondary", None)
        if sec is not None and log.autopilot is not None and not seg.any():
            d = score_reference_against(log.autopilot.t_s, log.autopilot.euler_rad, sec.name, sec.t_s,
                                        sec.euler_rad)
            if d.n:
                row["ekf_vs_dcm_deg"] = float(np.sqrt(np.mean(np.sum(d.err_deg ** 2, axis=1))))
        row["vibe_m_s2"], row["alias_frac"] = vibration(log.acc_m_s2, rate)
        v = b.valid
        if v.any():
            gb = np.degrees(b.gyro_bias[np.flatnonzero(v)[-1]])
            row.update(gyro_bias_x_deg_s=float(gb[0]), gyro_bias_y_deg_s=float(gb[1]),
                       gyro_bias_z_deg_s=float(gb[2]))
        against = res.vs_autopilot if res.vs_autopilot is not None else res.vs_truth
        events = disagreement_events(against, str(path), threshold_deg, min_event_s, merge_gap_s)
        _name_causes(events, b)
        if against is res.vs_autopilot and res.vs_truth is not None and res.autopilot_vs_truth is not None:
            for ev in events:  # the truth says which of the two went wrong
                ours = _worst_rms(res.vs_truth, ev["start_s"], ev["end_s"])
                theirs = _worst_rms(res.autopilot_vs_truth, ev["start_s"], ev["end_s"])
                ev.update(mav_ahrs_vs_truth_deg=ours, autopilot_vs_truth_deg=theirs,
                          wrong=("autopilot" if theirs > ours else "mav-ahrs") if math.isfinite(ours + theirs)
                          else "")
        row["events"] = len(events)
    except MavAhrsError as e:
        row["error"] = str(e)
    except MemoryError:
        row["error"] = f"log {path}: out of memory: evaluate it on a machine with more memory"
    except Exception as e:  # a log must never stop the fleet; the row says what happened
        row["error"] = f"log {path}: internal error {type(e).__name__}: {e} (please report it with the log)"
    row["seconds"] = time.perf_counter() - t0
    return {"row": row, "events": events}


# ------------------------------------------------------------------------------------------------ the fleet


def run_fleet(paths, params, jobs: int = 0, scheduler: str | None = None, progress=None, **kw) -> tuple[list, list]:
    """Evaluate every path; returns (rows in input order, events).  ``progress(done, total, path)`` after each."""
    paths = [str(p) for p in paths]
    results: dict = {}

    def done(i, r):
        results[i] = r
        if progress is not None:
            progress(len(results), len(paths), paths[i])

    if scheduler:
        _run_dask(paths, params, scheduler, done, kw)
    elif jobs == 1 or len(paths) <= 1:
        for i, p in enumerate(paths):
            done(i, evaluate_log(p, params, **kw))
    else:
        import concurrent.futures as cf
        import multiprocessing as mp

        n = jobs if jobs > 0 else (os.cpu_count() or 1)
        with cf.ProcessPoolExecutor(max_workers=min(n, len(paths)), mp_context=mp.get_context("spawn")) as ex:
            futs = {ex.submit(evaluate_log, p, params, **kw): i for i, p in enumerate(paths)}
            for f in cf.as_completed(futs):
                done(futs[f], f.result())
    rows = [results[i]["row"] for i in range(len(paths))]
    events = [e for i in range(len(paths)) for e in results[i]["events"]]
    return rows, events


def _run_dask(paths, params, scheduler, done, kw) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise MavAhrsError("fleet --scheduler needs dask.distributed: pip install 'mav-ahrs[fleet]'") from None
    try:
        client = Client(scheduler, timeout=10)
    except (OSError, TimeoutError) as e:
        raise MavAhrsError(f"fleet --scheduler {scheduler}: cannot reach the Dask scheduler ({e}): start one with "
                           f"'dask scheduler' or check the address") from None
    try:
        futs = client.map(evaluate_log, paths, params=params, pure=False, **kw)
        index = {f.key: i for i, f in enumerate(futs)}
        for f in as_completed(futs):
            done(index[f.key], f.result())
    finally:
        client.close()


# ------------------------------------------------------------------------------------------------ outputs


def write_table(rows: list, columns, path) -> None:
    """Rows (dicts) to .csv or .parquet (pyarrow), columns in the given order."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise MavAhrsError(f"{path}: give a .csv or .parquet file")
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".parquet":
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            raise MavAhrsError(f"{path}: Parquet needs pyarrow: pip install 'mav-ahrs[fleet]', or write .csv") \
                from None
        cols = {c: [r.get(c) for r in rows] for c in columns}
        pq.write_table(pa.table(cols) if rows else pa.table({c: pa.array([], pa.string()) for c in columns}), path)
        return
    import csv

    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in rows:
            w.writerow(["" if r.get(c) is None else (f"{r[c]:.6g}" if isinstance(r.get(c), float) else r[c])
                        for c in columns])


def total_rms(row) -> float:
    v = [row.get(k) for k in ("rms_roll_deg", "rms_pitch_deg", "rms_yaw_deg")]
    if any(x is None or not math.isfinite(x) for x in v):
        return math.nan
    return math.sqrt(sum(x * x for x in v))


def write_summary(rows: list, events: list, path, worst: int = 15) -> None:
    """A PNG: the distribution of the per-log disagreement (RMS over roll, pitch, yaw) and the worst logs, with
    each log's events."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    ok = [r for r in rows if not r.get("error") and math.isfinite(total_rms(r))]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(13, 5.5))
    vals = np.array([total_rms(r) for r in ok])
    if vals.size:
        bins = np.logspace(np.log10(max(vals.min(), 1e-3)), np.log10(max(vals.max(), 1e-2)) + 1e-9, 20)
        ax1.hist(vals, bins=bins, color="tab:blue", edgecolor="white")
        ax1.set_xscale("log")
    ax1.yaxis.set_major_locator(matplotlib.ticker.MaxNLocator(integer=True))
    ax1.set_xlabel("RMS error against the reference, roll/pitch/yaw combined (deg)")
    ax1.set_ylabel("logs")
    n_err = len(rows) - len(ok)
    ax1.set_title(f"{len(rows)} logs: {len(ok)} scored, {n_err} unreadable or unscored; {len(events)} events")
    top = sorted(ok, key=total_rms, reverse=True)[:worst]
    names = [Path(r["log"]).name[:38] for r in top][::-1]
    y = np.arange(len(top))
    left = np.zeros(len(top))
    for k, (axis, col) in enumerate(zip(AXES, ("tab:orange", "tab:green", "tab:purple"))):
        v = np.array([r[f"rms_{axis}_deg"] for r in top][::-1])
        ax2.barh(y, v, left=left, color=col, label=f"RMS {axis}")
        left += v
    for yi, r in zip(y, top[::-1]):
        ref = (r.get("reference") or "").split(" ")[0]  # "truth CSV x.csv" -> "truth"
        ax2.text(left[yi], yi, f"  vs {ref}; {r.get('events') or 0} events", va="center", fontsize=8)
    ax2.set_yticks(y, names, fontsize=8)
    ax2.set_xlabel("deg (stacked per axis)")
    ax2.set_title(f"the {len(top)} logs that disagree most")
    ax2.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
