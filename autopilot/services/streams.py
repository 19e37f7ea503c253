"""Telemetry streams: message builders, PX4-like default rates per link, message intervals.

Rates and consumers: docs/mavlink.md#streams-and-default-rates.

Rates are in **simulated** time (a stream at 15 Hz sends 15 messages per simulated second, so it scales with
the simulator's ``--speed``); when the simulator is stalled or absent the runtime advances the stream clock
with the wall clock, so a GCS keeps seeing telemetry. Each link has its own :class:`StreamScheduler`: the GCS
link starts with PX4's ``MAVLINK_MODE_NORMAL`` rates, the API link with (trimmed) ``MAVLINK_MODE_ONBOARD``
rates, and ``SET_MESSAGE_INTERVAL`` changes the rate on the link it arrives on (−1 off, 0 default, > 0
interval in µs).

Builders take the vehicle's read-only view ``v`` (:class:`autopilot.service_view.ServiceView`: ``v.commander``,
``v.meas``, ``v.sim_time_s``, ``v.odometry``, ``v.gps``...) and return a message, or None when there is nothing
to say yet (e.g. no HIL_GPS received).

Content notes: positions, attitude and velocities are the ground truth the controller uses (ODOMETRY), global
coordinates from the shared origin (``quadsil_common.geo``); GPS_RAW_INT is the simulator's raw HIL_GPS;
SERVO_OUTPUT_RAW is 1000 + 1000·cmd µs per motor; POSITION_TARGET_LOCAL_NED is the controller's P_d and ψ_d
(POSITION_TARGET_GLOBAL_INT the same, geodetic);
ATTITUDE_TARGET the attitude loop's Θ_d, Ω_c and normalised thrust (only while the controller flies);
NAV_CONTROLLER_OUTPUT the navigator's leg (only while flying); ALTITUDE and ESTIMATOR_STATUS the ground-truth
state; SYS_STATUS' ``PREARM_CHECK`` health bit is set when arming would pass (MAVSDK ``is_armable``), its
``GEOFENCE`` bits say whether a fence is enforced and breached (:func:`sys_status`); FENCE_STATUS (1 Hz on both
links, only while a fence is enforced) the breach state of :class:`autopilot.geofence.GeofenceMonitor`.

The less common streams follow PX4 ``Mavlink::configure_streams_to_default`` too: ATTITUDE_TARGET 2 / 10 Hz,
ALTITUDE 1 / 10 Hz, ESTIMATOR_STATUS 0.5 / 1 Hz, NAV_CONTROLLER_OUTPUT 1 / 10 Hz, POSITION_TARGET_GLOBAL_INT
1 / 10 Hz, GPS_GLOBAL_ORIGIN 0.1 / 1 Hz (GCS / API link).
"""

from __future__ import annotations

import math
import sys
import time
import traceback
from collections.abc import Callable

import numpy as np

from autopilot.estimator.source import status_fields as est_status
from autopilot.links import STREAM
from autopilot.mission.protocol import mission_current_message
from autopilot.services import standard_modes
from autopilot.services.identity import autopilot_version, heartbeat, protocol_version
from quadsil_common.geo import ned_to_geodetic
from quadsil_common.mav import mavlink

M = mavlink
_HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
UINT16_MAX = 65535
INT16_MAX = 32767

NORMAL_RATES_HZ: dict[int, float] = {  # PX4 MAVLINK_MODE_NORMAL (GCS link, 14550)
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 15.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 10.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 1.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 5.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 4.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 1.5,
    M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 2.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 1.0,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 0.5,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: 1.0,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 0.1,
    M.MAVLINK_MSG_ID_FENCE_STATUS: 1.0,
    M.MAVLINK_MSG_ID_CURRENT_MODE: 0.5,  # standard modes (PX4 ~0.5 Hz, and on every change: runtime)
    M.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: 0.3,
}
ONBOARD_RATES_HZ: dict[
    int, float
] = {  # PX4 MAVLINK_MODE_ONBOARD (API link, 14540), trimmed for a Python vehicle
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 5.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 10.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 50.0,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 10.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 10.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 10.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: 10.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 0.5,
    M.MAVLINK_MSG_ID_HOME_POSITION: 0.5,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: 10.0,
    M.MAVLINK_MSG_ID_ALTITUDE: 10.0,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: 1.0,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: 10.0,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: 1.0,
    M.MAVLINK_MSG_ID_FENCE_STATUS: 1.0,
    M.MAVLINK_MSG_ID_CURRENT_MODE: 0.5,  # standard modes (PX4 ~0.5 Hz, and on every change: runtime)
    M.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: 0.3,
}
LINK_DEFAULTS = {"normal": NORMAL_RATES_HZ, "onboard": ONBOARD_RATES_HZ}

SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | M.MAV_SYS_STATUS_AHRS
    | M.MAV_SYS_STATUS_SENSOR_BATTERY
    | M.MAV_SYS_STATUS_PREARM_CHECK
)
_SIM_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG
    | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_AHRS
)


class StreamScheduler:
    """Per-link message intervals on the stream clock (seconds); ``due(t)`` returns the ids to send now.

    Due times lie on each stream's own grid, the multiples of its period on the stream clock, so streams at
    the same rate go out in the same control step: ATTITUDE with ATTITUDE_TARGET and LOCAL_POSITION_NED with
    POSITION_TARGET_LOCAL_NED carry the same ``time_boot_ms`` and a GCS pairs them exactly. A stream whose
    interval was just set is sent at once, then on its grid from at least one period later (two messages are
    never closer than the interval); a stream clock that jumps ahead (stalled simulator) gives one message,
    not a burst; time going back re-arms every stream.
    """

    _TOL = 1e-6  # in periods: float rounding of the accumulated stream clock

    def __init__(self, defaults_hz: dict[int, float], min_interval_s: float = 0.0):
        self.defaults_s = {mid: 1.0 / hz for mid, hz in defaults_hz.items() if hz > 0}
        self.interval_s: dict[int, float] = dict(self.defaults_s)
        self._next_k: dict[int, int] = {}  # index of the next due time on the stream's grid
        self.min_interval_s = min_interval_s
        # Below this stream time nothing is due (a little before the earliest due time, so that the exact
        # test in the loop decides near a boundary); most control steps are then answered without the loop.
        self._quiet_until = -math.inf
        self._last_t = -math.inf

    def set_interval_us(self, msg_id: int, interval_us: float) -> str | None:
        """SET_MESSAGE_INTERVAL: −1 disable, 0 default, > 0 interval. Returns a refusal reason or None."""
        if msg_id not in BUILDERS:
            return f"message {msg_id} cannot be streamed"
        if not math.isfinite(interval_us):
            return "interval not a number"
        if interval_us == -1:
            self.interval_s.pop(msg_id, None)
        elif interval_us == 0:
            if msg_id in self.defaults_s:
                self.interval_s[msg_id] = self.defaults_s[msg_id]
            else:
                self.interval_s.pop(msg_id, None)
        elif interval_us > 0:
            s = interval_us * 1e-6
            if s < self.min_interval_s * 0.999:
                return f"interval {interval_us:.0f} us shorter than the control period"
            self.interval_s[msg_id] = s
        else:
            return f"interval {interval_us:g} us invalid"
        self._next_k.pop(msg_id, None)
        self._quiet_until = -math.inf
        return None

    def interval_us(self, msg_id: int) -> int:
        """MESSAGE_INTERVAL.interval_us: −1 disabled, 0 not available, else µs."""
        if msg_id in self.interval_s:
            return int(round(self.interval_s[msg_id] * 1e6))
        return -1 if msg_id in BUILDERS or msg_id == M.MAVLINK_MSG_ID_HEARTBEAT else 0

    def due(self, t_s: float) -> list[int]:
        if self._last_t <= t_s < self._quiet_until:
            self._last_t = t_s
            return []
        self._last_t = t_s
        out, self._quiet_until = self._step(self.interval_s.items(), t_s)
        return out

    def heartbeat_due(self, t_s: float) -> bool:
        """:meth:`due` for HEARTBEAT alone, the other streams left where they are (a link where only the
        heartbeat goes: every destination closed); they are due at once when :meth:`due` is asked again. The
        heartbeat's next due time only moves later, so ``_quiet_until`` stays a lower bound."""
        period = self.interval_s.get(_HEARTBEAT)
        return period is not None and bool(self._step(((_HEARTBEAT, period),), t_s)[0])

    def _step(self, streams, t_s: float) -> tuple[list[int], float]:
        """The ``(id, period)`` of ``streams`` due at ``t_s``, each moved to its next grid point, and the
        earliest next due time among them."""
        out = []
        quiet = math.inf
        tol = self._TOL
        next_k = self._next_k
        for mid, period in streams:
            x = t_s / period  # stream time in periods
            k = next_k.get(mid)
            if k is None or x < k - 2:  # new, re-armed, or time went back: now, then a full period or more
                out.append(mid)
                k = next_k[mid] = math.ceil(x + 1.0 - tol)
            elif x >= k - tol:  # due: the next grid point after now (no burst after a stall)
                out.append(mid)
                k = next_k[mid] = math.floor(x + tol) + 1
            quiet = min(quiet, (k - 2.0 * tol) * period)
        return out, quiet


# ------------------------------------------------------------------------------------------------------------
# builders


def _boot_ms(v) -> int:
    return (v.sim_time_usec // 1000) & 0xFFFFFFFF


def _meas(v):
    return v.meas


# Integer fields take what they can carry: a value beyond the field's range is sent as the range's end (a vehicle
# at 400 m/s reports 327.67 m/s, never a packing error), NaN as 0. docs/security.md lists the clamped fields.
I16, I32, U16 = (-(2**15), 2**15 - 1), (-(2**31), 2**31 - 1), (0, 2**16 - 1)


def _int(x: float, span: tuple[int, int]) -> int:
    if x != x:
        return 0
    lo, hi = span
    return lo if x <= lo else hi if x >= hi else int(round(x))


def sys_status(v):
    """SYS_STATUS. Sensors and controllers are present and enabled; health follows the simulator link, the
    state, GPS, pre-arm checks, battery failsafes, flight termination and the failure detector (AHRS for an
    attitude failure, motor outputs for a motor that does not follow its command).

    Geofence: present while a fence plan is stored or a GF_MAX_* limit is set, enabled while it is also enforced
    (GF_ACTION ≠ 0), healthy unless breached (PX4). MAVProxy's fence module says "fence present" after an
    upload and "fence breach" only in a breach.
    """
    c = v.commander
    b = v.battery
    present, enabled = SENSORS, SENSORS
    health = SENSORS | M.MAV_SYS_STATUS_GEOFENCE
    if _fence_present(v):
        present |= M.MAV_SYS_STATUS_GEOFENCE
        if v.prm["GF_ACTION"] != 0:
            enabled |= M.MAV_SYS_STATUS_GEOFENCE
            if c.geofence.breached:
                health &= ~M.MAV_SYS_STATUS_GEOFENCE
    if not (c.sim_alive and c.state_valid):
        health &= ~_SIM_SENSORS
    if not v.gps_ok():
        health &= ~M.MAV_SYS_STATUS_SENSOR_GPS
    if c.prearm_failures() and not c.armed:
        health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
    if c.failsafes and any(x.name.startswith("BATTERY") for x in c.failsafes):
        health &= ~M.MAV_SYS_STATUS_SENSOR_BATTERY
    if c.terminated:
        health &= ~M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    fd = getattr(v, "failure_detector", None)
    if fd is not None:  # autopilot.failure_detector: attitude beyond FD_FAIL_R/P, a motor not following
        if fd.status:
            health &= ~M.MAV_SYS_STATUS_AHRS
        if fd.motors_failed:
            health &= ~M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    volt = _int(b.voltage_v * 1000, U16) if math.isfinite(b.voltage_v) else UINT16_MAX
    return M.MAVLink_sys_status_message(
        onboard_control_sensors_present=present,
        onboard_control_sensors_enabled=enabled,
        onboard_control_sensors_health=health,
        load=int(min(v.load, 1.0) * 1000),
        voltage_battery=min(volt, UINT16_MAX),
        current_battery=_int(b.current_a * 100, I16),
        battery_remaining=int(round(b.remaining * 100)),
        drop_rate_comm=0,
        errors_comm=v.bad_packets() & 0xFFFF,
        errors_count1=0,
        errors_count2=0,
        errors_count3=0,
        errors_count4=0,
        onboard_control_sensors_present_extended=0,
        onboard_control_sensors_enabled_extended=0,
        onboard_control_sensors_health_extended=0,
    )


def _fence_present(v) -> bool:
    prm = v.prm
    return len(v.plans.fence) > 0 or prm["GF_MAX_HOR_DIST"] > 0.0 or prm["GF_MAX_VER_DIST"] > 0.0


def fence_status(v):
    """FENCE_STATUS while a fence is enforced (None otherwise): breached now (the position or, with GF_PREDICT,
    the stopping point), how often, the latest breach's type and time (ms since boot, simulated)."""
    if v.prm["GF_ACTION"] == 0 or not _fence_present(v):
        return None
    g = v.commander.geofence
    t_ms = int(g.breach_time_s * 1000) & 0xFFFFFFFF if math.isfinite(g.breach_time_s) else 0
    return M.MAVLink_fence_status_message(
        breach_status=int(g.breached),
        breach_count=min(g.breach_count, UINT16_MAX),
        breach_type=g.breach_type,
        breach_time=t_ms,
        breach_mitigation=M.FENCE_MITIGATE_NONE,  # the action is a mode change, not a velocity limit
    )


def system_time(v):
    return M.MAVLink_system_time_message(time_unix_usec=int(time.time() * 1e6), time_boot_ms=_boot_ms(v))


def gps_raw_int(v):
    g = v.gps
    if g is None:
        return None
    return M.MAVLink_gps_raw_int_message(
        time_usec=int(g.time_usec),
        fix_type=g.fix_type,
        lat=g.lat,
        lon=g.lon,
        alt=g.alt,
        eph=g.eph,
        epv=g.epv,
        vel=g.vel,
        cog=g.cog,
        satellites_visible=g.satellites_visible,
        alt_ellipsoid=0,
        h_acc=0,
        v_acc=0,
        vel_acc=0,
        hdg_acc=0,
        yaw=0,
    )


# The 50 Hz streams of the API link (ATTITUDE, ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, LOCAL_POSITION_NED)
# are built as their field values in wire order (arrays flattened): the link packs those straight into a frame
# (quadsil_common.fastmav.FramePacker, byte-identical to pymavlink) without a pymavlink object — at 40x real time
# they are ~9 000 messages a wall second. The message-object builders wrap the same values (REQUEST_MESSAGE,
# tests). For these four classes the wire order is the declaration order (asserted below).


def attitude_wire(v) -> tuple | None:
    m = _meas(v)
    if m is None:
        return None
    r, p, y = m.euler_rad.tolist()
    wx, wy, wz = m.omega_frd_rad_s.tolist()
    return (_boot_ms(v), r, p, y, wx, wy, wz)


def attitude_quaternion_wire(v) -> tuple | None:
    m, odo = _meas(v), v.odometry
    if m is None or odo is None:
        return None
    q = odo.q
    wx, wy, wz = m.omega_frd_rad_s.tolist()
    return (_boot_ms(v), q[0], q[1], q[2], q[3], wx, wy, wz, 0.0, 0.0, 0.0, 0.0)  # repr_offset_q = 0


def local_position_ned_wire(v) -> tuple | None:
    m = _meas(v)
    if m is None:
        return None
    x, y, z = m.p_ned_m.tolist()
    vx, vy, vz = m.v_ned_m_s.tolist()
    return (_boot_ms(v), x, y, z, vx, vy, vz)


def global_position_int_wire(v) -> tuple | None:
    m = _meas(v)
    if m is None:
        return None
    n, e, d = m.p_ned_m.tolist()
    lat, lon, alt = ned_to_geodetic(v.origin, n, e, d)
    rel = float(v.home_ned[2]) - d
    vn, ve, vd = m.v_ned_m_s.tolist()
    return (
        _boot_ms(v),
        _int(lat * 1e7, I32),
        _int(lon * 1e7, I32),
        _int(alt * 1000, I32),
        _int(rel * 1000, I32),
        _int(vn * 100, I16),
        _int(ve * 100, I16),
        _int(vd * 100, I16),
        _heading_cdeg(float(m.euler_rad[2])),
    )


def _from_wire(cls):
    """The message-object builder of a ``*_wire`` builder's class: arrays regrouped from the flat values."""
    assert cls.fieldnames == cls.ordered_fieldnames, f"{cls.msgname}: wire order is not declaration order"
    spans, pos = [], 0
    for n in cls.lengths:
        spans.append((pos, n))
        pos += n

    def make(values):
        return cls(*(values[a] if n == 1 else list(values[a:a + n]) for a, n in spans))

    return make


_ATTITUDE = _from_wire(M.MAVLink_attitude_message)
_ATTITUDE_Q = _from_wire(M.MAVLink_attitude_quaternion_message)
_LOCAL_POSITION = _from_wire(M.MAVLink_local_position_ned_message)
_GLOBAL_POSITION = _from_wire(M.MAVLink_global_position_int_message)


def attitude(v):
    w = attitude_wire(v)
    return None if w is None else _ATTITUDE(w)


def attitude_quaternion(v):
    w = attitude_quaternion_wire(v)
    return None if w is None else _ATTITUDE_Q(w)


def quaternion_from_euler(phi: float, theta: float, psi: float) -> list[float]:
    """Unit quaternion (w, x, y, z) of ZYX Euler angles, body FRD → NED (the rotation R of Eq. 3)."""
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def attitude_target(v):
    """ATTITUDE_TARGET: q of Θ_d, body rates Ω_c, thrust T/T_max — every field valid (type_mask 0), as PX4.

    Only while the controller flies (PX4 sends it when an attitude setpoint is published); same
    ``time_boot_ms`` as the ATTITUDE of the same control step.
    """
    sp = v.attitude_setpoint()
    if sp is None:
        return None
    e, w = sp.euler_d_rad, sp.omega_c_rad_s
    return M.MAVLink_attitude_target_message(
        time_boot_ms=_boot_ms(v),
        type_mask=0,
        q=quaternion_from_euler(float(e[0]), float(e[1]), float(e[2])),
        body_roll_rate=float(w[0]),
        body_pitch_rate=float(w[1]),
        body_yaw_rate=float(w[2]),
        thrust=float(sp.thrust_01),
    )


def local_position_ned(v):
    w = local_position_ned_wire(v)
    return None if w is None else _LOCAL_POSITION(w)


def _heading_cdeg(yaw_rad: float) -> int:
    return _int(math.degrees(math.remainder(yaw_rad, 2 * math.pi)) * 100, I32) % 36000


def global_position_int(v):
    w = global_position_int_wire(v)
    return None if w is None else _GLOBAL_POSITION(w)


def servo_output_raw(v):
    cmd = v.motor_cmd
    raw = [int(round(1000 + 1000 * float(min(max(c, 0.0), 1.0)))) for c in cmd[:4]] + [0] * 12
    return M.MAVLink_servo_output_raw_message(v.sim_time_usec & 0xFFFFFFFF, 0, *raw)


def mission_current(v):
    seq, total, state, in_mode = v.mission_current()
    return mission_current_message(seq, total, state, in_mode)


def vfr_hud(v):
    m = _meas(v)
    if m is None:
        return None
    vel = m.v_ned_m_s
    gs = math.hypot(vel[0], vel[1])
    _, _, alt = v.ned_to_global(m.p_ned_m)
    thr = int(round(100 * float(np.mean(v.motor_cmd))))
    return M.MAVLink_vfr_hud_message(
        airspeed=gs,
        groundspeed=gs,
        heading=_heading_cdeg(m.euler_rad[2]) // 100,
        throttle=thr,
        alt=alt,
        climb=-vel[2],
    )


POSITION_TARGET_MASK = (
    M.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | M.POSITION_TARGET_TYPEMASK_AZ_IGNORE
    | M.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
)  # = 2552: position + yaw
_TARGET_UNUSED = {"vx": 0.0, "vy": 0.0, "vz": 0.0, "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw_rate": 0.0}  # masked out


def position_target_local_ned(v):
    if v.meas is None:
        return None
    p, yaw = (v.ref.p_ned_m, v.ref.psi_rad) if v.active else (v.here(), v.yaw_here())
    return M.MAVLink_position_target_local_ned_message(
        time_boot_ms=_boot_ms(v),
        coordinate_frame=M.MAV_FRAME_LOCAL_NED,
        type_mask=POSITION_TARGET_MASK,
        x=p[0],
        y=p[1],
        z=p[2],
        yaw=yaw,
        **_TARGET_UNUSED,
    )


def position_target_global_int(v):
    """The same setpoint as POSITION_TARGET_LOCAL_NED, geodetic: lat/lon degE7, altitude AMSL."""
    if v.meas is None:
        return None
    p, yaw = (v.ref.p_ned_m, v.ref.psi_rad) if v.active else (v.here(), v.yaw_here())
    lat, lon, alt = v.ned_to_global(p)
    return M.MAVLink_position_target_global_int_message(
        time_boot_ms=_boot_ms(v),
        coordinate_frame=M.MAV_FRAME_GLOBAL_INT,
        type_mask=POSITION_TARGET_MASK,
        lat_int=_int(lat * 1e7, I32),
        lon_int=_int(lon * 1e7, I32),
        alt=alt,
        yaw=yaw,
        **_TARGET_UNUSED,
    )


def battery_status(v):
    b = v.battery
    n = int(v.prm["BAT1_N_CELLS"])
    cell_mv = _int(b.cell_v * 1000, U16) if math.isfinite(b.cell_v) else UINT16_MAX
    cells = [cell_mv] * min(n, 10) + [UINT16_MAX] * (10 - min(n, 10))
    prm = v.prm
    if b.remaining <= prm["BAT_EMERGEN_THR"]:
        charge = M.MAV_BATTERY_CHARGE_STATE_EMERGENCY
    elif b.remaining <= prm["BAT_CRIT_THR"]:
        charge = M.MAV_BATTERY_CHARGE_STATE_CRITICAL
    elif b.remaining <= prm["BAT_LOW_THR"]:
        charge = M.MAV_BATTERY_CHARGE_STATE_LOW
    else:
        charge = M.MAV_BATTERY_CHARGE_STATE_OK
    # seconds left at the present current: remaining charge (mAh · 3.6 = A·s) / A
    t_left = _int(b.remaining * prm["BAT1_CAPACITY"] * 3.6 / b.current_a, I32) if b.current_a > 0.1 else 0
    return M.MAVLink_battery_status_message(
        id=0,
        battery_function=M.MAV_BATTERY_FUNCTION_ALL,
        type=M.MAV_BATTERY_TYPE_LIPO,
        temperature=INT16_MAX,
        voltages=cells,
        current_battery=_int(b.current_a * 100, I16),
        current_consumed=_int(b.consumed_mah, I32),
        energy_consumed=-1,
        battery_remaining=int(round(b.remaining * 100)),
        time_remaining=t_left,
        charge_state=charge,
        voltages_ext=[0] * 4,
        mode=0,
        fault_bitmask=0,
    )


def home_position(v):
    h = v.commander.home
    if h is None:
        return None
    lat, lon, alt = v.ned_to_global(h.p_ned_m)
    x, y, z = h.p_ned_m
    half = h.yaw_rad / 2.0
    return M.MAVLink_home_position_message(
        latitude=_int(lat * 1e7, I32),
        longitude=_int(lon * 1e7, I32),
        altitude=_int(alt * 1000, I32),
        x=x,
        y=y,
        z=z,
        q=[math.cos(half), 0.0, 0.0, math.sin(half)],
        approach_x=0.0,
        approach_y=0.0,
        approach_z=0.0,
        time_usec=v.sim_time_usec,
    )


def gps_global_origin(v):
    o = v.origin
    return M.MAVLink_gps_global_origin_message(
        latitude=int(round(o.lat_deg * 1e7)),
        longitude=int(round(o.lon_deg * 1e7)),
        altitude=int(round(o.alt_amsl_m * 1000)),
        time_usec=v.sim_time_usec,
    )


def extended_sys_state(v):
    return M.MAVLink_extended_sys_state_message(
        vtol_state=M.MAV_VTOL_STATE_UNDEFINED, landed_state=v.commander.landed_state()
    )


def altitude(v):
    """ALTITUDE (PX4 1 Hz): AMSL, local (up from the origin), above home; no terrain or range sensor (NaN)."""
    m = _meas(v)
    if m is None:
        return None
    z = float(m.p_ned_m[2])
    amsl = v.origin.alt_amsl_m - z
    return M.MAVLink_altitude_message(
        time_usec=v.sim_time_usec,
        altitude_monotonic=amsl,
        altitude_amsl=amsl,
        altitude_local=-z,
        altitude_relative=float(v.home_ned[2]) - z,
        altitude_terrain=math.nan,
        bottom_clearance=math.nan,
    )


ESTIMATOR_FLAGS = (
    M.ESTIMATOR_ATTITUDE
    | M.ESTIMATOR_VELOCITY_HORIZ
    | M.ESTIMATOR_VELOCITY_VERT
    | M.ESTIMATOR_POS_HORIZ_REL
    | M.ESTIMATOR_POS_HORIZ_ABS
    | M.ESTIMATOR_POS_VERT_ABS
    | M.ESTIMATOR_PRED_POS_HORIZ_REL
    | M.ESTIMATOR_PRED_POS_HORIZ_ABS
)


def estimator_status(v):
    """ESTIMATOR_STATUS (QGC's EKF indicator). With EKF2_EN = 1 the EKF's own flags, innovation test ratios and
    accuracies (:func:`autopilot.estimator.source.status_fields`); with the simulator's ground truth (ODOMETRY)
    every output is valid while it is fresh (flags 0 otherwise), innovation ratios and accuracies 0."""
    c = v.commander
    est = getattr(v, "estimator", None)
    ekf = est_status(est.ekf) if est is not None and est.enabled else None
    if ekf is not None:
        if not c.sim_alive:
            ekf["flags"] = 0
        return M.MAVLink_estimator_status_message(time_usec=v.sim_time_usec, hagl_ratio=0.0, tas_ratio=0.0, **ekf)
    valid = c.sim_alive and c.state_valid and v.meas is not None
    return M.MAVLink_estimator_status_message(
        time_usec=v.sim_time_usec,
        flags=ESTIMATOR_FLAGS if valid else 0,
        vel_ratio=0.0,
        pos_horiz_ratio=0.0,
        pos_vert_ratio=0.0,
        mag_ratio=0.0,
        hagl_ratio=0.0,
        tas_ratio=0.0,
        pos_horiz_accuracy=0.0,
        pos_vert_accuracy=0.0,
    )


def _bearing_deg(dn: float, de: float) -> float:
    return math.degrees(math.atan2(de, dn))


def nav_controller_output(v):
    """NAV_CONTROLLER_OUTPUT while the controller flies: desired roll/pitch (Θ_d) and heading (ψ_d), bearing
    and horizontal distance to the end of the current leg, altitude error (reference − vehicle, up), and
    the cross-track distance from the leg's line; no airspeed (0)."""
    nav, m = v.nav_target(), _meas(v)
    if nav is None or m is None:
        return None
    sp = v.attitude_setpoint()
    roll_d, pitch_d = (math.degrees(sp.euler_d_rad[0]), math.degrees(sp.euler_d_rad[1])) if sp else (0.0, 0.0)
    p = m.p_ned_m
    dn, de = float(nav.target_ned_m[0] - p[0]), float(nav.target_ned_m[1] - p[1])
    xtrack = 0.0
    if nav.start_ned_m is not None:
        ln, le = float(nav.target_ned_m[0] - nav.start_ned_m[0]), float(nav.target_ned_m[1] - nav.start_ned_m[1])
        length = math.hypot(ln, le)
        if length > 1e-3:  # signed distance from the leg's line, positive to its right
            xtrack = (ln * (p[1] - nav.start_ned_m[1]) - le * (p[0] - nav.start_ned_m[0])) / length
    return M.MAVLink_nav_controller_output_message(
        nav_roll=roll_d,
        nav_pitch=pitch_d,
        nav_bearing=int(round(math.degrees(math.remainder(nav.psi_rad, 2 * math.pi)))),
        target_bearing=int(round(_bearing_deg(dn, de))),
        wp_dist=min(int(round(math.hypot(dn, de))), UINT16_MAX),
        alt_error=float(p[2] - nav.ref_ned_m[2]),
        aspd_error=0.0,
        xtrack_error=float(xtrack),
    )


BUILDERS: dict[int, Callable] = {
    M.MAVLINK_MSG_ID_HEARTBEAT: lambda v: heartbeat(v.commander),
    M.MAVLINK_MSG_ID_SYS_STATUS: sys_status,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: system_time,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: gps_raw_int,
    M.MAVLINK_MSG_ID_ATTITUDE: attitude,
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: attitude_quaternion,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: local_position_ned,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: global_position_int,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: servo_output_raw,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: mission_current,
    M.MAVLINK_MSG_ID_VFR_HUD: vfr_hud,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: position_target_local_ned,
    M.MAVLINK_MSG_ID_POSITION_TARGET_GLOBAL_INT: position_target_global_int,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: battery_status,
    M.MAVLINK_MSG_ID_HOME_POSITION: home_position,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: extended_sys_state,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: gps_global_origin,
    M.MAVLINK_MSG_ID_ATTITUDE_TARGET: attitude_target,
    M.MAVLINK_MSG_ID_ALTITUDE: altitude,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS: estimator_status,
    M.MAVLINK_MSG_ID_NAV_CONTROLLER_OUTPUT: nav_controller_output,
    M.MAVLINK_MSG_ID_FENCE_STATUS: fence_status,
    M.MAVLINK_MSG_ID_CURRENT_MODE: lambda v: standard_modes.current_mode(v.commander),
    M.MAVLINK_MSG_ID_AVAILABLE_MODES_MONITOR: lambda v: standard_modes.available_modes_monitor(),
}

# Streams with a wire-value builder: (message class, builder) — the link packs the values (see attitude_wire)
WIRE: dict[int, tuple[type, Callable]] = {
    M.MAVLINK_MSG_ID_ATTITUDE: (M.MAVLink_attitude_message, attitude_wire),
    M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: (M.MAVLink_attitude_quaternion_message, attitude_quaternion_wire),
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: (M.MAVLink_local_position_ned_message, local_position_ned_wire),
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: (M.MAVLink_global_position_int_message, global_position_int_wire),
}

# Only on request (REQUEST_MESSAGE), never streamed (AVAILABLE_MODES: the command service sends the list)
ON_REQUEST: dict[int, Callable] = {
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: lambda v: autopilot_version(v.sysid),
    300: lambda v: protocol_version(),  # PROTOCOL_VERSION
}


_HEARTBEAT_ONLY = (_HEARTBEAT,)


def queue_due(t: float, links, schedulers: dict, v, queue) -> tuple[bool, int]:
    """Build the messages due at stream time ``t`` on each link (their content is this step's) and append
    ``(link, message, links.STREAM)`` to ``queue`` (HEARTBEAT: ``None``, every destination, also the closed ones):
    one build per message and step, shared by the links; the hot streams as (class, wire values); nothing for a
    link whose destinations are all closed but its HEARTBEAT. (HEARTBEAT queued, builds that failed.)"""
    cache: dict[int, object] | None = None
    heartbeat, failures = False, 0
    for link in links:
        sched = schedulers[link.name]
        if link.stream_destinations():
            due = sched.due(t)
        elif link.destinations():  # every destination closed (nothing listens): only the heartbeat goes
            due = _HEARTBEAT_ONLY if sched.heartbeat_due(t) else ()
        else:
            continue  # nobody to send to (e.g. --api-remote none and no peer yet): build nothing
        for mid in due:
            if cache is None:
                cache = {}
            to = STREAM
            if mid == _HEARTBEAT:
                heartbeat = True
                to = None  # to every destination: to a closed one, the probe that finds a listener there
            if mid not in cache:
                try:
                    w = WIRE.get(mid)
                    cache[mid] = build(v, mid) if w is None else (w[0], w[1](v))
                except Exception:  # noqa: BLE001 - a message that cannot be built is skipped, the loop goes on
                    failures += 1
                    cache[mid] = None
                    print(f"autopilot: building message {mid} failed:\n{traceback.format_exc()}", file=sys.stderr)
            msg = cache[mid]
            if msg is not None and (type(msg) is not tuple or msg[1] is not None):
                queue.append((link, msg, to))
    return heartbeat, failures


def build(v, msg_id: int):
    """The message ``msg_id`` now (None: nothing to send yet); KeyError if the vehicle cannot build it."""
    fn = BUILDERS.get(msg_id) or ON_REQUEST[msg_id]
    return fn(v)


def can_build(msg_id: int) -> bool:
    return msg_id in BUILDERS or msg_id in ON_REQUEST
