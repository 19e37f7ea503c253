"""Adaptive command-filtered backstepping (Eqs. 33-52) on a rigid body: Euler's equations + Eq. (8)."""

import math

import numpy as np

from autopilot.control.backstepping import BsGains, bs_initial_state, bs_step, wrap_pi
from autopilot.control.nominal import NominalModel

DT = 0.004
SUB = 2
INERTIA = NominalModel().inertia_kg_m2


def w_matrix(e):
    """Eq. (9), written out independently of the code under test."""
    phi, th = e[0], e[1]
    return np.array([
        [1.0, math.sin(phi) * math.tan(th), math.cos(phi) * math.tan(th)],
        [0.0, math.cos(phi), -math.sin(phi)],
        [0.0, math.sin(phi) / math.cos(th), math.cos(phi) / math.cos(th)],
    ])


def deriv(x, torque, torque_dist):
    e, om = x[:3], x[3:]
    om_dot = (-np.cross(om, INERTIA * om) + torque + torque_dist) / INERTIA  # Eq. (11) with the erratum
    return np.concatenate([w_matrix(e) @ om, om_dot])  # Eq. (8)


def plant_step(x, torque, torque_dist):
    h = DT / SUB
    for _ in range(SUB):
        k1 = deriv(x, torque, torque_dist)
        k2 = deriv(x + 0.5 * h * k1, torque, torque_dist)
        k3 = deriv(x + 0.5 * h * k2, torque, torque_dist)
        k4 = deriv(x + h * k3, torque, torque_dist)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def gains(k1=(8.0, 8.0, 3.0), k2=(25.0, 25.0, 8.0), t_zeta=40.0, r_rate=2000.0):
    return BsGains(np.array(k1), np.array(k2), np.full(3, t_zeta), 1000.0, np.full(3, r_rate))


def fly(g, reference, t_end, adaptive=True, torque_dist=None, x0=None):
    """reference(t) -> (Θ_d, Θ̇_d). Returns time, z1 history, final state and final controller state."""
    x = np.zeros(6) if x0 is None else x0.copy()
    torque_dist = np.zeros(3) if torque_dist is None else torque_dist
    st = bs_initial_state()
    n = int(round(t_end / DT))
    z1s = np.empty((n, 3))
    for k in range(n):
        e_d, e_d_dot = reference(k * DT)
        out, st = bs_step(g, st, x[:3], x[3:], e_d, e_d_dot, INERTIA, adaptive, k == 0, DT)
        z1s[k] = out.z1_rad
        x = plant_step(x, out.torque_nm, torque_dist)
    return np.arange(n) * DT, z1s, x, st


def test_step_in_attitude_reference():
    target = np.array([0.2, -0.15, 0.6])
    t, z1, x, _ = fly(gains(), lambda t: (target, np.zeros(3)), 4.0)
    assert np.abs(x[:3] - target).max() < 1e-3
    assert np.abs(x[3:]).max() < 1e-2
    assert np.abs(z1[t > 3.0]).max() < 2e-3


def test_tracks_a_sine_reference():
    amp = np.array([0.2, 0.1, 0.5])
    om = np.array([1.0, 1.5, 0.5])

    def ref(t):
        return amp * np.sin(om * t), amp * om * np.cos(om * t)

    t, z1, _, _ = fly(gains(), ref, 8.0)
    assert np.abs(z1[t > 4.0]).max() < 5e-3


def test_adaptive_estimate_converges_to_torque_disturbance():
    tau_d = np.array([0.05, -0.03, 0.01])  # N m, unknown to the controller
    t, z1, x, st = fly(gains(), lambda t: (np.zeros(3), np.zeros(3)), 15.0, torque_dist=tau_d)
    np.testing.assert_allclose(st.zeta_hat_rad_s2, tau_d / INERTIA, rtol=0.02)  # ζ = I⁻¹ d_r (Eq. 17)
    assert np.abs(z1[-1]).max() < 1e-4


def test_nonadaptive_leaves_the_predicted_steady_error():
    tau_d = np.array([0.05, -0.03, 0.01])
    g = gains()
    t, z1, x, st = fly(g, lambda t: (np.zeros(3), np.zeros(3)), 15.0, adaptive=False, torque_dist=tau_d)
    assert np.all(st.zeta_hat_rad_s2 == 0.0)
    # steady state (Ω = 0, α = 0, Ω_c = Ω_d): (Wᵀ + K2 W⁻¹ K1) z1 = ζ
    w = w_matrix(x[:3])
    lhs = (w.T + np.diag(g.k2_1_s) @ np.linalg.inv(w) @ np.diag(g.k1_1_s)) @ z1[-1]
    np.testing.assert_allclose(lhs, tau_d / INERTIA, rtol=1e-3)
    assert np.abs(z1[-1]).max() > 1e-2  # a visible error, unlike the adaptive law


def test_coriolis_is_cancelled_while_coning():
    """Roll/pitch coning while yawing at 3 rad/s couples the axes through Ω × IΩ (Ix = Iy ≠ Iz).

    With Eq. (49)'s +Ω × IΩ the non-adaptive law tracks to ~3e-4 rad; without the term the error is ~4e-3 rad,
    with the wrong sign ~7e-3 rad.
    """
    def ref(t):
        return (np.array([0.3 * math.sin(2 * t), 0.3 * math.cos(2 * t), wrap_pi(3.0 * t)]),
                np.array([0.6 * math.cos(2 * t), -0.6 * math.sin(2 * t), 3.0]))

    x0 = np.array([0.0, 0.3, 0.0, 0.6, 0.0, 3.0])
    t, z1, _, _ = fly(gains(), ref, 6.0, adaptive=False, x0=x0)
    assert np.abs(z1[t > 3.0]).max() < 1e-3


def test_yaw_turns_the_short_way():
    x0 = np.zeros(6)
    x0[2] = math.pi - 0.1
    t, z1, x, _ = fly(gains(), lambda t: (np.array([0.0, 0.0, -math.pi + 0.1]), np.zeros(3)), 4.0, x0=x0)
    assert z1[0, 2] < 0  # error −0.2 rad, not +6.08
    assert abs(wrap_pi(x[2] - (-math.pi + 0.1))) < 1e-3
    assert x[2] > 3.0  # went through +π
