"""The pytest plugin for users' SIL tests: fixtures that start quadsil vehicles on free ports and stop them by pid.

Registered through the ``pytest11`` entry point ``quadsil.pytest_plugin``, so ``pip install quadsil`` is enough
(``-p no:quadsil.pytest_plugin`` turns it off). Fixtures:

- ``quadsil_vehicle``: one vehicle (simulator + autopilot processes) in HIL lockstep from t = 0, a
  :class:`SilVehicle` (``mavlink_url``, ``mavsdk_url``, ``sysid``, ``instance``, ...); stopped by pid after the test.
- ``quadsil_vehicles``: a factory, ``quadsil_vehicles(n=1, **options) -> list[SilVehicle]``, for several.

Options (command line, else the environment, else the default): ``--quadsil-speed`` (``PX4_SIM_SPEED_FACTOR``,
default 0 = as fast as the lockstep allows), ``--quadsil-seed`` (default 0), ``--quadsil-scenario`` (default
``ground``), ``--quadsil-controller`` (default: the autopilot's), ``--quadsil-home`` (``PX4_HOME_LAT/LON/ALT``).
Per test: ``@pytest.mark.quadsil(seed=3, ...)`` or
``@pytest.mark.parametrize("quadsil_vehicle", [{"seed": 1}, {"seed": 2}], indirect=True)``.

``hold_at_s=T`` starts the vehicle held at T s of simulated time; ``vehicle.run_until(T2)`` runs it on to the
next hold, and what the test sent meanwhile acts at the held step (docs/testing.md#holds).

Under pytest-xdist each worker ``gwK`` takes instances ``K*10 .. K*10+9`` (sysid 1+N); every port is a free
loopback port, and a start that loses a port race is retried. A failing test's report carries the last lines of
each process's output. docs/testing.md has the example and what makes two runs the same flight.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterator
from dataclasses import dataclass, field, fields, replace

import pytest

from quadsil.launcher import MAX_INSTANCE, VehicleError, VehicleProcesses, free_udp_port
from quadsil_common import ports
from simulator.hold import HoldClient

SPEED_ENV = ports.SPEED_ENV  # PX4 SITL's name for the simulation speed factor (docs/testing.md)
INSTANCES_PER_WORKER = 10
START_ATTEMPTS = 3  # a free port probed here can be taken by another process before the child binds it
LOG_LINES = 200  # per process, in a failing test's report

_VEHICLES = pytest.StashKey[list]()


@dataclass(frozen=True)
class VehicleOptions:
    """How one vehicle is started: the plugin's options, overridden per test by the marker or ``request.param``."""

    speed: float = 0.0
    seed: int = 0
    scenario: str = "ground"
    controller: str | None = None
    home: str | None = None  # "LAT,LON,ALT" to both processes (default PX4_HOME_LAT/LON/ALT, else Zurich)
    sim_args: tuple[str, ...] = ()
    autopilot_args: tuple[str, ...] = ()
    start_timeout_s: float = 60.0
    hold_at_s: float | None = None  # hold simulated time there after the start; run on with run_until()

    def merged(self, overrides: dict) -> VehicleOptions:
        names = {f.name for f in fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise pytest.UsageError(f"quadsil: unknown vehicle option(s) {unknown}; known: {sorted(names)}")
        out = dict(overrides)
        for key in ("sim_args", "autopilot_args"):
            if key in out:
                out[key] = tuple(str(a) for a in out[key])
        opts = replace(self, **out)
        if not (opts.speed >= 0 and opts.speed != float("inf")):
            raise pytest.UsageError(f"quadsil: speed must be a finite number >= 0, got {opts.speed!r}")
        if opts.hold_at_s is not None and not (0 < opts.hold_at_s < float("inf")):
            raise pytest.UsageError(f"quadsil: hold_at_s must be a number of seconds > 0, got {opts.hold_at_s!r}")
        if opts.home is not None:
            try:
                ports.parse_home(opts.home)
            except ValueError as e:
                raise pytest.UsageError(f"quadsil: {e}") from None
        return opts


@dataclass
class SilVehicle:
    """A running vehicle: where to connect and its processes (stopped by the fixture, never by the test)."""

    instance: int
    options: VehicleOptions
    mavlink_url: str  # pymavlink: mavutil.mavlink_connection(url) hears the vehicle's GCS link (QGC's role)
    mavsdk_url: str  # MAVSDK: Mavsdk(...).add_any_connection(url), the vehicle's API link (PX4's 14540+N)
    gcs_port: int
    api_port: int
    hil_port: int
    processes: VehicleProcesses = field(repr=False)
    control_port: int | None = None  # the simulator's control port, with hold_at_s (docs/testing.md#holds)
    _hold: HoldClient | None = field(default=None, repr=False)

    @property
    def sysid(self) -> int:
        return ports.system_id(self.instance)

    def run_until(self, t_s: float | None, timeout_s: float = 120.0) -> float:
        """Run simulated time on to the first control step at or after ``t_s`` and hold there; the held time.
        What the test sends meanwhile acts at that step in every run (``None``: run on without a hold)."""
        if self.control_port is None:
            raise VehicleError("run_until needs a vehicle started with hold_at_s (docs/testing.md#holds)")
        if self._hold is None:
            self._hold = HoldClient(self.control_port)
        try:
            return self._hold.run_until(t_s, timeout_s)["t_s"]
        except (TimeoutError, RuntimeError) as e:
            raise VehicleError(str(e)) from None

    def logs(self, lines: int = LOG_LINES) -> dict[str, str]:
        """The last ``lines`` of each process's output, by ``"sim"`` / ``"autopilot"``."""
        return {c.name: c.tail(lines) for c in self.processes.children()}

    def stop(self) -> dict[str, int | None]:
        """Stop both processes by pid (idempotent); their exit codes."""
        if self._hold is not None:
            self._hold.close()
            self._hold = None
        return self.processes.stop()


def worker_index(worker: str | None = None) -> int:
    """0 without pytest-xdist, K on its worker ``gwK``."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "") if worker is None else worker
    digits = worker.removeprefix("gw")
    return int(digits) if digits.isdigit() else 0


def instances(worker: str | None = None) -> Iterator[int]:
    """The instance numbers this process hands out, in turn: its worker's block, cycled."""
    base = (worker_index(worker) * INSTANCES_PER_WORKER) % (MAX_INSTANCE + 1 - INSTANCES_PER_WORKER)
    return itertools.cycle(range(base, base + INSTANCES_PER_WORKER))


_next_instance = instances()


def _build(opts: VehicleOptions, instance: int) -> SilVehicle:
    gcs_remote, api_remote = free_udp_port(), free_udp_port()
    ap = ["--gcs-port", str(free_udp_port()), "--gcs-remote", str(gcs_remote),
          "--api-port", str(free_udp_port()), "--api-remote", str(api_remote)]
    if opts.controller is not None:
        ap += ["--controller", opts.controller]
    # --hold-start: lockstep from exactly t = 0; no Zenoh telemetry unless the user's sim_args ask (they come last).
    sim = ["--telemetry-rate", "0", "--hold-start", *opts.sim_args]
    control_port = None
    if opts.hold_at_s is not None:
        control_port = free_udp_port()
        sim += ["--control-port", str(control_port), "--hold-at", repr(opts.hold_at_s)]
    procs = VehicleProcesses(
        instance, seed=opts.seed, scenario=opts.scenario, speed=opts.speed, hil_port=free_udp_port(),
        sim_args=sim, autopilot_args=ap + list(opts.autopilot_args), echo=None, home=opts.home,
        start_timeout_s=opts.start_timeout_s, lockstep_timeout_s=opts.start_timeout_s,
    )
    return SilVehicle(instance, opts, f"udpin:{ports.LOCALHOST}:{gcs_remote}",
                      f"udpin://{ports.LOCALHOST}:{api_remote}", gcs_remote, api_remote, procs.hil_port, procs,
                      control_port)


def start_vehicles(opts: VehicleOptions, n: int = 1, started: list | None = None) -> list[SilVehicle]:
    """``n`` vehicles started together and in lockstep; each is appended to ``started`` as soon as it exists, so
    the caller can stop it (and show its output) also when the start fails. Raises VehicleError."""
    started = [] if started is None else started
    out = []
    for _ in range(n):
        for attempt in range(START_ATTEMPTS):
            v = _build(opts, next(_next_instance))
            started.append(v)
            try:
                v.processes.start()
                break
            except VehicleError as e:
                v.stop()
                if "cannot bind" not in str(e) or attempt == START_ATTEMPTS - 1:
                    raise
        out.append(v)
    for v in out:  # the simulators and autopilots of all n start at once; then each must reach lockstep
        v.processes.wait_lockstep()
        if opts.hold_at_s is not None:
            v.run_until(opts.hold_at_s, opts.start_timeout_s)  # returns once held there
    return out


def pytest_addoption(parser: pytest.Parser) -> None:
    g = parser.getgroup("quadsil", "quadsil SIL vehicles (quadsil_vehicle fixture)")
    g.addoption("--quadsil-speed", type=float, default=None,
                help=f"simulation speed: 0 = as fast as possible (default; or ${SPEED_ENV}), 1 = real time")
    g.addoption("--quadsil-seed", type=int, default=None, help="simulator seed (default 0)")
    g.addoption("--quadsil-scenario", default=None, help="scenario name or TOML file (default ground)")
    g.addoption("--quadsil-controller", default=None, help="the autopilot's initial CTRL_TYPE (default its own)")
    g.addoption("--quadsil-home", default=None, metavar="LAT,LON,ALT",
                help="home of every vehicle (default $PX4_HOME_LAT/LON/ALT, else PX4 SITL's Zurich home)")


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "quadsil(**options): options of this test's quadsil vehicles (speed, seed, scenario, "
                   "controller, home, sim_args, autopilot_args, start_timeout_s)")


def session_options(config: pytest.Config) -> VehicleOptions:
    """The options of the command line, else the environment, else the defaults."""
    o = VehicleOptions()
    speed, home = config.getoption("quadsil_speed"), config.getoption("quadsil_home")
    try:
        speed = ports.speed_from_env(o.speed) if speed is None else speed
        home = ports.home_from_env() if home is None else home
    except ValueError as e:
        raise pytest.UsageError(f"quadsil: {e}") from None
    given = {"speed": speed, "seed": config.getoption("quadsil_seed"), "home": home,
             "scenario": config.getoption("quadsil_scenario"), "controller": config.getoption("quadsil_controller")}
    return o.merged({k: v for k, v in given.items() if v is not None})


def _test_options(request: pytest.FixtureRequest) -> VehicleOptions:
    opts = session_options(request.config)
    for mark in reversed(list(request.node.iter_markers("quadsil"))):  # the closest marker wins
        opts = opts.merged(dict(mark.kwargs))
    return opts.merged(_param(request))


def _param(request: pytest.FixtureRequest) -> dict:
    """The options of an indirect parametrization of the requesting fixture ({} without one)."""
    param = getattr(request, "param", None)
    if param is None:
        return {}
    if not isinstance(param, dict):
        raise pytest.UsageError(f"quadsil: an indirect parameter must be a dict of options, got {param!r}")
    return param


def _stop_all(vehicles: list[SilVehicle]) -> None:
    errors = []
    for v in vehicles:
        try:
            v.stop()
        except Exception as e:  # noqa: BLE001 - stop the others, then report
            errors.append(f"instance {v.instance}: {e}")
    if errors:
        raise RuntimeError("quadsil: could not stop " + "; ".join(errors))


@pytest.fixture
def quadsil_vehicles(request: pytest.FixtureRequest):
    """``quadsil_vehicles(n=1, **options) -> list[SilVehicle]``: started in lockstep, stopped by pid after."""
    base = _test_options(request)
    started = request.node.stash.setdefault(_VEHICLES, [])
    mine: list[SilVehicle] = []

    def make(n: int = 1, **overrides) -> list[SilVehicle]:
        if not isinstance(n, int) or n < 1:
            raise ValueError(f"quadsil_vehicles: n must be an int >= 1, got {n!r}")
        before = len(started)
        try:
            return start_vehicles(base.merged(overrides), n, started)
        finally:
            mine.extend(started[before:])
            for v in started[before:]:  # in a junit XML report as <property>: which pids this test ran
                pids = ", ".join(f"{c.name} pid {c.pid}" for c in v.processes.children())
                request.node.user_properties.append((f"quadsil instance {v.instance}", pids))

    try:
        yield make
    finally:
        _stop_all(mine)


@pytest.fixture
def quadsil_vehicle(request: pytest.FixtureRequest, quadsil_vehicles) -> SilVehicle:
    """One vehicle in HIL lockstep from t = 0 on free loopback ports; stopped by pid after the test."""
    return quadsil_vehicles(1, **_param(request))[0]


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call):  # noqa: ARG001 - pytest's hook signature
    report = yield
    if report.failed:
        for v in item.stash.get(_VEHICLES, []):
            for c in v.processes.children():
                title = f"quadsil instance {v.instance} {c.name} (pid {c.pid}) output"
                report.sections.append((title, c.tail(LOG_LINES) or "(none)"))
    return report
