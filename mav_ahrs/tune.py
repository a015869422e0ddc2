"""``mav-ahrs tune``: random search over the adaptive/noise parameters against truth.

Data: BROAD trials (.hdf5 files or directories: cost = mean total RMSE, deg) and/or logs with a truth (SIM,
SIMSTATE or a CAN truth CSV: cost = mean over logs of (roll RMS + pitch RMS + yaw RMS / 2) / 3, deg).  The
estimator never sees the truth; only the score does.  Log-uniform sampling around the base set; the best set is
printed (and written) as a params YAML.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import MavAhrsError
from .params import Params

# name -> (low, high, log scale); booleans/choices as tuples of values
SPACE = {
    "sensor.acc_std_m_s2": (0.01, 5.0, True),
    "adaptive.k": (0.01, 1e4, True),
    "adaptive.th_acc_m_s2": (0.02, 30.0, True),
    "sensor.compass_std_deg": (0.3, 30.0, True),
    "sensor.gyro_arw_rad_s_sqrt_hz": (1e-4, 0.1, True),
    "sensor.gyro_rrw_rad_s2_sqrt_hz": (1e-7, 1e-3, True),
    "sensor.gyro_scale_init": (1e-5, 0.02, True),
}
OPTION_SPACE = {
    "options.heading_tilt": ("accelerometer", "filter"),
    "options.dynamic_scalar": ("norm", "residual"),
    "options.rest_bias": (False, True),
    "options.mag_reject": (False, True),
    "options.mag_norm_tol": (0.03, 0.3, True),
    "options.mag_dip_tol_deg": (2.0, 20.0, True),
    "options.mag_new_field_s": (2.0, 60.0, True),
    "options.acc_lowpass_s": (0.0, 0.0, 0.3, 1.0, 3.0, 6.0),
    "options.gnss_accel": (False, True),
    "options.gnss_latency_s": (0.0, 0.4, False),
    "options.gnss_acc_std_m_s2": (0.05, 2.0, True),
}


def _get(p: Params, key):
    sec, name = key.split(".")
    return getattr(getattr(p, sec), name)


def sample(rng, base: Params, keys) -> dict:
    out = {}
    for key in keys:
        spec = SPACE.get(key) or OPTION_SPACE[key]
        if len(spec) == 3 and isinstance(spec[2], bool) and not isinstance(spec[0], (bool, str)):
            lo, hi, log = spec
            v = float(math.exp(rng.uniform(math.log(lo), math.log(hi)))) if log else float(rng.uniform(lo, hi))
        else:
            v = spec[int(rng.integers(len(spec)))]
        if key == "sensor.acc_std_m_s2":
            v = [v, v, v]
        out[key] = v
    return out


@dataclass
class Dataset:
    broad: list  # Trial objects
    logs: list  # SensorLog objects with truth
    windows: list = None  # per log: (start, end) s from ``LOG@start:end``, or None for the command's --start/--end


def load_dataset(paths, imu_instance=0, mag_instance=0, reference="truth") -> Dataset:
    from .broad import find_trials, load_trial
    from .io.mavlog import read_log

    broad, logs, windows = [], [], []
    for p in paths:
        path, win = split_window(p)
        if path.is_dir() or path.suffix.lower() in (".hdf5", ".h5"):
            broad.extend(load_trial(f) for f in find_trials(path))
        else:
            if path.suffix.lower() in (".log", ".asc", ".blf"):
                from .io.can import read_can_log

                log = read_can_log(path)
            else:
                log = read_log(path, imu_instance, mag_instance)
            if log.truth is None and not (reference == "autopilot" and log.autopilot is not None):
                raise MavAhrsError(f"tune: {path} has no truth (SIM/SIMSTATE/truth CSV) to score against; "
                                   f"--reference autopilot scores against the autopilot's ATT/ATTITUDE")
            logs.append(log)
            windows.append(win)
    if not broad and not logs:
        raise MavAhrsError("tune: no data given")
    return Dataset(broad, logs, windows)


def split_window(arg) -> tuple[Path, tuple | None]:
    """``LOG@START:END`` (seconds of log time, either side may be empty) -> (path, (start, end)); plain -> None."""
    text = str(arg)
    if "@" not in text or Path(text).exists():
        return Path(text), None
    name, _, span = text.rpartition("@")
    lo, sep, hi = span.partition(":")
    try:
        if not sep:
            raise ValueError
        return Path(name), (float(lo) if lo.strip() else None, float(hi) if hi.strip() else None)
    except ValueError:
        raise MavAhrsError(f"tune: {text}: a log time window is LOG@START:END in seconds, e.g. log.bin@80:200")


def cost(ds: Dataset, params: Params, window=(None, None)) -> tuple[float, list]:
    from .broad import broad_rmse, run_mav_ahrs
    from .pipeline import replay_log

    parts = []
    for tr in ds.broad:
        s = broad_rmse(run_mav_ahrs(tr, params), tr)
        parts.append(s.total_deg if math.isfinite(s.total_deg) else 180.0)
    for log, win in zip(ds.logs, ds.windows or [None] * len(ds.logs)):
        r = replay_log(log, params, win if win is not None else window)
        sc = r.primary
        rms = sc.rms_deg if sc is not None and sc.n else np.full(3, 180.0)
        parts.append(float((rms[0] + rms[1] + rms[2] / 2.0) / 3.0))
    return float(np.mean(parts)), parts


_DS = None
_WINDOW = (None, None)


def _worker_init(paths, imu, mag, reference, window):
    global _DS, _WINDOW
    _DS = load_dataset(paths, imu, mag, reference)
    _WINDOW = window


def _worker_eval(args):
    base, changes = args
    return cost(_DS, base.replace(**changes), _WINDOW)


def search(paths, base: Params, budget: int = 200, seed: int = 0, keys=None, jobs: int = 1, imu=0, mag=0,
           log=print, reference="truth", window=(None, None), refine: int = 0):
    """Random search; the base set is always evaluated first.  Returns (best_cost, best_changes, history)."""
    keys = list(keys or SPACE)
    rng = np.random.default_rng(seed)
    candidates = [{}] + [sample(rng, base, keys) for _ in range(max(budget - 1, 0))]
    history = []
    best = (math.inf, {})
    if jobs > 1:
        import multiprocessing as mp

        with mp.get_context("fork").Pool(jobs, initializer=_worker_init,
                                         initargs=(paths, imu, mag, reference, window)) as pool:
            results = pool.imap(_worker_eval, [(base, c) for c in candidates], chunksize=2)
            for i, (c, (val, parts)) in enumerate(zip(candidates, results)):
                history.append((val, c))
                if val < best[0]:
                    best = (val, c)
                    log(f"tune: {i + 1}/{len(candidates)} cost {val:.3f}  {_fmt(c)}")
    else:
        ds = load_dataset(paths, imu, mag, reference)
        for i, c in enumerate(candidates):
            val, parts = cost(ds, base.replace(**c), window)
            history.append((val, c))
            if val < best[0]:
                best = (val, c)
                log(f"tune: {i + 1}/{len(candidates)} cost {val:.3f}  {_fmt(c)}")
    if refine:
        best = _refine(paths, base, best, keys, refine, rng, jobs, imu, mag, reference, window, log, history)
    return best[0], best[1], history


def _refine(paths, base, best, keys, iters, rng, jobs, imu, mag, reference, window, log, history):
    """Local search: multiplicative perturbations of 1-3 continuous keys (log-normal, σ 0.6), flips of choices."""
    import multiprocessing as mp

    cont = [k for k in keys if len(SPACE.get(k, OPTION_SPACE.get(k))) == 3
            and not isinstance(SPACE.get(k, OPTION_SPACE.get(k))[0], (bool, str))]
    choice = [k for k in keys if k not in cont]
    cur = dict(best[1])
    for k in cont:
        cur.setdefault(k, _get(base, k))
    ctx = mp.get_context("fork")
    with ctx.Pool(max(jobs, 1), initializer=_worker_init, initargs=(paths, imu, mag, reference, window)) as pool:
        bval = best[0]
        for it in range(iters):
            cands = []
            for _ in range(max(jobs, 1)):
                c = dict(cur)
                for k in rng.choice(cont, size=min(len(cont), int(rng.integers(1, 4))), replace=False):
                    v = c[k][0] if isinstance(c[k], list) else c[k]
                    v = float(max(v, 1e-9) * math.exp(rng.normal(0.0, 0.6)))
                    c[k] = [v, v, v] if k == "sensor.acc_std_m_s2" else v
                if choice and rng.random() < 0.25:
                    k = choice[int(rng.integers(len(choice)))]
                    vals = OPTION_SPACE[k]
                    c[k] = vals[int(rng.integers(len(vals)))]
                cands.append(c)
            vals = pool.map(_worker_eval, [(base, c) for c in cands])
            for c, (v, _) in zip(cands, vals):
                history.append((v, c))
                if v < bval:
                    bval, cur = v, c
                    log(f"tune: refine {it + 1}/{iters} cost {v:.3f}  {_fmt(c)}")
    return bval, cur


def _fmt(c: dict) -> str:
    if not c:
        return "(the base set)"
    return ", ".join(f"{k}={(v[0] if isinstance(v, list) else v):.4g}" if not isinstance(v, (str, bool))
                     and not (isinstance(v, list) and isinstance(v[0], str)) else f"{k}={v}" for k, v in c.items())


def params_yaml(p: Params, header: str) -> str:
    import yaml

    d = p.to_dict()

    def clean(x):
        if isinstance(x, float):
            return float(f"{x:.6g}")
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list):
            return [clean(v) for v in x]
        return x

    body = yaml.safe_dump(clean(d), sort_keys=False, default_flow_style=None)
    return "".join(f"# {line}\n" for line in header.splitlines()) + body
