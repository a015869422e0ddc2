"""Write a simulation as a real ArduPilot log: dataflash (.bin) or telemetry (.tlog).

The .bin has ArduPilot Copter 4.7's formats (``AP_FORMATS``: FMT, UNIT, MULT, FMTU with each column's unit and
multiplier), PARM COMPASS_DEC (rad), IMU (rad/s, m/s²), MAG (milligauss), GPS (with GMS/GWk, which pymavlink's
clock needs), ATT (the simulated autopilot's estimate, deg) and SIM (the truth, centidegrees, with Q1..Q4) as
ArduPilot SITL logs them, all stamped with TimeUS.  The .tlog has HEARTBEAT, PARAM_VALUE COMPASS_DEC, the IMU message chosen (HIGHRES_IMU in SI/gauss, or
SCALED_IMU / RAW_IMU in mG, mrad/s, mgauss), ATTITUDE and SIMSTATE (truth, rad).

The "autopilot's estimate" is a Mahony complementary filter (kp 0.5, ki 0.02) on the same samples, so that
``compare`` has an independent second row, as ATT is on a real log.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..conventions import GRAVITY_M_S2
from ..core.quat import quat_to_euler
from ..samples import merge_onto_imu
from ..io.writers import DataflashWriter, TlogWriter
from .sensors import SimData

BOOT_OFFSET_S = 5.0  # sensor clock at the first sample (a log never starts at boot)
GPS_WEEK = 2400  # the GPS week the simulated fixes claim (2026); GMS counts ms of that week from boot
WEEK_MS = 604_800_000
GPS_WEEK_MS0 = 200_000_000

# ArduPilot Copter 4.7's message formats (Type letters, columns, FMTU unit and multiplier ids), as its logs hold
# them, so that pymavlink, mavlogdump and MAVExplorer read a simulated log as they read a real one
AP_FORMATS = {
    "UNIT": ("QbZ", "TimeUS,Id,Label", "", ""),
    "MULT": ("Qbd", "TimeUS,Id,Mult", "", ""),
    "FMTU": ("QBNN", "TimeUS,FmtType,UnitIds,MultIds", "", ""),
    "PARM": ("QNff", "TimeUS,Name,Value,Default", "s---", "F---"),
    "IMU": ("QBffffffIIfBBHH", "TimeUS,I,GyrX,GyrY,GyrZ,AccX,AccY,AccZ,EG,EA,T,GH,AH,GHz,AHz",
            "s#EEEooo--O--zz", "F-000000-----00"),
    "MAG": ("QBhhhhhhhhhBI", "TimeUS,I,MagX,MagY,MagZ,OfsX,OfsY,OfsZ,MOX,MOY,MOZ,Health,S",
            "s#GGGGGGGGG-s", "F-CCCCCCCCC-F"),
    "GPS": ("QBBIHBcLLeffffB", "TimeUS,I,Status,GMS,GWk,NSats,HDop,Lat,Lng,Alt,Spd,GCrs,VZ,Yaw,U",
            "s#-s-S-DUmnhnh-", "F--C-0BGGB000--"),
    "GPA": ("QBCCCCBIH", "TimeUS,I,VDop,HAcc,VAcc,SAcc,VV,SMS,Delta", "s#-mmnn-ss", "F-BBBB-CC"),
    "ATT": ("QffffffB", "TimeUS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,AEKF", "sddddhh-", "F000000-"),
    "SIM": ("QccCfLLffff", "TimeUS,Roll,Pitch,Yaw,Alt,Lat,Lng,Q1,Q2,Q3,Q4", "sddhmDU----", "FBBB0GG0000"),
}
AP_UNITS = (("-", ""), ("#", "instance"), ("s", "s"), ("d", "deg"), ("h", "degheading"), ("D", "deglatitude"),
            ("U", "deglongitude"), ("m", "m"), ("n", "m/s"), ("o", "m/s/s"), ("E", "rad/s"), ("G", "Gauss"),
            ("O", "degC"), ("S", "satellites"), ("z", "Hz"))
AP_MULTS = (("-", 0.0), ("?", 1.0), ("0", 1.0), ("B", 1e-2), ("C", 1e-3), ("F", 1e-6), ("G", 1e-7))


def mahony(t, gyr, acc, mag_rows, has_mag, decl_rad, kp=0.5, ki=0.02, q0=None):
    """A plain Mahony filter (the simulated autopilot's own AHRS), NED/FRD, returns (N, 4) q_nb."""
    n = t.size
    out = np.empty((n, 4))
    if q0 is None:
        q0 = (1.0, 0.0, 0.0, 0.0)
    w, x, y, z = q0
    bx = by = bz = 0.0
    mx = my = mz = 0.0
    have_mag = False
    for i in range(n):
        if has_mag[i]:
            mx, my, mz = mag_rows[i]
            have_mag = True
        dt = t[i] - t[i - 1] if i else 0.0
        ax, ay, az = acc[i]
        an = math.sqrt(ax * ax + ay * ay + az * az)
        ex = ey = ez = 0.0
        if an > 0:
            # predicted gravity direction (up in body): -C^T e_D ... specific force points up: f^b ≈ -g C^T e_D
            vx = -2.0 * (x * z - w * y)
            vy = -2.0 * (y * z + w * x)
            vz = -(1.0 - 2.0 * (x * x + y * y))
            ux, uy, uz = ax / an, ay / an, az / an
            ex += uy * vz - uz * vy
            ey += uz * vx - ux * vz
            ez += ux * vy - uy * vx
        if have_mag:
            # heading error about body-frame down, from the horizontal field
            c00 = 1 - 2 * (y * y + z * z)
            c01 = 2 * (x * y - w * z)
            c02 = 2 * (x * z + w * y)
            c10 = 2 * (x * y + w * z)
            c11 = 1 - 2 * (x * x + z * z)
            c12 = 2 * (y * z - w * x)
            hn = c00 * mx + c01 * my + c02 * mz
            he = c10 * mx + c11 * my + c12 * mz
            # the field's bearing in the estimated nav frame is decl + (ψ̂ − ψ): rotate back by that error
            bearing = math.atan2(he, hn) - decl_rad
            err = math.atan2(math.sin(bearing), math.cos(bearing))
            c20 = 2 * (x * z - w * y)
            c21 = 2 * (y * z + w * x)
            c22 = 1 - 2 * (x * x + y * y)
            ex += -err * c20
            ey += -err * c21
            ez += -err * c22
        bx += ki * ex * dt
        by += ki * ey * dt
        bz += ki * ez * dt
        gx = gyr[i][0] + kp * ex + bx
        gy = gyr[i][1] + kp * ey + by
        gz = gyr[i][2] + kp * ez + bz
        hw = 0.5 * dt
        w, x, y, z = (w - hw * (x * gx + y * gy + z * gz), x + hw * (w * gx + y * gz - z * gy),
                      y + hw * (w * gy - x * gz + z * gx), z + hw * (w * gz + x * gy - y * gx))
        nq = math.sqrt(w * w + x * x + y * y + z * z)
        w, x, y, z = w / nq, x / nq, y / nq, z / nq
        out[i] = (w, x, y, z)
    return out


def _mag_rows(sim: SimData):
    return merge_onto_imu(sim.t_imu_s, sim.t_mag_s, sim.mag_gauss)


def _geodetic(p_ned_m) -> tuple:
    """(lat 1e-7 deg, lng 1e-7 deg, alt m) of a NED position around CMAC (flat earth: enough for a simulated log)."""
    lat = int(round(-35.3632621e7 + p_ned_m[0] / 111_320.0 * 1e7))
    lng = int(round(149.1652374e7 + p_ned_m[1] / 90_800.0 * 1e7))
    return lat, lng, float(584.0 - p_ned_m[2])


GNSS_SACC_M_S = 0.3  # the speed accuracy a healthy simulated receiver reports (a u-blox M8 in the open: 0.2-0.5)


def gnss_rows(sim: SimData) -> dict:
    """IMU index -> (lat 1e-7 deg, lng 1e-7 deg, alt m, ground speed m/s, course deg, v_D m/s, speed accuracy m/s)
    of each GNSS report."""
    out = {}
    if sim.t_gnss_s is None:
        return out
    sacc = sim.sacc_gnss_m_s if sim.sacc_gnss_m_s is not None else np.full(sim.t_gnss_s.size, GNSS_SACC_M_S)
    for t, v, sa in zip(sim.t_gnss_s, sim.vel_gnss_n_m_s, sacc):
        i = int(np.searchsorted(sim.t_imu_s, t))
        k = min(i, sim.t_imu_s.size - 1)
        pos = sim.pos_n_m[k] if sim.gnss_pos_offset_m is None else sim.pos_n_m[k] + sim.gnss_pos_offset_m[k]
        out[i] = _geodetic(pos) + (
            float(math.hypot(v[0], v[1])), float(math.degrees(math.atan2(v[1], v[0])) % 360.0), float(v[2]),
            float(sa))
    return out


def autopilot_estimate(sim: SimData) -> np.ndarray:
    rows, has = _mag_rows(sim)
    return mahony(sim.t_imu_s, sim.gyr_rad_s, sim.acc_m_s2, rows, has, sim.declination_rad, q0=tuple(sim.q_true[0]))


def write_dataflash(sim: SimData, path: str | Path, att_rate_hz: float = 10.0) -> None:
    """Write ``sim`` as an ArduPilot dataflash log."""
    q_ap = autopilot_estimate(sim)
    e_ap = np.degrees(quat_to_euler(q_ap))
    e_tr = np.degrees(sim.euler_true_rad)
    t_us = np.round((sim.t_imu_s - sim.t_imu_s[0] + BOOT_OFFSET_S) * 1e6).astype(np.int64)
    mag_idx = set(np.searchsorted(sim.t_imu_s, sim.t_mag_s).tolist())
    mag_iter = iter(sim.mag_gauss)
    att_every = max(int(round((sim.t_imu_s.size - 1) / max(sim.t_imu_s[-1] - sim.t_imu_s[0], 1e-9) / att_rate_hz)),
                    1)
    rate_hz = int(round((sim.t_imu_s.size - 1) / max(sim.t_imu_s[-1] - sim.t_imu_s[0], 1e-9)))
    with DataflashWriter(path) as w:
        for name, (fmt, cols, _, _) in AP_FORMATS.items():
            w.add_format(name, fmt, cols)
        for uid, label in AP_UNITS:
            w.write("UNIT", 0, ord(uid), label)
        for mid, mult in AP_MULTS:
            w.write("MULT", 0, ord(mid), mult)
        for name, (_, _, units, mults) in AP_FORMATS.items():
            if units:
                w.write("FMTU", 0, w.formats[name][0], units, mults)
        w.write("PARM", int(t_us[0]), "COMPASS_DEC", float(sim.declination_rad), 0.0)
        w.write("PARM", int(t_us[0]), "INS_GYRO_RATE", float(rate_hz), 0.0)
        gnss = gnss_rows(sim)
        for i in range(sim.t_imu_s.size):
            tu = int(t_us[i])
            if i in gnss:
                lat, lng, alt, spd, cog_deg, vd, sacc = gnss[i]
                gms = (GPS_WEEK_MS0 + tu // 1000) % WEEK_MS
                w.write("GPS", tu, 0, 3, gms, GPS_WEEK, 12, 80, lat, lng, int(round(alt * 100.0)), spd, cog_deg, vd,
                        0.0, 1)
                w.write("GPA", tu, 0, 120, 150, 250, int(round(min(sacc, 600.0) * 100.0)), 1, gms, 200)
            if i in mag_idx:
                m = np.clip(np.round(next(mag_iter) * 1000.0), -32768, 32767).astype(int)  # gauss -> milligauss
                w.write("MAG", tu, 0, int(m[0]), int(m[1]), int(m[2]), 0, 0, 0, 0, 0, 0, 1, tu // 1000)
            g, a = sim.gyr_rad_s[i], sim.acc_m_s2[i]
            w.write("IMU", tu, 0, *(float(v) for v in g), *(float(v) for v in a), 0, 0, 25.0, 1, 1, rate_hz,
                    rate_hz)
            q = sim.q_true[i]
            lat, lng, alt = _geodetic(sim.pos_n_m[i])
            w.write("SIM", tu, _cdeg(e_tr[i, 0]), _cdeg(e_tr[i, 1]), int(round(e_tr[i, 2] % 360.0 * 100.0)) % 36000,
                    float(alt), lat, lng, *(float(v) for v in q))
            if i % att_every == 0:
                w.write("ATT", tu, 0.0, float(e_ap[i, 0]), 0.0, float(e_ap[i, 1]), 0.0, float(e_ap[i, 2] % 360.0), 3)


def _cdeg(deg: float) -> int:
    """Degrees -> centidegrees in int16 (SIM's Roll/Pitch, 'c')."""
    return int(np.clip(round(deg * 100.0), -32768, 32767))


def write_tlog(sim: SimData, path: str | Path, imu_message: str = "HIGHRES_IMU", att_rate_hz: float = 10.0,
               wall_start_s: float = 1_767_225_600.0) -> None:
    """Write ``sim`` as a MAVLink telemetry log with the chosen IMU message at the IMU rate."""
    q_ap = autopilot_estimate(sim)
    e_ap = quat_to_euler(q_ap)
    t_boot = sim.t_imu_s - sim.t_imu_s[0] + BOOT_OFFSET_S
    mag_rows, has = _mag_rows(sim)
    last_mag = sim.mag_gauss[0]
    att_every = max(int(round((sim.t_imu_s.size - 1) / max(sim.t_imu_s[-1] - sim.t_imu_s[0], 1e-9) / att_rate_hz)),
                    1)
    with TlogWriter(path) as w:
        m = w.mavlink
        wall0 = wall_start_s
        w.write(m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3), wall0)
        w.write(m.MAVLink_param_value_message(b"COMPASS_DEC", float(sim.declination_rad), m.MAV_PARAM_TYPE_REAL32,
                                              1, 0), wall0)
        gnss = gnss_rows(sim)
        for i in range(sim.t_imu_s.size):
            tb = float(t_boot[i])
            wall = wall0 + tb
            if has[i]:
                last_mag = mag_rows[i]
            g, a = sim.gyr_rad_s[i], sim.acc_m_s2[i]
            if imu_message == "HIGHRES_IMU":
                updated = 0x3F | (0x1C0 if has[i] else 0)
                msg = m.MAVLink_highres_imu_message(int(round(tb * 1e6)), *a, *g, *last_mag, 0.0, 0.0, 0.0, 25.0,
                                                    updated, 0)
            else:
                acc_mg = [int(np.clip(round(v / GRAVITY_M_S2 * 1000.0), -32768, 32767)) for v in a]
                gyr_mrad = [int(np.clip(round(v * 1000.0), -32768, 32767)) for v in g]
                mag_mg = [int(np.clip(round(v * 1000.0), -32768, 32767)) for v in last_mag]
                if imu_message == "RAW_IMU":
                    msg = m.MAVLink_raw_imu_message(int(round(tb * 1e6)), *acc_mg, *gyr_mrad, *mag_mg)
                else:
                    cls = {"SCALED_IMU": m.MAVLink_scaled_imu_message, "SCALED_IMU2": m.MAVLink_scaled_imu2_message,
                           "SCALED_IMU3": m.MAVLink_scaled_imu3_message}[imu_message]
                    msg = cls(int(round(tb * 1e3)), *acc_mg, *gyr_mrad, *mag_mg)
            w.write(msg, wall)
            if i in gnss:
                w.write(gps_raw_int(m, tb, gnss[i]), wall)
            if i % att_every == 0:
                w.write(m.MAVLink_attitude_message(int(round(tb * 1e3)), *(float(v) for v in e_ap[i]), *g), wall)
                e = sim.euler_true_rad[i]
                w.write(m.MAVLink_simstate_message(float(e[0]), float(e[1]), float(e[2]), *a, *g, 0, 0), wall)
            if i % int(max(round(1.0 / max(sim.t_imu_s[1] - sim.t_imu_s[0], 1e-6)), 1)) == 0:
                w.write(m.MAVLink_heartbeat_message(m.MAV_TYPE_QUADROTOR, m.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 0, 4, 3),
                        wall)


def gps_raw_int(m, t_boot_s: float, row):
    """GPS_RAW_INT for one GNSS report ``row`` of ``gnss_rows`` (3D fix; vel cm/s, cog cdeg; time_usec from boot)."""
    lat, lng, alt, spd, cog_deg, _, sacc = row
    return m.MAVLink_gps_raw_int_message(int(round(t_boot_s * 1e6)), 3, lat, lng, int(round(alt * 1000.0)), 100, 100,
                                         int(round(spd * 100.0)), int(round(cog_deg * 100.0)) % 36000, 12,
                                         vel_acc=int(round(min(sacc, 4e6) * 1000.0)))
