"""GcsClient.decode: over UDP only the wanted message types are decoded, every valid frame is still counted and
written to the .tlog byte for byte, and bad input is counted as pymavlink counts it.

Oracles: pymavlink's own parser over each datagram (mavutil's dialect, as the client's connection;
quadsil_common.udp.decode_datagram) and a bitwise CRC-16/MCRF4XX written here from its definition
(reflected polynomial 0x8408, initial 0xFFFF), independent of fastcrc and of quadsil_common.mavcrc.
No processes; the socket test sends on 127.0.0.1."""

from __future__ import annotations

import socket
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_scripts.gcs_client import ALWAYS_DECODED, GcsClient, load_tlog
from quadsil_common.mav import mavutil
from quadsil_common.mavframes import crc_extras, field_offsets, frames, payload_u32, source_system
from quadsil_common.udp import decode_datagram

M = mavutil.mavlink  # the dialect pymavlink's connections (so GcsClient) decode with: 'all'
EXTRAS = crc_extras(M)
SETTINGS = dict(deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
KNOWN = sorted(M.mavlink_map)
UNKNOWN_ID = 0x7FFF  # not in the dialect (its highest id is below 13 000)
assert UNKNOWN_ID not in M.mavlink_map


def crc_mcrf4xx(data: bytes) -> int:
    crc = 0xFFFF
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ 0x8408 if crc & 1 else crc >> 1
    return crc


def frame(version: int, msgid: int, payload: bytes, seq: int, signature: bytes | None) -> bytes:
    """One frame built from the MAVLink framing rules (the CRC over everything after the magic, then crc_extra)."""
    extra = M.mavlink_map[msgid].crc_extra if msgid in M.mavlink_map else 0
    if version == 2:
        head = bytes([0xFD, len(payload), 1 if signature is not None else 0, 0, seq, 1, 1,
                      msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16])
    else:
        head = bytes([0xFE, len(payload), seq, 1, 1, msgid])
    body = head + payload
    crc = crc_mcrf4xx(body[1:] + bytes([extra]))
    return body + bytes([crc & 0xFF, crc >> 8]) + (signature or b"")


@st.composite
def frames_st(draw):
    version = draw(st.sampled_from((1, 2)))
    ids = [i for i in KNOWN if i < 256] if version == 1 else KNOWN
    msgid = draw(st.sampled_from(ids + [UNKNOWN_ID] if version == 2 else ids))
    payload = draw(st.binary(max_size=80))
    signature = draw(st.binary(min_size=13, max_size=13)) if version == 2 and draw(st.booleans()) else None
    return frame(version, msgid, payload, draw(st.integers(0, 255)), signature), msgid


@st.composite
def datagrams(draw):
    """(datagram, clean): 1-4 frames, then maybe one mutation (a flipped byte, a cut, garbage before/after)."""
    parts = draw(st.lists(frames_st(), min_size=1, max_size=4))
    data = b"".join(p for p, _ in parts)
    clean = all(msgid != UNKNOWN_ID for _, msgid in parts)
    kind = draw(st.sampled_from(("none", "flip", "cut", "prefix", "suffix")))
    if kind == "flip":
        i = draw(st.integers(0, len(data) - 1))
        data = data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    elif kind == "cut":
        data = data[:draw(st.integers(0, len(data) - 1))]
    elif kind in ("prefix", "suffix"):
        junk = draw(st.binary(min_size=1, max_size=20))
        data = junk + data if kind == "prefix" else data + junk
    return data, clean and kind == "none"


def pymavlink_parse(data: bytes):
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    return decode_datagram(parser, data)


@settings(max_examples=400, **SETTINGS)
@given(datagrams())
def test_frames_agree_with_pymavlink_whenever_they_accept_and_accept_every_clean_datagram(case):
    data, clean = case
    got = frames(data, EXTRAS)
    if clean:
        assert got is not None, "whole valid frames of known messages are never sent to pymavlink"
    if got is None:
        return
    msgs, bad = pymavlink_parse(data)
    assert bad == 0
    assert [bytes(m.get_msgbuf()) for m in msgs] == [data[a:b] for a, b, _ in got]
    assert [m.get_msgId() for m in msgs] == [msgid for *_, msgid in got]


def test_frames_refuse_what_pymavlink_must_judge():
    att = bytes(M.MAVLink_attitude_message(1, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0).pack(M.MAVLink(None, 1, 1)))
    assert frames(att, EXTRAS) == [(0, len(att), M.MAVLINK_MSG_ID_ATTITUDE)]
    assert frames(b"", EXTRAS) == []
    bad_crc = att[:-1] + bytes([att[-1] ^ 1])
    flag = att[:2] + b"\x02" + att[3:]  # an incompatibility flag other than signing
    for data in (bad_crc, att[:-1], att + b"\x00", b"\x00" + att, flag, frame(2, UNKNOWN_ID, b"x", 0, None)):
        assert frames(data, EXTRAS) is None, data


# --- the client: what it returns, counts and logs -------------------------------------------------------------


def vehicle_messages() -> list[bytes]:
    """One datagram per message, as the vehicle sends them, of six types (two of them ALWAYS_DECODED)."""
    mav = M.MAVLink(None, 1, 1)
    msgs = [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, M.MAV_STATE_STANDBY, 3),
        M.MAVLink_attitude_message(10, 0.1, 0.2, 0.3, 0.0, 0.0, 0.0),
        M.MAVLink_local_position_ned_message(10, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0),
        M.MAVLink_gps_raw_int_message(5, 3, 1, 2, 3, 100, 100, 0, 0, 10),
        M.MAVLink_statustext_message(M.MAV_SEVERITY_INFO, b"hello"),
        M.MAVLink_param_value_message(b"CTRL_TYPE", 0.0, M.MAV_PARAM_TYPE_INT32, 1, 0),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


@settings(max_examples=150, **SETTINGS)
@given(st.lists(st.one_of(datagrams().map(lambda c: c[0]), st.sampled_from(vehicle_messages()),
                          st.binary(max_size=40)), max_size=12),
       st.sets(st.sampled_from(("ATTITUDE", "LOCAL_POSITION_NED", "GPS_RAW_INT", "PARAM_VALUE", "SYS_STATUS"))))
def test_a_filtered_client_logs_what_pymavlink_would_and_returns_the_wanted_part(stream, wanted):
    """Against the unfiltered oracle (pymavlink over each datagram): the same messages logged in the same order,
    the same bad-frame count, and returned exactly those whose type is wanted or always decoded."""
    logged: list[bytes] = []
    with GcsClient("udpin:127.0.0.1:0") as gcs:
        gcs._log = lambda raw: (logged.append(bytes(raw)), None)[1]
        gcs.decode = wanted
        for data in stream:
            gcs._datagram(data)
        returned = [(m.get_type(), bytes(m.get_msgbuf())) for m, _later in gcs._ready]
        bad_packets = gcs.bad_packets
        # the oracle in the client's own dialect: whatever pymavlink's current one is (a test that opened a
        # connection with dialect="common" changes it for the process)
        parser = gcs._dialect.MAVLink(None)
        parser.robust_parsing = True
    expected, bad = [], 0
    for data in stream:
        msgs, b = decode_datagram(parser, data)
        expected += msgs
        bad += b
    assert logged == [bytes(m.get_msgbuf()) for m in expected]
    assert bad_packets == bad
    keep = set(wanted) | ALWAYS_DECODED
    assert returned == [(m.get_type(), bytes(m.get_msgbuf())) for m in expected if m.get_type() in keep]


def test_decode_names_must_be_message_types():
    with GcsClient("udpin:127.0.0.1:0") as gcs:
        with pytest.raises(ValueError, match="ATTITUDE_Q"):
            gcs.decode = {"ATTITUDE", "ATTITUDE_Q"}
        assert gcs.decode is None
        gcs.decode = {"ATTITUDE"}
        assert gcs.decode == {"ATTITUDE"} | ALWAYS_DECODED


def test_over_udp_recv_returns_the_wanted_types_wait_for_widens_and_the_tlog_has_everything(tmp_path):
    tlog = tmp_path / "f.tlog"
    sent = vehicle_messages()
    with GcsClient("udpin:127.0.0.1:0", tlog_path=tlog) as gcs:
        gcs.decode = {"ATTITUDE"}
        port = gcs.conn.port.getsockname()[1]
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
            tx.bind(("127.0.0.1", 0))
            for data in sent:
                tx.sendto(data, ("127.0.0.1", port))
            got = []
            deadline = time.monotonic() + 5.0
            while gcs.received < len(sent) and time.monotonic() < deadline:
                msg = gcs.recv(0.1)
                if msg is not None:
                    got.append(msg.get_type())
            assert got == ["HEARTBEAT", "ATTITUDE", "STATUSTEXT"]
            assert gcs.conn.clients == {tx.getsockname()}, "a udpin client answers whoever sent (pymavlink's rule)"
            assert gcs.statustexts == [(M.MAV_SEVERITY_INFO, "hello")]
            tx.sendto(sent[5], ("127.0.0.1", port))  # PARAM_VALUE: not decoded, except while a wait asks for it
            msg = gcs.wait_for(lambda m: True, 5.0, "PARAM_VALUE", types=("PARAM_VALUE",))
            assert msg.param_id == "CTRL_TYPE" and gcs.decode == {"ATTITUDE"} | ALWAYS_DECODED
    assert [bytes(m.get_msgbuf()) for m in load_tlog(tlog)] == sent + [sent[5]]


# --- the vehicle's clock from frames left undecoded -------------------------------------------------------------

BOOT_MS_AT = field_offsets("time_boot_ms", M)
TIMED = sorted(BOOT_MS_AT)


@settings(max_examples=300, **SETTINGS)
@given(st.sampled_from(TIMED), st.binary(max_size=80), st.sampled_from((1, 2)))
def test_time_boot_ms_read_in_place_is_what_pymavlink_decodes(msgid, payload, version):
    """Any payload length (MAVLink 2 truncation: missing bytes are zeros), v1 where the id fits a byte."""
    if version == 1 and msgid > 255:
        version = 2
    data = frame(version, msgid, payload, 0, None)
    (msg,), bad = pymavlink_parse(data)
    assert bad == 0
    assert payload_u32(data, 0, BOOT_MS_AT[msgid]) == msg.time_boot_ms
    assert source_system(data, 0) == msg.get_srcSystem() == 1


def test_field_offsets_know_the_streams_a_flight_reads():
    for name in ("ATTITUDE", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE_QUATERNION", "SYSTEM_TIME"):
        assert getattr(M, f"MAVLINK_MSG_ID_{name}") in BOOT_MS_AT, name
    assert M.MAVLINK_MSG_ID_VFR_HUD not in BOOT_MS_AT  # no time_boot_ms field
    assert BOOT_MS_AT[M.MAVLINK_MSG_ID_SYSTEM_TIME] == 8  # after time_unix_usec (uint64): wire order by size


@settings(max_examples=150, **SETTINGS)
@given(st.lists(st.lists(st.tuples(st.sampled_from(TIMED + [M.MAVLINK_MSG_ID_VFR_HUD]), st.integers(0, 2**32 - 1),
                                   st.sampled_from((1, 2))), min_size=1, max_size=3), max_size=10),
       st.sets(st.sampled_from(("ATTITUDE", "LOCAL_POSITION_NED", "VFR_HUD", "MISSION_CURRENT"))))
def test_a_listener_sees_the_same_vehicle_clock_whatever_is_decoded(datagram_specs, wanted):
    """Datagrams of 1-3 frames (systems 1 and 2; target 1) carrying time_boot_ms values: at every message the
    filtered client returns, and at the end, its last_boot_ms is the unfiltered client's at that message."""
    mav1, mav2 = M.MAVLink(None, 1, 1), M.MAVLink(None, 2, 1)
    stream = []
    for spec in datagram_specs:
        parts = []
        for msgid, t, sysid in spec:
            cls = M.mavlink_map[msgid]
            args = [0] * len(cls.fieldnames)
            if "time_boot_ms" in cls.fieldnames:
                args[cls.fieldnames.index("time_boot_ms")] = t
            for i, name in enumerate(cls.fieldnames):  # arrays and strings: their empty value
                n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
                if n and cls.fieldtypes[i] != "char":
                    args[i] = [0] * n
                elif cls.fieldtypes[i] == "char":
                    args[i] = b""
            parts.append(bytes(cls(*args).pack(mav1 if sysid == 1 else mav2)))
        stream.append(b"".join(parts))

    def trace(decode):
        seen = []
        with GcsClient("udpin:127.0.0.1:0", target_system=1) as gcs:
            gcs.decode = decode
            gcs.listeners.append(lambda m: seen.append((bytes(m.get_msgbuf()), gcs.last_boot_ms)))
            for data in stream:
                gcs._datagram(data)
                while gcs._ready:  # what recv() does with each queued message
                    gcs._deliver(*gcs._ready.popleft())
            return seen, gcs.last_boot_ms

    full, full_end = trace(None)
    part, part_end = trace(wanted)
    keep = {bytes(raw) for raw, _ in part}
    assert part == [(raw, t) for raw, t in full if raw in keep]
    assert part_end == full_end


def test_narrowing_decode_keeps_the_clock_of_the_messages_it_drops():
    """LOCAL_POSITION_NED (t = 100 ms), ATTITUDE (200 ms), GLOBAL_POSITION_INT (300 ms) in one datagram while the
    first two are decoded (the third's clock rides on ATTITUDE); then decode narrows to LOCAL_POSITION_NED:
    ATTITUDE is dropped, but once LOCAL_POSITION_NED is delivered the vehicle's clock reads 300 ms, as it would
    have without the narrowing."""
    mav = M.MAVLink(None, 1, 1)
    data = b"".join(bytes(m.pack(mav)) for m in (
        M.MAVLink_local_position_ned_message(100, 0, 0, 0, 0, 0, 0),
        M.MAVLink_attitude_message(200, 0, 0, 0, 0, 0, 0),
        M.MAVLink_global_position_int_message(300, 0, 0, 0, 0, 0, 0, 0, 0),
    ))
    with GcsClient("udpin:127.0.0.1:0", target_system=1) as gcs:
        seen = []
        gcs.listeners.append(lambda m: seen.append((m.get_type(), gcs.last_boot_ms)))
        gcs.decode = {"LOCAL_POSITION_NED", "ATTITUDE"}
        gcs._datagram(data)
        gcs.decode = {"LOCAL_POSITION_NED"}
        while gcs._ready:
            gcs._deliver(*gcs._ready.popleft())
        assert seen == [("LOCAL_POSITION_NED", 100)]
        assert gcs.last_boot_ms == 300
