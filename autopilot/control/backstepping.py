"""Adaptive command-filtered backstepping attitude control: the seed paper's Eqs. (33)–(52).

Seed: "Adaptive Tracking Control of a Quadrotor Unmanned Vehicle", Section 3.3. Attitude subsystem (Eq. 17,
with the erratum on Eq. 11's Coriolis sign):

    Θ̇ = W(Θ) Ω,   Ω̇ = −I⁻¹(Ω × IΩ) + ū + ζ,   ū = I⁻¹ τ,   ζ = I⁻¹(A_r + d_r − G)

    z1 = Θ − Θ_d            (yaw component wrapped to [−π, π])                                  # Eq. (33)
    Ω_d = W⁻¹ (Θ̇_d − K1 z1)                                                                     # Eq. (37)
    (Ω_c, Ω̇_c) = TD(Ω_d)    command filter, td.py (Eq. 25)
    z2 = Ω − Ω_c                                                                                  # Eq. (38)
    e = z1 − α                                                                                    # Eq. (39)
    α̇ = −K1 α + W (Ω_c − Ω_d)                                                                   # Eq. (40)
    ū = −Wᵀ e + I⁻¹(Ω × IΩ) − ζ̂ + Ω̇_c − K2 z2,   τ = I ū                                   # Eqs. (48), (49)
    dζ̂/dt = T_ζ z2                                                                              # Eq. (52)

With these, V_a = ½eᵀe + ½z2ᵀz2 + ½ζ̃ᵀT_ζ⁻¹ζ̃ has V̇_a = −eᵀK1e − z2ᵀK2z2 (Eq. 50).

Symbol map: K1 → `k1_1_s` (BS_K1_RP, BS_K1_Y), K2 → `k2_1_s` (BS_K2_RP, BS_K2_Y; the text's "K0" after Eq. 48
is K2), T_ζ → `t_zeta_1_s` (BS_T_ZETA), bound on |ζ̂| → `zeta_max_rad_s2` (BS_ZETA_MAX), command-filter r →
`r_rate_rad_s3` (TD_R_RATE). W is Eq. (9).

Deviations from the paper:
- Eq. (49)'s Coriolis term +Ω × IΩ cancels the plant's −Ω × IΩ (erratum on Eq. 11); the paper's Γ(Ω) sign is
  inconsistent between Eqs. (17), (44) and (47).
- α and ζ̂ are integrated with the control period (explicit Euler); ζ̂ is optionally clamped to |ζ̂| ≤ ζ_max.
- The yaw error is wrapped to [−π, π] so that the vehicle turns the short way.
- W is evaluated with |cos θ| floored at 1e-3 (it is singular at θ = ±π/2, where Eq. 37 is undefined anyway).
- Non-adaptive variant (the paper's comparison): ζ̂ ≡ 0.
"""

import math
from typing import NamedTuple

import numpy as np

from autopilot._jit import jit
from autopilot.control.td import td_update

COS_THETA_MIN = 1e-3


class BsGains(NamedTuple):
    k1_1_s: np.ndarray  # (3,) K1
    k2_1_s: np.ndarray  # (3,) K2
    t_zeta_1_s: np.ndarray  # (3,) T_ζ
    zeta_max_rad_s2: float  # clamp on |ζ̂|
    r_rate_rad_s3: np.ndarray  # (3,) r of the command filter Ω_d → Ω_c


class BsState(NamedTuple):
    alpha_rad: np.ndarray  # (3,) α, Eq. (40)
    zeta_hat_rad_s2: np.ndarray  # (3,) ζ̂, Eq. (52)
    omega_c_rad_s: np.ndarray  # (3,) command filter x1 = Ω_c
    omega_c_dot_rad_s2: np.ndarray  # (3,) command filter x2 = Ω̇_c


class BsOutput(NamedTuple):
    torque_nm: np.ndarray  # τ, Eq. (49)
    z1_rad: np.ndarray
    omega_d_rad_s: np.ndarray
    omega_c_rad_s: np.ndarray
    omega_c_dot_rad_s2: np.ndarray
    e_rad: np.ndarray
    z2_rad_s: np.ndarray


@jit
def wrap_pi(a: float) -> float:
    """Angle wrapped to [−π, π)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


@jit
def euler_rate_matrix(euler_rad) -> np.ndarray:
    """W of Eq. (9): Θ̇ = W Ω (ZYX Euler angles, body rates)."""
    sf, cf = math.sin(euler_rad[0]), math.cos(euler_rad[0])
    ct = math.cos(euler_rad[1])
    if abs(ct) < COS_THETA_MIN:
        ct = math.copysign(COS_THETA_MIN, ct)
    st = math.sin(euler_rad[1])
    tt = st / ct
    w = np.empty((3, 3))
    w[0, 0] = 1.0
    w[0, 1] = sf * tt
    w[0, 2] = cf * tt
    w[1, 0] = 0.0
    w[1, 1] = cf
    w[1, 2] = -sf
    w[2, 0] = 0.0
    w[2, 1] = sf / ct
    w[2, 2] = cf / ct
    return w


@jit
def euler_rate_matrix_inv(euler_rad) -> np.ndarray:
    """W⁻¹: Ω = W⁻¹ Θ̇ (defined for every attitude)."""
    sf, cf = math.sin(euler_rad[0]), math.cos(euler_rad[0])
    st, ct = math.sin(euler_rad[1]), math.cos(euler_rad[1])
    wi = np.empty((3, 3))
    wi[0, 0] = 1.0
    wi[0, 1] = 0.0
    wi[0, 2] = -st
    wi[1, 0] = 0.0
    wi[1, 1] = cf
    wi[1, 2] = sf * ct
    wi[2, 0] = 0.0
    wi[2, 1] = -sf
    wi[2, 2] = cf * ct
    return wi


@jit
def attitude_error(euler_rad, euler_d_rad) -> np.ndarray:
    """z1 = Θ − Θ_d with the yaw component wrapped (Eq. 33)."""
    z1 = np.empty(3)
    z1[0] = euler_rad[0] - euler_d_rad[0]
    z1[1] = euler_rad[1] - euler_d_rad[1]
    z1[2] = wrap_pi(euler_rad[2] - euler_d_rad[2])
    return z1


@jit
def bs_step(gains: BsGains, state: BsState, euler_rad, omega_frd_rad_s, euler_d_rad, euler_d_dot_rad_s,
            inertia_kg_m2, adaptive: bool, first: bool, dt_s: float):
    """One control step of Eqs. (33)–(52). Returns (BsOutput, new BsState).

    `first` initialises the command filter on this sample (Ω_c = Ω_d, Ω̇_c = 0). With adaptive False, ζ̂ ≡ 0.
    """
    w = euler_rate_matrix(euler_rad)
    wi = euler_rate_matrix_inv(euler_rad)
    z1 = attitude_error(euler_rad, euler_d_rad)  # Eq. (33)
    k1z1 = np.empty(3)
    for i in range(3):
        k1z1[i] = euler_d_dot_rad_s[i] - gains.k1_1_s[i] * z1[i]
    omega_d = wi @ k1z1  # Eq. (37)

    omega_c = np.empty(3)
    omega_c_dot = np.empty(3)
    for i in range(3):
        x1 = omega_d[i] if first else state.omega_c_rad_s[i]
        x2 = 0.0 if first else state.omega_c_dot_rad_s2[i]
        omega_c[i], omega_c_dot[i] = td_update(x1, x2, omega_d[i], gains.r_rate_rad_s3[i], dt_s, dt_s)

    e = z1 - state.alpha_rad  # Eq. (39)
    z2 = omega_frd_rad_s - omega_c  # Eq. (38)
    zeta = state.zeta_hat_rad_s2 if adaptive else np.zeros(3)
    i_omega = inertia_kg_m2 * omega_frd_rad_s
    gyro = np.cross(omega_frd_rad_s, i_omega) / inertia_kg_m2  # I⁻¹(Ω × IΩ), cancels Eq. (11)'s −I⁻¹(Ω × IΩ)
    wt_e = w.T @ e
    u_bar = np.empty(3)
    torque = np.empty(3)
    alpha_dot = w @ (omega_c - omega_d)
    alpha_new = np.empty(3)
    zeta_new = np.zeros(3)
    for i in range(3):
        u_bar[i] = -wt_e[i] + gyro[i] - zeta[i] + omega_c_dot[i] - gains.k2_1_s[i] * z2[i]  # Eq. (48)
        torque[i] = inertia_kg_m2[i] * u_bar[i]  # Eq. (49)
        a_i = state.alpha_rad[i]
        alpha_new[i] = a_i + dt_s * (alpha_dot[i] - gains.k1_1_s[i] * a_i)  # Eq. (40)
        if adaptive:
            zn = zeta[i] + dt_s * gains.t_zeta_1_s[i] * z2[i]  # Eq. (52)
            zeta_new[i] = min(max(zn, -gains.zeta_max_rad_s2), gains.zeta_max_rad_s2)
    out = BsOutput(torque, z1, omega_d, omega_c, omega_c_dot, e, z2)
    return out, BsState(alpha_new, zeta_new, omega_c, omega_c_dot)


def bs_initial_state() -> BsState:
    z = np.zeros(3)
    return BsState(z.copy(), z.copy(), z.copy(), z.copy())
