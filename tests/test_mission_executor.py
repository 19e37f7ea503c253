"""Mission executor with explicit times and fake vehicles; oracles are closed-form leg positions and Eq.
(56)."""

import math
from dataclasses import FrozenInstanceError, replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.mission import executor as ex
from autopilot.mission.executor import (
    Action,
    ActionComplete,
    CurrentChanged,
    ItemReached,
    ItemSkipped,
    Landed,
    Leg,
    MissionComplete,
    MissionError,
    MissionParams,
    Phase,
    VehicleView,
)
from autopilot.mission.files import rectangle_mission
from autopilot.mission.plan import MissionItem, make_plan
from autopilot.trajectories import case1_ned, case2_ned
from quadsil_common.geo import Origin, ned_to_geodetic
from quadsil_common.mav import mavlink

ORIGIN = Origin()
REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
PARAMS = MissionParams(
    takeoff_alt_m=2.5,
    acc_radius_m=1.0,
    alt_acc_radius_m=0.5,
    cruise_speed_m_s=0.5,
    takeoff_speed_m_s=1.0,
    land_speed_m_s=0.5,
    rtl_alt_m=10.0,
)
DT_S = 0.02


def view(p, landed=False, home=(0.0, 0.0, 0.0), psi=0.0):
    return VehicleView(
        p_ned_m=np.asarray(p, dtype=float),
        v_ned_m_s=np.zeros(3),
        psi_rad=psi,
        landed=landed,
        home_ned_m=home,
        origin=ORIGIN,
    )


def wp(seq, north_m, east_m, alt_m, command=mavlink.MAV_CMD_NAV_WAYPOINT, **kw):
    lat, lon, _ = ned_to_geodetic(ORIGIN, north_m, east_m, 0.0)
    d = dict(
        seq=seq,
        frame=REL,
        command=command,
        current=1 if seq == 0 else 0,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=math.nan,
        x=round(lat * 1e7),
        y=round(lon * 1e7),
        z=alt_m,
    )
    d.update(kw)
    return MissionItem(**d)


def cmd(seq, command, *params, frame=mavlink.MAV_FRAME_MISSION):
    p = list(params) + [0.0] * (4 - len(params))
    return MissionItem(
        seq=seq, frame=frame, command=command, param1=p[0], param2=p[1], param3=p[2], param4=p[3]
    )


class PerfectVehicle:
    """Sits exactly on the previous step's reference (one step of lag), on a flat ground at down = 0."""

    def __init__(self, p=(0.0, 0.0, 0.0)):
        self.p = np.asarray(p, dtype=float)

    @property
    def landed(self):
        return self.p[2] >= -1e-9

    def view(self):
        return view(self.p, self.landed)

    def follow(self, sp):
        self.p = sp.p_ned_m.copy()
        self.p[2] = min(self.p[2], 0.0)  # the ground stops it


def fly(plan, vehicle, t_end_s, state=None, t0_s=0.0, params=PARAMS, start=True):
    """Run the executor at 1/DT_S Hz; returns (state, [(t, setpoint)], [(t, event)])."""
    events = []
    if start:
        state, evs = ex.start_mission(t0_s, vehicle.view(), plan, params, state)
        events += [(t0_s, e) for e in evs]
    log = []
    k = 0
    while True:
        k += 1
        t = t0_s + k * DT_S
        if t > t_end_s + 1e-9:
            break
        sp, state, evs = ex.step(t, vehicle.view(), plan, state, params)
        events += [(t, e) for e in evs]
        log.append((t, sp))
        vehicle.follow(sp)
    return state, log, events


def of_type(events, cls):
    return [(t, e) for t, e in events if isinstance(e, cls)]


# --- the leg primitive --------------------------------------------------------------------------------------


def test_leg_position_is_start_plus_speed_times_time_along_direction():
    start, end = (1.0, 2.0, -10.0), (13.0, 18.0, -10.0)  # 20 m long
    leg = Leg(start, end, 0.5, 3.0)
    direction = np.subtract(end, start) / 20.0
    for t in np.linspace(0.0, 40.0, 81):
        assert np.allclose(leg.point(3.0 + t), np.add(start, 0.5 * t * direction), atol=1e-12)
        assert np.allclose(leg.velocity(3.0 + t), 0.5 * direction if t < 40.0 else 0.0)
    assert leg.arrival_s == pytest.approx(43.0)
    assert leg.point(100.0) == end and leg.point(0.0) == start


def test_executor_reference_moves_at_mission_speed_on_a_leg():
    p0 = (0.0, 0.0, -10.0)
    plan = [wp(0, 20.0, 0.0, 10.0)]
    state, _ = ex.start_mission(5.0, view(p0), plan, PARAMS)
    assert state.phase == Phase.LEG
    target = ex.item_position_ned(plan[0], view(p0))
    direction = np.subtract(target, p0) / math.dist(target, p0)
    for t in (0.0, 1.0, 7.5, 20.0, 39.9):
        sp, state, _ = ex.step(
            5.0 + t, view(p0), plan, state, PARAMS
        )  # vehicle left behind: no effect on P_d
        assert np.allclose(sp.p_ned_m, np.add(p0, 0.5 * t * direction), atol=1e-9)
        assert np.allclose(sp.v_ned_m_s, 0.5 * direction)


# --- reached = reference arrived AND vehicle inside ---------------------------------------------------------


def test_waypoint_reached_only_when_reference_arrived_and_vehicle_within_radius():
    p0 = (0.0, 0.0, -10.0)
    plan = [wp(0, 10.0, 0.0, 10.0, param2=2.0), wp(1, 20.0, 0.0, 10.0)]
    target = ex.item_position_ned(plan[0], view(p0))
    state, _ = ex.start_mission(0.0, view(p0), plan, PARAMS)
    # vehicle already at the target while the reference is still on its way: not reached
    _, state, evs = ex.step(10.0, view(target), plan, state, PARAMS)
    assert evs == []
    # reference has arrived (t = 20 s), vehicle 3 m short (radius 2 m from param2): not reached, P_d waits
    short = (target[0] - 3.0, target[1], target[2])
    sp, state, evs = ex.step(25.0, view(short), plan, state, PARAMS)
    assert evs == [] and np.allclose(sp.p_ned_m, target)
    # vehicle inside 2 m (but outside NAV_ACC_RAD = 1 m): reached, next leg starts now
    near = (target[0] - 1.5, target[1], target[2])
    sp, state, evs = ex.step(26.0, view(near), plan, state, PARAMS)
    assert evs == [ItemReached(0), CurrentChanged(1)]
    assert state.leg.t0_s == pytest.approx(
        25.0
    )  # not before the previous step: the vehicle was not inside then
    # vertical acceptance: right above but 1 m higher than NAV_MC_ALT_RAD = 0.5 m allows
    target1 = ex.item_position_ned(plan[1], view(p0))
    _, state, evs = ex.step(60.0, view((target1[0], target1[1], target1[2] - 1.0)), plan, state, PARAMS)
    assert evs == []
    _, state, evs = ex.step(61.0, view(target1), plan, state, PARAMS)
    assert evs == [ItemReached(1), MissionComplete()]
    assert state.phase == Phase.COMPLETE


# --- whole rectangular missions -----------------------------------------------------------------------------


@pytest.mark.parametrize("case, eq", [("case2", case2_ned), ("case1", case1_ned)])
def test_rectangle_mission_flown_by_perfect_vehicle(case, eq):
    altitude_m = 10.0
    plan = make_plan(mavlink.MAV_MISSION_TYPE_MISSION, rectangle_mission(case, altitude_m=altitude_m))
    vehicle = PerfectVehicle()
    state, log, events = fly(plan, vehicle, 200.0)
    reached = [e.seq for _, e in of_type(events, ItemReached)]
    assert reached == list(range(len(plan)))  # exactly once each, in order, incl. the LAND item
    assert len(of_type(events, MissionComplete)) == 1 and len(of_type(events, Landed)) == 1
    assert [e.seq for _, e in of_type(events, CurrentChanged)] == list(range(len(plan)))
    assert state.phase == Phase.LANDED and log[-1][1].want_landed
    assert ex.mission_state(plan, state, True) == mavlink.MISSION_STATE_COMPLETE
    # takeoff: 10 m at MPC_TKO_SPEED 1 m/s ⇒ the square starts at t = 10 s and is Eq. (56) from there on
    t_takeoff = [t for t, e in of_type(events, ItemReached) if e.seq == 1][0]
    assert t_takeoff == pytest.approx(10.0, abs=DT_S + 1e-9)
    t0 = 10.0
    start = np.array([0.0, 0.0, -altitude_m])
    for t, sp in log:
        tau = t - t0
        if 0.0 <= tau <= 160.0:
            p_eq, psi_eq = eq(tau)
            assert np.allclose(sp.p_ned_m, start + p_eq, atol=0.02), (
                t,
                sp.p_ned_m,
                start + p_eq,
            )  # degE7 ≈ 1 cm
            assert sp.psi_rad == psi_eq == 0.0
    t_corner = [t for t, e in of_type(events, ItemReached) if e.seq >= 2]
    assert np.allclose(np.diff(t_corner[:4]), 40.0, atol=DT_S + 1e-9)  # each 20 m side at 0.5 m/s
    # landing: 10 m at 0.5 m/s after the last corner
    t_landed = of_type(events, Landed)[0][0]
    assert t_landed == pytest.approx(t0 + 160.0 + 20.0, abs=2 * DT_S)
    assert np.allclose(vehicle.p, [0.0, 0.0, 0.0], atol=0.02)


def test_mission_without_takeoff_item_auto_takes_off_to_mis_takeoff_alt():
    plan = [wp(0, 5.0, 0.0, 5.0), wp(1, 5.0, 5.0, 5.0)]
    vehicle = PerfectVehicle()
    state, _ = ex.start_mission(0.0, vehicle.view(), plan, PARAMS)
    assert state.phase == Phase.TAKEOFF and state.auto_takeoff
    assert state.leg.end_ned_m == (0.0, 0.0, -PARAMS.takeoff_alt_m)
    state, log, events = fly(plan, vehicle, 80.0, state=state, start=False)
    reached = [(round(t, 2), e.seq) for t, e in of_type(events, ItemReached)]
    assert [s for _, s in reached] == [0, 1]  # no extra ItemReached for the inserted climb
    # 2.5 m at 1 m/s, then sqrt(5² + 2.5²) m at 0.5 m/s
    assert reached[0][0] == pytest.approx(2.5 + math.hypot(5.0, 2.5) / 0.5, abs=0.05)
    assert state.phase == Phase.COMPLETE and of_type(events, MissionComplete)
    assert np.allclose(vehicle.p, ex.item_position_ned(plan[1], vehicle.view()), atol=0.02)


# --- takeoff / land / RTL / delay / loiter timing -----------------------------------------------------------


def test_standalone_takeoff_timing_then_hold():
    vehicle = PerfectVehicle()
    state = ex.takeoff_setpoints(0.0, vehicle.view(), PARAMS, altitude_m=5.0)
    state, log, events = fly(None, vehicle, 12.0, state=state, start=False)
    sp_at = dict((round(t, 2), sp) for t, sp in log)
    assert sp_at[2.5].p_ned_m[2] == pytest.approx(-2.5)
    assert sp_at[2.5].phase == Phase.TAKEOFF
    ((t_done, done),) = of_type(events, ActionComplete)
    assert done.action == Action.TAKEOFF and t_done == pytest.approx(5.0, abs=DT_S + 1e-9)
    assert state.phase == Phase.HOLD and np.allclose(log[-1][1].p_ned_m, [0, 0, -5.0])


def test_land_here_descends_at_land_speed_and_reports_landed():
    vehicle = PerfectVehicle((3.0, 4.0, -5.0))
    state = ex.land_here(0.0, vehicle.view(), PARAMS)
    state, log, events = fly(None, vehicle, 15.0, state=state, start=False)
    sp_at = dict((round(t, 2), sp) for t, sp in log)
    assert sp_at[4.0].p_ned_m == pytest.approx([3.0, 4.0, -3.0]) and sp_at[4.0].descending
    ((t_landed, _),) = of_type(events, Landed)
    assert t_landed == pytest.approx(10.0, abs=2 * DT_S)
    assert of_type(events, ActionComplete)[0][1].action == Action.LAND
    assert state.phase == Phase.LANDED and log[-1][1].want_landed and not log[-1][1].descending


def test_landing_reference_stays_just_below_ground_when_touchdown_is_not_detected():
    stuck = view((0.0, 0.0, 0.0), landed=False)  # on the ground, land detector has not fired
    state = ex.land_here(0.0, view((0.0, 0.0, -1.0)), PARAMS)
    sp, state, _ = ex.step(60.0, stuck, None, state, PARAMS)
    assert sp.p_ned_m[2] == pytest.approx(ex.LAND_REF_BELOW_M) and state.phase == Phase.LAND


def test_rtl_climbs_returns_and_lands():
    vehicle = PerfectVehicle((30.0, 40.0, -5.0))
    state = ex.rtl(0.0, vehicle.view(), PARAMS)
    assert state.phase == Phase.RTL_CLIMB
    phases = []
    state, log, events = fly(None, vehicle, 140.0, state=state, start=False)
    for _, sp in log:
        if not phases or phases[-1] != sp.phase:
            phases.append(sp.phase)
    assert phases == [Phase.RTL_CLIMB, Phase.RTL_RETURN, Phase.LAND, Phase.LANDED]
    ((t_landed, _),) = of_type(events, Landed)
    assert t_landed == pytest.approx(
        5.0 + 50.0 / 0.5 + 10.0 / 0.5, abs=3 * DT_S
    )  # climb 5 m, 50 m home, 10 m
    assert np.allclose(vehicle.p, [0.0, 0.0, 0.0], atol=0.02)


def test_rtl_above_return_altitude_does_not_climb():
    state = ex.rtl(0.0, view((30.0, 40.0, -20.0)), PARAMS)
    assert state.phase == Phase.RTL_RETURN and state.leg.end_ned_m == (0.0, 0.0, -20.0)


def test_rtl_item_in_mission_reports_reached_at_touchdown():
    plan = [wp(0, 10.0, 0.0, 5.0), cmd(1, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, math.nan, math.nan)]
    vehicle = PerfectVehicle((0.0, 0.0, -5.0))
    state, log, events = fly(plan, vehicle, 120.0)
    reached = of_type(events, ItemReached)
    landed = of_type(events, Landed)
    assert [e.seq for _, e in reached] == [0, 1] and reached[1][0] == landed[0][0]
    assert state.phase == Phase.LANDED


def test_delay_and_loiter_time_and_waypoint_hold_timing():
    p0 = (0.0, 0.0, -5.0)
    plan = [
        wp(0, 0.0, 0.0, 5.0, param1=2.0),  # reached at once (already there), hold 2 s
        cmd(1, mavlink.MAV_CMD_NAV_DELAY, 3.0, math.nan, math.nan, math.nan),
        wp(2, 5.0, 0.0, 5.0, command=mavlink.MAV_CMD_NAV_LOITER_TIME, param1=4.0),
        cmd(3, mavlink.MAV_CMD_CONDITION_DELAY, 1.0),
        wp(4, 5.0, 0.0, 5.0),
    ]
    vehicle = PerfectVehicle(p0)
    state, log, events = fly(plan, vehicle, 30.0)
    t = {e.seq: t for t, e in of_type(events, ItemReached)}
    assert t[0] == pytest.approx(0.0, abs=DT_S + 1e-9)
    assert t[1] == pytest.approx(2.0 + 3.0, abs=2 * DT_S)  # hold 2 s, delay 3 s
    assert t[2] == pytest.approx(5.0 + 10.0, abs=2 * DT_S)  # 5 m at 0.5 m/s, reached on arrival
    assert t[3] == pytest.approx(15.0 + 4.0 + 1.0, abs=3 * DT_S)  # loiter 4 s, condition delay 1 s
    assert t[4] == pytest.approx(20.0, abs=3 * DT_S)
    during_delay = [sp for tt, sp in log if 2.1 < tt < 4.9]
    assert all(sp.phase == Phase.DELAY and np.allclose(sp.p_ned_m, p0) for sp in during_delay)


def test_loiter_unlimited_and_autocontinue_zero_hold_until_told():
    plan = [wp(0, 2.0, 0.0, 5.0, command=mavlink.MAV_CMD_NAV_LOITER_UNLIM), wp(1, 4.0, 0.0, 5.0)]
    vehicle = PerfectVehicle((0.0, 0.0, -5.0))
    state, _, events = fly(plan, vehicle, 100.0)
    assert state.phase == Phase.LOITER and [e.seq for _, e in of_type(events, ItemReached)] == [0]
    plan2 = [wp(0, 2.0, 0.0, 5.0, autocontinue=0), wp(1, 4.0, 0.0, 5.0)]
    state, _, events = fly(plan2, PerfectVehicle((0.0, 0.0, -5.0)), 100.0)
    assert state.phase == Phase.LOITER and state.seq == 0


def test_do_change_speed_sets_and_restores_leg_speed():
    p0 = (0.0, 0.0, -5.0)
    plan = [
        cmd(0, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, 2.0, -1.0),
        wp(1, 20.0, 0.0, 5.0),
        cmd(2, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, -1.0, -1.0),  # −1: no change
        wp(3, 40.0, 0.0, 5.0),
        cmd(4, mavlink.MAV_CMD_DO_CHANGE_SPEED, 1.0, -2.0, -1.0),  # −2: back to MPC_XY_CRUISE
        wp(5, 45.0, 0.0, 5.0),
    ]
    state, log, events = fly(plan, PerfectVehicle(p0), 60.0)
    t = {e.seq: t for t, e in of_type(events, ItemReached)}
    assert t[1] == pytest.approx(10.0, abs=2 * DT_S)  # 20 m at 2 m/s
    assert t[3] - t[1] == pytest.approx(10.0, abs=2 * DT_S)  # still 2 m/s
    assert t[5] - t[3] == pytest.approx(10.0, abs=2 * DT_S)  # 5 m at 0.5 m/s


def test_change_speed_command_mid_leg_rebases_the_leg():
    p0 = (0.0, 0.0, -5.0)
    plan = [wp(0, 20.0, 0.0, 5.0)]
    state, _ = ex.start_mission(0.0, view(p0), plan, PARAMS)
    sp, state, _ = ex.step(10.0, view(p0), plan, state, PARAMS)
    assert sp.p_ned_m[0] == pytest.approx(5.0)
    state = ex.change_speed(10.0, state, 3.0, PARAMS)
    sp, state, _ = ex.step(12.0, view(p0), plan, state, PARAMS)
    assert sp.p_ned_m[0] == pytest.approx(5.0 + 6.0, abs=1e-3)


def test_do_jump_repeats():
    p0 = (0.0, 0.0, -5.0)
    plan = [
        wp(0, 1.0, 0.0, 5.0),
        wp(1, 0.0, 0.0, 5.0),
        cmd(2, mavlink.MAV_CMD_DO_JUMP, 0.0, 2.0),
        wp(3, 0, 1, 5),
    ]
    state, _, events = fly(plan, PerfectVehicle(p0), 60.0)
    assert [e.seq for _, e in of_type(events, ItemReached)] == [0, 1, 2, 0, 1, 2, 0, 1, 2, 3]
    assert state.phase == Phase.COMPLETE


def test_do_jump_loop_without_progress_holds_with_error_instead_of_hanging():
    plan = [cmd(0, mavlink.MAV_CMD_DO_JUMP, 1.0, -1.0), cmd(1, mavlink.MAV_CMD_DO_JUMP, 0.0, -1.0)]
    state, events = ex.start_mission(0.0, view((0, 0, -5.0)), plan, PARAMS)
    assert any(isinstance(e, MissionError) for e in events) and state.phase == Phase.HOLD


def test_skipped_camera_item_and_set_home():
    plan = [
        cmd(0, mavlink.MAV_CMD_IMAGE_START_CAPTURE, 0.0, 0.0, 1.0),
        cmd(1, mavlink.MAV_CMD_DO_SET_HOME, 1.0),
        wp(2, 0.0, 0.0, 5.0),
    ]
    state, events = ex.start_mission(0.0, view((0, 0, -5.0)), plan, PARAMS)
    assert ItemSkipped(0, mavlink.MAV_CMD_IMAGE_START_CAPTURE) in events
    home = [e for e in events if isinstance(e, ex.HomeRequested)]
    assert home and home[0].use_current and home[0].alt_amsl_m == pytest.approx(ORIGIN.alt_amsl_m + 5.0)
    assert [e.seq for e in events if isinstance(e, ItemReached)] == [0, 1, 2]  # wp 2 is where the vehicle is


def test_land_item_with_position_approaches_then_descends_and_zero_position_lands_here():
    p0 = (0.0, 0.0, -5.0)
    land_there = wp(0, 5.0, 0.0, 0.0, command=mavlink.MAV_CMD_NAV_LAND)
    state, _ = ex.start_mission(0.0, view(p0), [land_there], PARAMS)
    assert state.phase == Phase.LAND_APPROACH and state.leg.end_ned_m[2] == -5.0
    land_here = MissionItem(0, REL, mavlink.MAV_CMD_NAV_LAND, param4=math.nan, x=0, y=0, z=0.0)
    state, _ = ex.start_mission(0.0, view((7.0, 8.0, -5.0)), [land_here], PARAMS)
    assert state.phase == Phase.LAND and state.leg.start_ned_m == (7.0, 8.0, -5.0)
    vehicle = PerfectVehicle(p0)
    state, _, events = fly([land_there], vehicle, 40.0)
    assert state.phase == Phase.LANDED and np.allclose(vehicle.p, [5.0, 0.0, 0.0], atol=0.02)
    assert [e.seq for _, e in of_type(events, ItemReached)] == [0]


def test_takeoff_item_nan_altitude_uses_mis_takeoff_alt_and_in_air_is_reached_at_once():
    takeoff = MissionItem(
        0,
        REL,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        param1=math.nan,
        param2=math.nan,
        param3=math.nan,
        param4=math.nan,
        x=0,
        y=0,
        z=math.nan,
    )
    state, _ = ex.start_mission(0.0, view((0, 0, 0), landed=True), [takeoff], PARAMS)
    assert state.phase == Phase.TAKEOFF and state.leg.end_ned_m == (0.0, 0.0, -2.5)
    state, events = ex.start_mission(0.0, view((0, 0, -8.0)), [takeoff], PARAMS)
    assert ItemReached(0) in events and state.phase == Phase.COMPLETE


# --- set current, replacement, progress ---------------------------------------------------------------------


def test_set_current_in_flight_flies_to_the_new_item_from_the_reference():
    p0 = (0.0, 0.0, -5.0)
    plan = [wp(0, 20.0, 0.0, 5.0), wp(1, 0.0, 20.0, 5.0), wp(2, -20.0, 0.0, 5.0)]
    state, _ = ex.start_mission(0.0, view(p0), plan, PARAMS)
    sp, state, _ = ex.step(10.0, view(p0), plan, state, PARAMS)
    state, events = ex.set_current(10.0, view(p0), plan, state, 2, PARAMS)
    assert CurrentChanged(2) in events and state.seq == 2
    assert state.leg.start_ned_m == pytest.approx(tuple(sp.p_ned_m))
    with pytest.raises(ValueError):
        ex.set_current(10.0, view(p0), plan, state, 3, PARAMS)


def test_mission_replaced_in_flight_continues_at_new_current_item_without_a_jump():
    p0 = (0.0, 0.0, -5.0)
    old = make_plan(0, [wp(0, 20.0, 0.0, 5.0), wp(1, 20.0, 20.0, 5.0)])
    vehicle = PerfectVehicle(p0)
    state, log, _ = fly(old, vehicle, 15.0)
    new = make_plan(0, [wp(0, -10.0, 0.0, 8.0, current=0), wp(1, 0.0, -10.0, 8.0, current=1)])
    before = log[-1][1].p_ned_m
    state, events = ex.replace_plan(15.0, vehicle.view(), new, state, PARAMS)
    assert CurrentChanged(1) in events and state.seq == 1 and state.phase == Phase.LEG
    sp, state, _ = ex.step(15.0, vehicle.view(), new, state, PARAMS)
    assert np.allclose(sp.p_ned_m, before)  # P_d continuous
    state, _, events = fly(new, vehicle, 80.0, state=state, t0_s=15.0, start=False)
    assert [e.seq for _, e in of_type(events, ItemReached)] == [1]
    assert np.allclose(vehicle.p, ex.item_position_ned(new[1], vehicle.view()), atol=0.02)


def test_replacement_on_ground_or_cleared_in_flight():
    landed = view((0, 0, 0), landed=True)
    state = ex.ExecState()
    new = make_plan(0, [wp(0, 1.0, 0.0, 5.0)])
    state, events = ex.replace_plan(0.0, landed, new, state, PARAMS)
    assert state.phase == Phase.IDLE and events == [CurrentChanged(0)]
    assert ex.mission_state(new, state, False) == mavlink.MISSION_STATE_NOT_STARTED
    flying, _ = ex.start_mission(0.0, view((0, 0, -5.0)), new, PARAMS)
    held, _ = ex.replace_plan(1.0, view((0, 0, -5.0)), make_plan(0, []), flying, PARAMS)
    assert held.phase == Phase.HOLD
    assert ex.mission_state(make_plan(0, []), held, True) == mavlink.MISSION_STATE_NO_MISSION


def test_pause_and_resume_keep_progress_and_mission_state():
    p0 = (0.0, 0.0, -5.0)
    plan = make_plan(0, [wp(0, 2.0, 0.0, 5.0), wp(1, 10.0, 0.0, 5.0)])
    vehicle = PerfectVehicle(p0)
    state, _, _ = fly(plan, vehicle, 8.0)
    assert state.seq == 1 and ex.mission_state(plan, state, True) == mavlink.MISSION_STATE_ACTIVE
    paused = ex.hold_here(8.0, vehicle.view(), state)
    assert (
        paused.phase == Phase.HOLD and ex.mission_state(plan, paused, False) == mavlink.MISSION_STATE_PAUSED
    )
    resumed, events = ex.start_mission(20.0, vehicle.view(), plan, PARAMS, paused)
    assert resumed.seq == 1 and resumed.phase == Phase.LEG and events[0] == CurrentChanged(1)


def test_reposition_keeps_nan_components_and_holds_at_target():
    p0 = (1.0, 2.0, -5.0)
    state = ex.reposition_to(0.0, view(p0), (11.0, 2.0, math.nan), speed_m_s=2.0, params=PARAMS)
    assert state.leg.end_ned_m == (11.0, 2.0, -5.0)
    state, log, events = fly(None, PerfectVehicle(p0), 8.0, state=state, start=False)
    ((t_done, done),) = of_type(events, ActionComplete)
    assert done.action == Action.REPOSITION and t_done == pytest.approx(5.0, abs=DT_S + 1e-9)
    assert state.phase == Phase.HOLD


def test_step_is_pure():
    p0 = (0.0, 0.0, -5.0)
    plan = [wp(0, 20.0, 0.0, 5.0)]
    state, _ = ex.start_mission(0.0, view(p0), plan, PARAMS)
    a = ex.step(3.0, view(p0), plan, state, PARAMS)
    b = ex.step(3.0, view(p0), plan, state, PARAMS)
    assert np.array_equal(a[0].p_ned_m, b[0].p_ned_m) and a[1] == b[1] and a[2] == b[2]


def test_ardupilot_home_item_at_seq_0_is_skipped_not_flown():
    home = MissionItem(
        0,
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_CMD_NAV_WAYPOINT,
        1,
        1,
        0,
        0,
        0,
        0,
        round(ORIGIN.lat_deg * 1e7),
        round(ORIGIN.lon_deg * 1e7),
        ORIGIN.alt_amsl_m,
    )
    plan = [home, wp(1, 0.0, 0.0, 5.0, command=mavlink.MAV_CMD_NAV_TAKEOFF), wp(2, 5.0, 0.0, 5.0)]
    vehicle = PerfectVehicle()
    state, log, events = fly(plan, vehicle, 30.0)
    assert ItemSkipped(0, mavlink.MAV_CMD_NAV_WAYPOINT) in [e for _, e in events]
    assert [e.seq for _, e in of_type(events, ItemReached)] == [0, 1, 2]
    assert min(sp.p_ned_m[2] for _, sp in log) == pytest.approx(-5.0)  # climbed by the takeoff item only
    assert state.phase == Phase.COMPLETE


# --- what a caller sees at the edges (each of these killed a mutant that survived `make mutation`) ----------------


def test_start_past_the_last_item_completes_at_the_last_item():
    """A start index beyond the plan: nothing to fly, the mission is COMPLETE and MISSION_CURRENT names the last
    item (not an index the plan does not have)."""
    plan = [wp(0, 5.0, 0.0, 5.0), wp(1, 10.0, 0.0, 5.0)]
    state, events = ex.start_mission(0.0, view((0, 0, -5.0)), plan, PARAMS, seq=2)
    assert MissionComplete() in events and state.phase == Phase.COMPLETE and state.seq == 1
    assert ex.mission_state(plan, state, True) == mavlink.MISSION_STATE_COMPLETE


def test_set_home_item_with_a_position_requests_that_point():
    """DO_SET_HOME param1 0 with lat/lon: home goes there, altitude relative to the current home (REL frame)."""
    target = wp(0, 30.0, -20.0, 12.0, command=mavlink.MAV_CMD_DO_SET_HOME)
    plan = [target, wp(1, 0.0, 0.0, 5.0)]
    _, events = ex.start_mission(0.0, view((0, 0, -5.0), home=(0.0, 0.0, 1.0)), plan, PARAMS)
    (home,) = [e for e in events if isinstance(e, ex.HomeRequested)]
    assert not home.use_current
    assert (home.lat_deg, home.lon_deg) == (target.lat_deg, target.lon_deg)
    assert home.alt_amsl_m == pytest.approx(ORIGIN.alt_amsl_m - 1.0 + 12.0)  # home 1 m below the origin, +12 m


def test_idle_reference_is_the_vehicle_position():
    """Not started (no leg): P_d is where the vehicle is, at rest, so engaging nothing moves nothing."""
    sp, state, events = ex.step(1.0, view((3.0, 4.0, -5.0)), None, ex.ExecState(), PARAMS)
    assert state.phase == Phase.IDLE and events == [] and not sp.descending
    assert sp.p_ned_m.tolist() == [3.0, 4.0, -5.0] and sp.v_ned_m_s.tolist() == [0.0, 0.0, 0.0]


@pytest.mark.parametrize("landed", [True, False])
def test_standalone_actions_record_whether_engaged_in_the_air(landed):
    """ExecState.airborne: set when an action is engaged in the air, clear on the ground (its documented meaning)."""
    p = (0.0, 0.0, 0.0) if landed else (0.0, 0.0, -4.0)
    assert ex.hold_here(1.0, view(p, landed=landed)).airborne is not landed
    assert ex.takeoff_setpoints(1.0, view(p, landed=landed), PARAMS, altitude_m=6.0).airborne is not landed


def test_takeoff_in_the_air_starts_at_the_reference_not_the_vehicle():
    """AUTO.TAKEOFF from a hold in the air: the climb starts at the held reference (P_d continuous), however far
    the vehicle has drifted from it."""
    held = ex.hold_here(0.0, view((0.0, 0.0, -3.0)))
    state = ex.takeoff_setpoints(1.0, view((0.4, 0.2, -3.3)), PARAMS, altitude_m=6.0, state=held)
    assert state.leg.start_ned_m == (0.0, 0.0, -3.0) and state.leg.end_ned_m == (0.0, 0.0, -6.0)


def test_mission_errors_say_what_went_wrong():
    """MissionError texts go to the GCS as STATUSTEXT: no mission, an item not executed, a jump loop."""
    state, events = ex.start_mission(0.0, view((0, 0, -5.0)), [], PARAMS)
    assert events == [MissionError("No mission to fly")] and state.phase == Phase.HOLD
    _, events = ex.start_mission(0.0, view((0, 0, -5.0)), [cmd(0, 31000)], PARAMS)  # not a command we know
    assert events == [CurrentChanged(0), ItemSkipped(0, 31000), MissionError("Item 0: command 31000 not executed"),
                      ItemReached(0), MissionComplete()]
    loop = [cmd(0, mavlink.MAV_CMD_DO_JUMP, 1.0, -1.0), cmd(1, mavlink.MAV_CMD_DO_JUMP, 0.0, -1.0)]
    _, events = ex.start_mission(0.0, view((0, 0, -5.0)), loop, PARAMS)
    assert events[-1] == MissionError("Mission makes no progress (DO_JUMP loop?): holding")


def test_rtl_goes_to_the_chosen_rally_point_at_home_altitude():
    """vehicle.return_ned_m (RTL_TYPE's choice) replaces home as the destination; its altitude is home's."""
    v = VehicleView(np.array([0.0, 0.0, -20.0]), np.zeros(3), 0.0, False, (0.0, 0.0, 1.0), ORIGIN, (30.0, 40.0, -7.0))
    state = ex.rtl(0.0, v, PARAMS)  # 20 m up: above RTL_RETURN_ALT (10 m above home), no climb
    assert state.phase == Phase.RTL_RETURN and state.leg.end_ned_m == (30.0, 40.0, -20.0)
    low = v._replace(p_ned_m=np.array([0.0, 0.0, -2.0]))
    state = ex.rtl(0.0, low, PARAMS)
    assert state.phase == Phase.RTL_CLIMB and state.leg.end_ned_m == (0.0, 0.0, 1.0 - PARAMS.rtl_alt_m)


def test_change_speed_default_and_keep():
    """DO_CHANGE_SPEED p2: -2 returns to MPC_XY_CRUISE (the leg re-based now), -1 and NaN change nothing."""
    p0 = (0.0, 0.0, -5.0)
    plan = [wp(0, 20.0, 0.0, 5.0)]
    state, _ = ex.start_mission(0.0, view(p0), plan, PARAMS)
    fast = ex.change_speed(4.0, state, 3.0, PARAMS)
    assert ex.change_speed(5.0, fast, -1.0, PARAMS) is fast and ex.change_speed(5.0, fast, math.nan, PARAMS) is fast
    back = ex.change_speed(5.0, fast, -2.0, PARAMS)
    assert back.speed_m_s is None and back.leg.speed_m_s == PARAMS.cruise_speed_m_s
    assert back.leg.start_ned_m == pytest.approx((2.0 + 3.0, 0.0, -5.0)) and back.leg.t0_s == 5.0


@pytest.mark.parametrize("speed", [None, math.nan, 0.0, -1.0])
def test_reposition_without_a_speed_flies_at_the_mission_speed(speed):
    state = ex.reposition_to(0.0, view((0, 0, -5.0)), (10.0, 0.0, -5.0), speed_m_s=speed, params=PARAMS,
                             psi_rad=math.nan)
    assert state.leg.speed_m_s == PARAMS.cruise_speed_m_s and state.psi_rad == 0.0  # NaN yaw keeps psi_d


def test_set_current_when_not_running_only_moves_the_current_item():
    plan = [wp(0, 5.0, 0.0, 5.0), wp(1, 10.0, 0.0, 5.0)]
    state, events = ex.set_current(0.0, view((0, 0, 0), landed=True), plan, ex.ExecState(), 1, PARAMS)
    assert events == [CurrentChanged(1)] and state.seq == 1 and state.phase == Phase.IDLE


@settings(max_examples=200, deadline=None)
@given(
    phase=st.sampled_from(list(Phase)),
    seq=st.integers(0, 500),
    leg=st.none() | st.builds(ex.Leg, st.tuples(*[st.floats(-1e3, 1e3)] * 3), st.tuples(*[st.floats(-1e3, 1e3)] * 3),
                              st.floats(1e-3, 20.0), st.floats(0.0, 1e4)),
    psi=st.floats(-4.0, 4.0),
    speed=st.none() | st.floats(0.1, 20.0),
    jumps=st.lists(st.tuples(st.integers(0, 50), st.integers(-1, 10)), max_size=4).map(tuple),
    flags=st.tuples(st.booleans(), st.booleans(), st.booleans(), st.booleans()),
    now=st.floats(0.0, 1e5),
)
def test_the_per_step_time_stamp_is_dataclasses_replace(phase, seq, leg, psi, speed, jumps, flags, now):
    """executor._stamped (run every control step instead of dataclasses.replace, ~7x cheaper) against replace
    itself, the oracle: equal, of the same type, still frozen, and the input state unchanged."""
    state = ex.ExecState(phase=phase, seq=seq, leg=leg, psi_rad=psi, speed_m_s=speed, jumps_left=jumps,
                         auto_takeoff=flags[0], airborne=flags[1], mission_started=flags[2], mission_done=flags[3],
                         last_step_s=-math.inf)
    got = ex._stamped(state, now)
    assert got == replace(state, last_step_s=now) and type(got) is ex.ExecState
    assert state.last_step_s == -math.inf and got.last_step_s == now
    with pytest.raises(FrozenInstanceError):
        got.seq = seq + 1
