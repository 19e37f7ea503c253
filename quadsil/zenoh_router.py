"""A Zenoh router hosted in a Python process, so that quadsil needs no `zenohd` installed.

`zenoh.open()` of a `mode: "router"` config is a full router (no REST or storage plugins). `quadsil up` hosts
one on tcp/127.0.0.1:7447 with `start_router()`; vehicles and tools join it as clients. Standalone:

    python -m quadsil.zenoh_router [--port 7447] [--connect tcp/127.0.0.1:7450 ...] [--config FILE] [-v | -q]

If the port is already taken by a Zenoh router (another `quadsil up`, a zenohd), that router is reused:
clients only need *a* router there. If something else holds the port, the error says so.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
from collections.abc import Iterable

import zenoh

from quadsil_common.cli_logging import add_verbosity, setup_logging
from quadsil_common.ports import ZENOH_ROUTER_PORT
from quadsil_common.zenoh_config import (
    UnsafeZenohConfig,
    client_config,
    endpoint,
    load_config_file,
    router_config,
)


class RouterError(RuntimeError):
    """The router could not be started; the message says why and what to do."""


class RouterHandle:
    """A running router (ours, or an existing one we reuse). `close()` stops ours and is idempotent."""

    def __init__(self, endpoint: str, session: zenoh.Session | None):
        self.endpoint = endpoint
        self.session = session
        self.reused = session is None  # another process's router already serves this endpoint

    @property
    def zid(self) -> str | None:
        return str(self.session.zid()) if self.session is not None else None

    def close(self) -> None:
        session, self.session = self.session, None
        if session is not None:
            session.close()

    def __enter__(self) -> RouterHandle:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def probe(ep: str, timeout_s: float = 1.0) -> str | None:
    """What answers Zenoh at loopback endpoint `ep`: "router", "peer", or None (nothing, or not Zenoh)."""
    try:
        with zenoh.open(client_config([ep], open_timeout_ms=int(timeout_s * 1000))) as s:
            if s.info.routers_zid():
                return "router"
            return "peer" if s.info.peers_zid() else None
    except zenoh.ZError:
        return None


def start_router(
    port: int = ZENOH_ROUTER_PORT,
    connect: Iterable[str] = (),
    *,
    config_file: str | None = None,
    reuse: bool = True,
) -> RouterHandle:
    """Open a router on tcp/127.0.0.1:`port` (meshed with loopback routers `connect`), or from `config_file`.

    With `reuse`, a Zenoh router already listening on the port is reused (the handle's `reused` is True).
    Raises `RouterError` when the port is held by something else.
    """
    try:
        conf = load_config_file(config_file) if config_file else router_config(port, connect)
    except UnsafeZenohConfig as e:
        raise RouterError(str(e)) from e
    listen = json.loads(conf.get_json("listen/endpoints"))
    ep = listen[0] if config_file and listen else endpoint(port)
    try:
        return RouterHandle(ep, zenoh.open(conf))
    except zenoh.ZError as e:
        if "Address already in use" not in str(e):
            raise RouterError(f"cannot start the Zenoh router: {e}") from e
        if config_file:
            raise RouterError(f"a listen endpoint of {config_file} is already in use: {e}") from e
    what = probe(ep)
    if what == "router" and reuse:
        return RouterHandle(ep, None)
    if what == "router":
        raise RouterError(f"a Zenoh router already listens on {ep}; use it, or pick another --port")
    holder = "a Zenoh peer" if what == "peer" else "a process that does not speak Zenoh"
    raise RouterError(
        f"{ep} is already in use by {holder}; stop it (e.g. `ss -ltnp 'sport = :{port}'` shows it) "
        "or choose another port with --port"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m quadsil.zenoh_router", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--port", type=int, default=ZENOH_ROUTER_PORT, help="listen on tcp/127.0.0.1:PORT")
    ap.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="tcp/127.0.0.1:PORT",
        help="another router to mesh with (repeatable; loopback only, use --config otherwise)",
    )
    ap.add_argument(
        "--config", help="a router JSON5 config file instead (any endpoints, multicast must be off)"
    )
    ap.add_argument("--no-reuse", action="store_true", help="fail if a router already listens on the port")
    add_verbosity(ap)
    args = ap.parse_args(argv)
    setup_logging(args, "zenoh router")
    log = logging.getLogger("quadsil.zenoh_router")  # not __name__: run with -m, that is "__main__"

    try:
        router = start_router(args.port, args.connect, config_file=args.config, reuse=not args.no_reuse)
    except (RouterError, UnsafeZenohConfig) as e:
        log.error("%s", e)
        return 2
    if router.reused:
        log.info("zenoh router: one already listens on %s; nothing to do", router.endpoint)
        return 0

    stop = threading.Event()
    old_handlers = {sig: signal.signal(sig, lambda *_: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}

    def on_transport(ev) -> None:  # Zenoh thread: log only
        t = ev.transport
        verb = "joined" if ev.kind == zenoh.SampleKind.PUT else "left"
        log.info("zenoh router: %s %s %s", t.whatami, t.zid, verb)

    listener = router.session.info.declare_transport_events_listener(on_transport)
    log.info("zenoh router %s listening on %s (Ctrl-C to stop)", router.zid, router.endpoint)
    try:
        while not stop.wait(0.5):  # a timed wait, so the signal handler always gets to run
            pass
    finally:
        for sig, handler in old_handlers.items():
            signal.signal(sig, handler)
        listener.undeclare()
        router.close()
        log.info("zenoh router: stopped")
    return 0


if __name__ == "__main__":
    sys.exit(main())
