"""The project's compiled log readers (``io.dataflash``, ``io.tlogfile``) against pymavlink, the reference: equal
values on every committed and shared log; on damaged logs they resync, keep what is undamaged and never hang."""
import struct
import time

import numpy as np
import pytest

from conftest import LOGS, ROOT
from mav_ahrs.errors import LogError
from mav_ahrs.io.mavlog import read_log

COMMITTED = sorted((ROOT / "sitl_logs").glob("*.bin")) + sorted((ROOT / "sitl_logs").glob("*.tlog"))
SHARED_LOGS = [LOGS / n for n in ("copter33_log171.bin", "sitl_copter47_guided.bin", "sitl_plane_vtol.tlog")]


def assert_same_log(a, b):
    for k in ("t_s", "gyr_rad_s", "acc_m_s2", "mag_gauss", "has_mag", "gnss", "has_gnss"):
        assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    for r in ("truth", "autopilot"):
        x, y = getattr(a, r), getattr(b, r)
        assert (x is None) == (y is None), r
        if x is not None:
            assert x.name == y.name and np.array_equal(x.t_s, y.t_s) and np.array_equal(x.euler_rad, y.euler_rad)
            assert (x.segment is None) == (y.segment is None) and (x.segment is None or
                                                                   np.array_equal(x.segment, y.segment))
    assert [(r, repr(e)) for r, e in a.controls] == [(r, repr(e)) for r, e in b.controls]
    assert (a.imu_source, a.mag_source) == (b.imu_source, b.mag_source)


@pytest.mark.parametrize("path", COMMITTED + SHARED_LOGS, ids=lambda p: p.name)
def test_fast_readers_equal_pymavlink(path):
    assert path.exists(), f"{path} missing: the tests need ../shared/data/logs beside the clone (as CI has)"
    variants = [{}]
    if path.suffix == ".bin" and "copter" in path.name:
        variants += [{"imu_instance": (0, 1)}, {"imu_instance": 1, "mag_instance": 1}]
    if path.name == "sitl_plane_vtol.tlog":
        variants.append({"imu_instance": 1})
    for kw in variants:
        a, b = read_log(path, reader="fast", **kw), read_log(path, reader="pymavlink", **kw)
        assert a.n_imu > 0
        assert_same_log(a, b)
        assert a.corrupt_bytes == 0, a.notes


def test_dataflash_every_column_type_and_units(tmp_path):
    """Every FMT column type (incl. the scaled c C e E L, the int16[32] array, float16), FMTU/MULT/UNIT units and
    multipliers, equal to pymavlink's DFReader value for value."""
    from pymavlink import DFReader

    from mav_ahrs.io.dataflash import DataflashLog

    codes = {"Q": "Q", "b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d", "c": "h",
             "C": "H", "e": "i", "E": "I", "L": "i", "M": "b", "n": "4s", "N": "16s", "Z": "64s", "q": "q",
             "g": "e", "a": "64s"}
    layouts = {"UNIT": (129, "QbZ", "TimeUS,Id,Label"), "MULT": (130, "Qbd", "TimeUS,Id,Mult"),
               "FMTU": (131, "QBNN", "TimeUS,FmtType,UnitIds,MultIds"),
               "TYPA": (132, "QbBhHiIfdcCeELMn", "TimeUS,b,B,h,H,i,I,f,d,c,C,e,E,L,M,n"),  # 16 characters at most
               "TYPB": (133, "QNZqga", "TimeUS,N,Z,q,g,a")}
    out = bytearray()

    def rec(type_id, fmt, *vals):
        out.extend(b"\xa3\x95" + bytes([type_id]) + struct.pack("<" + "".join(codes[c] for c in fmt), *vals))

    fmt_fmt = "BB4s16s64s"
    for name, (tid, fmt, cols) in layouts.items():
        size = 3 + struct.calcsize("<" + "".join(codes[c] for c in fmt))
        out.extend(b"\xa3\x95\x80" + struct.pack("<" + fmt_fmt, tid, size, name.encode(), fmt.encode(),
                                                   cols.encode()))
    rec(129, "QbZ", 0, ord("s"), b"s")
    rec(129, "QbZ", 0, ord("d"), b"deg")
    rec(130, "Qbd", 0, ord("F"), 1e-6)
    rec(130, "Qbd", 0, ord("-"), 0.0)
    rec(131, "QBNN", 0, 130, b"s--", b"F--")  # MULT's own units (FMTU names at most 16 columns)
    rng = np.random.default_rng(3)
    for k in range(50):
        rec(132, layouts["TYPA"][1], k * 1000, int(rng.integers(-128, 128)), int(rng.integers(0, 256)),
            int(rng.integers(-2**15, 2**15)), int(rng.integers(0, 2**16)), int(rng.integers(-2**31, 2**31)),
            int(rng.integers(0, 2**32)), float(rng.normal()), float(rng.normal()), int(rng.integers(-2**15, 2**15)),
            int(rng.integers(0, 2**16)), int(rng.integers(-2**31, 2**31)), int(rng.integers(0, 2**32)),
            int(rng.integers(-900000000, 900000000)), int(rng.integers(-128, 128)), b"ab")
        rec(133, layouts["TYPB"][1], k * 1000, b"name%d" % k, b"text %d" % k, int(rng.integers(-2**62, 2**62)),
            float(rng.normal()), struct.pack("<32h", *rng.integers(-2**15, 2**15, 32).tolist()))
    p = tmp_path / "types.bin"
    p.write_bytes(bytes(out))
    df = DataflashLog(p, ["TYPA", "TYPB"])
    for name in ("TYPA", "TYPB"):
        ours = df.columns(name)
        r = DFReader.DFReader_binary(str(p), zero_time_base=False)
        theirs = []
        while True:
            m = r.recv_match(type=name)
            if m is None:
                break
            theirs.append(m)
        assert len(theirs) == 50 == ours["TimeUS"].size
        for col in layouts[name][2].split(","):
            ref = [getattr(m, col) for m in theirs]
            if col == "a":
                assert np.array_equal(ours[col], np.array([list(x) for x in ref])), col
            elif col in ("n", "N", "Z"):
                assert list(ours[col]) == list(ref), col
            else:
                assert np.array_equal(np.asarray(ours[col], float), np.asarray(ref, float)), col
    assert df.formats["TYPB"].type_id == 133
    units, mults = df.units("MULT")
    assert units == {"TimeUS": "s"} and mults == {"TimeUS": 1e-6, "Id": 0.0, "Mult": 0.0}


def _mavlink_tlog(path, version, sign=False):
    """A telemetry log of MAVLink 1 or 2 packets (pymavlink's encoders), zeros in trailing fields (v2 truncates
    them), optionally signed."""
    if version == 1:
        from pymavlink.dialects.v10 import ardupilotmega as mav
    else:
        from pymavlink.dialects.v20 import ardupilotmega as mav
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    if sign:
        m.signing.secret_key = bytes(range(32))
        m.signing.link_id = 1
        m.signing.sign_outgoing = True
        m.signing.timestamp = 1
    with open(path, "wb") as f:
        def put(msg, t):
            f.write(struct.pack(">Q", int(t * 1e6)) + msg.pack(m))
        put(mav.MAVLink_param_value_message(b"COMPASS_DEC", 0.1, 9, 1, 1), 0.0)
        for k in range(200):
            t = 1.0 + 0.01 * k
            put(mav.MAVLink_scaled_imu2_message(int(t * 1000), 10 + k, -5, -1000, 3, 0, k % 7, 200, 0, 0), t)
            if k % 10 == 0:
                put(mav.MAVLink_attitude_message(int(t * 1000), 0.01 * k, -0.02, 1.0, 0.0, 0.0, 0.0), t)
                put(mav.MAVLink_simstate_message(0.01 * k, -0.02, 1.0, 0, 0, 0, 0, 0, 0, 0, 0), t)
                put(mav.MAVLink_gps_raw_int_message(int(t * 1e6), 3, 473977000, 85455000, 500000, 100, 100,
                                                    250, 9000, 10), t)


@pytest.mark.parametrize("version,sign", [(1, False), (2, False), (2, True)], ids=["mavlink1", "mavlink2",
                                                                                   "mavlink2-signed"])
def test_tlog_mavlink1_mavlink2_truncation_signing(tmp_path, version, sign):
    p = tmp_path / f"v{version}.tlog"
    _mavlink_tlog(p, version, sign)
    a, b = read_log(p, imu_instance=1, reader="fast"), read_log(p, imu_instance=1, reader="pymavlink")
    assert a.n_imu == 200 and a.n_mag == 200
    assert_same_log(a, b)
    if version == 2:  # trailing zeros were cut off by the encoder and restored by the reader
        from mav_ahrs.io.tlogfile import TlogFile, message_dtype

        f = TlogFile(p, ["SCALED_IMU2"])
        assert (f._rows[:, 2] < message_dtype("SCALED_IMU2")[1]).any()


def _flip_bits(data: bytes, n: int, rng) -> bytes:
    b = bytearray(data)
    for pos in rng.integers(0, len(b), n):
        b[int(pos)] ^= 1 << int(rng.integers(0, 8))
    return bytes(b)


@pytest.mark.parametrize("path", COMMITTED + SHARED_LOGS, ids=lambda p: p.name)
def test_fuzz_bit_flips_keep_95_percent(tmp_path, path):
    """Seeded and bounded: 8 damaged copies of each log, 1-20 bit flips anywhere; each still reads, in bounded
    time, with at least 95 % of the IMU samples."""
    assert path.exists()
    n0 = read_log(path).n_imu
    data = path.read_bytes()
    rng = np.random.default_rng(20261213)
    for trial in range(8):
        bad = tmp_path / f"{trial}{path.suffix}"
        bad.write_bytes(_flip_bits(data, int(rng.integers(1, 21)), rng))
        t0 = time.perf_counter()
        try:
            log = read_log(bad)
        except LogError as e:  # only a flip that removes every magnetometer / IMU definition may end here
            pytest.fail(f"trial {trial}: {e}")
        assert time.perf_counter() - t0 < 10.0
        assert log.n_imu >= 0.95 * n0, (trial, log.n_imu, n0, log.notes)


def test_damaged_dataflash_resyncs(tmp_path):
    """An unknown type byte (pymavlink drops the rest of the log), a zeroed FMT length byte (pymavlink hangs or
    loses the type), 300 kB of garbage inserted, and a file cut short: the fast reader loses only what was
    damaged and says how many bytes it skipped."""
    src = ROOT / "sitl_logs" / "high_dynamic.bin"
    data = bytearray(src.read_bytes())
    n0 = read_log(src).n_imu
    b = bytearray(data)
    i = b.index(b"\xa3\x95", len(b) // 3)
    b[i + 2] = 0xFE  # a type no FMT defines
    p = tmp_path / "type.bin"
    p.write_bytes(b)
    log = read_log(p)
    assert log.n_imu >= n0 - 1 and log.corrupt_bytes > 0 and any("skipped" in n for n in log.notes)
    b = bytearray(data)
    k = 0
    while True:
        k = b.index(b"\xa3\x95\x80", k)
        if b[k + 5:k + 8] == b"IMU":
            break
        k += 1
    b[k + 4] = 0
    p.write_bytes(b)
    t0 = time.perf_counter()
    assert read_log(p).n_imu == n0 and time.perf_counter() - t0 < 10
    rng = np.random.default_rng(1)
    b = data[: len(data) // 2] + bytearray(rng.integers(0, 256, 300_000, dtype=np.uint8).tobytes()) + \
        data[len(data) // 2:]
    p.write_bytes(b)
    log = read_log(p)
    assert log.n_imu >= n0 - 2 and log.corrupt_bytes >= 299_000
    p.write_bytes(data[: len(data) * 2 // 3 + 5])
    log = read_log(p)
    assert 0.6 * n0 < log.n_imu < 0.7 * n0 and log.corrupt_bytes == 0  # a log cut short is not damage


def test_damaged_tlog_resyncs(tmp_path):
    src = ROOT / "sitl_logs" / "high_dynamic.tlog"
    data = src.read_bytes()
    n0 = read_log(src).n_imu
    rng = np.random.default_rng(2)
    p = tmp_path / "garbage.tlog"
    p.write_bytes(data[: len(data) // 2] + rng.integers(0, 256, 1_200_000, dtype=np.uint8).tobytes()
                  + data[len(data) // 2:])
    t0 = time.perf_counter()
    log = read_log(p)
    assert time.perf_counter() - t0 < 10  # pymavlink takes 20-30 s
    assert log.n_imu >= n0 - 2 and log.corrupt_bytes > 1_190_000 and log.resyncs >= 1


DATAFLASH = [p for p in COMMITTED if p.suffix == ".bin"] + [p for p in SHARED_LOGS if p.suffix == ".bin"]


@pytest.mark.parametrize("path", DATAFLASH, ids=lambda p: p.name)
def test_fuzz_damage_does_not_derail_the_estimate(tmp_path, path):
    """A dataflash log has no checksums: a flipped bit is a wrong value.  Lone damaged timestamps and reference
    angles are dropped (``samples.time_spikes`` / ``angle_spikes``), a GNSS pair implying more than 6 g is not
    used: on 8 seeded damaged copies (1-20 flips) each axis' RMS stays within 0.5° of the undamaged log's."""
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay_log

    assert path.exists()
    p = load_params("default")
    clean = replay_log(read_log(path), p).primary.rms_deg
    data = path.read_bytes()
    rng = np.random.default_rng(20261213)
    for trial in range(8):
        bad = tmp_path / f"{trial}.bin"
        bad.write_bytes(_flip_bits(data, int(rng.integers(1, 21)), rng))
        r = replay_log(read_log(bad), p)
        assert np.all(r.primary.rms_deg <= clean + 0.5), (trial, r.primary.rms_deg, clean, r.notes)


def test_a_wild_gnss_velocity_is_not_used():
    """One GNSS velocity of 17 km/s (a flipped exponent bit in copter33's GPS record): the pair implies more than
    6 g and is skipped; the estimate is that of the undamaged log."""
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay_log

    log = read_log(LOGS / "copter33_log171.bin")
    p = load_params("default")
    clean = replay_log(log, p)
    rows = np.flatnonzero(log.has_gnss)
    log.gnss[rows[len(rows) // 2], 1:3] = (-12216.9, 17045.6)
    r = replay_log(log, p)
    assert r.batch.stats["skipped_gnss"] >= clean.batch.stats["skipped_gnss"] + 1
    assert np.allclose(r.primary.rms_deg, clean.primary.rms_deg, atol=0.05)


def test_an_int16_gyro_at_its_limit_is_saturated_in_replay_and_live(tmp_path):
    """SCALED_IMU2's rates are int16 mrad/s: 32 767 mrad/s (1877 °/s) is the most it can say, below a 2000 °/s gyro's
    range, so the autopilot clips a faster rate there.  A sample at that limit is saturated (skipped, counted, P
    grows by what it hid): by both tlog readers and by the live session fed the same messages by pymavlink."""
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mav

    from mav_ahrs.io.mavmsg import INT16_GYRO_LIMIT_RAD_S
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay_log
    from mav_ahrs.session import Session

    p = tmp_path / "clip.tlog"
    m = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    rates = [0] * 300 + [20000] * 5 + [32767, 32767, -32768] + [20000] * 5 + [0] * 100  # mrad/s about x
    with open(p, "wb") as f:
        for k, wx in enumerate(rates):
            t = 1.0 + 0.01 * k
            msg = mav.MAVLink_scaled_imu2_message(int(t * 1000), 0, 0, -1000, wx, 0, 0, 200, 0, 400)
            f.write(struct.pack(">Q", int(t * 1e6)) + msg.pack(m))
    params = load_params("default")
    for reader in ("fast", "pymavlink"):
        log = read_log(p, imu_instance=1, reader=reader)
        assert log.gyr_limit_rad_s == INT16_GYRO_LIMIT_RAD_S
        r = replay_log(log, params)
        assert r.batch.stats["skipped_saturated"] == 3, reader
    ses = Session(params, expect=())
    conn = mavutil.mavlink_connection(str(p), dialect="ardupilotmega")
    while (msg := conn.recv_match()) is not None:
        if msg.get_type() == "SCALED_IMU2":
            ses.push_mavlink(msg)
    ses.finish()
    assert ses.est.stats["skipped_saturated"] == 3
