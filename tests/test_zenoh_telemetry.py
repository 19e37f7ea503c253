"""TelemetryPublisher: never blocks nor raises, delivers complete ordered JSON, survives a router restart."""

import enum
import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import zenoh
from conftest import wait_until
from hypothesis import given, settings
from hypothesis import strategies as st
from timing import describe as load_described
from timing import wall_bound

from gcs_scripts.telemetry import Recorder
from gcs_scripts.telemetry_gaps import SequenceTracker, tx_of
from quadsil.zenoh_router import start_router
from quadsil_common.telemetry import (
    SCHEMA_VERSION,
    STREAM_HOLD,
    Decimator,
    TelemetryPublisher,
    encode_record,
    snapshot,
)
from quadsil_common.zenoh_config import UnsafeZenohConfig, client_config, endpoint, free_local_port
from simulator.hil_telemetry import PlantTelemetry


class Collector:
    """A tool-side client session collecting every `quadsil/**` sample (callback -> list, nothing else)."""

    def __init__(self, port, key="quadsil/**"):
        self.session = zenoh.open(client_config([endpoint(port)]))
        self.samples = []
        self._lock = threading.Lock()
        self.sub = self.session.declare_subscriber(key, self._on)

    def _on(self, s):
        with self._lock:
            self.samples.append((str(s.key_expr), str(s.encoding), s.payload.to_bytes()))

    def records(self, key):
        with self._lock:
            return [json.loads(p) for k, _, p in self.samples if k == key]

    def close(self):
        self.sub.undeclare()
        self.session.close()


def handshake(pub, col, sysid, timeout_s=10.0):
    """Publish on a scratch topic until the collector sees it: the routes exist, nothing later is lost."""
    assert pub.wait_connected(timeout_s)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.publish("handshake", {"t_s": 0.0})
        if wait_until(lambda: col.records(f"quadsil/{sysid}/handshake"), 0.2):
            return
    raise AssertionError("subscriber never saw the publisher")


@pytest.fixture
def router():
    r = start_router(free_local_port(), reuse=False)
    try:
        yield r
    finally:
        r.close()


def port_of(router):
    return int(router.endpoint.rsplit(":", 1)[1])


# -- pure parts: decimation and encoding --------------------------------------------------------------------


def test_decimator_gives_the_stated_rate_of_simulated_time():
    d = Decimator({"control": 50.0})
    ticks = [k / 250.0 for k in range(2500)]  # 10 s of a 250 Hz loop
    due = [t for t in ticks if d.due("control", t)]
    assert len(due) == 500
    assert np.allclose(np.diff(due), 0.02)


def test_decimator_takes_one_record_per_cell_for_rates_that_do_not_divide():
    d = Decimator({"state": 50.0})
    n = sum(d.due("state", k / 240.0) for k in range(2400))  # 10 s at 240 Hz: 4.8 calls per 20 ms cell
    assert n == 500


@settings(max_examples=60, deadline=None)
@given(start=st.integers(0, 10_000), step_usec=st.sampled_from([4000, 2000, 1000]))
def test_decimator_due_instants_lie_on_one_grid_whenever_the_caller_started(start, step_usec):
    """Two processes stepping at the same instants but starting at different ones (the autopilot joins the
    simulator's free-run at any step) take their 50 Hz records at the same instants: multiples of 20 ms."""
    d = Decimator({"control": 50.0})
    ticks = [(start + k) * step_usec for k in range(500)]
    due = [t for t in ticks if d.due("control", t / 1e6)]
    first_cell = -(-ticks[0] // 20_000) * 20_000  # the first grid instant the caller reaches
    assert due[0] == ticks[0] and all(t % 20_000 == 0 for t in due[1:])
    second = first_cell if first_cell > ticks[0] else first_cell + 20_000
    assert due[1:] == list(range(second, ticks[-1] + 1, 20_000))
    # the simulator's records (PlantTelemetry.taken) fall on the same instants
    tel = PlantTelemetry(None, 50.0, None, None)
    tel.next_usec = ticks[0]
    sim_due = []
    for t in ticks:
        if t >= tel.next_usec:
            sim_due.append(t)
            tel.taken(t)
    assert sim_due == due


def test_decimator_passes_events_and_rearms_when_time_goes_back():
    d = Decimator({"status": 2.0})
    assert all(d.due("mission", 1.0) for _ in range(5))  # events: every call
    assert d.due("status", 10.0) and not d.due("status", 10.1)
    assert d.due("status", 0.0)  # a new run


def test_default_rates():
    d = Decimator()
    assert d.rates_hz == {"state": 50.0, "motors": 50.0, "control": 50.0, "status": 2.0, "mission": None}


class Mode(enum.Enum):
    AUTO = 3


def test_encode_record_is_strict_json_with_schema_and_the_callers_t_s():
    rec = {"t_s": 12.345678901, "z1": np.array([1.0, np.nan, 3.0]), "k": np.float32(0.5), "mode": Mode.AUTO}
    rec["nested"] = {"inf": float("inf")}
    out = json.loads(encode_record(rec), parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    assert out == {
        "schema": SCHEMA_VERSION,
        "t_s": 12.345678901,
        "z1": [1.0, None, 3.0],
        "k": 0.5,
        "mode": "AUTO",
        "nested": {"inf": None},
    }


class Level(enum.IntEnum):
    HIGH = 2


class Phase(str, enum.Enum):  # noqa: UP042 - the str-Enum kind is what is tested
    TAKEOFF = "takeoff"


_leaves = st.one_of(
    st.none(), st.booleans(), st.integers(min_value=-(2**70), max_value=2**70), st.floats(),
    st.text(max_size=8), st.sampled_from([Mode.AUTO, Level.HIGH, Phase.TAKEOFF]),
    st.floats(width=32).map(np.float32), st.floats().map(np.float64), st.integers(-5, 5).map(np.int64),
    st.lists(st.floats(), max_size=4).map(np.array), st.frozensets(st.integers(-3, 3), max_size=3),
)
_records = st.recursive(
    _leaves,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.lists(inner, max_size=3).map(tuple),
        st.dictionaries(st.one_of(st.text(max_size=6), st.integers(-3, 3), st.booleans()), inner, max_size=4),
    ),
    max_leaves=24,
)


def _documented(o):
    """The record as docs/telemetry.md says it arrives, written out plainly (a second implementation): numpy
    as lists and numbers, Enums as their names, sets sorted, NaN and ±inf as null, keys as json writes them."""
    if isinstance(o, enum.Enum):
        return o.name
    if isinstance(o, (bool, type(None), str)):
        return o
    if isinstance(o, (int, np.integer)):
        return int(o)
    if isinstance(o, (float, np.floating)):
        return float(o) if np.isfinite(o) else None
    if isinstance(o, np.ndarray):
        return [_documented(x) for x in o.tolist()]
    if isinstance(o, frozenset):
        return [_documented(x) for x in sorted(o)]
    if isinstance(o, (list, tuple)):
        return [_documented(x) for x in o]
    return {json.loads(json.dumps({k: 0})).popitem()[0]: _documented(v) for k, v in o.items()}


@settings(max_examples=400, deadline=None)
@given(
    st.dictionaries(st.one_of(st.text(max_size=6), st.sampled_from(["schema", "tx_seq", "tx_dropped"])), _records,
                    max_size=6),
    st.none() | st.tuples(st.integers(0, 9), st.integers(0, 9)),
)
def test_encode_record_writes_every_record_as_documented(record, tx):
    """encode_record (orjson, or json for an integer beyond 64 bits) against the documented rules: the same
    value for any record (Enums of each kind, numpy scalars and arrays, sets, NaN and inf, big integers, keys
    that are not str, nesting), strict JSON, the keys in order behind the schema/tx prefix tx_of reads."""
    head = {"schema": SCHEMA_VERSION}
    if tx is not None:
        head.update(tx_seq=tx[0], tx_dropped=tx[1])
    got = encode_record(record, tx)
    out = json.loads(got, parse_constant=lambda c: pytest.fail(f"non-JSON constant {c}"))
    want = _documented({**head, **record, **head})  # the header first and the publisher's (docs/telemetry.md)
    assert out == want
    assert list(out) == list(want)
    if tx is not None:
        assert tx_of(got.encode()) == tx


def test_encode_record_refuses_what_json_cannot_write():
    with pytest.raises(TypeError):
        encode_record({"x": object()})
    with pytest.raises(TypeError):
        encode_record({"x": {(1, 2): 0}})  # a tuple key, as json refuses it


def test_snapshot_decouples_from_later_mutation():
    a = np.zeros(3)
    lst = [1.0, 2.0]
    snap = snapshot({"a": a, "l": lst, "d": {"b": a}})
    a[:] = 7.0
    lst.append(3.0)
    assert snap == {"a": [0.0, 0.0, 0.0], "l": [1.0, 2.0], "d": {"b": [0.0, 0.0, 0.0]}}


# -- no router ----------------------------------------------------------------------------------------------


def test_without_router_publish_is_quick_counts_drops_and_never_raises():
    t0 = time.perf_counter()
    pub = TelemetryPublisher(7, client_config([endpoint(free_local_port())]))  # nobody listens there
    created_s = time.perf_counter() - t0
    try:
        t0 = time.perf_counter()
        results = [pub.publish("control", {"t_s": i * 0.004, "x": object()}) for i in range(1000)]
        elapsed_s = time.perf_counter() - t0
        assert created_s < wall_bound(0.5), load_described()  # the session opens in the background
        assert elapsed_s < wall_bound(0.25), load_described()  # measured ~0.5 ms for the 1000
        assert not any(results)
        st = pub.stats()
        assert st["state"] == "connecting"
        assert (st["published"], st["dropped"], st["errors"]) == (0, 1000, 0)
        assert pub.declare_queryable("status", lambda: {}) is None  # deferred, no error
    finally:
        t0 = time.perf_counter()
        pub.close()
        pub.close()  # idempotent
        assert time.perf_counter() - t0 < wall_bound(1.0), load_described()
    assert pub.stats()["state"] == "closed"
    assert pub.publish("control", {"t_s": 0.0}) is False


def test_off_publisher_only_counts():
    with TelemetryPublisher(1, "off") as pub:
        assert pub.publish("state", {"t_s": 0.0}) is False
        assert pub.stats()["state"] == "off" and pub.stats()["dropped"] == 1


# -- with a router ------------------------------------------------------------------------------------------


def test_records_arrive_complete_in_order_as_json(router):
    col = Collector(port_of(router))
    pub = TelemetryPublisher(3, client_config([router.endpoint]))
    try:
        handshake(pub, col, 3)
        rec = {"t_s": 0.0, "z1": np.zeros(3), "thrust_n": 19.6, "mode": "AUTO"}
        for i in range(500):
            rec["t_s"] = i * 0.004
            rec["z1"][:] = i  # mutated in place right after publish: must not leak into earlier records
            assert pub.publish("control", rec)
        for i in range(5):
            assert pub.publish("mission", {"t_s": float(i), "event": "waypoint_reached", "seq": i})
        assert wait_until(lambda: len(col.records("quadsil/3/control")) == 500)
        assert wait_until(lambda: len(col.records("quadsil/3/mission")) == 5)
        got = col.records("quadsil/3/control")
        assert [r["t_s"] for r in got] == [i * 0.004 for i in range(500)]
        assert all(r["z1"] == [float(i)] * 3 for i, r in enumerate(got))
        assert all(r["schema"] == SCHEMA_VERSION and r["mode"] == "AUTO" for r in got)
        assert [r["seq"] for r in col.records("quadsil/3/mission")] == list(range(5))
        assert {enc for k, enc, _ in col.samples} == {"application/json"}
        st = pub.stats()
        assert st["topics"]["control"] == {"published": 500, "dropped": 0, "errors": 0}
        # An unserializable record is counted as an error by the worker, not raised.
        assert pub.publish("control", {"t_s": 9.0, "bad": object()})
        assert wait_until(lambda: pub.stats()["errors"] == 1)
        assert "bad" not in str(col.records("quadsil/3/control")[-1])
    finally:
        pub.close()
        col.close()


def test_close_sends_every_record_still_queued(router):
    """A process that ends (the simulator at --duration) closes its publisher right after its last records:
    those still in the worker's queue (up to WORKER_BATCH_S of them) go out before the session closes. Before
    the fix, close() dropped the publishers first and the worker lost the queued records uncounted (a SIL
    flight's recording came out ~10 short)."""
    col = Collector(port_of(router))
    pub = TelemetryPublisher(4, client_config([router.endpoint]))
    try:
        handshake(pub, col, 4)
        for i in range(300):
            assert pub.publish("control", {"t_s": i * 0.004})
        assert pub.publish("mission", {"t_s": 1.2, "event": "landed"})
        pub.close()  # at once: most of the 300 are still queued
        assert wait_until(lambda: len(col.records("quadsil/4/control")) == 300)
        assert [r["t_s"] for r in col.records("quadsil/4/control")] == [i * 0.004 for i in range(300)]
        assert wait_until(lambda: len(col.records("quadsil/4/mission")) == 1)
        assert pub.stats()["errors"] == 0
    finally:
        pub.close()
        col.close()


def test_each_process_has_its_own_liveliness_token_gone_on_close(router):
    """docs/telemetry.md: `quadsil/<sysid>/alive/<process>`, so one process vanishing shows while the other lives."""
    col = Collector(port_of(router))
    events = []
    live = col.session.liveliness().declare_subscriber(
        "quadsil/*/alive/*", lambda s: events.append((str(s.key_expr), s.kind)), history=True
    )
    sim = TelemetryPublisher(5, router.endpoint, process="simulator")  # an endpoint string is a client config
    ap = TelemetryPublisher(5, router.endpoint, process="autopilot")
    try:
        for p in ("simulator", "autopilot"):
            assert wait_until(lambda p=p: (f"quadsil/5/alive/{p}", zenoh.SampleKind.PUT) in events)
        got = []

        def queried() -> bool:  # the router may answer a query before the token reached it (a loaded machine)
            got[:] = sorted(
                str(r.ok.key_expr) for r in col.session.liveliness().get("quadsil/*/alive/*", timeout=2) if r.ok
            )
            return len(got) == 2

        assert wait_until(queried, timeout_s=10.0)
        assert got == ["quadsil/5/alive/autopilot", "quadsil/5/alive/simulator"]
        ap.close()
        assert wait_until(lambda: ("quadsil/5/alive/autopilot", zenoh.SampleKind.DELETE) in events)
        assert ("quadsil/5/alive/simulator", zenoh.SampleKind.DELETE) not in events
    finally:
        ap.close()
        sim.close()
        live.undeclare()
        col.close()


def test_process_name_must_be_a_key_chunk():
    for bad in ("", "a/b", "*", "x" * 65, None):
        with pytest.raises(ValueError, match="process"):
            TelemetryPublisher(1, "off", process=bad)


def test_queryables_answer_json_and_errors(router):
    col = Collector(port_of(router))
    pub = TelemetryPublisher(2, client_config([router.endpoint]))
    try:
        pub.declare_queryable("status", lambda: {"t_s": 4.5, "mode": "HOLD", "armed": True})
        pub.declare_queryable("params", lambda: 1 / 0)
        assert pub.wait_connected(10)

        def get(name):
            return list(col.session.get(f"quadsil/*/{name}", timeout=2.0))

        assert wait_until(lambda: get("status"), 5)
        (reply,) = get("status")
        assert str(reply.ok.key_expr) == "quadsil/2/status"
        assert json.loads(reply.ok.payload.to_bytes()) == {
            "schema": 1,
            "t_s": 4.5,
            "mode": "HOLD",
            "armed": True,
        }
        (bad,) = get("params")
        assert bad.err is not None and "ZeroDivisionError" in bad.err.payload.to_string()
        assert pub.stats()["errors"] == 1
    finally:
        pub.close()
        col.close()


def test_publisher_started_before_the_router_connects_when_it_appears():
    port = free_local_port()
    pub = TelemetryPublisher(4, client_config([endpoint(port)]))
    pub.declare_queryable("status", lambda: {"t_s": 1.0})
    try:
        assert not pub.publish("state", {"t_s": 0.0})
        with start_router(port, reuse=False):
            col = Collector(port)
            try:
                handshake(pub, col, 4)
                assert pub.publish("state", {"t_s": 1.0})
                assert wait_until(lambda: col.records("quadsil/4/state"))
                assert [r.ok for r in col.session.get("quadsil/4/status", timeout=2.0)][0] is not None
            finally:
                col.close()
    finally:
        pub.close()


class RouterProcess:
    """`python -m quadsil.zenoh_router` in a subprocess, stopped by pid."""

    def __init__(self, port):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "quadsil.zenoh_router", "--port", str(port), "--no-reuse"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        line = self.proc.stdout.readline()  # the router prints one line once it listens
        assert "listening on" in line, line
        # Drain the rest so the pipe never fills and blocks the router.
        threading.Thread(target=self.proc.stdout.read, daemon=True).start()

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()  # SIGKILL: the kernel closes its sockets at once, like a crash
        self.proc.wait(timeout=10)


def test_router_restart_drops_without_blocking_then_delivery_resumes():
    port = free_local_port()
    routers = [RouterProcess(port)]
    col = pub = None
    try:
        col = Collector(port)
        pub = TelemetryPublisher(6, client_config([endpoint(port)]))
        handshake(pub, col, 6)
        assert pub.publish("state", {"t_s": 1.0})
        assert wait_until(lambda: col.records("quadsil/6/state"))

        routers[0].kill()
        assert wait_until(lambda: not pub.connected, 5)
        t0 = time.perf_counter()
        results = [pub.publish("state", {"t_s": 2.0 + i}) for i in range(STREAM_HOLD + 10)]
        assert time.perf_counter() - t0 < wall_bound(0.5), load_described()  # measured ~25 ms
        assert all(results)  # held for recovery (the newest STREAM_HOLD), never blocking
        assert pub.stats()["topics"]["state"]["dropped"] == 10  # pushed out by newer ones: counted
        assert pub.stats()["state"] == "disconnected"

        routers.append(RouterProcess(port))  # same port; both clients reconnect by themselves
        assert wait_until(lambda: pub.connected, 10)

        def delivered():
            pub.publish("state", {"t_s": 100.0})
            return any(r["t_s"] == 100.0 for r in col.records("quadsil/6/state"))

        assert wait_until(delivered, 10, step_s=0.1)
        # a plain subscriber does not recover what was held (a recovering one does: the test below)
        assert not any(2.0 <= r["t_s"] < 100.0 for r in col.records("quadsil/6/state"))
        assert pub.stats()["errors"] == 0
    finally:
        if pub:
            pub.close()
        if col:
            col.close()
        for r in routers:
            r.kill()


def test_bad_configs_fail_at_construction_not_later(tmp_path):
    for bad in ("tcp/10.0.0.1:7447", tmp_path / "missing.json5", zenoh.Config()):
        with pytest.raises(UnsafeZenohConfig):
            TelemetryPublisher(1, bad)


# SIGKILL (a crash: the batch in flight is recovered too); SIGTERM is the soak's (tests/test_telemetry_sil.py)
@pytest.mark.parametrize("kind", [RouterProcess], ids=["sigkill"])
def test_reliable_topics_survive_router_restarts_and_every_gap_is_counted(kind, tmp_path):
    """Three router restarts: every mission event and every control record reaches the recorder once and in
    order (held while the router is away, recovered from the publisher's cache); nothing was dropped, so the
    sequence numbers show no gap (docs/telemetry.md, "Delivery")."""
    port = free_local_port()
    routers = [kind(port)]
    rec = pub = None
    n_events = n_ctrl = 0

    def burst(n, with_event):
        nonlocal n_events, n_ctrl
        for _ in range(n):
            pub.publish("control", {"t_s": n_ctrl * 0.02, "i": n_ctrl})
            n_ctrl += 1
            if with_event and n_ctrl % 5 == 0:
                assert pub.publish("mission", {"t_s": n_ctrl * 0.02, "event": "ItemReached", "i": n_events})
                n_events += 1
            time.sleep(0.004)

    try:
        rec = Recorder(tmp_path / "rec", config=client_config([endpoint(port)])).start()
        pub = TelemetryPublisher(6, client_config([endpoint(port)]), process="autopilot")
        assert pub.wait_connected(10)
        assert wait_until(lambda: pub.publish("control", {"t_s": -1.0}) and rec.counts.get("6/control"), 10, 0.05)
        for _ in range(3):
            burst(50, True)
            routers[-1].kill()
            burst(50, True)  # the router is away
            routers.append(kind(port))
            burst(100, True)  # reconnecting: the recorder's interest may reach the new router after ours
        assert wait_until(lambda: rec.counts.get("6/mission") == n_events, 15)
        burst(20, False)
        time.sleep(0.5)
        calls = sum(pub.stats()["topics"]["control"][k] for k in ("published", "dropped"))
    finally:
        if pub:
            pub.close()
        if rec:
            rec.stop()
        for r in routers:
            r.kill()
    lines = (tmp_path / "rec" / "6" / "mission.jsonl").read_text().splitlines()
    assert [json.loads(x)["rec"]["i"] for x in lines] == list(range(n_events))  # once each, in order
    gaps = json.loads((tmp_path / "rec" / "meta.json").read_text())["sequence"]
    print(f"\n{kind.__name__}: {n_events} events, control gaps {gaps['6/control']}")
    assert gaps["6/mission"]["missing"] == 0 and gaps["6/mission"]["duplicates"] == 0
    ctrl = gaps["6/control"]
    assert (ctrl["missing"], ctrl["dropped"], ctrl["duplicates"], ctrl["restarts"]) == (0, 0, 0, 0)
    assert ctrl["received"] == ctrl["last_seq"] + 1 - ctrl["first_seq"] and ctrl["last_seq"] == calls - 1  # all


def test_gap_tracker_separates_counted_drops_from_losses():
    """Records seq 0..9 with 3, 4 dropped by the publisher (tx_dropped 0→2) and 7 lost on the way."""
    tr = SequenceTracker()
    dropped = 0
    for seq in range(10):
        if seq in (3, 4):
            dropped += 1
            continue
        if seq == 7:
            continue
        tr.see("1/control", encode_record({"t_s": seq}, (seq, dropped)).encode())
    tr.see("1/control", encode_record({"t_s": 9}, (9, dropped)).encode())  # a duplicate
    tr.see("1/control", encode_record({"t_s": 0}, (0, 0)).encode())  # the process started again
    tr.see("1/other", b'{"schema":1,"t_s":0}')  # not ours: no tx fields, not tracked
    assert tr.as_dict() == {
        "1/control": {"received": 9, "first_seq": 0, "last_seq": 0, "missing": 3, "dropped": 2,
                      "duplicates": 1, "restarts": 1, "lost": 1}
    }
    assert tx_of(b'{"schema":1,"tx_seq":12,"tx_dropped":3,"t_s":1}') == (12, 3)


def test_changed_reports_transitions_only():
    with TelemetryPublisher(1, "off") as pub:
        assert [pub.changed("status", v) for v in ("a", "a", "b", "b", "a")] == [True, False, True, False, True]


def test_records_carry_tx_seq_and_stream_records_without_subscriber_are_counted_drops(router):
    pub = TelemetryPublisher(9, router.endpoint)
    col = None
    try:
        assert pub.wait_connected(10)
        assert pub.publish("control", {"t_s": 0.0})  # nobody subscribes: held in the cache for a recoverer
        col = Collector(port_of(router))  # a plain subscriber: gets what is published from now on
        handshake(pub, col, 9)
        assert wait_until(lambda: pub.publish("control", {"t_s": 1.0}) and col.records("quadsil/9/control"), 10)
        r = col.records("quadsil/9/control")[0]
        assert r["tx_seq"] >= 1 and r["tx_dropped"] == 0  # the first one is not lost: a recoverer has it
        assert list(r)[:3] == ["schema", "tx_seq", "tx_dropped"]
    finally:
        pub.close()
        if col:
            col.close()


def _held_records_all_arrive(router, sysid: int, make_stale) -> TelemetryPublisher:
    """Link a publisher and a subscriber, let `make_stale(pub)` corrupt one of the publisher's views, publish
    STREAM_HOLD + 100 `state` records: every one must arrive and none be counted as dropped. Returns the
    (closed) publisher for the caller's checks of what it re-read."""
    pub = TelemetryPublisher(sysid, router.endpoint)
    col = None
    try:
        col = Collector(port_of(router))
        handshake(pub, col, sysid)
        key_ = f"quadsil/{sysid}/state"
        assert wait_until(lambda: pub.publish("state", {"t_s": 0.0}) and col.records(key_), 10)
        make_stale(pub)
        n = STREAM_HOLD + 100
        for i in range(n):
            assert pub.publish("state", {"t_s": 1.0 + i})
            if i % 256 == 0:
                time.sleep(0.01)  # let the worker keep up: the queue bound is not what is tested
        assert wait_until(lambda: sum(r["t_s"] >= 1.0 for r in col.records(key_)) == n, 20)
        assert pub.stats()["topics"]["state"]["dropped"] == 0
        return pub
    finally:
        pub.close()
        if col:
            col.close()


def test_a_stale_link_count_is_reread_while_records_are_held(router):
    """The transport events' count can go stale too: a loaded run counted 129 `state` and 129 `motors` records
    as dropped after a router restart with none missing, while the matching re-read was skipped because the
    count read 0. While records are held the publisher reads the transports itself: with a router and a
    subscriber there, STREAM_HOLD + 100 records all arrive and none is counted as dropped."""
    def stale_count(pub):
        with pub._lock:
            pub._links = 0  # the count's stale word: no router, while one is linked

    pub = _held_records_all_arrive(router, 9, stale_count)
    assert pub._links >= 1  # counted again from the transports


def test_a_link_count_taken_from_the_transport_list_is_read_again():
    """The count adopted from session.info.transports() (above) can be a dying transport's, listed just after its
    DELETE event: the next recheck reads the list again, so the count falls back to 0 (a CI run's stats() said
    "connected" right after the router was killed). Without a router: a stand-in session lists no transport."""
    class _Info:
        def transports(self):
            return []

    class _Session:
        info = _Info()

    pub = TelemetryPublisher(12, client_config([endpoint(free_local_port())], open_timeout_ms=0))
    try:
        with pub._lock:
            pub._session, pub._links, pub._links_listed = _Session(), 1, True  # taken from the list, now stale
        assert pub._recheck_flowing("state") is False
        assert pub._links == 0 and not pub._links_listed
    finally:
        with pub._lock:
            pub._session = None
        pub.close()


def test_a_stale_matching_status_is_reread_while_records_are_held(router):
    """A listener's last word can go stale (once, in CI, False for 40 s after a router restart while every
    record arrived: 20 counted as dropped, none missing). While records are held the publisher re-reads the
    status itself, so a reachable subscriber gets STREAM_HOLD + 100 records with none counted as dropped."""
    def stale_matching(pub):
        pub._matching["state"] = False  # the listener's stale word (what the CI run showed)

    pub = _held_records_all_arrive(router, 8, stale_matching)
    assert pub._matching["state"] is True
