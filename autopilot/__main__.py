"""``python -m autopilot`` / ``quadsil-autopilot``: the autopilot process (a PX4-like MAVLink vehicle).

Examples::

    python -m autopilot                                  # instance 0: sysid 1, HIL to 127.0.0.1:4560
    python -m autopilot --instance 1 --params ap1.params --save-params-on-exit
    python -m autopilot --trajectory case2 --auto-arm    # bench: fly the paper's Eq. (56) directly
    python -m autopilot --home 47.1,8.5,400 --bind 0.0.0.0  # another home; GCS/API links reachable from outside
"""

from __future__ import annotations

import argparse
import sys

from autopilot import params as P
from autopilot import trajectories
from autopilot.links import parse_addr
from autopilot.runtime import Config, run
from quadsil_common import ports
from quadsil_common.geo import Origin
from quadsil_common.signing import load_key_file

# GCS/API datagram batching (autopilot.links): 5 ms of wall time is 50–200 ms of simulated time at 10–40x, so
# unpaced a datagram carries a median of 24 stream frames instead of one (tests/test_link_batching.py, measured
# alone); a paced vehicle sends before it sleeps, so at real time nothing waits.
BATCH_MS = 5.0
MAX_BATCH_MS = 100.0

EPILOG = """
links (all on 127.0.0.1, PX4 SITL style, instance N):
  HIL   sends to the simulator's UDP port 4560+N from an ephemeral port (HEARTBEAT at start and 1 Hz)
  GCS   binds 18570+N, sends to 14550 (QGC, MAVProxy) and to every peer that talks to it
  API   binds 14580+N, sends to 14540+N (MAVSDK, pymavlink scripts) and to every peer that talks to it
  --gcs-remote/--api-remote take PORT or HOST:PORT, repeatable; 'none' sends only to peers.
  --bind ADDR binds the GCS and API links on ADDR instead (opt-in, e.g. 0.0.0.0 in a container whose ports are
  published: a GCS outside then sends first and is answered as a peer); the HIL link stays on 127.0.0.1.

home:
  --home LAT,LON,ALT (or --origin LAT LON ALT; default $PX4_HOME_LAT/LON/ALT, else PX4 SITL's Zurich home) is the
  geodetic origin of the local frame; the simulator needs the same (quadsil up --home passes it to both).

parameters:
  --params FILE is loaded at start (plain 'NAME value' lines, '#' comments; QGC .params exports load too; bad
  lines are reported and skipped) and is where MAV_CMD_PREFLIGHT_STORAGE (param1 = 1) saves; with
  --save-params-on-exit it is also written when the process stops. --controller/--preset override the file.

state source:
  truth (the only one, the default): the simulator's ground-truth ODOMETRY, float32 on the wire, the same
  values the offline closed loop feeds its controller: a SIL flight equals the offline one for the same seed.

bench mode:
  --trajectory case1|case2|hover flies P_d(t) = p0 + trajectory(t) (no mission, reported as OFFBOARD) from the
  moment it is armed; with --auto-arm it arms at the first simulator state, as the offline closed loop starts.

signing (opt-in, docs/security.md#signing):
  --signing-key FILE (32-byte key + u64 LE timestamp, mode 0600, PX4's mavlink-signing-key.bin) signs every
  frame on every link and refuses unsigned (except HEARTBEAT), wrongly signed, replayed and MAVLink 1 frames;
  the simulator needs the same key (quadsil up --signing-key FILE passes it to both).

simulator watchdog:
  no HIL_SENSOR for --sim-timeout seconds (wall clock) prints 'simulator lost' on stderr, sends a STATUSTEXT
  and raises the commander's failsafe (arming refused, system_status CRITICAL) until the simulator is back.
"""


def _version() -> str:
    """The quadsil distribution's version (pyproject.toml's, the one source), "0+unknown" if not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("quadsil")
    except PackageNotFoundError:
        return "0+unknown"


def _remotes(values: list[str] | None, default_port: int) -> list:
    if not values:
        return [(ports.LOCALHOST, default_port)]
    if values == ["none"]:
        return []
    return [parse_addr(v) for v in values]


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="quadsil-autopilot",
        description="quadsil autopilot: a PX4-like MAVLink 2 "
        "quadrotor flight controller in lockstep with the quadsil simulator.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    ap.add_argument("--instance", "-i", type=int, default=0, help="vehicle instance N: sysid 1+N, ports +N")
    ap.add_argument(
        "--seed",
        type=int,
        default=0,
        help="accepted for symmetry with the simulator (the autopilot has no random source)",
    )
    ap.add_argument(
        "--hil-port", type=int, default=None, help="the simulator's HIL UDP port (default 4560+N)"
    )
    ap.add_argument(
        "--control-rate",
        type=float,
        default=250.0,
        help="control rate in Hz of simulated time; must match the simulator's --control-rate (default 250)",
    )
    ap.add_argument("--gcs-port", type=int, default=None, help="GCS link local port (default 18570+N)")
    ap.add_argument(
        "--gcs-remote",
        action="append",
        default=None,
        metavar="[HOST:]PORT",
        help="GCS link remote (default 14550; repeatable; 'none')",
    )
    ap.add_argument("--api-port", type=int, default=None, help="API link local port (default 14580+N)")
    ap.add_argument(
        "--api-remote",
        action="append",
        default=None,
        metavar="[HOST:]PORT",
        help="API link remote (default 14540+N; repeatable; 'none')",
    )
    ap.add_argument(
        "--params",
        default=None,
        metavar="FILE",
        help="parameter file to load at start and to save to on MAV_CMD_PREFLIGHT_STORAGE",
    )
    ap.add_argument("--save-params-on-exit", action="store_true", help="write --params FILE when stopping")
    ap.add_argument(
        "--controller",
        choices=P.CONTROLLER_KINDS,
        default=None,
        help="initial CTRL_TYPE (default: the parameter's, adaptive)",
    )
    ap.add_argument(
        "--preset",
        choices=P.PRESETS,
        default=None,
        help="initial CTRL_PRESET: gain preset (default: the parameter's, default)",
    )
    ap.add_argument(
        "--zenoh",
        default="off",
        metavar="off|on|ENDPOINT|FILE",
        help="telemetry on Zenoh: off (default); on = client of the launcher's embedded router "
        "tcp/127.0.0.1:7447; a router endpoint tcp/127.0.0.1:PORT; or a JSON5 config file",
    )
    ap.add_argument(
        "--state-source",
        choices=("truth",),
        default="truth",
        help="truth: ground-truth ODOMETRY from the simulator (the documented default; see below)",
    )
    ap.add_argument(
        "--trajectory",
        choices=sorted(trajectories.TRAJECTORIES),
        default=None,
        help="bench mode: fly the paper's reference directly (no mission)",
    )
    ap.add_argument("--auto-arm", action="store_true", help="with --trajectory: arm at the first state")
    ap.add_argument(
        "--sim-timeout",
        type=float,
        default=1.0,
        help="wall seconds without HIL_SENSOR before the simulator counts as lost (default 1)",
    )
    home = ap.add_mutually_exclusive_group()
    home.add_argument(
        "--origin",
        type=float,
        nargs=3,
        default=None,
        metavar=("LAT", "LON", "ALT"),
        help="EKF/simulator origin (default PX4 SITL's Zurich home); must match the simulator's",
    )
    home.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                      help="the same as --origin, comma-separated as the simulator and quadsil up take it")
    ap.add_argument("--bind", default=ports.LOCALHOST, metavar="ADDR",
                    help="IPv4 address the GCS and API links bind (default 127.0.0.1)")
    ap.add_argument(
        "--mavlink-batch-ms",
        type=float,
        default=BATCH_MS,
        metavar="MS",
        help=f"GCS/API links: gather the streamed frames into datagrams for up to MS wall milliseconds, as "
        f"ArduPilot SITL does (0: one frame a datagram, as PX4; default {BATCH_MS:g}, at most {MAX_BATCH_MS:g})",
    )
    ap.add_argument(
        "--signing-key",
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing key file (mode 0600; see below)",
    )
    return ap


def _origin(args: argparse.Namespace) -> Origin:
    """--origin, else --home, else PX4_HOME_LAT/LON/ALT, else PX4 SITL's default home (ValueError if invalid)."""
    if args.origin:
        lat, lon, alt = ports.parse_home(",".join(repr(v) for v in args.origin))
    else:
        text = args.home if args.home is not None else ports.home_from_env()
        if text is None:
            return Origin()
        lat, lon, alt = ports.parse_home(text)
    return Origin(lat, lon, alt)


def config_from_args(args: argparse.Namespace) -> Config:
    n = args.instance
    if not 0 <= n <= 200:
        raise ValueError("--instance must be 0..200")
    if args.control_rate <= 0 or args.control_rate > 2000:
        raise ValueError("--control-rate must be in (0, 2000] Hz")
    if args.auto_arm and not args.trajectory:
        raise ValueError("--auto-arm needs --trajectory")
    if args.save_params_on_exit and not args.params:
        raise ValueError("--save-params-on-exit needs --params FILE")
    if args.sim_timeout <= 0:
        raise ValueError("--sim-timeout must be positive")
    if args.signing_key:
        load_key_file(args.signing_key)  # SigningKeyError (a ValueError) says what is wrong with it
    host = ports.parse_bind(args.bind)  # ValueError says what is wrong
    return Config(
        instance=n,
        sysid=ports.system_id(n),
        hil_addr=(ports.LOCALHOST, args.hil_port if args.hil_port is not None else ports.hil_port(n)),
        control_rate_hz=args.control_rate,
        gcs_bind=(host, args.gcs_port if args.gcs_port is not None else ports.gcs_local_port(n)),
        gcs_remotes=_remotes(args.gcs_remote, ports.gcs_remote_port(n)),
        api_bind=(host, args.api_port if args.api_port is not None else ports.api_local_port(n)),
        api_remotes=_remotes(args.api_remote, ports.api_remote_port(n)),
        params_file=args.params,
        save_params_on_exit=args.save_params_on_exit,
        controller=args.controller,
        preset=args.preset,
        zenoh=args.zenoh,
        trajectory=args.trajectory,
        auto_arm=args.auto_arm,
        sim_timeout_s=args.sim_timeout,
        origin=_origin(args),
        seed=args.seed,
        signing_key=args.signing_key,
        mavlink_batch_s=_batch_s(args.mavlink_batch_ms),
    )


def _batch_s(ms: float) -> float:
    if not 0.0 <= ms <= MAX_BATCH_MS:  # also NaN
        raise ValueError(f"--mavlink-batch-ms must be between 0 and {MAX_BATCH_MS:g}, not {ms!r}")
    return ms / 1e3


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        cfg = config_from_args(args)
    except ValueError as e:
        ap.error(str(e))
    try:
        return run(cfg)
    except OSError as e:  # e.g. a port in use
        print(f"autopilot: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
