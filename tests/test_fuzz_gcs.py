"""Property tests of the vehicle's GCS boundary (issue 10): every message it handles, with hostile fields, sent
through its real GCS/API sockets to an in-process :class:`autopilot.runtime.Vehicle` (tests/fuzz_support.py).

Invariants after every example: nothing escapes and nothing counts as an internal failure (dispatch errors,
command handler failures, control step errors, messages that did not pack: all 0); exactly one COMMAND_ACK per
COMMAND_LONG/INT addressed to us (target (own|0, own|0)) and none for the others; every motor command finite in
[0, 1]; every parameter inside its declared range; everything sent back decodes with pymavlink (CRC-checked).
"""

from __future__ import annotations

import math

import pytest
from fuzz_support import HANDLED, VehicleHarness, addressed_to_us, command_st, message_st
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from quadsil_common.mav import mavlink as M

SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])


@pytest.fixture(scope="module")
def harness():
    h = VehicleHarness(sim_timeout_s=3600.0)  # no wall-clock "simulator lost": steps come only per example
    yield h
    h.close()


def check_invariants(h: VehicleHarness, sent, replies) -> None:
    assert h.internal_failures() == {"dispatch": 0, "commands": 0, "vehicle": 0, "pack": 0, "pack_bugs": 0}
    assert h.bad_replies == 0, "the vehicle sent a frame pymavlink cannot decode"
    commands = [m for m in sent if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")]
    acks = [m for m in replies if m.get_type() == "COMMAND_ACK"]
    mine = [m for m in commands if addressed_to_us(m)]
    assert sorted(a.command for a in acks) == sorted(m.command for m in mine), (commands, acks)
    for a in acks:
        assert (a.target_system, a.target_component) == (255, M.MAV_COMP_ID_MISSIONPLANNER)
    for motors in h.motors[-5:]:
        assert all(math.isfinite(u) and 0.0 <= u <= 1.0 for u in motors), motors
    cmd = h.v.flight.motor_cmd
    assert all(math.isfinite(float(u)) and 0.0 <= float(u) <= 1.0 for u in cmd), cmd
    for d in h.v.params.table.decls:
        assert d.min <= h.v.params[d.name] <= d.max, (d.name, h.v.params[d.name])
    h.motors.clear()


@settings(max_examples=150, **SETTINGS)
@given(st.lists(command_st(), min_size=1, max_size=3), st.sampled_from([0, 1]))
def test_commands_get_exactly_one_ack_when_addressed_to_us_and_nothing_escapes(harness, cmds, link):
    replies = harness.exchange(cmds, link=link)
    check_invariants(harness, cmds, replies)


_any_handled = st.one_of(*[message_st(name) for name in HANDLED])


@settings(max_examples=150, **SETTINGS)
@given(st.lists(_any_handled, min_size=1, max_size=4), st.sampled_from([0, 1]))
def test_every_handled_message_with_hostile_fields_is_answered_or_refused(harness, msgs, link):
    replies = harness.exchange(msgs, link=link)
    check_invariants(harness, msgs, replies)


# Addressed at us on purpose: the hostile values reach the handlers instead of being filtered by target ids
_own = dict(target_system=1, target_component=st.sampled_from([0, 1]))
_targeted = st.one_of(
    message_st("PARAM_SET", **_own, param_id=st.sampled_from(
        [b"MIS_TAKEOFF_ALT", b"CTRL_TYPE", b"MAV_SYS_ID", b"NAV_DLL_ACT", b"COM_DL_LOSS_T", b"MPC_XY_VEL_MAX",
         b"X" * 16, b"", b"\xff\xfe"])),
    message_st("PARAM_REQUEST_READ", **_own),
    message_st("SET_POSITION_TARGET_LOCAL_NED", **_own,
               coordinate_frame=st.sampled_from([1, 7, 8, 9, 0, 255]),
               type_mask=st.sampled_from([0, 0xDF8, 0xDC7, 0x9F8, 0x5F8, 0xFFF, 0x3F8, 0xC00])),
    message_st("SET_MODE", target_system=1, base_mode=st.sampled_from([1, 0, 129, 217, 255]),
               custom_mode=st.sampled_from([0, 0x04000000 | (4 << 16), 6 << 16, 3 << 16, 0x05040000,
                                            2**32 - 1, 4 << 16, 0x06040000])),
    message_st("MISSION_SET_CURRENT", **_own),
    message_st("MISSION_COUNT", **_own, mission_type=st.sampled_from([0, 1, 2, 255, 7])),
    message_st("MISSION_CLEAR_ALL", **_own, mission_type=st.sampled_from([0, 1, 2, 255, 7])),
    message_st("MISSION_REQUEST_LIST", **_own, mission_type=st.sampled_from([0, 1, 2, 255, 7])),
    message_st("PING", target_system=st.sampled_from([0, 1, 2]), target_component=st.sampled_from([0, 1, 2])),
    message_st("TIMESYNC"),
    message_st("HEARTBEAT", type=st.sampled_from([M.MAV_TYPE_GCS, 2, 255])),
)


@settings(max_examples=150, **SETTINGS)
@given(st.lists(_targeted, min_size=1, max_size=4))
def test_messages_addressed_to_us_with_hostile_values_never_store_them(harness, msgs):
    replies = harness.exchange(msgs)
    check_invariants(harness, msgs, replies)


def test_the_issue_reproductions_are_denied_and_the_vehicle_goes_on(harness):
    """issue 10: SET_HOME at 3 000 000 m, an interval of 1e10 us then GET_MESSAGE_INTERVAL, DO_REPOSITION yaw 90."""
    cmds = [
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 0, 47.397742, 8.545594, 3e6),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, 33, 1e10, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, M.MAV_CMD_GET_MESSAGE_INTERVAL, 0, 33, 0, 0, 0, 0, 0, 0),
    ]
    replies = harness.exchange(cmds, steps=3)
    check_invariants(harness, cmds, replies)
    acks = {a.command: a.result for a in replies if a.get_type() == "COMMAND_ACK"}
    assert acks[M.MAV_CMD_DO_SET_HOME] == M.MAV_RESULT_DENIED
    assert acks[M.MAV_CMD_SET_MESSAGE_INTERVAL] == M.MAV_RESULT_DENIED
    assert acks[M.MAV_CMD_GET_MESSAGE_INTERVAL] == M.MAV_RESULT_ACCEPTED


def test_a_hostile_hil_state_never_makes_telemetry_unpackable():
    """Found by the soak: a HIL state with |v| near float32's max made VFR_HUD unpackable. Such a state is now
    no state (autopilot.services.bounds STATE_*): the step flies on without it and every stream packs."""
    from autopilot.hil_link import Odometry, SensorFrame

    h = VehicleHarness(sim_timeout_s=3600.0)
    try:
        h.exchange([M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, 8, 0, 0, 0, 3)])  # a GCS peer: streams flow
        for _ in range(300):  # 1.2 s: every stream (VFR_HUD 4 Hz) comes due
            odo = h.sim_tx.odometry_encode(h.k * 4000, 1, 1, 0, 0, -1, [1, 0, 0, 0], 3e38, 3e38, 0, 0, 0, 0,
                                           [math.nan] * 21, [math.nan] * 21, 0, 0, 100)
            h.v.control_step(SensorFrame(h.k * 4000, None, Odometry.of_message(odo)), 0.0)
            h.k += 1
            h.v.out.flush()
        assert h.v.out.pack_failures == {} and h.v.out.pack_bugs == {}
    finally:
        h.close()
