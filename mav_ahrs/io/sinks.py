"""Offline sinks: CSV (one row per IMU sample), JSON summary, PNG plot of the angle errors."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..core import state as L
from ..core.quat import quat_to_euler
from ..errors import MavAhrsError
from . import table

MODE_IDS = {name: code for code, name in L.MODE_NAMES.items()}
CSV_COLUMNS = table.CSV_COLUMNS


def _open_out(path, mode="w"):
    try:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        return open(path, mode, newline="") if "b" not in mode else open(path, mode)
    except OSError as e:
        raise MavAhrsError(f"cannot write {path}: {e.strerror}: choose a writable path") from None


class CsvSink:
    """Streaming CSV of estimates, one row per accepted IMU sample (the columns of CSV_COLUMNS); a session sink
    (``on_estimate``) live.  Replay writes the same rows from the batch arrays (``result_table``) through the same
    row builder and formatter (``io/table.py``): the same bytes either way."""

    def __init__(self, path):
        self.path = path
        self.f = _open_out(path, "wb")
        self.f.write(table.csv_header())
        self.rows = 0

    def write(self, t_s, q, euler_rad, mode: int, alpha, gb, heading_var, tilt_var, status: int,
              recoveries: int) -> None:
        """``heading_var`` P_DD + the heading's consider variance, ``tilt_var`` P_NN + P_EE + the tilt's (rad²):
        written as 1σ in degrees."""
        self.f.write(table.csv_bytes(table.table_arrays(t_s, q, euler_rad, mode, alpha, gb, heading_var, tilt_var,
                                                        status, recoveries)))
        self.rows += 1

    def on_estimate(self, e, status: int) -> None:
        if not e.aligned:
            return  # no attitude row before the alignment has finished (its yaw may not have seen a compass)
        self.write(e.time_s, e.q_nb, e.euler_rad, MODE_IDS[e.mode], e.alpha_m_s2,
                   e.gyro_bias_rad_s, e.p_diag[2] + e.heading_consider_var,
                   e.p_diag[0] + e.p_diag[1] + e.tilt_consider_var, status, e.recoveries)

    def on_rows(self, t_s, q_nb, info) -> None:
        """A live block's rows (``Session.push_imu_block``): those ``on_estimate`` writes one at a time (accepted,
        aligned), as ``result_table`` picks them for a replay."""
        rows = rows_table(t_s, q_nb, info)
        if rows.shape[0]:
            self.f.write(table.csv_bytes(rows))
            self.rows += int(rows.shape[0])

    def close(self) -> None:
        self.f.close()


def result_table(result) -> np.ndarray:
    """The rows of accepted IMU samples once aligned, in ``table.COLUMNS`` order; ``time_s`` is the log's own
    sample time."""
    b = result.batch
    return rows_table(b.t_s, b.q_nb, b.info)


def rows_table(t_s, q_nb, info) -> np.ndarray:
    """``result_table`` of per-sample arrays (time s, attitude, the kernel's info columns): the valid rows only
    (``BatchResult.valid``)."""
    rows = np.flatnonzero(L.valid_status(info[:, L.I_STATUS]))
    inf, q = info[rows], q_nb[rows]
    return table.table_arrays(t_s[rows], q, quat_to_euler(q), inf[:, L.I_MODE], inf[:, L.I_ALPHA],
                              inf[:, L.I_GB:L.I_GB + 3], L.reported_heading_var(inf), L.reported_tilt_var(inf),
                              inf[:, L.I_STATUS], inf[:, L.I_RECOV])


def _score_dict(s):
    if s is None:
        return None
    f = lambda v: None if not math.isfinite(v) else round(float(v), 4)  # noqa: E731
    return {"reference": s.reference, "samples": s.n, "rms_deg": {"roll": f(s.rms_deg[0]), "pitch": f(s.rms_deg[1]),
                                                                  "yaw": f(s.rms_deg[2])},
            "max_deg": {"roll": f(s.max_deg[0]), "pitch": f(s.max_deg[1]), "yaw": f(s.max_deg[2])}}


def summary_dict(result) -> dict:
    b = result.batch
    modes = b.mode[b.valid]
    counts = {L.MODE_NAMES[m]: int((modes == m).sum()) for m in (L.MODE_NON_ACC, L.MODE_LOW_ACC, L.MODE_HIGH_ACC)}
    return {
        "log": result.log.path,
        "kind": result.log.kind,
        "imu_source": result.log.imu_source,
        "mag_source": result.log.mag_source,
        "strategy": result.params.strategy,
        "declination_deg": round(math.degrees(result.declination_rad), 4),
        "declination_source": result.declination_source,
        "heading_sigma": result.heading_sigma(),
        "compass_noise_gauss": result.compass_noise_gauss,
        "samples": b.stats,
        "reboots": int(result.segment[-1]) if result.segment is not None and result.segment.size else 0,
        "mode_counts": counts,
        "vs_truth": _score_dict(result.vs_truth),
        "vs_autopilot": _score_dict(result.vs_autopilot),
        "autopilot_vs_truth": _score_dict(result.autopilot_vs_truth),
        "final_gyro_bias_rad_s": [round(float(v), 7) for v in b.info[-1, L.I_GB:L.I_GB + 3]] if len(b.t_s) else None,
        "notes": result.notes,
    }


def write_json(result, path) -> None:
    with _open_out(path) as f:
        json.dump(summary_dict(result), f, indent=2)
        f.write("\n")


PLOT_SUFFIXES = (".png", ".pdf", ".svg")


def check_plot_path(path) -> None:
    """Before a replay: a suffix matplotlib writes, and matplotlib itself (one-line errors)."""
    suffix = Path(path).suffix.lower()
    if suffix not in PLOT_SUFFIXES:
        raise MavAhrsError(f"--plot {path}: give a {', '.join(PLOT_SUFFIXES)} file")
    try:
        import matplotlib  # noqa: F401
    except ImportError:
        raise MavAhrsError("--plot needs matplotlib: pip install 'mav-ahrs[plot]'") from None


def write_plot(result, path, window=(None, None)) -> None:
    """Estimate and reference angles, the angle errors, α and the adaptive mode over time (``window``: the score's
    --start / --end, applied to every panel).  Needs matplotlib (``pip install mav-ahrs[plot]``)."""
    check_plot_path(path)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.primary
    b = result.batch
    lo = window[0] if window[0] is not None else -np.inf
    hi = window[1] if window[1] is not None else np.inf
    m = b.valid & (b.t_s >= lo) & (b.t_s <= hi)
    fig, axes = plt.subplots(5, 1, figsize=(10, 11), sharex=True)
    e = np.degrees(b.euler_rad)
    names = ("roll", "pitch", "yaw")
    for k, col in enumerate(("tab:blue", "tab:orange", "tab:green")):
        axes[0].plot(b.t_s[m], e[m, k], lw=0.8, color=col, label=f"{names[k]} (mav-ahrs)")
    ref = result.log.truth if result.vs_truth is not None else result.log.autopilot
    if ref is not None:
        rm = (ref.t_s >= lo) & (ref.t_s <= hi)
        for k, col in enumerate(("tab:blue", "tab:orange", "tab:green")):
            axes[0].plot(ref.t_s[rm], np.degrees(ref.euler_rad[rm, k]), lw=0.8, ls="--", color=col, alpha=0.7,
                         label=f"{names[k]} ({ref.name})")
    axes[0].set_ylabel("angle (deg)")
    axes[0].legend(fontsize=7, ncol=2, loc="upper right")
    axes[0].grid(True, alpha=0.3)
    if s is not None and s.n:
        for k in range(3):
            axes[1].plot(s.t_s, s.err_deg[:, k], lw=0.8, label=f"{names[k]}: RMS {s.rms_deg[k]:.3f}°")
        axes[1].set_title(f"error against {s.reference}", fontsize=9, loc="left")
        axes[1].legend(fontsize=7, loc="upper right")
    axes[1].set_ylabel("error (deg)")
    axes[1].grid(True, alpha=0.3)
    axes[2].plot(b.t_s[m], b.alpha[m], lw=0.6, color="tab:purple")
    axes[2].set_ylabel("α (m/s²)")
    axes[2].grid(True, alpha=0.3)
    axes[3].step(b.t_s[m], b.mode[m], where="post", lw=0.8, color="tab:red")
    axes[3].set_yticks([-1, 0, 1, 2], ["align", "non-acc", "low-acc", "high-acc"], fontsize=7)
    axes[3].set_ylabel("mode")
    axes[3].grid(True, alpha=0.3)
    axes[4].plot(b.t_s[m], np.degrees(b.gyro_bias[m]), lw=0.8)
    axes[4].set_ylabel("gyro bias (°/s)")
    axes[4].set_xlabel("log time (s)")
    axes[4].grid(True, alpha=0.3)
    fig.suptitle(f"{Path(result.log.path).name} — {result.params.strategy}")
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=90)
    except (OSError, ValueError) as e:
        raise MavAhrsError(f"cannot write {path}: {getattr(e, 'strerror', None) or e}: choose a writable path") \
            from None
    finally:
        plt.close(fig)
