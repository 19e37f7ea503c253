"""Offboard setpoint source: SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT from a GCS or companion, and its loss.

What PX4 takes (docs/mavlink.md#offboard-setpoints), per axis: a position is flown as given (with a velocity in
the same message as its feed-forward: P_d moves on at that velocity until the next setpoint); a velocity alone is
integrated into the position reference at the control rate (so the paper's position controllers track it); an
acceleration alone is integrated twice; yaw and yaw rate likewise. Ignored axes (type_mask bits) are NaN inside,
as in PX4. Frames: LOCAL_NED; BODY_NED for velocity and acceleration (rotated by the vehicle's yaw when
received, MAVSDK's ``set_velocity_body``); GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT and GLOBAL_TERRAIN_ALT_INT (the
ground is flat at home) for SET_POSITION_TARGET_GLOBAL_INT. Refused, with the reason: all of position, velocity
and acceleration ignored, FORCE_SET, a position in BODY_NED, any other frame, a used field outside its bounds.

The stream is *fresh* while a valid setpoint arrived within ``COM_OF_LOSS_T`` wall-clock seconds (PX4's offboard
timeout); a stale stream in OFFBOARD triggers ``COM_OBL_RC_ACT``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot.commander import Commander, Mode, failsafe_switch
from autopilot.services import bounds as B
from autopilot.setpoints import Setpoint
from quadsil_common.geo import Origin, geodetic_to_ned
from quadsil_common.mav import mavlink as M


@dataclass
class OffboardTarget:
    """Latest offboard setpoint in local NED (None: that part ignored; NaN components: axes ignored)."""

    p_ned_m: np.ndarray | None = None
    v_ned_m_s: np.ndarray | None = None
    a_ned_m_s2: np.ndarray | None = None
    yaw_rad: float | None = None
    yaw_rate_rad_s: float | None = None
    wall_s: float = -math.inf
    t_s: float = math.nan  # simulated time it arrived (the start of a position's feed-forward)
    euler_rad: np.ndarray | None = None  # SET_ATTITUDE_TARGET's attitude (ZYX angles of its q)
    body_rates_rad_s: np.ndarray | None = None  # SET_ATTITUDE_TARGET's body rates (when its attitude is ignored)
    thrust_01: float = math.nan  # SET_ATTITUDE_TARGET's collective thrust, a fraction of the maximum
    euler_now_rad: np.ndarray | None = None  # the vehicle's attitude when it arrived (where rates integrate from)


_T = M
_AXES = (
    (_T.POSITION_TARGET_TYPEMASK_X_IGNORE, _T.POSITION_TARGET_TYPEMASK_Y_IGNORE, _T.POSITION_TARGET_TYPEMASK_Z_IGNORE),
    (_T.POSITION_TARGET_TYPEMASK_VX_IGNORE, _T.POSITION_TARGET_TYPEMASK_VY_IGNORE,
     _T.POSITION_TARGET_TYPEMASK_VZ_IGNORE),
    (_T.POSITION_TARGET_TYPEMASK_AX_IGNORE, _T.POSITION_TARGET_TYPEMASK_AY_IGNORE,
     _T.POSITION_TARGET_TYPEMASK_AZ_IGNORE),
)
_FORCE = _T.POSITION_TARGET_TYPEMASK_FORCE_SET
GLOBAL_FRAMES = (M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


def _part(mask: int, bits, values) -> tuple[np.ndarray | None, list[bool]]:
    """One part's axes (NaN where the mask ignores them; None when it ignores all three) and which are used."""
    used = [not mask & b for b in bits]
    if not any(used):
        return None, used
    return np.array([float(v) if u else math.nan for u, v in zip(used, values, strict=True)]), used


def _checks(prefix: str, part, used, bound) -> list:
    names = ("x", "y", "z") if not prefix else (f"{prefix}x", f"{prefix}y", f"{prefix}z")
    if part is None:
        return []
    return [(f"offboard {n}", bound, x) for n, x, u in zip(names, part, used, strict=True) if u]


def _decode(msg, mask: int, wall_s: float, pos, pos_checks: list) -> OffboardTarget | str:
    """The parts of a position-target message; ``pos`` its position in local NED (None: ignored)."""
    t = OffboardTarget(wall_s=wall_s, p_ned_m=pos)
    t.v_ned_m_s, v_used = _part(mask, _AXES[1], (msg.vx, msg.vy, msg.vz))
    t.a_ned_m_s2, a_used = _part(mask, _AXES[2], (msg.afx, msg.afy, msg.afz))
    if not mask & M.POSITION_TARGET_TYPEMASK_YAW_IGNORE:
        t.yaw_rad = float(msg.yaw)
    if not mask & M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE:
        t.yaw_rate_rad_s = float(msg.yaw_rate)
    if t.p_ned_m is None and t.v_ned_m_s is None and t.a_ned_m_s2 is None:
        return "offboard setpoint needs a position, velocity or acceleration"
    if mask & _FORCE:
        return "offboard force setpoints unsupported (FORCE_SET)"
    checks = pos_checks + _checks("v", t.v_ned_m_s, v_used, B.OFFBOARD_VEL_M_S)
    checks += _checks("a", t.a_ned_m_s2, a_used, B.OFFBOARD_ACC_M_S2)
    if t.yaw_rad is not None:
        checks.append(("offboard yaw", B.OFFBOARD_YAW_RAD, t.yaw_rad))
    if t.yaw_rate_rad_s is not None:
        checks.append(("offboard yaw rate", B.OFFBOARD_YAW_RATE_RAD_S, t.yaw_rate_rad_s))
    return B.first_problem(*checks) or t


def decode_position_target(msg, wall_s: float, yaw_rad: float = 0.0) -> OffboardTarget | str:
    """OffboardTarget from SET_POSITION_TARGET_LOCAL_NED, or the reason it cannot be flown (a used field outside
    :mod:`autopilot.services.bounds`, NaN included: nothing invalid is stored). ``yaw_rad``: the vehicle's yaw,
    which turns BODY_NED velocities and accelerations into NED."""
    frame, mask = msg.coordinate_frame, int(msg.type_mask)
    if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
        return f"offboard frame {frame} unsupported (LOCAL_NED, BODY_NED)"
    pos, used = _part(mask, _AXES[0], (msg.x, msg.y, msg.z))
    if frame == M.MAV_FRAME_BODY_NED and pos is not None:
        return "offboard BODY_NED takes velocity or acceleration only"
    t = _decode(msg, mask, wall_s, pos, _checks("", pos, used, B.OFFBOARD_POS_M))
    if frame == M.MAV_FRAME_BODY_NED and not isinstance(t, str):
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        for part in (t.v_ned_m_s, t.a_ned_m_s2):
            if part is not None:  # forward/right → north/east; an ignored axis stays ignored
                fwd, right = part[0], part[1]
                f0, r0 = (0.0 if fwd != fwd else fwd), (0.0 if right != right else right)
                if fwd == fwd or right == right:
                    part[0], part[1] = c * f0 - s * r0, s * f0 + c * r0
    return t


_ATT_IGNORE = 128
_THRUST_IGNORE = 64
_RATE_BITS = (1, 2, 4)


def decode_attitude_target(msg, wall_s: float) -> OffboardTarget | str:
    """OffboardTarget from SET_ATTITUDE_TARGET: attitude (q) + thrust, or body rates + thrust (MAVSDK's
    ``set_attitude`` mask 7, ``set_attitude_rate`` mask 128), or the reason it cannot be flown. Thrust is
    normalised 0..1 (of the nominal maximum thrust 4 b ω_max²); every used field must be finite (PX4)."""
    mask = int(msg.type_mask)
    if mask & _THRUST_IGNORE or not 0.0 <= float(msg.thrust) <= 1.0:
        return f"offboard attitude needs a thrust in [0, 1], got {msg.thrust:g}"
    t = OffboardTarget(wall_s=wall_s, thrust_01=float(msg.thrust))
    if not mask & _ATT_IGNORE:
        q = np.asarray(msg.q, dtype=np.float64)
        n = float(np.sqrt(q @ q)) if np.all(np.isfinite(q)) else math.nan
        if not n > 0.5:
            return "offboard attitude quaternion not finite or not a rotation"
        w, x, y, z = q / n
        t.euler_rad = np.array([
            math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
            math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x)))),
            math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
        ])
        return t
    rates = [0.0 if mask & b else float(r) for b, r in
             zip(_RATE_BITS, (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate), strict=True)]
    if all(mask & b for b in _RATE_BITS):
        return "offboard attitude target needs an attitude or body rates"
    why = B.first_problem(*[(f"offboard body rate {k}", B.OFFBOARD_YAW_RATE_RAD_S, r)
                            for k, r in zip("pqr", rates, strict=True)])
    if why:
        return why
    t.body_rates_rad_s = np.array(rates)
    return t


def decode_position_target_global(msg, wall_s: float, origin: Origin, home_amsl_m: float) -> OffboardTarget | str:
    """OffboardTarget from SET_POSITION_TARGET_GLOBAL_INT (lat/lon degE7; alt AMSL, or above home in the relative
    and terrain frames), or the reason it cannot be flown."""
    frame, mask = msg.coordinate_frame, int(msg.type_mask)
    if frame not in GLOBAL_FRAMES:
        return f"offboard frame {frame} unsupported (GLOBAL_INT, GLOBAL_RELATIVE_ALT_INT, GLOBAL_TERRAIN_ALT_INT)"
    geo, used = _part(mask, _AXES[0], (msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt))
    pos, checks = None, []
    if geo is not None:
        lat, lon, alt = geo
        relative = frame != M.MAV_FRAME_GLOBAL_INT
        checks = [c for c, u in zip((("latitude", B.LAT_DEG, lat), ("longitude", B.LON_DEG, lon),
                                     ("altitude", B.ALT_REL_M if relative else B.ALT_AMSL_M, alt)), used, strict=True)
                  if u]
        why = B.first_problem(*checks)
        if why:
            return why
        amsl = home_amsl_m + alt if relative and alt == alt else alt
        n, e, d = geodetic_to_ned(origin, lat if lat == lat else origin.lat_deg, lon if lon == lon else origin.lon_deg,
                                  amsl if amsl == amsl else origin.alt_amsl_m)
        pos = np.array([n if used[0] else math.nan, e if used[1] else math.nan, d if used[2] else math.nan])
    return _decode(msg, mask, wall_s, pos, [])


class Offboard:
    """The OFFBOARD mode's source: the latest target, turned into P_d and ψ_d each control step."""

    airborne_start = False  # on the ground, OFFBOARD spins up from idle like any climb

    def __init__(self, dt_s: float) -> None:
        self.dt_s = dt_s
        self.target = OffboardTarget()
        self.ref_ned_m: np.ndarray | None = None  # the position reference being flown (NAV_CONTROLLER_OUTPUT)
        self.vel_ned_m_s = np.zeros(3)  # the reference's velocity (integrated from an acceleration setpoint)
        self.yaw_rad = 0.0
        self.att_rad: np.ndarray | None = None  # the attitude reference integrated from body rates

    def receive(self, target: OffboardTarget) -> None:
        self.target = target

    def fresh(self, wall_s: float, loss_t_s: float) -> bool:
        return wall_s - self.target.wall_s <= loss_t_s

    def waits_for_climb(self, mode: Mode) -> bool:  # noqa: ARG002
        return False

    def ready_to_climb(self) -> bool:
        """Armed on the ground in this source's mode, the climb may begin (only the sticks can say not yet)."""
        return True

    def activate(self, mode: Mode, now_s: float, here_ned_m: np.ndarray, yaw_here_rad: float) -> None:  # noqa: ARG002
        self.ref_ned_m = np.array(here_ned_m, dtype=np.float64)
        self.vel_ned_m_s = np.zeros(3)
        self.yaw_rad = yaw_here_rad

    def setpoint(self, now_s: float, here_ned_m: np.ndarray) -> Setpoint:
        """P_d, ψ_d of this control step, axis by axis (module docstring)."""
        t, dt = self.target, self.dt_s
        if self.ref_ned_m is None:
            self.activate(Mode.OFFBOARD, now_s, here_ned_m, self.yaw_rad)
        if t.thrust_01 == t.thrust_01:
            return self._attitude_setpoint(t, here_ned_m)
        self.att_rad = None
        p, v = self.ref_ned_m.copy(), self.vel_ned_m_s
        ahead = min(max(now_s - t.t_s, 0.0), 1.0) if t.t_s == t.t_s else 0.0  # feed-forward, at most 1 s
        for i in range(3):
            pi = t.p_ned_m[i] if t.p_ned_m is not None else math.nan
            vi = t.v_ned_m_s[i] if t.v_ned_m_s is not None else math.nan
            ai = t.a_ned_m_s2[i] if t.a_ned_m_s2 is not None else math.nan
            if pi == pi:
                v[i] = vi if vi == vi else 0.0
                p[i] = pi + v[i] * ahead
            elif vi == vi:
                v[i] = vi
                p[i] += vi * dt
            elif ai == ai:
                v[i] += ai * dt
                p[i] += v[i] * dt
            else:
                v[i] = 0.0  # nothing for this axis: hold it
        self.ref_ned_m = p
        if t.yaw_rad is not None:
            self.yaw_rad = t.yaw_rad
        elif t.yaw_rate_rad_s is not None:
            self.yaw_rad = math.remainder(self.yaw_rad + t.yaw_rate_rad_s * dt, 2 * math.pi)
        return Setpoint(self.ref_ned_m, self.yaw_rad)

    def _attitude_setpoint(self, t: OffboardTarget, here_ned_m: np.ndarray) -> Setpoint:
        """SET_ATTITUDE_TARGET: Θ_d as given, or integrated from the body rates (Θ̇ = W(Θ) Ω, Eq. 9) starting at
        the vehicle's attitude; the position reference follows the vehicle (so P_d is continuous afterwards)."""
        from autopilot.control.backstepping import euler_rate_matrix

        if t.euler_rad is not None:
            att = t.euler_rad
        else:
            if self.att_rad is None:
                self.att_rad = np.array(t.euler_now_rad if t.euler_now_rad is not None else (0.0, 0.0, self.yaw_rad))
            att = self.att_rad + euler_rate_matrix(self.att_rad) @ t.body_rates_rad_s * self.dt_s
            att[2] = math.remainder(att[2], 2 * math.pi)
            self.att_rad = att
        self.ref_ned_m = np.array(here_ned_m, dtype=np.float64)
        self.vel_ned_m_s = np.zeros(3)
        self.yaw_rad = float(att[2])
        return Setpoint(self.ref_ned_m, self.yaw_rad, attitude=np.array([att[0], att[1], att[2], t.thrust_01]))

    @staticmethod
    def on_lost(c: Commander, now_s: float, act: int) -> None:
        """The stream went stale in OFFBOARD: ``COM_OBL_RC_ACT``."""
        if act == 3 and c.home is not None:
            failsafe_switch(c, now_s, Mode.RTL, "Offboard lost: returning")
        elif act == 4:
            failsafe_switch(c, now_s, Mode.LAND, "Offboard lost: landing")
        elif act == 6:
            c.terminate(now_s)
        elif act == 7:
            c.disarm(now_s, force=True, why="offboard lost")
        elif act == 0 and c.manual_fresh:  # the sticks fly
            c.set_mode(Mode.POSCTL, "Offboard lost: position mode")
        elif act <= 2 and c.manual_fresh:  # 1 altitude, 2 stabilized (quadsil has no Stabilized): Altitude
            c.set_mode(Mode.ALTCTL, "Offboard lost: altitude mode")
        else:  # 5 hold, or 0-2 without manual input
            c.set_mode(Mode.HOLD, "Offboard lost: holding")
