"""Holds (simulator/hold.py, docs/testing.md#holds): a test's commands act at a defined simulated step.

The oracle is a second run: two vehicles of the same seed, driven by the same script at the same holds, must
record the same flight bit for bit (the simulator's --record: every control step's state and motor command),
although their commands reach them at different wall times. The control port itself is checked in process:
every datagram gets an answer, a malformed one a refusal, and no input raises.
"""

import json
import math
import socket

import numpy as np
import pytest
from conftest import GcsClient
from hypothesis import given, settings
from hypothesis import strategies as st

from quadsil_common.mav import mavlink as M
from simulator.hold import MAX_REQUEST_BYTES, HoldClient, HoldControl, parse_request

PERIOD_USEC = 4000  # 250 Hz control


# --- the control port's requests --------------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=600), st.text(max_size=200).map(str.encode),
                 st.dictionaries(st.sampled_from(["run_until_s", "status", "x"]),
                                 st.one_of(st.none(), st.booleans(), st.floats(), st.integers(), st.text(max_size=5)),
                                 max_size=3).map(lambda d: json.dumps(d).encode())))
def test_any_request_is_taken_or_refused_with_a_reason_never_raises(data):
    req, why = parse_request(data)
    assert (req is None) != (why is None)
    if req is not None:  # what is taken is what the loop can use: a finite time in range, or none
        t = req.get("run_until_s")
        assert t is None or (isinstance(t, int | float) and math.isfinite(t) and t >= 0)
        assert "run_until_s" in req or req["status"] is True


@pytest.mark.parametrize("text, reason", [
    (b'{"run_until_s": NaN}', "NaN"),
    (b'{"run_until_s": Infinity}', "Infinity"),
    (b'{"run_until_s": -1}', "in [0"),
    (b'{"run_until_s": true}', "number of seconds"),
    (b'{"run_until_s": "5"}', "number of seconds"),
    (b'{"go": 1}', "unknown keys"),
    (b'[1, 2]', "JSON object"),
    (b'{"status": false}', "nothing asked"),
    (b'\xff\xfe', "not a JSON request"),
    (b" " * (MAX_REQUEST_BYTES + 1), "at most"),
])
def test_malformed_requests_are_refused_with_their_reason(text, reason):
    req, why = parse_request(text)
    assert req is None and reason in why


@settings(max_examples=60, deadline=None)
@given(st.lists(st.binary(max_size=MAX_REQUEST_BYTES + 8), min_size=1, max_size=8))
def test_every_datagram_to_the_port_is_answered_and_none_raises(datagrams):
    ctl = HoldControl(0, hold_at_s=1.0, period_usec=PERIOD_USEC)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(2.0)
    try:
        for d in datagrams:
            client.sendto(d, ("127.0.0.1", ctl.port))
        ctl.poll(0)
        answers = [json.loads(client.recv(4096)) for _ in datagrams]
        assert ctl.requests == len(datagrams) and ctl.refused == sum("error" in a for a in answers)
        assert all(a["held"] is False for a in answers)  # nothing held: the loop never reached a hold
    finally:
        client.close()
        ctl.close()


def test_the_port_answers_each_request_and_tells_the_waiter_when_the_hold_is_reached():
    """In process (no simulator): the loop's side is driven by hand, as HilSimulator drives it."""
    ctl = HoldControl(0, hold_at_s=0.01, period_usec=PERIOD_USEC)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", 0))
    client.settimeout(2.0)
    try:
        assert ctl.hold_at_usec == 12000  # 0.01 s rounded up to whole control periods (3 x 4 ms)
        assert not ctl.due(8000) and ctl.due(12000)

        def ask(req: bytes, t_usec: int) -> dict:
            client.sendto(req, ("127.0.0.1", ctl.port))
            ctl.poll(t_usec)
            return json.loads(client.recv(4096))

        ctl.reached(12000)
        assert ask(b'{"status": true}', 12000) == {"t_s": 0.012, "held": True, "hold_at_s": 0.012}
        bad = ask(b'{"run_until_s": 0.004}', 12000)  # behind the held time
        assert "in the past" in bad["error"] and ctl.hold_at_usec == 12000 and ctl.refused == 1
        moved = ask(b'{"run_until_s": 0.1}', 12000)
        assert moved == {"t_s": 0.012, "held": True, "hold_at_s": 0.1} and not ctl.due(12000)
        ctl.released()
        ctl.reached(100000)  # the loop got there: the one who asked is told
        assert json.loads(client.recv(4096)) == {"t_s": 0.1, "held": True, "hold_at_s": 0.1}
        assert ask(b'{"run_until_s": null}', 100000)["hold_at_s"] is None and not ctl.due(10**9)
        client.sendto(b"garbage", ("127.0.0.1", ctl.port))
        ctl.poll(100000)
        assert "not a JSON request" in json.loads(client.recv(4096))["error"]
    finally:
        client.close()
        ctl.close()


# --- the same script at the same holds flies the same flight ------------------------------------------------------


def _script(v, gcs: GcsClient) -> list[float]:
    """Arm and take off at the 1 s hold; at 4 s a position target and OFFBOARD; at 4.5 s a new target (no
    acknowledgement: it must act at that step too); fly on to 7 s. The held times."""
    held = []
    gcs.target_system = v.sysid
    assert gcs.wait("HEARTBEAT", timeout_s=10.0) is not None  # the vehicle knows its GCS
    # offboard's loss timeout is wall-clock (PX4's COM_OF_LOSS_T): no hold here lasts near 5 s
    gcs.mav.param_set_send(v.sysid, 1, b"COM_OF_LOSS_T", 5.0, M.MAV_PARAM_TYPE_REAL32)
    assert gcs.wait("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T", 5.0) is not None
    assert gcs.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert gcs.call(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan).result == 0
    held.append(v.run_until(4.0))
    # the running simulator's port refuses garbage with a reason, and stays held (both runs do this: same flight)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.settimeout(5.0)
        raw.sendto(b"\x00\xffnot json", ("127.0.0.1", v.control_port))
        answer = json.loads(raw.recv(4096))
        assert "not a JSON request" in answer["error"] and answer["held"] and answer["t_s"] == 4.0

    def target(x, y):
        gcs.mav.set_position_target_local_ned_send(0, v.sysid, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000,
                                                   x, y, -2.0, 0, 0, 0, 0, 0, 0, 0, 0)

    target(1.0, 0.0)
    assert gcs.call(M.MAV_CMD_DO_SET_MODE, 1, 6, 0).result == M.MAV_RESULT_ACCEPTED  # PX4 OFFBOARD
    held.append(v.run_until(4.5))
    target(1.0, 1.0)  # then straight on: whether it acts at 4.5 s is the autopilot's to get right
    held.append(v.run_until(7.0))
    return held


def test_the_same_commands_at_the_same_holds_fly_the_same_flight_bit_for_bit(quadsil_vehicles, tmp_path):
    records = [tmp_path / f"run{k}.npz" for k in range(2)]
    # started together, flown one after the other: the second waits at its first hold while the first flies, so
    # every command reaches the two at different wall times and under different loads
    vehicles = [quadsil_vehicles(1, hold_at_s=1.0, seed=3, sim_args=["--record", str(rec)])[0] for rec in records]
    for v in vehicles:
        gcs = GcsClient(int(v.mavlink_url.rsplit(":", 1)[1]))
        try:
            assert _script(v, gcs) == [4.0, 4.5, 7.0]
        finally:
            gcs.close()
        assert v.stop()["sim"] == 0  # the simulator writes the record as it exits
        assert "holds 4" in v.logs()["sim"], v.logs()["sim"][-2000:]  # 1, 4, 4.5 and 7 s
    a, b = (np.load(r) for r in records)
    n = min(len(a["time_usec"]), len(b["time_usec"]))
    assert n >= 7.0 * 250  # both flew past the last hold
    for key in ("time_usec", "x", "motor_cmd_01"):
        assert np.array_equal(a[key][:n], b[key][:n]), key
    # and it is a flight that did what the script said, when it said: the offboard target's y moved at 4.5 s
    t = a["time_usec"][:n] / 1e6
    z = a["x"][:n, 2]
    assert z[t < 1.0].max() == pytest.approx(0.0, abs=1e-6) and z[(t > 3.5) & (t < 4.0)].max() < -1.5  # took off
    y = a["x"][:n, 1]
    assert abs(y[t <= 4.5]).max() < 0.05 < y[t >= 6.5].min()


def test_run_until_without_a_control_port_says_how_to_get_one():
    from quadsil.launcher import VehicleError
    from quadsil.pytest_plugin import SilVehicle, VehicleOptions

    v = SilVehicle(0, VehicleOptions(), "udpin:127.0.0.1:1", "udpin://127.0.0.1:2", 1, 2, 3, processes=None)
    with pytest.raises(VehicleError, match="hold_at_s"):
        v.run_until(1.0)


def test_a_client_gets_the_refusal_as_an_error():
    ctl = HoldControl(0, period_usec=PERIOD_USEC)
    client = HoldClient(ctl.port)
    try:
        import threading

        def serve():
            for _ in range(50):
                ctl.poll(0)
                if ctl.requests:
                    return
                threading.Event().wait(0.01)

        t = threading.Thread(target=serve)
        t.start()
        with pytest.raises(RuntimeError, match="run_until_s must be in"):
            client.run_until(-1.0, timeout_s=2.0)
        t.join()
    finally:
        client.close()
        ctl.close()
