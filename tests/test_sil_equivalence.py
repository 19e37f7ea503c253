"""Equivalence: a SIL flight of the paper's case study 2 equals the in-process closed loop, bit for bit.

The pair (``python -m simulator`` + ``python -m autopilot``) flies case 2 for the full 160 s on the ``paper``
scenario (drag and the random disturbances, seed 0) with the adaptive controller and the ``default`` gains,
in bench mode (``--trajectory case2 --auto-arm``), starting in lockstep at exactly t = 0 (``--hold-start``).
The simulator records its true state and the applied motor command of every control step (``--record``);
``quadsil_lab.closed_loop.run_case`` flies the same case in process (``log_every=1``).

Tolerance: none — every sample must be identical. Both loops feed the controller the same float32-rounded
ground truth (ODOMETRY on the wire, ``measurement_of`` offline), apply the same float32-rounded, clipped
command, draw the disturbances from the same seeded stream at the same simulated times, and use the same
time grid k·dt for P_d(t). The residual seen before (~1e-6 m after 2 s, 2e-5 m after 10 s, from step 801
on) was the time grid: the autopilot took t = time_usec·1e-6, which differs from the offline k·dt by one ulp
at 4 steps in 10; at step 801 such an ulp in P_d(t) flipped the float32 rounding of a motor command, and the
disturbed flight amplified it. The autopilot now uses k·dt (``Vehicle.sim_seconds``).
"""

from __future__ import annotations

import numpy as np

from quadsil_lab.closed_loop import measurement_of, plant_param, run_case
from simulator.scenario import Plant, load_scenario

CASE_S = 160.0
DT_S = 0.004


def fly_sil(vehicle_factory, tmp_path, trajectory: str, seconds: float, sim_args=(), speed="0", timeout_s=240,
            controller="adaptive"):
    """A bench flight of the pair from t = 0; the simulator's record (time_usec, x, motor_cmd_01)."""
    rec = tmp_path / f"{trajectory}.npz"
    v = vehicle_factory(
        scenario="paper",
        speed=speed,
        sim_args=("--seed", "0", "--hold-start", "--duration", f"{seconds:g}", "--record", str(rec), *sim_args),
        ap_args=("--trajectory", trajectory, "--auto-arm", "--controller", controller, "--preset", "default"),
    )
    assert v.sim.wait(timeout=timeout_s) == 0, v.sim_log.read_text()[-3000:]
    log = v.sim_log.read_text()
    assert "lockstep established with" in log and " at t=0.000 s" in log, log
    r = np.load(rec)
    n = round(seconds / DT_S)
    assert len(r["time_usec"]) == n and (np.diff(r["time_usec"]) == 4000).all()
    return v, r


def assert_same_flight(rec, offline) -> None:
    """Every control step: the measurement, the rotor speeds (float64 plant state) and the applied voltages."""
    lg = offline.log
    x = rec["x"]
    n = len(x)
    assert len(lg["p"]) == n
    meas = [measurement_of(xk) for xk in x]
    p = np.array([m.p_ned_m for m in meas])
    euler = np.array([m.euler_rad for m in meas])
    v_max = plant_param(Plant(load_scenario("paper")), "v_max")
    for name, sil, off in (
        ("position", p, lg["p"]),
        ("attitude", euler, lg["euler"]),
        ("rotor speeds", x[:, 13:17], lg["rotor_rad_s"]),
        ("motor voltages", rec["motor_cmd_01"] * v_max, lg["volts"]),
    ):
        diff = np.abs(sil - off).max(axis=1)
        bad = np.flatnonzero(diff)
        assert bad.size == 0, f"{name} differ from step {bad[0]} (t={bad[0] * DT_S:.3f} s) on: max {diff.max():g}"


def test_sil_case2_equals_the_offline_closed_loop_bit_for_bit(vehicle_factory, tmp_path):
    _, rec = fly_sil(vehicle_factory, tmp_path, "case2", CASE_S, sim_args=("--batch-set",))
    offline = run_case("case2", "adaptive", "default", "paper", duration_s=CASE_S, seed=0, log_every=1)
    assert not offline.diverged
    assert_same_flight(rec, offline)
    # ... hence the same tracking metrics, computed here from the SIL record alone
    x = rec["x"]
    p = np.array([measurement_of(xk).p_ned_m for xk in x])
    e = np.linalg.norm(p - offline.log["p_d"], axis=1)
    m = offline.metrics
    assert float(np.sqrt(np.mean(e**2))) == m.rms_pos_err_m
    assert float(np.max(e)) == m.max_pos_err_m
    plant = Plant(load_scenario("paper"))
    k_e, r_dc, v_max = (plant_param(plant, k) for k in ("k_e", "r_dc", "v_max"))
    volts = rec["motor_cmd_01"] * v_max
    power = np.sum(volts * (volts - k_e * x[:, 13:17]), axis=1) / r_dc
    assert float(np.sum(power) * DT_S) == m.energy_j
    assert m.rms_pos_err_m < 0.5  # and it is a flight worth comparing: the tuned controller tracks


def test_sil_se3_equals_the_offline_closed_loop_bit_for_bit(vehicle_factory, tmp_path):
    """The geometric SE(3) kind (CTRL_TYPE 3) over MAVLink equals its offline flight too: the first 12 s of case 2
    (the climb to speed and the disturbances at work; the full 160 s run above covers the long-run drift)."""
    _, rec = fly_sil(vehicle_factory, tmp_path, "case2", 12.0, sim_args=("--batch-set",), controller="se3")
    offline = run_case("case2", "se3", "default", "paper", duration_s=12.0, seed=0, log_every=1)
    assert not offline.diverged and offline.kind == "se3"
    assert_same_flight(rec, offline)
    assert offline.metrics.rms_pos_err_m < 0.5
