# mav-ahrs run --config deploy/mav-ahrs.yaml   (every key is optional; command-line flags override)
master: udpin:127.0.0.1:14551        # the autopilot link as mavlink-router hands it to us
out:                                  # the telemetry also goes here (a ground station)
  - udpout:127.0.0.1:14550
params: ardupilot                     # params YAML or shipped name (ardupilot = default: GNSS-aided)
target_system: 0                      # 0 = follow the first autopilot heard
component_id: 191                     # MAV_COMP_ID_ONBOARD_COMPUTER
imu_message: auto                     # auto | HIGHRES_IMU | SCALED_IMU | SCALED_IMU2 | SCALED_IMU3 | RAW_IMU
imu_rate_hz: 50.0                     # asked for with SET_MESSAGE_INTERVAL (REQUEST_DATA_STREAM as fallback)
attitude_rate_hz: 50.0                # ATTITUDE_QUATERNION
telemetry_rate_hz: 5.0                # NAMED_VALUE_FLOAT
warn_threshold_deg: 10.0              # STATUSTEXT when we differ from the autopilot's ATTITUDE by more
warn_interval_s: 10.0
declination_timeout_s: 3.0            # wait for COMPASS_DEC this long
imu_timeout_s: 2.0
status_interval_s: 60.0
signing_passphrase: ""                # MAVLink 2 signing (or signing_key_file: a 32-byte key file)
allow_unsigned: false
record: ""                            # e.g. /var/log/mav-ahrs/input.tlog (replayable with mav-ahrs replay)
csv: ""
