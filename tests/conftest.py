"""Shared fixtures: free loopback UDP ports, a vehicle (simulator + autopilot processes) and a pymavlink GCS.

- :func:`free_udp_port` — a UDP port on 127.0.0.1 nobody has bound right now.
- ``vehicle_factory`` — starts ``python -m simulator`` and ``python -m autopilot`` on free ports (or the
  autopilot alone, ``sim=False``) and ALWAYS stops them in its finalizer, by pid (SIGTERM, then SIGKILL),
  never by name.
- :class:`GcsClient` — a pymavlink ``udpin`` connection on the port the vehicle sends its GCS (or API) link
  to, speaking MAVLink 2 as system 255, component 190 (a GCS's ids: docs/mavlink.md#transport-framing-and-ids),
  with bounded waits.

Everything binds and sends on 127.0.0.1 only.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from quadsil_common.mav import mavlink, mavutil  # sets MAVLINK20 before pymavlink picks a dialect

REPO = Path(__file__).resolve().parents[1]
LOCALHOST = "127.0.0.1"
GCS_SYSID, GCS_COMPID = 255, 190


# Fixtures that start simulator / autopilot / router processes: a test using one is marked `slow`, so
# `make test-fast` (pytest -m "not slow") runs the in-process tests alone (README, "Tests").
PROCESS_FIXTURES = frozenset({"vehicle_factory", "module_vehicle_factory", "start_sim", "router"})


def pytest_collection_modifyitems(config, items):  # noqa: ARG001 - pytest's hook signature
    for item in items:
        if PROCESS_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.slow)


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that nobody has bound right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOCALHOST, 0))
        return s.getsockname()[1]


def wait_until(pred, timeout_s=10.0, step_s=0.02):
    """Poll ``pred`` until it holds or ``timeout_s`` (wall) passes; its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(step_s)
    return pred()


def stop_process(proc: subprocess.Popen, timeout_s: float = 5.0) -> None:
    """SIGTERM the process by its pid, wait, then SIGKILL it if needed."""
    if proc.poll() is not None:
        return
    try:
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=timeout_s)
    except ProcessLookupError:
        pass


class GcsClient:
    """A GCS on UDP (pymavlink ``udpin``): hears what the vehicle sends to ``port``, replies to its sender."""

    def __init__(self, port: int, target_system: int = 1, target_component: int = 1):
        self.port = port
        self.target_system, self.target_component = target_system, target_component
        self.conn = mavutil.mavlink_connection(
            f"udpin:{LOCALHOST}:{port}",
            source_system=GCS_SYSID,
            source_component=GCS_COMPID,
            dialect="development",  # common + AVAILABLE_MODES/CURRENT_MODE (quadsil_common/mav.py)
        )
        # A loaded or traced test process reads slowly while a --speed 0 vehicle streams ~8x PX4's rates, and
        # the default ~200 kB buffer can overflow (the probable cause of a STATUSTEXT missed under `make
        # coverage`, not confirmed). 4 MiB is Linux's default rmem_max; the kernel caps a larger request there.
        self.conn.port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.mav = self.conn.mav
        self.statustexts: list[str] = []
        self.taps: list = []  # callables that see every received message (also those a wait skips)

    def close(self) -> None:
        self.conn.close()

    def recv(self, timeout_s: float = 0.1):
        m = self.conn.recv_match(blocking=True, timeout=timeout_s)
        if m is not None:
            if m.get_type() == "STATUSTEXT":
                self.statustexts.append(m.text)
            for tap in self.taps:
                tap(m)
        return m

    def wait(self, types, cond=None, timeout_s: float = 5.0, from_vehicle: bool = True):
        """The first message of ``types`` (str or list) with ``cond`` true within ``timeout_s``, else None."""
        types = [types] if isinstance(types, str) else list(types)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.recv(min(0.1, max(deadline - time.monotonic(), 0.001)))
            if m is None or m.get_type() not in types:
                continue
            if from_vehicle and m.get_srcSystem() != self.target_system:
                continue
            if cond is None or cond(m):
                return m
        return None

    def collect(self, types, duration_s: float, cond=None) -> list:
        """Every message of ``types`` received during ``duration_s``."""
        types = [types] if isinstance(types, str) else list(types)
        out = []
        deadline = time.monotonic() + duration_s
        while time.monotonic() < deadline:
            m = self.recv(min(0.05, max(deadline - time.monotonic(), 0.001)))
            if m is not None and m.get_type() in types and (cond is None or cond(m)):
                out.append(m)
        return out

    def drain(self, duration_s: float = 0.05) -> None:
        self.collect([], duration_s)

    def drain_until_quiet(self, gap_s: float = 0.3, max_s: float = 15.0) -> bool:
        """Read until nothing arrives for ``gap_s``: the backlog queued in the socket is consumed however slowly
        this process runs (a fixed-time drain leaves a loaded reader's backlog behind). False if the vehicle
        never fell silent within ``max_s``."""
        deadline = time.monotonic() + max_s
        while time.monotonic() < deadline:
            if self.recv(gap_s) is None:
                return True
        return False

    def connect(self, timeout_s: float = 40.0):
        """Wait for the vehicle's heartbeat (which also teaches pymavlink where to reply), then say hello."""
        deadline = time.monotonic() + timeout_s
        hb = self.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout_s)
        assert hb is not None, "no HEARTBEAT from the vehicle"
        # With a simulator, wait until the vehicle has its first state (ATTITUDE is only streamed then): the
        # autopilot serves heartbeats while the simulator may still be starting (e.g. loading its JIT kernels).
        if getattr(self, "expect_state", False):
            self.heartbeat()
            state = self.wait("ATTITUDE", None, max(deadline - time.monotonic(), 0.1))
            assert state is not None, "the vehicle has no state from its simulator"
        self.heartbeat()
        return hb

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def command_long(
        self, command: int, *params: float, confirmation: int = 0, target_system=None, target_component=None
    ) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(
            self.target_system if target_system is None else target_system,
            self.target_component if target_component is None else target_component,
            command,
            confirmation,
            *p,
        )

    def command_int(
        self,
        command: int,
        frame: int,
        p1=math.nan,
        p2=math.nan,
        p3=math.nan,
        p4=math.nan,
        x=0,
        y=0,
        z=math.nan,
    ) -> None:
        self.mav.command_int_send(
            self.target_system, self.target_component, frame, command, 0, 0, p1, p2, p3, p4, x, y, z
        )

    def ack(self, command: int, timeout_s: float = 3.0):
        return self.wait("COMMAND_ACK", lambda m: m.command == command, timeout_s)

    def call(self, command: int, *params: float, timeout_s: float = 3.0):
        """COMMAND_LONG and its ACK."""
        self.command_long(command, *params)
        return self.ack(command, timeout_s)

    def mode(self, timeout_s: float = 3.0) -> tuple[int, int] | None:
        hb = self.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout_s)
        return None if hb is None else (hb.base_mode, hb.custom_mode)

    def wait_mode(self, custom_mode: int, timeout_s: float = 5.0):
        return self.wait(
            "HEARTBEAT", lambda m: m.get_srcComponent() == 1 and m.custom_mode == custom_mode, timeout_s
        )


@dataclass
class VehicleProcs:
    """A running vehicle: ports, processes and log files."""

    instance: int
    hil_port: int
    gcs_local: int
    gcs_remote: int
    api_local: int
    api_remote: int
    sim: subprocess.Popen | None
    ap: subprocess.Popen
    ap_log: Path
    sim_log: Path | None
    clients: list = field(default_factory=list)

    @property
    def sysid(self) -> int:
        return 1 + self.instance

    def gcs(self, api: bool = False) -> GcsClient:
        c = GcsClient(self.api_remote if api else self.gcs_remote, target_system=self.sysid)
        c.expect_state = self.sim is not None
        self.clients.append(c)
        return c

    def ap_stderr(self) -> str:
        return self.ap_log.read_text(errors="replace")

    def wait_stderr(self, text: str, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if text in self.ap_stderr():
                return True
            time.sleep(0.05)
        return False


def _python() -> str:
    return sys.executable


class VehicleStarter:
    """Starts vehicles on free ports; :meth:`stop_all` stops every process it started, by pid."""

    def __init__(self, log_dir: Path):
        self.log_dir = log_dir
        self.started: list[VehicleProcs] = []

    def __call__(
        self,
        scenario: str = "ground",
        speed: str = "0",
        ap_args=(),
        sim_args=(),
        sim: bool = True,
        instance: int = 0,
    ) -> VehicleProcs:
        hil, gl, gr, al, ar = (free_udp_port() for _ in range(5))
        env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
        k = len(self.started)
        sim_proc = sim_log = None
        if sim:
            sim_log = self.log_dir / f"sim{k}.log"
            with open(sim_log, "w") as out:
                sim_proc = subprocess.Popen(
                    [
                        _python(),
                        "-m",
                        "simulator",
                        "--instance",
                        str(instance),
                        "--scenario",
                        scenario,
                        "--speed",
                        speed,
                        "--hil-port",
                        str(hil),
                        "--telemetry-rate",
                        "0",
                        "--timeout",
                        "30",
                        *sim_args,
                    ],
                    cwd=REPO,
                    env=env,
                    stdout=out,
                    stderr=subprocess.STDOUT,
                )
        ap_log = self.log_dir / f"ap{k}.log"
        with open(ap_log, "w") as err:
            ap_proc = subprocess.Popen(
                [
                    _python(),
                    "-m",
                    "autopilot",
                    "--instance",
                    str(instance),
                    "--hil-port",
                    str(hil),
                    "--gcs-port",
                    str(gl),
                    "--gcs-remote",
                    str(gr),
                    "--api-port",
                    str(al),
                    "--api-remote",
                    str(ar),
                    *ap_args,
                ],
                cwd=REPO,
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=err,
            )
        v = VehicleProcs(instance, hil, gl, gr, al, ar, sim_proc, ap_proc, ap_log, sim_log)
        self.started.append(v)
        return v

    def stop_all(self) -> None:
        for v in self.started:
            for c in v.clients:
                try:
                    c.close()
                except OSError:
                    pass
            for proc in (v.ap, v.sim):
                if proc is not None:
                    try:
                        stop_process(proc)
                    except Exception as e:  # noqa: BLE001 - keep stopping the others
                        print(f"could not stop pid {proc.pid}: {e}", file=sys.stderr)
        self.started.clear()


@pytest.fixture
def vehicle_factory(tmp_path):
    """``start(scenario='ground', speed='0', ap_args=(), sim_args=(), sim=True, instance=0) -> VehicleProcs``;
    every process started is stopped by pid when the test ends, pass or fail."""
    starter = VehicleStarter(tmp_path)
    try:
        yield starter
    finally:
        starter.stop_all()


@pytest.fixture
def gcs(vehicle):
    """A connected GCS client of the requesting module's ``vehicle`` fixture (closed after the test)."""
    c = vehicle.gcs()
    c.connect()
    c.drain(0.1)
    yield c
    c.close()
    vehicle.clients.remove(c)


@pytest.fixture(scope="module")
def module_vehicle_factory(tmp_path_factory):
    """As ``vehicle_factory``, shared by the tests of one module (processes stop after the module)."""
    starter = VehicleStarter(tmp_path_factory.mktemp("vehicle"))
    try:
        yield starter
    finally:
        starter.stop_all()
