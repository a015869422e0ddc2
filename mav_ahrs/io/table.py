"""The per-sample rows (``--csv``, ``--out FILE.csv|.parquet|.arrow``): one table, built once from the batch arrays,
written by one fixed-point formatter for CSV (live and replay give the same bytes) or by pyarrow for Parquet and
Arrow IPC (the same columns, full-precision numbers).

The CSV formatter is compiled (``core._jit``): fixed decimals per column, round-half-even on the exact value scaled
by 10^d (a tie decided by the product's exact error), so the text is what ``f"{x:.{d}f}"`` gives, bit for bit;
live and replay use this one formatter.  About 150-300 MB/s on this
machine, against 11 MB/s for Python's csv module.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..core import state as L
from ..core._jit import njit
from ..errors import MavAhrsError

# name, decimals (-1: an integer column; -2: the mode's name)
COLUMNS = [("time_s", 6), ("qw", 8), ("qx", 8), ("qy", 8), ("qz", 8), ("roll_deg", 4), ("pitch_deg", 4),
           ("yaw_deg", 4), ("mode", -2), ("alpha", 5), ("gyro_bias_x_rad_s", 7), ("gyro_bias_y_rad_s", 7),
           ("gyro_bias_z_rad_s", 7), ("heading_std_deg", 4), ("tilt_std_deg", 4), ("status", -1),
           ("recoveries", -1)]
CSV_COLUMNS = [c for c, _ in COLUMNS]
_DECIMALS = np.array([d for _, d in COLUMNS], dtype=np.int64)
MODE_CODES = sorted(L.MODE_NAMES)  # -1 (align) .. 2
_MODE_BASE = -MODE_CODES[0]
_MODE_TEXT = np.zeros((len(MODE_CODES), 16), dtype=np.uint8)  # the modes' names, NUL-padded, row = code + base
for _c in MODE_CODES:
    _b = L.MODE_NAMES[_c].encode()
    _MODE_TEXT[_c + _MODE_BASE, :len(_b)] = np.frombuffer(_b, dtype=np.uint8)
FORMATS = (".csv", ".parquet", ".arrow")
_LIMIT = 9.0e18  # |x| · 10^d beyond int64: such a row is formatted by Python instead (never in these columns)


def table_arrays(t_s, q_nb, euler_rad, mode, alpha, gyro_bias, heading_var, tilt_var, status,
                 recoveries) -> np.ndarray:
    """(N, 17) float64 in COLUMNS order: time s, q (w, x, y, z) (N, 4), roll/pitch/yaw rad (N, 3) written in deg,
    mode code, α m/s², Ĝ_b rad/s (N, 3), the heading and tilt variances rad² (P_DD, P_NN + P_EE, each with its
    consider variance, core/consider.py) written as σ in deg, status, recoveries.  The one place a row is made:
    replay with N rows, the live sink with one (so both give the same bits to the formatter)."""
    t_s = np.atleast_1d(np.asarray(t_s, dtype=np.float64))
    a = np.empty((t_s.shape[0], len(COLUMNS)), dtype=np.float64)
    a[:, 0] = t_s
    a[:, 1:5] = q_nb
    a[:, 5:8] = np.degrees(euler_rad)
    a[:, 8] = mode
    a[:, 9] = alpha
    a[:, 10:13] = gyro_bias
    a[:, 13] = np.degrees(np.sqrt(np.maximum(heading_var, 0.0)))
    a[:, 14] = np.degrees(np.sqrt(np.maximum(tilt_var, 0.0)))
    a[:, 15] = status
    a[:, 16] = recoveries
    return a


@njit
def _put_uint(out, p, v):
    """Write the decimal digits of v ≥ 0 (int64) at out[p:]; returns the new end."""
    if v == 0:
        out[p] = 48
        return p + 1
    k = 0
    while v > 0:
        out[p + k] = 48 + v % 10
        v //= 10
        k += 1
    i, j = p, p + k - 1
    while i < j:
        out[i], out[j] = out[j], out[i]
        i += 1
        j -= 1
    return p + k


@njit
def _round_scaled(x, scale):
    """round-half-even of the exact x · scale (x ≥ 0, scale = 10^d): the rounded product p plus its exact error
    e (Dekker's two-product) decide a tie that p alone would get wrong, as Python's exact formatting does."""
    p = x * scale
    sp = 134217729.0  # 2^27 + 1
    t = sp * x
    xh = t - (t - x)
    xl = x - xh
    t = sp * scale
    sh = t - (t - scale)
    sl = scale - sh
    e = ((xh * sh - p) + xh * sl + xl * sh) + xl * sl
    n0 = math.floor(p)
    frac = p - n0
    n = int(n0)
    if frac > 0.5 or (frac == 0.5 and (e > 0.0 or (e == 0.0 and n % 2 == 1))):
        n += 1
    return n


@njit
def _put_text(out, p, s):
    for b in s:
        if b == 0:
            break
        out[p] = b
        p += 1
    return p


@njit
def _format_csv(a, decimals, mode_text, base, out):
    """The rows of ``a`` as CSV text into ``out`` (uint8, large enough); returns the byte count."""
    p = 0
    nan_s = np.array([110, 97, 110], dtype=np.uint8)
    inf_s = np.array([105, 110, 102], dtype=np.uint8)
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            if j:
                out[p] = 44  # ,
                p += 1
            x = a[i, j]
            d = decimals[j]
            if d == -2:
                p = _put_text(out, p, mode_text[int(x) + base])
                continue
            if not math.isfinite(x):
                if x != x:
                    p = _put_text(out, p, nan_s)
                else:
                    if x < 0:
                        out[p] = 45
                        p += 1
                    p = _put_text(out, p, inf_s)
                continue
            if d == -1:
                v = int(x)
                if v < 0:
                    out[p] = 45
                    p += 1
                    v = -v
                p = _put_uint(out, p, v)
                continue
            if math.copysign(1.0, x) < 0.0:
                out[p] = 45
                p += 1
                x = -x
            scale = 10 ** d
            n = _round_scaled(x, float(scale))
            p = _put_uint(out, p, n // scale)
            out[p] = 46  # .
            p += 1
            f = n % scale
            for k in range(d - 1, -1, -1):  # the fraction with its leading zeros
                out[p + k] = 48 + f % 10
                f //= 10
            p += d
        out[p] = 10
        p += 1
    return p


def _python_rows(a) -> bytes:
    """The same text by Python's formatting (rows with a value beyond int64 once scaled)."""
    lines = []
    for row in a:
        cells = []
        for x, (_, d) in zip(row, COLUMNS):
            if d == -2:
                cells.append(L.MODE_NAMES[int(x)])
            elif d == -1:
                cells.append(str(int(x)) if math.isfinite(x) else str(x))
            else:
                cells.append(f"{x:.{d}f}")
        lines.append(",".join(cells))
    return ("\n".join(lines) + "\n").encode() if lines else b""


def csv_bytes(a: np.ndarray) -> bytes:
    """CSV text (no header) of table rows ``a`` (N, 17)."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    if a.shape[0] == 0:
        return b""
    fin = np.where(np.isfinite(a), np.abs(a), 0.0)
    if (fin * 10.0 ** np.maximum(_DECIMALS, 0) >= _LIMIT).any():
        return _python_rows(a)
    out = np.empty(a.shape[0] * 24 * a.shape[1] + 16, dtype=np.uint8)
    n = _format_csv(a, _DECIMALS, _MODE_TEXT, _MODE_BASE, out)
    return out[:n].tobytes()


def csv_header() -> bytes:
    return (",".join(CSV_COLUMNS) + "\n").encode()


def check_out_path(path, flag="--out") -> None:
    """Refuse an unknown table format before any work is done (one line: what, where, what to do)."""
    suffix = Path(path).suffix.lower()
    if suffix not in FORMATS:
        raise MavAhrsError(f"{flag} {path}: give a .csv, .parquet or .arrow file")
    if suffix != ".csv":
        import importlib.util

        if importlib.util.find_spec("pyarrow") is None:
            raise MavAhrsError(f"{flag} {path}: {suffix} needs pyarrow, which is not installed: pip install "
                               f"'mav-ahrs[fleet]' (or write a .csv)")


def write_table(a: np.ndarray, path, suffix: str | None = None) -> int:
    """Write table rows ``a`` to ``path`` by its suffix (.csv, .parquet, .arrow; ``suffix`` overrides the
    name's); returns the row count."""
    path = Path(path)
    suffix = suffix or path.suffix.lower()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if suffix == ".csv":
            with open(path, "wb") as f:
                f.write(csv_header())
                step = 200_000  # bounded memory on a long log
                for i in range(0, a.shape[0], step):
                    f.write(csv_bytes(a[i:i + step]))
        else:
            import pyarrow as pa

            cols = {}
            for j, (name, d) in enumerate(COLUMNS):
                if d == -2:
                    codes = a[:, j].astype(np.int32)
                    names = [L.MODE_NAMES[c] for c in MODE_CODES]
                    idx = np.searchsorted(np.array(MODE_CODES), codes).astype(np.int32)
                    cols[name] = pa.DictionaryArray.from_arrays(pa.array(idx), pa.array(names))
                elif d == -1:
                    cols[name] = pa.array(a[:, j].astype(np.int64))
                else:
                    cols[name] = pa.array(a[:, j])
            tab = pa.table(cols)
            if suffix == ".parquet":
                import pyarrow.parquet as pq

                pq.write_table(tab, path)
            else:
                import pyarrow.feather as feather

                feather.write_feather(tab, path)  # Arrow IPC file (Feather v2)
    except OSError as e:
        raise MavAhrsError(f"cannot write {path}: {e.strerror}: choose a writable path") from None
    return int(a.shape[0])
