"""Damaged logs lose what is damaged, and nothing else, without a word missing: a non-finite value in any float
field of a dataflash record, a chunk of a log written twice.  (Bad lines in CAN logs: ``test_can.py``.)"""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from conftest import ROOT
from mav_ahrs.sim.damage import duplicated, float_fields, with_value

SITL = ROOT / "sitl_logs"


def replay_in_process(path, reader="fast"):
    from mav_ahrs.io.can import read_can_log
    from mav_ahrs.io.mavlog import read_log
    from mav_ahrs.params import load_params
    from mav_ahrs.pipeline import replay_log

    log = read_can_log(path) if str(path).endswith(".log") else read_log(path, reader=reader)
    r = replay_log(log, load_params("default"))
    return log, r


def finite_output(r):
    q = r.batch.q_nb[r.batch.valid]
    return bool(np.isfinite(q).all() and np.allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-6))


# (type, column, format char, file offset of the field in the middle record of that type)
FIELDS = [(n, c, ch, int(offs[offs.size // 2]) + off)
          for n, c, ch, offs, off in float_fields(SITL / "high_dynamic.bin")]


def test_the_log_has_the_fields_worth_damaging():
    kinds = {(n, c) for n, c, _, _ in FIELDS}
    assert {("GPS", "Spd"), ("GPS", "GCrs"), ("GPS", "VZ"), ("IMU", "GyrX"), ("ATT", "Roll"), ("SIM", "Q1"),
            ("PARM", "Value")} <= kinds, kinds


def test_one_non_finite_float_field_anywhere_keeps_the_log(tmp_path):
    """+inf in each float column of each record type (the fast reader), and -inf and NaN in the GPS ones: no
    error, no warning, ≥ 99 % of the IMU samples kept, a finite unit quaternion throughout.  (An inf GCrs used to
    refuse the whole log: ``math.cos(inf)``.)"""
    src = (SITL / "high_dynamic.bin").read_bytes()
    clean_log, clean = replay_in_process(SITL / "high_dynamic.bin")
    cases = [(n, c, ch, o, v) for n, c, ch, o in FIELDS for v in ((np.inf, -np.inf, np.nan) if n == "GPS"
                                                                   else (np.inf,))]
    assert len(cases) >= 30
    bad = []
    for name, col, ch, ofs, value in cases:
        p = tmp_path / "d.bin"
        p.write_bytes(with_value(src, ofs, ch, value))
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a numpy RuntimeWarning is a defect too
            try:
                log, r = replay_in_process(p)
            except Exception as e:  # noqa: BLE001 - any error is the failure being tested
                bad.append((name, col, value, f"{type(e).__name__}: {e}"))
                continue
        if log.n_imu < 0.99 * clean_log.n_imu or not finite_output(r):
            bad.append((name, col, value, log.n_imu, finite_output(r)))
    assert not bad, bad


@pytest.mark.parametrize("col", ["GCrs", "Spd"])
def test_an_inf_gps_field_with_pymavlinks_reader(tmp_path, col):
    src = (SITL / "high_dynamic.bin").read_bytes()
    name, _, ch, ofs = next(f for f in FIELDS if f[0] == "GPS" and f[1] == col)
    p = tmp_path / "d.bin"
    p.write_bytes(with_value(src, ofs, ch, np.inf))
    log, r = replay_in_process(p, reader="pymavlink")
    clean = replay_in_process(SITL / "high_dynamic.bin", reader="fast")[0]
    assert log.n_imu == clean.n_imu and finite_output(r)


@pytest.mark.parametrize("name,reader", [("high_dynamic.bin", "fast"), ("high_dynamic.bin", "pymavlink"),
                                         ("high_dynamic.tlog", "fast"), ("high_dynamic.tlog", "pymavlink"),
                                         ("high_dynamic_dronecan.log", "python-can")])
def test_a_chunk_written_twice_is_not_a_reboot(tmp_path, name, reader):
    from mav_ahrs.samples import segments_of

    src = (SITL / name).read_bytes()
    p = tmp_path / f"dup{(SITL / name).suffix}"
    if name.endswith(".log"):  # its truth CSV beside it, as the original has
        (tmp_path / "dup.truth.csv").write_bytes((SITL / "high_dynamic_dronecan.truth.csv").read_bytes())
    p.write_bytes(duplicated(src, int(len(src) * 0.30) + 7, int(len(src) * 0.55) + 3))
    clean_log, clean = replay_in_process(SITL / name, reader)
    log, r = replay_in_process(p, reader)
    assert clean_log.n_imu - 3 <= log.n_imu <= clean_log.n_imu, (log.n_imu, clean_log.n_imu)
    assert segments_of(log.t_s).max() == 0  # one boot segment: no reboot
    assert any("repeat earlier ones byte for byte" in n for n in log.notes), log.notes
    assert finite_output(r)
    a, b = clean.vs_truth.rms_deg, r.vs_truth.rms_deg
    assert np.allclose(a, b, atol=0.05), (a, b)  # the same flight, scored the same
