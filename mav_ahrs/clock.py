"""The clock rule: when a sensor's time stamps jump, is it a reboot, a gap, or one bad time stamp?

One rule for live (``Session.push``, a sample at a time) and replay (``Session.run_log`` and ``samples.segments_of``,
a whole array), in one compiled step function, so both give the same answer on the same stream.

A time stamp more than ``JUMP_S`` behind the latest accepted one, or further ahead of it than ``AHEAD_STEPS`` sample
intervals (at least ``AHEAD_MIN_S``, at most ``JUMP_S``; the interval is learnt from the stream), starts a *run*: the
sample is held, not used.  (A bad stamp a little ahead, used at once, would make the genuine samples after it look
out of order until the real clock catches up: the bound on how far ahead keeps that short.)  The run is
**confirmed** when ``CONFIRM_SAMPLES`` finite samples in a row hold the new time base (each off the old base in the
same direction, and within ``JUMP_S`` of the one before):

* backwards: a **reboot** of the source (its clock restarted): the estimator re-aligns, a new segment starts at the
  run's first sample;
* forwards: a **gap** (the link or the logger was silent): the samples are used, the estimator's gap handling
  (``core.covariance``) takes the jump.

A sample back on the old base (or the end of the stream) before that **rejects** the run: its samples are dropped
(fed with a NaN time, so the estimator skips and counts them).  So one bad time stamp, a spoofed packet with the
autopilot's system id, or a damaged record is never a reboot, and a single far-future stamp cannot make the real
stream look like it is going backwards.

The cost: a genuine reboot or gap is acted on ``CONFIRM_SAMPLES - 1`` samples late (12 ms at 400 Hz, 0.2 s at
25 Hz); the held samples are then used in order, so nothing is lost.
"""
from __future__ import annotations

import math

import numpy as np

from .core._jit import njit
from .samples import REBOOT_BACKSTEP_S

JUMP_S = REBOOT_BACKSTEP_S  # a time stamp this far behind the accepted clock starts a run (at most this far ahead)
AHEAD_STEPS = 8.0  # ... or this many sample intervals ahead of it (the interval learnt from the stream) ...
AHEAD_MIN_S = 0.05  # ... but never less than this
CONFIRM_SAMPLES = 5  # finite samples in a row on the new base that confirm it
DT_GAIN = 0.05  # the sample interval's running average: weight of each new step

# verdicts of ``clock_step`` on one sample
ACCEPT = 0  # used now
HOLD = 1  # held: a run is open (the caller keeps it, in order, with whatever arrives meanwhile)
CONFIRM_REBOOT = 2  # the held run and this sample: a reboot before the run's first sample, then all used
CONFIRM_GAP = 3  # the held run and this sample: used (a gap before the run)
REJECT_ACCEPT = 4  # the held run is dropped; this sample is used
REJECT_HOLD = 5  # the held run is dropped; this sample opens a new run

# the state: [accepted clock (NaN: none yet), run direction (0 none, -1 back, +1 ahead), finite samples in the run,
# the run's latest time, the run's largest time, the sample interval (NaN: not known yet)]
N_STATE = 6


def new_state() -> np.ndarray:
    st = np.zeros(N_STATE)
    st[0] = math.nan
    st[5] = math.nan
    return st


@njit
def _ahead_s(st, jump_s):
    """How far ahead of the accepted clock a time stamp may be and still be used at once."""
    dt = st[5]
    if not math.isfinite(dt):
        return jump_s
    return min(jump_s, max(AHEAD_MIN_S, AHEAD_STEPS * dt))


@njit
def _use(st, t):
    """Take ``t`` on the accepted clock (it only moves forward) and learn the sample interval from it."""
    step = t - st[0]
    if step > 0.0:
        st[5] = step if not math.isfinite(st[5]) else (1.0 - DT_GAIN) * st[5] + DT_GAIN * step
        st[0] = t


@njit
def _open_run(st, t, direction):
    st[1] = direction
    st[2] = 1.0
    st[3] = t
    st[4] = t


@njit
def clock_step(st, t, jump_s, confirm):
    """The verdict on one time stamp ``t`` (s), updating ``st`` (see the module docstring)."""
    if not math.isfinite(t):  # skipped by the estimator anyway; inside a run it stays in order with the run
        return HOLD if st[1] != 0.0 else ACCEPT
    acc = st[0]
    if not math.isfinite(acc):  # the first time stamp
        st[0] = t
        return ACCEPT
    ahead = _ahead_s(st, jump_s)
    if st[1] != 0.0:
        d = st[1]
        off = t < acc - jump_s if d < 0 else t > acc + ahead
        if off and abs(t - st[3]) <= jump_s:
            st[2] += 1.0
            st[3] = t
            st[4] = max(st[4], t)
            if st[2] >= confirm:
                st[0] = st[4]  # the new clock (a gap or a restart: not a sample interval)
                st[1] = 0.0
                st[2] = 0.0
                return CONFIRM_REBOOT if d < 0 else CONFIRM_GAP
            return HOLD
        st[1] = 0.0  # rejected: the run was bad time stamps; this sample on its own
        st[2] = 0.0
        if t < acc - jump_s or t > acc + ahead:
            _open_run(st, t, -1.0 if t < acc else 1.0)
            return REJECT_HOLD
        _use(st, t)
        return REJECT_ACCEPT
    if t < acc - jump_s or t > acc + ahead:
        if confirm <= 1:
            st[0] = t
            return CONFIRM_REBOOT if t < acc else CONFIRM_GAP
        _open_run(st, t, -1.0 if t < acc else 1.0)
        return HOLD
    _use(st, t)
    return ACCEPT


@njit
def clock_run(st, t, lo, hi, jump_s, confirm):
    """``clock_step`` on t[lo], t[lo+1], … until a verdict is not ACCEPT (the live fast lane's blocks).  Returns (the
    first index not accepted, or ``hi``; its verdict, or ACCEPT; the accepted clock before that step; the last
    finite time stamp stepped)."""
    last = math.nan
    for i in range(lo, hi):
        before = st[0]
        ti = t[i]
        if math.isfinite(ti):
            last = ti
        v = clock_step(st, ti, jump_s, confirm)
        if v != ACCEPT:
            return i, v, before, last
    return hi, ACCEPT, st[0], last


@njit
def _verdicts(t, jump_s, confirm, reboot_at, dropped):
    st = np.zeros(N_STATE)
    st[0] = np.nan
    st[5] = np.nan
    n = t.size
    run_start = -1
    for i in range(n):
        v = clock_step(st, t[i], jump_s, confirm)
        if v == HOLD:
            if run_start < 0:
                run_start = i
        elif v == CONFIRM_REBOOT or v == CONFIRM_GAP:
            s = run_start if run_start >= 0 else i
            if v == CONFIRM_REBOOT:
                reboot_at[s] = True
            run_start = -1
        elif v == REJECT_ACCEPT or v == REJECT_HOLD:
            for k in range(run_start, i):
                dropped[k] = True
            run_start = i if v == REJECT_HOLD else -1
    if run_start >= 0:  # the stream ended inside a run: never confirmed
        for k in range(run_start, n):
            dropped[k] = True


def clock_verdicts(t_s, jump_s: float = JUMP_S, confirm: int = CONFIRM_SAMPLES) -> tuple[np.ndarray, np.ndarray]:
    """For a whole stream of time stamps (arrival order): (reboot_at, dropped), bool arrays.  ``reboot_at[i]``: a
    reboot happens before sample i (a new segment starts there); ``dropped[i]``: sample i belongs to a rejected
    run (NaN stamps inside a rejected run are marked too: they are skipped either way)."""
    t = np.ascontiguousarray(t_s, dtype=np.float64)
    reboot_at = np.zeros(t.size, dtype=np.bool_)
    dropped = np.zeros(t.size, dtype=np.bool_)
    if t.size:
        _verdicts(t, float(jump_s), int(confirm), reboot_at, dropped)
    return reboot_at, dropped
