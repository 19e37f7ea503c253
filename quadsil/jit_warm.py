"""Compile (or load from numba's cache) every jitted kernel of the simulator, the autopilot and the offline lab,
once.

``make test`` and ``make demo`` run this after installing: on a fresh clone the first simulator and autopilot
processes would otherwise spend ~10–20 s compiling at start-up (the numba cache lives in each package's
``__pycache__``), which a ground station or a test then sees as a vehicle that is slow to connect. With fresh
caches it only loads them (~1–2 s). Nothing is flown and nothing is sent: the kernels run on zeros, the HIL
socket is bound on 127.0.0.1 port 0 and closed at once.

Run: ``python -m quadsil.jit_warm``.
"""

from __future__ import annotations

import socket
import sys
import time

import numpy as np

from quadsil_common.ports import LOCALHOST


def warm() -> float:
    """Build the hot paths of both processes; the seconds it took."""
    t0 = time.perf_counter()
    from autopilot.control import KINDS, make_controller
    from autopilot.runtime import warm_kernels
    from simulator.hil import HilConfig, HilSimulator
    from simulator.scenario import Plant, load_scenario
    from simulator.sensors import SensorModel, sensor_rng

    for kind in KINDS:  # autopilot: HIL reader, state source, each controller kind's step
        warm_kernels(make_controller(kind))
    # simulator: physics, truth, sensor models and the set encoder (HilSimulator compiles them when built)
    for name in ("paper", "ground"):
        sc = load_scenario(name)
        plant = Plant(sc)
        plant.advance(np.zeros(4), 0.004)
        plant.truth()
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            sock.bind((LOCALHOST, 0))
            HilSimulator(plant, SensorModel(sensor_rng(sc.seed)), sock, HilConfig(), log=lambda _line: None)
        finally:
            sock.close()
    from quadsil_lab.closed_loop import run_case

    run_case("case2", "adaptive", "default", "paper", duration_s=0.1)  # the lab's compiled closed loop
    return time.perf_counter() - t0


def main(argv: list[str] | None = None) -> int:  # noqa: ARG001 - no options
    print(f"quadsil: JIT kernels ready ({warm():.1f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
