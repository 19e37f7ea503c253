"""Standard modes (autopilot.services.standard_modes): the list PX4 >= 1.15 presents, packed and decoded."""

import pytest

from autopilot.commander import Mode
from autopilot.services import standard_modes as sm
from quadsil_common.mav import mavlink, new_codec

M = mavlink


def wire(msg):
    """Pack with one codec and decode with another: what a ground station receives."""
    enc, dec = new_codec(1, 1), new_codec(255, 190)
    return dec.parse_char(msg.pack(enc))


def test_every_mode_is_listed_once_in_index_order_and_survives_the_wire():
    msgs = [wire(m) for m in sm.available_modes(0)]
    assert [m.mode_index for m in msgs] == list(range(1, len(Mode) + 1))
    assert {m.number_modes for m in msgs} == {len(Mode)}
    assert sorted(m.custom_mode for m in msgs) == sorted(mode.custom_mode for mode in Mode)
    assert [wire(m).custom_mode for k in range(1, len(Mode) + 1) for m in sm.available_modes(k)] == [
        m.custom_mode for m in msgs]
    assert sm.available_modes(len(Mode) + 1) == [] and sm.available_mode(0) is None


@pytest.mark.parametrize("mode, std", [
    (Mode.POSCTL, M.MAV_STANDARD_MODE_POSITION_HOLD),  # PX4 standard_modes.md
    (Mode.ALTCTL, M.MAV_STANDARD_MODE_ALTITUDE_HOLD),
    (Mode.RTL, M.MAV_STANDARD_MODE_SAFE_RECOVERY),
    (Mode.MISSION, M.MAV_STANDARD_MODE_MISSION),
    (Mode.LAND, M.MAV_STANDARD_MODE_LAND),
    (Mode.TAKEOFF, M.MAV_STANDARD_MODE_TAKEOFF),
    (Mode.HOLD, M.MAV_STANDARD_MODE_NON_STANDARD),
    (Mode.OFFBOARD, M.MAV_STANDARD_MODE_NON_STANDARD),
])
def test_standard_numbers_and_names_as_px4_gives_them(mode, std):
    (m,) = [x for x in sm.available_modes(0) if x.custom_mode == mode.custom_mode]
    m = wire(m)
    assert m.standard_mode == std
    # PX4 leaves the name empty when the standard mode names it; the others carry PX4's name
    assert m.mode_name == ("" if std else mode.label)
    assert sm.mode_for_standard(float(std)) == (mode if std else None)


def test_unknown_standard_modes_have_no_mode():
    for v in (M.MAV_STANDARD_MODE_ORBIT, M.MAV_STANDARD_MODE_CRUISE, 99.0,
              float("nan"), float("inf"), -float("inf"), 1e300, 1.5, -1.0):
        assert sm.mode_for_standard(v) is None


class _Cmdr:
    def __init__(self, mode):
        self.mode = mode


def test_current_mode_reports_the_active_mode_as_intended():
    for mode in Mode:
        m = wire(sm.current_mode(_Cmdr(mode)))
        assert m.custom_mode == m.intended_custom_mode == mode.custom_mode
        assert m.standard_mode == sm.STANDARD_OF.get(mode, 0)
    assert wire(sm.available_modes_monitor()).seq == sm.MONITOR_SEQ


def test_a_gcs_lists_the_modes_and_switches_by_standard_mode(vehicle_factory):
    """Against a real vehicle pair, what a standard-modes GCS does: the mode list by REQUEST_MESSAGE(435, 0),
    CURRENT_MODE on the stream, DO_SET_STANDARD_MODE through the same mode request as DO_SET_MODE."""
    v = vehicle_factory(scenario="ground", speed="1")
    gcs = v.gcs()
    gcs.connect()
    modes: list = []  # the replies follow the ACK in the same batch: a tap sees them while call() waits
    gcs.taps.append(lambda m: modes.append(m) if m.get_type() == "AVAILABLE_MODES" else None)
    assert gcs.call(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AVAILABLE_MODES, 0).result == M.MAV_RESULT_ACCEPTED
    gcs.drain(0.3)
    assert sorted(m.mode_index for m in modes) == list(range(1, len(Mode) + 1))
    modes.clear()
    assert gcs.call(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AVAILABLE_MODES, 3).result == M.MAV_RESULT_ACCEPTED
    gcs.drain(0.3)
    assert [m.mode_index for m in modes] == [3]
    assert gcs.call(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AVAILABLE_MODES, 99).result == M.MAV_RESULT_DENIED
    cur = gcs.wait("CURRENT_MODE", timeout_s=5.0)  # streamed at 0.5 Hz: the boot mode, Hold (non-standard)
    assert (cur.standard_mode, cur.custom_mode) == (0, Mode.HOLD.custom_mode)
    assert gcs.wait("AVAILABLE_MODES_MONITOR", timeout_s=5.0).seq == sm.MONITOR_SEQ

    assert gcs.call(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_ORBIT).result == M.MAV_RESULT_FAILED
    assert gcs.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    ack = gcs.call(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_TAKEOFF)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    # sent at once on the change (not only at 0.5 Hz): well within one stream period
    cur = gcs.wait("CURRENT_MODE", lambda m: m.custom_mode == Mode.TAKEOFF.custom_mode, timeout_s=1.0)
    assert cur.standard_mode == M.MAV_STANDARD_MODE_TAKEOFF
    assert gcs.wait_mode(Mode.TAKEOFF.custom_mode) is not None  # the heartbeat agrees
    assert gcs.call(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_LAND).result == M.MAV_RESULT_ACCEPTED
    cur = gcs.wait("CURRENT_MODE", lambda m: m.custom_mode == Mode.LAND.custom_mode, timeout_s=1.0)
    assert cur.standard_mode == M.MAV_STANDARD_MODE_LAND
    # Altitude mode (ALTITUDE_HOLD) needs MANUAL_CONTROL, as Position mode does: refused without, taken with it
    gcs.statustexts.clear()
    ack = gcs.call(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_ALTITUDE_HOLD)
    assert ack.result == M.MAV_RESULT_DENIED
    gcs.drain(0.2)
    assert any("no manual control input" in t for t in gcs.statustexts), gcs.statustexts
    gcs.mav.manual_control_send(1, 0, 0, 500, 0, 0)  # sticks centred, mid throttle
    ack = gcs.call(M.MAV_CMD_DO_SET_STANDARD_MODE, M.MAV_STANDARD_MODE_ALTITUDE_HOLD)
    assert ack.result == M.MAV_RESULT_ACCEPTED
    cur = gcs.wait("CURRENT_MODE", lambda m: m.custom_mode == Mode.ALTCTL.custom_mode, timeout_s=1.0)
    assert cur.standard_mode == M.MAV_STANDARD_MODE_ALTITUDE_HOLD
    hb = None  # the heartbeat (1 Hz) agrees while the sticks keep coming (COM_RC_LOSS_T = 0.5 s without them)
    for _ in range(30):
        gcs.mav.manual_control_send(1, 0, 0, 500, 0, 0)
        hb = gcs.wait("HEARTBEAT", lambda m: m.custom_mode == Mode.ALTCTL.custom_mode, 0.1)
        if hb is not None:
            break
    assert hb is not None and hb.base_mode & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED  # main mode 2, PX4's flags
    assert not hb.base_mode & M.MAV_MODE_FLAG_GUIDED_ENABLED
