"""The autopilot's state source: ground truth from the simulator's ODOMETRY message (the documented default).

One function turns the message's float32 fields into the controllers' :class:`Measurement` (a jitted kernel: the
same machine code for both paths). The offline closed loop calls it on the plant state rounded to float32, so that a
SIL flight and an in-process flight of the same seed see bit-identical measurements.
"""

import math

import numpy as np

from autopilot._jit import jit
from autopilot.control.types import Measurement


def euler_from_quat_wxyz(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """ZYX Euler angles (φ, θ, ψ) of a body FRD → NED quaternion (the paper's Θ for R of Eq. 3)."""
    phi = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    s = 2.0 * (w * y - z * x)
    theta = math.asin(max(-1.0, min(1.0, s)))
    psi = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return phi, theta, psi


@jit
def measurement_rows_into(src, out):
    """``out`` (4×3) ← p, v, Θ (Eq. 3's ZYX angles of the normalised quaternion), Ω from the 13 ODOMETRY values
    ``src`` = x, y, z, q[4] (w, x, y, z), vx, vy, vz, rollspeed, pitchspeed, yawspeed (float32 values). A
    quaternion of norm ≤ 1e-6 (or NaN) gives NaN angles: never a division by zero inside the kernel."""
    w, x, y, z = src[3], src[4], src[5], src[6]
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 1e-6:  # zero or NaN quaternion: no attitude; NaN angles make the measurement invalid (Flight)
        n = math.nan
    w, x, y, z = w / n, x / n, y / n, z / n
    out[0, 0], out[0, 1], out[0, 2] = src[0], src[1], src[2]
    out[1, 0], out[1, 1], out[1, 2] = src[7], src[8], src[9]
    out[2, 0] = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[2, 1] = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    out[2, 2] = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    out[3, 0], out[3, 1], out[3, 2] = src[10], src[11], src[12]


def measurement_of_wire(values) -> Measurement:
    """Measurement from ODOMETRY's head values in wire order after time_usec: x, y, z, q[4], vx, vy, vz,
    rollspeed, pitchspeed, yawspeed (frame and child frame LOCAL_NED: p, v in NED; rates body FRD).

    The four arrays are rows of one float64 array (one allocation: this runs on the lockstep's critical path).
    """
    a = np.empty((4, 3))
    measurement_rows_into(np.array(values, dtype=np.float64), a)
    return Measurement(a[0], a[1], a[2], a[3])


def measurement_from_odometry(pos_ned_m, vel_ned_m_s, q_wxyz, rates_frd_rad_s) -> Measurement:
    """Measurement from ODOMETRY fields by name (see :func:`measurement_of_wire`, which it calls)."""
    p, v, q, r = pos_ned_m, vel_ned_m_s, q_wxyz, rates_frd_rad_s
    return measurement_of_wire((p[0], p[1], p[2], q[0], q[1], q[2], q[3], v[0], v[1], v[2], r[0], r[1], r[2]))
