"""Flight: one control step — mode → setpoint source → Reference → controller → motor command — and its commands.

Socket-free and clock-free (times are passed in): the runtime calls :meth:`Flight.command` once per HIL_SENSOR
with the simulated time and the measurement from ODOMETRY, answers with its motor command, then calls
:meth:`Flight.finish` (the commander's update and the geofence: they act from the next step on);
:meth:`Flight.step` is both in one call. The command services call the action methods
(:meth:`Flight.arm`, :meth:`Flight.takeoff`, :meth:`Flight.set_mode`, ...), which answer with a
:class:`~autopilot.commander.Decision`.

The parts: the :class:`~autopilot.commander.Commander` (modes, arming, failsafes), the setpoint sources of
:mod:`autopilot.setpoints` (the navigator for the AUTO modes, offboard, or the ``--trajectory`` bench in the
OFFBOARD slot) and the :class:`~autopilot.control.host.ControllerHost`. Mode entry is the commander's
:class:`~autopilot.commander.ModeEntered` event; the flight activates the new mode's source on it
(``on_activation``), deferred to the climb for modes that take off from the ground, and asks the active source
for its setpoint every step (``on_active``).

Motors: all zero when disarmed or terminated; ``MOT_SPIN_ARM`` (idle) when armed on the ground and not
climbing; the controller's command otherwise. The controller is reset when a climb from the ground begins
(rotors estimated at idle speed) or a source takes over in the air, so its estimates do not wind up on the
ground.

Geofence (:mod:`autopilot.fence_guard`, docs/failsafes.md#geofence): checked at the end of every step while enabled
(``GF_ACTION`` ≠ 0 and a fence stored or ``GF_MAX_*`` set); a breach's mode change starts from where the vehicle
is, not from the reference (an offboard target beyond the fence must not become the hold point); so does every
other failsafe's takeover from OFFBOARD (``Commander.takeover_from_offboard``). Missions that
leave the fence are refused at MISSION entry and at arming in MISSION; reposition targets outside it are refused.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from autopilot import commander as cmdr
from autopilot import params as P
from autopilot.commander import MANUAL_MODES, Commander, Decision, Mode, Snapshot, denied
from autopilot.control.host import AttitudeSetpoint, ControllerHost
from autopilot.control.nominal import NominalModel
from autopilot.control.types import Measurement, Reference
from autopilot.fence_guard import FenceGuard
from autopilot.mission.plan import Plans
from autopilot.services import bounds
from autopilot.setpoints.bench import BenchTrajectory
from autopilot.setpoints.manual import ManualControl, Sticks
from autopilot.setpoints.navigator import Navigator
from autopilot.setpoints.offboard import Offboard, OffboardTarget
from quadsil_common.geo import Origin, geodetic_to_ned

_POS_MAX2, _VEL_MAX2 = bounds.STATE_POS_M**2, bounds.STATE_VEL_M_S**2
_NO_STATE = Snapshot((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, False)
_CLIMB_FROM_GROUND = (Mode.TAKEOFF, Mode.MISSION, Mode.OFFBOARD, *MANUAL_MODES)  # armed on the ground: take off


@dataclass
class Flight:
    """One vehicle's flight: commander, setpoint sources, controller host."""

    params: P.ParamStore
    dt_s: float
    origin: Origin = field(default_factory=Origin)
    plans: Plans = field(default_factory=Plans)
    controller_factory: Callable | None = None  # (kind, gains, dt_s) -> Controller; None: make_controller
    bench: Callable[[float], tuple[np.ndarray, float]] | None = None  # --trajectory f(t) -> (P_d - p0, ψ_d)
    bench_auto_arm: bool = False  # --auto-arm: arm (forced) at the first valid state

    def __post_init__(self) -> None:
        self.prm = self.params.values  # the live mapping
        self.commander = Commander(self.prm)
        self.host = ControllerHost(self.params, self.dt_s, self.controller_factory, self._flying)
        self.navigator = Navigator(self)
        self.offboard = Offboard(self.dt_s)
        self.manual = ManualControl(self.dt_s, self.prm, self._last_thrust_n, self._nominal)
        self.bench_source = BenchTrajectory(self.bench, self.bench_auto_arm) if self.bench else None
        self._offboard_slot = self.bench_source or self.offboard  # the OFFBOARD mode's source
        self.active = False  # the controller flies the vehicle (not idle on the ground)
        self.motor_cmd = np.zeros(4)
        self.ref = Reference(np.zeros(3), 0.0)
        self.meas: Measurement | None = None
        self.snap: Snapshot | None = None
        self.now_s = 0.0
        self.events: list = []  # executor events for the runtime (MISSION_ITEM_REACHED, MISSION_CURRENT…)
        self._entry_pending = True  # boot: activate the boot mode
        self._climb_key: tuple[int, int] | None = None  # (arming, mode entry) of the last climb from ground
        self.controller_faults = 0  # control steps whose controller output was refused
        self.fence_guard = FenceGuard(self)
        self._rebase = False  # a failsafe switched modes: the new source starts at the vehicle, not the reference

    def _flying(self) -> bool:
        return self.commander.armed and not self.commander.land.landed

    def _last_thrust_n(self) -> float:
        """The controller's collective thrust of the previous step while it flies (NaN otherwise): where Altitude
        mode's thrust starts. Read from its internals, not ``attitude_setpoint`` (whose cache is per step)."""
        internals = getattr(self.host.controller, "internals", None) if self.active else None
        t = internals().get("thrust_n", math.nan) if internals is not None else math.nan
        return float(t) if np.ndim(t) == 0 else math.nan

    def _nominal(self):
        return getattr(self.host.controller, "nominal", None) or NominalModel()

    @property
    def controller(self):
        return self.host.controller

    @property
    def controller_kind(self) -> str:
        return self.host.kind

    def source(self, mode: Mode):
        """The setpoint source of ``mode``."""
        if mode is Mode.OFFBOARD:
            return self._offboard_slot
        if mode in MANUAL_MODES or (mode is Mode.LAND and not self.commander.position_valid):
            return self.manual  # without a position, Land descends on the altitude law (PX4's Descend)
        return self.navigator

    def needs_position(self, mode: Mode | None = None) -> bool:
        """``mode`` (the current one: None) flies on the horizontal position (an offboard attitude target and
        Altitude do not)."""
        mode = mode or self.commander.mode
        if mode is Mode.OFFBOARD:
            t = self.offboard.target
            return self.bench_source is not None or (t.euler_rad is None and t.body_rates_rad_s is None)
        return mode is not Mode.ALTCTL

    def position_update(self, now_s: float, valid: bool) -> None:
        """Whether a horizontal position is known this step (the GPS check): its loss and return act as
        :func:`autopilot.commander.set_position_valid` says (docs/failsafes.md, position loss)."""
        if valid != self.commander.position_valid:
            cmdr.set_position_valid(self.commander, now_s, valid, self.needs_position())

    # --- where things are -----------------------------------------------------------------------------------
    @property
    def home_ned(self) -> np.ndarray:
        h = self.commander.home
        if h is not None:
            return np.array(h.p_ned_m)
        return np.array(self.snap.p_ned_m) if self.snap else np.zeros(3)

    def here(self) -> np.ndarray:
        """Where new references start: the controller's reference while flying, else the vehicle position (a
        fresh array, or the reference's own while flying: callers copy before they change it)."""
        if self.active:
            return self.ref.p_ned_m
        return np.array(self.snap.p_ned_m) if self.snap else np.zeros(3)

    def yaw_here(self) -> float:
        if self.active:
            return float(self.ref.psi_rad)
        return float(self.snap.yaw_rad) if self.snap else 0.0

    def global_to_ned(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        return np.array(geodetic_to_ned(self.origin, lat_deg, lon_deg, alt_amsl_m))

    def home_amsl_m(self) -> float:
        return self.origin.alt_amsl_m - float(self.home_ned[2])

    def fence_allows(self, p_ned_m) -> bool:
        """A point may be flown to (the navigator asks before a reposition): :meth:`FenceGuard.allows`."""
        return self.fence_guard.allows(p_ned_m)

    # --- actions (command services) -------------------------------------------------------------------------
    def arm(self, now_s: float, force: bool = False) -> Decision:
        if self.commander.mode is Mode.MISSION and not self.commander.armed and not force:
            refused = self.fence_guard.refuse_mission("Arming")
            if refused is not None:
                return refused
        return self.commander.arm(now_s, force)

    def disarm(self, now_s: float, force: bool = False) -> Decision:
        d = self.commander.disarm(now_s, force)
        if d.ok:
            self.active = False
        return d

    def set_mode(self, mode: Mode | None, now_s: float) -> Decision:
        """A mode request (DO_SET_MODE, SET_MODE, MISSION_START…); MISSION is refused when the mission leaves the
        geofence (DENIED, with the offending item in a STATUSTEXT)."""
        c = self.commander
        if mode is Mode.OFFBOARD and not c.position_valid and c.mode is not mode and self.needs_position(mode):
            c.say(cmdr.SEV_CRITICAL, "Mode change denied: no valid position")
            return denied("no valid position")
        if mode is Mode.MISSION and self.commander.mission_available:
            refused = self.fence_guard.refuse_mission("Mission start")
            if refused is not None:
                return refused
        again = mode is Mode.MISSION and self.commander.mode is Mode.MISSION and self.navigator.mission_done_in_air()
        return self.commander.request_mode(mode, now_s, reactivate=again)  # MISSION after it completed: again

    def takeoff(self, now_s: float, alt_amsl_m: float = math.nan) -> Decision:
        """NAV_TAKEOFF, PX4 semantics: param7 AMSL if finite, else MIS_TAKEOFF_ALT above home."""
        rel = None
        if math.isfinite(alt_amsl_m):
            rel = alt_amsl_m - self.home_amsl_m()
            if rel < 0.5:
                return denied(
                    f"takeoff alt {alt_amsl_m:.1f} m AMSL not above home ({self.home_amsl_m():.1f} m AMSL)"
                )
        nav = self.navigator
        again = rel != nav.takeoff_alt_rel_m or not self.active  # a retransmission during the climb: nothing
        d = self.commander.request_mode(Mode.TAKEOFF, now_s, reactivate=again)
        if d.ok:
            if not self.active:
                self._climb_key = None  # a new takeoff command may climb again after a landing
            nav.takeoff_alt_rel_m = rel
        return d

    def land(self, now_s: float) -> Decision:
        return self.commander.request_mode(Mode.LAND, now_s)

    def return_to_launch(self, now_s: float) -> Decision:
        return self.commander.request_mode(Mode.RTL, now_s)

    def hold(self, now_s: float) -> Decision:
        return self.commander.request_mode(Mode.HOLD, now_s)

    def start_mission(self, now_s: float, first_seq: int | None = None) -> Decision:
        """MISSION_START: AUTO.MISSION from ``first_seq`` (None: where it is)."""
        if first_seq is not None:
            d = self.navigator.set_mission_current(now_s, first_seq)
            if not d.ok:
                return d
        return self.set_mode(Mode.MISSION, now_s)

    def pause_continue(self, now_s: float, resume: bool) -> Decision:
        if not resume:
            return self.hold(now_s)
        if self.commander.mode is Mode.MISSION:
            return cmdr.ACCEPTED
        if not self.commander.mission_available:
            return denied("no mission to continue")
        return self.set_mode(Mode.MISSION, now_s)

    def change_speed(self, now_s: float, speed_m_s: float) -> Decision:
        return self.navigator.change_speed(now_s, speed_m_s)

    def reposition(
        self, now_s: float, target_ned_m, speed_m_s: float = math.nan, yaw_rad: float = math.nan
    ) -> Decision:
        return self.navigator.reposition(now_s, target_ned_m, speed_m_s, yaw_rad)

    def set_mission_current(self, now_s: float, seq: int, reset: bool = False) -> Decision:
        return self.navigator.set_mission_current(now_s, seq, reset)

    def plan_changed(self, now_s: float) -> None:
        self.navigator.plan_changed(now_s)

    def set_home(self, p_ned_m=None) -> Decision:
        """DO_SET_HOME: the current position (None) or a given NED point."""
        if p_ned_m is None:
            if self.snap is None or not self.snap.valid:
                return denied("no valid position")
            p_ned_m = self.snap.p_ned_m
        p = np.asarray(p_ned_m, dtype=float)
        if not np.all(np.isfinite(p)):
            return denied("home position not finite")
        if np.linalg.norm(p[:2]) > 50_000:
            return denied("home more than 50 km from the origin")
        self.commander.set_home(p, self.snap.yaw_rad if self.snap else 0.0, manual=True)
        return cmdr.ACCEPTED

    def terminate(self, now_s: float) -> Decision:
        d = self.commander.terminate(now_s)
        self.active = False
        return d

    def offboard_setpoint(self, target: OffboardTarget) -> None:
        """A valid setpoint arrived: OFFBOARD may be entered at once, also by a mode command in the same batch of
        datagrams (PX4: one setpoint younger than COM_OF_LOSS_T passes the switch check; MAVSDK's offboard
        examples send one ``set_*`` and then ``start()``)."""
        target.t_s = self.now_s  # where a position's velocity feed-forward starts
        if self.meas is not None:
            target.euler_now_rad = self.meas.euler_rad.copy()  # where body rates integrate from
        self.offboard.receive(target)
        if self.bench_source is None:
            self.commander.offboard_fresh = True

    def manual_input(self, sticks: Sticks) -> None:
        """MANUAL_CONTROL: Position mode may be entered at once (as OFFBOARD after a setpoint)."""
        self.manual.receive(sticks)
        self.commander.manual_fresh = True

    # --- the step -------------------------------------------------------------------------------------------
    def _observe(self, meas: Measurement | None) -> bool:
        """Take the step's measurement; True if it is valid (every value finite, |p| and |v| within
        :mod:`autopilot.services.bounds`' state limits: a hostile or broken state is no state)."""
        if meas is not None:
            p, v = meas.p_ned_m.tolist(), meas.v_ned_m_s.tolist()
            # finite iff every value is (a sum is NaN or inf as soon as one term is; one pass, plain floats)
            p2 = p[0] * p[0] + p[1] * p[1] + p[2] * p[2]
            v2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
            if math.isfinite(p2 + v2 + sum(meas.euler_rad.tolist()) + sum(meas.omega_frd_rad_s.tolist())) and (
                p2 < _POS_MAX2 and v2 < _VEL_MAX2
            ):
                self.meas = meas
                self.snap = Snapshot(tuple(p), tuple(v), float(meas.euler_rad[2]), True)
                return True
        if self.snap is not None:
            self.snap = self.snap._replace(valid=False)
        return False

    def step(self, now_s: float, meas: Measurement | None, wall_s: float) -> np.ndarray:
        """One control period at simulated time ``now_s``: the motor command to send (4 values in 0..1), then the
        step's end (:meth:`command` and :meth:`finish`)."""
        cmd = self.command(now_s, meas, wall_s)
        self.finish()
        return cmd

    def command(self, now_s: float, meas: Measurement | None, wall_s: float) -> np.ndarray:
        """The first part of a control period: the motor command to send now (4 values in 0..1). What it leads
        to, the commander's update (battery, land detector, auto-disarm, failsafes) and the geofence check, is
        :meth:`finish`, which the runtime calls after the answer went out: it acts from the next step on."""
        self.now_s = now_s
        c = self.commander
        valid = self._observe(meas)
        if self.snap is None:  # nothing known yet
            self.motor_cmd = np.zeros(4)
            return self.motor_cmd
        prm = self.prm
        off = self._offboard_slot
        if off is self.bench_source:
            off.prepare(c, now_s, self.snap)
        c.offboard_fresh = off.fresh(wall_s, prm["COM_OF_LOSS_T"])
        c.manual_fresh = self.manual.fresh(wall_s)
        mode = c.mode
        if mode is Mode.OFFBOARD and not c.offboard_fresh:
            Offboard.on_lost(c, now_s, int(prm["COM_OBL_RC_ACT"]))
        elif mode in MANUAL_MODES and not c.manual_fresh:
            ManualControl.on_lost(c, now_s, int(prm["NAV_RCL_ACT"]))
        if c.takeover_from_offboard:
            self._rebase, c.takeover_from_offboard = True, False
        if c.entries and c.take_mode_entries()[-1].seq == c.entry_seq:  # not superseded by a self-set-up switch
            self._entry_pending = True
        mode = c.mode
        src = self.source(mode)
        starting = False
        key = None
        if c.armed and not self.active and valid and not c.terminated:
            key = (c.arm_count, c.entry_seq)
            # a climb mode takes off once per arming and mode entry (not again after its own landing)
            starting = not c.land.landed or (
                mode in _CLIMB_FROM_GROUND and self._climb_key != key and src.ready_to_climb()
            )
        if self._entry_pending or starting:
            if self._rebase and self.active and valid:  # start where the vehicle is (see the module docstring)
                self.ref = Reference(np.array(self.snap.p_ned_m), float(self.ref.psi_rad))
                self.host.reset(self.meas, self.ref, spin_up=False)  # no momentum of the old reference's filters
            self._rebase = False
            if self.active or starting or not src.waits_for_climb(c.mode):
                src.activate(c.mode, now_s, self.here(), self.yaw_here())  # climb modes wait for the climb
            self._entry_pending = False
        sp = src.setpoint(now_s, self.here(), self.meas) if src is self.manual else src.setpoint(now_s, self.here())
        if starting:
            from_ground = c.land.landed
            if from_ground:
                self._climb_key = key
                c.takeoff_started()
            ref = Reference(np.asarray(sp.p_ned_m, dtype=np.float64), float(sp.psi_rad))
            self.host.reset(self.meas, ref, spin_up=from_ground and not src.airborne_start)
            self.ref = ref
            self.active = True
        c.nav_takeoff = c.armed and self.active and sp.takeoff
        c.nav_landing = c.armed and self.active and sp.landing

        if not c.armed or c.terminated:
            self.active = False
            cmd = np.zeros(4)
        elif self.active and valid:
            if sp.attitude is None:
                self.ref = Reference(np.asarray(sp.p_ned_m, dtype=np.float64), float(sp.psi_rad))
            else:  # an offboard attitude flies; P_d follows the vehicle so that it is continuous afterwards
                self.ref = Reference(meas.p_ned_m.copy(), float(sp.psi_rad), self.host.attitude_ref(sp.attitude))
            cmd = self.host.step(meas, self.ref)
            if cmd is None:
                cmd = self._controller_fault()
        elif self.active:
            cmd = self.motor_cmd  # no fresh state: repeat the last command
        else:
            cmd = np.full(4, self.prm["MOT_SPIN_ARM"])
        self.motor_cmd = cmd
        return cmd

    def finish(self) -> None:
        """The end of the control period :meth:`command` began (its time, state and motor command): the
        commander's update, touchdown, the geofence. A disarm here zeroes the motors from the next answer on."""
        c, now_s, cmd = self.commander, self.now_s, self.motor_cmd
        if self.snap is None:
            c.update(now_s, self.dt_s, _NO_STATE, cmd)
            return
        was_landed = c.land.landed
        c.update(now_s, self.dt_s, self.snap, cmd)
        if self.active and c.land.landed and not was_landed:
            self.active = False  # touchdown: idle from the next step, auto-disarm follows
        if self.snap.valid:  # the measurement command() took (its Snapshot says whether it was valid)
            fence_on = self.fence_guard.enabled()
            if (fence_on or c.geofence.breached) and self.fence_guard.check(now_s, self.snap, fence_on):
                self._rebase = True

    def _controller_fault(self) -> np.ndarray:
        """A non-finite or out-of-range controller output: keep the last good command, reset the controller on the
        reference and fall back to Hold (Land if it happens again while holding), with a STATUSTEXT."""
        c = self.commander
        self.controller_faults += 1
        self.host.reset(self.meas, self.ref, spin_up=False)
        if c.mode in (Mode.HOLD, Mode.LAND):
            c.set_mode(Mode.LAND, "Controller output invalid: reset, landing")
        else:
            c.set_mode(Mode.HOLD, "Controller output invalid: reset, holding")
        return self.motor_cmd

    def detach(self) -> None:
        """Unhook from the parameter store (before this Flight is replaced by a new one)."""
        self.host.detach()

    # --- what telemetry reads -------------------------------------------------------------------------------
    def attitude_setpoint(self) -> AttitudeSetpoint | None:
        """The attitude loop's setpoint of the latest control step while the controller flies, else None."""
        return self.host.attitude_setpoint(self.now_s) if self.active else None

    def mission_current(self) -> tuple[int, int, int, bool]:
        return self.navigator.mission_current()
