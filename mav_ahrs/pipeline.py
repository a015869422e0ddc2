"""Offline work: a log (``SensorLog``) -> the one ``Session`` (its batch fast path) -> scores and sinks.

The live service drives the same ``Session`` event by event; both call the same compiled kernel, so a live run
and a replay of its recording give the same numbers.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .estimator import BatchResult
from .evaluate import Score, score, score_reference_against
from .io.mavlog import read_log
from .params import Params
from .samples import Reference, SensorLog
from .session import Session
from .vehicle import ARDUPILOT_PARAMS


@dataclass
class ReplayResult:
    log: SensorLog
    params: Params
    batch: BatchResult
    declination_rad: float
    declination_source: str
    compass_noise_source: str = "params"
    compass_noise_gauss: float = 0.0  # the magnetometer noise the heading row used at the end (0: compass_std_deg)
    trim_rad: tuple = (0.0, 0.0)  # the board -> vehicle trim (roll, pitch) the estimate was turned by at the end
    vs_truth: Score | None = None
    vs_autopilot: Score | None = None
    autopilot_vs_truth: Score | None = None
    notes: list = field(default_factory=list)
    segment: np.ndarray | None = None  # boot segment of each IMU row

    def heading_sigma(self) -> str:
        """What sized the heading row, for the replay summary."""
        if self.compass_noise_gauss > 0.0:
            return f"from {self.compass_noise_gauss:g} gauss ({self.compass_noise_source})"
        o = self.params.options
        at = f" per sample at {o.r_reference_rate_hz:g} Hz" if o.heading_rate_aware and o.r_reference_rate_hz else ""
        return f"{self.params.sensor.compass_std_deg:g}°{at} (params compass_std_deg)"

    @property
    def primary(self) -> Score | None:
        """The score shown first: against the truth where present, else against the autopilot."""
        return self.vs_truth if self.vs_truth is not None else self.vs_autopilot


def run_session(log: SensorLog, params: Params, progress=None) -> tuple[BatchResult, np.ndarray, Session]:
    """The log through the one session (the batch fast path): (batch, segment of each row, the session)."""
    ses = Session(params, expect=ARDUPILOT_PARAMS if log.autopilot_params else (), progress=progress)
    batch, seg = ses.run_log(log)
    return batch, seg, ses


def score_segments(batch: BatchResult, seg: np.ndarray, ref: Reference, window=(None, None)) -> Score:
    """Score the estimate against a reference boot segment by boot segment (a reboot restarts both clocks)."""
    valid = batch.valid
    ref_seg = ref.segment if ref.segment is not None else np.zeros(ref.t_s.size, dtype=np.int64)
    if not seg.any() and not ref_seg.any():
        return score(batch.t_s, batch.q_nb, valid, ref.name, ref.t_s, ref.euler_rad, window)
    parts = []
    for k in np.unique(seg):
        rows, rr = seg == k, ref_seg == k
        if rr.any():
            parts.append(score(batch.t_s[rows], batch.q_nb[rows], valid[rows], ref.name, ref.t_s[rr],
                               ref.euler_rad[rr], window))
    parts = [p for p in parts if p.n]
    if not parts:
        return score(batch.t_s[:0], batch.q_nb[:0], valid[:0], ref.name, ref.t_s, ref.euler_rad, window)
    n = sum(p.n for p in parts)
    rms = np.sqrt(sum(p.n * p.rms_deg ** 2 for p in parts) / n)
    return Score(ref.name, n, rms, np.max([p.max_deg for p in parts], axis=0),
                 np.concatenate([p.t_s for p in parts]), lambda: np.concatenate([p.err_deg for p in parts]))


def replay_log(log: SensorLog, params: Params, window=(None, None), progress=None) -> ReplayResult:
    batch, seg, ses = run_session(log, params, progress)
    r = ReplayResult(log=log, params=params, batch=batch, declination_rad=ses.est.declination_rad,
                     declination_source=ses.declination_source, compass_noise_source=ses.compass_noise_source,
                     compass_noise_gauss=ses.est.compass_noise_gauss, trim_rad=ses.est.trim_rad,
                     notes=list(log.notes), segment=seg)
    valid = batch.valid
    if log.truth is not None:
        r.vs_truth = score_segments(batch, seg, log.truth, window)
    if log.autopilot is not None:
        r.vs_autopilot = score_segments(batch, seg, log.autopilot, window)
    if log.truth is not None and log.autopilot is not None and not seg.any():
        lo = max(batch.t_s[valid][0] if valid.any() else -np.inf, window[0] if window[0] is not None else -np.inf)
        hi = window[1]
        r.autopilot_vs_truth = score_reference_against(log.autopilot.t_s, log.autopilot.euler_rad, log.truth.name,
                                                       log.truth.t_s, log.truth.euler_rad, (lo, hi))
    st = batch.stats
    off_clock = ses.n.clock_dropped  # fed with a NaN time: the estimator counted them as non-finite too
    skipped = st["skipped_nonfinite"] + st["skipped_saturated"] + st["skipped_time"]
    if skipped or st["skipped_mag"]:
        r.notes.append(f"skipped samples: {st['skipped_nonfinite'] - off_clock} non-finite, {off_clock} off the "
                       f"clock (a time stamp jump no run of samples confirmed), {st['skipped_saturated']} saturated,"
                       f" {st['skipped_time']} out of time order, {st['skipped_mag']} magnetometer")
    if st["acc_saturated"]:
        r.notes.append(f"{st['acc_saturated']} accelerometer values at their range (or dead) skipped: those samples' "
                       f"rates integrated alone")
    if st["imu_gaps"]:
        r.notes.append(f"{st['imu_gaps']} IMU gaps longer than {params.timing.max_dt_s} s")
    if ses.n.reboots:
        r.notes.append(f"{ses.n.reboots} reboot(s): the estimator re-aligned, scores are per boot segment")
    if st["recoveries"] or st["bounded"]:
        r.notes.append(f"divergence guard: {st['recoveries']} re-initialisation(s) from the sensors after "
                       f"{params.adaptive.recovery_s:g} s of rejected rows, {st['bounded']} epoch(s) with the gyro "
                       f"bias or scale at its bound")
    return r


def replay(path, params: Params, imu_instance=0, mag_instance: int = 0, window=(None, None),
           progress=None) -> ReplayResult:
    log = read_log(path, imu_instance=imu_instance, mag_instance=mag_instance, progress=progress)
    return replay_log(log, params, window)
