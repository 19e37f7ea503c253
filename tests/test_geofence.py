"""Geofence (autopilot.geofence) and its use by the flight: areas, limits, prediction, actions, mission feasibility,
reposition, rally-point returns, and the failsafe parameters' allowed values — pure, with explicit times.

The flight-level tests fly a kinematic vehicle that moves towards the controller's reference at most at
``VMAX`` m/s (a stand-in controller; the control law is not under test), so that velocities, and with them
the predicted stopping point, are finite.
"""

import math

import numpy as np
import pytest

from autopilot import geofence as gf
from autopilot import params as P
from autopilot.commander import Failsafe, Mode
from autopilot.control.types import Command, measurement
from autopilot.flight import Flight
from autopilot.mission import executor as ex
from autopilot.mission.plan import FENCE, MISSION, RALLY, MissionItem, Plans
from quadsil_common.geo import Origin, ned_to_geodetic
from quadsil_common.mav import mavlink

M = mavlink
DT = 0.004
VMAX = 3.0
ORIGIN = Origin()


def at(n, e, alt=0.0, **kw):
    """A global-frame item at (north, east) metres from the origin."""
    lat, lon, _ = ned_to_geodetic(ORIGIN, n, e, 0.0)
    kw.setdefault("frame", M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT)
    return dict(x=round(lat * 1e7), y=round(lon * 1e7), z=alt, **kw)


def fence_items(*areas):
    """Fence items from ("circle"|"xcircle", n, e, r) and ("poly"|"xpoly", [(n, e), ...])."""
    items = []
    for a in areas:
        if a[0] in ("circle", "xcircle"):
            cmd = M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION if a[0] == "circle" else M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION
            items.append(MissionItem(len(items), command=cmd, param1=a[3], mission_type=FENCE, **at(a[1], a[2])))
        else:
            cmd = (M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION if a[0] == "poly"
                   else M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION)
            for n, e in a[1]:
                items.append(MissionItem(len(items), command=cmd, param1=len(a[1]), mission_type=FENCE,
                                         **at(n, e)))
    return items


SQUARE = [(-10.0, -10.0), (-10.0, 10.0), (10.0, 10.0), (10.0, -10.0)]


# --- areas, limits, prediction ----------------------------------------------------------------------------


def test_areas_compile_from_items_and_the_union_minus_exclusions_is_allowed():
    f = gf.compile_fence(fence_items(("poly", SQUARE), ("circle", 30.0, 0.0, 5.0), ("xcircle", 5.0, 5.0, 2.0)),
                         ORIGIN)
    assert len(f.inclusion) == 2 and len(f.exclusion) == 1 and f.problems == ()
    assert f.allows(0.0, 0.0) and f.allows(9.9, -9.9) and f.allows(33.0, 0.0), "inside one inclusion area"
    assert not f.allows(20.0, 0.0) and not f.allows(0.0, 10.5), "outside every inclusion area"
    assert not f.allows(5.5, 5.5), "inside an exclusion area"
    only_out = gf.compile_fence(fence_items(("xpoly", SQUARE)), ORIGIN)
    assert only_out.allows(50.0, 0.0) and not only_out.allows(0.0, 0.0), "no inclusion area: all but the hole"


def test_an_incomplete_polygon_is_left_out_and_named():
    items = fence_items(("poly", SQUARE))[:3]  # 3 of the 4 vertices it announces
    f = gf.compile_fence(items, ORIGIN)
    assert f.empty and f.problems == ("fence item 0: polygon of 4 vertices incomplete, ignored",)


def test_limits_and_breach_types():
    none = gf.Fence()
    home = (1.0, 1.0, 0.0)
    assert not gf.violation(none, gf.Limits(), (1e4, 0.0, -500.0), home).any, "0 = off"
    lim = gf.Limits(max_hor_m=20.0, max_ver_m=10.0)
    far = gf.violation(none, lim, (21.5, 1.0, -5.0), home)
    assert far.max_dist and not far.max_alt and far.breach_type == M.FENCE_BREACH_BOUNDARY
    assert far.text() == "Geofence exceeded max distance"
    high = gf.violation(none, lim, (1.0, 1.0, -10.5), home)
    assert high.max_alt and high.breach_type == M.FENCE_BREACH_MAXALT
    assert high.text() == "Geofence exceeded max altitude"
    assert not gf.violation(none, lim, (20.9, 1.0, -9.9), home).any


def test_stopping_point_is_reaction_plus_braking_distance():
    # v t_r + v²/(2a) at the module's constants
    d = 5.3 * gf.REACTION_S + 5.3**2 / (2 * gf.BRAKE_M_S2)
    assert gf.stopping_distance_m(5.3) == pytest.approx(d)
    p = gf.stopping_point((1.0, 2.0, -3.0), (3.0, 4.0, -1.0))  # 5 m/s horizontally, 1 m/s up
    k = gf.REACTION_S + 5.0 / (2 * gf.BRAKE_M_S2)
    assert p == pytest.approx((1.0 + 3.0 * k, 2.0 + 4.0 * k, -3.0 - (gf.REACTION_S + 1.0 / (2 * gf.BRAKE_M_S2))))
    # measured on the default controller (Flight on the ground plant in process, no wind, an offboard target 30 m
    # out, GF_MAX_HOR_DIST 8, 15, 25 m, GF_ACTION 2): from 3.8, 5.6, 7.1 m/s at the breach it stopped 3.6, 4.7,
    # 5.3 m on (3.6, 5.4, 7.0 and 4.3, 4.9, 5.7 with the presets before the re-tuning, in the process: the
    # numbers autopilot/geofence.py quotes): the model must not promise less
    for v, stopped_m in ((3.8, 3.6), (5.6, 4.7), (7.1, 5.3)):
        assert gf.stopping_distance_m(v) >= 1.5 * stopped_m


def test_monitor_reports_the_rising_edge_once_and_clears_inside():
    fence = gf.compile_fence(fence_items(("circle", 0.0, 0.0, 15.0)), ORIGIN)
    mon = gf.GeofenceMonitor()
    home = (0.0, 0.0, 0.0)
    assert mon.check(1.0, fence, gf.Limits(), (5.0, 0.0, -2.0), (0.0, 0.0, 0.0), home, True) is None
    v = mon.check(2.0, fence, gf.Limits(), (5.0, 0.0, -2.0), (5.0, 0.0, 0.0), home, True)
    assert v is not None and v.boundary, "5 m in, 5 m/s out: it would stop ~15 m out"
    assert (mon.breached, mon.breach_count, mon.breach_time_s) == (True, 1, 2.0)
    assert mon.check(2.1, fence, gf.Limits(), (6.0, 0.0, -2.0), (5.0, 0.0, 0.0), home, True) is None, "lasting"
    assert mon.check(2.2, fence, gf.Limits(), (5.0, 0.0, -2.0), (5.0, 0.0, 0.0), home, False) is None
    assert not mon.breached, "without prediction the position alone is judged"
    # acting (flying the action): a predicted breach does not begin a new one, the position does
    assert mon.check(3.0, fence, gf.Limits(), (5.0, 0.0, -2.0), (-9.0, 0.0, 0.0), home, True, acting=True) is None
    assert not mon.breached and mon.breach_count == 1
    assert mon.check(4.0, fence, gf.Limits(), (16.0, 0.0, -2.0), (0.0, 0.0, 0.0), home, True, acting=True)
    assert mon.breach_count == 2
    mon.check(4.1, fence, gf.Limits(), (14.0, 0.0, -2.0), (5.0, 0.0, 0.0), home, True, acting=True)
    assert mon.breached, "inside, but the stopping point outside keeps it breached"
    mon.check(4.2, fence, gf.Limits(), (14.0, 0.0, -2.0), (0.0, 0.0, 0.0), home, True, acting=True)
    assert not mon.breached and mon.breach_count == 2


def _view(home=(0.0, 0.0, 0.0)):
    return ex.VehicleView((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, True, home, ORIGIN)


def test_mission_feasibility_items_and_legs():
    fence = gf.compile_fence(fence_items(("circle", 0.0, 0.0, 15.0), ("xcircle", 0.0, 8.0, 2.0)), ORIGIN)
    wp = M.MAV_CMD_NAV_WAYPOINT

    def mission(*pts):
        return [MissionItem(i, command=wp, **at(n, e, 5.0)) for i, (n, e) in enumerate(pts)]

    assert gf.mission_problem(mission((5.0, 0.0), (5.0, 5.0)), _view(), fence, gf.Limits()) == ""
    assert gf.mission_problem(mission((5.0, 0.0), (20.0, 0.0)), _view(), fence, gf.Limits()) == \
        "Geofence violation for waypoint 1"
    assert gf.mission_problem(mission((0.0, 4.0), (0.0, 12.0)), _view(), fence, gf.Limits()) == \
        "Geofence violation for the leg to waypoint 1", "the leg crosses the exclusion circle at e = 6..10"
    high = [MissionItem(0, command=M.MAV_CMD_NAV_TAKEOFF, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, z=12.0)]
    assert gf.mission_problem(high, _view(), gf.Fence(), gf.Limits(max_ver_m=10.0)) == \
        "Geofence violation for waypoint 0"


# --- the flight ---------------------------------------------------------------------------------------------


class _Hover:
    def __init__(self, kind, gains, dt_s):
        self.kind, self.gains, self.dt_s = kind, dict(gains), dt_s

    def reset(self, meas=None, ref=None, rotor_rad_s=None):
        pass

    def step(self, meas, ref):
        return Command(np.full(4, 0.45), 8.3, np.zeros(3), np.zeros(3))

    def set_params(self, params):
        pass

    def internals(self):
        return {}


class Sim:
    """Flight + a kinematic vehicle that flies towards the reference at most at VMAX m/s, ground at z = 0."""

    def __init__(self, **params):
        self.store = P.ParamStore(P.default_table())
        for k, v in params.items():
            assert self.store.set(k, v).ok, k
        self.plans = Plans()
        self.f = Flight(self.store, DT, ORIGIN, self.plans, controller_factory=_Hover)
        self.p, self.v, self.t = np.zeros(3), np.zeros(3), 0.0
        self.f.commander.set_sim_link(True)
        self.texts: list[str] = []

    @property
    def c(self):
        return self.f.commander

    def step(self, n=1):
        for _ in range(n):
            meas = measurement(self.p, self.v, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            self.f.step(self.t, meas, wall_s=self.t)
            if self.f.active:
                d = np.array(self.f.ref.p_ned_m) - self.p
                dist = float(np.linalg.norm(d))
                self.v = d / dist * min(VMAX, dist / DT) if dist > 1e-9 else np.zeros(3)
                self.p = self.p + self.v * DT
                if self.p[2] >= 0.0:  # the ground stops it
                    self.p[2], self.v[2] = 0.0, 0.0
            else:
                self.v = np.zeros(3)
            self.texts += [t for _, t in self.c.drain_outbox()]
            self.t = round(self.t + DT, 9)

    def said(self) -> list[str]:
        self.texts += [t for _, t in self.c.drain_outbox()]
        return self.texts

    def run_until(self, cond, max_s=60.0):
        end = self.t + max_s
        while self.t < end:
            self.step()
            if cond():
                return True
        return False

    def hover(self):
        self.step(2)
        assert self.f.takeoff(self.t).ok and self.f.arm(self.t).ok
        assert self.run_until(lambda: self.c.mode is Mode.HOLD and self.p[2] < -2.4, 20.0)

    def offboard_to(self, n, e):
        from autopilot.setpoints.offboard import OffboardTarget

        self.f.offboard_setpoint(OffboardTarget(p_ned_m=np.array([n, e, -2.5]), wall_s=self.t + 1e6))
        assert self.f.set_mode(Mode.OFFBOARD, self.t).ok


def _fenced(action, **params):
    s = Sim(GF_ACTION=action, **params)
    s.plans.replace(FENCE, fence_items(("circle", 0.0, 0.0, 15.0)))
    s.hover()
    s.offboard_to(30.0, 0.0)  # the case: a 15 m circle, an offboard target 30 m away
    return s


def test_offboard_target_beyond_the_fence_is_stopped_inside_and_held():
    s = _fenced(P.GF_ACT_HOLD)
    assert s.run_until(lambda: s.c.mode is Mode.HOLD, 20.0)
    assert "Geofence violation" in s.texts and "Geofence breached: holding" in s.texts
    # 3 m/s: the stopping point 3 (1.2 + 3/6) = 5.1 m ahead reaches 15 m at 9.9 m; held where it was
    trigger = s.c.geofence.breach_time_s
    assert s.p[0] == pytest.approx(15.0 - gf.stopping_distance_m(VMAX), abs=2 * VMAX * DT), "one step on"
    s.step(int(3.0 / DT))
    assert s.p[0] < 15.0 and np.allclose(s.p, s.f.ref.p_ned_m, atol=1e-6), "holding where the breach began"
    assert s.c.geofence.breach_count == 1 and trigger < s.t
    assert Failsafe.GEOFENCE not in s.c.failsafes and "Geofence: back inside" in s.texts


@pytest.mark.parametrize("action, mode", [(P.GF_ACT_RETURN, Mode.RTL), (P.GF_ACT_LAND, Mode.LAND)])
def test_return_and_land_actions_start_where_the_vehicle_is(action, mode):
    s = _fenced(action, RTL_RETURN_ALT=3.0, MPC_XY_CRUISE=3.0)
    assert s.run_until(lambda: s.c.mode is mode, 20.0)
    s.step()
    ref = s.f.ref.p_ned_m
    assert math.hypot(ref[0] - s.p[0], ref[1] - s.p[1]) < 0.2, "not from the offboard target 30 m out"
    assert s.run_until(lambda: not s.c.armed, 120.0)
    assert max(abs(s.p[0]), abs(s.p[1])) < (0.2 if mode is Mode.RTL else 15.0)


def test_terminate_action_and_warning_action():
    s = _fenced(P.GF_ACT_TERMINATE)
    assert s.run_until(lambda: s.c.terminated, 20.0) and not s.c.armed
    w = _fenced(P.GF_ACT_WARN)
    assert w.run_until(lambda: "Geofence violation" in w.texts, 20.0)
    w.step(int(8.0 / DT))  # 30 m at 3 m/s from ~10 m: there after ~7 s
    assert w.c.mode is Mode.OFFBOARD and w.p[0] == pytest.approx(30.0, abs=0.01), "a warning only (PX4)"
    off = _fenced(P.GF_ACT_NONE)
    off.step(int(12.0 / DT))
    assert off.c.geofence.breach_count == 0 and "Geofence violation" not in off.texts


def test_limits_without_a_fence_and_prediction_off():
    s = Sim(GF_MAX_HOR_DIST=10.0, GF_PREDICT=0)
    s.hover()
    s.offboard_to(30.0, 0.0)
    assert s.run_until(lambda: s.c.mode is Mode.HOLD, 20.0)
    assert "Geofence exceeded max distance" in s.texts
    assert s.p[0] == pytest.approx(10.0, abs=2 * VMAX * DT), "judged at the position itself: at the line"


def test_mission_leaving_the_fence_is_refused_at_start_and_at_arming():
    s = Sim()
    s.plans.replace(FENCE, fence_items(("circle", 0.0, 0.0, 15.0)))
    s.plans.replace(MISSION, [MissionItem(0, command=M.MAV_CMD_NAV_WAYPOINT, **at(5.0, 0.0, 3.0)),
                              MissionItem(1, command=M.MAV_CMD_NAV_WAYPOINT, **at(25.0, 0.0, 3.0))])
    s.f.plan_changed(s.t)
    s.step(2)
    d = s.f.set_mode(Mode.MISSION, s.t)
    assert d.result == M.MAV_RESULT_DENIED and "geofence" in d.reason and s.c.mode is Mode.HOLD
    assert s.said()[-2:] == ["Geofence violation for waypoint 1", "Mission start denied: mission leaves the geofence"]
    assert not s.f.pause_continue(s.t, resume=True).ok
    s.plans.replace(FENCE, fence_items(("circle", 0.0, 0.0, 50.0)))
    assert s.f.set_mode(Mode.MISSION, s.t).ok, "inside the larger fence"
    s.plans.replace(FENCE, fence_items(("circle", 0.0, 0.0, 15.0)))  # the fence shrinks in MISSION, on the ground
    d = s.f.arm(s.t)
    assert not d.ok and not s.c.armed and s.said()[-1] == "Arming denied: mission leaves the geofence"
    s.store.set("GF_ACTION", P.GF_ACT_NONE)
    assert s.f.arm(s.t).ok, "GF_ACTION 0: the fence is off"


def test_arming_outside_the_fence_is_refused_and_fence_status_reports_it():
    from autopilot.service_view import ServiceView
    from autopilot.services import streams

    s = Sim()
    s.plans.replace(FENCE, fence_items(("xcircle", 0.0, 0.0, 3.0)))  # home inside an exclusion circle
    s.step(2)
    assert Failsafe.GEOFENCE in s.c.failsafes and "Geofence violation" in s.said()
    d = s.f.arm(s.t)
    assert not d.ok and "geofence breached" in d.reason

    class _V:  # what ServiceView reads of a vehicle
        flight = s.f

    st = streams.fence_status(ServiceView(_V()))
    assert (st.breach_status, st.breach_count, st.breach_type) == (1, 1, M.FENCE_BREACH_BOUNDARY)
    s.plans.clear(FENCE)
    s.step()
    assert Failsafe.GEOFENCE not in s.c.failsafes and s.f.arm(s.t).ok, "no fence: nothing to breach"


def test_reposition_outside_is_refused_inside_is_flown():
    s = Sim(GF_MAX_HOR_DIST=20.0, MPC_XY_CRUISE=3.0)
    s.hover()
    d = s.f.reposition(s.t, (25.0, 0.0, math.nan))
    assert not d.ok and s.said()[-1] == "Reposition is outside geofence"
    assert s.f.reposition(s.t, (12.0, 0.0, math.nan)).ok  # its stopping point (5.1 m on at 3 m/s) stays inside
    assert s.run_until(lambda: abs(s.p[0] - 12.0) < 1e-3, 20.0)
    assert s.c.mode is Mode.HOLD and s.c.geofence.breach_count == 0


# --- rally points -------------------------------------------------------------------------------------------


def _rally(s, *pts):
    s.plans.replace(RALLY, [MissionItem(i, command=M.MAV_CMD_NAV_RALLY_POINT, mission_type=RALLY, **at(n, e, 5.0))
                            for i, (n, e) in enumerate(pts)])


@pytest.mark.parametrize("rtl_type, there, expect", [
    (0, (12.0, 0.0), (15.0, 0.0)),  # the rally point 3 m away beats home 12 m away
    (0, (3.0, 0.0), (0.0, 0.0)),  # home is closer than the rally point
    (1, (3.0, 0.0), (15.0, 0.0)),  # rally points only (home when none)
    (5, (3.0, -40.0), (-20.0, -20.0)),  # the closest of two
])
def test_rtl_goes_to_the_closest_rally_point_by_rtl_type(rtl_type, there, expect):
    s = Sim(RTL_TYPE=rtl_type, RTL_RETURN_ALT=3.0, MPC_XY_CRUISE=3.0)
    _rally(s, (15.0, 0.0), (-20.0, -20.0))
    s.hover()
    assert s.f.reposition(s.t, (*there, math.nan)).ok
    assert s.run_until(lambda: math.hypot(s.p[0] - there[0], s.p[1] - there[1]) < 1e-3, 30.0)
    assert s.f.return_to_launch(s.t).ok
    assert s.run_until(lambda: not s.c.armed, 120.0), "returned, landed, disarmed"
    assert s.p[:2] == pytest.approx(expect, abs=0.05) and s.p[2] == pytest.approx(0.0, abs=0.05)


def test_rtl_without_rally_points_goes_home_for_every_type():
    s = Sim(RTL_TYPE=1, RTL_RETURN_ALT=3.0, MPC_XY_CRUISE=3.0)
    s.hover()
    assert s.f.reposition(s.t, (6.0, 0.0, math.nan)).ok
    assert s.run_until(lambda: abs(s.p[0] - 6.0) < 1e-3, 30.0)
    assert s.f.return_to_launch(s.t).ok
    assert s.run_until(lambda: not s.c.armed, 120.0)
    assert s.p[:2] == pytest.approx((0.0, 0.0), abs=0.05)


# --- parameters ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("name, refused, accepted", [
    ("NAV_DLL_ACT", [4], [0, 1, 2, 3, 5, 6]),  # PX4 has no 4: it did nothing here
    ("COM_LOW_BAT_ACT", [1], [0, 2, 3, 4]),
    ("NAV_RCL_ACT", [4], [1, 2, 3, 5, 6]),
    ("RTL_TYPE", [2, 3, 4], [0, 1, 5]),  # mission landings (DO_LAND_START) are not implemented
    ("GF_ACTION", [6], [0, 1, 2, 3, 4, 5]),
])
def test_failsafe_actions_that_would_do_nothing_are_refused(name, refused, accepted):
    store = P.ParamStore(P.default_table())
    for v in refused:
        r = store.set(name, v, P.INT32)
        assert not r.ok and r.error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, (name, v)
        assert f"{name}={v}" in r.reason
    for v in accepted:
        assert store.set(name, v, P.INT32).ok, (name, v)


def test_a_declaration_whose_default_is_not_allowed_is_rejected():
    bad = P.ParamDecl("X_ACT", P.INT32, 4, 0, 6, "", "x", allowed=(0, 1))
    with pytest.raises(ValueError, match="allowed"):
        bad.check()


def test_low_battery_return_then_terminate():
    s = Sim(COM_LOW_BAT_ACT=P.LOW_BAT_RETURN_TERMINATE)
    s.hover()
    cap = s.store["BAT1_CAPACITY"]
    s.c.battery.state.consumed_mah = cap * (1 - s.store["BAT_CRIT_THR"]) + 1
    s.step(2)
    assert s.c.mode is Mode.RTL and "Battery critical: returning" in s.said()
    s.c.battery.state.consumed_mah = cap * (1 - s.store["BAT_EMERGEN_THR"]) + 1
    s.step(2)
    assert s.c.terminated and not s.c.armed and "Flight termination active" in s.said()
