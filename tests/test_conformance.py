"""MAVLink conformance over loopback, pymavlink as the client, organised by the steps of
docs/mavlink.md#conformance-sequence.

One vehicle (``python -m simulator --speed 0`` + ``python -m autopilot``, free ports, stopped by pid by the
conftest factory) serves the module; each test leaves it on the ground, disarmed. What other suites already
cover is not repeated here:

- ``test_autopilot_process.py``: identity and heartbeats, REQUEST_MESSAGE 148/242/300/unknown, PING,
  TIMESYNC, SET/GET_MESSAGE_INTERVAL, the COMMAND_LONG table on the ground, ARM retransmission, DO_SET_MODE in
  its four parameter forms and SET_MODE, the parameter list / read / set / errors, malformed datagrams, arming
  without a simulator, simulator loss, takeoff-hold-land, a QGC-style mission flight;
- ``test_mission_protocol.py``: the mission server without sockets (every transfer rule);
- ``test_gcs_*.py``, ``test_mavproxy_interop.py``: the GCS client, ``quadsil fly``/``compare``, MAVProxy.

Here: the commands' gaps (COMMAND_INT forms, unsupported ids, foreign targets, in-flight forms), pymavlink's own
mode helpers, parameter edge cases, every mission transfer path over the wire, full flights (every item
reached once, mission_state COMPLETE, ATTITUDE_TARGET paired with ATTITUDE), a mission replaced in flight,
arming denied with a reason, garbage and MAVLink 1 input, and the GCS-link-loss failsafe.
Flights run at ``--speed 0`` with small, fast missions.
"""

from __future__ import annotations

import dataclasses
import math
import socket
import struct
import time

import numpy as np
import pytest
from timing import describe as load_described
from timing import wall_bound

from autopilot.commander import Mode
from autopilot.mission.plan import MissionItem
from autopilot.services.commands import RESULT_UNSUPPORTED_FRAME
from quadsil_common.geo import Origin, ned_to_geodetic
from quadsil_common.mav import mavlink, mavutil, new_codec

M = mavlink
NAN = math.nan
GCS_IDS = (255, 190)  # conftest.GcsClient's source ids
HOLD, TAKEOFF, LAND, RTL, MISSION = (
    m.custom_mode for m in (Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL, Mode.MISSION)
)
MISSION_T, FENCE_T, RALLY_T = M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE, M.MAV_MISSION_TYPE_RALLY
REL6, REL3, AMSL0, MIS2 = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                           M.MAV_FRAME_GLOBAL, M.MAV_FRAME_MISSION)
INT32, REAL32 = M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_REAL32
ORIGIN = Origin()  # the simulator's origin: the vehicle starts there, on flat ground at z = 0
FLIGHT_PARAMS = {  # small, quick flights
    "MPC_XY_CRUISE": (1.0, REAL32),
    "MPC_TKO_SPEED": (1.5, REAL32),
    "MPC_LAND_SPEED": (1.0, REAL32),
    "RTL_RETURN_ALT": (2.0, REAL32),
}


# --- fixtures and helpers -----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def vehicle(module_vehicle_factory):
    v = module_vehicle_factory(scenario="ground", speed="0")
    c = v.gcs()
    try:
        c.connect()
        for name, (value, ptype) in FLIGHT_PARAMS.items():
            set_param(c, name, value, ptype)
    finally:
        c.close()
        v.clients.remove(c)
    return v


def wire_param(value: float, ptype: int) -> float:
    return struct.unpack("<f", struct.pack("<i", int(value)))[0] if ptype == INT32 else float(value)


def param_value(msg) -> float:
    if msg.param_type == INT32:
        return float(struct.unpack("<i", struct.pack("<f", msg.param_value))[0])
    return float(msg.param_value)


def set_param(gcs, name: str, value: float, ptype: int = REAL32) -> None:
    gcs.mav.param_set_send(1, 1, name.encode(), wire_param(value, ptype), ptype)
    echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == name, 3.0)
    assert echo is not None and param_value(echo) == pytest.approx(value), name


def acks(gcs, command: int, window_s: float = 0.25, first_s: float = 3.0) -> list:
    """Every COMMAND_ACK of ``command``: the first within ``first_s``, then any duplicate within ``window_s``."""
    first = gcs.ack(command, first_s)
    more = gcs.collect("COMMAND_ACK", window_s, lambda m: m.command == command)
    return ([first] if first is not None else []) + more


def one_ack(gcs, command: int, result: int, window_s: float = 0.25):
    got = acks(gcs, command, window_s)
    assert [a.result for a in got] == [result], (command, [a.result for a in got], gcs.statustexts[-3:])
    assert (got[0].target_system, got[0].target_component) == GCS_IDS
    return got[0]


def vehicle_hb(gcs, cond=None, timeout_s: float = 3.0):
    return gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and (cond is None or cond(m)), timeout_s)


def armed(m) -> bool:
    return bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)


def watch(gcs, until, timeout_s: float, types=None, on=None):
    """Receive until ``until(msg)``; every message (of ``types``) goes to ``on`` first. The last message."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = gcs.recv(0.1)
        if m is None or m.get_srcSystem() != 1 or (types and m.get_type() not in types):
            continue
        if on is not None:
            on(m)
        if until(m):
            return m
    return None


def wait_landed_disarmed(gcs, timeout_s: float = 60.0, on=None):
    return watch(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 and not armed(m),
                 timeout_s, on=on)


def latlon_e7(n_m: float, e_m: float) -> tuple[int, int]:
    lat, lon, _ = ned_to_geodetic(ORIGIN, n_m, e_m, 0.0)
    return round(lat * 1e7), round(lon * 1e7)


def nav(seq: int, command: int, n_m: float = 0.0, e_m: float = 0.0, alt_m: float = 2.0, frame: int = REL6,
        mission_type: int = MISSION_T, **params) -> MissionItem:
    """A positional item at (n_m, e_m) from the origin; z in the frame's sense (AMSL for frame 0)."""
    x, y = latlon_e7(n_m, e_m)
    z = ORIGIN.alt_amsl_m + alt_m if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT) else alt_m
    return MissionItem(seq, frame, command, current=int(seq == 0), x=x, y=y, z=z, mission_type=mission_type,
                       **params)


def cmd_item(seq: int, command: int, *p: float) -> MissionItem:
    """A non-positional item in MAV_FRAME_MISSION with param1..4 = ``p``."""
    p = tuple(p) + (0.0,) * (4 - len(p))
    return MissionItem(seq, MIS2, command, current=int(seq == 0), param1=p[0], param2=p[1], param3=p[2],
                       param4=p[3])


def same_item(a: MissionItem, b: MissionItem) -> bool:
    """Field for field, NaN equal to NaN."""
    for x, y in zip(dataclasses.astuple(a), dataclasses.astuple(b), strict=True):
        both_nan = isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y)
        if x != y and not both_nan:
            return False
    return True


def same_plan(a: list[MissionItem], b: list[MissionItem]) -> bool:
    return len(a) == len(b) and all(same_item(x, y) for x, y in zip(a, b, strict=True))


def upload(gcs, items: list[MissionItem], mission_type: int = MISSION_T, *, silent_once=(), duplicate=(),
           skip_ahead=(), timeout_s: float = 10.0):
    """Drive an upload as a GCS that answers requests (QGC, MAVSDK). Returns (MISSION_ACK, requests).

    Each seq is answered once (a request repeated because of our own duplicate or skip is not answered
    twice). ``silent_once``: seqs whose first request goes unanswered (a lost request or item: the vehicle
    must ask again by itself); ``duplicate``: seqs sent twice; ``skip_ahead``: seqs first answered with the
    next item (out of order). ``requests`` = [(seq, wall time, message type)] as the vehicle asked.
    """
    gcs.mav.mission_count_send(1, 1, len(items), mission_type)
    requests: list[tuple[int, float, str]] = []
    quiet, skipped, answered = set(silent_once), set(skip_ahead), set()
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        m = gcs.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"],
                     lambda m: m.mission_type == mission_type, max(0.01, deadline - time.monotonic()))
        if m is None:
            break
        assert (m.target_system, m.target_component) == GCS_IDS, "addressed to the uploader"
        if m.get_type() == "MISSION_ACK":
            return m, requests
        requests.append((m.seq, time.monotonic(), m.get_type()))
        if m.seq in quiet:
            quiet.discard(m.seq)
        elif m.seq in skipped and m.seq + 1 < len(items):
            skipped.discard(m.seq)
            gcs.mav.send(items[m.seq + 1].to_message(1, 1))
        elif m.seq not in answered:
            answered.add(m.seq)
            gcs.mav.send(items[m.seq].to_message(1, 1))
            if m.seq in duplicate:
                gcs.mav.send(items[m.seq].to_message(1, 1))
    raise AssertionError(f"no MISSION_ACK within {timeout_s} s; requests {[r[0] for r in requests]}")


def download(gcs, mission_type: int = MISSION_T, float_request: bool = False) -> list[MissionItem]:
    """MISSION_REQUEST_LIST, then each item with MISSION_REQUEST_INT (or the deprecated MISSION_REQUEST)."""
    gcs.mav.mission_request_list_send(1, 1, mission_type)
    count = gcs.wait("MISSION_COUNT", lambda m: m.mission_type == mission_type, 3.0)
    assert count is not None, f"no MISSION_COUNT for mission_type {mission_type}"
    assert (count.target_system, count.target_component) == GCS_IDS
    out = []
    for seq in range(count.count):
        send = gcs.mav.mission_request_send if float_request else gcs.mav.mission_request_int_send
        send(1, 1, seq, mission_type)
        it = gcs.wait(["MISSION_ITEM_INT", "MISSION_ITEM"], lambda m, s=seq: m.seq == s, 2.0)
        assert it is not None and it.get_type() == "MISSION_ITEM_INT", "always answered in the INT form"
        assert it.mission_type == mission_type
        out.append(MissionItem.from_message(it))
    gcs.mav.mission_ack_send(1, 1, M.MAV_MISSION_ACCEPTED, mission_type)
    return out


def clear_all(gcs) -> None:
    gcs.mav.mission_clear_all_send(1, 1, M.MAV_MISSION_TYPE_ALL)
    ack = gcs.wait("MISSION_ACK", lambda m: m.mission_type == M.MAV_MISSION_TYPE_ALL, 3.0)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED


def wait_ready(gcs, timeout_s: float = 20.0):
    """SYS_STATUS with GPS and pre-arm healthy (MAVSDK's health_all_ok), and the HOME_POSITION."""
    bits = M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_PREARM_CHECK
    st = gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & bits == bits, timeout_s)
    assert st is not None, f"vehicle not ready: {gcs.statustexts[-3:]}"
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    home = gcs.wait("HOME_POSITION", timeout_s=3.0)
    assert home is not None
    return home


def here(gcs) -> tuple[float, float]:
    """The vehicle's (north, east) from the origin: flights start wherever the previous one landed."""
    pos = gcs.wait("LOCAL_POSITION_NED", timeout_s=3.0)
    assert pos is not None
    return pos.x, pos.y


def settled_at(n_m: float, e_m: float, down_m: float, tol_m: float = 0.25):
    """A LOCAL_POSITION_NED predicate: near the point and nearly at rest (not passing through)."""
    return lambda m: (m.get_type() == "LOCAL_POSITION_NED" and math.dist((m.x, m.y, m.z), (n_m, e_m, down_m)) < tol_m
                      and math.hypot(m.vx, m.vy, m.vz) < 0.15)


def rates(gcs, hz: float, *msg_ids: int) -> None:
    for mid in msg_ids:
        gcs.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz if hz > 0 else 0)
        assert gcs.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED, mid


# --- step 2: requests and the new streams -----------------------------------------------------------------


def test_request_protocol_version_intervals_and_new_streams(gcs):
    gcs.command_long(M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)  # 519, older QGC
    one_ack(gcs, M.MAV_CMD_REQUEST_PROTOCOL_VERSION, M.MAV_RESULT_ACCEPTED)
    defaults_us = {M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 500000, M.MAVLINK_MSG_ID_ALTITUDE: 1000000,
                   M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 2000000, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: 1000000}
    for mid, us in defaults_us.items():  # PX4's GCS-link defaults
        gcs.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, mid)
        one_ack(gcs, M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAV_RESULT_ACCEPTED, window_s=0)
        mi = gcs.wait("MESSAGE_INTERVAL", lambda m, i=mid: m.message_id == i, 2.0)
        assert mi is not None and mi.interval_us == us, mid
    # on the ground the controller does not fly: no attitude setpoint to report yet
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_ATTITUDE_TARGET)
    one_ack(gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_TEMPORARILY_REJECTED)
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_ESTIMATOR_STATUS)
    one_ack(gcs, M.MAV_CMD_REQUEST_MESSAGE, M.MAV_RESULT_ACCEPTED, window_s=0)
    est = gcs.wait("ESTIMATOR_STATUS", timeout_s=2.0)
    assert est is not None and est.flags & M.ESTIMATOR_POS_HORIZ_ABS and est.flags & M.ESTIMATOR_ATTITUDE
    alt = gcs.wait("ALTITUDE", timeout_s=3.0)
    assert alt is not None and alt.altitude_amsl == pytest.approx(ORIGIN.alt_amsl_m, abs=0.5)
    assert abs(alt.altitude_relative) < 0.3 and math.isnan(alt.altitude_terrain)
    st = gcs.wait("SYS_STATUS", timeout_s=2.0)
    fence = M.MAV_SYS_STATUS_GEOFENCE
    assert st.onboard_control_sensors_health & fence, "no 'fence breach' in MAVProxy at connect"
    assert not st.onboard_control_sensors_enabled & fence, "fences are not enforced"


# --- step 3: parameters, the gaps -------------------------------------------------------------------------


def test_param_protocol_edge_cases(gcs):
    gcs.mav.param_request_read_send(1, 1, b"", 9999)  # index out of range
    err = gcs.wait("PARAM_ERROR", lambda m: m.param_index == 9999, 2.0)
    assert err is not None and err.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST
    assert (err.target_system, err.target_component) == GCS_IDS
    gcs.mav.param_set_send(1, 1, b"MAV_SYS_ID", wire_param(7, INT32), INT32)  # read-only: PARAM_ERROR, then the old
    # value echoed (PARAM_ERROR first: docs/mavlink.md, "Parameter protocol")
    err = gcs.wait(["PARAM_ERROR", "PARAM_VALUE"], lambda m: m.param_id == "MAV_SYS_ID", 2.0)
    assert err is not None and err.get_type() == "PARAM_ERROR" and err.error == M.MAV_PARAM_ERROR_READ_ONLY
    echo = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MAV_SYS_ID", 2.0)
    assert echo is not None and param_value(echo) == 1 and echo.param_type == INT32
    gcs.mav.param_request_read_send(1, 1, b"_HASH_CHECK", -1)  # QGC's PX4 cache probe: quietly ignored
    assert gcs.collect(["PARAM_VALUE", "PARAM_ERROR"], 0.3, lambda m: m.param_id == "_HASH_CHECK") == []
    gcs.mav.param_set_send(2, 1, b"MPC_XY_CRUISE", 1.0, REAL32)  # another system's parameter: not ours
    assert gcs.collect(["PARAM_VALUE", "PARAM_ERROR"], 0.3, lambda m: m.param_id == "MPC_XY_CRUISE") == []
    # MAVSDK lists with target component 1, QGC with 0: the same invariant table
    counts = set()
    for comp in (1, 0):
        gcs.mav.param_request_list_send(1, comp)
        seen: dict[str, int] = {}
        first = gcs.wait("PARAM_VALUE", timeout_s=2.0)
        assert first is not None
        seen[first.param_id] = first.param_index
        for m in gcs.collect("PARAM_VALUE", 0.5):
            assert seen.setdefault(m.param_id, m.param_index) == m.param_index
            counts.add(m.param_count)
        assert len(seen) == first.param_count
    assert len(counts) == 1


# --- step 4: missions over the wire -----------------------------------------------------------------------


def qgc_plan() -> list[MissionItem]:
    """QGC-like: frames 0 (AMSL) and 3 (relative) inside MISSION_ITEM_INT, real numbers in unused params."""
    return [
        nav(0, M.MAV_CMD_NAV_TAKEOFF, alt_m=3.0, frame=REL3, param1=-1.0),
        nav(1, M.MAV_CMD_NAV_WAYPOINT, 5.0, 0.0, 3.0, frame=REL3),
        nav(2, M.MAV_CMD_NAV_WAYPOINT, 5.0, 5.0, 4.0, frame=AMSL0, param2=1.5),
        cmd_item(3, M.MAV_CMD_CONDITION_DELAY, 2.0),
        nav(4, M.MAV_CMD_NAV_LAND, 5.0, 5.0, 0.0, frame=REL3),
    ]


def mavsdk_plan(n0: float = 0.0, e0: float = 0.0) -> list[MissionItem]:
    """The conformance sequence's step-4 set (docs/mavlink.md), MAVSDK-like: NAV items in frame 6, the others
    in frame 2, NaN where unset; a 3 m square starting at (n0, e0)."""
    return [
        nav(0, M.MAV_CMD_NAV_TAKEOFF, n0, e0, 2.0, param1=NAN, param2=NAN, param3=NAN, param4=NAN),
        cmd_item(1, M.MAV_CMD_DO_CHANGE_SPEED, 1.0, 1.0, -1.0, 0.0),
        nav(2, M.MAV_CMD_NAV_WAYPOINT, n0 + 3.0, e0, 2.5, param2=1.0, param4=NAN),
        nav(3, M.MAV_CMD_NAV_WAYPOINT, n0 + 3.0, e0 + 3.0, 2.5, frame=REL3, param2=1.0, param4=NAN),
        cmd_item(4, M.MAV_CMD_NAV_DELAY, 1.0, -1.0, -1.0, -1.0),
        nav(5, M.MAV_CMD_NAV_WAYPOINT, n0, e0 + 3.0, 2.0, param2=1.0, param4=NAN),
        MissionItem(6, MIS2, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, param1=NAN, param2=NAN, param3=NAN, param4=NAN),
    ]


def test_qgc_frames_upload_and_download_with_deprecated_mission_request(gcs):
    plan = qgc_plan()
    ack, requests = upload(gcs, plan)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == MISSION_T
    assert [r[0] for r in requests] == list(range(len(plan))), "every item requested once, in order"
    assert {r[2] for r in requests} == {"MISSION_REQUEST_INT"}
    cur = gcs.wait("MISSION_CURRENT", lambda m: m.total == len(plan), 3.0)
    assert cur is not None and cur.mission_state == M.MISSION_STATE_NOT_STARTED
    assert same_plan(download(gcs, float_request=True), plan), "returned as stored, frames 0/3 kept"


def test_mavsdk_upload_with_lost_request_duplicate_and_out_of_order_items(gcs):
    plan = mavsdk_plan()
    ack, requests = upload(gcs, plan, duplicate=(1,), skip_ahead=(3,), silent_once=(5,))
    assert ack.type == M.MAV_MISSION_ACCEPTED
    seqs = [r[0] for r in requests]
    # item 1 twice ⇒ 2 asked again; item 4 instead of 3 ⇒ 3 asked again; silence on 5 ⇒ 5 asked again
    assert seqs == [0, 1, 2, 2, 3, 3, 4, 5, 5, 6], seqs
    t_first, t_again = (t for s, t, _ in requests if s == 5)
    assert t_again - t_first < 0.5, "the vehicle re-requests within 0.5 s (MAVSDK gives up after 0.5 s x 5)"
    assert gcs.collect("MISSION_ACK", 0.3) == [], "one final ACK, no INVALID_SEQUENCE for the duplicate"
    assert same_plan(download(gcs), plan), "NaN params and both frames stored as sent"


@pytest.mark.parametrize(
    ("bad", "code"),
    [
        (MissionItem(1, REL6, M.MAV_CMD_USER_1, x=1, y=1, z=2.0), M.MAV_MISSION_UNSUPPORTED),
        (MissionItem(1, M.MAV_FRAME_LOCAL_NED, M.MAV_CMD_NAV_WAYPOINT, x=1, y=1, z=2.0),
         M.MAV_MISSION_UNSUPPORTED_FRAME),
        (MissionItem(1, REL6, M.MAV_CMD_NAV_WAYPOINT, x=91 * 10**7, y=85455940, z=2.0),
         M.MAV_MISSION_INVALID_PARAM5_X),
        (MissionItem(1, REL6, M.MAV_CMD_NAV_WAYPOINT, x=473977420, y=85455940, z=NAN),
         M.MAV_MISSION_INVALID_PARAM7),
        (MissionItem(1, MIS2, M.MAV_CMD_DO_CHANGE_SPEED, param1=1, param2=100, param3=-1),
         M.MAV_MISSION_INVALID_PARAM2),
    ],
    ids=["command", "frame", "latitude", "altitude", "speed"],
)
def test_invalid_item_answered_with_its_code_and_stored_mission_kept(gcs, bad, code):
    before = download(gcs)
    if not before:  # a known plan to keep
        assert upload(gcs, qgc_plan())[0].type == M.MAV_MISSION_ACCEPTED
        before = download(gcs)
    ack, requests = upload(gcs, [nav(0, M.MAV_CMD_NAV_WAYPOINT, 1.0, 0.0, 2.0), bad, cmd_item(2, 20)])
    assert ack.type == code and ack.mission_type == MISSION_T, (ack.type, code)
    assert [r[0] for r in requests] == [0, 1], "the transfer ends at the bad item"
    assert same_plan(download(gcs), before), "the old mission is kept"


def test_too_many_items_is_no_space_and_the_mission_is_kept(gcs):
    before = download(gcs)
    gcs.mav.mission_count_send(1, 1, 60000, MISSION_T)  # the vehicle takes 500
    ack = gcs.wait("MISSION_ACK", timeout_s=2.0)
    assert ack is not None and ack.type == M.MAV_MISSION_NO_SPACE and ack.mission_type == MISSION_T
    assert gcs.collect(["MISSION_REQUEST_INT", "MISSION_REQUEST"], 0.3) == []
    assert same_plan(download(gcs), before)


def test_fence_and_rally_round_trips_echo_mission_type_then_clear(gcs):
    mission = download(gcs)
    fence = [nav(i, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION, n, e, 0.0, frame=AMSL0, mission_type=FENCE_T,
                 param1=4.0) for i, (n, e) in enumerate([(-50, -50), (50, -50), (50, 50), (-50, 50)])]
    fence.append(nav(4, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION, 10.0, 10.0, 0.0, frame=AMSL0, mission_type=FENCE_T,
                     param1=3.0))
    fence = [dataclasses.replace(it, current=0) for it in fence]  # QGC: `current` only in missions
    rally = [nav(i, M.MAV_CMD_NAV_RALLY_POINT, n, e, 10.0, mission_type=RALLY_T)
             for i, (n, e) in enumerate([(20.0, 0.0), (0.0, 20.0)])]
    rally = [dataclasses.replace(it, current=0) for it in rally]
    for mtype, items in ((FENCE_T, fence), (RALLY_T, rally)):
        ack, requests = upload(gcs, items, mtype)
        assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == mtype
        assert len(requests) == len(items)
        assert same_plan(download(gcs, mtype), items)
    assert same_plan(download(gcs), mission), "the mission store is independent"
    st = gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_present & M.MAV_SYS_STATUS_GEOFENCE, 3.0)
    assert st is not None, "a stored fence is present ..."
    assert st.onboard_control_sensors_enabled & M.MAV_SYS_STATUS_GEOFENCE, "... and enforced (GF_ACTION 2)"
    assert st.onboard_control_sensors_health & M.MAV_SYS_STATUS_GEOFENCE, "home is inside: not breached"
    fs = gcs.wait("FENCE_STATUS", timeout_s=3.0)
    assert fs is not None and fs.breach_status == 0 and fs.breach_count == 0
    gcs.mav.mission_clear_all_send(1, 1, FENCE_T)
    ack = gcs.wait("MISSION_ACK", timeout_s=2.0)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == FENCE_T
    assert download(gcs, FENCE_T) == [] and len(download(gcs, RALLY_T)) == 2
    clear_all(gcs)
    for mtype in (MISSION_T, FENCE_T, RALLY_T):
        assert download(gcs, mtype) == []


def test_count_zero_clears_the_mission(gcs):
    assert upload(gcs, qgc_plan())[0].type == M.MAV_MISSION_ACCEPTED
    gcs.mav.mission_count_send(1, 1, 0, MISSION_T)
    ack = gcs.wait("MISSION_ACK", timeout_s=2.0)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == MISSION_T
    assert download(gcs) == []
    cur = gcs.wait("MISSION_CURRENT", timeout_s=3.0)
    assert cur.total == 0 and cur.mission_state == M.MISSION_STATE_NO_MISSION


def test_set_current_by_message_41_and_by_command_224(gcs):
    assert upload(gcs, qgc_plan())[0].type == M.MAV_MISSION_ACCEPTED
    gcs.drain(0.05)
    gcs.mav.mission_set_current_send(1, 1, 3)  # MAVSDK set_current_mission_item: no ACK, MISSION_CURRENT
    t0 = time.monotonic()
    cur = gcs.wait("MISSION_CURRENT", lambda m: m.seq == 3, 2.0)
    assert cur is not None and time.monotonic() - t0 < wall_bound(0.5), f"broadcast at once; {load_described()}"
    assert gcs.collect("COMMAND_ACK", 0.2) == []
    gcs.statustexts.clear()
    gcs.mav.mission_set_current_send(1, 1, 42)  # no such item: STATUSTEXT, current unchanged
    assert gcs.wait("STATUSTEXT", lambda m: "42" in m.text, 2.0) is not None
    assert gcs.wait("MISSION_CURRENT", timeout_s=2.0).seq == 3
    gcs.command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 1, 0)  # MAVProxy `wp set 1`
    one_ack(gcs, M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    assert gcs.wait("MISSION_CURRENT", lambda m: m.seq == 1, 2.0) is not None
    gcs.command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 9, 0)
    one_ack(gcs, M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_RESULT_DENIED)
    gcs.command_long(M.MAV_CMD_DO_SET_MISSION_CURRENT, 0, 1)  # back to the start, counters reset
    one_ack(gcs, M.MAV_CMD_DO_SET_MISSION_CURRENT, M.MAV_RESULT_ACCEPTED, window_s=0.05)


# --- steps 6-7: modes with pymavlink's own helpers --------------------------------------------------------


def test_pymavlink_mode_helpers_and_mode_decoding(gcs):
    conn = gcs.conn
    assert conn.mode_mapping() is not None and "LOITER" in conn.mode_mapping(), "PX4 identity ⇒ px4_map"
    for name, custom in (("RTL", RTL), ("LAND", LAND), ("LOITER", HOLD)):
        conn.set_mode(name)  # set_mode_px4: DO_SET_MODE(px4_map flags, main, sub)
        one_ack(gcs, M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED, window_s=0.05)
        assert gcs.wait_mode(custom, 3.0) is not None and conn.flightmode == name, (name, conn.flightmode)
    conn.set_mode_rtl()  # NAV_RETURN_TO_LAUNCH
    one_ack(gcs, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    conn.set_mode_loiter()  # NAV_LOITER_UNLIM
    one_ack(gcs, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    assert gcs.wait_mode(HOLD, 3.0) is not None
    clear_all(gcs)
    conn.set_mode_auto()  # MISSION_START without a mission
    one_ack(gcs, M.MAV_CMD_MISSION_START, M.MAV_RESULT_DENIED)
    gcs.mav.set_mode_send(7, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND)  # SET_MODE for another system
    assert gcs.collect("HEARTBEAT", 1.2, lambda m: m.get_srcComponent() == 1 and m.custom_mode == LAND) == []


# --- step 10: commands, the gaps --------------------------------------------------------------------------


def test_unsupported_commands_are_answered_at_once_in_both_forms(gcs):
    for command in (M.MAV_CMD_DO_SET_ACTUATOR, M.MAV_CMD_DO_SET_RELAY, M.MAV_CMD_DO_DIGICAM_CONTROL,
                    M.MAV_CMD_DO_MOUNT_CONTROL, M.MAV_CMD_IMAGE_START_CAPTURE, M.MAV_CMD_USER_1):
        t0 = time.monotonic()
        gcs.command_long(command, 1, 1)
        one_ack(gcs, command, M.MAV_RESULT_UNSUPPORTED, window_s=0.05)
        assert time.monotonic() - t0 < wall_bound(0.5), load_described()
        gcs.command_int(command, M.MAV_FRAME_GLOBAL_INT, 1, 1)
        one_ack(gcs, command, M.MAV_RESULT_UNSUPPORTED, window_s=0.05)


def test_commands_for_another_system_or_component_are_ignored(gcs):
    gcs.command_long(M.MAV_CMD_NAV_LOITER_UNLIM, target_system=2)
    gcs.mav.command_int_send(42, 1, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0,
                             0, 0, 0, 0, 0, 0, 0)
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                     target_component=M.MAV_COMP_ID_GIMBAL)
    assert gcs.collect("COMMAND_ACK", 0.6) == []
    gcs.command_long(M.MAV_CMD_NAV_LOITER_UNLIM, target_system=0, target_component=0)  # broadcast: ours
    one_ack(gcs, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_RESULT_ACCEPTED, window_s=0.05)


def test_command_int_takeoff_reposition_and_land_in_flight(gcs):
    clear_all(gcs)
    home = wait_ready(gcs)
    rates(gcs, 10, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT)
    n0, e0 = here(gcs)
    gcs.command_int(M.MAV_CMD_NAV_TAKEOFF, M.MAV_FRAME_LOCAL_NED, z=2.0)
    one_ack(gcs, M.MAV_CMD_NAV_TAKEOFF, RESULT_UNSUPPORTED_FRAME, window_s=0.05)
    gcs.command_int(M.MAV_CMD_NAV_TAKEOFF, REL6, NAN, NAN, NAN, NAN, 0, 0, 2.0)  # relative 2 m, here
    one_ack(gcs, M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED)
    assert gcs.wait_mode(TAKEOFF, 3.0) is not None
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    one_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    assert vehicle_hb(gcs, lambda m: m.custom_mode == HOLD and armed(m), 20.0) is not None, "then Hold"
    x, y = latlon_e7(n0 + 3.0, e0)
    outputs = []  # from the command on: at --speed 0 most of the 3 m are flown while the ACK is awaited
    gcs.taps.append(lambda m: outputs.append(m) if m.get_type() == "NAV_CONTROLLER_OUTPUT" else None)
    try:
        gcs.command_int(M.MAV_CMD_DO_REPOSITION, REL6, 2.0, M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, 0, NAN,
                        x, y, 2.5)  # MAVSDK goto_location, relative frame
        one_ack(gcs, M.MAV_CMD_DO_REPOSITION, M.MAV_RESULT_ACCEPTED, window_s=0.05)
        pos = watch(gcs, settled_at(n0 + 3.0, e0, -2.5), 20.0)
    finally:
        gcs.taps.clear()
    assert pos is not None, "flew to the reposition target"
    assert outputs and all(o.wp_dist <= 4 for o in outputs)
    assert any(abs(o.target_bearing) <= 10 and o.wp_dist >= 1 for o in outputs), "bearing north to the target"
    x, y = latlon_e7(n0 + 3.0, e0 + 3.0)
    gcs.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_GLOBAL_INT, NAN, 1, 0, NAN, x, y,
                    home.altitude / 1000.0 + 2.0)  # AMSL
    one_ack(gcs, M.MAV_CMD_DO_REPOSITION, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    assert watch(gcs, settled_at(n0 + 3.0, e0 + 3.0, -2.0), 20.0) is not None
    for command, params in ((M.MAV_CMD_DO_CHANGE_SPEED, (1, 1.5, -1, 0)), (M.MAV_CMD_DO_PAUSE_CONTINUE, (0,))):
        gcs.command_long(command, *params)
        one_ack(gcs, command, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    gcs.command_int(M.MAV_CMD_NAV_LAND, M.MAV_FRAME_GLOBAL_INT, 0, 0, 0, NAN, 0, 0, NAN)  # land here
    one_ack(gcs, M.MAV_CMD_NAV_LAND, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    assert wait_landed_disarmed(gcs, 40.0) is not None
    pos = gcs.wait("LOCAL_POSITION_NED", timeout_s=2.0)
    assert math.dist((pos.x, pos.y), (n0 + 3.0, e0 + 3.0)) < 0.3 and abs(pos.z) < 0.1
    rates(gcs, 0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT)


# --- step 5: a full mission flown to landing (MAVSDK's sequence) ------------------------------------------


def test_full_mission_every_item_reached_once_complete_and_attitude_target(gcs):
    wait_ready(gcs)
    plan = mavsdk_plan(*here(gcs))
    assert upload(gcs, plan)[0].type == M.MAV_MISSION_ACCEPTED
    cur = gcs.wait("MISSION_CURRENT", lambda m: m.total == len(plan), 3.0)
    assert cur.mission_state == M.MISSION_STATE_NOT_STARTED and cur.seq == 0
    att_hz = 25.0
    rates(gcs, att_hz, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_TARGET)
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # MAVSDK: action.arm() ...
    one_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, window_s=0)
    gcs.command_long(M.MAV_CMD_DO_SET_MODE,  # ... then mission.start_mission(): AUTO.MISSION, armed bit set
                     M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED,
                     mavutil.PX4_CUSTOM_MAIN_MODE_AUTO, mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION)
    one_ack(gcs, M.MAV_CMD_DO_SET_MODE, M.MAV_RESULT_ACCEPTED, window_s=0)
    reached: list[int] = []
    states: list[int] = []
    att: dict[int, object] = {}
    att_t: dict[int, object] = {}

    def on(m):
        t = m.get_type()
        if t == "MISSION_ITEM_REACHED":
            reached.append(m.seq)
        elif t == "MISSION_CURRENT" and (not states or states[-1] != m.mission_state):
            states.append(m.mission_state)
        elif t == "ATTITUDE":
            att[m.time_boot_ms] = m
        elif t == "ATTITUDE_TARGET":
            att_t[m.time_boot_ms] = m

    assert wait_landed_disarmed(gcs, 60.0, on=on) is not None, gcs.statustexts[-5:]
    watch(gcs, lambda m: m.get_type() == "MISSION_CURRENT", 3.0, on=on)
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    home = gcs.wait("HOME_POSITION", timeout_s=3.0)  # set at arming
    assert reached == list(range(len(plan))), "every item reached once, in order"
    assert states[0] == M.MISSION_STATE_ACTIVE and states[-1] == M.MISSION_STATE_COMPLETE, states
    pos = gcs.wait("LOCAL_POSITION_NED", timeout_s=3.0)
    assert math.dist((pos.x, pos.y), (home.x, home.y)) < 0.3, "RTL landed at home"
    # ATTITUDE_TARGET: while flying, at the requested rate, in the same control steps as ATTITUDE
    assert len(att_t) > 10 * att_hz * 0.5, len(att_t)
    unpaired = set(att_t) - set(att)
    assert len(unpaired) <= 2, f"{len(unpaired)} of {len(att_t)} targets without an ATTITUDE of the same ms"
    for m in att_t.values():
        assert math.isclose(sum(c * c for c in m.q), 1.0, abs_tol=1e-5) and 0.0 < m.thrust <= 1.0
        assert m.type_mask == 0
    pairs = []  # (φ, φ_d, θ, θ_d) of the same control step
    for t_ms, m in att_t.items():
        if t_ms in att:
            w, x, y, z = m.q
            roll_d = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
            pitch_d = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
            pairs.append((att[t_ms].roll, roll_d, att[t_ms].pitch, pitch_d))
    phi, phi_d, theta, theta_d = (np.array(c) for c in zip(*pairs, strict=True))
    # the vehicle follows Θ_d (the attitude loop lags it at the square's corners)
    assert np.corrcoef(phi, phi_d)[0, 1] > 0.5 and np.corrcoef(theta, theta_d)[0, 1] > 0.5
    rates(gcs, 0, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_TARGET)


# --- a mission replaced in flight ---------------------------------------------------------------------------


def test_mission_replaced_in_flight_continues_at_the_new_current_item(gcs):
    """Documented rule (executor.replace_plan, PX4-like): fly on from the current reference to the new plan's
    current item (seq 0), then the rest of the new plan."""
    wait_ready(gcs)
    rates(gcs, 10, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)
    n0, e0 = here(gcs)
    long_leg = [nav(0, M.MAV_CMD_NAV_TAKEOFF, n0, e0, 2.5), nav(1, M.MAV_CMD_NAV_WAYPOINT, n0 + 30.0, e0, 2.5),
                cmd_item(2, M.MAV_CMD_NAV_LAND)]
    assert upload(gcs, long_leg)[0].type == M.MAV_MISSION_ACCEPTED
    gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MISSION)  # QGC: mode, then arm
    assert gcs.wait_mode(MISSION, 3.0) is not None
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    one_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, window_s=0)
    reached: list[int] = []
    record = lambda m: reached.append(m.seq) if m.get_type() == "MISSION_ITEM_REACHED" else None  # noqa: E731
    assert watch(gcs, lambda m: m.get_type() == "LOCAL_POSITION_NED" and m.x > n0 + 2.0, 30.0, on=record)
    assert reached == [0], "on the long leg"
    replacement = [nav(0, M.MAV_CMD_NAV_WAYPOINT, n0, e0 + 4.0, 2.5),
                   nav(1, M.MAV_CMD_NAV_LAND, n0, e0 + 4.0, 0.0)]
    reached.clear()
    ack, _ = upload(gcs, replacement)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    cur = gcs.wait("MISSION_CURRENT", lambda m: m.total == 2, 2.0)
    assert cur is not None and cur.seq == 0 and cur.mission_state == M.MISSION_STATE_ACTIVE
    assert wait_landed_disarmed(gcs, 40.0, on=record) is not None
    assert reached == [0, 1], reached
    pos = gcs.wait("LOCAL_POSITION_NED", timeout_s=2.0)
    assert math.dist((pos.x, pos.y), (n0, e0 + 4.0)) < 0.3, "landed at the new plan's land point"
    assert gcs.wait("MISSION_CURRENT", timeout_s=3.0).mission_state == M.MISSION_STATE_COMPLETE
    rates(gcs, 0, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED)


# --- arming denied, and garbage on the link -----------------------------------------------------------------


def test_arming_denied_with_statustext_reason_until_reboot(gcs):
    wait_ready(gcs)
    gcs.command_long(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)  # the breaker's default (docs/security.md)
    one_ack(gcs, M.MAV_CMD_DO_FLIGHTTERMINATION, M.MAV_RESULT_DENIED, window_s=0.05)
    gcs.mav.param_set_send(1, 1, b"CBRK_FLIGHTTERM", 0.0, M.MAV_PARAM_TYPE_INT32)
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "CBRK_FLIGHTTERM", 2.0) is not None
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)  # PX4 terminates an armed vehicle only
    one_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, window_s=0)
    gcs.command_long(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)
    one_ack(gcs, M.MAV_CMD_DO_FLIGHTTERMINATION, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    assert vehicle_hb(gcs, lambda m: m.system_status == M.MAV_STATE_FLIGHT_TERMINATION) is not None
    gcs.statustexts.clear()
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    one_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_DENIED, window_s=0)
    st = gcs.wait("STATUSTEXT", lambda m: m.text.startswith("Arming denied"), 2.0)
    assert st is not None and "terminat" in st.text and st.severity == M.MAV_SEVERITY_CRITICAL, st
    assert not gcs.wait("SYS_STATUS").onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    gcs.command_long(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)  # MAVSDK action.reboot()
    one_ack(gcs, M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, M.MAV_RESULT_ACCEPTED, window_s=0.05)
    assert vehicle_hb(gcs, lambda m: m.system_status == M.MAV_STATE_STANDBY) is not None
    wait_ready(gcs)
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    one_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, window_s=0)
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    one_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, window_s=0.05)


def test_garbage_and_mavlink1_frames_are_counted_and_survived(vehicle, gcs):
    base = gcs.wait("SYS_STATUS", timeout_s=2.0).errors_comm
    tx = new_codec(255, 190)
    good = M.MAVLink_ping_message(1, 2, 0, 0).pack(tx)
    bad_crc = good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]])
    junk = [b"\x00" * 40, b"hello", b"\xfd\x09\x00\x00", bad_crc, good[: len(good) // 2], bytes(range(256))]
    v1 = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                        M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    v1_frame = v1.pack(new_codec(255, 190), force_mavlink1=True)
    assert v1_frame[0] == 0xFE
    parser = new_codec(255, 190)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(0.2)
        for data in junk:
            s.sendto(data, ("127.0.0.1", vehicle.gcs_local))
        s.sendto(v1_frame, ("127.0.0.1", vehicle.gcs_local))
        answers, got_version = [], False
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline and not got_version:
            try:
                data = s.recv(65535)
            except TimeoutError:
                continue
            for m in parser.parse_buffer(data) or []:
                if m.get_type() in ("COMMAND_ACK", "AUTOPILOT_VERSION"):
                    answers.append((m, data[0]))
                    got_version = got_version or m.get_type() == "AUTOPILOT_VERSION"
    acks_v1 = [m for m, _ in answers if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks_v1] == [M.MAV_RESULT_ACCEPTED], "a MAVLink 1 command is served"
    assert all(first == 0xFD for _, first in answers), "answered in MAVLink 2"
    st = gcs.wait("SYS_STATUS", lambda m: m.errors_comm >= base + len(junk) - 1, 3.0)
    assert st is not None, "garbage is counted in SYS_STATUS.errors_comm"
    assert vehicle.ap.poll() is None and "Traceback" not in vehicle.ap_stderr()
    gcs.mav.ping_send(7, 3, 0, 0)
    assert gcs.wait("PING", lambda m: m.seq == 3, 2.0) is not None


# --- step 9: GCS link loss --------------------------------------------------------------------------------


def test_gcs_heartbeat_loss_triggers_return(gcs):
    """NAV_DLL_ACT = 2 (Return), COM_DL_LOSS_T = 1 s: heartbeats stop in the air ⇒ RTL, announced."""
    clear_all(gcs)
    wait_ready(gcs)
    gcs.heartbeat()
    set_param(gcs, "COM_DL_LOSS_T", 1.0)
    set_param(gcs, "NAV_DLL_ACT", 2, INT32)
    try:
        last_hb = [0.0]

        def beat(_m):
            if time.monotonic() >= last_hb[0] + 0.25:
                gcs.heartbeat()
                last_hb[0] = time.monotonic()

        gcs.command_long(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN)  # MIS_TAKEOFF_ALT
        one_ack(gcs, M.MAV_CMD_NAV_TAKEOFF, M.MAV_RESULT_ACCEPTED, window_s=0)
        gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        one_ack(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_RESULT_ACCEPTED, window_s=0)
        hold = watch(gcs, lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                     and m.custom_mode == HOLD and armed(m), 20.0, on=beat)
        assert hold is not None, "took off with the GCS link up"
        gcs.statustexts.clear()  # no more heartbeats from here
        rtl = vehicle_hb(gcs, lambda m: m.custom_mode == RTL, 5.0)
        assert rtl is not None, gcs.statustexts
        since_hb = time.monotonic() - last_hb[0]
        assert 1.0 <= since_hb < wall_bound(3.5), f"COM_DL_LOSS_T after the last heartbeat; {load_described()}"
        assert rtl.system_status == M.MAV_STATE_CRITICAL and armed(rtl)
        assert "Failsafe: GCS link lost" in gcs.statustexts
        gcs.heartbeat()
        assert gcs.wait("STATUSTEXT", lambda m: m.text == "GCS link regained", 2.0) is not None
        assert wait_landed_disarmed(gcs, 40.0, on=beat) is not None, "returned and landed"
    finally:
        set_param(gcs, "NAV_DLL_ACT", 0, INT32)
        set_param(gcs, "COM_DL_LOSS_T", 10.0)
