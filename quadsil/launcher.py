"""`quadsil up`: start vehicles (simulator + autopilot for instance N, or N.. N+count-1) and keep them until Ctrl-C.

    quadsil up [--instance N] [--count C] [--speed K] [--seed S] [--scenario NAME|FILE] [--home LAT,LON,ALT]
               [--bind ADDR] [-- AUTOPILOT ARGS...]

``--count C`` is PX4's ``sim_vehicle.py -n C`` / ``sitl_multiple_run.sh C``: instances N .. N+C-1 on their
instance offsets (docs/testing.md#launch-options), one Zenoh router for all, seeds S, S+1, ...; when one
vehicle's process dies, every vehicle is stopped. ``--home`` goes to both processes of every vehicle; ``--speed``
and ``--home`` default to PX4's PX4_SIM_SPEED_FACTOR and PX4_HOME_LAT/LON/ALT. ``--bind ADDR`` binds the
autopilots' GCS and API links on ADDR (opt-in; the HIL link stays on 127.0.0.1).

Starts ``python -m simulator`` and, once its HIL port is bound, ``python -m autopilot`` with the same
``--instance --seed --hil-port --speed --control-rate`` (arguments after ``--`` go to the autopilot as they
are), prints where a ground station connects, and waits for the HIL lockstep. Ctrl-C or SIGTERM stops both
children by pid (SIGTERM, then SIGKILL after a grace period); when either child dies, that is reported within
a second and the other one is stopped. By default a Zenoh router is hosted on tcp/127.0.0.1:7447 (or an
existing one reused) so that the vehicle's telemetry has somewhere to go.

:class:`VehicleProcesses` is the same thing as a context manager for tests and gcs scripts::

    with VehicleProcesses(instance=1, speed=0) as v:   # started, lockstep established
        ...                                            # fly it over 127.0.0.1:14541
    # both processes stopped by pid, also when the body raised

:func:`vehicle_processes` builds one on free loopback ports (what `quadsil compare` and `quadsil demo` fly);
:func:`host_router` is the optional Zenoh router all three host.
"""

from __future__ import annotations

import argparse
import collections
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from quadsil_common import ports

LOCKSTEP_MARKER = "lockstep established"  # simulator.lockstep.LOCKSTEP_MARKER (not imported: no numpy needed here)
SIM_READY = re.compile(r"waiting for the autopilot|free-running")  # the simulator's HIL socket is bound
REPO = Path(__file__).resolve().parents[1]
MAX_INSTANCE = 200  # the autopilot's --instance range is 0..200


_print_lock = threading.RLock()  # re-entrant: the signal handler may print while main holds it
log = logging.getLogger("quadsil.up")


def say(line: str, file=None) -> None:
    """One whole line to stdout (or ``file``), never interleaved with the children's echoed output."""
    out = sys.stdout if file is None else file
    with _print_lock:
        out.write(line + "\n")
        out.flush()


class VehicleError(RuntimeError):
    """A vehicle process could not be started, died, or never reached lockstep; the message says which."""


class _Child:
    """One child process, its output kept (last lines) and optionally echoed with a prefix."""

    def __init__(self, name: str, cmd: list[str], echo: Callable[[str], None] | None, env: dict, cwd: Path):
        self.name = name
        self.cmd = cmd
        self.lines: collections.deque[str] = collections.deque(maxlen=2000)
        self.marker_seen: dict[str, threading.Event] = {}
        self._patterns: list[tuple[re.Pattern, threading.Event]] = []
        self._echo = echo
        self.proc = subprocess.Popen(
            cmd,
            cwd=cwd,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            encoding="utf-8",
            errors="replace",  # a stray byte must not kill the reader (the child would block on a full pipe)
            bufsize=1,
            start_new_session=True,  # the terminal's Ctrl-C reaches only us; we stop the children in order
        )
        self._reader = threading.Thread(target=self._read, name=f"{name}-output", daemon=True)

    def watch(self, pattern: re.Pattern) -> threading.Event:
        ev = threading.Event()
        self._patterns.append((pattern, ev))
        return ev

    def start_reader(self) -> None:
        self._reader.start()

    def _read(self) -> None:
        for raw in self.proc.stdout:
            line = raw.rstrip("\n")
            self.lines.append(line)
            for pattern, ev in self._patterns:
                if not ev.is_set() and pattern.search(line):
                    ev.set()
            if self._echo is not None:
                try:
                    self._echo(f"[{self.name}] {line}")
                except Exception:  # noqa: BLE001 - keep draining the pipe whatever the echo does
                    self._echo = None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def returncode(self) -> int | None:
        return self.proc.poll()

    def signal(self, signum: int) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.send_signal(signum)  # by pid (Popen), never by name
            except ProcessLookupError:
                pass

    def join_output(self, timeout_s: float = 2.0) -> None:
        if self._reader.is_alive():
            self._reader.join(timeout_s)

    def tail(self, n: int = 10) -> str:
        return "\n".join(list(self.lines)[-n:])


def _describe(code: int | None) -> str:
    if code is None:
        return "running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class VehicleProcesses:
    """The simulator and the autopilot of one vehicle as child processes; always stopped by pid.

    ``sim_cmd`` / ``autopilot_cmd`` replace the ``[python, -m, simulator|autopilot]`` prefix (tests use a fake
    autopilot); the common options (``signing_key`` included) are appended to both. ``echo`` receives each
    output line prefixed with ``[sim]`` / ``[autopilot]`` (None: keep quiet; the last lines are kept in
    ``.sim.lines``).
    """

    def __init__(
        self,
        instance: int = 0,
        *,
        seed: int | None = None,
        scenario: str | None = None,
        speed: float = 1.0,
        control_rate_hz: float = 250.0,
        physics_rate_hz: float | None = None,
        hil_port: int | None = None,
        sim_args: Sequence[str] = (),
        autopilot_args: Sequence[str] = (),
        sim_cmd: Sequence[str] | None = None,
        autopilot_cmd: Sequence[str] | None = None,
        echo: Callable[[str], None] | None = say,
        start_timeout_s: float = 60.0,
        lockstep_timeout_s: float = 60.0,
        stop_timeout_s: float = 5.0,
        wait_lockstep: bool = True,
        env: dict | None = None,
        signing_key: str | None = None,
        home: str | None = None,
        bind: str | None = None,
    ):
        self.instance = instance
        self.hil_port = ports.hil_port(instance) if hil_port is None else hil_port
        self.speed = speed
        self.start_timeout_s = start_timeout_s
        self.lockstep_timeout_s = lockstep_timeout_s
        self.stop_timeout_s = stop_timeout_s
        self.wait_lockstep_on_enter = wait_lockstep
        self.echo = echo
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        common = [
            "--instance", str(instance),
            "--hil-port", str(self.hil_port),
            "--control-rate", f"{control_rate_hz:g}",
        ]
        if seed is not None:
            common += ["--seed", str(seed)]
        if signing_key is not None:  # MAVLink 2 signing on every link of both processes (one key)
            common += ["--signing-key", str(signing_key)]
        if home is not None:  # "LAT,LON,ALT": the world's origin, the same for both (they must agree)
            common += [f"--home={home}"]  # one token: a southern latitude starts with '-'
        # Only the simulator paces: the autopilot's clock is the simulator's time_usec, it takes no --speed.
        sim = list(sim_cmd or [sys.executable, "-m", "simulator"]) + common + ["--speed", f"{speed:g}"]
        if sim_cmd is None:  # our autopilot reads a whole set in one datagram: one sendto a step, not three or
            sim.append("--batch-set")  # four (docs/contracts.md, HIL link); --no-batch-set in sim_args wins
        if scenario is not None:
            sim += ["--scenario", str(scenario)]
        if physics_rate_hz is not None:
            sim += ["--physics-rate", f"{physics_rate_hz:g}"]
        self.sim_cmdline = sim + list(sim_args)
        bind_args = [] if bind is None else ["--bind", str(bind)]  # the GCS/API links only; HIL stays loopback
        self.autopilot_cmdline = list(autopilot_cmd or [sys.executable, "-m", "autopilot"]) + common + bind_args + list(
            autopilot_args
        )
        self.sim: _Child | None = None
        self.autopilot: _Child | None = None
        self.exit_codes: dict[str, int | None] = {}  # of the last stop()
        self._lockstep: threading.Event | None = None

    # -- life cycle ---------------------------------------------------------------------------------------

    def children(self) -> list[_Child]:
        return [c for c in (self.sim, self.autopilot) if c is not None]

    def start(self) -> None:
        """Start the simulator, wait until its HIL port is bound, then start the autopilot."""
        try:
            self.sim = _Child("sim", self.sim_cmdline, self.echo, self.env, REPO)
            ready = self.sim.watch(SIM_READY)
            self._lockstep = self.sim.watch(re.compile(re.escape(LOCKSTEP_MARKER)))
            self.sim.start_reader()
            self._wait(ready, self.start_timeout_s, "the simulator to bind its HIL port")
            self.autopilot = _Child("autopilot", self.autopilot_cmdline, self.echo, self.env, REPO)
            self.autopilot.start_reader()
        except BaseException:
            self.stop()
            raise

    def wait_lockstep(self, timeout_s: float | None = None) -> None:
        """Block until the simulator reports HIL lockstep (VehicleError if a child dies or on timeout)."""
        if self._lockstep is None:
            raise VehicleError("not started")
        timeout_s = self.lockstep_timeout_s if timeout_s is None else timeout_s
        self._wait(self._lockstep, timeout_s, "HIL lockstep")

    def _wait(self, event: threading.Event, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not event.wait(0.05):
            dead = self.dead()
            if dead:
                raise VehicleError(f"{dead} while waiting for {what}")
            if time.monotonic() > deadline:
                raise VehicleError(f"no {what} within {timeout_s:g} s")

    def dead(self) -> str | None:
        """A sentence about the first child that is no longer running, else None."""
        for c in self.children():
            code = c.returncode()
            if code is not None:
                c.join_output(0.5)
                tail = c.tail(5)
                return f"the {c.name} (pid {c.pid}) stopped: {_describe(code)}" + (
                    f"; its last output:\n{tail}" if tail else ""
                )
        return None

    def stop(self) -> dict[str, int | None]:
        """SIGTERM to both children by pid, SIGKILL to any still alive after ``stop_timeout_s``; idempotent.

        Returns each child's exit code (negative: killed by that signal)."""
        children = self.children()
        for c in reversed(children):  # autopilot first: the simulator then sees a clean end, not a crash
            c.signal(signal.SIGTERM)
        deadline = time.monotonic() + self.stop_timeout_s
        for c in children:
            try:
                c.proc.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                c.signal(signal.SIGKILL)
                c.proc.wait(timeout=5.0)
        for c in children:
            c.join_output()
        self.exit_codes = {c.name: c.returncode() for c in children}
        return self.exit_codes

    def __enter__(self) -> VehicleProcesses:
        self.start()
        try:
            if self.wait_lockstep_on_enter:
                self.wait_lockstep()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody has bound right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((ports.LOCALHOST, 0))
        return s.getsockname()[1]


def vehicle_processes(instance: int = 0, *, speed: float = 0.0, seed: int | None = None,
                      scenario: str | None = None, echo=None, extra_autopilot_args: tuple[str, ...] = (),
                      sim_args: tuple[str, ...] = ()) -> tuple[VehicleProcesses, str]:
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
    return vehicle, f"udpin:{ports.LOCALHOST}:{api_remote}"


def host_router(port: int = ports.ZENOH_ROUTER_PORT, say: Callable[[str], None] = say, off: str = "telemetry off"):
    """The Zenoh router of the default deployment (hosted, or an existing one reused), or None.

    Telemetry is optional, so a missing zenoh or a port owned by something else only warns (``off`` says what
    the caller does without it)."""
    try:
        from quadsil.zenoh_router import RouterError, start_router
    except ImportError as e:
        say(f"no Zenoh router ({e}): {off}")
        return None
    try:
        router = start_router(port)
    except RouterError as e:
        say(f"no Zenoh router ({e}): {off}")
        return None
    say(f"{'reusing the' if router.reused else 'hosting a'} Zenoh router on {router.endpoint}")
    return router


# -- quadsil up -------------------------------------------------------------------------------------------


def connection_help(instance: int, bind: str | None = None) -> str:
    """Where ground stations and scripts connect to vehicle ``instance`` (``bind``: its GCS/API links' address)."""
    sysid = ports.system_id(instance)
    api = ports.api_remote_port(instance)
    gcs = ports.gcs_remote_port(instance)
    lines = [
        f"vehicle {instance}: system id {sysid}, HIL on udp 127.0.0.1:{ports.hil_port(instance)}",
        f"  QGroundControl : listens on udp {gcs} by default (the vehicle sends there): just start it",
        f"  MAVSDK         : Mavsdk(...).add_any_connection('udpin://127.0.0.1:{api}')",
        f"  pymavlink      : mavutil.mavlink_connection('udpin:127.0.0.1:{api}')",
        f"  MAVProxy       : mavproxy.py --master=udp:127.0.0.1:{gcs}  (instead of QGC: same port)",
    ]
    if bind is not None and bind != ports.LOCALHOST:
        lines.append(f"  from elsewhere : the GCS link binds udp {bind}:{ports.gcs_local_port(instance)}, the API link "
                     f"udp {bind}:{ports.api_local_port(instance)}; a GCS that sends there first is answered")
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quadsil up",
        description="Start a vehicle: simulator + autopilot for instance N, until Ctrl-C.",
        epilog="Arguments after `--` are passed to the autopilot unchanged.",
    )
    from quadsil import __version__

    p.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    p.add_argument("-v", "--verbose", action="count", default=0,
                   help="also the command line of every process started")
    p.add_argument("-q", "--quiet", action="store_true",
                   help="only warnings and errors (on stderr): no connection help, no echo of the processes' output")
    p.add_argument("--instance", "-i", type=int, default=0, help="vehicle instance N (default 0)")
    p.add_argument("--count", "-n", type=int, default=1,
                   help="start C vehicles, instances N .. N+C-1 (like sim_vehicle.py -n; default 1)")
    p.add_argument("--seed", type=int, default=None, help="random seed for both processes")
    p.add_argument("--scenario", default=None,
                   help="scenario: paper, ground, payload_wind, motor_failure or a TOML file")
    p.add_argument("--speed", type=float, default=None,
                   help=f"0 = as fast as possible, 1 = real time (default ${ports.SPEED_ENV}, else 1)")
    p.add_argument("--home", default=None, metavar="LAT,LON,ALT",
                   help="home (the world's origin) of every vehicle, to both processes "
                        "(default $PX4_HOME_LAT/LON/ALT, else PX4 SITL's Zurich home)")
    p.add_argument("--bind", default=None, metavar="ADDR",
                   help="IPv4 address the autopilots' GCS and API links bind (default 127.0.0.1; e.g. 0.0.0.0 in "
                        "a container with published ports); the HIL link stays on 127.0.0.1")
    p.add_argument("--control-rate", type=float, default=250.0, help="HIL/control rate, Hz (default 250)")
    p.add_argument("--physics-rate", type=float, default=None, help="physics rate, Hz (default 1000)")
    p.add_argument("--hil-port", type=int, default=None, help="HIL UDP port (default 4560+N; only with --count 1)")
    p.add_argument("--sim-arg", action="append", default=[], metavar="ARG",
                   help="extra simulator argument (repeatable), e.g. --sim-arg=--batch-set")
    p.add_argument("--zenoh", action=argparse.BooleanOptionalAction, default=True,
                   help="telemetry to the Zenoh router on tcp/127.0.0.1:7447, hosted here unless one runs there "
                        "already (default: yes; --no-zenoh: no telemetry)")
    p.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="both processes are Zenoh clients as this JSON5 file says (a fleet); no router hosted")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing on every link of both processes: key file of 32 bytes + u64 LE "
                        "timestamp, mode 0600 (docs/security.md#signing)")
    p.add_argument("--lockstep-timeout", type=float, default=60.0,
                   help="seconds to wait for the HIL lockstep before giving up (default 60)")
    return p


def telemetry_args(args, tell: Callable[[str], None], port: int = ports.ZENOH_ROUTER_PORT):
    """(the router handle or None, simulator args, autopilot args) for `quadsil up`'s telemetry options.

    With Zenoh on, both processes always publish: to the router hosted here, to the one already on
    tcp/127.0.0.1:7447, or (the port held by something else) to that endpoint anyway — clients retry, so
    telemetry starts whenever a router appears there."""
    sim_args = list(args.sim_arg)  # extras last: they win over ours
    if args.zenoh_config:
        return None, ["--zenoh-config", args.zenoh_config, *sim_args], ["--zenoh", args.zenoh_config]
    if not args.zenoh:
        return None, ["--telemetry-rate", "0", *sim_args], []
    router = host_router(port, say=tell, off="publishing to it anyway, for when a router appears there")
    ep = router.endpoint if router is not None else f"tcp/{ports.LOCALHOST}:{port}"
    return router, sim_args, ["--zenoh", ep]  # the simulator is a client of tcp/127.0.0.1:7447 by default


def check_args(args) -> str | None:
    """What is wrong with `quadsil up`'s arguments (after the environment's defaults are applied), or None."""
    if args.instance < 0:
        return "--instance must be >= 0"
    if args.count < 1:
        return "--count must be >= 1"
    if args.instance + args.count - 1 > MAX_INSTANCE:
        return f"--instance + --count - 1 must be <= {MAX_INSTANCE} (the autopilot's last instance)"
    if args.count > 1 and args.hil_port is not None:
        return "--hil-port names one port: use the default 4560+N with --count > 1"
    try:
        if args.speed is None:
            args.speed = ports.speed_from_env(1.0)
        elif not (args.speed >= 0 and args.speed != float("inf")):
            return f"--speed must be a finite number >= 0, got {args.speed!r}"
        home = args.home if args.home is not None else ports.home_from_env()
        args.home = None if home is None else ",".join(repr(v) for v in ports.parse_home(home))
        if args.bind is not None:
            args.bind = ports.parse_bind(args.bind)
    except ValueError as e:
        return str(e)
    if args.signing_key:
        from quadsil_common.signing import SigningKeyError, load_key_file

        try:
            load_key_file(args.signing_key)  # say what is wrong before starting anything
        except SigningKeyError as e:
            return str(e)
    return None


def fleet(args, sim_args: list[str], ap_args: list[str]) -> list[VehicleProcesses]:
    """The (not yet started) vehicles of `quadsil up`: instances N .. N+C-1, seeds S, S+1, ..."""
    out = []
    for k in range(args.count):
        instance = args.instance + k
        echo = say if args.count == 1 else (lambda line, i=instance: say(f"[{i}]{line}"))
        echo = None if args.quiet else echo
        out.append(VehicleProcesses(
            instance,
            seed=None if args.seed is None else args.seed + k,
            scenario=args.scenario,
            speed=args.speed,
            control_rate_hz=args.control_rate,
            physics_rate_hz=args.physics_rate,
            hil_port=args.hil_port,
            sim_args=sim_args,
            autopilot_args=ap_args,
            lockstep_timeout_s=args.lockstep_timeout,
            signing_key=args.signing_key,
            home=args.home,
            bind=args.bind,
            echo=echo,
        ))
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    args = build_parser().parse_args(argv)
    problem = check_args(args)
    if problem:
        say(f"quadsil up: {problem}", file=sys.stderr)
        return 2
    handlers = _log_to_console(logging.WARNING if args.quiet else logging.DEBUG if args.verbose else logging.INFO)

    stopping = {"signal": None, "cleanup": False}

    def on_signal(signum, _frame):
        if stopping["signal"] is None and not stopping["cleanup"]:
            stopping["signal"] = signal.Signals(signum).name
            raise KeyboardInterrupt  # unwinds to the `except` below, which stops every child by pid
        say("quadsil up: stopping, please wait")  # never raise into the stopping itself: it would orphan children

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    router = None
    vehicles: list[VehicleProcesses] = []
    rc = 0
    try:
        router, sim_args, ap_args = telemetry_args(args, log.info)
        for k in range(args.count):
            if not args.quiet:
                say(connection_help(args.instance + k, args.bind))
        vehicles = fleet(args, sim_args, ap_args + extra)  # extras last: they win over ours
        for v in vehicles:  # every simulator and autopilot started, then each must reach lockstep
            log.debug("instance %d: %s", v.instance, " ".join(v.sim_cmdline))
            log.debug("instance %d: %s", v.instance, " ".join(v.autopilot_cmdline))
            v.start()
        for v in vehicles:
            v.wait_lockstep()
        which = f"vehicle {args.instance}" if args.count == 1 else \
            f"{args.count} vehicles (instances {args.instance}..{args.instance + args.count - 1})"
        log.info("%s ready (HIL lockstep established); Ctrl-C stops %s", which, "it" if args.count == 1 else "them")
        while rc == 0:
            for v in vehicles:
                dead = v.dead()
                if dead:
                    log.warning("%s", dead)
                    log.warning("stopping the other process%s", "" if args.count == 1 else "es of every vehicle")
                    rc = 1
                    break
            else:
                time.sleep(0.2)
    except KeyboardInterrupt:
        stopping["cleanup"] = True
        _stop_all(vehicles)
        codes = "; ".join(", ".join(f"{k} {_describe(c)}" for k, c in v.exit_codes.items()) for v in vehicles)
        what = "vehicle stopped" if args.count == 1 else f"{len(vehicles)} vehicles stopped"
        log.info("%s: %s (%s)", stopping["signal"] or "SIGINT", what, codes)
    except VehicleError as e:
        stopping["cleanup"] = True
        log.error("%s", e)
        rc = 1
    finally:
        stopping["cleanup"] = True
        _stop_all(vehicles)  # idempotent: by pid, SIGTERM then SIGKILL
        if router is not None:
            router.close()
        for s, h in old.items():
            signal.signal(s, h)
        for h in handlers:
            log.removeHandler(h)
    return rc


class _Below(logging.Filter):
    def __init__(self, level: int):
        super().__init__()
        self.level = level

    def filter(self, record: logging.LogRecord) -> bool:
        return record.levelno < self.level


def _log_to_console(level: int) -> list[logging.Handler]:
    """`quadsil up`'s own lines: below WARNING to stdout, warnings and errors to stderr, whole lines only."""
    out = logging.StreamHandler(sys.stdout)
    out.addFilter(_Below(logging.WARNING))
    err = logging.StreamHandler(sys.stderr)
    err.setLevel(logging.WARNING)
    handlers = [out, err]
    for h in handlers:
        h.setFormatter(logging.Formatter("quadsil up: %(message)s"))
        h.createLock()
        h.lock = _print_lock  # never interleaved with the children's echoed lines (say)
        log.addHandler(h)
    log.setLevel(level)
    log.propagate = False
    return handlers


def _stop_all(vehicles: list[VehicleProcesses]) -> None:
    for v in reversed(vehicles):
        v.stop()


if __name__ == "__main__":
    sys.exit(main())
