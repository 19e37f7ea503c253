"""Geometric tracking control on SE(3) (Lee, Leok, McClamroch 2010): the position and attitude laws of kind 'se3'.

T. Lee, M. Leok, N. H. McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)", 49th IEEE CDC,
2010, pp. 5420–5425 (equation numbers of arXiv:1003.2005). Lee et al. already use an inertial frame with e3
pointing down and thrust along −b3, i.e. NED/FRD as quadsil. With the gains normalised by the nominal mass and
inertia (Kx = kx/m, Kv = kv/m, K_R = J⁻¹k_R, K_Ω = J⁻¹k_Ω, per axis, as RotorPy's SE3Control does):

    e_x = x − x_d                                                                                   # Eq. (6)
    e_v = v − v_d                                                                                   # Eq. (7)
    b3c = −(−kx e_x − kv e_v − m g e3 + m ẍ_d) / ‖·‖ = f/‖f‖,
          f = g e3 − u,  u = −Kx e_x − Kv e_v + ẍ_d                                                 # Eq. (12)
    f_T = −(−kx e_x − kv e_v − m g e3 + m ẍ_d) · R e3 = m f · R e3                                 # Eq. (15)
    e_R = ½ (R_cᵀ R − Rᵀ R_c)^∨                                                                    # Eq. (10)
    e_Ω = Ω − Rᵀ R_c Ω_c                                                                           # Eq. (11)
    M = J (−K_R e_R − K_Ω e_Ω) + Ω × JΩ − J (Ω^ Rᵀ R_c Ω_c − Rᵀ R_c Ω̇_c)                          # Eq. (16)

Shared with the other kinds, so that the comparison is about the laws (controller.py): x_d's derivatives v_d =
Ṗ_d and ẍ_d = P̈_d from the tracking differentiators, the tilt and minimum-thrust limits on f (attitude_ref), the
allocation with saturation and the motor-lag compensation.

Deviations from Lee et al. (each a choice every implementation makes somewhere):
- R_c: the ZYX attitude Θ_d of the seed paper's Eqs. (30)–(31) (attitude_ref), whose third column is b3c of
  Eq. (12) exactly; Lee et al. take b1c as b1d = (cos ψ_d, sin ψ_d, 0) projected onto the plane normal to b3c.
  The two differ by a rotation about b3c that is second order in the tilt (zero in level flight); with one R_c
  all four kinds track the same Θ_d (and the attitude error metric compares the same thing).
- Ω_c, Ω̇_c: Lee et al. differentiate R_c analytically (it needs x_d's third and fourth derivatives); here Ω_c =
  W(Θ_d)⁻¹ Θ̇_d with Θ̇_d from the TD on Θ_d, passed through the same command filter as the backstepping (TD_R_RATE)
  for Ω̇_c. (RotorPy's SE3Control uses Ω_c = (0, 0, ψ̇_d) and Ω̇_c = 0.)
- The thrust of Eq. (15) is clipped at 0 (rotors cannot pull).
- No integral term (Lee et al. 2010 have none): a constant bias such as a payload leaves a steady offset.
"""

from typing import NamedTuple

import numpy as np

from autopilot._jit import jit


class Se3Gains(NamedTuple):
    kx_1_s2: np.ndarray  # (3,) Kx = kx/m, m/s² per m of position error
    kv_1_s: np.ndarray  # (3,) Kv = kv/m, m/s² per m/s of velocity error
    kr_1_s2: np.ndarray  # (3,) K_R = k_R/J, rad/s² per unit of e_R (roll, pitch, yaw)
    kw_1_s: np.ndarray  # (3,) K_Ω = k_Ω/J, rad/s² per rad/s of e_Ω


@jit
def rotation_from_euler(euler_rad) -> np.ndarray:
    """R = Rz(ψ) Ry(θ) Rx(φ), body FRD → NED (the seed paper's Eq. 3 with its erratum)."""
    sf, cf = np.sin(euler_rad[0]), np.cos(euler_rad[0])
    st, ct = np.sin(euler_rad[1]), np.cos(euler_rad[1])
    sp, cp = np.sin(euler_rad[2]), np.cos(euler_rad[2])
    r = np.empty((3, 3))
    r[0, 0] = ct * cp
    r[0, 1] = st * cp * sf - sp * cf
    r[0, 2] = st * cp * cf + sp * sf
    r[1, 0] = ct * sp
    r[1, 1] = st * sp * sf + cp * cf
    r[1, 2] = st * sp * cf - cp * sf
    r[2, 0] = -st
    r[2, 1] = ct * sf
    r[2, 2] = ct * cf
    return r


@jit
def hat(w) -> np.ndarray:
    """The skew matrix w^ with w^ a = w × a."""
    m = np.zeros((3, 3))
    m[0, 1] = -w[2]
    m[0, 2] = w[1]
    m[1, 0] = w[2]
    m[1, 2] = -w[0]
    m[2, 0] = -w[1]
    m[2, 1] = w[0]
    return m


@jit
def vee(m) -> np.ndarray:
    """The inverse of hat on skew matrices: (w^)^∨ = w."""
    out = np.empty(3)
    out[0] = m[2, 1]
    out[1] = m[0, 2]
    out[2] = m[1, 0]
    return out


@jit
def attitude_errors(rot, omega_frd_rad_s, rot_c, omega_c_rad_s):
    """(e_R, e_Ω) of Eqs. (10)–(11) for attitude R with rates Ω and the command R_c with rates Ω_c."""
    e = rot_c.T @ rot
    e_r = 0.5 * vee(e - e.T)  # Eq. (10): RcᵀR − RᵀRc = E − Eᵀ
    e_w = omega_frd_rad_s - e.T @ omega_c_rad_s  # Eq. (11): Rᵀ Rc Ω_c = Eᵀ Ω_c
    return e_r, e_w


@jit
def se3_position_step(gains: Se3Gains, p_ned_m, v_ned_m_s, p_d_ned_m, pd_dot_ned_m_s, pd_ddot_ned_m_s2):
    """The virtual acceleration u = −Kx e_x − Kv e_v + ẍ_d whose f = g e3 − u gives b3c (Eqs. 6, 7, 12).

    Returns (u_m_s2, e_x)."""
    u = np.empty(3)
    e_x = np.empty(3)
    for i in range(3):
        e_x[i] = p_ned_m[i] - p_d_ned_m[i]  # Eq. (6)
        e_v = v_ned_m_s[i] - pd_dot_ned_m_s[i]  # Eq. (7)
        u[i] = -gains.kx_1_s2[i] * e_x[i] - gains.kv_1_s[i] * e_v + pd_ddot_ned_m_s2[i]
    return u, e_x


@jit
def se3_thrust(mass_kg: float, f_m_s2, rot) -> float:
    """Eq. (15): the desired force m f projected on the current thrust axis R e3, clipped at 0."""
    t = mass_kg * (f_m_s2[0] * rot[0, 2] + f_m_s2[1] * rot[1, 2] + f_m_s2[2] * rot[2, 2])
    return max(t, 0.0)


@jit
def se3_moment(gains: Se3Gains, rot, omega_frd_rad_s, rot_c, omega_c_rad_s, omega_c_dot_rad_s2, inertia_kg_m2):
    """Eq. (16) with the gains normalised by the nominal inertia. Returns (M in N·m, e_R, e_Ω)."""
    e_r, e_w = attitude_errors(rot, omega_frd_rad_s, rot_c, omega_c_rad_s)
    e = rot_c.T @ rot
    w_c_body = e.T @ omega_c_rad_s  # Rᵀ Rc Ω_c
    wdot_c_body = e.T @ omega_c_dot_rad_s2  # Rᵀ Rc Ω̇_c
    ff = np.cross(omega_frd_rad_s, w_c_body) - wdot_c_body  # Ω^ Rᵀ Rc Ω_c − Rᵀ Rc Ω̇_c
    j_omega = inertia_kg_m2 * omega_frd_rad_s
    gyro = np.cross(omega_frd_rad_s, j_omega)  # Ω × JΩ
    moment = np.empty(3)
    for i in range(3):
        moment[i] = inertia_kg_m2[i] * (-gains.kr_1_s2[i] * e_r[i] - gains.kw_1_s[i] * e_w[i] - ff[i]) + gyro[i]
    return moment, e_r, e_w
