"""The autopilot process's loop: it owns the clock, the links and the services around the flight (PX4's "module
around the core").

Clock: the control loop runs on ``HIL_SENSOR.time_usec`` (simulated time), never on the wall clock. Each
HIL_SENSOR (with its ODOMETRY, the state source) gets one :meth:`Flight.command` and exactly one
HIL_ACTUATOR_CONTROLS with the same time_usec (lockstep flag, armed bit when armed, controls[0..3] = motors),
then the step's end (:meth:`Flight.finish`, the failure detector) while the simulator integrates;
a resent HIL_SENSOR that was already answered gets the same answer again without another control step
(:mod:`autopilot.hil_link`).

Between control steps, and while the simulator is stalled, a wait on every socket services the GCS links:
commands, parameters, mission transfers (:mod:`autopilot.dispatch`). Telemetry streams run on a *stream clock*
that follows simulated time (so rates scale with ``--speed``) and the wall clock while the simulator is absent,
so HEARTBEAT and SYS_STATUS keep flowing; HEARTBEAT is in addition sent at least once per wall-clock second.

Hot path (one exchange per control period; ~10 000 a wall second at 40× real time): the wait wakes on the
simulator's datagram, the HIL link decodes it on its fast path, the control step's command is computed and the
answer goes out *before* anything else — the step's end (commander, failure detector, geofence), telemetry
streams, GCS input and housekeeping then overlap with the simulator's
physics. No stream is dropped: the messages due are built in the step (their content is that step's) and
queued in the :class:`~autopilot.outbox.Outbox`, sent right after, oldest first, pausing whenever the
simulator's next set is already there. The :class:`~autopilot.phases.PhaseTimer` keeps per-phase timings and
they are printed as JSON on stderr when the process stops (``autopilot: stats {...}``).

Watchdogs (wall clock): no HIL_SENSOR for ``--sim-timeout`` ⇒ "simulator lost" on stderr and as STATUSTEXT,
and the commander's failsafe; GCS heartbeats per ``COM_DL_LOSS_T`` / ``NAV_DLL_ACT``.
"""

from __future__ import annotations

import json
import select
import signal
import time
import traceback
from dataclasses import dataclass, field

import numpy as np

from autopilot import hil_wire, phases, telemetry_out, trajectories
from autopilot import params as P
from autopilot.battery import BatteryModel
from autopilot.clocks import StreamClock, sim_seconds
from autopilot.dispatch import Dispatcher
from autopilot.estimator.source import StateEstimator
from autopilot.failure_detector import Action, FailureDetector
from autopilot.flight import Flight
from autopilot.hil_link import HilLink
from autopilot.links import Addr, UdpLink
from autopilot.mission import protocol as mp
from autopilot.mission.plan import Plans
from autopilot.outbox import Outbox, log
from autopilot.service_view import ServiceView
from autopilot.services import identity, standard_modes, streams
from autopilot.services.commands import CommandService
from autopilot.services.failure_injection import FailureInjection
from autopilot.services.parameters import ParamService, ParamStorage
from autopilot.state_source import measurement_of_wire
from quadsil_common.geo import Origin
from quadsil_common.mav import mavlink as M
from quadsil_common.signing import Signing
from quadsil_common.udp import SpinGate, wait_readable

COMPID = M.MAV_COMP_ID_AUTOPILOT1
SELECT_TIMEOUT_S = 0.005  # the longest sleep between two looks at the wall-clock timers
HOUSEKEEPING_S = 0.005  # wall-clock timers (watchdogs, retransmissions, 1 Hz heartbeat) checked this often
# (as often as the idle loop wakes: the shortest timer is 0.05 s; every 1 ms it ran at nearly every step)
_ZERO_CMD = np.zeros(4)
_RECEIVE, _CONTROL, _ANSWER, _FINISH, _STREAMS, _LINKS, _SERVICE = (
    phases.RECEIVE, phases.CONTROL, phases.ANSWER, phases.FINISH, phases.STREAMS, phases.LINKS, phases.SERVICE
)


@dataclass
class Config:
    """Everything the process needs, resolved from the command line (autopilot.__main__)."""

    instance: int = 0
    sysid: int = 1
    hil_addr: Addr = ("127.0.0.1", 4560)
    control_rate_hz: float = 250.0
    gcs_bind: Addr = ("127.0.0.1", 18570)
    gcs_remotes: list = field(default_factory=lambda: [("127.0.0.1", 14550)])
    api_bind: Addr = ("127.0.0.1", 14580)
    api_remotes: list = field(default_factory=lambda: [("127.0.0.1", 14540)])
    params_file: str | None = None
    save_params_on_exit: bool = False
    controller: str | None = None  # initial CTRL_TYPE by kind name
    preset: str | None = None  # initial CTRL_PRESET by name
    zenoh: str = "off"
    trajectory: str | None = None
    auto_arm: bool = False
    sim_timeout_s: float = 1.0
    origin: Origin = field(default_factory=Origin)
    seed: int = 0  # the autopilot is deterministic; accepted for symmetry with the simulator
    signing_key: str | None = None  # MAVLink 2 signing key file (docs/security.md#signing); None = unsigned
    # GCS/API links: frames batched into datagrams for at most this long (wall; autopilot.links). 0 here: one
    # frame a datagram, for the in-process tests that step a Vehicle by hand; the process's default is
    # __main__.BATCH_MS.
    mavlink_batch_s: float = 0.0


class Vehicle:
    """The running autopilot: links + services around :class:`autopilot.flight.Flight`."""

    def __init__(self, cfg: Config, clock=time.monotonic):
        self.cfg = cfg
        self.clock = clock
        self.sysid, self.compid = cfg.sysid, COMPID
        self.dt_s = 1.0 / cfg.control_rate_hz
        self.period_usec = round(1e6 / cfg.control_rate_hz)
        self.sim_time_s = 0.0
        self.sim_time_usec = 0  # HIL_SENSOR.time_usec of the latest control step (exact, for time stamps)
        self.stream_clock = StreamClock()
        self.load = 0.0
        self.odometry = None
        self.gps = None
        self.running = True
        self.restart: str | None = None
        self.errors = 0
        self._last_hb_wall = -1e9
        self._last_expire = 0.0
        self._last_housekeeping = -1e9
        self._said_waiting = False
        self._last_home = None
        self._last_mode = None  # the mode CURRENT_MODE last announced
        self._frames = 0
        self._busy_s = 0.0
        self._load_t0 = clock()
        self.timing = phases.PhaseTimer()
        self.view = ServiceView(self)

        self.params = P.ParamStore(P.default_table())
        self.params.set("MAV_SYS_ID", cfg.sysid, force=True)
        self.plans = Plans()
        self.flight = self._new_flight()
        self.hil, self.links = open_links(cfg, self.sysid, self.compid, clock, lambda: self.flight.commander.in_air,
                                          lambda: self.flight.commander.armed)
        self.out = Outbox(self.links, clock)
        self.storage = ParamStorage(self.params, cfg.params_file, lambda: self.flight.commander.armed,
                                    self.out.say, log)
        self.storage.load_at_start()
        if cfg.controller is not None:
            self.params.set("CTRL_TYPE", P.CONTROLLER_KINDS.index(cfg.controller), force=True)
        if cfg.preset is not None:
            self.params.set("CTRL_PRESET", P.PRESETS.index(cfg.preset), force=True)
        self.warm_up()
        self._streams = {
            "gcs": streams.StreamScheduler(streams.NORMAL_RATES_HZ, self.dt_s),
            "api": streams.StreamScheduler(streams.ONBOARD_RATES_HZ, self.dt_s),
        }
        self.param_service = ParamService(
            self.params, self.sysid, self.compid, self.out.send, self.out.broadcast, self.out.say
        )
        self.failures = FailureInjection(
            self.params, self.hil, self.links, lambda: self.flight.commander.battery, self.out.say,
            lambda: self.flight.commander.sim_alive, lambda: not self.out.queue, self.period_usec, clock,
        )
        self.detector = FailureDetector()
        self._rpm_reports = 0  # the HIL link's rotor-speed reports already given to the detector
        self.commands = CommandService(self.view, lambda: self.flight, self.out, self.storage, self.streams_of,
                                       self.request_restart, self.sysid, self.compid, injector=self.failures)
        self.mission_server = mp.MissionServer(self.plans, self.out.send_to_peer, self.sysid, self.compid)
        self.router = Dispatcher(self)
        self.telemetry = telemetry_out.open_publisher(
            cfg.zenoh, self.sysid, lambda: {"t_s": self.sim_time_s, "params": self.params.as_dict()},
            self.flight_status,
        )

    def _new_flight(self) -> Flight:
        bench = trajectories.TRAJECTORIES[self.cfg.trajectory] if self.cfg.trajectory else None
        old = getattr(self, "flight", None)
        if old is not None:
            old.detach()
        f = Flight(
            self.params, self.dt_s, self.cfg.origin, self.plans, bench=bench, bench_auto_arm=self.cfg.auto_arm
        )
        f.commander.mission_available = len(self.plans.mission) > 0
        self.estimator = StateEstimator(self.params, self.dt_s, self.cfg.origin)  # truth or EKF, per EKF2_EN
        return f

    def warm_up(self) -> None:
        """Compile (or load) the jitted hot path now, not inside the first lockstep exchange."""
        warm_kernels(self.flight.controller)
        self.flight.controller.reset()

    def flight_status(self) -> dict:
        from autopilot.flight_views import status

        return {**status(self.flight), **self.failure_fields()}

    def failure_fields(self) -> dict:
        """The status record's failure fields (docs/telemetry.md): detector flags, its latch, injected faults."""
        d = self.detector
        return {"failure_detector": d.flags, "critical_failure": d.critical, "failures_injected": self.failures.summary}

    def publish(self, topic: str, record: dict) -> None:
        if self.telemetry is not None:
            self.telemetry.publish(topic, {"t_s": self.sim_time_s, **record})

    def streams_of(self, link: UdpLink) -> streams.StreamScheduler:
        return self._streams[link.name]

    def gps_ok(self) -> bool:
        return self.gps is not None and self.gps.fix_type >= M.GPS_FIX_TYPE_3D_FIX and self.flight.commander.sim_alive

    def bad_packets(self) -> int:
        return self.hil.bad_packets + sum(link.bad_packets for link in self.links)

    def request_restart(self, shutdown: bool) -> None:
        self.restart = "shutdown" if shutdown else "reboot"

    # --- control --------------------------------------------------------------------------------------------
    def control_step(self, frame, wall_s: float) -> None:
        """One control step for ``frame`` and its one answer, then the work that can wait (streams,
        telemetry): the simulator integrates its physics meanwhile."""
        tm = self.timing
        tm.split()  # the time before the step belongs to the caller's phase
        if frame.restarted:
            log(f"simulator time went back to {frame.time_usec / 1e6:.3f} s: simulator restarted, start over")
            if frame.restarted_in_air:
                self.out.say(M.MAV_SEVERITY_CRITICAL, "Simulator restarted in flight: start over")
            self.hil.reset()
            self.flight = self._new_flight()
            self.stream_clock = StreamClock()
        t_s = sim_seconds(frame.time_usec, self.period_usec, self.dt_s)
        self.sim_time_s = t_s
        self.sim_time_usec = frame.time_usec
        if not self.flight.commander.sim_alive:
            self.flight.commander.set_sim_link(True)  # a HIL_SENSOR just arrived (before the watchdog runs)
            log("simulator connected")
        odo = frame.odometry
        meas = None
        if odo is not None:
            self.odometry = odo
            meas = measurement_of_wire(odo[1:])  # Odometry in wire order: time, then p, q, v, body rates
        meas = self.estimator.measurement(t_s, frame.sensor, self.hil, meas, self.flight.commander.armed)
        flight = self.flight
        try:
            cmd = flight.command(t_s, meas, wall_s)
        except Exception:  # noqa: BLE001 - keep answering the simulator
            self._step_failed(t_s)
            cmd = flight.motor_cmd
        armed = flight.commander.armed
        if not armed:
            cmd = _ZERO_CMD  # contracts.md: all zero when disarmed (also after a failed step)
        c1 = tm.lap(_CONTROL)
        self.hil.armed_for_heartbeat = armed
        self.hil.answer(frame.time_usec, cmd, armed)
        tm.lap(_ANSWER)
        # The rest of the step while the simulator integrates: what it decides (a disarm, a failsafe's mode)
        # acts from the next step on, as PX4's commander acts on the next control cycle.
        try:
            flight.finish()
        except Exception:  # noqa: BLE001 - keep answering the simulator
            self._step_failed(t_s)
        detect_failures(self, t_s, meas, cmd)
        tm.lap(_FINISH)
        self.hil.process_later()  # what came after the set (RAW_RPM), decoded while the simulator integrates
        self._frames += 1
        self.gps = self.hil.latest_gps or self.gps  # for telemetry only: decoded after the answer
        self.stream_clock.on_sim(t_s)
        self._run_streams()
        if self.telemetry is not None:
            telemetry_out.publish_step(self.telemetry, t_s, self.flight, self.estimator, self.failure_fields)
        tm.lap(_STREAMS)
        if tm.first_control_s is None:
            tm.first_control_s = tm.totals[_CONTROL]
        tm.arrival(c1, t_s)

    def _step_failed(self, t_s: float) -> None:
        self.errors += 1
        log(f"control step failed at t={t_s:.3f} s:\n{traceback.format_exc()}")

    def _run_streams(self) -> None:
        """Queue the messages due now on each link (Outbox.flush sends them, yielding to the simulator)."""
        hb, failures = streams.queue_due(self.stream_clock.t, self.links, self._streams, self.view, self.out.queue)
        if hb:
            self._last_hb_wall = self.clock()
        self.errors += failures

    # --- housekeeping between control steps -----------------------------------------------------------------
    def service(self, wall_s: float) -> None:
        """Between control steps: what the last step or message raised (at once), and the wall-clock
        housekeeping (at most every HOUSEKEEPING_S: at 40x real time the loop turns ~10 000 times a second,
        and timers of 0.05 s and more need no finer grain)."""
        if wall_s - self._last_housekeeping >= HOUSEKEEPING_S:
            self._last_housekeeping = wall_s
            self._housekeeping(wall_s)
        c = self.flight.commander
        home = c.home
        key = None if home is None else (home.p_ned_m, home.yaw_rad)
        if key != self._last_home:  # HOME_POSITION at once when home is set or moves (arming, DO_SET_HOME)
            self._last_home = key
            msg = streams.home_position(self.view)
            if msg is not None:
                self.out.broadcast(msg)
        if c.mode is not self._last_mode:  # CURRENT_MODE at once on every mode change (standard modes)
            self._last_mode = c.mode
            self.out.broadcast(standard_modes.current_mode(c))
        if c.outbox:
            for sev, text in c.drain_outbox():
                self.out.say(sev, text, refusal="denied" in text)  # e.g. "Arming denied: ...", rate-limited
        if self.flight.events:
            self.router.flight_events()
            for sev, text in c.drain_outbox():  # raised while handling events
                self.out.say(sev, text)

    def _housekeeping(self, wall_s: float) -> None:
        """Watchdogs, heartbeats, retransmissions and expiries on the wall clock."""
        c = self.flight.commander
        self.hil.heartbeat_due()
        alive = self.hil.sim_alive(self.cfg.sim_timeout_s)
        if alive != c.sim_alive:
            log("simulator connected" if alive else f"simulator lost: no HIL_SENSOR for {self.cfg.sim_timeout_s:g} s")
            c.set_sim_link(alive)
        if not c.sim_seen and not self._said_waiting and wall_s - self._load_t0 > 1.0:
            self._said_waiting = True
            log(f"waiting for the simulator on {self.cfg.hil_addr[0]}:{self.cfg.hil_addr[1]}")
        c.check_datalink(wall_s, self.sim_time_s)
        self.stream_clock.on_wall(wall_s, alive)
        if not alive:
            self._run_streams()
            self.out.flush()
        if wall_s - self._last_hb_wall >= 1.0:
            self._last_hb_wall = wall_s
            self.out.broadcast(identity.heartbeat(c))
        self.param_service.tick(wall_s)
        self.failures.tick(wall_s)
        self.router.mission_events(self.mission_server.tick(wall_s))
        if wall_s - self._last_expire > 1.0:
            self._last_expire = wall_s
            for link in self.links:
                link.expire_peers()
            span = wall_s - self._load_t0
            if span > 0:
                self.load, self._busy_s, self._load_t0 = min(self._busy_s / span, 1.0), 0.0, wall_s

    # --- the loop -------------------------------------------------------------------------------------------
    def run(self) -> int:
        """Serve until stopped (SIGINT/SIGTERM, or PREFLIGHT_REBOOT_SHUTDOWN param1 = 2); the exit code."""
        log(
            f"sysid {self.sysid}: HIL -> {self.cfg.hil_addr[0]}:{self.cfg.hil_addr[1]}, "
            + ", ".join(f"{ln.name} {ln.local_addr[1]} -> {[a[1] for a in ln.remotes]}" for ln in self.links)
            + f", control {self.cfg.control_rate_hz:g} Hz, controller {self.flight.controller_kind}"
        )
        hil = self.hil
        hil_fd = hil.sock.fileno()
        socks = [hil.sock] + [link.sock for link in self.links]
        links = self.links
        link_fds = [(link, link.sock.fileno()) for link in links]
        poller = select.poll()  # for polling (quadsil_common.udp.SPIN_S)
        for sock in socks:
            poller.register(sock, select.POLLIN)
        hil_poll = select.poll()
        hil_poll.register(hil.sock, select.POLLIN)

        def hil_waiting() -> bool:
            return bool(hil_poll.poll(0))

        queue = self.out.queue
        tm = self.timing
        totals = tm.totals
        tm.split()
        spin = SpinGate()  # a set came within FAST_S of its answer lately: poll for the next one
        while self.running:
            try:
                if queue:  # telemetry still to send: look, do not wait
                    ready = {fd for fd, _ev in poller.poll(0)}
                else:
                    if not spin.spin_s:  # about to sleep: what is batched goes now (paced, nothing waits for it)
                        for link in links:
                            link.flush_batches()
                    ready = wait_readable(poller, socks, spin.spin_s, SELECT_TIMEOUT_S)
            except InterruptedError:
                continue
            waited = tm.split()
            t0 = self.clock()
            if hil_fd in ready:
                hil.receive()
            frame = hil.poll()  # also when nothing arrived: an overdue ODOMETRY is answered stale
            tm.lap(_RECEIVE)
            gcs_first = frame is not None and len(ready) > (hil_fd in ready)
            if gcs_first:
                # GCS input that came with this set (or before it) acts at this step, not at whichever comes
                # next: what a test sent while the simulator held acts at the held step (docs/testing.md#holds)
                self._receive_links(link_fds, ready, t0)
                tm.lap(_LINKS)
            if frame is not None:
                self.control_step(frame, t0)
                totals[phases.WAIT] += waited  # the wait that ended with a control step (not the idle ones)
                spin.waited(waited)
            tm.split()
            if queue:
                self.out.flush(hil_waiting)
                tm.lap(_STREAMS)
            if not gcs_first:
                self._receive_links(link_fds, ready, t0)  # a datagram arriving meanwhile wakes the next select
            tm.lap(_LINKS)
            now = self.clock()
            self.service(now)
            for link in links:  # unpaced: a batch goes when its oldest frame has waited batch_s (or it is full)
                if link.batch_since is not None:
                    link.flush_due(now)
            if self.restart:
                self._do_restart()
            tm.lap(_SERVICE)
            self._busy_s += self.clock() - t0
        return 0

    def _receive_links(self, link_fds, ready, t0: float) -> None:
        for link, fd in link_fds:
            if fd in ready:
                for msg, addr in link.receive():
                    self.router.dispatch(msg, link, addr, t0)

    def _do_restart(self) -> None:
        what, self.restart = self.restart, None
        if what == "shutdown":
            log("shutdown requested by MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN")
            self.running = False
            return
        log("reboot requested: flight state starts over (parameters and plans kept)")
        self.flight = self._new_flight()

    def stop(self, *_args) -> None:
        self.running = False

    def close(self) -> None:
        self.out.flush()
        if self.cfg.save_params_on_exit:
            self.storage.save_at_exit()
        if self.telemetry is not None:
            self.telemetry.close()
        self.hil.close()
        for link in self.links:
            link.close()
        errors = self.errors + self.router.errors
        log(
            f"stopped: {self._frames} control steps, {self.hil.resent_answers} answers resent, "
            f"{self.hil.stale_states} stale states, {self.bad_packets()} bad packets, {errors} errors"
        )
        stats = self.timing.as_dict()
        stats.update(
            resent_answers=self.hil.resent_answers,
            stale_states=self.hil.stale_states,
            skipped=self.hil.skipped,
            bad_packets=self.bad_packets(),
            errors=errors,
            pack_failures=self.out.pack_failures,
            pack_bugs=self.out.pack_bugs,
            hil={"old_sensors": self.hil.old_sensors, "foreign": self.hil.foreign, "refused": self.hil.refused},
            links={ln.name: {**{k: getattr(ln, k) for k in _LINK_COUNTERS},
                             "closed": sorted(f"{h}:{p}" for h, p in ln.closed)} for ln in self.links},
        )
        log(f"stats {json.dumps(stats)}")


_LINK_COUNTERS = (
    "tx_packets", "tx_frames", "refused", "unknown_messages", "peers_refused", "unsigned_accepted",
    "setup_signing_refused", "closed_events",
)


def detect_failures(v: Vehicle, t_s: float, meas, cmd) -> None:
    """The failure detector on the step's state and the latest rotor speeds, and PX4's action on a critical
    failure (:mod:`autopilot.failure_detector`)."""
    c = v.flight.commander
    hil = v.hil
    if hil.rpm_reports != v._rpm_reports:
        v._rpm_reports = hil.rpm_reports
        for motor in v.detector.update_motors(t_s, hil.rotor_rpm, cmd, c.armed, v.flight.prm):
            c.say(M.MAV_SEVERITY_CRITICAL, f"Motor failure detected: motor {motor}")
    # GPS (position) loss: 5 s of simulated time without a 3-D fix, or without a position fusion on the EKF
    est = v.estimator
    v.flight.position_update(t_s, v.detector.position.update(t_s, hil.latest_gps, est.ekf if est.enabled else None))
    # the flight's live parameter dict, not the ParamStore: no method call per look-up on the control path
    act = v.detector.update(t_s, None if meas is None else meas.euler_rad, c.armed, c.armed_at_s, v.flight.prm)
    if act is Action.NONE:
        return
    roll, pitch = v.detector.angles_deg
    c.say(M.MAV_SEVERITY_CRITICAL, f"Attitude failure: roll {roll:.0f} deg, pitch {pitch:.0f} deg")
    if act is Action.LOCKDOWN:
        c.say(M.MAV_SEVERITY_EMERGENCY, "Critical failure detected: lockdown")
        v.flight.disarm(t_s, force=True)
    elif act is Action.TERMINATE:
        c.say(M.MAV_SEVERITY_EMERGENCY, "Critical failure detected: terminate flight")
        v.flight.terminate(t_s)
    else:
        c.say(M.MAV_SEVERITY_CRITICAL, "Critical failure detected (CBRK_FLIGHTTERM set)")


def open_links(cfg: Config, sysid: int, compid: int, clock, in_air, armed) -> tuple[HilLink, list[UdpLink]]:
    """The simulator link and the GCS and API links. Signing (``--signing-key``): the HIL link keeps the key it
    started with (the simulator's); SETUP_SIGNING changes the GCS and API links' shared key only (``armed()``
    refuses it in flight); ``in_air()`` tells the HIL link an old HIL_SENSOR is no restart."""
    key = cfg.signing_key
    hil = HilLink(cfg.hil_addr, sysid, compid, clock=clock, signing=Signing.from_file(key) if key else None,
                  in_air=in_air)
    gcs_signing = Signing.from_file(key) if key else None
    links = [
        UdpLink("gcs", cfg.gcs_bind, cfg.gcs_remotes, sysid, compid, clock=clock, signing=gcs_signing, link_id=0,
                armed=armed, batch_s=cfg.mavlink_batch_s),
        UdpLink("api", cfg.api_bind, cfg.api_remotes, sysid, compid, clock=clock, signing=gcs_signing, link_id=1,
                armed=armed, batch_s=cfg.mavlink_batch_s),
    ]
    return hil, links


def warm_kernels(controller) -> None:
    """Run the autopilot's jitted kernels once on zeros (compiles them, or loads numba's cache): the HIL reader,
    the state source and ``controller``'s step (its state changes: reset it before flying)."""
    from autopilot.control.types import Reference
    from autopilot.estimator.source import warm_once

    hil_wire.HilScanner()(b"")
    warm_once()  # the EKF's kernels too: EKF2_EN may be switched on at any time on the ground
    trajectories.square_profile(0.0)
    BatteryModel().motors_power_w(np.zeros(4))
    meas = measurement_of_wire((0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    controller.step(meas, Reference(np.array([0.0, 0.0, -1.0]), 0.0))


def run(cfg: Config) -> int:
    v = Vehicle(cfg)
    signal.signal(signal.SIGTERM, v.stop)
    signal.signal(signal.SIGINT, v.stop)
    try:
        return v.run()
    finally:
        v.close()


__all__ = ["Config", "Vehicle", "run"]
