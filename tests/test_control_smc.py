"""Adaptive sliding-mode position control (Eqs. 18-24): double integrator, unknown constant disturbance."""

import numpy as np
import pytest

from autopilot.control.position_smc import SmcGains, sat, smc_step

DT = 0.004
DIST = np.array([0.7, -0.4, 1.2])  # η of Eq. (16), m/s², unknown to the controller


def gains(k=2.0, lam=1.5, phi=0.5, t_eta=2.0, eta_max=100.0):
    return SmcGains(np.full(3, k), np.full(3, lam), phi, np.full(3, t_eta), eta_max)


P_D = np.array([1.0, -2.0, 0.5])


def simulate(g, adaptive, t_end=40.0, p_d=P_D):
    """v̇ = u + η integrated exactly over each control period (u, η constant over it)."""
    p = np.zeros(3)
    v = np.zeros(3)
    eta_hat = np.zeros(3)
    zero = np.zeros(3)
    for _ in range(int(t_end / DT)):
        u, s, eta_hat = smc_step(g, eta_hat, p, v, p_d, zero, zero, adaptive, DT)
        a = u + DIST
        p = p + v * DT + 0.5 * a * DT**2
        v = v + a * DT
    return p - p_d, v, eta_hat, s


def test_adaptive_removes_the_error_and_learns_the_disturbance():
    err, v, eta_hat, s = simulate(gains(), adaptive=True)
    assert np.abs(err).max() < 1e-3
    assert np.abs(v).max() < 1e-3
    np.testing.assert_allclose(eta_hat, DIST, atol=1e-3)  # η̂ → η, which u = … − η̂ (Eq. 21) cancels


def test_nonadaptive_keeps_the_boundary_layer_error():
    g = gains()
    err, v, eta_hat, s = simulate(g, adaptive=False)
    # steady state inside the layer: 0 = −K s/φ + η  ⇒  s = φη/K,  P̃ = s/λ
    expected = g.phi_m_s * DIST / (g.k_m_s2[0] * g.lam_1_s[0])
    np.testing.assert_allclose(err, expected, rtol=1e-3)
    assert np.all(eta_hat == 0.0)


def test_paper_sign_law_rejects_a_bounded_disturbance():
    """φ = 0 (the paper's sign(s)) with K > |η|: s reaches a band of width ~K·dt around 0 (chattering)."""
    g = gains(k=2.0, phi=0.0)
    err, v, _, s = simulate(g, adaptive=False, t_end=20.0)
    assert np.abs(s).max() < 2 * g.k_m_s2[0] * DT
    assert np.abs(err).max() < 0.01


def test_eta_hat_clamped():
    err, v, eta_hat, s = simulate(gains(eta_max=0.5), adaptive=True, t_end=20.0)
    assert np.abs(eta_hat).max() <= 0.5
    assert eta_hat[2] == pytest.approx(0.5)  # η_z = 1.2 is beyond the bound


def test_tracks_a_moving_reference_with_feedforward():
    g = gains()
    om = 0.5
    p = np.array([0.0, 1.0, 0.0])
    v = np.array([1.0, 0.0, 0.0]) * om
    eta_hat = np.zeros(3)
    worst = 0.0
    for k in range(int(30 / DT)):
        t = k * DT
        p_d = np.array([np.sin(om * t), np.cos(om * t), 0.0])
        pd_dot = om * np.array([np.cos(om * t), -np.sin(om * t), 0.0])
        pd_ddot = -om**2 * p_d
        u, s, eta_hat = smc_step(g, eta_hat, p, v, p_d, pd_dot, pd_ddot, True, DT)
        a = u + DIST
        p = p + v * DT + 0.5 * a * DT**2
        v = v + a * DT
        if t > 20:
            p_d_next = np.array([np.sin(om * (t + DT)), np.cos(om * (t + DT)), 0.0])
            worst = max(worst, np.abs(p - p_d_next).max())
    assert worst < 0.01


def test_sat():
    assert sat(0.2, 0.5) == pytest.approx(0.4)
    assert sat(2.0, 0.5) == 1.0 and sat(-2.0, 0.5) == -1.0
    assert sat(0.2, 0.0) == 1.0 and sat(-1e-9, 0.0) == -1.0 and sat(0.0, 0.0) == 0.0
