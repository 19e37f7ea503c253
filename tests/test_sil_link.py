"""The SIL pair over its HIL link: start-up hold, pacing at --speed 1 with a hover, a dropped answer and a
dropped sensor set survived bit-identically, a killed autopilot detected within a second; and, in process,
the zero command on the step that disarms and the motors' electrical power in the telemetry.

What the other files already cover is not repeated here: the simulator against a scripted fake autopilot
(free-run, lockstep, resend, stale and garbage input, lost autopilot by timeout, pacing with the fake) in
``test_sim_process.py``; the autopilot's "simulator lost" within a second in ``test_autopilot_process.py``.
Every process a test starts is stopped by pid (fixtures), also when the test fails.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import struct
import threading
import time

import numpy as np
import pytest
from conftest import LOCALHOST, stop_process
from test_sil_equivalence import assert_same_flight, fly_sil
from test_sim_support import FakeAutopilot, SimProcess
from timing import describe as load_described
from timing import wall_bound

from quadsil_common.mav import mavlink, new_codec
from quadsil_lab.closed_loop import run_case

M = mavlink
PERIOD_USEC = 4000


# --- start-up ------------------------------------------------------------------------------------------------


def test_hold_start_resends_the_t0_set_until_the_first_answer():
    sim = SimProcess("--scenario", "paper", "--speed", "0", "--hold-start", "--resend-ms", "20")
    ap = None
    try:
        sim.wait_for_line("waiting for the autopilot")
        ap = FakeAutopilot(sim.port)
        ap.heartbeat()
        held = [ap.recv_set() for _ in range(4)]  # not answered: the same set again every 20 ms
        assert {s["HIL_SENSOR"].time_usec for s in held} == {0}
        assert len({(s["ODOMETRY"].z, s["HIL_SENSOR"].xacc) for s in held}) == 1  # the same bytes: no physics
        sim.wait_for_line("holding t=0 until its first HIL_ACTUATOR_CONTROLS")
        ap.answer(0, (0.5,) * 4)
        assert ap.lockstep_steps(3) == [PERIOD_USEC, 2 * PERIOD_USEC, 3 * PERIOD_USEC]
        sim.wait_for_line(r"lockstep established with 127\.0\.0\.1:\d+ at t=0\.000 s")
        assert "free-run" not in sim.output
    finally:
        sim.stop()
        if ap is not None:
            ap.close()


# --- pacing, hover ---------------------------------------------------------------------------------------------


def test_sil_hover_at_speed_one_keeps_wall_time(vehicle_factory, tmp_path):
    """--speed 1, 3 s hover: paced on the wall clock, the hover holds the origin, and it is still the offline
    flight. How well it keeps wall time is a figure of `make bench` (sil_speed1_60s_drift_max,
    sil_speed1_60s_period_error_p99), not a test bound: one descheduling of this VM is tens of ms (57 ms of
    drift with no slip at load 1.4, seen in CI)."""
    stats = tmp_path / "sim.json"
    _, rec = fly_sil(vehicle_factory, tmp_path, "hover", 3.0, sim_args=("--batch-set", "--stats-json", str(stats)),
                     speed="1")
    st = json.loads(stats.read_text())
    assert st["lockstep_steps"] == 750 and st["free_run_steps"] == 0
    # Measured (3 runs each, load average < 1): drift max 0.7-3.4 ms, p50 period error 0.000 ms, RTF 0.999; an
    # hour earlier on the same VM and load, 45-95 ms and 0.9-1.3 ms. So the bounds only tell pacing from none or
    # a wrong speed (unpaced at speed 0: several times real time, every period ms short); a loaded machine
    # widens them (tests/timing.py)
    assert st["drift_max_s"] < wall_bound(0.250), (st, load_described())
    assert st["period_err_s"]["p50"] < wall_bound(2.0e-3), (st["period_err_s"], load_described())
    assert st["real_time_factor"] == pytest.approx(1.0, abs=wall_bound(0.05)), (st, load_described())
    p = rec["x"][:, 0:3]
    # measured offline (the same flight, asserted below): max |x,y| 0.0094 m (the paper's σ 0.1 N disturbances),
    # max |z| 0.0014 m (no start-up climb: the rotor observer starts at hover), |p| at the end 0.0074 m; 1.5x
    assert np.abs(p[:, 0:2]).max() < 0.014
    assert np.abs(p[:, 2]).max() < 0.0021
    assert np.abs(p[-1]).max() < 0.011
    assert_same_flight(rec, run_case("hover", "adaptive", "default", "paper", duration_s=3.0, seed=0,
                                     log_every=1))


# --- a lost datagram -------------------------------------------------------------------------------------------


class DropProxy(threading.Thread):
    """UDP relay between the autopilot and the simulator's HIL port that drops chosen datagrams once each:
    ``drops`` = {(msgid, time_usec)} of the first frame of a datagram (time_usec is both messages' first
    field, at offset 10 of the MAVLink 2 frame)."""

    def __init__(self, sim_port: int, drops: set[tuple[int, int]]):
        super().__init__(daemon=True)
        self.sim = (LOCALHOST, sim_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOCALHOST, 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.todo = set(drops)
        self.dropped: list[tuple[int, int]] = []
        self.autopilot = None
        self.stopped = threading.Event()

    def run(self) -> None:
        while not self.stopped.is_set():
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            if addr == self.sim:
                dest = self.autopilot
            else:
                self.autopilot, dest = addr, self.sim
            if len(data) >= 18 and data[0] == 0xFD:
                key = (data[7] | data[8] << 8 | data[9] << 16, struct.unpack_from("<Q", data, 10)[0])
                if key in self.todo:
                    self.todo.discard(key)
                    self.dropped.append(key)
                    continue
            if dest is not None:
                try:
                    self.sock.sendto(data, dest)
                except OSError:
                    pass

    def stop(self) -> None:
        self.stopped.set()
        self.join(timeout=2.0)
        self.sock.close()


def test_sil_survives_a_dropped_answer_and_a_dropped_set(vehicle_factory, tmp_path):
    """Through a relay that loses the answer to t = 1 s and the sensor set of t = 2 s: the simulator resends,
    the autopilot re-sends its cached answer, nothing hangs, and the flight is still bit-identical."""
    from conftest import free_udp_port

    sim_port = free_udp_port()
    proxy = DropProxy(sim_port, {
        (M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, 1_000_000),
        (M.MAVLINK_MSG_ID_HIL_SENSOR, 2_000_000),
    })
    proxy.start()
    stats = tmp_path / "sim.json"
    rec = tmp_path / "case2.npz"
    try:
        v = vehicle_factory(
            scenario="paper",
            speed="0",
            sim_args=("--seed", "0", "--hold-start", "--batch-set", "--duration", "3", "--record", str(rec),
                      "--stats-json", str(stats), "--hil-port", str(sim_port)),
            ap_args=("--trajectory", "case2", "--auto-arm", "--hil-port", str(proxy.port)),
        )
        assert v.sim.wait(timeout=120) == 0, v.sim_log.read_text()[-3000:]
        stop_process(v.ap)  # it prints its counters when it stops
    finally:
        proxy.stop()
    assert sorted(proxy.dropped) == [(M.MAVLINK_MSG_ID_HIL_ACTUATOR_CONTROLS, 1_000_000),
                                     (M.MAVLINK_MSG_ID_HIL_SENSOR, 2_000_000)]
    st = json.loads(stats.read_text())
    assert st["lockstep_steps"] == 750 and st["resends"] >= 2 and st["lost"] == 0
    ap_stats = next(json.loads(line.split("stats ", 1)[1]) for line in v.ap_stderr().splitlines()
                    if line.startswith("autopilot: stats "))
    assert ap_stats["resent_answers"] >= 1 and ap_stats["stale_states"] == 0
    assert_same_flight(np.load(rec), run_case("case2", "adaptive", "default", "paper", duration_s=3.0, seed=0,
                                              log_every=1))


# --- a killed peer ---------------------------------------------------------------------------------------------


def test_killed_autopilot_is_detected_within_a_second(vehicle_factory):
    """SIGKILL to the autopilot: its port closes, the simulator's next resend (every 20 ms) is refused (ICMP), and
    after PORT_CLOSED_LOST_S = 0.5 s of refusals the simulator reports the autopilot lost and exits (code 3) well
    before its --timeout (30 s here). The detection is judged on the simulator's own clock, as it logs it: the
    unanswered set waited 0.52 s by design (a resend, then 0.5 s); 0.75 s allows ~1.5x that for the loop's wake-ups.
    The exit itself (closing zenoh, writing the stats) is teardown, bounded only well under the timeout."""
    v = vehicle_factory(scenario="ground", speed="1")
    deadline = time.monotonic() + 60.0
    while "lockstep established" not in v.sim_log.read_text():
        assert time.monotonic() < deadline and v.sim.poll() is None, v.sim_log.read_text()
        time.sleep(0.05)
    time.sleep(0.2)
    t0 = time.monotonic()
    os.kill(v.ap.pid, signal.SIGKILL)
    v.ap.wait(timeout=5)
    rc = v.sim.wait(timeout=10)
    elapsed = time.monotonic() - t0
    log = v.sim_log.read_text()
    assert rc == 3, log
    assert "port 127.0.0.1:" in log and "is closed" in log, log
    m = re.search(r"autopilot lost: its port is closed \(no HIL_ACTUATOR_CONTROLS for ([0-9.]+) s, "
                  r"refused for ([0-9.]+) s", log)
    assert m, log
    unanswered_s, refused_s = float(m[1]), float(m[2])
    # 0.52 s by design; the 0.23 s margin for the loop's wake-ups widens with the load (tests/timing.py)
    assert 0.5 <= refused_s <= unanswered_s < 0.52 + wall_bound(0.23), f"{load_described()}\n{log}"
    assert elapsed < 10.0, f"{elapsed:.2f} s from the kill to the simulator's exit"


# --- in process: disarm step, motor power -------------------------------------------------------------------


def test_a_disarm_in_a_step_zeroes_the_next_answer_and_armed_bit_and_controls_agree():
    """Armed on the ground without a takeoff, the commander auto-disarms (COM_DISARM_PRFLT) in the end of a control
    step, after its answer went out: that answer is still armed with the idle command, the next one is disarmed
    and all zero (contracts.md: the armed bit and the controls always agree; a disarm acts one period later)."""
    from autopilot.hil_link import Odometry, SensorFrame
    from autopilot.runtime import Config, Vehicle

    sim_end = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sim_end.bind((LOCALHOST, 0))
    sim_end.setblocking(False)
    v = Vehicle(Config(hil_addr=sim_end.getsockname(), gcs_bind=(LOCALHOST, 0), api_bind=(LOCALHOST, 0),
                       gcs_remotes=[], api_remotes=[]))
    try:
        v.params.set("COM_DISARM_PRFLT", 0.2, force=True)
        tx = new_codec(1, M.MAV_COMP_ID_IMU)
        odo = tx.odometry_encode(0, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED, 0.0, 0.0, 0.0, [1, 0, 0, 0],
                                 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] * 21, [math.nan] * 21, 0,
                                 M.MAV_ESTIMATOR_TYPE_NAIVE, 100)
        armed_after = []  # the commander's state after each whole step
        for k in range(150):  # 0.6 s
            odo.time_usec = k * PERIOD_USEC
            if k == 10:
                assert v.flight.arm(v.sim_time_s, force=True).ok
            v.control_step(SensorFrame(k * PERIOD_USEC, None, Odometry.of_message(odo)), time.monotonic())
            armed_after.append(v.flight.commander.armed)
        rx = new_codec(1, M.MAV_COMP_ID_AUTOPILOT1)
        answers = []
        while True:
            try:
                data = sim_end.recv(65535)
            except BlockingIOError:
                break
            answers += [m for m in rx.parse_buffer(data) or [] if m.get_type() == "HIL_ACTUATOR_CONTROLS"]
    finally:
        v.close()
        sim_end.close()
    armed = [bool(a.mode & M.MAV_MODE_FLAG_SAFETY_ARMED) for a in answers]
    assert len(answers) == 150 and armed[10] and not armed[-1]
    assert any(a.controls[0] > 0 for a in answers), "idle while armed"
    disarm_step = armed.index(False, 10)
    assert disarm_step < 149
    decided = armed_after.index(False, 10)  # the step whose end disarmed (0.2 s after arming at step 10)
    assert decided == 10 + round(0.2 / (PERIOD_USEC * 1e-6)), decided
    assert disarm_step == decided + 1  # its own answer went out armed, the next one is the first disarmed
    assert answers[decided].controls[:4] == [pytest.approx(v.params.get("MOT_SPIN_ARM"))] * 4
    for a, on in zip(answers, armed, strict=True):
        if not on:
            assert a.controls == [0.0] * 16, (a.time_usec, a.controls)


def test_motors_telemetry_carries_the_electrical_power():
    from simulator.hil import HilConfig, HilSimulator, open_hil_socket
    from simulator.scenario import Plant, load_scenario
    from simulator.sensors import NO_NOISE, SensorModel, sensor_rng

    sock = open_hil_socket(0)
    try:
        plant = Plant(load_scenario("paper"))
        sim = HilSimulator(plant, SensorModel(sensor_rng(0), NO_NOISE), sock, HilConfig(), log=lambda _l: None)
        got = {}
        sim.publish = lambda topic, rec: got.__setitem__(topic, rec)
        cmd = np.array([0.2, 0.4, 0.6, 0.8])
        tr = plant.truth()
        sim.telemetry.publish_truth(tr, cmd, sim.mode.name.lower())
    finally:
        sock.close()
    veh = plant.params
    u = cmd * veh.v_max_v
    want = u * (u - veh.k_e_v_s * tr.rotor_rad_s) / veh.r_dc_ohm  # V·(V − k_e·ω)/R_DC
    np.testing.assert_allclose(got["motors"]["power_w"], want, rtol=1e-12)
    assert got["motors"]["voltage_v"] == pytest.approx(list(u))


def test_period_error_statistics_of_the_pacer():
    """The control period error is the change of lateness between two paced wake-ups (deadlines are exactly
    one period apart): one wake-up 1 ms late makes two periods 1 ms off (long, then short), the rest exact."""
    from test_sim_pacing import PERIOD_S, FakeClock

    from simulator.pacing import Pacer

    clock = FakeClock()
    p = Pacer(PERIOD_S, 1.0, clock=clock, sleep=clock.sleep)
    for k in range(1, 201):
        if k == 100:
            clock.t += PERIOD_S + 0.001  # the work of step 99 overran: step 100 wakes 1 ms late
        p.wait(k)
    e = p.period_error_stats_s()
    assert e["count"] == 199
    assert e["p50"] < 2e-5 and e["max"] == pytest.approx(0.001, abs=2e-5)
    assert sorted(p._recorded())[-1] == pytest.approx(0.001, abs=2e-5)
    assert p.jitter_stats_s()["p50"] < 2e-5
