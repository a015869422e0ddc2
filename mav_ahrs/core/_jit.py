"""Optional numba compilation of the hot path.

The kernel is written in a subset of Python that numba compiles (scalars, float64 arrays, loops).  When numba is
missing, or ``MAV_AHRS_NO_NUMBA=1`` is set, the very same functions run as plain Python: identical results, only
slower (about 1000x).  ``JIT_ENABLED`` tells which one is in use.

Compiled with NumPy's error model: a division by zero gives inf or NaN (which ``covariance.finite`` turns into a
re-initialisation from the sensors) rather than a Python exception from inside the kernel, and numba need not
test every divisor.  Plain Python would raise there instead; no input reaches such a division (the kernel's guards
come first), so the two still agree on everything the tests and the logs exercise.
"""
from __future__ import annotations

import os

def _cache_dir_for_sources() -> None:
    """numba's on-disk cache notices edits to a function's own file only, not to the modules it calls (an edit of
    adaptive.py would leave akf.run_batch compiled from the old one, one of io/tlogfile.py live.wire's scan).  Key
    the cache directory by a hash of every package source that compiles (``@njit``; 28 files, 5 ms) instead, unless
    NUMBA_CACHE_DIR is set already.  numba reads that variable when it is imported: when a script imported it before
    us, its config is set too (else its cache went to ``__pycache__``, with the stale-callee problem)."""
    import sys

    if "NUMBA_CACHE_DIR" in os.environ:
        return
    import hashlib
    from pathlib import Path

    package = Path(__file__).resolve().parent.parent
    h = hashlib.sha1()
    for f in sorted(package.rglob("*.py")):
        b = f.read_bytes()
        if b"@njit" in b:
            h.update(f.relative_to(package).as_posix().encode())
            h.update(b)
    base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mav-ahrs" / "numba"
    try:
        d = base / h.hexdigest()[:16]
        d.mkdir(parents=True, exist_ok=True)
        os.environ["NUMBA_CACHE_DIR"] = str(d)
    except OSError:  # pragma: no cover - a read-only home: numba falls back to __pycache__
        return
    if "numba" in sys.modules:  # imported before us: its config has read the environment already
        sys.modules["numba"].config.CACHE_DIR = str(d)


JIT_ENABLED = False
if os.environ.get("MAV_AHRS_NO_NUMBA", "") not in ("1", "true", "yes"):
    _cache_dir_for_sources()
    try:
        import numba as _numba

        JIT_ENABLED = True
    except ImportError:  # pragma: no cover - depends on the machine
        _numba = None


def cache_is_cold() -> bool:
    """True when numba will compile the kernels on this run (no cached machine code yet: a first run, or the
    kernel sources changed): about a minute on a 2-core machine (55 s here)."""
    if not JIT_ENABLED:
        return False
    from pathlib import Path

    d = os.environ.get("NUMBA_CACHE_DIR")
    if not d:
        return False
    try:
        return not any(Path(d).rglob("akf*.nbi"))
    except OSError:
        return False


class _LazyCache:
    """numba's on-disk ``FunctionCache`` of one function, made when the dispatcher first needs it.  Making one checks
    that the cache directory is writable by creating a temporary file there (about 0.7 ms): done at import for each
    of the kernel's 125 functions, that was 0.09 s of every command's start, though a run calls a dozen of them from
    Python and loads only those (the others are compiled into their callers' machine code).  The dispatcher uses
    its cache through these four members (numba 0.68's ``Dispatcher``); where it has no ``_cache``, ``njit`` lets
    numba make its own."""

    def __init__(self, py_func):
        self._py_func = py_func
        self._real = None

    def _get(self):
        if self._real is None:
            from numba.core.caching import FunctionCache

            self._real = FunctionCache(self._py_func)
        return self._real

    def load_overload(self, sig, target_context):
        """numba's own ``load_overload`` first refreshes the target context: it imports and installs every
        implementation registry numba has (258 here, 0.2-0.3 s of every command's start), so that a compile would find
        them.  Loading cached machine code needs none of that, only numba's runtime (NRT) for the functions that
        allocate.  A compile still refreshes on its own (``CompilerBase``), as does a lowering that misses an
        implementation (``BaseContext.get_function``)."""
        real = self._get()
        load = getattr(real, "_load_overload", None)
        guard = getattr(real, "_guard_against_spurious_io_errors", None)
        if load is None or guard is None:  # pragma: no cover - another numba: its own way
            return real.load_overload(sig, target_context)
        from numba.core.runtime import rtsys

        rtsys.initialize(target_context)
        with guard():
            return load(sig, target_context)
        return None  # pragma: no cover - the guard swallowed an I/O error: compile instead

    def save_overload(self, sig, data):
        return self._get().save_overload(sig, data)

    def flush(self):
        if self._real is not None:
            self._real.flush()

    @property
    def cache_path(self):
        return self._get().cache_path


def njit(func):
    """Compile ``func`` with numba (nopython, cached on disk: ``_LazyCache``) where available, else return it
    unchanged."""
    if JIT_ENABLED:
        d = _numba.njit(nogil=True, fastmath=False, error_model="numpy")(func)
        if hasattr(d, "_cache") and hasattr(d, "enable_caching"):
            d._cache = _LazyCache(func)
        else:  # pragma: no cover - a numba whose dispatcher keeps its cache elsewhere
            d.enable_caching()
        return d
    return func


def kernel_view(records, dtype):
    """What the kernel is handed for a record array of ``dtype`` (``core.state``): a plain structured ndarray of
    that dtype under numba (its dispatcher types a recarray, or an ndarray of ``np.record`` dtype, 5-20x slower per
    call), the recarray itself in plain Python (attribute access by name).  Both share the record's memory."""
    if JIT_ENABLED:
        import numpy as np

        return records.view(np.ndarray).view(dtype)
    return records
