"""The samples every source produces and the estimator consumes: SI units, body FRD, the sensor's own clock."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class ImuSample:
    """One IMU sample: time on the sensor's clock (s), body rate (rad/s), specific force (m/s²), and the
    magnetometer (gauss) when this sample brings a new one (None otherwise)."""

    t_s: float
    gyr_rad_s: tuple
    acc_m_s2: tuple
    mag_gauss: tuple | None = None
