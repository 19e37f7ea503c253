"""The simulator's physics fast path: the block-drawn disturbance is the documented per-period stream, Plant.advance
equals physics step after physics step of the reference integrator bit for bit, truth_into equals truth(), and
neither aliases the plant's state."""

import dataclasses

import numpy as np

from simulator import dynamics as dyn
from simulator.disturbance import BLOCK_HOLDS, HeldGaussianDisturbance
from simulator.scenario import Plant, load_scenario


def _bits(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64).view(np.uint64)


def test_block_drawn_disturbance_is_one_draw_of_six_per_hold():
    wind = np.array([1.0, 0.5, -0.2])
    dist = HeldGaussianDisturbance(np.random.default_rng(5), 0.1, 0.2, 0.01, wind)
    ref = np.random.default_rng(5)
    for k in range(3 * BLOCK_HOLDS + 5):
        dist.update(k * dist.hold_usec + 3)
        z = ref.standard_normal(6)
        np.testing.assert_array_equal(_bits(dist.force_ned_n), _bits(0.1 * z[0:3] + wind))
        np.testing.assert_array_equal(_bits(dist.torque_frd_nm), _bits(0.2 * z[3:6]))
    before = dist.force_ned_n.copy()
    dist.update(dist.next_draw_usec - 1)  # within the hold: nothing drawn
    np.testing.assert_array_equal(dist.force_ned_n, before)


def _reference_flight(scenario, cmds, period_us):
    """One physics step per jitted call, the disturbance drawn per hold period as documented."""
    plant = Plant(scenario)
    x = plant.x.copy()
    rng = np.random.default_rng(scenario.seed)
    hold_us, dt_us = plant.disturbance.hold_usec, plant.dt_usec
    wind = np.array(scenario.wind_force_ned_n)
    t_us, next_draw, f, tau = 0, 0, None, None
    states = []
    for cmd in cmds:
        for _ in range(period_us // dt_us):
            if t_us >= next_draw:
                z = rng.standard_normal(6)
                f, tau = scenario.force_sigma_n * z[0:3] + wind, scenario.torque_sigma_nm * z[3:6]
                next_draw += hold_us
            x, _s = dyn.integrate_cmd(x, cmd, f, tau, plant.P, plant.dt_s, 1, plant.ground_z_ned_m, plant.ground_on)
            t_us += dt_us
        states.append(x.copy())
    return np.array(states)


def test_advance_equals_the_step_by_step_reference_bit_for_bit():
    for name in ("paper", "ground", "payload_wind"):
        sc = dataclasses.replace(load_scenario(name), seed=3)
        hover = sc.vehicle.hover_motor_cmd()
        # Climb, then cut the motors: a touchdown on the ground scenarios.
        cmds = [np.full(4, hover * (1.3 if k < 150 else 0.2)) + 0.01 * np.sin(0.1 * k + np.arange(4))
                for k in range(400)]
        ref = _reference_flight(sc, cmds, 4000)
        plant = Plant(sc)
        got = []
        for cmd in cmds:
            plant.advance(cmd, 0.004)
            got.append(plant.x.copy())
        np.testing.assert_array_equal(_bits(got), _bits(ref), err_msg=name)


def test_integrate_cmd_into_equals_integrate_cmd_also_in_place():
    plant = Plant(load_scenario("paper"))
    d = plant.disturbance
    cmd = np.full(4, 0.55)
    x0 = plant.x.copy()
    want, s_want = dyn.integrate_cmd(x0, cmd, d.force_ned_n, d.torque_frd_nm, plant.P, 0.001, 7, 0.0, False)
    out = np.empty(17)
    s = dyn.integrate_cmd_into(x0, cmd, d.force_ned_n, d.torque_frd_nm, plant.P, 0.001, 7, 0.0, False, out)
    np.testing.assert_array_equal(_bits(out), _bits(want))
    x = x0.copy()
    s2 = dyn.integrate_cmd_into(x, cmd, d.force_ned_n, d.torque_frd_nm, plant.P, 0.001, 7, 0.0, False, x)
    np.testing.assert_array_equal(_bits(x), _bits(want))
    assert s == s2 == s_want


def test_truth_into_is_truth_and_nothing_aliases_the_plant():
    plant = Plant(load_scenario("ground"))
    held = plant.x
    plant.advance(np.full(4, 0.9), 0.2)
    assert plant.x is not held  # advance replaces the state array, it never writes into one handed out
    tv = np.empty(dyn.TRUTH_LEN)
    plant.truth_into(tv)
    tr = plant.truth()
    e, f, u = dyn.TV_EULER, dyn.TV_SPECIFIC_FORCE, dyn.TV_VOLTS
    for got, want in (
        (tr.p_ned_m, tv[0:3]), (tr.v_ned_m_s, tv[3:6]), (tr.q_wxyz, tv[6:10]), (tr.omega_frd_rad_s, tv[10:13]),
        (tr.rotor_rad_s, tv[13:17]), (tr.euler_rad, tv[e : e + 3]), (tr.specific_force_frd_m_s2, tv[f : f + 3]),
        (tr.motor_voltage_v, tv[u : u + 4]),
    ):
        np.testing.assert_array_equal(_bits(got), _bits(want))
    np.testing.assert_array_equal(tv[0:17], plant.x)
    extras = dyn.truth_extras(plant.x, plant.motor_cmd_01, plant.disturbance.force_ned_n,
                              plant.disturbance.torque_frd_nm, plant.P, plant.ground_z_ned_m, plant.ground_on)
    np.testing.assert_array_equal(_bits(tv[e:]), _bits(extras))
    assert (tr.time_usec, tr.landed, tr.crashed) == (200_000, plant.landed, plant.crashed)
    p_before = tr.p_ned_m.copy()
    plant.x[0] += 1.0  # the Truth is a copy
    plant.advance(np.zeros(4), 0.004)
    np.testing.assert_array_equal(tr.p_ned_m, p_before)
