"""Motor voltage command with lag compensation for the seed paper's DC-motor model, Eq. (12).

Seed: "Adaptive Tracking Control of a Quadrotor Unmanned Vehicle", Eq. (12):

    ω̇ = −a ω − c ω² + k v,   a = K_E K_M / (R_DC I_r),   c = d / I_r,   k = K_M / (R_DC I_r)       # Eq. (12)

Near hover its time constant is about 0.2 s with Table 2; the paper's controller design ignores it (it treats
ω_i as the control input of Eq. 15). quadsil's motor command (not in the paper):

- observer ω̂: the nominal Eq. (12) driven by the commanded (clipped) voltage, integrated exactly over each
  control period (for constant v, Eq. 12 is a Riccati equation with a closed-form solution,
  `motor_speed_after`);
- lag compensation on (MOT_LAG_COMP = 1): inverse dynamics
      v = (R_DC I_r / K_M) (ω̇_want + a ω̂ + c ω̂²),   ω̇_want = (ω_want − ω̂) / τ_m      (τ_m = MOT_TAU)
  so that the nominal rotor follows ω_want with time constant τ_m instead of ~0.2 s (τ_m large → paper-like);
- lag compensation off (MOT_LAG_COMP = 0, the paper's behaviour): v = the steady-state voltage of Eq. (12) for
  ω_want (the naive command).
Either way v is clipped to [0, v_max] and sent as motor_cmd = v / v_max ∈ [0, 1]. At steady state (ω̂ =
ω_want) both commands are the same voltage, so the compensation changes the transient only. The observer is
open loop (rotor speeds are not measured): it runs on the nominal model, so a motor mismatch shows up as in
the naive command.
"""

import math

import numpy as np

from autopilot._jit import jit


@jit
def motor_speed_after(omega0_rad_s: float, voltage_v: float, dt_s: float, k_e: float, k_m: float, r_dc: float,
                      i_r: float, d: float) -> float:
    """Exact solution of Eq. (12) after dt_s from ω0 with constant voltage v ≥ 0.

    With r1 ≥ 0 > r2 the roots of c ω² + a ω − k v, y = ω − r1, Δ = r1 − r2: ẏ = −c y (y + Δ), so
    y(t) = Δ y0 E / (Δ + y0 (1 − E)), E = exp(−c Δ t).
    """
    a = k_e * k_m / (r_dc * i_r)
    c = d / i_r
    kv = k_m * voltage_v / (r_dc * i_r)
    disc = math.sqrt(a * a + 4.0 * c * kv)  # = c Δ
    r1 = (disc - a) / (2.0 * c)
    delta = disc / c
    y0 = omega0_rad_s - r1
    e = math.exp(-disc * dt_s)
    return r1 + delta * y0 * e / (delta + y0 * (1.0 - e))


@jit
def steady_voltage(omega_rad_s: float, k_e: float, k_m: float, r_dc: float, d: float) -> float:
    """Voltage at which Eq. (12) rests at ω: v = K_E ω + (R_DC d / K_M) ω²."""
    return k_e * omega_rad_s + r_dc * d * omega_rad_s * omega_rad_s / k_m


@jit
def motor_command(omega_hat_rad_s, omega_want_rad_s, lag_comp: bool, tau_m_s: float, dt_s: float, k_e: float,
                  k_m: float, r_dc: float, i_r: float, d: float, v_max: float):
    """Voltages for the 4 motors and the observer's prediction at the next control step.

    Returns (voltage_v (4,), motor_cmd (4,) in 0..1, omega_hat_next_rad_s (4,)).
    """
    a = k_e * k_m / (r_dc * i_r)
    c = d / i_r
    gain = r_dc * i_r / k_m
    volts = np.empty(4)
    cmd = np.empty(4)
    nxt = np.empty(4)
    for i in range(4):
        w_hat = omega_hat_rad_s[i]
        if lag_comp:
            w_dot = (omega_want_rad_s[i] - w_hat) / tau_m_s
            v = gain * (w_dot + a * w_hat + c * w_hat * w_hat)  # inverse of Eq. (12)
        else:
            v = steady_voltage(omega_want_rad_s[i], k_e, k_m, r_dc, d)
        v = min(max(v, 0.0), v_max)
        volts[i] = v
        cmd[i] = v / v_max
        nxt[i] = motor_speed_after(w_hat, v, dt_s, k_e, k_m, r_dc, i_r, d)  # observer, Eq. (12)
    return volts, cmd, nxt
