"""PX4 ULog (.ulg) logs through pyulog into the one ``SensorLog``.

* IMU: ``sensor_combined`` (``gyro_rad`` rad/s and ``accelerometer_m_s2`` m/s², body FRD, the means over their
  sampling periods) where present, else ``vehicle_imu`` (``delta_angle`` / ``delta_angle_dt`` and
  ``delta_velocity`` / ``delta_velocity_dt``, dt in µs).
* Magnetometer: ``vehicle_magnetometer`` (``magnetometer_ga``, body FRD, gauss), else ``sensor_mag`` (x, y, z,
  gauss), else the older ``sensor_combined.magnetometer_ga`` fields.
* GNSS velocity: ``vehicle_gps_position`` or ``sensor_gps`` (``vel_n/e/d_m_s`` with a 3-D fix and
  ``vel_ned_valid``).
* Reference: PX4's own estimate ``vehicle_attitude`` (``q``: Hamilton, scalar first, body FRD → NED, as ours).
* Declination: ``EKF2_MAG_DECL`` (deg) becomes COMPASS_DEC (rad) for the session, and ``EKF2_MAG_NOISE`` (gauss)
  the compass noise (vehicle.py); no autopilot gate (PX4 logs carry their parameters in the header).
* ``time_s`` is the ULog timestamp (µs since boot) in seconds; multi-instance topics use instance 0 (``--imu N``
  picks ``vehicle_imu`` instance N).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..errors import LogError
from ..samples import ParamValue, Reference, SensorLog, merge_onto_imu
from ..vehicle import DECLINATION, PX4_MAG_NOISE

ULOG_SUFFIXES = (".ulg",)


def _topic(ulog, name, instance=0):
    for d in ulog.data_list:
        if d.name == name and d.multi_id == instance:
            return d.data
    return None


def _vec(data, base, n=3):
    return np.column_stack([np.asarray(data[f"{base}[{k}]"], dtype=float) for k in range(n)])


def read_ulog(path, imu_instance: int = 0) -> SensorLog:
    try:
        from pyulog import ULog
    except ImportError:
        raise LogError(f"log {path}: reading PX4 ULog needs pyulog: pip install 'mav-ahrs[ulog]'") from None
    path = Path(path)
    topics = ["sensor_combined", "vehicle_imu", "vehicle_magnetometer", "sensor_mag", "vehicle_gps_position",
              "sensor_gps", "vehicle_attitude", "vehicle_status"]
    try:
        u = ULog(str(path), message_name_filter_list=topics)
    except Exception as e:  # pyulog raises assorted errors on a damaged file
        raise LogError(f"log {path} cannot be parsed as a PX4 ULog ({type(e).__name__}: {e}): is it a complete "
                       f".ulg file?") from None
    notes = []
    sc = _topic(u, "sensor_combined")
    vi = _topic(u, "vehicle_imu", imu_instance)
    if sc is not None and imu_instance == 0 and "gyro_rad[0]" in sc:
        t = np.asarray(sc["timestamp"], float) * 1e-6
        gyr, acc = _vec(sc, "gyro_rad"), _vec(sc, "accelerometer_m_s2")
        imu_src = "sensor_combined"
    elif vi is not None:
        t = np.asarray(vi.get("timestamp_sample", vi["timestamp"]), float) * 1e-6
        dta = np.asarray(vi["delta_angle_dt"], float)[:, None] * 1e-6
        dtv = np.asarray(vi["delta_velocity_dt"], float)[:, None] * 1e-6
        with np.errstate(divide="ignore", invalid="ignore"):
            gyr = np.where(dta > 0, _vec(vi, "delta_angle") / dta, np.nan)
            acc = np.where(dtv > 0, _vec(vi, "delta_velocity") / dtv, np.nan)
        imu_src = f"vehicle_imu instance {imu_instance} (delta angles / velocities)"
    else:
        raise LogError(f"log {path} has no IMU topic (sensor_combined or vehicle_imu"
                       f"{f' instance {imu_instance}' if imu_instance else ''}): nothing to estimate from")
    vm = _topic(u, "vehicle_magnetometer")
    sm = _topic(u, "sensor_mag")
    if vm is not None and "magnetometer_ga[0]" in vm:
        tm = np.asarray(vm.get("timestamp_sample", vm["timestamp"]), float) * 1e-6
        mag = _vec(vm, "magnetometer_ga")
        mag_src = "vehicle_magnetometer"
    elif sm is not None:
        tm = np.asarray(sm.get("timestamp_sample", sm["timestamp"]), float) * 1e-6
        mag = np.column_stack([np.asarray(sm[k], float) for k in ("x", "y", "z")])
        mag_src = "sensor_mag (sensor frame, uncalibrated)"
        notes.append("magnetometer from sensor_mag: the sensor's own frame, no calibration applied")
    elif sc is not None and "magnetometer_ga[0]" in sc:
        tm = np.asarray(sc["timestamp"], float) * 1e-6
        mag = _vec(sc, "magnetometer_ga")
        mag_src = "sensor_combined magnetometer"
    else:
        raise LogError(f"log {path} has no magnetometer topic (vehicle_magnetometer, sensor_mag): the heading "
                       f"cannot be observed")
    order = np.argsort(t, kind="stable")
    t, gyr, acc = t[order], gyr[order], acc[order]
    mag_rows, has = merge_onto_imu(t, tm, mag)
    gps = _topic(u, "vehicle_gps_position")
    if gps is None:
        gps = _topic(u, "sensor_gps")
    gnss_rows, has_gnss = np.full((t.size, 5), np.nan), np.zeros(t.size, dtype=bool)
    if gps is not None and "vel_n_m_s" in gps:
        ok = (np.asarray(gps["fix_type"]) >= 3) & (np.asarray(gps.get("vel_ned_valid", np.ones(1)), bool)
                                                    if "vel_ned_valid" in gps else True)
        tg = np.asarray(gps["timestamp"], float)[ok] * 1e-6
        sacc = (np.asarray(gps["s_variance_m_s"], float)[ok] if "s_variance_m_s" in gps
                else np.full(tg.size, np.nan))  # PX4's speed accuracy (named a variance, a 1σ in m/s)
        v = np.column_stack([tg] + [np.asarray(gps[k], float)[ok] for k in ("vel_n_m_s", "vel_e_m_s",
                                                                               "vel_d_m_s")] + [sacc])
        gnss_rows, has_gnss = merge_onto_imu(t, tg, v)
    truth = None
    att = _topic(u, "vehicle_attitude")
    autopilot = None
    if att is not None:
        from ..core.quat import quat_to_euler

        ta = np.asarray(att.get("timestamp_sample", att["timestamp"]), float) * 1e-6
        q = _vec(att, "q", 4)
        q /= np.maximum(np.linalg.norm(q, axis=1, keepdims=True), 1e-12)
        fin = np.isfinite(q).all(axis=1) & np.isfinite(ta)
        oa = np.argsort(ta[fin], kind="stable")
        autopilot = Reference("vehicle_attitude", ta[fin][oa], quat_to_euler(q[fin][oa]))
    controls = []
    decl = u.initial_parameters.get("EKF2_MAG_DECL")
    if decl is not None and math.isfinite(decl):
        controls.append((0, ParamValue(DECLINATION, math.radians(float(decl)), "EKF2_MAG_DECL")))
    mag_noise = u.initial_parameters.get(PX4_MAG_NOISE)
    if mag_noise is not None and math.isfinite(mag_noise):
        controls.append((0, ParamValue(PX4_MAG_NOISE, float(mag_noise))))
    log = SensorLog(path=str(path), kind="ulog", imu_source=imu_src, mag_source=mag_src, t_s=t, gyr_rad_s=gyr,
                    acc_m_s2=acc, mag_gauss=mag_rows, has_mag=has, gnss=gnss_rows, has_gnss=has_gnss,
                    controls=controls, truth=truth, autopilot=autopilot, autopilot_params=False, notes=notes)
    info = u.msg_info_dict
    rel = info.get("ver_sw_release")
    fw = (f"PX4 v{rel >> 24 & 0xFF}.{rel >> 16 & 0xFF}.{rel >> 8 & 0xFF}" if isinstance(rel, int) and rel else "PX4")
    if info.get("ver_sw"):
        fw += f" ({str(info['ver_sw'])[:8]})"
    log.meta = {"vehicle": str(info.get("sys_name", "PX4")) + (f" {info['ver_hw']}" if info.get("ver_hw") else ""),
                "firmware": fw, "autopilot_estimator": "EKF2"}
    vs = _topic(u, "vehicle_status")
    if vs is not None and "arming_state" in vs and t.size:
        from .phases import intervals

        log.flight = intervals(np.asarray(vs["timestamp"], float) * 1e-6, np.asarray(vs["arming_state"]) == 2,
                               float(t[-1]))
    if log.n_imu == 0:
        raise LogError(f"log {path} has no IMU samples ({imu_src}): nothing to estimate from")
    if log.n_mag == 0:
        raise LogError(f"log {path} has no magnetometer samples ({mag_src}): the heading cannot be observed")
    return log
