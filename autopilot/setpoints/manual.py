"""Manual control source: MANUAL_CONTROL sticks (QGC's virtual joystick, MAVSDK ManualControl) in Position and
Altitude modes.

Sticks (MAVLink, PX4's reading, docs/mavlink.md#manual-control): x pitch (forward +) and y roll (right +) in
±1000, r yaw (clockwise +) in ±1000, z throttle 0..1000 (PX4), INT16_MAX = that axis invalid (centred). Each
axis has ``MAN_DEADZONE`` around its centre. Both modes: the throttle is a climb (up to ``MPC_Z_VEL_MAX_UP``) or
descent (``MPC_Z_VEL_MAX_DN``) rate around mid-stick, the yaw stick a yaw rate up to ``MPC_MAN_Y_MAX``, both
integrated into the altitude and heading references, so centred sticks hold altitude and heading.

- **Position** (PX4 POSCTL): the horizontal sticks are a velocity in the body's heading frame up to
  ``MPC_VEL_MANUAL``, integrated into the paper's position reference P_d: centred sticks hold the position.
- **Altitude** (PX4 ALTCTL): the horizontal sticks are a tilt, up to ``MPC_MAN_TILT_MAX`` at full stick (roll
  right, pitch forward), flown as an attitude setpoint; the horizontal position is neither used nor held (no
  GPS needed; centred sticks level the vehicle and it drifts with the wind, as in PX4). The collective thrust
  holds the altitude reference by the paper's sliding-mode law on the vertical axis alone (Eqs. 18, 21, 24 with
  SMC_K_Z, SMC_LAM_Z, SMC_PHI, ADP_T_ETA, ADP_ETA_MAX) and Eq. (32)'s T = m (g − u_z) / (cos φ_d cos θ_d);
  the adaptive estimate starts where the previous mode's thrust leaves it (no jump on entry).

- **Descend** (PX4's Descend, reported as AUTO.LAND; the flight's Land while no position is known): Altitude
  mode's law with the sticks ignored: level, the heading held, down at ``MPC_LAND_SPEED``.

On the ground the vehicle takes off once the throttle is above 62.5 % (PX4). Input older than ``COM_RC_LOSS_T``
(wall clock) is lost: ``NAV_RCL_ACT`` (1 hold, 2 return, 3 land, 5 terminate, 6 disarm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.commander import Commander, Mode, failsafe_switch
from autopilot.control.nominal import NominalModel
from autopilot.setpoints import Setpoint

INVALID = 32767  # INT16_MAX: the axis is not sent
TAKEOFF_THROTTLE = 0.625  # PX4 Position mode takes off above this
ALT_LEAD_MAX_M = 1.0  # Altitude: the altitude reference stays this close to the vehicle (no wind-up into the ground)


@dataclass
class Sticks:
    """Normalised sticks: x, y, r in [-1, 1], throttle in [0, 1]; ``wall_s`` when they arrived."""

    x: float = 0.0
    y: float = 0.0
    throttle: float = 0.5
    r: float = 0.0
    wall_s: float = -math.inf


def decode_manual_control(msg, wall_s: float) -> Sticks | str:
    """Sticks from MANUAL_CONTROL, or the reason they cannot be taken (an axis outside its range)."""
    out = Sticks(wall_s=wall_s)
    for name, lo, hi in (("x", -1000, 1000), ("y", -1000, 1000), ("z", 0, 1000), ("r", -1000, 1000)):
        v = int(getattr(msg, name))
        if v == INVALID:
            continue
        if not lo <= v <= hi:
            return f"MANUAL_CONTROL {name} {v} outside [{lo}, {hi}]"
        if name == "z":
            out.throttle = v / 1000.0
        else:
            setattr(out, name, v / 1000.0)
    return out


def _sat(x: float, width: float) -> float:
    """sat(x / width), sign(x) for width 0 (position_smc.sat, in plain Python)."""
    if width > 0.0:
        return min(max(x / width, -1.0), 1.0)
    return math.copysign(1.0, x) if x else 0.0


def _dead(v: float, zone: float) -> float:
    """``v`` with a deadzone around 0, rescaled so that full stick is still 1."""
    if abs(v) <= zone:
        return 0.0
    return math.copysign((abs(v) - zone) / (1.0 - zone), v) if zone < 1.0 else 0.0


class ManualControl:
    """Position and Altitude modes' source: the latest sticks, integrated into the references each control step.

    ``last_thrust_n()`` is the collective thrust of the previous control step (NaN if unknown) and
    ``nominal()`` the controller's nominal model; Altitude mode needs both (its own thrust law)."""

    airborne_start = False

    def __init__(self, dt_s: float, prm, last_thrust_n=None, nominal=None) -> None:
        self.dt_s, self.prm = dt_s, prm
        self.last_thrust_n = last_thrust_n or (lambda: math.nan)
        self.nominal = nominal or NominalModel
        self.sticks = Sticks()
        self.mode = Mode.POSCTL
        self.ref_ned_m: np.ndarray | None = None
        self.yaw_rad = 0.0
        self.eta_z = 0.0  # Altitude: the adaptive estimate η̂_z of Eq. (24), m/s²

    def receive(self, sticks: Sticks) -> None:
        self.sticks = sticks

    def fresh(self, wall_s: float) -> bool:
        return wall_s - self.sticks.wall_s <= self.prm["COM_RC_LOSS_T"]

    def waits_for_climb(self, mode: Mode) -> bool:  # noqa: ARG002
        return False

    def ready_to_climb(self) -> bool:
        return self.sticks.throttle > TAKEOFF_THROTTLE

    def activate(self, mode: Mode, now_s: float, here_ned_m: np.ndarray, yaw_here_rad: float) -> None:  # noqa: ARG002
        self.mode = mode if mode in (Mode.ALTCTL, Mode.LAND) else Mode.POSCTL  # LAND: descend (no position)
        self.ref_ned_m = np.array(here_ned_m, dtype=np.float64)
        self.yaw_rad = yaw_here_rad
        self.eta_z = math.nan  # set from the last thrust on the first Altitude step (bumpless)

    def _rates(self) -> tuple[float, float, float, float]:
        """(forward, right, vertical NED m/s, yaw rad/s) of the current sticks after the deadzone; descending,
        level at ``MPC_LAND_SPEED`` whatever the sticks say."""
        s, prm = self.sticks, self.prm
        if self.mode is Mode.LAND:
            return 0.0, 0.0, prm["MPC_LAND_SPEED"], 0.0
        zone = prm["MAN_DEADZONE"]
        climb = _dead(2.0 * s.throttle - 1.0, zone)
        vz = -climb * (prm["MPC_Z_VEL_MAX_UP"] if climb > 0 else prm["MPC_Z_VEL_MAX_DN"])  # NED: up is −z
        return _dead(s.x, zone), _dead(s.y, zone), vz, _dead(s.r, zone) * math.radians(prm["MPC_MAN_Y_MAX"])

    def setpoint(self, now_s: float, here_ned_m: np.ndarray, meas=None) -> Setpoint:
        if self.ref_ned_m is None:
            self.activate(self.mode, now_s, here_ned_m, self.yaw_rad)
        dt = self.dt_s
        fwd, right, vz, yaw_rate = self._rates()
        self.yaw_rad = math.remainder(self.yaw_rad + yaw_rate * dt, 2 * math.pi)
        if self.mode is not Mode.POSCTL and meas is not None:
            return self._altitude(meas, fwd, right, vz)
        c, sn = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        vmax = self.prm["MPC_VEL_MANUAL"]
        v = np.array([(c * fwd - sn * right) * vmax, (sn * fwd + c * right) * vmax, vz])
        self.ref_ned_m = self.ref_ned_m + v * dt
        return Setpoint(self.ref_ned_m, self.yaw_rad, takeoff=False, landing=vz > 0.0)

    def _altitude(self, meas, fwd: float, right: float, vz_d: float) -> Setpoint:
        """Altitude mode's attitude setpoint: stick tilt, and the thrust of the vertical sliding-mode law."""
        prm, dt = self.prm, self.dt_s
        z, vz = float(meas.p_ned_m[2]), float(meas.v_ned_m_s[2])
        ref = self.ref_ned_m
        ref[0], ref[1] = float(meas.p_ned_m[0]), float(meas.p_ned_m[1])  # the horizontal is not held
        ref[2] = min(max(ref[2] + vz_d * dt, z - ALT_LEAD_MAX_M), z + ALT_LEAD_MAX_M)
        mag = math.hypot(fwd, right)
        scale = math.radians(prm["MPC_MAN_TILT_MAX"]) / max(mag, 1.0)  # a diagonal full stick is full tilt
        phi_d, theta_d = right * scale, -fwd * scale  # roll right, pitch nose-down to fly forward
        nom = self.nominal()
        m, g = nom.mass_kg, nom.g_m_s2
        lam, k, width = prm["SMC_LAM_Z"], prm["SMC_K_Z"], prm["SMC_PHI"]
        e, de = z - ref[2], vz - vz_d  # P̃_z, dP̃_z/dt (P̈_d = 0: the reference moves at constant rate)
        s = de + lam * e  # Eq. (18)
        sw = k * _sat(s, width)
        tilt = math.cos(phi_d) * math.cos(theta_d)
        if not math.isfinite(self.eta_z):
            # bumpless: η̂ such that the law, with the reference at rest where it is, asks for the thrust the previous
            # mode flew last step; a climb or descent the sticks (or Descend) ask for then acts from that thrust
            t_prev = self.last_thrust_n()
            sw0, de0 = k * _sat(vz + lam * e, width), vz
            u_prev = g - t_prev * tilt / m if math.isfinite(t_prev) else -sw0 - lam * de0
            self.eta_z = -u_prev - sw0 - lam * de0
        u = -sw - self.eta_z - lam * de  # Eq. (21)
        eta_max = prm["ADP_ETA_MAX"]
        self.eta_z = min(max(self.eta_z + dt * prm["ADP_T_ETA"] * s, -eta_max), eta_max)  # Eq. (24)
        thrust_n = m * (g - u) / tilt  # Eq. (32) along the tilted thrust axis
        thrust_01 = min(max(thrust_n / nom.thrust_max_n, 0.0), 1.0)
        return Setpoint(ref, self.yaw_rad, takeoff=False, landing=vz_d > 0.0,
                        attitude=np.array([phi_d, theta_d, self.yaw_rad, thrust_01]))

    @staticmethod
    def on_lost(c: Commander, now_s: float, act: int) -> None:
        """The sticks went silent in Position mode: ``NAV_RCL_ACT`` (PX4's codes, as NAV_DLL_ACT's)."""
        if act == 2 and c.home is not None:
            failsafe_switch(c, now_s, Mode.RTL, "Manual control lost: returning")
        elif act in (2, 3):
            failsafe_switch(c, now_s, Mode.LAND, "Manual control lost: landing")
        elif act == 5:
            c.terminate(now_s)
        elif act == 6:
            c.disarm(now_s, force=True, why="manual control lost")
        else:
            c.set_mode(Mode.HOLD, "Manual control lost: holding")
