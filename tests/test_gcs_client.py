"""gcs_scripts.gcs_client against a scripted fake vehicle (a thread on loopback), and the pure parts of
gcs_scripts.fly_rectangle (legs window, metrics, quaternions) against hand-computed oracles. No processes."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from autopilot.mission.files import rectangle_mission
from gcs_scripts import fly_rectangle
from gcs_scripts.fly_rectangle import FlightRecord, compute_metrics, legs_window
from gcs_scripts.gcs_client import (
    INT32,
    REAL32,
    CommandFailed,
    GcsClient,
    GcsError,
    GcsTimeout,
    ParamError,
    VehicleLost,
    decode_param,
    encode_param,
    load_tlog,
    px4_custom_mode,
)
from quadsil_common.mav import mavlink, mavutil
from quadsil_common.metrics import euler_from_quaternion

M = mavlink
SYSID = 7


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeVehicle:
    """A compid-1 PX4 quadrotor: HEARTBEAT every 50 ms, answers with ``handler(msg) -> [msgs]``."""

    def __init__(self, gcs_port: int, handler=None, heartbeat=True):
        self.conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{gcs_port}", source_system=SYSID,
                                               source_component=M.MAV_COMP_ID_AUTOPILOT1)
        self.handler = handler or (lambda msg: [])
        self.received: list = []
        self.heartbeat = heartbeat
        self.armed = False
        self.custom_mode = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(2.0)
        self.conn.close()

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.heartbeat and now >= next_hb:
                next_hb = now + 0.05
                base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                if self.armed:
                    base |= M.MAV_MODE_FLAG_SAFETY_ARMED
                self.conn.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                             self.custom_mode, M.MAV_STATE_STANDBY)
            msg = self.conn.recv_match(blocking=True, timeout=0.02)
            if msg is None or msg.get_type() in ("BAD_DATA", "HEARTBEAT"):
                continue
            self.received.append(msg)
            for out in self.handler(msg):
                self.send(out)


def of_type(msgs, mtype):
    return [m for m in msgs if m.get_type() == mtype]


@pytest.fixture
def port():
    return free_udp_port()


def ack(msg, result):
    return M.MAVLink_command_ack_message(command=msg.command, result=result, progress=255, result_param2=0,
                                        target_system=msg.get_srcSystem(),
                                        target_component=msg.get_srcComponent())


def test_the_udp_socket_asks_for_a_receive_buffer_of_about_a_second_of_streams():
    """The kernel doubles what it is asked (bookkeeping) and caps it at net.core.rmem_max: the buffer is at least
    min(RECV_BUFFER_BYTES, rmem_max); the default held 256 small datagrams here, ~46 ms of the API link at 20x."""
    from pathlib import Path

    from gcs_scripts.gcs_client import RECV_BUFFER_BYTES

    rmem_max = int(Path("/proc/sys/net/core/rmem_max").read_text())
    with GcsClient("udpin:127.0.0.1:0") as gcs:
        got = gcs.conn.port.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
    assert got >= min(RECV_BUFFER_BYTES, rmem_max), (got, rmem_max)


def test_connect_locks_onto_the_compid1_vehicle_and_records_a_tlog(port, tmp_path):
    tlog = tmp_path / "t.tlog"
    with GcsClient(f"udpin:127.0.0.1:{port}", tlog_path=tlog) as gcs:
        other = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=200, source_component=1)
        other.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)  # another GCS: ignored
        gimbal = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=201,
                                            source_component=M.MAV_COMP_ID_GIMBAL)
        gimbal.mav.heartbeat_send(M.MAV_TYPE_GIMBAL, M.MAV_AUTOPILOT_PX4, 0, 0, 0)  # not compid 1: ignored
        with FakeVehicle(port):
            hb = gcs.connect(5.0)
            gcs.pump(0.3)
        other.close()
        gimbal.close()
        assert gcs.target_system == SYSID and hb.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1
        received = gcs.received
    msgs = load_tlog(tlog)
    assert len(msgs) == received
    assert {m.get_srcSystem() for m in of_type(msgs, "HEARTBEAT")} >= {SYSID, 200, 201}


def test_mission_upload_answers_request_and_request_int_and_re_requests(port):
    """Silent on the first COUNT (the client re-sends it), item 0 by MISSION_REQUEST (deprecated), item 1
    asked twice (a duplicate is answered again), item 2 by MISSION_REQUEST_INT, then ACCEPTED."""
    items = rectangle_mission("case1", 4.0, 2.0, 1.0)[:3]
    counts = []
    script = [("MISSION_REQUEST", 0), ("MISSION_REQUEST_INT", 1), ("MISSION_REQUEST_INT", 1),
              ("MISSION_REQUEST_INT", 2)]

    def request(kind, seq):
        cls = M.MAVLink_mission_request_message if kind == "MISSION_REQUEST" else \
            M.MAVLink_mission_request_int_message
        return cls(target_system=255, target_component=190, seq=seq, mission_type=M.MAV_MISSION_TYPE_MISSION)

    def handler(msg):
        if msg.get_type() == "MISSION_COUNT":
            counts.append(msg.count)
            return [] if len(counts) == 1 else [request(*script.pop(0))]
        if msg.get_type() == "MISSION_ITEM_INT":
            if script:
                return [request(*script.pop(0))]
            return [M.MAVLink_mission_ack_message(target_system=255, target_component=190,
                                                  type=M.MAV_MISSION_ACCEPTED,
                                                  mission_type=M.MAV_MISSION_TYPE_MISSION)]
        return []

    with GcsClient(f"udpin:127.0.0.1:{port}") as gcs, FakeVehicle(port, handler) as fake:
        gcs.connect(5.0)
        assert gcs.upload_mission(items) == M.MAV_MISSION_ACCEPTED
        sent = of_type(fake.received, "MISSION_ITEM_INT")
    assert counts == [3, 3]
    assert [m.seq for m in sent] == [0, 1, 1, 2]
    for m in sent:  # returned as built, field for field
        item = items[m.seq]
        assert (m.frame, m.command, m.x, m.y, m.mission_type) == (item.frame, item.command, item.x, item.y,
                                                                   M.MAV_MISSION_TYPE_MISSION)
        assert m.target_system == SYSID and m.target_component == M.MAV_COMP_ID_AUTOPILOT1


def test_mission_upload_returns_the_rejection_code(port):
    items = rectangle_mission("case1", 4.0, 2.0, 1.0)

    def handler(msg):
        if msg.get_type() == "MISSION_COUNT":
            return [M.MAVLink_mission_request_int_message(255, 190, 0, M.MAV_MISSION_TYPE_MISSION)]
        if msg.get_type() == "MISSION_ITEM_INT":
            return [M.MAVLink_mission_ack_message(255, 190, M.MAV_MISSION_UNSUPPORTED_FRAME,
                                                  M.MAV_MISSION_TYPE_MISSION)]
        return []

    with GcsClient(f"udpin:127.0.0.1:{port}") as gcs, FakeVehicle(port, handler):
        gcs.connect(5.0)
        assert gcs.upload_mission(items) == M.MAV_MISSION_UNSUPPORTED_FRAME


def test_command_is_retransmitted_until_acked_and_refusals_carry_the_statustext(port):
    def handler(msg):
        if msg.get_type() != "COMMAND_LONG":
            return []
        if msg.command == M.MAV_CMD_MISSION_START:
            return [] if msg.confirmation == 0 else [ack(msg, M.MAV_RESULT_ACCEPTED)]  # first copy "lost"
        if msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return [ack(msg, M.MAV_RESULT_DENIED),
                    M.MAVLink_statustext_message(M.MAV_SEVERITY_CRITICAL, b"Arming denied: no GPS fix")]
        return [ack(msg, M.MAV_RESULT_UNSUPPORTED)]

    with GcsClient(f"udpin:127.0.0.1:{port}") as gcs, FakeVehicle(port, handler) as fake:
        gcs.connect(5.0)
        assert gcs.command(M.MAV_CMD_MISSION_START, 0, 0, timeout_s=0.3) == M.MAV_RESULT_ACCEPTED
        with pytest.raises(CommandFailed, match="MAV_RESULT_DENIED.*Arming denied: no GPS fix") as err:
            gcs.arm()
        assert err.value.result == M.MAV_RESULT_DENIED
        assert gcs.command(M.MAV_CMD_DO_SET_SERVO, check=False) == M.MAV_RESULT_UNSUPPORTED
        starts = [m for m in of_type(fake.received, "COMMAND_LONG") if m.command == M.MAV_CMD_MISSION_START]
    assert [m.confirmation for m in starts] == [0, 1]


def test_set_mode_px4_style_waits_for_the_heartbeat(port):
    seen = []

    def handler(msg):
        if msg.get_type() == "COMMAND_LONG" and msg.command == M.MAV_CMD_DO_SET_MODE:
            seen.append((msg.param1, msg.param2, msg.param3))
            fake.custom_mode = px4_custom_mode(int(msg.param2), int(msg.param3))
            return [ack(msg, M.MAV_RESULT_ACCEPTED)]
        return []

    with GcsClient(f"udpin:127.0.0.1:{port}") as gcs, FakeVehicle(port, handler) as fake:
        gcs.connect(5.0)
        gcs.set_mode("MISSION")
        assert gcs.mode_name == "MISSION"
    assert seen == [(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mavutil.PX4_CUSTOM_MAIN_MODE_AUTO,
                     mavutil.PX4_CUSTOM_SUB_MODE_AUTO_MISSION)]
    assert px4_custom_mode(4, 4) == 67371008  # AUTO.MISSION (docs/mavlink.md, "PX4 custom modes")


def test_command_without_ack_times_out_with_the_command_name(port):
    with GcsClient(f"udpin:127.0.0.1:{port}") as gcs, FakeVehicle(port):
        gcs.connect(5.0)
        with pytest.raises(GcsTimeout, match="NAV_LAND after 2 attempts"):
            gcs.command(M.MAV_CMD_NAV_LAND, timeout_s=0.2, retries=1)


def test_param_set_checks_the_echo(port):
    store = {"CTRL_TYPE": (0.0, INT32), "MPC_XY_CRUISE": (0.5, REAL32)}

    def handler(msg):
        if msg.get_type() != "PARAM_SET":
            return []
        name = msg.param_id
        _old, ptype = store[name]
        value = decode_param(msg.param_value, msg.param_type)
        if name == "MPC_XY_CRUISE" and value > 10:  # refused: the old value comes back
            value = store[name][0]
        store[name] = (value, ptype)
        return [M.MAVLink_param_value_message(param_id=name.encode(), param_value=encode_param(value, ptype),
                                              param_type=ptype, param_count=len(store), param_index=0)]

    with GcsClient(f"udpin:127.0.0.1:{port}") as gcs, FakeVehicle(port, handler):
        gcs.connect(5.0)
        assert gcs.param_set("CTRL_TYPE", 2, INT32) == 2.0
        assert gcs.param_set("MPC_XY_CRUISE", 1.5, REAL32) == 1.5
        with pytest.raises(ParamError, match="vehicle kept 1.5"):
            gcs.param_set("MPC_XY_CRUISE", 50.0, REAL32)
    assert store["CTRL_TYPE"] == (2.0, INT32)


def test_int32_params_are_encoded_bytewise():
    assert decode_param(encode_param(2, INT32), INT32) == 2.0
    assert encode_param(1, INT32) != 1.0  # bit pattern of int 1, not the float 1.0 (PX4 byte-wise)
    assert decode_param(encode_param(0.25, REAL32), REAL32) == 0.25


def test_silent_vehicle_is_reported_lost(port):
    with GcsClient(f"udpin:127.0.0.1:{port}", lost_after_s=0.5) as gcs:
        with FakeVehicle(port):
            gcs.connect(5.0)
        with pytest.raises(VehicleLost, match=f"no HEARTBEAT from system {SYSID}"):
            gcs.wait_for(lambda m: False, 5.0, "nothing")


# --- fly_rectangle's pure parts -----------------------------------------------------------------------------


def test_legs_window_runs_from_the_first_corner_to_the_last():
    items = rectangle_mission("case2", 20.0)  # speed, takeoff, 4 corners, land
    reached = {0: 100, 1: 1000, 2: 2000, 3: 3000, 4: 4000, 5: 5000, 6: 6000}
    assert legs_window(items, reached) == (1000, 5000)  # takeoff point (leg 1 starts) .. the 4th corner
    assert legs_window(items, {0: 100, 1: 1000}) is None


def test_metrics_over_the_window_against_an_oracle():
    """Position = reference + 0.1 m north inside the window, 5 m off outside it: rms = max = 0.1 m; the
    reference is sent at half the rate and interpolated; energy = 100 W over 2 s."""
    rec = FlightRecord(sysid=1)
    for t in range(0, 4001, 20):
        ref = (t / 1000.0, 0.0, -2.0)
        off = 0.1 if 1000 <= t <= 3000 else 5.0
        rec.position.append((t, ref[0] + off, ref[1], ref[2]))
        if t % 40 == 0:
            rec.target.append((t, *ref, 0.0))
        rec.power.append((t, 100.0))
    m, att_ok, energy_ok = compute_metrics(rec, (1000, 3000))
    assert m.rms_pos_err_m == pytest.approx(0.1, abs=1e-9)
    assert m.max_pos_err_m == pytest.approx(0.1, abs=1e-9)
    assert m.samples == 101
    assert not att_ok and math.isnan(m.rms_att_err_deg)
    assert energy_ok and m.energy_j == pytest.approx(200.0)


def test_attitude_error_against_attitude_target():
    rec = FlightRecord(sysid=1)
    for t in range(0, 2001, 40):
        rec.position.append((t, 0.0, 0.0, -1.0))
        rec.target.append((t, 0.0, 0.0, -1.0, 0.0))
        rec.attitude.append((t, math.radians(3.0), 0.0, math.radians(179.0)))
        rec.attitude.append((t + 20, math.radians(3.0), 0.0, math.radians(179.0)))  # twice the rate
        rec.attitude_target.append((t, 0.0, math.radians(4.0), math.radians(-179.0)))  # yaw wraps: 2 deg
    m, att_ok, _ = compute_metrics(rec, (0, 2000))
    assert att_ok
    assert m.rms_att_err_deg == pytest.approx(math.sqrt(9 + 16 + 4), rel=1e-6)


def test_attitude_pairs_by_time_boot_ms_when_the_vehicle_aligns_its_streams():
    """Targets of the same control step are paired exactly; attitude samples between targets are not used
    (a zero-order hold would compare them with a stale Θ_d)."""
    att = np.array([(t, math.radians(1.0 if t % 40 == 0 else 30.0), 0.0, 0.0) for t in range(0, 2001, 20)])
    att_d = np.array([(t, 0.0, 0.0, 0.0) for t in range(0, 2001, 40)])
    a, d = fly_rectangle.paired_attitude(att, att_d)
    assert np.array_equal(a[:, 0], d[:, 0]) and len(a) == len(att_d)
    rec = FlightRecord(sysid=1)
    rec.position = [(t, 0.0, 0.0, -1.0) for t in range(0, 2001, 40)]
    rec.target = [(t, 0.0, 0.0, -1.0, 0.0) for t in range(0, 2001, 40)]
    rec.attitude, rec.attitude_target = [tuple(r) for r in att], [tuple(r) for r in att_d]
    m, att_ok, _ = compute_metrics(rec, (0, 2000))
    assert att_ok and m.rms_att_err_deg == pytest.approx(1.0, rel=1e-9)


@pytest.mark.parametrize("euler", [(0.1, -0.2, 0.3), (-0.5, 0.4, -3.0), (0.0, 0.0, 0.0)])
def test_euler_from_quaternion_inverts_zyx(euler):
    r, p, y = euler
    cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2),
                              math.cos(y / 2), math.sin(y / 2))
    q = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy)
    assert np.allclose(euler_from_quaternion(q), euler, atol=1e-12)



def test_fly_without_a_vehicle_says_so(port, tmp_path):
    with pytest.raises(GcsError, match=f"no HEARTBEAT from any vehicle .* on udpin:127.0.0.1:{port}"):
        fly_rectangle.fly(f"udpin:127.0.0.1:{port}", tlog_path=tmp_path / "none.tlog", connect_timeout_s=0.5,
                          out=lambda s: None)


def test_fly_cli_rejects_nonsense_sizes(capsys):
    assert fly_rectangle.main(["--size", "-4"]) == 2
    assert "must be > 0" in capsys.readouterr().err


def test_fly_cli_reports_a_taken_port(capsys):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert fly_rectangle.main(["--connect", f"udpin:127.0.0.1:{port}"]) == 1
    assert f"cannot open udpin:127.0.0.1:{port}: Address already in use" in capsys.readouterr().err


@settings(max_examples=300, deadline=None)
@given(q=st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda v: sum(c * c for c in v) > 1e-6),
       lock=st.booleans())
def test_one_quaternion_euler_equals_the_vectorized_one(q, lock):
    """FlightRecord converts each ATTITUDE_TARGET with euler_of_quaternion (floats); the oracle is the vectorized
    euler_from_quaternion the metrics and reports use, on any unit quaternion, also at gimbal lock (θ = ±90°,
    where rounding puts |2(wy − zx)| above 1 and both clip)."""
    from quadsil_common.metrics import euler_of_quaternion

    n = math.sqrt(sum(c * c for c in q))
    w, x, y, z = (c / n for c in q)
    if lock:  # roll φ, pitch ±90°, yaw ψ (ZYX): 2(wy − zx) = ±1 up to rounding
        hr, hp, hy = math.atan2(x, w) / 2, math.copysign(math.pi / 4, y), math.atan2(z, y) / 2
        cr, sr, cp, sp, cy, sy = math.cos(hr), math.sin(hr), math.cos(hp), math.sin(hp), math.cos(hy), math.sin(hy)
        w, x = cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy
        y, z = cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy
        assert abs(abs(2 * (w * y - z * x)) - 1) < 1e-12
    want = euler_from_quaternion([w, x, y, z])[0]
    got = euler_of_quaternion(w, x, y, z)
    assert np.allclose(got, want, rtol=0, atol=1e-12) and all(type(v) is float for v in got)
