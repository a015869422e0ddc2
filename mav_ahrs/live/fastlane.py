"""The live service's fast lane for the IMU stream: over UDP many datagrams per system call, on any link the plain
IMU packets decoded in compiled code, their samples into the estimator as one block (issue 23).

At 1 kHz the service spent ~45 µs of Python per IMU datagram beyond the bare receive (decoding, the source's and
the session's rules, two compiled calls per sample).  Here, once per wake-up:

* ``MmsgReceiver.recv``: ``recvmmsg(2)`` (Linux, 64-bit) takes up to ``SLOTS`` datagrams with their senders and the
  kernel's arrival stamps (``SO_TIMESTAMPNS``) in one call, into preallocated slots (64 KiB each: no datagram is
  ever truncated; only the pages written are touched).
* ``arrivals``: every datagram's arrival on the monotonic clock, by the rules of ``wire.WireReader._chunks`` (a
  stamp is never later than the read nor earlier than the datagram before it).
* ``ingest``: from datagram ``lo`` on, as long as each one is exactly one MAVLink 2 packet, unsigned, with a good
  CRC, of the IMU message in use, from the autopilot's system, from its locked address, and not after a silence
  the service reports: its sample (sensor time, rates, specific force, field, whether the field is new) goes into
  the block.  It stops at the first datagram that is anything else; that one goes through the full per-datagram
  path (``WireReader.datagram`` and ``MavlinkSource.handle``), and the lane goes on after it.  So every rule of the
  slow path still holds for everything but the plain IMU packets, in arrival order.

On a serial or TCP stream the unit is the packet, not the datagram: ``wire.scan_packets`` already finds a read's
packets in compiled code, and ``ingest_rows`` takes each run of plain IMU packets among them (the same rules, the
locked address aside: a stream has one peer) as a block; every other packet takes the full path, in order
(``WireReader.stream`` and ``MavlinkSource._take_rows``).

HIGHRES_IMU only (the 1 kHz stream ArduPilot and PX4 send a companion computer); the SCALED_IMU family and RAW_IMU,
MAVLink 1, signed links, a recording (``--record``), and UDP on machines without ``recvmmsg`` or arrival stamps
take the per-datagram path, as before.  Live still equals replay row for row
(``tests/test_live_equals_replay.py``); ``tests/test_fastlane.py`` checks the lane against the per-datagram path on
the same datagrams.
"""
from __future__ import annotations

import ctypes
import errno
import math
import os
import platform
import socket
import sys

import numpy as np

from ..core._jit import njit
from ..io.tlogfile import _packet_at

SLOTS = 64  # datagrams per recvmmsg call
SLOT_BYTES = 65536  # a UDP datagram's largest payload fits: nothing is ever truncated
NAME_BYTES = 32  # sockaddr_in / sockaddr_in6
CTL_BYTES = 64  # one SCM_TIMESTAMPNS control message
MSG_DONTWAIT = 0x40
MSG_TRUNC = 0x20
MSG_CTRUNC = 0x08
SOL_SOCKET = 1
SO_TIMESTAMPNS = 35
HIGHRES_IMU_ID = 105
HIGHRES_PAYLOAD = 63  # with its extension (id): MAVLink 2 truncates trailing zeros, so shorter payloads are padded
HIGHRES_MAG_BITS = (1 << 6) | (1 << 7) | (1 << 8)  # io.mavmsg's


class _Iovec(ctypes.Structure):
    _fields_ = [("iov_base", ctypes.c_void_p), ("iov_len", ctypes.c_size_t)]


class _Msghdr(ctypes.Structure):
    _fields_ = [("msg_name", ctypes.c_void_p), ("msg_namelen", ctypes.c_uint32), ("msg_iov", ctypes.c_void_p),
                ("msg_iovlen", ctypes.c_size_t), ("msg_control", ctypes.c_void_p),
                ("msg_controllen", ctypes.c_size_t), ("msg_flags", ctypes.c_int)]


class _Mmsghdr(ctypes.Structure):
    _fields_ = [("msg_hdr", _Msghdr), ("msg_len", ctypes.c_uint)]


def available() -> bool:
    """Linux on a 64-bit little-endian machine (the stamp's timespec is two 64-bit words; the kernel's structs are read
    byte by byte) with ``recvmmsg`` in its libc."""
    if not sys.platform.startswith("linux") or ctypes.sizeof(ctypes.c_void_p) != 8 or sys.byteorder != "little":
        return False
    if platform.machine().lower() not in ("x86_64", "amd64", "aarch64", "arm64", "riscv64", "ppc64le"):
        return False
    try:
        return hasattr(ctypes.CDLL(None, use_errno=True), "recvmmsg")
    except OSError:
        return False


class MmsgReceiver:
    """``recvmmsg`` on one UDP socket into preallocated slots.  After ``recv`` returned k: datagram i is
    ``buf[i, :lens[i]]``, its sender ``names[i]`` (a sockaddr), its control message ``ctl[i]``; ``meta`` holds the
    kernel's per-message lengths and flags (``_Mmsghdr`` as a structured array, read by the compiled code)."""

    def __init__(self, sock, slots: int = SLOTS):
        self.sock = sock
        self.fd = sock.fileno()
        self.slots = slots
        self.buf = np.zeros((slots, SLOT_BYTES), np.uint8)  # calloc'd: only the pages written become memory
        self.names = np.zeros((slots, NAME_BYTES), np.uint8)
        self.ctl = np.zeros((slots, CTL_BYTES), np.uint8)
        self.iov = (_Iovec * slots)()
        self.msgs = (_Mmsghdr * slots)()
        for i in range(slots):
            self.iov[i].iov_base = self.buf.ctypes.data + i * SLOT_BYTES
            self.iov[i].iov_len = SLOT_BYTES
            h = self.msgs[i].msg_hdr
            h.msg_name = self.names.ctypes.data + i * NAME_BYTES
            h.msg_iov = ctypes.addressof(self.iov[i])
            h.msg_iovlen = 1
            h.msg_control = self.ctl.ctypes.data + i * CTL_BYTES
        size = ctypes.sizeof(_Mmsghdr)
        # the kernel's answers, read without ctypes: the fields' offsets within one mmsghdr
        self.meta = np.frombuffer((ctypes.c_uint8 * (size * slots)).from_buffer(self.msgs), np.uint8).reshape(slots,
                                                                                                            size)
        self.off_len = _Mmsghdr.msg_len.offset
        self.off_flags = _Mmsghdr.msg_hdr.offset + _Msghdr.msg_flags.offset
        self.off_namelen = _Mmsghdr.msg_hdr.offset + _Msghdr.msg_namelen.offset
        self.off_ctllen = _Mmsghdr.msg_hdr.offset + _Msghdr.msg_controllen.offset
        for i in range(slots):  # what the kernel may write (it overwrites both: ``_unpack_meta`` restores them)
            self.msgs[i].msg_hdr.msg_namelen = NAME_BYTES
            self.msgs[i].msg_hdr.msg_controllen = CTL_BYTES
        self.lens = np.zeros(slots, np.int64)
        self.flags = np.zeros(slots, np.int64)
        self.namelens = np.zeros(slots, np.int64)
        libc = ctypes.CDLL(None, use_errno=True)
        self._recvmmsg = libc.recvmmsg
        self._recvmmsg.argtypes = [ctypes.c_int, ctypes.c_void_p, ctypes.c_uint, ctypes.c_int, ctypes.c_void_p]
        self._recvmmsg.restype = ctypes.c_int
        self._addr = ctypes.addressof(self.msgs)

    def recv(self, most: int) -> int:
        """Take up to ``most`` waiting datagrams without blocking; their count (0: none waiting), their lengths and
        flags in ``lens``, ``flags``, ``namelens``.  OSError on a real socket error (as ``recvmsg`` raises)."""
        most = max(1, min(most, self.slots))
        k = self._recvmmsg(self.fd, self._addr, most, MSG_DONTWAIT, None)
        if k < 0:
            e = ctypes.get_errno()
            if e in (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR, errno.ECONNREFUSED):
                return 0  # nothing waiting; a udpout with nobody listening yet (as ``_chunks``)
            raise OSError(e, os.strerror(e))
        _unpack_meta(self.meta, k, self.off_len, self.off_flags, self.off_namelen, self.off_ctllen, self.lens,
                     self.flags, self.namelens)
        return k

    def datagram(self, i: int) -> bytes:
        return self.buf[i, :self.lens[i]].tobytes()

    def address(self, i: int):
        """The sender of datagram i as Python's socket module gives it: (host, port) or IPv6's 4-tuple."""
        return sockaddr_tuple(self.names[i, :self.namelens[i]].tobytes())


def sockaddr_tuple(b: bytes):
    fam = int.from_bytes(b[0:2], sys.byteorder) if len(b) >= 2 else -1
    if fam == socket.AF_INET and len(b) >= 8:
        return socket.inet_ntop(socket.AF_INET, b[4:8]), int.from_bytes(b[2:4], "big")
    if fam == socket.AF_INET6 and len(b) >= 28:
        return (socket.inet_ntop(socket.AF_INET6, b[8:24]), int.from_bytes(b[2:4], "big"),
                int.from_bytes(b[4:8], "big"), int.from_bytes(b[24:28], sys.byteorder))
    return None


def sockaddr_bytes(addr, width: int = NAME_BYTES) -> np.ndarray:
    """The sockaddr the kernel writes for a sender ``addr`` (IPv4 (host, port)), zero-padded to ``width``; all
    zeros (matches nothing) for anything else."""
    out = np.zeros(width, np.uint8)
    try:
        host, port = addr[0], addr[1]
        if len(addr) == 2:
            raw = (socket.AF_INET.to_bytes(2, sys.byteorder) + int(port).to_bytes(2, "big")
                   + socket.inet_pton(socket.AF_INET, host))
            out[:len(raw)] = np.frombuffer(raw, np.uint8)  # then sin_zero's zeros
    except (TypeError, ValueError, OSError, IndexError):
        out[:] = 0
    return out


@njit
def _unpack_meta(meta, k, off_len, off_flags, off_namelen, off_ctllen, lens, flags, namelens):
    """The kernel's answers for the first k messages (little-endian fields of ``_Mmsghdr``), and their name and
    control lengths set back to the buffers' sizes for the next call."""
    for i in range(k):
        m = meta[i]
        lens[i] = np.int64(m[off_len]) | (np.int64(m[off_len + 1]) << 8) | (np.int64(m[off_len + 2]) << 16) | (
            np.int64(m[off_len + 3]) << 24)
        flags[i] = np.int64(m[off_flags]) | (np.int64(m[off_flags + 1]) << 8)
        namelens[i] = np.int64(m[off_namelen]) | (np.int64(m[off_namelen + 1]) << 8)
        for j in range(4):
            m[off_namelen + j] = 0
        m[off_namelen] = NAME_BYTES
        for j in range(8):
            m[off_ctllen + j] = 0
        m[off_ctllen] = CTL_BYTES


@njit
def _i64(b, o):
    v = np.int64(0)
    for j in range(8):
        v |= np.int64(b[o + j]) << (8 * j)
    return v


@njit
def arrivals(ctl, flags, k, now, mono_minus_real, last_arrival, out_t):
    """Each datagram's arrival on the monotonic clock (``wire.WireReader._chunks``'s rules): the kernel's stamp,
    never later than the read (``now``) nor earlier than the datagram before; the read's time without a stamp.
    Returns (the last arrival, the longest wait behind the read, s)."""
    wait = 0.0
    for i in range(k):
        c = ctl[i]
        clen = _i64(c, 0)
        level = np.int64(c[8]) | (np.int64(c[9]) << 8) | (np.int64(c[10]) << 16) | (np.int64(c[11]) << 24)
        typ = np.int64(c[12]) | (np.int64(c[13]) << 8) | (np.int64(c[14]) << 16) | (np.int64(c[15]) << 24)
        if (flags[i] & MSG_CTRUNC) == 0 and clen >= 32 and level == SOL_SOCKET and typ == SO_TIMESTAMPNS:
            t = float(_i64(c, 16)) + float(_i64(c, 24)) * 1e-9 + mono_minus_real
            if t > now:
                t = now
            if t < last_arrival:
                t = last_arrival
            last_arrival = t
            if now - t > wait:
                wait = now - t
        else:
            t = now
        out_t[i] = t
    return last_arrival, wait


@njit
def ingest(buf, lens, flags, names, lo, k, arr_t, lock_name, target, imu_id, ids, extras, last_msg, silence_s,
           out_t, out_gyr, out_acc, out_mag, out_has_mag, n0):
    """The plain IMU datagrams from ``lo`` on (module docstring) into rows ``n0``.. of the sample arrays.
    Returns (the first datagram it did not take, rows filled, the last such datagram's arrival).  ``lock_name``:
    the sockaddr every datagram must come from (the autopilot's locked address)."""
    n = n0
    i = lo
    nb = lock_name.shape[0]
    p = np.zeros(HIGHRES_PAYLOAD, np.uint8)
    while i < k and n < out_t.shape[0]:
        L = lens[i]
        if flags[i] & MSG_TRUNC or L < 12 or L > buf.shape[1]:
            break
        b = buf[i]
        nm = names[i]
        same = True
        for j in range(nb):
            if nm[j] != lock_name[j]:
                same = False
                break
        if not same:
            break
        if b[0] != 0xFD or b[2] != 0 or np.int64(b[1]) + 12 != L:  # one MAVLink 2 packet, no flags (unsigned)
            break
        mid = np.int64(b[7]) | (np.int64(b[8]) << 8) | (np.int64(b[9]) << 16)
        if mid != imu_id or np.int64(b[5]) != target:
            break
        t = arr_t[i]
        if t - last_msg > silence_s:  # a silence the source reports: its datagram takes the full path
            break
        total, hdr, plen, pid, ok = _packet_at(b[:L], 0, ids, extras)
        if ok != 1 or total != L:
            break
        _sample(b, 0, plen, p, n, out_t, out_gyr, out_acc, out_mag, out_has_mag)
        last_msg = t
        n += 1
        i += 1
    return i, n - n0, last_msg


@njit
def ingest_rows(buf, rows, r, k, t, target, imu_id, last_msg, silence_s, out_t, out_gyr, out_acc, out_mag,
                out_has_mag, n0):
    """A serial or TCP stream's lane (``MavlinkSource._take_rows``): from row ``r`` of ``wire.scan_packets``'s rows
    (start, total, header, id, CRC state) of ``buf``, every packet that is one unsigned MAVLink 2 HIGHRES_IMU of
    ``target`` with a good CRC, read at ``t`` (one read: one arrival), and not after a silence to report, into rows
    ``n0``.. of the sample arrays.  Returns (the first row it did not take, samples filled, the last arrival)."""
    n = n0
    p = np.zeros(HIGHRES_PAYLOAD, np.uint8)
    while r < k and n < out_t.shape[0]:
        o = rows[r, 0]
        if rows[r, 4] != 1 or rows[r, 3] != imu_id or rows[r, 2] != 10:
            break
        if buf[o] != 0xFD or buf[o + 2] != 0 or np.int64(buf[o + 5]) != target:
            break
        if t - last_msg > silence_s:  # a silence the source reports: its packet takes the full path
            break
        _sample(buf, o, np.int64(buf[o + 1]), p, n, out_t, out_gyr, out_acc, out_mag, out_has_mag)
        last_msg = t
        n += 1
        r += 1
    return r, n - n0, last_msg


@njit
def _sample(b, o, plen, p, n, out_t, out_gyr, out_acc, out_mag, out_has_mag):
    """Row ``n`` of the sample arrays from the MAVLink 2 HIGHRES_IMU packet at ``b[o:]`` (payload length ``plen``;
    ``p`` scratch), as ``io.mavmsg.imu_sample_from_msg`` reads it: the payload zero-padded to its full length
    (MAVLink 2 truncation), µs → s, the field new unless fields_updated says otherwise."""
    m = min(plen, HIGHRES_PAYLOAD)
    for j in range(m):
        p[j] = b[o + 10 + j]
    for j in range(m, HIGHRES_PAYLOAD):
        p[j] = 0
    f = p[8:60].view(np.float32)  # xacc yacc zacc xgyro ygyro zgyro xmag ymag zmag (then baro, temperature)
    out_t[n] = float(np.uint64(_i64(p, 0))) * 1e-6
    out_acc[n, 0] = f[0]
    out_acc[n, 1] = f[1]
    out_acc[n, 2] = f[2]
    out_gyr[n, 0] = f[3]
    out_gyr[n, 1] = f[4]
    out_gyr[n, 2] = f[5]
    out_mag[n, 0] = f[6]
    out_mag[n, 1] = f[7]
    out_mag[n, 2] = f[8]
    upd = np.int64(p[60]) | (np.int64(p[61]) << 8)
    out_has_mag[n] = not (upd != 0 and (upd & HIGHRES_MAG_BITS) == 0)


def warm_up() -> None:
    """Compile (or load) the lane's kernels on dummy data."""
    from ..io.tlogfile import crc_table

    ids, extras = crc_table()
    buf = np.zeros((1, 64), np.uint8)
    t = np.zeros(1)
    _unpack_meta(np.zeros((1, 64), np.uint8), 0, 56, 48, 8, 40, np.zeros(1, np.int64), np.zeros(1, np.int64),
                 np.zeros(1, np.int64))
    arrivals(np.zeros((1, CTL_BYTES), np.uint8), np.zeros(1, np.int64), 1, 1.0, 0.0, 0.0, t)
    ingest(buf, np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros((1, NAME_BYTES), np.uint8), 0, 1, t,
           np.zeros(NAME_BYTES, np.uint8), 1, HIGHRES_IMU_ID, ids, extras, 0.0, math.inf, np.zeros(4),
           np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4, np.bool_), 0)
    ingest_rows(buf[0], np.zeros((1, 5), np.int64), 0, 1, 1.0, 1, HIGHRES_IMU_ID, 0.0, math.inf, np.zeros(4),
                np.zeros((4, 3)), np.zeros((4, 3)), np.zeros((4, 3)), np.zeros(4, np.bool_), 0)
