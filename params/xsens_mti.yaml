# mav-ahrs parameters for the paper's sensor: Xsens MTi at 100 Hz (Li & Wang 2013, §4, Table 2).
# Every key carries its unit in its name. Missing keys keep the defaults documented in mav_ahrs/params.py.
base: paper                     # start from the code's built-in defaults (the paper's filter), not default.yaml
strategy: liwang2013            # liwang2013 (AKF_III) | wang2004 (AKF_I) | munguia2011 (AKF_II) | fixed

sensor:                         # what the filter assumes (Q eq. 22, R eqs. 23-24, P0)
  gyro_arw_rad_s_sqrt_hz: 2.6e-3          # Q_a: 3x the MTi's 0.05 deg/s/sqrt(Hz), covers scale/coning errors
  gyro_rrw_rad_s2_sqrt_hz: 1.0e-5         # bias random walk -> Q_b
  gyro_scale_stability_per_sqrt_s: 1.0e-5 # scale-factor random walk -> Q_s
  gyro_bias_init_rad_s: 0.01745           # Table 2: gyro bias 1 deg/s (1 sigma) -> P0
  gyro_scale_init: 0.005                  # 0.5 % (1 sigma) -> P0
  acc_std_m_s2: [0.6, 0.6, 0.6]           # sigma_fb of eq. 24: sensor noise + undetected motion, m/s^2
  compass_std_deg: 3.0                    # the MTi compass is good to 0.5 deg (§4), but its errors are
                                          # correlated over seconds (tilt from eq. 2), so R is wider
  gyro_range_rad_s: 5.23                  # MTi: +-300 deg/s
  acc_range_m_s2: 49.0                    # MTi: +-50 m/s^2 (5 g)
  mag_norm_min_gauss: 0.05
  mag_norm_max_gauss: 5.0

adaptive:                       # §3.3.2
  k: 60.0                       # additive noise scale of eq. 26 (k alpha^2, k (alpha/g)^2)
  th_acc_m_s2: 0.03             # Th_acc: above it, high-acceleration mode (eq. 27)
  th_large: 1.0e+6              # Th_L of eq. 27
  acc_gate_sigma: 0.0           # off (not in the paper)
  heading_gate_sigma: 0.0       # off (not in the paper)

environment:
  gravity_m_s2: 9.80665
  declination_deg: 12.8         # used when the log has no COMPASS_DEC
  earth_rate: false             # 15 deg/h, far below the MTi's 1 deg/s bias
  latitude_deg: 0.0

init:
  align_window_s: 1.0           # eqs. 2 and 6 averaged over the first second
  align_gyro_bias: true         # still during the window -> start the bias at the mean rate
  still_gyro_std_rad_s: 0.03
  still_acc_std_m_s2: 0.3
  tilt_std_deg: 2.0
  heading_std_deg: 5.0

timing:
  max_dt_s: 0.25                # longer IMU steps are gaps

options:                        # named departures from the paper, all off here
  heading_tilt: accelerometer   # accelerometer (eq. 2, the paper) | filter (the filter's own tilt)

simulation:                     # errors injected by `mav-ahrs simulate` (the filter never reads these)
  imu_rate_hz: 100.0            # §4: 100 Hz
  mag_rate_hz: 100.0            # the MTi outputs its magnetometer with the IMU
  gyro_bias_deg_s: 1.0          # Table 2: 1 deg/s turn-on bias (1 sigma per axis)
  gyro_arw_rad_s_sqrt_hz: 8.7e-4
  gyro_rrw_rad_s2_sqrt_hz: 2.0e-5
  gyro_scale_error: 0.002
  gyro_quant_rad_s: 0.0
  acc_bias_m_s2: 0.0025         # residual bias after calibration, 1 sigma per axis (0.25 mg): the level that Table 1's
                                # 0.015 deg tilt RMS implies. Table 2's 2 mg datasheet figure would cap tilt at
                                # ~0.11 deg (§2) and heading at ~0.2 deg, whatever the filter - see README
  acc_noise_m_s2_sqrt_hz: 1.0e-3
  acc_quant_m_s2: 0.0
  mag_noise_gauss: 0.001
  mag_quant_gauss: 0.0
  mag_field_gauss: 0.5
  mag_dip_deg: 60.0
  declination_deg: 12.8
