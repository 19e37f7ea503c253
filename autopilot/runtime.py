"""The autopilot process: one loop that owns the clock, the links and the services (PX4's "module around the
core").

Clock: the control loop runs on ``HIL_SENSOR.time_usec`` (simulated time), never on the wall clock. Each
HIL_SENSOR (with its ODOMETRY, the state source) gets one :meth:`Flight.step` and exactly one
HIL_ACTUATOR_CONTROLS with the same time_usec (lockstep flag, armed bit when armed, controls[0..3] = motors);
a resent HIL_SENSOR that was already answered gets the same answer again without another control step
(:mod:`autopilot.hil_link`).

Between control steps, and while the simulator is stalled, a ``select`` on every socket services the GCS
links: commands, parameters, mission transfers. Telemetry streams run on a *stream clock* that follows
simulated time (so rates scale with ``--speed``) and the wall clock while the simulator is absent, so
HEARTBEAT and SYS_STATUS keep flowing; HEARTBEAT is in addition sent at least once per wall-clock second.

Hot path (one exchange per control period; ~10 000 a wall second at 40× real time): ``select`` wakes on the
simulator's datagram, the HIL link decodes it on its fast path, one control step runs and the answer goes out
*before* anything else — telemetry streams, GCS input and housekeeping then overlap with the simulator's
physics. No stream is dropped: the messages due are built in the step (their content is that step's) and
sent right after, oldest first, pausing whenever the simulator's next set is already there (the control
step goes first). The process keeps per-phase timings (wait, receive/decode, control, answer, streams, GCS
links, housekeeping) and prints them as JSON on stderr when it stops (``autopilot: stats {...}``).

Watchdogs (wall clock): no HIL_SENSOR for ``--sim-timeout`` ⇒ "simulator lost" on stderr and as STATUSTEXT,
and the commander's failsafe; GCS heartbeats per ``COM_DL_LOSS_T`` / ``NAV_DLL_ACT``.

Robustness: malformed datagrams are counted and ignored (links); an exception while handling a message is
caught, logged on stderr and, for commands, answered FAILED; the process never exits on input.
"""

from __future__ import annotations

import json
import os
import select
import signal
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from autopilot import hil_wire, trajectories
from autopilot import params as P
from autopilot.commander import ACCEPTED as CMD_ACCEPTED
from autopilot.commander import SEV_INFO, Mode, denied
from autopilot.flight import Flight, decode_position_target
from autopilot.hil_link import HilLink
from autopilot.links import Addr, UdpLink
from autopilot.mission import executor as ex
from autopilot.mission import protocol as mp
from autopilot.mission.plan import MISSION, Plans
from autopilot.services import identity, streams
from autopilot.services.commands import CommandService
from autopilot.services.parameters import ParamService
from autopilot.state_source import measurement_of_wire
from quadsil_common.geo import Origin
from quadsil_common.mav import mavlink

M = mavlink
COMPID = M.MAV_COMP_ID_AUTOPILOT1
SELECT_TIMEOUT_S = 0.005
# While the simulator's sets follow each other within this (wall) time (unpaced lockstep), the loop waits by
# polling its sockets (yielding the CPU to anything runnable) instead of sleeping in select: on the 2-core VM
# a control step after a ~60 µs sleep takes ~1.7x as long as after a busy wait, and a sleeping receiver costs
# the sender a wake-up (simulator.hil.SPIN_S has the figures). A paced (real-time) or absent simulator leaves
# longer gaps: then it sleeps as before. QUADSIL_SPIN_US sets the budget (0: never poll).
SPIN_S = float(os.environ.get("QUADSIL_SPIN_US", "500")) * 1e-6
HOUSEKEEPING_S = 0.001  # wall-clock timers (watchdogs, retransmissions, 1 Hz heartbeat) checked this often
STATUSTEXT_LEN = 50
OUTBOX_MAX = 256  # telemetry messages queued behind control steps before they go out regardless
ARRIVALS = 1 << 16  # ring buffer of control-step arrival times (wall, simulated) for the jitter figures
_yield = getattr(os, "sched_yield", lambda: None)
_now = time.perf_counter  # phase timings (the injectable self.clock stays the vehicle's wall clock)
_ZERO_CMD = np.zeros(4)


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


class StreamClock:
    """Follows simulated time while the simulator runs, the wall clock while it does not; never goes back."""

    def __init__(self) -> None:
        self.t = 0.0
        self._last_sim: float | None = None
        self._last_wall: float | None = None

    def on_sim(self, t_s: float) -> None:
        if self._last_sim is not None and t_s > self._last_sim:
            self.t += t_s - self._last_sim
        self._last_sim = t_s

    def on_wall(self, wall_s: float, sim_alive: bool) -> None:
        if self._last_wall is not None and not sim_alive:
            self.t += max(0.0, wall_s - self._last_wall)
        self._last_wall = wall_s


class _Timing:
    """Wall-time totals per phase of the loop (perf_counter), reported per control step at exit."""

    PHASES = ("wait", "receive", "control", "answer", "streams", "links", "service")

    def __init__(self) -> None:
        for k in self.PHASES:
            setattr(self, k, 0.0)
        self.steps = 0
        self.first_control_s: float | None = None
        self.arrival_wall = np.zeros(ARRIVALS)
        self.arrival_sim = np.zeros(ARRIVALS)

    def arrival(self, wall_s: float, sim_s: float) -> None:
        i = self.steps & (ARRIVALS - 1)
        self.arrival_wall[i] = wall_s
        self.arrival_sim[i] = sim_s

    def as_dict(self) -> dict:
        n = max(self.steps, 1)
        d = {"steps": self.steps, "per_step_us": {k: getattr(self, k) / n * 1e6 for k in self.PHASES}}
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


def _log(text: str) -> None:
    print(f"autopilot: {text}", file=sys.stderr, flush=True)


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
        self._stxt_id = 0
        self._last_hb_wall = -1e9
        self._last_expire = 0.0
        self._last_housekeeping = -1e9
        self._said_waiting = False
        self._last_home = None
        self._frames = 0
        self._busy_s = 0.0
        self._load_t0 = clock()
        self.timing = _Timing()
        self._outbox: deque = deque()  # (link, message or (class, wire values), addr or None = all): not sent yet

        self.params = P.ParamStore(P.default_table())
        self.params.set("MAV_SYS_ID", cfg.sysid, force=True)
        self.plans = Plans()
        self.flight = self._new_flight()
        self._load_initial_params()
        self.warm_up()

        self.hil = HilLink(cfg.hil_addr, self.sysid, self.compid, clock=clock)
        self.links = [
            UdpLink("gcs", cfg.gcs_bind, cfg.gcs_remotes, self.sysid, self.compid, clock=clock),
            UdpLink("api", cfg.api_bind, cfg.api_remotes, self.sysid, self.compid, clock=clock),
        ]
        self._streams = {
            "gcs": streams.StreamScheduler(streams.NORMAL_RATES_HZ, self.dt_s),
            "api": streams.StreamScheduler(streams.ONBOARD_RATES_HZ, self.dt_s),
        }
        self.param_service = ParamService(
            self.params, self.sysid, self.compid, self.send, self.broadcast, self.say
        )
        self.commands = CommandService(self)
        self.mission_server = mp.MissionServer(self.plans, self._mission_send, self.sysid, self.compid)
        self.telemetry = self._open_telemetry()

    # --- construction ---------------------------------------------------------------------------------------
    def _new_flight(self) -> Flight:
        bench = trajectories.TRAJECTORIES[self.cfg.trajectory] if self.cfg.trajectory else None
        old = getattr(self, "flight", None)
        if old is not None:
            old.detach()
        f = Flight(
            self.params, self.dt_s, self.cfg.origin, self.plans, bench=bench, bench_auto_arm=self.cfg.auto_arm
        )
        f.commander.mission_available = len(self.plans.mission) > 0
        return f

    def _load_initial_params(self) -> None:
        path = self.cfg.params_file
        if path and os.path.exists(path):
            problems = self.params.load(path)
            for p in problems:
                _log(f"parameter file: {p}")
            _log(
                f"loaded parameters from {path}"
                + (f" ({len(problems)} bad lines skipped)" if problems else "")
            )
        elif path:
            _log(f"parameter file {path} does not exist yet: defaults (it is written on PREFLIGHT_STORAGE)")
        if self.cfg.controller is not None:
            self.params.set("CTRL_TYPE", P.CONTROLLER_KINDS.index(self.cfg.controller), force=True)
        if self.cfg.preset is not None:
            self.params.set("CTRL_PRESET", P.PRESETS.index(self.cfg.preset), force=True)

    def warm_up(self) -> None:
        """Compile (or load) the jitted hot path now, not inside the first lockstep exchange."""
        warm_kernels(self.flight.controller)
        self.flight.controller.reset()

    def _open_telemetry(self):
        z = self.cfg.zenoh
        if not z or z == "off":
            return None
        from quadsil_common import telemetry as tm
        from quadsil_common.zenoh_config import DEFAULT_ENDPOINT, client_config

        if z in ("on", "default"):
            z = DEFAULT_ENDPOINT  # the launcher's router (tcp/127.0.0.1:7447)
        config = client_config([z]) if z.startswith("tcp/") else z
        pub = tm.TelemetryPublisher(self.sysid, config)
        pub.declare_queryable("params", lambda: {"t_s": self.sim_time_s, "params": self.params.as_dict()})
        pub.declare_queryable("status", self.flight_status)
        return pub

    def flight_status(self) -> dict:
        return self.flight.status()

    # --- sending --------------------------------------------------------------------------------------------
    # Every message leaves its link in the order it was made: while telemetry waits in the outbox (the loop
    # sends it between control steps), replies and events queue behind it — else a GCS would see, e.g., a
    # MISSION_ITEM_REACHED before the position stream of the step that reached the item.
    def send(self, msg, link: UdpLink, addr: Addr | None) -> None:
        if self._outbox:
            self._outbox.append((link, msg, addr))
        else:
            link.send(msg, addr)

    def broadcast(self, msg) -> None:
        for link in self.links:
            self.send(msg, link, None)

    def _mission_send(self, msg, peer) -> None:
        link, addr = peer
        self.send(msg, link, addr)

    def say(self, severity: int, text: str) -> None:
        """STATUSTEXT on every link (chunked above 50 characters) and the same line on stderr."""
        _log(f"[{M.enums['MAV_SEVERITY'][severity].name[13:]}] {text}")
        data = text.encode("ascii", "replace")
        if len(data) <= STATUSTEXT_LEN:
            self.broadcast(M.MAVLink_statustext_message(severity=severity, text=data, id=0, chunk_seq=0))
            return
        self._stxt_id = self._stxt_id % 65535 + 1
        chunks = [data[i : i + STATUSTEXT_LEN] for i in range(0, len(data), STATUSTEXT_LEN)]
        for k, chunk in enumerate(chunks):
            self.broadcast(
                M.MAVLink_statustext_message(severity=severity, text=chunk, id=self._stxt_id, chunk_seq=k)
            )

    def streams_of(self, link: UdpLink) -> streams.StreamScheduler:
        return self._streams[link.name]

    def gps_ok(self) -> bool:
        return (
            self.gps is not None
            and self.gps.fix_type >= M.GPS_FIX_TYPE_3D_FIX
            and self.flight.commander.sim_alive
        )

    def bad_packets(self) -> int:
        return self.hil.bad_packets + sum(link.bad_packets for link in self.links)

    # --- parameters storage (PREFLIGHT_STORAGE) -------------------------------------------------------------
    def save_params(self):
        path = self.cfg.params_file
        if not path:
            return denied("no parameter file: start with --params FILE")
        try:
            self.params.save(path)
        except OSError as e:
            return denied(f"cannot write {path}: {e.strerror}")
        self.say(SEV_INFO, f"Parameters saved to {os.path.basename(path)}")
        return CMD_ACCEPTED

    def load_params(self):
        path = self.cfg.params_file
        if self.flight.commander.armed:
            return denied("disarm first")
        if not path or not os.path.exists(path):
            return denied("no parameter file to load")
        problems = self.params.load(path)
        for p in problems:
            _log(f"parameter file: {p}")
        self.say(SEV_INFO, f"Parameters loaded ({len(problems)} bad lines)")
        return CMD_ACCEPTED

    def reset_params(self):
        if self.flight.commander.armed:
            return denied("disarm first")
        for d in self.params.table.decls:
            if not d.read_only:
                self.params.set(d.name, d.default, force=True)
        self.say(SEV_INFO, "Parameters reset to defaults")
        return CMD_ACCEPTED

    def request_restart(self, shutdown: bool) -> None:
        self.restart = "shutdown" if shutdown else "reboot"

    # --- message dispatch -----------------------------------------------------------------------------------
    def dispatch(self, msg, link: UdpLink, addr: Addr, wall_s: float) -> None:
        try:
            self._dispatch(msg, link, addr, wall_s)
        except Exception:  # noqa: BLE001 - input must never take the vehicle down
            self.errors += 1
            _log(f"error handling {msg.get_type()} from {addr}:\n{traceback.format_exc()}")

    def _dispatch(self, msg, link: UdpLink, addr: Addr, wall_s: float) -> None:
        mid = msg.get_msgId()
        name = msg.get_type()
        if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
            if msg.type == M.MAV_TYPE_GCS:
                self.flight.commander.on_gcs_heartbeat(wall_s)
        elif mid in (M.MAVLINK_MSG_ID_COMMAND_LONG, M.MAVLINK_MSG_ID_COMMAND_INT):
            self.commands.handle(msg, link, addr)
        elif self.param_service.handle(msg, link, addr):
            pass
        elif name.startswith("MISSION_"):
            self._mission_events(self.mission_server.handle(msg, (link, addr), wall_s))
        elif mid == M.MAVLINK_MSG_ID_SET_MODE:
            if msg.target_system == self.sysid and msg.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                mode = Mode.from_custom(int(msg.custom_mode))
                if mode is None:
                    self.say(M.MAV_SEVERITY_WARNING, f"SET_MODE: custom_mode {msg.custom_mode} not supported")
                else:
                    self.flight.set_mode(mode, self.sim_time_s)  # refusals are announced by the commander
        elif mid == M.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED:
            if msg.target_system == self.sysid and msg.target_component in (self.compid, 0):
                target = decode_position_target(msg, wall_s)
                if isinstance(target, str):
                    self.say(M.MAV_SEVERITY_WARNING, target)
                else:
                    self.flight.offboard_setpoint(target)
        elif mid == M.MAVLINK_MSG_ID_PING:
            reply = identity.ping_reply(msg, self.sysid, self.compid)
            if reply is not None:
                link.send(reply, addr)
        elif mid == M.MAVLINK_MSG_ID_TIMESYNC:
            reply = identity.timesync_reply(msg, int(self.sim_time_s * 1e9))
            if reply is not None:
                link.send(reply, addr)
        # REQUEST_DATA_STREAM (MAVProxy) is accepted silently: the default streams already run (as PX4).

    def _mission_events(self, events) -> None:
        for e in events:
            if isinstance(e, mp.PlanReplaced | mp.PlanCleared):
                if e.mission_type == MISSION:
                    self.flight.plan_changed(self.sim_time_s)
                    self.broadcast(streams.mission_current(self))
                what = "cleared" if isinstance(e, mp.PlanCleared) else f"accepted ({e.count} items)"
                self._publish("mission", {"event": "plan", "mission_type": e.mission_type, "what": what})
            elif isinstance(e, mp.SetCurrent):
                d = self.flight.set_mission_current(self.sim_time_s, e.seq)
                if not d.ok:
                    self.say(M.MAV_SEVERITY_WARNING, f"Set current item: {d.reason}")
                self.broadcast(streams.mission_current(self))
            elif isinstance(e, mp.SetCurrentRejected):
                self.say(M.MAV_SEVERITY_WARNING, f"Set current item {e.seq}: {e.reason}")
            elif isinstance(e, mp.TransferFailed):
                self.say(M.MAV_SEVERITY_WARNING, e.reason)

    def _flight_events(self) -> None:
        events, self.flight.events = self.flight.events, []
        for e in events:
            if isinstance(e, ex.ItemReached):
                self.broadcast(M.MAVLink_mission_item_reached_message(seq=e.seq))
            elif isinstance(e, ex.CurrentChanged):
                self.broadcast(streams.mission_current(self))
            elif isinstance(e, ex.MissionComplete):
                self.say(SEV_INFO, "Mission finished")
                self.broadcast(streams.mission_current(self))
            self._publish("mission", {"event": type(e).__name__, **getattr(e, "__dict__", {})})

    def _publish(self, topic: str, record: dict) -> None:
        if self.telemetry is not None:
            self.telemetry.publish(topic, {"t_s": self.sim_time_s, **record})

    # --- control --------------------------------------------------------------------------------------------
    def control_step(self, frame, wall_s: float) -> None:
        """One control step for ``frame`` and its one answer, then the work that can wait (streams,
        telemetry): the simulator integrates its physics meanwhile."""
        tm = self.timing
        c0 = _now()
        if frame.restarted:
            _log(
                f"simulator time went back to {frame.time_usec / 1e6:.3f} s: simulator restarted, start over"
            )
            self.hil.reset()
            self.flight = self._new_flight()
            self.stream_clock = StreamClock()
        t_s = self.sim_seconds(frame.time_usec)
        self.sim_time_s = t_s
        self.sim_time_usec = frame.time_usec
        if not self.flight.commander.sim_alive:
            self.flight.commander.set_sim_link(True)  # a HIL_SENSOR just arrived (before the watchdog runs)
            _log("simulator connected")
        odo = frame.odometry
        meas = None
        if odo is not None:
            self.odometry = odo
            meas = measurement_of_wire(odo[1:])  # Odometry in wire order: time, then p, q, v, body rates
        try:
            cmd = self.flight.step(t_s, meas, wall_s)
        except Exception:  # noqa: BLE001 - keep answering the simulator
            self.errors += 1
            _log(f"control step failed at t={t_s:.3f} s:\n{traceback.format_exc()}")
            cmd = self.flight.motor_cmd
        armed = self.flight.commander.armed
        if not armed:
            # contracts.md: all zero when disarmed -- also on the step that disarms, where the flight
            # computed its command (e.g. the idle MOT_SPIN_ARM after touchdown) before the commander disarmed.
            cmd = _ZERO_CMD
        c1 = _now()
        self.hil.armed_for_heartbeat = armed
        self.hil.answer(frame.time_usec, cmd, armed)
        c2 = _now()
        self._frames += 1
        self.gps = self.hil.latest_gps or self.gps  # for telemetry only: decoded after the answer
        self.stream_clock.on_sim(t_s)
        self._run_streams()
        self._publish_control(t_s)
        c3 = _now()
        if tm.first_control_s is None:
            tm.first_control_s = c1 - c0
        tm.arrival(c0, t_s)
        tm.steps += 1
        tm.control += c1 - c0
        tm.answer += c2 - c1
        tm.streams += c3 - c2

    def sim_seconds(self, time_usec: int) -> float:
        """Simulated seconds of a control step: k·dt for the k-th period (the in-process closed loop's time
        grid, ``np.arange(n) * dt``, to the last bit — time_usec·1e-6 differs from it by an ulp at 4 steps in
        10, and such an ulp in P_d(t) can flip the float32 rounding of a motor command), else time_usec·1e-6.
        """
        k, rest = divmod(time_usec, self.period_usec)
        return k * self.dt_s if rest == 0 else time_usec * 1e-6

    def _publish_control(self, t_s: float) -> None:
        tel = self.telemetry
        if tel is None:
            return
        f = self.flight
        if tel.should_publish("control", t_s) and f.meas is not None:
            rec = {
                "t_s": t_s,
                "mode": f.commander.mode.label,
                "armed": f.commander.armed,
                "p_ned_m": f.meas.p_ned_m,
                "v_ned_m_s": f.meas.v_ned_m_s,
                "euler_rad": f.meas.euler_rad,
                "omega_frd_rad_s": f.meas.omega_frd_rad_s,
                "p_ref_ned_m": f.ref.p_ned_m,
                "psi_ref_rad": f.ref.psi_rad,
                "motor_cmd": f.motor_cmd,
                "controller": f.controller_kind,
            }
            if f.active:
                rec.update(f.controller.internals())
            tel.publish("control", rec)
        if tel.should_publish("status", t_s):
            tel.publish("status", f.status())

    def _run_streams(self) -> None:
        """Build the messages due on each link now (their content is this step's) and queue them; the loop
        sends them (:meth:`_flush_streams`) in order, yielding to the simulator's next set."""
        t = self.stream_clock.t
        cache: dict[int, object] | None = None  # one build per message and step, shared by both links
        wire = streams.WIRE
        for link in self.links:
            if not link.destinations():
                continue  # nobody to send to (e.g. --api-remote none and no peer yet): build nothing
            for mid in self._streams[link.name].due(t):
                if cache is None:
                    cache = {}
                if mid == M.MAVLINK_MSG_ID_HEARTBEAT:
                    self._last_hb_wall = self.clock()
                if mid not in cache:
                    try:
                        w = wire.get(mid)  # (class, wire values) for the hot streams, else a message
                        cache[mid] = streams.build(self, mid) if w is None else (w[0], w[1](self))
                    except Exception:  # noqa: BLE001
                        self.errors += 1
                        cache[mid] = None
                        _log(f"building message {mid} failed:\n{traceback.format_exc()}")
                msg = cache[mid]
                if msg is not None and (type(msg) is not tuple or msg[1] is not None):
                    self._outbox.append((link, msg, None))

    def _flush_streams(self, hil_waiting=None) -> None:
        """Send the queued telemetry, oldest first; stop early when ``hil_waiting()`` says a HIL datagram
        is there (the next control step first: at 40x real time a step's telemetry may take longer to send
        than the simulator takes to integrate a period), the rest goes out after that step."""
        out = self._outbox
        while out:
            if hil_waiting is not None and len(out) < OUTBOX_MAX and hil_waiting():
                return
            link, msg, addr = out.popleft()
            if type(msg) is tuple:
                link.send_wire(*msg)
            else:
                link.send(msg, addr)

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
            msg = streams.home_position(self)
            if msg is not None:
                self.broadcast(msg)
        if c.outbox:
            for sev, text in c.drain_outbox():
                self.say(sev, text)
        if self.flight.events:
            self._flight_events()
            for sev, text in c.drain_outbox():  # raised while handling events
                self.say(sev, text)

    def _housekeeping(self, wall_s: float) -> None:
        """Watchdogs, heartbeats, retransmissions and expiries on the wall clock."""
        c = self.flight.commander
        self.hil.heartbeat_due()
        alive = self.hil.sim_alive(self.cfg.sim_timeout_s)
        if alive != c.sim_alive:
            if alive:
                _log("simulator connected")
            else:
                _log(f"simulator lost: no HIL_SENSOR for {self.cfg.sim_timeout_s:g} s")
            c.set_sim_link(alive)
        if not c.sim_seen and not self._said_waiting and wall_s - self._load_t0 > 1.0:
            self._said_waiting = True
            _log(f"waiting for the simulator on {self.cfg.hil_addr[0]}:{self.cfg.hil_addr[1]}")
        c.check_datalink(wall_s, self.sim_time_s)
        self.stream_clock.on_wall(wall_s, alive)
        if not alive:
            self._run_streams()
            self._flush_streams()
        if wall_s - self._last_hb_wall >= 1.0:
            self._last_hb_wall = wall_s
            self.broadcast(identity.heartbeat(c))
        self.param_service.tick(wall_s)
        self._mission_events(self.mission_server.tick(wall_s))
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
        _log(
            f"sysid {self.sysid}: HIL -> {self.cfg.hil_addr[0]}:{self.cfg.hil_addr[1]}, "
            + ", ".join(
                f"{link.name} {link.local_addr[1]} -> {[a[1] for a in link.remotes]}" for link in self.links
            )
            + f", control {self.cfg.control_rate_hz:g} Hz, controller {self.flight.controller_kind}"
        )
        hil = self.hil
        hil_fd = hil.sock.fileno()
        socks = [hil.sock] + [link.sock for link in self.links]
        link_fds = [(link, link.sock.fileno()) for link in self.links]
        poller = select.poll()  # for polling (see SPIN_S)
        for sock in socks:
            poller.register(sock, select.POLLIN)
        hil_poll = select.poll()
        hil_poll.register(hil.sock, select.POLLIN)

        def hil_waiting() -> bool:
            return bool(hil_poll.poll(0))

        outbox = self._outbox
        tm = self.timing
        t_idle = _now()
        spin = False  # the previous set came within SPIN_S of the previous answer
        while self.running:
            try:
                if outbox:  # telemetry still to send: look, do not wait
                    ready = {fd for fd, _ev in poller.poll(0)}
                else:
                    ready = _wait_readable(poller, socks, SPIN_S if spin else 0.0)
            except InterruptedError:
                continue
            p0 = _now()
            t0 = self.clock()
            if hil_fd in ready:
                hil.receive()
            frame = hil.poll()  # also when nothing arrived: an overdue ODOMETRY is answered stale
            p1 = _now()
            if frame is not None:
                self.control_step(frame, t0)
                tm.wait += p0 - t_idle  # the wait that ended with a control step (not the idle ones)
                spin = p0 - t_idle < SPIN_S
            p2 = _now()
            if outbox:
                self._flush_streams(hil_waiting)
                tm.streams += _now() - p2
                p2 = _now()
            for link, fd in link_fds:
                if fd in ready:  # a datagram arriving meanwhile wakes the next select at once
                    for msg, addr in link.receive():
                        self.dispatch(msg, link, addr, t0)
            p3 = _now()
            self.service(self.clock())
            if self.restart:
                self._do_restart()
            p4 = _now()
            self._busy_s += self.clock() - t0
            tm.receive += p1 - p0
            tm.links += p3 - p2
            tm.service += p4 - p3
            t_idle = p4
        return 0

    def _do_restart(self) -> None:
        what, self.restart = self.restart, None
        if what == "shutdown":
            _log("shutdown requested by MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN")
            self.running = False
            return
        _log("reboot requested: flight state starts over (parameters and plans kept)")
        self.flight = self._new_flight()

    def stop(self, *_args) -> None:
        self.running = False

    def close(self) -> None:
        self._flush_streams()
        if self.cfg.save_params_on_exit and self.cfg.params_file:
            try:
                self.params.save(self.cfg.params_file)
                _log(f"parameters saved to {self.cfg.params_file}")
            except OSError as e:
                _log(f"cannot save parameters to {self.cfg.params_file}: {e}")
        if self.telemetry is not None:
            self.telemetry.close()
        self.hil.close()
        for link in self.links:
            link.close()
        _log(
            f"stopped: {self._frames} control steps, {self.hil.resent_answers} answers resent, "
            f"{self.hil.stale_states} stale states, {self.bad_packets()} bad packets, {self.errors} errors"
        )
        stats = self.timing.as_dict()
        stats.update(
            resent_answers=self.hil.resent_answers,
            stale_states=self.hil.stale_states,
            skipped=self.hil.skipped,
            bad_packets=self.bad_packets(),
            errors=self.errors,
        )
        _log(f"stats {json.dumps(stats)}")


def warm_kernels(controller) -> None:
    """Run the autopilot's jitted kernels once on zeros (compiles them, or loads numba's cache): the HIL reader,
    the state source and ``controller``'s step (its state changes: reset it before flying)."""
    from autopilot.control.types import Reference

    hil_wire.HilScanner()(b"")
    meas = measurement_of_wire((0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    controller.step(meas, Reference(np.array([0.0, 0.0, -1.0]), 0.0))


def _wait_readable(poller, socks: list, spin_s: float) -> set[int]:
    """The file descriptors of ``socks`` that are readable: polled for up to ``spin_s`` (yielding the CPU
    to anything else runnable between two looks), else select() for up to SELECT_TIMEOUT_S."""
    if spin_s > 0.0:
        until = _now() + spin_s
        while True:
            ready = poller.poll(0)
            if ready:
                return {fd for fd, _ev in ready}
            if _now() >= until:
                break
            _yield()
    return {s.fileno() for s in select.select(socks, [], [], SELECT_TIMEOUT_S)[0]}


def run(cfg: Config) -> int:
    v = Vehicle(cfg)
    signal.signal(signal.SIGTERM, v.stop)
    signal.signal(signal.SIGINT, v.stop)
    try:
        return v.run()
    finally:
        v.close()


__all__ = ["Config", "Vehicle", "run"]
