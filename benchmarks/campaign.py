"""Campaign throughput: simulated seconds flown per wall second by a warm 2-worker LocalCluster, all workers together.

Prints `name: value unit` lines. The cluster is started and warmed (one short flight per controller kind on each
worker: imports and numba caches) before the clock starts, so the figure is the runner's steady rate, and the
start-up is printed on its own. ``python -m benchmarks.campaign --flights 200`` runs the issue's 200 flights.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from autopilot.control import gains as G
from quadsil_lab import campaign as C


def main(flights: int = 16, workers: int = 2, duration_s: float = 20.0) -> None:
    kinds = list(G.KINDS)
    seeds = max(1, -(-flights // len(kinds)))
    spec = {"name": "bench", "controllers": kinds, "cases": ["case2"], "scenarios": ["paper"], "seeds": seeds,
            "duration_s": duration_s, "root_seed": 99, "mismatch": {"samples": 1}}
    jobs = C.jobs_of(spec)[: max(flights, 1)]
    warm = C.jobs_of({**spec, "seeds": [10_000 + k for k in range(workers)], "duration_s": 0.2})
    quiet = lambda _line: None  # noqa: E731
    t0 = time.perf_counter()
    client, cluster = C.open_client(None, workers)
    try:
        address = cluster.scheduler_address
        with tempfile.TemporaryDirectory() as d:
            C.run_campaign(warm, Path(d) / "warm.csv", address, progress=False, log=quiet)
            startup = time.perf_counter() - t0
            res = C.run_campaign(jobs, Path(d) / "bench.csv", address, progress=False, log=quiet)
    finally:
        client.close()
        cluster.close()
    print(f"campaign_startup: {startup:.1f} s")
    print(f"campaign_flights: {res['ran']} x {duration_s:g} s on {workers} workers")
    print(f"campaign_wall: {res['wall_s']:.1f} s")
    print(f"campaign_throughput: {res['throughput_x']:.1f} x")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m benchmarks.campaign", description=__doc__)
    ap.add_argument("--flights", type=int, default=16)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=20.0)
    a = ap.parse_args()
    main(a.flights, a.workers, a.duration)
