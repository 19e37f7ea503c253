"""SIL link benchmark: the simulator's lockstep loop against a minimal responder process (no autopilot yet).

The simulator runs in this process (so its phase timers can be read); the responder is a separate process that
answers every HIL_SENSOR at once with a hover command, as the cheapest possible autopilot. Prints one
``name: value unit`` line per figure:

- µs per exchange on the simulator side, split into physics (plant.advance + truth), sensors, encoding,
  socket send, and socket wait (round trip through the responder, decode included);
- real-time factor at ``--speed 0``;
- at ``--speed 1``: wake-up lateness of the paced loop (jitter) and the real-time factor.

Run: ``python -m benchmarks.sil [--seconds S]``.
"""

from __future__ import annotations

import argparse
import copy
import os
import socket
import subprocess
import sys
import textwrap

import numpy as np

from quadsil_common.ports import LOCALHOST
from simulator.hil import HilConfig, HilSimulator, open_hil_socket
from simulator.scenario import Plant, load_scenario
from simulator.sensors import SensorModel, sensor_rng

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


def run(seconds_sim: float, speed: float, control_rate_hz: float = 250.0, scenario: str = "paper",
        batch_set: bool = False):
    """One lockstep run against the responder; returns the simulator's HilStats."""
    sc = load_scenario(scenario)
    plant = Plant(sc)
    warm = copy.deepcopy(plant)  # JIT compile / cache load outside the measurement
    warm.advance(np.zeros(4), 1.0 / control_rate_hz)
    warm.truth()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind((LOCALHOST, 0))
        port = probe.getsockname()[1]
    sock = open_hil_socket(port)
    cfg = HilConfig(
        sysid=1, control_rate_hz=control_rate_hz, speed=speed, duration_s=seconds_sim, batch_set=batch_set
    )
    sim = HilSimulator(plant, SensorModel(sensor_rng(sc.seed)), sock, cfg, log=lambda _line: None)
    hover = sc.vehicle.hover_motor_cmd()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    responder = subprocess.Popen([sys.executable, "-c", RESPONDER, str(port), repr(hover)], env=env)
    try:
        status = sim.run()
    finally:
        sock.close()
        responder.terminate()
        responder.wait(timeout=5.0)
    if sim.stats.lockstep_steps == 0:
        raise RuntimeError(f"no lockstep with the responder ({status.name})")
    return sim.stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds at --speed 0")
    ap.add_argument("--realtime-seconds", type=float, default=5.0, help="seconds at --speed 1")
    args = ap.parse_args([] if argv is None else argv)  # benchmarks.__main__ calls main() with its own argv

    st = run(args.seconds, speed=0.0)
    per = st.per_step_us()
    exchange_us = st.wall_s / st.steps * 1e6
    print(f"sil_sim_exchange: {exchange_us:.1f} us")
    print(f"sil_sim_physics: {per['physics']:.1f} us")
    print(f"sil_sim_sensors: {per['sensors']:.1f} us")
    print(f"sil_sim_encoding: {per['encode']:.1f} us")
    print(f"sil_sim_socket_send: {per['send']:.1f} us")
    print(f"sil_sim_socket_wait: {per['wait']:.1f} us")
    print(f"sil_sim_realtime_factor_speed0: {st.real_time_factor:.1f} x")
    print(f"sil_sim_resends_speed0: {st.resends} count")

    st = run(args.seconds, speed=0.0, batch_set=True)
    print(f"sil_sim_exchange_batched: {st.wall_s / st.steps * 1e6:.1f} us")
    print(f"sil_sim_socket_send_batched: {st.per_step_us()['send']:.1f} us")

    st = run(args.realtime_seconds, speed=1.0)
    j = st.jitter_s
    print(f"sil_sim_jitter_mean_speed1: {j['mean'] * 1e6:.1f} us")
    print(f"sil_sim_jitter_p99_speed1: {j['p99'] * 1e6:.1f} us")
    print(f"sil_sim_jitter_max_speed1: {j['max'] * 1e6:.1f} us")
    print(f"sil_sim_realtime_factor_speed1: {st.real_time_factor:.4f} x")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
