#!/usr/bin/env python3
"""The honest protocol (issue 10) in one command: one parameter set on every shared source, beside its anchor.

    python benchmarks/generalization.py [--params default] [--shared ../shared] [--no-holdout] [--ablation] [--jobs 2]

Prints (RMS, deg; nothing here is tuned unless it says so):

1. BROAD, the 8 shared trials (total / heading / inclination RMSE, BROAD's metric), beside VQF at its defaults.
   For ``default`` these are **in-sample** for three values (its grid pick was made on these trials); 1b is the
   held-out figure.
2. One BROAD trial re-sent through the project's inputs: as DroneCAN frames (candump) and as an autopilot's
   HIGHRES_IMU telemetry log, each replayed through the session; the anchor is VQF on the very samples the
   session received (DroneCAN's float16 included).
1b. Unless ``--no-holdout``: BROAD leave-one-out over the default's grid (params/default.yaml's header): each fold
   picks the grid point with the lowest mean on the other 7 trials and is scored on the one left out (≈ 10 s).
3. The ArduPilot logs against ArduPilot's EKF (copter33, 80-200 s, ATT) or the SITL truth (copter47, SIM).  The
   default's gyro ARW was picked from ARW_CHOICES on these two logs: held out, each log scored with the pick made on
   the other one; its gyro bias random walk from RRW_CHOICES the same way, after the BROAD grid (1b).
4. The simulator's committed logs against their truth (held out: no set was tuned on seeds 1001-1003); 4b. the
   committed DroneCAN log with and without its GNSS frames, beside VQF.
5. With ``--ablation``: each mechanism of the set switched off in turn, on BROAD, the two ArduPilot logs and the
   simulator; and (6.) BROAD decimated to 57 and 29 Hz with and without the rate-aware R, beside VQF.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from mav_ahrs.broad import (broad_rmse, find_trials, load_trial, ned_to_enu, run_mav_ahrs, vqf_quat,  # noqa: E402
                            vqf_quat_held)
from mav_ahrs.params import load_params  # noqa: E402
from mav_ahrs.peers import peer_on_log  # noqa: E402
from mav_ahrs.pipeline import replay_log  # noqa: E402

STREAM_TRIAL = "07_undisturbed_fast_rotation_B"
C33_WINDOW = (80.0, 200.0)


def fmt3(s) -> str:
    return f"{s.total_deg:6.2f} {s.heading_deg:6.2f} {s.inclination_deg:6.2f}"


def section_broad(trials, params):
    print("1. BROAD, 8 trials: total / heading / inclination RMSE, deg (in-sample for the default's 3 grid values; "
          "held out: 1b)")
    print(f"   {'trial':38s} {'mav-ahrs':>20s} {'VQF':>20s}")
    ours, peer = [], []
    for tr in trials:
        a = broad_rmse(run_mav_ahrs(tr, params), tr)
        b = broad_rmse(vqf_quat(tr.gyr_rad_s, tr.acc_m_s2, tr.mag_ut, tr.rate_hz), tr)
        ours.append(a.total_deg)
        peer.append(b.total_deg)
        print(f"   {tr.name:38s} {fmt3(a):>20s} {fmt3(b):>20s}")
    print(f"   {'mean total':38s} {np.mean(ours):6.2f}{'':14s} {np.mean(peer):6.2f}")


ARW_CHOICES = (2.0e-3, 5.0e-3)  # the default's gyro ARW, picked on the ArduPilot logs (section 3)
RRW_CHOICES = (3.0e-5, 1.0e-4, 3.0e-4)  # ... and its gyro bias random walk, picked after the grid the same way
# the default's grid (params/default.yaml's header): its point with the lowest BROAD mean is the default
DEFAULT_GRID = {
    "options.acc_lowpass_s": [1.0, 2.0, 3.0],
    "sensor.acc_std_m_s2": [0.2, 0.35, 0.59],
    "sensor.compass_std_deg": [10.3, 16.0, 25.0],
}


def grid_points(grid):
    import itertools

    keys = list(grid)
    for values in itertools.product(*(grid[k] for k in keys)):
        yield {k: ([v] * 3 if k == "sensor.acc_std_m_s2" else v) for k, v in zip(keys, values)}


def _grid_job(args):
    path, base, change = args
    tr = load_trial(path)
    return broad_rmse(run_mav_ahrs(tr, base.replace(**change)), tr).total_deg


def section_loo(paths, params, jobs):
    """BROAD leave-one-out over the default's grid: each fold picks the grid point best on the other 7 trials."""
    from concurrent.futures import ProcessPoolExecutor

    points = list(grid_points(DEFAULT_GRID))
    work = [(p, params, c) for c in points for p in paths]
    with ProcessPoolExecutor(jobs) as ex:
        flat = list(ex.map(_grid_job, work, chunksize=4))
    E = np.array(flat).reshape(len(points), len(paths))
    full = int(np.argmin(E.mean(axis=1)))
    print(f"1b. BROAD leave-one-out over the default's {len(points)}-point grid "
          f"({', '.join(DEFAULT_GRID)}): total RMSE, deg")
    loo = []
    for i, p in enumerate(paths):
        others = np.delete(E, i, axis=1).mean(axis=1)
        k = int(np.argmin(others))
        loo.append(E[k, i])
        pick = ", ".join(f"{v[0] if isinstance(v, list) else v:g}" for v in points[k].values())
        print(f"   {p.stem:38s} {E[k, i]:6.2f}   (fold's pick: {pick})")
    pick = {k: (v[0] if isinstance(v, list) else v) for k, v in points[full].items()}
    print(f"   mean total, held out                     {np.mean(loo):6.2f}   (VQF 2.38; in-sample best "
          f"{E[full].mean():.2f} at {pick})")
    given = {k: (getattr(getattr(params, k.split('.')[0]), k.split('.')[1])) for k in DEFAULT_GRID}
    given = {k: (v[0] if isinstance(v, list) else v) for k, v in given.items()}
    if given != pick:
        print(f"   note: the set's own values {given} are not the grid's pick")
    return float(np.mean(loo))


def trial_as_sim(tr):
    """A BROAD trial as the simulator's SimData (sensor frame = body, truth ENU -> NED), for the log writers."""
    from mav_ahrs.broad import enu_to_ned
    from mav_ahrs.core.quat import quat_to_euler
    from mav_ahrs.sim.sensors import SimData

    n = tr.gyr_rad_s.shape[0]
    t = np.arange(n) / tr.rate_hz
    q = enu_to_ned(tr.opt_quat_enu)
    q = np.where(np.isfinite(q).all(axis=1, keepdims=True), q, [1.0, 0.0, 0.0, 0.0])
    mag = tr.mag_ut * 0.01
    ok = np.isfinite(mag).all(axis=1)
    z = np.zeros((n, 3))
    return SimData(t_imu_s=t, gyr_rad_s=tr.gyr_rad_s, acc_m_s2=tr.acc_m_s2, t_mag_s=t[ok], mag_gauss=mag[ok],
                   q_true=q, euler_true_rad=quat_to_euler(q), gyro_bias_rad_s=z, declination_rad=0.0,
                   vel_n_m_s=z, pos_n_m=z)


def section_streams(trials, params):
    from mav_ahrs.io.can import read_can_log
    from mav_ahrs.io.mavlog import read_log
    from mav_ahrs.sim.canlog import write_can_log
    from mav_ahrs.sim.logs import write_tlog

    tr = next((t for t in trials if t.name == STREAM_TRIAL), trials[0])
    print(f"2. {tr.name} through the inputs: total / heading / inclination RMSE, deg (anchor: VQF on the same "
          f"received samples)")
    sim = trial_as_sim(tr)
    with tempfile.TemporaryDirectory() as d:
        can_path, tlog_path = Path(d) / "trial.log", Path(d) / "trial.tlog"
        write_can_log(sim, can_path, fmt="dronecan")
        write_tlog(sim, tlog_path, imu_message="HIGHRES_IMU")
        for label, log in (("DroneCAN RawIMU + MagneticFieldStrength2", read_can_log(can_path)),
                           ("HIGHRES_IMU telemetry log", read_log(tlog_path))):
            if log.n_imu != tr.gyr_rad_s.shape[0]:
                print(f"   {label}: {log.n_imu} of {tr.gyr_rad_s.shape[0]} samples came through; skipped")
                continue
            r = replay_log(log, params)
            ours = broad_rmse(ned_to_enu(r.batch.q_nb), tr)
            peer = broad_rmse(vqf_quat_held(log.gyr_rad_s, log.acc_m_s2, log.mag_gauss, log.has_mag, tr.rate_hz), tr)
            print(f"   {label:40s} mav-ahrs {fmt3(ours)}   VQF {fmt3(peer)}")


def section_ardupilot(shared, params, name, holdout, jobs):
    from mav_ahrs.io.mavlog import read_log

    logs = shared / "data" / "logs"
    c33, c47 = logs / "copter33_log171.bin", logs / "sitl_copter47_guided.bin"
    if not (c33.exists() and c47.exists()):
        print("3. ArduPilot logs: not found under", logs)
        return
    L33, L47 = read_log(c33), read_log(c47)  # --imu auto: copter33 0,1 (EKF1 blends them), copter47 0 (EKF3 core)
    print("3. ArduPilot logs (--imu auto: the autopilot's own IMUs): yaw / pitch / roll RMS, deg")
    a = replay_log(L33, params, C33_WINDOW).vs_autopilot.rms_deg
    b = replay_log(L47, params).vs_truth
    ekf = replay_log(L47, params).autopilot_vs_truth.rms_deg
    print(f"   {name}: copter33 80-200 s vs ATT {a[2]:.2f} / {a[1]:.2f} / {a[0]:.2f}   "
          f"copter47 vs SIM {b.rms_deg[2]:.3f} / {b.rms_deg[1]:.3f} / {b.rms_deg[0]:.3f}   "
          f"(ArduPilot EKF vs SIM {ekf[2]:.3f} / {ekf[1]:.3f} / {ekf[0]:.3f})")
    if name != "default":
        return
    # the default's ARW was picked from ARW_CHOICES on these two logs, each log scored with the other's pick; its
    # gyro bias random walk from RRW_CHOICES the same way, after the BROAD grid
    _held_out_pick(params, L33, L47, "ARW", "sensor.gyro_arw_rad_s_sqrt_hz", ARW_CHOICES, "rad/s/√Hz")
    for label, window, res in (("copter33 80-200 s vs ATT", C33_WINDOW, replay_log(L33, params, C33_WINDOW)),
                               ("copter47 vs SIM", (None, None), replay_log(L47, params))):
        r = peer_on_log("vqf", res, window).rms_deg
        print(f"   VQF on the same samples (its defaults; the log's declination and trim applied): {label} "
              f"{r[2]:.2f} / {r[1]:.2f} / {r[0]:.2f}")
    _held_out_pick(params, L33, L47, "RRW", "sensor.gyro_rrw_rad_s2_sqrt_hz", RRW_CHOICES, "rad/s²/√Hz", show=True)


def _held_out_pick(params, L33, L47, label, key, choices, unit, show=False):
    """``key`` picked from ``choices`` on the two ArduPilot logs by the tune command's cost: each log scored with
    the pick made on the other one; a note when the set's own value is not the pick on both."""
    cost = {}
    for v in choices:
        q = params.replace(**{key: v})
        r33 = replay_log(L33, q, C33_WINDOW).vs_autopilot.rms_deg
        r47 = replay_log(L47, q).vs_truth.rms_deg
        cost[v] = {"copter33": (r33, _cost(r33)), "copter47": (r47, _cost(r47))}
        if show:
            print(f"   {label} {v:g} {unit}: copter33 {r33[2]:.3f} / {r33[1]:.3f} / {r33[0]:.3f} (cost {_cost(r33):.3f})"
                  f"   copter47 {r47[2]:.3f} / {r47[1]:.3f} / {r47[0]:.3f} (cost {_cost(r47):.4f})")
    for train, test in (("copter47", "copter33"), ("copter33", "copter47")):
        pick = min(choices, key=lambda v: cost[v][train][1])
        r = cost[pick][test][0]
        print(f"   held out: {label} picked on {train} ({pick:g} {unit}) -> {test} {r[2]:.3f} / {r[1]:.3f} / {r[0]:.3f}")
    given = params.get(key)
    both = min(choices, key=lambda v: cost[v]["copter33"][1] + cost[v]["copter47"][1])
    if given != both:
        print(f"   note: the set's {label} {given:g} is not the pick on both logs ({both:g})")


def _cost(rms_roll_pitch_yaw):
    """The tune command's cost for a log: (roll + pitch + yaw/2) / 3, deg."""
    r = rms_roll_pitch_yaw
    return (r[0] + r[1] + 0.5 * r[2]) / 3.0


def section_sim(params, name):
    from mav_ahrs.io.mavlog import read_log

    print("4. the simulator's committed logs vs truth: yaw / pitch / roll RMS, deg (held out: seeds 1001-1003)")
    for stem in ("stationary", "low_dynamic", "high_dynamic"):
        log = read_log(ROOT / "sitl_logs" / f"{stem}.bin")
        row = []
        for label, p in ((name, params), ("xsens_mti", load_params("xsens_mti"))):
            r = replay_log(log, p).vs_truth.rms_deg
            row.append(f"{label} {r[2]:.3f} / {r[1]:.3f} / {r[0]:.3f}")
        print(f"   {stem:14s} " + "   ".join(row))


def section_can(params, name):
    """The committed DroneCAN log (the aircraft scenario's 5 s straight 4 m/s² acceleration, 20 s): with its GNSS
    node's Fix2 frames, without them, and VQF (no GNSS input) on the same samples, against the truth."""
    import dataclasses

    from mav_ahrs.io.can import read_can_log

    log = read_can_log(ROOT / "sitl_logs" / "high_dynamic_dronecan.log")
    print("4b. sitl_logs/high_dynamic_dronecan.log vs truth: yaw / pitch / roll RMS, deg (held out)")
    for label, lg in (("with its Fix2 GNSS", log),
                      ("without GNSS", dataclasses.replace(log, gnss=None, has_gnss=None, controls=[]))):
        r = replay_log(lg, params).vs_truth.rms_deg
        print(f"   {name} {label:22s} {r[2]:.3f} / {r[1]:.3f} / {r[0]:.3f}")
    rms = peer_on_log("vqf", replay_log(log, params)).rms_deg
    print(f"   VQF (no GNSS input; the session's declination) {rms[2]:.3f} / {rms[1]:.3f} / {rms[0]:.3f}")


ABLATION = [  # (label, changes): each mechanism of the default switched off (or, last, an option switched on)
    ("default", {}),
    ("rate-aware R off (R per sample)", {"options.r_reference_rate_hz": 0.0}),
    ("noise_from_rest off", {"options.noise_from_rest": False}),
    ("χ² gates and recovery off", {"adaptive.acc_gate_sigma": 0.0, "adaptive.heading_gate_sigma": 0.0,
                                   "adaptive.recovery_s": 0.0}),
    ("bias / scale bounds off", {"sensor.gyro_bias_max_rad_s": 0.0, "sensor.gyro_scale_max": 0.0}),
    ("mag_reject off", {"options.mag_reject": False}),
    ("heading tilt from the accelerometer", {"options.heading_tilt": "accelerometer"}),
    ("heading row off in high-acc (eq. 27)", {"options.heading_in_high_acc": False}),
    ("heading σ per sample (heading_rate_aware off)", {"options.heading_rate_aware": False}),
    ("no compass noise from the autopilot", {"options.compass_noise_from_autopilot": False}),
    ("α of the raw force (alpha_lowpass off)", {"options.alpha_lowpass": False}),
    ("no low-pass (acc_lowpass_s 0)", {"options.acc_lowpass_s": 0.0, "options.alpha_lowpass": False}),
    ("rest_bias off", {"options.rest_bias": False}),
    ("gnss_accel off", {"options.gnss_accel": False}),
    ("GNSS span test off (gnss_span_s 0)", {"options.gnss_span_s": 0.0}),
    ("GNSS doubts used at once (gnss_confirm_s 0)", {"options.gnss_confirm_s": 0.0}),
    ("GNSS latency not estimated (gnss_latency_search_s [0, 0])", {"options.gnss_latency_search_s": [0.0, 0.0]}),
    ("no latency error in the GNSS R and S (gnss_latency_std_s 0)", {"options.gnss_latency_std_s": 0.0}),
    ("vibration notch off (gyro_notch_min_ratio 0)", {"sensor.gyro_notch_min_ratio": 0.0}),
    ("notch without its attitude-size test", {"sensor.gyro_notch_max_att_deg": 0.0}),
    ("+ r_from_innovations", {"options.r_from_innovations": True}),
]


def _ablation_job(args):
    kind, path, params = args
    from mav_ahrs.io.mavlog import read_log

    if kind == "broad":
        tr = load_trial(path)
        return broad_rmse(run_mav_ahrs(tr, params), tr).total_deg
    log = read_log(path)  # --imu auto, as the commands
    if kind == "c33":
        return tuple(replay_log(log, params, C33_WINDOW).vs_autopilot.rms_deg)
    return tuple(replay_log(log, params).vs_truth.rms_deg)


def section_ablation(paths, shared, params, jobs):
    """Each mechanism of the set switched off in turn, on every source (held out as in sections 1b-4)."""
    from concurrent.futures import ProcessPoolExecutor

    logs = shared / "data" / "logs"
    others = [("c33", logs / "copter33_log171.bin"), ("c47", logs / "sitl_copter47_guided.bin"),
              ("sim", ROOT / "sitl_logs" / "low_dynamic.bin"), ("sim", ROOT / "sitl_logs" / "high_dynamic.bin")]
    print("5. ablation: BROAD mean total (deg; in-sample for the grid's 3 values) | copter33 vs ATT, copter47 vs "
          "SIM, sim low / high dynamic vs truth: yaw/pitch/roll RMS, deg")
    for label, changes in ABLATION:
        p = params.replace(**changes)
        work = [("broad", x, p) for x in paths] + [(k, x, p) for k, x in others if Path(x).exists()]
        with ProcessPoolExecutor(jobs) as ex:
            res = list(ex.map(_ablation_job, work))
        b = np.mean(res[:len(paths)]) if paths else float("nan")
        rest = "  ".join(f"{r[2]:.2f}/{r[1]:.2f}/{r[0]:.2f}" for r in res[len(paths):])
        print(f"   {label:46s} {b:5.2f} | {rest}")


def _decimated(tr, k):
    from mav_ahrs.broad import Trial

    return Trial(tr.name, tr.path, tr.rate_hz / k, tr.gyr_rad_s[::k], tr.acc_m_s2[::k], tr.mag_ut[::k],
                 tr.opt_quat_enu[::k], tr.movement[::k])


def section_rates(trials, params):
    """BROAD decimated (every k-th sample, no anti-aliasing: point samples as a slow autopilot log has them):
    the default with its rate-aware R and with R per sample, beside VQF on the same samples."""
    print("6. BROAD decimated: mean total RMSE, deg (rate-aware R | R per sample | VQF)")
    off = params.replace(**{"options.r_reference_rate_hz": 0.0})
    for k in (1, 5, 10):
        row = []
        for p in (params, off):
            row.append(np.mean([broad_rmse(run_mav_ahrs(d, p), d).total_deg
                                for d in (_decimated(tr, k) for tr in trials)]))
        v = np.mean([broad_rmse(vqf_quat(d.gyr_rad_s, d.acc_m_s2, d.mag_ut, d.rate_hz), d).total_deg
                     for d in (_decimated(tr, k) for tr in trials)])
        print(f"   {trials[0].rate_hz / k:6.1f} Hz   {row[0]:5.2f} | {row[1]:5.2f} | {v:5.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default="default")
    ap.add_argument("--shared", default=str(ROOT.parent / "shared"))
    ap.add_argument("--no-holdout", action="store_true", help="skip the leave-one-out grid of section 1b (≈ 10 s)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--ablation", action="store_true", help="also section 5: each mechanism off in turn (≈ 40 s)")
    a = ap.parse_args(argv)
    params = load_params(a.params)
    shared = Path(a.shared)
    paths = find_trials(shared / "data" / "broad") if (shared / "data" / "broad").is_dir() else []
    trials = [load_trial(p) for p in paths]
    print(f"# params {a.params}; shared data {shared}")
    if trials:
        section_broad(trials, params)
        if not a.no_holdout:
            section_loo(paths, params, a.jobs)
        section_streams(trials, params)
    else:
        print("1-2. BROAD: no trials under", shared / "data" / "broad")
    section_ardupilot(shared, params, a.params, not a.no_holdout, a.jobs)
    section_sim(params, a.params)
    section_can(params, a.params)
    if a.ablation:
        section_ablation(paths, shared, params, a.jobs)
        if trials:
            section_rates(trials, params)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
