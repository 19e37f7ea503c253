"""Mission executor: the paper's piecewise-linear reference P_d(t) from a MAVLink plan, a pure state machine.

``step(now_s, vehicle, plan, state, params) -> (Setpoint, ExecState, events)`` — time is passed in, the whole
mutable state is the frozen :class:`ExecState`, nothing else is kept (no clocks, no sockets, no globals).

Reference (docs/contracts.md, "Missions and references"): every leg is a straight line from the previous reference
point to the next target, travelled at constant speed, ``P_d(t) = start + speed·(t − t0)·direction`` until the
target is reached; this is exactly the paper's Eq. (56) when the plan is :func:`files.rectangle_mission`. The
tracking differentiators downstream make Ṗ_d, P̈_d from it. A target counts as reached when the reference has
arrived AND the vehicle is within the horizontal acceptance radius (``NAV_WAYPOINT`` param2 if > 0, else
``NAV_ACC_RAD``) and the vertical one (``NAV_MC_ALT_RAD``), as PX4 checks both. The next leg starts at the
moment of arrival if the vehicle was already inside at the first step after it, so a well-tracking vehicle
sees one continuous P_d(t) (no step-rate dependent pauses at corners); otherwise the reference waits at the
target.

Items (``common.xml`` MAV_CMD; docs/mavlink.md#mission-items; NaN = default / keep):

- NAV_WAYPOINT: leg, then hold param1 s; param4 yaw deg (NaN keeps ψ_d). A waypoint at seq 0 that is not above
  the home altitude is ArduPilot's home entry (MAVProxy ``wp load`` uploads it as item 0): skipped rather
  than flown into the ground.
- NAV_TAKEOFF: vertical climb at ``MPC_TKO_SPEED`` to z (item frame), or ``MIS_TAKEOFF_ALT`` above home if z
  is NaN or 0; lat/lon ignored (PX4 climbs where it is). Already higher in the air ⇒ reached at once.
- Auto-takeoff (MAVSDK missions have no takeoff item, docs/mavlink.md#starting-and-running-a-mission): a
  positional item (waypoint, loiter) started before the vehicle is airborne (engaged while ``vehicle.landed``,
  no takeoff done yet) first climbs to ``MIS_TAKEOFF_ALT``; this extra climb reports no ItemReached.
- NAV_LOITER_TIME: leg, then hold param1 s. NAV_LOITER_UNLIM: leg, then hold until told otherwise.
- NAV_DELAY / CONDITION_DELAY: hold param1 s (CONDITION_DELAY is blocking here, as a simple sequential
  executor).
- NAV_LAND: fly at the current altitude to lat/lon (0/NaN ⇒ here), then descend at ``MPC_LAND_SPEED`` until
  the vehicle reports ``landed``. The reference never gets more than ``LAND_REF_BELOW_M`` below max(home,
  vehicle) altitude, so a blocked descent does not wind up the controller. Landing ends the mission (LANDED,
  want_landed).
- NAV_RETURN_TO_LAUNCH: climb at ``MPC_TKO_SPEED`` to ``RTL_RETURN_ALT`` above home if lower (skipped within
  the acceptance radius of the destination), fly to the destination at mission speed, land as above. The
  destination is ``vehicle.return_ned_m`` (the rally point the navigator chose by ``RTL_TYPE``) or home.
- DO_CHANGE_SPEED: param2 > 0 sets the leg speed, −2 restores ``MPC_XY_CRUISE``, −1/NaN keeps it; the speed is
  3-D along the leg (the paper's vertical legs are flown at 0.5 m/s too).
- DO_JUMP: jump to param1, param2 times (−1 forever); counters persist until reset (set_current reset, new
  plan).
- DO_SET_HOME: :class:`HomeRequested` for the vehicle (home comes back in VehicleView).
- camera/gimbal/ROI items: :class:`ItemSkipped`.
- ``autocontinue == 0``: hold at the item after it completes (spec: "continue to the next waypoint" only if
  set).
- After the last item without LAND/RTL: hold at the last reference, phase COMPLETE (PX4 multicopter
  behaviour).

Events: :class:`ItemReached` exactly once each time an item completes its arrival (positional items on
arrival, before their hold time, as the spec's MISSION_ITEM_REACHED "has been reached… will either hold or
continue"; DELAY when the delay elapsed; LAND/RTL at touchdown; DO_/skipped items when executed),
:class:`CurrentChanged`, :class:`MissionComplete`, :class:`Landed`, :class:`ActionComplete` for the standalone
helpers.

Plan replaced in flight (:func:`replace_plan`): PX4-like — the mission continues at the new plan's current
item (the item flagged ``current``, normally 0), flown from where the reference is now; DO_JUMP counters and
the DO_CHANGE_SPEED speed reset with the new plan. An empty new plan ⇒ hold. On the ground nothing moves.

Frames: global items convert with :func:`quadsil_common.geo.geodetic_to_ned` around ``vehicle.origin``; AMSL
frames directly, relative-altitude and terrain frames relative to the home altitude (flat world).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from enum import Enum
from functools import cached_property
from typing import NamedTuple

import numpy as np

from quadsil_common.geo import Origin, geodetic_to_ned, ned_to_geodetic
from quadsil_common.mav import mavlink

from .plan import AMSL_FRAMES, SKIPPED_COMMANDS, MissionItem, Plan

Vec3 = tuple[float, float, float]

LAND_REF_BELOW_M = 0.5  # how far below the presumed ground the landing reference may go
DESCENT_LENGTH_M = 1.0e4  # the descent leg's nominal length (it ends at touchdown, not at a point)
_EPS_M = 1e-6


class Phase(Enum):
    IDLE = "idle"  # not started: reference = vehicle position
    TAKEOFF = "takeoff"  # vertical climb
    LEG = "leg"  # constant-speed leg to a waypoint / loiter / reposition target
    HOLD = "hold"  # holding a point for a time (waypoint hold, loiter time) or forever (hold action)
    LOITER = "loiter"  # NAV_LOITER_UNLIM or autocontinue = 0: hold until set-current / mode change
    DELAY = "delay"  # NAV_DELAY / CONDITION_DELAY
    RTL_CLIMB = "rtl_climb"
    RTL_RETURN = "rtl_return"
    LAND_APPROACH = "land_approach"  # horizontal leg to the land point
    LAND = "land"  # descending until touchdown
    LANDED = "landed"  # on the ground after a landing: disarm
    COMPLETE = "complete"  # after the last item, holding in the air
    START_ITEM = "start_item"  # internal: resolved within the same step, never returned


class Action(Enum):
    """What the executor is running: the mission, or one of the vehicle's standalone commands."""

    MISSION = "mission"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    REPOSITION = "reposition"
    HOLD = "hold"


class VehicleView(NamedTuple):
    """What the executor needs to know about the vehicle (NED around ``origin``, the EKF/simulator origin)."""

    p_ned_m: Sequence[float]
    v_ned_m_s: Sequence[float]
    psi_rad: float
    landed: bool
    home_ned_m: Sequence[float] = (0.0, 0.0, 0.0)
    origin: Origin = Origin()
    return_ned_m: Sequence[float] | None = None  # where RTL goes and lands (a rally point, RTL_TYPE); None: home


class MissionParams(NamedTuple):
    """Executor parameters; :data:`PARAM_NAMES` gives the PX4-style MAVLink name of each."""

    takeoff_alt_m: float = 2.5  # MIS_TAKEOFF_ALT: takeoff altitude above home when the item has none
    acc_radius_m: float = 2.0  # NAV_ACC_RAD: horizontal acceptance radius
    alt_acc_radius_m: float = 1.0  # NAV_MC_ALT_RAD: vertical acceptance radius
    cruise_speed_m_s: float = 0.5  # MPC_XY_CRUISE: mission leg speed (the paper's 0.5 m/s)
    takeoff_speed_m_s: float = 1.0  # MPC_TKO_SPEED: takeoff and RTL climb speed
    land_speed_m_s: float = 0.5  # MPC_LAND_SPEED: descent speed when landing
    rtl_alt_m: float = 30.0  # RTL_RETURN_ALT: return altitude above home


PARAM_NAMES = {
    "takeoff_alt_m": "MIS_TAKEOFF_ALT",
    "acc_radius_m": "NAV_ACC_RAD",
    "alt_acc_radius_m": "NAV_MC_ALT_RAD",
    "cruise_speed_m_s": "MPC_XY_CRUISE",
    "takeoff_speed_m_s": "MPC_TKO_SPEED",
    "land_speed_m_s": "MPC_LAND_SPEED",
    "rtl_alt_m": "RTL_RETURN_ALT",
}

DEFAULT_PARAMS = MissionParams()


class Setpoint(NamedTuple):
    """One step's reference: P_d(t) (the paper's position reference), ψ_d, and what the vehicle should do."""

    p_ned_m: np.ndarray  # (3,) P_d(t)
    psi_rad: float  # ψ_d
    phase: Phase
    want_landed: bool  # touchdown happened: the vehicle should be on the ground / disarm (COM_DISARM_LAND)
    descending: bool  # landing descent: land detection should be active
    v_ned_m_s: np.ndarray  # (3,) the reference's own velocity (informational; the TDs estimate Ṗ_d)


# --- events -------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ItemReached:
    seq: int


@dataclass(frozen=True)
class CurrentChanged:
    seq: int


@dataclass(frozen=True)
class MissionComplete:
    pass


@dataclass(frozen=True)
class Landed:
    pass


@dataclass(frozen=True)
class ItemSkipped:
    """A camera/gimbal/ROI (or unknown) item was passed over."""

    seq: int
    command: int


@dataclass(frozen=True)
class HomeRequested:
    """DO_SET_HOME in the mission: set home to here (use_current) or to the given point."""

    use_current: bool
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float


@dataclass(frozen=True)
class ActionComplete:
    """A standalone takeoff / reposition reached its target, or a land / RTL touched down."""

    action: Action


@dataclass(frozen=True)
class MissionError:
    reason: str


ExecEvent = (
    ItemReached
    | CurrentChanged
    | MissionComplete
    | Landed
    | ItemSkipped
    | HomeRequested
    | ActionComplete
    | MissionError
)


# --- legs ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Leg:
    """A straight segment flown at constant speed: P(t) = start + speed·(t − t0_s)·direction."""

    start_ned_m: Vec3
    end_ned_m: Vec3
    speed_m_s: float
    t0_s: float

    # computed once a leg (a leg is immutable; both are read several times a control step)
    @cached_property
    def length_m(self) -> float:
        return math.dist(self.start_ned_m, self.end_ned_m)

    @cached_property
    def arrival_s(self) -> float:
        length = self.length_m
        return self.t0_s if length < _EPS_M else self.t0_s + length / self.speed_m_s

    def arrived(self, now_s: float) -> bool:
        return now_s >= self.arrival_s

    def point(self, now_s: float) -> Vec3:
        length = self.length_m
        travelled = self.speed_m_s * (now_s - self.t0_s)
        if length < _EPS_M or travelled >= length:
            return self.end_ned_m
        if travelled <= 0.0:
            return self.start_ned_m
        f = travelled / length
        s, e = self.start_ned_m, self.end_ned_m
        return (s[0] + f * (e[0] - s[0]), s[1] + f * (e[1] - s[1]), s[2] + f * (e[2] - s[2]))

    def velocity(self, now_s: float) -> Vec3:
        length = self.length_m
        if length < _EPS_M or not self.t0_s <= now_s < self.arrival_s:
            return (0.0, 0.0, 0.0)
        k = self.speed_m_s / length
        s, e = self.start_ned_m, self.end_ned_m
        return (k * (e[0] - s[0]), k * (e[1] - s[1]), k * (e[2] - s[2]))


def _hold(point: Sequence[float], t_s: float) -> Leg:
    p = (float(point[0]), float(point[1]), float(point[2]))
    return Leg(p, p, 1.0, t_s)


def _leg(start: Vec3, end: Vec3, speed_m_s: float, t_s: float) -> Leg:
    return Leg(start, (float(end[0]), float(end[1]), float(end[2])), max(float(speed_m_s), 1e-3), t_s)


# --- state --------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ExecState:
    """The executor's whole state; seq, jump counters, speed and started/done survive actions (pause)."""

    phase: Phase = Phase.IDLE
    action: Action = Action.MISSION
    seq: int = 0  # current mission item (MISSION_CURRENT.seq)
    leg: Leg | None = None  # what the reference follows now (a zero-length leg when holding)
    psi_rad: float = 0.0
    speed_m_s: float | None = None  # DO_CHANGE_SPEED override; None ⇒ MPC_XY_CRUISE
    until_s: float | None = None  # end of HOLD / DELAY; None ⇒ forever
    jumps_left: tuple[tuple[int, int], ...] = ()  # DO_JUMP seq → repeats left (-1 forever)
    auto_takeoff: bool = False  # the TAKEOFF phase was inserted before item ``seq``
    airborne: bool = (
        False  # taken off (set by a completed takeoff or when engaged in the air), cleared on landing
    )
    mission_started: bool = False
    mission_done: bool = False
    last_step_s: float = -math.inf

    def jumps(self) -> dict[int, int]:
        return dict(self.jumps_left)


# --- frames -------------------------------------------------------------------------------------------------


def global_to_ned(vehicle: VehicleView, frame: int, lat_deg: float, lon_deg: float, alt_m: float) -> Vec3:
    """NED of a global point: AMSL frames as is, relative-alt / terrain frames above the home altitude."""
    north, east, _ = geodetic_to_ned(vehicle.origin, lat_deg, lon_deg, vehicle.origin.alt_amsl_m)
    if frame in AMSL_FRAMES:
        return north, east, vehicle.origin.alt_amsl_m - alt_m
    return north, east, float(vehicle.home_ned_m[2]) - alt_m


def item_position_ned(item: MissionItem, vehicle: VehicleView) -> Vec3:
    """NED target of a positional item (lat/lon/alt as the item's frame defines them)."""
    return global_to_ned(vehicle, item.frame, item.lat_deg, item.lon_deg, item.z)


def _altitude_down(item: MissionItem, vehicle: VehicleView, alt_m: float) -> float:
    if item.frame in AMSL_FRAMES:
        return vehicle.origin.alt_amsl_m - alt_m
    return float(vehicle.home_ned_m[2]) - alt_m


def _home_amsl_m(vehicle: VehicleView) -> float:
    return vehicle.origin.alt_amsl_m - float(vehicle.home_ned_m[2])


# --- helpers ------------------------------------------------------------------------------------------------


def _items(plan: Plan | Sequence[MissionItem] | None) -> Sequence[MissionItem]:
    if plan is None:
        return ()
    if isinstance(plan, Plan):
        return plan.items
    return plan


def _vec(p: Sequence[float]) -> Vec3:
    return float(p[0]), float(p[1]), float(p[2])


def _inside(vehicle: VehicleView, target: Vec3, radius_m: float, alt_radius_m: float) -> bool:
    p = vehicle.p_ned_m
    dn, de, dd = float(p[0]) - target[0], float(p[1]) - target[1], float(p[2]) - target[2]
    return dn * dn + de * de <= radius_m * radius_m and abs(dd) <= alt_radius_m


def _speed(state: ExecState, params: MissionParams) -> float:
    return state.speed_m_s if state.speed_m_s is not None else params.cruise_speed_m_s


def _radius(item: MissionItem | None, params: MissionParams) -> float:
    if item is not None and item.command == mavlink.MAV_CMD_NAV_WAYPOINT and item.param2 > 0.0:
        return item.param2
    return params.acc_radius_m


def _ref_point(state: ExecState | None, now_s: float, vehicle: VehicleView) -> Vec3:
    """Where a new leg starts: the current reference (P_d stays continuous), else the vehicle's position."""
    if state is None or state.leg is None or vehicle.landed:
        return _vec(vehicle.p_ned_m)
    return state.leg.point(now_s)


def _event_time(state: ExecState, cond_s: float, now_s: float) -> float:
    """When a condition met at this step became true: not before the previous step, not after now."""
    return min(now_s, max(cond_s, state.last_step_s))


def _yaw(item: MissionItem, psi_rad: float) -> float:
    return math.radians(item.param4) if math.isfinite(item.param4) else psi_rad


def _descent(start: Vec3, t_s: float, params: MissionParams) -> Leg:
    return _leg(start, (start[0], start[1], start[2] + DESCENT_LENGTH_M), params.land_speed_m_s, t_s)


def _land_state(
    state: ExecState,
    start: Vec3,
    t_s: float,
    vehicle: VehicleView,
    params: MissionParams,
    target_ne: tuple[float, float] | None,
) -> ExecState:
    if target_ne is not None and math.hypot(target_ne[0] - start[0], target_ne[1] - start[1]) > 0.01:
        end = (target_ne[0], target_ne[1], start[2])
        return replace(
            state, phase=Phase.LAND_APPROACH, leg=_leg(start, end, _speed(state, params), t_s), until_s=None
        )
    return replace(state, phase=Phase.LAND, leg=_descent(start, t_s, params), until_s=None)


def _rtl_destination(vehicle: VehicleView) -> Vec3:
    """Where a return goes: ``vehicle.return_ned_m`` (a rally point) or home, at the home altitude (flat world)."""
    home = _vec(vehicle.home_ned_m)
    dest = vehicle.return_ned_m
    return home if dest is None else (float(dest[0]), float(dest[1]), home[2])


def _rtl_state(
    state: ExecState, start: Vec3, t_s: float, vehicle: VehicleView, params: MissionParams
) -> ExecState:
    home = _rtl_destination(vehicle)
    rtl_down = home[2] - params.rtl_alt_m
    far = math.hypot(home[0] - start[0], home[1] - start[1]) > params.acc_radius_m
    if far and start[2] > rtl_down:  # lower than the return altitude: climb first
        end = (start[0], start[1], rtl_down)
        return replace(
            state, phase=Phase.RTL_CLIMB, leg=_leg(start, end, params.takeoff_speed_m_s, t_s), until_s=None
        )
    return _rtl_return(state, start, t_s, vehicle, params)


def _rtl_return(
    state: ExecState, start: Vec3, t_s: float, vehicle: VehicleView, params: MissionParams
) -> ExecState:
    home = _rtl_destination(vehicle)
    end = (home[0], home[1], start[2])
    return replace(
        state, phase=Phase.RTL_RETURN, leg=_leg(start, end, _speed(state, params), t_s), until_s=None
    )


def _is_home_placeholder(item: MissionItem, vehicle: VehicleView, params: MissionParams) -> bool:
    """ArduPilot's home at seq 0 (MAVProxy ``wp load`` uploads it): a waypoint not above the home altitude."""
    target_down = item_position_ned(item, vehicle)[2]
    return target_down >= float(vehicle.home_ned_m[2]) - params.alt_acc_radius_m


def _takeoff_leg(start: Vec3, target_down_m: float, airborne: bool, t_s: float, params: MissionParams) -> Leg:
    if airborne:
        target_down_m = min(target_down_m, start[2])  # already higher in the air: reached at once
    return _leg(start, (start[0], start[1], target_down_m), params.takeoff_speed_m_s, t_s)


# --- item sequencing ----------------------------------------------------------------------------------------


def _start_item(state: ExecState, seq: int, point: Vec3, t_s: float, events: list) -> ExecState:
    if seq != state.seq:
        events.append(CurrentChanged(seq))
    return replace(
        state, phase=Phase.START_ITEM, seq=seq, leg=_hold(point, t_s), until_s=None, auto_takeoff=False
    )


def _finish_item(
    state: ExecState, items: Sequence[MissionItem], point: Vec3, t_s: float, events: list
) -> ExecState:
    """The current item is done: next item, hold (autocontinue = 0), or COMPLETE after the last."""
    item = items[state.seq] if state.seq < len(items) else None
    if item is not None and item.autocontinue == 0:
        return replace(state, phase=Phase.LOITER, leg=_hold(point, t_s), until_s=None)
    nxt = state.seq + 1
    if nxt >= len(items):
        events.append(MissionComplete())
        return replace(state, phase=Phase.COMPLETE, leg=_hold(point, t_s), until_s=None, mission_done=True)
    return _start_item(state, nxt, point, t_s, events)


def _dispatch(
    state: ExecState, vehicle: VehicleView, items: Sequence[MissionItem], params: MissionParams, events: list
) -> ExecState:
    """Begin item ``state.seq`` at the START_ITEM hold point / time."""
    start, t_s = state.leg.end_ned_m, state.leg.t0_s
    seq = state.seq
    if seq >= len(items):
        events.append(MissionComplete())
        return replace(state, phase=Phase.COMPLETE, seq=max(len(items) - 1, 0), mission_done=True)
    item = items[seq]
    cmd = item.command
    home_down = float(vehicle.home_ned_m[2])
    if cmd in (
        mavlink.MAV_CMD_NAV_WAYPOINT,
        mavlink.MAV_CMD_NAV_LOITER_TIME,
        mavlink.MAV_CMD_NAV_LOITER_UNLIM,
    ):
        if seq == 0 and cmd == mavlink.MAV_CMD_NAV_WAYPOINT and _is_home_placeholder(item, vehicle, params):
            events.append(ItemSkipped(seq, cmd))
            events.append(ItemReached(seq))
            return _finish_item(state, items, start, t_s, events)
        if not state.airborne:  # MAVSDK-style mission, no takeoff item: PX4 climbs to MIS_TAKEOFF_ALT first
            leg = _takeoff_leg(start, home_down - params.takeoff_alt_m, False, t_s, params)
            return replace(state, phase=Phase.TAKEOFF, leg=leg, auto_takeoff=True)
        target = item_position_ned(item, vehicle)
        return replace(
            state,
            phase=Phase.LEG,
            leg=_leg(start, target, _speed(state, params), t_s),
            psi_rad=_yaw(item, state.psi_rad),
        )
    if cmd == mavlink.MAV_CMD_NAV_TAKEOFF:
        if math.isfinite(item.z) and item.z != 0.0:
            target_down = _altitude_down(item, vehicle, item.z)
        else:
            target_down = home_down - params.takeoff_alt_m
        return replace(
            state,
            phase=Phase.TAKEOFF,
            leg=_takeoff_leg(start, target_down, state.airborne, t_s, params),
            psi_rad=_yaw(item, state.psi_rad),
        )
    if cmd == mavlink.MAV_CMD_NAV_LAND:
        target_ne = item_position_ned(item, vehicle)[:2] if item.has_position else None
        return replace(
            _land_state(state, start, t_s, vehicle, params, target_ne), psi_rad=_yaw(item, state.psi_rad)
        )
    if cmd == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH:
        return _rtl_state(state, start, t_s, vehicle, params)
    if cmd in (mavlink.MAV_CMD_NAV_DELAY, mavlink.MAV_CMD_CONDITION_DELAY):
        delay_s = item.param1 if math.isfinite(item.param1) and item.param1 > 0 else 0.0
        return replace(state, phase=Phase.DELAY, until_s=t_s + delay_s)
    # instantaneous items
    if cmd == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        speed = item.param2
        if speed == -2.0:
            state = replace(state, speed_m_s=None)
        elif math.isfinite(speed) and speed > 0.0:
            state = replace(state, speed_m_s=speed)
    elif cmd == mavlink.MAV_CMD_DO_JUMP:
        jumps = state.jumps()
        repeat = int(item.param2) if math.isfinite(item.param2) else 0
        target = int(item.param1) if math.isfinite(item.param1) else -1
        left = jumps.get(seq, repeat)
        if left != 0 and 0 <= target < len(items) and target != seq:
            jumps[seq] = left - 1 if left > 0 else -1
            events.append(ItemReached(seq))
            state = replace(state, jumps_left=tuple(sorted(jumps.items())))
            return _start_item(state, target, start, t_s, events)
        jumps[seq] = 0
        state = replace(state, jumps_left=tuple(sorted(jumps.items())))
    elif cmd == mavlink.MAV_CMD_DO_SET_HOME:
        use_current = item.param1 == 1.0 or not item.has_position
        if use_current:
            lat, lon, alt = ned_to_geodetic(vehicle.origin, *_vec(vehicle.p_ned_m))
        else:
            lat, lon = item.lat_deg, item.lon_deg
            alt = item.z if item.frame in AMSL_FRAMES else _home_amsl_m(vehicle) + item.z
        events.append(HomeRequested(use_current, lat, lon, alt))
    else:  # camera / gimbal / ROI, or anything not flown
        events.append(ItemSkipped(seq, cmd))
        if cmd not in SKIPPED_COMMANDS:
            events.append(MissionError(f"Item {seq}: command {cmd} not executed"))
    events.append(ItemReached(seq))
    return _finish_item(state, items, start, t_s, events)


def _transition(
    now_s: float,
    vehicle: VehicleView,
    items: Sequence[MissionItem],
    state: ExecState,
    params: MissionParams,
    events: list,
) -> ExecState | None:
    """The next state if the current phase has ended at ``now_s``, else None."""
    phase = state.phase
    leg = state.leg
    if phase == Phase.START_ITEM:
        return _dispatch(state, vehicle, items, params, events)
    if phase in (Phase.IDLE, Phase.LOITER, Phase.COMPLETE, Phase.LANDED) or leg is None:
        return None
    item = items[state.seq] if state.action == Action.MISSION and state.seq < len(items) else None
    if phase in (Phase.HOLD, Phase.DELAY):
        if state.until_s is None or now_s < state.until_s:
            return None
        t_s = _event_time(state, state.until_s, now_s)
        if phase == Phase.DELAY:
            events.append(ItemReached(state.seq))
        return _finish_item(state, items, leg.end_ned_m, t_s, events)
    if phase == Phase.LAND:
        if not vehicle.landed:
            return None
        events.append(Landed())
        here = _vec(vehicle.p_ned_m)
        done = replace(state, phase=Phase.LANDED, leg=_hold(here, now_s), until_s=None, airborne=False)
        if state.action == Action.MISSION:
            events.append(ItemReached(state.seq))
            events.append(MissionComplete())
            return replace(done, mission_done=True)
        events.append(ActionComplete(state.action))
        return done
    # phases that end when the reference has arrived and the vehicle is inside the acceptance radius
    if not leg.arrived(now_s):
        return None
    radius = _radius(item if phase == Phase.LEG else None, params)
    if not _inside(vehicle, leg.end_ned_m, radius, params.alt_acc_radius_m):
        return None
    t_s = _event_time(state, leg.arrival_s, now_s)
    end = leg.end_ned_m
    if phase == Phase.TAKEOFF:
        state = replace(state, airborne=True)
    if phase == Phase.RTL_CLIMB:
        return _rtl_return(state, end, t_s, vehicle, params)
    if phase in (Phase.RTL_RETURN, Phase.LAND_APPROACH):
        return replace(state, phase=Phase.LAND, leg=_descent(end, t_s, params))
    if state.action != Action.MISSION:  # standalone takeoff / reposition reached: hold there
        events.append(ActionComplete(state.action))
        return replace(state, phase=Phase.HOLD, leg=_hold(end, t_s), until_s=None)
    if phase == Phase.TAKEOFF and state.auto_takeoff:
        return replace(state, phase=Phase.START_ITEM, leg=_hold(end, t_s), auto_takeoff=False)
    events.append(ItemReached(state.seq))
    if phase == Phase.LEG and item is not None:
        if item.command == mavlink.MAV_CMD_NAV_LOITER_UNLIM:
            return replace(state, phase=Phase.LOITER, leg=_hold(end, t_s))
        hold_s = item.param1 if math.isfinite(item.param1) and item.param1 > 0 else 0.0
        if hold_s > 0.0:
            return replace(state, phase=Phase.HOLD, leg=_hold(end, t_s), until_s=t_s + hold_s)
    return _finish_item(state, items, end, t_s, events)


def _settle(
    now_s: float,
    vehicle: VehicleView,
    items: Sequence[MissionItem],
    state: ExecState,
    params: MissionParams,
    events: list,
) -> ExecState:
    """Apply transitions until the phase holds at ``now_s`` (DO items, zero-length legs may chain)."""
    budget = 2 * len(items) + 16
    while budget > 0:
        nxt = _transition(now_s, vehicle, items, state, params, events)
        if nxt is None:
            return state
        state = nxt
        budget -= 1
    events.append(MissionError("Mission makes no progress (DO_JUMP loop?): holding"))
    point = state.leg.point(now_s) if state.leg is not None else _vec(vehicle.p_ned_m)
    return replace(state, phase=Phase.HOLD, action=Action.HOLD, leg=_hold(point, now_s), until_s=None)


def _setpoint(now_s: float, vehicle: VehicleView, state: ExecState) -> Setpoint:
    if state.leg is None:
        p = _vec(vehicle.p_ned_m)
        v = (0.0, 0.0, 0.0)
    else:
        p = state.leg.point(now_s)
        v = state.leg.velocity(now_s)
    phase = state.phase
    descending = phase is Phase.LAND
    if descending:
        floor_down = max(float(vehicle.home_ned_m[2]), float(vehicle.p_ned_m[2])) + LAND_REF_BELOW_M
        if p[2] > floor_down:
            p = (p[0], p[1], floor_down)
            v = (0.0, 0.0, 0.0)
    # positional: the field order of Setpoint (this runs every control step; keywords cost ~0.6 µs)
    return Setpoint(np.array(p), state.psi_rad, phase, phase is Phase.LANDED, descending, np.array(v))


# --- public API ---------------------------------------------------------------------------------------------


def step(
    now_s: float,
    vehicle: VehicleView,
    plan: Plan | Sequence[MissionItem] | None,
    state: ExecState,
    params: MissionParams = DEFAULT_PARAMS,
) -> tuple[Setpoint, ExecState, list[ExecEvent]]:
    """One executor step at ``now_s``: the reference to track, the new state and what happened."""
    items = _items(plan)
    events: list[ExecEvent] = []
    state = _stamped(_settle(now_s, vehicle, items, state, params, events), now_s)
    return _setpoint(now_s, vehicle, state), state, events


def _stamped(state: ExecState, now_s: float) -> ExecState:
    """``replace(state, last_step_s=now_s)`` without dataclasses.replace's per-field work (it ran every control
    step): a copy of the frozen instance's fields with the one changed."""
    new = object.__new__(ExecState)
    fields = new.__dict__
    fields.update(state.__dict__)
    fields["last_step_s"] = now_s
    return new


def start_mission(
    now_s: float,
    vehicle: VehicleView,
    plan: Plan | Sequence[MissionItem],
    params: MissionParams = DEFAULT_PARAMS,
    state: ExecState | None = None,
    seq: int | None = None,
) -> tuple[ExecState, list[ExecEvent]]:
    """Engage the mission (AUTO.MISSION, MISSION_START p1): resume at ``state.seq``, or start at ``seq``.

    A finished mission (or none started) starts again at the plan's current item with fresh jump counters. The
    first leg starts from the current reference (or the vehicle's position on the ground). An empty plan gives
    a hold and :class:`MissionError`: the vehicle should have refused the mode (PX4 denies AUTO.MISSION
    without one).
    """
    items = _items(plan)
    events: list[ExecEvent] = []
    base = state or ExecState(psi_rad=float(vehicle.psi_rad))
    start = _ref_point(state, now_s, vehicle)
    if not items:
        events.append(MissionError("No mission to fly"))
        return hold_here(now_s, vehicle, state), events
    fresh = state is None or base.mission_done
    if seq is None:
        seq = _plan_current(plan) if fresh else min(base.seq, len(items) - 1)
    if fresh:
        base = replace(base, jumps_left=())
    base = replace(
        base,
        action=Action.MISSION,
        mission_started=True,
        mission_done=False,
        last_step_s=now_s,
        seq=seq,
        airborne=not vehicle.landed,
    )
    events.append(CurrentChanged(seq))
    state = replace(base, phase=Phase.START_ITEM, leg=_hold(start, now_s), until_s=None, auto_takeoff=False)
    state = _settle(now_s, vehicle, items, state, params, events)
    return state, events


def _plan_current(plan: Plan | Sequence[MissionItem]) -> int:
    if isinstance(plan, Plan):
        return plan.current_seq
    for item in plan:
        if item.current:
            return item.seq
    return 0


def set_current(
    now_s: float,
    vehicle: VehicleView,
    plan: Plan | Sequence[MissionItem],
    state: ExecState,
    seq: int,
    params: MissionParams = DEFAULT_PARAMS,
    reset_jumps: bool = False,
) -> tuple[ExecState, list[ExecEvent]]:
    """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT (p1 seq, p2 reset): fly to ``seq`` if running.

    Raises ValueError for a seq outside the plan (the caller answers DENIED / STATUSTEXT). Not running, or
    landed after the mission: only the current item changes (a COMPLETE mission becomes startable again).
    """
    items = _items(plan)
    if not 0 <= seq < len(items):
        raise ValueError(f"mission item {seq} does not exist (plan has {len(items)})")
    if reset_jumps:
        state = replace(state, jumps_left=())
    running = state.action == Action.MISSION and state.phase not in (Phase.IDLE, Phase.LANDED)
    if not running:
        return replace(state, seq=seq, mission_done=False), [CurrentChanged(seq)]
    state = replace(state, mission_done=False)
    return start_mission(now_s, vehicle, plan, params, state, seq=seq)


def replace_plan(
    now_s: float,
    vehicle: VehicleView,
    plan: Plan | Sequence[MissionItem],
    state: ExecState,
    params: MissionParams = DEFAULT_PARAMS,
) -> tuple[ExecState, list[ExecEvent]]:
    """A new mission was accepted (or the mission cleared): PX4-like, continue at the new plan's current item.

    Running in the air: fly on from the current reference to the new current item; an empty plan ⇒ hold.
    Otherwise (not started, paused, on the ground): the new plan starts not-started at its current item.
    Jump counters and the DO_CHANGE_SPEED speed reset with the plan.
    """
    items = _items(plan)
    seq = _plan_current(plan) if items else 0
    running = state.action == Action.MISSION and state.phase not in (Phase.IDLE, Phase.LANDED)
    base = replace(state, jumps_left=(), speed_m_s=None, mission_done=False, mission_started=False, seq=seq)
    if not running:
        return base, [CurrentChanged(seq)]
    if not items:
        return hold_here(now_s, vehicle, base), [CurrentChanged(0)]
    return start_mission(now_s, vehicle, plan, params, base, seq=seq)


def hold_here(now_s: float, vehicle: VehicleView, state: ExecState | None = None) -> ExecState:
    """Hold (AUTO.LOITER, pause): stop the reference where it is; mission progress is kept for a resume."""
    base = state or ExecState(psi_rad=float(vehicle.psi_rad))
    point = _ref_point(state, now_s, vehicle)
    return replace(
        base,
        phase=Phase.HOLD,
        action=Action.HOLD,
        leg=_hold(point, now_s),
        until_s=None,
        last_step_s=now_s,
        airborne=not vehicle.landed,
    )


def takeoff_setpoints(
    now_s: float,
    vehicle: VehicleView,
    params: MissionParams = DEFAULT_PARAMS,
    altitude_m: float | None = None,
    state: ExecState | None = None,
) -> ExecState:
    """Standalone takeoff (MAV_CMD_NAV_TAKEOFF, AUTO.TAKEOFF): climb vertically to ``altitude_m`` above home.

    None/NaN/0 ⇒ MIS_TAKEOFF_ALT. Step the returned state; :class:`ActionComplete(TAKEOFF)` when there, then
    hold.
    """
    base = state or ExecState(psi_rad=float(vehicle.psi_rad))
    alt = (
        altitude_m
        if altitude_m is not None and math.isfinite(altitude_m) and altitude_m > 0
        else params.takeoff_alt_m
    )
    start = _ref_point(state, now_s, vehicle)
    leg = _takeoff_leg(start, float(vehicle.home_ned_m[2]) - alt, not vehicle.landed, now_s, params)
    return replace(
        base,
        phase=Phase.TAKEOFF,
        action=Action.TAKEOFF,
        leg=leg,
        until_s=None,
        last_step_s=now_s,
        airborne=not vehicle.landed,
    )


def land_here(
    now_s: float, vehicle: VehicleView, params: MissionParams = DEFAULT_PARAMS, state: ExecState | None = None
) -> ExecState:
    """Standalone land (MAV_CMD_NAV_LAND with NaN lat/lon, AUTO.LAND): descend where the reference is."""
    base = state or ExecState(psi_rad=float(vehicle.psi_rad))
    start = _ref_point(state, now_s, vehicle)
    return replace(
        base,
        phase=Phase.LAND,
        action=Action.LAND,
        leg=_descent(start, now_s, params),
        until_s=None,
        last_step_s=now_s,
        airborne=not vehicle.landed,
    )


def rtl(
    now_s: float, vehicle: VehicleView, params: MissionParams = DEFAULT_PARAMS, state: ExecState | None = None
) -> ExecState:
    """Standalone return (AUTO.RTL): climb to RTL_RETURN_ALT if lower, fly home, land."""
    base = state or ExecState(psi_rad=float(vehicle.psi_rad))
    start = _ref_point(state, now_s, vehicle)
    base = replace(base, action=Action.RTL, last_step_s=now_s, airborne=not vehicle.landed)
    return _rtl_state(base, start, now_s, vehicle, params)


def reposition_to(
    now_s: float,
    vehicle: VehicleView,
    target_ned_m: Sequence[float],
    speed_m_s: float | None = None,
    params: MissionParams = DEFAULT_PARAMS,
    state: ExecState | None = None,
    psi_rad: float | None = None,
) -> ExecState:
    """DO_REPOSITION / goto: constant-speed leg to ``target_ned_m``, then hold; NaN components kept.

    ``speed_m_s`` None/NaN/≤0 ⇒ the current mission speed (DO_REPOSITION p1 = −1 / NaN); ``psi_rad`` None/NaN
    keeps ψ_d.
    """
    base = state or ExecState(psi_rad=float(vehicle.psi_rad))
    start = _ref_point(state, now_s, vehicle)
    end = tuple(float(t) if math.isfinite(float(t)) else s for t, s in zip(target_ned_m, start, strict=True))
    speed = (
        speed_m_s
        if speed_m_s is not None and math.isfinite(speed_m_s) and speed_m_s > 0
        else _speed(base, params)
    )
    psi = psi_rad if psi_rad is not None and math.isfinite(psi_rad) else base.psi_rad
    return replace(
        base,
        phase=Phase.LEG,
        action=Action.REPOSITION,
        leg=_leg(start, end, speed, now_s),
        psi_rad=psi,
        until_s=None,
        last_step_s=now_s,
        airborne=not vehicle.landed,
    )


def change_speed(
    now_s: float, state: ExecState, speed_m_s: float, params: MissionParams = DEFAULT_PARAMS
) -> ExecState:
    """DO_CHANGE_SPEED in flight (param2): > 0 sets, −2 default, −1/NaN no change; the leg re-bases now."""
    if speed_m_s == -2.0:
        new = None
    elif math.isfinite(speed_m_s) and speed_m_s > 0.0:
        new = float(speed_m_s)
    else:
        return state
    state = replace(state, speed_m_s=new)
    if state.phase in (Phase.LEG, Phase.RTL_RETURN, Phase.LAND_APPROACH) and state.leg is not None:
        leg = state.leg
        speed = new if new is not None else params.cruise_speed_m_s
        state = replace(state, leg=_leg(leg.point(now_s), leg.end_ned_m, speed, now_s))
    return state


def mission_state(
    plan: Plan | Sequence[MissionItem] | None, state: ExecState | None, in_mission_mode: bool
) -> int:
    """MISSION_CURRENT.mission_state; MAVSDK's is_mission_finished needs COMPLETE at the end
    (docs/mavlink.md#progress-reporting)."""
    if not _items(plan):
        return mavlink.MISSION_STATE_NO_MISSION
    if state is None or not state.mission_started:
        return mavlink.MISSION_STATE_NOT_STARTED
    if state.mission_done:
        return mavlink.MISSION_STATE_COMPLETE
    if state.action == Action.MISSION and in_mission_mode:
        return mavlink.MISSION_STATE_ACTIVE
    return mavlink.MISSION_STATE_PAUSED


__all__ = [
    "Action",
    "ActionComplete",
    "CurrentChanged",
    "DEFAULT_PARAMS",
    "ExecEvent",
    "ExecState",
    "HomeRequested",
    "ItemReached",
    "ItemSkipped",
    "Landed",
    "Leg",
    "MissionComplete",
    "MissionError",
    "MissionParams",
    "PARAM_NAMES",
    "Phase",
    "Setpoint",
    "VehicleView",
    "change_speed",
    "global_to_ned",
    "hold_here",
    "item_position_ned",
    "land_here",
    "mission_state",
    "replace_plan",
    "reposition_to",
    "rtl",
    "set_current",
    "start_mission",
    "step",
    "takeoff_setpoints",
]
