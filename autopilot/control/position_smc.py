"""Adaptive sliding-mode position control: the seed paper's Eqs. (16)–(24), in NED.

Seed: "Adaptive Tracking Control of a Quadrotor Unmanned Vehicle", Section 3.1. The position subsystem is Ṗ =
v, v̇ = u + η (Eq. 16) with the virtual control u = g e3 − (T/m) R_d e3 (NED, see attitude_ref) and the lumped
uncertainty η. Per axis (all gains diagonal):

    P̃ = P − P_d,   s = dP̃/dt + λ P̃                                                              # Eq. (18)
    u = −K sat(s/φ) − η̂ + P̈_d − λ dP̃/dt                                                        # Eq. (21)
    dη̂/dt = T_η s                                                                               # Eq. (24)

Symbol map: λ → `lam_1_s` (SMC_LAM_XY, SMC_LAM_Z), K → `k_m_s2` (SMC_K_XY, SMC_K_Z), φ → `phi_m_s` (SMC_PHI),
T_η → `t_eta_1_s` (ADP_T_ETA), bound on |η̂| → `eta_max_m_s2` (ADP_ETA_MAX). Ṗ_d, P̈_d come from the cascaded
tracking differentiators (td.py, Eq. 25).

Deviations from the paper:
- sign(s) is replaced by the boundary-layer saturation sat(s/φ) (φ > 0); φ = 0 gives exactly the paper's
  sign(s).
- η̂ is integrated with the control period (explicit Euler) and optionally clamped to |η̂| ≤ η_max per axis
  (anti-windup; the default bound is large, so the paper's law is unchanged in normal flight).
- The non-adaptive variant (the paper's comparison) is the same law with the adaptation off: η̂ ≡ 0.
"""

from typing import NamedTuple

import numpy as np

from autopilot._jit import jit


class SmcGains(NamedTuple):
    k_m_s2: np.ndarray  # (3,) K, switching gain
    lam_1_s: np.ndarray  # (3,) λ, sliding-surface slope
    phi_m_s: float  # φ, boundary-layer width of sat(s/φ); 0 = sign(s)
    t_eta_1_s: np.ndarray  # (3,) T_η, adaptation gain
    eta_max_m_s2: float  # clamp on |η̂|


@jit
def sat(x: float, width: float) -> float:
    """sat(x/width) ∈ [−1, 1]; width = 0 gives sign(x) (sign(0) = 0)."""
    if width > 0.0:
        y = x / width
        if y > 1.0:
            return 1.0
        if y < -1.0:
            return -1.0
        return y
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


@jit
def smc_step(gains: SmcGains, eta_hat_m_s2, p_ned_m, v_ned_m_s, p_d_ned_m, pd_dot_ned_m_s, pd_ddot_ned_m_s2,
             adaptive: bool, dt_s: float):
    """One control step of Eqs. (18), (21), (24).

    Returns (u_m_s2, s_m_s, eta_hat_new_m_s2): the virtual acceleration u (NED), the sliding variable s and
    the updated estimate η̂ (which the next step uses). With adaptive False, η̂ is held at 0.
    """
    u = np.empty(3)
    s = np.empty(3)
    eta_new = np.zeros(3)
    for i in range(3):
        p_err = p_ned_m[i] - p_d_ned_m[i]  # P̃
        v_err = v_ned_m_s[i] - pd_dot_ned_m_s[i]  # dP̃/dt
        lam = gains.lam_1_s[i]
        s[i] = v_err + lam * p_err  # Eq. (18)
        eta = eta_hat_m_s2[i] if adaptive else 0.0
        sw = gains.k_m_s2[i] * sat(s[i], gains.phi_m_s)
        u[i] = -sw - eta + pd_ddot_ned_m_s2[i] - lam * v_err  # Eq. (21)
        if adaptive:
            e = eta + dt_s * gains.t_eta_1_s[i] * s[i]  # Eq. (24)
            eta_new[i] = min(max(e, -gains.eta_max_m_s2), gains.eta_max_m_s2)
    return u, s, eta_new
