"""`quadsil up --count 3 --home LAT,LON,ALT`: three vehicles on their instance offsets that three MAVSDK clients
(the native binding, one Mavsdk each, in threads) fly at once, each at the home it was given (MAVSDK's position,
from the autopilot, and its raw GPS, the simulator's HIL_GPS); and, in-process, how `quadsil up` turns
--count/--home/--bind/-q and PX4's environment names into command lines.
"""

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from quadsil import launcher
from quadsil_common import ports

REPO = Path(__file__).resolve().parents[1]
BASE = 150  # instances 150..152: ports 4710+, 14690+, 14730+, 18720+, away from the defaults of a `quadsil up`
HOME = (-33.8688, 151.2093, 58.0)  # Sydney: far from the Zurich default in both hemispheres' signs
SPEED = 4  # what the project's MAVSDK tests fly at: MAVSDK's own timeouts are wall time
START_S = 300  # wall: six processes' start-up, compiling the JIT first after an edit on a loaded 2-core machine
WALL_S = 60.0  # per client, once all three are in lockstep: connect, health, arm, climb at 4x
DEG_TOL = 1e-5  # ~1 m: the vehicle climbs straight up from the origin (truth state, no wind in `ground`)
GPS_DEG_TOL = 3e-5  # ~3 m: the simulated GPS's seeded bias walk (sigma ~1 m) around the home
ALT_TOL_M = 5.0  # the home's AMSL from MAVSDK's absolute - relative altitude (float32 metres)


def _parse(*argv):
    args = launcher.build_parser().parse_args(list(argv))
    return args, launcher.check_args(args)


def test_count_home_bind_reach_every_command_line(monkeypatch):
    monkeypatch.delenv(ports.SPEED_ENV, raising=False)
    for name in ports.HOME_ENV:
        monkeypatch.delenv(name, raising=False)
    args, problem = _parse("-i", "2", "--count", "3", "--seed", "7", "--home", "1.5,2.5,30", "--bind", "127.0.0.1")
    assert problem is None and args.speed == 1.0
    vs = launcher.fleet(args, ["--telemetry-rate", "0"], ["--x"])
    assert [v.instance for v in vs] == [2, 3, 4] and [v.hil_port for v in vs] == [4562, 4563, 4564]
    for k, v in enumerate(vs):
        sim, ap = " ".join(v.sim_cmdline), " ".join(v.autopilot_cmdline)
        assert f"--instance {2 + k} " in sim and f"--seed {7 + k}" in sim and "--home=1.5,2.5,30.0" in sim
        assert "--home=1.5,2.5,30.0" in ap and "--bind 127.0.0.1" in ap and ap.endswith("--x")
        assert "--bind" not in sim  # the HIL link stays on loopback


def test_quiet_echoes_no_process_output(monkeypatch):
    monkeypatch.delenv(ports.SPEED_ENV, raising=False)
    args, _ = _parse("-q", "--count", "2")
    assert [v.echo for v in launcher.fleet(args, [], [])] == [None, None]
    args, _ = _parse("-v")
    assert launcher.fleet(args, [], [])[0].echo is launcher.say


def test_px4_environment_names_are_the_defaults(monkeypatch):
    monkeypatch.setenv("PX4_SIM_SPEED_FACTOR", "4")
    monkeypatch.setenv("PX4_HOME_LAT", "10"), monkeypatch.setenv("PX4_HOME_LON", "-20")
    monkeypatch.setenv("PX4_HOME_ALT", "5")
    args, problem = _parse()
    assert problem is None and args.speed == 4.0 and args.home == "10.0,-20.0,5.0"
    args, problem = _parse("--speed", "0", "--home", "1,2,3")  # the command line wins
    assert problem is None and args.speed == 0.0 and args.home == "1.0,2.0,3.0"
    monkeypatch.delenv("PX4_HOME_ALT")
    assert _parse()[1] == "PX4_HOME_LAT, PX4_HOME_LON, PX4_HOME_ALT go together: PX4_HOME_ALT missing"
    monkeypatch.setenv("PX4_SIM_SPEED_FACTOR", "-1")
    assert _parse("--home", "0,0,0")[1] == "PX4_SIM_SPEED_FACTOR must be a finite number >= 0, got '-1'"


@pytest.mark.parametrize(("argv", "problem"), [
    (("--count", "0"), "--count must be >= 1"),
    (("-i", "199", "--count", "3"), "--instance + --count - 1 must be <= 200 (the autopilot's last instance)"),
    (("--count", "2", "--hil-port", "5000"), "--hil-port names one port: use the default 4560+N with --count > 1"),
    (("--home", "91,0,0"), "home latitude must be in [-90, 90] degrees, got 91.0"),
    (("--home", "1,2"), "home must be LAT,LON,ALT (three numbers), got '1,2'"),
    (("--bind", "localhost"), "bind address must be an IPv4 address such as 127.0.0.1 or 0.0.0.0, got 'localhost'"),
    (("--speed", "inf"), "--speed must be a finite number >= 0, got inf"),
])
def test_bad_launch_arguments_are_refused_with_a_reason(argv, problem, monkeypatch):
    monkeypatch.delenv(ports.SPEED_ENV, raising=False)
    assert _parse(*argv)[1] == problem


def test_a_non_loopback_bind_is_only_passed_through(monkeypatch):
    """0.0.0.0 reaches the autopilot's command line and the printed help; nothing is bound here (parse level)."""
    monkeypatch.delenv(ports.SPEED_ENV, raising=False)
    args, problem = _parse("--bind", "0.0.0.0")
    assert problem is None
    (v,) = launcher.fleet(args, [], [])
    assert v.autopilot_cmdline[-2:] == ["--bind", "0.0.0.0"]
    assert "the GCS link binds udp 0.0.0.0:18570" in launcher.connection_help(0, args.bind)
    from autopilot.__main__ import build_parser, config_from_args

    cfg = config_from_args(build_parser().parse_args(["--bind", "0.0.0.0"]))
    assert cfg.gcs_bind == ("0.0.0.0", 18570) and cfg.api_bind == ("0.0.0.0", 14580)
    assert cfg.hil_addr == ("127.0.0.1", 4560)


def test_simulator_bind_and_home_reach_the_socket_and_the_gps():
    """The simulator's --bind reaches its HIL socket (127.0.0.1 explicitly), --home its GPS origin."""
    from simulator.__main__ import build_parser
    from simulator.hil_socket import open_hil_socket

    args = build_parser().parse_args(["--bind", "127.0.0.1", "--home", "1,2,3"])
    assert args.home == (1.0, 2.0, 3.0)
    sock = open_hil_socket(0, args.bind)
    try:
        assert sock.getsockname()[0] == "127.0.0.1"
    finally:
        sock.close()
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--bind", "::1"])


# -- three vehicles, three clients -----------------------------------------------------------------------


def _stop(up: subprocess.Popen, log: Path) -> str:
    """SIGTERM `quadsil up` by pid (it stops its six children by pid); its output."""
    if up.poll() is None:
        up.send_signal(signal.SIGTERM)
    try:
        up.wait(timeout=30)
        return log.read_text()
    except subprocess.TimeoutExpired:
        up.kill()
        up.wait(timeout=10)
        return log.read_text() + "\n(killed: did not stop within 30 s of SIGTERM)"


def _fly(instance: int, results: dict) -> None:
    """One MAVSDK client (the native binding, its own Mavsdk): connect, health, arm, take off to 2 m; what it saw."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import Telemetry

    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        m.add_any_connection(f"udpin://{ports.LOCALHOST}:{ports.api_remote_port(instance)}")
        system = m.first_autopilot(WALL_S)
        assert system is not None, "no autopilot"
        tel, act = Telemetry(system), Action(system)
        deadline = time.monotonic() + WALL_S
        while not tel.health_all_ok():
            assert time.monotonic() < deadline, f"health: {tel.health()}"
            time.sleep(0.05)
        gps = tel.raw_gps()  # GPS_RAW_INT: the simulator's HIL_GPS around its --home
        act.set_takeoff_altitude(2.0)
        act.arm()
        act.takeoff()
        while (pos := tel.position()).relative_altitude_m < 1.5:
            assert time.monotonic() < deadline, f"no climb: {pos}"
            time.sleep(0.05)
        results[instance] = (system.get_system_id(), gps, pos)
    except Exception as e:  # noqa: BLE001 - reported by the test, per vehicle
        results[instance] = e
    finally:
        m.destroy()


@pytest.mark.slow
def test_up_count_3_three_mavsdk_clients_fly_three_vehicles_at_their_home(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in (ports.SPEED_ENV, *ports.HOME_ENV)}
    home = ",".join(repr(v) for v in HOME)
    log = tmp_path / "up.log"  # a file, not a pipe nobody reads while the test flies (a full pipe stalls it)
    with open(log, "w") as out_file:
        up = subprocess.Popen(
            [sys.executable, "-m", "quadsil", "up", "-i", str(BASE), "--count", "3", "--speed", str(SPEED),
             "--seed", "1", f"--home={home}", "--no-zenoh", "--lockstep-timeout", str(START_S),
             "--", "--gcs-remote", "none"],  # '=' in --home: the value starts with '-'
            cwd=REPO, env=dict(env, PYTHONUNBUFFERED="1"), stdout=out_file, stderr=subprocess.STDOUT)
    results: dict = {}
    try:
        deadline = time.monotonic() + START_S + 10
        while "ready (HIL lockstep established)" not in log.read_text() and time.monotonic() < deadline:
            assert up.poll() is None, "quadsil up exited"
            time.sleep(0.2)
        assert "3 vehicles (instances 150..152) ready" in log.read_text(), f"no lockstep within {START_S} s"
        clients = [threading.Thread(target=_fly, args=(BASE + k, results), daemon=True) for k in range(3)]
        for c in clients:  # all three at once
            c.start()
        for c in clients:
            c.join(WALL_S + 10)
        assert sorted(results) == [BASE, BASE + 1, BASE + 2], results
        for inst, got in results.items():
            assert not isinstance(got, Exception), f"instance {inst}: {got!r}"
            sysid, gps, pos = got
            assert sysid == inst + 1  # three vehicles, three sysids
            assert abs(gps.latitude_deg - HOME[0]) < GPS_DEG_TOL and abs(gps.longitude_deg - HOME[1]) < GPS_DEG_TOL
            assert abs(pos.latitude_deg - HOME[0]) < DEG_TOL and abs(pos.longitude_deg - HOME[1]) < DEG_TOL
            assert abs(pos.absolute_altitude_m - pos.relative_altitude_m - HOME[2]) < ALT_TOL_M  # home AMSL
    except AssertionError as e:
        raise AssertionError(f"{e}\n--- quadsil up's output:\n{_stop(up, log)}") from None
    out = _stop(up, log)
    assert up.returncode == 0, out
    # every child stopped by pid: SIGTERM (exit code 0), or SIGKILL after the 5 s grace on an overloaded machine
    stopped = re.search(r"SIGTERM: 3 vehicles stopped \((.*)\)", out)
    assert stopped and stopped.group(1).count("autopilot exit code 0") == 3, out
    assert "running" not in stopped.group(1), out
