"""SIL benchmark: the real pair of processes (``python -m simulator`` + ``python -m autopilot``) in lockstep.

Prints one ``name: value unit`` line per figure. Everything runs on free 127.0.0.1 ports and every
process started here is stopped by its pid, also on failure.

1. ``--speed 0`` (as fast as possible), 1 kHz physics, 250 Hz control, ``--repeat`` flights (default 3; the
   median flight's figures, and the slowest and fastest real-time factor): the paper's case study 2 (160 s,
   ``paper`` scenario with drag and the random disturbances, adaptive controller, ``default`` gains) in bench
   mode (``--trajectory case2 --auto-arm``), started in lockstep at t = 0 (``--hold-start``), each HIL set as
   one datagram (``--batch-set``). Printed: the real-time factor (simulated seconds per wall second of the
   lockstep loop), the wall time of the 160 s case, and the cost of one lockstep exchange split into its parts
   from both processes' own counters: simulator physics, sensor models, encoding, send, decode of the answer,
   wait for the answer; autopilot receive + decode, control step, encode + send of the answer, and what it
   does after the answer (telemetry streams, housekeeping: overlapped with the simulator's physics); the
   transport = the simulator's wait minus the autopilot's critical path (two loopback hops).
   The same with one datagram per message (the default link) for comparison, and (``--repeat`` flights, the
   median) with both processes' Zenoh telemetry on at the default rates, recorded through a router
   (``sil_realtime_factor_telemetry_on``).
2. ``--speed 1``, a 60 s hover (``--realtime-seconds``): control period error |period − 4 ms| of the
   simulator's paced wake-ups (median, p99, max), the arrival jitter the autopilot sees, and the drift of
   simulated time against wall time (max over the flight).
3. The simulator alone against a minimal responder process (answers every HIL_SENSOR at once): the
   simulator side's cost without the autopilot's.

Run: ``python -m benchmarks sil`` (all of it, ~2 min) or ``python -m benchmarks.sil [--case-seconds S]
[--realtime-seconds S]``.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import numpy as np

from quadsil_common.ports import LOCALHOST

REPO = Path(__file__).resolve().parents[1]
CONTROL_RATE_HZ = 250.0
PHYSICS_RATE_HZ = 1000.0


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOCALHOST, 0))
        return s.getsockname()[1]


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM by pid, then SIGKILL."""
    if proc.poll() is not None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.kill(proc.pid, signal.SIGTERM)
    try:
        proc.wait(timeout=5.0)
    except subprocess.TimeoutExpired:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=5.0)


def fly_pair(
    seconds_sim: float,
    speed: float,
    trajectory: str = "case2",
    scenario: str = "paper",
    sim_args: tuple[str, ...] = ("--batch-set",),
    timeout_s: float = 300.0,
    zenoh_endpoint: str | None = None,
) -> tuple[dict, dict, float]:
    """One SIL flight of the real pair; (simulator stats, autopilot stats, wall s from start to exit).

    ``zenoh_endpoint``: both processes publish their Zenoh telemetry at the default rates to that router
    (None: telemetry off)."""
    with tempfile.TemporaryDirectory(prefix="quadsil-bench-") as tmp:
        stats_path = Path(tmp) / "sim.json"
        if zenoh_endpoint is None:
            sim_tel, ap_tel = ("--telemetry-rate", "0"), ()
        else:
            from quadsil_common.zenoh_config import client_config_json5

            conf = Path(tmp) / "zenoh.json5"
            conf.write_text(client_config_json5([zenoh_endpoint]) + "\n", encoding="utf-8")
            sim_tel, ap_tel = ("--zenoh-config", str(conf)), ("--zenoh", zenoh_endpoint)
        ap_log = Path(tmp) / "ap.log"
        sim_log = Path(tmp) / "sim.log"
        hil = free_udp_port()
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        t0 = time.perf_counter()
        procs = []
        try:
            with open(sim_log, "w") as out:
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "simulator", "--scenario", scenario, "--seed", "0",
                     "--speed", f"{speed:g}", "--physics-rate", f"{PHYSICS_RATE_HZ:g}",
                     "--control-rate", f"{CONTROL_RATE_HZ:g}", "--hil-port", str(hil),
                     "--duration", f"{seconds_sim:g}", *sim_tel, "--hold-start",
                     "--stats-json", str(stats_path), *sim_args],
                    cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT,
                ))
            with open(ap_log, "w") as err:
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", "autopilot", "--trajectory", trajectory, "--auto-arm",
                     "--controller", "adaptive", "--preset", "default", "--hil-port", str(hil),
                     "--control-rate", f"{CONTROL_RATE_HZ:g}",
                     "--gcs-port", str(free_udp_port()), "--api-port", str(free_udp_port()),
                     "--gcs-remote", str(free_udp_port()), "--api-remote", str(free_udp_port()), *ap_tel],
                    cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=err,
                ))
            rc = procs[0].wait(timeout=timeout_s)
            wall = time.perf_counter() - t0
            _stop(procs[1])  # the autopilot prints its stats line when it stops
        finally:
            for p in reversed(procs):
                _stop(p)
        if rc != 0 or not stats_path.exists():
            raise RuntimeError(f"simulator exit {rc}:\n{sim_log.read_text()[-2000:]}\n{ap_log.read_text()[-2000:]}")
        sim = json.loads(stats_path.read_text())
        ap = {}
        for line in ap_log.read_text().splitlines():
            if line.startswith("autopilot: stats "):
                ap = json.loads(line[len("autopilot: stats "):])
        return sim, ap, wall


def exchange_split(sim: dict, ap: dict) -> dict[str, float]:
    """µs per lockstep exchange of each part (see the module doc)."""
    s, a = sim["per_step_us"], ap.get("per_step_us", {})
    critical = a.get("receive", 0.0) + a.get("control", 0.0) + a.get("answer", 0.0)
    return {
        "exchange": sim["exchange_us"],
        "sim_physics": s["physics"],
        "sim_sensors": s["sensors"],
        "sim_encoding": s["encode"],
        "sim_send": s["send"],
        "sim_decode": s["decode"],
        "sim_wait_for_answer": s["wait"],
        "ap_receive_decode": a.get("receive", float("nan")),
        "ap_control": a.get("control", float("nan")),
        "ap_encode_send": a.get("answer", float("nan")),
        "ap_after_answer": a.get("finish", 0.0) + a.get("streams", 0.0) + a.get("service", 0.0) + a.get("links", 0.0),
        "ap_wait_for_set": a.get("wait", float("nan")),
        "transport": s["wait"] - critical,
    }


def telemetry_on(seconds_sim: float, repeat: int):
    """The speed-0 flight with both processes' Zenoh telemetry at the default rates, through a router hosted here,
    recorded by a :class:`gcs_scripts.telemetry.Recorder` (what a user streaming to a viewer runs); the GCS and
    API streams at their defaults as in every flight here. ((median flight), samples recorded in it, factors of
    all), or None without a router."""
    from gcs_scripts.telemetry import Recorder
    from quadsil.launcher import host_router
    from quadsil_common.zenoh_config import client_config, free_local_port

    runs = []
    for _ in range(repeat):
        router = host_router(free_local_port(), lambda _text: None)
        if router is None:
            return None
        try:
            with tempfile.TemporaryDirectory(prefix="quadsil-bench-rec-") as rec_dir:
                rec = Recorder(Path(rec_dir) / "rec", config=client_config([router.endpoint], open_timeout_ms=5000))
                rec.start()
                try:
                    flight = fly_pair(seconds_sim, speed=0.0, zenoh_endpoint=router.endpoint)
                finally:
                    samples = sum(rec.stop().values())
        finally:
            router.close()
        runs.append((flight, samples))
    runs.sort(key=lambda r: r[0][0]["real_time_factor"])
    flight, samples = runs[len(runs) // 2]
    return flight, samples, [r[0][0]["real_time_factor"] for r in runs]


RESPONDER = textwrap.dedent(
    """
    import socket, struct, sys
    from quadsil_common.mav import mavlink, new_codec
    sim = ("127.0.0.1", int(sys.argv[1]))
    cmd = [float(sys.argv[2])] * 4 + [0.0] * 12
    codec = new_codec(1, mavlink.MAV_COMP_ID_AUTOPILOT1)
    msg = codec.hil_actuator_controls_encode(0, cmd, mavlink.MAV_MODE_FLAG_SAFETY_ARMED, 1)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.sendto(codec.heartbeat_encode(2, 0, 0, 0, 3).pack(codec), sim)
    s.settimeout(5.0)
    q = struct.Struct("<Q")
    while True:
        try:
            data = s.recv(512)
        except (TimeoutError, OSError):
            break
        # MAVLink 2 header is 10 bytes; HIL_SENSOR (107) starts with time_usec (and a batched set with it).
        if data[0] == 0xFD and data[7] == 107 and data[8] == 0 and data[9] == 0:
            msg.time_usec = q.unpack_from(data, 10)[0]
            s.sendto(msg.pack(codec), sim)
    """
)


def sim_only(seconds_sim: float, speed: float = 0.0, scenario: str = "paper", batch_set: bool = True):
    """The simulator's loop in this process against the minimal responder; its HilStats."""
    from simulator.hil import HilConfig, HilSimulator, open_hil_socket
    from simulator.scenario import Plant, load_scenario
    from simulator.sensors import SensorModel, sensor_rng

    sc = load_scenario(scenario)
    plant = Plant(sc)
    warm = copy.deepcopy(plant)  # JIT compile / cache load outside the measurement
    warm.advance(np.zeros(4), 1.0 / CONTROL_RATE_HZ)
    warm.truth()
    sock = open_hil_socket(free_udp_port())
    cfg = HilConfig(sysid=1, control_rate_hz=CONTROL_RATE_HZ, speed=speed, duration_s=seconds_sim,
                    batch_set=batch_set)
    sim = HilSimulator(plant, SensorModel(sensor_rng(sc.seed)), sock, cfg, log=lambda _line: None)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    port = sock.getsockname()[1]
    hover = sc.vehicle.hover_motor_cmd()
    responder = subprocess.Popen([sys.executable, "-c", RESPONDER, str(port), repr(hover)], env=env, cwd=REPO)
    try:
        sim.run()
    finally:
        sock.close()
        _stop(responder)
    if sim.stats.lockstep_steps == 0:
        raise RuntimeError("no lockstep with the responder")
    return sim.stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case-seconds", type=float, default=160.0, help="simulated seconds of case 2 at speed 0")
    ap.add_argument("--realtime-seconds", type=float, default=60.0, help="simulated seconds at --speed 1")
    ap.add_argument("--repeat", type=int, default=3,
                    help="flights of the speed-0 case (the figures of the median one; the spread is printed)")
    args = ap.parse_args([] if argv is None else argv)  # benchmarks.__main__ calls main() with its own argv

    n = args.case_seconds
    runs = [fly_pair(n, speed=0.0) for _ in range(max(1, args.repeat))]
    runs.sort(key=lambda r: r[0]["real_time_factor"])
    sim, apst, wall = runs[len(runs) // 2]
    print(f"sil_realtime_factor: {sim['real_time_factor']:.1f} x")
    factors = [r[0]["real_time_factor"] for r in runs]
    print(f"sil_realtime_factor_runs: {len(runs)} count")
    print(f"sil_realtime_factor_min: {min(factors):.1f} x")
    print(f"sil_realtime_factor_max: {max(factors):.1f} x")
    print(f"sil_case2_{n:g}s_wall: {sim['wall_s']:.2f} s")
    print(f"sil_case2_{n:g}s_wall_max: {max(r[0]['wall_s'] for r in runs):.2f} s")
    print(f"sil_case2_{n:g}s_wall_with_startup: {wall:.2f} s")
    for k, v in exchange_split(sim, apst).items():
        print(f"sil_exchange_{k}: {v:.1f} us")
    print(f"sil_resends_speed0: {sim['resends']} count")
    sys.stdout.flush()

    tel = telemetry_on(n, max(1, args.repeat))
    if tel is None:
        print("# sil_realtime_factor_telemetry_on: not measured (no Zenoh router)")
    else:
        (sim, apst, _), samples, factors = tel
        print(f"sil_realtime_factor_telemetry_on: {sim['real_time_factor']:.1f} x")
        print(f"sil_realtime_factor_telemetry_on_min: {min(factors):.1f} x")
        print(f"sil_realtime_factor_telemetry_on_max: {max(factors):.1f} x")
        print(f"sil_exchange_telemetry_on: {sim['exchange_us']:.1f} us")
        print(f"sil_exchange_telemetry_on_ap_after_answer: {exchange_split(sim, apst)['ap_after_answer']:.1f} us")
        print(f"sil_telemetry_on_samples_recorded: {samples} count")
    sys.stdout.flush()

    sim, apst, _ = fly_pair(n, speed=0.0, sim_args=())
    print(f"sil_realtime_factor_one_datagram_per_message: {sim['real_time_factor']:.1f} x")
    print(f"sil_exchange_one_datagram_per_message: {sim['exchange_us']:.1f} us")
    sys.stdout.flush()

    t = args.realtime_seconds
    sim, apst, _ = fly_pair(t, speed=1.0, trajectory="hover", timeout_s=t + 120.0)
    e, j = sim["period_err_s"], sim["jitter_s"]
    print(f"sil_speed1_{t:g}s_period_error_median: {e['p50'] * 1e3:.4f} ms")
    print(f"sil_speed1_{t:g}s_period_error_p99: {e['p99'] * 1e3:.3f} ms")
    print(f"sil_speed1_{t:g}s_period_error_max: {e['max'] * 1e3:.3f} ms")
    print(f"sil_speed1_{t:g}s_wakeup_late_median: {j['p50'] * 1e3:.4f} ms")
    aj = apst.get("arrival_jitter_ms", {})
    if aj:
        print(f"sil_speed1_{t:g}s_autopilot_arrival_jitter_median: {aj['p50']:.3f} ms")
        print(f"sil_speed1_{t:g}s_autopilot_arrival_jitter_p99: {aj['p99']:.3f} ms")
    print(f"sil_speed1_{t:g}s_drift_max: {sim['drift_max_s'] * 1e3:.3f} ms")
    print(f"sil_speed1_{t:g}s_realtime_factor: {sim['real_time_factor']:.4f} x")
    print(f"sil_speed1_{t:g}s_pace_slips: {sim['pace_slips']} count")
    sys.stdout.flush()

    st = sim_only(20.0)
    per = st.per_step_us()
    print(f"sil_sim_only_exchange: {st.wall_s / st.steps * 1e6:.1f} us")
    for k in ("physics", "sensors", "encode", "send", "wait", "decode"):
        print(f"sil_sim_only_{k}: {per[k]:.1f} us")
    print(f"sil_sim_only_realtime_factor: {st.real_time_factor:.1f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
