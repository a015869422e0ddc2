"""Reference trajectories in the spirit of the paper's three tests (§4): stationary, low dynamic, high dynamic.

A trajectory is built on a fine grid (1 kHz) from smooth control profiles — yaw rate ψ̇(t), speed rate v̇(t),
extra pitch/roll — then integrated: v, ψ; velocity in NED v^n = v (cos ψ, sin ψ, 0) + climb; acceleration a^n by
differentiation.  Banked turns are coordinated (roll = atan(v ψ̇ / g) for ``vehicle='aircraft'``) or flat with
lateral acceleration (``vehicle='ground'``).

Scenarios (durations are defaults; ``duration_s`` overrides):
* ``stationary`` — 60 s at a fixed attitude (roll 1.5°, pitch −2°, yaw 35°).
* ``low-dynamic`` — 120 s slow ground vehicle / cart: stop-and-go up to 0.4 m/s, accelerations ≤ 0.1 m/s²,
  turns at 4 °/s (centripetal ≤ 0.03 m/s²), ±3° terrain pitch/roll.
* ``high-dynamic`` — 120 s aircraft: 10 s still, then accelerations of ±4 m/s², coordinated banked turns up to
  ≈ 40° at 20 m/s (centripetal ≈ 7 m/s²), S-turns, pull-ups; sustained accelerations of several m/s².
* ``high-dynamic-ground`` — 120 s car, closer to the paper's high dynamic test (an MTi strapped to a C-MIGITS II,
  i.e. a land vehicle): 10 s still, bursts of ±3 m/s² (2-3 s), flat turns of 15-25 °/s at up to 8 m/s
  (centripetal ≤ 3.5 m/s²), ±2° body roll/pitch.  Unlike the aircraft the vehicle does not bank, so the
  accelerometer's tilt (eq. 2) is off by a/g ≤ 0.35 rad only while an acceleration lasts, not for a whole turn.
* ``multirotor`` — 120 s copter: 10 s on the ground, take-off, dashes of ±3 m/s² north and east (the thrust
  tilts the airframe 15-20°, so the accelerometer reads ≈ (0, 0, −T/m) at any tilt), yaw spins at 60 °/s
  (30-33 s, 75-78 s) and a roll flip (360° in 0.8 s, peak ≈ 12 rad/s) at 55 s; the attitude follows the thrust
  direction a^n − g^n with the yaw profile, the flip added about the body x axis.
"""
from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np

from ..conventions import GRAVITY_M_S2
from ..core.quat import quat_from_euler, quat_mul, quat_to_euler

SCENARIOS = ("stationary", "low-dynamic", "high-dynamic", "high-dynamic-ground", "multirotor")
DEFAULT_DURATION_S = {"stationary": 60.0, "low-dynamic": 120.0, "high-dynamic": 120.0, "high-dynamic-ground": 120.0,
                      "multirotor": 120.0}
FINE_HZ = 1000.0  # the truth's grid unless an IMU rate needs a finer one (``fine_grid_hz``)


def fine_grid_hz(imu_rate_hz: float | None) -> float:
    """The truth's grid for an IMU rate: 1 kHz when the rate divides it, else the smallest multiple of the rate
    above 1 kHz (400 Hz -> 1200 Hz), so that every IMU sample falls on the grid."""
    if imu_rate_hz is None or imu_rate_hz <= 0:
        return FINE_HZ
    k = FINE_HZ / imu_rate_hz
    if abs(k - round(k)) < 1e-9 and round(k) >= 1:
        return FINE_HZ
    return imu_rate_hz * math.ceil(k)


@dataclass
class Trajectory:
    """Truth on the fine grid."""

    t_s: np.ndarray  # (M,)
    q_nb: np.ndarray  # (M, 4)
    euler_rad: np.ndarray  # (M, 3) roll, pitch, yaw
    acc_n_m_s2: np.ndarray  # (M, 3) kinematic acceleration in NED
    vel_n_m_s: np.ndarray  # (M, 3)
    pos_n_m: np.ndarray  # (M, 3)
    fine_hz: float = FINE_HZ  # the grid's rate


def _smooth(x: np.ndarray, width_s: float, fine_hz: float = FINE_HZ) -> np.ndarray:
    """Moving average over width_s (twice, for continuous derivatives)."""
    n = max(int(width_s * fine_hz), 1)
    k = np.ones(n) / n
    for _ in range(2):
        x = np.convolve(np.pad(x, (n, n), mode="edge"), k, mode="same")[n:-n]
    return x


def _piecewise(t: np.ndarray, segments: list[tuple[float, float, float]]) -> np.ndarray:
    """Sum of boxcars: (start_s, end_s, value)."""
    out = np.zeros_like(t)
    for a, b, v in segments:
        out[(t >= a) & (t < b)] += v
    return out


def _body_motion(t, amp_deg, pitch_period_s, roll_period_s, rng):
    """A ground vehicle's terrain / suspension pitch and roll (sines of ±amp_deg, random phases) and no climb."""
    a = np.radians(amp_deg)
    pitch = a * np.sin(2 * np.pi * t / pitch_period_s + rng.uniform(0, 6))
    roll = a * np.sin(2 * np.pi * t / roll_period_s + rng.uniform(0, 6))
    return pitch, roll, np.zeros_like(t)


def make_trajectory(scenario: str, duration_s: float | None = None, seed: int = 0,
                    imu_rate_hz: float | None = None) -> Trajectory:
    """The truth of a scenario on a grid fine enough for ``imu_rate_hz`` (``fine_grid_hz``)."""
    fine = fine_grid_hz(imu_rate_hz)
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r} (one of {', '.join(SCENARIOS)})")
    dur = float(duration_s if duration_s is not None else DEFAULT_DURATION_S[scenario])
    rng = np.random.default_rng(seed + 1000)
    t = np.arange(int(round(dur * fine)) + 2) / fine
    d2r = np.pi / 180.0
    g = GRAVITY_M_S2
    yaw0 = rng.uniform(-np.pi, np.pi)

    if scenario == "multirotor":
        return _multirotor(t, dur, yaw0, fine)
    if scenario == "stationary":
        roll = np.full_like(t, 1.5 * d2r)
        pitch = np.full_like(t, -2.0 * d2r)
        yaw = np.full_like(t, 35.0 * d2r)
        acc = np.zeros((t.size, 3))
        vel = np.zeros((t.size, 3))
    else:
        if scenario == "low-dynamic":
            v0 = 0.0
            segs_vdot, segs_psidot = [], []
            tt = 10.0
            while tt < dur - 10:
                segs_vdot.append((tt, tt + 4, 0.1))
                segs_psidot.append((tt + 5, tt + 5 + rng.uniform(5, 10), rng.choice([-1, 1]) * 4 * d2r))
                segs_vdot.append((tt + 16, tt + 20, -0.1))
                tt += 25
            vdot = _smooth(_piecewise(t, segs_vdot), 1.5, fine)
            psidot = _smooth(_piecewise(t, segs_psidot), 2.0, fine)
            vehicle = "ground"
            extra_pitch, extra_roll, climb = _body_motion(t, 3.0, 23.0, 17.0, rng)
        elif scenario == "high-dynamic-ground":
            v0 = 0.0
            segs_vdot = [(10, 12.5, 3.0), (20, 22, -2.0), (30, 32, 2.5), (45, 47, -3.0), (52, 54.5, 3.0),
                         (70, 72, -2.5), (80, 82, 2.0), (95, 97.5, -3.0), (100, 102, 2.5), (112, 114, -2.0)]
            segs_vdot = [s for s in segs_vdot if s[1] < dur]
            turns = [(14, 18, 20.0), (24, 27, -25.0), (34, 38, 15.0), (40, 43, -20.0), (57, 61, 22.0),
                     (63, 66, -18.0), (75, 78, 25.0), (85, 89, -15.0), (104, 108, 20.0)]
            segs_psidot = [(a, b, v * d2r) for a, b, v in turns if b < dur]
            vdot = _smooth(_piecewise(t, segs_vdot), 0.3, fine)
            psidot = _smooth(_piecewise(t, segs_psidot), 0.4, fine)
            vehicle = "ground"
            extra_pitch, extra_roll, climb = _body_motion(t, 2.0, 7.0, 5.0, rng)
        else:  # high-dynamic
            v0 = 0.0
            segs_vdot = [(10, 15, 4.0), (40, 43, -3.0), (55, 58, 3.0), (75, 78, -4.0), (90, 93, 4.0),
                         (105, 108, -3.0)]
            turns = [(18, 27, 20.0), (30, 36, -20.0), (45, 52, 15.0), (60, 66, -22.0), (66, 72, 22.0),
                     (82, 89, -18.0), (95, 101, 20.0), (110, 115, -15.0)]
            segs_psidot = [(a, b, v * d2r) for a, b, v in turns]
            vdot = _smooth(_piecewise(t, [s for s in segs_vdot if s[0] < dur]), 0.4, fine)
            psidot = _smooth(_piecewise(t, [s for s in segs_psidot if s[0] < dur]), 0.6, fine)
            vehicle = "aircraft"
            extra_pitch = _smooth(_piecewise(t, [(36, 40, 8 * d2r), (72, 75, -6 * d2r), (101, 104, 7 * d2r)]), 1.0,
                                  fine)
            extra_roll = np.zeros_like(t)
            climb = -np.sin(extra_pitch)  # per unit speed, NED down
        v = v0 + np.cumsum(vdot) / fine
        v = np.maximum(v, 0.0)
        yaw = yaw0 + np.cumsum(psidot) / fine
        vel = np.stack([v * np.cos(yaw) * np.cos(extra_pitch), v * np.sin(yaw) * np.cos(extra_pitch), v * climb],
                       axis=-1)
        acc = np.gradient(vel, 1.0 / fine, axis=0)
        if vehicle == "aircraft":
            # coordinated: bank balances the centripetal acceleration; pitch follows the flight path
            lateral = v * psidot
            roll = np.arctan2(lateral, g)
            pitch = extra_pitch
        else:
            roll = extra_roll
            pitch = extra_pitch
    q = quat_from_euler(roll, pitch, yaw)
    e = np.stack([roll, pitch, np.angle(np.exp(1j * yaw))], axis=-1)
    pos = np.cumsum(vel, axis=0) / fine
    return Trajectory(t_s=t, q_nb=q, euler_rad=e, acc_n_m_s2=acc, vel_n_m_s=vel, pos_n_m=pos, fine_hz=fine)


MULTIROTOR_FLIP_S = (55.0, 55.8)  # the roll flip (start, end), s
MULTIROTOR_SPINS_S = ((30.0, 33.0), (75.0, 78.0))  # 60 °/s yaw spins


def _multirotor(t, dur, yaw0, fine) -> Trajectory:
    """The ``multirotor`` scenario: acceleration profile in NED, thrust-aligned attitude, a flip (module docstring)."""
    g = GRAVITY_M_S2
    d2r = np.pi / 180.0
    an_segs = [(14, 16, 3.0), (20, 22, -3.0), (40, 41.5, -3.0), (46, 47.5, 3.0), (62, 64, 2.5), (68, 70, -2.5),
               (84, 85, 3.0), (85, 86, -3.0), (92, 93, -3.0), (93, 94, 3.0)]
    ae_segs = [(24, 26, 3.0), (27, 29, -3.0), (62, 64, -2.0), (68, 70, 2.0), (100, 101.5, 3.0), (106, 107.5, -3.0)]
    ad_segs = [(10, 11, -1.5), (11.5, 12.5, 1.5), (110, 111, 1.0), (112, 113, -1.0)]  # climb out, descend
    cut = [s for s in an_segs if s[1] < dur], [s for s in ae_segs if s[1] < dur], [s for s in ad_segs if s[1] < dur]
    acc = np.stack([_smooth(_piecewise(t, c), 0.3, fine) for c in cut], axis=-1)
    vel = np.cumsum(acc, axis=0) / fine
    acc = np.gradient(vel, 1.0 / fine, axis=0)
    spins = [(a, b, 60.0 * d2r * (1 if k % 2 == 0 else -1)) for k, (a, b) in enumerate(MULTIROTOR_SPINS_S) if b < dur]
    psidot = _smooth(_piecewise(t, spins + [(88, 96, 10.0 * d2r)]), 0.15, fine)
    yaw = yaw0 + np.cumsum(psidot) / fine
    # body z (down) along −(a − g^n): the thrust; roll/pitch of that axis in the yawed frame
    f = acc - np.array([0.0, 0.0, g])
    z = -f / np.linalg.norm(f, axis=1, keepdims=True)
    cy, sy = np.cos(yaw), np.sin(yaw)
    zx = cy * z[:, 0] + sy * z[:, 1]
    zy = -sy * z[:, 0] + cy * z[:, 1]
    roll = np.arcsin(np.clip(-zy, -1.0, 1.0))
    pitch = np.arctan2(zx, z[:, 2])
    q = quat_from_euler(roll, pitch, yaw)
    a, b = MULTIROTOR_FLIP_S
    if b < dur:  # a flip about the body x axis: a smooth 2π of extra roll
        prof = _smooth(_piecewise(t, [(a, b, 1.0)]), 0.2, fine)
        ang = 2.0 * np.pi * np.cumsum(prof) / max(np.sum(prof), 1.0)
        qf = np.stack([np.cos(ang / 2), np.sin(ang / 2), np.zeros_like(ang), np.zeros_like(ang)], axis=-1)
        q = quat_mul(q, qf)
    e = quat_to_euler(q)
    pos = np.cumsum(vel, axis=0) / fine
    return Trajectory(t_s=t, q_nb=q, euler_rad=e, acc_n_m_s2=acc, vel_n_m_s=vel, pos_n_m=pos, fine_hz=fine)
