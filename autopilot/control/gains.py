"""Every controller gain, declared once: name (≤ 16 chars, PX4 style), unit, range, default, meaning.

The parameter system reads PARAMS to build the MAVLink parameter table; `gains_from_params` turns a name →
value mapping into the packed float64 vector the jitted control step reads (no re-JIT when a value changes).

Symbol map to the seed paper ("Adaptive Tracking Control of a Quadrotor Unmanned Vehicle", Section 5): K →
SMC_K_XY / SMC_K_Z, λ → SMC_LAM_XY / SMC_LAM_Z, T_η → ADP_T_ETA, K1 → BS_K1_RP / BS_K1_Y, K2 → BS_K2_RP /
BS_K2_Y, T_ζ → BS_T_ZETA, r → TD_R_POS, TD_R_VEL, TD_R_ATT, TD_R_RATE (one per tracking differentiator; the
paper uses r = 30 for all). The paper's diagonal gains are equal on all axes; quadsil splits
horizontal/vertical (position) and roll-pitch/yaw (attitude), like PX4's MPC_XY_* / MPC_Z_* and
MC_ROLL/PITCH/YAW. Kind 'se3' (Lee, Leok, McClamroch 2010, se3.py): kx/m → SE3_KX_*, kv/m → SE3_KV_*, k_R/J →
SE3_KR_*, k_Ω/J → SE3_KW_*.

Presets (`PRESETS[preset][kind]` are overrides over the table defaults):
- `paper`: Section 5's values. adaptive: K = 1, λ = 2, K1 = K2 = 0.1, r = 30, T_η = T_ζ = 0.01, sign(s) (φ =
  0), naive steady-state motor voltage. nonadaptive: K = 3, K1 = K2 = 1.5, adaptation off, rest as adaptive.
  pid: the paper gives no values ("trial and error"); quadsil's hand-tuned ones, stable with the uncompensated
  0.2 s motor lag. se3 (geometric SE(3), not in the paper): the PID's values mapped onto its PD structure. The
  tilt limit is opened to 80° (the paper has none) and kept only as a guard against W's singularity.
- `default`: the fair tuning of every kind by `quadsil tune` (quadsil_lab/tune.py: same optimizer, cost and
  training trajectory for all four, motor-lag compensation on; docs/paper.md), shipped as the data file
  tuned_default.json beside this module and read once at import. A kind missing from that file gets the table
  defaults. `overrides` (name → value) go on top of any preset.
"""

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

# The controller kinds, in CTRL_TYPE order (0 adaptive, 1 non-adaptive, 2 PID, 3 geometric SE(3)): the one list every
# package imports.
KINDS = ("adaptive", "nonadaptive", "pid", "se3")

# ---- packed layout read by the control kernel (3 = one slot per axis x, y, z or roll, pitch, yaw) ----
_LAYOUT = (
    ("SMC_K", 3), ("SMC_LAM", 3), ("SMC_PHI", 1), ("T_ETA", 3), ("ETA_MAX", 1),
    ("BS_K1", 3), ("BS_K2", 3), ("T_ZETA", 3), ("ZETA_MAX", 1),
    ("R_POS", 3), ("R_VEL", 3), ("R_ATT", 3), ("R_RATE", 3),
    ("TILT_MAX", 1), ("THR_MIN", 1), ("MOT_COMP", 1), ("MOT_TAU", 1),
    ("PP_P", 3), ("PP_I", 3), ("PP_D", 3), ("PP_IMAX", 3),
    ("PA_P", 3), ("PA_I", 3), ("PA_D", 3), ("PA_IMAX", 3),
    ("SE3_KX", 3), ("SE3_KV", 3), ("SE3_KR", 3), ("SE3_KW", 3),
)
_OFFSETS = {}
_n = 0
for _name, _size in _LAYOUT:
    _OFFSETS[_name] = _n
    _n += _size
G_SIZE = _n
G_SMC_K = _OFFSETS["SMC_K"]
G_SMC_LAM = _OFFSETS["SMC_LAM"]
G_SMC_PHI = _OFFSETS["SMC_PHI"]
G_T_ETA = _OFFSETS["T_ETA"]
G_ETA_MAX = _OFFSETS["ETA_MAX"]
G_BS_K1 = _OFFSETS["BS_K1"]
G_BS_K2 = _OFFSETS["BS_K2"]
G_T_ZETA = _OFFSETS["T_ZETA"]
G_ZETA_MAX = _OFFSETS["ZETA_MAX"]
G_R_POS = _OFFSETS["R_POS"]
G_R_VEL = _OFFSETS["R_VEL"]
G_R_ATT = _OFFSETS["R_ATT"]
G_R_RATE = _OFFSETS["R_RATE"]
G_TILT_MAX = _OFFSETS["TILT_MAX"]
G_THR_MIN = _OFFSETS["THR_MIN"]
G_MOT_COMP = _OFFSETS["MOT_COMP"]
G_MOT_TAU = _OFFSETS["MOT_TAU"]
G_PP_P = _OFFSETS["PP_P"]
G_PP_I = _OFFSETS["PP_I"]
G_PP_D = _OFFSETS["PP_D"]
G_PP_IMAX = _OFFSETS["PP_IMAX"]
G_PA_P = _OFFSETS["PA_P"]
G_PA_I = _OFFSETS["PA_I"]
G_PA_D = _OFFSETS["PA_D"]
G_PA_IMAX = _OFFSETS["PA_IMAX"]
G_SE3_KX = _OFFSETS["SE3_KX"]
G_SE3_KV = _OFFSETS["SE3_KV"]
G_SE3_KR = _OFFSETS["SE3_KR"]
G_SE3_KW = _OFFSETS["SE3_KW"]

XY = (0, 1)
Z = (2,)
XYZ = (0, 1, 2)
RP = (0, 1)
YAW = (2,)


class Param(NamedTuple):
    """One gain as the GCS sees it."""

    name: str  # MAVLink param_id, ≤ 16 chars
    unit: str
    min: float
    max: float
    default: float
    meaning: str
    slot: str  # packed block it fills
    axes: tuple  # which axes of that block
    is_int: bool = False  # MAV_PARAM_TYPE_INT32 (a switch) rather than REAL32

    def slots(self) -> list[int]:
        return [_OFFSETS[self.slot] + a for a in self.axes]


def _p(name, unit, lo, hi, default, meaning, slot, axes=(0,), is_int=False) -> Param:
    return Param(name, unit, float(lo), float(hi), float(default), meaning, slot, tuple(axes), is_int)


PARAMS: tuple[Param, ...] = (
    # position: adaptive sliding mode, Eqs. (18)-(24)
    _p("SMC_K_XY", "m/s^2", 0, 50, 2.0, "switching gain K of Eq. (21), x and y", "SMC_K", XY),
    _p("SMC_K_Z", "m/s^2", 0, 50, 3.0, "switching gain K of Eq. (21), z", "SMC_K", Z),
    _p("SMC_LAM_XY", "1/s", 0.01, 50, 1.5,
       "sliding-surface slope lambda of Eq. (18), x and y", "SMC_LAM", XY),
    _p("SMC_LAM_Z", "1/s", 0.01, 50, 2.0, "sliding-surface slope lambda of Eq. (18), z", "SMC_LAM", Z),
    _p("SMC_PHI", "m/s", 0, 20, 0.5, "boundary layer phi: sat(s/phi) replaces sign(s) in Eq. (21); 0 = sign",
       "SMC_PHI"),
    _p("ADP_T_ETA", "1/s", 0, 100, 1.5, "adaptation gain T_eta of Eq. (24), all axes", "T_ETA", XYZ),
    # 6 m/s²: the Monte Carlo's heaviest plant needs 0.4 g = 3.9 m/s² (docs/paper.md), 1.5x that; 20 let η̂ wind
    # up to 17 m/s² braking from 5 m/s in Position mode and swing the vehicle ±2.5 m/s for 10 s
    _p("ADP_ETA_MAX", "m/s^2", 0, 1000, 6.0, "bound on each |eta_hat| (anti-windup of Eq. 24)", "ETA_MAX"),
    # attitude: adaptive command-filtered backstepping, Eqs. (33)-(52)
    _p("BS_K1_RP", "1/s", 0.01, 200, 8.0,
       "attitude-error gain K1 of Eqs. (37), (40), roll and pitch", "BS_K1", RP),
    _p("BS_K1_Y", "1/s", 0.01, 200, 3.0, "attitude-error gain K1 of Eqs. (37), (40), yaw", "BS_K1", YAW),
    _p("BS_K2_RP", "1/s", 0.01, 400, 25.0, "rate-error gain K2 of Eq. (48), roll and pitch", "BS_K2", RP),
    _p("BS_K2_Y", "1/s", 0.01, 400, 8.0, "rate-error gain K2 of Eq. (48), yaw", "BS_K2", YAW),
    _p("BS_T_ZETA", "1/s", 0, 1000, 40.0, "adaptation gain T_zeta of Eq. (52), all axes", "T_ZETA", XYZ),
    _p("BS_ZETA_MAX", "rad/s^2", 0, 10000, 100.0,
       "bound on each |zeta_hat| (anti-windup of Eq. 52)", "ZETA_MAX"),
    # tracking differentiators, Eq. (25) (discrete fhan form)
    _p("TD_R_POS", "m/s^2", 0.1, 1e4, 30.0,
       "r of the TD P_d -> dP_d/dt (bound on its acceleration)", "R_POS", XYZ),
    _p("TD_R_VEL", "m/s^3", 0.1, 1e4, 30.0,
       "r of the TD dP_d/dt -> d2P_d/dt2 (bound on its jerk)", "R_VEL", XYZ),
    _p("TD_R_ATT", "rad/s^2", 0.1, 1e5, 400.0, "r of the TD Theta_d -> dTheta_d/dt", "R_ATT", XYZ),
    _p("TD_R_RATE", "rad/s^3", 0.1, 1e6, 2000.0, "r of the command filter Omega_d -> Omega_c, dOmega_c/dt",
       "R_RATE", XYZ),
    # attitude reference limits, Eqs. (27)-(32)
    _p("ATT_TILT_MAX", "rad", 0.05, 1.55, 0.6,
       "largest tilt of the thrust axis the attitude reference asks for", "TILT_MAX"),
    _p("THR_MIN", "N", 0, 20, 0.5, "smallest thrust the attitude reference asks for", "THR_MIN"),
    # motors, Eq. (12)
    _p("MOT_LAG_COMP", "", 0, 1, 1, "1: invert Eq. (12) on a rotor observer; 0: steady-state voltage (paper)",
       "MOT_COMP", is_int=True),
    _p("MOT_TAU", "s", 0.004, 10, 0.03,
       "rotor-speed time constant asked for when MOT_LAG_COMP = 1", "MOT_TAU"),
    # conventional cascaded PID (kind 'pid')
    _p("PID_XY_P", "1/s^2", 0, 100, 2.5, "position PID: m/s^2 per m of error, x and y", "PP_P", XY),
    _p("PID_XY_I", "1/s^3", 0, 100, 0.6, "position PID integral gain, x and y", "PP_I", XY),
    _p("PID_XY_D", "1/s", 0, 100, 3.2, "position PID: m/s^2 per m/s of velocity error, x and y", "PP_D", XY),
    _p("PID_XY_IMAX", "m/s^2", 0, 20, 2.0, "position PID integral clamp, x and y", "PP_IMAX", XY),
    _p("PID_Z_P", "1/s^2", 0, 100, 4.0, "position PID: m/s^2 per m of error, z", "PP_P", Z),
    _p("PID_Z_I", "1/s^3", 0, 100, 1.0, "position PID integral gain, z", "PP_I", Z),
    _p("PID_Z_D", "1/s", 0, 100, 4.0, "position PID: m/s^2 per m/s of velocity error, z", "PP_D", Z),
    _p("PID_Z_IMAX", "m/s^2", 0, 20, 3.0, "position PID integral clamp, z", "PP_IMAX", Z),
    _p("PID_RP_P", "1/s^2", 0, 10000, 150.0,
       "attitude PID: rad/s^2 per rad of error, roll and pitch", "PA_P", RP),
    _p("PID_RP_I", "1/s^3", 0, 10000, 20.0, "attitude PID integral gain, roll and pitch", "PA_I", RP),
    _p("PID_RP_D", "1/s", 0, 1000, 20.0,
       "attitude PID: rad/s^2 per rad/s of rate error, roll and pitch", "PA_D", RP),
    _p("PID_RP_IMAX", "rad/s^2", 0, 1000, 20.0, "attitude PID integral clamp, roll and pitch", "PA_IMAX", RP),
    _p("PID_Y_P", "1/s^2", 0, 10000, 25.0, "attitude PID: rad/s^2 per rad of error, yaw", "PA_P", YAW),
    _p("PID_Y_I", "1/s^3", 0, 10000, 2.0, "attitude PID integral gain, yaw", "PA_I", YAW),
    _p("PID_Y_D", "1/s", 0, 1000, 8.0, "attitude PID: rad/s^2 per rad/s of rate error, yaw", "PA_D", YAW),
    _p("PID_Y_IMAX", "rad/s^2", 0, 1000, 5.0, "attitude PID integral clamp, yaw", "PA_IMAX", YAW),
    # geometric tracking control on SE(3) (kind 'se3', Lee et al. 2010; gains divided by mass and inertia)
    _p("SE3_KX_XY", "1/s^2", 0, 100, 4.0, "SE(3) position gain kx/m of Eq. (12), x and y", "SE3_KX", XY),
    _p("SE3_KX_Z", "1/s^2", 0, 100, 6.0, "SE(3) position gain kx/m of Eq. (12), z", "SE3_KX", Z),
    _p("SE3_KV_XY", "1/s", 0, 100, 3.2, "SE(3) velocity gain kv/m of Eq. (12), x and y", "SE3_KV", XY),
    _p("SE3_KV_Z", "1/s", 0, 100, 4.5, "SE(3) velocity gain kv/m of Eq. (12), z", "SE3_KV", Z),
    _p("SE3_KR_RP", "1/s^2", 0, 10000, 150.0,
       "SE(3) attitude gain k_R/J of Eq. (16) on e_R, roll and pitch", "SE3_KR", RP),
    _p("SE3_KR_Y", "1/s^2", 0, 10000, 25.0, "SE(3) attitude gain k_R/J of Eq. (16) on e_R, yaw", "SE3_KR", YAW),
    _p("SE3_KW_RP", "1/s", 0, 1000, 20.0,
       "SE(3) rate gain k_Omega/J of Eq. (16) on e_Omega, roll and pitch", "SE3_KW", RP),
    _p("SE3_KW_Y", "1/s", 0, 1000, 8.0, "SE(3) rate gain k_Omega/J of Eq. (16) on e_Omega, yaw", "SE3_KW", YAW),
)
PARAM_BY_NAME: dict[str, Param] = {p.name: p for p in PARAMS}


def _check_table() -> None:
    covered = np.zeros(G_SIZE, dtype=int)
    for p in PARAMS:
        assert len(p.name) <= 16, p.name
        assert p.min <= p.default <= p.max, p.name
        for s in p.slots():
            covered[s] += 1
    assert np.all(covered == 1), "every packed slot must be set by exactly one parameter"


_check_table()

_PAPER_COMMON = {
    "SMC_PHI": 0.0,
    "TD_R_POS": 30.0,
    "TD_R_VEL": 30.0,
    "TD_R_ATT": 30.0,
    "TD_R_RATE": 30.0,
    "ADP_ETA_MAX": 1000.0,
    "BS_ZETA_MAX": 10000.0,
    "ATT_TILT_MAX": math.radians(80.0),
    "MOT_LAG_COMP": 0,
}
_PAPER_ADAPTIVE = {
    **_PAPER_COMMON,
    "SMC_K_XY": 1.0, "SMC_K_Z": 1.0,
    "SMC_LAM_XY": 2.0, "SMC_LAM_Z": 2.0,
    "BS_K1_RP": 0.1, "BS_K1_Y": 0.1,
    "BS_K2_RP": 0.1, "BS_K2_Y": 0.1,
    "ADP_T_ETA": 0.01, "BS_T_ZETA": 0.01,
}
_PAPER_NONADAPTIVE = {
    **_PAPER_ADAPTIVE,
    "SMC_K_XY": 3.0, "SMC_K_Z": 3.0,
    "BS_K1_RP": 1.5, "BS_K1_Y": 1.5,
    "BS_K2_RP": 1.5, "BS_K2_Y": 1.5,
}
# Hand-tuned for the uncompensated ~0.2 s motor lag (the paper's PID values are not published).
_PAPER_PID = {
    **_PAPER_COMMON,
    "PID_XY_P": 2.0, "PID_XY_I": 0.3, "PID_XY_D": 2.5, "PID_XY_IMAX": 2.0,
    "PID_Z_P": 3.0, "PID_Z_I": 0.5, "PID_Z_D": 3.0, "PID_Z_IMAX": 3.0,
    "PID_RP_P": 100.0, "PID_RP_I": 4.0, "PID_RP_D": 20.0, "PID_RP_IMAX": 10.0,
    "PID_Y_P": 9.0, "PID_Y_I": 0.5, "PID_Y_D": 5.0, "PID_Y_IMAX": 5.0,
}
# Not in the paper either: the PID's stand-in values mapped onto Eq. (16)'s PD structure (P -> k, D -> k_Omega).
_PAPER_SE3 = {
    **_PAPER_COMMON,
    "SE3_KX_XY": 2.0, "SE3_KV_XY": 2.5, "SE3_KX_Z": 3.0, "SE3_KV_Z": 3.0,
    "SE3_KR_RP": 100.0, "SE3_KW_RP": 20.0, "SE3_KR_Y": 9.0, "SE3_KW_Y": 5.0,
}

TUNED_FILE = Path(__file__).with_name("tuned_default.json")


def _tuned_default() -> dict[str, dict[str, float]]:
    """The `default` preset from TUNED_FILE: each kind's tuned values (over the table defaults).

    A developer regenerates the file with ``quadsil tune --write autopilot/control/tuned_default.json``."""
    out = {kind: {} for kind in KINDS}
    if TUNED_FILE.exists():
        data = json.loads(TUNED_FILE.read_text())
        for kind in KINDS:
            out[kind] = dict(data.get(kind, {}).get("values") or {})
    return out


PRESETS: dict[str, dict[str, dict[str, float]]] = {
    "paper": {"adaptive": _PAPER_ADAPTIVE, "nonadaptive": _PAPER_NONADAPTIVE, "pid": _PAPER_PID, "se3": _PAPER_SE3},
    "default": _tuned_default(),
}


@dataclass(frozen=True)
class Gains:
    """A complete, validated gain set: the values by name and the packed vector the kernel reads.

    Python-side only (the jitted step reads `vec`); `gains["SMC_K_XY"]` reads one value.
    """

    values: Mapping[str, float]  # name -> float, every PARAMS entry (read-only)
    vec: np.ndarray  # (G_SIZE,) float64

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def with_overrides(self, overrides: Mapping[str, float]) -> "Gains":
        return gains_from_params(overrides, base=self.values)


def validate_param(name: str, value) -> float:
    """`value` as float if `name` is a gain and `value` a finite number in its range; ValueError otherwise."""
    p = PARAM_BY_NAME.get(name)
    if p is None:
        raise ValueError(f"unknown gain {name!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{name}: {v} is not finite")
    if not p.min <= v <= p.max:
        raise ValueError(f"{name}: {v} outside [{p.min}, {p.max}] {p.unit}")
    if p.is_int and v != round(v):
        raise ValueError(f"{name}: {v} must be an integer")
    return v


def defaults() -> dict[str, float]:
    return {p.name: p.default for p in PARAMS}


def preset_values(preset: str = "default", kind: str = "adaptive") -> dict[str, float]:
    """Every gain's value for a preset and controller kind (table defaults + the preset's overrides)."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; choose from {sorted(PRESETS)}")
    if kind not in KINDS:
        raise ValueError(f"unknown controller kind {kind!r}; choose from {KINDS}")
    return {**defaults(), **{k: float(v) for k, v in PRESETS[preset][kind].items()}}


def gains_from_params(params: Mapping[str, float], base: Mapping[str, float] | None = None) -> Gains:
    """Validate `params` (name → value) merged over `base` (default: the table defaults) and pack them."""
    values = dict(defaults() if base is None else base)
    values.update(params)
    checked = {name: validate_param(name, v) for name, v in values.items()}
    missing = [p.name for p in PARAMS if p.name not in checked]
    if missing:
        raise ValueError(f"missing gains: {missing}")
    vec = np.empty(G_SIZE)
    for p in PARAMS:
        for s in p.slots():
            vec[s] = checked[p.name]
    return Gains(MappingProxyType(checked), vec)


def make_gains(kind: str = "adaptive", preset: str = "default",
               overrides: Mapping[str, float] | None = None) -> Gains:
    """Gains of a preset for a controller kind, with optional name → value overrides merged on top."""
    return gains_from_params(overrides or {}, base=preset_values(preset, kind))
