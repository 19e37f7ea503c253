"""`quadsil up` and VehicleProcesses with the real simulator and a fake autopilot script: lockstep reached,
arguments passed through, both children stopped by pid (also on exceptions), a dying child reported and the
other one stopped, SIGTERM forwarded."""

import functools
import logging
import os
import re
import signal
import sys
import textwrap
import threading
import time

import pytest
import timing
from test_sim_support import free_udp_port

from quadsil import launcher
from quadsil.launcher import VehicleError, VehicleProcesses

FAKE_AUTOPILOT = textwrap.dedent(
    """
    import argparse, signal, socket, sys, time
    from quadsil_common.mav import mavlink, new_codec

    p = argparse.ArgumentParser()
    for name in ("--instance", "--hil-port", "--seed"):
        p.add_argument(name, type=int, default=0)
    p.add_argument("--speed", type=float)
    p.add_argument("--control-rate", type=float)
    p.add_argument("--die-after", type=float, default=None)
    p.add_argument("--exit-code", type=int, default=7)
    args, extra = p.parse_known_args()
    print("fake autopilot argv:", " ".join(sys.argv[1:]), flush=True)
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append("SIGTERM"))
    signal.signal(signal.SIGINT, lambda *_: stop.append("SIGINT"))
    sim = ("127.0.0.1", args.hil_port)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    codec = new_codec(1 + args.instance, 1)
    t0 = time.monotonic()
    last_hb = -10.0
    while not stop:
        now = time.monotonic()
        if args.die_after is not None and now - t0 > args.die_after:
            print(f"fake autopilot: dying at {time.time():.3f}", flush=True)  # the clock of a log record's created
            sys.exit(args.exit_code)
        if now - last_hb > 1.0:
            s.sendto(codec.heartbeat_encode(2, 12, 0, 0, 3).pack(codec), sim)
            last_hb = now
        try:
            data = s.recv(1024)
        except (TimeoutError, OSError):
            continue
        for m in codec.parse_buffer(data) or []:
            if m.get_type() == "HIL_SENSOR":
                a = codec.hil_actuator_controls_encode(m.time_usec, [0.0] * 16, 0, 1)
                s.sendto(a.pack(codec), sim)
    print("fake autopilot: stopped by", stop[0], flush=True)
    """
)


@pytest.fixture
def fake_autopilot(tmp_path):
    path = tmp_path / "fake_autopilot.py"
    path.write_text(FAKE_AUTOPILOT)
    return [sys.executable, str(path)]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)  # signal 0: existence check only
    except ProcessLookupError:
        return False
    return True


def _vehicle(fake_autopilot, **kw) -> VehicleProcesses:
    kw.setdefault("speed", 0.0)
    kw.setdefault("echo", None)
    kw.setdefault("sim_args", ["--telemetry-rate", "0"])
    return VehicleProcesses(2, hil_port=free_udp_port(), autopilot_cmd=fake_autopilot, seed=5, **kw)


def test_marker_matches_the_simulator():
    from simulator.hil import LOCKSTEP_MARKER

    assert launcher.LOCKSTEP_MARKER == LOCKSTEP_MARKER


def test_our_pair_sends_whole_sets_and_sim_args_can_turn_it_off():
    """The launcher's own simulator sends each HIL set as one datagram (docs/contracts.md, HIL link); a
    replacement simulator command gets no such option, and ``--no-batch-set`` in sim_args wins (argparse: last)."""
    from simulator.__main__ import build_parser

    ours = VehicleProcesses(0, hil_port=free_udp_port()).sim_cmdline
    assert "--batch-set" in ours and build_parser().parse_args(ours[3:]).batch_set is True
    off = VehicleProcesses(0, hil_port=free_udp_port(), sim_args=["--no-batch-set"]).sim_cmdline
    assert build_parser().parse_args(off[3:]).batch_set is False
    assert "--batch-set" not in VehicleProcesses(0, sim_cmd=[sys.executable, "fake_sim.py"]).sim_cmdline
    assert build_parser().parse_args([]).batch_set is False  # the bare simulator: one message a datagram (PX4's)


def test_vehicle_processes_reach_lockstep_and_stop_by_pid(fake_autopilot):
    v = _vehicle(fake_autopilot, autopilot_args=["--extra-flag", "x"])
    with v:
        pids = [c.pid for c in v.children()]
        assert all(_alive(p) for p in pids)
        assert v.dead() is None
        time.sleep(0.2)
        assert v.dead() is None
    assert not any(_alive(p) for p in pids)
    assert v.exit_codes == {"sim": 0, "autopilot": 0}
    ap_out = "\n".join(v.autopilot.lines)
    passed = f"--instance 2 --hil-port {v.hil_port} --control-rate 250 --seed 5 --extra-flag x"
    assert passed in ap_out
    assert "stopped by SIGTERM" in ap_out
    sim_out = "\n".join(v.sim.lines)
    assert "instance 2 (system 3)" in sim_out and "seed 5" in sim_out and "as fast as possible" in sim_out
    assert "quadsil-sim: stopped at t=" in sim_out


def test_vehicle_processes_stopped_when_the_body_raises(fake_autopilot):
    v = _vehicle(fake_autopilot)
    with pytest.raises(RuntimeError, match="boom"):
        with v:
            pids = [c.pid for c in v.children()]
            raise RuntimeError("boom")
    assert not any(_alive(p) for p in pids)


def test_vehicle_processes_report_a_child_that_dies_during_start(fake_autopilot):
    v = _vehicle(fake_autopilot, autopilot_args=["--die-after", "0"], lockstep_timeout_s=20)
    with pytest.raises(VehicleError, match=r"the autopilot \(pid \d+\) stopped: exit code 7"):
        with v:
            pass
    assert not any(_alive(c.pid) for c in v.children())


def _patched_up(monkeypatch, fake_autopilot, made: list, **extra_kw):
    def factory(*args, **kw):
        kw.update(autopilot_cmd=fake_autopilot, echo=None, **extra_kw)
        kw["sim_args"] = list(kw.get("sim_args", [])) + ["--telemetry-rate", "0"]
        v = VehicleProcesses(*args, **kw)
        made.append(v)
        return v

    monkeypatch.setattr(launcher, "VehicleProcesses", functools.wraps(VehicleProcesses)(factory))


def test_up_reports_a_dead_child_within_a_second_and_stops_the_other(monkeypatch, fake_autopilot, capsys):
    made = []
    _patched_up(monkeypatch, fake_autopilot, made)
    argv = ["--instance", "1", "--hil-port", str(free_udp_port()), "--speed", "0", "--no-zenoh",
            "--", "--die-after", "2.0"]
    said = []

    class Timed(logging.Handler):
        def emit(self, record):
            said.append((record.created, record.getMessage()))

    timed = Timed()
    launcher.log.addHandler(timed)
    try:
        rc = launcher.main(argv)
    finally:
        launcher.log.removeHandler(timed)
    captured = capsys.readouterr()
    out = captured.out
    assert rc == 1
    assert "vehicle 1: system id 2" in out and "mavproxy.py --master=udp:127.0.0.1:14550" in out
    assert "udpin:127.0.0.1:14541" in out
    assert "ready (HIL lockstep established)" in out
    # the launcher's warnings go to stderr, its information to stdout (logging, -v/-q)
    assert "the autopilot (pid" in captured.err and "exit code 7" in captured.err
    assert "quadsil up: stopping the other process" in captured.err and "the autopilot (pid" not in out
    ap_died = made[0].autopilot
    died = float(re.search(r"fake autopilot: dying at (\d+\.\d+)", "\n".join(ap_died.lines)).group(1))
    reported = next(t for t, line in said if "the autopilot (pid" in line)
    # reported within a second of the death (0.2 s polls + reading the dead child's last output); wall start-up
    # time is not bounded here: it is the machine's load, not the launcher's
    assert 0 < reported - died < timing.wall_bound(1.0), f"{reported - died:.2f} s, {timing.describe()}"
    assert not _alive(made[0].sim.pid) and not _alive(ap_died.pid)
    # stopped by our SIGTERM (0), never SIGKILLed; or it had seen the autopilot's port close first and was exiting
    # on its own (3), the SIGTERM possibly landing during its interpreter's shutdown (-15, default handlers again)
    code, sim_out = made[0].exit_codes["sim"], "\n".join(made[0].sim.lines)
    assert code == 0 or (code in (3, -signal.SIGTERM) and "autopilot lost" in sim_out), (code, sim_out)


def test_up_forwards_sigterm_to_both(monkeypatch, fake_autopilot, capsys):
    made = []
    _patched_up(monkeypatch, fake_autopilot, made)

    def send_sigterm_when_ready():
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            if made and made[0]._lockstep is not None and made[0]._lockstep.is_set():
                time.sleep(0.3)
                os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(0.05)

    before = signal.getsignal(signal.SIGTERM)
    t = threading.Thread(target=send_sigterm_when_ready, daemon=True)
    t.start()
    rc = launcher.main(["--hil-port", str(free_udp_port()), "--speed", "0", "--no-zenoh"])
    t.join(5)
    out = capsys.readouterr().out
    assert rc == 0
    assert "SIGTERM: vehicle stopped (sim exit code 0, autopilot exit code 0)" in out
    assert not any(_alive(c.pid) for c in made[0].children())
    assert signal.getsignal(signal.SIGTERM) is before  # the old handler is back
