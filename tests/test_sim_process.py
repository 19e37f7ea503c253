"""The simulator process against a scripted fake autopilot over UDP (pymavlink): free-run, lockstep, resend,
stale and garbage input, lost autopilot, clean shutdown, real-time pacing, CLI errors."""

import math
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import timing
from test_sim_support import REPO, FakeAutopilot, SimProcess, free_udp_port, summary_counts
from timing import wall_bound

from quadsil_common.mav import mavlink

PERIOD_USEC = 4000  # default control rate 250 Hz
SUMMARY = r"quadsil-sim: (stopped|duration reached|autopilot lost) at t="


@pytest.fixture
def start_sim():
    procs = []

    def start(*args: str) -> SimProcess:
        p = SimProcess(*args)
        procs.append(p)
        p.wait_for_line("waiting for the autopilot|free-run")
        return p

    yield start
    for p in procs:
        p.stop()


@pytest.fixture
def fake():
    fakes = []

    def make(port: int) -> FakeAutopilot:
        f = FakeAutopilot(port)
        fakes.append(f)
        return f

    yield make
    for f in fakes:
        f.close()


def _connect(sim: SimProcess, fake_factory) -> FakeAutopilot:
    ap = fake_factory(sim.port)
    ap.heartbeat()
    return ap


def test_free_run_until_first_answer_motors_off(start_sim, fake):
    """Airborne start: unanswered sets keep coming with advancing time, and the vehicle falls (motors off)."""
    sim = start_sim("--scenario", "paper", "--speed", "0")
    ap = _connect(sim, fake)
    sets = [ap.recv_set() for _ in range(60)]
    times = [s["HIL_SENSOR"].time_usec for s in sets]
    assert times[0] == 0  # the world waited, paused at t = 0, for the autopilot
    assert all(b - a == PERIOD_USEC for a, b in zip(times, times[1:], strict=False))
    for s in sets:
        assert {m.get_srcSystem() for m in s.values()} == {1}
        assert {m.get_srcComponent() for m in s.values()} == {mavlink.MAV_COMP_ID_IMU}
        assert len({m.time_usec for m in s.values()}) == 1  # one time_usec per set
        assert s["HIL_SENSOR"].fields_updated == 0x1FFF
        odo = s["ODOMETRY"]
        assert (odo.frame_id, odo.child_frame_id) == (mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_LOCAL_NED)
        assert odo.quality == 100 and math.isnan(odo.pose_covariance[0])
    assert "HIL_GPS" in sets[0] and sum("HIL_GPS" in s for s in sets) == 3  # 10 Hz: 0, 100, 200 ms
    # Rotors spin down without a command: after 0.24 s the vehicle sinks (NED z grows, vz > 0).
    assert sets[-1]["ODOMETRY"].vz > 0.3
    assert sets[-1]["ODOMETRY"].z > sets[0]["ODOMETRY"].z
    assert not any(m.get_type() == "HEARTBEAT" for m in ap.received)  # the simulator never poses as a vehicle
    assert sim.proc.poll() is None


def test_lockstep_one_step_per_answer_and_armed_bit(start_sim, fake):
    # --hold-start: t = 0 waits for the first answer (without it the simulator free-runs until then, and on a
    # loaded machine this test's first answer can come after the second set: lockstep from t = 0.004 s)
    sim = start_sim("--scenario", "ground", "--speed", "0", "--hold-start")
    ap = _connect(sim, fake)
    # Disarmed: full command on every motor, but the armed bit is clear -> motors off, it stays on the ground.
    times = ap.lockstep_steps(50, cmd=(1.0,) * 4, armed=False)
    assert times == [i * PERIOD_USEC for i in range(50)]
    sim.wait_for_line("lockstep established with 127.0.0.1:\\d+ at t=0.000 s")
    # Armed, full command: it lifts off (NED z decreases).
    t = times[-1]
    z0 = None
    resent = 0
    for i in range(250):
        s = ap.recv_set()
        t_next = s["HIL_SENSOR"].time_usec
        if t_next == t:
            resent += 1  # this test process answered later than the resend timeout (loaded machine): allowed
            continue
        assert t_next == t + PERIOD_USEC  # exactly one control period per answered set
        t = t_next
        if z0 is None:
            z0 = s["ODOMETRY"].z
            assert z0 == 0.0
        if i % 50 == 0:
            # Holding the answer back: no new set may arrive meanwhile (no step without an answer).
            assert ap.pending_sensor(0.01) is None
        ap.answer(t, (1.0,) * 4, armed=True)
    assert s["ODOMETRY"].z < -0.5
    assert resent < 10


def test_dropped_answer_is_resent_with_same_time(start_sim, fake):
    sim = start_sim("--speed", "0", "--resend-ms", "30")
    ap = _connect(sim, fake)
    ap.lockstep_steps(10)
    s = ap.recv_set()
    t = s["HIL_SENSOR"].time_usec
    t0 = time.monotonic()
    again = ap.recv_set(timeout_s=1.0)  # the answer was "lost": the same set comes again
    assert again["HIL_SENSOR"].time_usec == t
    assert again["HIL_SENSOR"].xacc == s["HIL_SENSOR"].xacc  # the same bytes, not a new sample
    waited = time.monotonic() - t0
    assert 0.02 < waited < wall_bound(0.5), f"resent after {waited:.3f} s; {timing.describe()}"
    ap.answer(t)
    times = ap.lockstep_steps(10)
    assert times[0] == t + PERIOD_USEC
    sim.proc.send_signal(signal.SIGTERM)
    assert sim.wait_exit() == 0
    counts = summary_counts(sim.wait_for_line(SUMMARY))
    # no stale answer of ours; the fake's first one may be to a set passed in free-run before lockstep (make test
    # once counted stale 1), at most one per free-run step
    assert counts["resends"] >= 1 and counts["stale"] <= counts["free-run steps"], counts


def test_stale_and_garbage_datagrams_are_ignored(start_sim, fake):
    sim = start_sim("--speed", "0")
    ap = _connect(sim, fake)
    ap.lockstep_steps(5)
    t = ap.recv_set()["HIL_SENSOR"].time_usec
    good = ap.actuators(t).pack(ap.codec)
    ap.send_raw(b"\x00garbage, not MAVLink\xff" * 3)
    ap.send_raw(good[:-5])  # truncated frame
    corrupted = bytearray(good)
    corrupted[12] ^= 0xFF  # CRC mismatch
    ap.send_raw(bytes(corrupted))
    ap.answer(t - PERIOD_USEC, (1.0,) * 4)  # stale
    ap.answer(t + PERIOD_USEC, (1.0,) * 4)  # from the future
    assert ap.pending_sensor(0.015) is None  # nothing of that moved the simulation on
    ap.answer(t)
    times = ap.lockstep_steps(5)
    assert times[0] == t + PERIOD_USEC
    sim.proc.send_signal(signal.SIGINT)
    assert sim.wait_exit() == 0
    counts = summary_counts(sim.wait_for_line(SUMMARY))
    # our stale and future answers, plus at most one per set the fake may have answered late: one the simulator
    # sent twice (a resend), or one it had passed while free-running before lockstep (CI: stale 3 after 1
    # free-run step, 0 resends)
    assert 2 <= counts["stale"] <= 2 + counts["resends"] + counts["free-run steps"], counts
    assert counts["bad packets"] >= 3


def test_lost_autopilot_is_reported_and_exits(start_sim, fake):
    sim = start_sim("--speed", "0", "--timeout", "0.5")
    ap = _connect(sim, fake)
    ap.lockstep_steps(20)
    t0 = time.monotonic()
    ap.close()  # the autopilot dies
    rc = sim.wait_exit(timeout_s=5.0)
    elapsed = time.monotonic() - t0
    assert rc == 3
    assert 0.4 < elapsed < wall_bound(2.0), f"exit {elapsed:.2f} s after the close; {timing.describe()}"
    sim.wait_for_line(r"autopilot lost: no HIL_ACTUATOR_CONTROLS for 0\.5 s")
    assert summary_counts(sim.wait_for_line(SUMMARY))["resends"] >= 10  # 20 ms resends for 0.5 s


def test_sigterm_stops_cleanly_with_summary(start_sim, fake):
    sim = start_sim("--speed", "0")
    ap = _connect(sim, fake)
    ap.lockstep_steps(100)
    assert ap.pending_sensor(1.0).time_usec == 100 * PERIOD_USEC  # the 100th step is done
    sim.proc.send_signal(signal.SIGTERM)
    assert sim.wait_exit() == 0
    line = sim.wait_for_line(SUMMARY)
    assert line.startswith("quadsil-sim: stopped at t=0.400 s")
    assert "(SIGTERM)" in line and "real-time factor" in line
    assert summary_counts(line) == {
        "lockstep steps": 100, "free-run steps": 0, "resends": 0, "stale": 0, "bad packets": 0
    }


def test_duration_then_exit(start_sim, fake):
    sim = start_sim("--speed", "0", "--duration", "0.2")
    ap = _connect(sim, fake)
    times = ap.lockstep_steps(50)
    assert times[-1] == 49 * PERIOD_USEC
    assert sim.wait_exit() == 0
    assert "duration reached at t=0.200 s" in sim.wait_for_line(SUMMARY)


def test_speed_one_tracks_wall_clock(start_sim, fake):
    """--speed 1: over 2 s of lockstep, simulated time stays within 50 ms of wall time (issue 3's tolerance), as
    seen by this test's autopilot — which includes its own receive latency on a loaded 2-core machine."""
    sim = start_sim("--speed", "1")
    ap = _connect(sim, fake)
    ap.lockstep_steps(25)  # settle
    s = ap.recv_set()
    t_sim0, t_wall0 = s["HIL_SENSOR"].time_usec, time.monotonic()
    ap.answer(t_sim0)
    drift = []
    while True:
        s = ap.recv_set()
        t = s["HIL_SENSOR"].time_usec
        d_sim = (t - t_sim0) / 1e6
        d_wall = time.monotonic() - t_wall0
        drift.append(abs(d_sim - d_wall))
        ap.answer(t)
        if d_wall > 2.0:
            break
    # A VM that stalls a process for ~0.2 s (seen once in a full suite run here, never with the test alone) shows
    # as a transient lag that the absolute-deadline pacer then recovers: the 95th percentile and the end stay
    # within issue 3's 50 ms; the worst sample is reported.
    # Under load the bound widens by tests/timing.py's load factor (a stalled process cannot be paced).
    p95, bound = float(np.percentile(drift, 95)), wall_bound(0.05)
    assert p95 < bound and drift[-1] < bound, (
        f"drift p95 {p95 * 1e3:.1f} ms, end {drift[-1] * 1e3:.1f} ms, worst {max(drift) * 1e3:.1f} ms, "
        f"bound {bound * 1e3:.0f} ms; {timing.describe()}"
    )
    sim.proc.send_signal(signal.SIGTERM)
    assert sim.wait_exit() == 0
    assert "jitter p99" in sim.wait_for_line(SUMMARY)


def test_non_lockstep_autopilot_is_flown_without_waiting(start_sim, fake):
    sim = start_sim("--speed", "4")
    ap = _connect(sim, fake)
    t = ap.recv_set()["HIL_SENSOR"].time_usec
    ap.answer(t, lockstep=False)
    # No further answers, yet sets keep coming: the simulator does not wait for a non-lockstep autopilot.
    times = [ap.recv_set()["HIL_SENSOR"].time_usec for _ in range(20)]
    assert times == sorted(set(times)) and times[-1] > t
    sim.wait_for_line("without the lockstep flag")


def _run_cli(*args: str, timeout_s: float = 20.0) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "simulator", *args]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout_s)


def test_cli_help_and_bad_rates():
    r = _run_cli("--help")
    assert r.returncode == 0 and "--control-rate" in r.stdout and "--speed" in r.stdout
    r = _run_cli("--control-rate", "400")
    assert r.returncode == 2 and "must divide --physics-rate" in r.stderr
    r = _run_cli("--control-rate", "300")
    assert r.returncode == 2 and "whole number of µs" in r.stderr
    r = _run_cli("--speed", "-1")
    assert r.returncode == 2
    port = str(free_udp_port())
    r = _run_cli("--scenario", "no_such_scenario", "--hil-port", port, "--telemetry-rate", "0")
    assert r.returncode == 1 and "no scenario file" in r.stderr


def test_port_in_use_is_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
        r = _run_cli("--hil-port", str(port), "--telemetry-rate", "0")
    assert r.returncode == 1
    assert f"cannot bind udp 127.0.0.1:{port}" in r.stderr
