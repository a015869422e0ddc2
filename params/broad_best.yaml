# mav-ahrs parameters for BROAD-like data: the best set found by `mav-ahrs tune` (random search, then a local
# search) on the 8 shared BROAD trials (../shared/data/broad), objective: the mean total RMSE. One set for all
# trials; the estimator never sees the reference. Every key carries its unit in its name (see mav_ahrs/params.py).
# Named options used (departures from the paper): heading tilt from the filter, a 1 s navigation-frame low-pass of
# the specific force for the δf rows, zero-rate gyro-bias updates at rest, magnetic-disturbance rejection.
# Note: k ≈ 0 and th_acc = 50 m/s² switch the paper's adaptive R off in this set (see README "BROAD").
strategy: liwang2013
sensor:
  gyro_arw_rad_s_sqrt_hz: 0.0020567
  gyro_rrw_rad_s2_sqrt_hz: 3.72185e-05
  gyro_scale_stability_per_sqrt_s: 1.0e-05
  gyro_bias_init_rad_s: 0.01745
  gyro_scale_init: 0.000110574
  acc_std_m_s2: [3.22175, 3.22175, 3.22175]
  compass_std_deg: 44.5113
  gyro_range_rad_s: 34.9
  acc_range_m_s2: 156.9
  mag_norm_min_gauss: 0.05
  mag_norm_max_gauss: 5.0
adaptive: {k: 0.00125312, th_acc_m_s2: 49.8577, th_large: 1000000.0, acc_gate_sigma: 0.0,
  heading_gate_sigma: 0.0}
environment: {gravity_m_s2: 9.80665, declination_deg: 0.0, earth_rate: false, latitude_deg: 0.0}
init: {align_window_s: 1.0, align_gyro_bias: true, still_gyro_std_rad_s: 0.03, still_acc_std_m_s2: 0.3,
  tilt_std_deg: 2.0, heading_std_deg: 5.0}
timing: {max_dt_s: 0.25}
options: {heading_tilt: filter, dynamic_scalar: residual, rest_bias: true, rest_gyro_rad_s: 0.0658752,
  rest_acc_m_s2: 0.2, rest_time_s: 1.0, rest_rate_std_rad_s: 6.0491e-05, mag_reject: true,
  mag_norm_tol: 0.137922, mag_dip_tol_deg: 7.47242, mag_new_field_s: 188.97, acc_lowpass_s: 0.996066}
simulation: {imu_rate_hz: 100.0, mag_rate_hz: 100.0, gyro_bias_deg_s: 1.0, gyro_arw_rad_s_sqrt_hz: 0.00087,
  gyro_rrw_rad_s2_sqrt_hz: 2.0e-05, gyro_scale_error: 0.002, gyro_quant_rad_s: 0.0,
  acc_bias_m_s2: 0.0025, acc_noise_m_s2_sqrt_hz: 0.001, acc_quant_m_s2: 0.0, mag_noise_gauss: 0.001,
  mag_quant_gauss: 0.0, mag_field_gauss: 0.5, mag_dip_deg: 60.0, declination_deg: 12.8}
