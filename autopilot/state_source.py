"""The autopilot's state source: ground truth from the simulator's ODOMETRY message (the documented default).

One function turns the message's float32 fields into the controllers' :class:`Measurement`. The offline closed loop
calls the same function on the plant state rounded to float32, so that a SIL flight and an in-process flight of the
same seed see bit-identical measurements.
"""

import math

import numpy as np

from autopilot.control.types import Measurement


def euler_from_quat_wxyz(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX Euler angles (φ, θ, ψ) of a body FRD → NED quaternion (the paper's Θ for R of Eq. 3)."""
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    theta = math.asin(max(-1.0, min(1.0, s)))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


def measurement_from_odometry(pos_ned_m, vel_ned_m_s, q_wxyz, rates_frd_rad_s) -> Measurement:
    """Measurement from ODOMETRY fields (frame and child frame LOCAL_NED: p, v in NED; rates body FRD).

    The four arrays are views of one float64 array (one allocation: this runs on the lockstep's critical path).
    """
    w, x, y, z = float(q_wxyz[0]), float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3])
    n = math.sqrt(w * w + x * x + y * y + z * z)
    phi, theta, psi = euler_from_quat_wxyz(w / n, x / n, y / n, z / n)
    p, v, r = pos_ned_m, vel_ned_m_s, rates_frd_rad_s
    a = np.array(
        (float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]), float(v[2]),
         phi, theta, psi, float(r[0]), float(r[1]), float(r[2]))
    ).reshape(4, 3)
    return Measurement(a[0], a[1], a[2], a[3])
