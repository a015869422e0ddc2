"""Writers for real ArduPilot log formats: dataflash (.bin) and MAVLink telemetry logs (.tlog).

Dataflash records are ``A3 95 <type> <payload>`` with the payload laid out by a preceding FMT record (type 128:
Type B, Length B, Name char[4], Format char[16], Columns char[64]); pymavlink's DFReader and mavlogdump read them.
A tlog is a sequence of (8-byte big-endian µs wall-clock timestamp, MAVLink packet).
"""
from __future__ import annotations

import struct
from pathlib import Path

# dataflash format characters -> struct codes (subset used here, as in ArduPilot's AP_Logger)
_DF_CODES = {"B": "B", "b": "b", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d", "Q": "Q", "q": "q",
             "n": "4s", "N": "16s", "Z": "64s", "L": "i", "c": "h", "C": "H", "e": "i", "E": "I", "M": "b"}
HEAD = b"\xa3\x95"


class _BinaryFile:
    """A binary output file usable as a context manager."""

    def __init__(self, path: str | Path):
        self.f = open(path, "wb")

    def close(self) -> None:
        self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class DataflashWriter(_BinaryFile):
    """Minimal AP_Logger-compatible writer: declare formats, then write records."""

    def __init__(self, path: str | Path):
        super().__init__(path)
        self.formats: dict[str, tuple[int, struct.Struct]] = {}
        self._next_type = 129
        fmt_struct = struct.Struct("<BB4s16s64s")
        self.formats["FMT"] = (128, fmt_struct)
        self._write_fmt(128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns", 3 + fmt_struct.size)

    def _write_fmt(self, type_id: int, name: str, fmt: str, columns: str, length: int) -> None:
        body = struct.pack("<BB4s16s64s", type_id, length, name.encode(), fmt.encode(), columns.encode())
        self.f.write(HEAD + bytes([128]) + body)

    def add_format(self, name: str, fmt: str, columns: str, type_id: int | None = None) -> None:
        if type_id is None:
            type_id = self._next_type
            self._next_type += 1
        st = struct.Struct("<" + "".join(_DF_CODES[c] for c in fmt))
        assert len(columns.split(",")) == len(fmt), (name, fmt, columns)
        self.formats[name] = (type_id, st)
        self._write_fmt(type_id, name, fmt, columns, 3 + st.size)

    def write(self, name: str, *values) -> None:
        type_id, st = self.formats[name]
        vals = [v.encode() if isinstance(v, str) else v for v in values]
        self.f.write(HEAD + bytes([type_id]) + st.pack(*vals))


class TlogWriter(_BinaryFile):
    """Write MAVLink 2 packets with tlog timestamps (pymavlink's own encoder)."""

    def __init__(self, path: str | Path, system_id: int = 1, component_id: int = 1):
        from pymavlink.dialects.v20 import ardupilotmega as mavlink2

        super().__init__(path)
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mavlink = mavlink2

    def write(self, msg, wall_time_s: float) -> None:
        buf = msg.pack(self.mav)
        self.f.write(struct.pack(">Q", int(round(wall_time_s * 1e6))) + buf)
