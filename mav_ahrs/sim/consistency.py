"""Consistency of the reported uncertainty against the simulator's truth (``benchmarks/consistency.py``, the fault
tests).

The filter's error state is the psi-angle Ψ (``core/akf.py``): C_b^{nc} = (I − [Ψ×]) C_b^n, so the true Ψ of an
estimate is the rotation vector of q_true ⊗ q_est⁻¹ (navigation frame, rad).  Its N, E components are the tilt
error, D the heading error, and P's attitude block is their reported covariance.

* tilt: |Ψ_NE| against σ_tilt = √(P_NN + P_EE + the tilt's consider variance, ``state.I_TCON``) (``tilt_std_deg``);
  for a 2-D Gaussian error the fraction within 1σ is 63 % and within 2σ 98 %.
* heading: |Ψ_D| against σ_ψ = √(P_DD + the consider variance of a shifted compass field, ``state.I_HCON``)
  (``heading_std_deg``): 68 % and 95 %.
* NEES: Ψᵀ P_ΨΨ⁻¹ Ψ (3 degrees of freedom: mean 3 when consistent); NIS: the innovations' d² per degree of freedom
  the kernel reports (``core.state.I_NIS``/``I_NDOF``: mean 1 when consistent).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core import state as L
from ..core.quat import quat_conj, quat_mul, quat_to_rotvec
from ..estimator import BatchResult, estimate_batch
from ..params import Params
from ..samples import merge_onto_imu
from .faults import apply_faults
from .sensors import SimData, simulate_sensors
from .trajectory import make_trajectory


def simulate_case(p: Params, scenario: str, faults=(), seed: int = 0, rate_hz: float | None = None,
                  duration_s: float | None = None) -> SimData:
    """The simulation of ``scenario`` with ``p.simulation``'s sensor (rate overridden by ``rate_hz``) and faults."""
    sp = p.simulation
    if rate_hz is not None:
        sp.imu_rate_hz = float(rate_hz)
    traj = make_trajectory(scenario, duration_s, seed=seed, imu_rate_hz=sp.imu_rate_hz)
    return apply_faults(simulate_sensors(traj, sp, seed=seed), faults)


def run_sim(p: Params, sim: SimData) -> BatchResult:
    """The estimator over a simulation's samples (magnetometer and GNSS merged onto the IMU rows as a log reader
    does), with the simulation's declination."""
    mag, has = merge_onto_imu(sim.t_imu_s, sim.t_mag_s, sim.mag_gauss)
    gv = hg = None
    if sim.t_gnss_s is not None and sim.t_gnss_s.size:
        from .logs import GNSS_SACC_M_S

        sacc = sim.sacc_gnss_m_s if sim.sacc_gnss_m_s is not None else np.full(sim.t_gnss_s.size, GNSS_SACC_M_S)
        gv, hg = merge_onto_imu(sim.t_imu_s, sim.t_gnss_s, np.column_stack([sim.t_gnss_s, sim.vel_gnss_n_m_s, sacc]))
    p = p.replace(**{"environment.declination_deg": float(np.degrees(sim.declination_rad))})
    return estimate_batch(sim.t_imu_s, sim.gyr_rad_s, sim.acc_m_s2, mag, has, p, gnss=gv, has_gnss=hg)


def psi_error(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """(N, 3) the true Ψ (rad, navigation frame) of estimates q_est: the rotation q_true ⊗ q_est⁻¹."""
    return quat_to_rotvec(quat_mul(q_true, quat_conj(q_est)))


@dataclass
class Consistency:
    """Errors and their reported σ on the valid rows of one run."""

    t_s: np.ndarray  # (n,)
    tilt_err_deg: np.ndarray  # |Ψ_NE|
    head_err_deg: np.ndarray  # |Ψ_D|
    tilt_std_deg: np.ndarray
    head_std_deg: np.ndarray
    nees: np.ndarray  # (n,)
    nis_sum: float
    nis_dof: float

    def within(self, k: float, which: str = "tilt", mask=None) -> float:
        """Fraction of rows whose error is within k reported σ."""
        e, s = (self.tilt_err_deg, self.tilt_std_deg) if which == "tilt" else (self.head_err_deg, self.head_std_deg)
        ok = e <= k * s
        return float(ok[mask].mean() if mask is not None else ok.mean())

    @property
    def nis(self) -> float:
        """Mean d² per degree of freedom of the innovations used or gated (1 when consistent)."""
        return self.nis_sum / self.nis_dof if self.nis_dof > 0 else float("nan")

    def rms(self, which: str = "tilt", mask=None) -> float:
        e = self.tilt_err_deg if which == "tilt" else self.head_err_deg
        e = e[mask] if mask is not None else e
        return float(np.sqrt(np.mean(e ** 2))) if e.size else float("nan")


def consistency(r: BatchResult, sim: SimData, settle_s: float = 5.0) -> Consistency:
    """Errors against the truth and the reported σ, from ``settle_s`` after the alignment on."""
    valid = r.valid.copy()
    if valid.any():
        t0 = r.t_s[valid][0] + settle_s
        valid &= r.t_s >= t0
    psi = psi_error(r.q_nb[valid], sim.q_true[valid])
    info = r.info[valid]
    pd = info[:, L.I_PDIAG:L.I_PDIAG + 3]
    po = info[:, L.I_POFF:L.I_POFF + 3]  # P_NE, P_ND, P_ED
    Pa = np.empty((psi.shape[0], 3, 3))
    hvar = L.reported_heading_var(info)  # P_DD and the heading's consider part
    tcon = info[:, L.I_TCON]  # the tilt's consider variance (consider.tilt_rows), half on each tilt axis
    Pa[:, 0, 0], Pa[:, 1, 1], Pa[:, 2, 2] = pd[:, 0] + 0.5 * tcon, pd[:, 1] + 0.5 * tcon, hvar
    Pa[:, 0, 1] = Pa[:, 1, 0] = po[:, 0]
    Pa[:, 0, 2] = Pa[:, 2, 0] = po[:, 1]
    Pa[:, 1, 2] = Pa[:, 2, 1] = po[:, 2]
    nees = np.einsum("ni,ni->n", psi, np.linalg.solve(Pa, psi[..., None])[..., 0]) if psi.size else np.zeros(0)
    d = np.degrees
    return Consistency(t_s=r.t_s[valid], tilt_err_deg=d(np.hypot(psi[:, 0], psi[:, 1])),
                       head_err_deg=d(np.abs(psi[:, 2])), tilt_std_deg=d(np.sqrt(L.reported_tilt_var(info))),
                       head_std_deg=d(np.sqrt(hvar)), nees=nees,
                       nis_sum=float(r.info[r.valid, L.I_NIS].sum()), nis_dof=float(r.info[r.valid, L.I_NDOF].sum()))
