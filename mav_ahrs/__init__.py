"""mav-ahrs: the adaptive Kalman filter AHRS of Li & Wang (2013) for MAVLink/CAN companion computers.

``from mav_ahrs import Estimator, estimate_batch, Params, load_params`` — loaded on first use, so that a command
that does not run the filter (``mav-ahrs --help``) does not pay for numba.
"""
__version__ = "0.1.0"

_LAZY = {"Estimate": "estimator", "Estimator": "estimator", "estimate_batch": "estimator",
         "Params": "params", "load_params": "params"}
__all__ = list(_LAZY)


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
