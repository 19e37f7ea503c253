"""Shared by the fuzz tests and the soak (benchmarks/fuzz.py): hostile MAVLink field values, message builders
from pymavlink's own field tables, and an in-process vehicle on free 127.0.0.1 ports fed through its real links.

Field values cover NaN, ±inf, ±3.4e38 (float32's edge), every integer of a field's wire type, out-of-range
enums and target ids {0, own, other}; commands get per-MAV_CMD parameter values that reach each handler's
branches, mixed with the hostile ones. Generators take a seeded ``numpy.random.Generator`` (the soak) or are
hypothesis strategies (the suite).
"""

from __future__ import annotations

import math
import socket
import time

import numpy as np
from hypothesis import strategies as st

from quadsil_common.mav import mavlink as M
from quadsil_common.mav import new_codec

LOCALHOST = "127.0.0.1"
OWN_SYSID, OWN_COMPID, OTHER_SYSID = 1, M.MAV_COMP_ID_AUTOPILOT1, 2
PERIOD_USEC = 4000
INT32_MAX = 2**31 - 1
F32_MAX = 3.4028234663852886e38

INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}
SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 3.4e38, -3.4e38, 1e10, -1e10, 0.0, -0.0,
                  1.0, -1.0, 1e-45)

# --- what the vehicle handles on its GCS links (autopilot/dispatch.py, services/parameters.py, mission) ------
HANDLED = (
    "HEARTBEAT", "COMMAND_LONG", "COMMAND_INT", "PARAM_REQUEST_LIST", "PARAM_REQUEST_READ", "PARAM_SET",
    "MISSION_COUNT", "MISSION_ITEM_INT", "MISSION_ITEM", "MISSION_REQUEST_LIST", "MISSION_REQUEST_INT",
    "MISSION_REQUEST", "MISSION_ACK", "MISSION_CLEAR_ALL", "MISSION_SET_CURRENT", "MISSION_WRITE_PARTIAL_LIST",
    "SET_MODE", "SET_POSITION_TARGET_LOCAL_NED", "PING", "TIMESYNC", "REQUEST_DATA_STREAM", "SETUP_SIGNING",
)

# Meaningful values per MAV_CMD and param index (1..7): each handler's branches (autopilot/services/commands.py)
_AUTO, _OFFBOARD = 4, 6
COMMAND_VALUES: dict[int, dict[int, tuple[float, ...]]] = {
    M.MAV_CMD_COMPONENT_ARM_DISARM: {1: (0.0, 1.0, 2.0), 2: (0.0, 21196.0, 2989.0, 21196.5)},
    M.MAV_CMD_NAV_TAKEOFF: {4: (0.0, 90.0, 1e9), 7: (2.5, 10.0, 3e6, -1e6)},
    M.MAV_CMD_NAV_LAND: {},
    M.MAV_CMD_NAV_RETURN_TO_LAUNCH: {},
    M.MAV_CMD_NAV_LOITER_UNLIM: {},
    M.MAV_CMD_MISSION_START: {1: (0.0, 1.0, 5.0), 2: (0.0, 3.0)},
    M.MAV_CMD_DO_SET_MODE: {1: (1.0, 129.0, 157.0, 0.0), 2: (1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 99.0),
                            3: (0.0, 2.0, 3.0, 4.0, 5.0, 6.0, 9.0)},
    M.MAV_CMD_DO_CHANGE_SPEED: {1: (0.0, 1.0, 2.0, 3.0, 7.0), 2: (-2.0, -1.0, 0.5, 5.0, 1e6), 3: (-1.0,)},
    M.MAV_CMD_DO_REPOSITION: {1: (-1.0, 2.0), 2: (0.0, 1.0), 4: (90.0, 720.0), 5: (47.397742, 91.0),
                              6: (8.545594, 181.0), 7: (10.0, 488.0, 3e6)},
    M.MAV_CMD_DO_SET_MISSION_CURRENT: {1: (0.0, 1.0, -1.0, 65536.0), 2: (0.0, 1.0)},
    M.MAV_CMD_DO_PAUSE_CONTINUE: {1: (0.0, 1.0, 2.0)},
    M.MAV_CMD_DO_SET_HOME: {1: (0.0, 1.0), 5: (47.397742, 100.0), 6: (8.545594, 200.0), 7: (488.0, 3e6)},
    M.MAV_CMD_GET_HOME_POSITION: {},
    M.MAV_CMD_PREFLIGHT_STORAGE: {1: (0.0, 1.0, 2.0, 3.0)},
    M.MAV_CMD_DO_FLIGHTTERMINATION: {1: (0.0, 1.0)},
    M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN: {1: (0.0, 1.0, 3.0)},  # 2 (shutdown) is sent by the soak's last step
    M.MAV_CMD_SET_MESSAGE_INTERVAL: {1: (33.0, 0.0, 30.0, 2.0**24, 1e10), 2: (-1.0, 0.0, 1e5, 1e10, 1.0)},
    M.MAV_CMD_GET_MESSAGE_INTERVAL: {1: (33.0, 0.0, 2.0**24, 1e10)},
    M.MAV_CMD_REQUEST_MESSAGE: {1: (242.0, 148.0, 24.0, 33.0, 0.0, 1e9, 300.0)},
    M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: {1: (1.0,)},
    M.MAV_CMD_REQUEST_PROTOCOL_VERSION: {1: (1.0,)},
}
UNSUPPORTED_COMMANDS = (0, 1, 183, 511, 65535)
COMMANDS = tuple(COMMAND_VALUES) + UNSUPPORTED_COMMANDS


def _fields(cls) -> list[tuple[str, str, int]]:
    """(name, C type, array length or 0) of a pymavlink message class, in constructor order."""
    lengths = dict(zip(cls.ordered_fieldnames, cls.array_lengths, strict=True))
    return [(n, t, lengths[n]) for n, t in zip(cls.fieldnames, cls.fieldtypes, strict=True)]


def message_class(name: str):
    return getattr(M, f"MAVLink_{name.lower()}_message")


def _enum_values(cls, field: str) -> tuple[int, ...]:
    enum = cls.fieldenums_by_name.get(field)
    return tuple(k for k in M.enums.get(enum, {}) if k >= 0) if enum else ()


# --- hypothesis strategies ----------------------------------------------------------------------------------

def float_st(width: int = 32):
    return st.one_of(st.sampled_from(SPECIAL_FLOATS), st.floats(width=width), st.floats(-1e3, 1e3, width=width))


def _int_st(ctype: str, special: tuple[int, ...] = ()):
    lo, hi = INT_RANGES[ctype]
    edges = tuple(v for v in (lo, hi, 0, 1, hi - 1, INT32_MAX, *special) if lo <= v <= hi)
    return st.one_of(st.sampled_from(edges), st.integers(lo, hi))


def field_st(cls, name: str, ctype: str, length: int):
    if name == "target_system":
        return st.one_of(st.sampled_from([0, OWN_SYSID, OTHER_SYSID]), _int_st(ctype))
    if name == "target_component":
        return st.one_of(st.sampled_from([0, OWN_COMPID, M.MAV_COMP_ID_MISSIONPLANNER]), _int_st(ctype))
    if ctype == "char":
        return st.binary(max_size=length)
    if ctype in ("float", "double"):
        one = float_st(32 if ctype == "float" else 64)
    else:
        one = _int_st(ctype, _enum_values(cls, name))
    if length:
        return st.lists(one, min_size=length, max_size=length)
    return one


def message_st(name: str, **fixed):
    """A ``name`` message with every field hostile unless given in ``fixed`` (a value or a strategy)."""
    cls = message_class(name)
    parts = {}
    for n, t, length in _fields(cls):
        f = fixed.get(n)
        if isinstance(f, st.SearchStrategy):
            parts[n] = f
        else:
            parts[n] = st.just(f) if n in fixed else field_st(cls, n, t, length)
    return st.fixed_dictionaries(parts).map(lambda kw: cls(**kw))


def _param_st(values: tuple[float, ...]):
    return st.one_of(st.sampled_from(values), float_st()) if values else float_st()


@st.composite
def command_st(draw, as_int: bool | None = None):
    """A COMMAND_LONG or COMMAND_INT for one of the supported (or a few unsupported) MAV_CMDs."""
    command = draw(st.sampled_from(COMMANDS))
    known = COMMAND_VALUES.get(command, {})
    p = [draw(_param_st(known.get(i, ()))) for i in range(1, 8)]
    target = draw(st.sampled_from([(OWN_SYSID, OWN_COMPID), (0, 0), (OWN_SYSID, 0), (0, OWN_COMPID),
                                   (OTHER_SYSID, OWN_COMPID), (OWN_SYSID, 42)]))
    if as_int if as_int is not None else draw(st.booleans()):
        def deg_e7(deg_values, i):
            return draw(st.one_of(_int_st("int32_t", (0, INT32_MAX)),
                                  st.sampled_from([int(round(v * 1e7)) for v in deg_values
                                                   if abs(v * 1e7) <= INT32_MAX] or [0]))) if deg_values else \
                draw(_int_st("int32_t", (0, INT32_MAX)))
        return M.MAVLink_command_int_message(
            target[0], target[1], draw(_int_st("uint8_t", (0, 3, 5, 6, 11))), command, 0, 0,
            p[0], p[1], p[2], p[3], deg_e7(known.get(5, ()), 5), deg_e7(known.get(6, ()), 6), p[6])
    return M.MAVLink_command_long_message(target[0], target[1], command, draw(_int_st("uint8_t")), *p)


def addressed_to_us(msg) -> bool:
    return msg.target_system in (OWN_SYSID, 0) and msg.target_component in (OWN_COMPID, 0)


# --- numpy-seeded generators (the soak) ---------------------------------------------------------------------

def random_float(rng: np.random.Generator, width: int = 32) -> float:
    r = rng.random()
    if r < 0.3:
        return SPECIAL_FLOATS[rng.integers(len(SPECIAL_FLOATS))]
    if r < 0.6:
        return float(rng.uniform(-1e3, 1e3))
    bits = rng.integers(0, 2**32, dtype=np.uint64) if width == 32 else rng.integers(0, 2**63, dtype=np.uint64)
    return float(np.array(bits, dtype=np.uint32 if width == 32 else np.uint64).view(
        np.float32 if width == 32 else np.float64))


def random_int(rng: np.random.Generator, ctype: str, special: tuple[int, ...] = ()) -> int:
    lo, hi = INT_RANGES[ctype]
    special = tuple(v for v in special if lo <= v <= hi)
    if special and rng.random() < 0.4:
        return int(special[rng.integers(len(special))])
    if rng.random() < 0.2:
        return int((lo, hi, 0, 1)[rng.integers(4)])
    return int(rng.integers(lo, hi, endpoint=True, dtype=np.int64 if lo < 0 or hi < 2**63 else np.uint64))


def random_message(rng: np.random.Generator, name: str):
    cls = message_class(name)
    kw = {}
    for n, t, length in _fields(cls):
        if n == "target_system":
            kw[n] = int((0, OWN_SYSID, OTHER_SYSID, rng.integers(256))[rng.integers(4)])
        elif n == "target_component":
            kw[n] = int((0, OWN_COMPID, 190, rng.integers(256))[rng.integers(4)])
        elif t == "char":
            kw[n] = bytes(rng.integers(0, 256, size=int(rng.integers(0, length + 1)), dtype=np.uint8))
        elif t in ("float", "double"):
            vals = [random_float(rng, 32 if t == "float" else 64) for _ in range(max(length, 1))]
            kw[n] = vals if length else vals[0]
        else:
            vals = [random_int(rng, t, _enum_values(cls, n)) for _ in range(max(length, 1))]
            kw[n] = vals if length else vals[0]
    return cls(**kw)


def random_command(rng: np.random.Generator, exclude: tuple[int, ...] = ()):
    commands = [c for c in COMMANDS if c not in exclude]
    command = int(commands[rng.integers(len(commands))])
    known = COMMAND_VALUES.get(command, {})
    p = [float(known[i][rng.integers(len(known[i]))]) if known.get(i) and rng.random() < 0.6 else random_float(rng)
         for i in range(1, 8)]
    ts, tc = [(OWN_SYSID, OWN_COMPID), (0, 0), (OWN_SYSID, 0), (OTHER_SYSID, OWN_COMPID), (OWN_SYSID, 42)][
        rng.integers(5)]
    if rng.random() < 0.5:
        x = int(round(p[4] * 1e7)) if math.isfinite(p[4]) and abs(p[4] * 1e7) <= INT32_MAX else random_int(
            rng, "int32_t", (0, INT32_MAX))
        y = int(round(p[5] * 1e7)) if math.isfinite(p[5]) and abs(p[5] * 1e7) <= INT32_MAX else random_int(
            rng, "int32_t", (0, INT32_MAX))
        return M.MAVLink_command_int_message(ts, tc, random_int(rng, "uint8_t", (0, 3, 5, 6)), command, 0, 0,
                                             p[0], p[1], p[2], p[3], x, y, p[6])
    return M.MAVLink_command_long_message(ts, tc, command, random_int(rng, "uint8_t", (0,)), *p)


# --- an in-process vehicle fed through its real sockets -----------------------------------------------------

class VehicleHarness:
    """A real :class:`autopilot.runtime.Vehicle` on free 127.0.0.1 ports, no simulator: ``exchange`` sends
    messages to its GCS (or API) link as a ground station would, runs what its loop runs after a receive, one
    control step on a hovering ODOMETRY, and returns what came back (decoded by pymavlink: it packed)."""

    def __init__(self, **cfg) -> None:
        from autopilot.hil_link import Odometry, SensorFrame
        from autopilot.runtime import Config, Vehicle

        self._Odometry, self._SensorFrame = Odometry, SensorFrame
        self.sim = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sim.bind((LOCALHOST, 0))
        self.sim.setblocking(False)
        self.gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.gcs.bind((LOCALHOST, 0))
        self.gcs.setblocking(False)
        self.v = Vehicle(Config(hil_addr=self.sim.getsockname(), gcs_bind=(LOCALHOST, 0),
                                api_bind=(LOCALHOST, 0), gcs_remotes=[], api_remotes=[], **cfg))
        self.tx = new_codec(255, M.MAV_COMP_ID_MISSIONPLANNER)
        self.rx = new_codec(255, 0)
        self.sim_tx = new_codec(OWN_SYSID, M.MAV_COMP_ID_IMU)
        self.sim_rx = new_codec(255, 0)
        self.k = 0
        self.bad_replies = 0
        self.motors: list[list[float]] = []
        for _ in range(20):  # a state: the simulator connected, ODOMETRY seen
            self.step()
        self.drain()

    def close(self) -> None:
        self.v.close()
        self.sim.close()
        self.gcs.close()

    def step(self) -> None:
        odo = self.sim_tx.odometry_encode(self.k * PERIOD_USEC, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_LOCAL_NED,
                                          0.0, 0.0, -0.05, [1, 0, 0, 0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
                                          [math.nan] * 21, [math.nan] * 21, 0, M.MAV_ESTIMATOR_TYPE_NAIVE, 100)
        self.v.control_step(self._SensorFrame(self.k * PERIOD_USEC, None, self._Odometry.of_message(odo)),
                            time.monotonic())
        self.k += 1
        self.v.out.flush()
        while True:
            try:
                data = self.sim.recv(65535)
            except BlockingIOError:
                break
            for m in self.sim_rx.parse_buffer(data) or []:
                if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                    self.motors.append(list(m.controls[:4]))

    def drain(self) -> list:
        """What the vehicle sent the fake GCS since the last call, decoded by pymavlink."""
        got = []
        while True:
            try:
                data = self.gcs.recv(65535)
            except BlockingIOError:
                return got
            msgs = self.rx.parse_buffer(data) or []
            self.bad_replies += sum(m.get_type() == "BAD_DATA" for m in msgs)  # must stay 0: everything packs
            got += [m for m in msgs if m.get_type() != "BAD_DATA"]

    def exchange(self, msgs, link: int = 0, steps: int = 1) -> list:
        v = self.v
        dest = v.links[link].local_addr
        for m in msgs:
            self.gcs.sendto(m.pack(self.tx), dest)
        # loopback delivers before sendto returns: one receive sees every datagram sent
        for m, addr in v.links[link].receive():
            v.router.dispatch(m, v.links[link], addr, time.monotonic())
        v.service(time.monotonic())
        if v.restart:
            v._do_restart()
            v.running = True
        v.out.flush()
        for _ in range(steps):
            self.step()
        return self.drain()

    def internal_failures(self) -> dict[str, int]:
        v = self.v
        return {"dispatch": v.router.errors, "commands": v.commands.failures, "vehicle": v.errors,
                "pack": sum(v.out.pack_failures.values()), "pack_bugs": sum(v.out.pack_bugs.values())}
