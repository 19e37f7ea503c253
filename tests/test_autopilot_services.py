"""Plumbing and services without processes: links, HIL lockstep, identity, streams, offboard decoding."""

import math
import socket
import tempfile
import time

import numpy as np
import pytest

from autopilot.commander import Commander
from autopilot.flight import decode_position_target
from autopilot.hil_link import ODOMETRY_WAIT_S, HilLink
from autopilot.links import UdpLink, decode_datagram, parse_addr
from autopilot.params import ParamStore, default_table
from autopilot.services import identity, streams
from quadsil_common.mav import mavlink, new_codec

M = mavlink
LOCAL = "127.0.0.1"


# --- links --------------------------------------------------------------------------------------------------


def test_parse_addr():
    assert parse_addr("14550") == (LOCAL, 14550)
    assert parse_addr("127.0.0.1:14540") == (LOCAL, 14540)
    with pytest.raises(ValueError):
        parse_addr("0")


def test_decode_datagram_counts_garbage():
    tx, rx = new_codec(255, 190), new_codec(1, 1)
    good = tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(tx)
    msgs, bad = decode_datagram(rx, good)
    assert [m.get_type() for m in msgs] == ["HEARTBEAT"] and bad == 0
    assert decode_datagram(rx, b"hello world")[1] >= 1
    corrupt = bytearray(good)
    corrupt[-1] ^= 0xFF  # CRC
    msgs, bad = decode_datagram(rx, bytes(corrupt))
    assert msgs == [] and bad == 1
    msgs, bad = decode_datagram(rx, good[:5])  # truncated
    assert msgs == [] and bad == 1
    assert decode_datagram(rx, good)[0], "a bad datagram leaves nothing behind for the next one"


def test_udp_link_sends_to_remotes_and_learned_peers():
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind((LOCAL, 0))
    gcs.settimeout(1.0)
    peer = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    peer.bind((LOCAL, 0))
    peer.settimeout(1.0)
    link = UdpLink("gcs", (LOCAL, 0), [gcs.getsockname()], 1, 1)
    try:
        tx = new_codec(255, 190)
        peer.sendto(tx.heartbeat_encode(M.MAV_TYPE_GCS, 8, 0, 0, 0).pack(tx), link.local_addr)
        deadline = time.monotonic() + 1.0
        got = []
        while not got and time.monotonic() < deadline:
            got = link.receive()
        assert got and got[0][1] == peer.getsockname()
        hb = identity.heartbeat(Commander(ParamStore(default_table()).values))
        link.send(hb)
        rx = new_codec(255, 190)
        for s in (gcs, peer):
            data, src = s.recvfrom(1024)
            assert src == link.local_addr, "replies come from the link's own port"
            assert rx.parse_buffer(data)[0].get_type() == "HEARTBEAT"
        seq0 = link.codec.seq
        link.send(hb, to=peer.getsockname())
        assert link.codec.seq == (seq0 + 1) % 256, "one sequence counter per link"
    finally:
        link.close()
        gcs.close()
        peer.close()


# --- HIL lockstep -------------------------------------------------------------------------------------------


class FakeSim:
    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOCAL, 0))
        self.sock.settimeout(1.0)
        self.codec = new_codec(1, 200)
        self.peer = None

    def send_set(self, t_usec, odometry=True):
        msgs = [
            self.codec.hil_sensor_encode(
                t_usec, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4, 1013.0, 0, 0, 20, 0x1FFF, 0
            )
        ]
        if odometry:
            msgs.append(
                self.codec.odometry_encode(
                    t_usec,
                    M.MAV_FRAME_LOCAL_NED,
                    M.MAV_FRAME_LOCAL_NED,
                    1.0,
                    2.0,
                    -3.0,
                    [1, 0, 0, 0],
                    0,
                    0,
                    0,
                    0,
                    0,
                    0,
                    [math.nan] * 21,
                    [math.nan] * 21,
                    0,
                    0,
                    100,
                )
            )
        for m in msgs:
            self.sock.sendto(m.pack(self.codec), self.peer)

    def recv(self):
        data, addr = self.sock.recvfrom(2048)
        self.peer = addr
        return new_codec(1, 200).parse_buffer(data)[0]


def _poll(link, timeout_s=1.0):
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        link.receive()
        f = link.poll()
        if f is not None:
            return f
    return None


def test_hil_one_answer_per_sensor_and_resends_without_a_new_step():
    sim = FakeSim()
    link = HilLink(sim.sock.getsockname(), 1, 1)
    try:
        link.heartbeat_due()
        assert sim.recv().get_type() == "HEARTBEAT"
        sim.send_set(4000)
        frame = _poll(link)
        assert frame.time_usec == 4000 and frame.odometry.x == 1.0 and not frame.stale
        link.answer(4000, [0.1, 0.2, 0.3, 0.4], armed=True)
        ans = sim.recv()
        assert ans.get_type() == "HIL_ACTUATOR_CONTROLS" and ans.time_usec == 4000
        assert ans.flags & M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP and ans.mode & M.MAV_MODE_FLAG_SAFETY_ARMED
        assert list(ans.controls[:4]) == pytest.approx([0.1, 0.2, 0.3, 0.4]) and not any(ans.controls[4:])
        sim.send_set(4000)  # resent (the answer was "late"): same bytes again, no new frame
        assert _poll(link, 0.2) is None
        again = sim.recv()
        assert again.get_msgbuf() == ans.get_msgbuf() and link.resent_answers == 1
        sim.send_set(8000, odometry=False)  # ODOMETRY lost: after a short wait, the newest state is used
        frame = _poll(link, 1.0)
        assert frame.time_usec == 8000 and frame.stale and link.stale_states == 1
        assert ODOMETRY_WAIT_S < 0.2
        link.answer(8000, [0.0] * 4, armed=False)
        assert not sim.recv().mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    finally:
        link.close()
        sim.sock.close()


def test_hil_answers_only_the_newest_of_queued_sensors():
    sim = FakeSim()
    link = HilLink(sim.sock.getsockname(), 1, 1)
    try:
        link.heartbeat_due()
        sim.recv()
        for t in (0, 4000, 8000):  # free-run before the first answer
            sim.send_set(t)
        time.sleep(0.05)
        frame = _poll(link)
        assert frame.time_usec == 8000 and link.skipped == 2
    finally:
        link.close()
        sim.sock.close()


# --- identity -----------------------------------------------------------------------------------------------


def test_protocol_version_crc_extra_matches_pymavlink_generator():
    from pymavlink.generator import mavparse

    xml = """<?xml version="1.0"?><mavlink><messages><message id="300" name="PROTOCOL_VERSION">
      <description>x</description>
      <field type="uint16_t" name="version">x</field><field type="uint16_t" name="min_version">x</field>
      <field type="uint16_t" name="max_version">x</field>
      <field type="uint8_t[8]" name="spec_version_hash">x</field>
      <field type="uint8_t[8]" name="library_version_hash">x</field></message></messages></mavlink>"""
    with tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False) as f:
        f.write(xml)
    msg = mavparse.MAVXML(f.name, "2.0").message[0]
    assert msg.crc_extra == identity.MAVLink_protocol_version_message.crc_extra
    buf = identity.protocol_version().pack(new_codec(1, 1))
    assert buf[0] == 0xFD and int.from_bytes(buf[7:10], "little") == 300


def test_capabilities_are_honest():
    caps = identity.CAPABILITIES
    for bit in (
        M.MAV_PROTOCOL_CAPABILITY_MISSION_INT,
        M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
        M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
        M.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_RALLY,
        M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED,
    ):
        assert caps & bit
    for bit in (
        M.MAV_PROTOCOL_CAPABILITY_FTP,
        M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT,
        M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET,
        M.MAV_PROTOCOL_CAPABILITY_TERRAIN,
        M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    ):
        assert not caps & bit
    v = identity.autopilot_version(3)
    assert (
        v.flight_sw_version >> 24 == 1
        and v.flight_sw_version & 0xFF == 255
        and v.uid == identity.UID_BASE + 3
    )


def test_ping_and_timesync_replies():
    tx = new_codec(255, 190)
    req = M.MAVLink_ping_message(5, 9, 0, 0)
    req.pack(tx)
    rx = new_codec(1, 1).parse_buffer(req.pack(tx))[0]
    reply = identity.ping_reply(rx, 1, 1)
    assert (reply.time_usec, reply.seq, reply.target_system, reply.target_component) == (5, 9, 255, 190)
    assert identity.ping_reply(M.MAVLink_ping_message(5, 9, 255, 190), 1, 1) is None
    ts = identity.timesync_reply(M.MAVLink_timesync_message(0, 77), 1234)
    assert (ts.tc1, ts.ts1) == (1234, 77)
    assert identity.timesync_reply(M.MAVLink_timesync_message(5, 77), 1234) is None


# --- streams ------------------------------------------------------------------------------------------------


def test_stream_scheduler_rates_and_intervals():
    s = streams.StreamScheduler({M.MAVLINK_MSG_ID_ATTITUDE: 10.0, M.MAVLINK_MSG_ID_HEARTBEAT: 1.0}, 0.004)
    counts = {}
    t = 0.0
    while t < 10.0 - 1e-9:
        for mid in s.due(t):
            counts[mid] = counts.get(mid, 0) + 1
        t = round(t + 0.004, 6)
    assert counts[M.MAVLINK_MSG_ID_ATTITUDE] == 100 and counts[M.MAVLINK_MSG_ID_HEARTBEAT] == 10
    assert s.interval_us(M.MAVLINK_MSG_ID_ATTITUDE) == 100000
    assert s.set_interval_us(M.MAVLINK_MSG_ID_ATTITUDE, -1) is None
    assert s.interval_us(M.MAVLINK_MSG_ID_ATTITUDE) == -1
    assert s.set_interval_us(M.MAVLINK_MSG_ID_ATTITUDE, 0) is None
    assert s.interval_us(M.MAVLINK_MSG_ID_ATTITUDE) == 100000
    assert s.set_interval_us(M.MAVLINK_MSG_ID_VFR_HUD, 500000) is None
    assert s.interval_us(M.MAVLINK_MSG_ID_VFR_HUD) == 500000
    assert s.set_interval_us(M.MAVLINK_MSG_ID_ATTITUDE, 1000) is not None, "faster than the control rate"
    assert s.set_interval_us(9999, 1000000) is not None
    assert s.interval_us(9999) == 0, "not available"
    assert s.due(0.0), "time going back re-arms the streams"


def test_default_rates_are_px4_like():
    n = streams.NORMAL_RATES_HZ
    assert n[M.MAVLINK_MSG_ID_HEARTBEAT] == 1 and n[M.MAVLINK_MSG_ID_ATTITUDE] == 15
    assert n[M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT] == 5 and n[M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE] == 1
    assert set(n) <= set(streams.BUILDERS) and set(streams.ONBOARD_RATES_HZ) <= set(streams.BUILDERS)


# --- offboard -----------------------------------------------------------------------------------------------


def _target(mask, frame=M.MAV_FRAME_LOCAL_NED, x=1.0, vx=0.5, yaw=0.3):
    return M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, frame, mask, x, 2.0, -3.0, vx, 0.0, 0.0, 0, 0, 0, yaw, 0.1
    )


def test_offboard_position_target_decoding():
    t = decode_position_target(_target(2552), 1.0)  # MAVSDK set_position_ned: position + yaw
    assert (
        np.allclose(t.p_ned_m, [1.0, 2.0, -3.0]) and t.v_ned_m_s is None and t.yaw_rad == pytest.approx(0.3)
    )
    t = decode_position_target(_target(2503), 1.0)  # velocity + yaw
    assert t.p_ned_m is None and np.allclose(t.v_ned_m_s, [0.5, 0, 0])
    assert isinstance(decode_position_target(_target(2552, frame=M.MAV_FRAME_BODY_NED), 1.0), str)
    assert isinstance(decode_position_target(_target(3135), 1.0), str)  # acceleration only: not flown
    assert isinstance(decode_position_target(_target(2552, x=math.nan), 1.0), str)
