"""What a user waits for: a demo-like GCS-script flight end to end, the vehicle's start-up and its memory.

- ``gcs_flight_realtime_factor``: case study 2 (Eq. 56) flown by :func:`gcs_scripts.fly_rectangle.fly` — a
  pymavlink script: upload, arm, mission, landing, disarm, writing its .tlog — against a vehicle at ``--speed 0``
  whose Zenoh telemetry is recorded by a :class:`gcs_scripts.telemetry.Recorder` through a router, as
  ``make demo`` does. Simulated seconds (first to last ``time_boot_ms`` the script heard) per wall second of
  :func:`fly`; the median of ``--repeat`` flights (default 3, with the slowest and fastest), the other figures
  from that median flight. ``_mavlink_only``: the same without router, recorder and Zenoh telemetry.
- ``startup_s``: from spawning both processes to the HIL lockstep (numba caches warm: ``make bench`` warms them).
- ``rss_autopilot_mb`` / ``rss_simulator_mb``: each process's peak resident set (VmHWM) at the end of the flight.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

from gcs_scripts.fly_rectangle import fly
from gcs_scripts.gcs_client import GcsError
from quadsil.demo import _vehicle_zenoh_args
from quadsil.launcher import VehicleError, host_router, vehicle_processes
from quadsil_common.zenoh_config import free_local_port


def _peak_rss_mb(pid: int) -> float:
    """VmHWM of a running process, MiB (Linux /proc), or NaN where /proc has no such line."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return float("nan")


def flight(zenoh: bool) -> dict:
    """One demo-like flight of case 2; its wall and simulated seconds, start-up and peak RSS."""
    quiet = lambda _text: None  # noqa: E731 - fly's progress lines are not benchmark output
    with tempfile.TemporaryDirectory(prefix="quadsil-bench-") as tmp:
        out = Path(tmp)
        router = recorder = None
        if zenoh:
            from gcs_scripts.telemetry import Recorder
            from quadsil_common.zenoh_config import client_config

            router = host_router(free_local_port(), quiet)
            recorder = Recorder(out / "zenoh", config=client_config([router.endpoint], open_timeout_ms=5000))
            recorder.start()
        try:
            ap_args, sim_args = _vehicle_zenoh_args(router, out)
            vehicle, url = vehicle_processes(0, speed=0.0, extra_autopilot_args=ap_args, sim_args=sim_args)
            t0 = time.monotonic()
            with vehicle:
                startup_s = time.monotonic() - t0
                result = fly(url, case="case2", tlog_path=out / "bench.tlog", timeout_s=900.0, out=quiet)
                rss = {"autopilot": _peak_rss_mb(vehicle.autopilot.pid), "simulator": _peak_rss_mb(vehicle.sim.pid)}
        finally:
            samples = sum(recorder.stop().values()) if recorder is not None else 0
            if router is not None:
                router.close()
        times = [row[0] for row in result.record.position]
        sim_s = (times[-1] - times[0]) / 1e3 if len(times) > 1 else 0.0
        return {"wall_s": result.wall_s, "sim_s": sim_s, "startup_s": startup_s, "rss": rss,
                "messages": result.messages, "samples": samples}


REPEAT = 3  # flights of each kind; the median is printed (single runs on the 2-core VM spread by up to ±25 %)


def _median_run(zenoh: bool, repeat: int) -> tuple[dict, list[float]]:
    """The flight with the median real-time factor of ``repeat``, and every run's factor."""
    runs = sorted((flight(zenoh) for _ in range(repeat)), key=lambda r: r["sim_s"] / r["wall_s"])
    return runs[len(runs) // 2], [r["sim_s"] / r["wall_s"] for r in runs]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=REPEAT, help="flights of each kind (median printed)")
    repeat = max(1, ap.parse_args(argv if argv is not None else []).repeat)
    try:
        full, factors = _median_run(True, repeat)
    except (VehicleError, GcsError) as e:
        print(f"# gcs_flight_realtime_factor: not measured ({e})")
        return
    print(f"gcs_flight_realtime_factor: {full['sim_s'] / full['wall_s']:.2f} x")
    print(f"gcs_flight_realtime_factor_runs: {len(factors)} count")
    print(f"gcs_flight_realtime_factor_min: {min(factors):.2f} x")
    print(f"gcs_flight_realtime_factor_max: {max(factors):.2f} x")
    print(f"gcs_flight_wall: {full['wall_s']:.1f} s")
    print(f"gcs_flight_simulated: {full['sim_s']:.1f} s")
    print(f"gcs_flight_mavlink_messages: {full['messages']} count")
    print(f"gcs_flight_zenoh_samples: {full['samples']} count")
    print(f"startup_s: {full['startup_s']:.2f} s")
    print(f"rss_autopilot_mb: {full['rss']['autopilot']:.1f} MB")
    print(f"rss_simulator_mb: {full['rss']['simulator']:.1f} MB")
    sys.stdout.flush()
    try:
        bare, factors = _median_run(False, repeat)
    except (VehicleError, GcsError) as e:  # a loaded machine: say so instead of a traceback
        print(f"# gcs_flight_realtime_factor_mavlink_only: not measured ({e})")
        return
    print(f"gcs_flight_realtime_factor_mavlink_only: {bare['sim_s'] / bare['wall_s']:.2f} x")
    print(f"gcs_flight_realtime_factor_mavlink_only_min: {min(factors):.2f} x")
    print(f"gcs_flight_realtime_factor_mavlink_only_max: {max(factors):.2f} x")


if __name__ == "__main__":
    main(sys.argv[1:])
