"""The ground plane: resting still, lift-off at thrust = weight, touchdown without bounce, crash detection."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from simulator import dynamics as dyn
from simulator.scenario import Plant, load_scenario

GROUND = load_scenario("ground")
QUIET = dataclasses.replace(GROUND, force_sigma_n=0.0, torque_sigma_nm=0.0)


def test_landed_vehicle_stays_exactly_still_with_disturbances_and_wind():
    # the payload-and-wind vehicle, but starting landed
    plant = Plant(dataclasses.replace(load_scenario("payload_wind"), airborne=False, initial_psi_rad=0.8))
    x0 = plant.x.copy()
    cmd = np.full(4, 0.8 * plant.params.hover_motor_cmd())  # spinning, below hover thrust
    for _ in range(2500):  # 10 s
        plant.advance(cmd, 0.004)
        assert plant.landed
    np.testing.assert_array_equal(plant.x[0:13], x0[0:13])
    assert np.all(plant.x[13:17] > 100.0)  # the rotors did spin up
    truth = plant.truth()
    np.testing.assert_array_equal(truth.specific_force_frd_m_s2, [0.0, 0.0, -9.81])
    assert truth.euler_rad[2] == pytest.approx(0.8, abs=1e-15)
    assert plant.time_usec == 10_000_000


def test_idle_motors_on_the_ground():
    plant = Plant(GROUND)
    x0 = plant.x.copy()
    for _ in range(2500):
        plant.advance(np.zeros(4), 0.004)
    np.testing.assert_array_equal(plant.x, x0)
    assert plant.landed and not plant.crashed


def test_lift_off_when_thrust_exceeds_weight():
    plant = Plant(QUIET)
    weight_n = plant.params.m_kg * plant.params.g_m_s2
    cmd = np.full(4, 0.6)
    t_thrust_us = t_lift_us = None
    while plant.time_usec < 3_000_000:
        if t_thrust_us is None and plant.params.b_n_s2 * np.sum(plant.x[13:17] ** 2) > weight_n:
            t_thrust_us = plant.time_usec
        plant.advance(cmd, 0.001)
        if t_lift_us is None and not plant.landed:
            t_lift_us = plant.time_usec
    assert t_thrust_us is not None and t_lift_us is not None
    assert t_lift_us - t_thrust_us == 1000  # the first step starting with thrust > weight leaves the ground
    assert plant.x[2] < -1.0  # climbed more than 1 m


def test_touchdown_without_bounce():
    plant = Plant(dataclasses.replace(QUIET, initial_psi_rad=-1.2))
    plant.x[2] = -1.0
    plant.x[13:17] = plant.params.hover_rotor_speed_rad_s()
    cmd = np.full(4, 0.97 * plant.params.hover_motor_cmd())  # sink slowly
    while not plant.landed:
        plant.advance(cmd, 0.004)
        assert plant.time_usec < 20_000_000
    assert 0.0 < plant.touchdown_speed_m_s < plant.crash_speed_m_s
    assert not plant.crashed
    for _ in range(500):
        plant.advance(cmd, 0.004)
        assert plant.x[2] == 0.0 and plant.landed
    np.testing.assert_array_equal(plant.x[3:6], 0.0)
    np.testing.assert_array_equal(plant.x[10:13], 0.0)
    assert dyn.euler_from_quat(plant.x[6:10])[2] == pytest.approx(-1.2, abs=1e-9)


def test_touchdown_levels_attitude_keeping_yaw():
    plant = Plant(QUIET)
    x = np.zeros(17)
    x[2] = -0.0005
    x[5] = 1.0  # descending at 1 m/s
    x[6:10] = dyn.quat_from_euler(0.1, -0.05, 0.7)
    x[10:13] = (0.5, -0.3, 0.2)
    plant.x = x
    z3 = np.zeros(3)
    x_free = dyn.rk4_step(x, np.zeros(4), z3, z3, plant.P, plant.dt_s)  # the step that goes through the plane
    assert x_free[2] > 0.0
    plant.advance(np.zeros(4), 0.001)
    assert plant.landed and plant.x[2] == 0.0
    psi_rad = dyn.euler_from_quat(x_free[6:10])[2]
    assert abs(psi_rad - 0.7) > 1e-5  # the yaw kept is the one at contact, not the initial one
    np.testing.assert_allclose(plant.x[6:10], dyn.quat_from_euler(0.0, 0.0, psi_rad), atol=1e-12)
    np.testing.assert_array_equal(plant.x[3:6], 0.0)
    np.testing.assert_array_equal(plant.x[10:13], 0.0)
    assert plant.touchdown_speed_m_s == pytest.approx(1.0, abs=0.02)


def test_fall_from_20_m_is_a_crash_at_the_drag_limited_speed():
    plant = Plant(QUIET)
    plant.x[2] = -20.0
    while plant.time_usec < 10_000_000 and not plant.landed:
        plant.advance(np.zeros(4), 0.004)
    assert plant.landed and plant.crashed
    # Oracle: 1-D fall with Eq. (53)'s vertical drag, m v̇ = m g − (a5 + a6 |v|) v.
    vp = plant.params
    a5, a6 = vp.drag_a[4], vp.drag_a[5]

    def fall(_t, y):
        return [y[1], vp.g_m_s2 - (a5 + a6 * abs(y[1])) * y[1] / vp.m_kg]

    def hit(_t, y):
        return y[0]

    hit.terminal = True
    sol = solve_ivp(fall, (0, 20), [-20.0, 0.0], events=hit, rtol=1e-10, atol=1e-10)
    v_impact = sol.y_events[0][0][1]
    assert plant.touchdown_speed_m_s == pytest.approx(v_impact, abs=0.05)
    assert v_impact < math.sqrt(2 * 9.81 * 20) - 3  # drag mattered


def test_airborne_scenario_has_no_ground():
    plant = Plant(dataclasses.replace(load_scenario("paper"), force_sigma_n=0.0, torque_sigma_nm=0.0))
    for _ in range(250):
        plant.advance(np.zeros(4), 0.004)
    assert plant.x[2] > 0.5 and not plant.landed and plant.touchdown_speed_m_s == 0.0
