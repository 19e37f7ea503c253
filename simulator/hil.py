"""The simulator process's loop: a plant, its sensors and the HIL link, in lockstep with the autopilot.

Each control period at simulated time ``t`` the loop sends one set of HIL datagrams (:mod:`simulator.hil_set`),
waits for the autopilot's answer to it (:mod:`simulator.lockstep`: the link's states, resends, stale answers,
"autopilot lost"), applies the motor command and integrates one control period, paced at ``speed``×
real time (:mod:`simulator.pacing`). The socket and the answers' decoding: :mod:`simulator.hil_socket`; the
telemetry records: :mod:`simulator.hil_telemetry`; the counters: :mod:`simulator.hil_stats`; the faults
(scheduled by the scenario or forwarded by the autopilot as COMMAND_INT, answered with COMMAND_ACK before the next
set): :mod:`simulator.faults`. The simulator never
sends HEARTBEAT: it must not look like a vehicle. It speaks as system 1+N, component ``MAV_COMP_ID_IMU`` (200),
as PX4's Gazebo plugin.

Hot path (one exchange every control period, ~10 000 a wall second at 40× real time): the plant writes its
truth into a float64 vector (:meth:`~simulator.scenario.Plant.truth_into`), one jitted call packs the set from
it, the answer is read with a precompiled struct; work that can wait (the next block of IMU noise, telemetry) is
done after the set is sent, while the autopilot computes. Timing counters per phase (physics, sensors, encoding,
send, wait for the answer, decode, pacing) and, when paced, the drift of simulated time against wall time are
kept in :class:`~simulator.hil_stats.HilStats`.
"""

from __future__ import annotations

import enum
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from quadsil_common.fastmav import pack_message
from quadsil_common.geo import Origin
from quadsil_common.mav import mavlink
from simulator.hil_set import SetEncoder
from simulator.hil_socket import PORT_CLOSED_LOST_S, Answer, HilSocket, fast_answer, motor_cmd_from, open_hil_socket
from simulator.hil_stats import USEC_PER_S, HilStats
from simulator.hil_telemetry import PlantTelemetry, accelerations_of
from simulator.lockstep import LOCKSTEP_MARKER, Lockstep, Mode
from simulator.pacing import DriftMeter, Pacer
from simulator.scenario import truth_of
from simulator.sensors import SensorModel

HOLD_POLL_STEPS = 64  # while running, the control port is read every this many steps (0.26 s at 250 Hz)
HOLD_WAIT_S = 0.002  # a held loop's longest sleep on the HIL socket between looks at the control port
SIM_COMPONENT_ID = mavlink.MAV_COMP_ID_IMU  # 200, not an autopilot (as PX4-SITL_gazebo's mavlink_interface)

__all__ = [
    "LOCKSTEP_MARKER", "PORT_CLOSED_LOST_S", "SIM_COMPONENT_ID", "Answer", "ExitStatus", "HilConfig",
    "HilSimulator", "HilStats", "Mode", "fast_answer", "motor_cmd_from", "open_hil_socket",
]


class ExitStatus(enum.Enum):
    """Why :meth:`HilSimulator.run` returned, with the process exit code."""

    DURATION_REACHED = "duration reached"
    STOPPED = "stopped"  # SIGINT/SIGTERM or stop(): a clean, requested stop
    AUTOPILOT_LOST = "autopilot lost"

    @property
    def exit_code(self) -> int:
        return 3 if self is ExitStatus.AUTOPILOT_LOST else 0


@dataclass(frozen=True)
class HilConfig:
    """Link and loop settings (the CLI's options)."""

    sysid: int = 1
    compid: int = SIM_COMPONENT_ID
    control_rate_hz: float = 250.0
    speed: float = 1.0  # 0 = as fast as possible, k = k× real time
    resend_timeout_s: float = 0.02
    lost_timeout_s: float = 5.0
    on_lost: str = "exit"  # "exit" or "freerun"
    duration_s: float | None = None  # simulated seconds, then stop
    wait_for_autopilot: bool = True
    gps_rate_hz: float = 10.0
    publish_rate_hz: float = 50.0  # simulated-time rate of the 'state' and 'motors' records; 0 = off
    batch_set: bool = False  # the whole set in one datagram (one sendto; the peer must parse every message)
    hold_start: bool = False  # hold t = 0, re-sending the first set, until the first answer (implies waiting)
    record: bool = False  # keep every step's state and command (HilSimulator.recording)
    origin: Origin = Origin()

    def __post_init__(self):
        period_us = USEC_PER_S / self.control_rate_hz if self.control_rate_hz > 0 else 0
        if not (period_us >= 1 and abs(period_us - round(period_us)) < 1e-6):
            raise ValueError(f"control rate {self.control_rate_hz} Hz must give a whole number of µs")
        if not (self.speed >= 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed must be a finite number >= 0, got {self.speed!r}")
        if not self.resend_timeout_s > 0 or not self.lost_timeout_s > 0:
            raise ValueError("resend and lost timeouts must be > 0")
        if self.on_lost not in ("exit", "freerun"):
            raise ValueError(f"on_lost must be 'exit' or 'freerun', got {self.on_lost!r}")
        if not self.gps_rate_hz > 0:
            raise ValueError(f"GPS rate must be > 0, got {self.gps_rate_hz!r}")

    @property
    def period_usec(self) -> int:
        return round(USEC_PER_S / self.control_rate_hz)


class HilSimulator:
    """The simulator process's loop: a plant, its sensors and the HIL socket.

    ``plant``: a :class:`simulator.scenario.Plant` (``time_usec``, ``advance(cmd, duration_s)``,
    ``truth_into(vector)``, ``x``, ``landed``, ``touchdown_speed_m_s``, ``crashed``, ``params``).
    ``clock`` (wall, s) and ``sleep`` are injectable; ``publish(topic, record)`` is the telemetry hook;
    ``log(line)`` prints status lines; ``signing`` (a :class:`~quadsil_common.signing.Signing`, None = unsigned)
    signs every frame sent and admits only correctly signed ones (docs/security.md#signing).
    Its parts: :attr:`encoder` (the sets), :attr:`link` (the socket),
    :attr:`lockstep` (the link's state and the answer waits), :attr:`telemetry`, :attr:`pacer`, :attr:`stats`.
    """

    def __init__(
        self,
        plant,
        sensors: SensorModel,
        sock: socket.socket,
        config: HilConfig,
        publish: Callable[[str, dict], object] | None = None,
        log: Callable[[str], None] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        signing=None,
        hold=None,
    ):
        self.plant = plant
        self.hold = hold  # simulator.hold.HoldControl (--control-port), None = never held
        self.sensors = sensors
        self.cfg = config
        self.log = log or (lambda line: print(f"quadsil-sim: {line}", flush=True))
        self.clock = clock
        self.stats = st = HilStats()
        self.period_usec = config.period_usec
        self.period_s = self.period_usec / USEC_PER_S
        signer = None if signing is None else signing.for_link(0)  # one signer: one timestamp order for both ways
        self._signer = signer
        self.link = HilSocket(sock, config.sysid, config.compid, st, self.log, clock, config.hold_start, signer)
        self.faults = getattr(plant, "faults", None)  # simulator.faults.Faults: scheduled and injected faults
        if self.faults is not None and self.faults.log is None:
            self.faults.log = self.log
        self.encoder = SetEncoder(
            sensors, config.sysid, config.compid, self.period_s, config.gps_rate_hz, config.origin,
            config.batch_set, st, clock, signer, gravity_m_s2=plant.params.g_m_s2, faults=self.faults,
        )
        self.telemetry = PlantTelemetry(publish, config.publish_rate_hz, plant.params, st)
        free_run_speed = config.speed if config.speed > 0 else 1.0
        self.pacer = Pacer(self.period_s, free_run_speed, clock=clock, sleep=sleep)
        self.drift = DriftMeter(config.speed)
        self.lockstep = Lockstep(self.link, config, st, self.pacer, self.drift, self.log, clock)
        self._rec_t: list[int] = []
        self._rec_x: list[bytes] = []
        self._rec_cmd: list[bytes] = []

    def stop(self, reason: str = "stop requested") -> None:
        """Ask the loop to end after the current step (safe from a signal handler)."""
        self.lockstep.stop_reason = reason

    @property
    def stop_reason(self) -> str | None:
        return self.lockstep.stop_reason

    @property
    def mode(self) -> Mode:
        return self.lockstep.mode

    @property
    def peer(self) -> tuple[str, int] | None:
        return self.link.peer

    @property
    def publish(self) -> Callable[[str, dict], object] | None:
        return self.telemetry.publish

    @publish.setter
    def publish(self, fn: Callable[[str, dict], object] | None) -> None:
        self.telemetry.publish = fn

    def recording(self) -> dict[str, np.ndarray]:
        """With ``record``: per control step the set's ``time_usec``, the plant state ``x`` (float64[17],
        docs/contracts.md) at that time, and the motor command applied over the following period."""
        n = len(self._rec_cmd)
        return {
            "time_usec": np.array(self._rec_t[:n], dtype=np.int64),
            "x": np.frombuffer(b"".join(self._rec_x[:n]), dtype=np.float64).reshape(n, -1),
            "motor_cmd_01": np.frombuffer(b"".join(self._rec_cmd), dtype=np.float64).reshape(n, 4),
        }

    def run(self) -> ExitStatus:
        """Run until the duration is reached, a stop is requested or the autopilot is lost."""
        cfg, st, plant, clock = self.cfg, self.stats, self.plant, self.clock
        link, enc, ex, pacer, drift = self.link, self.encoder, self.lockstep, self.pacer, self.drift
        duration_usec = None if cfg.duration_s is None else round(cfg.duration_s * USEC_PER_S)
        st.wall_start_s = clock()
        st.sim_start_usec = plant.time_usec
        enc.next_gps_usec = self.telemetry.next_usec = plant.time_usec
        status = ExitStatus.STOPPED
        if ex.mode is Mode.WAITING and not ex.wait_for_peer():
            return self._finish(status)
        if ex.mode is Mode.FREE_RUN:
            self.log(f"free-running from t=0 with motors off; HIL on udp {link.host}:{link.port}")
        st.wall_start_s = clock()  # the world starts now
        # --hold-start: lockstep on the very first set (re-sent until answered), no free-run at all.
        ex.enter(Mode.LOCKSTEP if cfg.hold_start else Mode.FREE_RUN)
        paced = cfg.speed > 0
        record = cfg.record
        tv = enc.tv
        sensors = self.sensors
        tel = self.telemetry if self.telemetry.on else None
        period_s = self.period_s
        lockstep_mode = Mode.LOCKSTEP
        deferred = None  # (truth_of arguments, command, v̇ and Ω̇) of a step whose telemetry is still due
        hold = self.hold
        while True:
            if ex.stop_reason is not None:
                status = ExitStatus.STOPPED
                break
            if duration_usec is not None and plant.time_usec >= duration_usec:
                status = ExitStatus.DURATION_REACHED
                break
            if hold is not None:
                if ex.step % HOLD_POLL_STEPS == 0:
                    hold.poll(plant.time_usec)  # a request while running (a hold is where a test acts)
                if hold.due(plant.time_usec) and st.sets_sent:
                    self._hold()
                    continue  # a stop may have come meanwhile
            if link.commands:
                self._answer_commands()
            c0 = clock()
            plant.truth_into(tv)
            st.physics_s += clock() - c0
            t_usec = plant.time_usec
            ideal = enc.mean_specific_force(t_usec)  # the accelerometer integrates over the period (touchdowns too)
            link.frames = enc.pack(t_usec)
            enc.restore_specific_force(ideal)  # the truth telemetry keeps the instantaneous model value
            if link.peer is not None:
                link.send_set()
                st.sets_sent += 1
            # While the autopilot computes: the next block of IMU noise if this one is used up, and the
            # previous step's telemetry.
            if sensors.noise_used_up():
                c0 = clock()
                sensors.refill_noise()
                st.sensors_s += clock() - c0
            if deferred is not None:
                tel.publish_truth(truth_of(*deferred[:5]), deferred[5], ex.mode.name.lower(), deferred[6])
                deferred = None
            cmd = ex.await_answer(t_usec) if ex.mode is lockstep_mode else ex.poll_free_run(t_usec)
            if cmd is None:  # stop requested, or the autopilot is lost
                if ex.stop_reason is not None:
                    continue
                if cfg.on_lost == "exit":
                    status = ExitStatus.AUTOPILOT_LOST
                    break
                cmd = ex.back_to_free_run()
            if ex.mode is lockstep_mode:
                st.lockstep_steps += 1
            else:
                st.free_run_steps += 1
            if record:
                self._rec_t.append(t_usec)
                self._rec_x.append(plant.x.tobytes())
                self._rec_cmd.append(cmd.tobytes())
            if tel is not None and t_usec >= tel.next_usec:
                # Published once the next set is out: off the lockstep's critical path (the Truth built then).
                deferred = (t_usec, tv.copy(), plant.landed, plant.touchdown_speed_m_s, plant.crashed, cmd,
                            accelerations_of(plant))  # v̇, Ω̇ now: the disturbance may be redrawn by then
                tel.taken(t_usec)
            c0 = clock()
            plant.advance(cmd, period_s)
            c1 = clock()
            st.physics_s += c1 - c0
            ex.step += 1
            pacer.wait(ex.step)
            c2 = clock()
            st.pace_s += c2 - c1
            if paced and ex.mode is lockstep_mode:
                drift.track(c2, plant.time_usec)
        if deferred is not None:
            tel.publish_truth(truth_of(*deferred[:5]), deferred[5], ex.mode.name.lower(), deferred[6])
        return self._finish(status)

    def _hold(self) -> None:
        """Hold before the set of the current time until the control port moves the hold on (docs/testing.md#holds):
        the last set, already answered, is re-sent every resend period so that the autopilot hears the simulator
        (and answers it again, no control step); its forwarded commands are answered; the autopilot silent for
        the lost timeout ends the hold (the next wait reports it lost)."""
        hold, link, cfg, st, clock = self.hold, self.link, self.cfg, self.stats, self.clock
        t_usec = self.plant.time_usec
        hold.reached(t_usec)
        self.log(f"held at t={t_usec / USEC_PER_S:.3f} s")
        c0 = heard = clock()
        next_resend = c0 + cfg.resend_timeout_s
        while hold.due(t_usec) and self.lockstep.stop_reason is None:
            now = clock()
            if now >= next_resend and link.peer is not None:
                link.resend_set()
                st.hold_resends += 1
                next_resend = now + cfg.resend_timeout_s
            if link.recv(HOLD_WAIT_S):  # its answers to the re-sent set: heard, nothing to apply
                heard = clock()
            if link.commands:
                self._answer_commands()
            hold.poll(t_usec)
            if clock() - heard > cfg.lost_timeout_s:
                self.log(f"held at t={t_usec / USEC_PER_S:.3f} s: the autopilot went silent; hold ended")
                hold.hold_at_usec = None
        hold.released()
        st.holds += 1
        st.held_s += clock() - c0
        self.lockstep.enter(self.lockstep.mode)  # pacing starts over from here: a hold is not a slip

    def _answer_commands(self) -> None:
        """The autopilot's forwarded commands (MAV_CMD_INJECT_FAILURE as COMMAND_INT: param1..3 unit, type,
        instance; x, y the simulated time it applies from, whole seconds and µs), each answered by a COMMAND_ACK
        before the next set, ``result_param2`` = that time in µs mod 2³¹ (docs/mavlink.md#simulator-link-hil)."""
        commands, self.link.commands = self.link.commands, []
        for m in commands:
            result = mavlink.MAV_RESULT_UNSUPPORTED
            t_apply = 0
            if m.command == mavlink.MAV_CMD_INJECT_FAILURE and self.faults is not None:
                p = (m.param1, m.param2, m.param3)
                if all(math.isfinite(v) and v == int(v) and 0 <= v < 2**16 for v in p) and m.x >= 0 and (
                    0 <= m.y < USEC_PER_S
                ):
                    t_apply = m.x * USEC_PER_S + m.y
                    result, why = self.faults.command(int(p[0]), int(p[1]), int(p[2]), t_apply)
                    if why:
                        self.log(f"INJECT_FAILURE refused: {why}")
                else:
                    result = mavlink.MAV_RESULT_DENIED
                    self.log(f"INJECT_FAILURE refused: bad parameters {p} at ({m.x}, {m.y})")
            # result_param2 names the command answered: its time (mod 2^31), as the autopilot retries
            ack = self.encoder.tx.command_ack_encode(
                m.command, result, 255, t_apply % 2**31, m.get_srcSystem(), m.get_srcComponent()
            )
            buf = pack_message(ack, self.encoder.tx, self._signer)
            self.encoder.tx.seq = (self.encoder.tx.seq + 1) & 0xFF
            self.link.send_frame(buf)

    def _finish(self, status: ExitStatus) -> ExitStatus:
        st = self.stats
        st.wall_end_s = self.clock()
        st.sim_end_usec = self.plant.time_usec
        st.jitter_s = self.pacer.jitter_stats_s()
        st.period_err_s = self.pacer.period_error_stats_s()
        st.pace_slips = self.pacer.slips
        st.drift_max_s = self.drift.max_s
        st.drift_end_s = self.drift.end_s
        link = self.link
        refused = {k: v for k, v in link.refused.items() if v}
        if link.signer is not None or link.foreign or refused:
            self.log(f"HIL link: signed {link.signer is not None}, ignored frames {link.foreign}, "
                     f"signing refused {refused}")
        return status
