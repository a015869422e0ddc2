"""The signing state file: the last MAVLink 2 signing timestamps, kept across restarts.

Why it exists: the specification's replay protection is per stream (system, component, link id): a packet whose
timestamp is not newer than its stream's last one is refused.  A service that starts with no memory accepts a new
stream whose first timestamp is at most one minute behind its own clock, so **packets captured less than a minute
ago can be replayed into a freshly started service that has no state file**.  With the state file, a restart
remembers every stream's last timestamp and refuses them.

Rules, because the path comes from a user (and the service may run as root):

* an existing path is used only if it is a regular file that is a signing state (it starts with ``MAGIC``; files
  of earlier versions, JSON with exactly ``local_ts`` and ``streams``, are read too).  Anything else (a directory,
  a device, a system file, an empty file) is refused with one line and never written;
* a state file that is ours but cannot be read (damaged, or made for another key) is an error that names the file
  and the remedy, ``--reset-signing-state`` (which starts it afresh, still only over a file of ours);
* it is written at start (so an unwritable place is an error before anything runs, not a silent loss), then every
  few seconds and at the end: to a new temporary file in the same directory (mode 0600), flushed, then renamed over
  the old one, so a crash leaves the old state or the new, never half a file.
"""
from __future__ import annotations

import hashlib
import json
import os
import stat
import tempfile
from pathlib import Path

from ..errors import MavAhrsError

MAGIC = '{"format": "mav-ahrs signing state"'
FORMAT = "mav-ahrs signing state"
MAX_BYTES = 1 << 20  # a state file is a few hundred bytes; a bigger one is not ours
LEGACY_KEYS = {"local_ts", "streams"}


def key_id(key: bytes) -> str:
    return hashlib.sha256(b"mav-ahrs" + key).hexdigest()[:16]


def default_path(key: bytes) -> Path:
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mav-ahrs" / "signing"
    return base / f"{key_id(key)}.json"


def _remedy(path: Path) -> str:
    return f"give another --signing-state path, or --reset-signing-state to start {path.name} afresh"


def load(path: Path, key: bytes, reset: bool = False) -> tuple[dict, int]:
    """(streams {(sys, comp, link): last timestamp}, local timestamp) from ``path``; ({}, 0) when it does not exist
    or ``reset``.  Raises ``MavAhrsError`` for a path that is not a signing state, or one that cannot be used."""
    try:
        st = os.stat(path)
    except FileNotFoundError:
        return {}, 0
    except OSError as e:
        raise MavAhrsError(f"--signing-state {path}: cannot be read ({e.strerror}): give a path you can write") \
            from None
    if stat.S_ISDIR(st.st_mode):
        raise MavAhrsError(f"--signing-state {path} is a directory: give a file path, e.g. {path / 'signing.json'}")
    if not stat.S_ISREG(st.st_mode):
        raise MavAhrsError(f"--signing-state {path} is not a regular file (a device or a pipe): refusing to use "
                           f"it; give a file path")
    if st.st_size > MAX_BYTES:
        raise MavAhrsError(f"--signing-state {path} is not a mav-ahrs signing state ({st.st_size} bytes): refusing "
                           f"to overwrite it; give another path")
    try:
        text = Path(path).read_bytes().decode("utf-8", errors="replace")
    except OSError as e:
        raise MavAhrsError(f"--signing-state {path}: cannot be read ({e.strerror}): give a path you can read and "
                           f"write") from None
    ours = text.startswith(MAGIC)
    try:
        data = json.loads(text)
    except ValueError:
        data = None
    legacy = isinstance(data, dict) and set(data) == LEGACY_KEYS
    if not (ours or legacy):
        raise MavAhrsError(f"--signing-state {path} exists and is not a mav-ahrs signing state: refusing to "
                           f"overwrite it; give another path (a new file, or one mav-ahrs wrote)")
    if reset:
        return {}, 0
    try:
        if not isinstance(data, dict):
            raise ValueError("not JSON")
        if ours and data.get("key") != key_id(key):
            raise ValueError("made for another signing key")
        streams = {}
        for k, v in data["streams"].items():
            parts = tuple(int(x) for x in k.split(","))
            if len(parts) != 3 or not all(0 <= x <= 255 for x in parts) or not 0 <= int(v) < 1 << 48:
                raise ValueError(f"stream {k}")
            streams[parts] = int(v)
        local_ts = int(data["local_ts"])
        if not 0 <= local_ts < 1 << 48:
            raise ValueError("local_ts")
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise MavAhrsError(f"--signing-state {path} is damaged ({e}): {_remedy(path)}") from None
    return streams, local_ts


def save(path: Path, key: bytes, streams: dict, local_ts: int) -> None:
    """Write the state atomically (temporary file in the same directory, mode 0600, fsync, rename).  Raises
    OSError; the caller decides whether that is fatal (at start) or a warning (later)."""
    path = Path(path)
    body = json.dumps({"format": FORMAT, "key": key_id(key), "local_ts": int(local_ts),
                       "streams": {",".join(map(str, k)): int(v) for k, v in streams.items()}})
    assert body.startswith(MAGIC)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)  # mode 0600
    try:
        with os.fdopen(fd, "w") as f:
            f.write(body)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def prepare(path: Path | None, key: bytes, reset: bool) -> tuple[Path, dict, int]:
    """At start: the path (the default one when None), its state, and a first write that proves the place is
    writable.  Every problem is a one-line ``MavAhrsError``."""
    explicit = path is not None
    path = Path(path) if explicit else default_path(key)
    streams, local_ts = load(path, key, reset)
    if not path.parent.is_dir():
        if explicit:
            raise MavAhrsError(f"--signing-state {path}: directory {path.parent} does not exist: create it, or give "
                               f"another path")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise MavAhrsError(f"signing state: cannot create {path.parent} ({e.strerror}): give --signing-state "
                               f"a writable path") from None
    return path, streams, local_ts


def save_or_fail(path: Path, key: bytes, streams: dict, local_ts: int) -> None:
    try:
        save(path, key, streams, local_ts)
    except OSError as e:
        raise MavAhrsError(f"--signing-state {path}: cannot be written ({e.strerror}): replay protection across "
                           f"restarts needs it; give a writable path") from None
