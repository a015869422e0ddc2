"""The live service's MAVLink receive path: its own packet framing, signature checks and reply address.

pymavlink's byte-at-a-time parser is replaced on the way in (pymavlink still encodes what we send):

* **Framing**: a UDP datagram is parsed on its own (a packet never spans datagrams, so garbage in one cannot eat
  the next); a serial or TCP stream's bytes go through a bounded buffer.  Packets are found by magic byte, length
  and CRC (with each message's CRC_EXTRA: the compiled ``io.tlogfile._packet_at``); after a bad packet the scan
  goes on at the next byte, so garbage never costs the valid packet behind it.  A packet of a system we do not
  follow is counted before it is decoded (a flood of foreign packets costs little).
* **Signing** (``SigningCheck``), as the MAVLink 2 specification describes it: the signature is verified before
  any state changes; only a valid signature moves its stream's (system, component, link id) timestamp; a new
  stream's first timestamp must not be older than the local clock minus one minute; the last timestamps are
  persisted per key across restarts, so packets captured earlier and replayed into a fresh service are refused;
  rejections are counted by reason.
* **The autopilot's address** (``udpin``): once its heartbeat is heard, input is read from, and replies go to, the
  address that heartbeat came from only (pymavlink would answer whoever sent last, a flooder included).  A datagram
  from anywhere else is dropped unread and counted: as *spoofed* when its first packet carries the autopilot's
  system id, else as *from another address*.  A new address is taken only by a heartbeat, once the old one has
  been silent for ``RELOCK_S``.  Behind mavlink-router everything arrives from the router's one address, so this
  cannot tell a spoof from the autopilot there: sign the link (``--signing-key``) or filter at the router.
"""
from __future__ import annotations

import hashlib
import socket
import struct
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core._jit import njit
from ..io.tlogfile import _packet_at, crc_table
from . import signing_state

try:  # pymavlink's own CRC (X.25 / MCRF4XX) in C; pymavlink depends on fastcrc
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx

    def _crc16(b: bytes) -> int:
        return _mcrf4xx(b)
except ImportError:  # pragma: no cover
    def _crc16(b: bytes) -> int:
        from pymavlink.dialects.v20.ardupilotmega import x25crc

        return x25crc(b).crc

MAX_STREAM_BUFFER = 65536  # bytes of a serial/TCP stream held while a packet is incomplete
MAX_DATAGRAM = 65535
RELOCK_S = 5.0  # udpin: the autopilot's address may change only after this long without a packet from it
SIGNING_EPOCH_S = 1420070400  # 1 Jan 2015 GMT: signing timestamps count 10 µs units from here
NEW_STREAM_SLACK = 60 * 100_000  # a new stream's timestamp may lag the local clock by one minute (10 µs units)
PERSIST_EVERY_S = 10.0
SO_TIMESTAMPNS = 35  # Linux (asm-generic, x86, ARM, RISC-V, MIPS, PowerPC): the kernel stamps each datagram's
# arrival (CLOCK_REALTIME); the control message's type is the same number.  Not in Python's socket module; SPARC,
# PA-RISC and Alpha number it otherwise, and go without
STAMP_MACHINES = ("x86_64", "amd64", "i386", "i686", "aarch64", "arm64", "armv6l", "armv7l", "armv8l", "riscv64",
                  "mips", "mips64", "ppc64le", "ppc64")
ANC_SIZE = socket.CMSG_SPACE(16) if hasattr(socket, "CMSG_SPACE") else 0


def arrival_stamps(sock) -> bool:
    """Ask the kernel to stamp each datagram's arrival on ``sock`` (Linux); False where it cannot (the read's own
    time stands in, which a service behind its link reads late: a silence looks shorter by the backlog)."""
    import platform

    if (not sys.platform.startswith("linux") or platform.machine().lower() not in STAMP_MACHINES or not ANC_SIZE
            or not hasattr(sock, "recvmsg")):
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


_TIMESPEC64, _TIMESPEC32 = struct.Struct("qq"), struct.Struct("ii")  # the kernel's timespec: 64-bit, or old 32-bit


@njit
def scan_packets(buf, n, ids, extras, final, out):
    """CRC-checked packets in ``buf[:n]``: rows (start, total length, header length, msg id, 1) in ``out``.
    Returns (rows, bytes skipped, resyncs, bytes consumed).  ``final``: the buffer is a whole
    datagram (an incomplete packet at its end is garbage); else it is kept for more bytes."""
    p = 0
    k = 0
    skipped = 0
    resyncs = 0
    in_bad = False
    while p < n and k < out.shape[0]:
        ok = -1
        c = buf[p]
        if c == 0xFE or c == 0xFD:
            total, hdr, plen, mid, ok = _packet_at(buf[:n], p, ids, extras)
            if ok == -1 and total == 0 and not final and n - p < 280:
                break  # maybe incomplete: wait for more bytes, what is there could still be a packet
        if ok < 1:  # no magic, a bad CRC, or an id the dialect does not know (no CRC to check: not taken)
            p += 1
            skipped += 1
            if not in_bad:
                resyncs += 1
                in_bad = True
            continue
        in_bad = False
        out[k, 0] = p
        out[k, 1] = total
        out[k, 2] = hdr
        out[k, 3] = mid
        out[k, 4] = ok
        k += 1
        p += total
    return k, skipped, resyncs, p


def signing_now() -> int:
    """The local signing clock: 10 µs units since 1 Jan 2015."""
    return int((time.time() - SIGNING_EPOCH_S) * 100_000)


@dataclass
class SigningCounters:
    bad_signature: int = 0  # signed with another key (or damaged)
    replayed: int = 0  # a timestamp not newer than its stream's last one
    too_old: int = 0  # a new stream's timestamp more than a minute behind the local clock
    unsigned: int = 0  # unsigned packets refused
    unsigned_accepted: int = 0  # unsigned packets let through (allow_unsigned)

    def rejected(self) -> int:
        return self.bad_signature + self.replayed + self.too_old + self.unsigned


@dataclass
class SigningCheck:
    """MAVLink 2 signature verification (see the module docstring).  ``state_file``: where the last timestamps
    are kept (default: ``~/.cache/mav-ahrs/signing/<hash of the key>.json``; the rules: ``signing_state``).
    Building one checks the state file and writes it once: every problem there is a one-line error at start."""

    key: bytes
    allow_unsigned: bool = False
    state_file: Path | None = None
    reset: bool = False  # start the state file afresh (only ever over a file that is a signing state)
    n: SigningCounters = field(default_factory=SigningCounters)

    def __post_init__(self):
        self.state_file, self.streams, saved_ts = signing_state.prepare(self.state_file, self.key, self.reset)
        self.local_ts = max(signing_now(), saved_ts)
        self.save_error: str | None = None  # the last failed periodic save (the service says so, once)
        self._last_save = time.monotonic()
        signing_state.save_or_fail(self.state_file, self.key, self.streams, self.local_ts)

    def check(self, pkt: bytes, signed: bool, sysid: int, compid: int) -> str | None:
        """None when the packet may be used, else the reason it is refused (and counted)."""
        if not signed:
            if self.allow_unsigned:
                self.n.unsigned_accepted += 1
                return None
            self.n.unsigned += 1
            return "unsigned"
        link_id = pkt[-13]
        ts = int.from_bytes(pkt[-12:-6], "little")
        sig = hashlib.sha256(self.key + pkt[:-6]).digest()[:6]
        if sig != pkt[-6:]:
            self.n.bad_signature += 1  # nothing else changes: a wrong-key packet cannot move any timestamp
            return "bad signature"
        stream = (sysid, compid, link_id)
        last = self.streams.get(stream)
        if last is not None:
            if ts <= last:
                self.n.replayed += 1
                return "replayed timestamp"
        elif ts < self.local_ts - NEW_STREAM_SLACK:
            self.n.too_old += 1
            return "timestamp too old for a new stream"
        self.streams[stream] = ts
        self.local_ts = max(self.local_ts, ts)
        return None

    def outgoing_timestamp(self) -> int:
        """Where our own outgoing signing clock must start (never behind what was seen or sent before)."""
        return max(signing_now(), self.local_ts + 1)

    def save(self, force: bool = False) -> None:
        """Persist the timestamps (every ``PERSIST_EVERY_S``, or now with ``force``).  A failure after the start
        (disk full, the directory removed) is kept in ``save_error`` for the service to report; it is not fatal."""
        now = time.monotonic()
        if not force and now - self._last_save < PERSIST_EVERY_S:
            return
        self._last_save = now
        try:
            signing_state.save(self.state_file, self.key, self.streams, max(self.local_ts, signing_now()))
            self.save_error = None
        except OSError as e:
            self.save_error = f"{self.state_file}: {e.strerror or e}"


class FastMsg:
    """A decoded hot message (IMU streams, ATTITUDE) without pymavlink's object machinery: the fields by name, and
    the few methods the service calls (``get_type``, ``get_srcSystem``, ``get_srcComponent``, ``get_msgbuf``)."""

    __slots__ = ("_type", "_sys", "_comp", "_buf", "__dict__")

    def __init__(self, name, sysid, compid, buf, names, values):
        self._type, self._sys, self._comp, self._buf = name, sysid, compid, buf
        self.__dict__.update(zip(names, values))

    def get_type(self):
        return self._type

    def get_srcSystem(self):
        return self._sys

    def get_srcComponent(self):
        return self._comp

    def get_msgbuf(self):
        return self._buf


FAST_MESSAGES = ("HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU", "ATTITUDE")


def _fast_layouts() -> dict:
    """msg id -> (name, struct.Struct of the full payload, field names in wire order) for FAST_MESSAGES (no
    arrays in any of them)."""
    from ..io.mavconn import mavutil

    mp = mavutil().mavlink.mavlink_map
    out = {}
    for mid, cls in mp.items():
        if cls.msgname in FAST_MESSAGES and not any(cls.array_lengths):
            out[mid] = (cls.msgname, cls.unpacker, tuple(cls.ordered_fieldnames))
    return out


@dataclass
class WireCounters:
    bytes_skipped: int = 0
    bad_packets: int = 0  # places where the framing was lost (garbage, bad CRC)
    other_system: int = 0
    undecodable: int = 0
    spoofed: int = 0  # udpin: datagrams from another address than the autopilot's, carrying its system id
    other_address: int = 0  # udpin: other datagrams from another address (dropped unread)
    longest_wait_s: float = 0.0  # UDP with arrival stamps: the longest a datagram waited to be read (a backlog)
    fast_lane: int = 0  # IMU datagrams the fast lane took (``fastlane.py``)


class WireReader:
    """Packets from one pymavlink link's transport (see the module docstring).  ``read(max_packets, target)``
    returns [(msg, sender address, arrival s)] with msg a decoded pymavlink message and its arrival on the
    monotonic clock (UDP: the kernel's stamp, so a silence and the reply lock are timed as the link saw them, not as
    a service behind it read them; a stream: the read's time); packets of systems other than ``target`` (when
    known) are counted, not decoded, except heartbeats while no target is known."""

    def __init__(self, link, signing: SigningCheck | None = None):
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        self.signing = signing
        self.decoder = mavlink2.MAVLink(None)  # no key: signatures are checked here, before any state changes
        self.decoder.robust_parsing = True
        self.ids, self.extras = crc_table()
        self.extra_of = dict(zip(self.ids.tolist(), self.extras.tolist()))
        self.n = WireCounters()
        self.rows = np.zeros((512, 5), dtype=np.int64)
        self.locked_addr = None
        self.locked_seen = 0.0
        self.fast = _fast_layouts()
        self.attach(link)

    def attach(self, link) -> None:
        """Read from ``link`` (at start, and after the link was reopened): the counters and the reply lock carry
        on; a stream's partial packet does not."""
        self.link = link
        self.udp = hasattr(link, "udp_server")
        self.tcp = hasattr(link, "destination_addr") and not self.udp  # pymavlink's mavtcp: a TCP client
        self.server = bool(getattr(link, "udp_server", False))
        self.stamped = self.udp and arrival_stamps(link.port)
        self.wait_s = 0.0  # the longest a datagram of the last ``read`` had waited (with arrival stamps)
        self.last_arrival = 0.0  # the arrival of the last datagram read (monotonic s)
        self.pending = b""
        self.chunks_read = 0  # datagrams (or stream reads) taken off the link, ever
        if self.server:
            link.clients.clear()

    def _chunks(self, budget: int):
        """Raw chunks: (bytes, address, whole datagram?, arrival s on the monotonic clock); ``chunks_read`` counts
        them (the batching's flood test)."""
        now = time.monotonic()
        if self.udp:
            sock, stamped = self.link.port, self.stamped
            mono_minus_real = now - time.time()
            for _ in range(budget):
                try:
                    if stamped:
                        data, anc, _flags, addr = sock.recvmsg(MAX_DATAGRAM, ANC_SIZE)
                    else:
                        data, addr = sock.recvfrom(MAX_DATAGRAM)
                except (BlockingIOError, InterruptedError):
                    return
                except ConnectionRefusedError:  # udpout with nobody listening yet
                    return
                if not self.server and getattr(self.link, "broadcast", False):
                    self.link.last_address = addr
                self.chunks_read += 1
                if stamped and anc and anc[0][1] == SO_TIMESTAMPNS:  # the one control message asked for
                    d = anc[0][2]
                    sec, ns = (_TIMESPEC64 if len(d) >= 16 else _TIMESPEC32).unpack_from(d)
                    t = sec + ns * 1e-9 + mono_minus_real
                    # a wall-clock step while a datagram waited cannot put its arrival ahead of the read, nor
                    # before the datagram read ahead of it
                    if t > now:
                        t = now
                    if t < self.last_arrival:
                        t = self.last_arrival
                    self.last_arrival = t
                    if now - t > self.wait_s:
                        self.wait_s = now - t
                        self.n.longest_wait_s = max(self.n.longest_wait_s, self.wait_s)
                else:
                    t = now
                yield data, addr, True, t
        elif self.tcp:  # the socket itself: pymavlink's recv says nothing of an EOF but a print, and returns b""
            sock = self.link.port
            if sock is None:
                raise EOFError("TCP socket closed")
            try:
                data = sock.recv(4096)
            except (BlockingIOError, InterruptedError):
                return
            if not data:  # readable and empty: the peer closed
                raise EOFError("EOF on TCP socket")
            yield data, None, False, now
        else:
            data = self.link.recv(4096)
            if data:
                yield (data if isinstance(data, (bytes, bytearray)) else bytes(data)), None, False, now

    def discard(self, budget_s: float) -> int:
        """Read and drop what the link holds, for at most ``budget_s``; returns how many datagrams (UDP) or reads
        (a stream) that was: what a stop left unread, counted."""
        n = 0
        end = time.monotonic() + budget_s
        try:
            while time.monotonic() < end:
                got = sum(1 for _ in self._chunks(1000))
                if got == 0:
                    break
                n += got
        except (OSError, EOFError):
            pass
        return n

    def read(self, max_packets: int, target: int, choose=None) -> list:
        """Up to ``max_packets`` (message, address, arrival s) of system ``target`` (0: none chosen yet, heartbeats
        only).
        ``choose(heartbeat)``: True for the heartbeat the caller will follow when none is chosen; what comes after
        it in this read is then read as that system's (a wake-up's first batch held the autopilot's first heartbeat
        and the samples behind it, and those were dropped: 9 of 800 in a test, every sample of a backlog)."""
        out = []
        self.wait_s = 0.0
        for data, addr, whole, t in self._chunks(max_packets):
            target = self.datagram(data, addr, whole, t, target, choose, out)
            if len(out) >= max_packets:
                break
        return out

    def datagram(self, data: bytes, addr, whole: bool, t: float, target: int, choose, out: list) -> int:
        """One datagram (or stream read) arrived at ``t``: its packets that are kept, appended to ``out`` as
        (message, address, arrival); returns the system followed from now on (``read``'s ``choose``)."""
        if self.locked_addr is not None and addr != self.locked_addr and t - self.locked_seen <= RELOCK_S:
            self._foreign(data, target)  # udpin, locked: only the autopilot's address is read
            return target
        if whole:
            one = self._single(data)
            if one is not None:  # the common case: a datagram that is exactly one good packet
                return self._keep(out, self._packet(data, one[0], one[1], target, addr), addr, t, target, choose)
        rows = self.rows
        for buf, _arr, k in self._scan(data if whole else self.pending + data, whole):
            for r in range(k):
                start, total = int(rows[r, 0]), int(rows[r, 1])
                got = self._packet(buf[start:start + total], int(rows[r, 2]), int(rows[r, 3]), target, addr)
                target = self._keep(out, got, addr, t, target, choose)
        return target

    def stream(self, data: bytes, target: int, take, other) -> None:
        """A serial or TCP read for the fast lane: ``datagram``'s stream branch with the packets handed on as they
        come.  ``take(arr, rows, r, k)`` is offered each row ``r`` of the ``k`` found in ``arr`` (``scan_packets``'
        rows) and returns the first row it did not take (a run of plain IMU packets, ``fastlane.ingest_rows``); that
        row's packet goes through ``_packet`` and, if kept, to ``other(message)``.  ``target``: the system followed
        (set: the lane runs only then)."""
        rows = self.rows
        for buf, arr, k in self._scan(self.pending + data, False):
            r = 0
            while r < k:
                r = take(arr, rows, r, k)
                if r >= k:
                    break
                start, total = int(rows[r, 0]), int(rows[r, 1])
                got = self._packet(buf[start:start + total], int(rows[r, 2]), int(rows[r, 3]), target, None)
                if got is not None:
                    other(got)
                r += 1

    def _scan(self, buf: bytes, whole: bool):
        """``scan_packets`` over ``buf`` (a whole datagram, or a stream's pending bytes and its new read), a batch of
        ``rows`` at a time: yields (the bytes the batch's row offsets refer to, them as uint8, the rows found) with the
        rows in ``self.rows``; counts the bytes skipped and the resyncs.  A stream's incomplete packet at the end waits
        in ``pending`` (once the caller has taken every batch)."""
        arr = np.frombuffer(buf, dtype=np.uint8)
        while True:
            k, skipped, resyncs, used = scan_packets(arr, arr.size, self.ids, self.extras, whole, self.rows)
            self.n.bytes_skipped += skipped
            self.n.bad_packets += resyncs
            yield buf, arr, k
            if k < self.rows.shape[0] or used >= arr.size:
                break
            arr, buf = arr[used:], buf[used:]  # more packets than rows: go on with the rest
        if not whole:
            rest = buf[used:]
            self.pending = rest[-MAX_STREAM_BUFFER:] if len(rest) > MAX_STREAM_BUFFER else rest

    @staticmethod
    def _keep(out: list, got, addr, t: float, target: int, choose) -> int:
        """Append a packet ``_packet`` kept; returns the system followed from now on in this read: the chosen
        autopilot's once its heartbeat came (``read``)."""
        if got is None:
            return target
        out.append((got, addr, t))
        if target == 0 and choose is not None and got.get_type() == "HEARTBEAT" and choose(got):
            return got.get_srcSystem()
        return target

    def _single(self, d: bytes):
        """(header length, msg id) when the datagram ``d`` is exactly one packet with a good CRC, else None (then
        the compiled scan takes it: garbage, several packets, an unknown id).  Same checks as ``_packet_at``."""
        n = len(d)
        if n < 8:
            return None
        c = d[0]
        if c == 0xFD:
            if n < 12 or d[2] & 0xFE:
                return None
            hdr, mid = 10, d[7] | (d[8] << 8) | (d[9] << 16)
            end = 12 + d[1]
            total = end + (13 if d[2] & 1 else 0)
        elif c == 0xFE:
            hdr, mid = 6, d[5]
            end = 8 + d[1]
            total = end
        else:
            return None
        extra = self.extra_of.get(mid)
        if total != n or extra is None:
            return None
        if _crc16(d[1:end - 2] + bytes((extra,))) != d[end - 2] | (d[end - 1] << 8):
            return None
        return hdr, mid

    def _packet(self, pkt: bytes, hdr: int, mid: int, target: int, addr):
        v2 = pkt[0] == 0xFD
        sysid = pkt[5] if v2 else pkt[3]
        compid = pkt[6] if v2 else pkt[4]
        signed = v2 and bool(pkt[2] & 1)
        if self.signing is not None and not signed:  # cheap: no hash
            if self.signing.check(pkt, False, sysid, compid) is not None:
                return None
        if target and sysid != target and mid != 0:
            self.n.other_system += 1
            return None
        if target == 0 and mid != 0:  # nothing but heartbeats before an autopilot is chosen
            return None
        if self.signing is not None and signed:  # the hash only for what we would use
            if self.signing.check(pkt, True, sysid, compid) is not None:
                return None
        lay = self.fast.get(mid)
        if lay is not None:  # the hot messages: struct straight from the payload (zero-padded: MAVLink 2 truncation)
            name, st, names = lay
            sig = 13 if (v2 and pkt[2] & 1) else 0
            payload = pkt[hdr:len(pkt) - 2 - sig]
            if len(payload) < st.size:
                payload = payload + bytes(st.size - len(payload))
            msg = FastMsg(name, sysid, compid, pkt, names, st.unpack_from(payload))
            if target and sysid != target:
                self.n.other_system += 1
            return msg
        try:
            msg = self.decoder.decode(bytearray(pkt))
        except Exception:  # pymavlink raises MAVError and friends on a packet it cannot unpack
            self.n.undecodable += 1
            return None
        msg._timestamp = time.time()  # received now (as pymavlink's own readers stamp it): a GPS fix's date
        if target and sysid != target:
            self.n.other_system += 1  # a foreign heartbeat, decoded only to tell it apart
        return msg

    def _foreign(self, data: bytes, target: int) -> None:
        """Count a datagram from another address without parsing it: its first packet's system id (a byte at a
        fixed place) tells a spoof of the autopilot from anything else."""
        sysid = data[5] if len(data) > 5 and data[0] == 0xFD else data[3] if len(data) > 3 and data[0] == 0xFE \
            else -1
        if target and sysid == target:
            self.n.spoofed += 1
        else:
            self.n.other_address += 1

    def lock_reply(self, addr, now: float, heartbeat: bool = True) -> None:
        """udpin: input is read from, and replies go to, ``addr`` (the autopilot's) only.  Only a heartbeat takes
        the lock (first, or after the locked address has been silent for ``RELOCK_S``); any message from the
        locked address keeps it."""
        if not self.server or addr is None:
            return
        if heartbeat and (self.locked_addr is None or (addr != self.locked_addr
                                                       and now - self.locked_seen > RELOCK_S)):
            self.locked_addr = addr
            self.link.clients.clear()
            self.link.clients.add(addr)
            self.link.clients_last_alive[addr] = time.time()
        if addr == self.locked_addr:
            self.locked_seen = now


def exclusive_bind_check(conn: str) -> str | None:
    """For ``udpin:HOST:PORT`` / ``tcpin:HOST:PORT``: None when the port is free, else why not.  pymavlink binds
    with SO_REUSEADDR, so a second program on the same UDP port would share it silently (and starve); a probe bind
    without it finds the holder."""
    kind, _, rest = conn.partition(":")
    if kind not in ("udpin", "udp", "tcpin"):
        return None
    host, _, port = rest.rpartition(":")
    try:
        port_n = int(port)
    except ValueError:
        return None
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM if kind == "tcpin" else socket.SOCK_DGRAM)
    if kind == "tcpin":  # TCP: SO_REUSEADDR still refuses a port someone listens on, and ignores TIME_WAIT (a
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # server that just restarted)
    try:
        s.bind((host or "0.0.0.0", port_n))
    except OSError as e:
        return e.strerror or str(e)
    finally:
        s.close()
    return None
