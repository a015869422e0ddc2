"""Faults edited into a simulation (``simulate --fault``, ``sim-autopilot --fault``, ``benchmarks/consistency.py``).

A fault is ``NAME`` or ``NAME@T`` (T: seconds from the simulation's start; each fault has a default).  They act on
the ``SimData`` the log writers and the simulated autopilot take, so a fault reaches the estimator exactly as it
would from a real log or link; the truth is left as it was.

GNSS (the glitches are ArduPilot SITL's ``SIM_GPS_GLITCH_*`` kinds):
* ``gps-spike``  one GNSS velocity 3 m/s off (north) at T (default 40 s).
* ``gps-step``   the position steps 20 m north at T and stays (SITL's SIM_GPS_GLITCH_X: position only, the
                 Doppler velocity is untouched).
* ``gps-ramp``   a velocity error that grows to 3 m/s north over 3 s from T, holds 10 s, then is gone.
* ``gps-loss``   no GNSS reports for 20 s from T.
* ``gps-poor``   for 15 s from T the receiver reports a speed accuracy of 3 m/s and its velocity carries 1 m/s of
                 noise (multipath, jamming; receivers report pessimistically): the accuracy it reports says so.
IMU:
* ``imu-gap``    1 s without IMU or magnetometer samples from T (default 31 s: inside the multirotor's yaw spin).
* ``gyro-spike`` one in-range gyro sample of 30 rad/s (x) at T (default 40 s).
* ``acc-spike``  one in-range accelerometer sample of 120 m/s² (z) at T.
* ``log25``      the IMU logged at 25 Hz as ArduPilot's logger does: the sensor sampled at 1 kHz with motor
                 vibration (accelerometer ±3 m/s², gyro ±0.15 rad/s at 140-180 Hz, and a propeller's 32.3 Hz
                 imbalance of 0.8 rad/s on roll), low-passed at 20 Hz (INS_GYRO_FILTER / INS_ACCEL_FILTER) and
                 then every 40th sample taken — instantaneous, aliased (the 32.3 Hz line lands at 7.3 Hz, as in
                 ArduPilot SITL's 25 Hz logs), not integrated.  Replaces the IMU rate (the simulation must run at 1 kHz: ``--rate 1000``).
* ``gyro-clip``  from T (default 50 s) on the gyro clips at ±6 rad/s (a sensor set to a 344 °/s range): the multirotor's flip
                 (8 rad/s) saturates 0.7 s of it.  The estimator must know that range (``FAULT_PARAMS``: replay with
                 ``--set sensor.gyro_range_rad_s=6``), as it knows a real gyro's.
Magnetometer:
* ``mag-throttle`` a body-fixed field from the motor current, proportional to the throttle (|f^b| / g beyond
                 hover, 0.6 at hover): (0.05, 0.02, 0.12) gauss per unit throttle (+12 % on the norm at hover) — steady while the throttle is.
* ``mag-anomaly`` a local anomaly (steel, a power line) for 10 s from T (default 45 s): 0.25 gauss added to the
                 earth field in NED, rotating with position.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..conventions import GRAVITY_M_S2
from ..core.quat import quat_to_dcm
from ..errors import MavAhrsError
from .fault_names import DEFAULT_AT_S, FAULT_PARAMS, FAULTS, GYRO_CLIP_RAD_S  # noqa: F401  (without numba)
from .sensors import SimData


GPS_SPIKE_M_S = 3.0
GPS_STEP_M = 20.0
GPS_RAMP_M_S, GPS_RAMP_S, GPS_RAMP_HOLD_S = 3.0, 3.0, 10.0
GPS_LOSS_S = 20.0
GPS_POOR_SACC_M_S, GPS_POOR_NOISE_M_S, GPS_POOR_S = 3.0, 1.0, 15.0
IMU_GAP_S = 1.0
GYRO_SPIKE_RAD_S = 30.0
ACC_SPIKE_M_S2 = 120.0
MAG_THROTTLE_GAUSS = np.array([0.05, 0.02, 0.12])  # per unit throttle
MAG_ANOMALY_GAUSS, MAG_ANOMALY_S = 0.25, 10.0


def parse_faults(specs) -> list[tuple[str, float]]:
    """``["gps-spike@40", "imu-gap"]`` or a comma list -> [(name, T s)]; a clear error for a bad one."""
    out = []
    for spec in specs or ():
        for item in str(spec).split(","):
            item = item.strip()
            if not item:
                continue
            name, _, at = item.partition("@")
            if name not in FAULTS:
                raise MavAhrsError(f"--fault {item!r}: unknown fault; one of {', '.join(FAULTS)} (NAME or NAME@SECONDS)")
            try:
                t = float(at) if at else DEFAULT_AT_S[name]
            except ValueError:
                raise MavAhrsError(f"--fault {item!r}: the time after @ must be seconds, e.g. {name}@40") from None
            if not math.isfinite(t) or t < 0:
                raise MavAhrsError(f"--fault {item!r}: the time must be >= 0 s")
            out.append((name, t))
    return out


def apply_faults(sim: SimData, faults) -> SimData:
    """A copy of ``sim`` with the faults ``[(name, T)]`` edited in (``log25`` first: it changes the IMU rate)."""
    faults = sorted(faults, key=lambda f: f[0] != "log25")
    for name, at in faults:
        sim = _APPLY[name](sim, sim.t_imu_s[0] + at)
    return sim


def _copy(sim: SimData, **changes) -> SimData:
    return dataclasses.replace(sim, **changes)


def _gnss_index(sim, t):
    if sim.t_gnss_s is None or sim.t_gnss_s.size == 0:
        raise MavAhrsError("a GNSS fault needs GNSS in the simulation (simulation.gnss_rate_hz > 0)")
    return int(np.searchsorted(sim.t_gnss_s, t))


def _gps_spike(sim, t):
    v = sim.vel_gnss_n_m_s.copy()
    i = _gnss_index(sim, t)
    if i < v.shape[0]:
        v[i, 0] += GPS_SPIKE_M_S
    return _copy(sim, vel_gnss_n_m_s=v)


def _gps_step(sim, t):
    _gnss_index(sim, t)
    off = np.zeros_like(sim.pos_n_m) if sim.gnss_pos_offset_m is None else sim.gnss_pos_offset_m.copy()
    off[sim.t_imu_s >= t, 0] += GPS_STEP_M
    return _copy(sim, gnss_pos_offset_m=off)


def _gps_ramp(sim, t):
    v = sim.vel_gnss_n_m_s.copy()
    _gnss_index(sim, t)
    tau = sim.t_gnss_s - t
    err = np.where((tau >= 0) & (tau < GPS_RAMP_S + GPS_RAMP_HOLD_S), np.clip(tau / GPS_RAMP_S, 0.0, 1.0), 0.0)
    v[:, 0] += GPS_RAMP_M_S * err
    return _copy(sim, vel_gnss_n_m_s=v)


def _gps_loss(sim, t):
    _gnss_index(sim, t)
    keep = (sim.t_gnss_s < t) | (sim.t_gnss_s >= t + GPS_LOSS_S)
    sacc = None if sim.sacc_gnss_m_s is None else sim.sacc_gnss_m_s[keep]
    return _copy(sim, t_gnss_s=sim.t_gnss_s[keep], vel_gnss_n_m_s=sim.vel_gnss_n_m_s[keep], sacc_gnss_m_s=sacc)


def _gps_poor(sim, t):
    from .logs import GNSS_SACC_M_S

    _gnss_index(sim, t)
    on = (sim.t_gnss_s >= t) & (sim.t_gnss_s < t + GPS_POOR_S)
    sacc = np.where(on, GPS_POOR_SACC_M_S, GNSS_SACC_M_S if sim.sacc_gnss_m_s is None else sim.sacc_gnss_m_s)
    rng = np.random.default_rng(0x9005)
    v = sim.vel_gnss_n_m_s + np.where(on[:, None], rng.normal(0.0, GPS_POOR_NOISE_M_S, sim.vel_gnss_n_m_s.shape), 0.0)
    return _copy(sim, vel_gnss_n_m_s=v, sacc_gnss_m_s=sacc)


def _imu_gap(sim, t):
    keep = (sim.t_imu_s < t) | (sim.t_imu_s >= t + IMU_GAP_S)
    mkeep = (sim.t_mag_s < t) | (sim.t_mag_s >= t + IMU_GAP_S)
    rows = {f.name: getattr(sim, f.name)[keep] for f in dataclasses.fields(sim)
            if isinstance(getattr(sim, f.name), np.ndarray) and getattr(sim, f.name).shape[:1] == sim.t_imu_s.shape
            and f.name not in ("t_mag_s", "mag_gauss", "t_gnss_s", "vel_gnss_n_m_s")}
    return _copy(sim, t_mag_s=sim.t_mag_s[mkeep], mag_gauss=sim.mag_gauss[mkeep], **rows)


def _gyro_spike(sim, t):
    g = sim.gyr_rad_s.copy()
    i = min(int(np.searchsorted(sim.t_imu_s, t)), g.shape[0] - 1)
    g[i, 0] = GYRO_SPIKE_RAD_S
    return _copy(sim, gyr_rad_s=g)


def _acc_spike(sim, t):
    a = sim.acc_m_s2.copy()
    i = min(int(np.searchsorted(sim.t_imu_s, t)), a.shape[0] - 1)
    a[i, 2] = -ACC_SPIKE_M_S2
    return _copy(sim, acc_m_s2=a)


def _gyro_clip(sim, t):
    g = sim.gyr_rad_s.copy()
    on = sim.t_imu_s >= t
    g[on] = np.clip(g[on], -GYRO_CLIP_RAD_S, GYRO_CLIP_RAD_S)
    return _copy(sim, gyr_rad_s=g)


def fault_params(p, faults):
    """``p`` with what the faults need the estimator to know (``FAULT_PARAMS``: gyro-clip's range)."""
    for name, _ in faults:
        if name in FAULT_PARAMS:
            p = p.replace(**FAULT_PARAMS[name])
    return p


def _lowpass(x, fc_hz, fs_hz):
    """A second-order Butterworth low-pass (ArduPilot's LowPassFilter2p), forward only, per column."""
    from math import pi, tan

    k = tan(pi * fc_hz / fs_hz)
    q = 1.0 / math.sqrt(2.0)
    norm = 1.0 / (1.0 + k / q + k * k)
    b0 = k * k * norm
    b1, b2 = 2.0 * b0, b0
    a1 = 2.0 * (k * k - 1.0) * norm
    a2 = (1.0 - k / q + k * k) * norm
    y = np.empty_like(x)
    x1 = x2 = x[0]
    y1 = y2 = x[0]
    for i in range(x.shape[0]):
        xi = x[i]
        yi = b0 * xi + b1 * x1 + b2 * x2 - a1 * y1 - a2 * y2
        x2, x1, y2, y1 = x1, xi, y1, yi
        y[i] = yi
    return y


def _log25(sim, t0):
    dt = float(np.median(np.diff(sim.t_imu_s)))
    fs = 1.0 / dt
    if abs(fs - 1000.0) > 1.0:
        raise MavAhrsError(f"--fault log25 samples a 1 kHz sensor: simulate with --rate 1000 (got {fs:.0f} Hz)")
    rng = np.random.default_rng(0x25)
    n = sim.t_imu_s.size
    tt = sim.t_imu_s - sim.t_imu_s[0]
    # motor vibration: a few lines between 140 and 180 Hz that wander with the throttle
    acc = sim.acc_m_s2.copy()
    gyr = sim.gyr_rad_s.copy()
    for f0, a_acc, a_gyr in ((143.0, 3.0, 0.15), (161.0, 2.0, 0.10), (177.0, 1.5, 0.08)):
        ph = 2 * np.pi * (f0 * tt + 2.0 * np.sin(2 * np.pi * tt / 7.0)) + rng.uniform(0, 6, 3)[:, None]
        acc += (a_acc * np.array([0.5, 0.5, 1.0])[:, None] * np.sin(ph)).T
        gyr += (a_gyr * np.sin(ph + 1.0)).T
    # a propeller's once-per-revolution imbalance at 32.3 Hz, steady, on the roll axis: inside the 20 Hz filter's
    # skirt (gain 0.36) and aliased by the 25 Hz samples to a 7.3 Hz line, as ArduPilot SITL's 25 Hz logs show
    gyr[:, 0] += 0.8 * np.sin(2 * np.pi * 32.3 * tt + 0.3 * np.sin(2 * np.pi * tt / 11.0))
    acc = _lowpass(acc, 20.0, fs)
    gyr = _lowpass(gyr, 20.0, fs)
    keep = np.zeros(n, dtype=bool)
    keep[::40] = True
    rows = {f.name: getattr(sim, f.name)[keep] for f in dataclasses.fields(sim)
            if isinstance(getattr(sim, f.name), np.ndarray) and getattr(sim, f.name).shape[:1] == sim.t_imu_s.shape
            and f.name not in ("t_mag_s", "mag_gauss", "t_gnss_s", "vel_gnss_n_m_s")}
    rows["gyr_rad_s"] = gyr[keep]
    rows["acc_m_s2"] = acc[keep]
    # the magnetometer and GNSS stay at their rates, their stamps moved onto the kept IMU instants
    tk = sim.t_imu_s[keep]
    mi = np.unique(np.minimum(np.searchsorted(tk, sim.t_mag_s), tk.size - 1), return_index=True)[1]
    out = _copy(sim, t_mag_s=tk[np.minimum(np.searchsorted(tk, sim.t_mag_s[mi]), tk.size - 1)],
                mag_gauss=sim.mag_gauss[mi], **rows)
    if sim.t_gnss_s is not None and sim.t_gnss_s.size:
        gi = np.minimum(np.searchsorted(tk, sim.t_gnss_s), tk.size - 1)
        _, first = np.unique(gi, return_index=True)
        sacc = None if sim.sacc_gnss_m_s is None else sim.sacc_gnss_m_s[first]
        out = _copy(out, t_gnss_s=tk[gi[first]], vel_gnss_n_m_s=sim.vel_gnss_n_m_s[first], sacc_gnss_m_s=sacc)
    return out


def _imu_rows_at(sim, t_ev):
    return np.minimum(np.searchsorted(sim.t_imu_s, t_ev), sim.t_imu_s.size - 1)


def _mag_throttle(sim, t):
    i = _imu_rows_at(sim, sim.t_mag_s)
    fnorm = np.linalg.norm(sim.acc_m_s2[i], axis=1)
    throttle = np.clip(0.6 * fnorm / GRAVITY_M_S2, 0.0, 1.0)
    throttle[sim.t_mag_s < t] = 0.0
    throttle[sim.t_mag_s < sim.t_imu_s[0] + 10.0] = 0.0  # on the ground, motors off (the scenarios' still start)
    m = sim.mag_gauss + throttle[:, None] * MAG_THROTTLE_GAUSS
    return _copy(sim, mag_gauss=m)


def _mag_anomaly(sim, t):
    i = _imu_rows_at(sim, sim.t_mag_s)
    on = (sim.t_mag_s >= t) & (sim.t_mag_s < t + MAG_ANOMALY_S)
    ang = (sim.t_mag_s - t) * 0.4
    h = MAG_ANOMALY_GAUSS * np.stack([np.cos(ang), np.sin(ang), 0.5 * np.ones_like(ang)], axis=-1)
    Cnb = quat_to_dcm(sim.q_true[i])  # body -> NED
    hb = np.einsum("nji,nj->ni", Cnb, h)
    m = sim.mag_gauss + np.where(on[:, None], hb, 0.0)
    return _copy(sim, mag_gauss=m)


_APPLY = {"gps-spike": _gps_spike, "gps-step": _gps_step, "gps-ramp": _gps_ramp, "gps-loss": _gps_loss, "gps-poor": _gps_poor,
          "imu-gap": _imu_gap, "gyro-spike": _gyro_spike, "acc-spike": _acc_spike, "log25": _log25,
          "mag-throttle": _mag_throttle, "mag-anomaly": _mag_anomaly, "gyro-clip": _gyro_clip}
