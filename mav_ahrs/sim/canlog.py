"""The simulator on a CAN bus: DroneCAN RawIMU / MagneticFieldStrength2 frames from the IMU node and, with GNSS
in the simulation, Fix2 frames from a GNSS node (RawIMU and the magnetometer encoded here, byte for byte as the
``dronecan`` package's own encoder does; Fix2 with it) or
plain-profile frames, as python-can messages, optionally with broken transfers mixed in;
written as candump/ASC/BLF logs with the truth beside them (``<stem>.truth.csv``)."""
from __future__ import annotations

import random
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..io.can import MAG2_DTID, RAW_IMU_DTID
from .logs import BOOT_OFFSET_S, gnss_rows
from .sensors import SimData

IMU_NODE = 10
GNSS_NODE = 20
IMU_PRIORITY = 20


@dataclass
class CanFaults:
    """Every N transfers, one broken thing (0 = never)."""

    bad_crc_every: int = 0  # a RawIMU transfer with a flipped payload byte (CRC mismatch)
    missing_frame_every: int = 0  # a RawIMU transfer with a middle frame lost
    toggle_every: int = 0  # a RawIMU transfer with a wrong toggle bit
    stale_every: int = 0  # a retransmission of the previous RawIMU transfer (same transfer id)
    unknown_every: int = 0  # a frame with an id nobody decodes
    other_node_every: int = 0  # a RawIMU transfer from node 42 with nonsense values
    interleave_every: int = 0  # a MagneticFieldStrength2 transfer from node 42 interleaved with the IMU frames


def _message(can, arb_id, data, ts):
    return can.Message(arbitration_id=arb_id, data=bytes(data), is_extended_id=True, timestamp=ts)


# ------------------------------------------------------------------ RawIMU and MagneticFieldStrength2, encoded here
# dronecan's encoder builds a DSDL object and a bit string per transfer (≈ 80 µs per IMU sample); these give its
# bytes, frame for frame (``tests/test_can.py::test_fast_encoder_equals_dronecans``), in a few µs.
_F32_MAX = 3.4028234663852886e38
_F16_MAX = 65504.0


def f16_bits(x) -> np.ndarray:
    """float16 bit patterns of ``x`` as dronecan encodes a saturated float16 (libuavcan's conversion: saturate to
    ±65504, round to float32, then its truncate-and-round-up bit recipe, not IEEE round-to-even), vectorised."""
    v = np.asarray(x, dtype=np.float64)
    v = np.where(v > _F16_MAX, _F16_MAX, np.where(v < -_F16_MAX, -_F16_MAX, v))  # NaN stays NaN
    u = v.astype(np.float32).view(np.uint32).astype(np.uint64)
    sign = u & 0x80000000
    u ^= sign
    special = np.where(u > 0x7F800000, np.uint64(0x7FFF), np.uint64(0x7C00))
    m = (u & np.uint64(0xFFFFF000)).astype(np.uint32).view(np.float32) * np.float32(2.0 ** -112)  # magic 15 << 23
    r = np.minimum(m.view(np.uint32).astype(np.uint64) + np.uint64(0x1000), np.uint64(31 << 23))
    out = np.where(u >= 0x7F800000, special, (r >> np.uint64(13)) & np.uint64(0xFFFF))
    return (out | (sign >> np.uint64(16))).astype(np.uint16)


def _f32(x) -> np.ndarray:
    v = np.asarray(x, dtype=np.float64)
    return np.where(v > _F32_MAX, _F32_MAX, np.where(v < -_F32_MAX, -_F32_MAX, v)).astype("<f4")


_RAW_IMU_ROW = np.dtype([("usec", "<u8"), ("dt", "<f4"), ("gl", "<u2", 3), ("gi", "<f4", 3), ("al", "<u2", 3),
                         ("ai", "<f4", 3)])


def raw_imu_payloads(usec, dt, gyr_latest, gyr_integral, acc_latest, acc_integral) -> list:
    """RawIMU payloads (no covariance: the tail array is empty), one per row of the arrays: the 56-bit timestamp in
    µs, the integration interval (s) and the integrals as float32, the latest values as float16."""
    n = len(usec)
    a = np.zeros(n, _RAW_IMU_ROW)
    a["usec"] = np.clip(np.asarray(usec, dtype=np.int64), 0, (1 << 56) - 1)
    a["dt"] = _f32(dt)
    a["gl"] = f16_bits(gyr_latest)
    a["gi"] = _f32(gyr_integral)
    a["al"] = f16_bits(acc_latest)
    a["ai"] = _f32(acc_integral)
    raw = a.view(np.uint8).reshape(n, _RAW_IMU_ROW.itemsize)
    return [bytes(raw[i, :7]) + bytes(raw[i, 8:]) for i in range(n)]  # the timestamp's 7 bytes, then the rest


def mag2_payloads(mag_gauss, sensor_id: int = 0) -> list:
    """MagneticFieldStrength2 payloads (no covariance): sensor_id, the field as float16 (gauss)."""
    bits = f16_bits(mag_gauss).astype("<u2")
    return [bytes((sensor_id,)) + bits[i].tobytes() for i in range(bits.shape[0])]


def transfer_frames(dtid: int, node_id: int, priority: int, tid: int, payload: bytes, base_crc: int) -> tuple:
    """(CAN id, [frame data]) of one DroneCAN message transfer on classic CAN, as dronecan's ``to_frames``: over 7
    bytes, the transfer CRC (CRC-16-CCITT seeded by the data type's ``base_crc``) first, 7 bytes a frame, each with
    its tail byte (start, end, toggle from 0, transfer id)."""
    import binascii

    mid = (priority << 24) | (dtid << 8) | node_id
    if len(payload) > 7:
        crc = binascii.crc_hqx(payload, base_crc)
        payload = bytes((crc & 0xFF, crc >> 8)) + payload
    out = []
    toggle = 0
    for k in range(0, len(payload), 7):
        tail = (0x80 if k == 0 else 0) | (0x40 if k + 7 >= len(payload) else 0) | toggle | (tid & 0x1F)
        out.append(payload[k:k + 7] + bytes((tail,)))
        toggle ^= 0x20
    return mid, out


def dronecan_messages(sim: SimData, node_id: int = IMU_NODE, faults: CanFaults | None = None, seed: int = 0,
                      integrate: bool = True, dsdl: bool = False):
    """Yield python-can messages in time order: one RawIMU per IMU sample (timestamp = the sample time on the
    sensor's clock, integrals over the sample interval when ``integrate``), one MagneticFieldStrength2 per
    magnetometer sample before the IMU sample it belongs to; one Fix2 (3-D fix, NED velocity, position) from
    node ``GNSS_NODE`` per GNSS report of the simulation, when it arrives (its ``timestamp`` 0: no network time)."""
    import can
    import dronecan

    f = faults or CanFaults()
    rng = random.Random(seed)
    ahrs = dronecan.uavcan.equipment.ahrs
    kind = dronecan.dsdl.CompoundType.KIND_MESSAGE
    crc_imu, crc_mag = (dronecan.DATATYPES[(d, kind)].base_crc for d in (RAW_IMU_DTID, MAG2_DTID))
    mag_idx = dict(zip(np.searchsorted(sim.t_imu_s, sim.t_mag_s).tolist(), range(sim.t_mag_s.size)))
    tid_imu = tid_mag = tid_other = tid_gnss = 0
    gnss = gnss_rows(sim)
    t0 = sim.t_imu_s[0]
    n = sim.t_imu_s.size
    dts = np.diff(sim.t_imu_s, prepend=np.nan)
    dts[0] = sim.t_imu_s[1] - sim.t_imu_s[0]
    usec = [int(round((float(t) - t0 + BOOT_OFFSET_S) * 1e6)) for t in sim.t_imu_s]
    g_all, a_all = sim.gyr_rad_s, sim.acc_m_s2
    dt_all = dts if integrate else np.zeros(n)
    if integrate:
        gi_all, ai_all = g_all * dts[:, None], a_all * dts[:, None]
    else:  # no integrals: zeros (not 0 × a negative rate, which would be −0.0 on the wire)
        gi_all = ai_all = np.zeros((n, 3))
    imu_payloads = raw_imu_payloads(usec, dt_all, g_all, gi_all, a_all, ai_all)
    mag_payloads = mag2_payloads(sim.mag_gauss)

    def dsdl_frames(obj, tid, node):
        fr = dronecan.transport.Transfer(transfer_id=tid, source_node_id=node, payload=obj,
                                         transfer_priority=IMU_PRIORITY).to_frames()
        return fr[0].message_id, [bytes(x.bytes) for x in fr]

    def imu_frames(tid, node, us, dt, gl, gi, al, ai, payload=None):
        """(CAN id, frames) of one RawIMU: ours, or with ``dsdl`` dronecan's encoder (the reference)."""
        if dsdl:
            r = ahrs.RawIMU()
            r.timestamp.usec = us
            r.integration_interval = float(dt)
            r.rate_gyro_latest, r.rate_gyro_integral = [float(v) for v in gl], [float(v) for v in gi]
            r.accelerometer_latest, r.accelerometer_integral = [float(v) for v in al], [float(v) for v in ai]
            return dsdl_frames(r, tid, node)
        if payload is None:
            payload = raw_imu_payloads([us], [dt], [gl], [gi], [al], [ai])[0]
        return transfer_frames(RAW_IMU_DTID, node, IMU_PRIORITY, tid, payload, crc_imu)

    def mag_frames(tid, node, field, payload=None):
        """(CAN id, frames) of one MagneticFieldStrength2 (sensor 0): ours, or dronecan's with ``dsdl``."""
        if dsdl:
            m = ahrs.MagneticFieldStrength2()
            m.sensor_id = 0
            m.magnetic_field_ga = [float(v) for v in field]
            return dsdl_frames(m, tid, node)
        return transfer_frames(MAG2_DTID, node, IMU_PRIORITY, tid,
                               mag2_payloads([field])[0] if payload is None else payload, crc_mag)

    prev_frames = None
    for i in range(n):
        t = sim.t_imu_s[i]
        ts = 1_700_000_000.0 + (t - t0)  # the bus's wall clock
        if i in gnss:
            for fr in _fix2_frames(dronecan, gnss[i], tid_gnss):
                yield _message(can, fr.message_id, fr.bytes, ts)
            tid_gnss = (tid_gnss + 1) % 32
        if i in mag_idx:
            j = mag_idx[i]
            mid_m, frs = mag_frames(tid_mag, node_id, sim.mag_gauss[j], mag_payloads[j])
            for b in frs:
                yield _message(can, mid_m, b, ts)
            tid_mag = (tid_mag + 1) % 32
        mid, frs = imu_frames(tid_imu, node_id, usec[i], dt_all[i], g_all[i], gi_all[i], a_all[i], ai_all[i],
                              imu_payloads[i])
        tid_imu = (tid_imu + 1) % 32
        out = [bytearray(b) for b in frs]
        broken = None
        if f.bad_crc_every and i % f.bad_crc_every == 3:
            broken = [bytearray(b) for b in out]
            broken[2][1] ^= 0x5A
        elif f.missing_frame_every and i % f.missing_frame_every == 5:
            broken = [bytearray(b) for b in out]
            del broken[3]
        elif f.toggle_every and i % f.toggle_every == 7:
            broken = [bytearray(b) for b in out]
            broken[2][-1] ^= 0x20
        if broken is not None:
            # the broken copy goes out first with its own (skipped) transfer id, then the good one
            tid_b = (tid_imu - 1) % 32
            for b in broken:
                b[-1] = (b[-1] & 0xE0) | ((tid_b + 16) % 32)
                yield _message(can, mid, b, ts)
        interleave = None
        if f.interleave_every and i % f.interleave_every == 9:
            interleave = mag_frames(tid_other, 42, (9.0, 9.0, 9.0))
            tid_other = (tid_other + 1) % 32
        for k, b in enumerate(out):
            yield _message(can, mid, b, ts)
            if interleave is not None and k == 1:
                for b2 in interleave[1]:
                    yield _message(can, interleave[0], b2, ts)
        if f.stale_every and prev_frames is not None and i % f.stale_every == 11:
            for b in prev_frames[1]:
                yield _message(can, prev_frames[0], b, ts)  # the previous transfer again: a stale transfer id
        prev_frames = (mid, out)
        if f.unknown_every and i % f.unknown_every == 13:
            yield _message(can, (IMU_PRIORITY << 24) | (1030 << 8) | node_id, bytes(rng.getrandbits(8)
                                                                               for _ in range(8)), ts)
        if f.other_node_every and i % f.other_node_every == 17:
            zero = (0.0, 0.0, 0.0)
            mid_o, frs = imu_frames(tid_other, 42, 1, 0.0, (5.0, 5.0, 5.0), zero, (30.0, 30.0, 30.0), zero)
            for b in frs:
                yield _message(can, mid_o, b, ts)
            tid_other = (tid_other + 1) % 32


def _fix2_frames(dronecan, row, tid):
    """The frames of one uavcan.equipment.gnss.Fix2 for a ``logs.gnss_rows`` row (3-D fix)."""
    import math

    lat, lng, alt, spd, cog_deg, vd, _ = row  # no velocity covariance: the committed CAN logs' frames stay
    f = dronecan.uavcan.equipment.gnss.Fix2()
    f.latitude_deg_1e8 = int(lat) * 10
    f.longitude_deg_1e8 = int(lng) * 10
    f.height_msl_mm = f.height_ellipsoid_mm = int(round(alt * 1000.0))
    c = math.radians(cog_deg)
    f.ned_velocity = [spd * math.cos(c), spd * math.sin(c), vd]
    f.sats_used = 12
    f.status = 3  # STATUS_3D_FIX
    f.pdop = 1.5
    return dronecan.transport.Transfer(transfer_id=tid, source_node_id=GNSS_NODE, payload=f,
                                       transfer_priority=IMU_PRIORITY + 2).to_frames()


def plain_messages(sim: SimData, faults: CanFaults | None = None, seed: int = 0):
    """Frames of ``params/can_plain_example.yaml``: 0x100 time_us (u64 LE), 0x101 gyro (i16 LE, 2e-4 rad/s),
    0x102 accel (i16 BE, 1e-3 m/s²), 0x103 mag (i16 LE, 1e-4 gauss)."""
    import can

    f = faults or CanFaults()
    rng = random.Random(seed)
    mag_idx = dict(zip(np.searchsorted(sim.t_imu_s, sim.t_mag_s).tolist(), range(sim.t_mag_s.size)))
    t0 = sim.t_imu_s[0]

    def q16(v, scale):
        return int(np.clip(round(v / scale), -32768, 32767))

    for i in range(sim.t_imu_s.size):
        t = sim.t_imu_s[i]
        ts = 1_700_000_000.0 + (t - t0)
        std = dict(is_extended_id=False, timestamp=ts)
        yield can.Message(arbitration_id=0x100, data=struct.pack("<Q", int(round((t - t0 + BOOT_OFFSET_S) * 1e6))),
                          **std)
        g, a = sim.gyr_rad_s[i], sim.acc_m_s2[i]
        yield can.Message(arbitration_id=0x101, data=struct.pack("<hhh", *(q16(v, 2e-4) for v in g)), **std)
        if i in mag_idx:
            m = sim.mag_gauss[mag_idx[i]]
            yield can.Message(arbitration_id=0x103, data=struct.pack("<hhh", *(q16(v, 1e-4) for v in m)), **std)
        if f.unknown_every and i % f.unknown_every == 13:
            yield can.Message(arbitration_id=0x2A0, data=bytes(rng.getrandbits(8) for _ in range(8)), **std)
        yield can.Message(arbitration_id=0x102, data=struct.pack(">hhh", *(q16(v, 1e-3) for v in a)), **std)


def write_truth_csv(sim: SimData, path) -> None:
    t = sim.t_imu_s - sim.t_imu_s[0] + BOOT_OFFSET_S
    e = np.degrees(sim.euler_true_rad)
    with open(path, "w") as fh:
        fh.write("time_s,roll_deg,pitch_deg,yaw_deg,qw,qx,qy,qz\n")
        for i in range(t.size):
            q = sim.q_true[i]
            fh.write(f"{t[i]:.6f},{e[i, 0]:.5f},{e[i, 1]:.5f},{e[i, 2]:.5f},{q[0]:.8f},{q[1]:.8f},{q[2]:.8f},"
                     f"{q[3]:.8f}\n")


def write_can_log(sim: SimData, path, fmt: str = "dronecan", faults: CanFaults | None = None, seed: int = 0) -> int:
    """Write a candump .log (or .asc/.blf by suffix) and ``<stem>.truth.csv``; returns the frame count."""
    import can

    path = Path(path)
    msgs = dronecan_messages(sim, faults=faults, seed=seed) if fmt == "dronecan" else plain_messages(sim, faults, seed)
    n = 0
    with can.Logger(str(path)) as logger:
        for m in msgs:
            m.channel = "can0"
            logger.on_message_received(m)
            n += 1
    write_truth_csv(sim, path.with_suffix(".truth.csv"))
    return n
