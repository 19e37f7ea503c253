"""`make demo` / `quadsil demo`: the paper's case study 2 flown in software-in-the-loop, in about a minute.

    quadsil demo [--controller adaptive|nonadaptive|pid] [--out DIR] [--no-zenoh] [--offline]

1. hosts the Zenoh router on tcp/127.0.0.1:7447 (or reuses one), like ``quadsil up``, so that
   ``quadsil telemetry`` can watch the vehicle's internals (``--no-zenoh``: skip);
2. starts a vehicle — ``python -m simulator`` + ``python -m autopilot`` on free loopback ports, ``--speed 0``
   (as fast as the machine goes) — and waits for the HIL lockstep;
3. flies case study 2 (the vertical 20 m square of Eq. 56 at 0.5 m/s) with the adaptive controller through
   :func:`gcs_scripts.fly_rectangle.fly`: upload, arm, mission, landing, disarm, progress on the way;
4. prints the tracking metrics and where the .tlog and the figures are, and stops both processes by pid.

``--offline`` runs the offline reproduction of both case studies instead (``quadsil paper``: every controller
and preset in the in-process closed loop, the paper's table and figures).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from gcs_scripts.compare import vehicle_processes
from gcs_scripts.fly_rectangle import CONTROLLERS, fly, format_metrics
from gcs_scripts.gcs_client import GcsError
from gcs_scripts.launcher import VehicleError

CASE, SIZE_M, ALTITUDE_M, SPEED_M_S = "case2", 20.0, 10.0, 0.5  # Eq. (56)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quadsil demo", description="Fly the paper's case study 2 in SIL (simulator + autopilot + GCS).")
    p.add_argument("--controller", choices=list(CONTROLLERS), default="adaptive",
                   help="controller to fly (default: adaptive, the paper's)")
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="tlog and figures (default out/demo)")
    p.add_argument("--no-zenoh", dest="zenoh", action="store_false",
                   help="do not host the Zenoh router (telemetry off)")
    p.add_argument("--offline", action="store_true",
                   help="run the offline reproduction of the case studies instead (= quadsil paper)")
    return p


def _start_router(say):
    """The Zenoh router of the default deployment; telemetry is optional, so a failure only warns."""
    try:
        from gcs_scripts.zenoh_router import RouterError, start_router
    except ImportError as e:
        say(f"no Zenoh router ({e}); telemetry off")
        return None
    try:
        router = start_router()
    except RouterError as e:
        say(f"no Zenoh router ({e}); telemetry off")
        return None
    say(f"{'reusing the' if router.reused else 'hosting a'} Zenoh router on {router.endpoint} "
        "(watch it with `quadsil telemetry`)")
    return router


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.offline:
        from gcs_scripts import paper

        return paper.main([])

    def say(text: str) -> None:
        print(f"[demo {time.monotonic() - wall0:5.1f} s] {text}", flush=True)

    wall0 = time.monotonic()
    say(f"case study 2 (Eq. 56: vertical {SIZE_M:g} m square at {SPEED_M_S:g} m/s) in SIL, "
        f"controller {args.controller}")
    args.out.mkdir(parents=True, exist_ok=True)
    router = _start_router(say) if args.zenoh else None
    zenoh_args = ("--zenoh", router.endpoint) if router is not None else ()
    try:
        vehicle, url = vehicle_processes(0, speed=0.0, extra_autopilot_args=zenoh_args)
        say("starting the vehicle: simulator + autopilot, --speed 0 (as fast as possible) ...")
        with vehicle:
            say(f"vehicle up (HIL lockstep): simulator pid {vehicle.sim.pid}, "
                f"autopilot pid {vehicle.autopilot.pid}; its GCS link also goes to udp 14550 (QGC)")
            result = fly(url, case=CASE, size_m=SIZE_M, altitude_m=ALTITUDE_M, speed_m_s=SPEED_M_S,
                         controller=args.controller,
                         tlog_path=args.out / f"demo_{CASE}_{args.controller}.tlog",
                         plot_dir=args.out, timeout_s=300.0, out=say)
        say("vehicle stopped")
    except (GcsError, VehicleError) as e:
        print(f"quadsil demo: FAILED: {e}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print("quadsil demo: interrupted; vehicle stopped", file=sys.stderr, flush=True)
        return 130
    finally:
        if router is not None:
            router.close()

    say(f"done in {time.monotonic() - wall0:.0f} s wall, {result.messages} MAVLink messages recorded")
    print(f"\nSIL case study 2, {result.controller} controller, over the square's four legs:")
    for line in format_metrics(result.metrics):
        print(line)
    print(f"\ntlog    : {result.tlog_path}  (open with MAVExplorer, QGC or mavutil.mavlink_connection)")
    print(f"figures : {args.out}/sil_{CASE}_{args.controller}_*.png")
    print("next    : `quadsil compare` flies every controller; `quadsil demo --offline` (= `quadsil paper`) "
          "reproduces the paper's table offline")
    return 0


if __name__ == "__main__":
    sys.exit(main())
