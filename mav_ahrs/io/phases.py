"""Flight phases from what a log says of itself: ArduPilot EV events, a telemetry log's armed flag, PX4's
vehicle_status.  ``flight`` intervals are [(start s, end s)] on the log's IMU clock; the replay reports them beside
the score and ``--in-flight`` scores them only.

* dataflash ``EV``: NOT_LANDED (28) starts a flight, LAND_COMPLETE (18) or DISARMED (11) ends it; without
  NOT_LANDED, ARMED (10) / AUTO_ARMED (15) start it.  Old logs' EV has no time field: the time of the IMU record
  before it in the file.
* telemetry: the autopilot's HEARTBEAT base_mode MAV_MODE_FLAG_SAFETY_ARMED (armed = in flight, a bound), timed
  by the latest IMU sample before it.
* ULog: ``vehicle_status.arming_state`` 2 (armed).
"""
from __future__ import annotations

import numpy as np

EV_ARMED, EV_DISARMED, EV_AUTO_ARMED, EV_LAND_COMPLETE, EV_NOT_LANDED = 10, 11, 15, 18, 28
MAV_MODE_FLAG_SAFETY_ARMED = 128


def intervals(times, on, t_end: float) -> list:
    """[(start, end)] where the boolean ``on`` holds (a state sampled at ``times``), the last one open to t_end."""
    out = []
    start = None
    for t, v in zip(times, on):
        if v and start is None:
            start = float(t)
        elif not v and start is not None:
            if t > start:
                out.append((start, float(t)))
            start = None
    if start is not None and t_end > start:
        out.append((start, float(t_end)))
    return out


def from_events(t_ev, ids, t_end: float) -> list:
    """Flight intervals from ArduPilot EV ids at times t_ev (see the module docstring)."""
    ids = [int(i) for i in ids]
    use_landed = EV_NOT_LANDED in ids
    starts = {EV_NOT_LANDED} if use_landed else {EV_ARMED, EV_AUTO_ARMED}
    ends = {EV_LAND_COMPLETE, EV_DISARMED}
    times, on = [], []
    for t, i in sorted(zip(t_ev, ids), key=lambda x: x[0]):
        if i in starts:
            times.append(t)
            on.append(True)
        elif i in ends:
            times.append(t)
            on.append(False)
    return intervals(times, on, t_end)


def clip(flight: list, t0: float | None, t1: float | None) -> list:
    lo = -np.inf if t0 is None else t0
    hi = np.inf if t1 is None else t1
    return [(max(a, lo), min(b, hi)) for a, b in flight if min(b, hi) > max(a, lo)]


def describe(flight: list) -> str:
    if not flight:
        return "the log says nothing of its flight phases"
    total = sum(b - a for a, b in flight)
    spans = ", ".join(f"{a:.1f}-{b:.1f} s" for a, b in flight[:4]) + (" ..." if len(flight) > 4 else "")
    return f"in flight {total:.1f} s ({spans})"
