"""External disturbances of the seed paper's Section 5: d_t (force, NED), d_r (torque, FRD), Eqs. (10)–(11).

"Normally distributed noise signal with zero mean and variance of 0.01": σ = 0.1 N and 0.1 N·m per axis.
A sample is drawn at every multiple of the hold period (default 10 ms) of simulated time and held until the
next one, so the disturbance sequence, and the flight, do not depend on the physics step (which must divide
the hold period).

Random stream: per hold period 6 standard normals = 3 force then 3 torque components, scaled by σ. They are
drawn :data:`BLOCK_HOLDS` hold periods at a time (``rng.standard_normal((BLOCK_HOLDS, 6))``, the same numbers in
the same order as one ``standard_normal(6)`` per period: numpy's Generator draws sequentially), so the Generator
must be the disturbance's own. An optional constant wind force (NED, N) is added to the force.
"""

import math

import numpy as np

USEC_PER_S = 1_000_000
BLOCK_HOLDS = 64  # hold periods drawn at once: one ~3 µs draw per period cost more than the physics it drives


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
        self.gust_ned_n: np.ndarray | None = None  # a scheduled gust (simulator.faults), added to the force
        self._forces = self._torques = np.empty((0, 3))  # the drawn block, one row per hold period
        self._row = 0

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
            i = self._row
            if i == len(self._forces):
                self._draw(1)
                i = 0
            self.force_ned_n = self._forces[i]  # rows of a block that is never written again
            if self.gust_ned_n is not None:
                self.force_ned_n = self.force_ned_n + self.gust_ned_n
            self.torque_frd_nm = self._torques[i]
            self._row = i + 1
            self.next_draw_usec += self.hold_usec

    def _draw(self, blocks: int) -> None:
        """The next ``blocks`` × BLOCK_HOLDS samples become the drawn table (one draw: the same numbers as one
        block at a time)."""
        z = self.rng.standard_normal((blocks * BLOCK_HOLDS, 6))
        # Elementwise as per sample: the same float64 values as one period at a time.
        self._forces = self.force_sigma_n * z[:, 0:3] + self.wind_force_ned_n  # d_t (+ wind), Eq. (10)
        self._torques = self.torque_sigma_nm * z[:, 3:6]  # d_r, Eq. (11)

    def samples_from_start(self, n_holds: int) -> tuple[np.ndarray, np.ndarray]:
        """(forces, torques), one row per hold period 0..n_holds-1: what :meth:`update` will hold, drawn ahead now
        in the same order (update then holds these rows). Only while the first period is held and without a
        gust (a compiled loop that indexes the rows itself)."""
        if self.next_draw_usec != self.hold_usec or self._row != 1 or self.gust_ned_n is not None:
            raise RuntimeError("samples_from_start needs a fresh disturbance (first period held, no gust)")
        first_f, first_t = self._forces, self._torques
        if n_holds > len(first_f):
            self._draw(-(-(n_holds - len(first_f)) // BLOCK_HOLDS))
            self._forces = np.concatenate((first_f, self._forces))
            self._torques = np.concatenate((first_t, self._torques))
        return self._forces[:n_holds], self._torques[:n_holds]

    def set_gust(self, force_ned_n) -> None:
        """A gust force (N, NED) added to the held force from now on; None ends it (the sequence of draws is
        unchanged either way: a gust adds, it draws nothing)."""
        self.gust_ned_n = None if force_ned_n is None else np.array(force_ned_n, dtype=np.float64)
        if self._row > 0:
            base = self._forces[self._row - 1]
            self.force_ned_n = base if self.gust_ned_n is None else base + self.gust_ned_n
