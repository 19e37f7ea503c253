"""`quadsil telemetry`: watch, record and query the vehicles' Zenoh telemetry (docs/telemetry.md).

    quadsil telemetry                                   # live one-line summary per vehicle, until Ctrl-C
    quadsil telemetry --record out/run1 --duration 60   # also write every sample to out/run1/recording.mcap
    quadsil telemetry --record out/run1 --format jsonl  # ... or to out/run1/<sysid>/<topic>.jsonl
    quadsil telemetry --foxglove                        # and serve it live to Foxglove on ws://127.0.0.1:8765
    quadsil telemetry --get status                      # ask every vehicle's `status` queryable once
    quadsil telemetry --bench                           # caller-side cost of TelemetryPublisher.publish()

`-q` keeps the summary lines, the totals and errors (stderr) only; `-v` adds debug lines.
`--connect tcp/127.0.0.1:PORT` picks the router (default the local one on 7447); `--config FILE` a JSON5
client config for a fleet. Every sample is handed from the Zenoh callback to a queue and processed on our own
thread, so a slow disk or terminal never stalls Zenoh and nothing is lost at the default rates.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import logging
import math
import os
import queue
import re
import signal
import statistics
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import orjson
import zenoh
import zenoh.ext

from gcs_scripts.recording import MCAP_FILE, McapRecordingWriter
from gcs_scripts.telemetry_gaps import SequenceTracker, tx_of
from quadsil_common.cli_logging import add_verbosity, setup_logging
from quadsil_common.files import write_atomically
from quadsil_common.telemetry import KEY_PREFIX, SCHEMA_VERSION, TelemetryPublisher, encode_record
from quadsil_common.zenoh_config import (
    DEFAULT_ENDPOINT,
    UnsafeZenohConfig,
    client_config,
    config_from_args,
    endpoint,
    free_local_port,
    router_config,
)

log = logging.getLogger("gcs_scripts.telemetry")  # not __name__: "__main__" when run with -m
ALL_KEYS = f"{KEY_PREFIX}/**"
ALIVE_KEYS = f"{KEY_PREFIX}/*/alive/*"  # quadsil/<sysid>/alive/<process>
META_FILE = "meta.json"
# After each batch the recorder's writer pauses this long (wall) before it looks at its queue again: one wake-up and
# one hand-over of the GIL per batch instead of per sample, as the publishers' worker (WORKER_BATCH_S in
# quadsil_common.telemetry). At ~2 000 samples a wall second (a demo flight) a batch holds ~20.
WRITER_BATCH_S = 0.01
ROUTES_KEPT = 1024  # keys whose file, count key and safety the writer remembers
ALIVE_FILE = "alive.jsonl"
FORMATS = ("mcap", "jsonl")  # recording formats (docs/telemetry.md, "Recording formats")
LAYOUTS = {
    "jsonl": "<sysid>/<topic>.jsonl lines {rx_s, key, rec}; <sysid>/alive.jsonl {rx_s, key, kind}",
    "mcap": f"{MCAP_FILE}: a channel per key (json, JSON Schema per topic), log_time = rx, publish_time = t_s",
}


def split_key(key: str) -> tuple[str, str]:
    """`quadsil/<sysid>/<topic...>` -> (sysid, topic); other keys -> ("_", key)."""
    parts = key.split("/", 2)
    if len(parts) == 3 and parts[0] == KEY_PREFIX:
        return parts[1], parts[2]
    return "_", key


def topic_file(topic: str) -> str:
    """File name of a topic inside a vehicle's directory (sub-keys `a/b` become `a.b.jsonl`)."""
    return topic.replace("/", ".") + ".jsonl"


def declare_recovering_subscriber(session: zenoh.Session, key_expr: str, callback, on_miss=None) -> list:
    """Subscribe `callback` to `key_expr` through Zenoh's `AdvancedSubscriber`, recovering what it missed.

    Heartbeat recovery and late-publisher detection: when a publisher's sequence numbers or heartbeat show a
    gap (a router that stopped with records in flight, or had no route to us yet), the missing records are
    fetched from the publisher's cache and delivered in order, once; a joiner also gets the cached records
    published before it subscribed. Only `AdvancedPublisher` samples can be recovered (every topic of
    `TelemetryPublisher`): plain publishers' samples come through too, but an AdvancedSubscriber lost a few
    of those in loaded runs. `on_miss(nb)` hears of records that could not be recovered. Returns what to
    undeclare. A stand-in session that is no `zenoh.Session` (tests) gets a plain subscriber.
    """
    if not isinstance(session, zenoh.Session):
        return [session.declare_subscriber(key_expr, callback)]
    sub = zenoh.ext.declare_advanced_subscriber(
        session,
        key_expr,
        callback,
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True),
        recovery=zenoh.ext.RecoveryConfig(heartbeat=True),
        subscriber_detection=True,
    )
    if on_miss is None:
        return [sub]
    return [sub.sample_miss_listener(lambda miss: on_miss(miss.nb)), sub]


def _extract(sample: zenoh.Sample) -> tuple[float, str, str, bytes, str]:
    """What we keep of a sample; taken in the Zenoh callback so the Sample is released at once."""
    kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
    return time.time(), str(sample.key_expr), kind, sample.payload.to_bytes(), str(sample.encoding)


def sample_line(rx_s: float, key: str, kind: str, payload: bytes, encoding: str) -> str:
    """One JSON Lines record: `{"rx_s": unix receive time, "key": ..., "rec": <the published JSON>}`.

    JSON payloads are spliced in verbatim (no re-encoding); others are kept as `text`, a delete as `kind`. Only
    strict JSON is spliced (orjson's parser: no NaN or Infinity, no number beyond a double, nesting to 1024
    deep), so every line is strict JSON; any other payload is kept whole as `text`.
    """
    head = f'{{"rx_s":{rx_s:.6f},"key":{json.dumps(key)}'
    if kind != "put":
        return f'{head},"kind":{json.dumps(kind)}}}\n'
    text = payload.decode("utf-8", errors="replace")
    if encoding.startswith("application/json") or encoding.startswith("text/json"):
        try:
            # a corrupt payload must not corrupt the line; orjson: ~6x faster than json.loads (an 856-byte
            # control record: 2.8 against 16.7 µs), and a deep nesting is a decode error here, not a
            # RecursionError that would lose the sample
            orjson.loads(text)
            return f'{head},"rec":{text}}}\n'
        except orjson.JSONDecodeError:
            pass
    return f'{head},"encoding":{json.dumps(encoding)},"text":{json.dumps(text)}}}\n'


class Recorder:
    """Writes every sample of `key_expr` to `directory/<sysid>/<topic>.jsonl`, liveliness to `alive.jsonl`;
    with `format="mcap"` all of them to `directory/recording.mcap` instead (`gcs_scripts.recording`).

    `start()` subscribes (on `session`, or its own client session from `config`); `stop()` undeclares, drains
    the queue, flushes and closes the files, writes `meta.json` and returns the counts per `<sysid>/<topic>`.
    Files are flushed whenever the queue runs empty, so a reader sees data within a fraction of a second.

    What the recorder will not do, counted in `problems` and `meta.json` instead: write outside `directory` (a
    key part that is not a safe file name component — `..`, `.`, empty, NUL, separators — is `refused`), open
    more than `max_files` files, hold more than `max_queue` samples (the excess is `dropped`), or die on a
    writer error (each one is counted in `write_errors`, the first per kind printed on stderr). Records of the
    reliable topics missed while the router was away are recovered from the publishers' caches (Zenoh's
    `AdvancedSubscriber`); those that could not be are counted in `unrecovered`. The publishers' sequence
    numbers give each key's gaps (`gaps`, `meta.json` "sequence"; `gcs_scripts.telemetry_gaps`). A directory
    that already holds a recording is never truncated: `existing="rotate"` (the default) moves it aside to
    `<dir>.1`, `<dir>.2`, … and `existing="refuse"` raises FileExistsError. `meta.json` is replaced atomically.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        session: zenoh.Session | None = None,
        config: zenoh.Config | None = None,
        key_expr: str = ALL_KEYS,
        *,
        existing: str = "rotate",
        max_queue: int = 100_000,
        max_files: int = 256,
        format: str = "jsonl",  # noqa: A002 - the CLI's --format
    ):
        if existing not in ("rotate", "refuse"):
            raise ValueError(f"existing must be 'rotate' or 'refuse', not {existing!r}")
        if format not in FORMATS:
            raise ValueError(f"format must be one of {', '.join(FORMATS)}, not {format!r}")
        self.format = format
        self._mcap: McapRecordingWriter | None = None
        self._mcap_channels: set[str] = set()  # keys with an MCAP channel (at most max_files, as files)
        self.directory = Path(directory)
        self.key_expr = key_expr
        self.existing, self.max_files = existing, max_files
        self.rotated_to: Path | None = None  # where an earlier recording in `directory` was moved
        self._session = session
        self._own_session = session is None
        self._config = config
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._files: dict[tuple[str, str], TextIO] = {}
        self._seen: set[tuple[str, str]] = set()
        self._counts: dict[str, int] = defaultdict(int)
        self._problems: dict[str, int] = {"refused": 0, "dropped": 0, "write_errors": 0, "unrecovered": 0}
        self._gaps = SequenceTracker()
        self._routes: dict[tuple[str, str], tuple[str, str, str, str]] = {}  # _route's, per (kind, key)
        self._said: set[str] = set()
        self._lock = threading.Lock()
        self._subs: list[Any] = []
        self._thread: threading.Thread | None = None
        self._started_s: float | None = None

    @property
    def counts(self) -> dict[str, int]:
        """Samples written so far, per `<sysid>/<topic>` (liveliness events under `<sysid>/alive`)."""
        with self._lock:
            return dict(self._counts)

    @property
    def gaps(self) -> dict[str, dict[str, int | None]]:
        """Per `<sysid>/<topic>`: received, missing, dropped (by the publisher), lost (= missing − dropped), ..."""
        with self._lock:
            return self._gaps.as_dict()

    @property
    def problems(self) -> dict[str, int]:
        """Samples not written: `refused` (unsafe key, too many files), `dropped` (queue full), `write_errors`."""
        with self._lock:
            return dict(self._problems)

    def start(self) -> Recorder:
        if self._thread is not None:
            return self
        if self._started_s is None:  # a restart after stop() appends to this recorder's own files
            self._make_directory()
        if self.format == "mcap":  # a restart after stop() begins the next file: recording-1.mcap, ...
            n, path = 0, self.directory / MCAP_FILE
            while path.exists():
                n += 1
                path = self.directory / f"recording-{n}.mcap"
            self._mcap = McapRecordingWriter(path)
        if self._session is None:
            conf = self._config if self._config is not None else client_config()
            conf.insert_json5("timestamping/enabled", "true")  # as the publishers' (quadsil_common.telemetry)
            self._session = zenoh.open(conf)
        self._started_s = time.time()
        self._write_meta(stopped_s=None)
        self._thread = threading.Thread(target=self._write_loop, name="telemetry-recorder", daemon=True)
        self._thread.start()
        self._subs += declare_recovering_subscriber(
            self._session, self.key_expr, lambda s: self.offer("s", _extract(s)), self._on_miss
        )
        self._subs.append(
            self._session.liveliness().declare_subscriber(
                ALIVE_KEYS, lambda s: self.offer("a", _extract(s)), history=True
            )
        )
        return self

    def offer(self, what: str, item: tuple[float, str, str, bytes, str]) -> None:
        """Queue one sample (``"s"``) or liveliness event (``"a"``) for the writer; a full queue drops it."""
        try:
            self._queue.put_nowait((what, item))
        except queue.Full:
            self._count_problem("dropped", "queue full: samples dropped (the disk is slower than the telemetry)")

    def _on_miss(self, nb: int) -> None:  # Zenoh thread
        with self._lock:
            self._problems["unrecovered"] += nb

    def stop(self) -> dict[str, int]:
        if self._thread is None:
            return self.counts
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()
        while self._thread.is_alive():  # the writer drains the queue; a full one only delays the sentinel
            try:
                self._queue.put(("stop", None), timeout=0.2)
                break
            except queue.Full:
                continue
        self._thread.join()
        self._thread = None
        for f in self._files.values():
            with contextlib.suppress(OSError):
                f.close()
        self._files.clear()
        stopped_s = time.time()
        if self._mcap is not None:
            try:
                self._mcap.close(self._meta(stopped_s))
            except Exception as e:  # noqa: BLE001 - the meta.json below still says what was recorded
                self._count_problem("write_errors", f"cannot close {self._mcap.path}: {type(e).__name__}: {e}")
            self._mcap = None
        self._write_meta(stopped_s=stopped_s)
        if self._own_session and self._session is not None:
            self._session.close()
            self._session = None
        return self.counts

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _make_directory(self) -> None:
        d = self.directory
        if d.is_symlink():
            raise FileExistsError(errno.EEXIST, "is a symlink: not recording into it", str(d))
        if d.exists() and (not d.is_dir() or any(d.iterdir())):
            if self.existing == "refuse":
                raise FileExistsError(errno.EEXIST, "holds a recording already (choose another directory)", str(d))
            n = 1
            while d.with_name(f"{d.name}.{n}").exists() or d.with_name(f"{d.name}.{n}").is_symlink():
                n += 1
            self.rotated_to = d.with_name(f"{d.name}.{n}")
            os.rename(d, self.rotated_to)
        d.mkdir(parents=True, exist_ok=True)

    def _count_problem(self, kind: str, message: str) -> None:
        with self._lock:
            self._problems[kind] += 1
            first = message not in self._said
            self._said.add(message)
        if first:
            print(f"telemetry recorder: {message} (counted in meta.json '{kind}')", file=sys.stderr, flush=True)

    def _file(self, sysid: str, name: str) -> TextIO | None:
        f = self._files.get((sysid, name))
        if f is None:
            if len(self._files) >= self.max_files:
                self._count_problem("refused", f"more than {self.max_files} topic files: further topics refused")
                return None
            d = self.directory / sysid
            d.mkdir(exist_ok=True)
            # New files are created exclusively (nothing earlier is truncated); a restarted recorder appends.
            mode = "a" if (sysid, name) in self._seen else "x"
            self._seen.add((sysid, name))
            f = self._files[(sysid, name)] = open(d / name, mode, encoding="utf-8")  # noqa: SIM115
        return f

    def _write_loop(self) -> None:
        """Write what is queued, a batch at a time: everything queued when the writer looks, then a pause of
        WRITER_BATCH_S, so that the Zenoh callbacks' puts do not wake it (and hand it the GIL) once a sample."""
        dirty: set[TextIO] = set()
        q = self._queue
        while True:
            try:
                batch = [q.get(timeout=0.2)]
            except queue.Empty:
                self._flush(dirty)
                continue
            while True:
                try:
                    batch.append(q.get_nowait())
                except queue.Empty:
                    break
            for what, item in batch:
                if what == "stop":
                    self._flush(dirty)
                    return
                try:
                    f = self._write_one(what, item)
                except Exception as e:  # noqa: BLE001 — the recorder keeps recording; the error is counted and said
                    self._count_problem("write_errors", f"cannot write a sample: {type(e).__name__}: {e}")
                    continue
                if f is not None:
                    dirty.add(f)
            self._flush(dirty)
            time.sleep(WRITER_BATCH_S)

    def _route(self, what: str, key: str) -> tuple[str, str, str, str]:
        """(sysid, file name, count key, why refused or "") of a sample's key; the last ROUTES_KEPT remembered."""
        route = self._routes.get((what, key))
        if route is None:
            sysid, topic = split_key(key)
            if what == "a":  # liveliness: quadsil/<sysid>/alive/<process> appearing (put) or vanishing (delete)
                name, count_key, topic = ALIVE_FILE, f"{sysid}/alive", "alive"
            else:
                name, count_key = topic_file(topic), f"{sysid}/{topic}"
            route = (sysid, name, count_key, unsafe_key_part(sysid) or unsafe_topic(topic))
            if len(self._routes) >= ROUTES_KEPT:  # hostile keys by the thousand: bounded, the oldest go
                del self._routes[next(iter(self._routes))]
            self._routes[(what, key)] = route
        return route

    def _write_one(self, what: str, item) -> TextIO | None:
        """Write one queued sample; returns its file, or None when its key is refused."""
        rx_s, key, kind, payload, encoding = item
        sysid, name, count_key, why = self._route(what, key)
        if what == "a":
            line = sample_line(rx_s, key, kind, b"", "")
        else:
            line = sample_line(rx_s, key, kind, payload, encoding)
        if why:
            self._count_problem("refused", f"key {key[:80]!r} refused: {why}")
            return None
        if self._mcap is not None:
            self._write_mcap(what, item, count_key)
            return None
        f = self._file(sysid, name)
        if f is None:
            return None
        f.write(line)
        with self._lock:
            self._counts[count_key] += 1
            if what != "a" and kind == "put":
                self._gaps.see(count_key, payload)
        return f

    def _write_mcap(self, what: str, item, count_key: str) -> None:
        rx_s, key, kind, payload, encoding = item
        if key not in self._mcap_channels:
            if len(self._mcap_channels) >= self.max_files:
                self._count_problem("refused", f"more than {self.max_files} channels: further keys refused")
                return
            self._mcap_channels.add(key)
        if what == "a":
            self._mcap.write_alive(rx_s, key, kind)
        else:
            tx = tx_of(payload) if kind == "put" else None
            self._mcap.write_sample(rx_s, key, kind, payload, encoding, tx[0] if tx else None)
        with self._lock:
            self._counts[count_key] += 1
            if what != "a" and kind == "put":
                self._gaps.see(count_key, payload)

    def _flush(self, dirty: set[TextIO]) -> None:
        if self._mcap is not None:  # closes the chunk at most every flush_every_s (a killed recorder loses less)
            try:
                self._mcap.maybe_flush()
            except Exception as e:  # noqa: BLE001
                self._count_problem("write_errors", f"cannot flush {self._mcap.path}: {type(e).__name__}: {e}")
        for f in dirty:
            try:
                f.flush()
            except OSError as e:
                self._count_problem("write_errors", f"cannot flush {getattr(f, 'name', '?')}: {e}")
        dirty.clear()

    def _write_meta(self, stopped_s: float | None) -> None:
        write_atomically(self.directory / META_FILE, json.dumps(self._meta(stopped_s), indent=2) + "\n")

    def _meta(self, stopped_s: float | None) -> dict[str, Any]:
        return {
            "format": self.format,
            "key_expr": self.key_expr,
            "schema": SCHEMA_VERSION,
            "started_unix_s": self._started_s,
            "stopped_unix_s": stopped_s,
            "counts": self.counts,
            "problems": self.problems,
            "sequence": self.gaps,
            "layout": LAYOUTS[self.format],
        }


_SAFE_PART = re.compile(r"[A-Za-z0-9_\-][A-Za-z0-9_.\-]{0,63}")


def unsafe_key_part(part: str) -> str:
    """Why ``part`` cannot be a file or directory name inside a recording ("" when it can): only letters,
    digits, ``_ - .``, not starting with ``.`` (so never ``.``/``..``), at most 64 characters."""
    if _SAFE_PART.fullmatch(part):
        return ""
    return f"{part[:20]!r} is not a safe path component"


def unsafe_topic(topic: str) -> str:
    """Why a topic (``a/b`` → file ``a.b.jsonl``) cannot be recorded; "" when it can."""
    if len(topic) > 200:  # the file name must stay within NAME_MAX (255)
        return f"topic of {len(topic)} characters is too long"
    for part in topic.split("/"):
        why = unsafe_key_part(part)
        if why:
            return why
    return ""


class _Vehicle:
    def __init__(self) -> None:
        self.alive: dict[str, bool] = {}  # process -> its liveliness token is there
        self.latest: dict[str, dict] = {}
        self.window: dict[str, int] = defaultdict(int)
        self.total: dict[str, int] = defaultdict(int)
        self.gaps = SequenceTracker()  # per topic, from the publishers' tx_seq / tx_dropped


def _fmt_vec(v: Any, fmt: str = "{:7.2f}") -> str:
    if isinstance(v, list) and all(isinstance(x, (int, float)) for x in v):
        return "(" + ", ".join(fmt.format(x) for x in v) + ")"
    return "-" if v is None else str(v)


class Monitor:
    """Per-vehicle latest status/state and receive rates, fed from a Zenoh callback through a queue."""

    def __init__(self, session: zenoh.Session, key_expr: str = ALL_KEYS):
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self.vehicles: dict[str, _Vehicle] = defaultdict(_Vehicle)
        q = self._q
        self._subs = [
            session.declare_subscriber(key_expr, lambda s: q.put((False, _extract(s)))),
            session.liveliness().declare_subscriber(
                ALIVE_KEYS, lambda s: q.put((True, _extract(s))), history=True
            ),
        ]

    def drain(self) -> None:
        """Process what arrived; only the newest `status`/`state` of each vehicle is parsed."""
        newest: dict[tuple[str, str], bytes] = {}
        while True:
            try:
                alive, (_, key, kind, payload, _enc) = self._q.get_nowait()
            except queue.Empty:
                break
            sysid, topic = split_key(key)
            v = self.vehicles[sysid]
            if alive:  # topic "alive/<process>"
                v.alive[topic.partition("/")[2] or "?"] = kind == "put"
                continue
            v.window[topic] += 1
            v.total[topic] += 1
            if kind == "put":
                newest[(sysid, topic)] = payload
                v.gaps.see(topic, payload)
        for (sysid, topic), payload in newest.items():
            try:
                rec = json.loads(payload)
            except ValueError:
                continue
            if isinstance(rec, dict):
                self.vehicles[sysid].latest[topic] = rec

    def lines(self, interval_s: float) -> list[str]:
        """One summary line per vehicle; resets the rate windows."""
        out = []
        for sysid in sorted(self.vehicles, key=lambda s: (len(s), s)):
            v = self.vehicles[sysid]
            status, state = v.latest.get("status", {}), v.latest.get("state", {})
            procs = ", ".join(f"{p} {'online' if up else 'offline'}" for p, up in sorted(v.alive.items()))
            procs = procs or "no liveliness"
            armed = {True: "armed   ", False: "disarmed"}.get(status.get("armed"), "-       ")
            vel = state.get("v_ned_m_s")
            speed = f"{math.sqrt(sum(x * x for x in vel)):5.2f}" if isinstance(vel, list) else "    -"
            t_s = state.get("t_s", status.get("t_s"))
            t_txt = f"{t_s:8.2f}" if isinstance(t_s, (int, float)) else "       -"
            rates = " ".join(f"{t} {n / interval_s:.1f}" for t, n in sorted(v.window.items()))
            gaps = [f"{t} {g.missing} ({g.lost} uncounted)" for t, g in sorted(v.gaps.topics.items()) if g.missing]
            if gaps:  # records missing between received ones, and how many of them the publisher did not count
                rates += " | missing " + ", ".join(gaps)
            out.append(
                f"sysid {sysid:>3} [{procs}] mode {status.get('mode', '-')!s:<10} {armed} t_s {t_txt}"
                f" p_ned_m {_fmt_vec(state.get('p_ned_m'))} speed {speed} m/s | rx Hz {rates or '-'}"
            )
            v.window.clear()
        return out

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


def query(session: zenoh.Session, name: str, timeout_s: float = 2.0) -> dict[str, Any]:
    """Ask every vehicle's `quadsil/<sysid>/<name>` queryable; {key: parsed reply or {"error": text}}."""
    out: dict[str, Any] = {}
    for reply in session.get(f"{KEY_PREFIX}/*/{name}", timeout=timeout_s):
        if reply.ok is not None:
            out[str(reply.ok.key_expr)] = json.loads(reply.ok.payload.to_bytes())
        else:
            out[f"error {len(out)}"] = {"error": reply.err.payload.to_string()}
    return out


def control_record_example(t_s: float = 0.0) -> dict[str, Any]:
    """A realistic autopilot `control` record (21 keys, 48 numbers) for benchmarks and tests."""
    v3 = [0.123456789, -1.23456789, 12.3456789]
    return {
        "t_s": t_s,
        "p_d_ned_m": v3,
        "v_d_ned_m_s": v3,
        "a_d_ned_m_s2": v3,
        "psi_d_rad": 0.01,
        "euler_d_rad": v3,
        "euler_rad": v3,
        "p_ned_m": v3,
        "s": v3,
        "z1": v3,
        "z2": v3,
        "e": v3,
        "eta_hat": v3,
        "zeta_hat": v3,
        "thrust_n": 19.62,
        "torque_nm": v3,
        "motor_cmd": [0.51, 0.52, 0.53, 0.54],
        "omega_frd_rad_s": v3,
        "v_ned_m_s": v3,
        "dt_s": 0.004,
        "mode": "AUTO",
    }


def bench_publish(n: int = 2500, rate_hz: float = 250.0) -> dict[str, float]:
    """Caller-side cost (µs) of `publish()` of a control record at `rate_hz` to a live subscriber; delivery.

    Hosts its own router on a free loopback port; the subscriber is another client session in this process.
    """
    port = free_local_port()
    router = zenoh.open(router_config(port))
    sub_session = zenoh.open(client_config([endpoint(port)]))
    got = [0]
    sub = sub_session.declare_subscriber(f"{KEY_PREFIX}/*/control", lambda s: got.__setitem__(0, got[0] + 1))
    pub = TelemetryPublisher(1, client_config([endpoint(port)]), rates={"control": None})
    try:
        if not pub.wait_connected(10.0):
            raise RuntimeError("bench: publisher did not connect")
        time.sleep(0.5)  # let the subscription reach the publisher
        period = 1.0 / rate_hz
        costs, json_costs = [], []
        rec = control_record_example()
        # Paced like the control loop (sleeping between calls, so caches are cold as they will be in flight).
        for label, out in (("publish", costs), ("json", json_costs)):
            t_next = time.perf_counter()
            for i in range(n):
                rec["t_s"] = i * period
                t0 = time.perf_counter_ns()
                if label == "publish":
                    pub.publish("control", rec)
                else:
                    encode_record(rec)
                out.append((time.perf_counter_ns() - t0) / 1e3)
                t_next += period
                time.sleep(max(0.0, t_next - time.perf_counter()))
        time.sleep(0.5)
        costs.sort()
        json_costs.sort()
        return {
            "publish_median_us": statistics.median(costs),
            "publish_p99_us": costs[int(0.99 * (n - 1))],
            "publish_max_us": costs[-1],
            "json_median_us": statistics.median(json_costs),  # what the worker thread spends per record
            "sent": n,
            "delivered": got[0],
            "rate_hz": rate_hz,
        }
    finally:
        pub.close()
        sub.undeclare()
        sub_session.close()
        router.close()


def _run_live(args, session: zenoh.Session, out: Callable[[str], None],
              say: Callable[[str], None] | None = None) -> int:
    """The live summary (``out``: summary lines and totals; ``say``: progress, default ``out``); errors on the
    ``gcs_scripts.telemetry`` logger (stderr)."""
    say = say or out
    try:
        recorder = (
            Recorder(args.record, session=session, existing="refuse", format=args.format).start()
            if args.record else None
        )
    except OSError as e:
        log.error("cannot record into %s: %s", args.record, e.strerror or e)
        return 2
    bridge = None
    if args.foxglove is not None:
        from gcs_scripts.foxglove_live import FoxgloveBridge

        try:
            bridge = FoxgloveBridge(session, args.foxglove).start()
        except (RuntimeError, OSError, ValueError) as e:  # the port is taken, or no port
            log.error("cannot serve Foxglove on 127.0.0.1:%s: %s", args.foxglove, e)
            if recorder:
                recorder.stop()
            return 2
        say(f"telemetry: Foxglove WebSocket on {bridge.url} (Foxglove: Open connection -> Foxglove WebSocket)")
    monitor = Monitor(session)
    stop = threading.Event()
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        old_handlers = {
            sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
        }
    t0 = time.monotonic()
    where = args.config or args.connect or DEFAULT_ENDPOINT
    say(
        f"telemetry: listening on {ALL_KEYS} via {where}"
        + (f", recording to {args.record}" if args.record else "")
    )
    next_print = t0 + args.interval
    try:
        while not stop.is_set():
            now = time.monotonic()
            if args.duration is not None and now - t0 >= args.duration:
                break
            stop.wait(min(0.1, max(0.0, next_print - now)))
            if time.monotonic() >= next_print:
                monitor.drain()
                for line in monitor.lines(args.interval):
                    out(f"[{time.monotonic() - t0:7.1f} s] {line}")
                next_print += args.interval
        monitor.drain()
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        monitor.close()
        if bridge is not None:
            bridge.stop()
        counts = recorder.stop() if recorder else {}
    total = {s: sum(v.total.values()) for s, v in monitor.vehicles.items()}
    if not any(total.values()):
        out(f"telemetry: nothing received on {ALL_KEYS} via {where}: is a vehicle running, a router there?")
        return 1
    for sysid, v in sorted(monitor.vehicles.items()):
        out(f"telemetry: sysid {sysid}: " + ", ".join(f"{t} {n}" for t, n in sorted(v.total.items())))
    if recorder:
        out(f"telemetry: wrote {sum(counts.values())} samples to {args.record}")
        if any(recorder.problems.values()):
            log.warning("not written: %s", recorder.problems)
    return 0


def _port(text: str) -> int:
    try:
        port = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a port number") from None
    if not 0 <= port <= 65535:
        raise argparse.ArgumentTypeError(f"{port} is not a TCP port (0..65535; 0 = any free one)")
    return port


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadsil telemetry", description=__doc__.split("\n")[0])
    ap.add_argument(
        "--connect", metavar="tcp/127.0.0.1:PORT", help="router to join (default tcp/127.0.0.1:7447)"
    )
    ap.add_argument(
        "--config", metavar="FILE", help="JSON5 client config instead (fleets; multicast must be off)"
    )
    ap.add_argument("--record", metavar="DIR", help="write every sample to DIR (see --format)")
    ap.add_argument(
        "--format", choices=FORMATS, default="mcap",
        help="recording format: mcap (DIR/recording.mcap, opens in Foxglove and PlotJuggler; the default) or "
        "jsonl (DIR/<sysid>/<topic>.jsonl)",
    )
    ap.add_argument(
        "--foxglove", metavar="PORT", nargs="?", type=_port, const=8765, default=None,
        help="serve the telemetry and a 3D scene to Foxglove on ws://127.0.0.1:PORT (default 8765)",
    )
    ap.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    ap.add_argument("--interval", type=float, default=1.0, help="seconds between summary lines")
    ap.add_argument(
        "--get", metavar="NAME", help="query quadsil/*/NAME once (e.g. status, params), print, exit"
    )
    ap.add_argument(
        "--bench", action="store_true", help="measure publish() cost on a private router, print, exit"
    )
    add_verbosity(ap)
    args = ap.parse_args(argv)
    setup_logging(args, "telemetry")

    if args.bench:
        r = bench_publish()
        for k, v in r.items():
            unit = " us" if k.endswith("_us") else ""
            print(f"telemetry_{k}: {v:.1f}{unit}" if isinstance(v, float) else f"telemetry_{k}: {v}")
        return 0 if r["delivered"] == r["sent"] else 1
    try:
        conf = config_from_args(args.connect, args.config)
    except UnsafeZenohConfig as e:
        log.error("%s", e)
        return 2
    if not args.config:
        # Wait for the router a bounded time, so a wrong port ends with a reason instead of a silent hang.
        conf.insert_json5("connect/timeout_ms", "5000")
    else:
        log.info("telemetry: connecting as %s says ...", args.config)
    conf.insert_json5("timestamping/enabled", "true")  # for the recovering subscriber, as the publishers'
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        log.error("cannot reach a Zenoh router (%s); is `quadsil up` running?", e)
        return 1
    try:
        if args.get:
            replies = query(session, args.get)
            for k, v in replies.items():
                print(f"{k}: {json.dumps(v)}")
            if not replies:
                log.error("no vehicle answers %s/*/%s", KEY_PREFIX, args.get)
            return 0 if replies else 1
        return _run_live(args, session, lambda s: print(s, flush=True), log.info)
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
