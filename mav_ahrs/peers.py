"""The peer filters on a flight log's own samples (``mav-ahrs compare LOG --peers vqf,…``), scored as our estimate
is: against the same reference, in the same window.

A peer gets the IMU rows the estimator gets (the log's IMU instance or blend, ``--imu``), each with the latest
magnetometer sample (gauss → µT), at the log's median IMU rate, from the first row with a magnetometer sample on;
rows that are not finite or do not move time forward are left out (the estimator skips them too).  Its attitude
(body → ENU, magnetic north) is turned as our estimate of the same replay was: NED, true north by the session's
declination, the vehicle frame by its trim (AHRS_TRIM_X/Y, as ArduPilot's ATT and SIM are).  The peers run at their documented
defaults (``broad.run_peer``): none of them takes GNSS, so where our default uses it the comparison says what GNSS
aiding is worth, not only the filter.
"""
from __future__ import annotations

import numpy as np

from .broad import Trial, enu_to_ned, hold_last, run_peer
from .core.quat import quat_conj, quat_from_euler, quat_mul
from .evaluate import Score, score

PEER_LABELS = {"vqf": "VQF (9D, defaults)", "vqf-offline": "VQF offline (9D)", "madgwick": "Madgwick (β 0.1)",
               "mahony": "Mahony (defaults)", "fusion": "Fusion (x-io example)"}


def _mag_rows(log) -> np.ndarray:
    return np.asarray(log.has_mag) & np.isfinite(log.mag_gauss).all(axis=1)


def peer_rows(log) -> np.ndarray:
    """The IMU rows a peer is given: finite gyro and accelerometer, time moving forward, a magnetometer sample
    already seen."""
    t = np.asarray(log.t_s, float)
    ok = np.isfinite(t) & np.isfinite(log.gyr_rad_s).all(axis=1) & np.isfinite(log.acc_m_s2).all(axis=1)
    latest = np.maximum.accumulate(np.where(ok, t, -np.inf))
    ok &= t > np.concatenate([[-np.inf], latest[:-1]])  # later than every finite row before it
    return ok & (np.cumsum(_mag_rows(log)) > 0)


def peer_on_log(name: str, res, window=(None, None)) -> Score:
    """``name`` (one of ``broad.PEERS``) on the samples of ``res.log`` (a ``pipeline.ReplayResult``), turned by its
    declination and trim; its RMS roll, pitch, yaw against the log's truth where it has one, else the autopilot's
    attitude, within ``window``."""
    log = res.log
    rows = peer_rows(log)
    ref = log.truth if log.truth is not None else log.autopilot
    if rows.sum() < 2 or ref is None:
        return Score(ref.name if ref is not None else "", 0, np.full(3, np.nan), np.full(3, np.nan), np.zeros(0))
    t = np.asarray(log.t_s, float)[rows]
    rate = 1.0 / float(np.median(np.diff(t)))
    mag_ut = hold_last(np.where(_mag_rows(log)[:, None], log.mag_gauss, np.nan))[rows] * 100.0
    trial = Trial("log", "", rate, log.gyr_rad_s[rows], log.acc_m_s2[rows], mag_ut, None, None)
    q = enu_to_ned(np.asarray(run_peer(name, trial), float))
    q = quat_mul(quat_from_euler(0.0, 0.0, res.declination_rad), q)  # magnetic -> true north
    q = quat_mul(q, quat_conj(quat_from_euler(res.trim_rad[0], res.trim_rad[1], 0.0)))  # board -> vehicle
    return score(t, q, np.isfinite(q).all(axis=1), ref.name, ref.t_s, ref.euler_rad, window)
