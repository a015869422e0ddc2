"""CAN IMU input: DroneCAN (RawIMU 1003, MagneticFieldStrength2 1002 / MagneticFieldStrength 1001, and a GNSS
receiver's Fix2 1063) and plain fixed frames described in YAML; live from any python-can interface, or from
candump/ASC/BLF logs.

A GNSS node's Fix2 (any node: the receiver is not the IMU node) with a 3-D fix gives the NED velocity for the
``gnss_accel`` rows, stamped on arrival with the latest IMU time (a Fix2 ``timestamp`` is network time, which an
IMU node's RawIMU clock need not share), and its first position the WMM declination (``vehicle``).

DroneCAN frames are reassembled as the ``dronecan`` package's TransferManager does; RawIMU and the magnetometer,
which come at the sensor's rate, are checked (tail flags, toggle bit, transfer id, the transfer CRC seeded by the
data type signature) and decoded with ``struct`` (``_fast_payload``: 619 → 128 µs of CPU per 1 kHz IMU sample on
python-can's virtual bus, the same values and drops as dronecan's DSDL, which stays the reference and decodes Fix2);
python-can does the I/O.  Everything that cannot be trusted is dropped and counted by reason (``CanStats``), never
passed on.
"""
from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import LogError, MavAhrsError
from ..samples import (GnssSample, GpsFix, ImuSample, Reference, SensorLog,
                        events_on_kept_rows, first_copies, repeat_note)
from .mavmsg import valid_fix

RAW_IMU_DTID = 1003
MAG2_DTID = 1002
MAG_DTID = 1001
FIX2_DTID = 1063
FIX2_STATUS_3D = 3
def fix2_speed_accuracy(p) -> float:
    """A Fix2's speed accuracy, m/s: √ of the mean of its velocity covariance's diagonal (1, 3 or 9 values: a
    scalar, the diagonal, or the full matrix), NaN when it is empty or not finite."""
    try:
        c = [float(x) for x in p.velocity_covariance]
    except (AttributeError, TypeError):
        return math.nan
    d = c if len(c) in (1, 3) else (c[0], c[4], c[8]) if len(c) == 9 else ()
    if not d or not all(math.isfinite(x) and x >= 0 for x in d):
        return math.nan
    return math.sqrt(sum(d) / len(d))


MAX_GNSS_SPEED_M_S = 200.0  # a Fix2 velocity above this is not physics (a damaged or hostile value): dropped
TRANSFER_TIMEOUT_S = 1.0  # partial transfers older than this are dropped (missing frames)


@dataclass
class CanStats:
    frames: int = 0
    transfers: int = 0
    imu: int = 0
    mag: int = 0
    gnss: int = 0
    dropped: dict = field(default_factory=dict)  # reason -> count
    error_frames: int = 0
    bus_errors: int = 0
    reopened: int = 0

    def count_frame(self, msg) -> bool:
        """Count a received frame; False for an error frame (counted as such, nothing to decode)."""
        self.frames += 1
        if getattr(msg, "is_error_frame", False):
            self.error_frames += 1
            return False
        return True

    def drop(self, reason: str, n: int = 1) -> None:
        self.dropped[reason] = self.dropped.get(reason, 0) + n

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())

    def describe(self) -> str:
        d = ", ".join(f"{v} {k}" for k, v in sorted(self.dropped.items())) or "none"
        return (f"{self.frames} CAN frames, {self.transfers} transfers, {self.imu} IMU, {self.mag} magnetometer "
                f"and {self.gnss} GNSS samples; dropped: {d}; {self.error_frames} error frames, "
                f"{self.bus_errors} bus errors, "
                f"{self.reopened} reopens")


class _Decoder:
    """What both decoders offer: ``events(msg)`` (what a frame completes: [] or [ImuSample]; DroneCAN also a GNSS
    fix's [GnssSample], and at the first fix [GpsFix, GnssSample]) and ``feed(msg)`` (its IMU sample or None);
    a decoder implements ``_transfer(msg)`` -> an event, a list of them, or None."""

    def feed(self, msg) -> ImuSample | None:
        return next((e for e in self.events(msg) if isinstance(e, ImuSample)), None)

    def events(self, msg) -> list:
        s = self._transfer(msg)
        return [] if s is None else s if isinstance(s, list) else [s]


class _BadTransfer(Exception):
    def __init__(self, reason: str):
        self.reason = reason


_RAW_IMU = struct.Struct("<f3e3f3e3f")  # after the 7-byte timestamp: 47 bytes, the covariance (tail) not read
_MAG2 = struct.Struct("<x3e")  # sensor_id, then the field; the covariance not read
_MAG = struct.Struct("<3e")


def _fast_payload(dtid: int, frames, base_crc: int):
    """(transfer id, values) of a complete RawIMU / MagneticFieldStrength(2) transfer (``frames``: each frame's
    bytes), checked as dronecan's ``Transfer.from_frames`` checks it (the tail bytes' transfer id, start/end and toggle bits; a multi-frame
    transfer's CRC-16-CCITT seeded by the data type's signature: ``binascii.crc_hqx`` is that CRC) and decoded with
    ``struct``: every field these messages carry is byte-aligned, so DSDL's bit packing is plain little-endian here
    (float16 as IEEE half).  The same values to the last bit as dronecan's bit-string DSDL, and the same drop
    reasons (``tests/test_can.py::test_fast_decoder_equals_dronecans``).  Raises _BadTransfer."""
    import binascii

    last = len(frames) - 1
    tid = frames[0][-1] & 0x1F
    toggle = 0
    for i, f in enumerate(frames):
        tail = f[-1]
        if tail & 0x1F != tid:
            raise _BadTransfer("bad transfer id")
        if bool(tail & 0x80) != (i == 0) or bool(tail & 0x40) != (i == last):
            raise _BadTransfer("malformed transfer")
        if tail & 0x20 != toggle:
            raise _BadTransfer("toggle error")
        toggle ^= 0x20
    payload = b"".join([f[:-1] for f in frames])
    if last:
        if len(payload) < 2:
            raise _BadTransfer("malformed transfer")
        if binascii.crc_hqx(payload[2:], base_crc) != payload[0] | payload[1] << 8:
            raise _BadTransfer("bad CRC")
        payload = payload[2:]
    try:
        if dtid == RAW_IMU_DTID:
            return tid, (int.from_bytes(payload[:7], "little"), *_RAW_IMU.unpack_from(payload, 7))
        return tid, (_MAG2 if dtid == MAG2_DTID else _MAG).unpack_from(payload)
    except struct.error:
        raise _BadTransfer("malformed transfer") from None


def _dsdl_values(dtid: int, p) -> tuple:
    """``_fast_payload``'s values from dronecan's decoded RawIMU / MagneticFieldStrength(2)."""
    if dtid == RAW_IMU_DTID:
        return (int(p.timestamp.usec), float(p.integration_interval), *(float(v) for v in p.rate_gyro_latest),
                *(float(v) for v in p.rate_gyro_integral), *(float(v) for v in p.accelerometer_latest),
                *(float(v) for v in p.accelerometer_integral))
    return tuple(float(v) for v in p.magnetic_field_ga)


class DroneCanDecoder(_Decoder):
    """Feed python-can messages, get ``ImuSample``s (magnetometer samples attached to the next IMU sample).

    ``node_id`` picks the source node (0 = the first node that sends RawIMU); other nodes' IMU/mag traffic is
    dropped as ``other node``.
    """

    def __init__(self, node_id: int = 0, fast: bool = True):
        import dronecan

        self.dronecan = dronecan
        self.fast = fast  # RawIMU and the magnetometer through ``_fast_payload`` (False: dronecan's DSDL, the reference)
        self.active: dict = {}  # transfer key -> (its first frame's time, the frames' bytes so far): dronecan's
        # TransferManager, on bytes; only transfers still waiting for their end stay here
        self.node_id = node_id
        self.stats = CanStats()
        self.pending_mag: dict = {}  # node -> the latest magnetometer sample not yet attached to an IMU sample
        self.last_tid: dict = {}  # (node, dtid) -> (tid, time)
        self.fix_sent = False  # the first 3-D fix's position was passed on (for the WMM declination)
        kind = dronecan.dsdl.CompoundType.KIND_MESSAGE
        self.base_crc = {d: dronecan.DATATYPES[(d, kind)].base_crc for d in (RAW_IMU_DTID, MAG2_DTID, MAG_DTID)}

    def _cleanup(self, now: float) -> None:
        old = [k for k, (t0, _) in self.active.items() if now - t0 > TRANSFER_TIMEOUT_S]
        for k in old:
            del self.active[k]
            self.stats.drop("incomplete transfer")

    def _transfer(self, msg):
        st = self.stats
        if not st.count_frame(msg):
            return None
        if not msg.is_extended_id or not msg.data:
            st.drop("unknown id")
            return None
        ts = float(msg.timestamp or 0.0)
        can_id = msg.arbitration_id
        service = bool(can_id & 0x80)
        src = can_id & 0x7F
        dtid = (can_id >> 8) & 0xFFFF
        if service or src == 0 or dtid not in (RAW_IMU_DTID, MAG2_DTID, MAG_DTID, FIX2_DTID):
            st.drop("unknown id")
            return None
        if self.node_id and src != self.node_id and dtid != FIX2_DTID:
            st.drop("other node")
            return None
        data = bytes(msg.data)
        tail = data[-1]
        key = (can_id, tail & 0x1F)  # dronecan's transfer key: the CAN id and the transfer id
        active = self.active
        if tail & 0x80:  # start of transfer
            if key in active:
                st.drop("incomplete transfer")  # restarted before its end: the earlier frames are lost
            active[key] = (ts, [data])
        elif key not in active:
            st.drop("orphan frame")  # a frame whose start we never saw (missing first frame, stale)
            return None
        else:
            active[key][1].append(data)
        frames = active.pop(key)[1] if tail & 0x40 else None  # end of transfer: complete
        if active:
            self._cleanup(ts)
        if frames is None:
            return None
        if dtid == FIX2_DTID or not self.fast:  # a GNSS fix (a few per second): dronecan's own DSDL
            tr = self.dronecan.transport.Transfer()
            try:
                tr.from_frames([self.dronecan.transport.Frame(can_id, d, ts_monotonic=ts, ts_real=ts) for d in frames])
            except Exception as e:  # TransferError (toggle, CRC, tail flags), DSDL unpack errors
                text = str(e).lower()
                st.drop("bad CRC" if "crc" in text else "toggle error" if "toggle" in text
                        else "bad transfer id" if "transfer id" in text else "malformed transfer")
                return None
            tid, p = tr.transfer_id, (tr.payload if dtid == FIX2_DTID else _dsdl_values(dtid, tr.payload))
        else:  # the IMU's and the compass's, at the sensor's rate: ``_fast_payload``
            try:
                tid, p = _fast_payload(dtid, frames, self.base_crc[dtid])
            except _BadTransfer as e:
                st.drop(e.reason)
                return None
        # transfer id must advance (duplicates / stale retransmissions dropped)
        k = (src, dtid)
        last = self.last_tid.get(k)
        if last is not None and ts - last[1] < TRANSFER_TIMEOUT_S:
            d = (tid - last[0]) % 32
            if d == 0 or d > 16:
                st.drop("stale transfer id")
                return None
        self.last_tid[k] = (tid, ts)
        st.transfers += 1
        if dtid == FIX2_DTID:
            return self._fix2(p)
        if dtid in (MAG2_DTID, MAG_DTID):
            self.pending_mag[src] = p
            st.mag += 1
            return None
        # RawIMU: (timestamp µs, integration_interval, rate_gyro_latest ×3, rate_gyro_integral ×3,
        # accelerometer_latest ×3, accelerometer_integral ×3)
        if not self.node_id:
            self.node_id = src  # the first IMU node seen
        dt = p[1]
        if dt > 0 and math.isfinite(dt):
            gyr = (p[5] / dt, p[6] / dt, p[7] / dt)
            acc = (p[11] / dt, p[12] / dt, p[13] / dt)
        else:
            gyr = p[2:5]
            acc = p[8:11]
        st.imu += 1
        mag = self.pending_mag.pop(src, None)
        return ImuSample(p[0] * 1e-6, gyr, acc, mag)


    def _fix2(self, p):
        """Fix2 → [GnssSample] with a 3-D fix and a sane velocity (else dropped and counted); the first adds a
        GpsFix."""
        st = self.stats
        if int(p.status) != FIX2_STATUS_3D:
            st.drop("GNSS without a 3-D fix")
            return None
        v = tuple(float(x) for x in p.ned_velocity)
        if not all(math.isfinite(x) for x in v) or math.hypot(v[0], v[1]) > MAX_GNSS_SPEED_M_S:
            st.drop("bad GNSS velocity")
            return None
        st.gnss += 1
        out = [GnssSample(v, None, fix2_speed_accuracy(p))]
        if not self.fix_sent:
            lat, lon = int(p.latitude_deg_1e8) * 1e-8, int(p.longitude_deg_1e8) * 1e-8
            alt = int(p.height_msl_mm) * 1e-3
            if valid_fix(lat, lon, alt):
                self.fix_sent = True
                out.insert(0, GpsFix(lat, lon, alt))
        return out


# ------------------------------------------------------------------------------------------------------ plain


_TYPES = {"int8": "b", "uint8": "B", "int16": "h", "uint16": "H", "int32": "i", "uint32": "I", "int64": "q",
          "uint64": "Q", "float16": "e", "float32": "f", "float64": "d"}


@dataclass
class PlainField:
    name: str
    frame_id: int
    offset: int
    fmt: str  # struct format with endianness
    scale: float
    bias: float

    def read(self, data: bytes) -> float:
        return struct.unpack_from(self.fmt, data, self.offset)[0] * self.scale + self.bias


@dataclass
class PlainProfile:
    """A fixed-frame CAN IMU (see ``params/can_plain_example.yaml``)."""

    path: str
    fields: dict  # name -> PlainField
    frames: dict  # frame id -> (extended, [field names])
    gyro: list
    accel: list
    mag: list
    sample_frame: int  # the frame whose arrival completes one IMU sample
    time_source: str  # field | receive
    time_field: str | None


def load_plain_profile(path) -> PlainProfile:
    """A plain-frame profile: a YAML path, or a shipped profile by name (``can_plain_example`` or
    ``plain_example``, from params/)."""
    from ..params import PARAMS_DIR
    from ..yamlfile import read_yaml

    p = Path(path)
    if not p.suffix and "/" not in str(path) and not p.is_file():
        for cand in (PARAMS_DIR / f"{path}.yaml", PARAMS_DIR / f"can_{path}.yaml"):
            if cand.is_file():
                p = cand
                break
    data = read_yaml(p, "CAN profile", "give 'dronecan', a shipped profile (plain_example) or a YAML file")

    def need(d, key, where):
        if not isinstance(d, dict) or key not in d:
            raise MavAhrsError(f"CAN profile {p}: {where} needs '{key}'")
        return d[key]

    fields, frames = {}, {}
    for i, fr in enumerate(need(data, "frames", "the top level") or []):
        fid = need(fr, "id", f"frames[{i}]")
        if not isinstance(fid, int):
            raise MavAhrsError(f"CAN profile {p}: frames[{i}].id must be an integer (e.g. 0x101)")
        ext = bool(fr.get("extended", fid > 0x7FF))
        names = []
        for j, f in enumerate(need(fr, "fields", f"frames[{i}]")):
            where = f"frames[{i}].fields[{j}]"
            name = need(f, "name", where)
            typ = f.get("type", "int16")
            if typ not in _TYPES:
                raise MavAhrsError(f"CAN profile {p}: {where}.type must be one of {', '.join(_TYPES)}, got {typ!r}")
            endian = f.get("endian", "little")
            if endian not in ("little", "big"):
                raise MavAhrsError(f"CAN profile {p}: {where}.endian must be little or big, got {endian!r}")
            fmt = ("<" if endian == "little" else ">") + _TYPES[typ]
            off = int(need(f, "offset", where))
            if off < 0 or off + struct.calcsize(fmt) > 64:
                raise MavAhrsError(f"CAN profile {p}: {where} does not fit in a frame")
            fields[name] = PlainField(name, fid, off, fmt, float(f.get("scale", 1.0)), float(f.get("bias", 0.0)))
            names.append(name)
        frames[fid] = (ext, names)
    groups = {}
    for g in ("gyro", "accel", "mag"):
        names = data.get(g)
        if g != "mag" or names is not None:
            if not isinstance(names, list) or len(names) != 3 or any(n not in fields for n in names):
                raise MavAhrsError(f"CAN profile {p}: '{g}' must list 3 field names defined in frames")
        groups[g] = names or []
    t = data.get("time", {"source": "receive"})
    src = t.get("source", "receive")
    if src not in ("field", "receive"):
        raise MavAhrsError(f"CAN profile {p}: time.source must be field or receive, got {src!r}")
    tf = t.get("field")
    if src == "field" and tf not in fields:
        raise MavAhrsError(f"CAN profile {p}: time.field must name a field defined in frames")
    if tf is not None and "scale" in t:
        fields[tf].scale = float(t["scale"])
    sample_frame = data.get("sample_frame", fields[groups["gyro"][0]].frame_id)
    if sample_frame not in frames:
        raise MavAhrsError(f"CAN profile {p}: sample_frame {sample_frame} is not one of the frames")
    return PlainProfile(str(p), fields, frames, groups["gyro"], groups["accel"], groups["mag"], sample_frame, src, tf)


class PlainDecoder(_Decoder):
    def __init__(self, profile: PlainProfile):
        self.p = profile
        self.stats = CanStats()
        self.values: dict = {}
        self.mag_fresh = False

    def _transfer(self, msg):
        st = self.stats
        if not st.count_frame(msg):
            return None
        fr = self.p.frames.get(msg.arbitration_id)
        if fr is None or fr[0] != bool(msg.is_extended_id):
            st.drop("unknown id")
            return None
        data = bytes(msg.data)
        try:
            for name in fr[1]:
                self.values[name] = self.p.fields[name].read(data)
        except struct.error:
            st.drop("short frame")
            return None
        st.transfers += 1
        if self.p.mag and self.p.fields[self.p.mag[0]].frame_id == msg.arbitration_id:
            self.mag_fresh = True
            st.mag += 1
        if msg.arbitration_id != self.p.sample_frame:
            return None
        try:
            gyr = tuple(self.values[n] for n in self.p.gyro)
            acc = tuple(self.values[n] for n in self.p.accel)
        except KeyError:
            st.drop("incomplete sample")
            return None
        t = self.values.get(self.p.time_field) if self.p.time_source == "field" else float(msg.timestamp)
        if t is None:
            st.drop("incomplete sample")
            return None
        mag = None
        if self.mag_fresh and all(n in self.values for n in self.p.mag):
            mag = tuple(self.values[n] for n in self.p.mag)
            self.mag_fresh = False
        st.imu += 1
        return ImuSample(float(t), gyr, acc, mag)


def make_decoder(profile: str, node_id: int = 0):
    if profile in (None, "", "dronecan"):
        return DroneCanDecoder(node_id)
    return PlainDecoder(load_plain_profile(profile))


# ------------------------------------------------------------------------------------------------------ buses


def parse_bus_spec(spec: str):
    """'socketcan:can0', 'slcan:/dev/ttyACM0@1000000', 'pcan:PCAN_USBBUS1', 'virtual:name' -> (interface,
    channel, kwargs)."""
    if ":" not in spec:
        raise MavAhrsError(f"--can {spec}: expected INTERFACE:CHANNEL, e.g. socketcan:can0 or virtual:test")
    iface, chan = spec.split(":", 1)
    kw = {}
    if "@" in chan:
        chan, br = chan.rsplit("@", 1)
        try:
            kw["bitrate"] = int(br)
        except ValueError:
            raise MavAhrsError(f"--can {spec}: bitrate after '@' must be an integer") from None
    return iface, chan, kw


def open_bus(spec: str):
    import can

    iface, chan, kw = parse_bus_spec(spec)
    try:
        return can.Bus(interface=iface, channel=chan, **kw)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as e:
        raise MavAhrsError(f"cannot open CAN bus {spec}: {e}: check the interface name, channel and "
                           f"permissions (python-can interface '{iface}')") from None
    except Exception as e:
        raise MavAhrsError(f"cannot open CAN bus {spec}: {type(e).__name__}: {e}") from None


# ------------------------------------------------------------------------------------------------------ logs


CAN_LOG_SUFFIXES = (".log", ".asc", ".blf")
MAX_BAD_LINES = 100_000  # past this many unreadable lines the rest of a text log is not tried
_ASC_STATE = ("base", "_converted_base", "timestamps_format", "start_time", "date", "internal_events_logged",
              "relative_timestamp")


def log_messages(path: Path, bad: dict, kind: str | None = None):
    """The frames of a CAN log, through python-can's readers.  Their generators end at the first line they cannot
    parse, which would silently drop the rest of the log; for the text formats (candump .log, Vector .asc) a line
    that does not parse is counted in ``bad["lines"]`` and reading resumes on the next line with a new reader (the
    ASC header's state carried over).  Undecodable bytes read as U+FFFD, so they fail as one line too."""
    import can

    suffix = f".{kind}" if kind else path.suffix.lower()
    if suffix == ".blf":
        yield from can.BLFReader(str(path))
        return
    if suffix not in (".log", ".asc"):
        yield from can.LogReader(str(path))
        return
    from can.io.asc import ASCReader
    from can.io.canutils import CanutilsLogReader

    cls = CanutilsLogReader if suffix == ".log" else ASCReader
    with open(path, encoding="utf-8", errors="replace") as f:
        prev = None
        while True:
            reader = cls(f)
            if prev is not None and suffix == ".asc":
                for k in _ASC_STATE:
                    if hasattr(prev, k):
                        setattr(reader, k, getattr(prev, k))
                reader._extract_header = lambda: None  # the header was read by the first reader
            try:
                yield from reader
                return
            except (ValueError, IndexError, TypeError, struct.error):  # one garbled line (int('?1', 16), split...)
                bad["lines"] += 1
                if bad["lines"] > MAX_BAD_LINES:
                    return
                prev = reader


def read_can_log(path, profile: str = "dronecan", node_id: int = 0, truth_csv=None, kind: str | None = None):
    """Decode a candump (.log), Vector ASC or BLF file into a ``SensorLog`` (time_s = the sensor timestamp)."""

    path = Path(path)
    if not path.exists():
        raise LogError(f"CAN log {path} not found: check the path")
    if path.stat().st_size == 0:
        raise LogError(f"CAN log {path} is empty (0 bytes): nothing to replay")
    dec = make_decoder(profile, node_id)
    imu, mag_rows, mag = [], [], []
    gnss_rows, gnss, controls = [], [], []  # gnss: (IMU time, v_N, v_E, v_D, speed accuracy)
    bad = {"lines": 0}
    try:
        for msg in log_messages(path, bad, kind):
            for s in dec.events(msg):
                if isinstance(s, GnssSample):
                    if imu:  # stamped with the latest IMU time (module doc), before the next IMU row
                        gnss_rows.append(len(imu))
                        gnss.append((imu[-1][0],) + tuple(s.vel_ned_m_s) + (s.speed_acc_m_s,))
                    continue
                if isinstance(s, GpsFix):
                    controls.append((len(imu), s))
                    continue
                if s.mag_gauss is not None:
                    mag_rows.append(len(imu))  # the sample the decoder attached it to
                    mag.append(s.mag_gauss)
                imu.append((s.t_s,) + tuple(s.gyr_rad_s) + tuple(s.acc_m_s2))
    except LogError:
        raise
    except Exception as e:
        raise LogError(f"CAN log {path} cannot be parsed ({type(e).__name__}: {e}): is it a candump .log, "
                       f".asc or .blf file?") from None
    if bad["lines"]:
        dec.stats.drop("unreadable log line", bad["lines"])
    imu_a = np.array(imu, dtype=float).reshape(-1, 7)
    if imu_a.shape[0] == 0:
        raise LogError(f"CAN log {path} has no IMU samples for profile {profile} ({dec.stats.describe()})")
    t = imu_a[:, 0]
    rows = np.full((t.size, 3), np.nan)
    has = np.zeros(t.size, dtype=bool)
    if mag_rows:
        rows[mag_rows] = np.array(mag, dtype=float).reshape(-1, 3)
        has[mag_rows] = True
    if not has.any():
        raise LogError(f"CAN log {path} has no magnetometer samples for profile {profile}: the heading cannot be "
                       f"observed")
    g_arr, has_g = None, None
    if gnss_rows:
        keep = np.array(gnss_rows) < t.size
        g_arr = np.full((t.size, 5), np.nan)
        has_g = np.zeros(t.size, dtype=bool)
        rows_g = np.array(gnss_rows)[keep]
        g_arr[rows_g] = np.array(gnss, dtype=float).reshape(-1, 5)[keep]  # the last one of a row wins
        has_g[rows_g] = True
    controls = [(min(r, t.size - 1), ev) for r, ev in controls]
    keep = first_copies(np.column_stack([imu_a, rows]))  # a chunk of the log written twice: not a reboot
    notes = []
    if not keep.all():
        notes.append(repeat_note(int(keep.size - keep.sum())))
        controls = [(min(r, int(keep.sum()) - 1), ev) for r, ev in events_on_kept_rows(keep, controls)]
        imu_a, rows, has = imu_a[keep], rows[keep], has[keep]
        if g_arr is not None:
            g_arr, has_g = g_arr[keep], has_g[keep]
        t = imu_a[:, 0]
    truth = None
    tc = Path(truth_csv) if truth_csv else path.with_suffix(".truth.csv")
    if tc.exists():
        a = np.genfromtxt(tc, delimiter=",", names=True)
        truth = Reference(f"truth CSV {tc.name}", np.asarray(a["time_s"], float),
                          np.radians(np.column_stack([a["roll_deg"], a["pitch_deg"], a["yaw_deg"]])))
    log = SensorLog(path=str(path), kind="can", imu_source=f"{profile} IMU" + (
        f" node {dec.node_id}" if isinstance(dec, DroneCanDecoder) else ""), mag_source=f"{profile} magnetometer",
        t_s=t, gyr_rad_s=imu_a[:, 1:4], acc_m_s2=imu_a[:, 4:7], mag_gauss=rows, has_mag=has, gnss=g_arr,
        has_gnss=has_g, controls=controls, truth=truth, autopilot_params=False, notes=notes)
    if dec.stats.dropped_total or dec.stats.error_frames:
        log.notes.append(f"CAN: {dec.stats.describe()}")
    return log
