# mav-ahrs parameters for ArduPilot vehicles (IMU logged/streamed at 25-50 Hz, MAG 10 Hz, GNSS velocity 5 Hz).
# Set by `mav-ahrs tune` (README "Tuning"), one command:
#   mav-ahrs tune ../shared/data/logs/sitl_copter47_guided.bin ../shared/data/logs/copter33_log171.bin@80:200 \
#     --reference autopilot --imu 0,1 --params ardupilot_sitl --options --budget 1000 --refine 200 --jobs 2 --seed 3
# i.e. on two logs only: the Copter 4.7 SITL flight against its SIM truth and the real Copter 3.3 flight
# (Loiter, 80-200 s) against ArduPilot's own EKF (ATT); cost 0.463 deg. Values rounded to 3-4 digits.
# params/default.yaml is this set. Every key carries its unit in its name.
base: paper                     # start from the code's built-in defaults (the paper's filter), not default.yaml
strategy: liwang2013

sensor:
  gyro_arw_rad_s_sqrt_hz: 1.09e-2         # large: 25-50 Hz point samples of a vibrating 1 kHz gyro alias
  gyro_rrw_rad_s2_sqrt_hz: 5.44e-4
  gyro_scale_stability_per_sqrt_s: 1.0e-5
  gyro_bias_init_rad_s: 0.005             # ArduPilot's IMU data are already bias-calibrated
  gyro_scale_init: 2.6e-6
  acc_std_m_s2: [0.255, 0.255, 0.255]
  compass_std_deg: 7.1                    # motors and wiring disturb a multirotor's compass
  gyro_range_rad_s: 34.9                  # 2000 deg/s
  acc_range_m_s2: 156.9                   # 16 g
  mag_norm_min_gauss: 0.05
  mag_norm_max_gauss: 5.0
  trim_roll_deg: 0.0                      # a log's / the autopilot's AHRS_TRIM_X/Y replace these
  trim_pitch_deg: 0.0

adaptive:
  k: 9.07
  th_acc_m_s2: 0.863
  th_large: 1.0e+6
  acc_gate_sigma: 0.0
  heading_gate_sigma: 0.0

environment:
  gravity_m_s2: 9.80665
  declination_deg: 0.0                    # ArduPilot logs carry COMPASS_DEC (or AUTODEC + a GPS fix)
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

options:
  heading_tilt: accelerometer
  dynamic_scalar: residual                # α = |C f − (0, 0, −g)|
  rest_bias: true                         # zero-rate updates of the gyro bias on the ground
  rest_gyro_rad_s: 0.03
  rest_acc_m_s2: 0.2
  rest_time_s: 1.0
  rest_rate_std_rad_s: 0.01
  mag_reject: false
  acc_lowpass_s: 0.0
  gnss_accel: true                        # δf rows against the GNSS-velocity acceleration (GPS / GPS_RAW_INT)
  gnss_latency_s: 0.283
  gnss_acc_std_m_s2: 1.25
  gnss_timeout_s: 1.0
  gnss_gate_sigma: 0.0
  gnss_max_pair_s: 2.0

simulation:                               # an ArduPilot-SITL-like sensor for `simulate --params ardupilot`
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
