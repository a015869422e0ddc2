"""What the service sends on a stream link (serial, TCP), written without ever blocking the service.

pymavlink writes a serial port through pyserial's blocking ``write`` (it waits until the far end has taken every
byte) and a TCP socket with one non-blocking ``send`` whose short count it ignores.  So a serial link whose far end
stops reading — an autopilot's USB port that is busy, a flow-controlled UART, a terminal nobody reads — froze the
whole service once the kernel's 4 KiB output queue was full: no IMU sample read, no attitude sent, no stop on
SIGTERM (``tests/test_txqueue.py``).  And a full TCP send buffer cut a packet in the middle, which the ground station
then lost with the packet behind it.

Here every packet goes into a small queue of whole packets, written as far as the link takes it now (a
non-blocking ``os.write`` / ``send``) and the rest on the next write or wake-up (``flush``).  When the queue holds
more than ``TX_QUEUE_BYTES``, the oldest whole packets are dropped (stale attitude is worth less than fresh) and
counted (``LinkCounters.tx_dropped``, the run summary); a packet already begun is always finished, so the far end
only ever sees whole packets.  UDP links keep pymavlink's own write (a datagram is sent whole or not at all).
"""
from __future__ import annotations

import errno
import os
from collections import deque

TX_QUEUE_BYTES = 4096  # beyond the kernel's own output queue: ≈ 80 ATTITUDE_QUATERNION, 1.6 s at 50 Hz
_AGAIN = (errno.EAGAIN, errno.EWOULDBLOCK, errno.EINTR)


class TxQueue:
    """The outgoing side of one pymavlink stream link ``link`` (``mavserial``, ``mavtcp``, ``mavtcpin``):
    ``install`` makes ``link.write`` this queue's ``write``.  ``counters`` (anything with ``tx_dropped``) counts the
    packets dropped because the link did not take them."""

    def __init__(self, link, counters=None, cap_bytes: int = TX_QUEUE_BYTES):
        self.link = link
        self.counters = counters
        self.cap = cap_bytes
        self.q: deque = deque()  # whole packets; the first may be partly written (``head_off`` bytes of it)
        self.head_off = 0
        self.queued = 0  # bytes in ``q`` not yet written
        self._fallback = link.write  # pymavlink's own write: its handling of a link that failed
        self._serial = type(link).__name__ == "mavserial"
        if self._serial:
            try:
                os.set_blocking(link.port.fileno(), False)  # pyserial opens it so; made sure of
            except (AttributeError, OSError, ValueError):
                pass

    @classmethod
    def install(cls, link, counters=None) -> "TxQueue | None":
        """On a stream link: the queue, now ``link.write`` (and ``link.tx``); on anything else None, unchanged."""
        if type(link).__name__ not in ("mavserial", "mavtcp", "mavtcpin"):
            return None
        tx = cls(link, counters)
        link.write = tx.write
        link.tx = tx
        return tx

    def _raw(self, data) -> int:
        """Bytes of ``data`` the link takes now (0: none, its queue is full); raises OSError on a real failure."""
        if self._serial:
            return os.write(self.link.port.fileno(), data)
        sock = self.link.port
        if sock is None:  # tcpin without a ground station connected: nobody to send to (as pymavlink)
            return len(data)
        return sock.send(data)

    def write(self, buf) -> int:
        """Queue one whole packet and write what the link takes now; never waits."""
        b = bytes(buf)
        self.q.append(b)
        self.queued += len(b)
        self.flush()
        if self.queued > self.cap:
            self._drop_oldest()
        return len(b)

    def flush(self) -> None:
        """Write what is queued, as far as the link takes it now."""
        q = self.q
        while q:
            head = q[0]
            try:
                n = self._raw(memoryview(head)[self.head_off:])
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                if e.errno in _AGAIN:
                    return
                self._fail(e)
                return
            if n <= 0:
                return
            self.head_off += n
            self.queued -= n
            if self.head_off < len(head):
                return  # the link took part of it: the rest when it takes more
            q.popleft()
            self.head_off = 0

    def _drop_oldest(self) -> None:
        """Drop whole packets from the front (never the one begun, nor the newest) until within the cap."""
        q = self.q
        first = 1 if self.head_off > 0 else 0  # the oldest not begun
        while self.queued > self.cap and len(q) > first + 1:
            self.queued -= len(q[first])
            del q[first]
            self._count(1)

    def _fail(self, e: OSError) -> None:
        """The link failed (not merely full): what is queued is lost (counted).  On TCP, pymavlink's write is given
        the packet begun, to meet the same error and do what it does with a lost peer (tcpin: back to listening); a
        serial port's failure is the reader's to see (it reopens the link): pyserial's write would wait."""
        lost = len(self.q)
        head = self.q[0][self.head_off:] if self.q else b""
        self.q.clear()
        self.head_off = 0
        self.queued = 0
        if lost:
            self._count(lost)
        if self._serial or not head:
            return
        try:
            self._fallback(head)
        except Exception:  # pragma: no cover - pymavlink's writes catch their own
            pass

    def _count(self, k: int) -> None:
        if self.counters is not None:
            self.counters.tx_dropped += k
