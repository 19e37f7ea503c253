"""Offline closed-loop speed: simulated seconds per wall second at 1 kHz physics / 250 Hz control (run_case's
compiled loop, and the step-by-step loop for comparison), and the cost of one physics step and one control step
called from Python. Prints `name: value unit` lines."""

from __future__ import annotations

import time

import numpy as np

from autopilot.control import KINDS
from autopilot.control.controller import make_controller
from autopilot.control.types import Reference
from quadsil_lab.closed_loop import measurement_of, run_case
from simulator.scenario import Plant, load_scenario


def _best(fn, repeats: int = 5) -> float:
    return min(fn() for _ in range(repeats))


def physics_step_us(n: int = 20000) -> float:
    plant = Plant(load_scenario("paper"))
    cmd = np.full(4, plant.params.hover_motor_cmd())

    def run():
        t0 = time.perf_counter()
        for _ in range(n // 4):
            plant.advance(cmd, 0.004)
        return (time.perf_counter() - t0) / n * 1e6

    return _best(run)


def control_step_us(kind: str, n: int = 5000) -> float:
    plant = Plant(load_scenario("paper"))
    ctrl = make_controller(kind, preset="default", dt_s=0.004)
    meas = measurement_of(plant.x)
    ref = Reference(np.zeros(3), 0.0)
    ctrl.reset(meas, ref)

    def run():
        t0 = time.perf_counter()
        for _ in range(n):
            ctrl.step(meas, ref)
        return (time.perf_counter() - t0) / n * 1e6

    return _best(run)


def main() -> None:
    run_case("case2", "adaptive", "default", "paper", duration_s=2.0)  # JIT warm-up, not timed
    print(f"offline_physics_step: {physics_step_us():.2f} us")
    for kind in KINDS:
        print(f"offline_control_step_{kind}: {control_step_us(kind):.2f} us")
    for kind in KINDS:
        r = run_case("case2", kind, "default", "paper", duration_s=160.0, log_every=5)
        print(f"offline_case2_160s_wall_{kind}: {r.wall_s:.3f} s")
        print(f"offline_realtime_factor_{kind}: {r.sim_s / r.wall_s:.1f} x")
    # the same flight step by step through Plant.advance and Controller.step (what run_case did before its
    # compiled loop; still the path of scenarios with scheduled events)
    r = run_case("case2", "adaptive", "default", "paper", duration_s=160.0, log_every=5, compiled=False)
    print(f"offline_realtime_factor_adaptive_stepwise: {r.sim_s / r.wall_s:.1f} x")


if __name__ == "__main__":
    main()
