"""Which kind of log a file is, from its first bytes (a log named for another kind is read as what it is).

``sniff(path)`` -> ``"bin"`` (ArduPilot dataflash: a record header A3 95), ``"tlog"`` (MAVLink telemetry: an 8-byte
big-endian µs time stamp of this century, then a MAVLink 1 or 2 magic byte), ``"ulg"`` (PX4 ULog magic), ``"blf"``
(Vector BLF), ``"log"`` (candump -L text: ``(time) iface id#data``), ``"asc"`` (Vector ASC text), or None.
"""
from __future__ import annotations

from pathlib import Path

SUFFIX_KIND = {".bin": "bin", ".tlog": "tlog", ".ulg": "ulg", ".log": "log", ".asc": "asc", ".blf": "blf"}
KIND_NAME = {"bin": "an ArduPilot dataflash log", "tlog": "a MAVLink telemetry log", "ulg": "a PX4 ULog",
             "log": "a candump log", "asc": "a Vector ASC log", "blf": "a Vector BLF log"}
ACCEPTED = ".bin (dataflash), .tlog (telemetry), .ulg (PX4 ULog), .log / .asc / .blf (CAN)"
_US_2000, _US_2100 = 946_684_800 * 10 ** 6, 4_102_444_800 * 10 ** 6


def sniff(path) -> str | None:
    try:
        with open(path, "rb") as f:
            head = f.read(4096)
    except OSError:
        return None
    if head.startswith(b"ULog"):
        return "ulg"
    if head.startswith(b"LOGG"):
        return "blf"
    if head[:2] == b"\xa3\x95":
        return "bin"
    if len(head) >= 10 and head[8] in (0xFD, 0xFE) and _US_2000 <= int.from_bytes(head[:8], "big") <= _US_2100:
        return "tlog"
    text = head.decode("utf-8", errors="replace")
    first = next((ln.strip() for ln in text.splitlines() if ln.strip()), "")
    if first.startswith("(") and "#" in first:
        return "log"
    low = first.lower()
    if low.startswith(("date ", "base ", "//", "begin triggerblock")):
        return "asc"
    return None


def kind_of(path) -> tuple[str | None, str | None]:
    """(the kind to read the file as, a note when its name says otherwise)."""
    p = Path(path)
    named = SUFFIX_KIND.get(p.suffix.lower())
    found = sniff(p)
    if found is not None and found != named:
        return found, (f"{p.name} is named {p.suffix or 'without a suffix'} but is {KIND_NAME[found]}: read as one")
    return named, None
