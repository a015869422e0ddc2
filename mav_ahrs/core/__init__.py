"""Pure core: math, compass, the AKF kernel.  No I/O."""
