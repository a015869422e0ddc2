"""Telemetry built from the public estimate: ATTITUDE_QUATERNION, NAMED_VALUE_FLOAT and a STATUSTEXT warning.

NAMED_VALUE_FLOAT names (at ``telemetry_rate_hz``, see README):
  AHRS_MODE  adaptive mode (-1 align, 0 non-acc, 1 low-acc, 2 high-acc)     AHRS_ALPHA dynamic scalar α, m/s²
  AHRS_GBX/Y/Z gyro bias estimate, rad/s                                       AHRS_HSTD  heading 1σ, deg
  AHRS_TSTD  tilt 1σ, deg (the RMS of the 2-D tilt error: √(P_NN + P_EE + the consider variance, core/consider.py))
  AHRS_DATT  attitude difference to the autopilot's ATTITUDE, deg (total)    AHRS_DYAW  its yaw part, deg
  AHRS_SKIP  IMU samples the estimator skipped (non-finite, saturated, time order)
  AHRS_GAPS  link gaps so far (the link silent for longer than silence_report_s)
  AHRS_GNSS  1 while the δf rows are GNSS-aided (option gnss_accel), 0 not, −1 GNSS rejected in the last 10 s
  AHRS_RECOV re-initialisations from the sensors so far (adaptive.recovery_s)
  AHRS_SIGRJ incoming packets refused by the signing check (bad signature, replayed, too old, unsigned)
Both our attitude and the autopilot's are the vehicle's (trim applied), so AHRS_DATT compares like with like.
"""
from __future__ import annotations

import math
import time

from ..core.quat import quat_conj, quat_from_euler, quat_mul
from ..io.sinks import MODE_IDS
from .encode import attitude_quaternion, named_value_float
from .protocol import MAV_SEVERITY_WARNING, STATUSTEXT_LEN


def attitude_difference_deg(e, ap) -> tuple[float, float]:
    """(total angle, yaw difference) in deg between an Estimate and an AutopilotAttitude (NaN without one)."""
    if ap is None:
        return math.nan, math.nan
    d = quat_mul(e.q_nb, quat_conj(quat_from_euler(ap.roll_rad, ap.pitch_rad, ap.yaw_rad)))
    total = math.degrees(2.0 * math.acos(min(1.0, abs(float(d[0])))))
    return total, math.degrees(math.remainder(e.yaw_rad - ap.yaw_rad, 2 * math.pi))


class TelemetrySink:
    """A session sink: sends to ``send(msg)`` at the configured rates (in sensor time), once aligned."""

    def __init__(self, mav, send, cfg, session, counters):
        self.mav = mav  # an encoder (pymavlink MAVLink object)
        self.send = send
        self.cfg = cfg
        self.session = session
        self.counters = counters  # the service's link counters (link_gaps, warnings)
        self.next_att_t = -1e18
        self.next_nvf_t = -1e18
        self.last_warn_wall = -1e9
        self.att_diff = (math.nan, math.nan)
        self.signing_rejected = None  # a callable giving the signing rejections, with signing

    def on_reboot(self) -> None:
        self.next_att_t = self.next_nvf_t = -1e18

    def next_due_s(self) -> float:
        """The sensor time from which ``on_estimate`` sends something (``Session.push_imu_block`` stops there)."""
        return min(self.next_att_t, self.next_nvf_t)

    def due(self, t_s: float) -> bool:
        """Will ``on_estimate`` at sensor time ``t_s`` send anything?  (The session builds the estimate only then.)"""
        return t_s >= self.next_att_t or t_s >= self.next_nvf_t

    def on_estimate(self, e, status: int) -> None:
        if not e.aligned:
            return
        t = e.time_s
        if t >= self.next_att_t:
            r = self.cfg.attitude_rate_hz
            self.next_att_t = max(self.next_att_t + 1.0 / r, t - 0.5 / r)
            self.send_attitude(e)
        if t >= self.next_nvf_t:
            self.next_nvf_t = max(self.next_nvf_t + 1.0 / self.cfg.telemetry_rate_hz, t)
            self.send_values(e)

    def send_attitude(self, e) -> None:
        self.send(attitude_quaternion(int(round(e.time_s * 1e3)), e.q_nb, e.rate_rad_s))

    def send_values(self, e) -> None:
        m = self.mav
        tb = int(round(e.time_s * 1e3)) & 0xFFFFFFFF
        total, dyaw = attitude_difference_deg(e, self.session.ap_att)
        self.att_diff = (total, dyaw)
        values = [("AHRS_MODE", float(MODE_IDS[e.mode])), ("AHRS_ALPHA", e.alpha_m_s2),
                  ("AHRS_GBX", float(e.gyro_bias_rad_s[0])), ("AHRS_GBY", float(e.gyro_bias_rad_s[1])),
                  ("AHRS_GBZ", float(e.gyro_bias_rad_s[2])), ("AHRS_HSTD", math.degrees(e.heading_std_rad)),
                  ("AHRS_TSTD", math.degrees(e.tilt_std_rad)),
                  ("AHRS_DATT", total), ("AHRS_DYAW", dyaw),
                  ("AHRS_SKIP", float(self.session.n.rejected)), ("AHRS_GAPS", float(self.counters.link_gaps)),
                  ("AHRS_GNSS", float(e.gnss_state)), ("AHRS_RECOV", float(e.recoveries))]
        if self.signing_rejected is not None:
            values.append(("AHRS_SIGRJ", float(self.signing_rejected())))
        for name, v in values:
            self.send(named_value_float(tb, name.encode(), v))
        now = time.monotonic()
        if (math.isfinite(total) and total > self.cfg.warn_threshold_deg
                and now - self.last_warn_wall >= self.cfg.warn_interval_s):
            self.last_warn_wall = now
            self.counters.warnings += 1
            # <= 50 characters (STATUSTEXT), with the likely cause we can see
            text = (f"mav-ahrs: {total:.0f} deg off AP: {e.cause}" if e.cause
                    else f"mav-ahrs: attitude {total:.1f} deg off autopilot")
            self.send(m.statustext_encode(MAV_SEVERITY_WARNING, text.encode()[:STATUSTEXT_LEN]))
