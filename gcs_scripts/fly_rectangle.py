"""`quadsil fly`: fly the paper's rectangular mission (or a mission file) on a running vehicle and report.

    quadsil fly [--connect URL] [--case case1|case2] [--size M] [--altitude M] [--speed M/S]
                [--mission FILE] [--controller adaptive|nonadaptive|pid|se3] [--tlog PATH] [--timeout S]
                [--plot DIR] [-v | -q]

``--connect`` is a pymavlink URL. The default ``udpin:127.0.0.1:14540`` listens where vehicle 0 sends its
API link (PX4 SITL's offboard port, 14540+N for instance N); ``udpout:127.0.0.1:14580`` talks to the API port
of the vehicle instead (the vehicle answers any peer). Start a vehicle first with ``quadsil up``.

The script reads like a flight: connect → wait until the vehicle is ready to arm (GPS and pre-arm bits in
SYS_STATUS, a HOME_POSITION) → choose the controller (PARAM_SET CTRL_TYPE, echo checked) → upload → arm →
MISSION_START → print each MISSION_ITEM_REACHED and every 10 s of vehicle time the position and tracking error
→ wait for EXTENDED_SYS_STATE ON_GROUND and the disarm → compute the tracking metrics → save the .tlog.
Any failure ends it with a non-zero exit and the reason: the MAV_MISSION code of a rejected upload, the
STATUSTEXT of a denied arming, a timeout, a lost vehicle.

Missions: ``--case case2`` is the paper's vertical square (Eq. 56) in the north–up plane, ``case1`` quadsil's
horizontal twin (the seed lacks Eq. 55), both built by :func:`autopilot.mission.files.rectangle_mission`
starting at the vehicle's home: DO_CHANGE_SPEED(--speed), NAV_TAKEOFF(--altitude), four corners, NAV_LAND.
``--mission FILE`` flies a QGC ``.plan`` or ``QGC WPL 110`` file instead (``--speed`` then sets
MPC_XY_CRUISE); a mission without a final LAND/RTL is followed by a NAV_LAND command when it completes.

Metrics (:class:`quadsil_common.metrics.TrackingMetrics`), over the rectangle's legs only — from the
MISSION_ITEM_REACHED of the square's first corner (the takeoff point, where leg 1 starts) to that of the last
corner:

- position error ``|P − P_d|``: LOCAL_POSITION_NED against POSITION_TARGET_LOCAL_NED (the vehicle's reference
  P_d), the reference interpolated linearly at each position's ``time_boot_ms`` (both are requested at the
  same rate, so they come from the same control step and the interpolation is exact);
- attitude error ``|Θ − Θ_d|`` (roll, pitch, yaw wrapped): ATTITUDE against ATTITUDE_TARGET (Θ_d from its
  quaternion), both requested at the same rate: the vehicle sends same-rate streams in the same control step,
  so they are paired by equal ``time_boot_ms`` (a vehicle that does not phase-align its streams is paired
  with the latest earlier target instead); reported unavailable when the vehicle sends no ATTITUDE_TARGET;
- energy: ∫ V·I dt of SYS_STATUS' battery voltage and current (the vehicle's battery model), torque: not on
  MAVLink (unavailable).
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.control import KINDS
from autopilot.mission.files import MissionFileError, read_mission_file, rectangle_mission
from autopilot.mission.plan import MissionItem
from gcs_scripts.gcs_client import (
    INT32,
    REAL32,
    CommandFailed,
    GcsClient,
    GcsError,
    MissionRejected,
    enum_name,
)
from quadsil_common.cli_logging import add_verbosity, setup_logging
from quadsil_common.geo import Origin
from quadsil_common.mav import mavlink
from quadsil_common.metrics import TrackingMetrics, euler_of_quaternion, tracking_metrics, wrap_pi

M = mavlink
log = logging.getLogger("gcs_scripts.fly_rectangle")  # not __name__: "__main__" when run with -m
DEFAULT_CONNECT = "udpin:127.0.0.1:14540"
CONTROLLERS = {kind: i for i, kind in enumerate(KINDS)}  # kind -> its CTRL_TYPE value
CONTROLLER_NAMES = {v: k for k, v in CONTROLLERS.items()}
CASES = {"case1": "horizontal square (quadsil's Eq. 55)", "case2": "vertical square (the paper's Eq. 56)"}
TELEMETRY_HZ = 25.0  # LOCAL_POSITION_NED, POSITION_TARGET_LOCAL_NED, ATTITUDE(_TARGET): a multiple of 4 ms
# The types the flight record and the watch read (besides the client's own, gcs_client.ALWAYS_DECODED)
WATCHED = frozenset({"LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "ATTITUDE", "ATTITUDE_TARGET", "SYS_STATUS",
                     "MISSION_ITEM_REACHED", "MISSION_CURRENT", "HOME_POSITION"})
PROGRESS_EVERY_S = 10.0  # vehicle time between progress lines
READY_TIMEOUT_S = 30.0
DISARM_WAIT_S = 5.0  # wall seconds after touchdown before the script disarms itself
LAND_ITEMS = (M.MAV_CMD_NAV_LAND, M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
READY_BITS = M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_PREARM_CHECK


class FlightError(GcsError):
    """The flight could not be completed; the message says why."""


def command_name(command: int) -> str:
    return enum_name("MAV_CMD", command).replace("MAV_CMD_", "")


@dataclass
class FlightRecord:
    """Time series of one flight, keyed by the vehicle's ``time_boot_ms``; filled by :meth:`on_message`."""

    sysid: int
    position: list = field(default_factory=list)  # (t_ms, x, y, z) NED m
    target: list = field(default_factory=list)  # (t_ms, x, y, z, yaw)
    attitude: list = field(default_factory=list)  # (t_ms, roll, pitch, yaw) rad
    attitude_target: list = field(default_factory=list)  # (t_ms, roll, pitch, yaw) rad
    power: list = field(default_factory=list)  # (t_ms, W) from SYS_STATUS
    reached: dict = field(default_factory=dict)  # seq -> t_ms of its (first) MISSION_ITEM_REACHED
    last_ms: int = 0
    # the vehicle's latest time_boot_ms as the client saw it (GcsClient.last_boot_ms: also from messages it did not
    # decode), else the messages' own
    clock: Callable[[], int | None] | None = None

    def on_message(self, msg) -> None:
        if msg.get_srcSystem() != self.sysid:
            return
        mtype = msg.get_type()
        t_ms = self.clock() if self.clock is not None else getattr(msg, "time_boot_ms", None)
        if t_ms is not None:
            self.last_ms = int(t_ms)
        if mtype == "LOCAL_POSITION_NED":
            self.position.append((msg.time_boot_ms, msg.x, msg.y, msg.z))
        elif mtype == "POSITION_TARGET_LOCAL_NED":
            self.target.append((msg.time_boot_ms, msg.x, msg.y, msg.z, msg.yaw))
        elif mtype == "ATTITUDE":
            self.attitude.append((msg.time_boot_ms, msg.roll, msg.pitch, msg.yaw))
        elif mtype == "ATTITUDE_TARGET":
            self.attitude_target.append((msg.time_boot_ms, *euler_of_quaternion(*msg.q)))
        elif mtype == "SYS_STATUS":
            if msg.voltage_battery != 65535 and msg.current_battery >= 0:
                self.power.append((self.last_ms, msg.voltage_battery * 1e-3 * msg.current_battery * 1e-2))
        elif mtype == "MISSION_ITEM_REACHED":
            self.reached.setdefault(int(msg.seq), self.last_ms)


@dataclass
class FlightResult:
    """What :func:`fly` returns: the metrics and everything needed to plot or compare the flight."""

    metrics: TrackingMetrics
    controller: str
    case: str
    window_ms: tuple[int, int]
    record: FlightRecord
    items: list
    attitude_available: bool
    energy_available: bool
    tlog_path: Path | None
    messages: int
    wall_s: float

    def window(self, rows: list) -> np.ndarray:
        a = np.asarray(rows, float)
        if a.size == 0:
            return a.reshape(0, 4)
        t0, t1 = self.window_ms
        return a[(a[:, 0] >= t0) & (a[:, 0] <= t1)]


def build_mission(case: str, size_m: float, altitude_m: float, speed_m_s: float, home) -> list[MissionItem]:
    """The rectangle, starting at the vehicle's home (HOME_POSITION lat/lon)."""
    origin = Origin(home.latitude * 1e-7, home.longitude * 1e-7, home.altitude * 1e-3)
    return rectangle_mission(case, size_m, altitude_m, speed_m_s, origin=origin, start_ned_m=(0.0, 0.0))


def legs_window(items: Sequence[MissionItem], reached: dict) -> tuple[int, int] | None:
    """(t_start_ms, t_end_ms) of the rectangle's legs: from reaching the first corner to reaching the last.

    The first corner is where the first leg starts: the positional item just before the first NAV_WAYPOINT
    (the rectangle's NAV_TAKEOFF, which ends at the square's start corner), or that waypoint itself.
    """
    wps = [i for i, it in enumerate(items) if it.command == M.MAV_CMD_NAV_WAYPOINT]
    if not wps:
        return None
    first, last = wps[0], wps[-1]
    before = first - 1
    if before >= 0 and items[before].command in (M.MAV_CMD_NAV_TAKEOFF, M.MAV_CMD_NAV_WAYPOINT):
        first = before
    if first not in reached or last not in reached:
        return None
    return reached[first], reached[last]


def paired_attitude(att: np.ndarray, att_d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows (t_ms, roll, pitch, yaw) of ATTITUDE and ATTITUDE_TARGET aligned by ``time_boot_ms``.

    Samples with a target of the same ``time_boot_ms`` (the same control step) are paired exactly; if fewer
    than two are, every attitude sample gets the latest target at or before it (zero-order hold: angles are
    not interpolated across ±π).
    """
    att_d = att_d[np.argsort(att_d[:, 0], kind="stable")]
    idx = np.clip(np.searchsorted(att_d[:, 0], att[:, 0], side="right") - 1, 0, len(att_d) - 1)
    same = att_d[idx, 0] == att[:, 0]
    if np.count_nonzero(same) >= 2:
        return att[same], att_d[idx[same]]
    return att, att_d[idx]


def compute_metrics(record: FlightRecord, window_ms: tuple[int, int]) -> tuple[TrackingMetrics, bool, bool]:
    """Tracking metrics over ``window_ms``; also whether attitude and energy were available."""
    t0, t1 = window_ms
    pos = np.asarray(record.position, float)
    ref = np.asarray(record.target, float)
    if len(pos) == 0 or len(ref) < 2:
        raise FlightError("no LOCAL_POSITION_NED / POSITION_TARGET_LOCAL_NED recorded: no metrics")
    ref = ref[np.argsort(ref[:, 0], kind="stable")]
    keep = (pos[:, 0] >= max(t0, ref[0, 0])) & (pos[:, 0] <= min(t1, ref[-1, 0]))
    pos = pos[keep]
    if len(pos) < 2:
        raise FlightError(f"fewer than 2 position samples between t={t0 / 1e3:.1f} s and t={t1 / 1e3:.1f} s")
    p_d = np.column_stack([np.interp(pos[:, 0], ref[:, 0], ref[:, k]) for k in (1, 2, 3)])

    att = np.asarray(record.attitude, float)
    att_d = np.asarray(record.attitude_target, float)
    attitude_available = len(att) > 0 and len(att_d) > 1
    if attitude_available:
        att = att[(att[:, 0] >= max(t0, att_d[0, 0])) & (att[:, 0] <= min(t1, att_d[-1, 0]))]
        attitude_available = len(att) > 1
    if attitude_available:
        att, att_d = paired_attitude(att, att_d)
        still = np.zeros((len(att), 3))
        rms_att = tracking_metrics(still, still, att[:, 1:4], att_d[:, 1:4]).rms_att_err_deg
    else:
        rms_att = math.nan

    power = np.asarray(record.power, float)
    power = power[(power[:, 0] >= t0) & (power[:, 0] <= t1)] if len(power) else power
    energy_available = len(power) > 1
    energy = float(np.trapezoid(power[:, 1], power[:, 0] * 1e-3)) if energy_available else math.nan

    zeros = np.zeros_like(p_d)
    base = tracking_metrics(pos[:, 1:4], p_d, zeros, zeros)
    metrics = TrackingMetrics(
        rms_pos_err_m=base.rms_pos_err_m,
        max_pos_err_m=base.max_pos_err_m,
        rms_att_err_deg=rms_att,
        rms_torque_nm=math.nan,
        energy_j=energy,
        samples=base.samples,
    )
    return metrics, attitude_available, energy_available


def format_metrics(m: TrackingMetrics) -> list[str]:
    def val(x: float, fmt: str, unit: str) -> str:
        return "unavailable" if not math.isfinite(x) else f"{x:{fmt}} {unit}"

    return [
        f"  rms position error : {val(m.rms_pos_err_m, '.3f', 'm')}",
        f"  max position error : {val(m.max_pos_err_m, '.3f', 'm')}",
        f"  rms attitude error : {val(m.rms_att_err_deg, '.3f', 'deg')}"
        + ("" if math.isfinite(m.rms_att_err_deg) else " (the vehicle sends no ATTITUDE_TARGET)"),
        f"  rms torque         : {val(m.rms_torque_nm, '.4f', 'N m')}"
        + ("" if math.isfinite(m.rms_torque_nm) else " (not on MAVLink)"),
        f"  energy             : {val(m.energy_j, '.1f', 'J')}"
        + (" (SYS_STATUS battery V x I)" if math.isfinite(m.energy_j) else ""),
        f"  samples            : {m.samples}",
    ]


def default_tlog_path(case: str, controller: str) -> Path:
    return Path("out") / "flights" / f"fly_{case}_{controller}_{time.strftime('%Y%m%d-%H%M%S')}.tlog"


def fly(
    connect: str = DEFAULT_CONNECT,
    *,
    case: str = "case2",
    size_m: float = 20.0,
    altitude_m: float = 10.0,
    speed_m_s: float | None = 0.5,
    mission_path: str | Path | None = None,
    controller: str | None = None,
    tlog_path: str | Path | None = None,
    timeout_s: float = 600.0,
    plot_dir: str | Path | None = None,
    target_system: int | None = None,
    connect_timeout_s: float = 30.0,
    out: Callable[[str], None] = print,
    product: Callable[[str], None] | None = None,
    warn: Callable[[str], None] | None = None,
) -> FlightResult:
    """Fly one mission to landing and return its metrics; raises :class:`GcsError` (with the reason).

    ``out`` gets the progress lines; ``product`` the metrics and the files written (default: ``out``); ``warn``
    what makes the metrics incomplete (default: ``out`` with a ``warning:`` prefix)."""
    say = out
    result_line = product or out
    warning = warn or (lambda s: out(f"warning: {s}"))
    wall0 = time.monotonic()

    # 0. the mission file, before anything touches the vehicle
    file_items = None
    if mission_path is not None:
        try:
            plan = read_mission_file(mission_path)
        except (OSError, MissionFileError, UnicodeDecodeError) as e:
            if isinstance(e, FileNotFoundError) or isinstance(e.__cause__, FileNotFoundError):
                raise FlightError(f"mission file {mission_path}: no such file") from e
            why = str(e)
            why = why[len(str(mission_path)) + 2:] if why.startswith(f"{mission_path}: ") else why  # named once
            raise FlightError(f"mission file {mission_path}: {why}") from e
        if not plan.mission:
            raise FlightError(f"mission file {mission_path}: no mission items")
        file_items = plan.mission
        case = Path(mission_path).stem
    if controller is not None and controller not in CONTROLLERS:
        raise FlightError(f"unknown controller {controller!r} (one of {', '.join(CONTROLLERS)})")

    tlog = Path(tlog_path) if tlog_path is not None else default_tlog_path(case, controller or "vehicle")
    with GcsClient(connect, target_system=target_system, tlog_path=tlog) as gcs:
        # 1. connect
        say(f"connecting on {connect} ...")
        hb = gcs.connect(connect_timeout_s)
        sysid = gcs.target_system
        say(f"connected to system {sysid}: {enum_name('MAV_AUTOPILOT', hb.autopilot)}, "
            f"{enum_name('MAV_TYPE', hb.type)}, mode {gcs.mode_name}, {'armed' if gcs.armed else 'disarmed'}")
        if gcs.armed:
            raise FlightError("the vehicle is armed: land and disarm it before starting a mission")
        record = FlightRecord(sysid, clock=lambda: gcs.last_boot_ms)
        gcs.listeners.append(record.on_message)

        # 2. wait until it is ready to arm
        say("waiting for the vehicle to be ready (GPS fix, home position, pre-arm checks) ...")
        home = _wait_ready(gcs, READY_TIMEOUT_S)
        say(f"ready: home at {home.latitude * 1e-7:.7f}, {home.longitude * 1e-7:.7f}, "
            f"{home.altitude * 1e-3:.1f} m AMSL")

        # 3. controller, speed, telemetry rates
        if controller is not None:
            gcs.param_set("CTRL_TYPE", CONTROLLERS[controller], INT32)
            say(f"controller: CTRL_TYPE = {CONTROLLERS[controller]} ({controller}), echo checked")
        else:
            kind = int(gcs.param_get("CTRL_TYPE"))
            controller = CONTROLLER_NAMES.get(kind, f"CTRL_TYPE {kind}")
            say(f"controller: {controller} (CTRL_TYPE = {kind}, as set on the vehicle)")
        if file_items is not None and speed_m_s is not None:
            gcs.param_set("MPC_XY_CRUISE", speed_m_s, REAL32)
            say(f"mission speed: MPC_XY_CRUISE = {speed_m_s:g} m/s")
        for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
                       M.MAVLINK_MSG_ID_ATTITUDE):
            gcs.set_message_interval(msg_id, TELEMETRY_HZ)
        if gcs.set_message_interval(M.MAVLINK_MSG_ID_ATTITUDE_TARGET, TELEMETRY_HZ) != M.MAV_RESULT_ACCEPTED:
            warning("the vehicle does not stream ATTITUDE_TARGET: attitude error will be unavailable")

        # 4. upload
        if file_items is not None:
            items = list(file_items)
            say(f"mission: {mission_path}, {len(items)} items")
        else:
            speed = 0.5 if speed_m_s is None else speed_m_s
            items = build_mission(case, size_m, altitude_m, speed, home)
            say(f"mission: {case}, {CASES[case]}, {size_m:g} m at {speed:g} m/s, "
                f"takeoff to {altitude_m:g} m, {len(items)} items")
        texts = len(gcs.statustexts)
        result = gcs.upload_mission(items)
        if result != M.MAV_MISSION_ACCEPTED:
            gcs.pump(0.3)
            why = "; ".join(gcs.statustexts_since(texts))
            raise MissionRejected(f"mission upload rejected: {enum_name('MAV_MISSION_RESULT', result)}"
                                  + (f" ({why})" if why else ""), result)
        say(f"mission uploaded: {len(items)} items accepted")

        # 5. arm and start
        try:
            gcs.arm()
        except CommandFailed as e:
            raise FlightError(f"arming denied: {e}") from e
        say("armed")
        gcs.command(M.MAV_CMD_MISSION_START, 0, len(items) - 1)
        say("mission started (MISSION_START)")

        # 6. watch it fly, until it has landed and is disarmed (decoding only what the record and the watch
        # read: the .tlog still gets every message)
        gcs.decode = WATCHED
        _watch(gcs, record, items, timeout_s - (time.monotonic() - wall0), say)
        messages = gcs.received

    # 7. metrics over the rectangle's legs
    missing = [i for i in range(len(items)) if i not in record.reached]
    if missing:
        warning(f"no MISSION_ITEM_REACHED for item(s) {', '.join(str(i + 1) for i in missing)}")
    window = legs_window(items, record.reached)
    if window is None:
        if not record.position:
            raise FlightError("no position recorded")
        window = (int(record.position[0][0]), int(record.position[-1][0]))
        warning("metrics over the whole flight (the mission has no waypoint legs)")
    metrics, att_ok, energy_ok = compute_metrics(record, window)
    result = FlightResult(metrics, controller, case, window, record, items, att_ok, energy_ok, tlog, messages,
                          time.monotonic() - wall0)
    result_line(f"tracking over the legs, t = {window[0] / 1e3:.1f} .. {window[1] / 1e3:.1f} s "
                f"({(window[1] - window[0]) / 1e3:.1f} s of vehicle time), controller {controller}:")
    for line in format_metrics(metrics):
        result_line(line)
    result_line(f"tlog: {tlog} ({messages} messages)")
    if plot_dir is not None:
        for path in save_figures([result], Path(plot_dir), f"{case}_{controller}"):
            result_line(f"figure: {path}")
    return result


def _wait_ready(gcs: GcsClient, timeout_s: float):
    """HOME_POSITION seen and SYS_STATUS GPS + PREARM_CHECK healthy; returns the HOME_POSITION."""
    deadline = time.monotonic() + timeout_s
    gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, check=False)
    while time.monotonic() < deadline:
        gcs.recv(0.2)
        status, home = gcs.latest.get("SYS_STATUS"), gcs.latest.get("HOME_POSITION")
        healthy = status is not None and status.onboard_control_sensors_health & READY_BITS == READY_BITS
        if home is not None and healthy:
            return home
    status, home = gcs.latest.get("SYS_STATUS"), gcs.latest.get("HOME_POSITION")
    missing = []
    if home is None:
        missing.append("no HOME_POSITION")
    if status is None:
        missing.append("no SYS_STATUS")
    else:
        if not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_SENSOR_GPS:
            missing.append("GPS not healthy")
        if not status.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK:
            missing.append("pre-arm checks failing")
    texts = "; ".join(t for _s, t in gcs.statustexts[-3:])
    raise FlightError(f"vehicle not ready after {timeout_s:g} s: {', '.join(missing)}"
                      + (f" (last STATUSTEXT: {texts})" if texts else ""))


def _watch(gcs: GcsClient, record: FlightRecord, items: list, timeout_s: float, say) -> None:
    """Progress lines until the vehicle is on the ground and disarmed after having flown."""
    n = len(items)
    deadline = time.monotonic() + timeout_s
    was_in_air = False
    touchdown_wall = None
    land_sent = False
    printed: set[int] = set()
    next_progress_ms = None
    texts_seen = len(gcs.statustexts)
    ends_with_landing = items[-1].command in LAND_ITEMS
    home = gcs.latest.get("HOME_POSITION")
    home_ned = (home.x, home.y, home.z) if home is not None else (0.0, 0.0, 0.0)

    def where() -> str:
        pos, ref = gcs.latest.get("LOCAL_POSITION_NED"), gcs.latest.get("POSITION_TARGET_LOCAL_NED")
        if pos is None:
            return "position unknown"
        n_, e_, up = pos.x - home_ned[0], pos.y - home_ned[1], -(pos.z - home_ned[2])
        text = f"N {n_:6.2f} E {e_:6.2f} up {up:6.2f} m"
        if ref is not None:
            err = math.dist((pos.x, pos.y, pos.z), (ref.x, ref.y, ref.z))
            text += f", |P - P_d| {err:.3f} m"
        return text

    while True:
        if time.monotonic() > deadline:
            raise FlightError(f"timeout: the mission did not end within {timeout_s:.0f} s "
                              f"(mode {gcs.mode_name}, {len(record.reached)}/{n} items reached, {where()})")
        msg = gcs.recv(0.2)
        for _sev, text in gcs.statustexts[texts_seen:]:
            say(f"vehicle: {text}")
        texts_seen = len(gcs.statustexts)
        if msg is None or msg.get_srcSystem() != gcs.target_system:
            continue
        mtype = msg.get_type()
        t_s = record.last_ms / 1e3
        for seq in sorted(set(record.reached) - printed):  # also those that came while arming
            printed.add(seq)
            if seq >= n:
                continue
            say(f"t={record.reached[seq] / 1e3:7.1f} s  item {seq + 1}/{n} reached "
                f"({command_name(items[seq].command)}): {where()}")
            if seq == n - 1 and not ends_with_landing and not land_sent:
                say("mission complete: landing here (NAV_LAND)")
                gcs.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
                land_sent = True
        if mtype == "EXTENDED_SYS_STATE":
            if msg.landed_state in (M.MAV_LANDED_STATE_IN_AIR, M.MAV_LANDED_STATE_TAKEOFF,
                                    M.MAV_LANDED_STATE_LANDING):
                if not was_in_air:
                    say(f"t={t_s:7.1f} s  airborne")
                was_in_air = True
            elif msg.landed_state == M.MAV_LANDED_STATE_ON_GROUND and was_in_air and touchdown_wall is None:
                touchdown_wall = time.monotonic()
                say(f"t={t_s:7.1f} s  landed: {where()}")
        elif mtype == "HEARTBEAT" and gcs.is_vehicle_heartbeat(msg):
            armed = bool(msg.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if not armed:
                if touchdown_wall is not None:
                    say(f"t={t_s:7.1f} s  disarmed")
                    return
                reason = "; ".join(t for _s, t in gcs.statustexts[-3:]) or "no STATUSTEXT"
                raise FlightError(f"the vehicle disarmed before completing the mission "
                                  f"({'in the air' if was_in_air else 'before taking off'}; {reason})")
            if touchdown_wall is not None and time.monotonic() - touchdown_wall > DISARM_WAIT_S:
                say("still armed on the ground: disarming")
                gcs.disarm()
                say(f"t={t_s:7.1f} s  disarmed")
                return
        if record.last_ms and (next_progress_ms is None or record.last_ms >= next_progress_ms):
            if next_progress_ms is not None:
                current = gcs.latest.get("MISSION_CURRENT")
                item = f"item {current.seq + 1}/{n}" if current is not None else "item ?"
                say(f"t={t_s:7.1f} s  {gcs.mode_name:8s} {item}: {where()}")
            next_progress_ms = record.last_ms + PROGRESS_EVERY_S * 1e3


# --- figures ------------------------------------------------------------------------------------------------


def save_figures(flights: Sequence[FlightResult], out_dir: Path, tag: str) -> list[Path]:
    """3-D path against the reference and the position (and attitude) errors over the legs, per controller."""
    from quadsil_common import figures as F  # matplotlib only when figures are wanted

    out_dir.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []

    def aligned(f: FlightResult):
        pos = f.window(f.record.position)
        ref = np.asarray(f.record.target, float)
        p_d = np.column_stack([np.interp(pos[:, 0], ref[:, 0], ref[:, k]) for k in (1, 2, 3)])
        t_s = (pos[:, 0] - f.window_ms[0]) * 1e-3
        up = np.array([1.0, 1.0, -1.0])  # plots show altitude-up z, as the paper does
        return t_s, pos[:, 1:4] * up, p_d * up

    runs = [(f.controller, *aligned(f)) for f in flights]
    case = flights[0].case
    fig, ax = F.path_3d(runs[0][3], [(p, kind) for kind, _t, p, _p_d in runs], f"SIL {case}: 3D trajectory")
    F.equal_axes(ax, np.vstack([p_d for *_, p_d in runs]))
    paths.append(F.save_figure(fig, out_dir / f"sil_{tag}_3d.png"))

    xlabel = "t since the first corner [s]"
    pos = [(t, p - p_d, kind) for kind, t, p, p_d in runs]
    fig = F.error_panels(pos, F.POS_AXES, "m", f"SIL {case}: position tracking error over the legs", xlabel)
    paths.append(F.save_figure(fig, out_dir / f"sil_{tag}_pos_err.png"))

    att = []
    for f in flights:
        if f.attitude_available:
            a, a_d = paired_attitude(f.window(f.record.attitude), np.asarray(f.record.attitude_target, float))
            att.append(((a[:, 0] - f.window_ms[0]) * 1e-3, np.degrees(wrap_pi(a[:, 1:4] - a_d[:, 1:4])),
                        f.controller))
    if att:
        fig = F.error_panels(att, F.ATT_AXES, "deg", f"SIL {case}: attitude tracking error over the legs", xlabel)
        paths.append(F.save_figure(fig, out_dir / f"sil_{tag}_att_err.png"))
    return paths


# --- command line -------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quadsil fly",
        description="Fly the paper's rectangular mission (or a mission file) on a running vehicle and report "
        "the tracking metrics.",
        epilog="Start a vehicle first: `quadsil up` (instance 0 sends its API link to 14540).",
    )
    p.add_argument("--connect", default=DEFAULT_CONNECT,
                   help=f"pymavlink URL (default {DEFAULT_CONNECT}: where vehicle 0 sends its API link; "
                   "instance N: udpin:127.0.0.1:14540+N; or udpout:127.0.0.1:14580+N)")
    p.add_argument("--sysid", type=int, default=None,
                   help="system id to fly (default: the first vehicle heard)")
    p.add_argument("--case", choices=sorted(CASES), default="case2",
                   help="case2: the paper's vertical square (Eq. 56, default); case1: the horizontal one")
    p.add_argument("--size", type=float, default=20.0, help="side of the square, m (default 20)")
    p.add_argument("--altitude", type=float, default=10.0, help="takeoff altitude above home, m (default 10)")
    p.add_argument("--speed", type=float, default=None,
                   help="leg speed, m/s (default 0.5 for the rectangle; with --mission sets MPC_XY_CRUISE)")
    p.add_argument("--mission", default=None, metavar="FILE",
                   help="a QGC .plan or QGC WPL 110 file to fly instead of the rectangle")
    p.add_argument("--controller", choices=list(CONTROLLERS), default=None,
                   help="set CTRL_TYPE before the flight (default: keep the vehicle's)")
    p.add_argument("--tlog", default=None, metavar="PATH",
                   help="where to save every received message "
                   "(default out/flights/fly_<case>_<controller>_<time>.tlog)")
    p.add_argument("--timeout", type=float, default=600.0,
                   help="wall seconds for the whole flight (default 600)")
    p.add_argument("--plot", default=None, metavar="DIR", help="write figures (3D path, errors) into DIR")
    add_verbosity(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    setup_logging(args, "quadsil fly")
    if args.size <= 0 or args.altitude <= 0 or (args.speed is not None and args.speed <= 0):
        log.error("--size, --altitude and --speed must be > 0")
        return 2
    speed = args.speed if args.speed is not None or args.mission is not None else 0.5
    try:
        fly(args.connect, case=args.case, size_m=args.size, altitude_m=args.altitude, speed_m_s=speed,
            mission_path=args.mission, controller=args.controller, tlog_path=args.tlog,
            timeout_s=args.timeout, plot_dir=args.plot, target_system=args.sysid,
            out=log.info, product=lambda s: print(s, flush=True), warn=log.warning)
    except GcsError as e:
        log.error("FAILED: %s", e)
        return 1
    except KeyboardInterrupt:
        log.error("interrupted (the vehicle keeps flying its mission)")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
