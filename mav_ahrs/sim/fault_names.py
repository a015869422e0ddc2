"""The simulator's fault names and default times (``sim/faults.py``), in a module with no imports: the command line
lists them in its help without loading the simulator or numba."""

FAULTS = ("gps-spike", "gps-step", "gps-ramp", "gps-loss", "gps-poor", "imu-gap", "gyro-spike", "acc-spike", "log25",
          "mag-throttle", "mag-anomaly", "gyro-clip")
DEFAULT_AT_S = {"gps-spike": 40.0, "gps-step": 40.0, "gps-ramp": 40.0, "gps-loss": 40.0, "gps-poor": 40.0, "imu-gap": 31.0,
                "gyro-spike": 40.0, "acc-spike": 40.0, "log25": 0.0, "mag-throttle": 0.0, "mag-anomaly": 45.0,
                "gyro-clip": 50.0}
GYRO_CLIP_RAD_S = 6.0  # gyro-clip: the range the gyro is set to (344 °/s); the multirotor's flip peaks at 8 rad/s
# the parameters a fault needs the estimator to have (the gyro's range is the sensor's setting, not in the log)
FAULT_PARAMS = {"gyro-clip": {"sensor.gyro_range_rad_s": GYRO_CLIP_RAD_S}}
