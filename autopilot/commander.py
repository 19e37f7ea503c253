"""Commander: flight modes, arming, pre-arm checks and failsafes of one vehicle (PX4's commander, pure).

Like PX4's commander without its uORB plumbing: every method takes the time it acts at (simulated seconds
``now_s``; the GCS-link watchdog takes the wall clock, see :meth:`Commander.check_datalink`) and returns a
:class:`Decision`; announcements are queued in :attr:`Commander.outbox` as ``(severity, text)`` for the runtime
to send as STATUSTEXT. No sockets, no clocks. The battery model (:mod:`autopilot.battery`) and the land detector
(:mod:`autopilot.land_detector`) are its parts.

Modes (PX4 ``px4_custom_mode.h`` encoding ``custom_mode = sub << 24 | main << 16``, docs/mavlink.md): Hold =
AUTO.LOITER (boot mode), AUTO.TAKEOFF, AUTO.MISSION, AUTO.LAND, AUTO.RTL, OFFBOARD, POSCTL and ALTCTL (the
MANUAL_CONTROL modes). The ``--trajectory`` bench
is reported as OFFBOARD (the reference comes from outside the navigator).

Mode entry is an event: every switch (and a re-activation of the current mode, e.g. MISSION again after it
completed) queues a :class:`ModeEntered`; the flight takes them (:meth:`Commander.take_mode_entries`) and
activates the mode's setpoint source (PX4's NavigatorMode ``on_activation()``). A switch made by the navigator
itself, which has already set up the new mode's state, queues none (``set_mode(..., activate=False)``).

Failsafes:

- **simulator lost** (no HIL_SENSOR for ``--sim-timeout`` s): time stops with the simulator, so no flight
  action is possible or needed; the failsafe blocks arming, reports CRITICAL and is announced; on regain the
  vehicle carries on.
- **GCS link lost** (``NAV_DLL_ACT``, ``COM_DL_LOSS_T``; disabled by default, like PX4): after a GCS heartbeat
  was once seen, none for ``COM_DL_LOSS_T`` wall-clock seconds ⇒ hold / return / land / terminate / disarm
  while flying.
- **battery** (``COM_LOW_BAT_ACT``): warning at ``BAT_LOW_THR``; at ``BAT_CRIT_THR`` land (2) or return (3, 4);
  at ``BAT_EMERGEN_THR`` land (2, 3) or terminate (4).
- **geofence** (``GF_ACTION``; the check is :mod:`autopilot.geofence`, run by the flight): on the step a
  (predicted) breach begins, warn, hold, return, terminate or land while flying; cleared when back inside.

docs/failsafes.md has each failsafe's trigger, parameters, action and how to test it.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

from autopilot import params as P
from autopilot.battery import BatteryModel
from autopilot.datalink import DatalinkWatchdog
from autopilot.geofence import GeofenceMonitor, Violation
from autopilot.land_detector import LandDetector
from quadsil_common.mav import mavlink

SEV_EMERGENCY = mavlink.MAV_SEVERITY_EMERGENCY
SEV_CRITICAL = mavlink.MAV_SEVERITY_CRITICAL
SEV_WARNING = mavlink.MAV_SEVERITY_WARNING
SEV_NOTICE = mavlink.MAV_SEVERITY_NOTICE
SEV_INFO = mavlink.MAV_SEVERITY_INFO

FORCE_MAGIC = (21196, 2989)  # COMPONENT_ARM_DISARM param2: spec/MAVSDK, and ArduPilot's (MAVProxy, QGC force)


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's packed custom_mode: ``sub << 24 | main << 16`` (px4_custom_mode.h, little-endian union)."""
    return (sub << 24) | (main << 16)


class Mode(enum.Enum):
    """Flight modes the vehicle implements; value = PX4 (main_mode, sub_mode)."""

    HOLD = (4, 3)  # AUTO.LOITER
    TAKEOFF = (4, 2)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    OFFBOARD = (6, 0)
    POSCTL = (3, 0)  # Position: MANUAL_CONTROL sticks as velocity setpoints, position held when centred
    ALTCTL = (2, 0)  # Altitude: sticks tilt the vehicle, throttle a climb rate; altitude held, not position

    @property
    def custom_mode(self) -> int:
        return px4_custom_mode(*self.value)

    @property
    def label(self) -> str:
        return _LABELS[self]

    @classmethod
    def from_custom(cls, custom_mode: int) -> Mode | None:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        return cls.from_main_sub(main, sub)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Mode | None:
        if main == 4:
            for m in cls:
                if m.value == (4, sub):
                    return m
            return None
        for m in cls:
            if m.value[0] == main and main != 4:
                return m if sub == 0 else None
        return None


_LABELS = {
    Mode.HOLD: "Hold",
    Mode.TAKEOFF: "Takeoff",
    Mode.MISSION: "Mission",
    Mode.RTL: "Return",
    Mode.LAND: "Land",
    Mode.OFFBOARD: "Offboard",
    Mode.POSCTL: "Position",
    Mode.ALTCTL: "Altitude",
}

# PX4 HEARTBEAT base_mode flags per mode (HEARTBEAT.hpp): AUTO|GUIDED|STABILIZE, offboard GUIDED|STABILIZE.
_AUTO_FLAGS = (
    mavlink.MAV_MODE_FLAG_AUTO_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
)
_MODE_FLAGS = {m: _AUTO_FLAGS for m in Mode} | {
    Mode.OFFBOARD: mavlink.MAV_MODE_FLAG_GUIDED_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED,
    Mode.POSCTL: mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED
    | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED,
    Mode.ALTCTL: mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_STABILIZE_ENABLED,
}
MANUAL_MODES = (Mode.POSCTL, Mode.ALTCTL)  # flown from MANUAL_CONTROL: need it to enter, NAV_RCL_ACT on its loss
# modes that cannot be entered without a horizontal position (LAND can: it descends; OFFBOARD: the flight decides)
NEEDS_POSITION = (Mode.POSCTL, Mode.HOLD, Mode.TAKEOFF, Mode.MISSION, Mode.RTL)


class Failsafe(enum.Enum):
    SIM_LOST = "simulator lost"
    GCS_LOST = "GCS link lost"
    BATTERY_LOW = "battery low"
    BATTERY_CRITICAL = "battery critical"
    BATTERY_EMERGENCY = "battery emergency"
    GEOFENCE = "geofence breached"
    POSITION_LOST = "position lost"


class Decision(NamedTuple):
    """Outcome of a request: the MAV_RESULT to ACK with and why (for STATUSTEXT)."""

    result: int
    reason: str = ""

    @property
    def ok(self) -> bool:
        return self.result == mavlink.MAV_RESULT_ACCEPTED


ACCEPTED = Decision(mavlink.MAV_RESULT_ACCEPTED)


def denied(reason: str) -> Decision:
    return Decision(mavlink.MAV_RESULT_DENIED, reason)


class Snapshot(NamedTuple):
    """What the commander sees of the vehicle each control step (ground truth, NED)."""

    p_ned_m: tuple[float, float, float]
    v_ned_m_s: tuple[float, float, float]
    yaw_rad: float
    valid: bool = True


@dataclass
class Home:
    """Home position in the local NED frame (and geodetic, filled by the runtime from the origin)."""

    p_ned_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    manual: bool = False  # set by DO_SET_HOME: arming does not move it


class ModeEntered(NamedTuple):
    """A mode became active (or was re-activated); ``seq`` counts the entries since boot."""

    mode: Mode
    seq: int


# ------------------------------------------------------------------------------------------------------------
# commander


@dataclass
class Commander:
    """Modes, arming and failsafes of one vehicle; ``prm`` is the live parameter mapping (read only)."""

    prm: Mapping[str, float]
    mode: Mode = Mode.HOLD
    armed: bool = False
    terminated: bool = False
    home: Home | None = None
    failsafes: set = field(default_factory=set)
    outbox: list = field(default_factory=list)  # (severity, text) for STATUSTEXT
    sim_alive: bool = False
    sim_seen: bool = False  # a HIL_SENSOR arrived at least once
    state_valid: bool = False
    mission_available: bool = False  # a mission with at least one item is stored
    offboard_fresh: bool = False  # a valid offboard setpoint arrived within COM_OF_LOSS_T (the flight decides)
    manual_fresh: bool = False  # MANUAL_CONTROL arrived within COM_RC_LOSS_T (the flight decides)
    position_valid: bool = True  # a horizontal position estimate exists (False: GPS lost, see set_position_valid)
    posctl_fallback: bool = False  # Position mode fell back to Altitude on a position loss: back when it returns
    takeover_from_offboard: bool = False  # set_mode left OFFBOARD (see set_mode); the flight takes and clears it
    delayed: tuple | None = None  # (mode, why, due_s, entry_seq): a failsafe action waiting out COM_FAIL_ACT_T
    battery: BatteryModel = field(default_factory=BatteryModel)
    land: LandDetector = field(default_factory=LandDetector)
    armed_at_s: float = math.nan
    landed_at_s: float = math.nan
    flew_since_arming: bool = False
    nav_landing: bool = False  # navigator descends to land (LAND, RTL final, mission land item)
    nav_takeoff: bool = False  # navigator climbs from the ground (takeoff phase)
    datalink: DatalinkWatchdog = field(default_factory=DatalinkWatchdog)  # which GCS it hears and follows
    geofence: GeofenceMonitor = field(default_factory=GeofenceMonitor)  # breach state (FENCE_STATUS)
    last_snapshot: Snapshot | None = None
    entries: list = field(default_factory=list)  # ModeEntered events not yet taken by the flight
    entry_seq: int = 0  # mode entries since boot (a climb mode takes off once per arming and entry)
    arm_count: int = 0

    # --- announcements --------------------------------------------------------------------------------------
    def say(self, severity: int, text: str) -> None:
        self.outbox.append((severity, text[:50]))

    def drain_outbox(self) -> list[tuple[int, str]]:
        out, self.outbox = self.outbox, []
        return out

    # --- derived state --------------------------------------------------------------------------------------
    @property
    def landed(self) -> bool:
        return self.land.landed

    @property
    def in_air(self) -> bool:
        return self.armed and not self.landed

    def alt_above_home_m(self, snap: Snapshot | None = None) -> float:
        snap = snap or self.last_snapshot
        if snap is None:
            return 0.0
        ground = self.home.p_ned_m[2] if self.home else snap.p_ned_m[2]
        return ground - snap.p_ned_m[2]

    def landed_state(self) -> int:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE (PX4: landed ⇒ ON_GROUND, else TAKEOFF/LANDING/IN_AIR)."""
        if self.land.landed:
            return mavlink.MAV_LANDED_STATE_ON_GROUND
        if self.armed and self.nav_takeoff:
            return mavlink.MAV_LANDED_STATE_TAKEOFF
        if self.armed and self.nav_landing:
            return mavlink.MAV_LANDED_STATE_LANDING
        return mavlink.MAV_LANDED_STATE_IN_AIR

    def system_status(self) -> int:
        """MAV_STATE: STANDBY disarmed, ACTIVE armed, CRITICAL (failsafe, simulator lost), TERMINATION."""
        if self.terminated:
            return mavlink.MAV_STATE_FLIGHT_TERMINATION
        if self.armed:
            return mavlink.MAV_STATE_CRITICAL if self.failsafes else mavlink.MAV_STATE_ACTIVE
        if Failsafe.SIM_LOST in self.failsafes and self.sim_seen:
            return mavlink.MAV_STATE_CRITICAL
        return mavlink.MAV_STATE_STANDBY

    def base_mode(self) -> int:
        flags = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | _MODE_FLAGS[self.mode]
        if self.armed:
            flags |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        return flags

    def custom_mode(self) -> int:
        return self.mode.custom_mode

    # --- pre-arm checks and arming --------------------------------------------------------------------------
    def prearm_failures(self) -> list[str]:
        """Reasons arming would be refused now (empty = ready to fly)."""
        why = []
        if not self.sim_alive:
            why.append("no simulator link")
        if not self.state_valid:
            why.append("no valid state estimate")
        if self.home is None:
            why.append("home position not set")
        b = self.battery.state
        if b.remaining <= self.prm["BAT_LOW_THR"]:
            why.append(f"battery low ({100 * b.remaining:.0f}%)")
        active = [f.value for f in self.failsafes if (f is not Failsafe.SIM_LOST or self.sim_alive)
                  and (f is not Failsafe.POSITION_LOST or self.mode in NEEDS_POSITION)]
        if active:
            why.append("failsafe active: " + ", ".join(sorted(active)))
        if self.terminated:
            why.append("flight terminated (reboot to clear)")
        if self.mode is Mode.MISSION and not self.mission_available:
            why.append("no mission")
        if (self.mode is Mode.OFFBOARD and not self.offboard_fresh) or (
            self.mode in MANUAL_MODES and not self.manual_fresh
        ):
            why.append("no offboard setpoint" if self.mode is Mode.OFFBOARD else "no manual control input")
        return why

    def arm(self, now_s: float, force: bool = False) -> Decision:
        """Arm (idempotent). ``force`` skips the pre-arm checks (magic 21196/2989)."""
        if self.armed:
            return ACCEPTED
        why = self.prearm_failures()
        if why and not force:
            reason = why[0]
            self.say(SEV_CRITICAL, f"Arming denied: {reason}")
            return denied(reason)
        if why:
            self.say(SEV_WARNING, f"Arming forced: {why[0]}")
        self.armed = True
        self.arm_count += 1
        self.armed_at_s = now_s
        self.flew_since_arming = False
        snap = self.last_snapshot
        if snap is not None and snap.valid and (self.home is None or not self.home.manual) and self.landed:
            self.home = Home(tuple(snap.p_ned_m), snap.yaw_rad)
        self.say(SEV_INFO, "Armed")
        return ACCEPTED

    def disarm(self, now_s: float, force: bool = False, why: str = "") -> Decision:  # noqa: ARG002
        """Disarm (idempotent). In the air only with ``force``."""
        if not self.armed:
            return ACCEPTED
        if self.in_air and not force:
            self.say(SEV_CRITICAL, "Disarming denied: not landed")
            return denied("not landed")
        self.armed = False
        self.nav_takeoff = self.nav_landing = False
        self.say(SEV_INFO, f"Disarmed{' (' + why + ')' if why else ''}")
        return ACCEPTED

    def terminate(self, now_s: float) -> Decision:
        """Flight termination: motors off for good (until reboot)."""
        self.terminated = True
        self.say(SEV_EMERGENCY, "Flight termination active")
        self.armed = False
        return ACCEPTED

    # --- modes ----------------------------------------------------------------------------------------------
    def request_mode(  # noqa: ARG002 - now_s: every request carries its time
        self, mode: Mode | None, now_s: float = 0.0, *, quiet: bool = False, reactivate: bool = False
    ) -> Decision:
        """Switch mode if its entry conditions hold; the current mode again is accepted and changes nothing,
        unless ``reactivate`` (its entry runs again: a new takeoff altitude, MISSION after it completed)."""
        if mode is None:
            return Decision(mavlink.MAV_RESULT_UNSUPPORTED, "unknown mode")
        if mode is self.mode and not reactivate:
            return ACCEPTED
        reason = ""
        if mode is Mode.MISSION and not self.mission_available:
            reason = "no mission uploaded"
        elif mode is Mode.OFFBOARD and not self.offboard_fresh:
            reason = "no offboard setpoint stream"
        elif mode in MANUAL_MODES and not self.manual_fresh:
            reason = "no manual control input"
        elif mode in (Mode.RTL,) and self.home is None:
            reason = "no home position"
        elif mode in NEEDS_POSITION and not self.position_valid:
            reason = "no valid position"
        if reason:
            if not quiet:
                self.say(SEV_CRITICAL, f"Mode change denied: {reason}")
            return denied(reason)
        self._enter(mode)
        return ACCEPTED

    def set_mode(self, mode: Mode, why: str = "", *, activate: bool = True, again: bool = False) -> None:
        """Unconditional switch (navigator transitions, failsafes); ``activate=False``: the caller has already
        set up the new mode's state, no ModeEntered is queued; ``again``: the current mode is entered anew (a
        failsafe Hold stops a reposition leg flown in Hold)."""
        if mode is not self.mode or again:
            # a takeover from OFFBOARD (a failsafe, a controller fault): the new mode starts where the vehicle is,
            # not at the offboard reference, which may be a target far away (the flight takes the flag)
            self.takeover_from_offboard |= activate and self.mode is Mode.OFFBOARD and mode is not Mode.OFFBOARD
            self._enter(mode, queue=activate)
            if why:
                self.say(SEV_INFO, why)

    def _enter(self, mode: Mode, queue: bool = True) -> None:
        self.mode = mode
        self.entry_seq += 1
        if queue:
            self.entries.append(ModeEntered(mode, self.entry_seq))

    def take_mode_entries(self) -> list[ModeEntered]:
        """The mode entries since the last call, oldest first (the flight activates the latest)."""
        out, self.entries = self.entries, []
        return out

    # --- home -----------------------------------------------------------------------------------------------
    def set_home(self, p_ned_m, yaw_rad: float = 0.0, manual: bool = True) -> None:
        self.home = Home(tuple(float(v) for v in p_ned_m), float(yaw_rad), manual)

    # --- links and failsafes --------------------------------------------------------------------------------
    def on_gcs_heartbeat(self, wall_s: float, sysid: int = 255) -> None:
        """A GCS HEARTBEAT from ``sysid`` (:class:`autopilot.datalink.DatalinkWatchdog` decides whom it follows)."""
        if not self.datalink.heartbeat(wall_s, sysid, Failsafe.GCS_LOST in self.failsafes):
            return
        if Failsafe.GCS_LOST in self.failsafes:
            self.failsafes.discard(Failsafe.GCS_LOST)
            self.say(SEV_INFO, "GCS link regained")

    def check_datalink(self, wall_s: float, now_s: float) -> None:
        """GCS-link watchdog on the wall clock (the GCS's heartbeats are paced by the wall clock)."""
        last = self.datalink.last_s()
        if last is None or Failsafe.GCS_LOST in self.failsafes:
            return
        if wall_s - last <= self.prm["COM_DL_LOSS_T"]:
            return
        act = int(self.prm["NAV_DLL_ACT"])
        if act == P.DLL_ACT_DISABLED:
            return
        self.failsafes.add(Failsafe.GCS_LOST)
        self.say(SEV_CRITICAL, "Failsafe: GCS link lost")
        if self.in_air:
            self._failsafe_action(act, now_s, "GCS link lost")

    def _failsafe_action(self, act: int, now_s: float, what: str) -> None:
        if not self.position_valid and act in (P.DLL_ACT_HOLD, P.DLL_ACT_RETURN):
            act = P.DLL_ACT_LAND  # neither can fly without a position: descend (PX4's mode fallback)
        if act == P.DLL_ACT_HOLD:
            self.set_mode(Mode.HOLD, f"{what}: holding")
        elif act == P.DLL_ACT_RETURN and self.home is not None:
            failsafe_switch(self, now_s, Mode.RTL, f"{what}: returning")
        elif act in (P.DLL_ACT_RETURN, P.DLL_ACT_LAND):
            failsafe_switch(self, now_s, Mode.LAND, f"{what}: landing")
        elif act == P.DLL_ACT_TERMINATE:
            self.terminate(now_s)
        elif act == P.DLL_ACT_DISARM:
            self.disarm(now_s, force=True, why=what)

    def set_sim_link(self, alive: bool) -> None:
        """The runtime's simulator watchdog (wall clock): lost ⇒ failsafe + announcement; back ⇒ cleared."""
        if alive:
            self.sim_seen = True
        if alive == self.sim_alive:
            return
        self.sim_alive = alive
        if not alive:
            self.failsafes.add(Failsafe.SIM_LOST)
            self.say(SEV_CRITICAL, "Failsafe: simulator lost")
        elif Failsafe.SIM_LOST in self.failsafes:
            self.failsafes.discard(Failsafe.SIM_LOST)
            self.say(SEV_NOTICE, "Simulator link regained")

    # --- the per-step update --------------------------------------------------------------------------------
    def update(self, now_s: float, dt_s: float, snap: Snapshot, motor_cmd) -> None:
        """One control step: battery, home, land detector, auto-disarm, battery failsafe."""
        self.last_snapshot = snap
        self.state_valid = snap.valid
        self.battery.step(dt_s, motor_cmd, self.prm)
        if not snap.valid:
            return
        if self.home is None and not self.armed:
            self.home = Home(tuple(snap.p_ned_m), snap.yaw_rad)
            self.say(SEV_INFO, "Home position set")
        was_landed = self.land.landed
        may_land = (not self.armed) or self.nav_landing
        landed = self.land.update(now_s, self.alt_above_home_m(snap), snap.v_ned_m_s[2], may_land, self.prm)
        if self.armed and not landed:
            self.flew_since_arming = True
        if landed and not was_landed:
            self.landed_at_s = now_s
            self.nav_landing = False
            if self.armed:
                self.say(SEV_INFO, "Landing detected")
        if self.armed and landed and not self.nav_takeoff:
            if self.flew_since_arming:
                t = self.prm["COM_DISARM_LAND"]
                if t > 0 and now_s - self.landed_at_s >= t:
                    self.disarm(now_s, why="landed")
            else:
                t = self.prm["COM_DISARM_PRFLT"]
                if t > 0 and now_s - self.armed_at_s >= t:
                    self.disarm(now_s, why="no takeoff")
        if self.armed:
            _check_battery(self, now_s)
        if self.delayed is not None:
            _delayed_action(self, now_s)

    def arm_on_first_state(self, now_s: float, snap: Snapshot) -> Decision:
        """``--auto-arm``: forced arming on the first valid state, before that step's update (as the offline
        closed loop starts armed); home is that state."""
        self.last_snapshot, self.state_valid = snap, snap.valid
        return self.arm(now_s, force=True)

    def takeoff_started(self) -> None:
        """The navigator began climbing from the ground (or took over a vehicle that starts in the air)."""
        self.land.takeoff()
        self.nav_takeoff = True
        self.flew_since_arming = True


def _check_battery(c: Commander, now_s: float) -> None:
    """The battery failsafes of one step (COM_LOW_BAT_ACT at BAT_LOW_THR, BAT_CRIT_THR, BAT_EMERGEN_THR)."""
    rem = c.battery.state.remaining
    act = int(c.prm["COM_LOW_BAT_ACT"])
    if rem <= c.prm["BAT_LOW_THR"] and Failsafe.BATTERY_LOW not in c.failsafes:
        c.failsafes.add(Failsafe.BATTERY_LOW)
        c.say(SEV_WARNING, f"Low battery: {100 * rem:.0f}% remaining")
    if rem <= c.prm["BAT_CRIT_THR"] and Failsafe.BATTERY_CRITICAL not in c.failsafes:
        c.failsafes.add(Failsafe.BATTERY_CRITICAL)
        c.say(SEV_CRITICAL, f"Critical battery: {100 * rem:.0f}% remaining")
        if c.in_air and act == P.LOW_BAT_LAND:
            failsafe_switch(c, now_s, Mode.LAND, "Battery critical: landing")
        elif c.in_air and act in (P.LOW_BAT_RETURN, P.LOW_BAT_RETURN_TERMINATE):
            c._failsafe_action(P.DLL_ACT_RETURN, now_s, "Battery critical")
    if rem <= c.prm["BAT_EMERGEN_THR"] and Failsafe.BATTERY_EMERGENCY not in c.failsafes:
        c.failsafes.add(Failsafe.BATTERY_EMERGENCY)
        c.say(SEV_EMERGENCY, f"Battery emergency: {100 * rem:.0f}% remaining")
        if c.in_air and act in (P.LOW_BAT_LAND, P.LOW_BAT_RETURN) and c.mode is not Mode.LAND:
            failsafe_switch(c, now_s, Mode.LAND, "Battery emergency: landing")
        elif c.in_air and act == P.LOW_BAT_RETURN_TERMINATE:
            c.terminate(now_s)


def geofence_breach(c: Commander, now_s: float, v: Violation) -> None:
    """A (predicted) breach began: announce it (PX4's text) and take ``GF_ACTION`` while flying. A return or
    landing in progress is not turned into a hold or a return (the stronger action stays, as PX4's failsafe
    framework keeps the more severe one)."""
    act = int(c.prm["GF_ACTION"])
    c.failsafes.add(Failsafe.GEOFENCE)
    c.say(SEV_CRITICAL, v.text())
    if not c.in_air or act in (P.GF_ACT_NONE, P.GF_ACT_WARN):
        return
    if act == P.GF_ACT_TERMINATE:
        c.terminate(now_s)
    elif act == P.GF_ACT_LAND or (act == P.GF_ACT_RETURN and c.home is None):
        if c.mode is not Mode.LAND:
            c.set_mode(Mode.LAND, "Geofence breached: landing")
    elif c.mode in (Mode.RTL, Mode.LAND):
        return
    elif act == P.GF_ACT_RETURN:
        c.set_mode(Mode.RTL, "Geofence breached: returning")
    else:
        c.set_mode(Mode.HOLD, "Geofence breached: holding", again=True)


def geofence_clear(c: Commander) -> None:
    """The vehicle (and its stopping point) is inside again."""
    if Failsafe.GEOFENCE in c.failsafes:
        c.failsafes.discard(Failsafe.GEOFENCE)
        c.say(SEV_INFO, "Geofence: back inside")


def failsafe_switch(c: Commander, now_s: float, mode: Mode, why: str) -> None:
    """A failsafe's Return or Land: at once, or after ``COM_FAIL_ACT_T`` s of Hold (PX4 ``framework.cpp``: the
    user has that long to notice and switch modes; a mode switch meanwhile cancels the action). Holds,
    terminations and disarms are not delayed, nor the geofence's and the position loss's actions."""
    delay = c.prm["COM_FAIL_ACT_T"]
    if delay <= 0.0 or c.mode is mode or not c.in_air:
        c.set_mode(mode, why)
        return
    if c.delayed is not None and c.delayed[0] is mode:
        return  # the same action already waits
    text = f"{why.split(':')[0]}: holding {delay:g} s"
    if c.mode is Mode.HOLD:
        c.say(SEV_INFO, text)
    else:
        c.set_mode(Mode.HOLD, text)
    c.delayed = (mode, why, now_s + delay, c.entry_seq)

def _delayed_action(c: Commander, now_s: float) -> None:
    mode, why, due_s, seq = c.delayed
    if seq != c.entry_seq or not c.in_air:
        c.delayed = None  # the user (or another failsafe) switched modes, or it landed: cancelled
    elif now_s >= due_s:
        c.delayed = None
        c.set_mode(mode, why)


def set_position_valid(c: Commander, now_s: float, valid: bool, needs_position: bool) -> None:
    """The horizontal position estimate was lost or came back (the flight's GPS check, simulated time).

    Lost while flying (PX4 failsafe.cpp mode fallback): Position mode falls back to Altitude mode
    (``COM_POSCTL_NAVL`` 0) or descends (1); a mode that flies on the position (``needs_position``: Hold,
    Takeoff, Mission, Return, Land, a position or velocity offboard target) descends — AUTO.LAND flown
    without a position (PX4's Descend, which PX4 reports as AUTO.LAND too); Altitude mode and an attitude
    offboard target fly on. Back: the fallback to Altitude returns to Position mode (PX4 re-evaluates the
    user's intended mode); a descent goes on as a landing where the vehicle is."""
    if valid == c.position_valid:
        return
    c.position_valid = valid
    if valid:
        c.failsafes.discard(Failsafe.POSITION_LOST)
        c.say(SEV_INFO, "Position regained")
        if c.posctl_fallback and c.mode is Mode.ALTCTL and c.manual_fresh:
            c.set_mode(Mode.POSCTL, "Position regained: position mode")
        elif c.mode is Mode.LAND:
            c.set_mode(Mode.LAND, again=True)  # the navigator lands from here
        c.posctl_fallback = False
        return
    c.failsafes.add(Failsafe.POSITION_LOST)
    c.say(SEV_CRITICAL, "Failsafe: position lost")
    if not c.in_air or not needs_position:
        return
    if c.mode is Mode.POSCTL and int(c.prm["COM_POSCTL_NAVL"]) == 0:
        c.posctl_fallback = True
        c.set_mode(Mode.ALTCTL, "Position lost: altitude mode")
    else:
        c.set_mode(Mode.LAND, "Position lost: descending", again=True)
