"""Parameters: one documented dataclass per section, loaded from YAML with validation.

Every key carries its unit in its name (``*_deg`` keys are converted to rad when the coefficients are derived;
nothing else is).  ``derive_coefficients`` turns a ``Params`` into the kernel's flat coefficient array, so the
estimator never reads YAML-level names on its hot path.
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .conventions import GRAVITY_M_S2
from .core import state as L
from .core.state import new_coefficients
from .errors import ParamsError

def _params_dir() -> Path:
    """params/ of a source checkout (editable install), else the copy a wheel installs under share/mav-ahrs."""
    import sys

    repo = Path(__file__).resolve().parent.parent / "params"
    if repo.is_dir():
        return repo
    return Path(sys.prefix) / "share" / "mav-ahrs" / "params"


PARAMS_DIR = _params_dir()


@dataclass
class SensorParams:
    """Sensor error model the filter assumes (Q of eq. 22, R of eqs. 23–24, initial P)."""

    gyro_arw_rad_s_sqrt_hz: float = 8.7e-4  # angle random walk density, rad/s/√Hz (MTi: 0.05 °/s/√Hz) -> Q_a
    gyro_rrw_rad_s2_sqrt_hz: float = 1.0e-4  # rate random walk density, rad/s²/√Hz -> Q_b
    gyro_scale_stability_per_sqrt_s: float = 1.0e-5  # scale-factor random walk, 1/√s -> Q_s
    gyro_bias_init_rad_s: float = 0.01745  # 1σ initial gyro bias (MTi: 1 °/s) -> P0
    gyro_scale_init: float = 0.005  # 1σ initial scale-factor error (dimensionless) -> P0
    acc_std_m_s2: list = field(default_factory=lambda: [0.02, 0.02, 0.02])  # per-sample σ of f^b x,y,z (eq. 24)
    compass_std_deg: float = 0.5  # σ of the compass heading (eq. 23)
    compass_noise_gauss: float = 0.0  # per-axis magnetometer noise σ, gauss: when > 0 the heading row's σ is
    #   atan(σ / |H_h|) per sample (H_h the sample's levelled horizontal field) instead of compass_std_deg; with
    #   options.compass_noise_from_autopilot an autopilot's EK3_MAG_M_NSE (EK2_MAG_M_NSE, EKF_MAG_NOISE) replaces it
    gyro_range_rad_s: float = 34.9  # |ω| at or above this is a saturated sample (2000 °/s)
    acc_range_m_s2: float = 156.9  # |f| at or above this is a saturated sample (16 g)
    mag_norm_min_gauss: float = 0.05  # magnetometer samples outside [min, max] are rejected
    mag_norm_max_gauss: float = 5.0
    gyro_bias_max_rad_s: float = 0.0  # |Ĝ_b| per axis is kept below this, rad/s (0 = unbounded, the paper)
    gyro_scale_max: float = 0.0  # |Ĝ_s| per axis is kept below this (0 = unbounded, the paper)
    trim_roll_deg: float = 0.0  # IMU board -> vehicle body trim (ArduPilot AHRS_TRIM_X); outputs are the vehicle's
    trim_pitch_deg: float = 0.0  # ... and AHRS_TRIM_Y; a log's AHRS_TRIM_X/Y override both
    spike_gyro_rad_s: float = 0.0  # a gyro sample this far (|Δω|, rad/s) from the last one and straight back is a
    #   single-sample spike, skipped (core/spike.py; 0 = off, the paper)
    spike_acc_m_s2: float = 0.0  # likewise for the accelerometer, |Δf| m/s² (0 = off)
    gyro_rotation_noise: float = 0.0  # 1σ of each step's rotation |ω| Δt, as a fraction of it (core/predict.py;
    #   0 = off, the paper)
    gyro_notch_min_ratio: float = 0.0  # a gyro line this many times the median of the spectrum's power is
    #   vibration, notched (core/notch.py; 0 = off, the paper)
    gyro_notch_max_rate_hz: float = 200.0  # ... looked for at IMU rates up to this (logged, aliased data)
    gyro_notch_max_att_deg: float = 0.0  # ... only a line whose attitude oscillation A/(2πf) is at most this, deg
    #   (vibration: a fraction of a degree; a hand's or a vehicle's own oscillating rotation: tens; 0 = any)


@dataclass
class AdaptiveParams:
    """Adaptive tuning of R (§3.3.2)."""

    k: float = 1.0  # scale of the additive noise kα² / k(α/g)² (eq. 26), dimensionless
    th_acc_m_s2: float = 1.5  # Th_acc: low/high acceleration boundary on α, m/s²
    th_large: float = 1.0e6  # Th_L: R diagonal in high-acceleration mode (eq. 27), (m/s²)² and rad²
    acc_gate_sigma: float = 0.0  # χ² gate of the δf pair, as a Mahalanobis distance √χ²₂ (0 = off; not in the paper)
    heading_gate_sigma: float = 0.0  # χ² gate of the heading row, √χ²₁ (0 = off; not in the paper)
    recovery_s: float = 0.0  # re-initialise tilt / yaw from the sensors after this long rejected, s (0 = off)


HEADING_TILT_SOURCES = ("accelerometer", "filter")


@dataclass
class OptionsParams:
    """Named, documented departures from the paper (all off by default = the paper's filter)."""

    heading_tilt: str = "accelerometer"  # tilt that levels the field for ψ_c: accelerometer (eq. 2) | filter
    heading_rate_aware: bool = False  # with r_reference_rate_hz, the heading row's compass_std_deg is per sample at
    #   the reference rate too (R × Δt_ref / Δt_mag; ratescale.py); not for a σ from compass_noise_gauss
    compass_noise_from_autopilot: bool = False  # the autopilot's EKF magnetometer noise (vehicle.py) sets
    #   sensor.compass_noise_gauss when the source carries it
    heading_in_high_acc: bool = False  # with heading_tilt: filter, keep the heading row in high-acc mode (eq. 23's R,
    #                                    not eq. 27's Th_L); the paper drops it because eq. 2's tilt is wrong then
    dynamic_scalar: str = "norm"  # α of §3.3.2: norm (eq. 25, | |f| − g |) | residual (|C f − (0, 0, −g)|)
    rest_bias: bool = False  # zero-rate updates of the gyro bias while at rest
    rest_gyro_rad_s: float = 0.03  # rest test: |ω − Ĝ_b| below this
    rest_acc_m_s2: float = 0.2  # rest test: | |f| − g | below this
    rest_time_s: float = 1.0  # at rest after this long
    rest_rate_std_rad_s: float = 0.01  # σ of the zero-rate measurement, rad/s (per sample at r_reference_rate_hz)
    mag_reject: bool = False  # skip the heading row while the field's norm or dip is disturbed
    mag_norm_tol: float = 0.1  # relative norm deviation that counts as disturbed
    mag_dip_tol_deg: float = 10.0  # dip deviation that counts as disturbed
    mag_new_field_s: float = 20.0  # a steady disturbed field becomes the new reference after this long
    mag_soft_max_deg: float = 0.0  # a steady shifted field that could move the heading by at most this is used,
    #   de-weighted by that error (core/magrej.py; 0 = off: rejected until mag_new_field_s)
    acc_lowpass_s: float = 0.0  # low-pass C f^b in the navigation frame for the δf rows, s (0 = off, the paper)
    alpha_lowpass: bool = False  # with acc_lowpass_s: α (eq. 25) of the low-passed force the δf rows use
    gnss_accel: bool = False  # with GNSS velocity: δf rows against the measured acceleration instead of f = −g
    gnss_latency_s: float = 0.2  # GNSS velocity latency behind the IMU clock, s
    gnss_acc_std_m_s2: float = 0.5  # σ of one GNSS-compensated δf row (velocity-difference noise), m/s²
    gnss_timeout_s: float = 1.0  # without a GNSS update for this long, back to the paper's per-sample δf rows, s
    gnss_gate_sigma: float = 0.0  # innovation gate on the GNSS-compensated rows, σ (0 = off)
    gnss_max_pair_s: float = 2.0  # GNSS velocities further apart than this are not differenced, s
    gnss_nis_window_s: float = 2.0  # window of the pairs' d² per degree of freedom (core/gnss.py), s
    gnss_nis_max: float = 0.0  # GNSS distrusted while that window exceeds this (1 = consistent; 0 = never)
    gnss_resume_s: float = 3.0  # distrusted GNSS is used again after this long below half the limit, s
    gnss_max_speed_acc_m_s: float = 0.0  # samples whose receiver speed accuracy is worse are not used, m/s (0 = off)
    gnss_span_s: float = 0.0  # each pair also tested over at least this span back to a used velocity, s (0 = off)
    gnss_span_gate_sigma: float = 5.0  # gate of that test on its S (χ²₂), σ
    gnss_vel_std_m_s: float = 0.1  # per-axis σ of one GNSS velocity in that S (the receiver's accuracy if worse)
    gnss_span_max_s: float = 5.0  # after this long rejected by the span test GNSS is trusted again, s
    gnss_latency_std_s: float = 0.05  # σ of the latency error in the pair's R and the span test's S, s, once the
    # latency search holds its 50 pairs (until then the search range's spread, core/gnss_lag.py); 0: no latency term
    gnss_latency_search_s: list = field(default_factory=lambda: [0.0, 0.0])  # [low, high]: the latency estimated in
    #   flight on this range, starting from gnss_latency_s (core/gnss_lag.py); s (equal ends: not estimated)
    gnss_latency_window_s: float = 60.0  # the window of that estimate's cost, s
    gnss_confirm_s: float = 0.0  # with the span test: when a doubt begins (a pass beyond half its gate) the pair
    #   waits this long for the span tests after it, used if they pass, dropped if one rejects; s (0: never waits)
    heading_corrects_tilt: bool = False  # with heading_tilt: filter, true lets the heading row's full h correct the tilt
    #   too; false: the tilt is a consider state of that row (Schmidt), a magnetic error cannot tilt the attitude
    noise_from_rest: bool = False  # measure gyro ARW and accelerometer σ in a still alignment window (core/noise.py)
    noise_arw_bounds_rad_s_sqrt_hz: list = field(default_factory=lambda: [3e-5, 0.05])  # [floor, ceiling] of the ARW
    noise_acc_std_bounds_m_s2: list = field(default_factory=lambda: [0.005, 0.5])  # [floor, ceiling] of the acc σ
    r_from_innovations: bool = False  # base R of the δf rows by covariance matching of their innovations (accel.py)
    r_innovation_window_s: float = 10.0  # time constant of the innovation window, s
    r_innovation_max_m_s2: float = 3.0  # ceiling of that R's σ, m/s²
    r_reference_rate_hz: float = 0.0  # the σ's of R are per sample at this rate; R scales with rate (0 = off)


@dataclass
class EnvironmentParams:
    gravity_m_s2: float = GRAVITY_M_S2  # g in eqs. 1, 17, 25
    declination_deg: float = 0.0  # magnetic declination, deg east positive; a log's COMPASS_DEC overrides it; with no
    #                               autopilot (CAN) 0 means: the World Magnetic Model's at the first GNSS fix
    earth_rate: bool = False  # include ω_ie in F (eq. 10) and the propagation
    latitude_deg: float = 0.0  # for the earth rate only


@dataclass
class InitParams:
    """Initial alignment (eqs. 2 and 6 averaged over a window) and initial covariance."""

    align_window_s: float = 1.0  # averaging window, s (needs at least one magnetometer sample)
    align_gyro_bias: bool = True  # when still over the window, start the gyro bias at the mean rate
    still_gyro_std_rad_s: float = 0.03  # stillness test: per-axis gyro std below this, rad/s (per sample at 100 Hz)
    still_acc_std_m_s2: float = 0.3  # stillness test: per-axis accelerometer std below this, m/s² (at 100 Hz)
    tilt_std_deg: float = 2.0  # 1σ initial roll/pitch uncertainty
    heading_std_deg: float = 5.0  # 1σ initial heading uncertainty


@dataclass
class TimingParams:
    max_dt_s: float = 0.25  # IMU steps longer than this are gaps: the mean rate, the covariance grown
    gap_rate_walk_rad_s_sqrt_s: float = 0.5  # random-walk intensity of the unknown rate over a gap, rad/s/√s
    #   (core/covariance.py: a 1 s gap grows the attitude σ by 8°)


@dataclass
class SimulationParams:
    """Sensor errors the simulator injects (``mav-ahrs simulate``); the filter never reads these."""

    imu_rate_hz: float = 100.0
    mag_rate_hz: float = 100.0
    gyro_bias_deg_s: float = 1.0  # 1σ per-axis turn-on bias (MTi Table 2: 1 °/s)
    gyro_arw_rad_s_sqrt_hz: float = 8.7e-4  # white rate noise density
    gyro_rrw_rad_s2_sqrt_hz: float = 2.0e-5  # bias random walk
    gyro_scale_error: float = 0.002  # 1σ per-axis scale-factor error
    gyro_quant_rad_s: float = 0.0  # quantisation step (0 = none)
    acc_bias_m_s2: float = 0.0025  # 1σ per-axis residual bias after calibration (Table 1 level; 2 mg caps tilt at 0.11°)
    acc_noise_m_s2_sqrt_hz: float = 1.0e-3  # white noise density
    acc_quant_m_s2: float = 0.0
    mag_noise_gauss: float = 0.001  # per-sample σ
    mag_quant_gauss: float = 0.0
    mag_field_gauss: float = 0.5  # earth field strength
    mag_dip_deg: float = 60.0  # inclination
    declination_deg: float = 12.8  # written to the log as COMPASS_DEC
    gnss_rate_hz: float = 5.0  # GNSS velocity (GPS / GPS_RAW_INT), 0 = none
    gnss_vel_noise_m_s: float = 0.05  # per-axis σ of the GNSS velocity
    gnss_latency_s: float = 0.1  # the GNSS velocity reported at t is the true one at t − latency


@dataclass
class Params:
    strategy: str = "liwang2013"  # liwang2013 (AKF_III) | wang2004 (AKF_I) | munguia2011 (AKF_II) | fixed
    sensor: SensorParams = field(default_factory=SensorParams)
    adaptive: AdaptiveParams = field(default_factory=AdaptiveParams)
    environment: EnvironmentParams = field(default_factory=EnvironmentParams)
    init: InitParams = field(default_factory=InitParams)
    timing: TimingParams = field(default_factory=TimingParams)
    options: OptionsParams = field(default_factory=OptionsParams)
    simulation: SimulationParams = field(default_factory=SimulationParams)

    def get(self, key: str):
        """The value of a dotted section field, ``p.get('adaptive.k')`` (``replace``'s counterpart)."""
        sec, name = key.split(".", 1)
        return getattr(getattr(self, sec), name)

    def replace(self, **changes) -> "Params":
        """Copy with top-level fields or dotted section fields replaced: ``p.replace(**{'adaptive.k': 2})``.  A
        dotted value is checked as a params file's is (ParamsError: an unknown key, a value out of its range or
        not one of its choices)."""
        new = dataclasses.replace(self, **{k: v for k, v in changes.items() if "." not in k})
        for sec in SECTIONS:
            setattr(new, sec, dataclasses.replace(getattr(new, sec)))
        for key, v in changes.items():
            if "." in key:
                sec, name = key.split(".", 1)
                section = getattr(new, sec, None)
                if sec not in SECTIONS or not hasattr(section, name):
                    raise ParamsError(f"replace(): unknown parameter {key}")
                default = getattr(section, name)
                if isinstance(v, np.generic):
                    v = v.item()
                if isinstance(v, tuple) and isinstance(default, list):
                    v = list(v)
                setattr(section, name, _check_value("replace()", key, default, v))
        _check_relations(new, "replace()")  # the constraints between keys, as a params file's
        return new

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


SECTIONS = {
    "sensor": SensorParams,
    "adaptive": AdaptiveParams,
    "environment": EnvironmentParams,
    "init": InitParams,
    "timing": TimingParams,
    "options": OptionsParams,
    "simulation": SimulationParams,
}
DYNAMIC_SCALARS = ("norm", "residual")
CHOICES = {"options.heading_tilt": HEADING_TILT_SOURCES, "options.dynamic_scalar": DYNAMIC_SCALARS}
# keys that may be negative (everything else numeric must be >= 0)
SIGNED_KEYS = {"declination_deg", "latitude_deg", "trim_roll_deg", "trim_pitch_deg"}
# measurement σ's (an R of zero would divide by zero once P has converged) and windows that divide
POSITIVE_KEYS = {"acc_std_m_s2", "compass_std_deg", "gnss_acc_std_m_s2", "rest_rate_std_rad_s", "gnss_latency_window_s"}
_YAML11_FLOAT = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+$")
# key -> (low, high): inclusive bounds where "finite and >= 0" is not enough (the value makes the filter useless,
# or is not physics); an open low bound is written as the smallest value that makes sense
RANGES = {
    "environment.gravity_m_s2": (9.5, 10.1),  # Earth's g is 9.78-9.83 m/s²; 0 would silence every δf row
    "environment.declination_deg": (-180.0, 180.0),
    "environment.latitude_deg": (-90.0, 90.0),
    "timing.max_dt_s": (1e-3, 10.0),  # 0 makes every sample a gap
    "init.align_window_s": (0.01, 60.0),  # 1e12 never aligns
    "init.tilt_std_deg": (0.01, 90.0),
    "init.heading_std_deg": (0.01, 180.0),
    "sensor.trim_roll_deg": (-90.0, 90.0),
    "sensor.trim_pitch_deg": (-90.0, 90.0),
    "sensor.gyro_range_rad_s": (0.1, 1e3),
    "sensor.acc_range_m_s2": (10.0, 1e4),
    "sensor.mag_norm_max_gauss": (1e-3, 100.0),
    "sensor.compass_noise_gauss": (0.0, 1.0),
    "adaptive.th_large": (1.0, 1e12),
    "adaptive.k": (0.0, 1e9),
    "adaptive.recovery_s": (0.0, 3600.0),
    "options.rest_time_s": (0.01, 3600.0),
    "options.mag_new_field_s": (0.1, 3600.0),
    "options.acc_lowpass_s": (0.0, 600.0),
    "options.gnss_timeout_s": (0.01, 3600.0),
    "options.gnss_max_pair_s": (0.01, 60.0),
    "options.gnss_latency_s": (0.0, 5.0),
    "options.r_innovation_window_s": (0.01, 3600.0),
    "options.r_reference_rate_hz": (0.0, 1e5),
    "simulation.imu_rate_hz": (1.0, 1e4),
    "simulation.mag_rate_hz": (0.1, 1e4),
    "simulation.gnss_rate_hz": (0.0, 100.0),
    "simulation.mag_dip_deg": (-90.0, 90.0),
    "simulation.declination_deg": (-180.0, 180.0),
    "sensor.gyro_rotation_noise": (0.0, 1.0),  # a fraction of the rotation rate
    "options.gnss_nis_max": (0.0, 1e6),  # a windowed χ² statistic
    "sensor.gyro_notch_min_ratio": (0.0, 1e9),  # a power ratio: the documented setting is 1e4 (40 dB)
    "sensor.gyro_notch_max_att_deg": (0.0, 90.0),
}
# every other number: a physical range from its unit (the key's suffix), longest suffix first.  Wide enough for any
# real sensor or vehicle, narrow enough that a typo of a few orders of magnitude is refused.
UNIT_RANGES = (
    ("_rad_s_sqrt_hz", 0.1, "rad/s/√Hz"),  # gyro angle random walk: MEMS 1e-4..2e-3, the worst phone 3e-3
    ("_rad_s2_sqrt_hz", 0.1, "rad/s²/√Hz"),  # gyro rate random walk
    ("_rad_s_sqrt_s", 100.0, "rad/s/√s"),
    ("_m_s2_sqrt_hz", 10.0, "m/s²/√Hz"),
    ("_per_sqrt_s", 0.1, "1/√s"),
    ("_std_m_s2", 50.0, "m/s²"),  # an accelerometer σ of 5 g is no measurement
    ("_std_rad_s", 10.0, "rad/s"),
    ("_std_deg", 180.0, "deg"),
    ("_rad_s", 100.0, "rad/s"),
    ("_m_s2", 1000.0, "m/s²"),
    ("_m_s", 1000.0, "m/s"),
    ("_deg_s", 1000.0, "deg/s"),
    ("_deg", 180.0, "deg"),
    ("_gauss", 10.0, "gauss"),  # Earth's field is 0.25-0.65 gauss
    ("_hz", 1e5, "Hz"),
    ("_s", 86400.0, "s"),
    ("_sigma", 1e3, "σ"),
    ("_ratio", 1e3, ""),
    ("_tol", 10.0, ""),
    ("scale_init", 1.0, ""),  # a gyro scale-factor error: 1 is 100 %
    ("scale_max", 1.0, ""),
    ("scale_error", 1.0, ""),
)
MAX_ABS = 1e15  # a number of no unit above: finite and at most this in size


def unit_of(key: str) -> str:
    """The unit of a params key, from its suffix ('' when none)."""
    return next((u for suffix, _, u in UNIT_RANGES if key.endswith(suffix)), "")


def range_of(key: str) -> tuple[float, float]:
    """(low, high) of a numeric params key: ``RANGES``, else the physical range of its unit (signed keys are
    symmetric), else ±``MAX_ABS``."""
    if key in RANGES:
        return RANGES[key]
    hi = next((h for suffix, h, _ in UNIT_RANGES if key.endswith(suffix)), None)
    if hi is None:
        return -MAX_ABS, MAX_ABS
    return (-hi if key.split(".")[-1] in SIGNED_KEYS else 0.0), hi
BASE_PAPER = "paper"  # ``base: paper``: the code's built-in defaults, the paper's filter with every option off


def _check_value(path: str, key: str, default: Any, value: Any) -> Any:
    from .yamlfile import short

    where = f"{path}: {key}"
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise ParamsError(f"{where} must be true or false, got {short(value)}")
        return value
    if isinstance(default, (int, float)):
        if isinstance(value, str) and _YAML11_FLOAT.match(value.strip()):
            value = float(value)  # PyYAML reads 1.0e6 (no exponent sign) as a string
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParamsError(f"{where} must be a number, got {short(value)}")
        try:
            value = float(value)
        except OverflowError:
            raise ParamsError(f"{where} is too large, got {short(value)}") from None
        if not math.isfinite(value):
            raise ParamsError(f"{where} must be finite, got {short(value)}")
        if value < 0 and key.split(".")[-1] not in SIGNED_KEYS:
            raise ParamsError(f"{where} must not be negative, got {short(value)}")
        if value == 0 and key.split(".")[-1] in POSITIVE_KEYS:
            what = "a window" if key.endswith("_window_s") else "a measurement σ"
            raise ParamsError(f"{where} must be positive ({what}), got {short(value)}")
        lo, hi = range_of(key)
        if not lo <= value <= hi:
            unit = unit_of(key)
            raise ParamsError(f"{where} must be in [{lo:g}, {hi:g}]{' ' + unit if unit else ''}, got "
                              f"{short(value)}{' ' + unit if unit else ''}")
        return value
    if isinstance(default, list):
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            value = [value] * len(default)
        if not isinstance(value, list) or len(value) != len(default):
            raise ParamsError(f"{where} must be a number or a list of {len(default)} numbers, got {short(value)}")
        return [_check_value(path, key, default[0], v) for v in value]
    if isinstance(default, str):
        choices = CHOICES.get(key)
        if not isinstance(value, str) or (choices and value not in choices):
            raise ParamsError(f"{where} must be one of {', '.join(choices or ('a string',))}, got {short(value)}")
        return value
    raise ParamsError(f"{where}: unsupported value {short(value)}")  # pragma: no cover


def _check_relations(p: "Params", path: str) -> None:
    """Constraints between keys."""
    s = p.sensor
    if not s.mag_norm_min_gauss < s.mag_norm_max_gauss:
        raise ParamsError(f"{path}: sensor.mag_norm_min_gauss ({s.mag_norm_min_gauss:g}) must be below "
                          f"sensor.mag_norm_max_gauss ({s.mag_norm_max_gauss:g})")
    if s.acc_range_m_s2 <= p.environment.gravity_m_s2:
        raise ParamsError(f"{path}: sensor.acc_range_m_s2 ({s.acc_range_m_s2:g}) must exceed gravity: every sample "
                          f"at rest would count as saturated")
    for key in ("noise_arw_bounds_rad_s_sqrt_hz", "noise_acc_std_bounds_m_s2"):
        lo, hi = getattr(p.options, key)
        if lo > hi:
            raise ParamsError(f"{path}: options.{key} must be [floor, ceiling] with floor <= ceiling, got {[lo, hi]}")
    lo, hi = p.options.gnss_latency_search_s
    if not 0.0 <= lo <= hi <= 2.0:
        raise ParamsError(f"{path}: options.gnss_latency_search_s must be [low, high] with 0 <= low <= high <= 2 s, "
                          f"got {[lo, hi]}")


def params_from_dict(data: Any, path: str = "<params>", start: "Params | None" = None) -> Params:
    """Validate a parsed YAML mapping and build ``Params``: the keys given replace those of ``start`` (the code's
    built-in defaults, the paper's filter, when None).  ``load_params`` resolves the file's ``base``."""
    from .yamlfile import short

    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: top level must be a mapping of sections, got {type(data).__name__}")
    p = start.replace() if start is not None else Params()
    for key, value in data.items():
        if key == "base":
            continue
        if key == "strategy":
            if not isinstance(value, str) or value not in L.STRATEGIES:
                raise ParamsError(f"{path}: strategy must be one of {', '.join(L.STRATEGIES)}, got {short(value)}")
            p.strategy = value
            continue
        if key not in SECTIONS:
            raise ParamsError(f"{path}: unknown key {short(key)} (known: base, strategy, {', '.join(SECTIONS)})")
        if value is None:
            continue
        if not isinstance(value, dict):
            raise ParamsError(f"{path}: section '{key}' must be a mapping, got {short(value)}")
        section = getattr(p, key)
        names = {f.name for f in dataclasses.fields(section)}
        for name, v in value.items():
            if name not in names:
                raise ParamsError(f"{path}: unknown key {short(f'{key}.{name}')} (known in {key}: "
                                  f"{', '.join(sorted(names))})")
            setattr(section, name, _check_value(path, f"{key}.{name}", getattr(section, name), v))
    _check_relations(p, path)
    return p


def resolve_params_path(name: str | Path) -> Path:
    """A path, or the name of a shipped set (``default``, ``ardupilot``, ``xsens_mti``, ``ardupilot_sitl``).  A name
    is a path only when it is written as one (a ``.yaml`` suffix or a directory separator) or names a file: a
    folder ``./broad`` does not shadow a set of that name."""
    path = Path(name)
    text = str(name)
    if path.suffix in (".yaml", ".yml") or "/" in text or "\\" in text or path.is_file():
        return path
    shipped = PARAMS_DIR / f"{name}.yaml"
    return shipped if shipped.exists() or not path.exists() else path


def load_params(name: str | Path | None = None, overrides=()) -> Params:
    """Load and validate a params YAML (a path or a shipped name); ``None`` gives ``params/default.yaml``.

    A file lists only what it changes: it starts from its ``base`` — ``params/default.yaml`` unless it says
    ``base: paper`` (the code's built-in defaults: the paper's filter, every option off; what the shipped sets
    use) or names another set.  ``overrides``: ``section.key=value`` strings (``--set``), applied last."""
    p = _load_with_base(name if name is not None else "default", ())
    for text in overrides:
        p = apply_override(p, text)
    return p


def _load_with_base(name, chain: tuple) -> Params:
    from .yamlfile import read_yaml, short

    path = resolve_params_path(name)
    shipped = ", ".join(sorted(q.stem for q in PARAMS_DIR.glob("*.yaml") if q.stem != "can_plain_example"))
    data = read_yaml(path, "params file", f"give an existing YAML file or one of {shipped}", ParamsError)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ParamsError(f"{path}: top level must be a mapping of sections, got {type(data).__name__}")
    base = data.get("base", "default")
    if not isinstance(base, str) or not base:
        raise ParamsError(f"{path}: base must be 'paper', 'default' or a params file, got {short(base)}")
    key = str(path.resolve()) if path.exists() else str(path)
    if base == BASE_PAPER:
        start = Params()
    else:
        base_path = resolve_params_path(base)
        if not base_path.is_absolute() and not base_path.exists() and (path.parent / base).exists():
            base_path = path.parent / base  # a path relative to the file that names it
        if base_path.resolve() == path.resolve():
            raise ParamsError(f"{path}: a params file cannot be its own base (say base: paper)")
        if str(base_path.resolve()) in chain or len(chain) >= 4:
            raise ParamsError(f"{path}: base {short(base)} loops back or nests too deep")
        start = _load_with_base(base_path, chain + (key,))
    return params_from_dict(data, str(path), start=start)


def apply_override(p: Params, text: str) -> Params:
    """One ``section.key=value`` (``strategy=...`` too); the value is YAML (``0.5``, ``true``, ``[1, 2]``) and is
    validated as in a file."""
    from .yamlfile import parse_yaml, short

    key, sep, raw = str(text).partition("=")
    key = key.strip()
    if not sep or not key:
        raise ParamsError(f"--set {short(text)}: give section.key=value, e.g. --set adaptive.k=2")
    value = parse_yaml(raw, f"--set {key}", ParamsError)
    if key == "strategy":
        data = {"strategy": value}
    elif "." in key:
        sec, name = key.split(".", 1)
        data = {sec: {name: value}}
    else:
        raise ParamsError(f"--set {short(text)}: give section.key=value (sections: {', '.join(SECTIONS)})")
    return params_from_dict(data, "--set", start=p)


def derive_coefficients(p: Params) -> np.recarray:
    """The kernel's coefficients (``core.state.Coefficients``, by name) from ``Params``: SI units, variances, flags
    as 0/1."""
    cr = new_coefficients()
    c = cr[0]
    s, a, e, i = p.sensor, p.adaptive, p.environment, p.init
    d2r = math.pi / 180.0
    c.g = e.gravity_m_s2
    c.strategy = L.STRATEGIES[p.strategy]
    c.arw2 = s.gyro_arw_rad_s_sqrt_hz ** 2
    c.rrw2 = s.gyro_rrw_rad_s2_sqrt_hz ** 2
    c.sfs2 = s.gyro_scale_stability_per_sqrt_s ** 2
    for k in range(3):
        c.sa2[k] = s.acc_std_m_s2[k] ** 2
    c.spsi2 = (s.compass_std_deg * d2r) ** 2
    c.k = a.k
    c.th_acc = a.th_acc_m_s2
    c.th_l = a.th_large
    c.decl = e.declination_deg * d2r
    c.decl_cos, c.decl_sin = math.cos(c.decl), math.sin(c.decl)
    c.mag_noise = s.compass_noise_gauss
    if e.earth_rate:
        omega = 7.292115e-5  # rad/s
        lat = e.latitude_deg * d2r
        c.wie[0], c.wie[1], c.wie[2] = omega * math.cos(lat), 0.0, -omega * math.sin(lat)
    c.align_win = i.align_window_s
    c.align_bias = 1.0 if i.align_gyro_bias else 0.0
    c.align_gyr_std = i.still_gyro_std_rad_s
    c.align_acc_std = i.still_acc_std_m_s2
    c.p0_tilt2 = (i.tilt_std_deg * d2r) ** 2
    c.p0_head2 = (i.heading_std_deg * d2r) ** 2
    c.p0_bias2 = s.gyro_bias_init_rad_s ** 2
    c.p0_scale2 = s.gyro_scale_init ** 2
    c.gyr_range = s.gyro_range_rad_s
    c.acc_range = s.acc_range_m_s2
    c.mag_min = s.mag_norm_min_gauss
    c.mag_max = s.mag_norm_max_gauss
    c.max_dt = p.timing.max_dt_s
    c.alpha0 = math.sqrt(sum(v * v for v in s.acc_std_m_s2))  # §3.3.2 non-acceleration bound
    c.head_min_horiz = 0.05
    c.acc_gate = a.acc_gate_sigma
    c.head_gate = a.heading_gate_sigma
    c.recovery_s = a.recovery_s
    c.gb_max = s.gyro_bias_max_rad_s
    c.gs_max = s.gyro_scale_max
    o = p.options
    c.head_tilt = float(HEADING_TILT_SOURCES.index(o.heading_tilt))
    c.head_hi = 1.0 if o.heading_in_high_acc else 0.0
    c.head_rate = 1.0 if o.heading_rate_aware else 0.0
    c.alpha_mode = float(DYNAMIC_SCALARS.index(o.dynamic_scalar))
    c.rest_bias = 1.0 if o.rest_bias else 0.0
    c.rest_gyr = o.rest_gyro_rad_s
    c.rest_acc = o.rest_acc_m_s2
    c.rest_time = o.rest_time_s
    c.rest_r = o.rest_rate_std_rad_s ** 2
    c.mag_reject = 1.0 if o.mag_reject else 0.0
    c.mag_norm_thr = o.mag_norm_tol
    c.mag_dip_thr = o.mag_dip_tol_deg * d2r
    c.mag_new_field = o.mag_new_field_s
    c.mag_soft_max = o.mag_soft_max_deg * d2r
    c.acc_lp = o.acc_lowpass_s
    c.alpha_lp = 1.0 if o.alpha_lowpass else 0.0
    c.gnss = 1.0 if o.gnss_accel else 0.0
    c.gnss_lag = o.gnss_latency_s
    c.gnss_r = o.gnss_acc_std_m_s2 ** 2
    c.gnss_timeout = o.gnss_timeout_s
    c.gnss_gate = o.gnss_gate_sigma
    c.gnss_max_dt = o.gnss_max_pair_s
    c.gnss_nis_tau = o.gnss_nis_window_s
    c.gnss_nis_max = o.gnss_nis_max
    c.gnss_resume_s = o.gnss_resume_s
    c.gnss_sacc_max = o.gnss_max_speed_acc_m_s
    c.gnss_span = o.gnss_span_s
    c.gnss_span_gate = o.gnss_span_gate_sigma
    c.gnss_vel_var = o.gnss_vel_std_m_s ** 2
    c.gnss_span_max = o.gnss_span_max_s
    c.gnss_lag_std = o.gnss_latency_std_s
    c.gnss_confirm = o.gnss_confirm_s
    c.lag_lo, c.lag_hi = o.gnss_latency_search_s
    c.lag_tau = o.gnss_latency_window_s
    c.head_tilt_upd = 1.0 if o.heading_corrects_tilt else 0.0
    c.gap_rate_walk = p.timing.gap_rate_walk_rad_s_sqrt_s
    c.p_att_min = (0.01 * d2r) ** 2  # covariance.py: floor of the attitude variances, (0.01°)²
    c.p_tilt_max = (0.5 * math.pi) ** 2
    c.p_head_max = math.pi ** 2
    c.spike_gyr = s.spike_gyro_rad_s
    c.spike_acc = s.spike_acc_m_s2
    c.rot_noise = s.gyro_rotation_noise
    c.notch_ratio = s.gyro_notch_min_ratio
    c.notch_max_rate = s.gyro_notch_max_rate_hz
    c.notch_max_att = math.radians(s.gyro_notch_max_att_deg)
    c.noise_from_rest = 1.0 if o.noise_from_rest else 0.0
    c.arw_min, c.arw_max = o.noise_arw_bounds_rad_s_sqrt_hz
    c.acc_std_min, c.acc_std_max = o.noise_acc_std_bounds_m_s2
    c.r_innov = 1.0 if o.r_from_innovations else 0.0
    c.r_innov_tau = o.r_innovation_window_s
    c.r_innov_max = o.r_innovation_max_m_s2 ** 2
    c.r_ref_dt = 1.0 / o.r_reference_rate_hz if o.r_reference_rate_hz > 0.0 else 0.0
    from .core.covariance import p_bounds

    p_bounds(c)
    return cr
