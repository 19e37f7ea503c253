"""Attitude reference, Eqs. (26)-(32) in NED: Eq. (27) must hold exactly; limits behave as documented."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autopilot.control.attitude_ref import attitude_reference, body_z_in_ned
from autopilot.control.nominal import NominalModel

NOM = NominalModel()
M, G = NOM.mass_kg, NOM.g_m_s2
E3 = np.array([0.0, 0.0, 1.0])
NO_TILT_LIMIT = 1.55  # rad, wider than any u used below
NO_MIN_THRUST = 0.0


def r_e3_oracle(euler):
    """R e3 from scipy's intrinsic Z-Y-X rotation (body FRD → NED), independent of the code under test."""
    phi, theta, psi = euler
    return Rotation.from_euler("ZYX", [psi, theta, phi]).as_matrix() @ E3


def test_eq27_identity_over_random_u_and_yaw():
    rng = np.random.default_rng(7)
    for _ in range(2000):
        u = rng.uniform([-8, -8, -15], [8, 8, 8])  # u3 < g keeps the thrust axis upward
        psi = rng.uniform(-math.pi, math.pi)
        thrust, euler_d, u_app, limited = attitude_reference(u, psi, M, G, NO_TILT_LIMIT, NO_MIN_THRUST)
        assert not limited
        np.testing.assert_allclose(thrust * r_e3_oracle(euler_d), M * (G * E3 - u), atol=1e-9)  # Eq. (27)
        assert thrust == pytest.approx(M * np.linalg.norm(G * E3 - u))  # Eq. (32)
        assert euler_d[2] == psi
        np.testing.assert_allclose(u_app, u, atol=1e-12)


def test_body_z_matches_scipy_rotation():
    rng = np.random.default_rng(3)
    for _ in range(200):
        e = rng.uniform([-1.5, -1.5, -3.1], [1.5, 1.5, 3.1])
        np.testing.assert_allclose(body_z_in_ned(e), r_e3_oracle(e), atol=1e-12)


def test_printed_eqs_30_31_violate_eq27_in_ned():
    """The erratum: the paper's z-up signs of Eqs. (30)-(31) do not satisfy Eq. (27) in NED."""
    u = np.array([1.0, 0.5, 0.0])
    psi = 0.3
    norm = math.sqrt(u[0] ** 2 + u[1] ** 2 + (u[2] - G) ** 2)
    phi_p = math.asin((u[0] * math.sin(psi) - u[1] * math.cos(psi)) / norm)  # Eq. (30) as printed
    theta_p = math.atan((u[0] * math.cos(psi) + u[1] * math.sin(psi)) / (G - u[2]))  # Eq. (31) as printed
    err = M * norm * r_e3_oracle((phi_p, theta_p, psi)) - M * (G * E3 - u)
    assert np.abs(err).max() > 0.5


def test_ned_signs_forward_and_right():
    _, e, _, _ = attitude_reference(np.array([2.0, 0.0, 0.0]), 0.0, M, G, 1.0, 0.5)
    assert e[1] < 0 and abs(e[0]) < 1e-12  # accelerate north at ψ = 0: pitch nose down
    _, e, _, _ = attitude_reference(np.array([0.0, 2.0, 0.0]), 0.0, M, G, 1.0, 0.5)
    assert e[0] > 0 and abs(e[1]) < 1e-12  # accelerate east at ψ = 0: roll right
    _, e, _, _ = attitude_reference(np.array([2.0, 0.0, 0.0]), math.pi / 2, M, G, 1.0, 0.5)
    assert e[0] < 0 and abs(e[1]) < 1e-12  # facing east, north is to the left: roll left


def test_hover():
    t, e, _, limited = attitude_reference(np.zeros(3), 0.7, M, G, 0.6, 0.5)
    assert t == pytest.approx(M * G)
    np.testing.assert_allclose(e, [0.0, 0.0, 0.7], atol=1e-15)
    assert not limited


def test_tilt_limit_keeps_vertical_and_direction():
    tilt_max = 0.5
    u = np.array([30.0, -20.0, -1.0])
    t, e, u_app, limited = attitude_reference(u, 0.2, M, G, tilt_max, 0.5)
    assert limited
    f = t * r_e3_oracle(e)
    assert math.acos(f[2] / np.linalg.norm(f)) == pytest.approx(tilt_max)
    assert f[2] == pytest.approx(M * (G - u[2]))  # vertical component kept
    h = -f[:2] / np.linalg.norm(f[:2])
    np.testing.assert_allclose(h, u[:2] / np.linalg.norm(u[:2]), atol=1e-12)  # horizontal direction kept
    np.testing.assert_allclose(t * r_e3_oracle(e), M * (G * E3 - u_app), atol=1e-9)  # Eq. (27) for u_applied


def test_minimum_thrust():
    t, e, u_app, limited = attitude_reference(np.array([0.0, 0.0, 2.0 * G]), 0.0, M, G, 0.6, 0.7)
    assert limited
    assert t == pytest.approx(0.7)
    np.testing.assert_allclose(e[:2], 0.0, atol=1e-15)
    assert u_app[2] == pytest.approx(G - 0.7 / M)
