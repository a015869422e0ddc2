"""One validator for params and ``run --config`` files: ranges and relations, duplicate keys, no YAML aliases,
short values in one-line errors (exit 2, no traceback), partial files on top of params/default.yaml, ``--set``;
and a seeded fuzz of both kinds of file."""
import math
import time

import numpy as np
import pytest
import yaml

from conftest import ROOT, run_cli
from mav_ahrs.errors import MavAhrsError
from mav_ahrs.live.config import load_run_config
from mav_ahrs.params import load_params

LOG = ROOT / "sitl_logs" / "stationary.bin"
BOMB = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{c}: &{c} [*{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}, *{p}]\n" for p, c in zip("abcdefgh", "bcdefghi"))


def write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text,expect", [
    (BOMB, "anchors"),
    ("sensor:\n  compass_std_deg: 3\n  compass_std_deg: 4\n", "duplicate key 'compass_std_deg'"),
    ("sensor:\n  compass_std_deg: " + "9" * 5000 + "\n", "cannot be read"),
    ("timing:\n  max_dt_s: 0\n", "timing.max_dt_s must be in [0.001, 10]"),
    ("init:\n  align_window_s: 1e12\n", "init.align_window_s must be in"),
    ("environment:\n  gravity_m_s2: 0\n", "environment.gravity_m_s2 must be in"),
    ("sensor:\n  mag_norm_min_gauss: 2.0\n  mag_norm_max_gauss: 1.0\n", "must be below"),
    ("sensor:\n  compass_std_deg: .nan\n", "must be finite"),
    ("sensor:\n  compass_std_deg: [" + ", ".join(["1"] * 3000) + "]\n", "must be a number, got [1, 1, 1"),
    ("base: itself.yaml\n", "cannot be its own base"),
])
def test_params_file_errors_are_one_line(tmp_path, text, expect):
    p = write(tmp_path, "itself.yaml", text)
    t0 = time.perf_counter()
    cp = run_cli("replay", LOG, "--params", p, timeout=60)
    assert time.perf_counter() - t0 < 30
    assert cp.returncode == 2, cp.stdout
    assert "Traceback" not in cp.stderr and len(cp.stderr.strip().splitlines()) == 1, cp.stderr
    assert expect in cp.stderr and len(cp.stderr) < 400, cp.stderr


def test_partial_params_start_from_the_default(tmp_path):
    default = load_params("default")
    assert load_params(write(tmp_path, "empty.yaml", "")).to_dict() == default.to_dict()
    p = load_params(write(tmp_path, "k.yaml", "adaptive:\n  k: 3\n"))
    assert p.adaptive.k == 3 and p.replace(**{"adaptive.k": default.adaptive.k}).to_dict() == default.to_dict()
    paper = load_params(write(tmp_path, "paper.yaml", "base: paper\n"))
    assert paper.options.mag_reject is False and default.options.mag_reject is True
    mti = load_params(write(tmp_path, "mti.yaml", "base: xsens_mti\nadaptive:\n  k: 7\n"))
    assert mti.adaptive.k == 7 and mti.sensor.compass_std_deg == load_params("xsens_mti").sensor.compass_std_deg
    s = load_params(None, ["adaptive.k=2", "strategy=fixed", "sensor.acc_std_m_s2=[0.1, 0.2, 0.3]"])
    assert s.adaptive.k == 2 and s.strategy == "fixed" and s.sensor.acc_std_m_s2 == [0.1, 0.2, 0.3]
    for bad in ("adaptive.k=-1", "adaptive.nope=1", "k=1", "adaptive.k"):
        with pytest.raises(MavAhrsError):
            load_params(None, [bad])


@pytest.mark.parametrize("text,expect", [
    ("imu_rate_hz: .nan\n", "imu_rate_hz must be a finite number"),
    ("attitude_rate_hz: .inf\n", "attitude_rate_hz must be a finite number"),
    ("status_interval_s: .nan\n", "status_interval_s must be a finite number"),
    ("declination_timeout_s: .inf\n", "declination_timeout_s must be a finite number"),
    ("duration_s: .nan\n", "duration_s must be a finite number"),
    ("imu_rate_hz: 10\nimu_rate_hz: 20\n", "duplicate key 'imu_rate_hz'"),
    (BOMB, "anchors"),
    ("out: [" + ", ".join(["udpout:127.0.0.1:1"] * 40) + "]\n", "at most 16"),
])
def test_run_config_errors_are_one_line(tmp_path, text, expect):
    p = write(tmp_path, "run.yaml", text)
    cp = run_cli("run", "--config", p, "--duration", 1, timeout=60)
    assert cp.returncode == 2 and "Traceback" not in cp.stderr, cp.stderr
    assert expect in cp.stderr and len(cp.stderr.strip().splitlines()) == 1, cp.stderr


def test_run_flags_are_validated_too():
    for flag, value in (("--imu-rate", "nan"), ("--attitude-rate", "inf"), ("--duration", "nan"),
                        ("--declination-timeout", "inf")):
        cp = run_cli("run", flag, value, "--duration", 1, timeout=60) if flag != "--duration" else \
            run_cli("run", flag, value, timeout=60)
        assert cp.returncode == 2 and "must be a finite number" in cp.stderr, (flag, cp.stderr)


def _mutations(rng, value):
    """Hostile replacements for one value."""
    pool = [math.nan, math.inf, -math.inf, -1.0, 0, 1e300, 10 ** 400, "x" * 5000, [], {}, None, True, "1e3",
            [1, 2], [[1]] * 3, {"a": 1}, -1e-300, 2 ** 63]
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        pool += [value * 1e6, -value, value / 1e9]
    return pool[int(rng.integers(len(pool)))]


def test_fuzz_params_and_config_files(tmp_path):
    """Seeded and bounded: 150 mutated params files (default.yaml with 1-3 values replaced by hostile ones) and 150
    mutated run configs.  Each either loads to a usable set or raises the one-line error type — nothing else."""
    rng = np.random.default_rng(12)
    base = yaml.safe_load((ROOT / "params" / "default.yaml").read_text())
    keys = [(s, k) for s, sec in base.items() if isinstance(sec, dict) for k in sec]
    t_end = time.time() + 60
    loaded = refused = 0
    for trial in range(150):
        d = {s: dict(v) if isinstance(v, dict) else v for s, v in base.items()}
        for _ in range(int(rng.integers(1, 4))):
            s, k = keys[int(rng.integers(len(keys)))]
            d[s][k] = _mutations(rng, d[s][k])
        p = tmp_path / f"p{trial}.yaml"
        try:
            p.write_text(yaml.safe_dump(d))
        except (yaml.YAMLError, OverflowError):
            continue
        try:
            par = load_params(p)
        except MavAhrsError as e:
            assert "\n" not in str(e) and len(str(e)) < 400, str(e)
            refused += 1
            continue
        loaded += 1
        assert math.isfinite(par.environment.gravity_m_s2) and par.timing.max_dt_s > 0
        assert time.time() < t_end
    assert loaded >= 1 and refused > 50, (loaded, refused)
    from mav_ahrs.live.config import RunConfig
    import dataclasses

    fields = [f.name for f in dataclasses.fields(RunConfig)]
    for trial in range(150):
        d = {fields[int(rng.integers(len(fields)))]: _mutations(rng, 1.0) for _ in range(int(rng.integers(1, 4)))}
        p = tmp_path / f"c{trial}.yaml"
        try:
            p.write_text(yaml.safe_dump(d))
        except (yaml.YAMLError, OverflowError):
            continue
        try:
            load_run_config(str(p))
        except MavAhrsError as e:
            assert "\n" not in str(e) and len(str(e)) < 400, str(e)
        assert time.time() < t_end


def test_the_example_config_documents_every_key():
    import dataclasses

    from mav_ahrs.live.config import RunConfig

    cfg = load_run_config(str(ROOT / "deploy" / "mav-ahrs.yaml"))
    text = (ROOT / "deploy" / "mav-ahrs.yaml").read_text()
    missing = [f.name for f in dataclasses.fields(RunConfig) if f"\n{f.name}:" not in "\n" + text]
    assert not missing and cfg.params == "default", missing


@pytest.mark.parametrize("text,expect", [
    ("sensor:\n  compass_std_deg: 1e15\n", "sensor.compass_std_deg must be in [0, 180] deg, got 1000000000000000.0 deg"),
    ("sensor:\n  gyro_arw_rad_s_sqrt_hz: 1e10\n", "must be in [0, 0.1] rad/s/√Hz"),
    ("sensor:\n  gyro_rrw_rad_s2_sqrt_hz: 5\n", "rad/s²/√Hz"),
    ("sensor:\n  acc_std_m_s2: [0.02, 0.02, 900]\n", "sensor.acc_std_m_s2 must be in [0, 50] m/s²"),
    ("options:\n  gnss_acc_std_m_s2: 1e6\n", "m/s²"),
    ("options:\n  rest_time_s: 1e9\n", "options.rest_time_s must be in [0.01, 3600] s"),
    ("options:\n  gnss_resume_s: 1e9\n", "[0, 86400] s"),
    ("simulation:\n  mag_noise_gauss: 1e5\n", "[0, 10] gauss"),
    ("sensor:\n  gyro_scale_init: 50\n", "sensor.gyro_scale_init must be in [0, 1]"),
])
def test_every_sigma_density_and_time_constant_has_a_physical_range(tmp_path, text, expect):
    """In range of a double but not of physics: refused with the range and the unit (compass_std_deg 1e15 with an
    ARW of 1e10 used to run and score 87/30/96°)."""
    with pytest.raises(MavAhrsError) as e:
        load_params(write(tmp_path, "p.yaml", text))
    assert expect in str(e.value), str(e.value)


def test_every_shipped_params_set_is_inside_the_physical_ranges():
    for name in ("default", "xsens_mti", "ardupilot", "ardupilot_sitl"):
        load_params(name)


def test_status_interval_has_a_floor_and_an_empty_config_says_what_it_runs_with(tmp_path):
    for v in ("1e-9", "0.05"):
        with pytest.raises(MavAhrsError, match=r"status_interval_s must be 0 \(never\) or at least 0.1 s"):
            load_run_config(str(write(tmp_path, "r.yaml", f"status_interval_s: {v}\n")))
    assert load_run_config(str(write(tmp_path, "r.yaml", "status_interval_s: 0\n"))).status_interval_s == 0
    for text in ("", "# nothing but a comment\n"):
        said = []
        cfg = load_run_config(str(write(tmp_path, "empty.yaml", text)), note=said.append)
        assert cfg.master == "udpin:127.0.0.1:14550" and len(said) == 1
        assert "sets nothing: running with the defaults (master udpin:127.0.0.1:14550" in said[0], said


def test_the_wake_period_is_bounded_so_the_socket_buffer_cannot_overflow(tmp_path):
    """latency_s: -1 is one attitude period, but never more than 50 ms (a 1 Hz output must not make a 1 kHz stream
    wait a second in a buffer that holds a quarter of one); a longer latency is refused in one line."""
    from mav_ahrs.live.config import RunConfig, wake_period_s

    assert wake_period_s(RunConfig()) == pytest.approx(0.02)
    assert wake_period_s(RunConfig(attitude_rate_hz=1.0)) == pytest.approx(0.05)
    assert wake_period_s(RunConfig(latency_s=0.0)) == 0.0
    with pytest.raises(MavAhrsError, match="latency_s"):
        load_run_config(str(write(tmp_path, "r.yaml", "latency_s: 0.5\n")))


def test_a_replaced_value_is_checked_as_a_params_file_is():
    """``Params.replace`` (the library's way to change one value) refuses what a params file would: an unknown
    key, a value out of its range, a string that is not one of its choices — a ParamsError, not a ValueError from
    deep inside the coefficients."""
    from mav_ahrs.errors import ParamsError

    from mav_ahrs.params import CHOICES

    p = load_params("default")
    for ok in CHOICES["options.heading_tilt"]:
        assert p.replace(**{"options.heading_tilt": ok}).options.heading_tilt == ok
    for bad in ({"options.heading_tilt": "accel"}, {"options.no_such_key": 1.0}, {"adaptive.k": -1.0},
                {"sensor.acc_std_m_s2": [0.5, 0.5]}, {"options.gnss_latency_search_s": [0.4, 0.1]},
                {"options.gnss_latency_search_s": [0.0, 3.0]}, {"options.gnss_latency_window_s": 0.0}):
        with pytest.raises(ParamsError):
            p.replace(**bad)
    assert p.replace(**{"sensor.acc_std_m_s2": (0.3, 0.3, 0.3)}).sensor.acc_std_m_s2 == [0.3, 0.3, 0.3]
