"""MissionServer against scripted GCS behaviour (QGC, MAVSDK, MAVProxy), every error path, no sockets.

Messages go through a real MAVLink 2 codec so that source ids are set as on the wire and every reply is proven
encodable; time is explicit.
"""

import math

import numpy as np
import pytest

from autopilot.mission import executor as ex
from autopilot.mission.files import rectangle_mission
from autopilot.mission.plan import FENCE, MISSION, RALLY, MissionItem, MissionLimits, Plans
from autopilot.mission.protocol import (
    Ignored,
    MissionServer,
    PlanCleared,
    PlanReplaced,
    SetCurrent,
    SetCurrentRejected,
    TransferFailed,
    mission_current_message,
)
from quadsil_common.mav import mavlink, new_codec

SYSID, COMPID = 1, mavlink.MAV_COMP_ID_AUTOPILOT1
QGC = (255, 190)
MAVSDK = (245, 190)
MAVPROXY = (255, 230)
LAT0, LON0 = 473977420, 85455940  # degE7


def wire(msg, src=QGC):
    """Encode as sent by ``src`` and decode again: header ids set, fields rounded as on the wire."""
    codec = new_codec(*src)
    return codec.decode(bytearray(msg.pack(codec)))


class Link:
    """A fake ``send``: records (message, peer) after a round trip through the vehicle's codec."""

    def __init__(self):
        self.sent = []
        self._codec = new_codec(SYSID, COMPID)

    def __call__(self, msg, peer):
        self.sent.append((self._codec.decode(bytearray(msg.pack(self._codec))), peer))

    def take(self):
        out, self.sent = self.sent, []
        return out

    def types(self):
        return [m.get_type() for m, _ in self.sent]


@pytest.fixture
def link():
    return Link()


@pytest.fixture
def server(link):
    return MissionServer(Plans(), link, SYSID, COMPID)


def count_msg(n, mission_type=MISSION, target=(SYSID, COMPID)):
    return mavlink.MAVLink_mission_count_message(
        target_system=target[0], target_component=target[1], count=n, mission_type=mission_type
    )


def item_msg(item: MissionItem, target=(SYSID, COMPID)):
    return item.to_message(target[0], target[1])


def waypoint(seq, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, north_e7=0, alt_m=10.0, **kw):
    base = dict(
        seq=seq,
        frame=frame,
        command=mavlink.MAV_CMD_NAV_WAYPOINT,
        current=1 if seq == 0 else 0,
        param1=0.0,
        param2=1.0,
        param3=0.0,
        param4=math.nan,
        x=LAT0 + north_e7,
        y=LON0,
        z=alt_m,
    )
    base.update(kw)
    return MissionItem(**base)


def qgc_mission():
    """What QGC (PX4 plugin) uploads: frames 3 and 2, NaN yaw, a takeoff first."""
    return [
        MissionItem(
            0,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mavlink.MAV_CMD_NAV_TAKEOFF,
            1,
            1,
            0.0,
            0.0,
            0.0,
            math.nan,
            LAT0,
            LON0,
            10.0,
        ),
        waypoint(1, frame=mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT, north_e7=900),
        waypoint(2, frame=mavlink.MAV_FRAME_GLOBAL, north_e7=1800, alt_m=498.0),  # AMSL
        MissionItem(
            3, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_CONDITION_DELAY, 0, 1, 2.0, 0, 0, 0, 0, 0, 0.0
        ),
        MissionItem(
            4, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1, 0, 0, 0, 0, 0, 0, 0
        ),
    ]


def mavsdk_mission():
    """What MAVSDK uploads: NAV items in frame 6, others in frame 2, every unset param NaN."""
    nan = math.nan
    return [
        MissionItem(
            0,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mavlink.MAV_CMD_NAV_WAYPOINT,
            1,
            1,
            0.5,
            1.0,
            0.0,
            nan,
            LAT0,
            LON0,
            5.0,
        ),
        MissionItem(
            1,
            mavlink.MAV_FRAME_MISSION,
            mavlink.MAV_CMD_DO_CHANGE_SPEED,
            0,
            1,
            1.0,
            2.0,
            -1.0,
            0.0,
            0,
            0,
            nan,
        ),
        MissionItem(
            2,
            mavlink.MAV_FRAME_MISSION,
            mavlink.MAV_CMD_IMAGE_START_CAPTURE,
            0,
            1,
            0.0,
            0.0,
            1.0,
            nan,
            0,
            0,
            nan,
        ),
        MissionItem(
            3, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_DELAY, 0, 1, 3.0, nan, nan, nan, 0, 0, nan
        ),
        MissionItem(
            4,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            mavlink.MAV_CMD_NAV_WAYPOINT,
            0,
            1,
            0.0,
            3.0,
            0.0,
            nan,
            LAT0 + 900,
            LON0 + 900,
            5.0,
        ),
        MissionItem(
            5,
            mavlink.MAV_FRAME_MISSION,
            mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH,
            0,
            1,
            nan,
            nan,
            nan,
            nan,
            0,
            0,
            nan,
        ),
    ]


def upload(server, link, items, src=QGC, mission_type=MISSION, t0_s=0.0):
    """Drive a GCS that answers each request with the requested item; returns (events, last time)."""
    events = server.handle(wire(count_msg(len(items), mission_type), src), src, t0_s)
    t = t0_s
    by_seq = {it.seq: it for it in items}
    while True:
        sent = link.take()
        requests = [m for m, _ in sent if m.get_type() == "MISSION_REQUEST_INT"]
        acks = [m for m, _ in sent if m.get_type() == "MISSION_ACK"]
        if acks:
            return events, acks[-1]
        assert len(requests) == 1, sent
        req = requests[0]
        assert (req.target_system, req.target_component) == src
        assert req.mission_type == mission_type
        t += 0.01
        events += server.handle(wire(item_msg(by_seq[req.seq]), src), src, t)


def items_equal(a: MissionItem, b: MissionItem) -> bool:
    fa, fb = a.__dict__, b.__dict__
    for k in fa:
        va, vb = fa[k], fb[k]
        if isinstance(va, float) and math.isnan(va):
            if not math.isnan(vb):
                return False
        elif isinstance(va, float):
            if abs(va - vb) > 1e-4 * max(1.0, abs(va)):
                return False
        elif va != vb:
            return False
    return True


def download(server, link, src=QGC, mission_type=MISSION, use_float_request=False, send_ack=True, t_s=100.0):
    server.handle(
        wire(mavlink.MAVLink_mission_request_list_message(SYSID, COMPID, mission_type), src), src, t_s
    )
    ((cnt, peer),) = link.take()
    assert cnt.get_type() == "MISSION_COUNT" and cnt.mission_type == mission_type and peer == src
    assert (cnt.target_system, cnt.target_component) == src
    out = []
    cls = (
        mavlink.MAVLink_mission_request_message
        if use_float_request
        else mavlink.MAVLink_mission_request_int_message
    )
    for seq in range(cnt.count):
        server.handle(wire(cls(SYSID, COMPID, seq, mission_type), src), src, t_s)
        ((msg, _),) = link.take()
        assert msg.get_type() == "MISSION_ITEM_INT"
        assert msg.mission_type == mission_type and msg.seq == seq
        out.append(MissionItem.from_message(msg))
    if send_ack:
        server.handle(
            wire(mavlink.MAVLink_mission_ack_message(SYSID, COMPID, 0, mission_type), src), src, t_s
        )
        assert link.take() == []
    return out


# --- upload -------------------------------------------------------------------------------------------------


@pytest.mark.parametrize("make, src", [(qgc_mission, QGC), (mavsdk_mission, MAVSDK)])
def test_upload_happy_path_stores_items_as_sent_and_downloads_them_back(server, link, make, src):
    items = make()
    events, ack = upload(server, link, items, src=src)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == MISSION
    assert (ack.target_system, ack.target_component) == src
    plan = server.plans.mission
    assert events == [PlanReplaced(MISSION, len(items), plan.plan_id)] and plan.plan_id != 0
    for stored, sent in zip(plan.items, items, strict=True):
        assert items_equal(stored, sent)  # frame 3 stays 3, frame 0 stays 0, NaN stays NaN
    back = download(server, link, src=src)
    assert all(items_equal(a, b) for a, b in zip(back, items, strict=True))


def test_count_zero_clears_and_acks_accepted(server, link):
    upload(server, link, qgc_mission())
    events = server.handle(wire(count_msg(0)), QGC, 1.0)
    ((ack, _),) = link.take()
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert events == [PlanCleared(MISSION)] and len(server.plans.mission) == 0
    assert download(server, link) == []


def test_dropped_request_is_re_requested_by_tick_then_transfer_aborts_quietly(link):
    server = MissionServer(Plans(), link, SYSID, COMPID, retry_s=0.25, max_retries=5)
    server.handle(wire(count_msg(2)), QGC, 0.0)
    first = link.take()
    assert [m.seq for m, _ in first] == [0]
    assert server.tick(0.2) == [] and link.take() == []  # before retry_s: nothing
    t = 0.0
    for _ in range(5):  # GCS stays silent: the same request is re-sent every retry_s
        t += 0.25
        assert server.tick(t) == []
        ((msg, peer),) = link.take()
        assert msg.get_type() == "MISSION_REQUEST_INT" and msg.seq == 0 and peer == QGC
        assert (msg.target_system, msg.target_component) == QGC
    events = server.tick(t + 0.25)
    assert len(events) == 1 and isinstance(events[0], TransferFailed) and events[0].result is None
    assert link.take() == []  # no ACK on timeout
    assert not server.busy
    assert server.tick(t + 1.0) == [] and link.take() == []


def test_retry_counter_resets_after_each_good_item(link):
    server = MissionServer(Plans(), link, SYSID, COMPID, retry_s=0.25, max_retries=2)
    items = qgc_mission()
    server.handle(wire(count_msg(len(items))), QGC, 0.0)
    t = 0.0
    for item in items:
        link.take()
        for _ in range(2):  # two lost requests per item, each recovered by tick()
            t += 0.25
            assert server.tick(t) == []
        assert [m.seq for m, _ in link.take()] == [item.seq, item.seq]
        t += 0.01
        server.handle(wire(item_msg(item)), QGC, t)
    ((ack, _),) = link.take()
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_ACCEPTED


def test_duplicate_and_out_of_order_items_are_re_requested_never_invalid_sequence(server, link):
    items = qgc_mission()
    server.handle(wire(count_msg(len(items))), QGC, 0.0)
    link.take()
    server.handle(wire(item_msg(items[0])), QGC, 0.1)
    assert [m.seq for m, _ in link.take()] == [1]
    server.handle(wire(item_msg(items[0])), QGC, 0.2)  # duplicate
    assert [(m.get_type(), m.seq) for m, _ in link.take()] == [("MISSION_REQUEST_INT", 1)]
    server.handle(wire(item_msg(items[3])), QGC, 0.3)  # out of order (ahead)
    assert [(m.get_type(), m.seq) for m, _ in link.take()] == [("MISSION_REQUEST_INT", 1)]
    for item in items[1:]:
        server.handle(wire(item_msg(item)), QGC, 0.4)
    sent = link.take()
    assert sent[-1][0].get_type() == "MISSION_ACK" and sent[-1][0].type == mavlink.MAV_MISSION_ACCEPTED
    assert all(m.get_type() != "MISSION_ACK" or m.type == 0 for m, _ in sent)
    assert len(server.plans.mission) == len(items)


def test_same_partner_count_restarts_transfer(server, link):
    items = qgc_mission()
    server.handle(wire(count_msg(len(items))), QGC, 0.0)
    server.handle(wire(item_msg(items[0])), QGC, 0.1)
    link.take()
    server.handle(wire(count_msg(len(items))), QGC, 0.2)  # QGC re-sends COUNT
    assert [(m.get_type(), m.seq) for m, _ in link.take()] == [("MISSION_REQUEST_INT", 0)]
    events, ack = upload(server, link, items, t0_s=0.3)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED


def bad(item: MissionItem, **kw) -> MissionItem:
    d = dict(item.__dict__)
    d.update(kw)
    return MissionItem(**d)


def float_item_msg(item: MissionItem, x_deg: float, y_deg: float):
    return mavlink.MAVLink_mission_item_message(
        SYSID,
        COMPID,
        item.seq,
        item.frame,
        item.command,
        item.current,
        item.autocontinue,
        item.param1,
        item.param2,
        item.param3,
        item.param4,
        x_deg,
        y_deg,
        item.z,
        item.mission_type,
    )


@pytest.mark.parametrize(
    "bad_item, code",
    [
        (bad(waypoint(1), x=95 * 10**7), mavlink.MAV_MISSION_INVALID_PARAM5_X),
        (bad(waypoint(1), x=-91 * 10**7), mavlink.MAV_MISSION_INVALID_PARAM5_X),
        (bad(waypoint(1), y=181 * 10**7), mavlink.MAV_MISSION_INVALID_PARAM6_Y),
        (bad(waypoint(1), z=math.nan), mavlink.MAV_MISSION_INVALID_PARAM7),
        (bad(waypoint(1), z=5000.0), mavlink.MAV_MISSION_INVALID_PARAM7),
        (bad(waypoint(1), z=math.inf), mavlink.MAV_MISSION_INVALID_PARAM7),
        (bad(waypoint(1), command=mavlink.MAV_CMD_NAV_VTOL_TAKEOFF), mavlink.MAV_MISSION_UNSUPPORTED),
        (bad(waypoint(1), command=mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT), mavlink.MAV_MISSION_UNSUPPORTED),
        (bad(waypoint(1), frame=mavlink.MAV_FRAME_LOCAL_NED), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
        (bad(waypoint(1), frame=mavlink.MAV_FRAME_MISSION), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
        (bad(waypoint(1), frame=mavlink.MAV_FRAME_BODY_FRD), mavlink.MAV_MISSION_UNSUPPORTED_FRAME),
        (bad(waypoint(1), param1=-1.0), mavlink.MAV_MISSION_INVALID_PARAM1),
        (bad(waypoint(1), param2=-3.0), mavlink.MAV_MISSION_INVALID_PARAM2),
        (bad(waypoint(1), param3=math.inf), mavlink.MAV_MISSION_INVALID_PARAM3),
        (bad(waypoint(1), param4=-math.inf), mavlink.MAV_MISSION_INVALID_PARAM4),
        (
            MissionItem(1, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_CHANGE_SPEED, param1=1, param2=-5.0),
            mavlink.MAV_MISSION_INVALID_PARAM2,
        ),
        (
            MissionItem(
                1, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_LOITER_TIME, param1=-2.0, x=LAT0, y=LON0
            ),
            mavlink.MAV_MISSION_UNSUPPORTED_FRAME,
        ),
        (
            MissionItem(
                1,
                mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                mavlink.MAV_CMD_NAV_LOITER_TIME,
                param1=-2.0,
                x=LAT0,
                y=LON0,
                z=10.0,
            ),
            mavlink.MAV_MISSION_INVALID_PARAM1,
        ),
        (
            MissionItem(1, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_NAV_DELAY, param1=-1.0),
            mavlink.MAV_MISSION_INVALID_PARAM1,
        ),
        (
            MissionItem(1, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP, param1=1.0, param2=2.0),
            mavlink.MAV_MISSION_INVALID_PARAM1,
        ),  # jump to itself
        (
            MissionItem(1, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP, param1=9.0, param2=2.0),
            mavlink.MAV_MISSION_INVALID_PARAM1,
        ),  # beyond the announced count
        (
            MissionItem(1, mavlink.MAV_FRAME_MISSION, mavlink.MAV_CMD_DO_JUMP, param1=0.0, param2=-3.0),
            mavlink.MAV_MISSION_INVALID_PARAM2,
        ),
    ],
)
def test_invalid_item_is_rejected_with_its_code_and_old_plan_kept(server, link, bad_item, code):
    upload(server, link, qgc_mission(), t0_s=0.0)
    old = server.plans.mission
    new = [waypoint(0), bad_item, waypoint(2)]
    events, ack = upload(server, link, new, t0_s=10.0)
    assert ack.type == code and ack.mission_type == MISSION
    assert (ack.target_system, ack.target_component) == QGC
    assert isinstance(events[-1], TransferFailed) and events[-1].result == code
    assert server.plans.mission is old
    assert not server.busy


def test_nan_latitude_in_float_mission_item_is_invalid_param5(server, link):
    upload(server, link, qgc_mission())
    old = server.plans.mission
    server.handle(wire(count_msg(2)), QGC, 5.0)
    link.take()
    server.handle(wire(float_item_msg(waypoint(0), math.nan, LON0 / 1e7)), QGC, 5.1)
    ((ack, _),) = link.take()
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_INVALID_PARAM5_X
    assert server.plans.mission is old


def test_float_mission_item_upload_is_converted_and_answered_in_kind(server, link):
    items = [waypoint(0), waypoint(1, north_e7=1234)]
    server.handle(wire(count_msg(2)), QGC, 0.0)
    ((req, _),) = link.take()
    assert req.get_type() == "MISSION_REQUEST_INT"
    server.handle(wire(float_item_msg(items[0], items[0].x / 1e7, items[0].y / 1e7)), QGC, 0.1)
    ((req, _),) = link.take()
    assert req.get_type() == "MISSION_REQUEST" and req.seq == 1
    server.handle(wire(float_item_msg(items[1], items[1].x / 1e7, items[1].y / 1e7)), QGC, 0.2)
    ((ack, _),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    stored = server.plans.mission.items
    # float32 on the wire: degE7 recovered to within float32 resolution of the degrees (~0.4 m at 47°)
    assert abs(stored[1].x - items[1].x) < 40 and stored[1].frame == items[1].frame


def test_too_many_items_no_space_and_plan_kept(link):
    server = MissionServer(Plans(), link, SYSID, COMPID, max_items=10)
    upload(server, link, qgc_mission())
    old = server.plans.mission
    events = server.handle(wire(count_msg(11)), QGC, 1.0)
    ((ack, _),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_NO_SPACE and ack.mission_type == MISSION
    assert events[-1].result == mavlink.MAV_MISSION_NO_SPACE
    assert server.plans.mission is old and not server.busy


def test_limits_default_max_items_from_plans():
    plans = Plans(limits=MissionLimits(max_items=3))
    server = MissionServer(plans, Link(), SYSID, COMPID)
    assert server.max_items == 3


def test_other_partner_mid_transfer_is_denied_and_first_transfer_completes(server, link):
    items = qgc_mission()
    server.handle(wire(count_msg(len(items))), QGC, 0.0)
    link.take()
    events = server.handle(wire(count_msg(3), MAVSDK), MAVSDK, 0.1)
    ((ack, peer),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_DENIED and peer == MAVSDK
    assert (ack.target_system, ack.target_component) == MAVSDK
    assert isinstance(events[0], TransferFailed) and events[0].result == mavlink.MAV_MISSION_DENIED
    # an item from the other partner is ignored, no reply
    assert isinstance(server.handle(wire(item_msg(items[0]), MAVSDK), MAVSDK, 0.15)[0], Ignored)
    assert link.take() == []
    for item in items:
        server.handle(wire(item_msg(item)), QGC, 0.2)
    assert link.take()[-1][0].type == mavlink.MAV_MISSION_ACCEPTED


def test_gcs_cancel_mid_upload_keeps_old_plan(server, link):
    upload(server, link, qgc_mission())
    old = server.plans.mission
    server.handle(wire(count_msg(3), MAVSDK), MAVSDK, 1.0)
    server.handle(wire(item_msg(waypoint(0)), MAVSDK), MAVSDK, 1.1)
    link.take()
    cancel = mavlink.MAVLink_mission_ack_message(
        SYSID, COMPID, mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION
    )
    events = server.handle(wire(cancel, MAVSDK), MAVSDK, 1.2)
    assert isinstance(events[0], TransferFailed) and not server.busy
    assert server.plans.mission is old and link.take() == []


def test_lost_final_ack_is_repeated_when_last_item_is_resent(server, link):
    items = qgc_mission()
    upload(server, link, items)
    assert server.handle(wire(item_msg(items[-1])), QGC, 1.0) == []
    ((ack, _),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED


def test_item_outside_transfer_is_ignored(server, link):
    events = server.handle(wire(item_msg(waypoint(0))), QGC, 0.0)
    assert isinstance(events[0], Ignored) and link.take() == []


def test_messages_for_other_systems_are_ignored(server, link):
    assert server.handle(wire(count_msg(2, target=(2, 1))), QGC, 0.0) == []
    assert server.handle(wire(count_msg(2, target=(1, 100))), QGC, 0.0) == []
    assert link.take() == []
    server.handle(wire(count_msg(2, target=(1, 0))), QGC, 0.0)  # component 0 = all: accepted
    assert link.types() == ["MISSION_REQUEST_INT"]


def test_unknown_mission_type_unsupported(server, link):
    server.handle(wire(count_msg(2, mission_type=7)), QGC, 0.0)
    ((ack, _),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and ack.mission_type == 7


# --- download -----------------------------------------------------------------------------------------------


def test_download_with_deprecated_mission_request_is_answered_with_item_int(server, link):
    items = mavsdk_mission()
    upload(server, link, items, src=MAVSDK)
    back = download(server, link, src=MAVPROXY, use_float_request=True, send_ack=False)
    assert all(items_equal(a, b) for a, b in zip(back, items, strict=True))


def test_download_serves_any_seq_repeatedly_and_times_out_without_ack(server, link):
    items = qgc_mission()
    upload(server, link, items)
    server.handle(
        wire(mavlink.MAVLink_mission_request_list_message(SYSID, COMPID, MISSION), MAVPROXY), MAVPROXY, 1
    )
    link.take()
    for seq in (3, 0, 4, 1, 1, 2):  # MAVProxy pipelines and re-requests
        server.handle(
            wire(mavlink.MAVLink_mission_request_int_message(SYSID, COMPID, seq, MISSION), MAVPROXY),
            MAVPROXY,
            1.5,
        )
        ((msg, _),) = link.take()
        assert msg.seq == seq
    assert server.tick(20.0) == [] and link.take() == []  # no ACK ever: forgotten quietly
    server.handle(
        wire(mavlink.MAVLink_mission_request_int_message(SYSID, COMPID, 9, MISSION), MAVPROXY), MAVPROXY, 21.0
    )
    ((ack, _),) = link.take()
    assert ack.get_type() == "MISSION_ACK" and ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE


def test_download_snapshot_survives_replacement_mid_download(server, link):
    items = qgc_mission()
    upload(server, link, items)
    server.handle(
        wire(mavlink.MAVLink_mission_request_list_message(SYSID, COMPID, MISSION), MAVPROXY), MAVPROXY, 1
    )
    link.take()
    upload(server, link, [waypoint(0)], src=QGC, t0_s=1.1)  # replaced meanwhile by another GCS
    server.handle(
        wire(mavlink.MAVLink_mission_request_int_message(SYSID, COMPID, 4, MISSION), MAVPROXY), MAVPROXY, 1.5
    )
    ((msg, _),) = link.take()
    assert msg.command == mavlink.MAV_CMD_NAV_RETURN_TO_LAUNCH


def test_empty_fence_download_answers_count_zero_with_type(server, link):
    assert download(server, link, mission_type=FENCE) == []


# --- fence / rally ------------------------------------------------------------------------------------------


def fence_items():
    return [
        *[
            MissionItem(
                i,
                mavlink.MAV_FRAME_GLOBAL,
                mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
                param1=4.0,
                x=LAT0 + dx,
                y=LON0 + dy,
                mission_type=FENCE,
            )
            for i, (dx, dy) in enumerate([(-5000, -5000), (5000, -5000), (5000, 5000), (-5000, 5000)])
        ],
        MissionItem(
            4,
            mavlink.MAV_FRAME_GLOBAL,
            mavlink.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION,
            param1=3.0,
            x=LAT0 + 1000,
            y=LON0,
            mission_type=FENCE,
        ),
        MissionItem(
            5,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mavlink.MAV_CMD_NAV_FENCE_RETURN_POINT,
            x=LAT0,
            y=LON0,
            z=10.0,
            mission_type=FENCE,
        ),
    ]


def rally_items():
    return [
        MissionItem(
            i,
            mavlink.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            mavlink.MAV_CMD_NAV_RALLY_POINT,
            x=LAT0 + 300 * i,
            y=LON0,
            z=15.0,
            mission_type=RALLY,
        )
        for i in range(3)
    ]


@pytest.mark.parametrize("mission_type, make", [(FENCE, fence_items), (RALLY, rally_items)])
def test_fence_and_rally_round_trip_echo_mission_type(server, link, mission_type, make):
    upload(server, link, qgc_mission())
    mission = server.plans.mission
    items = make()
    events, ack = upload(server, link, items, mission_type=mission_type)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == mission_type
    assert events == [PlanReplaced(mission_type, len(items), server.plans.get(mission_type).plan_id)]
    back = download(server, link, mission_type=mission_type)
    assert all(items_equal(a, b) for a, b in zip(back, items, strict=True))
    assert server.plans.mission is mission  # independent stores


def test_fence_polygon_needs_three_vertices_and_mission_items_rejected_in_fence(server, link):
    bad_vertex = MissionItem(
        0,
        mavlink.MAV_FRAME_GLOBAL,
        mavlink.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION,
        param1=2.0,
        x=LAT0,
        y=LON0,
        mission_type=FENCE,
    )
    _, ack = upload(server, link, [bad_vertex], mission_type=FENCE)
    assert ack.type == mavlink.MAV_MISSION_INVALID_PARAM1 and ack.mission_type == FENCE
    _, ack = upload(server, link, [bad(waypoint(0), mission_type=RALLY)], mission_type=RALLY)
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and ack.mission_type == RALLY


# --- clear / set current / partial --------------------------------------------------------------------------


def test_clear_single_type_keeps_others(server, link):
    upload(server, link, qgc_mission())
    upload(server, link, fence_items(), mission_type=FENCE)
    events = server.handle(wire(mavlink.MAVLink_mission_clear_all_message(SYSID, COMPID, FENCE)), QGC, 1.0)
    ((ack, _),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == FENCE
    assert events == [PlanCleared(FENCE)]
    assert len(server.plans.fence) == 0 and len(server.plans.mission) == 5


def test_clear_all_types(server, link):
    upload(server, link, qgc_mission())
    upload(server, link, fence_items(), mission_type=FENCE)
    upload(server, link, rally_items(), mission_type=RALLY)
    events = server.handle(
        wire(mavlink.MAVLink_mission_clear_all_message(SYSID, COMPID, mavlink.MAV_MISSION_TYPE_ALL)), QGC, 1.0
    )
    ((ack, _),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED and ack.mission_type == mavlink.MAV_MISSION_TYPE_ALL
    assert events == [PlanCleared(MISSION), PlanCleared(FENCE), PlanCleared(RALLY)]
    assert all(len(server.plans.get(t)) == 0 for t in (MISSION, FENCE, RALLY))


def test_set_current(server, link):
    upload(server, link, qgc_mission())
    events = server.handle(wire(mavlink.MAVLink_mission_set_current_message(SYSID, COMPID, 2)), MAVSDK, 1.0)
    assert events == [SetCurrent(2)] and link.take() == []  # no wire reply: the vehicle sends MISSION_CURRENT
    events = server.handle(wire(mavlink.MAVLink_mission_set_current_message(SYSID, COMPID, 7)), MAVSDK, 1.0)
    assert isinstance(events[0], SetCurrentRejected) and link.take() == []


@pytest.mark.parametrize(
    "msg",
    [
        mavlink.MAVLink_mission_write_partial_list_message(SYSID, COMPID, 1, 2, MISSION),
        mavlink.MAVLink_mission_request_partial_list_message(SYSID, COMPID, 0, 1, RALLY),
    ],
)
def test_partial_lists_unsupported(server, link, msg):
    server.handle(wire(msg, MAVPROXY), MAVPROXY, 0.0)
    ((ack, peer),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED and ack.mission_type == msg.mission_type
    assert peer == MAVPROXY


def test_mission_current_message_fields():
    msg = mission_current_message(3, 7, mavlink.MISSION_STATE_ACTIVE, True)
    assert (msg.seq, msg.total, msg.mission_state, msg.mission_mode) == (3, 7, 3, 1)


def test_uploaded_rectangle_mission_is_stored_exactly_and_starts_the_executor(server, link):
    items = rectangle_mission("case2", altitude_m=10.0)
    events, ack = upload(server, link, items, src=MAVSDK)
    assert ack.type == mavlink.MAV_MISSION_ACCEPTED
    assert server.plans.mission.items == tuple(items)  # bit-exact through float32 / int32 fields
    vehicle = ex.VehicleView(np.zeros(3), np.zeros(3), 0.0, True)
    state, evs = ex.replace_plan(0.0, vehicle, server.plans.mission, ex.ExecState())
    state, evs = ex.start_mission(0.0, vehicle, server.plans.mission, state=state)
    assert state.phase == ex.Phase.TAKEOFF and ex.ItemReached(0) in evs


# --- the words of each failure (dispatch sends TransferFailed / SetCurrentRejected as a STATUSTEXT warning) -----


def test_failed_uploads_say_why(link):
    """Each way an upload fails, with the event (and so the STATUSTEXT) it gives."""
    server = MissionServer(Plans(), link, SYSID, COMPID, retry_s=0.25, max_retries=0, max_items=10)
    assert server.handle(wire(count_msg(2, mission_type=7)), QGC, 0.0) == [
        TransferFailed(7, "Unknown mission type 7", mavlink.MAV_MISSION_UNSUPPORTED)]
    assert server.handle(wire(count_msg(11)), QGC, 0.0) == [
        TransferFailed(MISSION, "Too many items: 11 > 10", mavlink.MAV_MISSION_NO_SPACE)]
    server.handle(wire(count_msg(2)), QGC, 0.0)
    assert server.handle(wire(count_msg(2), MAVSDK), MAVSDK, 0.1) == [
        TransferFailed(MISSION, "Upload denied: busy with 255/190", mavlink.MAV_MISSION_DENIED)]
    assert server.handle(wire(item_msg(waypoint(0)), MAVSDK), MAVSDK, 0.1) == [
        Ignored("MISSION_ITEM seq 0 from 245/190 outside an upload")]
    assert server.handle(wire(count_msg(3, mission_type=FENCE)), QGC, 0.1) == [
        TransferFailed(MISSION, "Upload restarted by a new MISSION_COUNT")]  # the same partner starts anew
    assert server.tick(0.5) == [TransferFailed(FENCE, "Mission upload timed out at item 0")]  # no retries left
    server.handle(wire(count_msg(2)), QGC, 1.0)
    bad_item = waypoint(0, param1=-1.0)  # a negative hold time
    assert server.handle(wire(item_msg(bad_item)), QGC, 1.1) == [
        TransferFailed(MISSION, "Item 0 rejected: MAV_MISSION_INVALID_PARAM1", mavlink.MAV_MISSION_INVALID_PARAM1)]
    server.handle(wire(count_msg(2)), QGC, 2.0)
    cancel = mavlink.MAVLink_mission_ack_message(SYSID, COMPID, mavlink.MAV_MISSION_OPERATION_CANCELLED, MISSION)
    assert server.handle(wire(cancel), QGC, 2.1) == [
        TransferFailed(MISSION, "Upload ended by GCS: MAV_MISSION_OPERATION_CANCELLED")]
    server.handle(wire(count_msg(2)), QGC, 3.0)
    clear = mavlink.MAVLink_mission_clear_all_message(SYSID, COMPID, MISSION)
    assert server.handle(wire(clear), QGC, 3.1) == [
        TransferFailed(MISSION, "Upload ended by MISSION_CLEAR_ALL"), PlanCleared(MISSION)]
    assert not server.busy and len(server.plans.mission) == 0


def test_refused_requests_say_why(server, link):
    upload(server, link, qgc_mission())
    n = len(qgc_mission())
    assert server.handle(wire(mavlink.MAVLink_mission_set_current_message(SYSID, COMPID, n)), QGC, 1.0) == [
        SetCurrentRejected(n, f"Set current failed: item {n} of {n}")]
    request = mavlink.MAVLink_mission_request_int_message(SYSID, COMPID, n, MISSION)
    assert server.handle(wire(request), QGC, 1.0) == [Ignored(f"Request for item {n} of a {n}-item plan")]
    ((ack, _),) = link.take()
    assert ack.type == mavlink.MAV_MISSION_INVALID_SEQUENCE
    partial = mavlink.MAVLink_mission_write_partial_list_message(SYSID, COMPID, 1, 2, MISSION)
    assert server.handle(wire(partial), QGC, 1.0) == [Ignored("MISSION_WRITE_PARTIAL_LIST is not supported")]
