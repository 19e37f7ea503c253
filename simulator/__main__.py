"""``python -m simulator`` / ``quadsil-sim``: the simulator process of one vehicle (instance N).

Binds UDP 127.0.0.1:4560+N for the HIL link (lockstep with the autopilot, see :mod:`simulator.hil`), flies a
scenario (built-in name or TOML file) and publishes ground truth and motor states on Zenoh when
``quadsil_common.telemetry`` is available. Exit codes: 0 = duration reached or stopped by SIGINT/SIGTERM,
1 = cannot start (bad scenario, port taken), 2 = bad arguments, 3 = autopilot lost.

``--home LAT,LON,ALT`` is the geodetic origin of the world (default PX4_HOME_LAT/LON/ALT, else PX4 SITL's Zurich
home; the autopilot needs the same), ``--speed`` defaults to PX4_SIM_SPEED_FACTOR (else 1), and ``--bind ADDR``
binds the HIL socket elsewhere than 127.0.0.1 (opt-in: an autopilot in another container).

``--hold-start`` holds t = 0 (re-sending the first HIL set) until the autopilot's first answer instead of
free-running with motors off, so that a bench or equivalence flight starts in lockstep at exactly t = 0;
``--batch-set`` sends each set as one datagram (fewer syscalls and wake-ups: the fast set-up at
``--speed 0``); ``--stats-json FILE`` writes the run's counters and timings, ``--record FILE`` (.npz) the
state and motor command of every control step; ``--signing-key FILE`` signs the HIL link with MAVLink 2 signing
(the autopilot must have the same key; docs/security.md#signing).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import signal
import sys

import numpy as np

from quadsil_common import ports

USEC_PER_S = 1_000_000


def _positive_rate(text: str) -> float:
    v = float(text)
    if not v > 0 or v != v:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def _non_negative(text: str) -> float:
    v = float(text)
    if not v >= 0 or v == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text}")
    return v


def _port(text: str) -> int:
    v = int(text)
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"a UDP port is 0..65535, got {v}")
    return v


def _version() -> str:
    """The quadsil distribution's version (pyproject.toml's, the one source), "0+unknown" if not installed."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("quadsil")
    except PackageNotFoundError:
        return "0+unknown"


def _home(text: str) -> tuple[float, float, float]:
    try:
        return ports.parse_home(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _bind(text: str) -> str:
    try:
        return ports.parse_bind(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _env_defaults(args, parser) -> None:
    """--speed and --home from PX4 SITL's environment names when not given (docs/testing.md#launch-options)."""
    try:
        if args.speed is None:
            args.speed = ports.speed_from_env(1.0)
        if args.home is None:
            env_home = ports.home_from_env()
            args.home = None if env_home is None else ports.parse_home(env_home)
    except ValueError as e:
        parser.error(str(e))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quadsil-sim",
        description="quadsil simulator: the paper's quadrotor and DC motors, HIL link to the autopilot.",
        epilog="Binds 127.0.0.1 unless --bind says otherwise; never sends HEARTBEAT. Stop it with Ctrl-C or SIGTERM.",
    )
    p.add_argument("--version", action="version", version=f"%(prog)s {_version()}")
    p.add_argument("--instance", "-i", type=int, default=0, help="instance N (sysid 1+N, port 4560+N)")
    p.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    p.add_argument("--scenario", default="ground",
                   help="built-in name (paper, ground, payload_wind, motor_failure) or a TOML file (default: ground)")
    p.add_argument("--physics-rate", type=_positive_rate, default=1000.0, help="physics step rate, Hz")
    p.add_argument("--control-rate", type=_positive_rate, default=250.0,
                   help="HIL exchange rate, Hz (must divide the physics rate)")
    p.add_argument("--speed", type=_non_negative, default=None,
                   help="0 = as fast as possible, 1 = real time, k = k× real time "
                        f"(before lockstep, speed 0 free-runs at real time; default ${ports.SPEED_ENV}, else 1)")
    p.add_argument("--hil-port", type=int, default=None, help="UDP port to bind (default 4560+N)")
    p.add_argument("--bind", type=_bind, default=ports.LOCALHOST, metavar="ADDR",
                   help="IPv4 address the HIL socket binds (default 127.0.0.1; another only when asked)")
    p.add_argument("--home", type=_home, default=None, metavar="LAT,LON,ALT",
                   help="geodetic origin of the world, degrees and m AMSL (default $PX4_HOME_LAT/LON/ALT, "
                        "else 47.397742,8.545594,488); the autopilot needs the same")
    p.add_argument("--duration", type=_positive_rate, default=None, help="simulated seconds, then exit")
    p.add_argument("--timeout", type=_positive_rate, default=5.0,
                   help="wall seconds without an autopilot answer before it counts as lost "
                        "(at most 0.5 s once its port is reported closed)")
    p.add_argument("--resend-ms", type=_positive_rate, default=20.0,
                   help="wall ms without an answer before the same HIL_SENSOR set is sent again")
    p.add_argument("--on-lost", choices=("exit", "freerun"), default="exit",
                   help="when the autopilot is lost: exit with code 3 (default) or free-run with motors off")
    p.add_argument("--wait-for-autopilot", action=argparse.BooleanOptionalAction, default=True,
                   help="keep the world paused at t=0 until the autopilot's first datagram (default: yes)")
    p.add_argument("--batch-set", action=argparse.BooleanOptionalAction, default=False,
                   help="send each HIL set as one datagram of concatenated MAVLink frames (quadsil's launcher "
                        "turns it on for its own pair)")
    p.add_argument("--hold-start", action="store_true",
                   help="hold t=0 and re-send the first HIL set until the autopilot's first answer "
                        "(lockstep from exactly t=0) instead of free-running with motors off until then; "
                        "implies --wait-for-autopilot")
    p.add_argument("--control-port", type=_port, default=None, metavar="PORT",
                   help="a UDP port on 127.0.0.1 that holds simulated time for a test: JSON requests "
                        '{"run_until_s": T} (docs/testing.md#holds); 0 = any free port (printed)')
    p.add_argument("--hold-at", type=_non_negative, default=None, metavar="T",
                   help="with --control-port: hold at the first set with t >= T s until told to run on")
    p.add_argument("--stats-json", default=None, metavar="FILE",
                   help="write the run's counters, per-step timings and pacing figures as JSON at exit")
    p.add_argument("--record", default=None, metavar="FILE",
                   help="write every control step's time_usec, plant state x[17] and motor command (.npz)")
    p.add_argument("--gps-rate", type=_positive_rate, default=10.0, help="HIL_GPS rate, Hz")
    p.add_argument("--telemetry-rate", type=_non_negative, default=50.0,
                   help="Zenoh 'state'/'motors' rate, Hz of simulated time (0 = no telemetry)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing on the HIL link: key file of 32 bytes + u64 LE timestamp, mode 0600 "
                        "(PX4's mavlink-signing-key.bin); the autopilot needs the same key")
    p.add_argument("--zenoh-config", default=None,
                   help="Zenoh JSON5 config file (default: client of tcp/127.0.0.1:7447)")
    return p


def _check_rates(args, parser) -> tuple[float, float]:
    """(physics_dt_s, control_period_s), both whole µs, the physics step dividing the control period."""
    phys_us = USEC_PER_S / args.physics_rate
    ctrl_us = USEC_PER_S / args.control_rate
    if abs(phys_us - round(phys_us)) > 1e-6 or round(phys_us) < 1:
        parser.error(f"--physics-rate {args.physics_rate:g} Hz does not give a whole number of µs per step")
    if abs(ctrl_us - round(ctrl_us)) > 1e-6:
        parser.error(f"--control-rate {args.control_rate:g} Hz does not give a whole number of µs per period")
    if round(ctrl_us) % round(phys_us):
        parser.error(
            f"--control-rate {args.control_rate:g} Hz must divide --physics-rate {args.physics_rate:g} Hz"
        )
    return round(phys_us) / USEC_PER_S, round(ctrl_us) / USEC_PER_S


def _telemetry(args, sysid: int):
    """(publish callable or None, closer) — telemetry is optional and never fatal."""
    if args.telemetry_rate == 0:
        return None, lambda: None
    try:
        from quadsil_common.telemetry import TelemetryPublisher  # imports zenoh
    except ImportError as e:
        print(f"quadsil-sim: telemetry off ({e})", flush=True)
        return None, lambda: None
    try:
        pub = TelemetryPublisher(sysid, args.zenoh_config, process="simulator")
    except Exception as e:  # noqa: BLE001 - a bad Zenoh config must not stop the simulator
        print(f"quadsil-sim: telemetry off ({e})", flush=True)
        return None, lambda: None
    return pub.publish, pub.close


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.instance < 0:
        parser.error("--instance must be >= 0")
    _env_defaults(args, parser)
    physics_dt_s, period_s = _check_rates(args, parser)
    hil_port = ports.hil_port(args.instance) if args.hil_port is None else args.hil_port
    sysid = ports.system_id(args.instance)

    # Heavy imports after argument parsing, so that --help is instant.
    from quadsil_common.geo import Origin
    from simulator.hil import HilConfig, HilSimulator, open_hil_socket
    from simulator.scenario import Plant, load_scenario
    from simulator.sensors import SensorModel, sensor_rng

    origin = Origin(*args.home) if args.home is not None else Origin()

    try:
        scenario = load_scenario(args.scenario)
        changes = {"physics_dt_s": physics_dt_s}
        if args.seed is not None:
            changes["seed"] = args.seed
        scenario = dataclasses.replace(scenario, **changes)
        config = HilConfig(
            sysid=sysid,
            control_rate_hz=args.control_rate,
            speed=args.speed,
            resend_timeout_s=args.resend_ms / 1000.0,
            lost_timeout_s=args.timeout,
            on_lost=args.on_lost,
            duration_s=args.duration,
            wait_for_autopilot=args.wait_for_autopilot,
            gps_rate_hz=args.gps_rate,
            publish_rate_hz=args.telemetry_rate,
            batch_set=args.batch_set,
            hold_start=args.hold_start,
            record=args.record is not None,
            origin=origin,
        )
        plant = Plant(scenario)
    except ValueError as e:
        print(f"quadsil-sim: {e}", file=sys.stderr, flush=True)
        return 1
    # Compile (or load from numba's cache) the plant's jitted code on a throwaway copy, not in the first step.
    warm = copy.deepcopy(plant)
    warm.advance(np.zeros(4), period_s)
    warm.truth()

    signing = None
    if args.signing_key:
        from quadsil_common.signing import Signing, SigningKeyError

        try:
            signing = Signing.from_file(args.signing_key, log=lambda line: print(f"quadsil-sim: {line}", flush=True))
        except SigningKeyError as e:
            print(f"quadsil-sim: {e}", file=sys.stderr, flush=True)
            return 1
    try:
        sock = open_hil_socket(hil_port, args.bind)
    except OSError as e:
        print(f"quadsil-sim: {e.strerror} (another simulator for instance {args.instance}?)", file=sys.stderr)
        return 1
    hold = None
    if args.control_port is not None:
        from simulator.hold import HoldControl

        try:
            hold = HoldControl(args.control_port, args.hold_at, config.period_usec)
        except OSError as e:
            sock.close()
            print(f"quadsil-sim: cannot bind the control port udp {ports.LOCALHOST}:{args.control_port}: {e.strerror}",
                  file=sys.stderr, flush=True)
            return 1
        print(f"quadsil-sim: control port udp {ports.LOCALHOST}:{hold.port}"
              + ("" if args.hold_at is None else f", holding at t={args.hold_at:g} s"), flush=True)
    elif args.hold_at is not None:
        sock.close()
        print("quadsil-sim: --hold-at needs --control-port (nothing could end the hold)", file=sys.stderr, flush=True)
        return 2
    publish, close_telemetry = _telemetry(args, sysid)
    sim = HilSimulator(plant, SensorModel(sensor_rng(scenario.seed), origin=origin), sock, config, publish=publish,
                       signing=signing, hold=hold)

    def on_signal(signum, _frame):
        sim.stop(signal.Signals(signum).name)

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    speed = "as fast as possible" if args.speed == 0 else f"{args.speed:g}x real time"
    print(
        f"quadsil-sim: instance {args.instance} (system {sysid}), scenario {scenario.name!r}, "
        f"seed {scenario.seed}, physics {args.physics_rate:g} Hz, control {args.control_rate:g} Hz, {speed}, "
        f"home {origin.lat_deg:.7f},{origin.lon_deg:.7f},{origin.alt_amsl_m:g}",
        flush=True,
    )
    status = None
    try:
        status = sim.run()
    finally:
        sock.close()
        if hold is not None:
            hold.close()
        if signing is not None:
            signing.persist()  # at exit: a restart starts after every timestamp used
        close_telemetry()
        _write_outputs(args, sim, status)
    reason = f" ({sim.stop_reason})" if sim.stop_reason else ""
    print(f"quadsil-sim: {sim.stats.summary(status, plant.time_usec / USEC_PER_S)}{reason}", flush=True)
    return status.exit_code


def _write_outputs(args, sim, status) -> None:
    """--stats-json and --record files (also after an error: whatever was measured)."""
    try:
        if args.stats_json:
            with open(args.stats_json, "w") as f:
                json.dump(sim.stats.as_dict(status), f, indent=1)
        if args.record:
            np.savez(args.record, **sim.recording())
    except OSError as e:
        print(f"quadsil-sim: cannot write {e.filename}: {e.strerror}", file=sys.stderr, flush=True)


if __name__ == "__main__":
    sys.exit(main())
