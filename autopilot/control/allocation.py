"""Control allocation: the inverse of the seed paper's Eq. (15), with motor saturation.

Seed: "Adaptive Tracking Control of a Quadrotor Unmanned Vehicle", Eqs. (13)–(15), with the erratum on Eq.
(14) (the yaw torque uses the rotor drag factor d, not b l) and the motor numbering of docs/contracts.md:

    T  = b (ω1² + ω2² + ω3² + ω4²)
    τ1 = b l (ω4² − ω2²)        roll:  left motor 4 up, right motor 2 down
    τ2 = b l (ω3² − ω1²)        pitch: front motor 3 up, rear motor 1 down
    τ3 = d (ω2² + ω4² − ω1² − ω3²)                                                              # Eq. (15)

Inverse (w_i = ω_i²):  w1 = T/4b − τ2/2bl − τ3/4d,  w2 = T/4b − τ1/2bl + τ3/4d,
                       w3 = T/4b + τ2/2bl − τ3/4d,  w4 = T/4b + τ1/2bl + τ3/4d.

Saturation (quadsil, not in the paper): every w_i must lie in [0, ω_max²], ω_max = the steady rotor speed of
Eq. (12) at v_max. A feasible request is met exactly. Otherwise the priorities are, from kept-first to
given-up-first:
1. roll and pitch torque (τ1, τ2) — scaled down (keeping their ratio) only if their differential alone exceeds
     the motor range;
  2. thrust T — never raised above the request (PX4 without airmode: a manoeuvre must not make the vehicle
     climb): near full thrust the collective T/4b is lowered into the range roll/pitch leave; near zero
     thrust roll/pitch are shrunk to the room the requested collective leaves. Only if no amount of yaw
     makes (T, τ1, τ2) fit;
  3. yaw torque τ3 — given up first: scaled by the largest fraction k ∈ [0, 1] that fits (the yaw pattern
     (−1, +1, −1, +1) changes neither T nor τ1, τ2).
"""

import numpy as np

from autopilot._jit import jit

# Yaw-reaction sign of each motor (contracts.md): motors 1, 3 spin clockwise (−d ω²),
# motors 2, 4 counter-clockwise (+d ω²).
YAW_SIGN = np.array([-1.0, 1.0, -1.0, 1.0])


@jit
def mixer(w2_rad2_s2, b: float, l: float, d: float):
    """Eq. (15): rotor speeds squared (4,) → (T_n, torque_nm (3,))."""
    w1, w2, w3, w4 = w2_rad2_s2[0], w2_rad2_s2[1], w2_rad2_s2[2], w2_rad2_s2[3]
    torque = np.empty(3)
    torque[0] = b * l * (w4 - w2)
    torque[1] = b * l * (w3 - w1)
    torque[2] = d * (w2 + w4 - w1 - w3)
    return b * (w1 + w2 + w3 + w4), torque


@jit
def _yaw_fraction_range(base, y: float, w2_max: float):
    """Interval [lo, hi] ⊂ [0, 1] of yaw fractions k with 0 ≤ base_i + YAW_SIGN_i k y ≤ w2_max for all motors.

    lo > hi: no such k.
    """
    lo = 0.0
    hi = 1.0
    for i in range(4):
        a = YAW_SIGN[i] * y
        if a > 0.0:
            lo = max(lo, -base[i] / a)
            hi = min(hi, (w2_max - base[i]) / a)
        elif a < 0.0:
            lo = max(lo, (w2_max - base[i]) / a)
            hi = min(hi, -base[i] / a)
        elif base[i] < 0.0 or base[i] > w2_max:
            return 1.0, 0.0
    return lo, hi


@jit
def allocate(thrust_n: float, torque_nm, b: float, l: float, d: float, w2_max: float):
    """Inverse of Eq. (15) with the saturation priorities of the module docstring.

    Returns (w2 (4,) rotor speeds squared in [0, w2_max], saturated: bool). Whenever the request is feasible
    the result is exact: mixer(allocate(T, τ)) = (T, τ).
    """
    c = thrust_n / (4.0 * b)  # collective
    d13 = torque_nm[1] / (2.0 * b * l)  # pitch differential: w3 − c = +d13, w1 − c = −d13
    d24 = torque_nm[0] / (2.0 * b * l)  # roll differential:  w4 − c = +d24, w2 − c = −d24
    y = torque_nm[2] / (4.0 * d)  # yaw: w2, w4 += y; w1, w3 −= y
    base = np.empty(4)
    base[0] = c - d13
    base[1] = c - d24
    base[2] = c + d13
    base[3] = c + d24
    lo, hi = _yaw_fraction_range(base, y, w2_max)
    saturated = lo > hi
    if saturated:  # thrust and roll/pitch do not fit with any yaw: adjust them first, then fit yaw
        half = 0.5 * w2_max
        dm = max(abs(d13), abs(d24))
        if dm > half:  # 1. roll/pitch alone exceed the range: scale them (keeps their ratio)
            scale = half / dm
            d13 *= scale
            d24 *= scale
            dm = half
        if c < dm:  # 2a. near zero thrust: shrink roll/pitch to the room the requested collective leaves
            scale = max(c, 0.0) / dm if dm > 0.0 else 0.0
            d13 *= scale
            d24 *= scale
            c = max(c, 0.0)
        else:  # 2b. near full thrust: lower the collective (thrust) to the room roll/pitch leave
            c = min(c, w2_max - dm)
        base[0] = c - d13
        base[1] = c - d24
        base[2] = c + d13
        base[3] = c + d24
        lo, hi = _yaw_fraction_range(base, y, w2_max)
    k = max(hi, 0.0)  # 3. keep as much yaw as fits
    if k < 1.0 - 1e-9:
        saturated = True
    w2 = np.empty(4)
    for i in range(4):
        w2[i] = min(max(base[i] + YAW_SIGN[i] * k * y, 0.0), w2_max)
    return w2, saturated
