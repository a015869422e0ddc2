"""mav-ahrs: the adaptive Kalman filter AHRS of Li & Wang (2013) for MAVLink/CAN companion computers."""
from .estimator import Estimate, Estimator, estimate_batch  # noqa: F401
from .params import Params, load_params  # noqa: F401

__version__ = "0.1.0"
