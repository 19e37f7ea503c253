"""Geofence: whether the vehicle, or the point where it would stop, is inside the stored fence and the limits (pure).

What is enforced (docs/failsafes.md#geofence; PX4 ``navigator/geofence.cpp``, ``GeofenceBreachAvoidance``):

- the FENCE plan as QGC and MAVSDK upload it (mission type FENCE): polygon vertices (5001 inclusion, 5002
  exclusion; consecutive items, param1 = the polygon's vertex count) and circles (5003 inclusion, 5004
  exclusion; param1 = radius). The vehicle must be inside at least one inclusion area (when there is one) and
  outside every exclusion area; fences have no altitude (PX4). Return points (5000) are stored, not used.
- ``GF_MAX_HOR_DIST`` (horizontal distance from home) and ``GF_MAX_VER_DIST`` (altitude above home), 0 = off.
- ``GF_PREDICT`` = 1: the point judged is the predicted stopping point ``p + v (t_r + |v| / (2 a))`` per axis
  group (horizontal, vertical) — the distance flown during the reaction time plus the braking distance at a
  constant deceleration — so the breach action starts while the vehicle can still stop inside.

Times are passed in; nothing here has clocks or sockets. :class:`GeofenceMonitor` keeps what FENCE_STATUS reports.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

from autopilot.mission import executor as ex
from autopilot.mission.plan import AMSL_FRAMES, MissionItem
from quadsil_common.geo import Origin, geodetic_to_ned
from quadsil_common.mav import mavlink as M

# Stopping model of the prediction (docs/failsafes.md#geofence), measured on the default controller flying an
# offboard target 30 m out into circles of 8, 15 and 25 m (the flight code on the plant, no wind): from 3.8, 5.6
# and 7.1 m/s it stopped 3.6, 4.7 and 5.3 m on; the model says 6.9, 12.0 and 16.9 m (>= 1.5x). The reaction time
# covers the reference change reaching the position loop, the deceleration is what it brakes with.
REACTION_S = 1.2
BRAKE_M_S2 = 3.0
LEG_STEP_M = 1.0  # mission legs are checked every metre ...
LEG_SAMPLES_MAX = 5000  # ... up to this many points in all (longer missions coarser; 500 items, 1000 km: 0.04 s)

FENCE_BREACH_NONE, FENCE_BREACH_MAXALT, FENCE_BREACH_BOUNDARY = (
    M.FENCE_BREACH_NONE, M.FENCE_BREACH_MAXALT, M.FENCE_BREACH_BOUNDARY)


@dataclass(frozen=True)
class Circle:
    n_m: float
    e_m: float
    r_m: float

    def contains(self, n: float, e: float) -> bool:
        dn, de = n - self.n_m, e - self.e_m
        return dn * dn + de * de <= self.r_m * self.r_m


@dataclass(frozen=True)
class Polygon:
    vertices: tuple[tuple[float, float], ...]  # (north, east) m

    def contains(self, n: float, e: float) -> bool:
        """Even-odd ray casting (PX4 ``insidePolygon``)."""
        inside = False
        vs = self.vertices
        j = len(vs) - 1
        for i in range(len(vs)):
            ni, ei = vs[i]
            nj, ej = vs[j]
            if (ei > e) != (ej > e) and n < (nj - ni) * (e - ei) / (ej - ei) + ni:
                inside = not inside
            j = i
        return inside


@dataclass(frozen=True)
class Fence:
    """The fence areas in local NED metres around the origin, and the items that could not be used."""

    inclusion: tuple = ()  # Polygon | Circle
    exclusion: tuple = ()
    problems: tuple[str, ...] = ()

    @property
    def empty(self) -> bool:
        return not self.inclusion and not self.exclusion

    def allows(self, n: float, e: float) -> bool:
        """Inside one inclusion area (if there is any) and outside all exclusion areas."""
        if any(a.contains(n, e) for a in self.exclusion):
            return False
        return not self.inclusion or any(a.contains(n, e) for a in self.inclusion)


def compile_fence(items: Sequence[MissionItem], origin: Origin) -> Fence:
    """The FENCE plan's areas; a polygon whose vertices are not ``param1`` consecutive items of one kind is left
    out and named in ``problems`` (the upload validated each item, not the grouping)."""
    inc, exc, problems = [], [], []
    poly = {M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION: inc, M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION: exc}
    circ = {M.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION: inc, M.MAV_CMD_NAV_FENCE_CIRCLE_EXCLUSION: exc}

    def ne(item: MissionItem) -> tuple[float, float]:
        n, e, _ = geodetic_to_ned(origin, item.lat_deg, item.lon_deg, origin.alt_amsl_m)
        return n, e

    i = 0
    while i < len(items):
        item = items[i]
        if item.command in circ:
            circ[item.command].append(Circle(*ne(item), float(item.param1)))
            i += 1
        elif item.command in poly:
            count = int(item.param1)
            group = items[i:i + count]
            if len(group) == count >= 3 and all(g.command == item.command and int(g.param1) == count for g in group):
                poly[item.command].append(Polygon(tuple(ne(g) for g in group)))
                i += count
            else:  # the whole run of this polygon's vertices is left out, named once
                problems.append(f"fence item {item.seq}: polygon of {count} vertices incomplete, ignored")
                i += 1
                while i < len(items) and items[i].command == item.command and int(items[i].param1) == count:
                    i += 1
        else:  # return point: PX4 accepts and skips it
            i += 1
    return Fence(tuple(inc), tuple(exc), tuple(problems))


class Limits(NamedTuple):
    """GF_MAX_HOR_DIST, GF_MAX_VER_DIST (m; 0 = off)."""

    max_hor_m: float = 0.0
    max_ver_m: float = 0.0

    @property
    def on(self) -> bool:
        return self.max_hor_m > 0.0 or self.max_ver_m > 0.0


class Violation(NamedTuple):
    boundary: bool = False  # outside the inclusion areas or inside an exclusion area
    max_dist: bool = False  # farther than GF_MAX_HOR_DIST from home
    max_alt: bool = False  # higher than GF_MAX_VER_DIST above home

    @property
    def any(self) -> bool:
        return self.boundary or self.max_dist or self.max_alt

    @property
    def breach_type(self) -> int:
        """FENCE_BREACH of FENCE_STATUS: MAXALT for the altitude limit, BOUNDARY for the others."""
        if self.max_alt:
            return FENCE_BREACH_MAXALT
        return FENCE_BREACH_BOUNDARY if self.any else FENCE_BREACH_NONE

    def text(self) -> str:
        """PX4's navigator messages."""
        if self.max_dist:
            return "Geofence exceeded max distance"
        if self.max_alt:
            return "Geofence exceeded max altitude"
        return "Geofence violation"


def violation(fence: Fence, limits: Limits, p_ned_m: Sequence[float], home_ned_m: Sequence[float]) -> Violation:
    """What a point violates (the fence areas, the distance and altitude limits from home)."""
    n, e, d = float(p_ned_m[0]), float(p_ned_m[1]), float(p_ned_m[2])
    hn, he, hd = float(home_ned_m[0]), float(home_ned_m[1]), float(home_ned_m[2])
    far = limits.max_hor_m > 0.0 and math.hypot(n - hn, e - he) > limits.max_hor_m
    high = limits.max_ver_m > 0.0 and hd - d > limits.max_ver_m
    return Violation(not fence.empty and not fence.allows(n, e), far, high)


def stopping_point(p_ned_m: Sequence[float], v_ned_m_s: Sequence[float]) -> tuple[float, float, float]:
    """Where the vehicle stops if it starts braking now: ``p + v (t_r + |v| / (2 a))``, horizontally and
    vertically (each at its own speed)."""
    vn, ve, vd = float(v_ned_m_s[0]), float(v_ned_m_s[1]), float(v_ned_m_s[2])
    kh = REACTION_S + math.hypot(vn, ve) / (2.0 * BRAKE_M_S2)
    kv = REACTION_S + abs(vd) / (2.0 * BRAKE_M_S2)
    return float(p_ned_m[0]) + vn * kh, float(p_ned_m[1]) + ve * kh, float(p_ned_m[2]) + vd * kv


def stopping_distance_m(speed_m_s: float) -> float:
    """The distance flown from now until stopped: ``v t_r + v² / (2 a)``."""
    return speed_m_s * REACTION_S + speed_m_s * speed_m_s / (2.0 * BRAKE_M_S2)


@dataclass
class GeofenceMonitor:
    """The breach state FENCE_STATUS reports and the rising edge the commander acts on."""

    breached: bool = False  # the latest check found a (predicted) violation
    breach_count: int = 0
    breach_type: int = FENCE_BREACH_NONE
    breach_time_s: float = math.nan
    last: Violation = field(default_factory=Violation)

    def check(self, now_s: float, fence: Fence, limits: Limits, p_ned_m, v_ned_m_s, home_ned_m,
              predict: bool, acting: bool = False) -> Violation | None:
        """The violation at the step a breach begins (None otherwise, also while it lasts). ``predict``: the
        stopping point counts too. ``acting``: the vehicle flies a breach's action, braking towards a point that
        action chose, which the prediction (braking only from now on) does not know: only the position itself
        can begin a new breach, while the stopping point still keeps the current one from ending."""
        now_v = violation(fence, limits, p_ned_m, home_ned_m)
        stop_v = violation(fence, limits, stopping_point(p_ned_m, v_ned_m_s), home_ned_m) if predict else now_v
        v = now_v if now_v.any or not stop_v.any else stop_v
        self.last = v
        if not v.any:
            self.breached = False
            return None
        if self.breached or (acting and not now_v.any):
            return None
        self.breached = True
        self.breach_count += 1
        self.breach_type = v.breach_type
        self.breach_time_s = now_s
        return v

    def reset(self) -> None:
        self.breached = False
        self.last = Violation()


# --- mission feasibility ------------------------------------------------------------------------------------

_FLOWN = (M.MAV_CMD_NAV_WAYPOINT, M.MAV_CMD_NAV_LOITER_TIME, M.MAV_CMD_NAV_LOITER_UNLIM, M.MAV_CMD_NAV_LAND,
          M.MAV_CMD_NAV_TAKEOFF)


def mission_problem(items: Sequence[MissionItem], vehicle: ex.VehicleView, fence: Fence, limits: Limits) -> str:
    """Why the mission leaves the fence ("" if it does not): each positioned item, then each straight leg between
    consecutive positioned items (checked every :data:`LEG_STEP_M`, coarser beyond :data:`LEG_SAMPLES_MAX` points
    in all), as PX4's feasibility checker does."""
    home = tuple(float(x) for x in vehicle.home_ned_m)
    points: list[tuple[int, tuple[float, float, float]]] = []
    for item in items:
        if item.command not in _FLOWN:
            continue
        if item.has_position:
            p = ex.item_position_ned(item, vehicle)
            if item.command == M.MAV_CMD_NAV_LAND:
                p = (p[0], p[1], home[2])
        elif item.command == M.MAV_CMD_NAV_TAKEOFF and math.isfinite(item.z) and item.z != 0.0:
            down = vehicle.origin.alt_amsl_m - item.z if item.frame in AMSL_FRAMES else home[2] - item.z
            p = (home[0], home[1], down)  # climbs where it is: judged above home
        else:
            continue
        if violation(fence, limits, p, home).any:
            return f"Geofence violation for waypoint {item.seq}"
        points.append((item.seq, p))
    total = sum(math.dist(a[1], b[1]) for a, b in zip(points, points[1:], strict=False))
    step = max(LEG_STEP_M, total / LEG_SAMPLES_MAX)
    for (_, a), (seq, b) in zip(points, points[1:], strict=False):
        if _leg_leaves(fence, limits, a, b, home, step):
            return f"Geofence violation for the leg to waypoint {seq}"
    return ""


def _leg_leaves(fence: Fence, limits: Limits, a, b, home, step_m: float) -> bool:
    n = max(int(math.dist(a, b) / step_m), 1)
    for k in range(1, n):
        f = k / n
        if violation(fence, limits, tuple(a[i] + f * (b[i] - a[i]) for i in range(3)), home).any:
            return True
    return False
