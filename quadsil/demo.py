"""`make demo` / `quadsil demo`: the paper's case study 2 flown in software-in-the-loop, recorded and reported.

    quadsil demo [--controller adaptive|nonadaptive|pid] [--out DIR] [--size M] [--altitude M] [--speed M/S]
                 [--zenoh-port PORT] [--no-zenoh] [--timeout S] [--offline] [-v | -q]

In about a minute (on a 2-core machine):

1. hosts the Zenoh router on tcp/127.0.0.1:7447 (``--zenoh-port``; an existing router there is reused), like
   ``quadsil up``, and starts a :class:`gcs_scripts.telemetry.Recorder` of every topic (``quadsil/**``) into
   ``DIR/zenoh/`` — the recording ``quadsil report`` reads;
2. starts a vehicle — ``python -m simulator`` + ``python -m autopilot`` on free loopback ports, ``--speed 0``
   (as fast as the machine goes), both clients of that router — and waits for the HIL lockstep;
3. flies case study 2 (the vertical 20 m square of Eq. 56 at 0.5 m/s, takeoff to 10 m) with the adaptive
   controller through :func:`gcs_scripts.fly_rectangle.fly` over MAVLink: upload, arm, mission, landing,
   disarm, progress on the way; then prints its metrics (position error from LOCAL_POSITION_NED vs
   POSITION_TARGET_LOCAL_NED, attitude error from ATTITUDE vs ATTITUDE_TARGET, energy from SYS_STATUS);
4. stops the vehicle (by pid) and the recorder, and runs ``quadsil report`` (:func:`gcs_scripts.report.main`)
   on the recording: the paper-style figures and the recording's metrics table (ground truth against the
   controller's references) go to ``DIR/report/``;
5. prints where everything is: the .tlog, the MAVLink figures, the recording, the report.

``--size/--altitude/--speed`` shorten the mission (the tests fly a 4 m square at 1 m/s). ``--no-zenoh`` skips
router, recording and report. ``--offline`` runs the offline reproduction of both case studies instead
(``quadsil paper``: every controller and preset in the in-process closed loop, the paper's table and figures).

``-q`` prints only the metrics, the files written and errors; ``-v`` adds debug lines.

Exit codes: 0 done; 1 the vehicle, the flight or the report failed (the reason on stderr); 130 interrupted.
"""

from __future__ import annotations

import argparse
import logging
import math
import shutil
import sys
import time
from pathlib import Path

from gcs_scripts.fly_rectangle import CONTROLLERS, FlightResult, fly, format_metrics
from gcs_scripts.gcs_client import GcsError
from quadsil.launcher import VehicleError, host_router, vehicle_processes
from quadsil_common.cli_logging import add_verbosity, setup_logging, verbosity_args
from quadsil_common.ports import ZENOH_ROUTER_PORT

CASE, SIZE_M, ALTITUDE_M, SPEED_M_S = "case2", 20.0, 10.0, 0.5  # Eq. (56)
CLIENT_CONFIG = "zenoh-client.json5"  # written into --out: the simulator's and autopilot's router
log = logging.getLogger("quadsil.demo")  # not __name__: "__main__" when run with -m


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quadsil demo",
        description="Fly the paper's case study 2 in SIL (simulator + autopilot + GCS), record its Zenoh "
        "telemetry and report it.")
    p.add_argument("--controller", choices=list(CONTROLLERS), default="adaptive",
                   help="controller to fly (default: adaptive, the paper's)")
    p.add_argument("--out", type=Path, default=Path("out/demo"),
                   help="tlog, figures, recording (zenoh/) and report (report/) (default out/demo)")
    p.add_argument("--size", type=float, default=SIZE_M, help=f"side of the square, m (default {SIZE_M:g})")
    p.add_argument("--altitude", type=float, default=ALTITUDE_M,
                   help=f"takeoff altitude above home, m (default {ALTITUDE_M:g})")
    p.add_argument("--speed", type=float, default=SPEED_M_S,
                   help=f"leg speed, m/s (default {SPEED_M_S:g}, the paper's)")
    p.add_argument("--zenoh-port", type=int, default=ZENOH_ROUTER_PORT,
                   help=f"TCP port of the Zenoh router on 127.0.0.1 (default {ZENOH_ROUTER_PORT})")
    p.add_argument("--no-zenoh", dest="zenoh", action="store_false",
                   help="no Zenoh router, recording or report (MAVLink only)")
    p.add_argument("--timeout", type=float, default=300.0, help="wall seconds for the flight (default 300)")
    p.add_argument("--offline", action="store_true",
                   help="run the offline reproduction of the case studies instead (= quadsil paper)")
    add_verbosity(p)
    return p


def _start_router(port: int, say):
    """The Zenoh router of the default deployment; telemetry is optional, so a failure only warns."""
    router = host_router(port, say, off="no recording, no report")
    if router is not None:
        say("watch it live with `quadsil telemetry`")
    return router


def _start_recorder(router, directory: Path, say):
    """A Recorder of every quadsil topic into ``directory`` (a client of ``router``), or None."""
    import zenoh

    from gcs_scripts.telemetry import Recorder
    from quadsil_common.zenoh_config import UnsafeZenohConfig, client_config

    if (directory / "meta.json").is_file():  # the previous demo's recording: the demo's outputs are replaced
        shutil.rmtree(directory)
    try:
        rec = Recorder(directory, config=client_config([router.endpoint], open_timeout_ms=5000)).start()
    except (zenoh.ZError, UnsafeZenohConfig, OSError) as e:  # the flight goes on without a recording
        log.warning("cannot record the Zenoh telemetry (%s: %s): no report", type(e).__name__, e)
        return None
    say(f"recording every Zenoh topic (quadsil/**) into {directory}/")
    if router.reused:
        say("note: the router was already running: vehicles of other `quadsil up`s on it are recorded too "
            "(use --zenoh-port for a router of the demo's own)")
    return rec


def _vehicle_zenoh_args(router, out_dir: Path) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """(autopilot args, simulator args) that make both processes clients of ``router``."""
    if router is None:
        return (), ("--telemetry-rate", "0")
    from quadsil_common.zenoh_config import client_config_json5

    conf = out_dir / CLIENT_CONFIG
    conf.write_text(client_config_json5([router.endpoint]) + "\n", encoding="utf-8")
    return ("--zenoh", router.endpoint), ("--zenoh-config", str(conf))


def _report(recording: Path, out_dir: Path, say, args) -> int:
    """``quadsil report RECORDING --out DIR`` (its own output goes to stdout) at the demo's verbosity; its exit
    code."""
    from gcs_scripts import report

    say(f"report: quadsil report {recording} --out {out_dir}")
    try:
        return report.main([str(recording), "--out", str(out_dir), *verbosity_args(args)])
    finally:
        setup_logging(args, "quadsil demo")  # report's main named its own lines


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    if args.offline:
        from quadsil_lab import paper

        return paper.main(verbosity_args(args))
    setup_logging(args, "quadsil demo")
    if min(args.size, args.altitude, args.speed) <= 0 or not all(
            math.isfinite(x) for x in (args.size, args.altitude, args.speed)):
        print("quadsil demo: --size, --altitude and --speed must be > 0", file=sys.stderr)
        return 2

    def say(text: str) -> None:  # progress: hidden by -q
        log.info("[demo %5.1f s] %s", time.monotonic() - wall0, text)

    wall0 = time.monotonic()
    out: Path = args.out
    tag = f"{CASE}_{args.controller}"
    paper = (args.size, args.altitude, args.speed) == (SIZE_M, ALTITUDE_M, SPEED_M_S)
    say(f"case study 2 ({'Eq. 56: ' if paper else ''}vertical {args.size:g} m square at {args.speed:g} m/s, "
        f"takeoff to {args.altitude:g} m) in SIL, controller {args.controller}")
    out.mkdir(parents=True, exist_ok=True)
    recording, report_dir, fig_dir = out / "zenoh", out / "report", out / "figures"
    router = _start_router(args.zenoh_port, say) if args.zenoh else None
    recorder = _start_recorder(router, recording, say) if router is not None else None
    result: FlightResult | None = None
    try:
        ap_args, sim_args = _vehicle_zenoh_args(router, out)
        vehicle, url = vehicle_processes(0, speed=0.0, extra_autopilot_args=ap_args, sim_args=sim_args)
        say("starting the vehicle: simulator + autopilot, --speed 0 (as fast as possible) ...")
        with vehicle:
            say(f"vehicle up (HIL lockstep): simulator pid {vehicle.sim.pid}, "
                f"autopilot pid {vehicle.autopilot.pid}; its GCS link also goes to udp 14550 (QGC)")
            result = fly(url, case=CASE, size_m=args.size, altitude_m=args.altitude, speed_m_s=args.speed,
                         controller=args.controller, tlog_path=out / f"demo_{tag}.tlog",
                         plot_dir=fig_dir, timeout_s=args.timeout, out=say, warn=log.warning)
        say("vehicle stopped")
    except (GcsError, VehicleError) as e:
        print(f"quadsil demo: FAILED: {e}", file=sys.stderr, flush=True)
        return 1
    except KeyboardInterrupt:
        print("quadsil demo: interrupted; vehicle stopped", file=sys.stderr, flush=True)
        return 130
    finally:
        counts = recorder.stop() if recorder is not None else {}
        if router is not None:
            router.close()
    if recorder is not None:
        total = sum(counts.values())
        per_topic = ", ".join(f"{k} {n}" for k, n in sorted(counts.items()))
        say(f"recording stopped: {total} samples ({per_topic})")

    say(f"flight done in {result.wall_s:.0f} s wall, {result.messages} MAVLink messages recorded")
    print(f"\nSIL case study 2, {result.controller} controller, over the square's four legs (MAVLink):",
          flush=True)
    for line in format_metrics(result.metrics):
        print(line, flush=True)
    print(flush=True)

    report_rc = None
    if recorder is not None and counts:
        report_rc = _report(recording, report_dir, say, args)
        if report_rc != 0:
            print("quadsil demo: FAILED: the report of the recording failed (see above)", file=sys.stderr)
    elif recorder is not None:
        print("quadsil demo: FAILED: the recording is empty (did the vehicle reach the Zenoh router?)",
              file=sys.stderr, flush=True)
        report_rc = 1

    say(f"done in {time.monotonic() - wall0:.0f} s wall")
    print(f"\ntlog      : {result.tlog_path}  (open with MAVExplorer, QGC or mavutil.mavlink_connection)",
          flush=True)
    print(f"figures   : {fig_dir}/sil_{tag}_*.png  (from MAVLink)")
    if recorder is not None:
        print(f"recording : {recording}/  (every Zenoh topic; `quadsil report {recording}`)")
    if report_rc == 0:
        print(f"report    : {report_dir}/  (paper-style figures, metrics.txt, metrics.csv)")
    print("next      : `quadsil compare` flies every controller; `quadsil demo --offline` (= `quadsil paper`) "
          "reproduces the paper's table offline", flush=True)
    return 0 if report_rc in (None, 0) else 1


if __name__ == "__main__":
    sys.exit(main())
