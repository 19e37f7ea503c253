"""The autopilot's parameters: one declaration each, from which the MAVLink table, validation and files come.

Every parameter is declared exactly once, either here (vehicle, commander, navigation, battery) or in the
controller gains table ``autopilot.control.gains`` (the controllers' gains, converted here). Names follow PX4
where PX4 has the parameter, so that QGC's PX4 plugin and MAVSDK (``MIS_TAKEOFF_ALT``, ``RTL_RETURN_ALT``)
find them.

Types are PX4's only two: ``INT32`` and ``REAL32``. On the wire an INT32 travels **byte-wise** in the float
``param_value`` field (the int's four bytes reinterpreted as a float32, ``PARAM_ENCODE_BYTEWISE``), as PX4,
QGC, MAVSDK and MAVProxy (for autopilot = PX4) expect; see :func:`encode_value` / :func:`decode_value`.

The table is invariant for the life of the process: fixed (alphabetical) order, fixed count, stable indices.

Parameter files (``--params FILE``, MAV_CMD_PREFLIGHT_STORAGE, ``--save-params-on-exit``) are plain text, one
``NAME value`` per line, ``#`` comments; QGC's tab-separated ``.params`` export (``sysid compid NAME value
type``) loads too. Loading never stops at a bad line: each one is reported with its line number and skipped.
"""

from __future__ import annotations

import errno
import math
import os
import stat
import struct
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from autopilot.control.gains import KINDS
from quadsil_common.files import write_atomically
from quadsil_common.mav import mavlink

INT32 = mavlink.MAV_PARAM_TYPE_INT32
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
NAME_MAX = 16  # MAVLink param_id is char[16]

_I32_MIN, _I32_MAX = -(2**31), 2**31 - 1


@dataclass(frozen=True)
class ParamDecl:
    """One parameter: MAVLink name, type, unit, range, default and a one-line meaning."""

    name: str
    ptype: int  # INT32 or REAL32
    default: float
    min: float
    max: float
    unit: str
    meaning: str
    read_only: bool = False
    group: str = "vehicle"
    allowed: tuple[float, ...] = ()  # the only values accepted (an enumeration with gaps); () = the whole range

    def check(self) -> None:
        """Raise ValueError if the declaration itself is inconsistent."""
        if not (0 < len(self.name) <= NAME_MAX) or not self.name.isascii() or " " in self.name:
            raise ValueError(f"bad parameter name {self.name!r} (ASCII, no spaces, 1..{NAME_MAX} chars)")
        if self.ptype not in (INT32, REAL32):
            raise ValueError(f"{self.name}: type must be INT32 or REAL32")
        if not (self.min <= self.default <= self.max):
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")
        if self.ptype == INT32:
            for v in (self.default, self.min, self.max):
                if v != int(v) or not _I32_MIN <= v <= _I32_MAX:
                    raise ValueError(f"{self.name}: INT32 bounds/default must be int32, got {v}")
        if not self.meaning:
            raise ValueError(f"{self.name}: meaning missing")
        inside = all(self.min <= v <= self.max for v in self.allowed)
        if self.allowed and (self.default not in self.allowed or not inside):
            raise ValueError(f"{self.name}: default or allowed values outside [{self.min}, {self.max}]")


def _i(name, default, lo, hi, unit, meaning, **kw) -> ParamDecl:
    return ParamDecl(name, INT32, default, lo, hi, unit, meaning, **kw)


def _f(name, default, lo, hi, unit, meaning, **kw) -> ParamDecl:
    return ParamDecl(name, REAL32, default, lo, hi, unit, meaning, **kw)


# Controller kinds behind CTRL_TYPE, in its order (declared once, in autopilot.control.gains).
CONTROLLER_KINDS = KINDS
# Gain presets behind CTRL_PRESET (make_controller's `preset`).
PRESETS = ("default", "paper")

# NAV_DLL_ACT values (PX4): what the GCS-link-loss failsafe does.
DLL_ACT_DISABLED, DLL_ACT_HOLD, DLL_ACT_RETURN, DLL_ACT_LAND = 0, 1, 2, 3
DLL_ACT_TERMINATE, DLL_ACT_DISARM = 5, 6
DLL_ACTS = (0, 1, 2, 3, 5, 6)  # 4 is not a PX4 value: refused (docs/failsafes.md)
# COM_LOW_BAT_ACT values (PX4): 0 warning, 2 land at critical, 3 return at critical and land at emergency,
# 4 return at critical and terminate at emergency (PX4 main); 1 is no PX4 value any more: refused.
LOW_BAT_WARN, LOW_BAT_LAND, LOW_BAT_RETURN, LOW_BAT_RETURN_TERMINATE = 0, 2, 3, 4
# GF_ACTION values (PX4 geofence_params.yaml)
GF_ACT_NONE, GF_ACT_WARN, GF_ACT_HOLD, GF_ACT_RETURN, GF_ACT_TERMINATE, GF_ACT_LAND = 0, 1, 2, 3, 4, 5
# RTL_TYPE values implemented (PX4 rtl_params.yaml): 0 closest of home and rally points, 1 and 5 the closest rally
# point (home when none); 2-4 need a mission landing (DO_LAND_START), which quadsil does not have: refused.
RTL_TYPES = (0, 1, 5)

# fmt: off
# One line per parameter:  name, default, min, max, unit, meaning  (_i = INT32, _f = REAL32).
VEHICLE_PARAMS: tuple[ParamDecl, ...] = (
    # --- identity
    _i("MAV_SYS_ID", 1, 1, 250, "", "MAVLink system id (1 + --instance; read-only)", read_only=True),
    _i("MAV_COMP_ID", 1, 1, 1, "", "MAVLink component id of the autopilot (always 1)", read_only=True),
    _i("MAV_TYPE", 2, 2, 2, "", "MAV_TYPE in HEARTBEAT (2 = quadrotor; read-only)", read_only=True),
    _i("SYS_AUTOSTART", 10015, 0, 9999999, "", "PX4 airframe id (10015 = generic quad; informative only)"),
    # --- controller
    _i("CTRL_TYPE", 0, 0, len(CONTROLLER_KINDS) - 1, "",
       "controller: 0 adaptive (paper), 1 non-adaptive, 2 PID; only on the ground; reloads the preset gains"),
    _i("CTRL_PRESET", 0, 0, len(PRESETS) - 1, "",
       "gain preset loaded into the gains: 0 default (tuned), 1 paper (Section 5); only on the ground"),
    _f("MOT_SPIN_ARM", 0.1, 0.0, 0.3, "norm", "motor command when armed on the ground (idle), of v_max"),
    # --- navigation (read by the mission executor, see executor.PARAM_NAMES)
    _f("MIS_TAKEOFF_ALT", 2.5, 0.5, 100.0, "m", "takeoff altitude above home when none is given"),
    _f("NAV_ACC_RAD", 1.0, 0.05, 50.0, "m", "horizontal acceptance radius of waypoints without their own"),
    _f("NAV_MC_ALT_RAD", 0.8, 0.05, 10.0, "m", "vertical acceptance radius of waypoints"),
    _f("MPC_XY_CRUISE", 0.5, 0.05, 10.0, "m/s", "speed of mission legs (3-D), reposition, RTL (paper: 0.5)"),
    _f("MPC_XY_VEL_MAX", 5.0, 0.1, 20.0, "m/s", "upper limit of any commanded speed (DO_CHANGE_SPEED, ...)"),
    _f("MPC_TKO_SPEED", 1.0, 0.1, 5.0, "m/s", "climb speed of takeoff and of the RTL climb"),
    _f("MPC_LAND_SPEED", 0.5, 0.1, 2.0, "m/s", "descent speed when landing"),
    _f("RTL_RETURN_ALT", 10.0, 0.0, 150.0, "m", "RTL climbs to at least this altitude above home first"),
    # --- commander: auto-disarm, land detector, failsafes
    _f("COM_DISARM_LAND", 2.0, -1.0, 20.0, "s", "auto-disarm this long after landing (<= 0: never)"),
    _f("COM_DISARM_PRFLT", 10.0, -1.0, 60.0, "s", "auto-disarm when armed without takeoff (<= 0: never)"),
    _f("LNDMC_ALT_MAX", 0.3, 0.05, 2.0, "m", "land detector: highest altitude above home if landed"),
    _f("LNDMC_Z_VEL_MAX", 0.25, 0.05, 2.0, "m/s", "land detector: largest vertical speed if landed"),
    _f("LNDMC_TRIG_TIME", 0.5, 0.05, 5.0, "s", "land detector: how long the landed conditions must hold"),
    _i("NAV_DLL_ACT", DLL_ACT_DISABLED, 0, 6, "",
       "GCS link loss action: 0 disabled, 1 hold, 2 return, 3 land, 5 terminate, 6 disarm", allowed=DLL_ACTS),
    _f("COM_DL_LOSS_T", 10.0, 1.0, 300.0, "s", "GCS link loss: time without a GCS heartbeat (wall clock)"),
    _i("CBRK_FLIGHTTERM", 121212, 0, 121212, "",
       "flight termination breaker: 121212 (default) refuses DO_FLIGHTTERMINATION, 0 allows it"),
    _f("COM_FAIL_ACT_T", 0.0, 0.0, 25.0, "s",
       "hold this long before a failsafe's return or land (PX4's default is 5 s; quadsil's 0 acts at once)"),
    _f("COM_OF_LOSS_T", 1.0, 0.1, 60.0, "s", "offboard loss: time without a setpoint (wall clock)"),
    _i("COM_OBL_RC_ACT", 0, 0, 7, "",
       "offboard loss action: 0 position, 1-2 altitude (hold without manual input), 3 return, 4 land, 5 hold, "
       "6 terminate, 7 disarm"),
    # --- manual control (MANUAL_CONTROL sticks, Position and Altitude modes; PX4 names and defaults)
    _f("COM_RC_LOSS_T", 0.5, 0.0, 35.0, "s", "manual control loss: time without MANUAL_CONTROL (wall clock)"),
    _i("NAV_RCL_ACT", 2, 1, 6, "", "manual control loss action: 1 hold, 2 return, 3 land, 5 terminate, 6 disarm",
       allowed=(1, 2, 3, 5, 6)),
    _f("MAN_DEADZONE", 0.1, 0.0, 1.0, "norm", "stick deadzone around centre"),
    _i("COM_POSCTL_NAVL", 0, 0, 1, "",
       "position loss in Position mode: 0 Altitude mode, 1 descend (land without a position)"),
    _f("MPC_VEL_MANUAL", 5.0, 0.5, 20.0, "m/s", "Position mode: horizontal speed at full stick"),
    _f("MPC_Z_VEL_MAX_UP", 3.0, 0.5, 8.0, "m/s", "Position and Altitude modes: climb rate at full throttle"),
    _f("MPC_Z_VEL_MAX_DN", 1.5, 0.5, 4.0, "m/s", "Position and Altitude modes: descent rate at zero throttle"),
    _f("MPC_MAN_Y_MAX", 150.0, 0.0, 400.0, "deg/s", "Position and Altitude modes: yaw rate at full stick"),
    _f("MPC_MAN_TILT_MAX", 35.0, 0.0, 60.0, "deg", "Altitude mode: tilt at full roll/pitch stick"),
    _i("COM_LOW_BAT_ACT", LOW_BAT_WARN, 0, 4, "",
       "low battery action: 0 warn, 2 land at critical, 3 return at critical and land at emergency, 4 return at "
       "critical and terminate at emergency", allowed=(0, 2, 3, 4)),
    # --- geofence (autopilot.geofence; PX4 names and values, GF_PREDICT on by default: docs/failsafes.md)
    _i("GF_ACTION", GF_ACT_HOLD, 0, 5, "",
       "geofence breach action: 0 none, 1 warning, 2 hold, 3 return, 4 terminate, 5 land"),
    _f("GF_MAX_HOR_DIST", 0.0, 0.0, 10000.0, "m", "geofence: largest horizontal distance from home (0: no limit)"),
    _f("GF_MAX_VER_DIST", 0.0, 0.0, 10000.0, "m", "geofence: largest altitude above home (0: no limit)"),
    _i("GF_PREDICT", 1, 0, 1, "", "geofence: 1 = judge the predicted stopping point, 0 = the position itself"),
    _i("RTL_TYPE", 0, 0, 5, "",
       "return destination: 0 closest of home and rally points, 1 and 5 closest rally point (home if none)",
       allowed=RTL_TYPES),
    # --- battery model (commander.BatteryModel)
    _i("BAT1_N_CELLS", 3, 1, 12, "", "battery: LiPo cells in series (3S: v_max = 12 V)"),
    _f("BAT1_CAPACITY", 5000.0, 100.0, 50000.0, "mAh", "battery: capacity"),
    _f("BAT1_V_CHARGED", 4.2, 3.0, 4.4, "V", "battery: cell voltage when full (open circuit)"),
    _f("BAT1_V_EMPTY", 3.5, 2.5, 4.0, "V", "battery: cell voltage when empty (open circuit)"),
    _f("BAT1_R_INTERNAL", 0.005, 0.0, 0.2, "Ohm", "battery: internal resistance per cell"),
    _f("BAT_I_IDLE", 0.5, 0.0, 10.0, "A", "battery model: current of the avionics (motors off)"),
    _f("BAT_LOW_THR", 0.15, 0.05, 0.5, "norm", "battery: remaining fraction of the low warning"),
    _f("BAT_CRIT_THR", 0.07, 0.03, 0.3, "norm", "battery: remaining fraction that is critical"),
    _f("BAT_EMERGEN_THR", 0.05, 0.01, 0.2, "norm", "battery: remaining fraction that is an emergency"),
    # --- estimator (autopilot.estimator; PX4 EKF2 names and defaults, docs/paper.md "State estimation")
    _i("EKF2_EN", 0, 0, 1, "", "1 = fly on the EKF's estimate of the sensors, 0 = on the simulator's truth"),
    _f("EKF2_GPS_DELAY", 110.0, 0.0, 300.0, "ms", "EKF: GPS measurement delay relative to the IMU"),
    _f("EKF2_GPS_P_NOISE", 0.5, 0.01, 10.0, "m", "EKF: GPS position noise, floor of the receiver's eph"),
    _f("EKF2_GPS_V_NOISE", 0.3, 0.01, 5.0, "m/s", "EKF: GPS velocity noise"),
    _f("EKF2_GPS_P_GATE", 5.0, 1.0, 10.0, "SD", "EKF: GPS position innovation gate"),
    _f("EKF2_GPS_V_GATE", 5.0, 1.0, 10.0, "SD", "EKF: GPS velocity innovation gate"),
    _f("EKF2_BARO_NOISE", 3.5, 0.01, 15.0, "m", "EKF: barometric height noise"),
    _f("EKF2_BARO_GATE", 5.0, 1.0, 10.0, "SD", "EKF: barometric height innovation gate"),
    _f("EKF2_HEAD_NOISE", 0.3, 0.01, 1.0, "rad", "EKF: magnetometer heading noise"),
    _f("EKF2_HDG_GATE", 2.6, 1.0, 10.0, "SD", "EKF: magnetometer heading innovation gate"),
    _f("EKF2_MAG_DECL", 4.085, -180.0, 180.0, "deg", "EKF: magnetic declination at home (east positive)"),
    _f("EKF2_ACC_NOISE", 0.35, 0.01, 1.0, "m/s^2", "EKF: accelerometer noise (per 10 ms filter step)"),
    _f("EKF2_GYR_NOISE", 0.015, 0.0001, 0.1, "rad/s", "EKF: gyroscope noise (per 10 ms filter step)"),
    _f("EKF2_ACC_B_NOISE", 0.003, 0.0, 0.01, "m/s^3", "EKF: accelerometer bias random walk"),
    _f("EKF2_GYR_B_NOISE", 0.001, 0.0, 0.01, "rad/s^2", "EKF: gyroscope bias random walk"),
    # --- failure injection and detection (docs/failsafes.md#faults; PX4 names and defaults)
    _i("SYS_FAILURE_EN", 0, 0, 1, "", "1 = MAV_CMD_INJECT_FAILURE accepted, 0 = denied"),
    _f("FD_FAIL_R", 60.0, 0.0, 180.0, "deg", "failure detector: roll limit (0 = off)"),
    _f("FD_FAIL_P", 60.0, 0.0, 180.0, "deg", "failure detector: pitch limit (0 = off)"),
    _f("FD_FAIL_R_TTRI", 0.3, 0.02, 5.0, "s", "failure detector: roll beyond its limit this long"),
    _f("FD_FAIL_P_TTRI", 0.3, 0.02, 5.0, "s", "failure detector: pitch beyond its limit this long"),
    _f("COM_LKDOWN_TKO", 3.0, -1.0, 5.0, "s", "critical failure this soon after spool-up: disarm (lockdown)"),
    _f("COM_SPOOLUP_TIME", 1.0, 0.0, 5.0, "s", "motor spool-up time after arming"),
    _i("FD_ACT_EN", 1, 0, 1, "", "failure detector: 1 = check that motors follow their commands (rotor speed)"),
    _f("FD_ACT_MOT_THR", 0.2, 0.0, 1.0, "norm", "failure detector: motor check only above this command"),
    _f("FD_ACT_MOT_RAT", 0.5, 0.05, 0.95, "norm", "failure detector: rotor speed below this share of the nominal"),
    _i("FD_ACT_MOT_TOUT", 300, 10, 10000, "ms", "failure detector: motor below its speed this long = failed"),
)
# fmt: on


def gain_decls() -> tuple[ParamDecl, ...]:
    """The controller gains (declared in ``autopilot.control.gains.PARAMS``) as parameter declarations."""
    from autopilot.control import gains as g  # the controllers' own table

    # defaults = the `default` preset of the default CTRL_TYPE (adaptive), i.e. the tuned gains, not the table's
    start = g.preset_values("default", "adaptive")
    return tuple(
        ParamDecl(
            gp.name,
            INT32 if gp.is_int else REAL32,
            float(start[gp.name]),
            float(gp.min),
            float(gp.max),
            gp.unit,
            gp.meaning,
            group="gains",
        )
        for gp in g.PARAMS
    )


def gain_names() -> tuple[str, ...]:
    from autopilot.control import gains as g

    return tuple(gp.name for gp in g.PARAMS)


def preset_gains(preset: str, kind: str) -> dict[str, float]:
    """Every gain's value for a preset and controller kind (``gains.preset_values``)."""
    from autopilot.control import gains as g

    return g.preset_values(preset, kind)


class ParamTable:
    """The invariant, ordered set of declarations (alphabetical, like PX4)."""

    def __init__(self, decls: Iterable[ParamDecl]):
        decls = sorted(decls, key=lambda d: d.name)
        seen: set[str] = set()
        for d in decls:
            d.check()
            if d.name in seen:
                raise ValueError(f"parameter {d.name} declared twice")
            seen.add(d.name)
        self.decls: tuple[ParamDecl, ...] = tuple(decls)
        self.index: dict[str, int] = {d.name: i for i, d in enumerate(self.decls)}

    def __len__(self) -> int:
        return len(self.decls)

    def __contains__(self, name: str) -> bool:
        return name in self.index

    def decl(self, name: str) -> ParamDecl:
        return self.decls[self.index[name]]


def default_table(with_gains: bool = True) -> ParamTable:
    """Vehicle parameters plus (normally) the controller gains."""
    return ParamTable(VEHICLE_PARAMS + (gain_decls() if with_gains else ()))


# ------------------------------------------------------------------------------------------------------------
# MAVLink value encoding


def encode_value(ptype: int, value: float) -> float:
    """The float that goes into PARAM_VALUE/PARAM_SET.param_value (INT32 byte-wise, REAL32 as float32)."""
    if ptype == INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return struct.unpack("<f", struct.pack("<f", float(value)))[0]


def decode_value(ptype: int, wire: float) -> float:
    """Inverse of :func:`encode_value`: the parameter value carried by ``param_value`` of type ``ptype``."""
    if ptype == INT32:
        return float(struct.unpack("<i", struct.pack("<f", wire))[0])
    return float(wire)


def param_id_str(raw) -> str:
    """A param_id field (bytes or str, NUL-padded or exactly 16 chars) as a Python string."""
    if isinstance(raw, bytes | bytearray):
        raw = raw.decode("ascii", errors="replace")
    return str(raw).split("\x00", 1)[0][:NAME_MAX]


# ------------------------------------------------------------------------------------------------------------
# values


class SetResult(NamedTuple):
    ok: bool
    value: float  # the resulting value (unchanged on failure)
    error: int  # MAV_PARAM_ERROR_*
    reason: str  # empty if ok


class ParamStore:
    """Current values of a :class:`ParamTable`, with validation and change listeners.

    ``guards`` are callables ``(name, old, new) -> reason | None`` that may refuse a change (e.g. CTRL_TYPE in
    flight). ``listeners`` are called ``(name, value)`` after every change.
    """

    def __init__(self, table: ParamTable):
        self.table = table
        # REAL32 values are kept as float32 can hold them, so what the GCS reads is what the vehicle uses
        self.values: dict[str, float] = {d.name: as_type(d.ptype, d.default) for d in table.decls}
        self.guards: list[Callable[[str, float, float], str | None]] = []
        self.listeners: list[Callable[[str, float], None]] = []
        self.apply_first: tuple[str, ...] = ()  # names a file applies before the rest (e.g. CTRL_TYPE)
        self.generation = 0  # counts the changes: what a reader derived from the values is current while it holds

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def get(self, name: str, default: float | None = None) -> float | None:
        return self.values.get(name, default)

    def as_dict(self) -> dict[str, float]:
        return dict(self.values)

    def validate(self, name: str, value: float, ptype: int | None = None) -> SetResult:
        """Would setting ``name`` to ``value`` (sent as type ``ptype``) be accepted? Nothing is changed."""
        if name not in self.table:
            return SetResult(
                False, math.nan, mavlink.MAV_PARAM_ERROR_DOES_NOT_EXIST, f"unknown parameter {name}"
            )
        d = self.table.decl(name)
        old = self.values[name]
        if ptype is not None and ptype != d.ptype:
            want = "INT32" if d.ptype == INT32 else "REAL32"
            return SetResult(
                False,
                old,
                mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                f"{name}: wrong type {ptype}, expected {want}",
            )
        if d.read_only:
            return SetResult(False, old, mavlink.MAV_PARAM_ERROR_READ_ONLY, f"{name} is read-only")
        if not math.isfinite(value):
            return SetResult(
                False, old, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, f"{name}: value not finite"
            )
        if d.ptype == INT32 and value != int(value):
            return SetResult(
                False, old, mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE, f"{name}: not an integer"
            )
        if d.ptype == REAL32:
            value = _float32(value)  # what float32 can hold
        if not (d.min <= value <= d.max) and not _close_to_bound(value, d):
            return SetResult(
                False,
                old,
                mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                f"{name}={value:g} out of range [{d.min:g}, {d.max:g}]",
            )
        value = float(min(max(value, d.min), d.max))
        if d.allowed and value not in d.allowed:  # a value in range that the vehicle would not act on
            return SetResult(
                False,
                old,
                mavlink.MAV_PARAM_ERROR_VALUE_OUT_OF_RANGE,
                f"{name}={value:g} not accepted (one of {', '.join(f'{v:g}' for v in d.allowed)})",
            )
        for guard in self.guards:
            reason = guard(name, old, value)
            if reason:
                return SetResult(False, old, mavlink.MAV_PARAM_ERROR_PERMISSION_DENIED, reason)
        return SetResult(True, value, mavlink.MAV_PARAM_ERROR_NO_ERROR, "")

    def set(self, name: str, value: float, ptype: int | None = None, *, force: bool = False) -> SetResult:
        """Validate and apply; listeners run only on a real change. ``force`` skips the checks (internal)."""
        if force and name in self.table:
            value = as_type(self.table.decl(name).ptype, value)
            res = SetResult(True, value, mavlink.MAV_PARAM_ERROR_NO_ERROR, "")
        else:
            res = self.validate(name, value, ptype)
        if res.ok and res.value != self.values[name]:
            self.values[name] = res.value
            self.generation += 1
            for fn in self.listeners:
                fn(name, res.value)
        return res

    # --- files ----------------------------------------------------------------------------------------------

    def save(self, path: str | os.PathLike) -> None:
        """Write every parameter as ``NAME value`` (with its unit and meaning as a comment), atomically.

        A unique temporary file in the same directory is written, fsynced and renamed over ``path``, so a crash
        leaves the old file or the new one, never a torn one. A symlink at ``path`` is refused (``OSError``): the
        rename would silently replace the link, and following it would write wherever it points."""
        lines = ["# quadsil autopilot parameters: NAME value   (# comments; load with --params FILE)"]
        for d in self.table.decls:
            v = self.values[d.name]
            text = str(int(v)) if d.ptype == INT32 else str(np.float32(v))  # shortest text of the float32
            lines.append(
                f"{d.name} {text}    # [{d.unit}] {d.meaning}"
                if d.unit
                else f"{d.name} {text}    # {d.meaning}"
            )
        path = os.fspath(path)
        if os.path.islink(path):
            raise OSError(errno.ELOOP, "is a symlink (refused)", path)
        write_atomically(path, "\n".join(lines) + "\n")

    def load(self, path: str | os.PathLike) -> list[str]:
        """Apply a parameter file; returns one ``file:line: why`` per bad line (good lines apply; a read-only
        parameter is never changed by a file, as by PARAM_SET).

        Never raises: a file that cannot be read (missing, a directory, a symlink, not UTF-8, larger than
        ``PARAM_FILE_MAX`` bytes) is one problem ``file: why`` and changes nothing."""
        problems: list[str] = []
        text, why = _read_param_file(os.fspath(path))
        if why:
            return [f"{os.fspath(path)}: {why}"]
        entries = list(parse_param_text(text))
        entries.sort(key=lambda e: e[1] not in self.apply_first)  # stable: file order otherwise
        for lineno, name, raw, err in entries:
            where = f"{os.fspath(path)}:{lineno}"
            if err:
                problems.append(f"{where}: {err}")
                continue
            if name not in self.table:
                problems.append(f"{where}: unknown parameter {name[:NAME_MAX * 2]!r}")
                continue
            d = self.table.decl(name)
            if d.read_only:
                if raw != self.values[name]:
                    problems.append(f"{where}: {name} is read-only, kept {self.values[name]:g}")
                continue
            res = self.set(name, raw, force=False)
            if not res.ok:
                problems.append(f"{where}: {res.reason}")
        return problems

    def apply(self, values: Mapping[str, float]) -> list[str]:
        """Set several parameters; returns the reasons of those refused."""
        return [r.reason for n, v in values.items() if not (r := self.set(n, v)).ok]


PARAM_FILE_MAX = 1 << 20  # bytes; the full table is ~10 kB, so anything this large is not a parameter file


def _read_param_file(path: str) -> tuple[str, str]:
    """``(text, "")`` or ``("", why)``: the file's text, refusing symlinks, non-files, huge and non-UTF-8 files."""
    try:
        if os.path.islink(path):
            return "", "is a symlink (refused)"
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_NONBLOCK", 0))
        with os.fdopen(fd, "rb") as fh:
            if not stat.S_ISREG(os.fstat(fh.fileno()).st_mode):
                return "", "not a regular file"
            data = fh.read(PARAM_FILE_MAX + 1)
    except OSError as e:
        return "", f"cannot read: {e.strerror or e}"
    if len(data) > PARAM_FILE_MAX:
        return "", f"larger than {PARAM_FILE_MAX} bytes (refused)"
    try:
        return data.decode("utf-8"), ""
    except UnicodeDecodeError as e:
        return "", f"not UTF-8 text (byte {e.start})"


def parse_param_text(text: str):
    """Yield ``(lineno, name, value, error)`` for each non-empty line of a parameter file."""
    for lineno, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        fields = body.replace(",", " ").split()
        if len(fields) == 5:  # QGC .params: sysid compid name value type
            fields = fields[2:4]
        if len(fields) != 2:
            yield lineno, "", math.nan, f"expected 'NAME value', got {line.strip()[:80]!r}"
            continue
        name, raw = fields
        try:
            value = float(raw)
        except ValueError:
            yield lineno, name, math.nan, f"{name[:NAME_MAX * 2]}: value {raw[:40]!r} is not a number"
            continue
        yield lineno, name, value, ""


def as_type(ptype: int, value: float) -> float:
    """The value as the parameter's type holds it: an integer, or the nearest float32."""
    if ptype == INT32:
        return float(int(value))
    return float(struct.unpack("<f", struct.pack("<f", float(value)))[0])


def _float32(value: float) -> float:
    """The nearest float32; beyond its range (a file or query may hold 1e39) ±inf, which no range admits."""
    try:
        return float(struct.unpack("<f", struct.pack("<f", value))[0])
    except OverflowError:
        return math.copysign(math.inf, value)


def _close_to_bound(value: float, d: ParamDecl) -> bool:
    """float32 rounding of a bound (e.g. 0.1) must not make the bound itself unsettable."""
    tol = 1e-6 * max(1.0, abs(d.min), abs(d.max))
    return d.min - tol <= value <= d.max + tol
