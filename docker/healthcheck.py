"""The container's HEALTHCHECK: healthy when vehicle N's autopilot answers a heartbeat with its own.

    python healthcheck.py [--instance N] [--port P] [--timeout S]

Sends one MAVLink 2 HEARTBEAT from an ephemeral 127.0.0.1 port to the autopilot's API link (14580+N, or P) as
an onboard controller (MAV_TYPE_ONBOARD_CONTROLLER: never taken for the GCS the vehicle follows, so the GCS-loss
failsafe never watches the probe) and waits for a HEARTBEAT of system 1+N, which the link sends to every peer
that talks to it. Exit 0: healthy; 1: no heartbeat within the timeout (the reason on stderr); 2: bad arguments.
A peer that falls silent is forgotten after 15 s, so probes every 30 s never fill the vehicle's peer table.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time

from quadsil_common import ports
from quadsil_common.mav import mavlink, new_codec

PROBE_SYSID, PROBE_COMPID = 250, 191  # an onboard computer's component id (MAV_COMP_ID_ONBOARD_COMPUTER)


def probe(instance: int, port: int | None = None, timeout_s: float = 3.0) -> str | None:
    """None when system 1+``instance`` answered within ``timeout_s``, else why not."""
    port = ports.api_local_port(instance) if port is None else port
    want = ports.system_id(instance)
    codec = new_codec(PROBE_SYSID, PROBE_COMPID)
    hb = codec.heartbeat_encode(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((ports.LOCALHOST, 0))
        deadline = time.monotonic() + timeout_s
        next_send = 0.0
        while (left := deadline - time.monotonic()) > 0:
            if time.monotonic() >= next_send:  # again every second: the first may arrive before the link binds
                try:
                    s.sendto(hb.pack(codec), (ports.LOCALHOST, port))
                except OSError:
                    pass
                next_send = time.monotonic() + 1.0
            s.settimeout(min(left, 0.2))
            try:
                data = s.recv(65535)
            except TimeoutError:
                continue
            except OSError:  # ECONNREFUSED from our own earlier send: nobody is bound there yet
                continue
            for m in codec.parse_buffer(data) or []:
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == want and m.get_srcComponent() == 1:
                    return None
    return f"no HEARTBEAT from system {want} on udp {ports.LOCALHOST}:{port} within {timeout_s:g} s"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="healthcheck", description=__doc__.split("\n")[0])
    ap.add_argument("--instance", "-i", type=int, default=0, help="vehicle instance N (default 0)")
    ap.add_argument("--port", type=int, default=None, help="the API link's bound port (default 14580+N)")
    ap.add_argument("--timeout", type=float, default=3.0, help="seconds to wait (default 3)")
    args = ap.parse_args(argv)
    if not 0 <= args.instance <= 200 or not args.timeout > 0:
        ap.error("--instance must be 0..200 and --timeout > 0")
    why = probe(args.instance, args.port, args.timeout)
    if why:
        print(f"unhealthy: {why}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
