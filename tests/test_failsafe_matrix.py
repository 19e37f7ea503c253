"""The failsafe matrix with real processes: each trigger × each action on a flying simulator + autopilot.

A row (:class:`Row`) is one entry of :data:`ROWS`: the parameters that choose the action, how the vehicle is
made ready (``start``), what triggers the failsafe, the mode the vehicle must switch to, the STATUSTEXT it must
say, and the final state (``landed`` = landed and disarmed; ``returned`` = that, at home; ``holding`` = Hold,
armed, still; ``terminated``; ``fell`` = disarmed in the air, on the ground after; ``flying`` = a warning only,
mode unchanged). Rows share vehicles: a row that ends holding hands the next one a vehicle in the air; a
termination, or a row that needs a full battery, reboots the autopilot (MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN 1).

Two vehicles, one per group: ``link`` rows (GCS and offboard link loss, whose timeouts run on the wall clock) fly
at ``--speed 2``: the trigger's delay takes from the timeout to the timeout + :data:`DETECT_WALL_S` of wall time,
and at most 2 × that window in simulated time (less when the machine cannot keep the pace; the pacer may catch up
within it, so 2 × the wall delay itself is no bound); ``fast`` rows (battery, geofence: simulated-time triggers)
fly at ``--speed 0``; so do the simulator's loss (SIGSTOP/SIGCONT by its pid), an injected motor failure
(terminated by the failure detector) and the GPS loss (position lost 5 s of simulated time after the last fix).
Tiny batteries (BAT1_CAPACITY 100 mAh, BAT_I_IDLE 10 A once airborne) and short
timeouts keep the whole file in about a minute (docs/failsafes.md, "how to test it yourself").
"""

from __future__ import annotations

import math
import struct
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import pytest

from autopilot import params as P
from autopilot.commander import Mode
from quadsil_common.geo import Origin, ned_to_geodetic
from quadsil_common.mav import mavlink

M = mavlink
NAN = math.nan
HOLD, TAKEOFF, LAND, RTL, OFFBOARD = (m.custom_mode for m in (Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL,
                                                               Mode.OFFBOARD))
DEFAULTS = {d.name: d.default for d in P.default_table(with_gains=False).decls}
INTS = {d.name for d in P.default_table(with_gains=False).decls if d.ptype == P.INT32}
LINK_SPEED = 2.0
DETECT_WALL_S = 1.5  # the wall time a link loss may take to be acted on beyond its timeout (a loaded machine)
DL_LOSS_S, OF_LOSS_S = 1.0, 0.5  # COM_DL_LOSS_T (its minimum), COM_OF_LOSS_T
FENCE_R_M = 8.0
ALT_M = 2.5  # MIS_TAKEOFF_ALT
COMMON = {"COM_DISARM_LAND": 0.5, "MPC_LAND_SPEED": 1.5, "MPC_XY_CRUISE": 1.0, "RTL_RETURN_ALT": 3.0,
          "COM_DL_LOSS_T": DL_LOSS_S, "COM_OF_LOSS_T": OF_LOSS_S, "MIS_TAKEOFF_ALT": ALT_M}


class Pilot:
    """A pymavlink GCS that flies a vehicle: keeps its heartbeat (``beating``), streams an offboard target
    (``target``), and records the simulated time (LOCAL_POSITION_NED), mode, landed state and STATUSTEXTs."""

    def __init__(self, vehicle):
        self.v = vehicle
        self.g = vehicle.gcs()
        self.beating, self.target = True, None
        self._beat_w = self._sp_w = -math.inf
        self.hb = None
        self.t_s, self.pos = 0.0, (NAN, NAN, NAN)
        self.landed_state = None
        self.texts: list[tuple[float, str, float]] = []  # (simulated s, text, wall s)
        self.max_r = 0.0  # the largest horizontal distance from the origin (home) since reset
        self.touched: set[str] = set()  # parameters set since the last restore
        self.modes: list[tuple[float, int]] = []
        self.last_beat = self.last_sp = (0.0, 0.0)  # (wall, sim) of the latest GCS heartbeat, setpoint sent
        self.g.taps.append(self._tap)
        self.g.connect(120.0)
        for mid, hz in ((M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 20), (M.MAVLINK_MSG_ID_HEARTBEAT, 10),
                        (M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, 10)):
            assert self.call(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz) == M.MAV_RESULT_ACCEPTED
        self.set_all(COMMON)

    def _tap(self, m) -> None:
        if m.get_srcSystem() == self.v.sysid:
            t = m.get_type()
            if t == "LOCAL_POSITION_NED":
                self.t_s, self.pos = m.time_boot_ms / 1000.0, (m.x, m.y, m.z)
                self.max_r = max(self.max_r, math.hypot(m.x, m.y))
            elif t == "HEARTBEAT" and m.get_srcComponent() == 1:
                if self.hb is None or self.hb.custom_mode != m.custom_mode:
                    self.modes.append((self.t_s, m.custom_mode))
                self.hb = m
            elif t == "EXTENDED_SYS_STATE":
                self.landed_state = m.landed_state
            elif t == "STATUSTEXT":
                self.texts.append((self.t_s, m.text, time.monotonic()))
        now = time.monotonic()
        if self.beating and now - self._beat_w >= 0.2:
            self._beat_w, self.last_beat = now, (now, self.t_s)
            self.g.heartbeat()
        if self.target is not None and now - self._sp_w >= 0.05:  # MAVSDK streams at 20 Hz
            self._sp_w, self.last_sp = now, (now, self.t_s)
            self.g.mav.set_position_target_local_ned_send(0, self.v.sysid, 1, M.MAV_FRAME_LOCAL_NED, 0x9F8,
                                                          *self.target, 0, 0, 0, 0, 0, 0, 0, 0)

    # --- state -------------------------------------------------------------------------------------------
    @property
    def mode(self):
        return None if self.hb is None else self.hb.custom_mode

    @property
    def armed(self) -> bool:
        return self.hb is not None and bool(self.hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)

    @property
    def terminated(self) -> bool:
        return self.hb is not None and self.hb.system_status == M.MAV_STATE_FLIGHT_TERMINATION

    def on_ground_disarmed(self) -> bool:
        return not self.armed and self.landed_state == M.MAV_LANDED_STATE_ON_GROUND and self.pos[2] > -0.3

    def until(self, pred, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pred():
                return True
            self.g.recv(0.02)
        return pred()

    def sim_wait(self, sim_s: float, timeout_s: float = 20.0) -> None:
        end = self.t_s + sim_s
        assert self.until(lambda: self.t_s >= end, timeout_s)

    def heard(self, text: str, since_s: float) -> tuple[float, float] | None:
        """(simulated, wall) time ``text`` was first heard at or after simulated ``since_s``."""
        return next(((t, w) for t, s, w in self.texts if t >= since_s and text in s), None)

    def said(self) -> list[str]:
        return [s for _, s, _ in self.texts[-6:]]

    # --- actions -----------------------------------------------------------------------------------------
    def call(self, command: int, *params: float) -> int:
        ack = self.g.call(command, *params)
        assert ack is not None, command
        return ack.result

    def set(self, name: str, value: float) -> None:
        wire, ptype = float(value), M.MAV_PARAM_TYPE_REAL32
        self.touched.add(name)
        if name in INTS:
            wire, ptype = struct.unpack("<f", struct.pack("<i", int(value)))[0], M.MAV_PARAM_TYPE_INT32
        for _ in range(3):
            self.g.mav.param_set_send(self.v.sysid, 1, name.encode(), wire, ptype)
            echo = self.g.wait("PARAM_VALUE", lambda m: m.param_id == name, 2.0)
            if echo is not None:
                assert echo.param_value == pytest.approx(wire), (name, value)
                return
        raise AssertionError(f"no PARAM_VALUE for {name}")

    def set_all(self, values: dict) -> None:
        for k, v in values.items():
            self.set(k, v)

    def take_off(self) -> None:
        assert self.until(self.on_ground_disarmed, 20.0), self.texts[-3:]
        assert self.call(M.MAV_CMD_NAV_TAKEOFF, NAN, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
        assert self.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED, self.texts[-3:]
        assert self.until(lambda: self.mode == HOLD and self.armed and self.pos[2] < -0.8 * ALT_M,
                          30.0), self.texts[-3:]

    def reboot(self) -> None:
        assert self.until(lambda: not self.armed, 10.0)
        assert self.call(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1) == M.MAV_RESULT_ACCEPTED
        self.hb = None
        assert self.until(lambda: self.hb is not None and self.hb.system_status == M.MAV_STATE_STANDBY, 20.0)

    def offboard(self, ned) -> None:
        """Stream ``ned`` and switch to OFFBOARD (MAVSDK: a setpoint first, then DO_SET_MODE)."""
        self.target = tuple(float(x) for x in ned)
        for _ in range(3):  # a loaded machine may stall the stream past COM_OF_LOSS_T: MAVSDK would retry too
            self.until(lambda: False, 0.1)
            if self.call(M.MAV_CMD_DO_SET_MODE, 1, 6, 0) == M.MAV_RESULT_ACCEPTED:
                break
        assert self.until(lambda: self.mode == OFFBOARD, 5.0), self.said()

    def hold(self) -> None:
        assert self.call(M.MAV_CMD_DO_SET_MODE, 1, 4, 3) == M.MAV_RESULT_ACCEPTED
        assert self.until(lambda: self.mode == HOLD, 5.0)
        self.target = None

    def away(self, n: float = 3.0) -> None:
        """Fly ``n`` m north (offboard) and hold there: a return then has somewhere to return from."""
        self.offboard((n, 0.0, -ALT_M))
        assert self.until(lambda: abs(self.pos[0] - n) < 0.3, 15.0)
        self.hold()

    def upload(self, items: list[dict], mission_type: int = M.MAV_MISSION_TYPE_FENCE) -> None:
        g = self.g
        g.mav.mission_count_send(self.v.sysid, 1, len(items), mission_type)
        deadline = time.monotonic() + 10.0
        sent: set[int] = set()
        while time.monotonic() < deadline:
            m = g.wait(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout_s=1.0,
                       cond=lambda m: m.mission_type == mission_type)
            if m is None:
                continue
            if m.get_type() == "MISSION_ACK":
                # The ACK of this upload comes after its last item. An earlier one can still be on its way: the
                # vehicle re-requests an item after 0.25 s of wall time, so on a loaded machine it gets one
                # twice and ACKs the repeat (CI: that ACK ended the next upload before it sent its item).
                if len(sent) < len(items):
                    continue
                assert m.type == M.MAV_MISSION_ACCEPTED
                return
            sent.add(m.seq)
            g.mav.mission_item_int_send(self.v.sysid, 1, **items[m.seq], mission_type=mission_type)
        raise AssertionError("upload did not finish")


def circle(r_m: float) -> dict:
    return item(0, M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 0.0, M.MAV_FRAME_GLOBAL_INT, param1=r_m)


def item(seq: int, command: int, north_m: float, frame: int, z: float = 0.0, param1: float = 0.0) -> dict:
    lat, lon, _ = ned_to_geodetic(Origin(), north_m, 0.0, 0.0)
    return dict(seq=seq, frame=frame, command=command, current=int(seq == 0), autocontinue=1, param1=param1,
                param2=0, param3=0, param4=NAN, x=round(lat * 1e7), y=round(lon * 1e7), z=z)


# --- rows ---------------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Row:
    id: str
    group: str  # "link" (--speed 2, wall-clock triggers) or "fast" (--speed 0)
    params: dict  # set before the trigger, restored to their defaults after the row
    trigger: Callable  # (pilot) -> None: makes the failsafe happen
    mode: int | None  # the mode it switches to (None: unchanged)
    text: str  # a STATUSTEXT it must say (substring)
    final: str  # landed | returned | holding | terminated | fell | flying
    start: str = "air"  # air: flying, holding | away: holding 3 m from home | fresh: rebooted, then flying
    setup: Callable | None = None  # (pilot) -> None: after start, before the trigger
    wall_timeout_s: float | None = None  # a wall-clock trigger: its timeout (checked in simulated time too)
    ground: dict = field(default_factory=dict)  # parameters set on the ground before the takeoff
    cleanup: Callable | None = None  # (pilot) -> None: after the row, pass or fail (a fault cleared)
    detect_s: float = 30.0  # wall seconds to wait for the first STATUSTEXT
    xfail: str = ""  # a known defect: the row is a strict xfail naming its issue


def gcs_silent(p: Pilot) -> None:
    p.beating = False


def offboard_silent(p: Pilot) -> None:
    p.target = None


def in_offboard(p: Pilot) -> None:
    p.offboard(p.pos[:2] + (-ALT_M,))


def drain(p: Pilot) -> None:
    p.set("BAT_I_IDLE", 10.0)  # hover ~29 A + 10 A from a 100 mAh battery: ~11 % a second


def to_the_fence(p: Pilot) -> None:
    p.offboard((30.0, 0.0, -ALT_M))  # the case, scaled: an offboard target far beyond the circle


def inject(unit: int, ftype: int, instance: int = 1) -> Callable:
    def trigger(p: Pilot) -> None:
        assert p.call(M.MAV_CMD_INJECT_FAILURE, unit, ftype, instance) == M.MAV_RESULT_ACCEPTED, p.said()
    return trigger


def gps_back(p: Pilot) -> None:
    """GPS on again, and the position known again before the next row: a row that starts at once met a vehicle
    still without a position, which refused Mission mode for that (seen: the fence-refusal test that follows)."""
    mark = p.t_s
    inject(4, 0, 0)(p)
    assert p.until(lambda: p.heard("Position regained", mark) is not None, 10.0), p.said()


def sim_paused(p: Pilot) -> None:
    """The simulator stopped (SIGSTOP by its pid) for twice the autopilot's --sim-timeout (1 s), then resumed."""
    import os
    import signal

    os.kill(p.v.sim.pid, signal.SIGSTOP)
    try:
        assert p.until(lambda: any("Failsafe: simulator lost" in s for _, s, _ in p.texts[-10:]), 5.0), p.said()
        p.until(lambda: False, 1.0)
    finally:
        os.kill(p.v.sim.pid, signal.SIGCONT)


FD_TERMINATE = {"SYS_FAILURE_EN": 1, "FD_FAIL_R": 15.0, "FD_FAIL_P": 15.0, "CBRK_FLIGHTTERM": 0}
TINY = {"BAT1_CAPACITY": 100.0, "BAT_LOW_THR": 0.5, "BAT_CRIT_THR": 0.3, "BAT_EMERGEN_THR": 0.2}


def _dll(act: int, mode, text: str, final: str, start: str = "air") -> Row:
    return Row(f"gcs-loss-{act}", "link", {"NAV_DLL_ACT": act}, gcs_silent, mode, text, final, start,
               setup=in_offboard, wall_timeout_s=DL_LOSS_S)  # flying offboard, so that Hold is a mode change


def _obl(act: int, mode, text: str, final: str, start: str = "air") -> Row:
    return Row(f"offboard-loss-{act}", "link", {"COM_OBL_RC_ACT": act}, offboard_silent, mode, text, final, start,
               setup=in_offboard, wall_timeout_s=OF_LOSS_S)


def _bat(act: int, mode, text: str, final: str) -> Row:
    return Row(f"battery-{act}", "fast", {"COM_LOW_BAT_ACT": act}, drain, mode, text, final, "fresh", ground=TINY)


def _fence(act: int, mode, text: str, final: str, start: str = "air") -> Row:
    return Row(f"geofence-{act}", "fast", {"GF_ACTION": act}, to_the_fence, mode, text, final, start)


ROWS = [
    # link loss: holds first (the vehicle stays up for the next row), then the rows that end on the ground
    _dll(P.DLL_ACT_HOLD, HOLD, "GCS link lost: holding", "holding"),
    _obl(0, HOLD, "Offboard lost: holding", "holding"),  # 0-2: Position, without manual control input Hold
    _obl(1, HOLD, "Offboard lost: holding", "holding"),
    _obl(2, HOLD, "Offboard lost: holding", "holding"),
    _obl(5, HOLD, "Offboard lost: holding", "holding"),
    _dll(P.DLL_ACT_RETURN, RTL, "GCS link lost: returning", "returned", start="away"),
    _obl(3, RTL, "Offboard lost: returning", "returned", start="away"),
    _dll(P.DLL_ACT_LAND, LAND, "GCS link lost: landing", "landed"),
    _obl(4, LAND, "Offboard lost: landing", "landed"),
    _dll(P.DLL_ACT_DISARM, None, "Disarmed (GCS link lost)", "fell"),
    _obl(7, None, "Disarmed (offboard lost)", "fell"),
    _dll(P.DLL_ACT_TERMINATE, None, "Flight termination active", "terminated"),
    _obl(6, None, "Flight termination active", "terminated", start="fresh"),
    # geofence (an 8 m circle; GF_MAX_VER_DIST 2 m for the warning, which the takeoff to 2.5 m breaches)
    Row("geofence-1", "fast", {"GF_ACTION": P.GF_ACT_WARN}, lambda p: p.take_off(), None,
        "Geofence exceeded max altitude", "flying", start="ground", ground={"GF_MAX_VER_DIST": 2.0}),
    _fence(P.GF_ACT_HOLD, HOLD, "Geofence breached: holding", "holding"),
    # Return from a breach ~1 m out: the vehicle still swings from its stop when the return leg counts as arrived,
    # so it lands inside the fence, not necessarily within NAV_ACC_RAD of home (the returned rows are the links')
    _fence(P.GF_ACT_RETURN, RTL, "Geofence breached: returning", "landed"),
    _fence(P.GF_ACT_LAND, LAND, "Geofence breached: landing", "landed"),
    _fence(P.GF_ACT_TERMINATE, None, "Flight termination active", "terminated"),
    # battery: low at 50 %, critical at 30 %, emergency at 20 % of a 100 mAh battery (~80 % left after the climb)
    _bat(P.LOW_BAT_WARN, None, "Battery emergency", "flying"),
    _bat(P.LOW_BAT_LAND, LAND, "Battery critical: landing", "landed"),
    _bat(P.LOW_BAT_RETURN, RTL, "Battery critical: returning", "landed"),  # then Land at the emergency
    _bat(P.LOW_BAT_RETURN_TERMINATE, RTL, "Battery critical: returning", "terminated"),
    # simulator lost in the air: no action is possible (time stops with it); the flight carries on when it is back
    Row("simulator-lost", "fast", {}, sim_paused, None, "Simulator link regained", "holding"),
    # motor 1 off at 8 m (as tests/test_failure_injection.py): the attitude check at 15 deg terminates the flight
    Row("motor-failure-terminate", "fast", FD_TERMINATE, inject(101, 1), None,
        "Critical failure detected: terminate flight", "terminated", start="fresh", ground={"MIS_TAKEOFF_ALT": 8.0},
        cleanup=inject(101, 0)),
    # GPS off (position lost after 5 s of simulated time) in Hold: descend, land, disarm
    Row("gps-loss-hold", "fast", {"SYS_FAILURE_EN": 1}, inject(4, 1, 0), LAND, "Position lost: descending",
        "landed", cleanup=gps_back, detect_s=10.0),
]


def _ready(p: Pilot, row: Row) -> None:
    """Bring the shared vehicle into the row's start state."""
    if p.terminated or row.start == "fresh":
        if p.armed:
            assert p.call(M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
            assert p.until(p.on_ground_disarmed, 20.0)
        p.reboot()
    if row.start == "ground":
        if p.armed:
            assert p.call(M.MAV_CMD_NAV_LAND, 0, 0, 0, NAN, NAN, NAN, NAN) == M.MAV_RESULT_ACCEPTED
        assert p.until(p.on_ground_disarmed, 20.0)
    p.set_all(row.ground)
    if row.start in ("air", "away", "fresh") and p.armed and p.mode != HOLD:
        p.hold()
    if row.start in ("air", "away", "fresh") and not p.armed:
        p.take_off()
    if row.start == "away":
        p.away()


def _final(p: Pilot, row: Row, home=(0.0, 0.0)) -> None:
    where = f"{row.id}: {p.said()}"
    if row.final in ("landed", "returned"):
        assert p.until(p.on_ground_disarmed, 30.0), where
        if row.final == "returned":
            # within NAV_ACC_RAD: where the return leg counts as arrived and the descent begins
            assert math.hypot(p.pos[0] - home[0], p.pos[1] - home[1]) < DEFAULTS["NAV_ACC_RAD"], (where, p.pos)
    elif row.final == "holding":
        assert p.until(lambda: p.mode == HOLD and p.armed, 5.0), where
        at = p.pos
        end = p.t_s + (3.0 if row.id.startswith("geofence") else 1.5)
        assert p.until(lambda: p.t_s >= end or p.mode != HOLD or not p.armed, 20.0)
        # a geofence stop overshoots and swings back: 3 s after Hold began the vehicle was 3.31 and 3.43 m from
        # where it began (two runs, the default presets; about 2 m with the presets before the robust tuning, whose
        # position loop was stiffer); bound 1.5x
        assert p.mode == HOLD and p.armed and math.dist(at, p.pos) < 5.1, (where, at, p.pos)
    elif row.final == "terminated":
        assert p.until(lambda: p.terminated and not p.armed and p.pos[2] > -0.3, 20.0), where
    elif row.final == "fell":
        assert p.until(lambda: not p.armed and not p.terminated and p.pos[2] > -0.3, 20.0), where
    else:  # flying: a warning only
        assert p.armed and p.mode in (HOLD, TAKEOFF), where


def fly(p: Pilot, row: Row) -> None:
    """One row: ready, set up, trigger; then the STATUSTEXT, the mode, the final state; then restore."""
    _ready(p, row)
    if row.setup is not None:
        row.setup(p)
    p.set_all(row.params)
    mode_before, mark = p.mode, p.t_s
    p.max_r = math.hypot(p.pos[0], p.pos[1])
    try:
        _trigger_and_check(p, row, mode_before, mark)
        _final(p, row)
    finally:
        p.beating, p.target = True, None
        if row.cleanup is not None:
            p.set_all({"SYS_FAILURE_EN": 1})
            row.cleanup(p)
        p.set_all({k: COMMON.get(k, DEFAULTS[k]) for k in p.touched if k in DEFAULTS})
        p.touched.clear()


def _trigger_and_check(p: Pilot, row: Row, mode_before, mark: float) -> None:
    row.trigger(p)
    cut_w, cut_s = p.last_beat if row.trigger is gcs_silent else p.last_sp if row.trigger is offboard_silent \
        else (time.monotonic(), p.t_s)
    try:
        first = "GCS link lost" if row.trigger is gcs_silent else row.text
        assert p.until(lambda: p.heard(first, mark) is not None, row.detect_s), (row.id, p.said())
        if row.wall_timeout_s is not None:  # a wall-clock timeout: its delay bounded in wall and simulated time
            at_s, at_w = p.heard(first, mark)
            wall, sim = at_w - cut_w, at_s - cut_s
            assert row.wall_timeout_s <= wall < row.wall_timeout_s + DETECT_WALL_S, (row.id, wall)
            assert 0.0 < sim <= LINK_SPEED * (row.wall_timeout_s + DETECT_WALL_S), (row.id, sim, wall)
        if row.mode is not None:
            assert p.until(lambda: p.mode == row.mode, 5.0), (row.id, p.modes[-3:])
        assert p.until(lambda: p.heard(row.text, mark) is not None, 10.0), (row.id, p.said())
        if row.final == "flying":
            assert p.mode in (mode_before, HOLD, TAKEOFF), row.id
    finally:
        p.beating, p.target = True, None


@pytest.fixture(scope="class")
def pilot(request, tmp_path_factory):
    """A vehicle for one class of rows (its group's speed), stopped by pid when the class is done."""
    from conftest import VehicleStarter

    starter = VehicleStarter(tmp_path_factory.mktemp("matrix"))
    try:
        yield Pilot(starter(scenario="ground", speed=request.cls.SPEED))
    finally:
        starter.stop_all()


class TestLinkLoss:
    SPEED = str(LINK_SPEED)

    @pytest.mark.parametrize("row", [r for r in ROWS if r.group == "link"], ids=lambda r: r.id)
    def test_row(self, pilot, row):
        fly(pilot, row)


class TestSimulatedTimeTriggers:
    SPEED = "0"

    @pytest.mark.parametrize("row", [pytest.param(r, marks=pytest.mark.xfail(strict=True, reason=r.xfail))
                                     if r.xfail else r for r in ROWS if r.group == "fast"], ids=lambda r: r.id)
    def test_row(self, pilot, row):
        fenced = getattr(pilot, "fenced", False)
        if row.id.startswith("geofence") and not fenced:
            pilot.upload([circle(FENCE_R_M)])
            pilot.fenced = True
        elif not row.id.startswith("geofence") and fenced:
            pilot.g.mav.mission_clear_all_send(pilot.v.sysid, 1, M.MAV_MISSION_TYPE_FENCE)
            assert pilot.g.wait("MISSION_ACK", timeout_s=3.0) is not None
            pilot.fenced = False
        fly(pilot, row)
        if row.id.startswith("geofence") and row.final not in ("flying", "terminated"):  # a terminated one falls on
            assert pilot.max_r < FENCE_R_M, (row.id, pilot.max_r)  # the stop is inside, not after the line

    def test_a_mission_leaving_the_fence_is_refused_at_start(self, pilot):
        """MISSION_START and AUTO.MISSION with a waypoint beyond the fence: DENIED with the offending item named
        (PX4's feasibility check); the same mission inside a larger fence starts."""
        p = pilot
        _ready(p, Row("mission", "fast", {}, None, None, "", "", start="ground"))
        wp, rel = M.MAV_CMD_NAV_WAYPOINT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
        p.upload([item(0, wp, 5.0, rel, 3.0), item(1, wp, 20.0, rel, 3.0)], M.MAV_MISSION_TYPE_MISSION)
        p.upload([circle(15.0)])
        mark = p.t_s
        assert p.call(M.MAV_CMD_MISSION_START, 0, 0) == M.MAV_RESULT_DENIED
        assert p.until(lambda: p.heard("Geofence violation for waypoint 1", mark) is not None, 3.0), p.said()
        assert p.until(lambda: p.heard("Mission start denied: mission leaves the geofence", mark), 3.0), p.said()
        assert p.call(M.MAV_CMD_DO_SET_MODE, 1, 4, 4) == M.MAV_RESULT_DENIED and p.mode != Mode.MISSION.custom_mode
        p.upload([circle(25.0)])
        assert p.call(M.MAV_CMD_DO_SET_MODE, 1, 4, 4) == M.MAV_RESULT_ACCEPTED, ("inside the 25 m circle", p.said())
        assert p.call(M.MAV_CMD_DO_SET_MODE, 1, 4, 3) == M.MAV_RESULT_ACCEPTED  # back to Hold, on the ground
        p.g.mav.mission_clear_all_send(p.v.sysid, 1, M.MAV_MISSION_TYPE_ALL)
        assert p.g.wait("MISSION_ACK", timeout_s=3.0) is not None
