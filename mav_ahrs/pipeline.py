"""One pipeline for offline work: source (log) -> samples (SI, timestamped) -> estimator -> sinks / scores.

The live service (``mav-ahrs run``) feeds the same ``Estimator`` sample by sample; ``replay`` feeds it a whole log
through ``estimate_batch`` — the same compiled kernel, so both give the same numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .core import layout as L
from .estimator import BatchResult, Estimator, estimate_batch
from .evaluate import Score, score, score_reference_against
from .io.mavlog import SensorLog, read_log
from .params import Params


@dataclass
class ReplayResult:
    log: SensorLog
    params: Params
    batch: BatchResult
    declination_rad: float
    declination_source: str
    vs_truth: Score | None = None
    vs_autopilot: Score | None = None
    autopilot_vs_truth: Score | None = None
    notes: list = field(default_factory=list)

    @property
    def primary(self) -> Score | None:
        """The score shown first: against the truth where present, else against the autopilot."""
        return self.vs_truth if self.vs_truth is not None else self.vs_autopilot


def run_estimator(log: SensorLog, params: Params) -> tuple[BatchResult, float, str]:
    est = Estimator(params)
    if log.declination_rad is not None and math.isfinite(log.declination_rad):
        est.set_declination(log.declination_rad)
        src = log.declination_source or "log COMPASS_DEC"
    else:
        src = "params environment.declination_deg"
    if log.trim_rad is not None:
        est.set_trim(*log.trim_rad)  # the log's AHRS_TRIM_X/Y: score the vehicle body, as ATT is
    res = estimate_batch(log.t_s, log.gyr_rad_s, log.acc_m_s2, log.mag_gauss, log.has_mag, estimator=est,
                         gnss=log.gnss, has_gnss=log.has_gnss)
    return res, est.declination_rad, src


def replay_log(log: SensorLog, params: Params, window=(None, None)) -> ReplayResult:
    batch, decl, src = run_estimator(log, params)
    r = ReplayResult(log=log, params=params, batch=batch, declination_rad=decl, declination_source=src,
                     notes=list(log.notes))
    valid = batch.valid
    if log.truth is not None:
        r.vs_truth = score(batch.t_s, batch.q_nb, valid, log.truth.name, log.truth.t_s, log.truth.euler_rad, window)
    if log.autopilot is not None:
        r.vs_autopilot = score(batch.t_s, batch.q_nb, valid, log.autopilot.name, log.autopilot.t_s,
                               log.autopilot.euler_rad, window)
    if log.truth is not None and log.autopilot is not None:
        lo = max(batch.t_s[valid][0] if valid.any() else -np.inf, window[0] if window[0] is not None else -np.inf)
        hi = window[1]
        r.autopilot_vs_truth = score_reference_against(log.autopilot.t_s, log.autopilot.euler_rad, log.truth.name,
                                                       log.truth.t_s, log.truth.euler_rad, (lo, hi))
    st = batch.stats
    skipped = st["skipped_nonfinite"] + st["skipped_saturated"] + st["skipped_time"]
    if skipped or st["skipped_mag"]:
        r.notes.append(f"skipped samples: {st['skipped_nonfinite']} non-finite, {st['skipped_saturated']} saturated,"
                       f" {st['skipped_time']} out of time order, {st['skipped_mag']} magnetometer")
    if st["gaps"]:
        r.notes.append(f"{st['gaps']} IMU gaps longer than {params.timing.max_dt_s} s")
    return r


def replay(path, params: Params, imu_instance=0, mag_instance: int = 0, window=(None, None),
           progress=None) -> ReplayResult:
    log = read_log(path, imu_instance=imu_instance, mag_instance=mag_instance, progress=progress)
    return replay_log(log, params, window)


def mode_names(modes: np.ndarray) -> list[str]:
    return [L.MODE_NAMES.get(int(m), "?") for m in modes]
