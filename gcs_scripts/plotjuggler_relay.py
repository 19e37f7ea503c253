"""Relay quadsil telemetry from Zenoh to PlotJuggler's "UDP Server" streamer (JSON parser), as an example.

PlotJuggler has no Zenoh streamer. Start PlotJuggler, Streaming: "UDP Server", port 9870, message protocol
JSON, tick "use field as timestamp if available" with field `timestamp`; then

    python -m gcs_scripts.plotjuggler_relay [--connect tcp/127.0.0.1:7447] [--udp 127.0.0.1:9870] [-v | -q]

Each sample becomes one datagram: a flat JSON object `{"timestamp": t_s, "quadsil/1/control/z1/0": ..., ...}`
(simulated seconds as the time axis; lists expanded by index, nested objects by name; strings and bools
dropped or turned to 0/1, since PlotJuggler plots numbers).
"""

from __future__ import annotations

import argparse
import json
import logging
import queue
import signal
import socket
import sys
import threading
import time
from collections.abc import Mapping
from typing import Any

import zenoh

from quadsil_common.cli_logging import add_verbosity, setup_logging
from quadsil_common.ports import LOCALHOST
from quadsil_common.telemetry import KEY_PREFIX
from quadsil_common.zenoh_config import UnsafeZenohConfig, config_from_args

DEFAULT_UDP_PORT = 9870  # PlotJuggler's UDP Server default


def flatten(prefix: str, value: Any, out: dict[str, float]) -> dict[str, float]:
    """Numbers of `value` under `prefix/...` names (lists by index, dicts by key); others are skipped."""
    if isinstance(value, bool):
        out[prefix] = float(value)
    elif isinstance(value, (int, float)):
        out[prefix] = float(value)
    elif isinstance(value, Mapping):
        for k, v in value.items():
            flatten(f"{prefix}/{k}", v, out)
    elif isinstance(value, list):
        for i, v in enumerate(value):
            flatten(f"{prefix}/{i}", v, out)
    return out


def to_datagram(key: str, record: Mapping[str, Any], time_field: str = "t_s") -> bytes | None:
    """The UDP payload for one sample, or None if the record has nothing to plot."""
    flat: dict[str, float] = {}
    for k, v in record.items():
        if k != "schema":
            flatten(f"{key}/{k}", v, flat)
    if not flat:
        return None
    t = record.get(time_field)
    head = {"timestamp": float(t)} if isinstance(t, (int, float)) and not isinstance(t, bool) else {}
    # NaN is not JSON; PlotJuggler's parser rejects the whole datagram, so leave such values out.
    body = {k: v for k, v in flat.items() if v == v and v not in (float("inf"), float("-inf"))}
    return json.dumps({**head, **body}, separators=(",", ":")).encode()


def parse_udp(target: str) -> tuple[str, int]:
    """`HOST:PORT` (HOST must be 127.0.0.1: this tool never sends beyond the machine) or just `PORT`."""
    host, _, port = target.rpartition(":")
    host = host or LOCALHOST
    if host not in (LOCALHOST, "localhost"):
        raise ValueError(f"UDP target {target!r} is not on 127.0.0.1")
    return LOCALHOST, int(port)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m gcs_scripts.plotjuggler_relay", description=__doc__.split("\n")[0]
    )
    ap.add_argument(
        "--connect", metavar="tcp/127.0.0.1:PORT", help="router to join (default tcp/127.0.0.1:7447)"
    )
    ap.add_argument("--config", metavar="FILE", help="JSON5 client config instead (multicast must be off)")
    ap.add_argument(
        "--udp", default=f"{LOCALHOST}:{DEFAULT_UDP_PORT}", help="PlotJuggler UDP server HOST:PORT"
    )
    ap.add_argument("--key", default=f"{KEY_PREFIX}/**", help="key expression to relay (default quadsil/**)")
    ap.add_argument("--time-field", default="t_s", help="record field used as PlotJuggler's time axis")
    ap.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    add_verbosity(ap)
    args = ap.parse_args(argv)
    setup_logging(args, "plotjuggler relay")
    log = logging.getLogger("gcs_scripts.plotjuggler_relay")  # not __name__: run with -m, that is "__main__"

    try:
        target = parse_udp(args.udp)
        conf = config_from_args(args.connect, args.config)
    except (ValueError, UnsafeZenohConfig) as e:
        log.error("%s", e)
        return 2
    if not args.config:
        conf.insert_json5("connect/timeout_ms", "5000")  # fail with a reason rather than wait forever
    try:
        session = zenoh.open(conf)
    except zenoh.ZError as e:
        log.error("cannot reach a Zenoh router (%s); is `quadsil up` running?", e)
        return 1

    q: queue.SimpleQueue = queue.SimpleQueue()
    # The callback only queues (no JSON, no socket) so that Zenoh's thread never waits on us.
    sub = session.declare_subscriber(args.key, lambda s: q.put((str(s.key_expr), s.payload.to_bytes())))
    stop = threading.Event()
    old_handlers = {}
    if threading.current_thread() is threading.main_thread():
        old_handlers = {
            sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)
        }
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    log.info("plotjuggler relay: %s -> udp://%s:%d (Ctrl-C to stop)", args.key, *target)
    t0 = next_report = time.monotonic()
    sent = skipped = 0
    try:
        while not stop.is_set():
            if args.duration is not None and time.monotonic() - t0 >= args.duration:
                break
            try:
                key, payload = q.get(timeout=0.1)
            except queue.Empty:
                continue
            try:
                rec = json.loads(payload)
                dgram = to_datagram(key, rec, args.time_field) if isinstance(rec, dict) else None
            except ValueError:
                dgram = None
            if dgram is None:
                skipped += 1
                continue
            try:
                sock.sendto(dgram, target)
                sent += 1
            except OSError:
                skipped += 1  # e.g. a datagram too large; keep relaying the rest
            if time.monotonic() >= next_report:
                log.info("plotjuggler relay: %d datagrams sent, %d skipped", sent, skipped)
                next_report += 5.0
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        sub.undeclare()
        session.close()
        sock.close()
    print(f"plotjuggler relay: done, {sent} datagrams sent, {skipped} skipped", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
