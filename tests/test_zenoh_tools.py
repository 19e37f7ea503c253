"""Router hosting, recording, loading and scoring recordings, the CLI, the PlotJuggler relay, the fleet."""

import json
import math
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from conftest import wait_until

from gcs_scripts import plotjuggler_relay, report_data
from gcs_scripts import telemetry as telemetry_cli
from gcs_scripts.telemetry import Recorder, control_record_example, sample_line
from quadsil.zenoh_router import RouterError, probe, start_router
from quadsil_common.telemetry import TelemetryPublisher
from quadsil_common.zenoh_config import client_config, endpoint, free_local_port, load_config_file

FLEET = Path(__file__).resolve().parents[1] / "docs" / "zenoh-fleet-example"


@pytest.fixture
def router():
    r = start_router(free_local_port(), reuse=False)
    try:
        yield r
    finally:
        r.close()


def connected_publisher(sysid, ep, seen):
    """A publisher whose samples `seen()` (a predicate on a handshake count) confirms are being received."""
    pub = TelemetryPublisher(sysid, client_config([ep]))
    assert pub.wait_connected(10)
    assert wait_until(lambda: pub.publish("handshake", {"t_s": 0.0}) and seen(), 10, step_s=0.1)
    return pub


def quat_from_euler(phi, theta, psi):
    """Unit quaternion (w, x, y, z) of ZYX Euler angles (body FRD -> NED)."""
    cr, sr, cp, sp, cy, sy = (f(a / 2) for a in (phi, theta, psi) for f in (math.cos, math.sin))
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


# -- router hosting -----------------------------------------------------------------------------------------


def test_start_router_reuses_an_existing_router(router):
    port = int(router.endpoint.rsplit(":", 1)[1])
    second = start_router(port)
    assert second.reused and second.session is None
    second.close()  # a no-op on a reused router
    assert probe(router.endpoint) == "router"
    with pytest.raises(RouterError, match="already listens"):
        start_router(port, reuse=False)


def test_start_router_explains_a_port_held_by_something_else():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(RouterError, match="does not speak Zenoh"):
            start_router(port)


# -- recording and loading ----------------------------------------------------------------------------------


def test_sample_line_keeps_json_verbatim_and_wraps_the_rest():
    line = json.loads(sample_line(1.5, "quadsil/1/state", "put", b'{"t_s":0.25}', "application/json"))
    assert line == {"rx_s": 1.5, "key": "quadsil/1/state", "rec": {"t_s": 0.25}}
    line = json.loads(sample_line(1.5, "quadsil/1/log", "put", b"{broken", "application/json"))
    assert line["text"] == "{broken" and "rec" not in line
    assert json.loads(sample_line(1.5, "quadsil/1/state", "delete", b"", ""))["kind"] == "delete"


@pytest.mark.parametrize("payload", [b'{"x":NaN}', b'{"x":1e400}', b"[" * 5000 + b"]" * 5000])
def test_sample_line_keeps_a_payload_that_is_not_strict_json_as_text(payload):
    """Only strict JSON is spliced (a line is always strict JSON: no NaN, no number beyond a double); a nesting
    deeper than any parser's stack is kept as text too, not lost (json.loads raised RecursionError there)."""
    out = sample_line(1.5, "quadsil/1/state", "put", payload, "application/json")
    line = json.loads(out, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert line["text"] == payload.decode() and "rec" not in line


def test_recorder_writes_every_sample_and_the_report_loader_scores_it(router, tmp_path):
    """A synthetic flight with a known error: |P - P_d| = 0.5 m, |Θ - Θ_d| = 0.1 rad, τ = (0.3, 0.4, 0)."""
    tool = zenoh.open(client_config([router.endpoint]))
    rec = Recorder(tmp_path / "rec", session=tool).start()
    pub = connected_publisher(1, router.endpoint, lambda: rec.counts.get("1/handshake", 0) > 0)
    try:
        assert wait_until(lambda: rec.counts.get("1/alive") == 1)
        for k in range(400):  # 8 s: state at 50 Hz, control at 50 Hz offset by 10 ms (interpolation needed)
            t = k * 0.02
            pos = [0.5 * t + 0.3, 0.4, -2.0]  # error (0.3, 0.4, 0): 0.5 m
            assert pub.publish(
                "state",
                {"t_s": t, "p_ned_m": pos, "v_ned_m_s": [0.5, 0, 0], "q_wxyz": quat_from_euler(0.1, 0, 0)},
            )
            assert pub.publish("motors", {"t_s": t, "power_w": [10.0, 10.0, 10.0, 10.0]})
            tc = t + 0.01
            assert pub.publish(
                "control",
                {
                    "t_s": tc,
                    "p_d_ned_m": [0.5 * tc, 0.0, -2.0],
                    "euler_d_rad": [0.0, 0.0, 0.0],
                    "torque_nm": [0.3, 0.4, 0.0],
                    "z1": np.array([0.1, 0.0, 0.0]),
                },
            )
            if k % 100 == 0:
                assert pub.publish("mission", {"t_s": t, "event": "waypoint_reached", "seq": k // 100})
            time.sleep(0.001)  # paced like a (fast) loop; an unpaced burst would overrun the bounded queue
        assert pub.publish("status", {"t_s": 8.0, "mode": "AUTO", "armed": True, "landed": False})
        ref_counts = {"1/state": 400, "1/control": 400, "1/mission": 4, "1/motors": 400, "1/status": 1}
        assert wait_until(lambda: all(rec.counts.get(k) == n for k, n in ref_counts.items()))
        pub.close()
        assert wait_until(lambda: rec.counts.get("1/alive") == 2)  # online, then offline
        counts = rec.stop()
    finally:
        pub.close()
        rec.stop()
        tool.close()
    assert {k: counts[k] for k in ref_counts} == ref_counts

    meta = json.loads((tmp_path / "rec" / "meta.json").read_text())
    assert meta["counts"] == counts and meta["stopped_unix_s"] >= meta["started_unix_s"]
    lines = (tmp_path / "rec" / "1" / "control.jsonl").read_text().splitlines()
    assert len(lines) == 400 and all("rx_s" in json.loads(x) for x in lines)

    recording = report_data.load_recording(tmp_path / "rec")
    assert recording.sysids == ["1"]
    state = recording.topic(1, "state")
    assert len(state) == 400 and state["p_ned_m"].shape == (400, 3) and state["q_wxyz"].shape == (400, 4)
    assert np.array_equal(state.t_s, np.arange(400) * 0.02)
    assert recording.topic(1, "status")["armed"].tolist() == [True]
    assert recording.topic(1, "mission")["event"].tolist() == ["waypoint_reached"] * 4
    assert [online for _, online in recording.alive["1"]] == [True, False]
    assert {p: [up for _, up in ev] for p, ev in recording.processes["1"].items()} == {"vehicle": [True, False]}
    assert recording.gaps["1/control"]["lost"] == 0 and recording.gaps["1/control"]["received"] == 400
    with pytest.raises(KeyError, match="no topic"):
        recording.topic(1, "nope")

    m = report_data.tracking_metrics(recording, 1)
    assert m.samples == 399  # the last control sample is after the last state sample
    assert m.rms_pos_err_m == pytest.approx(0.5, abs=1e-9)
    assert m.max_pos_err_m == pytest.approx(0.5, abs=1e-9)
    assert m.rms_att_err_deg == pytest.approx(math.degrees(0.1), rel=1e-9)
    assert m.rms_torque_nm == pytest.approx(0.5)
    assert m.energy_j == pytest.approx(40.0 * 8.0)  # 40 W for 400 samples of 20 ms
    window = report_data.tracking_metrics(recording, 1, t0_s=2.0, t1_s=4.0)
    assert window.samples == 100


def test_loader_flattens_generic_records_and_marks_missing_fields():
    data = report_data.records_to_topic(
        "9",
        "custom",
        [0.0, 1.0, 2.0],
        [
            {"t_s": 0.0, "a": {"b": 1}, "v": [1, 2], "s": "x"},
            {"t_s": 1.0, "v": [3, None]},
            {"t_s": 2.0, "a": {"b": 3}, "v": [5, 6], "ragged": [1]},
        ],
    )
    assert np.allclose(data["a.b"], [1, np.nan, 3], equal_nan=True)
    assert np.allclose(data["v"], [[1, 2], [3, np.nan], [5, 6]], equal_nan=True)
    assert data["s"].tolist() == ["x", None, None]
    assert data.between(0.5, 2.0)["t_s"].tolist() == [1.0, 2.0]


def test_interp_rows_wraps_angles_through_pi():
    t = np.array([0.0, 1.0])
    psi = np.array([[math.pi - 0.1], [-math.pi + 0.1]])  # +0.2 rad across ±π, not -6.08 rad through 0
    out = report_data.interp_rows(np.array([0.5, 2.0]), t, psi, angles=True)
    assert abs(abs(out[0, 0]) - math.pi) < 1e-12 and math.isnan(out[1, 0])


def test_euler_from_quaternion_inverts_quat_from_euler():
    angles = [(0.1, -0.2, 0.3), (-0.5, 0.4, 3.0), (0.0, 0.0, -2.5)]
    q = np.array([quat_from_euler(*a) for a in angles])
    assert np.allclose(report_data.euler_from_quaternion(q), angles)


# -- command-line tools -------------------------------------------------------------------------------------


def publish_in_background(ep, sysid, stop, records_per_s=50.0):
    pub = TelemetryPublisher(sysid, client_config([ep]))
    pub.declare_queryable("status", lambda: {"t_s": 0.0, "mode": "AUTO", "armed": True})

    def run():
        k = 0
        while not stop.is_set():
            t = k / records_per_s
            pub.publish("state", {"t_s": t, "p_ned_m": [1.0, 2.0, -3.0], "v_ned_m_s": [3.0, 4.0, 0.0]})
            pub.publish("control", control_record_example(t))
            if k % 25 == 0:
                pub.publish("status", {"t_s": t, "mode": "AUTO", "armed": True})
            k += 1
            time.sleep(1 / records_per_s)
        pub.close()

    th = threading.Thread(target=run, daemon=True)
    th.start()
    assert pub.wait_connected(10)
    return th


def test_telemetry_cli_prints_a_summary_records_and_queries(router, tmp_path, capsys):
    stop = threading.Event()
    th = publish_in_background(router.endpoint, 8, stop)
    try:
        rc = telemetry_cli.main(
            [
                "--connect",
                router.endpoint,
                "--duration",
                "2.5",
                "--interval",
                "1",
                "--record",
                str(tmp_path / "r"),
            ]
        )
        out = capsys.readouterr().out
        assert rc == 0, out
        summary = [x for x in out.splitlines() if "sysid   8" in x]
        assert summary, out
        assert "mode AUTO" in summary[-1] and "armed" in summary[-1] and "speed  5.00 m/s" in summary[-1]
        assert "[vehicle online]" in summary[-1]  # each process of each vehicle, by its liveliness token
        assert "(   1.00,    2.00,   -3.00)" in summary[-1] and "state " in summary[-1]
        assert telemetry_cli.main(["--connect", router.endpoint, "--get", "status"]) == 0
        assert 'quadsil/8/status: {"schema": 1' in capsys.readouterr().out
    finally:
        stop.set()
        th.join(5)
    recording = report_data.load_recording(tmp_path / "r")
    assert len(recording.topic(8, "state")) > 50 and "eta_hat" in recording.topic(8, "control")
    # the CLI records MCAP by default (docs/telemetry.md, "Recording formats"), closed: nothing to note
    assert sorted(os.listdir(tmp_path / "r")) == ["meta.json", "recording.mcap"] and recording.notes == []


def test_telemetry_cli_says_why_when_nothing_arrives(router, capsys):
    assert telemetry_cli.main(["--connect", router.endpoint, "--duration", "0.3"]) == 1
    assert "nothing received" in capsys.readouterr().out
    assert telemetry_cli.main(["--connect", "tcp/10.1.2.3:7447"]) == 2


def test_plotjuggler_datagram_is_flat_numbers_with_timestamp():
    d = json.loads(
        plotjuggler_relay.to_datagram(
            "quadsil/1/control",
            {
                "schema": 1,
                "t_s": 2.5,
                "z1": [0.1, 0.2],
                "g": {"k": 3},
                "armed": True,
                "m": "AUTO",
                "n": math.nan,
            },
        )
    )
    assert d == {
        "timestamp": 2.5,
        "quadsil/1/control/t_s": 2.5,
        "quadsil/1/control/z1/0": 0.1,
        "quadsil/1/control/z1/1": 0.2,
        "quadsil/1/control/g/k": 3.0,
        "quadsil/1/control/armed": 1.0,
    }
    with pytest.raises(ValueError):
        plotjuggler_relay.parse_udp("192.168.1.2:9870")


def test_plotjuggler_relay_forwards_samples_over_udp(router):
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    udp.settimeout(0.1)
    stop = threading.Event()
    th = publish_in_background(router.endpoint, 2, stop)
    try:
        argv = [
            "--connect",
            router.endpoint,
            "--udp",
            f"127.0.0.1:{udp.getsockname()[1]}",
            "--duration",
            "1.5",
        ]
        assert plotjuggler_relay.main(argv) == 0
        got = []
        while True:
            try:
                got.append(json.loads(udp.recv(65536)))
            except TimeoutError:
                break
    finally:
        stop.set()
        th.join(5)
        udp.close()
    keys = set().union(*got)
    assert len(got) > 50 and "timestamp" in keys
    assert {"quadsil/2/state/p_ned_m/2", "quadsil/2/control/eta_hat/0"} <= keys


# -- fleet example: two meshed routers on loopback ----------------------------------------------------------


def fleet_config(name, ports):
    """An example config with its example ports (7447, 7448) moved to free ones, as a test must."""
    conf = load_config_file(FLEET / f"{name}.json5")
    for part in ("listen", "connect"):
        eps = json.loads(conf.get_json(f"{part}/endpoints"))
        moved = [endpoint(ports[int(ep.rsplit(":", 1)[1])]) for ep in eps]
        conf.insert_json5(f"{part}/endpoints", json.dumps(moved))
    return conf


def test_fleet_example_message_crosses_the_two_router_mesh(tmp_path):
    ports = {7447: free_local_port(), 7448: free_local_port()}
    a = zenoh.open(fleet_config("router-a", ports))
    b = zenoh.open(fleet_config("router-b", ports))
    tool = zenoh.open(fleet_config("tool-client", ports))  # on "machine B"
    rec = Recorder(tmp_path / "fleet", session=tool).start()
    pub = None
    try:
        pub = TelemetryPublisher(11, fleet_config("vehicle-client", ports))  # on "machine A"
        assert pub.wait_connected(10)
        assert wait_until(lambda: pub.publish("state", {"t_s": 0.0}) and rec.counts.get("11/state"), 10, 0.1)
        assert wait_until(lambda: rec.counts.get("11/alive") == 1)
        routers = [str(r.ok.key_expr) for r in tool.get("@/*/router", timeout=2.0) if r.ok]
        assert len(routers) == 2  # both routers' admin spaces answer through the mesh
    finally:
        if pub:
            pub.close()
        rec.stop()
        for s in (tool, b, a):
            s.close()


# -- secured fleet: authentication and access control on two meshed routers ---------------------------------

SECURE = FLEET / "secure"


def secure_config(name, ports, open_timeout_ms=None, user=None, password=None):
    """A config of docs/zenoh-fleet-example/secure/ with its ports moved, its dictionary found from anywhere,
    and optionally other credentials (or none: user="")."""
    conf = fleet_config(f"secure/{name}", ports)
    if json.loads(conf.get_json("mode")) == "router":
        path = json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file"))
        conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(FLEET.parents[1] / path)))
    if open_timeout_ms is not None:
        conf.insert_json5("connect/timeout_ms", str(open_timeout_ms))
    if user == "":
        conf.insert_json5("transport/auth/usrpwd", "{}")
    elif user is not None:
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    return conf


def test_secured_fleet_only_vehicles_publish_only_tools_read_nobody_without_credentials(tmp_path):
    ports = {7447: free_local_port(), 7448: free_local_port()}
    sessions = [zenoh.open(secure_config("router-a", ports)), zenoh.open(secure_config("router-b", ports))]
    pub = rec = None
    try:
        tool = zenoh.open(secure_config("tool-client", ports))  # on "machine B"
        sessions.append(tool)
        rec = Recorder(tmp_path / "secure", session=tool).start()
        pub = TelemetryPublisher(1, secure_config("vehicle-client", ports), process="autopilot")  # on "A"
        pub.declare_queryable("status", lambda: {"t_s": 1.0, "mode": "Hold"})
        assert pub.wait_connected(10)
        assert wait_until(lambda: pub.publish("control", {"t_s": 0.0}) and rec.counts.get("1/control"), 10, 0.1)
        assert pub.publish("mission", {"t_s": 0.5, "event": "ItemReached", "seq": 0})
        assert wait_until(lambda: rec.counts.get("1/mission") == 1 and rec.counts.get("1/alive") == 1)
        assert telemetry_cli.query(tool, "status") == {"quadsil/1/status": {"schema": 1, "t_s": 1.0, "mode": "Hold"}}

        # without credentials, or with a wrong password, no session opens at all: nothing to publish or read with
        for port, user, password in ((7447, "", None), (7448, "", None), (7447, "tool", "wrong"), (7448, "x", "y")):
            conf = secure_config("tool-client", {7448: ports[port]}, open_timeout_ms=500, user=user, password=password)
            with pytest.raises(zenoh.ZError):
                zenoh.open(conf).close()

        # authenticated, but in the wrong role: a tool cannot publish, a vehicle cannot read nor speak for another
        vehicle_1 = ("vehicle-1", "change-me-vehicle-1")
        intruders = {"tool": ("tool", "change-me-tool"), "vehicle": vehicle_1, "reader": vehicle_1}
        forged = {}
        for who, (user, password) in intruders.items():
            s = zenoh.open(secure_config("tool-client", {7448: ports[7447]}, user=user, password=password))
            sessions.append(s)
            forged[who] = s
        heard = []
        forged["reader"].declare_subscriber("quadsil/**", lambda s: heard.append(str(s.key_expr)))
        time.sleep(0.5)
        for k in range(10):
            forged["tool"].put("quadsil/1/state", json.dumps({"t_s": 99.0 + k}))
            forged["vehicle"].put("quadsil/2/state", json.dumps({"t_s": 99.0 + k}))
            assert pub.publish("control", {"t_s": 1.0 + k})
            time.sleep(0.05)
        assert wait_until(lambda: rec.counts.get("1/control", 0) >= 11)
        assert not [r for r in forged["reader"].get("quadsil/*/status", timeout=1.0) if r.ok]
        time.sleep(0.3)
        assert "1/state" not in rec.counts and "2/state" not in rec.counts and heard == []
    finally:
        if pub:
            pub.close()
        if rec:
            rec.stop()
        for s in reversed(sessions):
            s.close()


# -- quadsil up: the autopilot always publishes when Zenoh is on ---------------------------------------------


def test_launcher_gives_both_processes_telemetry_whoever_hosts_the_router(router, tmp_path):
    from argparse import Namespace

    from quadsil.launcher import telemetry_args

    said = []

    def opts(**kw):
        return Namespace(**{"zenoh": True, "zenoh_config": None, "sim_arg": ["--batch-set"], **kw})

    port = int(router.endpoint.rsplit(":", 1)[1])
    handle, sim, ap = telemetry_args(opts(), said.append, port)  # a router is there already: reused
    assert handle.reused and ap == ["--zenoh", router.endpoint] and sim == ["--batch-set"]
    fresh = free_local_port()
    handle, sim, ap = telemetry_args(opts(), said.append, fresh)  # none there: hosted
    try:
        assert not handle.reused and ap == ["--zenoh", endpoint(fresh)] and probe(endpoint(fresh)) == "router"
    finally:
        handle.close()
    with socket.socket() as busy:  # something that is not Zenoh holds the port: publish there anyway
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        held = busy.getsockname()[1]
        handle, sim, ap = telemetry_args(opts(), said.append, held)
        assert handle is None and ap == ["--zenoh", endpoint(held)] and "publishing to it anyway" in said[-1]
    cfg = str(tmp_path / "client.json5")
    assert telemetry_args(opts(zenoh_config=cfg), said.append, port) == (
        None, ["--zenoh-config", cfg, "--batch-set"], ["--zenoh", cfg])
    assert telemetry_args(opts(zenoh=False), said.append, port) == (None, ["--telemetry-rate", "0", "--batch-set"], [])


def test_summary_shows_each_process_and_the_gaps_in_the_sequence_numbers(router):
    from quadsil_common.telemetry import encode_record

    tool = zenoh.open(client_config([router.endpoint]))
    monitor = telemetry_cli.Monitor(tool)
    try:
        def put(key, payload=b"", kind="put"):
            monitor._q.put((key.split("/")[2] == "alive", (0.0, key, kind, payload, "application/json")))

        put("quadsil/3/alive/simulator")
        put("quadsil/3/alive/autopilot")
        put("quadsil/3/alive/autopilot", kind="delete")
        for seq, dropped in ((0, 0), (1, 0), (4, 1)):  # seq 2 dropped (counted), seq 3 lost on the way
            put("quadsil/3/control", encode_record({"t_s": seq * 0.02}, (seq, dropped)).encode())
        monitor.drain()
        (line,) = monitor.lines(1.0)
        assert "[autopilot offline, simulator online]" in line and "missing control 2 (1 uncounted)" in line
    finally:
        monitor.close()
        tool.close()
