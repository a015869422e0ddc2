"""Telemetry logs (.tlog) at memory speed: a compiled MAVLink packet scanner and a numpy structured decode.

A .tlog is a sequence of ``<8-byte big-endian µs timestamp><MAVLink packet>``.  ``TlogFile``:

* maps the file and scans it once with a numba loop: MAVLink 1 (``FE``) and MAVLink 2 (``FD``, 24-bit ids, the
  signature block when the incompat flag says so) packets, each **CRC-checked** (X.25 over header and payload plus
  the message's CRC_EXTRA from pymavlink's ardupilotmega dialect); a packet of an id the dialect does not know is
  taken only when the next record's magic byte follows it;
* decodes each wanted message in one step: the payloads gathered into an array zero-padded to the full length
  (**MAVLink 2 trailing-zero truncation**, and MAVLink 1 packets without the extension fields), viewed with a numpy
  structured dtype built from pymavlink's own wire layout (field order, arrays, char strings);
* **resyncs on damage**: a packet that fails its CRC, or bytes that are no packet at all, are passed over one
  byte at a time until the next valid packet; ``skipped_bytes`` counts them (not a last packet cut short by the end of the file) and ``resyncs`` the places.  Every step
  moves forward, so garbage of any size costs a linear scan, never a hang.

pymavlink's ``mavutil.mavlogfile`` stays the reference (``tests/test_readers.py``).
"""
from __future__ import annotations

import functools
import os
import re
from pathlib import Path

import numpy as np

from ..core._jit import njit

MAGIC_V1, MAGIC_V2 = 0xFE, 0xFD
TS_BYTES = 8


def _dialect():
    from .mavconn import mavutil

    return mavutil().mavlink


_CRC_TABLE = None


def crc_table() -> tuple[np.ndarray, np.ndarray]:
    """(sorted message ids, their CRC_EXTRA bytes) of the ardupilotmega dialect."""
    global _CRC_TABLE
    if _CRC_TABLE is None:
        mp = _dialect().mavlink_map
        ids = np.array(sorted(mp), dtype=np.int64)
        _CRC_TABLE = ids, np.array([mp[i].crc_extra for i in ids], dtype=np.int64)
    return _CRC_TABLE


_STRUCT_TO_NUMPY = {"b": "<i1", "B": "<u1", "c": "S1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "q": "<i8",
                    "Q": "<u8", "f": "<f4", "d": "<f8"}


@functools.lru_cache(maxsize=None)
def message_dtype(name: str) -> tuple[np.dtype, int, int]:
    """(structured dtype of the full payload, full length, message id) of a message, from pymavlink's layout."""
    mp = _dialect().mavlink_map
    cls = next((c for c in mp.values() if c.msgname == name), None)
    if cls is None:
        raise KeyError(f"MAVLink message {name} is not in the ardupilotmega dialect")
    tokens = re.findall(r"(\d*)([a-zA-Z?])", cls.unpacker.format.lstrip("<"))
    names, types = [], []
    k = 0
    for fname, alen in zip(cls.ordered_fieldnames, cls.array_lengths):
        cnt, ch = tokens[k]
        cnt = int(cnt) if cnt else 1
        if ch == "s":
            names.append(fname)
            types.append(f"S{cnt}")
            k += 1
        elif alen and alen > 1:
            if cnt == alen:  # "4f"
                k += 1
            else:  # "ffff"
                k += alen
            names.append(fname)
            types.append((_STRUCT_TO_NUMPY[ch], (alen,)))
        else:
            names.append(fname)
            types.append(_STRUCT_TO_NUMPY[ch])
            k += 1
    dt = np.dtype({"names": names, "formats": types})
    assert dt.itemsize == cls.unpacker.size, name
    return dt, cls.unpacker.size, cls.id


@njit
def _x25(buf, lo, hi, extra):
    crc = 0xFFFF
    for i in range(lo, hi):
        tmp = (int(buf[i]) ^ (crc & 0xFF)) & 0xFF
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    tmp = (extra ^ (crc & 0xFF)) & 0xFF
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    crc = ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF
    return crc


@njit
def _packet_at(buf, m, ids, extras):
    """A packet whose magic byte is at ``m``: (total length, header length, payload length, id, crc state) with
    state 1 = CRC good, 0 = id unknown (cannot check), -1 = bad / incomplete."""
    n = buf.size
    if m + 1 >= n:
        return 0, 0, 0, -1, -1
    mg = int(buf[m])
    plen = int(buf[m + 1])  # int: uint8 arithmetic would wrap (the plain-Python path without numba)
    if mg == MAGIC_V1:
        hdr = 6
        if m + hdr > n:
            return 0, 0, 0, -1, -1
        mid = np.int64(buf[m + 5])
        sig = 0
    elif mg == MAGIC_V2:
        hdr = 10
        if m + hdr > n:
            return 0, 0, 0, -1, -1
        flags = int(buf[m + 2])
        if flags & 0xFE:  # an incompat flag nobody defines
            return 0, 0, 0, -1, -1
        mid = np.int64(buf[m + 7]) | (np.int64(buf[m + 8]) << 8) | (np.int64(buf[m + 9]) << 16)
        sig = 13 if flags & 1 else 0
    else:
        return 0, 0, 0, -1, -1
    total = hdr + plen + 2 + sig
    if m + total > n:
        return 0, 0, 0, -1, -1
    j = np.searchsorted(ids, mid)
    if j >= ids.size or ids[j] != mid:
        return total, hdr, plen, mid, 0
    c = _x25(buf, m + 1, m + hdr + plen, extras[j])
    got = np.int64(buf[m + hdr + plen]) | (np.int64(buf[m + hdr + plen + 1]) << 8)
    return total, hdr, plen, mid, 1 if c == got else -1


@njit
def _scan(buf, ids, extras, wanted_ids):
    """Walk ``timestamp + packet`` records in one pass.  Returns (rows, packets kept, skipped bytes, resyncs); rows:
    (magic offset, header length, payload length, id) of the packets whose id is in ``wanted_ids`` (sorted)."""
    n = buf.size
    out = np.empty((1024, 4), dtype=np.int64)
    p = 0
    kept = 0
    nw = 0
    skipped = 0
    resyncs = 0
    in_bad = False
    good_end = 0  # where the last packet taken ends
    skipped_then = 0
    resyncs_then = 0
    while p + TS_BYTES < n:
        m = p + TS_BYTES
        total, hdr, plen, mid, ok = _packet_at(buf, m, ids, extras)
        if ok == 0:  # unknown id: take it only if the next record's magic follows
            nxt = m + total + TS_BYTES
            if not (m + total == n or (nxt < n and (buf[nxt] == MAGIC_V1 or buf[nxt] == MAGIC_V2))):
                ok = -1
        if ok < 0:
            if not in_bad:
                resyncs += 1
                in_bad = True
            p += 1
            skipped += 1
            continue
        in_bad = False
        j = np.searchsorted(wanted_ids, mid)
        if j < wanted_ids.size and wanted_ids[j] == mid:
            if nw == out.shape[0]:  # grow by doubling
                bigger = np.empty((2 * nw, 4), dtype=np.int64)
                bigger[:nw] = out
                out = bigger
            out[nw, 0] = m
            out[nw, 1] = hdr
            out[nw, 2] = plen
            out[nw, 3] = mid
            nw += 1
        kept += 1
        p = m + total
        good_end = p
        skipped_then = skipped
        resyncs_then = resyncs
    if n - good_end < TS_BYTES + 280:  # a log cut short in its last packet: not damage
        return out[:nw].copy(), kept, skipped_then, resyncs_then
    return out[:nw].copy(), kept, skipped + max(n - p, 0), resyncs


@njit
def _gather_payloads(buf, rows, width):
    """Payloads of the packets ``rows`` (offset, header, length, id), zero-padded / cut to ``width`` bytes."""
    out = np.zeros((rows.shape[0], width), dtype=np.uint8)
    for i in range(rows.shape[0]):
        s = rows[i, 0] + rows[i, 1]
        ln = min(rows[i, 2], width)
        for j in range(ln):
            out[i, j] = buf[s + j]
    return out


class TlogFile:
    """The wanted MAVLink messages of one .tlog (see the module docstring).

    ``f.messages("ATTITUDE")`` -> structured array (field names as pymavlink's); ``f.offsets(name)`` -> each
    packet's file offset (arrival order across types); ``f.skipped_bytes``, ``f.resyncs``."""

    def __init__(self, path: str | os.PathLike, types=(), progress=None):
        self.path = Path(path)
        size = self.path.stat().st_size
        self._buf = np.memmap(self.path, dtype=np.uint8, mode="r") if size else np.zeros(0, np.uint8)
        ids, extras = crc_table()
        self._layout = {name: message_dtype(name) for name in types}
        wanted = np.array(sorted({v[2] for v in self._layout.values()}), dtype=np.int64)
        rows, self.n_packets, self.skipped_bytes, self.resyncs = _scan(self._buf, ids, extras, wanted)
        if progress is not None:
            progress(1.0)
        self._rows = rows

    def offsets(self, name: str) -> np.ndarray:
        return self._rows[self._rows[:, 3] == self._layout[name][2], 0]

    def messages(self, name: str) -> np.ndarray:
        dt, width, mid = self._layout[name]
        rows = self._rows[self._rows[:, 3] == mid]
        data = _gather_payloads(self._buf, rows, width) if rows.shape[0] else np.zeros((0, width), np.uint8)
        return np.ascontiguousarray(data).view(dt).reshape(-1)

    def count(self, name: str) -> int:
        return int((self._rows[:, 3] == self._layout[name][2]).sum())
