"""Navigator: the AUTO modes' setpoint source (Hold, Takeoff, Land, Return, Mission) on the mission executor.

Every AUTO mode's reference comes from :mod:`autopilot.mission.executor`: the paper's piecewise-linear P_d(t),
constant-speed legs, whose derivatives the controllers' tracking differentiators make.

- **Hold** (AUTO.LOITER): ``hold_here`` — stop the reference where it is; DO_REPOSITION switches to Hold with a
  leg to its target instead (PX4's Loiter with a reposition triplet).
- **Takeoff**: ``takeoff_setpoints`` — climb vertically at ``MPC_TKO_SPEED`` to NAV_TAKEOFF's param7 (AMSL,
  PX4 semantics) or ``MIS_TAKEOFF_ALT`` above home, then Hold. Accepted while disarmed: the climb starts when
  armed.
- **Land** / **Return**: ``land_here`` / ``rtl``; touchdown (land detector) ⇒ motors idle, auto-disarm after
  ``COM_DISARM_LAND``. Return goes to the destination ``RTL_TYPE`` picks (PX4 ``rtl_params.yaml``): 0 the
  closest of home and the rally points (mission type RALLY), 1 and 5 the closest rally point (home when there
  is none), judged from the vehicle's position when the return is planned (docs/failsafes.md#return-and-rally-points).
- **Mission**: ``start_mission`` / ``step`` (auto-takeoff when engaged on the ground, as PX4).

Executor legs are time-stamped, so a climb mode entered on the ground (Takeoff, Mission) is (re)planned at the
instant the climb begins (``waits_for_climb``), never earlier. Executor events (MISSION_ITEM_REACHED,
MISSION_CURRENT, ...) are collected in the flight's ``events`` for the runtime.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from autopilot import commander as cmdr
from autopilot.commander import Decision, Mode, denied
from autopilot.mission import executor as ex
from autopilot.setpoints import Setpoint
from quadsil_common.geo import geodetic_to_ned

CLIMB_MODES = (Mode.TAKEOFF, Mode.MISSION)  # modes that take off when armed on the ground
_PARAM_FIELDS, _PARAM_NAMES = tuple(ex.PARAM_NAMES), tuple(ex.PARAM_NAMES.values())


class Navigator:
    """The executor's state for one flight; ``flight`` is its owner (read: here, snapshot, commander)."""

    airborne_start = False  # a climb from the ground spins the rotors up from idle

    def __init__(self, flight) -> None:
        self.f = flight
        self.state: ex.ExecState | None = None
        self.setpoint_now: ex.Setpoint | None = None  # the executor's latest setpoint
        self.takeoff_alt_rel_m: float | None = None  # NAV_TAKEOFF's altitude above home (None: MIS_TAKEOFF_ALT)
        self._rally_plan = None  # the RALLY plan whose points are in _rally_ne
        self._rally_ne: tuple[tuple[float, float], ...] = ()
        self._params_gen = -1  # the ParamStore generation _params was built at
        self._params: ex.MissionParams | None = None

    # --- what the executor sees ------------------------------------------------------------------------------
    def mission_params(self) -> ex.MissionParams:
        """The executor's parameters now (rebuilt only after a parameter changed: asked every step)."""
        gen = self.f.params.generation
        if gen != self._params_gen:
            self._params_gen = gen
            prm = self.f.prm
            self._params = ex.MissionParams(
                **{k: float(prm[n]) for k, n in zip(_PARAM_FIELDS, _PARAM_NAMES, strict=True)}
            )
        return self._params

    def view(self) -> ex.VehicleView:
        f = self.f
        s = f.snap
        p = s.p_ned_m if s else (0.0, 0.0, 0.0)
        h = f.commander.home  # Flight.home_ned's values without its array (this runs every step)
        home = h.p_ned_m if h is not None else tuple(p)
        return ex.VehicleView(
            p,
            s.v_ned_m_s if s else (0.0, 0.0, 0.0),
            s.yaw_rad if s else 0.0,
            f.commander.land.landed or not f.active,
            home,
            f.origin,
            self.return_point(p, home),
        )

    def return_point(self, p_ned_m, home_ned_m) -> tuple[float, float, float] | None:
        """The rally point a return flies to from ``p_ned_m`` by RTL_TYPE, None for home."""
        plan = self.f.plans.rally
        if plan is not self._rally_plan:
            origin = self.f.origin
            self._rally_plan = plan
            self._rally_ne = tuple(geodetic_to_ned(origin, i.lat_deg, i.lon_deg, origin.alt_amsl_m)[:2] for i in plan)
        if not self._rally_ne:
            return None
        n, e = float(p_ned_m[0]), float(p_ned_m[1])
        best = min(self._rally_ne, key=lambda r: (r[0] - n) ** 2 + (r[1] - e) ** 2)
        if int(self.f.prm["RTL_TYPE"]) == 0:  # home competes
            home_d2 = (home_ned_m[0] - n) ** 2 + (home_ned_m[1] - e) ** 2
            if home_d2 <= (best[0] - n) ** 2 + (best[1] - e) ** 2:
                return None
        return best[0], best[1], float(home_ned_m[2])

    def _base(self, now_s: float) -> ex.ExecState:
        """The executor state with its reference pinned to where the controller's reference is now."""
        f = self.f
        p = tuple(float(v) for v in f.here())
        st = self.state or ex.ExecState(psi_rad=f.yaw_here())
        return replace(st, leg=ex.Leg(p, p, 1.0, now_s), psi_rad=f.yaw_here() if f.active else st.psi_rad)

    def _state_or_new(self) -> ex.ExecState:
        return self.state or ex.ExecState(psi_rad=self.f.yaw_here())

    # --- the source hooks ------------------------------------------------------------------------------------
    def waits_for_climb(self, mode: Mode) -> bool:
        return mode in CLIMB_MODES

    def ready_to_climb(self) -> bool:
        """Armed on the ground in this source's mode, the climb may begin (only the sticks can say not yet)."""
        return True

    def activate(self, mode: Mode, now_s: float, here_ned_m=None, yaw_here_rad=None) -> None:  # noqa: ARG002
        """on_activation: start ``mode``'s reference at ``now_s`` from where the reference is."""
        view, mp, base = self.view(), self.mission_params(), self._base(now_s)
        events: list = []
        if mode is Mode.HOLD:
            st = ex.hold_here(now_s, view, base)
        elif mode is Mode.TAKEOFF:
            st = ex.takeoff_setpoints(now_s, view, mp, self.takeoff_alt_rel_m, base)
        elif mode is Mode.LAND:
            st = ex.land_here(now_s, view, mp, base)
        elif mode is Mode.RTL:
            st = ex.rtl(now_s, view, mp, base)
        else:
            st, events = ex.start_mission(now_s, view, self.f.plans.mission, mp, base)
        if mode is not Mode.TAKEOFF:
            self.takeoff_alt_rel_m = None
        self.state = st
        self.f.events.extend(events)

    def setpoint(self, now_s: float, here_ned_m: np.ndarray) -> Setpoint:
        """on_active: the executor's P_d(t), ψ_d at ``now_s``; handles what the step raised."""
        if self.state is None:
            return Setpoint(here_ned_m, self.f.yaw_here())
        sp, st, events = ex.step(now_s, self.view(), self.f.plans.mission, self.state, self.mission_params())
        self.state = st
        self.setpoint_now = sp
        self._handle(events, now_s)
        return Setpoint(sp.p_ned_m, sp.psi_rad, sp.phase is ex.Phase.TAKEOFF, bool(sp.descending))

    def _handle(self, events: list, now_s: float) -> None:
        c = self.f.commander
        for e in events:
            if isinstance(e, ex.ActionComplete) and e.action is ex.Action.TAKEOFF and c.mode is Mode.TAKEOFF:
                c.set_mode(Mode.HOLD, "Takeoff complete", activate=False)  # holding at the takeoff point
                self.state = ex.hold_here(now_s, self.view(), self.state)
            elif isinstance(e, ex.HomeRequested):
                p = self.f.global_to_ned(e.lat_deg, e.lon_deg, e.alt_amsl_m)
                self.f.set_home(None if e.use_current else p)
            elif isinstance(e, ex.MissionError):
                c.say(cmdr.SEV_WARNING, e.reason)
        self.f.events.extend(events)

    # --- commands that change the executor's plan ------------------------------------------------------------
    def mission_done_in_air(self) -> bool:
        return self.state is not None and self.state.mission_done and self.f.active

    def change_speed(self, now_s: float, speed_m_s: float) -> Decision:
        """DO_CHANGE_SPEED param2: -1/NaN keep, -2 default (MPC_XY_CRUISE), else the new speed."""
        if not (speed_m_s in (-1.0, -2.0) or math.isnan(speed_m_s)):
            vmax = self.f.prm["MPC_XY_VEL_MAX"]
            if not 0.0 < speed_m_s <= vmax:
                return denied(f"speed {speed_m_s:g} m/s outside (0, {vmax:g}] (MPC_XY_VEL_MAX)")
        self.state = ex.change_speed(now_s, self._state_or_new(), speed_m_s, self.mission_params())
        return cmdr.ACCEPTED

    def reposition(self, now_s: float, target_ned_m, speed_m_s: float, yaw_rad: float) -> Decision:
        """DO_REPOSITION: a straight leg to the target (NaN components keep the current ones), then Hold."""
        f = self.f
        c = f.commander
        if not c.in_air:
            return denied("reposition needs the vehicle in the air")
        tgt = np.array(target_ned_m, dtype=float)
        if math.isfinite(tgt[2]) and f.home_ned[2] - tgt[2] < 0.5:
            return denied("reposition target not above home+0.5 m")
        if math.isfinite(speed_m_s) and speed_m_s > f.prm["MPC_XY_VEL_MAX"]:
            return denied(f"speed {speed_m_s:g} m/s above MPC_XY_VEL_MAX")
        here = f.here()
        goal = [float(t) if math.isfinite(t) else float(h) for t, h in zip(tgt, here, strict=True)]
        if not f.fence_allows(goal):  # PX4's navigator refuses it with this text
            c.say(cmdr.SEV_CRITICAL, "Reposition is outside geofence")
            return denied("reposition target outside the geofence")
        c.set_mode(Mode.HOLD, activate=False)  # Hold with the reposition leg set up here
        self.state = ex.reposition_to(
            now_s,
            self.view(),
            tuple(tgt),
            speed_m_s if speed_m_s > 0 else None,
            self.mission_params(),
            self._base(now_s),
            yaw_rad,
        )
        return cmdr.ACCEPTED

    def set_mission_current(self, now_s: float, seq: int, reset: bool = False) -> Decision:
        """DO_SET_MISSION_CURRENT / MISSION_SET_CURRENT: fly to ``seq`` now if in the mission, else select."""
        running = self.f.commander.mode is Mode.MISSION and self.f.active
        base = self._base(now_s) if running else self._state_or_new()
        try:
            st, events = ex.set_current(
                now_s, self.view(), self.f.plans.mission, base, seq, self.mission_params(), reset
            )
        except ValueError as e:
            return denied(str(e))
        self.state = st
        self.f.events.extend(events)
        return cmdr.ACCEPTED

    def plan_changed(self, now_s: float) -> None:
        """The mission store was replaced or cleared (MissionServer event)."""
        f = self.f
        c = f.commander
        c.mission_available = len(f.plans.mission) > 0
        base = self._base(now_s) if f.active else self._state_or_new()
        st, events = ex.replace_plan(now_s, self.view(), f.plans.mission, base, self.mission_params())
        self.state = st
        f.events.extend(events)
        if not c.mission_available and c.mode is Mode.MISSION:
            c.set_mode(Mode.HOLD, "Mission cleared: holding")

    # --- what telemetry reads --------------------------------------------------------------------------------
    def mission_current(self) -> tuple[int, int, int, bool]:
        """(seq, total, MISSION_STATE, in mission mode) for MISSION_CURRENT."""
        in_mode = self.f.commander.mode is Mode.MISSION
        st = self.state
        plan = self.f.plans.mission
        seq = st.seq if st is not None else plan.current_seq
        state = ex.mission_state(plan, st, in_mode)
        return min(seq, max(len(plan) - 1, 0)), len(plan), state, in_mode

    def leg(self) -> ex.Leg | None:
        return self.state.leg if self.state is not None else None
