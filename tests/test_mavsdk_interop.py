"""MAVSDK against a real vehicle pair, as a PX4 user's script drives it: the native ``mavsdk`` package (its
``libcmavsdk`` is in the wheel; no server process, no gRPC port), connected the way PX4 SITL is used,
``udpin://127.0.0.1:<the API link's remote port>`` (docs/mavlink.md, "Links and peer addressing").

One vehicle for the module (``ground`` scenario, no disturbances, ``--speed 4``), driven by one MAVSDK instance
through the sequence a user follows: connect and wait for health, parameters, arm, MAVSDK's offboard examples
(position NED set once and started at once, velocity NED, velocity body, attitude, attitude rate, global
position), goto and RTL; then a mission uploaded, downloaded and flown; then Position and Altitude modes from
MANUAL_CONTROL; then a geofence against an offboard target beyond it, and an injected motor failure.
The tests share the vehicle and run in file order. Positions are read from MAVSDK's own telemetry; what a
tolerance allows is written next to it (measured with this file, seed 0).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import pytest
from mavsdk import Autopilot, ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action
from mavsdk.plugins.failure import Failure, FailureError, FailureType, FailureUnit
from mavsdk.plugins.geofence import Circle, FenceType, Geofence, GeofenceData
from mavsdk.plugins.geofence import Point as GeoPoint
from mavsdk.plugins.manual_control import ManualControl
from mavsdk.plugins.mission import Mission, MissionError, MissionItem, MissionPlan
from mavsdk.plugins.offboard import (
    Attitude,
    AttitudeRate,
    Offboard,
    OffboardError,
    PositionGlobalYaw,
    PositionNedYaw,
    VelocityBodyYawspeed,
    VelocityNedYaw,
)
from mavsdk.plugins.param import Param, ParamError
from mavsdk.plugins.telemetry import FlightMode, Telemetry

from autopilot.control.nominal import NominalModel

SPEED = 4.0  # simulated seconds per wall second: waits below are in simulated seconds, divided by this
HOVER_THRUST_01 = NominalModel().mass_kg * NominalModel().g_m_s2 / NominalModel().thrust_max_n


@dataclass
class Drone:
    mavsdk: Mavsdk
    tel: Telemetry
    action: Action
    offboard: Offboard
    mission: Mission
    param: Param
    manual: ManualControl
    system: object
    vehicle: object

    def ned(self) -> np.ndarray:
        p = self.tel.position_velocity_ned().position
        return np.array([p.north_m, p.east_m, p.down_m])

    def vel(self) -> np.ndarray:
        v = self.tel.position_velocity_ned().velocity
        return np.array([v.north_m_s, v.east_m_s, v.down_m_s])

    def yaw_deg(self) -> float:
        return self.tel.attitude_euler().yaw_deg

    def t(self) -> float:
        """The vehicle's simulated time, s (ATTITUDE's time_boot_ms as MAVSDK reports it)."""
        return self.tel.attitude_euler().timestamp_us / 1e6

    def t_ned(self) -> tuple[float, np.ndarray]:
        """(simulated time s, NED position) as near one instant as MAVSDK allows: position and time come from
        different messages (LOCAL_POSITION_NED carries no time in MAVSDK's PositionVelocityNed), so the time is
        the mean of the reads just before and after the position's (at 4x a read apart is ~a step)."""
        t0 = self.t()
        p = self.ned()
        return 0.5 * (t0 + self.t()), p

    def yaw_at(self) -> tuple[float, float]:
        """(yaw deg, simulated time s) of one ATTITUDE sample: read apart, the two can come from different samples,
        and a rate from them is off by however long the test thread took between the reads."""
        e = self.tel.attitude_euler()
        return e.yaw_deg, e.timestamp_us / 1e6

    def wait(self, pred, sim_s: float, what: str, wall_s: float = 60.0):
        """Poll ``pred`` until it is truthy; fails saying what once ``sim_s`` simulated seconds have passed
        (or ``wall_s`` of wall time, for a vehicle that stopped)."""
        t0, deadline = self.t(), time.monotonic() + wall_s
        while True:
            got = pred()
            if got:
                return got
            assert self.t() - t0 < sim_s and time.monotonic() < deadline, (
                f"{what}: not within {sim_s} s simulated (ned {self.ned()}, mode {self.tel.flight_mode()!r})")
            time.sleep(0.01)

    def settle(self, pred, for_s: float, sim_s: float, what: str) -> None:
        """Wait until ``pred`` has held on every poll for ``for_s`` simulated seconds in a row (a transient that
        passes through the target does not count), failing after ``sim_s`` simulated seconds."""
        since = [None]

        def held():
            now = self.t()
            if not pred():
                since[0] = None
                return False
            since[0] = now if since[0] is None else since[0]
            return now - since[0] >= for_s

        self.wait(held, sim_s, what)

    def hold_for(self, sim_s: float) -> float:
        """Let ``sim_s`` simulated seconds pass; the simulated time elapsed."""
        t0 = self.t()
        self.wait(lambda: self.t() - t0 >= sim_s, sim_s + 1.0, f"{sim_s} s to pass")
        return self.t() - t0

    def mean_velocity(self, sim_s: float) -> np.ndarray:
        """The mean of the reported velocities over ``sim_s`` simulated seconds (the tracking noise, ~0.1 m/s
        sample to sample with the paper's controller, averages out). Not displacement over time: position and
        time come from different messages (LOCAL_POSITION_NED, ATTITUDE) whose samples MAVSDK updates apart,
        which made the mean 12 % short in some runs."""
        t0, samples = self.t(), []
        while self.t() - t0 < sim_s:
            samples.append(self.vel())
            time.sleep(0.01)
        return np.mean(samples, axis=0)


@pytest.fixture(scope="module")
def drone(module_vehicle_factory):
    v = module_vehicle_factory(scenario="ground", speed=str(SPEED))
    m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        m.add_any_connection(f"udpin://127.0.0.1:{v.api_remote}")
        system = m.first_autopilot(90.0)  # a first run after an edit compiles the JIT first
        assert system is not None, f"no autopilot seen by MAVSDK\n{v.ap_stderr()[-2000:]}"
        d = Drone(m, Telemetry(system), Action(system), Offboard(system), Mission(system), Param(system),
                  ManualControl(system), system, v)
        # MAVSDK's examples wait for health before arming; so does every test here, whichever runs first (a
        # heartbeat, which first_autopilot waits for, may come before the simulator's first set)
        deadline = time.monotonic() + 90.0
        while not d.tel.health_all_ok():
            assert time.monotonic() < deadline, f"health: {d.tel.health()}\n{v.ap_stderr()[-2000:]}"
            time.sleep(0.05)
        yield d
    finally:
        m.destroy()


def test_connects_as_px4_with_all_health_ok_and_parameters(drone):
    assert drone.system.autopilot_type() == Autopilot.PX4
    # the fixture waited for health (SYS_STATUS present & health bits, HOME_POSITION), as MAVSDK's examples do
    assert drone.tel.health_all_ok(), drone.tel.health()
    assert drone.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
    drone.param.set_param_float("MPC_XY_CRUISE", 1.0)
    assert drone.param.get_param_float("MPC_XY_CRUISE") == pytest.approx(1.0)
    with pytest.raises(ParamError):
        drone.param.set_param_float("MPC_XY_CRUISE", 1e6)  # outside its declared bounds: refused, not stored
    assert drone.param.get_param_float("MPC_XY_CRUISE") == pytest.approx(1.0)
    with pytest.raises(ParamError):
        drone.param.get_param_int("NO_SUCH_PARAM")


def test_offboard_examples_fly_as_on_px4(drone):
    d, off = drone, drone.offboard
    with pytest.raises(OffboardError):
        off.start()  # no setpoint yet: PX4 refuses, and so does MAVSDK before sending the mode
    d.action.arm()
    d.wait(d.tel.armed, 3.0, "armed")
    # MAVSDK's offboard_position_ned example: one setpoint, then start at once
    off.set_position_ned(PositionNedYaw(0.0, 0.0, -2.0, 0.0))
    off.start()
    d.wait(lambda: d.tel.flight_mode() == FlightMode.OFFBOARD, 2.0, "OFFBOARD")
    d.wait(lambda: abs(d.ned()[2] + 2.0) < 0.1 and abs(d.vel()[2]) < 0.1, 15.0, "climbed to 2 m")

    off.set_position_ned(PositionNedYaw(3.0, 0.0, -2.0, 90.0))
    d.wait(lambda: np.linalg.norm(d.ned() - [3.0, 0.0, -2.0]) < 0.15 and abs(d.yaw_deg() - 90.0) < 3.0,
           20.0, "position 3 m north, yaw 90")

    # velocity NED: 0.5 m/s north, facing east: settled at speed (when MAVSDK's stream switches lands in simulated
    # time depends on the wall clock at --speed 4, so no fixed delay; the first pass through 0.5 m/s is the
    # acceleration's overshoot, after which a mean over 2 s once gave 0.27 m/s), then the mean over 2 s
    off.set_velocity_ned(VelocityNedYaw(0.5, 0.0, 0.0, 90.0))
    d.settle(lambda: np.linalg.norm(d.vel()[:2] - [0.5, 0.0]) < 0.1, 0.5, 10.0, "settled at 0.5 m/s north")
    assert d.mean_velocity(2.0) == pytest.approx([0.5, 0.0, 0.0], abs=0.05)

    # a change of direction: the velocity is flown as a moving position reference, so the vehicle first closes
    # the distance it trailed by (measured, three runs: 0.93-1.10 m/s east peak, -0.44 to -0.50 north, settled
    # within 1.6 s), then tracks.
    # When MAVSDK's new setpoints reach the vehicle depends on the wall clock, so the mean is taken once the
    # velocity has stayed within 0.1 m/s of the target for 0.5 s (a transient passing through it does not count;
    # a fixed 2.5 s wait once caught its tail: 0.0705 m/s off)
    off.set_velocity_ned(VelocityNedYaw(0.0, 0.5, 0.0, 90.0))
    d.settle(lambda: np.linalg.norm(d.vel()[:2] - [0.0, 0.5]) < 0.1, 0.5, 10.0, "settled at 0.5 m/s east")
    assert d.mean_velocity(2.0) == pytest.approx([0.0, 0.5, 0.0], abs=0.05)
    # velocity body: 0.5 m/s to the right while facing east is 0.5 m/s south
    off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.5, 0.0, 0.0))
    d.settle(lambda: np.linalg.norm(d.vel()[:2] - [-0.5, 0.0]) < 0.1, 0.5, 10.0, "settled at 0.5 m/s south")
    assert d.mean_velocity(2.0) == pytest.approx([-0.5, 0.0, 0.0], abs=0.05)
    off.set_velocity_ned(VelocityNedYaw(0.0, 0.0, 0.0, 90.0))
    d.hold_for(2.5)

    # attitude: level, facing east, hover thrust: the attitude loop flies the given attitude
    off.set_attitude(Attitude(0.0, 0.0, 90.0, HOVER_THRUST_01))
    d.hold_for(1.0)
    e = d.tel.attitude_euler()
    assert abs(e.roll_deg) < 2.0 and abs(e.pitch_deg) < 2.0 and abs(e.yaw_deg - 90.0) < 3.0
    # attitude rate: 30 deg/s of yaw rate, measured over 1.5 s once turning (the heading 5° on, then 0.3 s more:
    # a fixed 0.5 s wait from the call once measured 19.9 deg/s, the setpoint reaching the vehicle late)
    off.set_attitude_rate(AttitudeRate(0.0, 0.0, 30.0, HOVER_THRUST_01))
    yaw_start = d.yaw_deg()
    d.wait(lambda: abs((d.yaw_deg() - yaw_start + 180.0) % 360.0 - 180.0) > 5.0, 5.0, "turning")
    d.hold_for(0.3)
    # yaw and time from the same sample at both ends (a CI run under load read them apart: 35.0 deg/s)
    yaw0, t0 = d.yaw_at()
    d.hold_for(1.5)
    yaw1, t1 = d.yaw_at()
    rate = ((yaw1 - yaw0 + 180.0) % 360.0 - 180.0) / (t1 - t0)
    assert rate == pytest.approx(30.0, abs=5.0)

    # global position: 2 m south of home... back over home at 3 m relative altitude
    home = d.tel.home()
    off.set_position_global(PositionGlobalYaw(home.latitude_deg, home.longitude_deg, 3.0, 0.0,
                                              PositionGlobalYaw.AltitudeType.REL_HOME))
    d.wait(lambda: np.linalg.norm(d.ned() - [0.0, 0.0, -3.0]) < 0.2, 30.0, "over home at 3 m")
    off.stop()
    d.wait(lambda: d.tel.flight_mode() == FlightMode.HOLD, 2.0, "HOLD after offboard stop")


def test_goto_then_return_to_launch_lands_and_disarms(drone):
    d = drone
    home = d.tel.home()
    north = 4.0 / 111_320.0  # degrees of latitude for 4 m
    d.action.goto_location(home.latitude_deg + north, home.longitude_deg, home.absolute_altitude_m + 3.0, 0.0)
    d.wait(lambda: np.linalg.norm(d.ned() - [4.0, 0.0, -3.0]) < 0.3, 30.0, "goto 4 m north")
    d.action.return_to_launch()
    d.wait(lambda: not d.tel.armed(), 60.0, "returned, landed and disarmed")
    assert np.linalg.norm(d.ned()[:2]) < 0.3  # m: landed at home (NAV_ACC_RAD 1 m, then the land descent)


def test_mission_uploads_downloads_and_flies(drone):
    d = drone
    home = d.tel.home()
    dn, de = 1.0 / 111_320.0, 1.0 / (111_320.0 * math.cos(math.radians(home.latitude_deg)))
    square = [(2, 0), (2, 2), (0, 2), (0, 0)]
    items = [MissionItem(latitude_deg=home.latitude_deg + n * dn, longitude_deg=home.longitude_deg + e * de,
                         relative_altitude_m=2.0, speed_m_s=1.0, is_fly_through=False, acceptance_radius_m=0.3,
                         yaw_deg=float("nan")) for n, e in square]
    d.mission.upload_mission(MissionPlan(items))
    back = d.mission.download_mission()
    assert len(back.mission_items) == 4
    for a, b in zip(items, back.mission_items, strict=True):
        assert (b.latitude_deg, b.longitude_deg) == pytest.approx((a.latitude_deg, a.longitude_deg), abs=1e-7)
        assert b.relative_altitude_m == pytest.approx(2.0, abs=1e-3)
    d.action.arm()
    d.mission.start_mission()
    corners = []
    for n, e in square:
        d.wait(lambda n=n, e=e: np.linalg.norm(d.ned() - [n, e, -2.0]) < 0.35, 40.0, f"corner {n},{e}")
        corners.append((n, e))
    d.wait(d.mission.is_mission_finished, 10.0, "mission finished")
    assert corners == square
    d.action.land()
    d.wait(lambda: not d.tel.armed(), 30.0, "landed and disarmed")


def sticks(d: Drone, x: float, y: float, z: float, r: float, sim_s: float) -> np.ndarray:
    """MANUAL_CONTROL from MAVSDK every 50 ms (wall) for ``sim_s`` simulated seconds (never a pause: 0.5 s of
    wall time without them is manual-control loss); the mean velocity meanwhile."""
    t0, p0 = d.t_ned()
    while d.t() - t0 < sim_s:
        d.manual.set_manual_control_input(x, y, z, r)
        time.sleep(0.05)
    t1, p1 = d.t_ned()
    return (p1 - p0) / (t1 - t0)


def test_manual_control_flies_position_mode(drone):
    d, mc = drone, drone.manual
    d.action.set_takeoff_altitude(2.0)
    d.action.arm()
    d.action.takeoff()
    d.wait(lambda: abs(d.ned()[2] + 2.0) < 0.15, 20.0, "took off to 2 m")
    start = d.ned()
    # MAVSDK's manual_control example: sticks centred (z = 0.5 is mid-throttle), then Position mode
    # (as the example does, the sticks keep coming: COM_RC_LOSS_T = 0.5 s wall without them is manual-control
    # loss, NAV_RCL_ACT = 2 return)
    mc.set_manual_control_input(0.0, 0.0, 0.5, 0.0)
    mc.start_position_control()
    sticks(d, 0.0, 0.0, 0.5, 0.0, 1.0)
    assert d.tel.flight_mode() == FlightMode.POSCTL
    sticks(d, 1.0, 0.0, 0.5, 0.0, 2.0)  # full forward stick for 2 s
    assert d.ned()[0] - start[0] > 1.0  # m: forward is north (yaw 0); MPC_VEL_MANUAL 5 m/s at full stick
    # released: Position mode brakes and holds. The reference stops at once and the vehicle overshoots it and
    # comes back (how far depends on the sticks' wall-clock timing: 0.15 to 0.8 m/s back 4 s after release), so
    # the test asks that it comes to rest: under 0.1 m/s over a second, within 10 s
    settled = [np.abs(sticks(d, 0.0, 0.0, 0.5, 0.0, 1.0)).max() < 0.1 for _ in range(10)]
    assert any(settled), settled
    assert d.tel.flight_mode() == FlightMode.POSCTL
    d.action.land()
    d.wait(lambda: not d.tel.armed(), 30.0, "landed and disarmed")


def test_geofence_stops_an_offboard_target_beyond_it_and_refuses_a_mission_across_it(drone):
    """Issue 11's MAVSDK check: a 15 m inclusion circle around home, then an offboard target 30 m away. The
    breach is predicted from the velocity (GF_PREDICT = 1) and GF_ACTION = 2 holds, so the vehicle stops inside
    the fence plus its stopping distance; a mission that crosses the fence is refused at start."""
    d = drone
    home = d.tel.home()
    fence = Geofence(d.system)
    centre = GeoPoint(home.latitude_deg, home.longitude_deg)
    fence.upload_geofence(GeofenceData([], [Circle(centre, 15.0, FenceType.INCLUSION)]))
    assert d.param.get_param_int("GF_ACTION") == 2  # hold (PX4's default)
    d.action.arm()
    off = d.offboard
    off.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 0.0))
    off.start()
    d.wait(lambda: abs(d.ned()[2] + 3.0) < 0.2, 15.0, "climbed to 3 m")
    off.set_position_ned(PositionNedYaw(30.0, 0.0, -3.0, 0.0))
    far, texts = [0.0], set()

    def held():
        far[0] = max(far[0], float(np.hypot(*d.ned()[:2])))
        texts.add(d.tel.status_text().text)
        return d.tel.flight_mode() == FlightMode.HOLD

    d.wait(held, 20.0, "geofence hold")
    for _ in range(40):  # 4 s simulated: braking to the hold point
        d.hold_for(0.1)
        far[0] = max(far[0], float(np.hypot(*d.ned()[:2])))
        texts.add(d.tel.status_text().text)
    assert "Geofence breached: holding" in texts, texts  # the fence, not an offboard-loss hold
    # measured: farthest 6.1-7.1 m from home (three runs; the 30 m step accelerates hard, and the predicted
    # stopping point crosses the 15 m circle early); the claim is the fence's: the vehicle stops inside it
    assert far[0] < 15.0, far[0]

    d.action.return_to_launch()
    d.wait(lambda: not d.tel.armed(), 90.0, "returned and disarmed")
    dn = 30.0 / 111_320.0
    d.mission.upload_mission(MissionPlan([
        MissionItem(latitude_deg=home.latitude_deg + dn * k / 3, longitude_deg=home.longitude_deg,
                    relative_altitude_m=3.0, speed_m_s=1.0, is_fly_through=False, acceptance_radius_m=0.5,
                    yaw_deg=float("nan")) for k in (1, 2, 3)]))  # 10, 20 and 30 m north: the last two outside
    d.action.arm()
    with pytest.raises(MissionError):
        d.mission.start_mission()  # PX4's feasibility check: "Mission start denied: mission leaves the geofence"
    d.action.disarm()
    fence.clear_geofence()
    d.mission.clear_mission()


def test_injected_motor_failure_is_denied_when_disabled_then_accepted_and_felt(drone):
    """Issue 11's MAVSDK check: INJECT_FAILURE motor 1 off is DENIED with SYS_FAILURE_EN = 0; with 1 it is
    ACCEPTED and the vehicle cannot hold on three rotors: it comes down (last in the file: it ends crashed)."""
    d = drone
    fail = Failure(d.system)  # MAVSDK reads SYS_FAILURE_EN when the plugin starts and refuses while it is 0
    with pytest.raises(FailureError):
        fail.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
    d.param.set_param_int("SYS_FAILURE_EN", 1)
    fail.destroy()
    fail = Failure(d.system)
    time.sleep(0.5)  # its parameter read
    d.action.set_takeoff_altitude(5.0)
    d.action.arm()
    d.action.takeoff()
    d.wait(lambda: d.ned()[2] < -4.8, 20.0, "took off to 5 m")
    d.hold_for(1.0)
    fail.inject(FailureUnit.SYSTEM_MOTOR, FailureType.OFF, 1)
    # measured: on the ground 2.7-3.3 s (simulated) after a motor stopped at 8 m; 5 m takes less
    d.wait(lambda: d.ned()[2] > -0.3, 5.0, "came down on three rotors")
