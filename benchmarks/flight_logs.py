#!/usr/bin/env python3
"""The flight-log figures of the README ("Real flight logs"), from ../shared/data/logs (prints; not a test).

    python benchmarks/flight_logs.py [--logs ../shared/data/logs] [--params default] [--holdout]

1. Copter 3.3 (real, 80-200 s) against ATT and Copter 4.7 SITL against SIM: yaw / pitch / roll RMS with IMUs 0,1
   averaged and with IMU 0; ArduPilot's EKF (ATT) and DCM (AHR2) against the same references; the total attitude
   angle (RMS of the error rotation's angle) on Copter 4.7.
2. The default set with one change at a time.
3. Copter 4.7 roll: what pre-filtering the logged gyro (low-pass, notch at the aliased vibration) and zero-phase
   smoothing of the output reach (the bound for any causal filter of these samples).
4. ``--holdout``: the default's tune command on each log alone, scored on the other (about 20 s).
"""
from __future__ import annotations

import argparse
import copy
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from mav_ahrs.core.quat import quat_conj, quat_from_euler, quat_mul  # noqa: E402
from mav_ahrs.evaluate import interpolate_quat, score  # noqa: E402
from mav_ahrs.io.mavlog import read_log  # noqa: E402
from mav_ahrs.params import load_params  # noqa: E402
from mav_ahrs.pipeline import replay_log  # noqa: E402

C33_WINDOW = (80.0, 200.0)


def fmt(rms_rpy, digits=2) -> str:
    r, p, y = rms_rpy
    return f"{y:.{digits}f} / {p:.{digits}f} / {r:.{digits}f}"


def total_angle_rms(t_est, q_est, ref) -> float:
    q_ref = quat_from_euler(*ref.euler_rad.T)
    m = (ref.t_s >= t_est[0]) & (ref.t_s <= t_est[-1])
    d = quat_mul(interpolate_quat(t_est, q_est, ref.t_s[m]), quat_conj(q_ref[m]))
    return float(np.degrees(np.sqrt(np.mean((2.0 * np.arccos(np.clip(np.abs(d[:, 0]), 0.0, 1.0))) ** 2))))


def read_reference(path, name):
    """ATT/AHR2-style roll, pitch, yaw (deg) rows of a dataflash log as a Reference."""
    from pymavlink import DFReader

    from mav_ahrs.io.mavlog import _reference

    r = DFReader.DFReader_binary(str(path), zero_time_base=False)
    rows = []
    while (m := r.recv_match(type=[name])) is not None:
        rows.append((getattr(m, "TimeUS", None) and m.TimeUS * 1e-6 or m.TimeMS * 1e-3, m.Roll, m.Pitch, m.Yaw))
    return _reference(name, rows, deg=True)


def compass_vs_reference(log, params) -> tuple[tuple, tuple]:
    """(RMS, mean) (deg) over C33_WINDOW of the tilt-compensated compass heading against the autopilot's yaw, the field
    levelled (a) with our filter's tilt and (b) with ATT's own: how close any compass-only heading can get to ATT.
    The magnetometer is in the IMU board's frame, so both tilts are the board's (the vehicle's ⊗ the trim, as
    ``Estimator.set_trim``); the heading is yaw + declination − the levelled field's angle from north."""
    from mav_ahrs.core.quat import quat_to_dcm, quat_to_euler, wrap_pi

    r = replay_log(log, params)
    ref = log.autopilot
    k = log.has_mag & (log.t_s >= C33_WINDOW[0]) & (log.t_s < C33_WINDOW[1]) & r.batch.valid
    t, m = log.t_s[k], log.mag_gauss[k]
    tx = log.param("AHRS_TRIM_X") or 0.0
    ty = log.param("AHRS_TRIM_Y") or 0.0
    q_trim = quat_from_euler(tx, ty, 0.0)
    e_ref = np.column_stack([np.interp(t, ref.t_s, np.unwrap(ref.euler_rad[:, j])) for j in range(3)])
    out = []
    for q_vehicle in (r.batch.q_nb[k], quat_from_euler(*e_ref.T)):
        q_board = quat_mul(q_vehicle, np.broadcast_to(q_trim, q_vehicle.shape))
        mn = np.einsum("nij,nj->ni", quat_to_dcm(q_board), m)
        psi_c = quat_to_euler(q_board)[:, 2] + r.declination_rad - np.arctan2(mn[:, 1], mn[:, 0])
        d = np.degrees(wrap_pi(psi_c - e_ref[:, 2]))
        out.append((float(np.sqrt(np.mean(d ** 2))), float(np.mean(d))))
    return out[0], out[1]


def ekf_body_field_mgauss(path) -> float:
    """Largest |EKF2 MX/MY/MZ| (mGauss) over C33_WINDOW: the compass offsets Copter 3.3's EKF learned in flight."""
    from mav_ahrs.io.dataflash import DataflashLog

    f = DataflashLog(path, ["EKF2"])
    t = f.field("EKF2", "TimeMS") * 1e-3
    w = (t >= C33_WINDOW[0]) & (t < C33_WINDOW[1])
    return float(max(np.abs(f.field("EKF2", c)[w]).max() for c in ("MX", "MY", "MZ")))


def biquad(x, b, a):
    y = np.zeros_like(x)
    x1 = x2 = y1 = y2 = 0.0
    for i, v in enumerate(x):
        out = b[0] * v + b[1] * x1 + b[2] * x2 - a[1] * y1 - a[2] * y2
        x2, x1, y2, y1 = x1, v, y1, out
        y[i] = out
    return y


def lowpass_coef(fc, fs):
    """2nd-order Butterworth low-pass (bilinear transform)."""
    k = math.tan(math.pi * fc / fs)
    n = 1.0 / (1.0 + math.sqrt(2.0) * k + k * k)
    b = np.array([k * k, 2 * k * k, k * k]) * n
    return b, np.array([1.0, 2.0 * (k * k - 1.0) * n, (1.0 - math.sqrt(2.0) * k + k * k) * n])


def notch_coef(f0, q, fs):
    w = 2.0 * math.pi * f0 / fs
    alpha = math.sin(w) / (2.0 * q)
    a0 = 1.0 + alpha
    return (np.array([1.0, -2.0 * math.cos(w), 1.0]) / a0,
            np.array([1.0, -2.0 * math.cos(w) / a0, (1.0 - alpha) / a0]))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", default=str(Path(__file__).resolve().parent.parent.parent / "shared/data/logs"))
    ap.add_argument("--params", default="default")
    ap.add_argument("--holdout", action="store_true")
    a = ap.parse_args()
    d = Path(a.logs)
    p = load_params(a.params)
    c33, c47 = d / "copter33_log171.bin", d / "sitl_copter47_guided.bin"
    L33, L47 = read_log(c33, (0, 1)), read_log(c47, (0, 1))

    print("1. yaw / pitch / roll RMS, deg")
    r33 = replay_log(L33, p, C33_WINDOW).vs_autopilot
    r33_0 = replay_log(read_log(c33, 0), p, C33_WINDOW).vs_autopilot
    ahr2 = score(*(lambda ref: (ref.t_s, quat_from_euler(*ref.euler_rad.T), np.ones(ref.t_s.size, bool)))(
        read_reference(c33, "AHR2")), "ATT", L33.autopilot.t_s, L33.autopilot.euler_rad, C33_WINDOW)
    print(f"  copter33 vs ATT, 80-200 s, IMUs 0,1     {fmt(r33.rms_deg)}")
    print(f"  copter33 vs ATT, IMU 0                  {fmt(r33_0.rms_deg)}")
    print(f"  copter33 DCM (AHR2) vs ATT              {fmt(ahr2.rms_deg)}")
    ours, theirs = compass_vs_reference(L33, p)
    print(f"  copter33 compass heading − ATT yaw      RMS {ours[0]:.2f}, mean {ours[1]:+.2f} levelled with our tilt; "
          f"RMS {theirs[0]:.2f}, mean {theirs[1]:+.2f} with ATT's")
    print(f"  copter33 EKF body-field states |MX,MY,MZ| ≤ {ekf_body_field_mgauss(c33):.0f} mGauss over 80-200 s "
          f"(the field is ≈ 620)")
    r47 = replay_log(L47, p)
    print(f"  copter47 vs SIM, IMUs 0,1               {fmt(r47.vs_truth.rms_deg, 3)}")
    print(f"  copter47 vs SIM, IMU 0                  {fmt(replay_log(read_log(c47, 0), p).vs_truth.rms_deg, 3)}")
    print(f"  copter47 ArduPilot EKF (ATT) vs SIM     {fmt(r47.autopilot_vs_truth.rms_deg, 3)}")
    v = r47.batch.valid
    ekf_q = quat_from_euler(*L47.autopilot.euler_rad.T)
    print(f"  copter47 total angle RMS: ours {total_angle_rms(r47.batch.t_s[v], r47.batch.q_nb[v], L47.truth):.3f}, "
          f"EKF {total_angle_rms(L47.autopilot.t_s, ekf_q, L47.truth):.3f}")

    print("2. the default set with one change (copter33 vs ATT | copter47 vs SIM)")
    no_trim = copy.copy(L33)
    no_trim.controls = [(r, ev) for r, ev in L33.controls if getattr(ev, "name", "") not in ("AHRS_TRIM_X", "AHRS_TRIM_Y")]
    rows = [("default", {}), ("gnss_accel: false", {"options.gnss_accel": False}), ("AHRS_TRIM ignored", None),
            ("dynamic_scalar: norm", {"options.dynamic_scalar": "norm"}),
            ("rest_bias: false", {"options.rest_bias": False}),
            ("no compass noise from the EKF", {"options.compass_noise_from_autopilot": False})]
    for name, change in rows:
        if change is None:
            a33, a47 = replay_log(no_trim, p, C33_WINDOW).vs_autopilot, r47.vs_truth
        else:
            q = p.replace(**change)
            a33, a47 = replay_log(L33, q, C33_WINDOW).vs_autopilot, replay_log(L47, q).vs_truth
        print(f"  {name:30s} {fmt(a33.rms_deg)} | {fmt(a47.rms_deg, 3)}")

    print("3. copter47 roll RMS, deg (logged gyro at 25 Hz)")
    fs = 25.0
    hover = (L47.t_s > 62.0) & (L47.t_s < 82.0)
    gx = L47.gyr_rad_s[hover]
    spec = np.abs(np.fft.rfft(gx[:, 0] - gx[:, 0].mean()))
    print(f"  hover 62-82 s: gyro std x/y/z {np.array2string(gx.std(axis=0), precision=4)} rad/s, gyro x peak at "
          f"{np.fft.rfftfreq(gx.shape[0], 1.0 / fs)[spec.argmax()]:.2f} Hz")
    for label, coef in [("gyro low-pass 5 Hz", lowpass_coef(5.0, fs)), ("gyro low-pass 3 Hz", lowpass_coef(3.0, fs)),
                        ("gyro x notch 7.4 Hz, Q 2", notch_coef(7.4, 2.0, fs))]:
        L = copy.copy(L47)
        g = L47.gyr_rad_s.copy()
        axes = [0] if "notch" in label else [0, 1, 2]
        for k in axes:
            g[:, k] = biquad(g[:, k] - g[0, k], *coef) + g[0, k]
        L.gyr_rad_s = g
        print(f"  {label:32s} {fmt(replay_log(L, p).vs_truth.rms_deg, 3)}")
    e = r47.batch.euler_rad.copy()
    for fc in (5.0, 3.0, 2.0):
        b, a_ = lowpass_coef(fc, fs)
        ee = e.copy()
        ee[v, 0] = biquad(biquad(e[v, 0], b, a_)[::-1], b, a_)[::-1]  # forward-backward: zero phase
        s = score(r47.batch.t_s, quat_from_euler(*ee.T), v, "SIM", L47.truth.t_s, L47.truth.euler_rad)
        print(f"  zero-phase {fc:.0f} Hz smoothing of our roll    roll {s.rms_deg[0]:.3f}")

    if a.holdout:
        from mav_ahrs.tune import OPTION_SPACE, SPACE, best_changes, search

        print("4. held out: the default's tune command on one log, scored on the other")
        base = load_params("ardupilot_sitl")
        for train, win in ((c47, ""), (c33, "@80:200")):
            study, _ = search([f"{train}{win}"], base, budget=1000, seed=3, keys=list(SPACE) + list(OPTION_SPACE),
                              jobs=2, imu=(0, 1), reference="autopilot")
            _, changes = best_changes(study)
            q = base.replace(**changes)
            other = (replay_log(L33, q, C33_WINDOW).vs_autopilot if train == c47 else replay_log(L47, q).vs_truth)
            print(f"  tuned on {train.name:28s} -> {'copter33' if train == c47 else 'copter47'} {fmt(other.rms_deg, 3)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
