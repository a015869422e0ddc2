"""Optional numba compilation of the hot path.

The kernel is written in a subset of Python that numba compiles (scalars, float64 arrays, loops).  When numba is
missing, or ``MAV_AHRS_NO_NUMBA=1`` is set, the very same functions run as plain Python: identical results, only
slower (about 1000x).  ``JIT_ENABLED`` tells which one is in use.
"""
from __future__ import annotations

import os

JIT_ENABLED = False
if os.environ.get("MAV_AHRS_NO_NUMBA", "") not in ("1", "true", "yes"):
    try:
        import numba as _numba

        JIT_ENABLED = True
    except ImportError:  # pragma: no cover - depends on the machine
        _numba = None


def njit(func):
    """Compile ``func`` with numba (nopython, cached on disk) where available, else return it unchanged."""
    if JIT_ENABLED:
        return _numba.njit(cache=True, nogil=True, fastmath=False)(func)
    return func


def njit_inline(func):
    """As ``njit``, inlined into its callers at numba's IR level (small helpers on the hot path)."""
    if JIT_ENABLED:
        return _numba.njit(cache=True, nogil=True, fastmath=False, inline="always")(func)
    return func


def kernel_view(records, dtype):
    """What the kernel is handed for a record array of ``dtype`` (``core.state``): a plain structured ndarray of
    that dtype under numba (its dispatcher types a recarray, or an ndarray of ``np.record`` dtype, 5-20x slower per
    call), the recarray itself in plain Python (attribute access by name).  Both share the record's memory."""
    if JIT_ENABLED:
        import numpy as np

        return records.view(np.ndarray).view(dtype)
    return records
