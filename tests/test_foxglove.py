"""`quadsil telemetry --foxglove`: a Foxglove WebSocket client sees the telemetry's channels advertised and
receives their samples live (gcs_scripts.foxglove_live, docs/telemetry.md "Foxglove").

In-process and cheap: a Zenoh router and a TelemetryPublisher in this process stand in for a vehicle (what a
vehicle publishes is validated against the same schemas in tests/test_telemetry_sil.py and tests/test_mcap.py);
the client is the `websockets` package speaking the Foxglove protocol (subprotocol `foxglove.sdk.v1`): text
`serverInfo`/`advertise`, a `subscribe`, binary message data (opcode 1, subscription id, log time, payload).
"""

from __future__ import annotations

import asyncio
import json
import math
import struct
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import jsonschema
import pytest
import websockets
import zenoh

from gcs_scripts.foxglove_live import FoxgloveBridge
from quadsil_common import schemas
from quadsil_common.telemetry import TelemetryPublisher
from quadsil_common.zenoh_config import client_config, endpoint, free_local_port, router_config

REPO = Path(__file__).resolve().parents[1]
SUBPROTOCOL = "foxglove.sdk.v1"  # what foxglove-sdk 0.30's server accepts (the app offers it)


def state_record(t_s: float) -> dict:
    """A `state` record as the simulator publishes it (fields per quadsil_common/schemas/state.json): a
    vehicle circling at 2 m, 1 m radius."""
    psi = 0.5 * t_s
    return {
        "t_s": t_s,
        "time_usec": round(t_s * 1e6),
        "p_ned_m": [math.cos(psi), math.sin(psi), -2.0],
        "v_ned_m_s": [-0.5 * math.sin(psi), 0.5 * math.cos(psi), 0.0],
        "q_wxyz": [math.cos(psi / 2), 0.0, 0.0, math.sin(psi / 2)],
        "euler_rad": [0.0, 0.0, psi],
        "omega_frd_rad_s": [0.0, 0.0, 0.5],
        "specific_force_frd_m_s2": [0.0, 0.0, -9.81],
        "landed": False,
        "crashed": False,
        "link": "lockstep",
    }


@pytest.fixture(scope="module")
def live():
    """A router, a publisher of vehicle 1 (`simulator`), and a bridge on a free port, all on 127.0.0.1."""
    port = free_local_port()
    router = zenoh.open(router_config(port))
    pub = TelemetryPublisher(1, client_config([endpoint(port)]), process="simulator", rates={"state": None})
    tool = zenoh.open(client_config([endpoint(port)]))
    bridge = FoxgloveBridge(tool, port=0, scene_hz=10.0).start()
    try:
        assert pub.wait_connected(10.0)
        yield pub, bridge
    finally:
        bridge.stop()
        tool.close()
        pub.close()
        router.close()


async def _client(url: str, pub: TelemetryPublisher, want: set[str], timeout_s: float = 15.0):
    """Connect, subscribe to every channel advertised, publish until a message of every `want` topic came;
    returns (server info, channels by id, [(topic, log_time_ns, payload)])."""
    info, channels, got, refused = None, {}, [], []
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], open_timeout=5.0) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        deadline = time.monotonic() + timeout_s
        t_s, next_pub = 0.0, time.monotonic()
        while time.monotonic() < deadline and not want <= {t for t, _, _ in got}:
            if time.monotonic() >= next_pub:  # 50 Hz, as the simulator
                t_s, next_pub = t_s + 0.02, next_pub + 0.02
                pub.publish("state", state_record(t_s))
            try:
                m = await asyncio.wait_for(ws.recv(), 0.02)
            except TimeoutError:
                continue
            if isinstance(m, str):
                msg = json.loads(m)
                if msg["op"] == "serverInfo":
                    info = msg
                elif msg["op"] == "status" and msg.get("message", "").startswith("Unknown channel ID: "):
                    # foxglove-sdk's race (docs/telemetry.md, "Foxglove, live"): a subscription that follows a new
                    # channel's advertisement at once can be refused; subscribe again, and count it
                    cid = int(msg["message"].rsplit(" ", 1)[1])
                    assert cid in channels, msg  # refused a channel it had advertised: the race, nothing else
                    refused.append(cid)
                    await asyncio.sleep(0.05)
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": cid, "channelId": cid}]}))
                elif msg["op"] == "advertise":
                    new = {c["id"]: c for c in msg["channels"]}
                    channels.update(new)
                    subs = [{"id": cid, "channelId": cid} for cid in new]  # subscription id = channel id
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            else:
                op, sub, log_ns = struct.unpack_from("<BIQ", m)
                assert op == 1  # message data
                got.append((channels[sub]["topic"], log_ns, m[13:]))
    assert len(refused) <= 2, f"subscriptions refused again and again: {refused}"
    return info, channels, got


def test_a_foxglove_client_receives_the_channels_live(live):
    pub, bridge = live
    assert bridge.url.startswith("ws://127.0.0.1:")
    want = {"quadsil/1/state", "quadsil/1/alive/simulator", "/tf", "/scene"}
    t0 = time.time_ns()
    info, channels, got = asyncio.run(_client(bridge.url, pub, want))
    assert info is not None and info["name"] == "quadsil"
    by_topic = {c["topic"]: c for c in channels.values()}
    assert want <= set(by_topic), f"advertised: {sorted(by_topic)}"
    # the data channels as in a recording: JSON with the topic's JSON Schema, verbatim
    state = by_topic["quadsil/1/state"]
    assert (state["encoding"], state["schemaName"], state["schemaEncoding"]) == ("json", "quadsil.state", "jsonschema")
    assert json.loads(state["schema"]) == schemas.schema("state")
    alive = by_topic["quadsil/1/alive/simulator"]
    assert alive["schemaName"] == "quadsil.alive"
    # the 3D scene: Foxglove's own protobuf schemas
    assert by_topic["/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert by_topic["/scene"]["schemaName"] == "foxglove.SceneUpdate"
    validator = jsonschema.Draft202012Validator(schemas.schema("state"))  # validate() re-checks the schema each call
    n_state = 0
    for topic, log_ns, payload in got:
        assert log_ns >= t0 - 10**9  # log time = receive time, unix ns
        if topic == "quadsil/1/state":
            rec = json.loads(payload)
            validator.validate(rec)
            n_state += 1
        elif topic == "quadsil/1/alive/simulator":
            assert json.loads(payload) == {"kind": "put"}
        elif topic == "/tf":
            assert b"quadsil_1/base_link" in payload and b"ned" in payload  # protobuf strings are verbatim
    assert n_state >= 1, (Counter(t for t, _, _ in got), bridge.counts, bridge.problems)
    scene = [p for t, _, p in got if t == "/scene"]
    assert any(b"vehicle_1" in p for p in scene)
    assert bridge.problems == {"dropped": 0, "not_json": 0, "refused": 0, "errors": 0}


def test_a_bad_payload_is_counted_not_forwarded(live):
    pub, bridge = live
    before = bridge.problems["not_json"]
    bridge._queue.put((False, time.time(), "quadsil/1/state", "put", b"not json"))
    deadline = time.monotonic() + 5.0
    while bridge.problems["not_json"] == before and time.monotonic() < deadline:
        time.sleep(0.02)
    assert bridge.problems["not_json"] == before + 1


def test_the_cli_refuses_a_bad_port():
    """`--foxglove 70000` is an argparse error (exit 2) naming the range, before any network use."""
    r = subprocess.run([sys.executable, "-m", "gcs_scripts.telemetry", "--foxglove", "70000"], cwd=REPO,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "0..65535" in r.stderr
