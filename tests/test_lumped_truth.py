"""The true lumped terms of a SIL recording (docs/telemetry.md, `state.a_ned_m_s2` / `omega_dot_frd_rad_s2`):
the simulator's accelerations against analytic and finite-difference oracles, and the one formula of η, ζ
(Eqs. 16-17, `quadsil_common.lumped`) against the offline loop's `lumped_truth_into`. In process, no flight."""

from __future__ import annotations

import dataclasses

import numpy as np

from quadsil_common.lumped import gamma, lumped_truth
from quadsil_lab.closed_loop import lumped_truth_into
from simulator import dynamics as dyn
from simulator.hil_stats import HilStats
from simulator.hil_telemetry import PlantTelemetry, accelerations_of
from simulator.scenario import Plant, load_scenario

WIND_N = np.array([1.0, 0.5, 0.0])  # the payload_wind scenario's wind, NED


def test_hover_in_a_known_wind_accelerates_at_f_over_m():
    """Airborne at rest, level, rotors at the true hover speed (T = m g), no random disturbance: Eq. 10 leaves
    v̇ = F_wind / m (drag is zero at v = 0) and Eq. 11 Ω̇ = 0 (equal rotors: τ = 0, Ω = 0: no Γ, no G)."""
    sc = dataclasses.replace(load_scenario("payload_wind"), force_sigma_n=0.0, torque_sigma_nm=0.0)
    plant = Plant(sc)
    acc = accelerations_of(plant)
    m = sc.vehicle.m_kg  # the true (payload) mass, 1.3 × 0.85 kg
    np.testing.assert_allclose(acc[0:3], WIND_N / m, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(acc[3:6], 0.0, atol=1e-12)


def test_landed_the_ground_holds_it():
    """On the ground with the rotors stopped the ground takes every force: v̇ = 0, Ω̇ = 0 (as the specific
    force's v̇ = 0, simulator.dynamics docstring)."""
    plant = Plant(load_scenario("ground"))
    assert plant.landed
    np.testing.assert_array_equal(accelerations_of(plant), np.zeros(6))


def test_in_flight_the_accelerations_are_the_plants_derivative():
    """Tilted, turning, moving, with the seeded random disturbance held now: a central difference of the
    plant's own RK4 step over ±h (error O(h²) ~ 1e-10) equals v̇ and Ω̇, so the record has the state,
    disturbance and parameters the plant integrates from this instant."""
    plant = Plant(load_scenario("payload_wind"), rng=np.random.default_rng(7))
    plant.advance(np.array([0.60, 0.50, 0.45, 0.55]), 0.3)  # unequal rotors: roll, pitch and yaw rates build
    plant.advance(np.array([0.50, 0.58, 0.50, 0.50]), 0.101)  # ends off a disturbance hold boundary
    acc = accelerations_of(plant)
    x, dist = plant.x, plant.disturbance
    assert np.abs(x[10:13]).min() > 0.05 and np.linalg.norm(x[3:6]) > 0.05  # a state worth checking
    assert np.linalg.norm(dist.force_ned_n - WIND_N) > 0.0  # the random draw on top of the wind
    volts = plant.motor_cmd_01 * plant.params.v_max_v
    h = 1e-5
    fwd = dyn.rk4_step(x, volts, dist.force_ned_n, dist.torque_frd_nm, plant.P, h)
    back = dyn.rk4_step(x, volts, dist.force_ned_n, dist.torque_frd_nm, plant.P, -h)
    fd = (fwd - back) / (2 * h)
    np.testing.assert_allclose(acc[0:3], fd[3:6], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(acc[3:6], fd[10:13], rtol=1e-7, atol=1e-7)


def test_the_state_record_carries_them():
    """`publish_truth` writes the accelerations as `a_ned_m_s2`, `omega_dot_frd_rad_s2` (and leaves them out
    without them, as older simulators did)."""
    plant = Plant(load_scenario("payload_wind"))
    got = []
    tel = PlantTelemetry(lambda topic, rec: got.append((topic, rec)), 50.0, plant.params, HilStats())
    acc = np.arange(6.0) - 2.5
    tel.publish_truth(plant.truth(), np.full(4, 0.5), "lockstep", acc)
    tel.publish_truth(plant.truth(), np.full(4, 0.5), "lockstep")
    (t1, s1), (_, _), (t2, s2), _ = got
    assert t1 == t2 == "state"
    assert s1["a_ned_m_s2"] == [-2.5, -1.5, -0.5] and s1["omega_dot_frd_rad_s2"] == [0.5, 1.5, 2.5]
    assert "a_ned_m_s2" not in s2 and "omega_dot_frd_rad_s2" not in s2


def test_eta_zeta_agree_with_the_offline_definition():
    """`lumped_truth` with v̇, Ω̇ equals `lumped_truth_into` over a period in which v and Ω change by v̇·dt, Ω̇·dt
    (seeded random inputs of hover-like size, Table 2's inertia); rows and a single sample alike."""
    rng = np.random.default_rng(13)
    inertia = np.array([8.1e-3, 8.1e-3, 14.2e-3])
    dt = 0.004
    n = 200
    a, wdot, w0 = rng.normal(0, 2, (n, 3)), rng.normal(0, 30, (n, 3)), rng.normal(0, 3, (n, 3))
    v0, u, tau = rng.normal(0, 2, (n, 3)), rng.normal(0, 3, (n, 3)), rng.normal(0, 0.05, (n, 3))
    eta, zeta = lumped_truth(a, wdot, w0, u, tau, inertia)
    want = np.empty(6)
    for k in range(n):
        lumped_truth_into(v0[k], v0[k] + a[k] * dt, w0[k], w0[k] + wdot[k] * dt, u[k], tau[k], inertia, dt, want)
        # the offline form divides a difference by dt: ~1e-13 of rounding
        np.testing.assert_allclose(eta[k], want[0:3], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(zeta[k], want[3:6], rtol=1e-9, atol=1e-9)
    e1, z1 = lumped_truth(a[0], wdot[0], w0[0], u[0], tau[0], inertia)
    np.testing.assert_array_equal(e1, eta[0])
    np.testing.assert_array_equal(z1, zeta[0])
    # Γ is the rigid body's gyroscopic term: zero for a rotation about one principal axis
    np.testing.assert_array_equal(gamma([0.0, 0.0, 5.0], inertia), [0.0, 0.0, 0.0])
