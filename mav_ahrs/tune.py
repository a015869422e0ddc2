"""``mav-ahrs tune``: Optuna (TPE) over the adaptive/noise parameters against a reference.

Data: BROAD trials (.hdf5 files or directories: cost = mean total RMSE, deg) and/or logs with a truth (SIM,
SIMSTATE or a CAN truth CSV: cost = mean over logs of (roll RMS + pitch RMS + yaw RMS / 2) / 3, deg), each log
optionally windowed as ``LOG@START:END``.  The estimator never sees the truth; only the score does.  The base set
is the study's first trial; the search space is ``SPACE`` (+ ``OPTION_SPACE`` with ``--options``).  A study in a
storage (``--storage sqlite:///study.db``) resumes where it stopped, and several processes or machines can work on
one study at once.  The best set is written as a params YAML.
"""
from __future__ import annotations

import math
import time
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


@dataclass
class Dataset:
    broad: list  # Trial objects
    logs: list  # SensorLog objects with truth
    windows: list = None  # per log: (start, end) s from ``LOG@start:end``, or None for the command's --start/--end


def load_dataset(paths, imu_instance="auto", mag_instance=0, reference="truth") -> Dataset:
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
        win = (float(lo) if lo.strip() else None, float(hi) if hi.strip() else None)
        if any(v is not None and not math.isfinite(v) for v in win):
            raise ValueError
    except ValueError:
        raise MavAhrsError(f"tune: {text}: a log time window is LOG@START:END in seconds, e.g. log.bin@80:200")
    if win[0] is not None and win[1] is not None and win[0] >= win[1]:
        raise MavAhrsError(f"tune: {text}: the window starts at {win[0]:g} s, after its end {win[1]:g} s")
    return Path(name), win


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


def _distribution_args(key):
    """(kind, args) of a search-space entry: ("float", (lo, hi, log)) or ("categorical", (choices,))."""
    spec = SPACE.get(key) or OPTION_SPACE[key]
    if len(spec) == 3 and isinstance(spec[2], bool) and not isinstance(spec[0], (bool, str)):
        return "float", spec
    return "categorical", (tuple(dict.fromkeys(spec)),)


def suggest(trial, keys) -> dict:
    """The changes one Optuna trial proposes (``acc_std_m_s2`` as a per-axis list)."""
    out = {}
    for key in keys:
        kind, args = _distribution_args(key)
        if kind == "float":
            lo, hi, log = args
            v = trial.suggest_float(key, lo, hi, log=log)
        else:
            v = trial.suggest_categorical(key, list(args[0]))
        out[key] = [v, v, v] if key == "sensor.acc_std_m_s2" else v
    return out


def base_values(base: Params, keys) -> dict:
    """The base set as a trial (enqueued first, so a study never ends worse than the set it started from);
    values outside the search space are left for the sampler."""
    out = {}
    for key in keys:
        v = base.get(key)
        v = v[0] if isinstance(v, (list, tuple)) else v
        kind, args = _distribution_args(key)
        if kind == "float":
            lo, hi, _ = args
            if isinstance(v, (int, float)) and lo <= v <= hi:
                out[key] = float(v)
        elif v in args[0]:
            out[key] = v
    return out


def study_name_for(paths, base_name: str, keys, reference: str) -> str:
    """A name that is the same whenever the same data, base set and space are tuned (so a rerun resumes)."""
    import hashlib

    h = hashlib.sha1("|".join([*map(str, paths), str(base_name), *keys, reference]).encode()).hexdigest()[:10]
    return f"mav-ahrs-tune-{h}"


class _Objective:
    """Picklable objective: loads the data once per process."""

    def __init__(self, paths, base, keys, imu, mag, reference, window):
        self.paths, self.base, self.keys = paths, base, keys
        self.imu, self.mag, self.reference, self.window = imu, mag, reference, window
        self._ds = None

    def __call__(self, trial) -> float:
        if self._ds is None:
            self._ds = load_dataset(self.paths, self.imu, self.mag, self.reference)
        val, parts = cost(self._ds, self.base.replace(**suggest(trial, self.keys)), self.window)
        trial.set_user_attr("parts", [float(x) for x in parts])
        return val


def _optimize_worker(storage_url, study_name, objective, n_trials, seed):
    import optuna

    optuna.logging.set_verbosity(optuna.logging.ERROR)  # our own progress lines; a failed trial raises
    study = optuna.load_study(study_name=study_name, storage=_storage(storage_url),
                              sampler=optuna.samplers.TPESampler(seed=seed))
    try:
        study.optimize(objective, n_trials=n_trials)
    except KeyboardInterrupt:
        pass


def _catch_sigint(state):
    """Ctrl-C during a search: remember it (``state["stop"]``) and raise KeyboardInterrupt as Python does.  The flag
    stops the study at the next trial even when the KeyboardInterrupt was raised inside code that swallows it (a
    ``__del__``, a callback: "Exception ignored in ..."), which once left a search running after SIGINT.  Returns the
    function that puts the previous handler back."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(signum, frame):
        state["stop"] = True
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)
    return lambda: signal.signal(signal.SIGINT, previous)


def _storage(url):
    """An Optuna storage from a URL: ``sqlite:///study.db`` (any RDB URL), or ``journal:PATH`` for a journal
    file (safe for many processes on one machine or a shared file system)."""
    if url is None:
        return None
    if url.startswith("journal:"):
        from optuna.storages import JournalStorage
        from optuna.storages.journal import JournalFileBackend

        return JournalStorage(JournalFileBackend(url[len("journal:"):]))
    return url


def search(paths, base: Params, budget: int = 200, seed: int = 0, keys=None, jobs: int = 1, imu="auto", mag=0,
           log=None, reference="truth", window=(None, None), storage=None, study_name=None, base_name="default"):
    """Tune with Optuna (TPE, seeded).  ``budget`` trials are added to the study ``study_name`` in ``storage``
    (a new in-memory study without one); the base set is its first trial.  ``jobs`` > 1 runs that many processes
    on one storage (a temporary journal file when none is given).  Ctrl-C stops the search and keeps what was
    found.  Returns (study, interrupted)."""
    import optuna

    keys = list(keys or SPACE)
    log = log or (lambda s: None)
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # our own progress lines; a failed trial raises
    load_dataset(paths, imu, mag, reference)  # fail early, in this process, on bad data
    study_name = study_name or study_name_for(paths, base_name, keys, reference)
    tmp = None
    if jobs > 1 and storage is None:
        import tempfile

        tmp = tempfile.TemporaryDirectory(prefix="mav-ahrs-tune-")
        storage = f"journal:{tmp.name}/study.log"
    try:
        try:
            study = optuna.create_study(study_name=study_name, storage=_storage(storage), direction="minimize",
                                        load_if_exists=True, sampler=optuna.samplers.TPESampler(seed=seed))
        except Exception as e:  # bad URL, unreachable database, a study of the same name minimising otherwise
            raise MavAhrsError(f"tune --storage {storage}: {type(e).__name__}: {e}") from None
        done_before = len(study.trials)
        if done_before == 0:
            study.enqueue_trial(base_values(base, keys))
        log(f"tune: study {study_name}" + (f" in {storage}" if storage and tmp is None else "")
            + (f", resuming after {done_before} trials (best {study.best_value:.4f})" if done_before and
               _has_best(study) else "") + f"; {budget} more trials")
        objective = _Objective(paths, base, keys, imu, mag, reference, window)
        state = {"best": study.best_value if _has_best(study) else math.inf, "n": 0, "stop": False}

        def report(st, trial):
            if state["stop"] and jobs == 1:  # Ctrl-C came while a library swallowed its KeyboardInterrupt
                st.stop()
            state["n"] += 1
            if trial.value is not None and trial.value < state["best"]:
                state["best"] = trial.value
                what = "(the base set)" if "fixed_params" in trial.system_attrs else _fmt(_changes(trial.params))
                log(f"tune: trial {trial.number} ({state['n']}/{budget}) cost {trial.value:.4f}  {what}")

        interrupted = False
        restore = _catch_sigint(state)
        try:
            if jobs > 1:
                import multiprocessing as mp

                ctx = mp.get_context("spawn")
                share = [budget // jobs + (1 if k < budget % jobs else 0) for k in range(jobs)]
                procs = [ctx.Process(target=_optimize_worker, args=(storage, study_name, objective, n, seed + k))
                         for k, n in enumerate(share) if n]
                for p in procs:
                    p.start()
                reported = {t.number for t in study.get_trials(deepcopy=False) if t.state.is_finished()}
                while True:  # progress from the shared storage while the workers run
                    alive = any(p.is_alive() for p in procs)
                    for t in study.get_trials(deepcopy=False):
                        if t.number not in reported and t.state.is_finished():
                            reported.add(t.number)
                            report(study, t)
                    if not alive:
                        break
                    if state["stop"]:
                        raise KeyboardInterrupt
                    time.sleep(0.5)
                for p in procs:
                    p.join()
            else:
                study.optimize(objective, n_trials=budget, callbacks=[report])
        except KeyboardInterrupt:
            interrupted = True
            if jobs > 1:
                for p in procs:  # a terminal's Ctrl-C reached them too; a signal to this process alone did not
                    p.terminate()
                    p.join(10)
        finally:
            restore()
        interrupted = interrupted or state["stop"]
        if not _has_best(study):
            raise MavAhrsError("tune: no trial finished" + (" before the interrupt" if interrupted else ""))
        return study, interrupted
    finally:
        if tmp is not None:
            tmp.cleanup()


def _has_best(study) -> bool:
    import optuna

    return any(t.state == optuna.trial.TrialState.COMPLETE for t in study.trials)


def _changes(trial_params: dict) -> dict:
    return {k: ([v, v, v] if k == "sensor.acc_std_m_s2" else v) for k, v in trial_params.items()}


def best_changes(study) -> tuple[float, dict]:
    """(best cost, the best trial's changes to the base set)."""
    return float(study.best_value), _changes(study.best_params)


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
