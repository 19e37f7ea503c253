"""Scenarios (true vehicle, start, ground, disturbances, seed) and the :class:`Plant` that flies them.

A scenario is a TOML file; built-ins live in ``simulator/scenarios/`` and load by name:

- ``paper``: the seed paper's Section 5 set-up: Table 2 vehicle with drag (Eqs. 53–54) and Gaussian
  disturbances, airborne in hover at the origin, ground disabled (the case studies start at z = 0 in flight).
- ``ground``: the same vehicle landed at the origin with rotors stopped, ground plane at z_ned = 0.
- ``payload_wind``: airborne in hover, mass +30 % and inertia +20 % over Table 2 (a payload the autopilot does not know
  about), plus a steady wind force of (1.0, 0.5, 0.0) N NED (≈ 11 % of the payload vehicle's weight, i.e. a
  sustained tilt of ≈ 6°) on top of the paper's disturbances.

TOML layout (every key optional, defaults = the dataclass defaults)::

    name = "paper"
    description = "..."
    physics_dt_s = 0.001          # must be a whole number of µs
    airborne = true               # true: hover, rotors at hover speed, ground off; false: landed, rotors off
    initial_p_ned_m = [0.0, 0.0, 0.0]   # landed: z is taken from ground_z_ned_m
    initial_psi_rad = 0.0
    ground_z_ned_m = 0.0
    crash_speed_m_s = 3.0         # touchdown speed above which Plant.crashed is set
    seed = 0

    [disturbance]
    force_sigma_n = 0.1           # d_t, per NED axis
    torque_sigma_nm = 0.1         # d_r, per FRD axis
    hold_s = 0.01                 # a multiple of physics_dt_s
    wind_force_ned_n = [0.0, 0.0, 0.0]

    [vehicle]                     # any VehicleParams field, then optional payload scaling
    m_kg = 0.85
    mass_factor = 1.0
    inertia_factor = 1.0

    [[fault]]                     # scheduled faults (simulator.faults), any number of each
    t_s = 5.0                     # simulated time: applied at the first control step at or after it
    unit = "motor"                # gyro, accel, mag, baro, gps, motor (or the FAILURE_UNIT number)
    type = "off"                  # ok, off, stuck, garbage, wrong, slow (or the FAILURE_TYPE number)
    instance = 2                  # 0 = all; motors 1..4

    [[payload]]
    t_s = 8.0
    mass_change_kg = -0.2         # negative: a payload dropped

    [[gust]]
    t_s = 10.0
    force_ned_n = [2.0, 0.0, 0.0]
    duration_s = 1.5
"""

import dataclasses
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from simulator import dynamics as dyn
from simulator.disturbance import HeldGaussianDisturbance, usec_from_s
from simulator.faults import (
    TYPE_NAMES,
    UNIT_NAMES,
    FaultEvent,
    Faults,
    GustEvent,
    PayloadEvent,
    check_events,
    fault_rng,
)
from simulator.model import VehicleParams

BUILTIN_DIR = Path(__file__).with_name("scenarios")
BUILTIN_SCENARIOS = ("paper", "ground", "payload_wind", "motor_failure")


def _number(v, what: str) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise ValueError(f"{what} must be a finite number, got {v!r}")
    return float(v)


def _vec3(v, what: str) -> tuple[float, float, float]:
    if isinstance(v, str) or not hasattr(v, "__len__") or len(v) != 3:
        raise ValueError(f"{what} must be 3 numbers, got {v!r}")
    return tuple(_number(c, what) for c in v)


@dataclass(frozen=True)
class Scenario:
    """What the simulator needs to start a flight; validated on construction (ValueError naming the field)."""

    name: str = "custom"
    description: str = ""
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    physics_dt_s: float = 0.001
    airborne: bool = True
    initial_p_ned_m: tuple = (0.0, 0.0, 0.0)
    initial_psi_rad: float = 0.0
    ground_z_ned_m: float = 0.0
    crash_speed_m_s: float = 3.0
    seed: int = 0
    force_sigma_n: float = 0.1
    torque_sigma_nm: float = 0.1
    disturbance_hold_s: float = 0.01
    wind_force_ned_n: tuple = (0.0, 0.0, 0.0)
    events: tuple = ()  # FaultEvent, PayloadEvent, GustEvent (simulator.faults), applied in time order

    def __post_init__(self):
        set_ = object.__setattr__
        for k in ("name", "description"):
            if not isinstance(getattr(self, k), str):
                raise ValueError(f"Scenario.{k} must be a string, got {getattr(self, k)!r}")
        if not isinstance(self.vehicle, VehicleParams):
            raise ValueError(f"Scenario.vehicle must be a VehicleParams, got {type(self.vehicle).__name__}")
        if not isinstance(self.airborne, bool):
            raise ValueError(f"Scenario.airborne must be true or false, got {self.airborne!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"Scenario.seed must be an integer >= 0, got {self.seed!r}")
        for k in ("physics_dt_s", "initial_psi_rad", "ground_z_ned_m", "crash_speed_m_s", "force_sigma_n",
                  "torque_sigma_nm", "disturbance_hold_s"):
            set_(self, k, _number(getattr(self, k), f"Scenario.{k}"))
        for k in ("initial_p_ned_m", "wind_force_ned_n"):
            set_(self, k, _vec3(getattr(self, k), f"Scenario.{k}"))
        for k in ("physics_dt_s", "disturbance_hold_s", "crash_speed_m_s"):
            if not getattr(self, k) > 0:
                raise ValueError(f"Scenario.{k} must be > 0, got {getattr(self, k)!r}")
        for k in ("force_sigma_n", "torque_sigma_nm"):
            if getattr(self, k) < 0:
                raise ValueError(f"Scenario.{k} must be >= 0, got {getattr(self, k)!r}")
        set_(self, "events", check_events(self.events, self.vehicle.m_kg))
        dt_us = usec_from_s(self.physics_dt_s, "Scenario.physics_dt_s")
        hold_us = usec_from_s(self.disturbance_hold_s, "Scenario.disturbance_hold_s")
        if dt_us <= 0 or hold_us % dt_us:
            raise ValueError(
                f"Scenario.disturbance_hold_s = {self.disturbance_hold_s} s must be a multiple of "
                f"physics_dt_s = {self.physics_dt_s} s"
            )

    @property
    def ground_on(self) -> bool:
        """The ground plane is active for landed starts; airborne (paper) starts fly without one."""
        return not self.airborne


# --- TOML ---------------------------------------------------------------------------------------------------

_TOP_KEYS = {
    "name": "name",
    "description": "description",
    "physics_dt_s": "physics_dt_s",
    "airborne": "airborne",
    "initial_p_ned_m": "initial_p_ned_m",
    "initial_psi_rad": "initial_psi_rad",
    "ground_z_ned_m": "ground_z_ned_m",
    "crash_speed_m_s": "crash_speed_m_s",
    "seed": "seed",
}
_DIST_KEYS = {
    "force_sigma_n": "force_sigma_n",
    "torque_sigma_nm": "torque_sigma_nm",
    "hold_s": "disturbance_hold_s",
    "wind_force_ned_n": "wind_force_ned_n",
}
_EVENT_TABLES = {  # TOML array of tables -> (event class, its keys)
    "fault": (FaultEvent, ("t_s", "unit", "type", "instance")),
    "payload": (PayloadEvent, ("t_s", "mass_change_kg")),
    "gust": (GustEvent, ("t_s", "force_ned_n", "duration_s")),
}
_VEHICLE_FIELDS = tuple(f.name for f in dataclasses.fields(VehicleParams))
_VEHICLE_SCALES = ("mass_factor", "inertia_factor")


def _check_keys(table: dict, allowed, where: str) -> None:
    for k in table:
        if k not in allowed:
            raise ValueError(f"{where}: unknown key {k!r} (allowed: {', '.join(sorted(allowed))})")


def scenario_from_dict(doc: dict, where: str = "scenario") -> Scenario:
    """A Scenario from a parsed TOML document (layout: module docstring); ValueError names the bad key."""
    _check_keys(doc, set(_TOP_KEYS) | {"disturbance", "vehicle"} | set(_EVENT_TABLES), where)
    kwargs = {_TOP_KEYS[k]: v for k, v in doc.items() if k in _TOP_KEYS}
    dist = doc.get("disturbance", {})
    veh = doc.get("vehicle", {})
    for table, name in ((dist, "disturbance"), (veh, "vehicle")):
        if not isinstance(table, dict):
            raise ValueError(f"{where}: [{name}] must be a table")
    _check_keys(dist, _DIST_KEYS, f"{where} [disturbance]")
    _check_keys(veh, set(_VEHICLE_FIELDS) | set(_VEHICLE_SCALES), f"{where} [vehicle]")
    kwargs.update({_DIST_KEYS[k]: v for k, v in dist.items()})
    try:
        kwargs["events"] = _events_from(doc, where)
        vehicle = VehicleParams(**{k: v for k, v in veh.items() if k in _VEHICLE_FIELDS})
        mass_factor = _number(veh.get("mass_factor", 1.0), "vehicle.mass_factor")
        inertia_factor = _number(veh.get("inertia_factor", 1.0), "vehicle.inertia_factor")
        if (mass_factor, inertia_factor) != (1.0, 1.0):
            vehicle = vehicle.scaled(mass_factor, inertia_factor)
        return Scenario(vehicle=vehicle, **kwargs)
    except (ValueError, TypeError) as e:
        raise ValueError(f"{where}: {e}") from None


def _events_from(doc: dict, where: str) -> tuple:
    events = []
    for table, (cls, keys) in _EVENT_TABLES.items():
        items = doc.get(table, [])
        if not isinstance(items, list) or not all(isinstance(i, dict) for i in items):
            raise ValueError(f"[[{table}]] must be an array of tables")
        for k, item in enumerate(items):
            _check_keys(item, keys, f"{where} [[{table}]] #{k + 1}")
            missing = [key for key in keys if key not in item and key != "instance"]
            if missing:
                raise ValueError(f"[[{table}]] #{k + 1}: missing {', '.join(missing)}")
            events.append(cls(**item))
    return tuple(events)


def load_scenario(path_or_name) -> Scenario:
    """Load a scenario TOML file, or a built-in by name (:data:`BUILTIN_SCENARIOS`)."""
    if isinstance(path_or_name, str) and path_or_name in BUILTIN_SCENARIOS:
        path = BUILTIN_DIR / f"{path_or_name}.toml"
    else:
        path = Path(path_or_name)
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise ValueError(
            f"no scenario file {str(path)!r} (built-ins: {', '.join(BUILTIN_SCENARIOS)})"
        ) from None
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"scenario file {str(path)!r}: invalid TOML: {e}") from None
    return scenario_from_dict(doc, where=f"scenario file {str(path)!r}")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | float):
        return repr(v)  # repr round-trips floats exactly and is valid TOML (e.g. 1e-06)
    if isinstance(v, str):
        return json.dumps(v)  # a valid TOML basic string
    if isinstance(v, tuple | list):
        return "[" + ", ".join(_toml_value(c) for c in v) + "]"
    raise TypeError(f"cannot write {v!r} to TOML")


def scenario_to_toml(s: Scenario) -> str:
    """TOML that :func:`load_scenario` reads back to an equal Scenario (vehicle in absolute values)."""
    lines = [f"{k} = {_toml_value(getattr(s, attr))}" for k, attr in _TOP_KEYS.items()]
    lines += ["", "[disturbance]"]
    lines += [f"{k} = {_toml_value(getattr(s, attr))}" for k, attr in _DIST_KEYS.items()]
    lines += ["", "[vehicle]"]
    lines += [f"{k} = {_toml_value(getattr(s.vehicle, k))}" for k in _VEHICLE_FIELDS]
    for e in s.events:
        table, (_cls, keys) = next((t, v) for t, v in _EVENT_TABLES.items() if isinstance(e, v[0]))
        lines += ["", f"[[{table}]]"]
        for k in keys:
            v = getattr(e, k)
            v = UNIT_NAMES[v] if k == "unit" else TYPE_NAMES[v] if k == "type" else v
            lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def save_scenario(s: Scenario, path) -> None:
    Path(path).write_text(scenario_to_toml(s))


# --- the plant ----------------------------------------------------------------------------------------------


def initial_state(s: Scenario) -> np.ndarray:
    """x0 (contracts.md layout): level at ψ0 and at rest; airborne: rotors at hover speed; landed: on the
    ground, rotors stopped."""
    x = np.zeros(dyn.N_STATE)
    x[0:3] = s.initial_p_ned_m
    x[6:10] = dyn.quat_from_euler(0.0, 0.0, s.initial_psi_rad)
    if s.airborne:
        x[13:17] = s.vehicle.hover_rotor_speed_rad_s()
    else:
        x[2] = s.ground_z_ned_m
    return x


class Truth(NamedTuple):
    """Ground truth of the plant at ``time_usec`` (arrays float64, views of one private copy: never the plant's
    own state)."""

    time_usec: int
    t_s: float
    p_ned_m: np.ndarray  # (3,)
    v_ned_m_s: np.ndarray  # (3,)
    q_wxyz: np.ndarray  # (4,) body FRD → NED
    euler_rad: np.ndarray  # (3,) φ, θ, ψ (ZYX)
    omega_frd_rad_s: np.ndarray  # (3,)
    rotor_rad_s: np.ndarray  # (4,) motors 1..4
    motor_voltage_v: np.ndarray  # (4,) applied (clipped) voltages of the last advance()
    specific_force_frd_m_s2: np.ndarray  # (3,) ideal accelerometer, ≈ (0, 0, −g) at rest
    landed: bool
    touchdown_speed_m_s: float  # |v_ned| at the last touchdown, 0.0 if none yet
    crashed: bool


def truth_of(time_usec: int, tv: np.ndarray, landed: bool, touchdown_speed_m_s: float, crashed: bool) -> Truth:
    """The :class:`Truth` of a truth vector ``tv`` (:func:`simulator.dynamics.truth_into` layout; kept, not
    copied) and the plant's flags at ``time_usec``."""
    e, f, u = dyn.TV_EULER, dyn.TV_SPECIFIC_FORCE, dyn.TV_VOLTS
    return Truth(
        time_usec,
        time_usec * 1e-6,
        tv[0:3],
        tv[3:6],
        tv[6:10],
        tv[e : e + 3],
        tv[10:13],
        tv[13:17],
        tv[u : u + 4],
        tv[f : f + 3],
        landed,
        touchdown_speed_m_s,
        crashed,
    )


class Plant:
    """The true vehicle flying a :class:`Scenario`; owns simulated time (integer µs, authoritative).

    ``advance(motor_cmd_01, duration_s)`` applies motor voltages ``cmd × v_max`` (clipped to [0, v_max],
    NaN → 0) for a whole number of physics steps, redrawing the disturbance at its hold boundaries.
    """

    def __init__(self, scenario: Scenario, rng: np.random.Generator | None = None):
        s = scenario
        self.scenario = s
        self.params = s.vehicle
        self.P = s.vehicle.as_array()
        self.dt_s = s.physics_dt_s
        self.dt_usec = usec_from_s(s.physics_dt_s, "physics_dt_s")
        self.ground_on = s.ground_on
        self.ground_z_ned_m = s.ground_z_ned_m
        self.crash_speed_m_s = s.crash_speed_m_s
        self.x = initial_state(s)
        self.time_usec = 0
        self.touchdown_speed_m_s = 0.0
        self.crashed = False
        self.motor_cmd_01 = np.zeros(4)
        self.disturbance = HeldGaussianDisturbance(
            rng if rng is not None else np.random.default_rng(s.seed),
            s.force_sigma_n,
            s.torque_sigma_nm,
            s.disturbance_hold_s,
            s.wind_force_ned_n,
        )
        self.disturbance.check_physics_step(self.dt_usec)
        self.disturbance.update(0)
        self.faults = Faults(self, s.events, fault_rng(s.seed))  # scheduled events and injected failures
        self._steps_of = {}  # duration_s -> physics steps (the same few durations recur every control period)

    @property
    def t_s(self) -> float:
        return self.time_usec * 1e-6

    @property
    def landed(self) -> bool:
        return self.ground_on and self.x[2] >= self.ground_z_ned_m

    def steps_for(self, duration_s) -> int:
        """Physics steps in ``duration_s`` (ValueError unless a non-negative multiple of the physics step)."""
        us = usec_from_s(duration_s, "advance duration")
        if us < 0 or us % self.dt_usec:
            raise ValueError(
                f"advance duration {duration_s!r} s is not a non-negative multiple of the physics step "
                f"{self.dt_s} s"
            )
        n = us // self.dt_usec
        if len(self._steps_of) < 64:
            self._steps_of[duration_s] = n
        return n

    def advance(self, motor_cmd_01, duration_s: float) -> None:
        """Integrate ``duration_s`` (a multiple of the physics step) with motor commands 0..1 held."""
        n_left = self._steps_of.get(duration_s)
        if n_left is None:
            n_left = self.steps_for(duration_s)
        c = motor_cmd_01
        if type(c) is np.ndarray and c.dtype == np.float64 and c.shape == (4,):  # fast path, no conversion
            cmd = c.copy()
        else:
            cmd = np.array(motor_cmd_01, dtype=np.float64)
            if cmd.shape != (4,):
                raise ValueError(f"motor_cmd_01 must have 4 values (motors 1..4), got shape {cmd.shape}")
        faults = self.faults
        if self.time_usec >= faults.next_usec:
            faults.apply_due(self.time_usec)
        if faults.motor_active:
            cmd = faults.motor_cmd(cmd, duration_s)
        self.motor_cmd_01 = cmd
        dist = self.disturbance
        dt_us = self.dt_usec
        t_us = self.time_usec
        x = self.x
        x_new = None  # a fresh array (self.x is replaced, never changed in place), then updated in place
        touchdown = 0.0
        while n_left > 0:
            if t_us >= dist.next_draw_usec:
                dist.update(t_us)
            n = (dist.next_draw_usec - t_us) // dt_us  # split the jitted call at the hold boundary
            if n > n_left:
                n = n_left
            if x_new is None:
                x_new = np.empty(dyn.N_STATE)
            s = dyn.integrate_cmd_into(
                x, cmd, dist.force_ned_n, dist.torque_frd_nm, self.P, self.dt_s, n,
                self.ground_z_ned_m, self.ground_on, x_new,
            )
            x = x_new
            if s > touchdown:
                touchdown = s
            t_us += n * dt_us
            n_left -= n
        self.x = x
        self.time_usec = t_us
        if touchdown > 0.0:
            self.touchdown_speed_m_s = touchdown
            if touchdown > self.crash_speed_m_s:
                self.crashed = True

    def set_mass(self, m_kg: float) -> None:
        """The true mass becomes ``m_kg`` (a payload dropped or added; the inertia is kept)."""
        self.params = dataclasses.replace(self.params, m_kg=float(m_kg))
        self.P[dyn.P_M] = self.params.m_kg

    def truth_into(self, out: np.ndarray) -> None:
        """The truth vector now (float64, :data:`simulator.dynamics.TRUTH_LEN` values, layout of
        :func:`simulator.dynamics.truth_into`) into ``out``: what :meth:`truth` holds, without building it
        (the HIL hot path). The specific force uses the last motor command and the current disturbance."""
        dist = self.disturbance
        t_us = self.time_usec
        if t_us >= dist.next_draw_usec:
            dist.update(t_us)
        dyn.truth_into(
            self.x, self.motor_cmd_01, dist.force_ned_n, dist.torque_frd_nm, self.P,
            self.ground_z_ned_m, self.ground_on, out,
        )

    def truth(self) -> Truth:
        """Ground truth now; the specific force uses the last motor command and the current disturbance."""
        tv = np.empty(dyn.TRUTH_LEN)
        self.truth_into(tv)
        return truth_of(self.time_usec, tv, self.landed, self.touchdown_speed_m_s, self.crashed)
