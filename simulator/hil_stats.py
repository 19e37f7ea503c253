"""The simulator loop's counters and timings (the summary line, ``--stats-json`` and the benchmarks read them)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from simulator.hil import ExitStatus

USEC_PER_S = 1_000_000


@dataclass
class HilStats:
    """Counters and wall-time totals of one run (the summary line and the benchmarks read them)."""

    lockstep_steps: int = 0  # control periods advanced on an answered set
    free_run_steps: int = 0  # periods advanced without waiting (before lockstep, or a non-lockstep peer)
    sets_sent: int = 0
    resends: int = 0
    stale: int = 0  # actuator messages with a time_usec other than the pending one
    bad_packets: int = 0  # datagrams (or trailing bytes) that are not valid MAVLink
    other_messages: int = 0  # valid MAVLink that is not HIL_ACTUATOR_CONTROLS
    send_errors: int = 0
    lost: int = 0
    publish_errors: int = 0
    physics_s: float = 0.0  # plant.advance + plant.truth_into
    # The IMU model runs inside the jitted set encoder, so it counts as encode time; sensors_s is the sensor
    # work outside it: GPS fixes (10 Hz) and the IMU noise block refills (done after the send, off the
    # critical path).
    sensors_s: float = 0.0
    encode_s: float = 0.0  # IMU sample + packing of the set (one jitted call), HIL_GPS frame, datagrams
    send_s: float = 0.0  # sendto of the set (and resends)
    wait_s: float = 0.0  # waiting for the answer (lockstep) / polling (free-run), socket calls included
    decode_s: float = 0.0  # decoding received datagrams
    pace_s: float = 0.0  # sleeping until the next deadline
    wall_start_s: float = 0.0
    wall_end_s: float = 0.0
    sim_start_usec: int = 0
    sim_end_usec: int = 0
    lockstep_since_usec: int | None = None
    jitter_s: dict = field(default_factory=dict)  # wake-up lateness since the last mode change
    period_err_s: dict = field(default_factory=dict)  # |control period − nominal| of the paced wake-ups
    pace_slips: int = 0  # times the pacing fell > 0.25 s behind and re-anchored
    drift_max_s: float = 0.0  # paced lockstep: max |wall − simulated/speed| since lockstep, re-anchors included
    drift_end_s: float = 0.0  # the same at the end
    holds: int = 0  # holds of the control port (simulator.hold), ended
    held_s: float = 0.0  # wall time spent held (not in wall_s's real-time factor: the world was paused)
    hold_resends: int = 0  # the answered last set re-sent while held

    @property
    def steps(self) -> int:
        return self.lockstep_steps + self.free_run_steps

    @property
    def sim_s(self) -> float:
        return (self.sim_end_usec - self.sim_start_usec) / USEC_PER_S

    @property
    def wall_s(self) -> float:
        return self.wall_end_s - self.wall_start_s

    @property
    def real_time_factor(self) -> float:
        running = self.wall_s - self.held_s
        return self.sim_s / running if running > 0 else 0.0

    def per_step_us(self) -> dict[str, float]:
        """Mean µs per control period of each phase."""
        n = max(self.steps, 1)
        phases = ("physics", "sensors", "encode", "send", "wait", "decode", "pace")
        return {k: getattr(self, f"{k}_s") / n * 1e6 for k in phases}

    def as_dict(self, status: ExitStatus | None = None) -> dict:
        """Machine-readable figures (``--stats-json``): counters, totals, per-step µs, pacing."""
        d = {k: v for k, v in self.__dict__.items() if not isinstance(v, dict)}
        d.update(
            status=None if status is None else status.name.lower(),
            steps=self.steps,
            sim_s=self.sim_s,
            wall_s=self.wall_s,
            real_time_factor=self.real_time_factor,
            per_step_us=self.per_step_us(),
            exchange_us=(self.wall_s - self.held_s) / self.steps * 1e6 if self.steps else 0.0,
            jitter_s=dict(self.jitter_s),
            period_err_s=dict(self.period_err_s),
        )
        return d

    def summary(self, status: ExitStatus, t_sim_s: float) -> str:
        parts = [
            f"{status.value} at t={t_sim_s:.3f} s",
            f"wall {self.wall_s:.2f} s",
            f"real-time factor {self.real_time_factor:.2f}",
            f"lockstep steps {self.lockstep_steps}",
            f"free-run steps {self.free_run_steps}",
            f"resends {self.resends}",
            f"stale {self.stale}",
            f"bad packets {self.bad_packets}",
        ]
        if self.pace_slips:
            parts.append(f"pace slips {self.pace_slips}")
        if self.holds:
            parts.append(f"holds {self.holds} ({self.held_s:.2f} s)")
        if self.jitter_s.get("count"):
            j = self.jitter_s
            parts.append(f"jitter p99 {j['p99'] * 1e3:.3f} ms max {j['max'] * 1e3:.3f} ms")
            parts.append(f"drift max {self.drift_max_s * 1e3:.3f} ms")
        return ", ".join(parts)

