"""BROAD benchmark (Laidig, Caruso, Cereatti, Seel 2021): real IMU recordings with optical ground truth.

Trials are HDF5 files with ``imu_gyr`` (rad/s), ``imu_acc`` (m/s²), ``imu_mag`` (µT), ``opt_quat`` (w, x, y, z,
sensor -> ENU, NaN where the cameras lost the body), ``movement`` (bool) and the attribute ``sampling_rate``.
The IMU's sensor frame is our body frame; the estimator works in NED and its quaternion is turned into ENU for the
metric:  q_enu_b = q_enu_ned ⊗ q_ned_b  with q_enu_ned the 180° rotation about (1, 1, 0)/√2.

BROAD's metric: error quaternion e = q_imu ⊗ q_opt⁻¹ (earth frame); total = 2·acos|w|, heading = 2·atan|z/w|,
inclination = 2·acos√(w² + z²); RMSE over the ``movement`` samples (NaN rows dropped); mean over trials.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .core.quat import quat_conj, quat_mul
from .errors import MavAhrsError

S2 = math.sqrt(0.5)
Q_ENU_NED = np.array([0.0, S2, S2, 0.0])  # rotates NED vectors into ENU (x<->y, z -> -z)
PEERS = ("vqf", "vqf-offline", "madgwick", "mahony", "fusion")
PEER_PACKAGES = {"vqf": "vqf", "vqf-offline": "vqf", "madgwick": "ahrs", "mahony": "ahrs", "fusion": "imufusion"}


def check_peers(peers) -> None:
    """Each peer known and its package importable; else one line naming the extra to install."""
    import importlib.util

    for p in peers:
        if p not in PEERS:
            raise MavAhrsError(f"--peers: unknown peer '{p}' (one of {', '.join(PEERS)})")
        pkg = PEER_PACKAGES[p]
        if importlib.util.find_spec(pkg) is None:
            raise MavAhrsError(f"--peers {p} needs the '{pkg}' package: pip install 'mav-ahrs[bench]' (or pip install "
                               f"{pkg})")


@dataclass
class Trial:
    name: str
    path: str
    rate_hz: float
    gyr_rad_s: np.ndarray
    acc_m_s2: np.ndarray
    mag_ut: np.ndarray
    opt_quat_enu: np.ndarray
    movement: np.ndarray

    def slice(self, start: int, stop: int) -> "Trial":
        s = np.s_[start:stop]
        return Trial(self.name, self.path, self.rate_hz, self.gyr_rad_s[s], self.acc_m_s2[s], self.mag_ut[s],
                     self.opt_quat_enu[s], self.movement[s])


@dataclass
class TrialScore:
    total_deg: float
    heading_deg: float
    inclination_deg: float
    n: int


@dataclass
class TrialResult:
    trial: str
    scores: dict = field(default_factory=dict)  # filter name -> TrialScore
    error: str | None = None


def load_trial(path) -> Trial:
    """Read one trial; a missing/malformed file, missing datasets or mismatched lengths are one-line errors."""
    import h5py

    path = Path(path)
    if not path.exists():
        raise MavAhrsError(f"BROAD trial {path} not found")
    try:
        with h5py.File(path, "r") as f:
            need = ("imu_gyr", "imu_acc", "imu_mag", "opt_quat", "movement")
            missing = [k for k in need if k not in f]
            if missing:
                raise MavAhrsError(f"BROAD trial {path}: missing dataset(s) {', '.join(missing)}")
            if "sampling_rate" not in f.attrs:
                raise MavAhrsError(f"BROAD trial {path}: missing attribute sampling_rate")
            gyr = np.asarray(f["imu_gyr"], float)
            acc = np.asarray(f["imu_acc"], float)
            mag = np.asarray(f["imu_mag"], float)
            q = np.asarray(f["opt_quat"], float)
            mov = np.asarray(f["movement"], bool)
            rate = float(f.attrs["sampling_rate"])
    except MavAhrsError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise MavAhrsError(f"BROAD trial {path} cannot be read as HDF5 ({e}): is it a BROAD .hdf5 file?") from None
    n = gyr.shape[0]
    shapes = {"imu_gyr": (gyr, 3), "imu_acc": (acc, 3), "imu_mag": (mag, 3), "opt_quat": (q, 4)}
    for k, (a, w) in shapes.items():
        if a.ndim != 2 or a.shape[1] != w:
            raise MavAhrsError(f"BROAD trial {path}: {k} has shape {a.shape}, expected (N, {w})")
    lens = {k: a.shape[0] for k, (a, _) in shapes.items()} | {"movement": mov.shape[0]}
    if len(set(lens.values())) != 1:
        raise MavAhrsError(f"BROAD trial {path}: mismatched lengths " + ", ".join(f"{k} {v}" for k, v in lens.items()))
    if not (rate > 0 and math.isfinite(rate)):
        raise MavAhrsError(f"BROAD trial {path}: sampling_rate must be positive, got {rate}")
    if n < 10:
        raise MavAhrsError(f"BROAD trial {path}: only {n} samples")
    return Trial(path.stem, str(path), rate, gyr, acc, mag, q, mov)


# ------------------------------------------------------------------------------------------------------ frames


def ned_to_enu(q_ned_b: np.ndarray) -> np.ndarray:
    """(N, 4) body -> NED quaternions to body -> ENU."""
    return quat_mul(Q_ENU_NED, q_ned_b)


def enu_to_ned(q_enu_b: np.ndarray) -> np.ndarray:
    return quat_mul(quat_conj(Q_ENU_NED), q_enu_b)


# ------------------------------------------------------------------------------------------------------ metric


def broad_errors_deg(q_est_enu: np.ndarray, q_ref_enu: np.ndarray):
    """Per-sample (total, heading, inclination) errors in degrees, BROAD's definitions (NaN where either is NaN)."""
    e = quat_mul(q_est_enu, quat_conj(q_ref_enu))
    w = np.abs(e[:, 0])
    z = e[:, 3]
    total = 2.0 * np.arccos(np.clip(w, 0.0, 1.0))
    heading = 2.0 * np.arctan(np.abs(z / np.where(w == 0, np.nan, w)))
    heading = np.where(w == 0, np.pi, heading)
    incl = 2.0 * np.arccos(np.clip(np.sqrt(e[:, 0] ** 2 + z ** 2), 0.0, 1.0))
    return np.degrees(total), np.degrees(heading), np.degrees(incl)


def broad_rmse(q_est_enu: np.ndarray, trial: Trial) -> TrialScore:
    """RMSE over the movement samples with a valid reference."""
    tot, head, inc = broad_errors_deg(q_est_enu, trial.opt_quat_enu)
    m = trial.movement & np.isfinite(tot) & np.isfinite(inc)
    if not m.any():
        return TrialScore(float("nan"), float("nan"), float("nan"), 0)

    def rmse(x):
        return float(np.sqrt(np.mean(x[m] ** 2)))

    return TrialScore(rmse(tot), rmse(head), rmse(inc), int(m.sum()))


# ------------------------------------------------------------------------------------------------------ filters


def run_mav_ahrs(trial: Trial, params) -> np.ndarray:
    """Our estimator on a trial: returns (N, 4) body -> ENU (one row per HDF5 sample)."""
    from .estimator import estimate_batch

    n = trial.gyr_rad_s.shape[0]
    t = np.arange(n) / trial.rate_hz
    mag_gauss = trial.mag_ut * 0.01  # µT -> gauss
    r = estimate_batch(t, trial.gyr_rad_s, trial.acc_m_s2, mag_gauss, np.isfinite(mag_gauss).all(axis=1), params)
    return ned_to_enu(r.q_nb)


def run_peer(name: str, trial: Trial) -> np.ndarray:
    """A peer filter at its documented defaults; returns (N, 4) body -> ENU."""
    gyr, acc, mag = (np.ascontiguousarray(a, dtype=float) for a in (trial.gyr_rad_s, trial.acc_m_s2, trial.mag_ut))
    ts = 1.0 / trial.rate_hz
    if name in ("vqf", "vqf-offline"):
        import vqf

        if name == "vqf":
            out = vqf.VQF(ts).updateBatch(gyr, acc, mag)
        else:
            out = vqf.offlineVQF(gyr, acc, mag, ts)
        return np.asarray(out["quat9D"], float)  # VQF: sensor -> ENU
    if name in ("madgwick", "mahony"):
        import ahrs

        # ahrs 0.4: Madgwick's MARG quaternion is sensor -> NWU, Mahony's sensor -> ENU (checked against BROAD's
        # reference on trial 02: the other frame choices are off by 90°)
        if name == "madgwick":
            f = ahrs.filters.Madgwick(gyr=gyr, acc=acc, mag=mag * 1e-3, frequency=trial.rate_hz, gain=0.1)  # β 0.1
        else:
            f = ahrs.filters.Mahony(gyr=gyr, acc=acc, mag=mag * 1e-3, frequency=trial.rate_hz)
            return np.asarray(f.Q, float)
        return quat_mul(Q_ENU_NWU, np.asarray(f.Q, float))
    if name == "fusion":
        import imufusion

        # x-io's documented example settings (Fusion README): ENU, gain 0.5, ±2000 °/s, acceleration and
        # magnetic rejection 10°, recovery trigger 5 s; inputs in °/s and g
        ahrs_ = imufusion.Ahrs()
        st = imufusion.AhrsSettings()
        st.convention = imufusion.CONVENTION_ENU
        st.gain = 0.5
        st.gyroscope_range = 2000.0
        st.acceleration_rejection = 10.0
        st.magnetic_rejection = 10.0
        st.rejection_timeout = int(5 * trial.rate_hz)
        st.sample_rate = trial.rate_hz
        ahrs_.set_settings(st)
        out = np.empty((gyr.shape[0], 4))
        gd = np.degrees(gyr)
        ag = acc / 9.80665
        for i in range(gyr.shape[0]):
            ahrs_.update(gd[i], ag[i], mag[i])
            out[i] = ahrs_.get_quaternion()
        return out
    raise MavAhrsError(f"unknown peer '{name}' (one of {', '.join(PEERS)})")


def hold_last(rows: np.ndarray) -> np.ndarray:
    """Rows that are not finite take the previous row (VQF wants a magnetometer sample with every IMU sample); rows
    before the first finite one stay NaN."""
    out = np.array(rows, float, copy=True)
    for i in range(1, out.shape[0]):
        if not np.isfinite(out[i]).all():
            out[i] = out[i - 1]
    return out


def vqf_quat(gyr_rad_s, acc_m_s2, mag_ut, rate_hz) -> np.ndarray:
    """VQF (its defaults, 9D) on samples: (N, 4) body -> ENU; magnetometer rows that are NaN are left out (VQF skips
    a zero field)."""
    import vqf

    gyr, acc = np.ascontiguousarray(gyr_rad_s, float), np.ascontiguousarray(acc_m_s2, float)
    mag = np.ascontiguousarray(np.nan_to_num(mag_ut, nan=0.0), float)
    return vqf.VQF(1.0 / rate_hz).updateBatch(gyr, acc, mag)["quat9D"]


def vqf_quat_held(gyr_rad_s, acc_m_s2, mag_gauss, has_mag, rate_hz) -> np.ndarray:
    """``vqf_quat`` on IMU rows whose magnetometer arrives on some rows only (``has_mag``; gauss): each IMU row gets
    the latest magnetometer sample, as the estimator sees it."""
    return vqf_quat(gyr_rad_s, acc_m_s2, hold_last(np.where(np.asarray(has_mag)[:, None], mag_gauss * 100.0,
                                                            np.nan)), rate_hz)


# NWU -> ENU: E = -W, N = N, U = U  => rotation of +90° about U
Q_ENU_NWU = np.array([math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)])


# ------------------------------------------------------------------------------------------------------ benchmark


def find_trials(directory) -> list[Path]:
    d = Path(directory)
    if not d.exists():
        raise MavAhrsError(f"BROAD directory {d} not found")
    if d.is_file():
        return [d]
    files = sorted(d.glob("*.hdf5")) + sorted(d.glob("*.h5"))
    if not files:
        raise MavAhrsError(f"BROAD directory {d} has no .hdf5 trials")
    return files


def evaluate_trial(path, param_sets: dict, peers=(), save_quats=None, limit=None) -> TrialResult:
    """Run each mav-ahrs params set (label -> Params) and the peers on one trial file; errors become
    TrialResult.error (the other trials still run).  ``save_quats`` writes the first set's quaternions."""
    res = TrialResult(Path(path).stem)
    try:
        trial = load_trial(path)
        if limit:
            trial = trial.slice(0, min(limit, trial.gyr_rad_s.shape[0]))
        for k, (label, params) in enumerate(param_sets.items()):
            q = run_mav_ahrs(trial, params)
            res.scores[label] = broad_rmse(q, trial)
            if save_quats and k == 0:
                out = Path(save_quats)
                out.mkdir(parents=True, exist_ok=True)
                np.savetxt(out / f"{trial.name}.csv", enu_to_ned(q), delimiter=",", header="qw,qx,qy,qz",
                           comments="", fmt="%.9f")
        for peer in peers:
            res.scores[peer] = broad_rmse(run_peer(peer, trial), trial)
    except MavAhrsError as e:
        res.error = str(e)
    return res


def _eval_star(args):
    return evaluate_trial(*args)


def run_benchmark(paths, param_sets: dict, peers=(), save_quats=None, jobs=1, limit=None, progress=None):
    """All trials (in parallel processes with ``jobs`` > 1), in the order given."""
    tasks = [(p, param_sets, tuple(peers), save_quats, limit) for p in paths]
    if jobs > 1 and len(tasks) > 1:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(min(jobs, len(tasks))) as pool:
            out = []
            for r in pool.imap(_eval_star, tasks):
                out.append(r)
                if progress:
                    progress(r)
            return out
    out = []
    for t in tasks:
        out.append(evaluate_trial(*t))
        if progress:
            progress(out[-1])
    return out


def format_table(results: list, filters: list) -> str:
    """A row per trial and a mean row; a column group (total / heading / inclination RMSE, deg) per filter."""
    w = max([len(r.trial) for r in results] + [12])
    head1 = " " * (w + 2) + "".join(f"{f[:23]:^24s}" for f in filters)
    head2 = f"{'trial':{w}s}  " + "".join(f"{'total':>8s}{'head':>8s}{'incl':>8s}" for _ in filters)
    lines = [head1, head2]
    sums = {f: [] for f in filters}
    for r in results:
        if r.error:
            lines.append(f"{r.trial:{w}s}  error: {r.error}")
            continue
        row = f"{r.trial:{w}s}  "
        for f in filters:
            s = r.scores.get(f)
            if s is None:
                row += f"{'-':>8s}" * 3
                continue
            sums[f].append(s)
            row += f"{s.total_deg:8.2f}{s.heading_deg:8.2f}{s.inclination_deg:8.2f}"
        lines.append(row)
    row = f"{'mean':{w}s}  "
    for f in filters:
        ss = sums[f]
        if ss:
            row += "".join(f"{np.mean([getattr(s, a) for s in ss]):8.2f}"
                           for a in ("total_deg", "heading_deg", "inclination_deg"))
        else:
            row += f"{'-':>8s}" * 3
    lines.append(row)
    return "\n".join(lines)


def results_json(results: list, filters: list) -> dict:
    out = {"filters": filters, "trials": {}, "mean": {}}
    for r in results:
        out["trials"][r.trial] = ({"error": r.error} if r.error else
                                  {f: {"total_deg": s.total_deg, "heading_deg": s.heading_deg,
                                       "inclination_deg": s.inclination_deg, "samples": s.n}
                                   for f, s in r.scores.items()})
    for f in filters:
        ss = [r.scores[f] for r in results if not r.error and f in r.scores]
        if ss:
            out["mean"][f] = {a: float(np.mean([getattr(s, a) for s in ss]))
                              for a in ("total_deg", "heading_deg", "inclination_deg")}
    return out
