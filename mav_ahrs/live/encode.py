"""The service's hot outgoing messages (ATTITUDE_QUATERNION, NAMED_VALUE_FLOAT) packed here, not by pymavlink.

pymavlink builds a message object, a header object and a CRC object per packet (≈ 7 µs per ATTITUDE_QUATERNION on
the development machine, more than the filter's update); here the payload is one ``struct.pack`` made once per
message and packed per link.  The bytes are pymavlink's, byte for byte (``tests/test_wire.py``): MAVLink 2, the
payload's trailing zero bytes truncated, CRC-16/MCRF4XX with the message's CRC_EXTRA, and when the link signs
(``mav.signing.sign_outgoing``) the 13-byte signature of the MAVLink 2 specification: link id, 48-bit timestamp,
the first 6 bytes of SHA-256(secret key + packet).  Layouts and CRC_EXTRA come from pymavlink's ardupilotmega
dialect; the link's sequence number, ids and signing timestamp move exactly as ``MAVLink.send`` moves them.
"""
from __future__ import annotations

import hashlib
import struct

from .wire import _crc16

MAVLINK_IFLAG_SIGNED = 0x01
_HEADER = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_SIG_HEAD = struct.Struct("<BQ")


def _layout(name: str, wire_order: tuple):
    from ..io.mavconn import mavutil

    cls = next(c for c in mavutil().mavlink.mavlink_map.values() if c.msgname == name)
    if tuple(cls.ordered_fieldnames) != wire_order:  # pragma: no cover - a dialect that moved its fields
        raise RuntimeError(f"{name}: pymavlink's wire order {cls.ordered_fieldnames} is not {wire_order}")
    return cls.id, cls.crc_extra, cls.unpacker


_ATT_ID, _ATT_EXTRA, _ATT = _layout("ATTITUDE_QUATERNION", ("time_boot_ms", "q1", "q2", "q3", "q4", "rollspeed",
                                                          "pitchspeed", "yawspeed", "repr_offset_q"))
_NVF_ID, _NVF_EXTRA, _NVF = _layout("NAMED_VALUE_FLOAT", ("time_boot_ms", "value", "name"))


class Outgoing:
    """One message's payload, packed for each link by ``send(mav)`` (its seq, system/component ids, signing)."""

    __slots__ = ("name", "msgid", "extra", "payload")

    def __init__(self, name: str, msgid: int, extra: int, payload: bytes):
        self.name, self.msgid, self.extra, self.payload = name, msgid, extra, payload

    def get_type(self) -> str:
        return self.name

    def pack(self, mav) -> bytes:
        """The packet as ``mav`` (a pymavlink ``MAVLink`` object) would pack it now; moves its signing timestamp."""
        p = self.payload.rstrip(b"\x00") or self.payload[:1]  # MAVLink 2 truncation (at least one byte)
        sign = mav.signing.sign_outgoing
        mid = self.msgid
        buf = _HEADER.pack(253, len(p), MAVLINK_IFLAG_SIGNED if sign else 0, 0, mav.seq, mav.srcSystem,
                           mav.srcComponent, mid & 0xFFFF, mid >> 16) + p
        buf += _CRC.pack(_crc16(buf[1:] + bytes((self.extra,))))
        if sign:
            s = mav.signing
            buf += _SIG_HEAD.pack(s.link_id, s.timestamp)[:7]
            buf += hashlib.sha256(s.secret_key + buf).digest()[:6]
            s.timestamp += 1
        return buf

    def send(self, mav) -> None:
        """What ``MAVLink.send`` does with a pymavlink message: pack, write to the link, count, next seq."""
        buf = self.pack(mav)
        mav.file.write(buf)
        mav.seq = (mav.seq + 1) % 256
        mav.total_packets_sent += 1
        mav.total_bytes_sent += len(buf)


def attitude_quaternion(time_boot_ms: int, q, rate_rad_s) -> Outgoing:
    """ATTITUDE_QUATERNION: q = (w, x, y, z) body → NED, body rates rad/s; repr_offset_q zero (none)."""
    return Outgoing("ATTITUDE_QUATERNION", _ATT_ID, _ATT_EXTRA,
                    _ATT.pack(time_boot_ms & 0xFFFFFFFF, float(q[0]), float(q[1]), float(q[2]), float(q[3]),
                              float(rate_rad_s[0]), float(rate_rad_s[1]), float(rate_rad_s[2]), 0.0, 0.0, 0.0, 0.0))


def named_value_float(time_boot_ms: int, name: bytes, value: float) -> Outgoing:
    """NAMED_VALUE_FLOAT: ``name`` at most 10 bytes (NUL-padded on the wire)."""
    return Outgoing("NAMED_VALUE_FLOAT", _NVF_ID, _NVF_EXTRA, _NVF.pack(time_boot_ms & 0xFFFFFFFF, float(value),
                                                                        name[:10]))
