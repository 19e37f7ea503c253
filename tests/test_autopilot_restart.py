"""The autopilot killed and restarted mid-flight while the simulator keeps running (issue 11).

What a PX4 SITL user sees when PX4 dies in the air: the simulated vehicle loses its motors and falls, and a PX4
started again boots disarmed, as after any boot, into whatever the simulator is doing. quadsil does the same
(docs/failsafes.md, "Autopilot restart in flight"), with the simulator started ``--on-lost freerun`` (its default,
``exit``, ends the simulator with its autopilot): the simulator notices the answers stop (the autopilot's port
closed) and logs it, goes back to free-run with the motors off (the vehicle falls), and re-enters the lockstep
with the new autopilot at its current simulated time; the new autopilot boots disarmed in Hold, a GCS hears its
heartbeat again on the same ports, and once the vehicle lies on the ground it can be armed and flown again. No
process crashes or hangs. Real processes, ``--speed 2``, one flight.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import time

from conftest import REPO, wait_until

from quadsil_common.mav import mavlink

M = mavlink
NAN = math.nan


def _start_autopilot(v, log_path):
    """A new autopilot process on the vehicle's ports (the arguments conftest's VehicleStarter gives it)."""
    env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
    with open(log_path, "w") as err:
        return subprocess.Popen(
            [sys.executable, "-m", "autopilot", "--instance", str(v.instance), "--hil-port", str(v.hil_port),
             "--gcs-port", str(v.gcs_local), "--gcs-remote", str(v.gcs_remote), "--api-port", str(v.api_local),
             "--api-remote", str(v.api_remote)],
            cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=err)


def _local_z(gcs, timeout_s=2.0):
    m = gcs.wait("LOCAL_POSITION_NED", timeout_s=timeout_s)
    return None if m is None else m.z


def test_autopilot_killed_in_flight_and_restarted_rejoins_the_simulator(vehicle_factory, tmp_path):
    v = vehicle_factory(scenario="ground", speed="2", sim_args=("--on-lost", "freerun"))
    gcs = v.gcs()
    gcs.connect(120.0)
    assert gcs.call(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN).result == M.MAV_RESULT_ACCEPTED
    assert gcs.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    assert wait_until(lambda: (z := _local_z(gcs)) is not None and z < -2.0, 30.0), "took off"

    os.kill(v.ap.pid, signal.SIGKILL)  # the autopilot dies in the air, by its pid
    v.ap.wait(timeout=5.0)
    sim_log = lambda: v.sim_log.read_text(errors="replace")  # noqa: E731
    assert wait_until(lambda: "autopilot lost" in sim_log(), 10.0), sim_log()[-2000:]
    assert "back to free-run with motors off" in sim_log()
    assert v.sim.poll() is None, "the simulator keeps running"

    v.ap_log = tmp_path / "ap_restarted.log"
    v.ap = _start_autopilot(v, v.ap_log)  # conftest's stop_all stops this one by its pid
    t0 = time.monotonic()
    assert wait_until(lambda: sim_log().count("lockstep established") >= 2, 90.0), sim_log()[-2000:]
    hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 10.0)
    assert hb is not None, f"no heartbeat from the new autopilot\n{v.ap_stderr()[-2000:]}"
    assert not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED, "a new autopilot boots disarmed"
    assert hb.custom_mode == (3 << 24 | 4 << 16), "in Hold, the boot mode"
    # the motors went off when the old one died: the vehicle is on the ground, and ready to be armed again
    assert wait_until(lambda: (z := _local_z(gcs)) is not None and z > -0.3, 20.0), "on the ground"
    assert v.ap.poll() is None and v.sim.poll() is None, "no process crashed"
    gcs.connect(30.0)  # the new autopilot learns the GCS again from its heartbeat
    ack = None
    for _ in range(20):  # home and a valid state come with the first steps after the lockstep
        gcs.call(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN)
        ack = gcs.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        if ack is not None and ack.result == M.MAV_RESULT_ACCEPTED:
            break
        time.sleep(0.5)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED, v.ap_stderr()[-2000:]
    assert wait_until(lambda: (z := _local_z(gcs)) is not None and z < -2.0, 30.0), "flies again"
    assert time.monotonic() - t0 < 150.0
