"""What the autopilot tells us about the vehicle: declination, board→vehicle trim and its compass noise.

One reader of ArduPilot's parameters, shared by the live link, telemetry logs and dataflash logs:

* ``COMPASS_DEC`` (rad, east positive) is the declination;
* with ``COMPASS_AUTODEC`` set and COMPASS_DEC 0 (ArduPilot logs 0 before its GPS fix), the declination comes from
  the World Magnetic Model at the first 3-D fix, as the autopilot does;
* ``AHRS_TRIM_X`` / ``AHRS_TRIM_Y`` (rad) turn the IMU board's attitude into the vehicle's (ArduPilot's ATT);
* the magnetometer noise its EKF fuses the compass with (gauss per axis: ``EK3_MAG_M_NSE``, ``EK2_MAG_M_NSE``, or
  Copter 3.3's ``EKF_MAG_NOISE``, the one of ``AHRS_EKF_TYPE`` first; PX4's ``EKF2_MAG_NOISE``) sizes the heading
  row with option ``compass_noise_from_autopilot``: the vehicle's integrator set it for this airframe's motors and wiring.  The
  session does not wait for it (an autopilot without that EKF has none); it applies when it arrives.

A source that gives no declination (a CAN bus, a telemetry log without COMPASS_DEC: ``wmm_when_no_declination``)
takes the WMM declination at its first 3-D fix as ArduPilot's default (COMPASS_AUTODEC 1) does, unless the params
give one (non-zero ``environment.declination_deg``).  The model is evaluated on the fix's date (GPS week and time
in a dataflash log, the record time of a telemetry log, the receive time live; today's when there is none).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from .io.mavmsg import valid_fix
from .samples import GpsFix, ParamValue

DECLINATION = "COMPASS_DEC"
AUTODEC = "COMPASS_AUTODEC"
TRIM_X = "AHRS_TRIM_X"
TRIM_Y = "AHRS_TRIM_Y"
ARDUPILOT_PARAMS = (DECLINATION, AUTODEC, TRIM_X, TRIM_Y)  # what the session waits for from an ArduPilot
EKF_TYPE = "AHRS_EKF_TYPE"
EKF_TYPES = {0: "DCM", 2: "EKF2", 3: "EKF3", 10: "SITL", 11: "external"}  # AHRS_EKF_TYPE: the estimator behind ATT
MAG_NOISE = {"EKF3": "EK3_MAG_M_NSE", "EKF2": "EK2_MAG_M_NSE", "EKF1": "EKF_MAG_NOISE"}  # its compass noise, gauss
PX4_MAG_NOISE = "EKF2_MAG_NOISE"  # PX4's EKF2: the same quantity (gauss per axis); a PX4 has no AHRS_EKF_TYPE
# every parameter the sources read and pass on; the live link asks for them in this order, and an autopilot answers
# in order: the ones not waited for first, so that they are known when the gate opens
VEHICLE_PARAMS = (EKF_TYPE, *MAG_NOISE.values(), PX4_MAG_NOISE) + ARDUPILOT_PARAMS
# the values ArduPilot itself accepts (COMPASS_DEC ±π rad; AHRS_TRIM_X/Y ±10°; AUTODEC 0/1): anything else in a
# PARAM_VALUE or PARM record is a damaged or hostile value and is ignored (and counted)
PARAM_RANGES = {DECLINATION: (-math.pi, math.pi), AUTODEC: (0.0, 1.0), TRIM_X: (-0.1746, 0.1746),
                TRIM_Y: (-0.1746, 0.1746), EKF_TYPE: (0.0, 11.0),
                **{n: (0.01, 0.5) for n in (*MAG_NOISE.values(), PX4_MAG_NOISE)}}  # ArduPilot's range; PX4's 0.001-1


def estimator_of(params: dict) -> str:
    """The estimator ATT / ATTITUDE comes from, by the autopilot's parameters (ArduPilot): "DCM", "EKF1"…"EKF3",
    "SITL", "external", or "" when the parameters do not say."""
    if EKF_TYPE in params:
        v = params[EKF_TYPE]
        return EKF_TYPES.get(int(v), f"type {v:g}")
    if "AHRS_EKF_USE" in params:  # 3.2: EKF1 or DCM
        return "EKF1" if params["AHRS_EKF_USE"] else "DCM"
    if any(k.startswith("EKF_") and k not in ("EKF_ACTION", "EKF_CHECK_THRESH") for k in params):
        return "EKF1"  # 3.3-3.4 Copter: EKF1 always (parameters EKF_*)
    return ""


def fix_date(fix: GpsFix):
    """The date of a fix (``datetime.date``), or None when the source gave none (or an implausible one)."""
    import datetime

    if not (math.isfinite(fix.utc_s) and 631_152_000.0 <= fix.utc_s <= 4_102_444_800.0):  # 1990 .. 2100
        return None
    return datetime.datetime.fromtimestamp(fix.utc_s, datetime.timezone.utc).date()


def wmm_declination_rad(fix: GpsFix) -> float:
    """Declination (rad, east positive) of the World Magnetic Model at a fix, on the fix's date (today's when the
    source gives none: the ``ahrs`` package's WMM)."""
    from ahrs.utils import WMM

    return math.radians(WMM(date=fix_date(fix), latitude=fix.lat_deg, longitude=fix.lon_deg,
                            height=fix.alt_m / 1000.0).D)


@dataclass
class VehicleSettings:
    """The autopilot's parameters seen so far and the first GPS fix; ``declination()`` / ``trim()`` /
    ``compass_noise()`` resolve them."""

    values: dict = field(default_factory=dict)  # parameter name -> value
    sources: dict = field(default_factory=dict)  # parameter name -> the parameter it came from (EKF2_MAG_DECL)
    fix: GpsFix | None = None
    wmm_rad: float | None = None
    notes: list = field(default_factory=list)
    rejected: int = 0  # parameters and fixes ignored: non-finite or outside what ArduPilot accepts
    wmm_when_no_declination: bool = False  # no COMPASS_DEC from the source: WMM at the first fix (module doc)

    def apply(self, ev) -> bool:
        """Take a ParamValue or GpsFix; True if it changes the declination, the trim or the compass noise.
        Non-finite and out-of-range values (``PARAM_RANGES``; a fix off the globe) are ignored and counted in ``rejected``."""
        before = self._resolved()
        if isinstance(ev, ParamValue):
            if ev.name not in VEHICLE_PARAMS:
                return False
            lo, hi = PARAM_RANGES[ev.name]
            if not (math.isfinite(ev.value) and lo <= ev.value <= hi):
                self.rejected += 1
                self.notes.append(f"ignored {ev.name} = {ev.value:g}: outside [{lo:g}, {hi:g}]")
                return False
            self.values[ev.name] = float(ev.value)
            self.sources[ev.name] = ev.source or ev.name
        elif isinstance(ev, GpsFix):
            if self.fix is not None:
                return False
            if not valid_fix(ev.lat_deg, ev.lon_deg, ev.alt_m):
                self.rejected += 1
                return False
            self.fix = ev
        else:
            return False
        return self._resolved() != before

    def _wmm(self) -> float | None:
        """The WMM declination at the first fix (computed once, when first wanted), NaN when it cannot be."""
        if self.fix is None:
            return None
        if self.wmm_rad is None:
            try:
                self.wmm_rad = wmm_declination_rad(self.fix)
            except Exception as e:  # no ahrs package, or a model error: keep COMPASS_DEC and say so
                self.wmm_rad = math.nan
                self.notes.append(f"the WMM declination at the GPS fix could not be computed ({e}): "
                                  f"declination stays as it was")
        return self.wmm_rad

    def _resolved(self):
        return self.declination(), self.trim(), self.compass_noise()

    def _wants_wmm(self) -> bool:
        if self.wmm_when_no_declination and DECLINATION not in self.values:
            return True
        return self.values.get(AUTODEC, 0.0) != 0.0 and self.values.get(DECLINATION, 0.0) == 0.0

    def autodec_pending(self) -> bool:
        """True while AUTODEC asks for the WMM declination and no fix has arrived yet."""
        return self._wants_wmm() and self.fix is None

    def has_all(self, names) -> bool:
        return all(n in self.values for n in names)

    def declination(self):
        """(rad, source) or None when the autopilot has not told us."""
        if self._wants_wmm():
            w = self._wmm()
            if w is not None and math.isfinite(w):
                f = self.fix
                why = ("COMPASS_AUTODEC; COMPASS_DEC is 0" if self.values.get(AUTODEC, 0.0) != 0.0
                       else "no declination from the source, none in the params")
                d = fix_date(f)
                when = f"model date {d.isoformat()}" if d else "no date in the log: today's model"
                return w, f"WMM at the first GPS fix {f.lat_deg:.4f}, {f.lon_deg:.4f} ({why}; {when})"
        if DECLINATION in self.values:
            return self.values[DECLINATION], self.sources.get(DECLINATION, DECLINATION)
        return None

    def compass_noise(self):
        """(gauss, parameter name) of the EKF's magnetometer noise (the running EKF's first), or None."""
        first = MAG_NOISE.get(estimator_of(self.values))
        for name in (first, *MAG_NOISE.values(), PX4_MAG_NOISE):
            if name in self.values:
                return self.values[name], name
        return None

    def trim(self):
        """(roll, pitch) rad or None."""
        if TRIM_X in self.values or TRIM_Y in self.values:
            return self.values.get(TRIM_X, 0.0), self.values.get(TRIM_Y, 0.0)
        return None
