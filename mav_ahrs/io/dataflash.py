"""ArduPilot dataflash (.bin) logs at memory speed: a compiled record scanner and a numpy structured decode.

A record is ``A3 95 <type>`` and a body whose length and layout the log's own FMT records give (FMT is type 128,
89 bytes, defined by the format itself).  ``DataflashLog``:

* maps the file (``np.memmap``: a 1 GB log is paged by the OS, never held), and scans it once with a numba loop
  that learns the lengths from FMT as it goes and keeps the offsets of the wanted types only;
* decodes each wanted type in one step (its records gathered into an ``(N, len)`` byte array, viewed with a numpy
  structured dtype built from the FMT format string), and applies the format's own scale the way pymavlink does
  (``c C e E`` x0.01, ``L`` x1e-7); FMTU / MULT / UNIT give each column's unit and multiplier (metadata only, as in
  pymavlink);
* **resyncs on damage**: a record is taken only if the next record's header follows it (one of its two bytes at
  least, so a single flipped bit there does not cost the record before it); otherwise the scanner steps one byte
  and looks for the next header.  Unknown types, unusable FMT records and later FMT records that redefine a type's
  length are skipped; an FMT whose length byte disagrees with its (whole) format string takes the format string's
  length (``_fmt_length``).  ``skipped_bytes``
  counts what was passed over (not a last record cut short by the end of the file).  Nothing can make it loop: every step moves forward by at least one byte.

pymavlink's ``DFReader`` stays the reference: ``tests/test_readers.py`` decodes every committed and shared log both
ways and asserts equal values.
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core._jit import njit

HEAD1, HEAD2 = 0xA3, 0x95
FMT_TYPE, FMT_LEN = 128, 89

# format character -> (numpy dtype, scale) as pymavlink's DFReader.FORMAT_TO_STRUCT
FORMAT_TYPES = {
    "a": ("<i2", 32), "b": ("<i1", None), "B": ("<u1", None), "g": ("<f2", None), "h": ("<i2", None),
    "H": ("<u2", None), "i": ("<i4", None), "I": ("<u4", None), "f": ("<f4", None), "n": ("S4", None),
    "N": ("S16", None), "Z": ("S64", None), "c": ("<i2", 0.01), "C": ("<u2", 0.01), "e": ("<i4", 0.01),
    "E": ("<u4", 0.01), "L": ("<i4", 1e-7), "d": ("<f8", None), "M": ("<i1", None), "q": ("<i8", None),
    "Q": ("<u8", None),
}
_SIZE = {c: (2 * 32 if c == "a" else np.dtype(t).itemsize) for c, (t, _) in FORMAT_TYPES.items()}
_SIZE_TABLE = np.zeros(256, dtype=np.int64)  # byte -> field size; 0 = not a format character
for _c, _s in _SIZE.items():
    _SIZE_TABLE[ord(_c)] = _s
ALWAYS = ("FMT", "FMTU", "MULT", "UNIT")  # decoded whatever is asked for (units and multipliers)


@njit
def _fmt_length(buf, ofs, size_table):
    """The record length an FMT record at ``ofs`` defines, or -1 when it is unusable.  The length byte must equal
    3 + the sizes of the format characters (STRT has none); when it does not but the format string is whole (valid
    characters, as many as the column names), the format string wins: one damaged length byte (a zeroed one hangs
    pymavlink) does not cost the type."""
    length = np.int64(buf[ofs + 4])
    total = 3
    nchar = 0
    for k in range(16):
        ch = buf[ofs + 9 + k]
        if ch == 0:
            break
        s = size_table[ch]
        if s == 0:
            return -1
        total += s
        nchar += 1
    if total == length:
        return length
    if total > 255:
        return -1
    ncol = 0
    empty = True
    for k in range(64):
        ch = buf[ofs + 25 + k]
        if ch == 0:
            break
        empty = False
        if ch == 44:  # ','
            ncol += 1
    if not empty:
        ncol += 1
    return total if ncol == nchar and nchar > 0 else -1


@njit
def _scan(buf, wanted_names, want_all, size_table, out_ofs, out_type, fill):
    """Walk the records.  ``wanted_names``: (K, 4) uint8 names (``want_all``: every type); ``fill``: write the
    wanted records' offsets and types into ``out_ofs`` / ``out_type`` (else only count).  Returns (records kept, wanted kept, skipped bytes,
    FMT records ignored, lengths[256], fmt_ofs[256])."""
    n = buf.size
    lengths = np.full(256, -1, dtype=np.int64)
    lengths[FMT_TYPE] = FMT_LEN
    fmt_ofs = np.full(256, -1, dtype=np.int64)
    wanted = np.zeros(256, dtype=np.bool_)
    ofs = 0
    kept = 0
    nw = 0
    skipped = 0
    bad_fmt = 0
    good_end = 0  # where the last record taken ends
    skipped_then = 0
    while ofs + 3 <= n:
        if buf[ofs] != HEAD1 or buf[ofs + 1] != HEAD2:
            ofs += 1
            skipped += 1
            continue
        t = buf[ofs + 2]
        ln = lengths[t]
        if ln <= 0 or ofs + ln > n:
            ofs += 1
            skipped += 1
            continue
        nxt = ofs + ln
        # the next record's header follows (or the file ends): a record whose type byte was damaged has the wrong
        # length and fails here
        if nxt + 2 <= n and buf[nxt] != HEAD1 and buf[nxt + 1] != HEAD2:
            ofs += 1
            skipped += 1
            continue
        if t == FMT_TYPE:
            ft = buf[ofs + 3]
            fl = _fmt_length(buf, ofs, size_table)
            if fl < 0 or fl != buf[ofs + 4]:
                bad_fmt += 1  # unusable, or its length byte was repaired from the format string
            if fl < 0:
                pass
            elif lengths[ft] == -1:
                lengths[ft] = fl
                fmt_ofs[ft] = ofs
                for k in range(wanted_names.shape[0]):
                    same = True
                    for j in range(4):
                        if buf[ofs + 5 + j] != wanted_names[k, j]:
                            same = False
                            break
                    if same:
                        wanted[ft] = True
            elif lengths[ft] != fl:
                bad_fmt += 1  # a later FMT that changes a type's length: the first definition stands
        if want_all or wanted[t] or t == FMT_TYPE:
            if fill:
                out_ofs[nw] = ofs
                out_type[nw] = t
            nw += 1
        kept += 1
        ofs = nxt
        good_end = ofs
        skipped_then = skipped
    if n - good_end < 256:  # a log cut short in its last record (power off): not damage
        return kept, nw, skipped_then, bad_fmt, lengths, fmt_ofs
    return kept, nw, skipped + max(n - ofs, 0), bad_fmt, lengths, fmt_ofs


@njit
def _gather(buf, offsets, start, width):
    """The bytes ``[ofs + start, ofs + start + width)`` of each record, as one (N, width) array."""
    out = np.empty((offsets.size, width), dtype=np.uint8)
    for i in range(offsets.size):
        o = offsets[i] + start
        for j in range(width):
            out[i, j] = buf[o + j]
    return out


def _cstr(b: bytes) -> str:
    return b.split(b"\x00", 1)[0].decode("ascii", errors="replace")


@dataclass
class Format:
    """One FMT record: the type's id, name, length (with the 3 header bytes), format characters and columns."""

    type_id: int
    name: str
    length: int
    format: str
    columns: list
    units: dict = field(default_factory=dict)  # column -> unit label (FMTU + UNIT; ``DataflashLog.units``)
    multipliers: dict = field(default_factory=dict)  # column -> multiplier (FMTU + MULT; metadata, as pymavlink)

    @property
    def dtype(self) -> np.dtype:
        return _format_dtype(self.format, tuple(self.columns))


@functools.lru_cache(maxsize=4096)
def _format_dtype(fmt: str, columns: tuple) -> np.dtype:
    """The packed little-endian structured dtype of an FMT format (shared by every log of the same firmware)."""
    names, types = [], []
    for k, c in enumerate(fmt):
        t, n = FORMAT_TYPES[c]
        name = columns[k] if k < len(columns) and columns[k] else f"_{k}"
        if name in names:
            name = f"{name}_{k}"
        names.append(name)
        types.append((t, (n,)) if c == "a" else t)
    return np.dtype({"names": names, "formats": types})


class DataflashLog:
    """The records of the wanted message types of one .bin file (see the module docstring).

    ``log.columns("IMU")`` -> {column: array}; ``log.formats`` -> {name: Format}; ``log.skipped_bytes``."""

    def __init__(self, path: str | os.PathLike, types=None, progress=None):
        self.path = Path(path)
        size = self.path.stat().st_size
        self._buf = np.memmap(self.path, dtype=np.uint8, mode="r") if size else np.zeros(0, np.uint8)
        names = tuple(types) if types is not None else ()
        want = list(ALWAYS) + [n for n in names if n not in ALWAYS]
        wanted = np.zeros((len(want), 4), dtype=np.uint8)
        for k, nm in enumerate(want):
            b = nm.encode()[:4]
            wanted[k, : len(b)] = np.frombuffer(b, np.uint8)
        want_all = types is None
        none_o, none_t = np.zeros(0, np.int64), np.zeros(0, np.uint8)
        _, nw, _, _, _, _ = _scan(self._buf, wanted, want_all, _SIZE_TABLE, none_o, none_t, False)  # count
        ofs, typ = np.empty(nw, np.int64), np.empty(nw, np.uint8)
        kept, nw, self.skipped_bytes, self.bad_formats, lengths, fmt_ofs = _scan(
            self._buf, wanted, want_all, _SIZE_TABLE, ofs, typ, True)
        if progress is not None:
            progress(1.0)
        self.n_records = int(kept)
        self._ofs, self._typ = ofs[:nw], typ[:nw]
        self._order = np.argsort(self._typ, kind="stable")  # each type's records, in file order
        self._bounds = np.searchsorted(self._typ[self._order], np.arange(257))
        self._lengths = lengths
        self.formats: dict[str, Format] = {}
        self._by_id: dict[int, Format] = {}
        for t in range(256):
            o = int(fmt_ofs[t])
            if o < 0 or t == FMT_TYPE:
                continue
            body = bytes(self._buf[o + 3: o + FMT_LEN])
            f = Format(body[0], _cstr(body[2:6]), int(lengths[t]), _cstr(body[6:22]), _cstr(body[22:86]).split(","))
            if f.columns == [""]:
                f.columns = []
            self._by_id[t] = f
            self.formats.setdefault(f.name, f)
        self.formats["FMT"] = Format(FMT_TYPE, "FMT", FMT_LEN, "BBnNZ", ["Type", "Length", "Name", "Format",
                                                                          "Columns"])
        self._by_id[FMT_TYPE] = self.formats["FMT"]
        self._units_done = False

    # ------------------------------------------------------------------ decode
    def raw(self, name: str) -> np.ndarray:
        """The records of one type as a structured array (unscaled, as stored)."""
        f = self.formats.get(name)
        if f is None:
            return np.zeros(0, dtype=np.dtype([]))
        offs = self.offsets(name)
        if f.length == 3:  # a record with no fields (STRT)
            return np.zeros(offs.size, dtype=f.dtype)
        data = _gather(self._buf, offs, 3, f.length - 3) if offs.size else np.zeros((0, f.length - 3), np.uint8)
        return np.ascontiguousarray(data).view(f.dtype).reshape(-1)

    def field(self, name: str, column: str) -> np.ndarray:
        """One column of one type as stored (unscaled), gathered straight from the file: contiguous and aligned,
        without decoding the rest of the record (the replay's hot path)."""
        f = self.formats[name]
        dt = f.dtype
        ftype, off = dt.fields[column][:2]
        offs = self.offsets(name)
        data = _gather(self._buf, offs, 3 + off, ftype.itemsize) if offs.size else np.zeros((0, ftype.itemsize),
                                                                                           np.uint8)
        return data.view(ftype).reshape((offs.size,) + ftype.shape)

    def offsets(self, name: str) -> np.ndarray:
        """File offsets of one type's records, ascending."""
        f = self.formats.get(name)
        if f is None:
            return np.zeros(0, np.int64)
        return self._ofs[self._order[self._bounds[f.type_id]:self._bounds[f.type_id + 1]]]

    def columns(self, name: str) -> dict:
        """{column: array} for one message type, scaled as pymavlink scales it (float64 for scaled columns,
        ``str`` arrays for text)."""
        f = self.formats.get(name)
        if f is None:
            return {}
        rec = self.raw(name)
        out = {}
        for k, c in enumerate(self.format_chars(name)):
            col = rec.dtype.names[k]
            v = rec[col]
            scale = FORMAT_TYPES[c][1]
            if c in "nNZ":
                v = np.array([_cstr(x) for x in v.tolist()], dtype=object)
            elif c != "a" and scale is not None:
                v = v.astype(np.float64) / (1.0 / scale)  # divide, as pymavlink does (exact for 1e2, 1e7)
            out[col] = v
        return out

    def format_chars(self, name: str) -> str:
        return self.formats[name].format

    def count(self, name: str) -> int:
        f = self.formats.get(name)
        return int(self._bounds[f.type_id + 1] - self._bounds[f.type_id]) if f is not None else 0

    def units(self, name: str) -> tuple[dict, dict]:
        """({column: unit}, {column: multiplier}) of a type, from FMTU / UNIT / MULT (decoded on first use)."""
        if not self._units_done:
            self._units()
            self._units_done = True
        f = self.formats[name]
        return f.units, f.multipliers

    def _units(self) -> None:
        """FMTU (FmtType, UnitIds, MultIds) with UNIT / MULT -> each Format's units and multipliers."""
        if "FMTU" not in self.formats:
            return
        units = {}
        if "UNIT" in self.formats:
            u = self.columns("UNIT")
            units = {chr(int(i) & 0xFF): lab for i, lab in zip(u.get("Id", []), u.get("Label", []))}
        mults = {}
        if "MULT" in self.formats:
            m = self.columns("MULT")
            mults = {chr(int(i) & 0xFF): float("%.7g" % v) for i, v in zip(m.get("Id", []), m.get("Mult", []))}
        fu = self.columns("FMTU")
        for ft, uids, mids in zip(fu.get("FmtType", []), fu.get("UnitIds", []), fu.get("MultIds", [])):
            f = self._by_id.get(int(ft))
            if f is None:
                continue
            for k, col in enumerate(f.columns):
                if k < len(uids) and uids[k] in units:
                    f.units[col] = units[uids[k]]
                if k < len(mids) and mids[k] in mults:
                    f.multipliers[col] = mults[mids[k]]
