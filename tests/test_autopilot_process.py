"""The autopilot process over loopback: pymavlink as the GCS against ``python -m autopilot`` + ``python -m
simulator``.

Every wait is bounded. The simulator runs at ``--speed 0`` (as fast as the lockstep allows).
"""

import math
import time

import pytest
from timing import describe as load_described
from timing import wall_bound

from autopilot.commander import Mode
from autopilot.services.commands import RESULT_UNSUPPORTED_FRAME
from quadsil_common.geo import Origin
from quadsil_common.mav import mavlink

M = mavlink
NAN = math.nan
HOLD, TAKEOFF, LAND, RTL, MISSION = (
    m.custom_mode for m in (Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL, Mode.MISSION)
)


@pytest.fixture(scope="module")
def vehicle(module_vehicle_factory):
    return module_vehicle_factory(scenario="ground", speed="0")


def acks_for(gcs, command, window_s=0.4, expect=True):
    """Every COMMAND_ACK for ``command``: the first within 3 s (if one is expected), then any more within
    ``window_s`` after it (a duplicate would show up there)."""
    first = gcs.ack(command, 3.0) if expect else None
    more = gcs.collect("COMMAND_ACK", window_s, lambda m: m.command == command)
    return ([first] if first is not None else []) + more


def is_mavlink2(msg) -> bool:
    return msg.get_msgbuf()[0] == 0xFD


# --- identity -----------------------------------------------------------------------------------------------


def test_heartbeat_identity_mavlink2_on_both_links(vehicle, gcs):
    hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 3.0)
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
    assert hb.type == M.MAV_TYPE_QUADROTOR and hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.custom_mode in (HOLD, TAKEOFF, LAND, RTL, MISSION)
    assert hb.system_status in (M.MAV_STATE_STANDBY, M.MAV_STATE_ACTIVE)
    assert is_mavlink2(hb)
    api = vehicle.gcs(api=True)
    assert api.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 3.0) is not None, "API link (14540+N)"


def test_request_message_autopilot_version_home_and_unknown(gcs):
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    ack = gcs.ack(M.MAV_CMD_REQUEST_MESSAGE)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (255, 190)
    av = gcs.wait("AUTOPILOT_VERSION", timeout_s=2.0)
    assert av is not None and av.get_srcComponent() == 1
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert av.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert not av.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert gcs.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    home = gcs.wait("HOME_POSITION", timeout_s=2.0)
    assert home is not None and abs(home.latitude / 1e7 - Origin().lat_deg) < 1e-3
    # AVAILABLE_MODES (435) is answered since the standard modes (tests/test_standard_modes.py); ids the vehicle
    # cannot build are UNSUPPORTED at once (QGC waits 3 x 3 s for an unanswered one): CAMERA_INFORMATION, nonsense
    for unknown in (M.MAVLINK_MSG_ID_CAMERA_INFORMATION, 9999):
        t0 = time.monotonic()
        gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, unknown)
        ack = gcs.ack(M.MAV_CMD_REQUEST_MESSAGE, 1.0)
        assert ack.result == M.MAV_RESULT_UNSUPPORTED and time.monotonic() - t0 < wall_bound(0.5), load_described()
    gcs.command_long(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert gcs.ack(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES).result == M.MAV_RESULT_ACCEPTED
    assert gcs.wait("AUTOPILOT_VERSION", timeout_s=2.0) is not None
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, 300)  # PROTOCOL_VERSION (not in pymavlink's common dialect)
    assert gcs.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    gcs.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    mi = gcs.wait("MESSAGE_INTERVAL", lambda m: m.message_id == M.MAVLINK_MSG_ID_ATTITUDE, 2.0)
    assert mi is not None and mi.interval_us == round(1e6 / 15)


def test_ping_and_timesync(gcs):
    gcs.mav.ping_send(123456, 7, 0, 0)
    pong = gcs.wait("PING", lambda m: m.seq == 7, 2.0)
    assert pong.time_usec == 123456 and (pong.target_system, pong.target_component) == (255, 190)
    gcs.mav.timesync_send(0, 987654321)
    ts = gcs.wait("TIMESYNC", lambda m: m.ts1 == 987654321, 2.0)
    assert ts is not None and ts.tc1 > 0


def test_message_intervals(gcs):
    ack = gcs.call(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, -1)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    gcs.drain(0.2)
    assert gcs.collect("VFR_HUD", 0.6) == []
    gcs.call(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 0)  # back to the default
    assert gcs.wait("VFR_HUD", timeout_s=2.0) is not None
    gcs.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD)
    assert gcs.ack(M.MAV_CMD_GET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    assert (
        gcs.wait("MESSAGE_INTERVAL", lambda m: m.message_id == M.MAVLINK_MSG_ID_VFR_HUD).interval_us == 250000
    )
    bad = gcs.call(
        M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_VFR_HUD, 10
    )  # 100 kHz: faster than control
    assert bad.result == M.MAV_RESULT_DENIED
    gcs.mav.request_data_stream_send(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1)  # MAVProxy: accepted, never an error
    assert gcs.wait("ATTITUDE", timeout_s=2.0) is not None


# --- commands -----------------------------------------------------------------------------------------------


def test_unknown_command_and_foreign_target(gcs):
    gcs.command_long(M.MAV_CMD_DO_SET_SERVO, 1, 1500)
    acks = acks_for(gcs, M.MAV_CMD_DO_SET_SERVO)
    assert [a.result for a in acks] == [M.MAV_RESULT_UNSUPPORTED]
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target_system=42)  # not ours: ignored, no ACK
    assert acks_for(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.6, expect=False) == []
    gcs.command_long(M.MAV_CMD_NAV_LOITER_UNLIM, target_component=0)  # component 0: accepted
    assert [a.result for a in acks_for(gcs, M.MAV_CMD_NAV_LOITER_UNLIM)] == [M.MAV_RESULT_ACCEPTED]


def test_retransmitted_arm_two_acks_one_arming(gcs):
    # never auto-disarm here: at --speed 0 the 10 s of COM_DISARM_PRFLT pass in well under a second of wall time
    gcs.mav.param_set_send(1, 1, b"COM_DISARM_PRFLT", 0.0, M.MAV_PARAM_TYPE_REAL32)
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "COM_DISARM_PRFLT", 3.0).param_value == 0.0
    gcs.call(M.MAV_CMD_NAV_LOITER_UNLIM)
    gcs.statustexts.clear()
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, confirmation=1)
    acks = acks_for(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.6)
    assert [a.result for a in acks] == [M.MAV_RESULT_ACCEPTED] * 2
    assert gcs.statustexts.count("Armed") == 1, gcs.statustexts
    hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 2.0)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED and hb.system_status == M.MAV_STATE_ACTIVE
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
    assert [a.result for a in acks_for(gcs, M.MAV_CMD_COMPONENT_ARM_DISARM, 0.6)] == [
        M.MAV_RESULT_ACCEPTED
    ] * 2
    assert gcs.wait("HEARTBEAT", lambda m: not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, 2.0) is not None


# (command, params, expected result, follow-up message or None), run in this order on a vehicle on the ground
COMMANDS = [
    (M.MAV_CMD_NAV_TAKEOFF, (NAN, 0, 0, NAN, NAN, NAN, NAN), M.MAV_RESULT_ACCEPTED, None),
    (M.MAV_CMD_NAV_TAKEOFF, (NAN, 0, 0, NAN, NAN, NAN, 10.0), M.MAV_RESULT_DENIED, None),  # 10 m AMSL < home
    (M.MAV_CMD_NAV_LAND, (0, 0, 0, NAN, NAN, NAN, NAN), M.MAV_RESULT_ACCEPTED, None),
    (M.MAV_CMD_NAV_RETURN_TO_LAUNCH, (), M.MAV_RESULT_ACCEPTED, None),
    (M.MAV_CMD_MISSION_START, (0, 0), M.MAV_RESULT_DENIED, None),  # no mission
    (M.MAV_CMD_DO_CHANGE_SPEED, (1, 1.0, -1, 0), M.MAV_RESULT_ACCEPTED, None),
    (M.MAV_CMD_DO_CHANGE_SPEED, (1, 100.0, -1, 0), M.MAV_RESULT_DENIED, None),
    (M.MAV_CMD_DO_REPOSITION, (-1, 1, 0, NAN, NAN, NAN, 500.0), M.MAV_RESULT_DENIED, None),  # on the ground
    (M.MAV_CMD_DO_SET_MISSION_CURRENT, (3, 0), M.MAV_RESULT_DENIED, None),  # no such item
    (M.MAV_CMD_DO_PAUSE_CONTINUE, (0,), M.MAV_RESULT_ACCEPTED, None),
    (M.MAV_CMD_DO_PAUSE_CONTINUE, (5,), M.MAV_RESULT_DENIED, None),
    (M.MAV_CMD_DO_SET_HOME, (1,), M.MAV_RESULT_ACCEPTED, "HOME_POSITION"),
    (M.MAV_CMD_DO_SET_HOME, (0, 0, 0, 0, NAN, NAN, NAN), M.MAV_RESULT_DENIED, None),
    (M.MAV_CMD_GET_HOME_POSITION, (), M.MAV_RESULT_ACCEPTED, "HOME_POSITION"),
    (M.MAV_CMD_PREFLIGHT_STORAGE, (1,), M.MAV_RESULT_DENIED, None),  # no --params FILE
    (M.MAV_CMD_DO_FLIGHTTERMINATION, (0,), M.MAV_RESULT_DENIED, None),  # PX4: param1 <= 0.5 is DENIED
    (M.MAV_CMD_COMPONENT_ARM_DISARM, (3,), M.MAV_RESULT_DENIED, None),
    (M.MAV_CMD_NAV_LOITER_UNLIM, (), M.MAV_RESULT_ACCEPTED, None),
]


def test_every_command_gets_exactly_one_ack(gcs):
    for command, params, result, follow in COMMANDS:
        gcs.command_long(command, *params)
        acks = acks_for(gcs, command, 0.3)
        assert [a.result for a in acks] == [result], (command, params)
        assert (acks[0].target_system, acks[0].target_component) == (255, 190)
        if follow:
            assert gcs.wait(follow, timeout_s=2.0) is not None, follow
    gcs.statustexts.clear()
    gcs.call(M.MAV_CMD_DO_CHANGE_SPEED, 1, 100.0, -1, 0)
    assert gcs.wait("STATUSTEXT", lambda m: "speed" in m.text, 2.0) is not None, "DENIED says why"
    gcs.call(M.MAV_CMD_DO_CHANGE_SPEED, 1, -2, -1, 0)


def test_command_int_reposition_frame_check(gcs):
    gcs.command_int(M.MAV_CMD_DO_REPOSITION, M.MAV_FRAME_LOCAL_NED, -1, 1, 0, NAN, 0, 0, 5.0)
    assert [a.result for a in acks_for(gcs, M.MAV_CMD_DO_REPOSITION)] == [RESULT_UNSUPPORTED_FRAME]
    gcs.command_int(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, M.MAV_FRAME_GLOBAL_INT)
    assert [a.result for a in acks_for(gcs, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)] == [M.MAV_RESULT_ACCEPTED]
    gcs.call(M.MAV_CMD_NAV_LOITER_UNLIM)


# --- modes --------------------------------------------------------------------------------------------------


def test_mode_changes_set_mode_and_do_set_mode(gcs):
    gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND)  # QGC: SET_MODE, no ACK
    assert gcs.wait_mode(LAND, 3.0) is not None
    ack = gcs.call(M.MAV_CMD_DO_SET_MODE, 1 | 128, 4, 3)  # MAVSDK: main/sub; the armed bit is ignored
    assert ack.result == M.MAV_RESULT_ACCEPTED
    hb = gcs.wait_mode(HOLD, 3.0)
    assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    ack = gcs.call(M.MAV_CMD_DO_SET_MODE, 1, RTL)  # Mission Planner: packed custom_mode in param2
    assert ack.result == M.MAV_RESULT_ACCEPTED and gcs.wait_mode(RTL, 3.0) is not None
    ack = gcs.call(M.MAV_CMD_DO_SET_MODE, 29, 4, 3)  # pymavlink px4_map flags
    assert ack.result == M.MAV_RESULT_ACCEPTED and gcs.wait_mode(HOLD, 3.0) is not None
    gcs.statustexts.clear()
    assert gcs.call(M.MAV_CMD_DO_SET_MODE, 1, 3, 0).result == M.MAV_RESULT_DENIED  # POSCTL: no MANUAL_CONTROL input
    assert gcs.call(M.MAV_CMD_DO_SET_MODE, 0, 4, 3).result == M.MAV_RESULT_DENIED  # no custom-mode bit
    assert gcs.call(M.MAV_CMD_DO_SET_MODE, 1, 4, 4).result == M.MAV_RESULT_DENIED  # MISSION without a mission
    gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MISSION)
    assert gcs.wait("STATUSTEXT", lambda m: "no mission" in m.text, 2.0) is not None
    assert gcs.mode()[1] == HOLD


# --- parameters ---------------------------------------------------------------------------------------------


def _param_value(gcs, name, timeout_s=2.0):
    return gcs.wait("PARAM_VALUE", lambda m: m.param_id == name, timeout_s)


def test_param_list_is_complete_and_stable(gcs):
    gcs.mav.param_request_list_send(1, 0)
    seen, count = {}, None
    deadline = time.monotonic() + 8.0
    while time.monotonic() < deadline and (count is None or len(seen) < count):
        m = gcs.wait("PARAM_VALUE", timeout_s=0.5)
        if m is None:
            continue
        assert count in (None, m.param_count), "param_count is constant"
        count = m.param_count
        assert m.param_id not in seen or seen[m.param_id] == m.param_index
        seen[m.param_id] = m.param_index
    assert count is not None and len(seen) == count > 50
    assert sorted(seen.values()) == list(range(count))
    assert {"MIS_TAKEOFF_ALT", "CTRL_TYPE", "SMC_K_XY", "MAV_SYS_ID", "NAV_DLL_ACT"} <= set(seen)


def test_param_read_by_name_and_index(gcs):
    gcs.mav.param_request_read_send(1, 1, b"MIS_TAKEOFF_ALT", -1)
    m = _param_value(gcs, "MIS_TAKEOFF_ALT")
    assert m.param_type == M.MAV_PARAM_TYPE_REAL32 and m.param_value == pytest.approx(2.5)
    gcs.mav.param_request_read_send(1, 1, b"", m.param_index)
    assert _param_value(gcs, "MIS_TAKEOFF_ALT") is not None
    gcs.mav.param_request_read_send(1, 1, b"MAV_SYS_ID", -1)
    sysid = _param_value(gcs, "MAV_SYS_ID")
    assert sysid.param_type == M.MAV_PARAM_TYPE_INT32
    assert (
        sysid.get_msgbuf()
        and int.from_bytes(__import__("struct").pack("<f", sysid.param_value), "little") == 1
    )


def test_param_set_echo_bytewise_and_errors(gcs):
    import struct

    gcs.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", 0.8, M.MAV_PARAM_TYPE_REAL32)
    m = _param_value(gcs, "MPC_XY_CRUISE")
    assert m.param_value == pytest.approx(0.8) and m.param_type == M.MAV_PARAM_TYPE_REAL32
    wire = struct.unpack("<f", struct.pack("<i", 1))[0]  # INT32 1, byte-wise in the float
    gcs.mav.param_set_send(1, 1, b"NAV_DLL_ACT", wire, M.MAV_PARAM_TYPE_INT32)
    m = _param_value(gcs, "NAV_DLL_ACT")
    assert m.param_type == M.MAV_PARAM_TYPE_INT32 and struct.pack("<f", m.param_value) == struct.pack("<i", 1)
    gcs.mav.param_set_send(
        1, 1, b"NAV_DLL_ACT", struct.unpack("<f", struct.pack("<i", 0))[0], M.MAV_PARAM_TYPE_INT32
    )
    assert _param_value(gcs, "NAV_DLL_ACT") is not None
    # out of range: PARAM_ERROR (to us) and STATUSTEXT say why, before the unchanged value is echoed (MAVSDK re-sends
    # a set whose echo differs: docs/mavlink.md, "Parameter protocol")
    gcs.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 1000.0, M.MAV_PARAM_TYPE_REAL32)
    answers = ("PARAM_ERROR", "PARAM_VALUE", "STATUSTEXT")
    of_alt = lambda m: "MIS_TAKEOFF_ALT" in (m.text if m.get_type() == "STATUSTEXT" else m.param_id)  # noqa: E731
    got = {}
    for _ in range(3):
        a = gcs.wait(answers, of_alt, 2.0)
        assert a is not None, f"only {list(got)}"
        got[a.get_type()] = a
    assert list(got).index("PARAM_ERROR") < list(got).index("PARAM_VALUE"), list(got)
    err, m = got["PARAM_ERROR"], got["PARAM_VALUE"]
    assert err.error == M.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE and (
        err.target_system,
        err.target_component,
    ) == (255, 190)
    assert m.param_value == pytest.approx(2.5)
    # wrong type: refused (PARAM_ERROR first), unchanged value with the declared type
    gcs.mav.param_set_send(1, 1, b"NAV_DLL_ACT", 2.0, M.MAV_PARAM_TYPE_REAL32)
    err = gcs.wait(("PARAM_ERROR", "PARAM_VALUE"), lambda e: e.param_id == "NAV_DLL_ACT", 2.0)
    assert err is not None and err.get_type() == "PARAM_ERROR"
    m = _param_value(gcs, "NAV_DLL_ACT")
    assert m.param_type == M.MAV_PARAM_TYPE_INT32 and struct.pack("<f", m.param_value) == struct.pack("<i", 0)
    # unknown name: PARAM_ERROR, no PARAM_VALUE
    gcs.mav.param_set_send(1, 1, b"NO_SUCH_THING", 1.0, M.MAV_PARAM_TYPE_REAL32)
    err = gcs.wait("PARAM_ERROR", timeout_s=2.0)
    assert err.error == M.MAV_PARAM_ERROR_DOES_NOT_EXIST and err.param_id == "NO_SUCH_THING"
    gcs.mav.param_request_read_send(1, 1, b"NOPE", -1)
    assert gcs.wait("PARAM_ERROR", lambda e: e.param_id == "NOPE", 2.0) is not None


# --- robustness ---------------------------------------------------------------------------------------------


def test_malformed_datagrams_are_ignored(vehicle, gcs):
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for junk in (b"", b"\x00" * 40, b"\xfd\x09\x00\x00", b"\xfe" + bytes(range(60)), b"hello"):
            s.sendto(junk, ("127.0.0.1", vehicle.gcs_local))
    gcs.mav.ping_send(42, 9, 0, 0)
    assert gcs.wait("PING", lambda m: m.seq == 9, 2.0) is not None
    assert vehicle.ap.poll() is None
    assert "Traceback" not in vehicle.ap_stderr()


# --- separate vehicles --------------------------------------------------------------------------------------


def test_arming_denied_without_simulator(vehicle_factory):
    v = vehicle_factory(sim=False, ap_args=("--sim-timeout", "0.5"))
    gcs = v.gcs()
    gcs.connect()
    gcs.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    ack = gcs.ack(M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert ack.result == M.MAV_RESULT_DENIED
    st = gcs.wait("STATUSTEXT", lambda m: m.text.startswith("Arming denied"), 2.0)
    assert st is not None and "simulator" in st.text and st.severity == M.MAV_SEVERITY_CRITICAL
    sys_status = gcs.wait("SYS_STATUS", timeout_s=3.0)
    assert sys_status is not None, "telemetry flows without a simulator"
    assert not sys_status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK
    assert v.wait_stderr("waiting for the simulator", 3.0)


def test_simulator_lost_is_reported_within_a_second(vehicle_factory):
    from conftest import stop_process

    v = vehicle_factory(scenario="ground", speed="1")
    gcs = v.gcs()
    gcs.connect()
    assert v.wait_stderr("simulator connected", 40.0)
    t0 = time.monotonic()
    stop_process(v.sim)
    assert v.wait_stderr("simulator lost", 3.0)
    assert time.monotonic() - t0 < 3.0  # 1 s timeout + detection (+ a loaded machine)
    st = gcs.wait("STATUSTEXT", lambda m: "simulator lost" in m.text, 3.0)
    assert st is not None
    hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 2.0)
    assert hb is not None and hb.system_status == M.MAV_STATE_CRITICAL, (
        "heartbeats go on without the simulator"
    )


def _landed_states(gcs, sink):
    def cond(m):
        if m.get_type() == "EXTENDED_SYS_STATE" and (not sink or sink[-1] != m.landed_state):
            sink.append(m.landed_state)
        return True

    return cond


def test_hover_takeoff_hold_land_auto_disarm(vehicle_factory):
    v = vehicle_factory(scenario="ground", speed="0")
    gcs = v.gcs()
    gcs.connect()
    assert gcs.call(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 100000).result == 0
    assert gcs.call(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 100000).result == 0
    home = gcs.wait("HOME_POSITION", timeout_s=10.0)
    assert home is not None
    states: list[int] = []
    track = _landed_states(gcs, states)
    gcs.wait("EXTENDED_SYS_STATE", track, 5.0)
    # QGC style: NAV_TAKEOFF with param7 = AMSL altitude before arming, then arm
    ack = gcs.call(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, NAN, NAN, NAN, home.altitude / 1000.0 + 5.0)
    assert ack.result == M.MAV_RESULT_ACCEPTED and gcs.wait_mode(TAKEOFF, 3.0) is not None
    assert gcs.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    hold = gcs.wait(
        ["HEARTBEAT", "EXTENDED_SYS_STATE"],
        lambda m: track(m) and m.get_type() == "HEARTBEAT" and m.custom_mode == HOLD,
        30.0,
    )
    assert hold is not None, "takeoff completes into Hold"
    zs = [
        m.z
        for m in gcs.collect(
            ["LOCAL_POSITION_NED", "EXTENDED_SYS_STATE"],
            1.5,
            lambda m: track(m) and m.get_type() == "LOCAL_POSITION_NED",
        )
    ]
    assert len(zs) > 5 and all(abs(z + 5.0) < 0.5 for z in zs), zs
    assert gcs.call(M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN).result == M.MAV_RESULT_ACCEPTED
    disarmed = gcs.wait(
        ["HEARTBEAT", "EXTENDED_SYS_STATE"],
        lambda m: (
            track(m)
            and m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        ),
        60.0,
    )
    assert disarmed is not None, "auto-disarm after the landing"
    gcs.wait("EXTENDED_SYS_STATE", track, 3.0)
    assert states == [
        M.MAV_LANDED_STATE_ON_GROUND,
        M.MAV_LANDED_STATE_TAKEOFF,
        M.MAV_LANDED_STATE_IN_AIR,
        M.MAV_LANDED_STATE_LANDING,
        M.MAV_LANDED_STATE_ON_GROUND,
    ]
    pos = gcs.wait("LOCAL_POSITION_NED", timeout_s=3.0)
    assert abs(pos.z) < 0.1 and math.hypot(pos.x, pos.y) < 0.5


def test_mission_upload_select_arm_fly_land(vehicle_factory):
    from quadsil_common.geo import ned_to_geodetic

    v = vehicle_factory(scenario="ground", speed="0")
    gcs = v.gcs()
    gcs.connect()
    gcs.wait("HOME_POSITION", timeout_s=10.0)

    def item(seq, cmd, n=0.0, alt=0.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        lat, lon, _ = ned_to_geodetic(Origin(), n, 0.0, 0.0)
        return dict(
            seq=seq,
            frame=frame,
            command=cmd,
            current=int(seq == 0),
            autocontinue=1,
            param1=0,
            param2=0,
            param3=0,
            param4=NAN,
            x=int(lat * 1e7),
            y=int(lon * 1e7),
            z=alt,
        )

    items = [
        item(0, M.MAV_CMD_NAV_TAKEOFF, alt=3.0),
        item(1, M.MAV_CMD_NAV_WAYPOINT, n=3.0, alt=3.0),
        item(2, M.MAV_CMD_NAV_LAND, frame=M.MAV_FRAME_MISSION),
    ]
    gcs.mav.mission_count_send(1, 1, len(items), M.MAV_MISSION_TYPE_MISSION)
    deadline = time.monotonic() + 10.0
    ack = None
    while time.monotonic() < deadline and ack is None:
        m = gcs.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout_s=1.0)
        if m is None:
            continue
        if m.get_type() == "MISSION_ACK":
            ack = m
        else:
            gcs.mav.mission_item_int_send(1, 1, **items[m.seq], mission_type=M.MAV_MISSION_TYPE_MISSION)
    assert ack is not None and ack.type == M.MAV_MISSION_ACCEPTED
    gcs.mav.set_mode_send(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, MISSION)  # QGC: mode first, then arm
    assert gcs.wait_mode(MISSION, 3.0) is not None
    assert gcs.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    reached = []
    done = gcs.wait(
        ["MISSION_ITEM_REACHED", "HEARTBEAT"],
        lambda m: (
            (reached.append(m.seq) if m.get_type() == "MISSION_ITEM_REACHED" else None) is None
            and m.get_type() == "HEARTBEAT"
            and m.get_srcComponent() == 1
            and not m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        ),
        90.0,
    )
    assert done is not None and reached == [0, 1, 2]
    cur = gcs.wait("MISSION_CURRENT", timeout_s=3.0)
    assert cur.mission_state == M.MISSION_STATE_COMPLETE and cur.total == 3
    pos = gcs.wait("LOCAL_POSITION_NED", timeout_s=3.0)
    assert abs(pos.x - 3.0) < 0.5 and abs(pos.z) < 0.1


def test_params_saved_on_storage_command_and_loaded_at_start(vehicle_factory, tmp_path):
    from conftest import stop_process

    path = tmp_path / "ap.params"
    v = vehicle_factory(sim=False, ap_args=("--params", str(path)))
    gcs = v.gcs()
    gcs.connect()
    assert v.wait_stderr("does not exist yet", 3.0)
    gcs.mav.param_set_send(1, 1, b"MPC_XY_CRUISE", 0.7, M.MAV_PARAM_TYPE_REAL32)
    assert _param_value(gcs, "MPC_XY_CRUISE") is not None
    assert gcs.call(M.MAV_CMD_PREFLIGHT_STORAGE, 1).result == M.MAV_RESULT_ACCEPTED
    assert "\nMPC_XY_CRUISE 0.7 " in path.read_text()
    stop_process(v.ap)
    with open(path, "a") as f:
        f.write("NOT_A_PARAM 3\n")
    v2 = vehicle_factory(sim=False, ap_args=("--params", str(path), "--save-params-on-exit"))
    gcs2 = v2.gcs()
    gcs2.connect()
    assert v2.wait_stderr("unknown parameter 'NOT_A_PARAM'", 3.0), "bad lines are reported with their place"
    gcs2.mav.param_request_read_send(1, 1, b"MPC_XY_CRUISE", -1)
    assert _param_value(gcs2, "MPC_XY_CRUISE").param_value == pytest.approx(0.7)
    gcs2.mav.param_set_send(1, 1, b"NAV_ACC_RAD", 2.0, M.MAV_PARAM_TYPE_REAL32)
    assert _param_value(gcs2, "NAV_ACC_RAD") is not None
    stop_process(v2.ap)
    assert "\nNAV_ACC_RAD 2.0 " in path.read_text()


def test_zenoh_telemetry_and_queryables(vehicle_factory):
    import json

    import zenoh

    from quadsil_common.zenoh_config import client_config, endpoint, free_local_port, router_config

    port = free_local_port()
    router = zenoh.open(router_config(port))
    client = None
    try:
        v = vehicle_factory(scenario="ground", speed="1", ap_args=("--zenoh", endpoint(port)))
        client = zenoh.open(client_config([endpoint(port)]))
        got: dict[str, dict] = {}
        sub = client.declare_subscriber(
            "quadsil/1/*", lambda s: got.__setitem__(str(s.key_expr), json.loads(s.payload.to_string()))
        )
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and not {"quadsil/1/control", "quadsil/1/status"} <= set(got):
            time.sleep(0.1)
        assert {"quadsil/1/control", "quadsil/1/status"} <= set(got), sorted(got)
        assert got["quadsil/1/status"]["mode"] == "Hold" and "t_s" in got["quadsil/1/control"]
        replies = [r.ok for r in client.get("quadsil/1/params", timeout=5.0) if r.ok is not None]
        assert replies and json.loads(replies[0].payload.to_string())["params"]["MIS_TAKEOFF_ALT"] == 2.5
        sub.undeclare()
        assert v.ap.poll() is None
    finally:
        if client is not None:
            client.close()
        router.close()


def test_bench_trajectory_flight_equals_the_offline_closed_loop(vehicle_factory, tmp_path):
    """--trajectory case2 --auto-arm against the in-process loop (quadsil_lab.closed_loop), same plant."""
    import numpy as np

    import quadsil_lab.closed_loop as cl
    from autopilot.control.controller import make_controller
    from autopilot.control.types import Reference

    calm = tmp_path / "calm.toml"  # the paper's set-up without the random disturbances
    calm.write_text(
        'name = "calm"\nphysics_dt_s = 0.001\nairborne = true\nseed = 0\n'
        "[disturbance]\nforce_sigma_n = 0.0\ntorque_sigma_nm = 0.0\n"
    )
    # --hold-start: the simulator holds t = 0 until the autopilot's first answer, so the flight starts at t = 0
    # however long the autopilot takes to start (no free-run before it)
    v = vehicle_factory(scenario=str(calm), speed="1", ap_args=("--trajectory", "case2", "--auto-arm"),
                        sim_args=("--hold-start",))
    gcs = v.gcs()
    gcs.connect()
    gcs.call(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 4000)
    # armed in Offboard once the first state arrived (a first run after an edit compiles the JIT first)
    hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED,
                  15.0)
    assert hb is not None and hb.custom_mode == Mode.OFFBOARD.custom_mode
    samples = gcs.collect("LOCAL_POSITION_NED", 2.0)
    assert len(samples) > 100
    log = v.sim_log.read_text()
    assert "lockstep established with" in log and " at t=0.000 s" in log, log
    # the same flight in process: ODOMETRY's float32 state in, the wire's float32 motor command out
    plant = cl.Plant(cl.resolve_scenario(str(calm), 0))
    n = max(round(m.time_boot_ms / 4) for m in samples) + 1
    p_ref = cl.reference_table("case2", np.arange(n) * 0.004) + plant.x[0:3]
    ctrl = make_controller("adaptive", "default", None, 0.004)
    ctrl.reset(cl.measurement_of(plant.x), Reference(p_ref[0], 0.0),
               rotor_rad_s=np.full(4, ctrl.nominal.hover_omega_rad_s))  # the autopilot's airborne takeover
    offline = []
    for k in range(n):
        meas = cl.measurement_of(plant.x)
        offline.append(meas.p_ned_m)
        cmd = ctrl.step(meas, Reference(p_ref[k], 0.0)).motor_cmd
        plant.advance(np.asarray(cmd, dtype=np.float32).astype(np.float64), 0.004)
    err = max(np.abs(np.array([m.x, m.y, m.z]) - offline[round(m.time_boot_ms / 4)]).max() for m in samples)
    assert err < 1e-6, err


def test_reboot_and_shutdown_commands(vehicle_factory):
    v = vehicle_factory(sim=False)
    gcs = v.gcs()
    gcs.connect()
    assert gcs.call(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1).result == M.MAV_RESULT_ACCEPTED
    assert v.wait_stderr("reboot requested", 3.0)
    assert gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 3.0) is not None, "still serving"
    assert gcs.call(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 3).result == M.MAV_RESULT_UNSUPPORTED
    assert gcs.call(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2).result == M.MAV_RESULT_ACCEPTED
    assert v.ap.wait(timeout=10) == 0


def test_cli_help_and_a_port_in_use_is_a_clear_error():
    import socket
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "autopilot", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and "--trajectory" in out.stdout and "PREFLIGHT_STORAGE" in out.stdout
    bad = subprocess.run(
        [sys.executable, "-m", "autopilot", "--auto-arm"], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "--auto-arm needs --trajectory" in bad.stderr
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        taken = s.getsockname()[1]
        r = subprocess.run(
            [sys.executable, "-m", "autopilot", "--gcs-port", str(taken), "--hil-port", "1"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert r.returncode == 2 and f"cannot bind the gcs link on 127.0.0.1:{taken}" in r.stderr


def test_termination_only_when_enabled_and_only_from_a_known_gcs(vehicle_factory):
    """Issue 10, with real processes: DO_FLIGHTTERMINATION is DENIED while CBRK_FLIGHTTERM keeps its default,
    DENIED to a sender whose heartbeat the vehicle never heard (a rogue script on the API link), and ACCEPTED
    from the ground station once the breaker is 0 and the vehicle is armed."""
    from quadsil_common.mav import mavutil

    v = vehicle_factory(scenario="ground", speed="1")
    gcs = v.gcs()
    gcs.connect()  # says hello: a GCS HEARTBEAT from system 255
    assert gcs.call(M.MAV_CMD_DO_FLIGHTTERMINATION, 1).result == M.MAV_RESULT_DENIED, "breaker default"
    gcs.mav.param_set_send(v.sysid, 1, b"CBRK_FLIGHTTERM", 0.0, M.MAV_PARAM_TYPE_INT32)
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "CBRK_FLIGHTTERM" and m.param_value == 0.0, 3.0)
    assert gcs.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    rogue = mavutil.mavlink_connection(f"udpin:127.0.0.1:{v.api_remote}", source_system=77, source_component=190,
                                       dialect="common")
    try:
        assert rogue.recv_match(type="HEARTBEAT", blocking=True, timeout=10.0) is not None
        rogue.mav.command_long_send(v.sysid, 1, M.MAV_CMD_DO_FLIGHTTERMINATION, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = rogue.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0,
                               condition=f"COMMAND_ACK.command == {M.MAV_CMD_DO_FLIGHTTERMINATION}")
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED and ack.target_system == 77
    finally:
        rogue.close()
    assert gcs.call(M.MAV_CMD_DO_FLIGHTTERMINATION, 1).result == M.MAV_RESULT_ACCEPTED
    assert gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1
                    and m.system_status == M.MAV_STATE_FLIGHT_TERMINATION, 3.0) is not None
