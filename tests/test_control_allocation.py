"""Allocation (inverse of Eq. 15) and mixer vs rotor geometry (docs/contracts.md); saturation priorities."""

import numpy as np
import pytest

from autopilot.control.allocation import allocate, mixer
from autopilot.control.nominal import NominalModel, steady_speed_rad_s

NOM = NominalModel()
B, L, D = NOM.b_n_s2, NOM.arm_m, NOM.d_nm_s2
W2MAX = NOM.omega_max_rad_s**2

# contracts.md: position (FRD) and yaw reaction sign per motor
POSITIONS = np.array([[-L, 0, 0], [0, L, 0], [L, 0, 0], [0, -L, 0]])
YAW_REACTION = np.array([-1.0, 1.0, -1.0, 1.0])


def wrench_from_geometry(w2):
    """Oracle: each rotor pushes −b ω² e3 (up in FRD) at its position; reaction torque ∓d ω² about e3."""
    thrust = 0.0
    torque = np.zeros(3)
    for i in range(4):
        f = B * w2[i]
        thrust += f
        torque += np.cross(POSITIONS[i], np.array([0.0, 0.0, -f]))
        torque[2] += YAW_REACTION[i] * D * w2[i]
    return thrust, torque


@pytest.mark.parametrize("motor", [0, 1, 2, 3])
def test_mixer_matches_geometry_for_each_motor(motor):
    w2 = np.zeros(4)
    w2[motor] = 1.0e4
    t, tau = mixer(w2, B, L, D)
    t_ref, tau_ref = wrench_from_geometry(w2)
    assert t == pytest.approx(t_ref)
    np.testing.assert_allclose(tau, tau_ref, atol=1e-12)


def test_each_motor_sign_per_contract():
    # rear 1: pitch down, yaw −; right 2: roll left (−), yaw +;
    # front 3: pitch up, yaw −; left 4: roll right, yaw +
    expected = {0: (0, -1, -1), 1: (-1, 0, 1), 2: (0, 1, -1), 3: (1, 0, 1)}
    for motor, signs in expected.items():
        w2 = np.zeros(4)
        w2[motor] = 1.0e4
        _, tau = mixer(w2, B, L, D)
        assert tuple(int(v) for v in np.sign(np.round(tau, 12))) == signs


def test_allocation_inverts_mixer_on_feasible_speeds():
    rng = np.random.default_rng(1)
    for _ in range(500):
        w2 = rng.uniform(0.0, W2MAX, 4)
        t, tau = mixer(w2, B, L, D)
        w2_back, saturated = allocate(t, tau, B, L, D, W2MAX)
        assert not saturated
        np.testing.assert_allclose(w2_back, w2, rtol=1e-9, atol=1e-6 * W2MAX)


def test_mixer_inverts_allocation_near_hover():
    rng = np.random.default_rng(2)
    for _ in range(200):
        t = NOM.mass_kg * NOM.g_m_s2 * rng.uniform(0.7, 1.3)
        tau = rng.uniform(-1, 1, 3) * np.array([0.3, 0.3, 0.02])
        w2, saturated = allocate(t, tau, B, L, D, W2MAX)
        assert not saturated
        t2, tau2 = mixer(w2, B, L, D)
        assert t2 == pytest.approx(t, rel=1e-12)
        np.testing.assert_allclose(tau2, tau, atol=1e-12)


def test_yaw_is_given_up_first():
    t = NOM.mass_kg * NOM.g_m_s2
    tau = np.array([0.2, -0.1, 5.0])  # yaw far beyond what d allows
    w2, saturated = allocate(t, tau, B, L, D, W2MAX)
    assert saturated
    assert np.all(w2 >= 0.0) and np.all(w2 <= W2MAX)
    t2, tau2 = mixer(w2, B, L, D)
    assert t2 == pytest.approx(t, rel=1e-12)  # thrust kept
    np.testing.assert_allclose(tau2[:2], tau[:2], atol=1e-12)  # roll/pitch kept
    assert 0.0 < tau2[2] < tau[2]  # yaw reduced, same sign
    # and yaw is as large as fits: some motor sits on a limit
    assert np.isclose(w2, 0.0, atol=1e-6).any() or np.isclose(w2, W2MAX, rtol=1e-12).any()


def test_thrust_gives_way_before_roll_pitch():
    t = 0.98 * NOM.thrust_max_n  # nearly full collective
    tau = np.array([0.5, 0.0, 0.0])  # needs room above the collective
    w2, saturated = allocate(t, tau, B, L, D, W2MAX)
    assert saturated
    t2, tau2 = mixer(w2, B, L, D)
    np.testing.assert_allclose(tau2[:2], tau[:2], atol=1e-12)  # roll kept
    assert t2 < t  # thrust reduced
    assert w2.max() == pytest.approx(W2MAX)


def test_roll_pitch_scaled_when_they_alone_exceed_the_range():
    t = NOM.mass_kg * NOM.g_m_s2
    tau = np.array([4.0, -2.0, 0.0])
    w2, saturated = allocate(t, tau, B, L, D, W2MAX)
    assert saturated
    assert np.all(w2 >= 0.0) and np.all(w2 <= W2MAX)
    _, tau2 = mixer(w2, B, L, D)
    assert tau2[0] > 0 > tau2[1]
    assert tau2[0] / tau2[1] == pytest.approx(tau[0] / tau[1])  # direction kept


def test_feasible_only_with_yaw_is_met_exactly():
    # one motor at full speed, the others stopped: feasible, but only because the yaw pattern helps
    w2 = np.array([0.0, 0.0, W2MAX, 0.0])
    t, tau = mixer(w2, B, L, D)
    w2_back, saturated = allocate(t, tau, B, L, D, W2MAX)
    np.testing.assert_allclose(w2_back, w2, atol=1e-6 * W2MAX)
    assert not saturated


def test_omega_max_is_the_steady_state_at_v_max():
    w = steady_speed_rad_s(NOM.v_max_v, NOM.k_e_v_s, NOM.k_m_v_s, NOM.r_dc_ohm, NOM.d_nm_s2)
    i_r = NOM.rotor_inertia_kg_m2
    w_dot = (-(NOM.k_e_v_s * NOM.k_m_v_s) / (NOM.r_dc_ohm * i_r) * w - NOM.d_nm_s2 / i_r * w**2
             + NOM.k_m_v_s / (NOM.r_dc_ohm * i_r) * NOM.v_max_v)  # Eq. (12)
    assert abs(w_dot) < 1e-9
    assert w == pytest.approx(NOM.omega_max_rad_s)
    assert NOM.thrust_max_n > 2.0 * NOM.mass_kg * NOM.g_m_s2  # Table 2 leaves headroom above hover
