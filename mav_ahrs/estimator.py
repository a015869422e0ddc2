"""The estimator's public API, in the spirit of vqf: ``Estimator(params)`` with one update per sensor and a batch call.

    est = Estimator(load_params("default"))
    est.update_mag(mag_gauss)                    # whenever a magnetometer sample arrives (used at the next IMU epoch)
    est.update_imu(t_s, gyr_rad_s, acc_m_s2)     # drives prediction + accelerometer rows (+ heading row if new mag)
    e = est.estimate()                           # Estimate: q_nb, Euler, mode, α, biases, P diagonal ...

    out = estimate_batch(t_s, gyr, acc, mag, has_mag, params)   # offline arrays, same kernel

Both paths call the same compiled kernel (``core.akf.process_imu``), so a live run and a replay of its log agree
sample for sample.  The filter runs in the IMU board's frame; everything public (``estimate()``, ``quaternion``,
batch ``q_nb``) is the vehicle's attitude, board ⊗ trim⁻¹.  Sources, the vehicle gate and reboots are the
``session``'s business, not this class's.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .core import akf
from .core import state as L
from .core._jit import kernel_view
from .core.cause import CAUSE_GNSS, cause_text
from .core.state import COEF_DTYPE, STATE_DTYPE, new_state
from .core.quat import quat_conj, quat_from_euler, quat_mul, quat_to_euler
from .params import Params, derive_coefficients


# the counters ``Estimator.stats`` reports -> their FilterState fields
STATS_FIELDS = {
    "imu": "n_imu", "mag": "n_mag", "skipped_nonfinite": "skip_nonfinite", "skipped_saturated": "skip_saturated",
    "skipped_time": "skip_time", "skipped_mag": "skip_mag",
    "imu_gaps": "imu_gaps",  # IMU steps longer than timing.max_dt_s (not link gaps)
    "heading_updates": "n_head_upd", "gated": "n_gated", "rest_updates": "n_rest_upd", "mag_rejected": "n_mag_rej", "mag_deweighted": "n_mag_soft",
    "recoveries": "n_recover", "bounded": "n_bounded",
    "gnss": "n_gnss", "skipped_gnss": "skip_gnss", "gnss_updates": "n_gnss_upd",
    "gnss_rejected": "n_gnss_rej", "gnss_distrusted": "n_gnss_distrust",  # pairs rejected; distrust episodes
    "gnss_span_rejected": "n_gnss_span",  # of those, by the span test (core/gnss.py)
    "gnss_unconfirmed": "n_gnss_unconf",  # pairs that passed, dropped while waiting: a later span test failed
    "skipped_spike": "skip_spike", "reinit": "n_reinit", "p_repairs": "n_p_repair",
    "notches": "n_notch",  # vibration-line notches set (core/notch.py)
    "gyro_clip_bursts": "n_sat_burst",  # runs of saturated gyro samples whose hidden rotation grew P (covariance.py)
    "relevels": "n_relevel",  # lost tilts re-levelled from the accelerometer (guard.relevel; also recoveries)
    "acc_saturated": "n_acc_sat",  # accelerometer values at the range (or dead), skipped: the rate used alone
}


@dataclass
class Estimate:
    """One output of the estimator (SI units; body FRD -> NED, quaternion w, x, y, z)."""

    time_s: float
    q_nb: np.ndarray  # (4,) w, x, y, z: the vehicle body -> NED (trim applied)
    mode: str  # align | non-acc | low-acc | high-acc
    alpha_m_s2: float  # dynamic scalar | |f^b| - g | (eq. 25)
    gyro_bias_rad_s: np.ndarray  # (3,) Ĝ_b
    gyro_scale: np.ndarray  # (3,) Ĝ_s
    rate_rad_s: np.ndarray  # (3,) bias/scale-corrected body rate
    p_diag: np.ndarray  # (9,) diag(P)
    aligned: bool
    rest: bool = False  # rest detected (option rest_bias)
    mag_disturbed: bool = False  # magnetic disturbance detected (option mag_reject)
    gnss_aided: bool = False  # the δf rows are GNSS-aided (option gnss_accel)
    recoveries: int = 0  # re-initialisations from the sensors so far (guard.py, adaptive.recovery_s)
    gnss_state: int = 0  # 1 GNSS-aided, 0 not, −1 GNSS rejected in the last CAUSE_WINDOW_S (gated or distrusted)
    cause: str = ""  # the likely cause we can see of a disagreement with the autopilot (``core.cause``)
    heading_consider_var: float = 0.0  # rad²: what the compass rows may have put in the heading (core/consider.py)
    tilt_consider_var: float = 0.0  # rad²: what the δf rows may have put in the tilt (core/consider.py)

    @property
    def euler_rad(self) -> np.ndarray:
        """(roll, pitch, yaw) rad of ``q_nb`` (ZYX; yaw the true heading in (−π, π])."""
        return quat_to_euler(self.q_nb)

    @property
    def roll_rad(self) -> float:
        return float(self.euler_rad[0])

    @property
    def pitch_rad(self) -> float:
        return float(self.euler_rad[1])

    @property
    def yaw_rad(self) -> float:
        return float(self.euler_rad[2])

    @property
    def euler_deg(self) -> tuple[float, float, float]:
        return tuple(math.degrees(v) for v in (self.roll_rad, self.pitch_rad, self.yaw_rad))

    @property
    def heading_std_rad(self) -> float:
        """1σ of the heading error: √(P_DD + ``heading_consider_var``)."""
        return math.sqrt(max(self.p_diag[2], 0.0) + self.heading_consider_var)

    @property
    def tilt_std_rad(self) -> float:
        """1σ of the tilt error: √(P_NN + P_EE + ``tilt_consider_var``) (the RMS of the 2-D tilt error Ψ_N, Ψ_E)."""
        return math.sqrt(max(self.p_diag[0] + self.p_diag[1], 0.0) + self.tilt_consider_var)


class Estimator:
    """Live, sample-by-sample AKF (Li & Wang 2013).  All mutable filter state is one record, ``state``
    (``core.state.FilterState``: ``st.q`` the board attitude, ``st.P``, ``st.gb``, ``st.gs``, …); ``coef`` holds
    the coefficients derived from the params (``core.state.Coefficients``)."""

    def __init__(self, params: Params | None = None):
        self.params = params if params is not None else Params()
        self.coef = derive_coefficients(self.params)  # core.state.Coefficients (a 1-element record array)
        self.state = new_state()  # core.state.FilterState: all mutable filter state
        self.st = self.state[0]  # its fields by name: est.st.q, .P, .gb, .alpha, ...
        self._ks, self._kc = kernel_view(self.state, STATE_DTYPE), kernel_view(self.coef, COEF_DTYPE)  # the kernel's
        # the same fields as views, for fast reads on the live path: v["alpha"][0], v["q"][0] (a record's attribute
        # costs ≈ 1.7 µs, a view's item 0.06 µs)
        plain = self.state.view(np.ndarray).view(STATE_DTYPE)
        self.v = {name: plain[name] for name in STATE_DTYPE.names}
        akf.reset_state(self._ks, self._kc)
        self.st.lag_hat = self.coef.gnss_lag[0]  # the GNSS latency in use: the configured one until estimated
        self.time_s = float("nan")
        d2r = math.pi / 180.0
        self.set_trim(self.params.sensor.trim_roll_deg * d2r, self.params.sensor.trim_pitch_deg * d2r)

    # ------------------------------------------------------------------ configuration
    def set_declination(self, declination_rad: float) -> None:
        """Use this magnetic declination (east positive) from now on, e.g. the autopilot's COMPASS_DEC."""
        self.coef.decl[0] = float(declination_rad)
        self.coef.decl_cos[0] = math.cos(declination_rad)
        self.coef.decl_sin[0] = math.sin(declination_rad)

    def set_compass_noise(self, gauss: float) -> None:
        """Per-axis magnetometer noise σ (gauss, e.g. the autopilot's EK3_MAG_M_NSE) for the heading row from now on:
        σ_ψ = atan(σ / |H_h|) per magnetometer sample (``sensor.compass_noise_gauss``; 0 = compass_std_deg)."""
        self.coef.mag_noise[0] = float(gauss)

    def limit_gyro_range(self, limit_rad_s: float) -> None:
        """The gyro range in use (a sample at or beyond it is saturated, skipped and counted, and P grows by what it
        hid: core/covariance.py) becomes the smaller of ``sensor.gyro_range_rad_s`` and ``limit_rad_s``: the most
        the source's encoding can say (an int16 mrad/s telemetry message, ``io.mavmsg.INT16_GYRO_LIMIT_RAD_S``)."""
        self.coef.gyr_range[0] = min(float(self.params.sensor.gyro_range_rad_s), float(limit_rad_s))

    @property
    def compass_noise_gauss(self) -> float:
        return float(self.coef.mag_noise[0])

    def set_trim(self, roll_rad: float, pitch_rad: float) -> None:
        """Board → vehicle trim (ArduPilot AHRS_TRIM_X/Y, rad).  The filter runs in the IMU board's frame; every
        output (``estimate``, batch ``q_nb``) is the vehicle body's attitude q_board ⊗ q_trim⁻¹, like ArduPilot's
        ATT."""
        self.trim_rad = (float(roll_rad), float(pitch_rad))
        self._q_trim_inv = quat_conj(quat_from_euler(roll_rad, pitch_rad, 0.0))
        self._trimmed = roll_rad != 0.0 or pitch_rad != 0.0

    def vehicle_quaternion(self, q_board: np.ndarray) -> np.ndarray:
        """The vehicle body's attitude from the board's (arrays (..., 4) too)."""
        return quat_mul(q_board, self._q_trim_inv) if self._trimmed else np.array(q_board, float, copy=True)

    @property
    def declination_rad(self) -> float:
        return float(self.coef.decl[0])

    def reset(self) -> None:
        """Start over with a new alignment (e.g. after an autopilot reboot); counters are kept."""
        akf.reset_state(self._ks, self._kc)

    # ------------------------------------------------------------------ per-sensor updates
    def update_mag(self, mag_gauss) -> bool:
        """Queue a magnetometer sample (body, gauss) for the next IMU epoch.  Returns False if it was rejected:
        non-finite, or a norm outside ``sensor.mag_norm_min_gauss``..``mag_norm_max_gauss``."""
        return bool(akf.process_mag(self._ks, self._kc, float(mag_gauss[0]), float(mag_gauss[1]),
                                    float(mag_gauss[2])))

    def update_gnss(self, t_s: float, vel_ned_m_s, speed_acc_m_s: float = float("nan")) -> bool:
        """A GNSS velocity (NED, m/s; v_D may be NaN) that arrived at IMU time ``t_s``, with the receiver's speed
        accuracy (m/s; NaN when the source has none) (option gnss_accel; without it the sample is counted and
        ignored).  Returns False if it was rejected (non-finite, out of order)."""
        return bool(akf.process_gnss(self._ks, self._kc, float(t_s), float(vel_ned_m_s[0]),
                                     float(vel_ned_m_s[1]), float(vel_ned_m_s[2]), float(speed_acc_m_s)))

    def update_imu(self, t_s: float, gyr_rad_s, acc_m_s2) -> int:
        """One IMU sample: time (s, the sensor's own clock), body rate (rad/s), specific force (m/s²).

        Returns the kernel status (``core.state.ST_*``): negative means the sample was skipped (non-finite, saturated,
        time not increasing) and counted; the state is untouched then."""
        st = akf.process_imu(self._ks, self._kc, float(t_s),
                             float(gyr_rad_s[0]), float(gyr_rad_s[1]), float(gyr_rad_s[2]),
                             float(acc_m_s2[0]), float(acc_m_s2[1]), float(acc_m_s2[2]))
        if st >= 0 and st != L.ST_HELD and st != L.ST_REINIT:
            self.time_s = float(t_s)
        return st

    # ------------------------------------------------------------------ getters
    @property
    def aligned(self) -> bool:
        return bool(self.v["aligned"][0] != 0.0)

    @property
    def mode(self) -> str:
        return L.MODE_NAMES[int(self.v["mode"][0])]

    @property
    def alpha_m_s2(self) -> float:
        return float(self.v["alpha"][0])

    @property
    def rest_detected(self) -> bool:
        """At rest (option rest_bias): the gyro bias is being updated from zero-rate measurements."""
        return bool(self.v["rest"][0] != 0.0)

    @property
    def magnetic_disturbance_detected(self) -> bool:
        """The field's norm or dip is off its reference (option mag_reject): the heading row is skipped."""
        return bool(self.v["mag_dist"][0] != 0.0)

    @property
    def gnss_aided(self) -> bool:
        """The δf rows use the GNSS-velocity acceleration (option gnss_accel, a recent GNSS update, GNSS not
        distrusted): the kernel's own rule (``gnss.gnss_aiding``, what ``gnss_rows`` decides)."""
        return bool(akf.gnss_aided_now(self._ks, self._kc))

    @property
    def quaternion(self) -> np.ndarray:
        """q_nb of the vehicle body (trim applied)."""
        return self.vehicle_quaternion(self.v["q"][0])

    @property
    def stats(self) -> dict:
        """Counters: accepted and skipped samples by reason, gaps, heading updates, gated innovations; and the GNSS
        latency in use (ms, estimated in flight with options.gnss_latency_search_s)."""
        out = {name: int(self.v[field][0]) for name, field in STATS_FIELDS.items()}
        out["gnss_latency_ms"] = int(round(1000.0 * float(self.v["lag_hat"][0])))  # in use (core/gnss_lag.py)
        out["gnss_latency_moves"] = int(self.v["lag_moves"][0])  # 0: still the configured gnss_latency_s
        return out

    def estimate(self) -> Estimate:
        """The public estimate: the vehicle's attitude (trim applied) and the filter's diagnostics (read in one
        compiled call, ``akf.snapshot``: the live path builds one per output)."""
        s = np.empty(L.N_SNAP)
        akf.snapshot(self._ks, self._kc, s)
        bits = int(s[L.S_CAUSE])
        aided = bool(s[L.S_AIDED] != 0.0)
        q = s[L.S_Q:L.S_Q + 4]
        return Estimate(
            time_s=self.time_s,
            q_nb=quat_mul(q, self._q_trim_inv) if self._trimmed else q,
            mode=L.MODE_NAMES[int(s[L.S_MODE])],
            alpha_m_s2=float(s[L.S_ALPHA]),
            gyro_bias_rad_s=s[L.S_GB:L.S_GB + 3],
            gyro_scale=s[L.S_GS:L.S_GS + 3],
            rate_rad_s=s[L.S_W:L.S_W + 3],
            p_diag=s[L.S_PDIAG:L.S_PDIAG + 9],
            aligned=bool(s[L.S_ALIGNED] != 0.0),
            rest=bool(s[L.S_REST] != 0.0),
            mag_disturbed=bool(s[L.S_MAG_DIST] != 0.0),
            gnss_aided=aided,
            recoveries=int(s[L.S_RECOV]),
            gnss_state=self._gnss_state(bits, aided),
            cause=cause_text(bits),
            heading_consider_var=float(s[L.S_HCON]),
            tilt_consider_var=float(s[L.S_TCON]),
        )

    @property
    def cause_bits(self) -> int:
        """``core.cause`` bits: what we can see that explains a disagreement with the autopilot (IMU gap, GNSS
        rejected, unaided acceleration, compass disturbed, vibration/clipping in the last CAUSE_WINDOW_S)."""
        return int(akf.likely_cause_bits(self._ks, self._kc))

    @property
    def gnss_state(self) -> int:
        """1 GNSS-aided, 0 not, −1 rejected: a pair gated or GNSS distrusted in the last CAUSE_WINDOW_S."""
        return self._gnss_state(self.cause_bits, self.gnss_aided)

    @staticmethod
    def _gnss_state(cause_bits: int, aided: bool) -> int:
        """Without option gnss_accel neither the cause bit nor ``aided`` is ever set: 0."""
        if cause_bits & CAUSE_GNSS:
            return -1
        return 1 if aided else 0

    def update_block(self, t, gyr, acc, mag, has_mag, gnss, has_gnss, lo: int, hi: int, out_q, out_info,
                     t_stop: float = math.inf) -> tuple:
        """IMU rows lo..hi of contiguous arrays, exactly as ``update_mag`` (where ``has_mag``) and ``update_imu`` one
        row at a time, in the compiled batch loop (``run_rows``'s), stopping after the first row at or past
        ``t_stop`` (s): each row's status in ``out_info[:, I_STATUS]``, ``out_q`` the board's attitude (no trim);
        ``time_s`` the last row whose sample was accepted.  Returns (that row or −1, the rows skipped as bad samples,
        the end of the rows run)."""
        if hi <= lo:
            return -1, 0, lo
        last, bad, end = akf.run_batch(t, gyr, acc, mag, has_mag, gnss, has_gnss, self._ks, self._kc, out_q,
                                       out_info, lo, hi, t_stop)
        if last >= 0:
            self.time_s = float(t[last])
        return last, bad, end

    def run_rows(self, t, gyr, acc, mag, has_mag, gnss, has_gnss, lo: int, hi: int, out_q, out_info) -> None:
        """Batch over rows lo..hi of contiguous arrays into ``out_q`` / ``out_info`` (the vehicle attitude, trim of
        now); the state carries on."""
        if hi <= lo:
            return
        akf.run_batch(t, gyr, acc, mag, has_mag, gnss, has_gnss, self._ks, self._kc, out_q, out_info, lo, hi,
                      math.inf)
        self.time_s = float(t[hi - 1])
        if self._trimmed:
            out_q[lo:hi] = self.vehicle_quaternion(out_q[lo:hi])


@dataclass
class BatchResult:
    """Per-IMU-sample outputs of ``estimate_batch`` (N rows)."""

    t_s: np.ndarray  # (N,)
    q_nb: np.ndarray  # (N, 4)
    info: np.ndarray  # (N, core.state.N_INFO)
    stats: dict

    @property
    def status(self) -> np.ndarray:
        return self.info[:, L.I_STATUS].astype(int)

    @property
    def valid(self) -> np.ndarray:
        """Rows that are real filter outputs: sample accepted and filter aligned."""
        return L.valid_status(self.status)

    @property
    def mode(self) -> np.ndarray:
        return self.info[:, L.I_MODE].astype(int)

    @property
    def alpha(self) -> np.ndarray:
        return self.info[:, L.I_ALPHA]

    @property
    def euler_rad(self) -> np.ndarray:
        return quat_to_euler(self.q_nb)

    @property
    def gyro_bias(self) -> np.ndarray:
        return self.info[:, L.I_GB:L.I_GB + 3]


def estimate_batch(t_s, gyr_rad_s, acc_m_s2, mag_gauss=None, has_mag=None, params: Params | None = None,
                   estimator: Estimator | None = None, gnss=None, has_gnss=None) -> BatchResult:
    """Run the AKF over arrays: t (N,), gyr (N,3), acc (N,3), mag (N,3) with ``has_mag`` (N,) bool marking the rows
    where a new magnetometer sample arrived (default: every finite mag row); ``gnss`` (N,4) rows (arrival time s,
    v_N, v_E, v_D m/s) with ``has_gnss`` likewise.  Pass ``estimator`` to continue its state (its params are used
    then)."""
    t = np.ascontiguousarray(t_s, dtype=np.float64)
    n = t.shape[0]
    gyr = np.ascontiguousarray(gyr_rad_s, dtype=np.float64).reshape(n, 3)
    acc = np.ascontiguousarray(acc_m_s2, dtype=np.float64).reshape(n, 3)
    if mag_gauss is None:
        mag = np.zeros((n, 3))
        hm = np.zeros(n, dtype=np.bool_)
    else:
        mag = np.ascontiguousarray(mag_gauss, dtype=np.float64).reshape(n, 3)
        hm = (np.isfinite(mag).all(axis=1) if has_mag is None
              else np.ascontiguousarray(has_mag, dtype=np.bool_).reshape(n))
    if gnss is None:
        gv = np.zeros((n, 4))
        hg = np.zeros(n, dtype=np.bool_)
    else:
        gv = np.ascontiguousarray(gnss, dtype=np.float64).reshape(n, -1)  # 4 columns, or 5 with the speed accuracy
        hg = (np.isfinite(gv[:, :3]).all(axis=1) if has_gnss is None
              else np.ascontiguousarray(has_gnss, dtype=np.bool_).reshape(n))
    est = estimator if estimator is not None else Estimator(params)
    out_q = np.empty((n, 4))
    out_info = np.empty((n, L.N_INFO))
    est.run_rows(t, gyr, acc, mag, hm, gv, hg, 0, n, out_q, out_info)
    return BatchResult(t_s=t, q_nb=out_q, info=out_info, stats=est.stats)
