"""The seed paper's baseline: a conventional cascaded PID (Section 5, gains "chosen via trial and error").

The paper does not give its PID structure; quadsil uses the usual cascade, sharing everything but the two
control laws with the adaptive controller so that the comparison is about the laws:

- position PID → the same virtual acceleration u as Eq. (21) (NED, m/s²), per axis:
      u = −K_P P̃ − I − K_D (v − Ṗ_d),   İ = K_I P̃,   |I| ≤ I_max (anti-windup clamp)
  with P̃ = P − P_d and Ṗ_d from the same tracking differentiator (Eq. 25);
- the same attitude reference (attitude_ref, Eqs. 27–32 in NED);
- attitude PID → torque, per axis, with rate damping against the reference rate Ω_r = W⁻¹ Θ̇_d:
      τ = I (−K_P z1 − I_a − K_D (Ω − Ω_r)),   İ_a = K_I z1,   |I_a| ≤ I_max,   z1 = Θ − Θ_d (yaw wrapped)
  (gains in angular-acceleration units, scaled by the nominal inertia).

Gains (gains.py): PID_XY_*, PID_Z_* (position), PID_RP_*, PID_Y_* (attitude), each _P, _I, _D, _IMAX.
Integrators are held in acceleration units, so the clamp is the largest acceleration the integral may ask for.
"""

from typing import NamedTuple

import numpy as np

from autopilot._jit import jit
from autopilot.control.backstepping import attitude_error, euler_rate_matrix_inv


class PidGains(NamedTuple):
    kp: np.ndarray  # (3,) proportional, 1/s²
    ki: np.ndarray  # (3,) integral, 1/s³
    kd: np.ndarray  # (3,) derivative, 1/s
    i_max: np.ndarray  # (3,) integral clamp, m/s² (position) or rad/s² (attitude)


@jit
def _clamp(x: float, lim: float) -> float:
    return min(max(x, -lim), lim)


@jit
def pid_position_step(gains: PidGains, integ_m_s2, p_ned_m, v_ned_m_s, p_d_ned_m, pd_dot_ned_m_s,
                      dt_s: float):
    """Returns (u_m_s2, position error P̃, new integrator)."""
    u = np.empty(3)
    p_err = np.empty(3)
    integ_new = np.empty(3)
    for i in range(3):
        p_err[i] = p_ned_m[i] - p_d_ned_m[i]
        v_err = v_ned_m_s[i] - pd_dot_ned_m_s[i]
        u[i] = -gains.kp[i] * p_err[i] - integ_m_s2[i] - gains.kd[i] * v_err
        integ_new[i] = _clamp(integ_m_s2[i] + dt_s * gains.ki[i] * p_err[i], gains.i_max[i])
    return u, p_err, integ_new


@jit
def pid_attitude_step(gains: PidGains, integ_rad_s2, euler_rad, omega_frd_rad_s, euler_d_rad,
                      euler_d_dot_rad_s, inertia_kg_m2, dt_s: float):
    """Returns (torque_nm, z1_rad, omega_ref_rad_s, new integrator)."""
    z1 = attitude_error(euler_rad, euler_d_rad)
    omega_ref = euler_rate_matrix_inv(euler_rad) @ euler_d_dot_rad_s
    torque = np.empty(3)
    integ_new = np.empty(3)
    for i in range(3):
        acc = -gains.kp[i] * z1[i] - integ_rad_s2[i] - gains.kd[i] * (omega_frd_rad_s[i] - omega_ref[i])
        torque[i] = inertia_kg_m2[i] * acc
        integ_new[i] = _clamp(integ_rad_s2[i] + dt_s * gains.ki[i] * z1[i], gains.i_max[i])
    return torque, z1, omega_ref, integ_new
