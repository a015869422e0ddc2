"""Issue 23: the per-sample rows at disk speed — one compiled CSV formatter for live and replay, Parquet and Arrow
with the same columns, and imports a command does not use left unloaded."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from conftest import ROOT, run_cli

from mav_ahrs.core import state as L
from mav_ahrs.io import table


def _rows(n, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(0.0, 1.0, (n, len(table.COLUMNS))) * rng.choice([1e-6, 1e-3, 1.0, 30.0, 400.0], (n, 1))
    a[:, 0] = np.cumsum(rng.uniform(0.001, 0.01, n)) + 1234.5
    a[:, 8] = rng.choice(table.MODE_CODES, n)
    a[:, 15] = rng.integers(0, 6, n)
    a[:, 16] = rng.integers(0, 1000, n)
    a[0, 1:5] = [-0.0, 0.0, 5e-9, -5e-9]  # signed zeros and values that round to them
    a[1, 9] = np.nan
    a[2, 9] = np.inf
    a[3, 9] = -np.inf
    return a


def test_the_compiled_csv_is_what_python_formatting_gives():
    a = _rows(3000)
    assert table.csv_bytes(a) == table._python_rows(a)
    assert table.csv_bytes(a[:0]) == b""


def test_a_value_too_large_for_the_fast_path_is_still_written():
    a = _rows(5)
    a[1, 0] = 3e15  # time_s · 10^6 beyond int64
    assert table.csv_bytes(a) == table._python_rows(a)


@pytest.mark.parametrize("suffix", [".parquet", ".arrow"])
def test_parquet_and_arrow_carry_the_csv_columns(tmp_path, suffix):
    pa = pytest.importorskip("pyarrow")  # the fleet extra; the test extra installs it
    a = _rows(500)
    assert table.write_table(a, tmp_path / f"r{suffix}") == 500
    if suffix == ".parquet":
        import pyarrow.parquet as pq

        t = pq.read_table(tmp_path / f"r{suffix}")
    else:
        import pyarrow.feather as feather

        t = feather.read_table(tmp_path / f"r{suffix}")
    assert t.schema.names == table.CSV_COLUMNS
    assert np.array_equal(t.column("qw").to_numpy(), a[:, 1])
    assert t.column("mode").to_pylist() == [L.MODE_NAMES[int(c)] for c in a[:, 8]]
    assert isinstance(t.column("status").type, type(pa.int64()))


def test_replay_writes_every_format_and_refuses_others(tmp_path):
    log = ROOT / "sitl_logs" / "stationary.bin"
    cp = run_cli("replay", log, "--csv", tmp_path / "a.csv", "--out", tmp_path / "b.csv", "--out",
                 tmp_path / "c.parquet")
    assert cp.returncode == 0, cp.stderr
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    cp = run_cli("replay", log, "--out", tmp_path / "d.xlsx", timeout=120)
    assert cp.returncode == 2 and "Traceback" not in cp.stderr
    assert "give a .csv, .parquet or .arrow file" in cp.stderr and not (tmp_path / "d.xlsx").exists()


def test_the_help_loads_neither_numba_nor_the_kernel():
    code = ("import sys, runpy; sys.argv = ['mav-ahrs', '--help']\n"
            "try:\n    runpy.run_module('mav_ahrs', run_name='__main__')\nexcept SystemExit:\n    pass\n"
            "print('LOADED', 'numba' in sys.modules, 'mav_ahrs.core.akf' in sys.modules)")
    cp = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert cp.stdout.strip().splitlines()[-1] == "LOADED False False", cp.stdout + cp.stderr
