"""The HIL hot path's MAVLink framing (``quadsil_common.fastmav``, the simulator's answer decoder, the autopilot's
set reader) against pymavlink, the reference: the same bytes out, the same messages in, and anything unusual left
to pymavlink."""

from __future__ import annotations

import math
import sys

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.hil_link import HIL_FROM_SIMULATOR, HilLink
from quadsil_common.fastmav import LazyFrame, MessageLayout, pack_message
from quadsil_common.mav import mavlink, mavutil, new_codec
from quadsil_common.udp import decode_datagram
from simulator.hil import Answer, fast_answer

M = mavlink
NAN = math.nan


def _hil_messages(tx):
    return [
        tx.hil_sensor_encode(8, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.2, 0.01, 0.4, 955.8, 0.0, 489.0, 11.8, 0x1FFF, 0),
        tx.hil_gps_encode(8, 3, 473977418, 85455944, 488000, 100, 100, 10, -8, 7, 0, 65535, 10, 0, 0),
        tx.hil_state_quaternion_encode(8, [0.9, 0.1, -0.2, 0.3], 0.1, 0.2, 0.3, 1, 2, 3, 4, 5, -6, 7, 7, 0, 0, -1000),
        tx.odometry_encode(8, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, 1.0, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0],
                           0.5, 0.0, -0.5, 0.01, 0.02, 0.03, [NAN] * 21, [NAN] * 21, 0, M.MAV_ESTIMATOR_TYPE_NAIVE,
                           100),
    ]


def _same(a, b) -> bool:
    def eq(x, y):
        if isinstance(x, list):
            return len(x) == len(y) and all(eq(u, v) for u, v in zip(x, y, strict=True))
        return x == y or (isinstance(x, float) and math.isnan(x) and math.isnan(y))

    da, db = a.to_dict(), b.to_dict()
    return (
        type(a) is type(b)
        and list(da) == list(db)
        and all(eq(da[k], db[k]) for k in da)
        and (a.get_srcSystem(), a.get_srcComponent(), a.get_seq()) == (b.get_srcSystem(), b.get_srcComponent(),
                                                                        b.get_seq())
        and bytes(a.get_msgbuf()) == bytes(b.get_msgbuf())
    )


def test_lazy_frames_are_built_on_demand_as_pymavlink_decodes():
    """LazyFrame (the autopilot keeps HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION so) builds the very message
    pymavlink decodes from the frame, once."""
    tx, rx = new_codec(3, M.MAV_COMP_ID_IMU), new_codec(1, 1)
    frames = [m.pack(tx) for m in _hil_messages(tx)]
    ref, bad = decode_datagram(rx, b"".join(frames))
    assert bad == 0 and len(ref) == len(frames) == len(HIL_FROM_SIMULATOR)
    for cls, frame, r in zip(HIL_FROM_SIMULATOR, frames, ref, strict=True):
        lazy = LazyFrame(MessageLayout(cls), frame)
        assert lazy.get_msgId() == r.get_msgId()
        assert _same(lazy.message(), r) and lazy.message() is lazy.message()


def test_anything_unusual_is_left_to_pymavlink():
    tx = new_codec(3, M.MAV_COMP_ID_IMU)
    good = _hil_messages(tx)[3].pack(tx)
    corrupted = bytearray(good)
    corrupted[-1] ^= 0xFF
    signed = bytearray(good)
    signed[2] = M.MAVLINK_IFLAG_SIGNED
    for data in (
        bytes(corrupted),  # CRC
        good[:-3],  # truncated
        good + b"\x00",  # trailing garbage
        b"hello, not MAVLink",
        tx.heartbeat_encode(2, 12, 0, 0, 3).pack(tx),  # valid, but not a HIL message
        bytes(signed),
        tx.heartbeat_encode(2, 12, 0, 0, 3).pack(tx, force_mavlink1=True),
        b"",
    ):
        assert fast_answer(data) is None


def test_actuator_answer_packed_byte_identical_to_pymavlink_and_decoded_by_the_simulator():
    link = HilLink(("127.0.0.1", 9), 1, M.MAV_COMP_ID_AUTOPILOT1)  # port 9 (discard): sends go nowhere
    ref = new_codec(1, M.MAV_COMP_ID_AUTOPILOT1)
    rx = new_codec(1, M.MAV_COMP_ID_IMU)
    try:
        for t, cmd, armed in ((0, [0.1, 0.2, 0.3, 0.4], True), (4000, [0.0] * 4, False),
                              (2**40, [NAN, 1.5, -0.2, 0.25], True), (8000, [0.0] * 4, True)):
            ref.seq = link.codec.seq
            mode = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (M.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
            want = ref.hil_actuator_controls_encode(t, [float(c) for c in cmd] + [0.0] * 12, mode,
                                                    M.HIL_ACTUATOR_CONTROLS_FLAGS_LOCKSTEP).pack(ref)
            link.answer(t, cmd, armed)
            got = link.answers[t]
            assert got == want
            a = fast_answer(got)
            (msg,), _ = decode_datagram(rx, got)
            assert a == Answer.of(msg) or (math.isnan(a.controls[0]) and a[:3] == Answer.of(msg)[:3])
    finally:
        link.close()


@pytest.mark.parametrize("seq", [0, 77, 255])
def test_pack_message_is_byte_identical_to_pymavlink(seq):
    msgs = [
        M.MAVLink_attitude_message(1234, 0.1, -0.2, 3.0, 0.01, 0.02, 0.03),
        M.MAVLink_attitude_quaternion_message(1234, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [0.0] * 4),
        M.MAVLink_statustext_message(severity=6, text=b"Armed", id=0, chunk_seq=0),  # char field
        M.MAVLink_param_value_message(b"MPC_XY_CRUISE", 0.7, M.MAV_PARAM_TYPE_REAL32, 100, 3),
        M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3),
        M.MAVLink_command_ack_message(176, 0, 0, 0, 255, 190),  # extension fields
        M.MAVLink_servo_output_raw_message(5, 0, *([1100] * 4 + [0] * 12)),
        M.MAVLink_home_position_message(473977418, 85455944, 488000, 0.0, 0.0, 0.0, [1.0, 0, 0, 0], 0.0, 0.0, 0.0,
                                        7),
    ]
    a, b = new_codec(1, 1), new_codec(1, 1)
    for m in msgs:
        a.seq = b.seq = seq
        assert pack_message(m, a) == m.pack(b), m.get_type()
        assert a.seq == seq  # like msg.pack: the link advances the sequence itself


# --- the autopilot's jitted set reader (autopilot.hil_wire) ---------------------------------------------------

_ODOM_HEAD = ("x", "y", "z", "q", "vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed")


def _scan(data: bytes, python: bool, signed: bool = False):
    import numpy as np

    from autopilot import hil_wire as W

    sc = W.HilScanner(3, M.MAV_COMP_ID_IMU, signed)  # the test's simulator: system 3
    if not python:
        return sc(data), sc
    fn = getattr(W.scan, "py_func", W.scan)  # the same code as plain Python (QUADSIL_NO_JIT=1)
    return fn(np.frombuffer(data, dtype=np.uint8), len(data), sc.stage, sc.ints, sc.floats, *sc._args), sc


@pytest.mark.parametrize("python", [False, True], ids=["jit", "python"])
def test_hil_scan_reads_what_pymavlink_decodes(python):
    from autopilot import hil_wire as W

    tx, rx = new_codec(3, M.MAV_COMP_ID_IMU), new_codec(1, 1)
    msgs = _hil_messages(tx)
    msgs[0].id = 0
    frames = [m.pack(tx) for m in msgs]
    for data, bits in [
        (b"".join(frames), W.HAS_SENSOR | W.HAS_GPS | W.HAS_HSQ | W.HAS_ODOMETRY),
        (frames[0], W.HAS_SENSOR),
        (frames[3], W.HAS_ODOMETRY),
        (frames[0] + frames[3], W.HAS_SENSOR | W.HAS_ODOMETRY),
    ]:
        found, sc = _scan(data, python)
        assert found == bits
        ref, bad = decode_datagram(rx, data)
        assert bad == 0
        for k, m in enumerate(ref):
            kind = [W.ID_SENSOR, W.ID_GPS, W.ID_HSQ, W.ID_ODOM].index(m.get_msgId())
            a, b = sc.span(kind)
            assert data[a:b] == bytes(m.get_msgbuf()), k
            if kind == 0:
                assert (sc.ints[W.I_SENSOR_T], sc.ints[W.I_SENSOR_ID]) == (m.time_usec, m.id)
            if kind == 3:
                assert sc.ints[W.I_ODOM_T] == m.time_usec
                want = [v for f in _ODOM_HEAD for v in (getattr(m, f) if f == "q" else [getattr(m, f)])]
                assert sc.floats.tolist() == want  # the float32 values, exactly


@pytest.mark.parametrize("python", [False, True], ids=["jit", "python"])
def test_hil_scan_restores_truncated_zeros_and_refuses_the_unusual(python):
    from autopilot import hil_wire as W

    tx = new_codec(3, M.MAV_COMP_ID_IMU)
    # All-zero tails: MAVLink 2 cuts them (HIL_SENSOR id 0 and more; ODOMETRY with zero rates and covariances).
    sensor = tx.hil_sensor_encode(2**40 + 8, 0.1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0).pack(tx)
    odo = tx.odometry_encode(12, 0, 0, 1.5, 0, 0, [0.0] * 4, 0, 0, 0, 0, 0, 0, [0.0] * 21, [0.0] * 21, 0, 0, 0)
    odo = odo.pack(tx)
    assert sensor[1] < 65 and odo[1] < 60
    found, sc = _scan(sensor + odo, python)
    assert found == W.HAS_SENSOR | W.HAS_ODOMETRY
    assert (sc.ints[W.I_SENSOR_T], sc.ints[W.I_SENSOR_ID], sc.ints[W.I_ODOM_T]) == (2**40 + 8, 0, 12)
    assert sc.floats.tolist() == [1.5] + [0.0] * 12
    second_imu = tx.hil_sensor_encode(8, *([0.5] * 13), 0x1FFF, 1).pack(tx)
    assert _scan(second_imu, python)[1].ints[W.I_SENSOR_ID] == 1
    good = b"".join(m.pack(tx) for m in _hil_messages(tx))
    bad_crc = bytearray(good)
    bad_crc[20] ^= 0x01
    heartbeat = tx.heartbeat_encode(2, 12, 0, 0, 4).pack(tx)
    signed = bytearray(sensor)
    signed[2] = 1  # incompat flag: signed
    v1 = tx.hil_sensor_encode(8, *([0.5] * 13), 0x1FFF, 0).pack(tx, force_mavlink1=True)
    assert v1[0] == 0xFE
    for data in [bytes(bad_crc), heartbeat, good + heartbeat, sensor + sensor, bytes(signed), good[:-1], b"\xfd",
                 b"garbage", v1]:
        assert _scan(data, python)[0] == W.REFUSED, data[:12]


def test_hil_link_takes_the_scanned_set_as_pymavlink_would():
    import socket

    tx = new_codec(1, M.MAV_COMP_ID_IMU)
    sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim.bind(("127.0.0.1", 0))
    link = HilLink(sim.getsockname(), 1, M.MAV_COMP_ID_AUTOPILOT1)
    try:
        msgs = _hil_messages(tx)
        for m in msgs:
            m.time_usec = 4000
        data = b"".join(m.pack(tx) for m in msgs)
        ref = decode_datagram(new_codec(1, 1), data)[0]  # what pymavlink reads of it (float32 values)
        sim.sendto(data, link.sock.getsockname())
        for _ in range(200):
            link.receive()
            frame = link.poll()
            if frame is not None:
                break
        assert frame is not None and frame.time_usec == 4000 and not frame.stale
        odo = ref[3]
        assert tuple(frame.odometry) == (4000, *[v for f in _ODOM_HEAD
                                                 for v in (getattr(odo, f) if f == "q" else [getattr(odo, f)])])
        assert _same(frame.sensor.message(), ref[0])
        assert _same(link.latest_gps, ref[1]) and _same(link.latest_state_q, ref[2])
        assert link.bad_packets == 0
    finally:
        link.close()
        sim.close()


_DECODABLE = sorted(
    (cls for cls in mavutil.mavlink.mavlink_map.values() if "char" not in cls.fieldtypes), key=lambda c: c.id
)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_decode_frame_builds_what_pymavlink_decodes(data):
    """decode_frame (a GCS script's wanted messages, CRC checked by mavframes) against pymavlink's MAVLink.decode,
    the reference: for any char-free message type of the dialect the script's connection decodes with
    (pymavlink's current one), any payload bytes (NaNs, infinities, any integers) and any MAVLink 2 truncation of
    trailing zeros or unknown extension bytes, the same class, fields, header, msgbuf, _payload and CRC."""
    from quadsil_common.fastmav import crc16, decode_frame

    cls = data.draw(st.sampled_from(_DECODABLE))
    size = cls.unpacker.size
    payload = data.draw(st.binary(min_size=1, max_size=size + 4))  # shorter: truncated; longer: unknown extensions
    head = bytes((0xFD, len(payload), 0, 0, data.draw(st.integers(0, 255)), data.draw(st.integers(1, 255)),
                  data.draw(st.integers(0, 255)), cls.id & 0xFF, (cls.id >> 8) & 0xFF, cls.id >> 16))
    frame = head + payload
    frame += crc16(frame[1:] + bytes((cls.crc_extra,))).to_bytes(2, "little")
    ref = sys.modules[cls.__module__].MAVLink(None).decode(bytearray(frame))  # the class's own dialect's decoder
    got = decode_frame(MessageLayout(cls), frame)
    assert _same(got, ref)
    assert type(got.get_msgbuf()) is bytearray and got._payload == ref._payload and got.get_crc() == ref.get_crc()
    assert vars(got.get_header()) == vars(ref.get_header()) and got.get_signed() is ref.get_signed() is False
