"""`quadsil compare`: fly the same mission once per controller type on one vehicle and compare the metrics.

    quadsil compare [--connect URL | --instance N --speed K --seed S --scenario NAME]
                    [--case case1|case2] [--size M] [--altitude M] [--leg-speed M/S] [--mission FILE]
                    [--controllers adaptive nonadaptive pid se3] [--out DIR] [--timeout S] [-v | -q]

The SIL twin of the offline table of ``quadsil paper``: the vehicle is the real pair of processes (simulator +
autopilot over MAVLink), the controller is switched between flights by PARAM_SET CTRL_TYPE (on the ground,
disarmed; the echo is checked), and each flight is :func:`gcs_scripts.fly_rectangle.fly` — upload, arm, fly,
land, record. Printed: one row per controller (case, controller, rms/max position error, rms attitude error,
energy; with ``-q`` only the table and the files written); written into ``--out``: the table
(``compare_<case>.json``), one .tlog per flight and the figures (3D path and position errors of all controllers
overlaid).

With ``--connect URL`` it flies a vehicle that is already running (``quadsil up``). Without it, the caller must
pass ``start_vehicle``: ``quadsil compare`` (:mod:`quadsil.compare`) starts its own vehicle on free loopback ports
(``--speed 0`` = as fast as the machine goes) and stops it at the end, also on failure. The ground-station side
never starts processes itself.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path

from gcs_scripts.fly_rectangle import CASES, CONTROLLERS, FlightResult, fly, save_figures
from gcs_scripts.gcs_client import GcsError
from quadsil_common.cli_logging import add_verbosity, setup_logging

log = logging.getLogger("gcs_scripts.compare")  # not __name__: "__main__" when run with -m

HEADER = ("case", "controller", "rms_pos_m", "max_pos_m", "rms_att_deg", "energy_kJ", "legs_s")


def row(f: FlightResult) -> tuple:
    m = f.metrics

    def num(x: float, fmt: str) -> str:
        return f"{x:{fmt}}" if math.isfinite(x) else "n/a"

    return (f.case, f.controller, num(m.rms_pos_err_m, ".3f"), num(m.max_pos_err_m, ".3f"),
            num(m.rms_att_err_deg, ".3f"), num(m.energy_j / 1e3, ".2f"),
            f"{(f.window_ms[1] - f.window_ms[0]) / 1e3:.1f}")


def format_table(rows: list[tuple]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(HEADER, *rows, strict=False)]

    def line(cells) -> str:
        return "  ".join(str(c).rjust(w) if i >= 2 else str(c).ljust(w)
                         for i, (c, w) in enumerate(zip(cells, widths, strict=True)))

    return "\n".join([line(HEADER), line(["-" * w for w in widths])] + [line(r) for r in rows])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="quadsil compare",
                                description="Fly the same mission once per controller type and compare.")
    where = p.add_argument_group("vehicle")
    where.add_argument("--connect", default=None,
                       help="pymavlink URL of a running vehicle (e.g. udpin:127.0.0.1:14540); "
                       "default: start one")
    where.add_argument("--instance", type=int, default=0, help="instance of the vehicle to start (sysid 1+N)")
    where.add_argument("--speed", type=float, default=0.0,
                       help="simulator pacing of the started vehicle: 0 = as fast as possible (default), "
                       "1 = real time")
    where.add_argument("--seed", type=int, default=None, help="random seed of the started vehicle")
    where.add_argument("--scenario", default=None, help="simulator scenario (default: ground)")
    mission = p.add_argument_group("mission")
    mission.add_argument("--case", choices=sorted(CASES), default="case2",
                         help="case2: the paper's vertical square (default); case1: the horizontal one")
    mission.add_argument("--size", type=float, default=20.0, help="side of the square, m (default 20)")
    mission.add_argument("--altitude", type=float, default=10.0, help="takeoff altitude, m (default 10)")
    mission.add_argument("--leg-speed", type=float, default=0.5, help="leg speed, m/s (default 0.5)")
    mission.add_argument("--mission", default=None, metavar="FILE", help="a .plan / WPL file instead")
    p.add_argument("--controllers", nargs="+", choices=list(CONTROLLERS), default=list(CONTROLLERS),
                   help="controllers to fly, in order (default: all of them)")
    p.add_argument("--out", type=Path, default=Path("out/compare"),
                   help="directory for the table, the tlogs and the figures (default out/compare)")
    p.add_argument("--timeout", type=float, default=600.0, help="wall seconds per flight (default 600)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    add_verbosity(p)
    return p


def main(argv: list[str] | None = None, start_vehicle: Callable | None = None) -> int:
    """Fly every controller and print/write the comparison. ``start_vehicle(args)`` -> (context manager, URL)
    provides a vehicle when ``--connect`` is not given (errors it raises propagate after the vehicle's exit)."""
    parser = build_parser()
    args = parser.parse_args(sys.argv[1:] if argv is None else argv)
    if args.connect is None and start_vehicle is None:
        parser.error("--connect URL is needed here (`quadsil compare` starts a vehicle of its own)")
    setup_logging(args, "quadsil compare")
    say = log.info  # progress: hidden by -q
    result = lambda s: print(s, flush=True)  # noqa: E731 — the comparison itself, always printed
    wall0 = time.monotonic()
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[FlightResult] = []
    with ExitStack() as stack:
        try:
            if args.connect is None:
                say(f"starting a vehicle (simulator + autopilot, instance {args.instance}, "
                    f"--speed {args.speed:g}) ...")
                vehicle, url = start_vehicle(args)
                stack.enter_context(vehicle)
                say(f"vehicle running (HIL lockstep); flying over {url}")
            else:
                url = args.connect
            for k, controller in enumerate(args.controllers, start=1):
                say(f"\n=== flight {k}/{len(args.controllers)}: controller {controller} ===")
                tag = Path(args.mission).stem if args.mission else args.case
                results.append(fly(
                    url, case=args.case, size_m=args.size, altitude_m=args.altitude,
                    speed_m_s=args.leg_speed, mission_path=args.mission, controller=controller,
                    tlog_path=args.out / f"compare_{tag}_{controller}.tlog", timeout_s=args.timeout, out=say,
                    warn=log.warning))
        except GcsError as e:
            log.error("FAILED: %s", e)
            return 1
        except KeyboardInterrupt:
            log.error("interrupted")
            return 130

    rows = [row(f) for f in results]
    case = results[0].case
    result(f"\nSIL comparison, {case}, over the rectangle's legs "
           "(position: LOCAL_POSITION_NED vs POSITION_TARGET_LOCAL_NED):")
    result(format_table(rows))
    if not any(f.attitude_available for f in results):
        result("rms_att_deg n/a: the vehicle sends no ATTITUDE_TARGET")
    else:
        result("attitude: ATTITUDE vs ATTITUDE_TARGET (Θ_d), paired by time_boot_ms")
    table_path = args.out / f"compare_{case}.json"
    table_path.write_text(json.dumps(
        [dict(zip(HEADER, r, strict=True)) | {"tlog": str(f.tlog_path), "metrics": f.metrics.as_dict()}
         for r, f in zip(rows, results, strict=True)], indent=2, default=str))
    result(f"table: {table_path}")
    for f in results:
        result(f"tlog ({f.controller}): {f.tlog_path}")
    if not args.no_figures:
        for path in save_figures(results, args.out, f"{case}_compare"):
            result(f"figure: {path}")
    say(f"offline counterpart: quadsil paper --cases {case}")
    say(f"done in {time.monotonic() - wall0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
