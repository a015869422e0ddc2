"""Seeded damage to log files, for tests and ``benchmarks/damaged_logs.py``: what a flaky SD card, a logger's
retry, a careless concatenation or a bad cable does to a recording.

``mutate(data, kind, rng, suffix, fields)`` with ``kind`` one of ``KINDS``: ``flips`` (1-50 flipped bits),
``zeros`` (a run of 1-4096 zeroed bytes), ``truncate``, ``garbage`` (1 B-100 kB of random bytes inserted),
``duplicate`` (a chunk written twice), ``delete`` (a chunk missing), ``nonfinite`` (one float field of a dataflash
record set to inf, -inf or NaN; ``fields`` from ``float_fields``), ``lines`` (one garbled line per 1000 of a CAN
text log), ``mixed`` (two or three of the others).
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

KINDS = ("flips", "zeros", "truncate", "garbage", "duplicate", "delete", "nonfinite", "lines", "mixed")


def float_fields(path: Path) -> list:
    """(type, column, format char, record offsets, offset of the field in a record) for every float column (f, d)
    of every record type in a dataflash log, from its own FMT records."""
    from ..io.dataflash import DataflashLog

    df = DataflashLog(path)
    out = []
    for name, f in df.formats.items():
        if name in ("FMT", "FMTU", "MULT", "UNIT") or not f.columns:
            continue
        offs = df.offsets(name)
        if offs.size == 0:
            continue
        dt = f.dtype
        for k, c in enumerate(f.format):
            if c in "fd":
                col = dt.names[k]
                out.append((name, col, c, offs, 3 + dt.fields[col][1]))
    return out


def with_value(data: bytes, ofs: int, char: str, value: float) -> bytes:
    """``data`` with the float (``f``) or double (``d``) at ``ofs`` replaced by ``value``."""
    b = bytearray(data)
    b[ofs:ofs + (4 if char == "f" else 8)] = struct.pack("<f" if char == "f" else "<d", value)
    return bytes(b)


def duplicated(data: bytes, a: int, b: int) -> bytes:
    """Bytes a..b written twice, right after each other (cut anywhere: not on record boundaries)."""
    return data[:b] + data[a:b] + data[b:]


def mutate(data: bytes, kind: str, rng, suffix: str = ".bin", fields=()) -> bytes:
    n = len(data)
    if kind == "flips":
        b = bytearray(data)
        for pos in rng.integers(0, n, int(rng.integers(1, 51))):
            b[int(pos)] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if kind == "zeros":
        a = int(rng.integers(0, n))
        k = int(rng.integers(1, 4097))
        return data[:a] + bytes(min(k, n - a)) + data[a + k:]
    if kind == "truncate":
        return data[: int(rng.integers(n // 10, n))]
    if kind == "garbage":
        a = int(rng.integers(0, n))
        return data[:a] + rng.integers(0, 256, int(rng.integers(1, 100_001)), dtype=np.uint8).tobytes() + data[a:]
    if kind in ("duplicate", "delete"):
        a = int(rng.integers(0, n - 1))
        b = min(n, a + int(rng.integers(1, max(2, n // 4))))
        return duplicated(data, a, b) if kind == "duplicate" else data[:a] + data[b:]
    if kind == "nonfinite":
        if not fields:
            return mutate(data, "flips", rng, suffix, fields)
        _, _, c, offs, off = fields[int(rng.integers(len(fields)))]
        return with_value(data, int(offs[int(rng.integers(offs.size))]) + off, c,
                          [np.inf, -np.inf, np.nan][int(rng.integers(3))])
    if kind == "lines":
        if suffix != ".log":
            return mutate(data, "flips", rng, suffix, fields)
        lines = data.split(b"\n")
        for i in range(int(rng.integers(0, 1000)), len(lines), 1000):
            ln = lines[i]
            k = int(rng.integers(3))
            lines[i] = (ln.replace(b"#", b"#?", 1) if k == 0 else ln[: len(ln) // 2] if k == 1
                        else ln[:5] + b"\xff\xfe" + ln[5:])
        return b"\n".join(lines)
    if kind != "mixed":
        raise ValueError(f"unknown damage {kind!r} (one of {', '.join(KINDS)})")
    out = data
    for k in rng.choice([k for k in KINDS if k != "mixed"], int(rng.integers(2, 4)), replace=False):
        out = mutate(out, str(k), rng, suffix, fields)
    return out
