"""pymavlink set up once for MAVLink 2 with the ardupilotmega dialect (signing and extension fields need v2)."""
from __future__ import annotations

import os


def mavutil():
    """The ``pymavlink.mavutil`` module, switched to MAVLink 2 / ardupilotmega (idempotent)."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil as mu

    if mu.mavlink.WIRE_PROTOCOL_VERSION != "2.0" or mu.current_dialect != "ardupilotmega":
        mu.set_dialect("ardupilotmega")
    return mu
