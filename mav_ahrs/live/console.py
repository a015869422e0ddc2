"""The live service's own output: lines that can never stall the estimator loop, and never flood.

* ``Console``: lines go to a bounded queue; a writer thread puts them on the file descriptor.  When nobody reads
  the pipe (``mav-ahrs run | something-stuck``) the writer blocks, not the loop: once the queue is full, further
  lines are dropped and counted, and the summary says how many.
* ``LineLimiter``: a message of the same kind (its text with the numbers taken out) is printed at most once per
  ``interval_s``; the next one printed says how many were held back.  A hostile or broken autopilot sending a bad
  parameter 30 times a second costs one line per kind every few seconds, not 85 lines a second.  Status lines and
  the summary are not limited (they are periodic by the user's choice).
"""
from __future__ import annotations

import os
import queue
import re
import threading
import time

QUEUE_LINES = 2000  # lines waiting for the writer before new ones are dropped
REPEAT_INTERVAL_S = 5.0
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")


class Console:
    """Non-blocking line output on ``fd`` (see the module docstring)."""

    def __init__(self, fd: int = 1, max_lines: int = QUEUE_LINES):
        self.fd = fd
        self.q: queue.Queue = queue.Queue(maxsize=max_lines)
        self.dropped = 0
        self.broken = False  # the reader went away (EPIPE): lines are dropped from then on
        self._thread = threading.Thread(target=self._run, name="mav-ahrs console", daemon=True)
        self._thread.start()

    def line(self, text: str) -> None:
        try:
            self.q.put_nowait(text + "\n")
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        while True:
            s = self.q.get()
            if s is None:
                return
            if self.broken:
                continue
            data = s.encode("utf-8", errors="replace")
            try:
                while data:
                    n = os.write(self.fd, data)
                    data = data[n:]
            except OSError:  # EPIPE (the reader closed), EBADF: nothing more can be shown
                self.broken = True

    def close(self, timeout_s: float = 1.0) -> bool:
        """Let the writer finish what is queued, waiting at most ``timeout_s``; whether it did."""
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.q.put_nowait(None)
                break
            except queue.Full:
                if time.monotonic() >= deadline:
                    return False
                time.sleep(0.01)
        self._thread.join(max(0.0, deadline - time.monotonic()))
        return not self._thread.is_alive()


class LineLimiter:
    """At most one line per kind per ``interval_s`` (see the module docstring)."""

    def __init__(self, out, interval_s: float = REPEAT_INTERVAL_S, clock=time.monotonic):
        self.out = out
        self.interval_s = interval_s
        self.clock = clock
        self.kinds: dict = {}  # kind -> [time last printed, held back since]
        self.held_back = 0

    def __call__(self, text: str) -> None:
        kind = _NUMBER.sub("#", text)[:80]
        now = self.clock()
        k = self.kinds.get(kind)
        if k is not None and now - k[0] < self.interval_s:
            k[1] += 1
            self.held_back += 1
            return
        if k is not None and k[1]:
            text += f" (and {k[1]} more like it in the last {now - k[0]:.0f} s)"
        self.kinds[kind] = [now, 0]
        if len(self.kinds) > 10_000:  # endless distinct kinds (numbers inside words): forget the oldest half
            for key in sorted(self.kinds, key=lambda x: self.kinds[x][0])[:5_000]:
                del self.kinds[key]
        self.out(text)
