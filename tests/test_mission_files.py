"""Mission files (.plan, QGC WPL 110) round trips and the paper's rectangular missions (Eq. 56)."""

import json
import math

import numpy as np
import pytest

from autopilot.mission import executor as ex
from autopilot.mission.files import (
    MissionFileError,
    PlanFile,
    plan_from_json,
    plan_to_json,
    read_mission_file,
    rectangle_corners_m,
    rectangle_mission,
    wpl_from_text,
    wpl_to_text,
    write_plan,
    write_wpl,
)
from autopilot.mission.plan import FENCE, MISSION, RALLY, MissionItem, validate_plan
from autopilot.trajectories import LEG_S, case1_ned, case2_ned
from quadsil_common.geo import Origin
from quadsil_common.mav import mavlink

LAT0, LON0 = 473977420, 85455940
REL3 = mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT


def same(a: MissionItem, b: MissionItem) -> bool:
    for k, va in a.__dict__.items():
        vb = b.__dict__[k]
        if isinstance(va, float) and math.isnan(va):
            if not (isinstance(vb, float) and math.isnan(vb)):
                return False
        elif isinstance(va, float):
            if abs(va - vb) > 1e-6:
                return False
        elif va != vb:
            return False
    return True


def sample_mission():
    nan = math.nan
    return [
        MissionItem(0, REL3, mavlink.MAV_CMD_NAV_TAKEOFF, 1, 1, 0.0, 0.0, 0.0, nan, LAT0, LON0, 10.0),
        MissionItem(1, REL3, mavlink.MAV_CMD_NAV_WAYPOINT, 0, 1, 0.0, 2.0, 0.0, nan, LAT0 + 1800, LON0, 10.0),
        MissionItem(
            2,
            mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            1.5,
            0.0,
            0.0,
            90.0,
            LAT0 + 1800,
            LON0 + 2700,
            503.5,
        ),
        MissionItem(
            3,
            mavlink.MAV_FRAME_MISSION,
            mavlink.MAV_CMD_DO_CHANGE_SPEED,
            0,
            1,
            1.0,
            1.5,
            -1.0,
            0.0,
            0,
            0,
            0.0,
        ),
        MissionItem(
            4, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP, 0, 1, 1.0, 2.0, 0.0, 0.0, 0, 0, 0.0
        ),
        MissionItem(
            5, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_CONDITION_DELAY, 0, 0, 3.0, 0.0, 0.0, 0.0, 0, 0, 0.0
        ),
        MissionItem(
            6, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0, 0, 0, 0, 0, 0, 0
        ),
    ]


def sample_fence():
    vertices = [(-5000, -5000), (5000, -5000), (5000, 5000)]
    items = [
        MissionItem(
            i,
            mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
            param1=3.0,
            x=LAT0 + dx,
            y=LON0 + dy,
            mission_type=FENCE,
        )
        for i, (dx, dy) in enumerate(vertices)
    ]
    items.append(
        MissionItem(
            3,
            mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
            param1=4.0,
            x=LAT0,
            y=LON0 + 100,
            mission_type=FENCE,
        )
    )
    return items


def sample_rally():
    return [
        MissionItem(
            0, REL3, mavlink.MAV_CMD_NAV_RALLY_POINT, x=LAT0 + 50, y=LON0 - 50, z=20.0, mission_type=RALLY
        )
    ]


def test_plan_json_round_trip_with_fence_rally_and_home(tmp_path):
    original = PlanFile(
        mission=sample_mission(),
        fence=sample_fence(),
        rally=sample_rally(),
        home=(47.397742, 8.545594, 488.0),
    )
    path = tmp_path / "m.plan"
    write_plan(path, original)
    doc = json.loads(path.read_text())
    assert doc["fileType"] == "Plan" and doc["mission"]["plannedHomePosition"] == [47.397742, 8.545594, 488.0]
    jump = doc["mission"]["items"][4]
    assert jump["params"][0] == 2  # QGC's DO_JUMP param1 is the target's doJumpId (seq 1 ⇒ id 2)
    assert doc["mission"]["items"][0]["params"][3] is None  # NaN ⇒ null
    back = read_mission_file(path)
    assert back.home == original.home
    for name in ("mission", "fence", "rally"):
        a, b = getattr(original, name), getattr(back, name)
        assert len(a) == len(b) and all(same(x, y) for x, y in zip(a, b, strict=True)), name
    assert validate_plan(back.mission)[0] == mavlink.MAV_MISSION_ACCEPTED


QGC_PLAN = """{
    "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
    "geoFence": {"circles": [{"circle": {"center": [47.3977, 8.5456], "radius": 30}, "inclusion": true,
                              "version": 1}],
                 "polygons": [], "version": 2},
    "mission": {
        "cruiseSpeed": 15, "firmwareType": 12, "hoverSpeed": 5, "vehicleType": 2, "version": 2,
        "plannedHomePosition": [47.3977419, 8.5455938, 488.1],
        "items": [
            {"AMSLAltAboveTerrain": null, "Altitude": 15, "AltitudeMode": 1, "autoContinue": true,
             "command": 22, "doJumpId": 1, "frame": 3, "params": [0, 0, 0, null, 47.3977419, 8.5455938, 15],
             "type": "SimpleItem"},
            {"AMSLAltAboveTerrain": null, "Altitude": 15, "AltitudeMode": 1, "autoContinue": true,
             "command": 16, "doJumpId": 2, "frame": 3, "params": [0, 0, 0, null, 47.3979, 8.5457, 15],
             "type": "SimpleItem"},
            {"autoContinue": true, "command": 177, "doJumpId": 3, "frame": 2, "params": [2, 3, 0, 0, 0, 0, 0],
             "type": "SimpleItem"},
            {"autoContinue": true, "command": 20, "doJumpId": 4, "frame": 2, "params": [0, 0, 0, 0, 0, 0, 0],
             "type": "SimpleItem"}
        ]
    },
    "rallyPoints": {"points": [[47.3978, 8.5458, 20]], "version": 2}
}"""


def test_reads_a_qgc_written_plan():
    plan = plan_from_json(QGC_PLAN)
    assert [i.command for i in plan.mission] == [22, 16, 177, 20]
    assert plan.mission[0].current == 1 and math.isnan(plan.mission[0].param4)
    assert plan.mission[1].x == 473979000 and plan.mission[1].frame == REL3
    assert plan.mission[2].param1 == 1.0  # doJumpId 2 ⇒ seq 1
    assert plan.fence[0].command == mavlink.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION and plan.fence[0].param1 == 30
    assert plan.rally[0].mission_type == RALLY and plan.rally[0].z == 20
    assert plan.home == (47.3977419, 8.5455938, 488.1)
    assert validate_plan(plan.mission)[0] == mavlink.MAV_MISSION_ACCEPTED


def test_complex_items_and_garbage_are_refused():
    doc = json.loads(QGC_PLAN)
    doc["mission"]["items"].append({"type": "ComplexItem", "complexItemType": "survey"})
    with pytest.raises(MissionFileError, match="SimpleItem"):
        plan_from_json(json.dumps(doc))
    with pytest.raises(MissionFileError):
        plan_from_json("not json")
    with pytest.raises(MissionFileError):
        wpl_from_text("hello\n")


MAVPROXY_WPL = """QGC WPL 110
0\t1\t0\t16\t0.000000\t0.000000\t0.000000\t0.000000\t47.397742\t8.545594\t488.000000\t1
1\t0\t3\t22\t0.000000\t0.000000\t0.000000\t0.000000\t47.397742\t8.545594\t10.000000\t1
2\t0\t3\t16\t0.000000\t0.000000\t0.000000\t0.000000\t47.397922\t8.545594\t10.000000\t1
3\t0\t2\t177\t2.000000\t1.000000\t0.000000\t0.000000\t0.000000\t0.000000\t0.000000\t1
4\t0\t3\t21\t0.000000\t0.000000\t0.000000\tnan\t0.000000\t0.000000\t0.000000\t1
"""


def test_wpl_home_line_is_taken_as_home_and_jump_targets_shift():
    plan = wpl_from_text(MAVPROXY_WPL)
    assert plan.home == (47.397742, 8.545594, 488.0)
    assert [i.seq for i in plan.mission] == [0, 1, 2, 3]
    assert [i.command for i in plan.mission] == [22, 16, 177, 21]
    assert plan.mission[2].param1 == 1.0  # jump to WPL line 2 = item seq 1
    assert plan.mission[1].x == 473979220 and math.isnan(plan.mission[3].param4)
    assert validate_plan(plan.mission)[0] == mavlink.MAV_MISSION_ACCEPTED


def test_wpl_round_trip(tmp_path):
    items = sample_mission()
    path = tmp_path / "m.waypoints"
    write_wpl(path, items, home=(47.397742, 8.545594, 488.0))
    text = path.read_text()
    assert text.startswith("QGC WPL 110\n0\t")
    assert text.splitlines()[6].split("\t")[4] == f"{2.0:.8f}"  # DO_JUMP target 1 ⇒ line 2
    back = read_mission_file(path)
    assert back.home == (47.397742, 8.545594, 488.0)
    assert len(back.mission) == len(items) and all(
        same(a, b) for a, b in zip(items, back.mission, strict=True)
    )
    assert wpl_to_text(back.mission, back.home) == text


# --- rectangular missions -----------------------------------------------------------------------------------


def test_rectangle_corners_are_eq56_corners():
    corners = rectangle_corners_m("case2", 20.0)
    # Eq. (56) at the end of each 40 s leg: (x, z_up) = (20, 0), (20, 20), (0, 20), (0, 0)
    for k, (north, east, up) in enumerate(corners, start=1):
        p, _ = case2_ned(k * LEG_S)
        assert (north, east, -up) == pytest.approx(tuple(p), abs=1e-12)
    for k, (north, east, up) in enumerate(rectangle_corners_m("case1", 20.0), start=1):
        p, _ = case1_ned(k * LEG_S)
        assert (north, east, -up) == pytest.approx(tuple(p), abs=1e-12)
    with pytest.raises(ValueError):
        rectangle_corners_m("case3")


@pytest.mark.parametrize("case", ["case1", "case2"])
def test_rectangle_mission_items(case):
    origin = Origin()
    altitude_m = 12.0
    items = rectangle_mission(case, side_m=20.0, altitude_m=altitude_m, speed_m_s=0.5, origin=origin)
    assert validate_plan(items)[0] == mavlink.MAV_MISSION_ACCEPTED
    commands = [i.command for i in items]
    assert commands == [
        mavlink.MAV_CMD_DO_CHANGE_SPEED,
        mavlink.MAV_CMD_NAV_TAKEOFF,
        *[mavlink.MAV_CMD_NAV_WAYPOINT] * 4,
        mavlink.MAV_CMD_NAV_LAND,
    ]
    assert items[0].param2 == 0.5 and items[0].frame == mavlink.MAV_FRAME_MISSION and items[0].current == 1
    assert all(i.frame == mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT for i in items[1:])
    assert items[1].z == altitude_m
    vehicle = ex.VehicleView(np.zeros(3), np.zeros(3), 0.0, True, (0.0, 0.0, 0.0), origin)
    start = np.array([0.0, 0.0, -altitude_m])
    eq = case2_ned if case == "case2" else case1_ned
    for k, item in enumerate(items[2:6], start=1):
        corner = np.array(ex.item_position_ned(item, vehicle))
        assert np.allclose(corner, start + eq(k * LEG_S)[0], atol=0.012)  # degE7 resolution
        assert item.param4 == 0.0  # ψ_d = 0
    assert np.allclose(ex.item_position_ned(items[6], vehicle)[:2], [0.0, 0.0], atol=0.012)


def test_rectangle_mission_round_trips_through_both_formats(tmp_path):
    items = rectangle_mission("case2", altitude_m=10.0)
    write_plan(tmp_path / "r.plan", PlanFile(mission=items))
    write_wpl(tmp_path / "r.txt", items)
    for name in ("r.plan", "r.txt"):
        back = read_mission_file(tmp_path / name).mission
        assert all(same(a, b) for a, b in zip(items, back, strict=True)), name
    assert plan_to_json(PlanFile(mission=items)) == (tmp_path / "r.plan").read_text()
    assert all(i.mission_type == MISSION for i in items)


# --- what a user is told about a wrong file (each of these killed a mutant that survived `make mutation`) -------


def _plan_with(**changes) -> str:
    """QGC_PLAN with its first mission item's fields replaced."""
    doc = json.loads(QGC_PLAN)
    doc["mission"]["items"][0].update(changes)
    return json.dumps(doc)


@pytest.mark.parametrize("field, value, kind", [("frame", True, "bool"), ("command", [16], "list"),
                                                ("command", None, "NoneType")])
def test_a_non_number_field_is_named_not_stored(field, value, kind):
    """JSON true is no frame number (it would be stored as frame 1); a list or null no command."""
    with pytest.raises(MissionFileError, match=rf"^mission item 0: {field} must be a number, got {kind}$"):
        plan_from_json(_plan_with(**{field: value}))


def test_a_fractional_do_jump_target_names_the_doJumpId():
    doc = json.loads(QGC_PLAN)
    doc["mission"]["items"][2]["params"][0] = 1.5
    with pytest.raises(MissionFileError, match=r"^mission item 2: DO_JUMP doJumpId=1.5 is not an integer"):
        plan_from_json(json.dumps(doc))


def test_null_coordinates_are_zero():
    """A null param5/param6 (QGC writes null for "not used") is x = y = 0, the MISSION_ITEM_INT "none"."""
    plan = plan_from_json(_plan_with(frame=mavlink.MAV_FRAME_MISSION, command=20, params=[None] * 7))
    item = plan.mission[0]
    assert (item.x, item.y) == (0, 0) and math.isnan(item.param1) and math.isnan(item.z)


def test_a_fence_polygon_that_is_not_a_list_is_named():
    doc = json.loads(QGC_PLAN)
    doc["geoFence"]["polygons"] = [{"polygon": 5, "inclusion": True}]
    with pytest.raises(MissionFileError, match=r"^geoFence polygon 0: polygon must be a list, got int$"):
        plan_from_json(json.dumps(doc))


@pytest.mark.parametrize("text, message", [
    ("hello\n", 'not a waypoint file (first line must be "QGC WPL 110")'),
    ("QGC WPL 120\n", "unsupported waypoint file version: 'QGC WPL 120'"),
    ("QGC WPL 110\n0\t1\t0\t16\n", "line 2: expected 12 fields, got 4"),
    ("QGC WPL 110\n0\t2.5\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n", "line 2: current='2.5' is not an integer in [0, 255]"),
    ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n1\t0\t3\t16\t0\t0\t0\t0\t47.5\t8.5\t10\t2.5\n",
     "line 3: autocontinue='2.5' is not an integer in [0, 255]"),
    ("QGC WPL 110\n1\t0\t3\t16\t0\t0\t0\t0\t300\t8.5\t10\t1\n",  # 300 deg does not fit int32 degE7
     "item 0: lat/x=3000000000 is not an integer in [-2147483648, 2147483647]"),
])
def test_wpl_errors_name_the_line_and_field(text, message):
    with pytest.raises(MissionFileError) as err:
        wpl_from_text(text)
    assert str(err.value).startswith(message)


def test_wpl_without_a_home_line_keeps_every_row_and_nan_positions_are_zero():
    """A file whose first row is not seq 0 has no home row; NaN lat/lon (allowed for a land item) are 0."""
    plan = wpl_from_text("QGC WPL 110\n1\t0\t3\t21\t0\t0\t0\tnan\tnan\tnan\t0\t1\n")
    assert plan.home is None and [(i.seq, i.command, i.x, i.y) for i in plan.mission] == [(0, 21, 0, 0)]


def test_unreadable_and_oversized_files_are_named(tmp_path):
    with pytest.raises(MissionFileError, match=r"missing\.plan: cannot read: No such file or directory$"):
        read_mission_file(tmp_path / "missing.plan")
    bad = tmp_path / "bin.plan"
    bad.write_bytes(b'{"fileType": "Plan"\xff}')
    with pytest.raises(MissionFileError, match=r"bin\.plan: not UTF-8 text \(byte 19\)$"):
        read_mission_file(bad)


def test_written_plan_uses_qgc_keys():
    """The keys QGC reads (QGC's Plan file format): a misspelt key is silently ignored by QGC."""
    doc = json.loads(plan_to_json(PlanFile(mission=sample_mission(), fence=sample_fence())))
    assert doc["groundStation"] == "quadsil" and doc["geoFence"]["version"] == 2
    assert doc["mission"]["cruiseSpeed"] == 15 and doc["mission"]["hoverSpeed"] == 5
    assert doc["mission"]["items"][0]["AltitudeMode"] == 1  # relative altitude


def test_fence_circle_before_a_polygon_round_trips():
    fence = sample_fence()
    circle_first = [fence[3], *fence[:3]]
    back = plan_from_json(plan_to_json(PlanFile(fence=circle_first))).fence
    assert sorted((i.command, i.x, i.y) for i in back) == sorted((i.command, i.x, i.y) for i in fence)
