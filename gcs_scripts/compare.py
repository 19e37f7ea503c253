"""`quadsil compare`: fly the same mission once per controller type on one SIL vehicle and compare.

    quadsil compare [--connect URL | --instance N --speed K --seed S --scenario NAME]
                    [--case case1|case2] [--size M] [--altitude M] [--leg-speed M/S] [--mission FILE]
                    [--controllers adaptive nonadaptive pid] [--out DIR] [--timeout S]

The SIL twin of the offline table of ``quadsil paper``: the vehicle is the real pair of processes (simulator +
autopilot over MAVLink), the controller is switched between flights by PARAM_SET CTRL_TYPE (on the ground,
disarmed; the echo is checked), and each flight is :func:`gcs_scripts.fly_rectangle.fly` — upload, arm, fly,
land, record. Printed: one row per controller (case, controller, rms/max position error, rms attitude error,
energy); written into ``--out``: the table (``compare_<case>.json``), one .tlog per flight and the figures (3D
path and position errors of all controllers overlaid).

Without ``--connect`` it starts its own vehicle (:class:`gcs_scripts.launcher.VehicleProcesses`, ``--speed 0``
= as fast as the machine goes, on free loopback ports) and stops it at the end, also on failure; with
``--connect URL`` it flies a vehicle that is already running (``quadsil up``).
"""

from __future__ import annotations

import argparse
import json
import math
import socket
import sys
import time
from contextlib import ExitStack
from pathlib import Path

from gcs_scripts.fly_rectangle import CASES, CONTROLLERS, FlightResult, fly, save_figures
from gcs_scripts.gcs_client import GcsError
from gcs_scripts.launcher import VehicleError, VehicleProcesses
from quadsil_common.ports import LOCALHOST

HEADER = ("case", "controller", "rms_pos_m", "max_pos_m", "rms_att_deg", "energy_kJ", "legs_s")


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody has bound right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOCALHOST, 0))
        return s.getsockname()[1]


def vehicle_processes(instance: int = 0, *, speed: float = 0.0, seed: int | None = None,
                      scenario: str | None = None, echo=None, extra_autopilot_args: tuple[str, ...] = (),
                      sim_args: tuple[str, ...] = ()):
    """A (not yet started) :class:`VehicleProcesses` on free loopback ports, and the URL to fly it over.

    The HIL port, both local ports of the autopilot and the API link's remote port are free ports, so the
    vehicle never collides with a ``quadsil up`` running on the default ports; the GCS link still sends to
    14550, so a QGroundControl that is open shows the flight. Use it as a context manager: started and in
    lockstep inside, both processes stopped by pid after (also on failure). ``extra_autopilot_args`` and
    ``sim_args`` are appended to the autopilot's and the simulator's command lines.
    """
    api_remote = free_udp_port()
    args = ["--api-remote", str(api_remote), "--gcs-port", str(free_udp_port()),
            "--api-port", str(free_udp_port()), *extra_autopilot_args]
    vehicle = VehicleProcesses(instance, seed=seed, scenario=scenario, speed=speed, hil_port=free_udp_port(),
                               autopilot_args=args, sim_args=sim_args, echo=echo)
    return vehicle, f"udpin:{LOCALHOST}:{api_remote}"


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
                   help="controllers to fly, in order (default: all three)")
    p.add_argument("--out", type=Path, default=Path("out/compare"),
                   help="directory for the table, the tlogs and the figures (default out/compare)")
    p.add_argument("--timeout", type=float, default=600.0, help="wall seconds per flight (default 600)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    say = lambda s: print(s, flush=True)  # noqa: E731
    wall0 = time.monotonic()
    args.out.mkdir(parents=True, exist_ok=True)
    results: list[FlightResult] = []
    with ExitStack() as stack:
        try:
            if args.connect is None:
                say(f"starting a vehicle (simulator + autopilot, instance {args.instance}, "
                    f"--speed {args.speed:g}) ...")
                vehicle, url = vehicle_processes(args.instance, speed=args.speed, seed=args.seed,
                                                 scenario=args.scenario)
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
                    tlog_path=args.out / f"compare_{tag}_{controller}.tlog", timeout_s=args.timeout, out=say))
        except GcsError as e:
            print(f"quadsil compare: FAILED: {e}", file=sys.stderr, flush=True)
            return 1
        except VehicleError as e:  # a process did not start, died, or never reached lockstep
            print(f"quadsil compare: FAILED: vehicle: {e}", file=sys.stderr, flush=True)
            return 1
        except KeyboardInterrupt:
            print("quadsil compare: interrupted", file=sys.stderr, flush=True)
            return 130

    rows = [row(f) for f in results]
    case = results[0].case
    say(f"\nSIL comparison, {case}, over the rectangle's legs "
        "(position: LOCAL_POSITION_NED vs POSITION_TARGET_LOCAL_NED):")
    say(format_table(rows))
    if not any(f.attitude_available for f in results):
        say("rms_att_deg n/a: the vehicle sends no ATTITUDE_TARGET")
    else:
        say("attitude: ATTITUDE vs ATTITUDE_TARGET (Θ_d), paired by time_boot_ms")
    table_path = args.out / f"compare_{case}.json"
    table_path.write_text(json.dumps(
        [dict(zip(HEADER, r, strict=True)) | {"tlog": str(f.tlog_path), "metrics": f.metrics.as_dict()}
         for r, f in zip(rows, results, strict=True)], indent=2, default=str))
    say(f"table: {table_path}")
    for f in results:
        say(f"tlog ({f.controller}): {f.tlog_path}")
    if not args.no_figures:
        for path in save_figures(results, args.out, f"{case}_compare"):
            say(f"figure: {path}")
    say(f"offline counterpart: quadsil paper --cases {case}")
    say(f"done in {time.monotonic() - wall0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
