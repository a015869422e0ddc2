"""Scoring estimates against a reference attitude (truth or the autopilot's estimate).

Errors are per-axis Euler differences (roll, pitch, yaw; yaw wrapped to ±180°), the paper's Tables 1–4 metric,
RMS over the reference samples inside the estimate's valid span (and the optional time window).  The estimate is
interpolated to the reference times (it is the higher-rate signal): normalised linear interpolation of
quaternions between neighbouring samples.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .core.quat import quat_from_euler, quat_to_euler, wrap_pi


@dataclass
class Score:
    reference: str
    n: int
    rms_deg: np.ndarray  # (3,) roll, pitch, yaw
    max_deg: np.ndarray  # (3,)
    t_s: np.ndarray  # reference times used
    err_deg: np.ndarray  # (n, 3)

    @property
    def yaw_pitch_roll(self):
        return float(self.rms_deg[2]), float(self.rms_deg[1]), float(self.rms_deg[0])


def interpolate_quat(t_src: np.ndarray, q_src: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """nlerp of (N, 4) quaternions at times t_src onto t_dst (inside the span)."""
    idx = np.clip(np.searchsorted(t_src, t_dst, side="right") - 1, 0, len(t_src) - 2)
    t0, t1 = t_src[idx], t_src[idx + 1]
    w = np.clip((t_dst - t0) / np.where(t1 > t0, t1 - t0, 1.0), 0.0, 1.0)[:, None]
    q0, q1 = q_src[idx], q_src[idx + 1].copy()
    flip = np.sum(q0 * q1, axis=1) < 0
    q1[flip] *= -1
    q = (1 - w) * q0 + w * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def score(t_est: np.ndarray, q_est: np.ndarray, valid: np.ndarray, ref_name: str, t_ref: np.ndarray,
          euler_ref_rad: np.ndarray, window: tuple[float | None, float | None] = (None, None)) -> Score:
    te, qe = t_est[valid], q_est[valid]
    if te.size < 2:
        return Score(ref_name, 0, np.full(3, np.nan), np.full(3, np.nan), np.zeros(0), np.zeros((0, 3)))
    lo, hi = te[0], te[-1]
    if window[0] is not None:
        lo = max(lo, window[0])
    if window[1] is not None:
        hi = min(hi, window[1])
    m = (t_ref >= lo) & (t_ref <= hi)
    if m.sum() == 0:
        return Score(ref_name, 0, np.full(3, np.nan), np.full(3, np.nan), np.zeros(0), np.zeros((0, 3)))
    tr = t_ref[m]
    qi = interpolate_quat(te, qe, tr)
    err = np.degrees(wrap_pi(quat_to_euler(qi) - euler_ref_rad[m]))
    return Score(ref_name, int(m.sum()), np.sqrt(np.mean(err ** 2, axis=0)), np.max(np.abs(err), axis=0), tr, err)


def score_reference_against(ref_a_t, ref_a_e, ref_b_name, ref_b_t, ref_b_e, window=(None, None)) -> Score:
    """Score one reference track (e.g. the autopilot's ATT) against another (the truth)."""
    q = quat_from_euler(ref_a_e[:, 0], ref_a_e[:, 1], ref_a_e[:, 2])
    return score(ref_a_t, q, np.ones(ref_a_t.size, bool), ref_b_name, ref_b_t, ref_b_e, window)
