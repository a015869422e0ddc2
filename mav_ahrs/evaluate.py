"""Scoring estimates against a reference attitude (truth or the autopilot's estimate).

Errors are per-axis Euler differences (roll, pitch, yaw; yaw wrapped to ±180°), the paper's Tables 1–4 metric,
RMS over the reference samples inside the estimate's valid span (and the optional time window).  The estimate is
interpolated to the reference times (it is the higher-rate signal): normalised linear interpolation of
quaternions between neighbouring samples.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .core._jit import njit
from .core.quat import quat_from_euler


@dataclass
class Score:
    reference: str
    n: int
    rms_deg: np.ndarray  # (3,) roll, pitch, yaw
    max_deg: np.ndarray  # (3,)
    t_s: np.ndarray  # reference times used
    errors: Callable[[], np.ndarray] | None = field(default=None, repr=False, compare=False)  # → err_deg, on demand
    _err: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def err_deg(self) -> np.ndarray:
        """(n, 3) float32 roll/pitch/yaw error per reference sample, deg: computed again when first asked for (the
        fleet's events, the plots), so that a replay does not hold an array the size of the reference."""
        if self._err is None:
            self._err = self.errors() if self.errors is not None else np.zeros((0, 3), np.float32)
        return self._err

    @property
    def yaw_pitch_roll(self):
        return float(self.rms_deg[2]), float(self.rms_deg[1]), float(self.rms_deg[0])


def interpolate_quat(t_src: np.ndarray, q_src: np.ndarray, t_dst: np.ndarray) -> np.ndarray:
    """nlerp of (N, 4) quaternions at times t_src onto t_dst (inside the span)."""
    idx = np.clip(np.searchsorted(t_src, t_dst, side="right") - 1, 0, len(t_src) - 2)
    return _nlerp(np.ascontiguousarray(t_src, dtype=np.float64), np.ascontiguousarray(q_src, dtype=np.float64),
                  np.ascontiguousarray(t_dst, dtype=np.float64), idx.astype(np.int64))


@njit
def _nlerp(t_src, q_src, t_dst, idx):
    out = np.empty((t_dst.size, 4))
    for k in range(t_dst.size):
        i = idx[k]
        t0, t1 = t_src[i], t_src[i + 1]
        w = (t_dst[k] - t0) / (t1 - t0) if t1 > t0 else 0.0
        w = min(max(w, 0.0), 1.0)
        sgn = 1.0
        if (q_src[i, 0] * q_src[i + 1, 0] + q_src[i, 1] * q_src[i + 1, 1] + q_src[i, 2] * q_src[i + 1, 2]
                + q_src[i, 3] * q_src[i + 1, 3]) < 0:
            sgn = -1.0
        nrm = 0.0
        for j in range(4):
            v = (1 - w) * q_src[i, j] + w * sgn * q_src[i + 1, j]
            out[k, j] = v
            nrm += v * v
        nrm = np.sqrt(nrm)
        for j in range(4):
            out[k, j] /= nrm
    return out


@njit
def _euler_err_deg(t_src, q_src, t_dst, e_ref, idx):
    """(n, 3) roll/pitch/yaw error in deg (wrapped to (-180, 180]) of the nlerp of q_src at t_dst (``_nlerp``,
    ``quat_to_euler``) against the reference Euler angles (rad)."""
    q = _nlerp(t_src, q_src, t_dst, idx)
    out = np.empty((t_dst.size, 3))
    for k in range(t_dst.size):
        w, x, y, z = q[k, 0], q[k, 1], q[k, 2], q[k, 3]
        e0 = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
        e1 = np.arcsin(min(max(2.0 * (w * y - z * x), -1.0), 1.0))
        e2 = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
        for j, e in enumerate((e0, e1, e2)):
            d = np.mod(e - e_ref[k, j] + np.pi, 2.0 * np.pi) - np.pi
            if d == -np.pi:
                d = np.pi
            out[k, j] = np.degrees(d)
    return out


SCORE_CHUNK = 1 << 18  # reference samples scored at a time: the temporaries stay about 30 MB on any log


def _rows(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``a[mask]`` — a view, not a copy, when the rows kept are one contiguous run (the usual case: every sample
    after the alignment is valid)."""
    if mask.size and mask.any():
        i0 = int(np.argmax(mask))
        i1 = mask.size - int(np.argmax(mask[::-1]))
        if mask[i0:i1].all():
            return a[i0:i1]
    return a[mask]


def score(t_est: np.ndarray, q_est: np.ndarray, valid: np.ndarray, ref_name: str, t_ref: np.ndarray,
          euler_ref_rad: np.ndarray, window: tuple[float | None, float | None] = (None, None)) -> Score:
    """RMS and largest roll/pitch/yaw error (deg) of the estimate, interpolated to the reference's times within
    the estimate's span (and ``window``).  Chunked over the reference, so that a long log is scored without
    temporaries the size of the log; the per-sample errors are not kept but computed again (float32) when
    ``Score.err_deg`` is first read."""
    n, ss, mx, tr, _ = _score(t_est, q_est, valid, t_ref, euler_ref_rad, window, False)
    if n == 0:
        return Score(ref_name, 0, np.full(3, np.nan), np.full(3, np.nan), np.zeros(0))

    def errors():
        return _score(t_est, q_est, valid, t_ref, euler_ref_rad, window, True)[4]

    return Score(ref_name, n, np.sqrt(ss / n), mx, tr, errors)


def _score(t_est, q_est, valid, t_ref, euler_ref_rad, window, keep):
    """(n, Σ err², max |err|, the reference times used, the (n, 3) float32 errors if ``keep`` else None)."""
    te = np.ascontiguousarray(_rows(t_est, valid), dtype=np.float64)
    qe = np.ascontiguousarray(_rows(q_est, valid), dtype=np.float64)
    if te.size < 2:
        return 0, None, None, None, np.zeros((0, 3), np.float32)
    lo, hi = te[0], te[-1]
    if window[0] is not None:
        lo = max(lo, window[0])
    if window[1] is not None:
        hi = min(hi, window[1])
    m = (t_ref >= lo) & (t_ref <= hi)
    n = int(m.sum())
    if n == 0:
        return 0, None, None, None, np.zeros((0, 3), np.float32)
    tr = _rows(t_ref, m)
    er = _rows(euler_ref_rad, m)
    err = np.empty((n, 3), dtype=np.float32) if keep else None
    ss = np.zeros(3)
    mx = np.zeros(3)
    for c in range(0, n, SCORE_CHUNK):
        tc = np.ascontiguousarray(tr[c:c + SCORE_CHUNK], dtype=np.float64)
        idx = np.clip(np.searchsorted(te, tc, side="right") - 1, 0, len(te) - 2).astype(np.int64)
        ec = _euler_err_deg(te, qe, tc, np.ascontiguousarray(er[c:c + SCORE_CHUNK], dtype=np.float64), idx)
        ss += np.sum(ec ** 2, axis=0)
        mx = np.maximum(mx, np.max(np.abs(ec), axis=0))
        if keep:
            err[c:c + ec.shape[0]] = ec
    return n, ss, mx, tr, err


def score_reference_against(ref_a_t, ref_a_e, ref_b_name, ref_b_t, ref_b_e, window=(None, None)) -> Score:
    """Score one reference track (e.g. the autopilot's ATT) against another (the truth)."""
    q = quat_from_euler(ref_a_e[:, 0], ref_a_e[:, 1], ref_a_e[:, 2])
    return score(ref_a_t, q, np.ones(ref_a_t.size, bool), ref_b_name, ref_b_t, ref_b_e, window)
