# mav-ahrs parameters for BROAD (myon aktos-t IMU at 285.7 Hz, magnetic-north ENU reference): the paper-faithful
# liwang2013 filter (no options), tuned by `mav-ahrs tune ../shared/data/broad` (300 random sets, then 120 local
# refinements) on the 8 shared trials: mean total RMSE 3.80 deg. Declination 0 (BROAD's reference is magnetic).
# Every key carries its unit in its name (see mav_ahrs/params.py).
strategy: liwang2013
sensor:
  gyro_arw_rad_s_sqrt_hz: 3.52113e-05
  gyro_rrw_rad_s2_sqrt_hz: 1.71529e-06
  gyro_scale_stability_per_sqrt_s: 1.0e-05
  gyro_bias_init_rad_s: 0.01745
  gyro_scale_init: 0.000914922
  acc_std_m_s2: [1.03317, 1.03317, 1.03317]
  compass_std_deg: 6.35601
  gyro_range_rad_s: 34.9
  acc_range_m_s2: 156.9
  mag_norm_min_gauss: 0.05
  mag_norm_max_gauss: 5.0
adaptive: {k: 2.59894, th_acc_m_s2: 0.0244253, th_large: 1000000.0, acc_gate_sigma: 0.0,
  heading_gate_sigma: 0.0}
environment: {gravity_m_s2: 9.80665, declination_deg: 0.0, earth_rate: false, latitude_deg: 0.0}
init: {align_window_s: 1.0, align_gyro_bias: true, still_gyro_std_rad_s: 0.03, still_acc_std_m_s2: 0.3,
  tilt_std_deg: 2.0, heading_std_deg: 5.0}
timing: {max_dt_s: 0.25}
options: {heading_tilt: accelerometer, dynamic_scalar: norm, rest_bias: false, rest_gyro_rad_s: 0.03,
  rest_acc_m_s2: 0.2, rest_time_s: 1.0, rest_rate_std_rad_s: 0.01, mag_reject: false,
  mag_norm_tol: 0.1, mag_dip_tol_deg: 10.0, mag_new_field_s: 20.0, acc_lowpass_s: 0.0}
simulation: {imu_rate_hz: 100.0, mag_rate_hz: 100.0, gyro_bias_deg_s: 1.0, gyro_arw_rad_s_sqrt_hz: 0.00087,
  gyro_rrw_rad_s2_sqrt_hz: 2.0e-05, gyro_scale_error: 0.002, gyro_quant_rad_s: 0.0,
  acc_bias_m_s2: 0.0025, acc_noise_m_s2_sqrt_hz: 0.001, acc_quant_m_s2: 0.0, mag_noise_gauss: 0.001,
  mag_quant_gauss: 0.0, mag_field_gauss: 0.5, mag_dip_deg: 60.0, declination_deg: 12.8}
