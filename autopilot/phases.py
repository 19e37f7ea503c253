"""Phase timer: wall time per phase of the autopilot loop, and the arrival jitter of control steps.

The loop turns ~10 000 times a wall second at 40x real time, so a lap is one clock read and one list update.
The totals are printed per control step as JSON on stderr when the process stops (``autopilot: stats {...}``);
the SIL benchmark reads them.
"""

from __future__ import annotations

import time

import numpy as np

PHASES = ("wait", "receive", "control", "answer", "finish", "streams", "links", "service")
WAIT, RECEIVE, CONTROL, ANSWER, FINISH, STREAMS, LINKS, SERVICE = range(len(PHASES))
ARRIVALS = 1 << 16  # ring buffer of control-step arrival times (wall, simulated) for the jitter figures
now = time.perf_counter


class PhaseTimer:
    """``lap(k)`` adds the time since the previous lap to phase ``k``; ``split()`` returns it uncounted."""

    def __init__(self) -> None:
        self.totals = [0.0] * len(PHASES)
        self.last = now()
        self.steps = 0
        self.first_control_s: float | None = None
        self.arrival_wall = np.zeros(ARRIVALS)
        self.arrival_sim = np.zeros(ARRIVALS)

    def lap(self, k: int) -> float:
        t = now()
        self.totals[k] += t - self.last
        self.last = t
        return t

    def split(self) -> float:
        """The time since the previous lap (counted by the caller, or not at all)."""
        t = now()
        d = t - self.last
        self.last = t
        return d

    def arrival(self, wall_s: float, sim_s: float) -> None:
        i = self.steps & (ARRIVALS - 1)
        self.arrival_wall[i] = wall_s
        self.arrival_sim[i] = sim_s
        self.steps += 1

    def as_dict(self) -> dict:
        n = max(self.steps, 1)
        d = {"steps": self.steps, "per_step_us": {k: self.totals[i] / n * 1e6 for i, k in enumerate(PHASES)}}
        d["first_control_us"] = None if self.first_control_s is None else self.first_control_s * 1e6
        d["arrival_jitter_ms"] = self._jitter()
        return d

    def _jitter(self) -> dict:
        """|wall period − simulated period / speed| between consecutive control steps (speed = the run's
        simulated/wall ratio): how evenly the steps arrive, as a GCS sees them."""
        n = min(self.steps, ARRIVALS)
        if n < 3:
            return {}
        k = self.steps % ARRIVALS if self.steps > ARRIVALS else 0
        w = np.roll(self.arrival_wall, -k)[:n] if k else self.arrival_wall[:n]
        s = np.roll(self.arrival_sim, -k)[:n] if k else self.arrival_sim[:n]
        dw, ds = np.diff(w), np.diff(s)
        ok = ds > 0  # consecutive steps (not a simulator restart)
        dw, ds = dw[ok], ds[ok]
        if dw.size < 2 or dw.sum() <= 0:
            return {}
        speed = ds.sum() / dw.sum()
        e = np.abs(dw - ds / speed) * 1e3
        p50, p99 = np.quantile(e, (0.5, 0.99))
        return {"speed": float(speed), "p50": float(p50), "p99": float(p99), "max": float(e.max())}
