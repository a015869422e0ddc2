"""Conventions used everywhere in mav-ahrs (stated once, here).

* Navigation frame **n = NED** (north, east, down), local level, true north.
* Body frame **b = FRD** (forward, right, down).
* Quaternions are **Hamilton, scalar first** ``(w, x, y, z)`` and describe **body -> NED**: ``v_n = q ⊗ v_b ⊗ q*``.
  This is MAVLink's ATTITUDE_QUATERNION convention (q1..q4 = w, x, y, z).  ``C_b^n`` is the same rotation as a DCM.
* Euler angles are aerospace ZYX: yaw ψ about D, then pitch θ about the new E, then roll γ about the new N.
  ``C_b^n = R_z(ψ) R_y(θ) R_x(γ)`` (paper eq. 5 is this with ψ = 0).
* Specific force: accelerometers measure ``f = a − g_vec`` with ``g_vec = (0, 0, +g)`` in NED, so at rest
  ``f^n = (0, 0, −g)`` and ``f^b = g (sin θ, −sin γ cos θ, −cos γ cos θ)`` (paper eq. 1).
* SI units internally: s, rad, rad/s, m/s², gauss for magnetic field (only its direction matters).  Names carry
  units (``gyr_rad_s``, ``acc_m_s2``, ``mag_gauss``); degrees appear only at the edges (YAML ``*_deg`` keys, printed
  tables, CSV ``*_deg`` columns).
* Headings are true headings: magnetic heading + declination (east positive).
"""

GRAVITY_M_S2 = 9.80665
