"""Vehicle-side telemetry on Zenoh: `TelemetryPublisher` (docs/telemetry.md, docs/contracts.md).

Telemetry never sits on the control path (docs/telemetry.md, "Delivery and cost"): `publish()` must not block or
raise, whether or not a router is there, and must cost the control loop only a few µs. Hence:

- the session is opened in a background thread (a client with no router waits in `zenoh.open`); until it is
  open, a stream record is dropped and counted (a reliable one is queued);
- `publish()` only snapshots the record (arrays -> lists, containers copied, ~5 µs) and queues it; a worker
  thread encodes JSON and calls `put`. The worker holds the GIL while it encodes, so whatever it does there
  delays the control loop of its process: it encodes with orjson (a 53-number control record: 12 µs where the
  standard library's `json` took 27 µs, mostly float formatting); the stream worker wakes once per
  `WORKER_BATCH_S` at most, taking everything queued meanwhile (one hand-over of the GIL per batch, not per
  record). Queues are bounded: full = drop + count;
- every topic goes out through Zenoh's `AdvancedPublisher` (`zenoh.ext`): a cache, sequence numbers with a
  heartbeat, publisher detection, `CongestionControl.BLOCK` on the worker (congestion fills our bounded queue,
  counted, instead of Zenoh's, silent), `express=False` (batched; `express=True` lost samples on a 2-core box);
- a record that cannot reach a subscriber — no router linked, or (streams) no subscriber matching yet, as after
  a router restart before the subscribers' interest reached the new router — is held in that cache for an
  `AdvancedSubscriber` with recovery (`gcs_scripts.telemetry`) to fetch, once and in order; the cache keeps
  the newest `STREAM_CACHE` / `RELIABLE_CACHE`, each older held one pushed out counts as dropped;
- streams (`state`, `motors`, `control`, any other topic) use priority `DATA_HIGH`; reliable topics (`mission`,
  `status`: what a report needs) `DATA`, on their own worker, held also before the session opens;
- every record is a JSON object (`application/json`): `"schema": SCHEMA_VERSION`, the publisher's `tx_seq`
  (this topic's publish() calls before it, dropped ones included) and `tx_dropped` (how many of those were
  dropped), then the caller's dict, so a subscriber sees every gap and which part of it was counted; `t_s`
  (simulated seconds) is the caller's and is kept as given. numpy arrays and scalars become lists and numbers,
  Enums their names, non-finite floats `null` (strict JSON, so REST and PlotJuggler can read it);
- keys are `quadsil/<sysid>/<topic>`; a liveliness token `quadsil/<sysid>/alive/<process>` lives as long as
  the session.

`should_publish(topic, t_s)` decimates on simulated time to `DEFAULT_RATES_HZ` (or the `rates` given), so a
250 Hz loop publishes `control` at 50 Hz without building the other 4 records of 5.
"""

from __future__ import annotations

import enum
import json
import logging
import math
import os
import queue
import re
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import orjson
import zenoh
import zenoh.ext

from quadsil_common.decimation import DEFAULT_RATES_HZ, Decimator, grid_next_usec  # noqa: F401 - re-exported
from quadsil_common.zenoh_config import check_config, client_config, load_config_file

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1
_NOTHING = object()
KEY_PREFIX = "quadsil"

# Low rate, must not be lost: queued across outages, BLOCK, cached for recovery, off the caller's thread.
RELIABLE_TOPICS = frozenset({"mission", "status"})
EVENT_TOPICS = RELIABLE_TOPICS  # the former name
# Bounds the memory a stalled worker can hold (~2 KB a record): 8192 is ~50 s of one process's streams.
# Only an unpaced burst (a loop that never waits, so the worker gets the GIL only every 5 ms) fills it; it is
# twice STREAM_HOLD, so a burst of a whole hold while the router is away is held, not dropped at the queue.
STREAM_QUEUE_SIZE = 8192
# The AdvancedPublisher's cache per topic, which holds the records that cannot reach a subscriber until one
# recovers them; it keeps the newest, so each held record beyond it pushes an older held one out (counted as
# dropped then). Reliable: 2 Hz status, 256 s of simulated time. Streams: 82 s of simulated time at 50 Hz,
# ~8 s of wall time at 10x real time (~1-2 KB a record: ~8 MB for the control topic's cache, which keeps the
# newest records whether held or not: peak RSS +4-5 MB a process in a recorded demo flight). What counts is
# the outage plus Zenoh's reconnection in wall time: in CI a router restart's telemetry once came back 3.4 s
# after the new router's spawn (another, under load, 5.7 s); at ~10x the 2048 held before (4.1 s) lost 189
# control records to the cache's end.
RELIABLE_CACHE = RELIABLE_HOLD = 512
EVENT_QUEUE_SIZE = RELIABLE_HOLD  # reliable records queued before the session has opened
STREAM_CACHE = STREAM_HOLD = 4096
# While stream records are held, every this-many-th one re-reads Zenoh's matching status (1 s at 50 Hz).
MATCHING_RECHECK = 50
# The stream worker's pause between two batches (wall clock): the latency it adds to a record, at most; the
# records a process publishes meanwhile (at 10x real time ~10 of the simulator's, ~5 of the autopilot's) go out
# in one go.
WORKER_BATCH_S = 0.01
HEARTBEAT_S = 0.5  # the AdvancedPublisher's heartbeat: a subscriber notices a lost last record within this


def key(sysid: int | str, topic: str) -> str:
    """`quadsil/<sysid>/<topic>`."""
    return f"{KEY_PREFIX}/{sysid}/{topic}"


def alive_key(sysid: int | str, process: str) -> str:
    """`quadsil/<sysid>/alive/<process>`: one liveliness token per process of a vehicle."""
    return key(sysid, f"alive/{process}")


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):  # numpy arrays and numpy scalars, without importing numpy here
        return o.tolist()
    if isinstance(o, enum.Enum):
        return o.name
    if isinstance(o, (set, frozenset)):
        return sorted(o)
    raise TypeError(f"{type(o).__name__} is not JSON serializable")


def snapshot(record: Mapping[str, Any]) -> dict[str, Any]:
    """Copy of a record that the caller may mutate afterwards (arrays updated in place, reused lists).

    A flat loop with exact type tests rather than recursion: this runs in the caller's control loop.
    """
    out = {}
    for k, v in record.items():
        t = type(v)
        if t is float or t is int or t is str or t is bool or v is None:
            out[k] = v
        elif t is list or t is tuple:
            out[k] = list(v)
        elif hasattr(v, "tolist"):  # numpy array or scalar
            out[k] = v.tolist()
        elif isinstance(v, Mapping):
            out[k] = snapshot(v)
        else:
            out[k] = v
    return out


def _finite(o: Any) -> Any:
    """Copy of `o` with NaN/inf replaced by None (slow path, only when a record holds one)."""
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, Mapping):
        return {k: _finite(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_finite(v) for v in o]
    try:
        return _finite(_json_default(o))
    except TypeError:
        return o


_LEAF = frozenset({float, int, str, bool, type(None)})


def _key(k: Any) -> str:
    """A dict key as JSON writes it (json's rule; an Enum by its name)."""
    if type(k) is str:
        return k
    if isinstance(k, enum.Enum):
        return k.name
    if isinstance(k, str):
        return str.__str__(k)
    if k is None or isinstance(k, bool):
        return json.dumps(k)
    if isinstance(k, int):
        return str(int(k))
    if isinstance(k, float):
        return json.dumps(float(k))  # 'NaN' / 'Infinity' for a non-finite key, as json does
    raise TypeError(f"keys must be str, int, float, bool or None, not {type(k).__name__}")


def _plain(o: Any) -> Any:
    """`o` in exact JSON types (dict with str keys, list, str, int, float, bool, None): numpy arrays and
    scalars as lists and numbers, every Enum by its name (str- and IntEnums too), sets as sorted lists, tuples
    and Mappings as lists and dicts, subclasses of str, int and float as their base value. TypeError for
    anything else. What orjson then writes needs no `default` (it would write an Enum by its value)."""
    t = type(o)
    if t in _LEAF:
        return o
    if t is list or t is tuple:
        return [x if type(x) in _LEAF else _plain(x) for x in o]
    if t is dict or isinstance(o, Mapping):
        return {(k if type(k) is str else _key(k)): (v if type(v) in _LEAF else _plain(v)) for k, v in o.items()}
    if isinstance(o, enum.Enum):
        return o.name
    if isinstance(o, str):
        return str.__str__(o)
    if isinstance(o, int):
        return int(o)
    if isinstance(o, float):
        return float(o)
    if isinstance(o, (list, tuple)):
        return [_plain(x) for x in o]
    return _plain(_json_default(o))


def encode_record(record: Mapping[str, Any], tx: tuple[int, int] | None = None) -> str:
    """The JSON text published for `record`: `{"schema": N, "tx_seq": n, "tx_dropped": d, ...record}` (the
    `tx` fields only when given, and these three always the publisher's, never a same-named key of the record),
    compact, strict (NaN and ±inf as null), in `_plain`'s types.

    orjson writes it (2 µs for a 53-number control record, and 9 µs for `_plain`'s walk, against 27 µs with
    `json`: this runs on the worker, holding the GIL); an integer beyond
    64 bits, which orjson refuses, sends the record through `json` instead (the same value). Floats are
    spelt the shortest way that reads back the same double (`1e-05` may come as `0.00001`)."""
    head = {"schema": SCHEMA_VERSION}
    if tx is not None:
        head.update(tx_seq=tx[0], tx_dropped=tx[1])
    plain = _plain({**head, **record, **head})  # the header first, and the publisher's: gap tracking reads it
    try:
        return orjson.dumps(plain).decode()  # orjson writes NaN and ±inf as null
    except TypeError:  # an integer beyond 64 bits
        return json.dumps(_finite(plain), separators=(",", ":"), allow_nan=False)


def _answer(k: str, fn: Callable[[], Any], on_error: Callable[[BaseException], None]):
    """A queryable's callback: reply `fn()` as JSON on `k`, or an error reply naming the exception."""

    def on_query(query: zenoh.Query) -> None:
        try:
            payload = encode_record(fn())
        except Exception as e:  # noqa: BLE001
            on_error(e)
            query.reply_err(f"{k}: {type(e).__name__}: {e}")
            return
        query.reply(k, payload, encoding=zenoh.Encoding.APPLICATION_JSON)

    return on_query


class TelemetryPublisher:
    """Publishes one vehicle's telemetry records on `quadsil/<sysid>/<topic>`.

    `config`: None = client of the local router tcp/127.0.0.1:7447; `"tcp/127.0.0.1:PORT"` = client of that
    router; a `zenoh.Config` (checked: loopback only, multicast off); a path to a JSON5 file (any endpoints,
    multicast must be off); or `"off"` (count and drop). A bad config raises `UnsafeZenohConfig` here, at
    start-up; after that nothing raises.
    `rates`: Hz of simulated time per topic, merged over `DEFAULT_RATES_HZ` (used by `should_publish`).
    `process`: this process's name in its liveliness token `quadsil/<sysid>/alive/<process>` (`simulator`,
    `autopilot`): a safe key chunk (letters, digits, `_`, `-`).
    """

    def __init__(
        self,
        sysid: int,
        config: zenoh.Config | str | os.PathLike | None = None,
        rates: Mapping[str, float | None] | None = None,
        process: str = "vehicle",
    ):
        if not isinstance(process, str) or not re.fullmatch(r"[A-Za-z0-9_-]{1,64}", process):
            raise ValueError(f"process must be a name of letters, digits, _ or -, got {process!r}")
        self.sysid = sysid
        self.process = process
        self.decimator = Decimator(rates)
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._connected = threading.Event()
        self._ready = False  # session open and publishers declared; plain bool: read on every publish()
        self._state = "connecting"
        self._session: zenoh.Session | None = None
        self._token = None
        self._pubs: dict[str, Any] = {}  # zenoh.Publisher or zenoh.ext.AdvancedPublisher
        self._queryables: dict[str, Callable[[], Any]] = {}
        self._declared: list[Any] = []
        self._links = 0
        self._links_listed = False  # the link count was last taken from session.info.transports()
        self._counts: dict[str, list[int]] = {}  # topic -> [published, dropped, errors]
        self._last_values: dict[str, Any] = {}  # changed()
        self._held: dict[str, int] = {}  # topic -> records queued in a row while they cannot reach a subscriber
        self._matching: dict[str, bool] = {}  # stream topic -> a subscriber is reachable (Zenoh's matching status)
        self._probes: dict[str, Any] = {}  # stream topic -> the plain publisher whose matching status that is
        self._last_error: str | None = None
        # SimpleQueue: put() is ~40 ns and never blocks; the bound is checked with qsize() (racy by a few).
        self._streams: queue.SimpleQueue = queue.SimpleQueue()
        self._events: queue.SimpleQueue = queue.SimpleQueue()
        self._workers: list[threading.Thread] = []

        if isinstance(config, str) and config == "off":
            self._config = None
            self._state = "off"
            return
        if config is None:
            self._config = client_config()
        elif isinstance(config, str) and config.startswith("tcp/"):
            self._config = client_config([config])
        elif isinstance(config, zenoh.Config):
            self._config = check_config(config)
        else:
            self._config = load_config_file(config)
        # The AdvancedPublisher's cache and its subscribers' recovery order records by timestamp (Zenoh's own
        # advanced pub/sub examples enable it); a client session does not stamp by default.
        self._config.insert_json5("timestamping/enabled", "true")
        self._opener = threading.Thread(target=self._open, name=f"zenoh-open-{sysid}", daemon=True)
        self._opener.start()

    # -- caller side: must stay cheap, must not block, must not raise --------------------------------------

    def should_publish(self, topic: str, t_s: float) -> bool:
        """True when `topic` is due at simulated time `t_s` (and remembers it); ask before building it."""
        return self.decimator.due(topic, t_s)

    def publish(self, topic: str, record: Mapping[str, Any]) -> bool:
        """Queue `record` for `quadsil/<sysid>/<topic>`; True if accepted, False if dropped (counted).

        The record is copied here, so the caller may reuse or mutate it right after the call.
        """
        try:
            # No lock on this hot path: under the GIL, setdefault is atomic, and callers (published, dropped)
            # and the worker (errors) touch different slots; only two threads publishing one topic could race.
            c = self._counts.get(topic) or self._counts.setdefault(topic, [0, 0, 0])
            if topic in RELIABLE_TOPICS:
                if self._closing.is_set() or self._config is None or self._events.qsize() >= EVENT_QUEUE_SIZE:
                    c[1] += 1  # closed, off, or the worker is that far behind
                    return False
                self._hold(topic, c, RELIABLE_HOLD, self._ready and self._links)
                q = self._events
            else:
                if not self._ready or self._streams.qsize() >= STREAM_QUEUE_SIZE:
                    c[1] += 1  # not open yet, closed, off, or the worker is behind
                    return False
                self._hold(topic, c, STREAM_HOLD, self._links and self._matching.get(topic, True))
                q = self._streams
            q.put((topic, snapshot(record), (c[0] + c[1], c[1])))
            c[0] += 1
            return True
        except Exception as e:  # noqa: BLE001 - telemetry must never take the vehicle down
            self._error(topic, e)
            return False

    def _hold(self, topic: str, c: list[int], limit: int, flowing: bool) -> None:
        """Count the records queued while they cannot reach a subscriber (no router linked; for streams, also
        no subscriber matching yet): they wait in the AdvancedPublisher's cache for the subscribers' recovery.
        The cache keeps the newest: from the `limit`-th held record on, each one pushes an older held one out
        of reach, and that one becomes a dropped record (`published` - 1, `dropped` + 1)."""
        if flowing:
            if self._held.get(topic):
                self._held[topic] = 0
            return
        held = self._held[topic] = self._held.get(topic, 0) + 1
        if held % MATCHING_RECHECK == 0 and self._recheck_flowing(topic):
            self._held[topic] = 0  # a subscriber was reachable after all: these records were not held
            return
        if held > limit:
            c[0] -= 1
            c[1] += 1

    def _recheck_flowing(self, topic: str) -> bool:
        """Read the matching status itself, not the listener's last word, and the transports when the events'
        link count reads 0. Once, a flight in CI kept a stale False for 40 s after a router restart while its
        records reached the subscriber (2068 counted as held, 20 as dropped, none missing). Later, with the
        matching re-read, a loaded run still counted 129 `state` and 129 `motors` records as dropped with none
        missing: a stale link count of 0 explains that, since it skipped the re-read. Only called while records
        are held, every MATCHING_RECHECK-th one. Reliable topics are held by the link alone."""
        linked = bool(self._links)
        if not linked or self._links_listed:
            session = self._session
            try:
                n_links = len(session.info.transports()) if session is not None else 0
            except Exception:  # noqa: BLE001 - closing: the session is gone; keep holding
                n_links = 0
            with self._lock:
                if n_links or self._links_listed:
                    # the events' count missed one: start it again from what is. A count taken from the list is
                    # read again at the next recheck: a list read just after a router died may still show its
                    # transport, and no later event would correct that count (stats() said "connected")
                    self._links, self._links_listed = n_links, n_links > 0
            linked = n_links > 0
        if not linked:
            return False
        if topic in RELIABLE_TOPICS:
            return True
        probe = self._probes.get(topic)
        if probe is None:
            return False
        try:
            matching = probe.matching_status.matching
        except Exception:  # noqa: BLE001 - closing: the probe is undeclared; keep holding
            return False
        self._matching[topic] = matching
        return matching

    def changed(self, topic: str, value: Any) -> bool:
        """True when `value` differs from the one last given for `topic` (and remembers it): a record that
        must also go out on a transition, between its decimated samples (the autopilot's `status`)."""
        last = self._last_values.get(topic, _NOTHING)
        self._last_values[topic] = value
        return last != value

    def maybe_publish(self, topic: str, record: Mapping[str, Any]) -> bool:
        """`publish` if `should_publish(topic, record["t_s"])`; for records that are cheap to build anyway."""
        if not self.should_publish(topic, record.get("t_s", 0.0)):
            return False
        return self.publish(topic, record)

    def declare_queryable(self, name: str, fn: Callable[[], Any]) -> None:
        """Answer `get quadsil/<sysid>/<name>` with `fn()` as JSON (e.g. `params`, `status`).

        `fn` runs on a Zenoh thread: it must return quickly (a copy of the latest values, not a computation).
        Declared now if the session is open, else as soon as it opens.
        """
        with self._lock:
            self._queryables[name] = fn
            if self._session is not None:
                self._declare_queryable(self._session, name, fn)

    def stats(self) -> dict[str, Any]:
        """Totals and per-topic counts: `published` (queued for Zenoh), `dropped` (no link, full, off)."""
        with self._lock:
            topics = {
                t: {"published": c[0], "dropped": c[1], "errors": c[2]} for t, c in list(self._counts.items())
            }
            state = self._state
            if state == "connected" and not self._links:
                state = "disconnected"
        return {
            "state": state,
            "published": sum(t["published"] for t in topics.values()),
            "dropped": sum(t["dropped"] for t in topics.values()),
            "errors": sum(t["errors"] for t in topics.values()),
            "topics": topics,
            "last_error": self._last_error,
        }

    @property
    def connected(self) -> bool:
        """Session open and linked to at least one router/peer right now."""
        return self._ready and self._links > 0

    def wait_connected(self, timeout_s: float) -> bool:
        """Wait up to `timeout_s` for the session to open and link (tests and tools, not the control loop)."""
        deadline = time.monotonic() + timeout_s
        while not self.connected:
            if time.monotonic() > deadline or self._closing.is_set():
                return False
            time.sleep(0.01)
        return True

    def close(self) -> None:
        """Take no more records, let the workers send what is queued, then undeclare the liveliness token and
        close the session; idempotent, safe from any thread. (The publishers stay until the workers are done:
        a worker that found them gone lost the records still queued, uncounted; with WORKER_BATCH_S up to
        10 ms of them.)"""
        with self._lock:
            if self._closing.is_set():
                return
            self._closing.set()
            self._ready = False
            if self._state != "off":
                self._state = "closed"
        for q in (self._streams, self._events):
            q.put(None)  # behind every queued record: a worker sends those first
        for w in self._workers:
            w.join(timeout=2.0)  # a worker stuck in a BLOCK put is a daemon and dies with the session
        with self._lock:
            session, self._session = self._session, None
            token, self._token = self._token, None
            self._pubs = {}
        if session is not None:
            try:
                if token is not None:
                    token.undeclare()
                session.close()
            except Exception as e:  # noqa: BLE001
                self._error("session", e)

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals ------------------------------------------------------------------------------------------

    def _count(self, topic: str, idx: int) -> None:
        c = self._counts.get(topic) or self._counts.setdefault(topic, [0, 0, 0])
        c[idx] += 1

    def _error(self, topic: str, e: BaseException) -> None:
        self._count(topic, 2)
        first = self._last_error is None
        self._last_error = f"{topic}: {type(e).__name__}: {e}"
        (log.warning if first else log.debug)("telemetry %s", self._last_error)

    def _open(self) -> None:
        """Background: open the session (retry if the config makes open() fail fast), declare everything."""
        delay_s = 0.25
        session = None
        while not self._closing.is_set():
            try:
                session = zenoh.open(self._config)
                break
            except Exception as e:  # noqa: BLE001 - e.g. a user config with connect timeout 0 and no router yet
                log.debug("zenoh open failed (%s), retrying in %.2f s", e, delay_s)
                self._closing.wait(delay_s)
                delay_s = min(2 * delay_s, 2.0)
        if session is None:
            return
        try:
            # Track whether any transport is up, so publish() can count drops while the router is away.
            listener = session.info.declare_transport_events_listener(self._on_transport, history=True)
            self._declared.append(listener)
            token = session.liveliness().declare_token(alive_key(self.sysid, self.process))
        except Exception as e:  # noqa: BLE001
            self._error("session", e)
            session.close()
            return
        with self._lock:
            if self._closing.is_set():  # close() ran while we were opening
                token.undeclare()
                session.close()
                return
            self._session, self._token = session, token
            for topic in DEFAULT_RATES_HZ:
                self._pubs[topic] = self._new_publisher(session, topic)
            for name, fn in self._queryables.items():
                self._declare_queryable(session, name, fn)
            for name, q in (("streams", self._streams), ("events", self._events)):
                pause = WORKER_BATCH_S if name == "streams" else 0.0  # events: low rate, sent at once
                w = threading.Thread(target=self._work, args=(q, pause), name=f"zenoh-{name}", daemon=True)
                w.start()
                self._workers.append(w)
            self._state = "connected"
            self._ready = True
        self._connected.set()

    def _on_transport(self, event) -> None:
        # Zenoh thread: just count, never block.
        with self._lock:
            self._links = max(0, self._links + (1 if event.kind == zenoh.SampleKind.PUT else -1))

    def _new_publisher(self, session: zenoh.Session, topic: str):
        """Every topic through Zenoh's AdvancedPublisher: a cache, sequence numbers with a heartbeat, publisher
        detection, so that a recovering subscriber fetches what a router took down with it (the batch in
        flight when it stopped: one record per stream topic per restart before) or swallowed."""
        reliable = topic in RELIABLE_TOPICS
        # BLOCK, on the worker (never the caller): under congestion the worker waits and our bounded queue
        # fills, so every lost record is one publish() dropped and counted. DROP let Zenoh discard records
        # silently in a full tx queue (seen as gaps in tx_seq on the loaded 2-core machine).
        pub = zenoh.ext.declare_advanced_publisher(
            session,
            key(self.sysid, topic),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            congestion_control=zenoh.CongestionControl.BLOCK,
            priority=zenoh.Priority.DATA if reliable else zenoh.Priority.DATA_HIGH,
            express=False,
            cache=zenoh.ext.CacheConfig(RELIABLE_CACHE if reliable else STREAM_CACHE),
            sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=HEARTBEAT_S),
            publisher_detection=True,
        )
        if reliable:
            return pub
        # Whether a subscriber is reachable, kept current by Zenoh (a Zenoh thread: just store it). After a
        # router restart it turns true only once a subscriber's interest reached the new router, so a stream
        # record is never handed to a router that would discard it: it is dropped here and counted. An
        # AdvancedPublisher has no matching status: a plain publisher on the same key, never put to, has.
        probe = session.declare_publisher(key(self.sysid, topic))
        matching = self._matching
        self._declared += [probe, probe.declare_matching_listener(lambda st: matching.__setitem__(topic, st.matching))]
        self._matching[topic] = probe.matching_status.matching
        self._probes[topic] = probe
        return pub

    def _declare_publisher(self, topic: str):
        with self._lock:
            pub = self._pubs.get(topic)
            if pub is None:
                if self._session is None:
                    raise RuntimeError("session not open")
                pub = self._pubs[topic] = self._new_publisher(self._session, topic)
            return pub

    def _declare_queryable(self, session: zenoh.Session, name: str, fn: Callable[[], Any]) -> None:
        k = key(self.sysid, name)
        self._declared.append(session.declare_queryable(k, _answer(k, fn, lambda e: self._error(name, e))))

    def _work(self, q: queue.SimpleQueue, pause_s: float = 0.0) -> None:
        """Worker: encode and put, in order, until close() sends None. It sleeps on the queue for a record,
        sends it and all that came meanwhile, then (the stream worker: ``pause_s`` = WORKER_BATCH_S) pauses
        before it looks again; the reliable topics' worker sends each record at once (2 Hz and events: nothing
        to gain, and with the pause the router-restart soak lost a whole outage's status records, uncounted,
        in one of ~9 runs; 0 of 6 without; docs/telemetry.md). In lockstep at 10x real time the pair publishes
        ~1500 records a wall second (the simulator 1000), and a wake-up per record (a context switch and a
        hand-over of the GIL in the middle of the control loop's socket calls) cost the loop more than the
        encoding itself (docs/telemetry.md, "Delivery and cost")."""
        while True:
            item = q.get()
            while item is not None:
                topic, record, tx = item
                try:
                    pub = self._pubs.get(topic) or self._declare_publisher(topic)  # new topic: declare once
                    pub.put(encode_record(record, tx))  # a BLOCK put (events) may wait here, never in the caller
                except Exception as e:  # noqa: BLE001
                    if not self._closing.is_set():
                        self._error(topic, e)
                try:
                    item = q.get_nowait()
                except queue.Empty:
                    break
            if item is None:
                return
            if pause_s > 0.0:
                time.sleep(pause_s)
