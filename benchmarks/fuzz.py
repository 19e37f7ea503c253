"""The fuzz soak (issue 10): hostile input to running processes on every surface, then a bit-identical flight.

Surfaces (each ``--messages`` inputs, default 10^5, and at most ``--max-seconds`` wall seconds):

- ``gcs``, ``api``: every message the vehicle handles (tests/fuzz_support.py generators: NaN, ±inf, ±3.4e38,
  full integer ranges, out-of-range enums, target ids {0, own, other}, per-MAV_CMD values) to the autopilot's
  GCS and API links, a simulator flying it (``ground`` scenario, ``--speed 1``);
- ``mission``: MISSION_* messages and well-formed uploads with hostile items, to the same autopilot;
- ``hil_autopilot``: as a fake simulator, HIL sets (hostile fields, mutated frames, junk) to an autopilot alone;
- ``hil_simulator``: as a fake autopilot, mutated and hostile answers to a simulator alone;
- ``zenoh``: ``get`` of the ``params``/``status`` queryables (odd selectors, payloads, wildcards) and puts, through
  a router of our own on a free port (tcp/127.0.0.1, scouting off), to the autopilot;
- ``param_files``: hostile parameter files loaded by a running autopilot (MAV_CMD_PREFLIGHT_STORAGE read);
- ``mission_files``: hostile ``.plan`` / WPL documents through ``read_mission_file`` (in process: no vehicle
  process reads mission files).

A crash is: the process died, stopped answering (no reply to a probe within ``PROBE_TIMEOUT_S``: TIMESYNC on the
GCS links, a valid set on HIL, a ``status`` get on Zenoh), or printed ``Traceback`` on stderr; for mission files
an exception other than MissionFileError. Printed per surface: ``fuzz_<surface>_messages: N count`` and
``fuzz_<surface>_crashes: N count``. Afterwards case 2 is flown in bench mode and compared with the offline loop
sample for sample: ``fuzz_equivalence_after: 1 bool``.

Every random input comes from one seeded ``numpy.random.Generator`` (``--seed``). Everything binds and sends on
127.0.0.1; every process started here is stopped by its pid. The generators are the suite's
(``tests/fuzz_support.py``, put on ``sys.path`` here) so that the soak and the property tests send the same
kinds of input.

Run: ``python -m benchmarks fuzz`` (not part of plain ``make bench``: it takes minutes) or
``python -m benchmarks.fuzz [--messages N] [--max-seconds S] [--surfaces gcs,api,...]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))

import fuzz_support as FS  # noqa: E402 - the suite's generators (module doc)

from quadsil_common.mav import mavlink as M  # noqa: E402
from quadsil_common.mav import new_codec  # noqa: E402

LOCALHOST = "127.0.0.1"
PROBE_EVERY = 100  # inputs between two liveness probes (also paces the sender to what the receiver takes)
PROBE_TIMEOUT_S = 5.0
START_S = 120.0  # a process's start-up on a loaded 2-core machine (numba cache loads, Zenoh session)
SURFACES = ("gcs", "api", "mission", "hil_autopilot", "hil_simulator", "zenoh", "param_files", "mission_files")
GCS_IDS = (255, M.MAV_COMP_ID_MISSIONPLANNER)
SIM_IDS = (1, M.MAV_COMP_ID_IMU)
AP_IDS = (1, M.MAV_COMP_ID_AUTOPILOT1)
# PREFLIGHT_REBOOT_SHUTDOWN p1 = 2 would stop the process on purpose: not a crash, and not what a soak measures
_NO_SHUTDOWN = (M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN,)


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind((LOCALHOST, 0))
        return s.getsockname()[1]


class Proc:
    """A process of ours with its stderr in a file; stopped by pid."""

    def __init__(self, name: str, args: list[str], log_dir: Path) -> None:
        self.name = name
        self.log = log_dir / f"{name}.log"
        env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
        with open(self.log, "w") as err:
            self.p = subprocess.Popen([sys.executable, "-m", *args], cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                                      stderr=err)

    def alive(self) -> bool:
        return self.p.poll() is None

    def tracebacks(self) -> int:
        return self.log.read_text(errors="replace").count("Traceback")

    def pack_failures(self) -> int:
        """Messages the autopilot's outbox could not pack (a stored value its field cannot carry): reported."""
        return self.log.read_text(errors="replace").count("autopilot: cannot pack")

    def stop(self) -> None:
        if self.p.poll() is not None:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.p.pid, signal.SIGTERM)
        try:
            self.p.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            os.kill(self.p.pid, signal.SIGKILL)
            self.p.wait(timeout=10.0)


class Udp:
    """A loopback UDP end with a MAVLink codec of ``ids``."""

    def __init__(self, ids, port: int = 0) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind((LOCALHOST, port))
        self.codec = new_codec(*ids)
        self.rx = new_codec(255, 0)

    def send(self, data: bytes, dest) -> None:
        with contextlib.suppress(ConnectionRefusedError):
            self.sock.sendto(data, dest)

    def wait_for(self, pred, timeout_s: float = PROBE_TIMEOUT_S):
        """The first decoded message with ``pred(msg, addr)`` true, or None after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            self.sock.settimeout(min(left, 0.2))
            try:
                data, addr = self.sock.recvfrom(65535)
            except (TimeoutError, BlockingIOError, ConnectionRefusedError):
                continue
            self.rx.buf, self.rx.buf_index = bytearray(), 0
            try:
                msgs = self.rx.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - not ours to judge here
                continue
            for m in msgs:
                if m.get_type() != "BAD_DATA" and pred(m, addr):
                    return m, addr

    def ask(self, data: bytes, dest, pred, resend_s: float = 0.1, timeout_s: float = PROBE_TIMEOUT_S):
        """Send ``data`` and wait for a reply with ``pred``, re-sending every ``resend_s`` (as the simulator
        re-sends a set whose answer is late): a datagram dropped in a burst is not a hang."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self.send(data, dest)
            got = self.wait_for(pred, min(resend_s, max(deadline - time.monotonic(), 0.001)))
            if got is not None:
                return got
        return None

    def drain(self) -> None:
        self.sock.setblocking(False)
        with contextlib.suppress(BlockingIOError, ConnectionRefusedError):
            while True:
                self.sock.recv(65535)
        self.sock.setblocking(True)

    def close(self) -> None:
        self.sock.close()


class Result:
    def __init__(self, surface: str) -> None:
        self.surface, self.messages, self.crashes, self.notes = surface, 0, 0, []
        self.t0, self.wall_s = time.monotonic(), 0.0  # from the first input to the last
        self.started = False

    def crash(self, why: str) -> None:
        self.crashes += 1
        if len(self.notes) < 5:
            self.notes.append(why)


def _bounded(args, res: Result):
    """Yield input indexes until --messages or --max-seconds is reached."""
    res.t0 = time.monotonic()
    t_end = res.t0 + args.max_seconds
    while res.messages < args.messages and time.monotonic() < t_end:
        yield res.messages
        res.wall_s = time.monotonic() - res.t0
    if res.messages < args.messages:
        res.notes.append(f"stopped at --max-seconds {args.max_seconds:g} after {res.messages} inputs")


# --- GCS / API / mission: a vehicle with a simulator ----------------------------------------------------------

def start_vehicle(log_dir: Path, extra=(), sim=True, name="v"):
    ports = {k: free_port() for k in ("hil", "gcs", "gcs_remote", "api", "api_remote")}
    procs = []
    if sim:
        procs.append(Proc(f"{name}_sim", ["simulator", "--scenario", "ground", "--speed", "1", "--hil-port",
                                          str(ports["hil"]), "--telemetry-rate", "0", "--timeout", "30"], log_dir))
    procs.append(Proc(f"{name}_ap", ["autopilot", "--hil-port", str(ports["hil"]), "--gcs-port", str(ports["gcs"]),
                                     "--gcs-remote", str(ports["gcs_remote"]), "--api-port", str(ports["api"]),
                                     "--api-remote", str(ports["api_remote"]), *extra], log_dir))
    return ports, procs


def _probe_timesync(end: Udp, dest, token: int) -> bool:
    probe = M.MAVLink_timesync_message(0, token).pack(end.codec)
    return end.ask(probe, dest, lambda m, a: m.get_type() == "TIMESYNC" and m.ts1 == token, 0.5) is not None


def _gcs_input(rng, surface: str, names: list[bytes]):
    if surface == "mission":
        return _mission_input(rng)
    r = rng.random()
    if r < 0.4:
        return FS.random_command(rng, exclude=_NO_SHUTDOWN)
    name = FS.HANDLED[rng.integers(len(FS.HANDLED))]
    m = FS.random_message(rng, name)
    if name in ("PARAM_SET", "PARAM_REQUEST_READ") and rng.random() < 0.6:
        m.param_id = names[rng.integers(len(names))]
        m.target_system, m.target_component = 1, 1
    if m.get_type() == "COMMAND_LONG" and m.command in _NO_SHUTDOWN:
        m.command = M.MAV_CMD_NAV_LOITER_UNLIM
    return m


def _mission_input(rng):
    kinds = [n for n in FS.HANDLED if n.startswith("MISSION_")]
    if rng.random() < 0.5:
        m = FS.random_message(rng, kinds[rng.integers(len(kinds))])
        if rng.random() < 0.7:
            m.target_system, m.target_component = 1, int(rng.choice([0, 1]))
        if hasattr(m, "mission_type") and rng.random() < 0.7:
            m.mission_type = int(rng.choice([0, 1, 2, 255]))
        if hasattr(m, "seq") and rng.random() < 0.7:
            m.seq = int(rng.integers(0, 8))
        if m.get_type() == "MISSION_COUNT" and rng.random() < 0.8:
            m.count = int(rng.integers(0, 8))
        return m
    m = FS.random_message(rng, "MISSION_ITEM_INT")
    m.target_system, m.target_component, m.seq = 1, 1, int(rng.integers(0, 8))
    m.mission_type = int(rng.choice([0, 1, 2]))
    m.command = int(rng.choice([16, 21, 22, 177, 178, 5001, 5003, 5100, 20]))
    m.frame = int(rng.choice([0, 2, 3, 5, 6, 10, 1]))
    return m


def soak_gcs_links(args, log_dir: Path) -> list[Result]:
    """gcs, api and mission surfaces against one vehicle (autopilot + simulator)."""
    from autopilot.params import default_table

    names = [d.name.encode() for d in default_table().decls]
    ports, procs = start_vehicle(log_dir, name="gcs")
    results = []
    try:
        for surface in ("gcs", "api", "mission"):
            if surface not in args.surfaces:
                continue
            res = Result(surface)
            results.append(res)
            link = "api" if surface == "api" else "gcs"
            end = Udp(GCS_IDS, ports[f"{link}_remote"])
            dest = (LOCALHOST, ports[link])
            hb = end.wait_for(lambda m, a: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1, START_S)
            if hb is None:
                res.crash("no HEARTBEAT at start")
                end.close()
                continue
            rng = np.random.default_rng([args.seed, SURFACES.index(surface)])
            token = 1
            for i in _bounded(args, res):
                end.send(_gcs_input(rng, surface, names).pack(end.codec), dest)
                res.messages += 1
                if i % PROBE_EVERY == PROBE_EVERY - 1:
                    token += 1
                    if not _probe_timesync(end, dest, token):
                        res.crash(f"no TIMESYNC answer after {res.messages} inputs")
                        break
                    end.drain()
            if not any(p.alive() for p in procs):
                res.crash("a process died")
            end.close()
    finally:
        for p in procs:
            p.stop()
    died = [p.name for p in procs if p.p.returncode not in (0, -signal.SIGTERM)]
    tracebacks = sum(p.tracebacks() for p in procs)
    packs = sum(p.pack_failures() for p in procs)
    for res in results:
        if died:
            res.crash(f"exit code of {died}")
        if tracebacks:
            res.crash(f"{tracebacks} tracebacks on stderr")
        if packs:
            res.notes.append(f"{packs} kinds of message could not be packed (autopilot stderr 'cannot pack')")
    return results


# --- HIL, both directions ------------------------------------------------------------------------------------

def _hil_set(codec, t_usec: int, rng=None) -> bytes:
    """A valid HIL_SENSOR + ODOMETRY datagram at ``t_usec`` (hovering at 1 m), or with hostile fields."""
    if rng is None:
        s = codec.hil_sensor_encode(t_usec, 0, 0, -9.81, 0, 0, 0, 0.2, 0, 0.4, 1013, 0, 0, 20, 0x1FFF, 0)
        o = codec.odometry_encode(t_usec, 1, 1, 0, 0, -1, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, [math.nan] * 21,
                                  [math.nan] * 21, 0, 0, 100)
    else:
        s = FS.random_message(rng, "HIL_SENSOR")
        o = FS.random_message(rng, "ODOMETRY")
        if rng.random() < 0.7:
            s.time_usec = o.time_usec = t_usec
    return bytes(s.pack(codec)) + bytes(o.pack(codec))


def _mutate(rng, data: bytes) -> bytes:
    b = bytearray(data)
    for _ in range(int(rng.integers(1, 4))):
        op = rng.integers(5)
        if op == 0 and b:
            b[rng.integers(len(b))] ^= 1 << int(rng.integers(8))
        elif op == 1 and b:
            del b[int(rng.integers(len(b))):]
        elif op == 2:
            b += bytes(rng.integers(0, 256, size=int(rng.integers(1, 16)), dtype=np.uint8))
        elif op == 3:
            b.extend(bytes(b))
        elif b:
            b[rng.integers(len(b))] = int(rng.integers(256))
    return bytes(b)


def soak_hil_autopilot(args, log_dir: Path) -> Result:
    """As the simulator: hostile HIL datagrams to an autopilot alone; a valid set must be answered."""
    res = Result("hil_autopilot")
    ports, procs = start_vehicle(log_dir, sim=False, name="hilap")
    sim = Udp(SIM_IDS, ports["hil"])
    codec = sim.codec
    rng = np.random.default_rng([args.seed, SURFACES.index("hil_autopilot")])
    try:
        hb = sim.wait_for(lambda m, a: m.get_srcSystem() == 1, START_S)
        if hb is None:
            res.crash("the autopilot never sent to its simulator")
            return res
        ap_addr = hb[1]
        t = 0
        kinds = ["HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "ODOMETRY", "HEARTBEAT"]
        for i in _bounded(args, res):
            r = rng.random()
            if r < 0.35:
                data = _hil_set(codec, max(0, t + int(rng.integers(-5, 5)) * 4000), rng)
            elif r < 0.7:
                data = _mutate(rng, _hil_set(codec, t, rng if rng.random() < 0.5 else None))
            elif r < 0.85:
                data = bytes(FS.random_message(rng, kinds[rng.integers(len(kinds))]).pack(codec))
            else:
                data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 300)), dtype=np.uint8))
            sim.send(data, ap_addr)
            res.messages += 1
            if i % PROBE_EVERY == PROBE_EVERY - 1:
                t += 4000 * 1000  # a new set, later than the fuzzed ones around t
                got = sim.ask(_hil_set(codec, t), ap_addr,
                              lambda m, a, t=t: m.get_type() == "HIL_ACTUATOR_CONTROLS" and m.time_usec == t)
                if got is None:
                    res.crash(f"no answer to a valid set after {res.messages} inputs")
                    break
                sim.drain()
    finally:
        sim.close()
        for p in procs:
            p.stop()
    _judge(res, procs)
    return res


def soak_hil_simulator(args, log_dir: Path) -> Result:
    """As the autopilot: hostile answers to a simulator alone; a valid answer must bring the next set."""
    res = Result("hil_simulator")
    port = free_port()
    sim = Proc("hilsim", ["simulator", "--scenario", "ground", "--speed", "0", "--hil-port", str(port),
                          "--telemetry-rate", "0", "--timeout", "30"], log_dir)
    ap = Udp(AP_IDS)
    codec = ap.codec
    dest = (LOCALHOST, port)
    rng = np.random.default_rng([args.seed, SURFACES.index("hil_simulator")])
    try:
        t_end = time.monotonic() + START_S
        got = None
        while got is None and time.monotonic() < t_end and sim.alive():
            ap.send(codec.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(codec), dest)
            got = ap.wait_for(lambda m, a: m.get_type() == "HIL_SENSOR", 1.0)
        if got is None:
            res.crash("the simulator never sent a set")
            return res
        t = got[0].time_usec
        kinds = ["HIL_ACTUATOR_CONTROLS", "HEARTBEAT", "COMMAND_LONG"]
        for i in _bounded(args, res):
            r = rng.random()
            if r < 0.4:
                m = FS.random_message(rng, "HIL_ACTUATOR_CONTROLS")
                if rng.random() < 0.5:
                    m.time_usec = t
                data = bytes(m.pack(codec))
            elif r < 0.75:
                ok = codec.hil_actuator_controls_encode(t, [float(rng.random())] * 4 + [0.0] * 12, 129, 0)
                data = _mutate(rng, bytes(ok.pack(codec)))
            elif r < 0.9:
                other = new_codec(int(rng.integers(256)), int(rng.integers(256)))
                data = bytes(FS.random_message(rng, kinds[rng.integers(len(kinds))]).pack(other))
            else:
                data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8))
            ap.send(data, dest)
            res.messages += 1
            if i % PROBE_EVERY == PROBE_EVERY - 1:
                # the lockstep's answer (disarmed: zero motors, so the ground plant stays put)
                answer = codec.hil_actuator_controls_encode(t, [0.0] * 16, 0, 0).pack(codec)
                got = ap.ask(answer, dest, lambda m, a, t=t: m.get_type() == "HIL_SENSOR" and m.time_usec > t)
                if got is None:
                    res.crash(f"no next set after a valid answer, {res.messages} inputs")
                    break
                t = got[0].time_usec
                ap.drain()
    finally:
        ap.close()
        sim.stop()
    _judge(res, [sim])
    return res


def _judge(res: Result, procs) -> None:
    for p in procs:
        if p.p.returncode not in (0, -signal.SIGTERM):
            res.crash(f"{p.name} exit code {p.p.returncode}")
        n = p.tracebacks()
        if n:
            res.crash(f"{p.name}: {n} tracebacks on stderr")


# --- Zenoh queryables ----------------------------------------------------------------------------------------

def soak_zenoh(args, log_dir: Path) -> Result:
    import zenoh

    from quadsil.zenoh_router import start_router
    from quadsil_common.zenoh_config import client_config

    res = Result("zenoh")
    port = free_port(socket.SOCK_STREAM)
    router = start_router(port, reuse=False)
    ports, procs = start_vehicle(log_dir, extra=("--zenoh", router.endpoint), name="zenoh")
    session = None
    rng = np.random.default_rng([args.seed, SURFACES.index("zenoh")])
    try:
        session = zenoh.open(client_config([router.endpoint], open_timeout_ms=10000))

        def status_ok(timeout_s=PROBE_TIMEOUT_S) -> bool:
            replies = list(session.get("quadsil/1/status", timeout=timeout_s))
            return any(r.ok is not None for r in replies)

        t_end = time.monotonic() + START_S
        while not status_ok(1.0):
            if time.monotonic() > t_end or not all(p.alive() for p in procs):
                res.crash("the status queryable never answered")
                return res
        keys = ["quadsil/1/params", "quadsil/1/status", "quadsil/*/params", "quadsil/**", "quadsil/1/*",
                "quadsil/0/status", "quadsil/1/params/x", "quadsil/$*/status"]
        pending = []
        for i in _bounded(args, res):
            key = keys[rng.integers(len(keys))]
            params = ""
            if rng.random() < 0.3:
                text = "".join(chr(int(c)) for c in rng.integers(33, 127, size=int(rng.integers(1, 20))))
                params = "?" + text.replace("#", "_").replace("?", "_")  # odd selector parameters
            payload = bytes(rng.integers(0, 256, size=int(rng.integers(0, 64)), dtype=np.uint8))
            try:
                if rng.random() < 0.15:
                    session.put(key.replace("*", "x").replace("$", ""), payload)
                else:
                    pending.append(session.get(key + params, payload=payload if rng.random() < 0.5 else None,
                                               timeout=2.0))
            except zenoh.ZError:
                pass  # a selector zenoh itself refuses: our input, not the vehicle's problem
            res.messages += 1
            if i % PROBE_EVERY == PROBE_EVERY - 1:
                for h in pending:
                    with contextlib.suppress(zenoh.ZError):
                        list(h)
                pending.clear()
                if not status_ok():
                    res.crash(f"status not answered after {res.messages} inputs")
                    break
    finally:
        if session is not None:
            session.close()
        for p in procs:
            p.stop()
        router.close()
    _judge(res, procs)
    return res


# --- files ---------------------------------------------------------------------------------------------------

def _param_file_text(rng, names: list[str]) -> bytes:
    lines = []
    for _ in range(int(rng.integers(1, 12))):
        r = rng.random()
        if r < 0.6:
            v = FS.random_float(rng, 64) if rng.random() < 0.7 else float(rng.integers(-(2**40), 2**40))
            lines.append(f"{names[rng.integers(len(names))]} {v!r}".encode())
        elif r < 0.8:
            lines.append(f"1\t1\t{names[rng.integers(len(names))]}\t{FS.random_float(rng)!r}\t9".encode())
        else:
            lines.append(bytes(rng.integers(0, 256, size=int(rng.integers(0, 40)), dtype=np.uint8)))
    return b"\n".join(lines)


def soak_param_files(args, log_dir: Path) -> Result:
    """Hostile parameter files loaded by a running autopilot (PREFLIGHT_STORAGE read, disarmed)."""
    from autopilot.params import default_table

    res = Result("param_files")
    names = [d.name for d in default_table().decls]
    pfile = log_dir / "fuzz.params"
    pfile.write_text("")
    ports, procs = start_vehicle(log_dir, extra=("--params", str(pfile)), sim=False, name="pfile")
    end = Udp(GCS_IDS, ports["gcs_remote"])
    dest = (LOCALHOST, ports["gcs"])
    rng = np.random.default_rng([args.seed, SURFACES.index("param_files")])
    try:
        if end.wait_for(lambda m, a: m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1, START_S) is None:
            res.crash("no HEARTBEAT at start")
            return res
        for _ in _bounded(args, res):
            tmp = pfile.with_suffix(".tmp")
            tmp.write_bytes(_param_file_text(rng, names))
            os.replace(tmp, pfile)
            cmd = M.MAVLink_command_long_message(1, 1, M.MAV_CMD_PREFLIGHT_STORAGE, 0, 0, 0, 0, 0, 0, 0, 0)
            end.send(cmd.pack(end.codec), dest)
            res.messages += 1
            ack = end.wait_for(lambda m, a: m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_PREFLIGHT_STORAGE)
            if ack is None:
                res.crash(f"no ACK to a parameter load after {res.messages} files")
                break
    finally:
        end.close()
        for p in procs:
            p.stop()
    _judge(res, procs)
    return res


def soak_mission_files(args, log_dir: Path) -> Result:
    """Hostile .plan / WPL documents through read_mission_file (in process)."""
    from autopilot.mission import files as F
    from autopilot.mission.plan import plan_id

    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)

    res = Result("mission_files")
    rng = np.random.default_rng([args.seed, SURFACES.index("mission_files")])
    path = log_dir / "fuzz.plan"
    leaves = [None, True, 0, -1, 2**40, 1e308, -3.4e38, "x", "", [], {}, 47.39, 8.54, 16, 3, float("nan")]

    def value(depth=0):
        r = rng.random()
        if depth > 3 or r < 0.5:
            v = leaves[rng.integers(len(leaves))]
            return 0.0 if isinstance(v, float) and math.isnan(v) else v
        if r < 0.75:
            return [value(depth + 1) for _ in range(int(rng.integers(0, 8)))]
        return {str(rng.integers(5)): value(depth + 1) for _ in range(int(rng.integers(0, 4)))}

    def item():
        return {"type": "SimpleItem" if rng.random() < 0.9 else value(), "command": value(), "frame": value(),
                "params": [value() for _ in range(7)] if rng.random() < 0.8 else value(), "doJumpId": value()}

    for _ in _bounded(args, res):
        r = rng.random()
        if r < 0.6:
            doc = {"fileType": "Plan", "mission": {"items": [item() for _ in range(int(rng.integers(0, 5)))],
                                                   "plannedHomePosition": value()},
                   "geoFence": {"polygons": [{"polygon": value()}], "circles": [{"circle": value()}],
                                "breachReturn": value()} if rng.random() < 0.5 else value(),
                   "rallyPoints": {"points": value()}}
            data = _mutate(rng, json.dumps(doc).encode()) if rng.random() < 0.2 else json.dumps(doc).encode()
        elif r < 0.85:
            rows = ["\t".join(str(FS.random_float(rng)) if rng.random() < 0.5 else str(rng.integers(-5, 300))
                              for _ in range(int(rng.integers(10, 14)))) for _ in range(int(rng.integers(0, 5)))]
            data = "\n".join(["QGC WPL 110", *rows]).encode()
        else:
            data = bytes(rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8))
        path.write_bytes(data)
        res.messages += 1
        try:
            plan = F.read_mission_file(path)
            for items in (plan.mission, plan.fence, plan.rally):  # what an upload of the plan does with it
                plan_id(items)
                for it in items:
                    it.to_message(1, 1).pack(mav)
        except F.MissionFileError:
            pass
        except Exception as e:  # noqa: BLE001 - exactly what this surface counts
            res.crash(f"{type(e).__name__}: {e}"[:200])
    return res


# --- afterwards: case 2, bit for bit -------------------------------------------------------------------------

def equivalence_after(log_dir: Path, seconds: float) -> bool:
    """Case 2 in bench mode (the pair, --speed 0, from t = 0) equals quadsil_lab's closed loop sample for sample:
    the measured position and attitude, the rotor speeds and the applied voltages of every control step."""
    from quadsil_lab.closed_loop import measurement_of, plant_param, run_case
    from simulator.scenario import Plant, load_scenario

    rec = log_dir / "case2.npz"
    hil = free_port()
    sim = Proc("eq_sim", ["simulator", "--scenario", "paper", "--seed", "0", "--speed", "0", "--hil-port", str(hil),
                          "--telemetry-rate", "0", "--timeout", "30", "--hold-start", "--batch-set",
                          "--duration", f"{seconds:g}", "--record", str(rec)], log_dir)
    ap = Proc("eq_ap", ["autopilot", "--hil-port", str(hil), "--trajectory", "case2", "--auto-arm",
                        "--controller", "adaptive", "--preset", "default", "--gcs-port", str(free_port()),
                        "--gcs-remote", str(free_port()), "--api-port", str(free_port()),
                        "--api-remote", str(free_port())], log_dir)
    try:
        rc = sim.p.wait(timeout=max(300.0, 4 * seconds))
    except subprocess.TimeoutExpired:
        rc = "timeout"
    finally:
        sim.stop()
        ap.stop()
    if rc != 0 or not rec.exists():
        print(f"# equivalence: simulator exit {rc}", flush=True)
        return False
    r = np.load(rec)
    x = r["x"]
    off = run_case("case2", "adaptive", "default", "paper", duration_s=seconds, seed=0, log_every=1).log
    if len(x) != len(off["p"]):
        return False
    meas = [measurement_of(xk) for xk in x]
    v_max = plant_param(Plant(load_scenario("paper")), "v_max")
    pairs = ((np.array([m.p_ned_m for m in meas]), off["p"]), (np.array([m.euler_rad for m in meas]), off["euler"]),
             (x[:, 13:17], off["rotor_rad_s"]), (r["motor_cmd_01"] * v_max, off["volts"]))
    return all(np.array_equal(a, b) for a, b in pairs)


RUNNERS = {
    "hil_autopilot": soak_hil_autopilot,
    "hil_simulator": soak_hil_simulator,
    "zenoh": soak_zenoh,
    "param_files": soak_param_files,
    "mission_files": soak_mission_files,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=100_000, help="inputs per surface (default 10^5)")
    ap.add_argument("--max-seconds", type=float, default=600.0, help="wall-time bound per surface")
    ap.add_argument("--surfaces", default=",".join(SURFACES), help=f"comma-separated subset of {SURFACES}")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--case-seconds", type=float, default=160.0, help="simulated seconds of the case 2 check")
    args = ap.parse_args([] if argv is None else argv)
    args.surfaces = [s for s in args.surfaces.split(",") if s]
    unknown = set(args.surfaces) - set(SURFACES)
    if unknown or args.messages < 1 or args.max_seconds <= 0:
        ap.error(f"unknown surfaces {sorted(unknown)}" if unknown else "--messages and --max-seconds must be > 0")
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-m", "quadsil.jit_warm"], cwd=REPO, check=False)  # no compile in a probe
    with tempfile.TemporaryDirectory(prefix="quadsil-fuzz-") as tmp:
        log_dir = Path(tmp)
        results: list[Result] = []
        jobs = [n for n in SURFACES if n in RUNNERS and n in args.surfaces]
        links = bool({"gcs", "api", "mission"} & set(args.surfaces))
        # a bar with ETA per surface, on a terminal only (stdout carries the `name: value unit` lines)
        with tqdm(total=len(jobs) + links, unit="surface", file=sys.stderr, disable=not sys.stderr.isatty()) as bar:
            if links:
                bar.set_description("gcs/api/mission links")
                results += soak_gcs_links(args, log_dir)
                bar.update()
            for name in jobs:
                bar.set_description(name)
                results.append(RUNNERS[name](args, log_dir))
                bar.update()
        for res in sorted(results, key=lambda r: SURFACES.index(r.surface)):
            print(f"fuzz_{res.surface}_messages: {res.messages} count")
            print(f"fuzz_{res.surface}_crashes: {res.crashes} count")
            print(f"fuzz_{res.surface}_rate: {res.messages / max(res.wall_s, 1e-9):.0f} 1/s")
            for note in res.notes:
                print(f"# {res.surface}: {note}")
        sys.stdout.flush()
        same = False
        if args.case_seconds > 0:  # 0: skip the flight (quick runs)
            same = equivalence_after(log_dir, args.case_seconds)
            print(f"fuzz_equivalence_after: {int(same)} bool")
        print(f"fuzz_wall: {time.monotonic() - t0:.0f} s")
        sys.stdout.flush()
        bad = [r for r in results if r.crashes]
        if bad:  # the first traceback of each log, for the report
            for p in sorted(log_dir.glob("*.log")):
                text = p.read_text(errors="replace")
                if "Traceback" in text:
                    i = text.index("Traceback")
                    print(f"# {p.name}: {text[max(0, i - 200):i + 1500]}")
    return 0 if not bad and (same or args.case_seconds <= 0) else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
