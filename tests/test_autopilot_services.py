"""Plumbing and services without processes: links, HIL lockstep, identity, streams, offboard decoding."""

import math
import socket
import tempfile
import time

import numpy as np
import pytest

from autopilot.commander import Commander
from autopilot.hil_link import ODOMETRY_WAIT_S, HilLink
from autopilot.links import UdpLink, decode_datagram, parse_addr
from autopilot.params import ParamStore, default_table
from autopilot.service_view import ServiceView
from autopilot.services import identity, streams
from autopilot.setpoints.offboard import decode_position_target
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


def _send_rpm(sim, rpm):
    """The simulator's RAW_RPM datagram (motors 1..4), as simulator.hil_set sends it after the set."""
    sim.sock.sendto(b"".join(sim.codec.raw_rpm_encode(i, r).pack(sim.codec) for i, r in enumerate(rpm)), sim.peer)


def test_hil_rpm_after_a_complete_set_is_read_after_the_answer():
    """A datagram the scanner refuses (RAW_RPM) that comes after the step's complete set is kept and decoded after
    the answer, so the simulator never waits for pymavlink; the detector then always sees it from the next step."""
    sim = FakeSim()
    link = HilLink(sim.sock.getsockname(), 1, 1)
    try:
        link.heartbeat_due()
        sim.recv()
        sim.send_set(4000)
        _send_rpm(sim, [5000.0, 5100.0, 5200.0, 5300.0])
        time.sleep(0.05)  # both datagrams are waiting: the receive reads them in one go
        frame = _poll(link)
        assert frame.time_usec == 4000
        assert link.rpm_reports == 0 and link.rotor_rpm == [0.0] * 4  # kept, not decoded before the step
        link.answer(4000, [0.0] * 4, armed=False)
        sim.recv()
        link.process_later()
        assert link.rpm_reports == 1 and link.rotor_rpm == [5000.0, 5100.0, 5200.0, 5300.0]
        # Not taken after the answer (a caller that does not know process_later): the next receive decodes them
        # first, before any newer set.
        sim.send_set(8000)
        _send_rpm(sim, [1.0, 2.0, 3.0, 4.0])
        time.sleep(0.05)
        assert _poll(link).time_usec == 8000 and link.rpm_reports == 1
        link.answer(8000, [0.0] * 4, armed=False)
        sim.recv()
        link.receive()
        assert link.rpm_reports == 2 and link.rotor_rpm == [1.0, 2.0, 3.0, 4.0]
        # Without a complete set pending, such a datagram is decoded at once.
        _send_rpm(sim, [7.0, 7.0, 7.0, 7.0])
        time.sleep(0.05)
        link.receive()
        assert link.rpm_reports == 3 and link.bad_packets == 0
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
    t = decode_position_target(_target(3135), 1.0)  # acceleration only (issue 12: flown, integrated twice)
    assert t.p_ned_m is None and t.v_ned_m_s is None and np.allclose(t.a_ned_m_s2, [0.0, 0.0, 0.0])
    assert isinstance(decode_position_target(_target(2552, x=math.nan), 1.0), str)


# --- telemetry builders on a flying Flight (no processes) -------------------------------------------------


class _Ctl:
    """The Controller interface with the internals the telemetry reads (a fixed attitude setpoint)."""

    EULER_D = (0.1, -0.2, 0.3)
    OMEGA_C = (0.01, -0.02, 0.03)

    def __init__(self, kind, gains, dt_s):
        from autopilot.control.nominal import NominalModel

        self.kind, self.nominal = kind, NominalModel()

    def reset(self, meas=None, ref=None, rotor_rad_s=None):
        pass

    def step(self, meas, ref):
        from autopilot.control.types import Command

        return Command(np.full(4, 0.45), 8.3, np.zeros(3), np.array(self.EULER_D))

    def set_params(self, params):
        pass

    def internals(self):
        return {
            "euler_d_rad": np.array(self.EULER_D),
            "omega_c_rad_s": np.array(self.OMEGA_C),
            "thrust_n": 0.4 * self.nominal.thrust_max_n,
        }


class _V:
    """A stand-in for the runtime vehicle (autopilot.runtime.Vehicle) under the view the builders see."""

    def __init__(self, flight):
        self.flight, self.sysid, self.load = flight, 1, 0.0
        self.sim_time_usec, self.sim_time_s, self.odometry, self.gps = 0, 0.0, None, None

    def gps_ok(self):
        return True

    def bad_packets(self):
        return 7


def _flying_vehicle() -> _V:
    """A Flight whose kinematic vehicle sits exactly on its reference, climbing from the ground."""
    from autopilot.control.types import measurement
    from autopilot.flight import Flight
    from autopilot.mission.plan import Plans
    from quadsil_common.geo import Origin

    store = ParamStore(default_table())
    f = Flight(store, 0.004, Origin(), Plans(), controller_factory=_Ctl)
    f.commander.set_sim_link(True)
    v = _V(f)
    p = np.zeros(3)
    for k in range(400):
        t = k * 0.004
        v.sim_time_usec, v.sim_time_s = k * 4000, t
        f.step(t, measurement(p, np.zeros(3), np.zeros(3), np.zeros(3)), wall_s=t)
        if k == 2:
            assert f.takeoff(t).ok and f.arm(t).ok
        if f.active:
            p = np.array(f.ref.p_ned_m)
    assert f.active
    return v


def test_attitude_target_is_the_attitude_setpoint_of_the_control_step():
    from autopilot.state_source import euler_from_quat_wxyz

    v = _flying_vehicle()
    m = streams.attitude_target(ServiceView(v))
    assert m.time_boot_ms == v.sim_time_usec // 1000 == streams.attitude(ServiceView(v)).time_boot_ms
    assert m.type_mask == 0
    assert math.isclose(sum(c * c for c in m.q), 1.0, rel_tol=1e-12)
    assert np.allclose(euler_from_quat_wxyz(*m.q), _Ctl.EULER_D, atol=1e-12)
    assert np.allclose([m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate], _Ctl.OMEGA_C)
    assert m.thrust == pytest.approx(0.4)
    v.flight.disarm(v.sim_time_s, force=True)
    assert streams.attitude_target(ServiceView(v)) is None, "no setpoint while the controller does not fly"


def test_quaternion_from_euler_is_zyx():
    from autopilot.state_source import euler_from_quat_wxyz

    for e in [(0.0, 0.0, 0.0), (0.3, -0.4, 2.9), (-1.0, 0.5, -3.1)]:
        assert np.allclose(euler_from_quat_wxyz(*streams.quaternion_from_euler(*e)), e, atol=1e-12)


def test_sys_status_geofence_present_enforced_and_unhealthy_only_in_a_breach():
    from autopilot.mission.plan import FENCE, MissionItem

    v = _flying_vehicle()
    fence = M.MAV_SYS_STATUS_GEOFENCE
    s = streams.sys_status(ServiceView(v))
    assert not s.onboard_control_sensors_present & fence and not s.onboard_control_sensors_enabled & fence
    assert s.onboard_control_sensors_health & fence, "MAVProxy says 'fence breach' when health is clear"
    assert s.errors_comm == 7
    assert streams.fence_status(ServiceView(v)) is None, "no fence, no FENCE_STATUS"
    circle = MissionItem(0, M.MAV_FRAME_GLOBAL, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, param1=50.0,
                         x=473977420, y=85455940, mission_type=FENCE)
    v.flight.plans.replace(FENCE, [circle])
    s = streams.sys_status(ServiceView(v))
    assert s.onboard_control_sensors_present & fence and s.onboard_control_sensors_enabled & fence, "enforced"
    assert s.onboard_control_sensors_health & fence
    v.flight.commander.geofence.breached = True
    assert not streams.sys_status(ServiceView(v)).onboard_control_sensors_health & fence, "breached"
    assert streams.fence_status(ServiceView(v)).breach_status == 1
    v.flight.commander.geofence.breached = False
    v.flight.params.set("GF_ACTION", 0)
    s = streams.sys_status(ServiceView(v))
    assert s.onboard_control_sensors_present & fence and not s.onboard_control_sensors_enabled & fence, "GF_ACTION 0"
    v.flight.terminate(v.sim_time_s)
    assert not streams.sys_status(ServiceView(v)).onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS


def test_altitude_estimator_status_and_nav_controller_output():
    v = _flying_vehicle()
    f = v.flight
    z = float(f.meas.p_ned_m[2])
    a = streams.altitude(ServiceView(v))
    assert a.altitude_amsl == pytest.approx(f.origin.alt_amsl_m - z)
    assert a.altitude_relative == pytest.approx(-z) and a.altitude_local == pytest.approx(-z) and z < -0.5
    assert math.isnan(a.altitude_terrain) and math.isnan(a.bottom_clearance)
    e = streams.estimator_status(ServiceView(v))
    assert e.flags == streams.ESTIMATOR_FLAGS and e.flags & M.ESTIMATOR_POS_HORIZ_ABS
    f.commander.set_sim_link(False)
    assert streams.estimator_status(ServiceView(v)).flags == 0, "a stale state is not a valid estimate"
    f.commander.set_sim_link(True)
    n = streams.nav_controller_output(ServiceView(v))
    assert (n.nav_roll, n.nav_pitch) == pytest.approx(tuple(math.degrees(x) for x in _Ctl.EULER_D[:2]))
    assert n.wp_dist == 0, "the takeoff leg is vertical"
    assert n.alt_error == pytest.approx(0.004, abs=1e-6), "one step behind the 1 m/s climb"
    # a reposition leg 10 m east: bearing 90 deg; the vehicle 1 m north of the line is 1 m left of it
    assert f.reposition(v.sim_time_s, (0.0, 10.0, z)).ok
    f.meas = f.meas._replace(p_ned_m=np.array([1.0, 0.0, z]))
    n = streams.nav_controller_output(ServiceView(v))
    assert n.target_bearing == 96 and n.wp_dist == 10  # atan2(10, -1): from 1 m north of the start
    assert n.xtrack_error == pytest.approx(-1.0)
    pt = streams.position_target_global_int(ServiceView(v))
    from quadsil_common.geo import geodetic_to_ned

    ned = geodetic_to_ned(f.origin, pt.lat_int * 1e-7, pt.lon_int * 1e-7, pt.alt)
    assert np.allclose(ned, f.ref.p_ned_m, atol=0.02) and pt.coordinate_frame == M.MAV_FRAME_GLOBAL_INT
    f.disarm(v.sim_time_s, force=True)
    assert streams.nav_controller_output(ServiceView(v)) is None


def test_same_rate_streams_fire_in_the_same_control_step():
    """ATTITUDE and ATTITUDE_TARGET requested at 25 Hz at different moments still share time_boot_ms."""
    s = streams.StreamScheduler(streams.NORMAL_RATES_HZ, 0.004)
    sent: dict[int, list[int]] = {M.MAVLINK_MSG_ID_ATTITUDE: [], M.MAVLINK_MSG_ID_ATTITUDE_TARGET: []}
    t = 0.0
    for k in range(1000):
        if k == 3:
            s.set_interval_us(M.MAVLINK_MSG_ID_ATTITUDE, 40000)
        if k == 17:
            s.set_interval_us(M.MAVLINK_MSG_ID_ATTITUDE_TARGET, 40000)
        for mid in s.due(t):
            if mid in sent:
                sent[mid].append(k)
        t += 0.004  # accumulated like the runtime's stream clock
    att, att_t = (sent[m] for m in sent)
    assert att_t[:3] == [0, 17, 30], "the default 2 Hz at start; at once when set; then on the 25 Hz grid"
    assert att[:3] == [0, 3, 20]
    periodic = att_t[2:]
    assert set(periodic) <= set(att), "every periodic ATTITUDE_TARGET has its ATTITUDE"
    assert len(periodic) == 97 and all(b - a == 10 for a, b in zip(periodic, periodic[1:], strict=False))


def test_wire_value_streams_send_the_bytes_of_their_messages():
    """The hot streams go out packed from wire values (UdpLink.send_wire): same bytes as the message objects."""
    from autopilot.hil_link import Odometry
    from quadsil_common.fastmav import pack_message

    v = _flying_vehicle()
    v.odometry = Odometry((v.sim_time_usec, 0.0, 0.0, -1.0, 0.9, 0.1, -0.2, 0.3, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3))
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind((LOCAL, 0))
    rx.settimeout(1.0)
    link = UdpLink("api", (LOCAL, 0), [rx.getsockname()], 1, 1)
    ref = new_codec(1, 1)
    try:
        assert set(streams.WIRE) == {M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
                                     M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
        for _ in range(2):
            for mid, (cls, wire) in streams.WIRE.items():
                link.send_wire(cls, wire(ServiceView(v)))
                want = pack_message(streams.build(ServiceView(v), mid), ref)
                ref.seq = (ref.seq + 1) % 256
                assert rx.recv(512) == want, cls.msgname
    finally:
        link.close()
        rx.close()


def test_sys_status_health_follows_the_failure_detector():
    from autopilot.failure_detector import FailureDetector

    v = _flying_vehicle()
    ahrs, motors = M.MAV_SYS_STATUS_AHRS, M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    v.detector = FailureDetector()
    h = streams.sys_status(ServiceView(v)).onboard_control_sensors_health
    assert h & ahrs and h & motors, "nothing detected: healthy"
    v.detector.status = 1  # an attitude failure (roll beyond FD_FAIL_R)
    h = streams.sys_status(ServiceView(v)).onboard_control_sensors_health
    assert not h & ahrs and h & motors
    v.detector.status, v.detector.motors_failed = 0, 0b0010  # motor 2 does not follow its command
    h = streams.sys_status(ServiceView(v)).onboard_control_sensors_health
    assert h & ahrs and not h & motors
