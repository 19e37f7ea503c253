"""External disturbances of the seed paper's Section 5: d_t (force, NED), d_r (torque, FRD), Eqs. (10)–(11).

"Normally distributed noise signal with zero mean and variance of 0.01": σ = 0.1 N and 0.1 N·m per axis.
A sample is drawn at every multiple of the hold period (default 10 ms) of simulated time and held until the
next one, so the disturbance sequence, and the flight, do not depend on the physics step (which must divide
the hold period).

Random stream: per hold period one ``rng.standard_normal(6)`` = 3 force then 3 torque components, scaled by σ.
An optional constant wind force (NED, N) is added to the force.
"""

import math

import numpy as np

USEC_PER_S = 1_000_000


def usec_from_s(t_s: float, what: str) -> int:
    """``t_s`` as an integer number of microseconds; ValueError if it is not one (to 1 ns) or not finite."""
    if isinstance(t_s, bool) or not isinstance(t_s, int | float) or not math.isfinite(t_s):
        raise ValueError(f"{what} must be a finite number of seconds, got {t_s!r}")
    us = round(t_s * USEC_PER_S)
    if abs(t_s * USEC_PER_S - us) > 1e-3:
        raise ValueError(f"{what} = {t_s!r} s is not a whole number of microseconds")
    return us


class HeldGaussianDisturbance:
    """Piecewise-constant Gaussian force/torque disturbance plus constant wind, drawn from a seeded Generator.

    ``force_ned_n`` (wind included) and ``torque_frd_nm`` are the values held over
    ``[next_draw_usec − hold_usec, next_draw_usec)``; call :meth:`update` with the current simulated time.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        force_sigma_n: float = 0.1,
        torque_sigma_nm: float = 0.1,
        hold_s: float = 0.01,
        wind_force_ned_n=(0.0, 0.0, 0.0),
    ):
        if not isinstance(rng, np.random.Generator):
            raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        for name, v in (("force_sigma_n", force_sigma_n), ("torque_sigma_nm", torque_sigma_nm)):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{name} must be a finite number >= 0, got {v!r}")
        self.hold_usec = usec_from_s(hold_s, "disturbance hold period")
        if self.hold_usec <= 0:
            raise ValueError(f"disturbance hold period must be > 0, got {hold_s!r} s")
        wind = np.asarray(wind_force_ned_n, dtype=np.float64)
        if wind.shape != (3,) or not np.all(np.isfinite(wind)):
            raise ValueError(f"wind_force_ned_n must be 3 finite numbers (N, NED), got {wind_force_ned_n!r}")
        self.rng = rng
        self.force_sigma_n = float(force_sigma_n)
        self.torque_sigma_nm = float(torque_sigma_nm)
        self.wind_force_ned_n = wind
        self.force_ned_n = wind.copy()
        self.torque_frd_nm = np.zeros(3)
        self.next_draw_usec = 0  # the first sample covers [0, hold)

    def check_physics_step(self, dt_usec: int) -> None:
        """ValueError unless the physics step divides the hold period (the sequence must not depend on it)."""
        if dt_usec <= 0 or self.hold_usec % dt_usec:
            raise ValueError(
                f"disturbance hold period {self.hold_usec} us must be a multiple of the physics step "
                f"{dt_usec} us"
            )

    def update(self, time_usec: int) -> None:
        """Draw the samples of all hold boundaries up to and including ``time_usec``."""
        while time_usec >= self.next_draw_usec:
            z = self.rng.standard_normal(6)
            self.force_ned_n = self.force_sigma_n * z[0:3] + self.wind_force_ned_n  # d_t (+ wind), Eq. (10)
            self.torque_frd_nm = self.torque_sigma_nm * z[3:6]  # d_r, Eq. (11)
            self.next_draw_usec += self.hold_usec
