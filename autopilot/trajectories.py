"""The paper's reference trajectories P_d(t), ψ_d(t) in NED (Section 5).

Case study 2 is Eq. (56): a 20 m square in the vertical x–z plane flown at 0.5 m/s. Case study 1's Eq. (55) is
missing from the seed; quadsil defines it as the horizontal twin of Eq. (56): the same square in the x–y plane at
constant altitude. The paper's z is altitude-up; it is converted to NED here, where it enters.
"""

import numpy as np

from autopilot._jit import jit

CASE_DURATION_S = 160.0
LEG_S = 40.0


@jit
def interval(t: float, a: float, b: float) -> float:
    """F(x, a, b) = (sign(x − a) − sign(x − b)) / 2, the paper's interval function (after Eq. 55)."""
    x, y = t - a, t - b  # sign() by comparisons: np.sign on a Python float costs ~1 µs (same values)
    return (((x > 0) - (x < 0)) - ((y > 0) - (y < 0))) / 2.0


@jit
def _square(t_s: float, side_m: float, speed_m_s: float) -> tuple[float, float]:
    """Eq. (56)'s two in-plane coordinates (a, b) of the square, generalised to any side and speed.

    With side 20 m and 0.5 m/s this is exactly Eq. (56): a = x_d, b = z_d (altitude-up).
    """
    leg = side_m / speed_m_s
    v = speed_m_s
    a = v * t_s * interval(t_s, 0, leg) + side_m * interval(t_s, leg, 2 * leg) + (
        3 * side_m - v * t_s
    ) * interval(t_s, 2 * leg, 3 * leg)
    b = (v * t_s - side_m) * interval(t_s, leg, 2 * leg) + side_m * interval(t_s, 2 * leg, 3 * leg) + (
        4 * side_m - v * t_s
    ) * interval(t_s, 3 * leg, 4 * leg)
    return a, b


def square_profile(t_s: float, side_m: float = 20.0, speed_m_s: float = 0.5) -> tuple[float, float]:
    """Eq. (56)'s two in-plane coordinates (a, b) of the square, generalised to any side and speed (one jitted
    call: the bench trajectory runs it every control step)."""
    a, b = _square(float(t_s), float(side_m), float(speed_m_s))
    return float(a), float(b)


def case2_ned(t_s: float) -> tuple[np.ndarray, float]:
    """Eq. (56): vertical square, x forward 20 m then up 20 m then back then down; ψ_d = 0."""
    x, z_up = square_profile(t_s)
    return np.array([x, 0.0, -z_up]), 0.0


def case1_ned(t_s: float) -> tuple[np.ndarray, float]:
    """Case study 1 as quadsil defines it: Eq. (56)'s square laid in the horizontal x–y plane; ψ_d = 0."""
    x, y = square_profile(t_s)
    return np.array([x, y, 0.0]), 0.0


YAW_TURN_S = CASE_DURATION_S  # case1_yaw: one full turn of ψ_d over the mission


def case1_yaw_ned(t_s: float) -> tuple[np.ndarray, float]:
    """Case study 1 with a changing desired yaw, as quadsil defines it (the seed gives no ψ_d for Eq. 55, only
    that one is given): the square of :func:`case1_ned` while ψ_d turns at a constant π/80 rad/s (2.25 °/s), one
    full turn in the 160 s, wrapped to (−π, π]. Heading and path direction then differ by every angle in turn,
    and ψ_d crosses ±π at t = 80 s (the controller unwraps it, Eqs. 30–31 take any ψ_d)."""
    p, _ = case1_ned(t_s)
    psi = 2.0 * np.pi * t_s / YAW_TURN_S
    return p, float(np.pi - (np.pi - psi) % (2.0 * np.pi))


def hover_ned(t_s: float) -> tuple[np.ndarray, float]:  # noqa: ARG001
    return np.zeros(3), 0.0


TRAJECTORIES = {"case1": case1_ned, "case2": case2_ned, "case1_yaw": case1_yaw_ned, "hover": hover_ned}
CASES = ("case1", "case2")  # the paper's two case studies (Section 5), in its order; flown as missions too
OFFLINE_CASES = (*CASES, "case1_yaw")  # what `quadsil paper` flies (case1_yaw offline only: no mission yaw)
