"""Flight glue: mode → setpoint (mission executor) → Reference → Controller.step → motor command.

Socket-free and clock-free (times are passed in): the runtime calls :meth:`Flight.step` once per HIL_SENSOR
with the simulated time and the measurement from ODOMETRY; the command services call the action methods
(:meth:`Flight.arm`, :meth:`Flight.takeoff`, :meth:`Flight.set_mode`, ...), which answer with a
:class:`~autopilot.commander.Decision`.

Every AUTO mode's reference comes from the mission executor (``autopilot.mission.executor``): the paper's
piecewise-linear P_d(t), constant-speed legs, whose derivatives the controllers' tracking differentiators
make.

- **Hold** (AUTO.LOITER): ``hold_here`` — stop the reference where it is (DO_REPOSITION: ``reposition_to``).
- **Takeoff**: ``takeoff_setpoints`` — climb vertically at ``MPC_TKO_SPEED`` to NAV_TAKEOFF's param7 (AMSL,
  PX4 semantics) or ``MIS_TAKEOFF_ALT`` above home, then Hold. Accepted while disarmed: the climb starts when
  armed.
- **Land** / **Return**: ``land_here`` / ``rtl``; touchdown (land detector) ⇒ motors idle, auto-disarm after
  ``COM_DISARM_LAND``.
- **Mission**: ``start_mission`` / ``step`` (auto-takeoff when engaged on the ground, as PX4).
- **Offboard**: the latest SET_POSITION_TARGET_LOCAL_NED (position; or velocity integrated into a position).
- **bench trajectory** (``--trajectory``): P_d(t) = p0 + trajectory(t − t0), armed from the first step,
  exactly as the offline closed loop (``gcs_scripts.closed_loop``) does, so the SIL flight equals the offline
  one.

Executor legs are time-stamped, so a climb mode entered on the ground (Takeoff, Mission) is (re)planned at the
instant the climb begins (arming), never earlier. New references always start from the reference the
controller is tracking (or the vehicle's position on the ground), so P_d(t) is continuous across mode changes.

Motors: all zero when disarmed or terminated; ``MOT_SPIN_ARM`` (idle) when armed on the ground and not
climbing; the controller's command otherwise. The controller is reset (``Controller.reset``) when a climb from
the ground begins, so its estimates do not wind up on the ground.

Telemetry of the loops (ATTITUDE_TARGET, NAV_CONTROLLER_OUTPUT): :meth:`Flight.attitude_setpoint` (Θ_d, Ω_c,
normalised thrust of the latest control step) and :meth:`Flight.nav_target` (the leg being flown), both None
while the controller does not fly.

Controller switching: ``CTRL_TYPE`` / ``CTRL_PRESET`` rebuild the controller (its state starts over) and
reload that preset's gains for that kind into the gain parameters; both are refused while flying. A gain
parameter changes the running controller's gains from the next step (``Controller.set_params``), in flight
too.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import NamedTuple

import numpy as np

from autopilot import commander as cmdr
from autopilot import params as P
from autopilot.commander import Commander, Decision, Mode, Snapshot, denied
from autopilot.control.types import Measurement, Reference
from autopilot.mission import executor as ex
from autopilot.mission.plan import Plans
from quadsil_common.geo import Origin, geodetic_to_ned, ned_to_geodetic
from quadsil_common.mav import mavlink

M = mavlink
CLIMB_MODES = (Mode.TAKEOFF, Mode.MISSION)  # modes that take off when armed on the ground
EXECUTOR_MODES = (Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL, Mode.MISSION)


# ------------------------------------------------------------------------------------------------------------
# offboard


@dataclass
class OffboardTarget:
    """Latest SET_POSITION_TARGET_LOCAL_NED, decoded (None = ignored by its type_mask)."""

    p_ned_m: np.ndarray | None = None
    v_ned_m_s: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    wall_s: float = -math.inf


_POS_BITS = (
    M.POSITION_TARGET_TYPEMASK_X_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | M.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
_VEL_BITS = (
    M.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)


def decode_position_target(msg, wall_s: float) -> OffboardTarget | str:
    """OffboardTarget from SET_POSITION_TARGET_LOCAL_NED, or the reason it cannot be flown."""
    if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED:
        return f"offboard frame {msg.coordinate_frame} unsupported (LOCAL_NED only)"
    mask = int(msg.type_mask)
    t = OffboardTarget(wall_s=wall_s)
    if mask & _POS_BITS == 0:
        t.p_ned_m = np.array([msg.x, msg.y, msg.z], dtype=np.float64)
    if mask & _VEL_BITS == 0:
        t.v_ned_m_s = np.array([msg.vx, msg.vy, msg.vz], dtype=np.float64)
    if not mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
        t.yaw_rad = float(msg.yaw)
    if not mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
        t.yaw_rate_rad_s = float(msg.yaw_rate)
    if t.p_ned_m is None and t.v_ned_m_s is None:
        return "offboard setpoint needs a position or a velocity"
    for a in (t.p_ned_m, t.v_ned_m_s):
        if a is not None and not np.all(np.isfinite(a)):
            return "offboard setpoint not finite"
    return t


class AttitudeSetpoint(NamedTuple):
    """The attitude loop's setpoint of one control step (ATTITUDE_TARGET)."""

    euler_d_rad: np.ndarray  # (3,) Θ_d = (φ_d, θ_d, ψ_d)
    omega_c_rad_s: np.ndarray  # (3,) Ω_c, body FRD
    thrust_01: float  # collective thrust T / T_max


class NavTarget(NamedTuple):
    """What the navigator flies to (NAV_CONTROLLER_OUTPUT); NED metres."""

    target_ned_m: np.ndarray
    start_ned_m: np.ndarray | None
    ref_ned_m: np.ndarray
    psi_rad: float


# ------------------------------------------------------------------------------------------------------------
# the glue


@dataclass
class Flight:
    """One vehicle's flight: commander, executor state, controller."""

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
        self.commander.bench_mode = self.bench is not None
        self._gain_names = frozenset(P.gain_names())
        self._rebuilding = False
        self.controller = None
        self.controller_kind = ""
        self.build_controller()
        self.params.apply_first = ("CTRL_TYPE", "CTRL_PRESET")
        self.params.guards.append(self._param_guard)
        self.params.listeners.append(self._param_changed)
        self.active = False  # the controller flies the vehicle (not idle on the ground)
        self.motor_cmd = np.zeros(4)
        self.ref = Reference(np.zeros(3), 0.0)
        self.meas: Measurement | None = None
        self.snap: Snapshot | None = None
        self.now_s = 0.0
        self.exec_state: ex.ExecState | None = None
        self.exec_setpoint: ex.Setpoint | None = None
        self.takeoff_alt_rel_m: float | None = (
            None  # NAV_TAKEOFF's altitude above home (None: MIS_TAKEOFF_ALT)
        )
        self.offboard = OffboardTarget()
        self.offboard_ref: np.ndarray | None = None
        self.offboard_yaw = 0.0
        self.bench_p0: np.ndarray | None = None
        self.bench_t0 = 0.0
        self.events: list = []  # executor events for the runtime (MISSION_ITEM_REACHED, MISSION_CURRENT…)
        self._seen_mode_changes = self.commander.mode_changes
        self._need_enter = True
        self._climb_key: tuple[int, int] | None = None  # (arming, mode entry) of the last climb from ground
        self._att_sp_cache: tuple[float, AttitudeSetpoint | None] | None = None

    # --- controller -----------------------------------------------------------------------------------------
    def gain_values(self) -> dict[str, float]:
        """The gains the controller uses: the preset's exact (float64) value wherever the parameter still
        holds it (a parameter is float32 on the wire), so an untouched vehicle flies bit-identically to the
        offline closed loop; the parameter's value wherever the GCS changed it."""
        kind = P.CONTROLLER_KINDS[int(self.prm["CTRL_TYPE"])]
        preset = P.preset_gains(P.PRESETS[int(self.prm["CTRL_PRESET"])], kind)
        table = self.params.table
        out = {}
        for n in P.gain_names():
            exact = preset[n]
            out[n] = exact if self.prm[n] == P.as_type(table.decl(n).ptype, exact) else self.prm[n]
        return out

    def build_controller(self) -> None:
        kind = P.CONTROLLER_KINDS[int(self.prm["CTRL_TYPE"])]
        if self.controller_factory is not None:
            self.controller = self.controller_factory(kind, self.gain_values(), self.dt_s)
        else:
            from autopilot.control import make_controller

            self.controller = make_controller(kind, "default", overrides=self.gain_values(), dt_s=self.dt_s)
        self.controller_kind = kind

    def _param_guard(self, name: str, old: float, new: float) -> str | None:  # noqa: ARG002
        if name in ("CTRL_TYPE", "CTRL_PRESET") and self.commander.armed and not self.commander.land.landed:
            return f"{name} can only change on the ground"
        return None

    def _param_changed(self, name: str, value: float) -> None:
        if name in ("CTRL_TYPE", "CTRL_PRESET"):
            kind = P.CONTROLLER_KINDS[int(self.prm["CTRL_TYPE"])]
            preset = P.PRESETS[int(self.prm["CTRL_PRESET"])]
            self._rebuilding = True
            try:
                for g, v in P.preset_gains(preset, kind).items():
                    self.params.set(g, v, force=True)  # each change is echoed by the parameter service
            finally:
                self._rebuilding = False
            self.build_controller()
        elif name in self._gain_names and not self._rebuilding and hasattr(self.controller, "set_params"):
            self.controller.set_params({name: self.gain_values()[name]})

    # --- helpers --------------------------------------------------------------------------------------------
    @property
    def home_ned(self) -> np.ndarray:
        h = self.commander.home
        if h is not None:
            return np.array(h.p_ned_m)
        return np.array(self.snap.p_ned_m) if self.snap else np.zeros(3)

    def here(self) -> np.ndarray:
        """Where new references start: the controller's reference while flying, else the vehicle position."""
        if self.active:
            return np.array(self.ref.p_ned_m, dtype=np.float64)
        return np.array(self.snap.p_ned_m) if self.snap else np.zeros(3)

    def yaw_here(self) -> float:
        if self.active:
            return float(self.ref.psi_rad)
        return float(self.snap.yaw_rad) if self.snap else 0.0

    def mission_params(self) -> ex.MissionParams:
        return ex.MissionParams(**{k: float(self.prm[n]) for k, n in ex.PARAM_NAMES.items()})

    def view(self) -> ex.VehicleView:
        s = self.snap
        p = s.p_ned_m if s else (0.0, 0.0, 0.0)
        v = s.v_ned_m_s if s else (0.0, 0.0, 0.0)
        return ex.VehicleView(
            p,
            v,
            s.yaw_rad if s else 0.0,
            self.commander.land.landed or not self.active,
            tuple(self.home_ned),
            self.origin,
        )

    def _exec_base(self, now_s: float) -> ex.ExecState:
        """The executor state with its reference pinned to where the controller's reference is now."""
        p = tuple(float(v) for v in self.here())
        st = self.exec_state or ex.ExecState(psi_rad=self.yaw_here())
        return replace(
            st, leg=ex.Leg(p, p, 1.0, now_s), psi_rad=self.yaw_here() if self.active else st.psi_rad
        )

    def amsl_to_ned_z(self, alt_amsl_m: float) -> float:
        return self.origin.alt_amsl_m - alt_amsl_m

    def ned_to_global(self, p_ned_m) -> tuple[float, float, float]:
        return ned_to_geodetic(self.origin, float(p_ned_m[0]), float(p_ned_m[1]), float(p_ned_m[2]))

    def global_to_ned(self, lat_deg: float, lon_deg: float, alt_amsl_m: float) -> np.ndarray:
        return np.array(geodetic_to_ned(self.origin, lat_deg, lon_deg, alt_amsl_m))

    def home_amsl_m(self) -> float:
        return self.origin.alt_amsl_m - float(self.home_ned[2])

    def say(self, severity: int, text: str) -> None:
        self.commander.say(severity, text)

    @property
    def mission_plan(self):
        return self.plans.mission

    def mission_current(self) -> tuple[int, int, int, bool]:
        """(seq, total, MISSION_STATE, in mission mode) for MISSION_CURRENT."""
        in_mode = self.commander.mode is Mode.MISSION
        st = self.exec_state
        plan = self.mission_plan
        seq = st.seq if st is not None else plan.current_seq
        state = ex.mission_state(plan, st, in_mode)
        return min(seq, max(len(plan) - 1, 0)), len(plan), state, in_mode

    # --- actions (command services) -------------------------------------------------------------------------
    def arm(self, now_s: float, force: bool = False) -> Decision:
        return self.commander.arm(now_s, force)

    def disarm(self, now_s: float, force: bool = False) -> Decision:
        d = self.commander.disarm(now_s, force)
        if d.ok:
            self.active = False
        return d

    def set_mode(self, mode: Mode | None, now_s: float) -> Decision:
        c = self.commander
        if (
            mode is Mode.MISSION
            and c.mode is Mode.MISSION
            and self.exec_state is not None
            and self.exec_state.mission_done
            and self.active
        ):
            self._need_enter = True  # MISSION again after it completed in the air: fly it again
        return c.request_mode(mode, now_s)

    def takeoff(self, now_s: float, alt_amsl_m: float = math.nan) -> Decision:
        """NAV_TAKEOFF, PX4 semantics: param7 AMSL if finite, else MIS_TAKEOFF_ALT above home."""
        rel = None
        if math.isfinite(alt_amsl_m):
            rel = alt_amsl_m - self.home_amsl_m()
            if rel < 0.5:
                return denied(
                    f"takeoff alt {alt_amsl_m:.1f} m AMSL not above home ({self.home_amsl_m():.1f} m AMSL)"
                )
        d = self.commander.request_mode(Mode.TAKEOFF, now_s)
        if d.ok:
            if rel != self.takeoff_alt_rel_m or not self.active:
                self._need_enter = True  # a retransmission during the climb changes nothing
            if not self.active:
                self._climb_key = None  # a new takeoff command may climb again after a landing
            self.takeoff_alt_rel_m = rel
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
            d = self.set_mission_current(now_s, first_seq)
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
        """DO_CHANGE_SPEED param2: -1/NaN keep, -2 default (MPC_XY_CRUISE), else the new speed."""
        if not (speed_m_s in (-1.0, -2.0) or math.isnan(speed_m_s)):
            vmax = self.prm["MPC_XY_VEL_MAX"]
            if not 0.0 < speed_m_s <= vmax:
                return denied(f"speed {speed_m_s:g} m/s outside (0, {vmax:g}] (MPC_XY_VEL_MAX)")
        st = self.exec_state or ex.ExecState(psi_rad=self.yaw_here())
        self.exec_state = ex.change_speed(now_s, st, speed_m_s, self.mission_params())
        return cmdr.ACCEPTED

    def reposition(
        self, now_s: float, target_ned_m, speed_m_s: float = math.nan, yaw_rad: float = math.nan
    ) -> Decision:
        """DO_REPOSITION: a straight leg to the target (NaN components keep the current ones), then Hold."""
        c = self.commander
        if not c.in_air:
            return denied("reposition needs the vehicle in the air")
        tgt = np.array(target_ned_m, dtype=float)
        if math.isfinite(tgt[2]) and self.home_ned[2] - tgt[2] < 0.5:
            return denied("reposition target not above home+0.5 m")
        if math.isfinite(speed_m_s) and speed_m_s > self.prm["MPC_XY_VEL_MAX"]:
            return denied(f"speed {speed_m_s:g} m/s above MPC_XY_VEL_MAX")
        d = c.request_mode(Mode.HOLD, now_s)
        if not d.ok:
            return d
        self._seen_mode_changes = c.mode_changes
        self._need_enter = False
        self.exec_state = ex.reposition_to(
            now_s,
            self.view(),
            tuple(tgt),
            speed_m_s if speed_m_s > 0 else None,
            self.mission_params(),
            self._exec_base(now_s),
            yaw_rad,
        )
        return cmdr.ACCEPTED

    def set_mission_current(self, now_s: float, seq: int, reset: bool = False) -> Decision:
        """DO_SET_MISSION_CURRENT / MISSION_SET_CURRENT: fly to ``seq`` now if in the mission, else select."""
        st = self.exec_state or ex.ExecState(psi_rad=self.yaw_here())
        running = self.commander.mode is Mode.MISSION and self.active
        try:
            st, events = ex.set_current(
                now_s,
                self.view(),
                self.mission_plan,
                self._exec_base(now_s) if running else st,
                seq,
                self.mission_params(),
                reset,
            )
        except ValueError as e:
            return denied(str(e))
        self.exec_state = st
        self.events.extend(events)
        return cmdr.ACCEPTED

    def plan_changed(self, now_s: float) -> None:
        """The mission store was replaced or cleared (MissionServer event)."""
        c = self.commander
        c.mission_available = len(self.mission_plan) > 0
        st = self.exec_state or ex.ExecState(psi_rad=self.yaw_here())
        base = self._exec_base(now_s) if self.active else st
        st, events = ex.replace_plan(now_s, self.view(), self.mission_plan, base, self.mission_params())
        self.exec_state = st
        self.events.extend(events)
        if not c.mission_available and c.mode is Mode.MISSION:
            c.set_mode(Mode.HOLD, "Mission cleared: holding")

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
        self.offboard = target

    # --- the step -------------------------------------------------------------------------------------------
    def step(self, now_s: float, meas: Measurement | None, wall_s: float) -> np.ndarray:
        """One control period at simulated time ``now_s``: the motor command to send (4 values in 0..1)."""
        self.now_s = now_s
        c = self.commander
        valid = False
        if meas is not None:
            p, v = meas.p_ned_m.tolist(), meas.v_ned_m_s.tolist()
            # finite iff every value is (a sum is NaN or inf as soon as one term is; one pass, plain floats)
            valid = math.isfinite(
                sum(p) + sum(v) + sum(meas.euler_rad.tolist()) + sum(meas.omega_frd_rad_s.tolist())
            )
        if valid:
            self.meas = meas
            self.snap = Snapshot(tuple(p), tuple(v), float(meas.euler_rad[2]), True)
        elif self.snap is not None:
            self.snap = self.snap._replace(valid=False)
        if self.snap is None:  # nothing known yet
            c.update(now_s, self.dt_s, Snapshot((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, False), np.zeros(4))
            self.motor_cmd = np.zeros(4)
            return self.motor_cmd
        if self.bench is not None:
            return self._bench_step(now_s, meas, valid)

        c.offboard_fresh = wall_s - self.offboard.wall_s <= self.prm["COM_OF_LOSS_T"]
        if c.mode is Mode.OFFBOARD and not c.offboard_fresh:
            self._offboard_lost(now_s)
        if c.mode_changes != self._seen_mode_changes:
            self._seen_mode_changes = c.mode_changes
            self._need_enter = True

        starting = (
            c.armed
            and not c.terminated
            and valid
            and not self.active
            and (
                # a climb mode takes off once per arming and mode entry (not again after its own landing)
                (c.mode in (*CLIMB_MODES, Mode.OFFBOARD) and c.land.landed and self._climb_key != self._key())
                or not c.land.landed
            )
        )
        if self._need_enter or starting:
            if self.active or starting or c.mode not in CLIMB_MODES:
                self._enter(c.mode, now_s)  # climb modes on the ground wait for the climb to begin
            self._need_enter = False
        sp_p, sp_yaw, takeoff, landing = self._setpoint(now_s)
        if starting:
            if c.land.landed:
                self._climb_key = self._key()
            self._start_control(sp_p, sp_yaw, from_ground=c.land.landed)
        c.nav_takeoff = c.armed and self.active and takeoff
        c.nav_landing = c.armed and self.active and landing

        if not c.armed or c.terminated:
            self.active = False
            cmd = np.zeros(4)
        elif self.active and valid:
            self.ref = Reference(np.asarray(sp_p, dtype=np.float64), float(sp_yaw))
            cmd = np.clip(
                np.asarray(self.controller.step(meas, self.ref).motor_cmd, dtype=np.float64), 0.0, 1.0
            )
        elif self.active:
            cmd = self.motor_cmd  # no fresh state: repeat the last command
        else:
            cmd = np.full(4, self.prm["MOT_SPIN_ARM"])
        self.motor_cmd = cmd

        was_landed = c.land.landed
        c.update(now_s, self.dt_s, self.snap, cmd)
        if self.active and c.land.landed and not was_landed:
            self.active = False  # touchdown: idle from the next step, auto-disarm follows
        return cmd

    def _key(self) -> tuple[int, int]:
        return self.commander.arm_count, self.commander.mode_changes

    def _start_control(self, p_ned_m, yaw_rad: float, from_ground: bool) -> None:
        """A climb from the ground (or a takeover in the air) begins: reset the controller on the setpoint."""
        ref = Reference(np.asarray(p_ned_m, dtype=np.float64), float(yaw_rad))
        rotor = None
        if from_ground:
            self.commander.takeoff_started()
            rotor = np.full(4, self._idle_rotor_rad_s())
        self.controller.reset(self.meas, ref, rotor_rad_s=rotor)
        self.ref = ref
        self.active = True

    def _idle_rotor_rad_s(self) -> float:
        from autopilot.control.nominal import NominalModel, steady_speed_rad_s

        n = getattr(self.controller, "nominal", None) or NominalModel()
        v = self.prm["MOT_SPIN_ARM"] * n.v_max_v
        return steady_speed_rad_s(v, n.k_e_v_s, n.k_m_v_s, n.r_dc_ohm, n.d_nm_s2) if v > 0 else 0.0

    def _bench_step(self, now_s: float, meas: Measurement | None, valid: bool) -> np.ndarray:
        """--trajectory: P_d(t) = p0 + f(t − t0) from the arming instant (``bench_auto_arm``: the first valid
        state), the controller reset on that step — exactly what ``gcs_scripts.closed_loop`` does offline."""
        c = self.commander
        c.offboard_fresh = True
        if c.mode is not Mode.OFFBOARD:
            c.set_mode(Mode.OFFBOARD)
        if self.bench_p0 is None and valid:
            if self.bench_auto_arm and not c.armed and not c.terminated:
                c.last_snapshot, c.state_valid = self.snap, True
                c.arm(now_s, force=True)
            if c.armed:
                self.bench_p0 = np.array(meas.p_ned_m, dtype=np.float64)
                self.bench_t0 = now_s
                p, yaw = self.bench(0.0)
                self.ref = Reference(self.bench_p0 + p, float(yaw))
                self.controller.reset(meas, self.ref)
                self.active = True
        if not c.armed or c.terminated:
            self.active = False
            self.motor_cmd = np.zeros(4)
        elif valid and self.active:
            p, yaw = self.bench(now_s - self.bench_t0)
            self.ref = Reference(self.bench_p0 + p, float(yaw))
            self.motor_cmd = np.asarray(self.controller.step(meas, self.ref).motor_cmd, dtype=np.float64)
        c.update(now_s, self.dt_s, self.snap, self.motor_cmd)
        return self.motor_cmd

    def detach(self) -> None:
        """Unhook from the parameter store (before this Flight is replaced by a new one)."""
        if self._param_guard in self.params.guards:
            self.params.guards.remove(self._param_guard)
        if self._param_changed in self.params.listeners:
            self.params.listeners.remove(self._param_changed)

    # --- navigation per mode --------------------------------------------------------------------------------
    def _enter(self, mode: Mode, now_s: float) -> None:
        """Start a mode's reference at ``now_s`` from where the reference is."""
        view, mp = self.view(), self.mission_params()
        base = self._exec_base(now_s)
        events: list = []
        if mode is Mode.HOLD:
            st = ex.hold_here(now_s, view, base)
        elif mode is Mode.TAKEOFF:
            st = ex.takeoff_setpoints(now_s, view, mp, self.takeoff_alt_rel_m, base)
        elif mode is Mode.LAND:
            st = ex.land_here(now_s, view, mp, base)
        elif mode is Mode.RTL:
            st = ex.rtl(now_s, view, mp, base)
        elif mode is Mode.MISSION:
            st, events = ex.start_mission(now_s, view, self.mission_plan, mp, base)
        else:  # OFFBOARD: our own reference, the executor keeps its mission progress
            self.offboard_ref = self.here()
            self.offboard_yaw = self.yaw_here()
            return
        if mode is not Mode.TAKEOFF:
            self.takeoff_alt_rel_m = None
        self.exec_state = st
        self.events.extend(events)

    def _setpoint(self, now_s: float) -> tuple[np.ndarray, float, bool, bool]:
        """(P_d, ψ_d, taking off, landing) for the current mode; steps the executor."""
        c = self.commander
        if c.mode is Mode.OFFBOARD:
            return self._offboard_setpoint()
        if self.exec_state is None:
            return self.here(), self.yaw_here(), False, False
        sp, st, events = ex.step(
            now_s, self.view(), self.mission_plan, self.exec_state, self.mission_params()
        )
        self.exec_state = st
        self.exec_setpoint = sp
        self._handle_exec_events(events, now_s)
        return sp.p_ned_m, sp.psi_rad, sp.phase is ex.Phase.TAKEOFF, bool(sp.descending)

    def _handle_exec_events(self, events: list, now_s: float) -> None:
        c = self.commander
        for e in events:
            if isinstance(e, ex.ActionComplete) and e.action is ex.Action.TAKEOFF and c.mode is Mode.TAKEOFF:
                c.set_mode(Mode.HOLD, "Takeoff complete")
                self._seen_mode_changes = c.mode_changes
                self.exec_state = ex.hold_here(now_s, self.view(), self.exec_state)
            elif isinstance(e, ex.HomeRequested):
                p = self.global_to_ned(e.lat_deg, e.lon_deg, e.alt_amsl_m)
                self.set_home(None if e.use_current else p)
            elif isinstance(e, ex.MissionError):
                c.say(cmdr.SEV_WARNING, e.reason)
        self.events.extend(events)

    def _offboard_setpoint(self) -> tuple[np.ndarray, float, bool, bool]:
        t = self.offboard
        if self.offboard_ref is None:
            self.offboard_ref = self.here()
        if t.p_ned_m is not None:
            self.offboard_ref = t.p_ned_m.copy()
        elif t.v_ned_m_s is not None:
            self.offboard_ref = self.offboard_ref + t.v_ned_m_s * self.dt_s
        if t.yaw_rad is not None:
            self.offboard_yaw = t.yaw_rad
        elif t.yaw_rate_rad_s is not None:
            self.offboard_yaw = math.remainder(self.offboard_yaw + t.yaw_rate_rad_s * self.dt_s, 2 * math.pi)
        return self.offboard_ref, self.offboard_yaw, False, False

    def _offboard_lost(self, now_s: float) -> None:
        act = int(self.prm["COM_OBL_RC_ACT"])
        c = self.commander
        if act == 3 and c.home is not None:
            c.set_mode(Mode.RTL, "Offboard lost: returning")
        elif act == 4:
            c.set_mode(Mode.LAND, "Offboard lost: landing")
        elif act == 6:
            c.terminate(now_s)
        elif act == 7:
            c.disarm(now_s, force=True, why="offboard lost")
        else:  # 0 position, 1 altitude, 2 stabilized, 5 hold: quadsil has no manual modes and holds
            c.set_mode(Mode.HOLD, "Offboard lost: holding")

    # --- setpoints for telemetry (ATTITUDE_TARGET, NAV_CONTROLLER_OUTPUT) -----------------------------------
    def attitude_setpoint(self) -> AttitudeSetpoint | None:
        """The attitude loop's setpoint of the latest control step while the controller flies, else None.

        Θ_d is the attitude reference (Eqs. 30–31), the rates are the command-filtered Ω_c (Eq. 40; the PID's
        rate reference Ω_r), the thrust is the wanted collective thrust T (Eq. 32) as a fraction 0..1 of the
        nominal model's maximum thrust (4 b ω_max²). Computed once per control step.
        """
        if not self.active:
            return None
        if self._att_sp_cache is not None and self._att_sp_cache[0] == self.now_s:
            return self._att_sp_cache[1]
        internals = getattr(self.controller, "internals", None)
        d = internals() if internals is not None else {}
        sp = None
        if "euler_d_rad" in d and "thrust_n" in d:
            rates = d.get("omega_c_rad_s", d.get("omega_ref_rad_s"))
            nominal = getattr(self.controller, "nominal", None)
            t_max = nominal.thrust_max_n if nominal is not None else math.nan
            thrust = float(d["thrust_n"]) / t_max if t_max > 0 else math.nan
            sp = AttitudeSetpoint(
                np.asarray(d["euler_d_rad"], dtype=np.float64),
                np.zeros(3) if rates is None else np.asarray(rates, dtype=np.float64),
                min(max(thrust, 0.0), 1.0) if math.isfinite(thrust) else 0.0,
            )
        self._att_sp_cache = (self.now_s, sp)
        return sp

    def nav_target(self) -> NavTarget | None:
        """Where the navigator is going while the controller flies (NAV_CONTROLLER_OUTPUT), else None.

        ``target_ned_m`` is the end of the executor's current leg (waypoint, loiter, reposition, home, the
        takeoff altitude, the land point) or the offboard setpoint; ``start_ned_m`` the leg's start (None
        for offboard); ``ref_ned_m`` and ``psi_rad`` the reference P_d(t), ψ_d the controller tracks now.
        """
        if not self.active or self.meas is None:
            return None
        ref = np.asarray(self.ref.p_ned_m, dtype=np.float64)
        if self.commander.mode is Mode.OFFBOARD:
            target = self.offboard_ref if self.offboard_ref is not None else ref
            return NavTarget(np.asarray(target, dtype=np.float64), None, ref, float(self.ref.psi_rad))
        leg = self.exec_state.leg if self.exec_state is not None else None
        if leg is None:
            return NavTarget(ref, None, ref, float(self.ref.psi_rad))
        return NavTarget(
            np.asarray(leg.end_ned_m, dtype=np.float64),
            np.asarray(leg.start_ned_m, dtype=np.float64),
            ref,
            float(self.ref.psi_rad),
        )

    # --- status for telemetry -------------------------------------------------------------------------------
    def status(self) -> dict:
        c = self.commander
        return {
            "t_s": self.now_s,
            "mode": c.mode.label,
            "custom_mode": c.custom_mode(),
            "armed": c.armed,
            "landed": c.land.landed,
            "landed_state": c.landed_state(),
            "system_status": c.system_status(),
            "failsafes": sorted(f.value for f in c.failsafes),
            "controller": self.controller_kind,
            "active": self.active,
            "battery_remaining": c.battery.state.remaining,
        }
