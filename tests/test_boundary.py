"""The MAVLink boundary (issue 10): every reproduction of a crash or a wrong reading is a regression test here.

An in-process vehicle (``autopilot.runtime.Vehicle`` on free 127.0.0.1 ports, no simulator: its control steps are
fed by hand) receives the hostile-but-valid input and must answer DENIED (or clamp, where docs/security.md says so),
count nothing as an internal error, and keep its streams packable.
"""

from __future__ import annotations

import math
import socket
import struct
import time

import numpy as np
import pytest
from conftest import LOCALHOST

from autopilot import params as P
from autopilot.commander import Mode
from autopilot.control.types import Command, measurement
from autopilot.flight import Flight
from autopilot.hil_link import Odometry, SensorFrame
from autopilot.mission.plan import Plans
from autopilot.outbox import Outbox
from autopilot.runtime import Config, Vehicle
from autopilot.service_view import ServiceView
from autopilot.services import streams
from autopilot.setpoints.offboard import decode_position_target
from autopilot.state_source import measurement_of_wire
from quadsil_common.geo import Origin
from quadsil_common.mav import mavlink, new_codec

M = mavlink
PERIOD_USEC = 4000
GCS_SYSID = 255


class InProcess:
    """A Vehicle whose simulator is this test: ``steps(n)`` feeds it ODOMETRY at rest; a GCS socket talks to it."""

    def __init__(self):
        self.sim_end = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim_end.bind((LOCALHOST, 0))
        self.gcs_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs_sock.bind((LOCALHOST, 0))
        self.gcs_sock.settimeout(0.2)
        self.v = Vehicle(Config(hil_addr=self.sim_end.getsockname(), gcs_bind=(LOCALHOST, 0),
                                api_bind=(LOCALHOST, 0), gcs_remotes=[], api_remotes=[]))
        self.tx = new_codec(GCS_SYSID, 190)
        self.rx = new_codec(GCS_SYSID, 190)
        self.k = 0

    def steps(self, n: int, q=(1.0, 0.0, 0.0, 0.0), v_ned=(0.0, 0.0, 0.0)) -> None:
        for _ in range(n):
            t = self.k * PERIOD_USEC
            odo = Odometry((t, 0.0, 0.0, 0.0, *q, *v_ned, 0.0, 0.0, 0.0))
            self.v.control_step(SensorFrame(t, None, odo), time.monotonic())
            self.v.service(time.monotonic())
            self.v.out.flush()
            self.k += 1

    def send(self, msg) -> None:
        """``msg`` from the GCS socket's address, as the link would hand it to the dispatcher."""
        self.v.router.dispatch(msg, self.v.links[0], self.gcs_sock.getsockname(), time.monotonic())
        self.v.service(time.monotonic())
        self.v.out.flush()

    def replies(self, duration_s: float = 0.05) -> list:
        out, end = [], time.monotonic() + duration_s
        while time.monotonic() < end:
            try:
                data = self.gcs_sock.recv(65535)
            except TimeoutError:
                break
            out += [m for m in self.rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]
        return out

    def command(self, cmd: int, *params: float) -> tuple[int, list]:
        """COMMAND_LONG ``cmd``: (the one ACK's result, every reply that came with it)."""
        p = list(params) + [0.0] * (7 - len(params))
        self.send(self.tx.command_long_encode(1, 1, cmd, 0, *p))
        got = self.replies()
        acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert len(acks) == 1, got
        return acks[0].result, got

    def gcs_heartbeat(self) -> None:
        self.send(self.tx.heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0))

    def close(self) -> None:
        self.v.close()
        self.sim_end.close()
        self.gcs_sock.close()

    def assert_healthy(self) -> None:
        assert self.v.errors == 0 and self.v.router.errors == 0 and self.v.commands.failures == 0
        assert self.v.out.pack_failures == {} and self.v.out.pack_bugs == {}


@pytest.fixture
def ip():
    vehicle = InProcess()
    vehicle.steps(5)
    try:
        yield vehicle
    finally:
        vehicle.close()


def test_set_home_at_3000_km_is_denied_and_the_vehicle_keeps_streaming(ip):
    # Reproduction: answered ACCEPTED, then HOME_POSITION's int32 altitude (mm) could not be packed: the process died.
    result, _ = ip.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 47.397742, 8.545594, 3_000_000.0)
    assert result == M.MAV_RESULT_DENIED
    result, got = ip.command(M.MAV_CMD_GET_HOME_POSITION)
    assert result == M.MAV_RESULT_ACCEPTED and any(m.get_type() == "HOME_POSITION" for m in got)
    ok, _ = ip.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, 47.397742, 8.545594, 600.0)
    assert ok == M.MAV_RESULT_ACCEPTED, "a home inside the bounds is still taken"
    ip.steps(50)
    ip.assert_healthy()


def test_message_interval_beyond_int32_is_denied_and_get_answers(ip):
    # Reproduction: SET_MESSAGE_INTERVAL 1e10 us was stored; every GET_MESSAGE_INTERVAL then failed to pack.
    result, _ = ip.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 1e10)
    assert result == M.MAV_RESULT_DENIED
    result, got = ip.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE)
    intervals = [m for m in got if m.get_type() == "MESSAGE_INTERVAL"]
    assert result == M.MAV_RESULT_ACCEPTED and len(intervals) == 1
    assert intervals[0].interval_us != int(1e10) % 2**32, "the refused interval was not stored"
    for bad in (math.nan, math.inf, -2.0):
        assert ip.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, bad)[0] == M.MAV_RESULT_DENIED
    assert ip.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, math.inf)[0] == M.MAV_RESULT_DENIED
    ip.assert_healthy()


def test_reposition_yaw_is_read_in_degrees():
    """DO_REPOSITION param4 is degrees (MAVLink common.xml): 90 must reach the navigator as π/2, not 90 rad."""
    from autopilot.services.commands import CommandService

    seen = {}

    class FakeFlight:
        origin = Origin()

        def here(self):
            return np.array([0.0, 0.0, -5.0])

        def home_amsl_m(self):
            return Origin().alt_amsl_m

        def reposition(self, now_s, target, speed, yaw_rad):  # noqa: ARG002
            seen["yaw"] = yaw_rad
            from autopilot.commander import ACCEPTED

            return ACCEPTED

    svc = CommandService(None, FakeFlight, None, None, None, None, 1, 1)
    tx = new_codec(GCS_SYSID, 190)
    from autopilot.services.commands import _ctx

    msg = tx.command_long_encode(1, 1, M.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 90.0, math.nan, math.nan, math.nan)

    class View:
        sim_time_s = 0.0

    svc.view = View()
    assert svc.reposition(_ctx(msg, None, None)).ok
    assert seen["yaw"] == pytest.approx(math.pi / 2, abs=1e-12)
    bad = tx.command_long_encode(1, 1, M.MAV_CMD_DO_REPOSITION, 0, -1, 1, 0, 1e6, math.nan, math.nan, math.nan)
    d = svc.reposition(_ctx(bad, None, None))
    assert d.result == M.MAV_RESULT_DENIED and "yaw" in d.reason


def test_flight_reposition_yaw_reaches_the_reference():
    """End to end in the flight: a reposition with yaw π/2 ends with ψ_d = π/2 (heading 90°)."""
    from test_autopilot_flight import Sim

    s = Sim()
    s.step(2)
    s.f.takeoff(s.t, Origin().alt_amsl_m + 3.0)
    s.f.arm(s.t)
    assert s.run_until(lambda: s.c.mode is Mode.HOLD, 20.0)
    assert s.f.reposition(s.t, (3.0, 0.0, -3.0), 2.0, math.radians(90.0)).ok
    s.step(int(10.0 / 0.004))
    assert s.f.ref.psi_rad == pytest.approx(math.pi / 2, abs=1e-9)


def test_zero_quaternion_odometry_is_no_state_not_a_crash(ip):
    # Reproduction: the jitted state source divided by the quaternion's norm, 0.
    m = measurement_of_wire((0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert np.isnan(m.euler_rad).any() and np.isfinite(m.p_ned_m).all(), "NaN angles: an invalid measurement"
    n = measurement_of_wire((0.0, 0.0, 0.0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    assert np.isnan(n.euler_rad).any()
    ip.steps(3, q=(0.0, 0.0, 0.0, 0.0))
    assert not ip.v.flight.snap.valid, "the step's state is invalid, not a crash"
    ip.steps(3)
    assert ip.v.flight.snap.valid
    ip.assert_healthy()


def test_global_position_int_clamps_speeds_beyond_int16(ip):
    # Reproduction: |v| > 327.67 m/s overflowed GLOBAL_POSITION_INT's int16 cm/s fields.
    ip.steps(2, v_ned=(400.0, -400.0, 500.0))  # within the state bound (|v| < 1000 m/s), beyond int16 cm/s
    view = ServiceView(ip.v)
    msg = streams.global_position_int(view)
    assert (msg.vx, msg.vy, msg.vz) == (32767, -32768, 32767)
    msg.pack(new_codec(1, 1))
    ip.v.out.flush()
    ip.assert_healthy()


@pytest.mark.parametrize(
    "field, value",
    [("yaw", math.inf), ("yaw", math.nan), ("yaw", 100.0), ("yaw_rate", 1e3), ("yaw_rate", -math.inf),
     ("x", 1e9), ("z", math.nan)],
)
def test_offboard_setpoints_outside_the_bounds_are_refused(field, value):
    tx = new_codec(GCS_SYSID, 190)
    base = dict(x=1.0, y=0.0, z=-2.0, vx=0.0, vy=0.0, vz=0.0, afx=0.0, afy=0.0, afz=0.0, yaw=0.0, yaw_rate=0.0)
    base[field] = value
    mask = 0b1_1111_1000  # position, yaw and yaw rate used; velocity and acceleration ignored
    msg = tx.set_position_target_local_ned_encode(0, 1, 1, M.MAV_FRAME_LOCAL_NED, mask, **base)
    why = decode_position_target(msg, 0.0)
    assert isinstance(why, str) and ("offboard " + field.replace("_", " ")) in why, why


class NanAfter:
    """A controller that commands 0.45 on every motor, then NaN from its ``bad_from``-th step on."""

    bad_from = 40

    def __init__(self, kind, gains, dt_s):
        self.n, self.resets = 0, []

    def reset(self, meas=None, ref=None, rotor_rad_s=None):
        self.resets.append(rotor_rad_s)

    def step(self, meas, ref):
        self.n += 1
        cmd = np.full(4, math.nan if self.n >= self.bad_from else 0.45)
        return Command(cmd, 8.3, np.zeros(3), np.zeros(3))

    def internals(self):
        return {}


def test_non_finite_controller_output_keeps_the_last_command_resets_and_holds():
    store = P.ParamStore(P.default_table())
    f = Flight(store, 0.004, Origin(), Plans(), controller_factory=NanAfter)
    f.commander.set_sim_link(True)
    p = np.zeros(3)
    cmds = []
    for k in range(60):
        t = k * 0.004
        cmds.append(f.step(t, measurement(p, np.zeros(3), np.zeros(3), np.zeros(3)), wall_s=t).copy())
        if k == 2:
            assert f.takeoff(t).ok and f.arm(t).ok
        if f.active:
            p = np.array(f.ref.p_ned_m)
    assert all(np.isfinite(c).all() and ((c >= 0) & (c <= 1)).all() for c in cmds), "never a NaN to the motors"
    first_bad = next(k for k, c in enumerate(cmds) if f.controller_faults and k > 3 and np.all(c == 0.45))
    assert first_bad > 0 and f.controller_faults >= 1
    assert len(f.controller.resets) >= 2, "reset on the fault (besides the reset at the climb)"
    assert f.commander.mode in (Mode.HOLD, Mode.LAND)
    texts = [t for _, t in f.commander.drain_outbox()]
    assert any("Controller output invalid" in t for t in texts), texts


class BrokenLink:
    name = "gcs"

    def __init__(self):
        self.sent = []

    def send(self, msg, addr):
        if msg.get_type() == "HOME_POSITION":
            raise struct.error("'i' format requires -2147483648 <= number <= 2147483647")
        self.sent.append(msg.get_type())

    def send_wire(self, cls, values, to=None):
        raise OverflowError("int too large")


def test_a_message_that_cannot_be_packed_is_counted_and_reported_once():
    link = BrokenLink()
    out = Outbox([link])
    home = M.MAVLink_home_position_message(0, 0, 0, 0, 0, 0, [1, 0, 0, 0], 0, 0, 0)
    for _ in range(3):
        out.send(home, link, None)
        out.queue_telemetry(link, (M.MAVLink_attitude_message, (0,) * 7))
        out.flush()
    assert out.pack_failures == {"HOME_POSITION": 3, "ATTITUDE": 3}
    assert link.sent.count("STATUSTEXT") == 2, "one report per message type"


class BuggyLink(BrokenLink):
    def send_wire(self, cls, values, to=None):
        raise TypeError("required argument is not a float")  # what struct says of a None field


def test_a_field_of_the_wrong_type_is_reported_as_a_bug_not_as_a_range(capsys):
    """A TypeError while packing is a builder's bug: counted apart (pack_bugs), its traceback on stderr once, and
    the STATUSTEXT says "internal error", not "value out of range"; the loop goes on."""
    link = BuggyLink()
    out = Outbox([link])
    texts = []
    out.say = lambda sev, text, refusal=False: texts.append(text)
    for _ in range(3):
        out.queue_telemetry(link, (M.MAVLink_attitude_message, (0,) * 7))
        out.flush()
    assert out.pack_bugs == {"ATTITUDE": 3} and out.pack_failures == {}
    assert texts == ["ATTITUDE not sent: internal error"]
    err = capsys.readouterr().err
    assert err.count("Traceback") == 1 and "required argument is not a float" in err


def test_a_flood_of_denied_commands_gets_every_ack_but_few_statustexts(ip):
    said = []
    broadcast = ip.v.out.broadcast
    ip.v.out.broadcast = lambda m: (said.append(str(getattr(m, "text", ""))), broadcast(m))
    for _ in range(100):  # within well under a second
        ip.send(ip.tx.command_long_encode(1, 1, M.MAV_CMD_DO_CHANGE_SPEED, 0, 1, 500.0, -1, 0, 0, 0, 0))
    acks = [m for m in ip.replies(0.5) if m.get_type() == "COMMAND_ACK"]
    assert [a.result for a in acks] == [M.MAV_RESULT_DENIED] * 100, "every command still gets its one ACK"
    texts = sum(1 for t in said if "CHANGE_SPEED" in t)
    assert texts == 1, f"{texts} STATUSTEXTs for 100 identical refusals in < 1 s (one per text a second)"
    assert ip.v.out.refusals_suppressed >= 95
    ip.assert_healthy()


def test_dangerous_commands_need_their_enable_and_a_known_gcs(ip):
    assert ip.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)[0] == M.MAV_RESULT_DENIED, "CBRK_FLIGHTTERM default"
    ip.v.params.set("CBRK_FLIGHTTERM", 0)
    assert ip.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)[0] == M.MAV_RESULT_DENIED, "disarmed (PX4)"
    assert ip.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)[0] == M.MAV_RESULT_ACCEPTED
    assert ip.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 0)[0] == M.MAV_RESULT_DENIED, "param1 <= 0.5 (PX4)"
    assert ip.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)[0] == M.MAV_RESULT_DENIED, "no GCS heartbeat heard"
    ip.gcs_heartbeat()
    assert ip.command(M.MAV_CMD_DO_FLIGHTTERMINATION, 1)[0] == M.MAV_RESULT_ACCEPTED
    assert ip.v.flight.commander.terminated
    ip.assert_healthy()


def test_a_state_beyond_the_state_bounds_is_no_state(ip):
    """ODOMETRY with |v| ≥ 1000 m/s or |p| ≥ 1000 km (autopilot.services.bounds STATE_*) is not flown on."""
    ip.steps(2, v_ned=(0.0, 0.0, 1e6))
    assert not ip.v.flight.snap.valid
    ip.steps(2)
    assert ip.v.flight.snap.valid
    ip.assert_healthy()


def test_forced_disarm_in_the_air_needs_21196_from_a_known_gcs(ip):
    assert ip.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196)[0] == M.MAV_RESULT_ACCEPTED
    ip.v.flight.commander.land.takeoff()  # in the air (the test plays the land detector)
    assert ip.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 2989)[0] == M.MAV_RESULT_DENIED, "MAVProxy's magic: ground"
    assert ip.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)[0] == M.MAV_RESULT_DENIED, "no GCS heartbeat heard"
    ip.gcs_heartbeat()
    assert ip.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)[0] == M.MAV_RESULT_DENIED, "not forced: not landed"
    assert ip.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)[0] == M.MAV_RESULT_ACCEPTED
    assert not ip.v.flight.commander.armed
