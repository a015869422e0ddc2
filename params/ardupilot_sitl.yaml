# mav-ahrs parameters for ArduPilot data (SITL and real autopilots logging IMU at 25-50 Hz, MAG at 10 Hz).
# Tuned on ../shared/data/logs/sitl_copter47_guided.bin against its SIM truth (a grid over acc_std, k, Th_acc,
# ARW, compass sigma and heading tilt; see README "Tuning"). Every key carries its unit in its name.
base: paper                     # start from the code's built-in defaults (the paper's filter), not default.yaml
strategy: liwang2013

sensor:
  gyro_arw_rad_s_sqrt_hz: 2.0e-3          # logged 25-50 Hz samples of a filtered 1 kHz gyro
  gyro_rrw_rad_s2_sqrt_hz: 1.0e-5
  gyro_scale_stability_per_sqrt_s: 1.0e-5
  gyro_bias_init_rad_s: 0.005             # ArduPilot's IMU data are already bias-calibrated
  gyro_scale_init: 0.005
  acc_std_m_s2: [3.0, 3.0, 3.0]           # a multirotor's accelerometer sees thrust, not gravity, while it
                                          # accelerates: the accelerometer rows must be weak
  compass_std_deg: 3.0
  gyro_range_rad_s: 34.9                  # 2000 deg/s
  acc_range_m_s2: 156.9                   # 16 g
  mag_norm_min_gauss: 0.05
  mag_norm_max_gauss: 5.0

adaptive:
  k: 1.0
  th_acc_m_s2: 1.0
  th_large: 1.0e+6
  acc_gate_sigma: 0.0
  heading_gate_sigma: 0.0

environment:
  gravity_m_s2: 9.80665
  declination_deg: 0.0          # ArduPilot logs carry COMPASS_DEC, which replaces this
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
  max_dt_s: 0.5                 # telemetry logs stream IMU at only ~4 Hz

options:
  heading_tilt: filter          # level the field with the filter's tilt (not eq. 2): 1.83 -> 0.41 deg yaw RMS
                                # on the copter 4.7 SITL log

simulation:                     # an ArduPilot-SITL-like sensor for `simulate --params ardupilot_sitl`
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
