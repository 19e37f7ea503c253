"""Reference attitude and thrust from the virtual acceleration: the seed paper's Eqs. (26)–(32) in NED.

Seed: "Adaptive Tracking Control of a Quadrotor Unmanned Vehicle", Section 3.2. In NED (z down) with thrust
along −z_body, the virtual control is

    u = g e3 − (T/m) R_d e3                                                                      # Eq. (26)
    ⇔ T R_d e3 = m (g e3 − u) =: m f                                                            # Eq. (27)
    T = m ‖g e3 − u‖                                                                          # Eq. (28), (32)

With R e3 = [cφ sθ cψ + sφ sψ, cφ sθ sψ − sφ cψ, cθ cφ] (Eq. 3 with the erratum) and n = f/‖f‖, rotating n by
−ψ_d about e3 gives [cφ sθ, −sφ, cθ cφ], hence

    φ_d = asin(n_x sψ − n_y cψ) = asin((−u1 sψ + u2 cψ) / ‖f‖)                                # Eq. (30), NED
    θ_d = atan2(n_x cψ + n_y sψ, n_z) = atan2(−(u1 cψ + u2 sψ), g − u3)                        # Eq. (31), NED

Deviation (erratum): the printed Eqs. (29)–(31) are for the paper's z-up Eq. (2); in NED the first two rows
change sign, and atan2 replaces arctan so that θ_d keeps its quadrant. With these, T R_d e3 = m (g e3 − u)
holds exactly (tested over random u, ψ_d) whenever no limit below is active.

Limits added by quadsil (the paper has none), applied to f = g e3 − u before Eqs. (30)–(32):
- minimum thrust: f_z ≥ T_min / m (THR_MIN), so the vehicle never asks for negative or inverted thrust;
- tilt limit: the angle between f and e3 is at most tilt_max (ATT_TILT_MAX) — the vertical component is kept
  and the horizontal part is scaled down (altitude has priority over horizontal acceleration).
The returned u_applied = g e3 − f_limited is the virtual acceleration actually requested (telemetry,
anti-windup).
"""

import math

import numpy as np

from autopilot._jit import jit


@jit
def attitude_reference(u_m_s2, psi_d_rad: float, mass_kg: float, g_m_s2: float, tilt_max_rad: float,
                       thrust_min_n: float):
    """Eqs. (27)–(32) in NED with tilt and minimum-thrust limits.

    Returns (thrust_n, euler_d_rad (3,), u_applied_m_s2 (3,), limited: bool).
    """
    fx = -u_m_s2[0]  # f = g e3 − u                                              # Eq. (27)
    fy = -u_m_s2[1]
    fz = g_m_s2 - u_m_s2[2]
    limited = False
    fz_min = thrust_min_n / mass_kg
    if fz < fz_min:
        fz = fz_min
        limited = True
    h = math.sqrt(fx * fx + fy * fy)
    h_max = fz * math.tan(tilt_max_rad) if tilt_max_rad < 0.5 * math.pi else math.inf
    if h > h_max:
        scale = h_max / h
        fx *= scale
        fy *= scale
        limited = True
    norm = math.sqrt(fx * fx + fy * fy + fz * fz)
    thrust_n = mass_kg * norm  # Eq. (32)
    c = math.cos(psi_d_rad)
    sn = math.sin(psi_d_rad)
    arg = (fx * sn - fy * c) / norm
    arg = min(max(arg, -1.0), 1.0)
    euler_d = np.empty(3)
    euler_d[0] = math.asin(arg)  # Eq. (30), NED signs
    euler_d[1] = math.atan2(fx * c + fy * sn, fz)  # Eq. (31), NED signs, atan2
    euler_d[2] = psi_d_rad
    u_applied = np.empty(3)
    u_applied[0] = -fx
    u_applied[1] = -fy
    u_applied[2] = g_m_s2 - fz
    return thrust_n, euler_d, u_applied, limited


@jit
def body_z_in_ned(euler_rad):
    """R e3 for ZYX Euler angles (Eq. 3 with the erratum), R = body FRD → NED."""
    phi, theta, psi = euler_rad[0], euler_rad[1], euler_rad[2]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    out = np.empty(3)
    out[0] = cf * st * cp + sf * sp
    out[1] = cf * st * sp - sf * cp
    out[2] = ct * cf
    return out
