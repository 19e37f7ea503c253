"""Disturbances d_t, d_r (Section 5): statistics, hold period, seeding, independence of the physics step."""

import dataclasses

import numpy as np
import pytest

from simulator.disturbance import HeldGaussianDisturbance
from simulator.scenario import Plant, Scenario, load_scenario

PAPER = load_scenario("paper")


def test_statistics_and_wind_offset():
    wind = np.array([1.0, 0.5, -0.2])
    dist = HeldGaussianDisturbance(np.random.default_rng(11), 0.1, 0.2, 0.01, wind)
    n = 20000
    forces = np.empty((n, 3))
    torques = np.empty((n, 3))
    for k in range(n):
        dist.update(k * dist.hold_usec)
        forces[k] = dist.force_ned_n
        torques[k] = dist.torque_frd_nm
    np.testing.assert_allclose(forces.mean(axis=0), wind, atol=4 * 0.1 / np.sqrt(n))
    np.testing.assert_allclose(torques.mean(axis=0), 0.0, atol=4 * 0.2 / np.sqrt(n))
    np.testing.assert_allclose(forces.std(axis=0), 0.1, rtol=0.03)
    np.testing.assert_allclose(torques.std(axis=0), 0.2, rtol=0.03)
    # Independent axes and samples.
    assert abs(np.corrcoef(forces[:, 0], torques[:, 0])[0, 1]) < 0.05
    assert abs(np.corrcoef(forces[1:, 1], forces[:-1, 1])[0, 1]) < 0.05


def test_values_held_over_the_hold_period():
    dist = HeldGaussianDisturbance(np.random.default_rng(1), hold_s=0.01)
    dist.update(0)
    f0 = dist.force_ned_n.copy()
    for t_us in range(0, 10_000, 500):
        dist.update(t_us)
        np.testing.assert_array_equal(dist.force_ned_n, f0)
    dist.update(10_000)
    assert not np.array_equal(dist.force_ned_n, f0)


def _fly(scenario, seconds=1.0, step_s=0.002):
    plant = Plant(scenario)
    cmd = np.full(4, scenario.vehicle.hover_motor_cmd())
    held = []
    for _ in range(round(seconds / step_s)):
        plant.advance(cmd, step_s)
        plant.disturbance.update(plant.time_usec)
        held.append(np.concatenate([plant.disturbance.force_ned_n, plant.disturbance.torque_frd_nm]))
    return plant.x.copy(), np.array(held)


def test_same_seed_same_flight_different_seed_different_flight():
    xa, _ = _fly(dataclasses.replace(PAPER, seed=7))
    xb, _ = _fly(dataclasses.replace(PAPER, seed=7))
    xc, _ = _fly(dataclasses.replace(PAPER, seed=8))
    np.testing.assert_array_equal(xa, xb)
    assert np.linalg.norm(xa[0:6] - xc[0:6]) > 1e-4


def test_disturbance_sequence_independent_of_physics_step():
    x_1ms, held_1ms = _fly(dataclasses.replace(PAPER, physics_dt_s=0.001))
    x_05ms, held_05ms = _fly(dataclasses.replace(PAPER, physics_dt_s=0.0005))
    np.testing.assert_array_equal(held_1ms, held_05ms)
    x_quiet, _ = _fly(dataclasses.replace(PAPER, force_sigma_n=0.0, torque_sigma_nm=0.0))
    effect = np.linalg.norm(x_1ms[0:3] - x_quiet[0:3])
    assert effect > 1e-3  # the disturbances move the vehicle ...
    assert np.linalg.norm(x_1ms[0:3] - x_05ms[0:3]) < 1e-6 * effect  # ... identically at both steps


def test_hold_must_be_a_multiple_of_the_physics_step():
    with pytest.raises(ValueError, match="multiple"):
        Scenario(physics_dt_s=0.003, disturbance_hold_s=0.01)
    dist = HeldGaussianDisturbance(np.random.default_rng(0), hold_s=0.01)
    with pytest.raises(ValueError, match="multiple"):
        dist.check_physics_step(3000)


def test_advance_rejects_durations_and_commands_it_cannot_apply():
    plant = Plant(PAPER)
    with pytest.raises(ValueError, match="multiple"):
        plant.advance(np.zeros(4), 0.0015)
    with pytest.raises(ValueError, match="multiple"):
        plant.advance(np.zeros(4), -0.001)
    with pytest.raises(ValueError, match="4 values"):
        plant.advance(np.zeros(3), 0.001)
    assert plant.time_usec == 0
    plant.advance([0.4, 0.4, 0.4, 0.4], 0.004)  # lists are accepted
    assert plant.time_usec == 4000 and plant.t_s == pytest.approx(0.004)


def test_plant_hovers_without_disturbances():
    quiet = dataclasses.replace(PAPER, force_sigma_n=0.0, torque_sigma_nm=0.0, initial_p_ned_m=(1, 2, -3))
    plant = Plant(quiet)
    cmd = np.full(4, plant.params.hover_motor_cmd())
    for _ in range(1250):  # 5 s
        plant.advance(cmd, 0.004)
    np.testing.assert_allclose(plant.x[0:3], (1, 2, -3), atol=1e-9)
    truth = plant.truth()
    np.testing.assert_allclose(truth.specific_force_frd_m_s2, [0, 0, -9.81], atol=1e-9)
    assert not truth.landed and truth.time_usec == 5_000_000


@pytest.mark.parametrize("n_holds", [1, 63, 64, 65, 200])
def test_samples_drawn_ahead_are_what_update_holds_period_by_period(n_holds):
    """The compiled closed loop indexes the rows itself: they must be the very samples update() holds, and
    update() must go on from them (the same Generator stream, nothing drawn twice)."""
    def fresh():
        return HeldGaussianDisturbance(np.random.default_rng(5), 0.1, 0.2, 0.01, (1.0, 0.5, 0.0))

    ref = fresh()
    hold = ref.hold_usec
    want_f, want_t = [], []
    for j in range(n_holds + 70):
        ref.update(j * hold)
        want_f.append(ref.force_ned_n.copy())
        want_t.append(ref.torque_frd_nm.copy())
    d = fresh()
    d.update(0)
    f, t = d.samples_from_start(n_holds)
    assert f.shape == t.shape == (n_holds, 3)
    np.testing.assert_array_equal(f, np.array(want_f[:n_holds]))
    np.testing.assert_array_equal(t, np.array(want_t[:n_holds]))
    for j in range(1, n_holds + 70):  # and update() holds the same rows, then draws on
        d.update(j * hold)
        np.testing.assert_array_equal(d.force_ned_n, want_f[j])
        np.testing.assert_array_equal(d.torque_frd_nm, want_t[j])


def test_samples_from_start_refuse_a_disturbance_already_running():
    d = HeldGaussianDisturbance(np.random.default_rng(5))
    d.update(0)
    d.update(d.hold_usec)
    with pytest.raises(RuntimeError, match="fresh disturbance"):
        d.samples_from_start(10)
