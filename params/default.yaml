# mav-ahrs default parameters: one set for every source (ArduPilot logs and links at 4-400 Hz, DroneCAN, lab IMUs
# at 100-300 Hz, the simulator). `replay`, `compare`, `run` and `benchmark` use it without --params.
#
# How the values were set (README "The default"): rules, and two small picks, each scored held out:
# - R is rate-aware (options.r_reference_rate_hz): the accelerometer sigma is a per-sample value at 100 Hz, the
#   paper's MTi rate; at other IMU rates R scales so that the tilt time constant stays the same in seconds.
# - Rules: gates chi-square p = 0.001, recovery 5 s (Fusion's), bias/scale bounds at datasheet level, th_acc 2 m/s^2.
# - gyro ARW in {2e-3, 5e-3}: picked on the two ArduPilot logs (what a flying gyro needs), each log scored with
#   the pick made on the other one (both pick 5e-3).
# - acc_lowpass_s in {1, 2, 3}, acc_std in {0.2, 0.35, 0.59}, compass_std in {10.3, 16, 25} (27 points, at that
#   ARW): the best point on the 8 BROAD trials, checked by leave-one-out (benchmarks/generalization.py, sections
#   1b and 3). In-sample on BROAD for these three values: 2.24 deg; held out: 2.29 deg.
# - gyro RRW in {3e-5, 1e-4, 3e-4}: picked after the grid, on the two ArduPilot logs as the ARW (section 3). copter47
#   cannot tell them apart (costs within 0.001 deg), copter33 picks 1e-4: in-sample for copter33. Held out: BROAD
#   leave-one-out 2.29 -> 2.27 deg (in-sample at the grid point above 2.24 -> 2.25), the simulator's logs and fresh seeds.
#   At this RRW the grid's in-sample best on BROAD is acc_lowpass_s 3 (2.24 against 2.25); the grid is not picked
#   again after the RRW (the held-out 2.27 is the leave-one-out's, which picks per fold).
# - Both sigmas of R are per sample at 100 Hz (r_reference_rate_hz, heading_rate_aware): the corrections' time
#   constants are in seconds whatever the rates, as VQF's are.
# - An ArduPilot source gives its EKF's magnetometer noise (EK3_MAG_M_NSE; EKF_MAG_NOISE on Copter 3.3): the
#   heading row's sigma is then atan(noise / horizontal field) per sample, as that EKF assumes
#   (compass_noise_from_autopilot).  Its default, 0.05 gauss, is about 12 deg at a 0.23 gauss horizontal field.
# - Noise is measured from the data when the start is still (noise_from_rest): it can raise Q and R, not lower them.
# - Magnetic disturbance rejection, chi-square gating, recovery and bounded bias/scale are on.
# - The heading row stays on in high-acc mode (heading_in_high_acc): the paper turns it off there because eq. 2's
#   accelerometer tilt is wrong under acceleration; levelled with the filter's tilt the compass is still good.
# Every key carries its unit in its name (see mav_ahrs/params.py for each key's meaning).
base: paper                     # start from the code's built-in defaults (the paper's filter), not default.yaml
strategy: liwang2013

sensor:
  gyro_arw_rad_s_sqrt_hz: 5.0e-3          # Q_a: a flying MEMS gyro (vibration, aliasing, coning), not its datasheet
  gyro_rrw_rad_s2_sqrt_hz: 1.0e-4         # Q_b: a flying gyro's bias moves (in-flight shifts of 0.2-1 deg/s), not its datasheet's
  gyro_scale_stability_per_sqrt_s: 1.0e-5 # Q_s
  gyro_bias_init_rad_s: 0.01745           # 1 deg/s (1 sigma) -> P0
  gyro_scale_init: 1.0e-4                 # ArduPilot / lab IMUs are scale-calibrated -> P0
  gyro_bias_max_rad_s: 0.15               # |bias| bound, 8.6 deg/s: beyond any MEMS datasheet's turn-on bias
  gyro_scale_max: 0.05                    # |scale error| bound, 5 %
  acc_std_m_s2: [0.59, 0.59, 0.59]        # sigma of eq. 24 at 100 Hz (the grid's pick)
  compass_std_deg: 16.0                   # sigma of eq. 23 per magnetometer sample at 100 Hz (the grid's pick)
  compass_noise_gauss: 0.0                # 0: compass_std_deg; an autopilot's EK3_MAG_M_NSE replaces it (below)
  gyro_range_rad_s: 34.9                  # 2000 deg/s
  acc_range_m_s2: 156.9                   # 16 g
  mag_norm_min_gauss: 0.05
  mag_norm_max_gauss: 5.0
  trim_roll_deg: 0.0                      # a log's / the autopilot's AHRS_TRIM_X/Y replace these
  trim_pitch_deg: 0.0
  spike_gyro_rad_s: 10.0                  # a 10 rad/s jump that comes straight back is a spike (core/spike.py)
  spike_acc_m_s2: 80.0                    # ... an 8 g jump and back
  gyro_notch_min_ratio: 1.0e+4            # a gyro line 40 dB above the spectrum's median is vibration: notched
  gyro_notch_max_rate_hz: 200.0           # (logged, aliased data: at most 200 Hz)
  gyro_notch_max_att_deg: 2.0             # ... if it integrates to <= 2 deg of attitude: vibration is a fraction of
                                          # a degree, a hand's or a vehicle's own oscillation tens (core/notch.py)

adaptive:                                 # §3.3.2 on the low-passed specific force (options.alpha_lowpass)
  k: 1.0                                  # eq. 26
  th_acc_m_s2: 2.0                        # Th_acc: a sustained 0.2 g (turns, braking) switches the δf rows off
  th_large: 1.0e+6                        # Th_L of eq. 27
  acc_gate_sigma: 3.7                     # chi-square gate of the δf pair: chi2(2) = 13.8, p = 0.001
  heading_gate_sigma: 3.3                 # chi-square gate of the heading row: chi2(1) = 10.8, p = 0.001
  recovery_s: 5.0                         # rejected this long -> re-initialise from the sensors (Fusion: 5 s)

environment:
  gravity_m_s2: 9.80665
  declination_deg: 0.0                    # ArduPilot: COMPASS_DEC (or AUTODEC + a GPS fix); CAN: 0 = the WMM at a GNSS fix
  earth_rate: false
  latitude_deg: 0.0

init:
  align_window_s: 1.0
  align_gyro_bias: true
  still_gyro_std_rad_s: 0.05
  still_acc_std_m_s2: 0.5
  tilt_std_deg: 2.0
  heading_std_deg: 5.0

timing:
  max_dt_s: 0.5                           # telemetry logs stream IMU at only ~4 Hz
  gap_rate_walk_rad_s_sqrt_s: 0.5         # the rate change nobody saw over a gap (core/covariance.py)

options:
  heading_tilt: filter                    # level the compass with the filter's tilt, not the raw accelerometer
  heading_corrects_tilt: false            # the heading row's full h, the tilt a consider state (core/heading.py)
  heading_in_high_acc: true               # ... so the heading row stays on in high-acc mode (eq. 23's R, not Th_L)
  heading_rate_aware: true                # compass_std_deg is per sample at r_reference_rate_hz too (a time constant)
  compass_noise_from_autopilot: true      # ArduPilot's EKF magnetometer noise (gauss) sizes the heading row
  dynamic_scalar: residual                # α = |C f − (0, 0, −g)|
  acc_lowpass_s: 2.0                      # δf rows on C f low-passed in the navigation frame (as VQF; grid)
  alpha_lowpass: true                     # α of that low-passed force: rotation-induced accelerations average out
  r_reference_rate_hz: 100.0              # rate-aware R (see above)
  noise_from_rest: true                   # gyro ARW and accelerometer sigma measured in a still start
  noise_arw_bounds_rad_s_sqrt_hz: [3.0e-5, 0.05]  # a measurement only raises the ARW above, up to 0.05
  noise_acc_std_bounds_m_s2: [0.005, 3.0]          # ... and the sigma above, up to 3 m/s^2
  rest_bias: true                         # zero-rate updates of the gyro bias at rest
  rest_gyro_rad_s: 0.03
  rest_acc_m_s2: 0.2
  rest_time_s: 1.5
  rest_rate_std_rad_s: 0.01                # per sample at r_reference_rate_hz, as the other sigmas of R
  mag_reject: true                        # heading row off while the field's norm or dip is disturbed
  mag_norm_tol: 0.1
  mag_dip_tol_deg: 10.0
  mag_new_field_s: 20.0                   # a steady new field is accepted after 20 s
  gnss_accel: true                        # δf rows against the GNSS-velocity acceleration (GPS / GPS_RAW_INT)
  gnss_latency_s: 0.2
  gnss_acc_std_m_s2: 0.5
  gnss_timeout_s: 1.0
  gnss_gate_sigma: 10.0                   # gross-error gate of the GNSS pair on its full S (docs/robustness.md)
  gnss_max_pair_s: 2.0
  gnss_nis_window_s: 2.0
  gnss_nis_max: 0.0                       # off: distrusting GNSS hands an aircraft's tilt to the accelerometer
  gnss_resume_s: 3.0
  gnss_max_speed_acc_m_s: 1.0             # receiver speed accuracy worse than this: not used (ArduPilot's check)
  gnss_span_s: 1.0                        # each pair also tested over 1 s, where velocity noise is 10x smaller (a ramp)
  gnss_span_gate_sigma: 3.0               # a false alarm costs one pair; the tilt coasts on the gyro meanwhile
  gnss_vel_std_m_s: 0.1                   # one velocity's noise in that test (not the receiver's pessimistic accuracy)
  gnss_span_max_s: 5.0                    # disagreeing longer than a glitch lasts: GNSS is right, P grows
  gnss_latency_std_s: 0.05                # σ of that latency in the pair's R and the span test's S
  gnss_latency_search_s: [0.0, 0.4]       # the latency estimated in flight (core/gnss_lag.py): on a companion
                                          # computer it is the receiver's, the autopilot's and the link's
  gnss_confirm_s: 1.0                     # a doubt's first pairs wait one span for the tests after them: a
                                          # ramp's first second is not absorbed (core/gnss.py)

simulation:                               # an ArduPilot-SITL-like sensor for `simulate` with this set
  imu_rate_hz: 50.0
  mag_rate_hz: 10.0
  gyro_bias_deg_s: 0.1
  gyro_arw_rad_s_sqrt_hz: 2.0e-3
  gyro_rrw_rad_s2_sqrt_hz: 1.0e-5
  gyro_scale_error: 0.001
  gyro_quant_rad_s: 0.0
  acc_bias_m_s2: 0.01
  acc_noise_m_s2_sqrt_hz: 0.02
  acc_quant_m_s2: 0.0
  mag_noise_gauss: 0.002
  mag_quant_gauss: 0.001
  mag_field_gauss: 0.58
  mag_dip_deg: 65.0
  declination_deg: 12.8
  gnss_rate_hz: 5.0
  gnss_vel_noise_m_s: 0.05
  gnss_latency_s: 0.1
