"""MissionItem validation against written rules and the three plan stores.

Rules: docs/mavlink.md#frames-in-mission_item_int and #mission-items.
"""

import math

import pytest

from autopilot.mission.plan import (
    ALL,
    FENCE,
    GLOBAL_FRAMES,
    INT32_MAX,
    MISSION,
    NON_POSITIONAL,
    POSITION_OPTIONAL,
    POSITION_REQUIRED,
    RALLY,
    SKIPPED_COMMANDS,
    MissionItem,
    MissionLimits,
    Plans,
    item_from_float_message,
    plan_id,
    validate_item,
    validate_plan,
)
from quadsil_common.mav import mavlink

LAT0, LON0 = 473977420, 85455940
ALL_FRAMES = sorted(mavlink.enums["MAV_FRAME"].keys() - {mavlink.MAV_FRAME_ENUM_END})
ACCEPTED = mavlink.MAV_MISSION_ACCEPTED


def item(command, frame, **kw):
    d = dict(
        seq=0,
        frame=frame,
        command=command,
        param1=0.0,
        param2=0.0,
        param3=0.0,
        param4=math.nan,
        x=LAT0,
        y=LON0,
        z=10.0,
    )
    if command == mavlink.MAV_CMD_DO_CHANGE_SPEED:
        d.update(param1=1.0, param2=2.0, param3=-1.0)
    if command == mavlink.MAV_CMD_DO_JUMP:
        d.update(seq=1, param1=0.0, param2=1.0)
    d.update(kw)
    return MissionItem(**d)


def expected_frame_rule(command, frame):
    """The written rule: positional items need a global frame; the others also take MAV_FRAME_MISSION."""
    positional = command in POSITION_REQUIRED
    if positional:
        return ACCEPTED if frame in GLOBAL_FRAMES else mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    ok = GLOBAL_FRAMES | {mavlink.MAV_FRAME_MISSION}
    return ACCEPTED if frame in ok else mavlink.MAV_MISSION_UNSUPPORTED_FRAME


@pytest.mark.parametrize("command", sorted(POSITION_REQUIRED | POSITION_OPTIONAL | NON_POSITIONAL))
def test_every_frame_for_every_flown_command(command):
    for frame in ALL_FRAMES:
        z = 498.0 if frame in (mavlink.MAV_FRAME_GLOBAL, mavlink.MAV_FRAME_GLOBAL_INT) else 10.0
        it = item(command, frame, z=z)
        if command == mavlink.MAV_CMD_DO_SET_HOME and frame not in GLOBAL_FRAMES:
            it = item(command, frame, param1=1.0)  # "use current": no position needed
        assert validate_item(it, count=3) == expected_frame_rule(command, frame), (command, frame)


def test_qgc_frames_equal_int_frames():
    for a, b in ((0, 5), (3, 6), (10, 11)):
        za = 498.0 if a == 0 else 10.0
        assert validate_item(item(mavlink.MAV_CMD_NAV_WAYPOINT, a, z=za)) == ACCEPTED
        assert validate_item(item(mavlink.MAV_CMD_NAV_WAYPOINT, b, z=za)) == ACCEPTED


def test_mavsdk_nan_params_accepted():
    nan = math.nan
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    for it in (
        item(mavlink.MAV_CMD_NAV_TAKEOFF, rel, param1=nan, param2=nan, param3=nan, param4=nan, z=nan),
        item(mavlink.MAV_CMD_NAV_LAND, rel, param1=nan, param2=nan, param3=nan, param4=nan, x=0, y=0, z=nan),
        item(
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, mavlink.MAV_FRAME_MISSION, param1=nan, param2=nan, x=0, y=0
        ),
        item(
            mavlink.MAV_CMD_NAV_DELAY, mavlink.MAV_FRAME_MISSION, param1=2.0, param2=nan, param3=nan, x=0, y=0
        ),
        item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, param1=nan, param2=nan, param3=nan, param4=nan),
        item(mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_FRAME_MISSION, param2=nan),
        item(mavlink.MAV_CMD_DO_CHANGE_SPEED, mavlink.MAV_FRAME_MISSION, param2=-2.0),
    ):
        assert validate_item(it) == ACCEPTED, it


def test_land_and_takeoff_position_may_be_unset():
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    for x, y in ((0, 0), (INT32_MAX, INT32_MAX)):
        land = item(mavlink.MAV_CMD_NAV_LAND, rel, x=x, y=y, z=0.0)
        assert validate_item(land) == ACCEPTED and not land.has_position
    assert validate_item(item(mavlink.MAV_CMD_NAV_LAND, mavlink.MAV_FRAME_MISSION, x=0, y=0)) == ACCEPTED
    # a waypoint at INT32_MAX degE7 is out of range
    wp = item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, x=INT32_MAX)
    assert validate_item(wp) == mavlink.MAV_MISSION_INVALID_PARAM5_X


def test_skipped_camera_items_accepted_with_any_mission_frame():
    for command in SKIPPED_COMMANDS:
        assert validate_item(item(command, mavlink.MAV_FRAME_MISSION, x=0, y=0, z=math.nan)) == ACCEPTED


def test_altitude_limits_are_configurable_and_frame_aware():
    limits = MissionLimits(alt_rel_min_m=-10.0, alt_rel_max_m=100.0)
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    assert validate_item(item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, z=100.0), limits) == ACCEPTED
    assert (
        validate_item(item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, z=100.5), limits)
        == mavlink.MAV_MISSION_INVALID_PARAM7
    )
    assert (
        validate_item(item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, z=-11.0), limits)
        == mavlink.MAV_MISSION_INVALID_PARAM7
    )
    amsl = item(
        mavlink.MAV_CMD_NAV_WAYPOINT, mavlink.MAV_FRAME_GLOBAL_INT, z=1600.0
    )  # e.g. Denver: fine in AMSL
    assert validate_item(amsl, limits) == ACCEPTED


def test_mission_type_decides_allowed_commands():
    g = mavlink.MAV_FRAME_GLOBAL
    vertex = item(mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, g, param1=3.0, mission_type=FENCE)
    assert validate_item(vertex) == ACCEPTED
    assert validate_item(item(mavlink.MAV_CMD_NAV_RALLY_POINT, g, z=498.0, mission_type=RALLY)) == ACCEPTED
    assert validate_item(item(mavlink.MAV_CMD_NAV_RALLY_POINT, g, mission_type=MISSION)) == (
        mavlink.MAV_MISSION_UNSUPPORTED
    )
    assert (
        validate_item(item(mavlink.MAV_CMD_NAV_WAYPOINT, g, mission_type=FENCE))
        == mavlink.MAV_MISSION_UNSUPPORTED
    )
    circle = item(mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, g, param1=0.0, mission_type=FENCE)
    assert validate_item(circle) == mavlink.MAV_MISSION_INVALID_PARAM1


def test_float_mission_item_conversion():
    def msg(command, x, y, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT):
        return mavlink.MAVLink_mission_item_message(1, 1, 0, frame, command, 0, 1, 0, 0, 0, 0, x, y, 10.0, 0)

    it, code = item_from_float_message(msg(mavlink.MAV_CMD_NAV_WAYPOINT, 47.397742, 8.545594))
    assert code == ACCEPTED and (it.x, it.y) == (473977420, 85455940)
    assert item_from_float_message(msg(mavlink.MAV_CMD_NAV_WAYPOINT, math.nan, 8.5))[1] == (
        mavlink.MAV_MISSION_INVALID_PARAM5_X
    )
    assert item_from_float_message(msg(mavlink.MAV_CMD_NAV_WAYPOINT, 47.0, math.inf))[1] == (
        mavlink.MAV_MISSION_INVALID_PARAM6_Y
    )
    it, code = item_from_float_message(msg(mavlink.MAV_CMD_NAV_LAND, math.nan, math.nan))
    assert code == ACCEPTED and not it.has_position  # NaN ⇒ land here
    it, code = item_from_float_message(
        msg(mavlink.MAV_CMD_DO_JUMP, 3.0, 0.0, frame=mavlink.MAV_FRAME_MISSION)
    )
    assert code == ACCEPTED and it.x == 3


def test_validate_plan_checks_sequence_and_space():
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    items = [item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, seq=i) for i in range(3)]
    assert validate_plan(items) == (ACCEPTED, None)
    assert validate_plan(items, MissionLimits(max_items=2))[0] == mavlink.MAV_MISSION_NO_SPACE
    assert validate_plan([items[1]])[0] == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_plans_are_independent_with_content_ids():
    plans = Plans()
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    a = [item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, seq=0)]
    b = [item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, seq=0, z=11.0)]
    pa = plans.replace(MISSION, a)
    assert pa.plan_id == plan_id(a) != 0 and plans.mission is pa
    assert plans.replace(MISSION, a).plan_id == pa.plan_id  # same content, same id
    assert plans.replace(MISSION, b).plan_id != pa.plan_id
    plans.replace(RALLY, [item(mavlink.MAV_CMD_NAV_RALLY_POINT, rel, mission_type=RALLY)])
    assert plans.clear(FENCE) == [FENCE] and len(plans.mission) == 1 and len(plans.rally) == 1
    assert plans.clear(ALL) == [MISSION, FENCE, RALLY]
    assert all(len(plans.get(t)) == 0 and plans.get(t).plan_id == 0 for t in (MISSION, FENCE, RALLY))


def test_plan_current_seq():
    rel = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    plans = Plans()
    p = plans.replace(
        MISSION, [item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, seq=i, current=int(i == 2)) for i in range(3)]
    )
    assert p.current_seq == 2
    p = plans.replace(MISSION, [item(mavlink.MAV_CMD_NAV_WAYPOINT, rel, seq=i) for i in range(3)])
    assert p.current_seq == 0


def test_item_message_round_trip():
    it = item(mavlink.MAV_CMD_NAV_WAYPOINT, 3, param4=90.0, mission_type=MISSION)
    msg = it.to_message(255, 190)
    assert msg.get_type() == "MISSION_ITEM_INT" and (msg.target_system, msg.target_component) == (255, 190)
    assert MissionItem.from_message(msg) == it


# --- each rule's boundary: the value just inside is accepted, just outside gets its MISSION_ACK code -----------

_REL = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
_AMSL = mavlink.MAV_FRAME_GLOBAL_INT
_MIS = mavlink.MAV_FRAME_MISSION
_R = mavlink
_MAX_LAT, _MAX_LON = 900000000, 1800000000  # ±90°, ±180° in degE7


@pytest.mark.parametrize("command, frame, changes, expected", [
    # infinities are no "default" (NaN is): each names its parameter
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(param1=math.inf), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(param2=-math.inf), _R.MAV_MISSION_INVALID_PARAM2),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(param3=math.inf), _R.MAV_MISSION_INVALID_PARAM3),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(param4=-math.inf), _R.MAV_MISSION_INVALID_PARAM4),
    # waypoint hold time and acceptance radius: 0 is allowed, negative not
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(param1=0.0, param2=0.0), ACCEPTED),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(param1=-0.1), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(param2=-0.1), _R.MAV_MISSION_INVALID_PARAM2),
    (_R.MAV_CMD_NAV_LOITER_TIME, _REL, dict(param1=-1.0), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_NAV_DELAY, _MIS, dict(param1=-1.0), _R.MAV_MISSION_INVALID_PARAM1),  # -1: UTC time, not simulated
    (_R.MAV_CMD_CONDITION_DELAY, _MIS, dict(param1=0.0), ACCEPTED),
    # DO_CHANGE_SPEED: p1 SPEED_TYPE 0..3, p2 in (0, max_speed] or -1 / -2
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param1=0.0), ACCEPTED),
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param1=3.0), ACCEPTED),
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param1=4.0), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param1=1.5), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param2=20.0), ACCEPTED),
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param2=20.01), _R.MAV_MISSION_INVALID_PARAM2),
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param2=0.0), _R.MAV_MISSION_INVALID_PARAM2),
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param2=-1.0), ACCEPTED),
    (_R.MAV_CMD_DO_CHANGE_SPEED, _MIS, dict(param2=-3.0), _R.MAV_MISSION_INVALID_PARAM2),
    # DO_JUMP (seq 1 of 3): p1 an existing other item, p2 a whole repeat count >= -1
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param1=2.0), ACCEPTED),
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param1=1.0), _R.MAV_MISSION_INVALID_PARAM1),  # to itself
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param1=3.0), _R.MAV_MISSION_INVALID_PARAM1),  # past the announced count
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param1=-1.0), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param1=0.5), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param1=math.nan), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param2=-1.0), ACCEPTED),  # forever
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param2=-2.0), _R.MAV_MISSION_INVALID_PARAM2),
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param2=1.5), _R.MAV_MISSION_INVALID_PARAM2),
    (_R.MAV_CMD_DO_JUMP, _MIS, dict(param2=math.nan), _R.MAV_MISSION_INVALID_PARAM2),
    # latitude / longitude: ±90° / ±180° are on the globe, one degE7 more is not
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(x=_MAX_LAT, y=-_MAX_LON), ACCEPTED),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(x=-_MAX_LAT - 1), _R.MAV_MISSION_INVALID_PARAM5_X),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(y=_MAX_LON + 1), _R.MAV_MISSION_INVALID_PARAM6_Y),
    # altitude: relative [-100, 1000] m, AMSL [-500, 9000] m (MissionLimits' defaults), NaN only where optional
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(z=1000.0), ACCEPTED),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(z=-100.0), ACCEPTED),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(z=-100.5), _R.MAV_MISSION_INVALID_PARAM7),
    (_R.MAV_CMD_NAV_WAYPOINT, _AMSL, dict(z=9000.0), ACCEPTED),
    (_R.MAV_CMD_NAV_WAYPOINT, _AMSL, dict(z=9000.5), _R.MAV_MISSION_INVALID_PARAM7),
    (_R.MAV_CMD_NAV_WAYPOINT, _AMSL, dict(z=-500.0), ACCEPTED),
    (_R.MAV_CMD_NAV_WAYPOINT, _AMSL, dict(z=-500.5), _R.MAV_MISSION_INVALID_PARAM7),
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(z=math.nan), _R.MAV_MISSION_INVALID_PARAM7),
    (_R.MAV_CMD_NAV_TAKEOFF, _REL, dict(z=2000.0), _R.MAV_MISSION_INVALID_PARAM7),  # given: it must fit
    (_R.MAV_CMD_DO_SET_HOME, _REL, dict(z=math.nan), _R.MAV_MISSION_INVALID_PARAM7),  # p1 0: a given point
    (_R.MAV_CMD_DO_SET_HOME, _MIS, dict(param1=0.0), _R.MAV_MISSION_UNSUPPORTED_FRAME),  # ... which needs a frame
    (_R.MAV_CMD_DO_SET_HOME, _MIS, dict(param1=1.0, x=0, y=0, z=math.nan), ACCEPTED),  # p1 1: here
    (_R.MAV_CMD_NAV_WAYPOINT, _REL, dict(mission_type=7), _R.MAV_MISSION_UNSUPPORTED),  # no such mission type
])
def test_mission_rule_boundaries(command, frame, changes, expected):
    """common.xml's MAV_CMD parameter meanings and docs/mavlink.md#mission-items' rules, at each boundary."""
    assert validate_item(item(command, frame, **changes), count=3) == expected


@pytest.mark.parametrize("command, changes, expected", [
    (_R.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, dict(param1=3.0), ACCEPTED),  # a triangle is the least polygon
    (_R.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, dict(param1=2.0), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, dict(param1=3.5), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION, dict(param1=math.nan), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, dict(param1=3.0, z=math.nan), ACCEPTED),  # areas: no altitude
    (_R.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, dict(param1=0.1), ACCEPTED),
    (_R.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, dict(param1=-1.0), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, dict(param1=math.nan), _R.MAV_MISSION_INVALID_PARAM1),
    (_R.MAV_CMD_NAV_FENCE_RETURN_POINT, dict(z=math.nan), _R.MAV_MISSION_INVALID_PARAM7),  # a point to fly to
])
def test_fence_rule_boundaries(command, changes, expected):
    assert validate_item(item(command, _REL, mission_type=FENCE, **changes)) == expected


def test_rally_point_needs_an_altitude():
    assert validate_item(item(_R.MAV_CMD_NAV_RALLY_POINT, _REL, z=math.nan, mission_type=RALLY)) == (
        _R.MAV_MISSION_INVALID_PARAM7
    )


def test_float_fence_vertex_without_a_position_is_invalid_param5():
    """A fence vertex is a place: NaN latitude is no "current position" for it (unlike a land item)."""
    msg = mavlink.MAVLink_mission_item_message(1, 1, 0, mavlink.MAV_FRAME_GLOBAL,
                                               mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, 0, 1,
                                               3, 0, 0, 0, math.nan, 8.5, 0.0, FENCE)
    assert item_from_float_message(msg) == (None, mavlink.MAV_MISSION_INVALID_PARAM5_X)
