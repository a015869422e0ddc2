"""MAVLink links of the live service: opening them (one-line errors) and MAVLink 2 signing."""
from __future__ import annotations

import hashlib
from pathlib import Path

from ..errors import MavAhrsError
from .txqueue import TxQueue

GCS_SYSTEM_ID = 255  # our source system until the autopilot is known (then we take its system id)
RECEIVE_BUFFER_BYTES = 4 << 20  # asked for on a UDP or TCP link's socket (the kernel caps it at net.core.rmem_max)


def signing_key(key_file: str = "", passphrase: str = "") -> bytes | None:
    """The 32-byte MAVLink 2 key: from a key file (32 raw bytes or 64 hex digits) or SHA-256 of a passphrase."""
    if key_file:
        p = Path(key_file)
        try:
            raw = p.read_bytes()
        except OSError as e:
            raise MavAhrsError(f"signing key file {p}: {e.strerror}: give a readable 32-byte key file") from None
        text = raw.strip()
        if len(raw) == 32:
            return raw
        try:
            key = bytes.fromhex(text.decode())
        except (ValueError, UnicodeDecodeError):
            key = b""
        if len(key) != 32:
            raise MavAhrsError(f"signing key file {p}: expected 32 raw bytes or 64 hex digits, got {len(raw)} bytes")
        return key
    if passphrase:
        return hashlib.sha256(passphrase.encode("utf-8")).digest()
    return None


LINK_FORMS = ("udpin:HOST:PORT", "udpout:HOST:PORT", "tcp:HOST:PORT", "tcpin:HOST:PORT", "/dev/ttyACM0,921600")


def check_link_string(conn: str, role: str) -> None:
    """The connection string's shape, before pymavlink sees it (its errors are Python's, not a sentence)."""
    forms = ", ".join(LINK_FORMS)
    kind, sep, rest = conn.partition(":")
    if conn.startswith("/dev/") or conn.upper().startswith("COM"):
        dev, _, baud = conn.partition(",")
        if baud and not baud.isdigit():
            raise MavAhrsError(f"{role} {conn}: the baud rate '{baud}' is not a number (e.g. {dev},921600)")
        return
    if kind in ("udp", "udpin", "udpout", "udpbcast", "tcp", "tcpin"):
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise MavAhrsError(f"{role} {conn}: expected {kind}:HOST:PORT with a port 1-65535 (forms: {forms})")
        return
    raise MavAhrsError(f"{role} {conn}: not a connection string mav-ahrs knows (forms: {forms})")


def open_link(conn: str, role: str, component_id: int, key: bytes | None, allow_unsigned: bool, retries: int = 2,
              counters=None):
    """Open a pymavlink connection; failures become one-line errors (exit 2).  A TCP client tries ``retries``
    times, 1 s apart (1: once, without waiting).  pymavlink's own reconnect (``autoreconnect``) is off: it would
    block the service's loop for seconds inside a read or a write; the service reopens a lost link itself
    (``live/sources.py``).  A serial or TCP link writes through a ``txqueue.TxQueue`` (never blocks; what the link
    does not take is dropped whole and counted in ``counters.tx_dropped``)."""
    check_link_string(conn, role)
    from ..io.mavconn import mavutil
    from .wire import exclusive_bind_check

    busy = exclusive_bind_check(conn)
    if busy is not None:
        raise MavAhrsError(f"cannot open {role} {conn}: {busy}: another program (MAVProxy, mavlink-router, a second "
                           f"mav-ahrs) holds the port: stop it or pick another")
    import contextlib
    import io

    try:
        with contextlib.redirect_stdout(io.StringIO()):  # pymavlink prints "... sleeping" between its retries
            m = mavutil().mavlink_connection(conn, source_system=GCS_SYSTEM_ID, source_component=component_id,
                                           robust_parsing=True, autoreconnect=False, retries=retries)
    except ImportError as e:
        raise MavAhrsError(f"{role} {conn}: {e}: install pyserial for serial links (pip install pyserial)") from None
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        low = reason.lower()
        hint = ("another program (MAVProxy, mavlink-router, a second mav-ahrs) holds the port: stop it or pick "
                "another" if "in use" in low else
                "nothing listens there: start the autopilot (or mavlink-router) first, or check the port"
                if "refused" in low else "check the connection string, device and permissions")
        raise MavAhrsError(f"cannot open {role} {conn}: {reason}: {hint}") from None
    except Exception as e:  # serial.SerialException and friends
        raise MavAhrsError(f"cannot open {role} {conn}: {e}: check the device and permissions") from None
    _large_receive_buffer(m)
    TxQueue.install(m, counters)
    if hasattr(m, "destination_addr"):  # a TCP client: pymavlink prints (on stdout) each write to a closed peer;
        m.handle_disconnect = lambda: None  # the service's reader sees the loss on its next read and reopens
    if key is not None:
        m.setup_signing(key, sign_outgoing=True,
                        allow_unsigned_callback=(lambda mav, msg_id: True) if allow_unsigned else None)
    return m


def _large_receive_buffer(m) -> None:
    """Ask the kernel for a large receive buffer on a UDP or TCP link (a serial port has its own): the service
    wakes once per attitude period, and a busy companion computer can stall it longer; with Linux's default
    (212 kB, a few hundred datagrams) a burst or a flood of other traffic makes the kernel drop the autopilot's
    datagrams meanwhile.  Best effort: the kernel caps it at net.core.rmem_max, and a refusal is not an error."""
    import socket

    sock = getattr(m, "port", None)
    if not isinstance(sock, socket.socket):
        return
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECEIVE_BUFFER_BYTES)
    except OSError:
        pass
