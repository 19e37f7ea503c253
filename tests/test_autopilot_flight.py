"""Flight glue (autopilot.flight): modes → reference → controller → motors, pure, with explicit times.

A stand-in controller records what it is asked and a kinematic "plant" puts the vehicle exactly where the
reference was one step earlier (perfect tracking): the tests check the glue, not the control law.
"""

import math

import numpy as np
import pytest

from autopilot import params as P
from autopilot.commander import Mode
from autopilot.control.types import Command, Reference, measurement
from autopilot.flight import Flight
from autopilot.flight_views import nav_target
from autopilot.mission.plan import MissionItem, Plans
from quadsil_common.geo import Origin, ned_to_geodetic
from quadsil_common.mav import mavlink

M = mavlink
DT = 0.004


class StandIn:
    """A controller with the Controller interface: constant command, records resets and references."""

    def __init__(self, kind, gains, dt_s):
        self.kind, self.gains, self.dt_s = kind, dict(gains), dt_s
        self.resets = []
        self.refs = []
        self.param_updates = []

    def reset(self, meas=None, ref=None, rotor_rad_s=None):
        self.resets.append((meas, ref, rotor_rad_s))

    def step(self, meas, ref: Reference) -> Command:
        self.refs.append(np.array(ref.p_ned_m))
        return Command(np.full(4, 0.45), 8.3, np.zeros(3), np.zeros(3))

    def set_params(self, params):
        self.param_updates.append(dict(params))

    def internals(self):
        return {}


class Sim:
    """Flight + a perfectly tracking kinematic vehicle on flat ground at z = 0."""

    def __init__(self, **params):
        self.store = P.ParamStore(P.default_table())
        for k, v in params.items():
            self.store.set(k, v, force=True)
        self.plans = Plans()
        self.f = Flight(self.store, DT, Origin(), self.plans, controller_factory=StandIn)
        self.p = np.zeros(3)
        self.v = np.zeros(3)
        self.t = 0.0
        self.f.commander.set_sim_link(True)
        self.states: list[int] = []

    @property
    def c(self):
        return self.f.commander

    def step(self, n=1):
        for _ in range(n):
            meas = measurement(self.p, self.v, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
            cmd = self.f.step(self.t, meas, wall_s=self.t)
            if self.f.active:
                new = np.array(self.f.ref.p_ned_m)
                new[2] = min(new[2], 0.0)  # the ground
                self.v = (new - self.p) / DT
                self.p = new
            else:
                self.v = np.zeros(3)
            ls = self.c.landed_state()
            if not self.states or self.states[-1] != ls:
                self.states.append(ls)
            self.t = round(self.t + DT, 9)
        return cmd

    def run_until(self, cond, max_s=120.0):
        end = self.t + max_s
        while self.t < end:
            self.step()
            if cond():
                return True
        return False


def test_motors_off_when_disarmed_idle_when_armed_on_the_ground():
    s = Sim()
    assert np.all(s.step(3) == 0.0)
    assert s.c.home is not None
    assert s.f.arm(s.t).ok
    cmd = s.step()
    assert np.allclose(cmd, s.store["MOT_SPIN_ARM"]) and not s.f.active, "Hold on the ground: idle"


def test_takeoff_accepted_disarmed_climbs_when_armed_then_holds():
    s = Sim()
    s.step(10)
    home_amsl = Origin().alt_amsl_m
    assert s.f.takeoff(s.t, home_amsl + 5.0).ok and s.c.mode is Mode.TAKEOFF
    s.step(250)  # a second disarmed in Takeoff: nothing moves
    assert np.all(s.step() == 0.0) and s.p[2] == 0.0
    s.f.arm(s.t)
    t_arm = s.t
    s.step()
    ctrl = s.f.controller
    assert len(ctrl.resets) == 1 and ctrl.resets[0][2] is not None, "reset at the climb, rotors at idle speed"
    assert s.c.landed_state() == M.MAV_LANDED_STATE_TAKEOFF
    s.step(int(1.0 / DT))
    climb = -s.f.ref.p_ned_m[2] / (s.t - t_arm)
    assert climb == pytest.approx(s.store["MPC_TKO_SPEED"], rel=0.02), "constant-speed climb from the arming"
    assert s.run_until(lambda: s.c.mode is Mode.HOLD, 20.0)
    s.step(500)
    assert s.p[2] == pytest.approx(-5.0, abs=1e-6) and s.c.landed_state() == M.MAV_LANDED_STATE_IN_AIR


def test_takeoff_below_home_is_denied():
    s = Sim()
    s.step(2)
    d = s.f.takeoff(s.t, 10.0)  # MAVProxy-style relative altitude in an AMSL field
    assert not d.ok and "AMSL" in d.reason


def test_hover_land_touchdown_auto_disarm_and_landed_states():
    s = Sim()
    s.step(2)
    s.f.takeoff(s.t)  # NaN: MIS_TAKEOFF_ALT
    s.f.arm(s.t)
    assert s.run_until(lambda: s.c.mode is Mode.HOLD, 20.0)
    assert s.p[2] == pytest.approx(-s.store["MIS_TAKEOFF_ALT"], abs=0.01)
    s.step(250)
    assert s.f.land(s.t).ok
    assert s.run_until(lambda: not s.c.armed, 30.0), "touchdown then auto-disarm"
    assert s.states == [
        M.MAV_LANDED_STATE_ON_GROUND,
        M.MAV_LANDED_STATE_TAKEOFF,
        M.MAV_LANDED_STATE_IN_AIR,
        M.MAV_LANDED_STATE_LANDING,
        M.MAV_LANDED_STATE_ON_GROUND,
    ]
    assert s.t - s.c.landed_at_s == pytest.approx(s.store["COM_DISARM_LAND"], abs=2 * DT)
    assert np.all(s.step() == 0.0)


def test_reference_is_continuous_across_mode_changes():
    s = Sim()
    s.step(2)
    s.f.takeoff(s.t, Origin().alt_amsl_m + 8.0)
    s.f.arm(s.t)
    s.step(int(3.0 / DT))  # mid-climb
    refs = s.f.controller.refs
    s.f.hold(s.t)
    s.step(50)
    s.f.return_to_launch(s.t)
    s.step(50)
    s.f.land(s.t)
    s.step(50)
    jumps = np.abs(np.diff(np.array(refs), axis=0)).max()
    assert jumps <= s.store["MPC_TKO_SPEED"] * DT * 1.01


def test_reposition_flies_a_leg_then_holds():
    s = Sim()
    s.step(2)
    assert not s.f.reposition(s.t, (5.0, 0.0, -3.0)).ok, "on the ground: denied"
    s.f.takeoff(s.t, Origin().alt_amsl_m + 3.0)
    s.f.arm(s.t)
    assert s.run_until(lambda: s.c.mode is Mode.HOLD, 20.0)
    assert s.f.reposition(s.t, (4.0, 3.0, math.nan), speed_m_s=1.0).ok
    t0 = s.t
    assert s.run_until(lambda: np.allclose(s.p[:2], [4.0, 3.0], atol=1e-6), 20.0)
    assert s.t - t0 == pytest.approx(5.0, abs=0.05), "5 m at 1 m/s"
    assert s.p[2] == pytest.approx(-3.0, abs=0.01) and s.c.mode is Mode.HOLD


def _item(seq, cmd, n=0.0, e=0.0, alt=0.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, **kw):
    lat, lon, _ = ned_to_geodetic(Origin(), n, e, 0.0)
    return MissionItem(
        seq, frame, cmd, current=int(seq == 0), x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=alt, **kw
    )


def test_mission_selected_disarmed_starts_at_arming_and_lands():
    s = Sim()
    s.step(2)
    assert not s.f.set_mode(Mode.MISSION, s.t).ok, "no mission yet"
    s.plans.replace(
        0,
        [
            _item(0, M.MAV_CMD_NAV_TAKEOFF, alt=3.0),
            _item(1, M.MAV_CMD_NAV_WAYPOINT, n=2.0, alt=3.0),
            _item(2, M.MAV_CMD_NAV_LAND, frame=M.MAV_FRAME_MISSION),
        ],
    )
    s.f.plan_changed(s.t)
    assert s.f.mission_current()[1:3] == (3, M.MISSION_STATE_NOT_STARTED)
    assert s.f.set_mode(Mode.MISSION, s.t).ok  # QGC: SET_MODE(MISSION) first, then arm
    s.step(500)
    assert s.p[2] == 0.0
    s.f.arm(s.t)
    assert s.run_until(lambda: not s.c.armed, 60.0)
    from autopilot.mission import executor as ex

    reached = [e.seq for e in s.f.events if isinstance(e, ex.ItemReached)]
    assert reached == [0, 1, 2]
    assert s.f.mission_current()[2] == M.MISSION_STATE_COMPLETE
    assert s.p[0] == pytest.approx(2.0, abs=0.05) and s.p[2] == 0.0


def test_controller_type_changes_only_on_the_ground_and_reload_gains():
    s = Sim()
    s.step(2)
    assert s.store.set("CTRL_TYPE", 2, P.INT32).ok
    assert s.f.controller.kind == "pid"
    assert s.store.set("CTRL_PRESET", 1, P.INT32).ok  # paper gains for the PID
    assert s.store["PID_XY_P"] == pytest.approx(P.preset_gains("paper", "pid")["PID_XY_P"])
    s.f.takeoff(s.t)
    s.f.arm(s.t)
    s.step(500)
    res = s.store.set("CTRL_TYPE", 0, P.INT32)
    assert not res.ok and "ground" in res.reason and s.f.controller.kind == "pid"
    assert s.store.set("PID_XY_P", 0.9).ok
    assert s.f.controller.param_updates[-1] == {"PID_XY_P": pytest.approx(0.9)}, "gains change in flight"


def test_untouched_gains_are_the_exact_preset_values():
    s = Sim()
    exact = P.preset_gains("default", "adaptive")
    assert s.f.host.gain_values() == exact  # float64, not the float32 the GCS sees
    s.store.set("SMC_LAM_XY", 1.7)
    assert (
        s.f.host.gain_values()["SMC_LAM_XY"] == pytest.approx(1.7)
        and s.f.host.gain_values()["SMC_K_Z"] == exact["SMC_K_Z"]
    )


def test_bench_trajectory_arms_at_the_first_state_and_tracks_from_p0():
    from autopilot import trajectories

    store = P.ParamStore(P.default_table())
    f = Flight(
        store,
        DT,
        Origin(),
        Plans(),
        controller_factory=StandIn,
        bench=trajectories.case2_ned,
        bench_auto_arm=True,
    )
    f.commander.set_sim_link(True)
    p0 = np.array([1.0, 2.0, -3.0])
    for k in range(5):
        f.step(k * DT, measurement(p0, np.zeros(3), np.zeros(3), np.zeros(3)), 0.0)
    assert f.commander.armed and f.commander.mode is Mode.OFFBOARD
    ctrl = f.controller
    # reset like the offline loop: the airborne takeover's rotor observer at the nominal hover speed, which holds
    # the nominal weight (4 b ω² = m g, Eq. 15; about 196 rad/s with Table 2)
    from autopilot.control.nominal import NominalModel

    nom = NominalModel()
    assert len(ctrl.resets) == 1
    np.testing.assert_allclose(4 * nom.b_n_s2 * np.square(ctrl.resets[0][2]), nom.mass_kg * nom.g_m_s2, rtol=1e-12)
    expected = [p0 + trajectories.case2_ned(k * DT)[0] for k in range(5)]
    assert np.allclose(ctrl.refs, expected)
    assert f.commander.landed_state() == M.MAV_LANDED_STATE_IN_AIR


def test_offboard_needs_a_stream_flies_it_and_holds_when_it_stops():
    from autopilot.setpoints.offboard import OffboardTarget

    s = Sim()
    s.step(2)
    assert not s.f.set_mode(Mode.OFFBOARD, s.t).ok, "no setpoint stream yet"
    target = OffboardTarget(p_ned_m=np.array([1.0, 0.0, -2.0]), yaw_rad=0.0, wall_s=s.t)
    s.f.offboard_setpoint(target)
    s.step()
    assert s.f.set_mode(Mode.OFFBOARD, s.t).ok
    s.f.arm(s.t)
    for _ in range(int(0.8 / DT)):  # the stream keeps coming (wall clock = simulated time here)
        s.f.offboard_setpoint(OffboardTarget(p_ned_m=target.p_ned_m, yaw_rad=0.0, wall_s=s.t))
        s.step()
    assert s.f.active and np.allclose(s.p, [1.0, 0.0, -2.0])
    s.step(int(s.store["COM_OF_LOSS_T"] / DT) + 2)  # the stream stops: COM_OBL_RC_ACT 0 ⇒ Hold
    assert s.c.mode is Mode.HOLD and np.allclose(s.p, [1.0, 0.0, -2.0])


def test_return_climbs_flies_home_and_lands():
    s = Sim()
    s.step(2)
    s.f.takeoff(s.t, Origin().alt_amsl_m + 3.0)
    s.f.arm(s.t)
    assert s.run_until(lambda: s.c.mode is Mode.HOLD, 20.0)
    assert s.f.reposition(s.t, (6.0, -2.0, -3.0), speed_m_s=2.0).ok
    assert s.run_until(lambda: np.allclose(s.p, [6.0, -2.0, -3.0], atol=1e-3), 20.0)
    assert s.f.return_to_launch(s.t).ok
    top = [0.0]

    def watch():
        top[0] = min(top[0], s.p[2])
        return not s.c.armed

    assert s.run_until(watch, 120.0), "returned, landed and disarmed"
    assert top[0] == pytest.approx(-s.store["RTL_RETURN_ALT"], abs=0.01), "climbed to RTL_RETURN_ALT first"
    assert np.allclose(s.p, [0.0, 0.0, 0.0], atol=0.05)


class PidStandIn(StandIn):
    """A PID-like controller: the rate reference is ``omega_ref_rad_s``; it asks for more than T_max."""

    def __init__(self, kind, gains, dt_s):
        from autopilot.control.nominal import NominalModel

        super().__init__(kind, gains, dt_s)
        self.nominal = NominalModel()

    def internals(self):
        return {"euler_d_rad": np.array([0.0, 0.1, 0.2]), "omega_ref_rad_s": np.array([0.3, 0.0, 0.0]),
                "thrust_n": 2.0 * self.nominal.thrust_max_n}


def test_attitude_setpoint_and_nav_target_only_while_flying():
    s = Sim()
    s.f.host.factory = PidStandIn
    s.f.host.build()
    s.step(2)
    assert s.f.attitude_setpoint() is None and nav_target(s.f) is None, "on the ground: nothing to report"
    s.f.takeoff(s.t, Origin().alt_amsl_m + 3.0)
    s.f.arm(s.t)
    s.step(50)
    sp = s.f.attitude_setpoint()
    assert np.allclose(sp.euler_d_rad, [0.0, 0.1, 0.2]) and np.allclose(sp.omega_c_rad_s, [0.3, 0.0, 0.0])
    assert sp.thrust_01 == 1.0, "clipped to 0..1"
    assert s.f.attitude_setpoint() is sp, "computed once per control step"
    nav = nav_target(s.f)
    assert np.allclose(nav.target_ned_m, [0.0, 0.0, -3.0]) and np.allclose(nav.start_ned_m, [0.0, 0.0, 0.0])
    assert np.allclose(nav.ref_ned_m, s.f.ref.p_ned_m)
    # a StandIn without internals (e.g. a test double) reports no setpoint rather than failing
    s2 = Sim()
    s2.step(2)
    s2.f.takeoff(s2.t, Origin().alt_amsl_m + 3.0)
    s2.f.arm(s2.t)
    s2.step(10)
    assert s2.f.active and s2.f.attitude_setpoint() is None


def test_offboard_accepted_when_the_first_setpoint_came_in_the_same_batch():
    """MAVSDK's offboard example: one set_position_ned(), then start() at once — the setpoint and the mode command
    reach the vehicle between two control steps. PX4 accepts: one valid setpoint younger than COM_OF_LOSS_T."""
    from autopilot.setpoints.offboard import OffboardTarget

    s = Sim()
    s.step(2)
    s.f.offboard_setpoint(OffboardTarget(p_ned_m=np.array([0.0, 0.0, -2.0]), yaw_rad=0.0, wall_s=s.t))
    assert s.f.set_mode(Mode.OFFBOARD, s.t).ok, "no control step between the setpoint and the mode command"
    s.step()
    assert s.c.mode is Mode.OFFBOARD, "still fresh at the next step"


def test_position_mode_flies_the_sticks_and_returns_when_they_stop():
    """MANUAL_CONTROL in Position mode (issue 12): throttle above 62.5 % takes off, full throttle climbs at
    MPC_Z_VEL_MAX_UP, centred sticks hold, full forward stick at heading 0 flies north at MPC_VEL_MANUAL; when
    the sticks stop for COM_RC_LOSS_T, NAV_RCL_ACT = 2 returns."""
    from autopilot.setpoints.manual import Sticks

    s = Sim()
    s.step(2)

    def sticks(**kw):
        s.f.manual_input(Sticks(wall_s=s.t, **kw))

    assert not s.f.set_mode(Mode.POSCTL, s.t).ok, "no manual control input yet"
    sticks(throttle=0.5)
    assert s.f.set_mode(Mode.POSCTL, s.t).ok and s.f.arm(s.t).ok
    for _ in range(50):
        sticks(throttle=0.5)
        s.step()
    assert not s.f.active and s.p[2] == 0.0, "mid throttle on the ground: idle, no takeoff"
    for _ in range(250):  # 1 s of full throttle
        sticks(throttle=1.0)
        s.step()
    climb = -s.f.ref.p_ned_m[2]
    assert climb == pytest.approx(s.store["MPC_Z_VEL_MAX_UP"] * 1.0, rel=0.02), "climb at full throttle"
    for _ in range(100):
        sticks(throttle=0.5)
        s.step()
    z_hold = s.f.ref.p_ned_m[2]
    assert z_hold == pytest.approx(-climb, abs=0.02) and s.c.landed_state() == M.MAV_LANDED_STATE_IN_AIR
    x0 = s.f.ref.p_ned_m[0]
    for _ in range(250):
        sticks(throttle=0.5, x=1.0)
        s.step()
    assert s.f.ref.p_ned_m[0] - x0 == pytest.approx(s.store["MPC_VEL_MANUAL"], rel=0.02), "north at full stick"
    s.step(int(s.store["COM_RC_LOSS_T"] / DT) + 2)  # the sticks stop
    assert s.c.mode is Mode.RTL


# --- Altitude mode against the real plant (issue 12) ----------------------------------------------------------


class PlantSim:
    """Flight with its real controller flying the simulator's plant in process (the ground scenario, seed 0,
    a steady wind force northwards): sticks are sent every control step, the wall clock is simulated time."""

    def __init__(self, wind_n=(0.4, 0.0, 0.0), **params):
        import dataclasses

        from simulator.scenario import Plant, load_scenario

        self.plant = Plant(dataclasses.replace(load_scenario("ground"), wind_force_ned_n=wind_n),
                           np.random.default_rng(0))
        self.store = P.ParamStore(P.default_table())
        for k, v in params.items():
            self.store.set(k, v, force=True)
        self.f = Flight(self.store, DT, Origin(), Plans())
        self.f.commander.set_sim_link(True)
        self.t = 0.0

    @property
    def c(self):
        return self.f.commander

    def fly(self, sim_s: float, **sticks) -> np.ndarray:
        """``sim_s`` seconds with these sticks; the positions, one row per step."""
        from autopilot.setpoints.manual import Sticks
        from quadsil_lab.closed_loop import measurement_of, wire_motor_cmd

        out = []
        for _ in range(int(round(sim_s / DT))):
            self.f.manual_input(Sticks(wall_s=self.t, **sticks))
            cmd = self.f.step(self.t, measurement_of(self.plant.x), self.t)
            self.plant.advance(wire_motor_cmd(cmd), DT)
            self.t += DT
            out.append(self.plant.x[0:3].copy())
        return np.array(out)


def test_altitude_mode_holds_altitude_not_position_and_the_sticks_tilt():
    """PX4's Altitude mode (ALTCTL, issue 12) over MANUAL_CONTROL, flown by the real controller on the plant: full
    throttle climbs, mid throttle holds the altitude, centred sticks level the vehicle and it drifts with the wind
    (Position mode, the oracle, holds against the same wind), full forward stick is MPC_MAN_TILT_MAX of pitch.
    Measured (seed 0, 0.4 N of wind, the default adaptive preset): 1.71 m climbed in 1 s; in the last second of
    6 s at mid throttle the altitude within 0.0132 m of its reference; over those 2 s (after the climb's
    overshoot has settled: Position mode is still returning from it 2.5 s after the climb) 3.11 m of drift
    against Position mode's 0.0085 m. Bounds 1.5x."""
    drift = {}
    for mode in (Mode.ALTCTL, Mode.POSCTL):
        s = PlantSim()
        s.fly(0.02, throttle=0.5)
        assert s.f.set_mode(mode, s.t).ok and s.f.arm(s.t).ok
        climbed = -s.fly(1.0, throttle=1.0)[-1, 2]
        s.fly(4.0, throttle=0.5)
        held = s.fly(2.0, throttle=0.5)
        drift[mode] = held[-1] - held[0]
        assert s.c.mode is mode and s.c.base_mode() & M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        if mode is Mode.ALTCTL:
            assert climbed > 1.14, f"climbed {climbed:.2f} m in 1 s at full throttle (measured 1.71)"
            err = np.abs(held[-250:, 2] - s.f.manual.ref_ned_m[2]).max()
            assert err < 0.02, f"altitude held at mid throttle: {err:.3f} m off (measured 0.0132)"
    assert drift[Mode.ALTCTL][0] > 2.07, f"Altitude mode drifts with the wind (measured 3.11 m): {drift}"
    assert np.abs(drift[Mode.POSCTL][:2]).max() < 0.013, f"Position mode holds (measured 0.0085 m): {drift}"
    s = PlantSim(wind_n=(0.0, 0.0, 0.0))
    s.fly(0.02, throttle=0.5)
    assert s.f.set_mode(Mode.ALTCTL, s.t).ok and s.f.arm(s.t).ok
    s.fly(1.0, throttle=1.0)
    s.fly(1.0, throttle=0.5)
    p = s.fly(1.5, throttle=0.5, x=1.0)
    att = s.f.ref.attitude
    assert att[1] == pytest.approx(-math.radians(s.store["MPC_MAN_TILT_MAX"])) and att[0] == 0.0, "pitch forward"
    assert p[-1, 0] - p[0, 0] > 2.9, "forward is north at heading 0 (measured 4.15 m in 1.5 s)"


def test_altitude_mode_takes_over_from_position_mode_without_a_thrust_jump():
    """Entering Altitude mode in the air (as the GPS-loss fallback does): its first thrust is the previous
    controller step's own (the adaptive estimate of the vertical law starts there), and the vertical law then
    holds the altitude reference it took over."""
    s = PlantSim()
    s.fly(0.02, throttle=0.5)
    assert s.f.set_mode(Mode.POSCTL, s.t).ok and s.f.arm(s.t).ok
    s.fly(1.0, throttle=1.0)
    s.fly(3.0, throttle=0.5)
    before = s.f.controller.internals()["thrust_n"]
    z_ref = s.f.ref.p_ned_m[2]
    assert s.f.set_mode(Mode.ALTCTL, s.t).ok
    s.fly(DT, throttle=0.5)
    assert s.f.ref.attitude[3] == pytest.approx(before, rel=1e-6), "the thrust in N it flew last step"
    z = s.fly(3.0, throttle=0.5)[:, 2]
    assert abs(z[-1] - z_ref) < 0.011, f"holds the altitude it took over: {z[-1]:.4f} vs {z_ref:.4f} (measured 0.0074)"


# --- position (GPS) loss (issue 11) ---------------------------------------------------------------------------


def test_position_check_times_out_after_the_last_fix_in_simulated_time():
    """PositionCheck: known until a fix was seen; then valid while the latest 3-D fix is at most 5 s old (PX4's
    EKF2_NOAID_TOUT), on the EKF while its position fusion is; a 2-D fix or an old fix does not renew it."""
    from types import SimpleNamespace as NS

    from autopilot.failure_detector import POSITION_TIMEOUT_S, PositionCheck

    pc = PositionCheck()
    assert pc.update(100.0, None), "no GPS seen yet: the flight's own state counts"
    fix = NS(fix_type=3, time_usec=10_000_000)
    assert pc.update(10.0, fix) and pc.update(10.0 + POSITION_TIMEOUT_S, fix)
    assert not pc.update(10.0 + POSITION_TIMEOUT_S + 0.004, fix), "the same fix, 5 s old: lost"
    assert not pc.update(16.0, NS(fix_type=0, time_usec=16_000_000)), "GPS off: no fix"
    assert not pc.update(16.0, NS(fix_type=3, time_usec=9_000_000)), "an older fix does not renew it"
    assert pc.update(16.1, NS(fix_type=3, time_usec=16_100_000)), "a new fix: back"
    ekf = NS(aligned=True, st=np.zeros(16))
    ekf.st[6] = 10.0  # S_POS_FUSED_T: the last accepted position fusion, 6.1 s before
    assert not pc.update(16.1, None, ekf), "the EKF rejects the fixes (stuck, wrong): its position is stale"


def _hover(s: "PlantSim", **params):
    """Take off (NAV_TAKEOFF to MIS_TAKEOFF_ALT) and hold, on the plant."""
    for k, v in params.items():
        s.store.set(k, v, force=True)
    s.fly(0.02)
    assert s.f.takeoff(s.t).ok and s.f.arm(s.t).ok
    s.fly(5.0)
    assert s.c.mode is Mode.HOLD and s.plant.x[2] < -2.0


def test_position_loss_in_hold_descends_level_and_lands():
    """GPS lost in an auto mode (PX4's mode fallback: Land needs a position, so Descend): the vehicle reports
    AUTO.LAND, descends at MPC_LAND_SPEED on the altitude law, level, with the horizontal not held (it drifts
    with the wind), lands and disarms; modes that need a position are refused meanwhile, Altitude is not."""
    s = PlantSim()
    _hover(s)
    s.c.drain_outbox()
    s.f.position_update(s.t, False)
    said = [t for _, t in s.c.drain_outbox()]
    assert said == ["Failsafe: position lost", "Position lost: descending"], said
    assert s.c.mode is Mode.LAND and s.f.source(Mode.LAND) is s.f.manual
    assert s.c.system_status() == M.MAV_STATE_CRITICAL
    z0, p0 = s.plant.x[2], s.plant.x[0:3].copy()
    s.fly(1.5)
    sink = (s.plant.x[2] - z0) / 1.5
    assert sink == pytest.approx(s.store["MPC_LAND_SPEED"], rel=0.25), f"descends at MPC_LAND_SPEED: {sink:.2f}"
    assert s.f.ref.attitude is not None and s.f.ref.attitude[0] == s.f.ref.attitude[1] == 0.0, "level"
    for mode in (Mode.HOLD, Mode.RTL, Mode.TAKEOFF):
        assert s.c.request_mode(mode, s.t).reason == "no valid position", mode
    end = s.t + 15.0
    while s.c.armed and s.t < end:
        s.fly(0.5)
    assert not s.c.armed and s.plant.x[2] > -0.05, "landed and disarmed"
    assert s.plant.x[0] - p0[0] > 1.0, "the wind (north) carried it: the position was not held"


def test_position_loss_in_position_mode_falls_back_to_altitude_and_back():
    """COM_POSCTL_NAVL = 0 (PX4's default): Position mode → Altitude mode while the GPS is lost, back to
    Position mode when it returns; 1: descend."""
    s = PlantSim()
    s.fly(0.02, throttle=0.5)
    assert s.f.set_mode(Mode.POSCTL, s.t).ok and s.f.arm(s.t).ok
    s.fly(1.0, throttle=1.0)
    s.fly(2.0, throttle=0.5)
    s.c.drain_outbox()
    s.f.position_update(s.t, False)
    s.fly(0.02, throttle=0.5)
    assert s.c.mode is Mode.ALTCTL
    assert [t for _, t in s.c.drain_outbox()] == ["Failsafe: position lost", "Position lost: altitude mode"]
    z = s.fly(2.0, throttle=0.5)[:, 2]
    err = abs(z[-1] - s.f.manual.ref_ned_m[2])
    assert err < 0.031, f"Altitude mode holds the altitude it took over: {err:.3f} m off (measured 0.021)"
    s.f.position_update(s.t, True)
    s.fly(0.02, throttle=0.5)
    assert s.c.mode is Mode.POSCTL and not s.c.failsafes
    assert [t for _, t in s.c.drain_outbox()] == ["Position regained", "Position regained: position mode"]
    s.store.set("COM_POSCTL_NAVL", 1, force=True)
    s.f.position_update(s.t, False)
    assert s.c.mode is Mode.LAND and s.f.source(Mode.LAND) is s.f.manual


def test_position_loss_leaves_altitude_mode_and_offboard_attitude_flying_and_gates_arming():
    from autopilot.setpoints.manual import Sticks
    from autopilot.setpoints.offboard import OffboardTarget

    s = Sim()
    s.step(2)
    s.f.position_update(s.t, False)
    assert s.c.mode is Mode.HOLD, "on the ground: no action"
    assert not s.f.arm(s.t).ok and "position lost" in s.c.drain_outbox()[-1][1], "Hold needs a position"
    s.f.offboard_setpoint(OffboardTarget(p_ned_m=np.array([0.0, 0.0, -2.0]), yaw_rad=0.0, wall_s=s.t))
    assert not s.f.set_mode(Mode.OFFBOARD, s.t).ok, "a position target needs a position"
    s.f.offboard_setpoint(OffboardTarget(euler_rad=np.zeros(3), yaw_rad=0.0, thrust_01=0.5, wall_s=s.t))
    assert s.f.set_mode(Mode.OFFBOARD, s.t).ok, "an attitude target does not"
    s.f.manual_input(Sticks(wall_s=s.t))
    assert s.f.set_mode(Mode.ALTCTL, s.t).ok and s.f.arm(s.t).ok, "Altitude mode arms without a position"
    s.f.position_update(s.t, True)
    s.f.position_update(s.t, False)
    assert s.c.mode is Mode.ALTCTL


def test_a_failsafe_takeover_from_offboard_holds_where_the_vehicle_is_not_at_the_target():
    """Offboard to a target 20 m north, then the stream stops (COM_OBL_RC_ACT 5: Hold): Hold starts where the
    vehicle is when it takes over (PX4's Loiter at the current position), not at the offboard reference, which is
    the target itself. Measured (seed 0, the default presets with ADP_ETA_MAX = 6): the hold point 0.114 m from
    where the vehicle was at the takeover, the vehicle, braking and swinging back, within 0.545 m of it over the
    next 4 s (4.4 m before η̂ was bounded at 6 m/s², 4.1 m with the presets before the re-tuning). Bounds 1.5x."""
    from autopilot.setpoints.offboard import OffboardTarget

    s = PlantSim(wind_n=(0.0, 0.0, 0.0), COM_OBL_RC_ACT=5)
    _hover(s)
    for _ in range(int(1.5 / DT)):
        s.f.offboard_setpoint(OffboardTarget(p_ned_m=np.array([20.0, 0.0, -2.5]), yaw_rad=0.0, wall_s=s.t))
        if s.c.mode is not Mode.OFFBOARD:
            assert s.f.set_mode(Mode.OFFBOARD, s.t).ok
        s.fly(DT)
    s.fly(s.store["COM_OF_LOSS_T"] + 0.05)  # the stream stopped: lost
    assert s.c.mode is Mode.HOLD
    at = s.plant.x[0]
    p = s.fly(4.0)
    hold = s.f.ref.p_ned_m.copy()
    assert abs(hold[0] - at) < 0.17 and abs(hold[1]) < 0.1, f"holds where it was ({at:.2f} m N), not at 20 m: {hold}"
    assert np.abs(p[:, 0] - at).max() < 0.82, "stays near the hold point"


def test_the_executor_sees_a_parameter_change_at_the_next_step():
    """The navigator rebuilds MissionParams only when the store's generation moved (it is asked every step):
    every real change moves it, a set to the same value or a refused one does not."""
    s = Sim()
    nav = s.f.navigator
    before = nav.mission_params()
    assert nav.mission_params() is before  # nothing changed: the same object, no rebuild
    gen = s.store.generation
    assert s.store.set("MPC_XY_CRUISE", before.cruise_speed_m_s).ok and s.store.generation == gen  # same value
    assert not s.store.set("NAV_ACC_RAD", -1.0).ok and s.store.generation == gen  # refused: out of range
    assert s.store.set("MPC_XY_CRUISE", 3.5).ok and s.store.generation == gen + 1
    after = nav.mission_params()
    assert after.cruise_speed_m_s == 3.5 and after.acc_radius_m == before.acc_radius_m
