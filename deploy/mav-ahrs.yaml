# mav-ahrs run --config deploy/mav-ahrs.yaml   (every key is optional; command-line flags override)
master: udpin:127.0.0.1:14551        # the autopilot link as mavlink-router hands it to us
out:                                  # the telemetry also goes here (a ground station)
  - udpout:127.0.0.1:14550
params: default                       # params YAML or shipped name (params/default.yaml: one set for every source)
target_system: 0                      # 0 = follow the first autopilot heard
component_id: 191                     # MAV_COMP_ID_ONBOARD_COMPUTER
imu_message: auto                     # auto | HIGHRES_IMU | SCALED_IMU | SCALED_IMU2 | SCALED_IMU3 | RAW_IMU
imu_rate_hz: 50.0                     # asked for with SET_MESSAGE_INTERVAL (REQUEST_DATA_STREAM as fallback)
attitude_rate_hz: 50.0                # ATTITUDE_QUATERNION
latency_s: -1                         # the longest a sample waits: -1 = one attitude period (20 ms), 0 = per datagram
fast_lane: true                       # plain HIGHRES_IMU packets decoded and estimated in blocks (UDP, serial, TCP)
telemetry_rate_hz: 5.0                # NAMED_VALUE_FLOAT
warn_threshold_deg: 10.0              # STATUSTEXT when we differ from the autopilot's ATTITUDE by more
warn_interval_s: 10.0
declination_timeout_s: 3.0            # wait for COMPASS_DEC this long
imu_timeout_s: 2.0                    # no IMU for this long: ask again (auto: fall back to the next message)
silence_report_s: 1.0                 # a link silent longer than this is reported as a gap when data resumes
heartbeat_rate_hz: 1.0                # our HEARTBEAT
heartbeat_timeout_s: 0.0              # give up without an autopilot heartbeat after this long (0 = wait forever)
duration_s: 0.0                       # stop after this long (0 = until SIGINT/SIGTERM)
status_interval_s: 60.0               # a status line this often (0 = never)
signing_passphrase: ""                # MAVLink 2 signing: SHA-256 of a passphrase, as MAVProxy's signing setup
signing_key_file: ""                  # ... or a file with the 32-byte key (raw or 64 hex digits)
allow_unsigned: false                 # with signing: still accept unsigned packets
signing_state: ""                     # where the last signing timestamps are kept (default ~/.cache/mav-ahrs/signing/);
                                      # an existing file must be one mav-ahrs wrote (anything else is refused)
reset_signing_state: false            # start that file afresh (damaged, or made for another key)
record: ""                            # e.g. /var/log/mav-ahrs/input.tlog (replayable with mav-ahrs replay)
csv: ""
# Instead of a MAVLink autopilot link: an IMU on a CAN bus
can: ""                               # python-can bus INTERFACE:CHANNEL (socketcan:can0, slcan:/dev/ttyACM0@1000000)
can_profile: dronecan                 # dronecan | a plain-frame profile (plain_example, or a YAML file)
can_node: 0                           # DroneCAN IMU node id (0 = the first seen)
system_id: 1                          # our MAVLink system id for the telemetry when the IMU is on CAN
