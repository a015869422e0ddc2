"""MEMS sensor models for the simulator: bias, ARW, RRW, scale factor, noise, quantisation (params.simulation)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..conventions import GRAVITY_M_S2
from ..core.quat import quat_conj, quat_mul, quat_to_dcm, quat_to_rotvec
from ..params import SimulationParams
from .trajectory import Trajectory


@dataclass
class SimData:
    """Simulated sensor streams (SI, body FRD) with the truth at the IMU sample times."""

    t_imu_s: np.ndarray  # (N,)
    gyr_rad_s: np.ndarray  # (N, 3)
    acc_m_s2: np.ndarray  # (N, 3)
    t_mag_s: np.ndarray  # (M,)
    mag_gauss: np.ndarray  # (M, 3)
    q_true: np.ndarray  # (N, 4) body -> NED
    euler_true_rad: np.ndarray  # (N, 3)
    gyro_bias_rad_s: np.ndarray  # (N, 3) the injected bias (truth)
    declination_rad: float
    vel_n_m_s: np.ndarray  # (N, 3)
    pos_n_m: np.ndarray  # (N, 3)
    t_gnss_s: np.ndarray = None  # (K,) GNSS report times (on IMU sample instants)
    vel_gnss_n_m_s: np.ndarray = None  # (K, 3) reported velocity NED: the truth latency earlier, plus noise
    gnss_pos_offset_m: np.ndarray = None  # (N, 3) error of the reported GNSS position (a glitch, faults.py)
    sacc_gnss_m_s: np.ndarray = None  # (K,) the speed accuracy the receiver reports (None: GNSS_SACC_M_S)


def _quantise(x: np.ndarray, step: float) -> np.ndarray:
    return np.round(x / step) * step if step > 0 else x


def earth_field_ned(sp: SimulationParams) -> np.ndarray:
    """H^n (gauss) from strength, dip (down positive) and declination (east positive)."""
    dip = np.radians(sp.mag_dip_deg)
    dec = np.radians(sp.declination_deg)
    return sp.mag_field_gauss * np.array([np.cos(dip) * np.cos(dec), np.cos(dip) * np.sin(dec), np.sin(dip)])


def simulate_sensors(traj: Trajectory, sp: SimulationParams, seed: int = 0) -> SimData:
    """Sample the trajectory at the IMU rate and corrupt it with the MEMS error model of ``sp``."""
    rng = np.random.default_rng(seed)
    step = max(int(round(traj.fine_hz / sp.imu_rate_hz)), 1)
    if abs(step * sp.imu_rate_hz - traj.fine_hz) > 1e-6 * traj.fine_hz:
        raise ValueError(f"IMU rate {sp.imu_rate_hz:g} Hz does not divide the trajectory's {traj.fine_hz:g} Hz "
                         f"grid: make the trajectory with imu_rate_hz={sp.imu_rate_hz:g}")
    idx = np.arange(0, traj.t_s.size, step)
    t = traj.t_s[idx]
    n = t.size
    dt = step / traj.fine_hz
    q = traj.q_nb[idx]
    # gyro: mean rate over the interval ending at each sample, from the exact relative rotation
    dq = quat_mul(quat_conj(q[:-1]), q[1:])
    w = np.zeros((n, 3))
    w[1:] = quat_to_rotvec(dq) / dt
    w[0] = w[1] if n > 1 else 0.0
    b0 = rng.normal(0.0, np.radians(sp.gyro_bias_deg_s), 3)
    rw = np.cumsum(rng.normal(0.0, sp.gyro_rrw_rad_s2_sqrt_hz * np.sqrt(dt), (n, 3)), axis=0)
    bias = b0 + rw
    scale = rng.normal(0.0, sp.gyro_scale_error, 3)
    gyr = (1.0 + scale) * w + bias + rng.normal(0.0, sp.gyro_arw_rad_s_sqrt_hz * np.sqrt(sp.imu_rate_hz), (n, 3))
    gyr = _quantise(gyr, sp.gyro_quant_rad_s)
    # accelerometer: f^b = C_n^b (a^n - g^n), g^n = (0, 0, g)
    Cbn = quat_to_dcm(q)
    f_n = traj.acc_n_m_s2[idx] - np.array([0.0, 0.0, GRAVITY_M_S2])
    f_b = np.einsum("nji,nj->ni", Cbn, f_n)
    acc = f_b + rng.normal(0.0, sp.acc_bias_m_s2, 3)
    acc = acc + rng.normal(0.0, sp.acc_noise_m_s2_sqrt_hz * np.sqrt(sp.imu_rate_hz), (n, 3))
    acc = _quantise(acc, sp.acc_quant_m_s2)
    # magnetometer at its own rate (on IMU sample instants)
    mstep = max(int(round(sp.imu_rate_hz / sp.mag_rate_hz)), 1)
    midx = np.arange(0, n, mstep)
    h_n = earth_field_ned(sp)
    mag = np.einsum("nji,j->ni", Cbn[midx], h_n) + rng.normal(0.0, sp.mag_noise_gauss, (midx.size, 3))
    mag = _quantise(mag, sp.mag_quant_gauss)
    t_gnss, vel_gnss = simulate_gnss(traj, t, sp, seed)
    return SimData(t_imu_s=t, gyr_rad_s=gyr, acc_m_s2=acc, t_mag_s=t[midx], mag_gauss=mag, q_true=q,
                   euler_true_rad=traj.euler_rad[idx], gyro_bias_rad_s=bias,
                   declination_rad=float(np.radians(sp.declination_deg)), vel_n_m_s=traj.vel_n_m_s[idx],
                   pos_n_m=traj.pos_n_m[idx], t_gnss_s=t_gnss, vel_gnss_n_m_s=vel_gnss)


def simulate_gnss(traj: Trajectory, t_imu: np.ndarray, sp: SimulationParams, seed: int = 0):
    """GNSS velocity reports at ``gnss_rate_hz`` on IMU instants: the true velocity ``gnss_latency_s`` earlier plus
    white noise (its own random stream, so the IMU/magnetometer samples do not depend on these settings)."""
    if sp.gnss_rate_hz <= 0 or t_imu.size < 2:
        return np.zeros(0), np.zeros((0, 3))
    rate = (t_imu.size - 1) / (t_imu[-1] - t_imu[0])
    step = max(int(round(rate / sp.gnss_rate_hz)), 1)
    t_rep = t_imu[::step]
    t_valid = np.maximum(t_rep - sp.gnss_latency_s, traj.t_s[0])
    v = np.column_stack([np.interp(t_valid, traj.t_s, traj.vel_n_m_s[:, k]) for k in range(3)])
    rng = np.random.default_rng([seed, 0x6E55])
    return t_rep, v + rng.normal(0.0, sp.gnss_vel_noise_m_s, v.shape)
