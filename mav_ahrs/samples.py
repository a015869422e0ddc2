"""The one data model every source produces and the session consumes: SI units, body FRD, the sensor's own clock.

Sources (the live MAVLink link, a CAN bus, a dataflash/telemetry/CAN log) emit **events** in arrival order:

* ``ImuSample``        one IMU sample, with the magnetometer sample that came with (or just before) it;
* ``GnssSample``       a GNSS velocity; ``t_s`` None = stamped by the session with the IMU clock at arrival;
* ``ParamValue``       an autopilot parameter (COMPASS_DEC, COMPASS_AUTODEC, AHRS_TRIM_X/Y: values as ArduPilot
                       stores them, rad for the angles, 0/1 for flags);
* ``GpsFix``           the position of a 3-D fix (for the World Magnetic Model declination of COMPASS_AUTODEC);
* ``AutopilotAttitude`` the autopilot's own estimate (vehicle frame), on the autopilot's boot clock;
* ``Reboot``           the source knows its clock restarted.

A log read into memory is a ``SensorLog``: the same events as arrays (IMU rows with the magnetometer and GNSS
samples merged onto the row they precede, ``merge_onto_imu``) plus the sparse ``controls`` (parameters, fixes)
at the row before which they arrived.  ``SensorLog.events()`` gives them back one at a time, so a test can feed the
very same events to the session's per-event path and its batch path.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

REBOOT_BACKSTEP_S = 2.0  # a clock going back by more than this is a reboot of its source (a late packet of a
# 4 Hz RAW_IMU stream is 1 s behind; a rebooted ArduPilot restarts its boot clock near 0)


@dataclass
class ImuSample:
    """One IMU sample: time on the sensor's clock (s), body rate (rad/s), specific force (m/s²), and the
    magnetometer (gauss) when this sample brings a new one (None otherwise)."""

    t_s: float
    gyr_rad_s: tuple
    acc_m_s2: tuple
    mag_gauss: tuple | None = None


@dataclass
class GnssSample:
    """A GNSS velocity (NED, m/s; v_D may be NaN).  ``t_s``: when it arrived on the IMU clock, or None to let the
    session stamp it with the latest IMU time (sources whose GNSS time is not the IMU clock: MAVLink links)."""

    vel_ned_m_s: tuple
    t_s: float | None = None
    speed_acc_m_s: float = float("nan")  # the receiver's speed accuracy (GPS_RAW_INT vel_acc, GPA SAcc, Fix2
    #                                        velocity covariance, ULog s_variance_m_s); NaN: not given


@dataclass
class ParamValue:
    """An autopilot parameter as the autopilot stores it (``name``: ArduPilot's; ``source``: the parameter it
    came from when another autopilot's was translated, e.g. PX4's EKF2_MAG_DECL)."""

    name: str
    value: float
    source: str = ""


@dataclass
class GpsFix:
    """The position of a 3-D fix: latitude, longitude (deg), altitude (m above MSL), and when it was (UTC, s since
    1970; NaN when the source does not say): the World Magnetic Model's date."""

    lat_deg: float
    lon_deg: float
    alt_m: float
    utc_s: float = float("nan")


GPS_EPOCH_UTC_S = 315_964_800.0  # 1980-01-06, GPS week 0


def gps_week_utc_s(week, week_ms) -> float:
    """UTC s since 1970 of a GPS week and its milliseconds (dataflash GWk, GMS; leap seconds ignored: the WMM needs
    the date); NaN for a week of 0 (no GPS time yet) or a damaged one."""
    try:
        w, ms = float(week), float(week_ms)
    except (TypeError, ValueError):
        return float("nan")
    if not (0 < w < 10_000 and 0 <= ms <= 604_800_000):
        return float("nan")
    return GPS_EPOCH_UTC_S + w * 604_800.0 + ms * 1e-3


@dataclass
class AutopilotAttitude:
    """The autopilot's attitude (vehicle frame, rad) at its boot time ``t_s`` (s)."""

    t_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float


@dataclass
class Reboot:
    """The source's clock restarted (the session also detects it from time going back)."""

    why: str


def merge_onto_imu(t_imu: np.ndarray, t_ev: np.ndarray, values: np.ndarray):
    """Attach each event (magnetometer, GNSS) at time ``t_ev`` to the first IMU row at or after it; the latest one
    wins.  Returns (rows (N, k) NaN where none, has (N,) bool)."""
    n = t_imu.size
    values = np.asarray(values, float)
    k = values.shape[1] if values.ndim == 2 else 1
    values = values.reshape(len(t_ev), k)
    out = np.full((n, k), np.nan)
    has = np.zeros(n, dtype=bool)
    if len(t_ev) and n:
        idx = np.searchsorted(t_imu, t_ev, side="left")
        ok = idx < n
        out[idx[ok]] = values[ok]
        has[idx[ok]] = True
    return out, has


@dataclass
class Reference:
    """A reference attitude track: truth (SIM/SIMSTATE) or the autopilot's own estimate (ATT/ATTITUDE)."""

    name: str  # message name it came from
    t_s: np.ndarray  # (M,) on the same clock as the IMU samples
    euler_rad: np.ndarray  # (M, 3) roll, pitch, yaw
    segment: np.ndarray | None = None  # (M,) boot segment (``segments_of``); None: one segment


@dataclass
class SensorLog:
    """A log in memory: IMU rows with the magnetometer and GNSS samples merged in (``has_mag[i]``: a new
    magnetometer sample arrived before IMU row i), the autopilot's parameters and fixes as ``controls``
    ``(row, event)`` (the event arrived before IMU row ``row``), and the reference tracks."""

    path: str
    kind: str  # dataflash | tlog | can
    imu_source: str
    mag_source: str
    t_s: np.ndarray
    gyr_rad_s: np.ndarray
    acc_m_s2: np.ndarray
    mag_gauss: np.ndarray
    has_mag: np.ndarray
    gnss: np.ndarray | None = None  # (N, 5): IMU-clock time s, v_N, v_E, v_D m/s, speed accuracy m/s (NaN: none)
    has_gnss: np.ndarray | None = None
    controls: list = field(default_factory=list)  # [(row, ParamValue | GpsFix)], rows ascending
    truth: Reference | None = None
    autopilot: Reference | None = None
    autopilot_params: bool = True  # the source answers COMPASS_DEC & co (MAVLink); False: CAN, nothing to wait for
    notes: list = field(default_factory=list)
    corrupt_bytes: int = 0  # bytes passed over to find the next valid record
    resyncs: int = 0  # places where the reader lost and found the record stream again
    meta: dict = field(default_factory=dict)  # what the log says of itself: vehicle, firmware, autopilot_estimator
    flight: list = field(default_factory=list)  # [(start s, end s)] in flight, from the log's events (see
    # ``io.phases``); empty when the log says nothing about it
    secondary: Reference | None = None  # the autopilot's second estimate, where logged (AHR2: ArduPilot's DCM)
    bad_packets: int = 0
    gyr_limit_rad_s: float = float("inf")  # the largest rate the source's encoding can carry (an int16 mrad/s
    # telemetry message: io.mavmsg.INT16_GYRO_LIMIT_RAD_S); a sample at it is saturated

    @property
    def n_imu(self) -> int:
        return int(self.t_s.size)

    @property
    def n_mag(self) -> int:
        return int(self.has_mag.sum())

    @property
    def n_gnss(self) -> int:
        return 0 if self.has_gnss is None else int(self.has_gnss.sum())

    def param(self, name: str) -> float | None:
        """The last value of an autopilot parameter in the log, or None."""
        v = None
        for _, ev in self.controls:
            if isinstance(ev, ParamValue) and ev.name == name:
                v = ev.value
        return v

    def events(self):
        """The log as the time-ordered events a live source would emit (the session's per-event path)."""
        ctl = iter(self.controls)
        nxt = next(ctl, None)
        gnss_ok = self.has_gnss is not None
        for i in range(self.n_imu):
            while nxt is not None and nxt[0] <= i:
                yield nxt[1]
                nxt = next(ctl, None)
            if gnss_ok and self.has_gnss[i]:
                g = self.gnss[i]
                yield GnssSample((float(g[1]), float(g[2]), float(g[3])), float(g[0]),
                                 float(g[4]) if g.shape[0] > 4 else float("nan"))
            mag = tuple(float(v) for v in self.mag_gauss[i]) if self.has_mag[i] else None
            yield ImuSample(float(self.t_s[i]), tuple(float(v) for v in self.gyr_rad_s[i]),
                            tuple(float(v) for v in self.acc_m_s2[i]), mag)
        while nxt is not None:
            yield nxt[1]
            nxt = next(ctl, None)


TIME_SPIKE_STEPS = 5.0  # a lone sample this many sample intervals off its neighbours has a damaged timestamp


def time_spikes(t_s: np.ndarray, steps: float = TIME_SPIKE_STEPS) -> np.ndarray:
    """Samples whose time stamp is damaged (a flipped bit in a log without checksums): a lone sample more than
    ``steps`` median sample intervals away from the midpoint of its neighbours, while those two are consecutive
    (at most 4 intervals apart).  Unremoved, one such sample looks like a reboot (the clock "going back" after it)
    or makes the samples after it "out of time order"; either costs the estimator far more than the sample.  A
    real reboot or gap is a step, not a spike: the samples after it agree with each other."""
    t = np.asarray(t_s, float)
    bad = ~np.isfinite(t)
    if t.size < 3:
        return bad
    d = np.diff(t)
    pos = d[np.isfinite(d) & (d > 0)]
    if pos.size == 0:
        return bad
    dt = float(np.median(pos))
    tol = max(steps * dt, 1e-3)
    mid = 0.5 * (t[:-2] + t[2:])
    nb = t[2:] - t[:-2]
    spike = np.zeros(t.size, dtype=bool)
    spike[1:-1] = (np.abs(t[1:-1] - mid) > tol) & (nb > 0) & (nb <= 4 * dt)
    # the first sample: far from the second while the second and third are consecutive
    if abs(t[0] - t[1]) > tol and 0 < t[2] - t[1] <= 2 * dt:
        spike[0] = True
    return bad | spike


ANGLE_SPIKE_DEG = 5.0


def angle_spikes(euler_rad: np.ndarray, min_deg: float = ANGLE_SPIKE_DEG) -> np.ndarray:
    """Reference samples with a damaged angle (a flipped bit in a log without checksums): the sample's attitude is
    more than ``min_deg`` and more than 3x the rotation between its two neighbours away from their midpoint
    (rotation angles of quaternions: no gimbal-lock artefacts).  One such sample of 180° adds 1.6° to the RMS of a
    12 000-sample score; real motion, a tumble included, moves the neighbours too."""
    from .core.quat import quat_from_euler

    e = np.asarray(euler_rad, float)
    bad = np.zeros(e.shape[0], dtype=bool)
    if e.shape[0] < 3:
        return bad
    # candidates first (cheap, per axis): a sample within min_deg of both neighbours on every axis is no spike
    lim = np.radians(min_deg)
    d_prev = np.abs((e[1:-1] - e[:-2] + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
    d_next = np.abs((e[2:] - e[1:-1] + np.pi) % (2 * np.pi) - np.pi).max(axis=1)
    cand = np.flatnonzero((d_prev > lim) & (d_next > lim)) + 1
    if cand.size == 0:
        return bad
    q = quat_from_euler(e[:, 0], e[:, 1], e[:, 2]) if cand.size * 10 > e.shape[0] else None
    if q is None:
        idx = np.unique(np.concatenate([cand - 1, cand, cand + 1]))
        qi = quat_from_euler(e[idx, 0], e[idx, 1], e[idx, 2])
        q = np.zeros((e.shape[0], 4))
        q[idx] = qi
    a, b, c = q[cand - 1], q[cand], q[cand + 1]
    sgn = np.where(np.sum(a * c, axis=1) < 0, -1.0, 1.0)[:, None]
    mid = a + sgn * c
    mid /= np.maximum(np.linalg.norm(mid, axis=1, keepdims=True), 1e-12)
    dev = 2 * np.arccos(np.clip(np.abs(np.sum(b * mid, axis=1)), 0.0, 1.0))
    nbr = 2 * np.arccos(np.clip(np.abs(np.sum(a * c, axis=1)), 0.0, 1.0))
    bad[cand] = dev > np.maximum(lim, 3.0 * nbr)
    return bad


def segments_of(t_s: np.ndarray) -> np.ndarray:
    """Boot segment of each time stamp in arrival order, by the session's clock rule (``clock``): a new segment
    starts where a confirmed run of time stamps more than ``REBOOT_BACKSTEP_S`` behind the accepted clock begins
    (one bad time stamp is no reboot)."""
    from .clock import clock_verdicts

    reboot_at, _ = clock_verdicts(t_s)
    return np.cumsum(reboot_at).astype(np.int64)


def keep_rows(a: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """``a[keep]``, without the copy when every row is kept."""
    return a if keep.all() else a[keep]


def first_copies(a: np.ndarray) -> np.ndarray:
    """Mask of the rows of a 2-D float array that do not repeat an earlier row bit for bit.  A chunk of a log
    written twice (a logger's retry, a careless concatenation) repeats whole records, time stamp included: those are
    duplicates, not a reboot (its time would start over with new data).  A genuine sample can never equal an
    earlier one in every field, its time stamp included, so nothing real is dropped."""
    keep = np.ones(a.shape[0], dtype=bool)
    if a.shape[0] < 2:
        return keep
    t = a[:, 0]
    if np.all(t[1:] > t[:-1]):
        return keep  # time stamps strictly rising: no row can repeat another (and no row copy of the log is made)
    a = np.ascontiguousarray(a, dtype=np.float64)
    rows = a.view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).reshape(-1)
    _, first = np.unique(rows, return_index=True)
    if first.size == a.shape[0]:
        return keep
    keep[:] = False
    keep[first] = True
    return keep


def events_on_kept_rows(keep: np.ndarray, placed, inside=None) -> list:
    """(row, event) pairs — an event that arrived after ``row`` IMU rows — moved onto the rows a ``first_copies``
    mask keeps: the row becomes the number of kept rows among the first ``row``.  Events for which ``inside(ev)`` is
    true are dropped when they arrived inside a dropped chunk (a GNSS velocity stamped by a repeated row is itself
    a repeat)."""
    kept_before = np.concatenate([[0], np.cumsum(keep)])
    return [(int(kept_before[min(r, keep.size)]), ev) for r, ev in placed
            if not (inside is not None and inside(ev) and 0 < r <= keep.size and not keep[r - 1])]


def repeat_note(n: int) -> str:
    return (f"dropped {n} IMU records that repeat earlier ones byte for byte (a chunk of the log written twice, "
            f"not a reboot)")
