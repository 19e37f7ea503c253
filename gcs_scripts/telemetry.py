"""`quadsil telemetry`: watch, record and query the vehicles' Zenoh telemetry (docs/telemetry.md).

    quadsil telemetry                                   # live one-line summary per vehicle, until Ctrl-C
    quadsil telemetry --record out/run1 --duration 60   # also write every sample to out/run1/<sysid>/*.jsonl
    quadsil telemetry --get status                      # ask every vehicle's `status` queryable once
    quadsil telemetry --bench                           # caller-side cost of TelemetryPublisher.publish()

`--connect tcp/127.0.0.1:PORT` picks the router (default the local one on 7447); `--config FILE` a JSON5
client config for a fleet. Every sample is handed from the Zenoh callback to a queue and processed on our own
thread, so a slow disk or terminal never stalls Zenoh and nothing is lost at the default rates.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import signal
import statistics
import sys
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

import zenoh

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

ALL_KEYS = f"{KEY_PREFIX}/**"
ALIVE_KEYS = f"{KEY_PREFIX}/*/alive"
META_FILE = "meta.json"
ALIVE_FILE = "alive.jsonl"


def split_key(key: str) -> tuple[str, str]:
    """`quadsil/<sysid>/<topic...>` -> (sysid, topic); other keys -> ("_", key)."""
    parts = key.split("/", 2)
    if len(parts) == 3 and parts[0] == KEY_PREFIX:
        return parts[1], parts[2]
    return "_", key


def topic_file(topic: str) -> str:
    """File name of a topic inside a vehicle's directory (sub-keys `a/b` become `a.b.jsonl`)."""
    return topic.replace("/", ".") + ".jsonl"


def _extract(sample: zenoh.Sample) -> tuple[float, str, str, bytes, str]:
    """What we keep of a sample; taken in the Zenoh callback so the Sample is released at once."""
    kind = "put" if sample.kind == zenoh.SampleKind.PUT else "delete"
    return time.time(), str(sample.key_expr), kind, sample.payload.to_bytes(), str(sample.encoding)


def sample_line(rx_s: float, key: str, kind: str, payload: bytes, encoding: str) -> str:
    """One JSON Lines record: `{"rx_s": unix receive time, "key": ..., "rec": <the published JSON>}`.

    JSON payloads are spliced in verbatim (no re-encoding); others are kept as `text`, a delete as `kind`.
    """
    head = f'{{"rx_s":{rx_s:.6f},"key":{json.dumps(key)}'
    if kind != "put":
        return f'{head},"kind":{json.dumps(kind)}}}\n'
    text = payload.decode("utf-8", errors="replace")
    if encoding.startswith("application/json") or encoding.startswith("text/json"):
        try:
            json.loads(text)  # a corrupt payload must not corrupt the line
            return f'{head},"rec":{text}}}\n'
        except ValueError:
            pass
    return f'{head},"encoding":{json.dumps(encoding)},"text":{json.dumps(text)}}}\n'


class Recorder:
    """Writes every sample of `key_expr` to `directory/<sysid>/<topic>.jsonl`, liveliness to `alive.jsonl`.

    `start()` subscribes (on `session`, or its own client session from `config`); `stop()` undeclares, drains
    the queue, flushes and closes the files, writes `meta.json` and returns the counts per `<sysid>/<topic>`.
    Files are flushed whenever the queue runs empty, so a reader sees data within a fraction of a second.
    """

    def __init__(
        self,
        directory: str | os.PathLike,
        session: zenoh.Session | None = None,
        config: zenoh.Config | None = None,
        key_expr: str = ALL_KEYS,
    ):
        self.directory = Path(directory)
        self.key_expr = key_expr
        self._session = session
        self._own_session = session is None
        self._config = config
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._files: dict[tuple[str, str], TextIO] = {}
        self._seen: set[tuple[str, str]] = set()
        self._counts: dict[str, int] = defaultdict(int)
        self._lock = threading.Lock()
        self._subs: list[Any] = []
        self._thread: threading.Thread | None = None
        self._started_s: float | None = None

    @property
    def counts(self) -> dict[str, int]:
        """Samples written so far, per `<sysid>/<topic>` (liveliness events under `<sysid>/alive`)."""
        with self._lock:
            return dict(self._counts)

    def start(self) -> Recorder:
        if self._thread is not None:
            return self
        self.directory.mkdir(parents=True, exist_ok=True)
        if self._session is None:
            self._session = zenoh.open(self._config if self._config is not None else client_config())
        self._started_s = time.time()
        self._write_meta(stopped_s=None)
        self._thread = threading.Thread(target=self._write_loop, name="telemetry-recorder", daemon=True)
        self._thread.start()
        q = self._queue
        self._subs.append(
            self._session.declare_subscriber(self.key_expr, lambda s: q.put(("s", _extract(s))))
        )
        self._subs.append(
            self._session.liveliness().declare_subscriber(
                ALIVE_KEYS, lambda s: q.put(("a", _extract(s))), history=True
            )
        )
        return self

    def stop(self) -> dict[str, int]:
        if self._thread is None:
            return self.counts
        for sub in self._subs:
            sub.undeclare()
        self._subs.clear()
        self._queue.put(("stop", None))
        self._thread.join()
        self._thread = None
        for f in self._files.values():
            f.close()
        self._files.clear()
        self._write_meta(stopped_s=time.time())
        if self._own_session and self._session is not None:
            self._session.close()
            self._session = None
        return self.counts

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _file(self, sysid: str, name: str) -> TextIO:
        f = self._files.get((sysid, name))
        if f is None:
            d = self.directory / sysid
            d.mkdir(parents=True, exist_ok=True)
            # Truncate on first open, append if this recorder is started again after a stop().
            mode = "a" if (sysid, name) in self._seen else "w"
            self._seen.add((sysid, name))
            f = self._files[(sysid, name)] = open(d / name, mode, encoding="utf-8")  # noqa: SIM115
        return f

    def _write_loop(self) -> None:
        dirty: set[TextIO] = set()
        while True:
            try:
                what, item = self._queue.get(timeout=0.2)
            except queue.Empty:
                for f in dirty:
                    f.flush()
                dirty.clear()
                continue
            if what == "stop":
                return
            rx_s, key, kind, payload, encoding = item
            if what == "a":  # liveliness: quadsil/<sysid>/alive appearing (put) or vanishing (delete)
                sysid, _ = split_key(key)
                name, count_key = ALIVE_FILE, f"{sysid}/alive"
                line = sample_line(rx_s, key, kind, b"", "")
            else:
                sysid, topic = split_key(key)
                name, count_key = topic_file(topic), f"{sysid}/{topic}"
                line = sample_line(rx_s, key, kind, payload, encoding)
            f = self._file(sysid, name)
            f.write(line)
            dirty.add(f)
            with self._lock:
                self._counts[count_key] += 1
            if self._queue.empty():
                for f in dirty:
                    f.flush()
                dirty.clear()

    def _write_meta(self, stopped_s: float | None) -> None:
        meta = {
            "key_expr": self.key_expr,
            "schema": SCHEMA_VERSION,
            "started_unix_s": self._started_s,
            "stopped_unix_s": stopped_s,
            "counts": self.counts,
            "layout": "<sysid>/<topic>.jsonl lines {rx_s, key, rec}; <sysid>/alive.jsonl {rx_s, key, kind}",
        }
        (self.directory / META_FILE).write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")


class _Vehicle:
    def __init__(self) -> None:
        self.alive: bool | None = None
        self.latest: dict[str, dict] = {}
        self.window: dict[str, int] = defaultdict(int)
        self.total: dict[str, int] = defaultdict(int)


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
            if alive:
                v.alive = kind == "put"
                continue
            v.window[topic] += 1
            v.total[topic] += 1
            if kind == "put":
                newest[(sysid, topic)] = payload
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
            online = {True: "online ", False: "offline", None: "?      "}[v.alive]
            armed = {True: "armed   ", False: "disarmed"}.get(status.get("armed"), "-       ")
            vel = state.get("v_ned_m_s")
            speed = f"{math.sqrt(sum(x * x for x in vel)):5.2f}" if isinstance(vel, list) else "    -"
            t_s = state.get("t_s", status.get("t_s"))
            t_txt = f"{t_s:8.2f}" if isinstance(t_s, (int, float)) else "       -"
            rates = " ".join(f"{t} {n / interval_s:.1f}" for t, n in sorted(v.window.items()))
            out.append(
                f"sysid {sysid:>3} {online} mode {status.get('mode', '-')!s:<10} {armed} t_s {t_txt}"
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


def _run_live(args, session: zenoh.Session, out: Callable[[str], None]) -> int:
    recorder = Recorder(args.record, session=session).start() if args.record else None
    monitor = Monitor(session)
    stop = threading.Event()
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        old_handlers = {
            sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
        }
    t0 = time.monotonic()
    where = args.config or args.connect or DEFAULT_ENDPOINT
    out(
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
        counts = recorder.stop() if recorder else {}
    total = {s: sum(v.total.values()) for s, v in monitor.vehicles.items()}
    if not any(total.values()):
        out(f"telemetry: nothing received on {ALL_KEYS} via {where}: is a vehicle running, a router there?")
        return 1
    for sysid, v in sorted(monitor.vehicles.items()):
        out(f"telemetry: sysid {sysid}: " + ", ".join(f"{t} {n}" for t, n in sorted(v.total.items())))
    if recorder:
        out(f"telemetry: wrote {sum(counts.values())} samples to {args.record}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadsil telemetry", description=__doc__.split("\n")[0])
    ap.add_argument(
        "--connect", metavar="tcp/127.0.0.1:PORT", help="router to join (default tcp/127.0.0.1:7447)"
    )
    ap.add_argument(
        "--config", metavar="FILE", help="JSON5 client config instead (fleets; multicast must be off)"
    )
    ap.add_argument("--record", metavar="DIR", help="write every sample to DIR/<sysid>/<topic>.jsonl")
    ap.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    ap.add_argument("--interval", type=float, default=1.0, help="seconds between summary lines")
    ap.add_argument(
        "--get", metavar="NAME", help="query quadsil/*/NAME once (e.g. status, params), print, exit"
    )
    ap.add_argument(
        "--bench", action="store_true", help="measure publish() cost on a private router, print, exit"
    )
    args = ap.parse_args(argv)

    if args.bench:
        r = bench_publish()
        for k, v in r.items():
            unit = " us" if k.endswith("_us") else ""
            print(f"telemetry_{k}: {v:.1f}{unit}" if isinstance(v, float) else f"telemetry_{k}: {v}")
        return 0 if r["delivered"] == r["sent"] else 1
    try:
        conf = config_from_args(args.connect, args.config)
    except UnsafeZenohConfig as e:
        print(f"telemetry: {e}", file=sys.stderr)
        return 2
    if not args.config:
        # Wait for the router a bounded time, so a wrong port ends with a reason instead of a silent hang.
        conf.insert_json5("connect/timeout_ms", "5000")
    else:
        print(f"telemetry: connecting as {args.config} says ...", flush=True)
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        print(f"telemetry: cannot reach a Zenoh router ({e}); is `quadsil up` running?", file=sys.stderr)
        return 1
    try:
        if args.get:
            replies = query(session, args.get)
            for k, v in replies.items():
                print(f"{k}: {json.dumps(v)}")
            if not replies:
                print(f"telemetry: no vehicle answers {KEY_PREFIX}/*/{args.get}", file=sys.stderr)
            return 0 if replies else 1
        return _run_live(args, session, lambda s: print(s, flush=True))
    finally:
        session.close()


if __name__ == "__main__":
    sys.exit(main())
