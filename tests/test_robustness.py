"""Issue 20: a filter that stays honest under GNSS, IMU and compass faults.

Behaviour per fault on the simulator with truth (mav_ahrs/sim/faults.py): bounded error, a recovery, σ covering
the error; the kernel's covariance rules (the heading row's Jacobian against finite differences, clipping, floors,
a non-finite state).  Figures are in benchmarks/consistency.py, not here; the bounds below are loose multiples of
what the default measured on seeds it was never tuned on (none of its values were picked on the simulator).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from mav_ahrs.core import state as L
from mav_ahrs.core.quat import quat_from_euler, quat_to_dcm
from mav_ahrs.estimator import Estimator, estimate_batch
from mav_ahrs.params import load_params
from mav_ahrs.samples import merge_onto_imu
from mav_ahrs.sim.consistency import consistency, psi_error, run_sim, simulate_case
from mav_ahrs.sim.faults import fault_params, parse_faults

SEED = 4  # not a seed any value was chosen on


def _case(faults=(), scenario="multirotor", duration=60.0, rate=None):
    p = load_params("default")
    sim = simulate_case(p, scenario, faults, seed=SEED, duration_s=duration, rate_hz=rate)
    return sim, run_sim(fault_params(p, faults), sim)


def _errors(r, sim):
    e = np.degrees(psi_error(r.q_nb, sim.q_true))
    return np.hypot(e[:, 0], e[:, 1]), np.abs(e[:, 2])


def _tilt_moved(r, sim, r0, sim0):
    """How far a fault moved roll/pitch against the clean run, deg per sample: |ΔΨ_NE| as a vector."""
    e, e0 = np.degrees(psi_error(r.q_nb, sim.q_true)), np.degrees(psi_error(r0.q_nb, sim0.q_true))
    return np.hypot(e[:, 0] - e0[:, 0], e[:, 1] - e0[:, 1])


@pytest.fixture(scope="module")
def clean():
    return _case()


def test_a_gnss_velocity_3_m_s_off_barely_moves_the_tilt(clean):
    sim0, r0 = clean
    sim, r = _case((("gps-spike", 40.0),))
    assert r.stats["gnss_rejected"] >= 1
    win = r.valid & (r.t_s > sim.t_imu_s[0] + 40.0) & (r.t_s < sim.t_imu_s[0] + 55.0)
    assert _tilt_moved(r, sim, r0, sim0)[win].max() < 0.5


def test_a_gnss_velocity_ramp_is_caught_over_the_span(clean):
    """SITL's drifting glitch: 3 m/s over 3 s.  Each pair passes its own gate; the 1 s span test catches it, the
    tilt coasts on the gyro meanwhile, and the pairs of the ramp's first second, which the span test only doubts,
    wait for its verdict and are dropped (gnss_unconfirmed) instead of pulling the tilt: it moves 0.34° here (0.66°
    before the latency was estimated, 0.85° with those pairs used, 3.2° without the span test; the target is 1°).  A clean flight never trips it."""
    sim0, r0 = clean
    assert r0.stats["gnss_span_rejected"] == 0 and r0.stats["gnss_unconfirmed"] == 0
    sim, r = _case((("gps-ramp", 40.0),))
    assert r.stats["gnss_span_rejected"] >= 5 and r.stats["gnss_unconfirmed"] >= 1
    win = r.valid & (r.t_s > sim.t_imu_s[0] + 40.0) & (r.t_s < sim.t_imu_s[0] + 60.0)
    assert _tilt_moved(r, sim, r0, sim0)[win].max() < 1.0


def test_an_aircraft_gnss_ramp_is_held_off_until_it_is_over():
    """The same ramp on the aircraft (seed 22, no value was chosen on it): after the span test's first rejections
    the ramp's pairs pass just under its gate (d² 7-9 of 9) for two seconds, and used they pulled the tilt 1.3°.  A
    rejection now lasts until the span test is back within half its gate (hysteresis), the pair's R holds its
    latency error and the latency is estimated: 0.60° here."""
    p = load_params("default")
    out = []
    for faults in ((), (("gps-ramp", 60.0),)):
        sim = simulate_case(p, "high-dynamic", faults, seed=22, duration_s=85.0)
        out.append((sim, run_sim(p, sim)))
    (sim0, r0), (sim, r) = out
    assert r.stats["gnss_span_rejected"] >= 5
    win = r.valid & (r.t_s > sim.t_imu_s[0] + 60.0) & (r.t_s < sim.t_imu_s[0] + 80.0)
    assert _tilt_moved(r, sim, r0, sim0)[win].max() < 1.0


def test_the_gnss_latency_is_estimated_in_flight():
    """The simulator's receiver lags 0.1 s, the default assumes 0.2 s: the estimate (core/gnss_lag.py) finds it
    from the aircraft's manoeuvres, and with the true latency configured it stays there.  Without the search the
    configured latency is kept, and so it is below a 20 Hz IMU (a telemetry log's, where ∫ C f dt is too coarse:
    a 4 Hz VTOL tlog ran to the range's end)."""
    p = load_params("default")
    for true_s, lo_ms, hi_ms in ((0.1, 75, 150), (0.2, 150, 250)):
        q = p.replace(**{"simulation.gnss_latency_s": true_s})
        sim = simulate_case(q, "high-dynamic", (), seed=SEED, duration_s=80.0)
        r = run_sim(q, sim)
        assert lo_ms <= r.stats["gnss_latency_ms"] <= hi_ms, (true_s, r.stats["gnss_latency_ms"])
    q = p.replace(**{"options.gnss_latency_search_s": [0.0, 0.0]})
    r = run_sim(q, simulate_case(q, "high-dynamic", (), seed=SEED, duration_s=80.0))
    assert r.stats["gnss_latency_ms"] == 200 and r.stats["gnss_latency_moves"] == 0
    q = p.replace(**{"simulation.gnss_latency_s": 0.1})
    r = run_sim(q, simulate_case(q, "high-dynamic", (), seed=SEED, duration_s=80.0, rate_hz=10.0))
    assert r.stats["gnss_latency_moves"] == 0


def _streamed(est, sim):
    """Feed a simulated flight to ``est`` sample by sample (GNSS and compass before the IMU sample they precede);
    yields each IMU sample's index after its update."""
    k, m, n_gnss = 0, 0, sim.t_gnss_s.size
    for i, t in enumerate(sim.t_imu_s):
        while k < n_gnss and sim.t_gnss_s[k] <= t:
            est.update_gnss(sim.t_gnss_s[k], sim.vel_gnss_n_m_s[k])
            k += 1
        while m < sim.t_mag_s.size and sim.t_mag_s[m] <= t:
            est.update_mag(sim.mag_gauss[m])
            m += 1
        est.update_imu(t, sim.gyr_rad_s[i], sim.acc_m_s2[i])
        yield i


def test_until_the_latency_search_holds_its_pairs_a_pair_holds_the_search_range_in_its_r():
    """Before the latency search has its 50 pairs, a pair's latency error is the search range's spread about the
    latency in use (0.115 s for 0.2 s on 0-0.4 s), not the 0.05 s of a latency estimated: the first manoeuvres
    are then not fused as if the configured latency were known (copter47's came before its 50 pairs).  On the
    aircraft it falls to ``gnss_latency_std_s`` with the 50th pair, before the estimate's first move; with the
    search off it is ``gnss_latency_std_s`` throughout."""
    from mav_ahrs.core.gnss_lag import LAG_MIN_PAIRS, lag_std

    q = load_params("default").replace(**{"simulation.gnss_latency_s": 0.1})
    sim = simulate_case(q, "high-dynamic", (), seed=SEED, duration_s=80.0)
    q = q.replace(**{"environment.declination_deg": float(np.degrees(sim.declination_rad))})
    for search, want in (([0.0, 0.4], {(False, 0.1155), (True, 0.05)}), ([0.2, 0.2], {(True, 0.05)})):
        est = Estimator(q.replace(**{"options.gnss_latency_search_s": search}))
        st, co = est.st, est.coef[0]
        seen = set()
        for i in _streamed(est, sim):
            if i % 5 == 0:
                held = st.lag_n >= LAG_MIN_PAIRS or search[0] == search[1]
                seen.add((bool(held), round(lag_std(st, co), 4)))
                assert st.lag_moves == 0 or st.lag_n >= LAG_MIN_PAIRS
        assert seen == want, (search, seen)
    assert st.lag_moves == 0


def test_a_latency_move_re_times_the_gnss_samples_held():
    """When the latency estimate moves, the samples already held (the pair's first sample, the span test's
    references) are re-timed with it: no pair spans two latencies (without it, copter47's first pair after its move
    had a 0.8 m/s² residual; with it 0.09).  Checked after every IMU sample of a streamed flight whose estimate
    moves: the held sample's τ is its arrival minus the latency in use."""
    q = load_params("default").replace(**{"simulation.gnss_latency_s": 0.1})
    sim = simulate_case(q, "high-dynamic", (), seed=SEED, duration_s=80.0)
    q = q.replace(**{"environment.declination_deg": float(np.degrees(sim.declination_rad))})
    est = Estimator(q)
    st = est.st
    worst = 0.0
    for _ in _streamed(est, sim):
        if st.gnss_have_prev:
            worst = max(worst, abs((st.gnss_t_arr_prev - st.gnss_t_prev) - st.lag_hat))
    assert st.lag_moves >= 1
    assert worst < 1e-9


def test_a_position_glitch_leaves_the_attitude_alone(clean):
    sim0, r0 = clean
    sim, r = _case((("gps-step", 40.0),))
    assert np.abs(np.degrees(psi_error(r.q_nb, sim.q_true)) - np.degrees(psi_error(r0.q_nb, sim0.q_true))).max() < 1e-9


def test_an_imu_gap_in_a_60_deg_s_spin_is_covered_by_sigma_and_recovers():
    """1 s without IMU samples inside the multirotor's 60 °/s yaw spin, and one at the spin's end (the rate
    changed over the gap): the heading error stays within 2.5 reported σ and falls below 5° within 10 s."""
    for at in (31.0, 32.5):
        sim, r = _case((("imu-gap", at),))
        assert r.stats["imu_gaps"] == 1
        _, head = _errors(r, sim)
        sd = np.degrees(np.sqrt(r.info[:, L.I_PDIAG + 2]))
        t0 = sim.t_imu_s[0] + at + 1.0
        after = r.valid & (r.t_s >= t0) & (r.t_s < t0 + 20.0)
        assert (head[after] <= 2.5 * sd[after] + 0.2).all(), (at, (head[after] / sd[after]).max())
        late = r.valid & (r.t_s >= t0 + 10.0) & (r.t_s < t0 + 20.0)
        assert head[late].max() < 5.0, at


def test_a_30_rad_s_gyro_spike_is_skipped(clean):
    sim0, r0 = clean
    sim, r = _case((("gyro-spike", 40.0),))
    assert r.stats["skipped_spike"] == 1
    d = np.degrees(np.linalg.norm(psi_error(r.q_nb, r0.q_nb[:, :]), axis=1))
    assert d[r.valid & r0.valid].max() < 0.5


def test_an_accelerometer_spike_keeps_the_gyro():
    sim, r = _case((("acc-spike", 40.0),), duration=50.0)
    assert r.stats["skipped_spike"] == 1
    tilt, _ = _errors(r, sim)
    assert tilt[r.valid].max() < 3.0


def test_a_real_flip_passes_the_spike_test():
    """The multirotor's flip (≈ 12 rad/s in 0.8 s) logged at 25 Hz: no sample is taken for a spike, and the tilt
    comes back within a few seconds."""
    sim, r = _case((("log25", 0.0),), duration=70.0, rate=1000.0)
    assert r.stats["skipped_spike"] == 0
    tilt, _ = _errors(r, sim)
    t = r.t_s - sim.t_imu_s[0]
    assert tilt[r.valid & (t > 62.0) & (t < 70.0)].max() < 5.0


def test_sigma_covers_the_error_on_clean_flights(clean):
    sim, r = clean
    c = consistency(r, sim)
    assert 0.9 <= c.within(2, "tilt") and 0.9 <= c.within(2, "head")
    assert np.isfinite(c.nees).all() and np.isfinite(c.nis)


# ------------------------------------------------------------------------------------------------- the kernel


def _aligned(params=None, yaw_deg=30.0, tilt_deg=(3.0, -2.0)):
    """An estimator aligned at rest at the given attitude, with the simulator's field (dip 65°)."""
    p = params or load_params("default").replace(**{"options.mag_reject": False, "options.noise_from_rest": False})
    est = Estimator(p)
    q = quat_from_euler(math.radians(tilt_deg[0]), math.radians(tilt_deg[1]), math.radians(yaw_deg))
    C = quat_to_dcm(q)
    dip = math.radians(65.0)
    m_n = 0.5 * np.array([math.cos(dip), 0.0, math.sin(dip)])
    f_b = C.T @ np.array([0.0, 0.0, -9.80665])
    m_b = C.T @ m_n
    for i in range(150):
        est.update_mag(m_b)
        est.update_imu(i * 0.01, (0.0, 0.0, 0.0), f_b)
    assert est.aligned
    return est, m_b


def test_heading_row_jacobian_matches_finite_differences():
    """δψ levelled with the filter's tilt, as a function of a rotation Ψ of the attitude (C ← (I − [Ψ×]) C):
    the kernel's row h = (m_D m_N/|m_h|², m_D m_E/|m_h|², −1) is its derivative."""
    from mav_ahrs.core.compass import level_field
    from mav_ahrs.core.predict import quat_rotate_nav

    est, m_b = _aligned()
    q0 = est.st.q.copy()

    def dpsi(q):
        C = quat_to_dcm(q)
        pitch = math.asin(-C[2, 0])
        roll = math.atan2(C[2, 1], C[2, 2])
        hx, hy = level_field(pitch, roll, *m_b)
        psi_c = math.atan2(-hy, hx)
        psi_hat = math.atan2(C[1, 0], C[0, 0])
        return math.remainder(psi_hat - psi_c, 2 * math.pi)

    eps = 1e-6
    fd = []
    for k in range(3):
        v = np.zeros(3)
        v[k] = eps
        qp, qm = q0.copy(), q0.copy()
        quat_rotate_nav(qp, *(-v))  # C_b^{nc} = (I − [Ψ×]) C_b^n: the computed frame is rotated by −Ψ
        quat_rotate_nav(qm, *v)
        fd.append((dpsi(qp) - dpsi(qm)) / (2 * eps))
    C = quat_to_dcm(q0)
    m = C @ m_b
    mh2 = m[0] ** 2 + m[1] ** 2
    h = np.array([m[2] * m[0] / mh2, m[2] * m[1] / mh2, -1.0])
    assert np.allclose(fd, h, atol=1e-5), (fd, h)
    assert abs(h[0]) > 2.0  # tan(65°) along the field's horizontal direction: the term the row used to drop


def test_a_clipped_bias_grows_its_variance():
    p = load_params("default").replace(**{"options.mag_reject": False, "options.noise_from_rest": False})
    est, _ = _aligned(p)
    st = est.st
    before = float(st.P[5, 5])
    st.gb[2] = 0.5  # beyond gyro_bias_max_rad_s (0.15)
    est.update_imu(10.0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665))
    assert abs(st.gb[2]) <= p.sensor.gyro_bias_max_rad_s + 1e-12
    # grown by the move (0.35 rad/s)², up to the ceiling: the bound² (a bias inside ±0.15 rad/s)
    assert st.P[5, 5] >= 0.99 * min(before + 0.35 ** 2, p.sensor.gyro_bias_max_rad_s ** 2)
    assert st.P[5, 5] > 100 * before
    assert est.stats["bounded"] >= 1


def test_p_stays_symmetric_positive_definite_within_its_floors_and_ceilings():
    sim, r = _case(duration=40.0)
    est = Estimator(load_params("default"))
    from mav_ahrs.estimator import estimate_batch
    from mav_ahrs.samples import merge_onto_imu

    mag, has = merge_onto_imu(sim.t_imu_s, sim.t_mag_s, sim.mag_gauss)
    estimate_batch(sim.t_imu_s, sim.gyr_rad_s, sim.acc_m_s2, mag, has, estimator=est)
    P = est.st.P
    assert np.allclose(P, P.T)
    assert np.linalg.eigvalsh(P).min() > 0.0
    assert (r.info[r.valid, L.I_PDIAG + 2] <= math.pi ** 2).all()
    assert (r.info[r.valid, L.I_PDIAG:L.I_PDIAG + 3] >= (0.01 * math.pi / 180) ** 2 * 0.999).all()


def test_a_non_finite_state_reinitialises_and_is_never_emitted():
    est, m_b = _aligned()
    est.st.P[0, 0] = math.nan  # as a numeric failure would leave it
    status = est.update_imu(10.0, (0.0, 0.0, 0.0), (0.0, 0.0, -9.80665))
    assert status == L.ST_REINIT and est.stats["reinit"] == 1
    assert not est.aligned  # a new alignment from the sensors: nothing is sent until it is done
    e = est.estimate()
    assert not e.aligned
    for i in range(150):
        est.update_mag(m_b)
        est.update_imu(10.01 + i * 0.01, (0.0, 0.0, 0.0), quat_to_dcm(est.st.q).T @ (0, 0, -9.80665))
    assert est.aligned and np.isfinite(est.quaternion).all()
    assert abs(np.linalg.norm(est.quaternion) - 1.0) < 1e-12


def test_the_likely_cause_is_named():
    sim, r = _case((("imu-gap", 31.0),), duration=40.0)
    est = Estimator(load_params("default"))
    from mav_ahrs.samples import merge_onto_imu
    from mav_ahrs.estimator import estimate_batch

    mag, has = merge_onto_imu(sim.t_imu_s, sim.t_mag_s, sim.mag_gauss)
    n = int(np.searchsorted(sim.t_imu_s, sim.t_imu_s[0] + 33.0))
    estimate_batch(sim.t_imu_s[:n], sim.gyr_rad_s[:n], sim.acc_m_s2[:n], mag[:n], has[:n], estimator=est)
    assert est.estimate().cause == "IMU gap"
    from mav_ahrs.core.cause import CAUSE_GAP, CAUSE_GNSS, cause_text

    assert cause_text(CAUSE_GAP | CAUSE_GNSS) == "IMU gap, GNSS rejected"
    assert len(f"mav-ahrs: 180 deg off AP: {cause_text(15)}") <= 50


def test_an_unaided_acceleration_and_a_shifted_compass_are_named():
    """The dashes after a GNSS loss are named "unaided acceleration" while the δf rows' consider σ is beyond P's, a
    motor-current field accepted as the compass's "compass disturbed" while its possible bias is beyond the heading's
    σ; a clean run names neither (the bits the STATUSTEXT and the fleet's events use)."""
    from mav_ahrs.core.cause import CAUSE_ACCEL, CAUSE_MAG, cause_text

    def share(r, bit):
        return float(np.mean(r.info[r.valid, L.I_CAUSE].astype(int) & bit > 0))

    _, loss = _case((("gps-loss", 40.0),))
    _, shifted = _case((("mag-throttle", 0.0),), duration=120.0)
    _, clean = _case()
    assert share(loss, CAUSE_ACCEL) > 0.05 and share(clean, CAUSE_ACCEL) == 0.0
    assert share(shifted, CAUSE_MAG) > 0.5 and share(clean, CAUSE_MAG) == 0.0
    assert cause_text(CAUSE_ACCEL | CAUSE_MAG) == "unaided acceleration"  # 30 characters at most: the first fits
    assert len(f"mav-ahrs: 180 deg off AP: {cause_text(31)}") <= 50


def test_fault_specs_are_checked():
    from mav_ahrs.errors import MavAhrsError

    assert parse_faults(["gps-spike@12,imu-gap"]) == [("gps-spike", 12.0), ("imu-gap", 31.0)]
    for bad in ("gps-glitch", "gps-spike@x", "imu-gap@-1"):
        with pytest.raises(MavAhrsError):
            parse_faults([bad])


@pytest.mark.parametrize("suffix", [".tlog", ".bin"])
def test_the_receivers_own_speed_accuracy_is_read_and_used(tmp_path, suffix):
    """GPS_RAW_INT vel_acc (tlog) and GPA SAcc (dataflash) reach the kernel: while the receiver reports 3 m/s
    (``gps-poor``: 15 s at 5 Hz) its velocities are not used; the healthy 0.3 m/s ones are."""
    from mav_ahrs.io.mavlog import read_log
    from mav_ahrs.pipeline import replay_log
    from mav_ahrs.sim.logs import write_dataflash, write_tlog

    p = load_params("default")
    sim = simulate_case(p, "multirotor", (("gps-poor", 20.0),), seed=SEED, duration_s=45.0)
    path = tmp_path / f"poor{suffix}"
    (write_tlog if suffix == ".tlog" else write_dataflash)(sim, path)
    log = read_log(path)
    sacc = log.gnss[log.has_gnss, 4]
    assert np.isclose(sacc, 3.0).sum() == 75 and np.isclose(sacc, 0.3).sum() > 100
    st = replay_log(log, p).batch.stats
    assert st["gnss_rejected"] >= 75
    off = replay_log(log, p.replace(**{"options.gnss_max_speed_acc_m_s": 0.0, "options.gnss_span_s": 0.0}))
    assert off.batch.stats["gnss_rejected"] < st["gnss_rejected"]  # the pair gate alone lets some noisy ones in


def test_a_dash_without_gnss_is_in_the_reported_tilt_sigma(clean):
    """GNSS lost at 40 s, then the multirotor's ±3 m/s² dashes: the δf rows take the acceleration for a tilt (eq.
    25's α hardly sees a horizontal one) and the tilt goes 3-7° off.  P alone said 0.45° (NEES ≈ 105); the tilt's
    consider term (consider.tilt_rows) carries what the rows' innovations may have put in.  The estimates are the
    same; a clean run keeps the term small."""
    sim, r = _case((("gps-loss", 40.0),))
    c = consistency(r, sim)
    after = c.t_s - sim.t_imu_s[0] >= 40.0
    assert c.rms("tilt", after) > 2.0  # the premise
    assert c.within(2, "tilt", after) >= 0.75, c.within(2, "tilt", after)
    assert np.mean(c.nees[after]) < 20.0
    _, r0 = clean
    assert np.degrees(np.sqrt(r0.info[r0.valid, L.I_TCON])).max() < 0.5


def test_while_gnss_and_the_gyro_disagree_the_tilt_sigma_covers_the_disagreement():
    """The gyro, not GNSS, is wrong: half a second of a roll rate the vehicle did not make (as point-sampled
    vibration integrates, copter33's IMU 0 at take-off) puts the tilt 5° off.  GNSS is clean, and the span test
    rejects its pairs for up to ``gnss_span_max_s``: either side may be wrong, and the tilt coasts.  P alone kept
    its 0.5-1° (the error within 2σ 0 % of the time); the reported σ now covers the tilt error that would explain
    the span's residual (consider.tilt_disagreement).  The estimates are the same."""
    p = load_params("default")
    sim = simulate_case(p, "multirotor", (), seed=SEED, duration_s=60.0)
    t = sim.t_imu_s - sim.t_imu_s[0]
    sim.gyr_rad_s[(t >= 40.0) & (t < 40.5), 0] += math.radians(5.0) / 0.5
    r = run_sim(p, sim)
    c = consistency(r, sim)
    after = (c.t_s - sim.t_imu_s[0] >= 40.5) & (c.t_s - sim.t_imu_s[0] < 46.0)
    assert r.stats["gnss_span_rejected"] > 10 and c.rms("tilt", after) > 3.0  # the premise
    assert c.within(2, "tilt", after) >= 0.8, c.within(2, "tilt", after)


def test_a_compass_shifted_by_motor_current_reports_the_heading_sigma_it_may_cost(clean):
    """The motor current's field (fault ``mag-throttle``: +12 % on the norm at hover) is steady, so after 20 s it is
    accepted as the new field and the heading follows a compass biased by it, 3-7° off.  The reported heading σ
    carries the bias that field shift may hold (consider.heading_row), so the error stays within 2σ; the
    estimates are the same.  A run without a disturbance keeps the term small (its innovations' low-pass alone)."""
    sim, r = _case((("mag-throttle", 0.0),), duration=120.0)
    c = consistency(r, sim)
    assert c.rms("head") > 2.0  # the premise: the compass is biased, and the heading with it
    assert c.within(2, "head") >= 0.9, c.within(2, "head")
    assert c.within(1, "head") < 1.0 or c.head_std_deg.max() < 20.0  # not an unbounded σ
    e = Estimator(fault_params(load_params("default"), (("mag-throttle", 0.0),)))  # the live estimate says the same
    mag, has = merge_onto_imu(sim.t_imu_s, sim.t_mag_s, sim.mag_gauss)
    rb = estimate_batch(sim.t_imu_s, sim.gyr_rad_s, sim.acc_m_s2, mag, has, estimator=e)
    est = e.estimate()
    assert est.heading_consider_var > 0.0
    assert est.heading_std_rad == pytest.approx(math.sqrt(rb.info[-1, L.I_PDIAG + 2] + rb.info[-1, L.I_HCON]))
    _, r0 = clean
    assert np.degrees(np.sqrt(r0.info[r0.valid, L.I_HCON])).max() < 1.0


def test_the_off_by_default_options_do_what_they_say():
    """gnss_nis_max distrusts a GNSS whose windowed d² stays high (a noisy receiver whose reported accuracy is not
    used here); mag_soft_max_deg uses
    a steady motor-current field shift de-weighted instead of rejecting it (docs/robustness.md has why both are
    off by default)."""
    p = load_params("default").replace(**{"options.gnss_max_speed_acc_m_s": 0.0})
    sim = simulate_case(p, "multirotor", (("gps-poor", 30.0),), seed=SEED, duration_s=60.0)
    assert run_sim(p, sim).stats["gnss_distrusted"] == 0
    assert run_sim(p.replace(**{"options.gnss_nis_max": 3.0}), sim).stats["gnss_distrusted"] >= 1
    sim = simulate_case(p, "multirotor", (("mag-throttle", 0.0),), seed=SEED, duration_s=60.0)
    r0 = run_sim(p, sim)
    r1 = run_sim(p.replace(**{"options.mag_soft_max_deg": 25.0}), sim)
    assert r0.stats["mag_deweighted"] == 0 and r1.stats["mag_deweighted"] > 50
    assert r1.stats["mag_rejected"] < r0.stats["mag_rejected"]


def test_a_vibration_line_in_the_gyro_is_notched_and_motion_is_not():
    """By default a 0.5 rad/s line at 7.3 Hz on a 25 Hz gyro at rest (aliased motor vibration, as ArduPilot SITL's
    logs carry: 0.6° of attitude) is notched: the attitude no longer oscillates with it.  A 3 rad/s oscillation
    at 3 Hz — a line too, but 9° of attitude, a hand's or a vehicle's own rotation — is not (the attitude-size
    test; without it, it is).  The multirotor's own motion (its spins, dashes and flip, at 25 Hz) sets no notch."""
    p = load_params("default").replace(**{"options.mag_reject": False, "options.noise_from_rest": False})
    n = 25 * 40
    t = np.arange(n) / 25.0
    acc = np.tile([0.0, 0.0, -9.80665], (n, 1))
    mag = np.tile([0.21, 0.0, 0.45], (n, 1))
    from mav_ahrs.estimator import estimate_batch

    def roll_swing(params, amp, f):
        gyr = np.zeros((n, 3))
        gyr[:, 0] = amp * np.sin(2 * np.pi * f * t)
        r = estimate_batch(t, gyr, acc, mag, None, params)
        late = r.valid & (t > 20.0)
        return np.degrees(np.ptp(r.euler_rad[late, 0])), r.stats["notches"]

    swing_on, n_on = roll_swing(p, 0.5, 7.3)
    swing_off, n_off = roll_swing(p.replace(**{"sensor.gyro_notch_min_ratio": 0.0}), 0.5, 7.3)
    assert n_off == 0 and n_on >= 1
    assert swing_on < 0.3 * swing_off, (swing_on, swing_off)
    assert roll_swing(p, 3.0, 3.0)[1] == 0  # real motion: kept
    assert roll_swing(p.replace(**{"sensor.gyro_notch_max_att_deg": 0.0}), 3.0, 3.0)[1] >= 1
    on = load_params("default")
    sim = simulate_case(on, "multirotor", (), seed=SEED, rate_hz=25.0)
    assert run_sim(on, sim).stats["notches"] == 0


def _clipped(axes, range_rad_s, duration):
    """The multirotor with its gyro clipped at ``range_rad_s`` on ``axes`` (a sensor set to a range its motion
    exceeds), the estimator told that range: the clipped samples are saturated, skipped and counted."""
    import dataclasses

    p = load_params("default").replace(**{"sensor.gyro_range_rad_s": range_rad_s})
    sim = simulate_case(p, "multirotor", (), seed=SEED, duration_s=duration)
    g = sim.gyr_rad_s.copy()
    g[:, axes] = np.clip(g[:, axes], -range_rad_s, range_rad_s)
    sim = dataclasses.replace(sim, gyr_rad_s=g)
    return sim, run_sim(p, sim)


def test_a_flip_that_clips_the_gyro_is_relevelled_and_sigma_covers_it():
    """The multirotor's flip (≈ 8 rad/s at 50 Hz) on a gyro clipped at 6 rad/s (the fault ``gyro-clip``): 34
    samples, 0.7 s of the roll, are saturated and skipped, so half a turn is missing from the integration.  P grows
    by the range over the skipped time (covariance.py), the tilt is lost and re-levelled from the accelerometer
    once the force is gravity again (guard.relevel): within 2 s of the flip's end the tilt is back under 2°, and
    the error is within 2 reported σ throughout.  Before, the estimate stayed upside down (170°) with a reported σ
    of 2.5°."""
    from mav_ahrs.sim.trajectory import MULTIROTOR_FLIP_S

    sim, r = _case((("gyro-clip", 50.0),), duration=70.0)
    assert r.stats["skipped_saturated"] > 20
    c = consistency(r, sim)
    end = sim.t_imu_s[0] + MULTIROTOR_FLIP_S[1]
    after = c.t_s >= end
    assert (c.tilt_err_deg[after] <= 2.0 * c.tilt_std_deg[after]).all()
    late = c.t_s >= end + 2.0
    assert c.tilt_err_deg[late].max() < 2.0
    assert r.stats["recoveries"] >= 1 and r.stats["gyro_clip_bursts"] >= 1 and r.stats["relevels"] == 1


def test_a_spin_that_clips_the_gyro_takes_its_heading_from_the_compass():
    """The multirotor's 60 °/s yaw spin on a z gyro clipped at 0.8 rad/s: 3 s of skipped samples, the heading σ
    beyond the small-angle model, and the next compass sample gives the yaw: within 2 s of the spin's end the
    heading is back under 5°, the error within 2 reported σ from then on."""
    from mav_ahrs.sim.trajectory import MULTIROTOR_SPINS_S

    sim, r = _clipped([2], 0.8, 45.0)
    assert r.stats["skipped_saturated"] > 100
    c = consistency(r, sim)
    end = sim.t_imu_s[0] + MULTIROTOR_SPINS_S[0][1]
    late = c.t_s >= end + 2.0
    assert c.head_err_deg[late].max() < 5.0
    assert (c.head_err_deg[late] <= 2.0 * c.head_std_deg[late]).all()


def test_an_accelerometer_at_its_range_keeps_the_rate():
    """A hard landing: the accelerometer at its range for three samples while the body rolls at 5 rad/s.  The
    accelerometer's values are skipped and counted; the rates are integrated, so the roll they hold is not lost
    (the code before skipped the whole samples: 8.6° missing, the next sample's zero rate over the step)."""
    est, m_b = _aligned(tilt_deg=(0.0, 0.0))
    g = 9.80665
    t = 1.5
    for _ in range(10):
        t += 0.01
        est.update_imu(t, (0.0, 0.0, 0.0), (0.0, 0.0, -g))
    roll0 = est.estimate().euler_rad[0]
    for _ in range(3):
        t += 0.01
        est.update_imu(t, (5.0, 0.0, 0.0), (0.0, 300.0, -1000.0))  # beyond any accelerometer's range
    ang = 0.15  # rad rolled
    f_b = (0.0, -g * math.sin(ang), -g * math.cos(ang))  # gravity seen after the roll
    for _ in range(5):
        t += 0.01
        est.update_imu(t, (0.0, 0.0, 0.0), f_b)
    e = est.estimate()
    assert abs(math.degrees(e.euler_rad[0] - roll0) - math.degrees(ang)) < 0.5, math.degrees(e.euler_rad[0] - roll0)
    assert np.isfinite(e.q_nb).all() and abs(np.linalg.norm(e.q_nb) - 1.0) < 1e-9
    st = est.stats
    assert st["acc_saturated"] == 3 and st["skipped_saturated"] == 0


def test_one_damaged_gyro_value_beyond_the_range_is_not_a_tumble(clean):
    """One gyro value far beyond the range after slow rates (a flipped exponent bit in a log, a glitch), at 50 Hz: it
    is skipped and counted as saturated, but a rate cannot reach the range from a slow turn within one sample, so
    it hides no rotation: P does not grow, nothing is re-levelled, the attitude is the clean run's."""
    import dataclasses

    sim0, r0 = clean
    sim, _ = _case()
    g = sim.gyr_rad_s.copy()
    i = int(np.searchsorted(sim.t_imu_s, sim.t_imu_s[0] + 40.0))
    g[i, 1] = 3.0e6
    sim = dataclasses.replace(sim, gyr_rad_s=g)
    r = run_sim(load_params("default"), sim)
    assert r.stats["skipped_saturated"] == 1 and r.stats["recoveries"] == 0 and r.stats["gyro_clip_bursts"] == 0
    d = np.degrees(np.linalg.norm(psi_error(r.q_nb, r0.q_nb), axis=1))
    assert d[r.valid & r0.valid].max() < 0.5


def test_a_lost_tilt_is_relevelled_from_the_force_carried_by_the_gyro_while_the_body_still_turns():
    """After a tumble that clipped the gyro (the tilt lost), the body keeps rolling at 0.8 rad/s while its force is
    gravity (a multirotor still turning out of its flip).  The re-levelling window's force samples are carried into
    the newest sample's body frame by the gyro before they are averaged (guard.relevel): just after the re-level the
    roll is within 2° of the truth.  The body-frame mean alone (the code before) smeared the window's 46° of roll
    into a tilt 23° behind."""
    g = 9.80665
    est, m_b = _aligned(tilt_deg=(0.0, 0.0), yaw_deg=0.0)
    rng = est.params.sensor.gyro_range_rad_s
    t, dt = 1.5, 0.01
    for w in (0.6 * rng, rng, rng, rng, rng, 0.6 * rng):  # a tumble about x: four samples at the range
        t += dt
        est.update_imu(t, (w, 0.0, 0.0), (0.0, 0.0, -g))
    assert est.stats["gyro_clip_bursts"] == 1
    roll, rate = 0.0, 0.8
    relevelled_at = None
    for _ in range(300):
        t += dt
        roll += rate * dt
        f_b = (0.0, -g * math.sin(roll), -g * math.cos(roll))  # gravity in the rolling body
        est.update_imu(t, (rate, 0.0, 0.0), f_b)
        if relevelled_at is None and est.stats["relevels"] == 1:
            relevelled_at = roll
            err = math.degrees(math.remainder(est.estimate().euler_rad[0] - roll, 2.0 * math.pi))
            break
    assert relevelled_at is not None
    assert abs(err) < 2.0, err
