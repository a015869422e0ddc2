"""Settings of ``mav-ahrs run``: one dataclass, loadable from YAML (``--config``); command-line flags override."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import MavAhrsError
from ..params import _YAML11_FLOAT

IMU_CHOICES = ("auto", "HIGHRES_IMU", "SCALED_IMU", "SCALED_IMU2", "SCALED_IMU3", "RAW_IMU")


@dataclass
class RunConfig:
    master: str = "udpin:127.0.0.1:14550"  # pymavlink connection string of the autopilot link
    can: str = ""  # instead of --master: a python-can bus INTERFACE:CHANNEL (socketcan:can0, virtual:x, ...)
    can_profile: str = "dronecan"  # dronecan | a plain-profile YAML
    can_node: int = 0  # DroneCAN IMU node (0 = the first seen)
    system_id: int = 1  # MAVLink system id of the telemetry when the IMU comes from CAN
    out: list = field(default_factory=list)  # more links the telemetry goes to (ground stations)
    params: str = "default"  # params YAML or shipped name
    target_system: int = 0  # autopilot system id to follow; 0 = the first autopilot heard
    component_id: int = 191  # MAV_COMP_ID_ONBOARD_COMPUTER
    imu_message: str = "auto"  # auto | HIGHRES_IMU | SCALED_IMU | SCALED_IMU2 | SCALED_IMU3 | RAW_IMU
    imu_rate_hz: float = 50.0  # rate asked for with SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM
    attitude_rate_hz: float = 50.0  # ATTITUDE_QUATERNION rate (in sensor time)
    telemetry_rate_hz: float = 5.0  # NAMED_VALUE_FLOAT rate
    heartbeat_rate_hz: float = 1.0
    warn_threshold_deg: float = 10.0  # STATUSTEXT when the attitude differs from the autopilot's by more
    warn_interval_s: float = 10.0  # at most one such warning per interval
    declination_timeout_s: float = 3.0  # wait this long for COMPASS_DEC before using params' declination
    imu_timeout_s: float = 2.0  # no IMU for this long: ask again (auto: fall back to the next message)
    silence_report_s: float = 1.0  # a link silent longer than this is reported as a gap when data resumes
    heartbeat_timeout_s: float = 0.0  # give up if no autopilot heartbeat within this (0 = wait forever)
    duration_s: float = 0.0  # stop after this long (0 = run until SIGINT/SIGTERM)
    status_interval_s: float = 10.0  # a status line on stdout this often (0 = never)
    signing_key_file: str = ""  # MAVLink 2 signing: a file holding the 32-byte key (raw or 64 hex digits)
    signing_passphrase: str = ""  # ... or a passphrase, hashed with SHA-256 as MAVProxy does
    allow_unsigned: bool = False  # with signing: still accept unsigned incoming messages
    signing_state: str = ""  # where the last signing timestamps are kept (default ~/.cache/mav-ahrs/signing/)
    reset_signing_state: bool = False  # start that file afresh (a damaged one, or one made for another key)
    record: str = ""  # write every accepted message from the autopilot to this .tlog
    csv: str = ""  # write the estimates (replay's CSV columns) to this file
    latency_s: float = -1.0  # the longest a sample waits before it is processed, s: the service wakes once per
    #   this (what arrived meanwhile waits in the socket's buffer) and handles all of it; -1 (default) = one
    #   output period (1 / attitude_rate_hz), at most 50 ms; 0 = wake per datagram (lowest latency, most CPU).
    #   Same estimates.
    fast_lane: bool = True  # the plain HIGHRES_IMU packets decoded and estimated in blocks (live/fastlane.py): on UDP
    #   (64-bit Linux) read many datagrams per system call, on a serial or TCP link taken from each read; false:
    #   every packet through the per-packet path.  Same estimates.


# numeric settings: (low, high) inclusive; rates must be > 0 (low given as the smallest sensible value)
RANGES = {
    "can_node": (0, 127), "system_id": (1, 255), "target_system": (0, 255), "component_id": (0, 255),
    "imu_rate_hz": (0.1, 10000.0), "attitude_rate_hz": (0.1, 10000.0), "telemetry_rate_hz": (0.01, 1000.0),
    "heartbeat_rate_hz": (0.01, 100.0), "warn_threshold_deg": (0.0, 360.0), "warn_interval_s": (0.0, 86400.0),
    "declination_timeout_s": (0.0, 3600.0), "imu_timeout_s": (0.05, 3600.0), "silence_report_s": (0.0, 3600.0),
    "heartbeat_timeout_s": (0.0, 86400.0), "duration_s": (0.0, 1e7), "status_interval_s": (0.0, 86400.0),
    "latency_s": (-1.0, 0.05),  # MAX_WAKE_S
}


AT_LEAST_OR_ZERO = {"status_interval_s": 0.1}  # 0 switches it off; anything else at least this (1e-9: a flood)


def _unit(name: str) -> str:
    return " Hz" if name.endswith("_hz") else " s" if name.endswith("_s") else " deg" if name.endswith("_deg") else ""


MAX_WAKE_S = 0.05  # the longest wake period: a UDP socket's default buffer (~212 kB) holds about 250 datagrams,
#   a quarter of a second of a 1 kHz stream; waiting longer would let the kernel drop samples


def wake_period_s(cfg: RunConfig) -> float:
    """The batching period: ``latency_s``, or one output period when it is -1 (any negative value), at most
    MAX_WAKE_S (a slow output rate does not make the samples wait for it)."""
    return min(1.0 / cfg.attitude_rate_hz if cfg.latency_s < 0 else cfg.latency_s, MAX_WAKE_S)


def load_run_config(path: str | None, note=None) -> RunConfig:
    """The settings of ``path`` (YAML) over the defaults.  ``note``: told when the file sets nothing (an empty
    file, or only comments), with the defaults it leaves, so an empty file never silently waits on the default
    port."""
    cfg = RunConfig()
    if not path:
        return cfg
    from ..yamlfile import read_yaml, short

    p = Path(path)
    data = read_yaml(p, "config file", "give an existing YAML file")
    if data is None or data == {}:
        if note is not None:
            note(f"config file {p} sets nothing: running with the defaults (master {cfg.master}, out "
                 f"{', '.join(cfg.out) or 'none'}, params {cfg.params}, imu {cfg.imu_message}); see "
                 f"deploy/mav-ahrs.yaml for every key")
        data = {}
    if not isinstance(data, dict):
        raise MavAhrsError(f"config file {p}: top level must be a mapping of settings")
    fields = {f.name: f for f in dataclasses.fields(RunConfig)}
    for key, value in data.items():
        if key not in fields:
            raise MavAhrsError(f"config file {p}: unknown key {short(key)} (known: {', '.join(fields)})")
        default = getattr(cfg, key)
        if isinstance(default, float) and isinstance(value, str) and _YAML11_FLOAT.match(value.strip()):
            value = float(value)  # PyYAML reads 1e-9 (no dot) as a string, as in params files
        ok = (isinstance(value, list) and all(isinstance(v, str) for v in value) if isinstance(default, list)
              else isinstance(value, bool) if isinstance(default, bool)
              else isinstance(value, (int, float)) and not isinstance(value, bool) if isinstance(default, (int, float))
              else isinstance(value, str))
        if not ok:
            raise MavAhrsError(f"config file {p}: {key} must be {type(default).__name__}, got {short(value)}")
        if isinstance(default, int) and not isinstance(default, bool) and isinstance(value, float):
            if not value.is_integer():
                raise MavAhrsError(f"config file {p}: {key} must be a whole number, got {short(value)}")
        if isinstance(default, list) and len(value) > 16:
            raise MavAhrsError(f"config file {p}: {key}: at most 16 entries, got {len(value)}")
        if isinstance(default, (int, float)) and not isinstance(default, bool):
            try:
                finite = math.isfinite(value)
            except OverflowError:
                finite = False
            if not finite or abs(value) > 1e15:
                raise MavAhrsError(f"config file {p}: {key} must be a finite number, got {short(value)}")
            value = type(default)(value)
        setattr(cfg, key, value)
    validate(cfg, f"config file {p}")
    return cfg


def validate(cfg: RunConfig, where: str = "run settings") -> None:
    """Every setting in range: numbers finite and inside ``RANGES`` (a NaN rate would crash the service once an
    autopilot appears, an infinite duration never stops), choices known."""
    from ..yamlfile import short

    if cfg.imu_message not in IMU_CHOICES:
        raise MavAhrsError(f"{where}: imu_message must be one of {', '.join(IMU_CHOICES)}, got "
                           f"{short(cfg.imu_message)}")
    for name, (lo, hi) in RANGES.items():
        v = getattr(cfg, name)
        unit = _unit(name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not lo <= v <= hi:
            raise MavAhrsError(f"{where}: {name} must be a finite number in [{lo:g}, {hi:g}]{unit}, got {short(v)}"
                               f"{unit}")
        if name in AT_LEAST_OR_ZERO and 0 < v < AT_LEAST_OR_ZERO[name]:
            raise MavAhrsError(f"{where}: {name} must be 0 (never) or at least {AT_LEAST_OR_ZERO[name]:g}{unit}, "
                               f"got {short(v)}{unit}")
    for name in ("master", "can", "can_profile", "params", "signing_key_file", "signing_passphrase", "record",
                 "csv", "signing_state"):
        v = getattr(cfg, name)
        if len(v) > 4096 or "\x00" in v:
            raise MavAhrsError(f"{where}: {name} is not a usable string ({short(v)})")
