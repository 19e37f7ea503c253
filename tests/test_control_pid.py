"""Baseline cascaded PID: position PID on a double integrator, attitude PID on a rigid body."""

import math

import numpy as np

from autopilot.control.nominal import NominalModel
from autopilot.control.pid import PidGains, pid_attitude_step, pid_position_step

DT = 0.004
DIST = np.array([0.5, -0.3, 1.0])  # m/s², unknown to the controller
INERTIA = NominalModel().inertia_kg_m2


def pos_gains(ki=0.6, i_max=5.0):
    return PidGains(np.array([2.5, 2.5, 4.0]), np.full(3, ki), np.array([3.2, 3.2, 4.0]), np.full(3, i_max))


P_D = np.array([2.0, -1.0, -3.0])


def fly_position(g, t_end, p_d=P_D):
    p = np.zeros(3)
    v = np.zeros(3)
    integ = np.zeros(3)
    for _ in range(int(t_end / DT)):
        u, _, integ = pid_position_step(g, integ, p, v, p_d, np.zeros(3), DT)
        a = u + DIST
        p = p + v * DT + 0.5 * a * DT**2
        v = v + a * DT
    return p - p_d, v, integ


def test_position_pid_converges_with_integral():
    err, v, integ = fly_position(pos_gains(), 60.0)
    assert np.abs(err).max() < 1e-3
    assert np.abs(v).max() < 1e-3
    np.testing.assert_allclose(integ, DIST, atol=1e-3)  # the integrator learns the disturbance


def test_position_pd_leaves_d_over_kp():
    g = pos_gains(ki=0.0)
    err, _, _ = fly_position(g, 30.0)
    np.testing.assert_allclose(err, DIST / g.kp, rtol=1e-4)


def test_integral_clamp():
    err, _, integ = fly_position(pos_gains(i_max=0.4), 60.0)
    assert np.abs(integ).max() <= 0.4 + 1e-12
    assert abs(err[2] - (DIST[2] - 0.4) / 4.0) < 1e-3  # the rest stays as a P error


def test_attitude_pid_on_rigid_body():
    g = PidGains(np.array([150.0, 150.0, 25.0]), np.array([60.0, 60.0, 10.0]), np.array([20.0, 20.0, 8.0]),
                 np.array([20.0, 20.0, 5.0]))
    tau_d = np.array([0.02, -0.02, 0.005])
    target = np.array([0.15, -0.1, 0.4])
    e = np.zeros(3)
    om = np.zeros(3)
    integ = np.zeros(3)
    h = DT / 4
    for _ in range(int(25.0 / DT)):
        torque, z1, _, integ = pid_attitude_step(g, integ, e, om, target, np.zeros(3), INERTIA, DT)
        for _ in range(4):  # Euler's equations + Eq. (8), semi-implicit Euler at 1 kHz
            om = om + h * (-np.cross(om, INERTIA * om) + torque + tau_d) / INERTIA
            phi, th = e[0], e[1]
            w = np.array([[1, math.sin(phi) * math.tan(th), math.cos(phi) * math.tan(th)],
                          [0, math.cos(phi), -math.sin(phi)],
                          [0, math.sin(phi) / math.cos(th), math.cos(phi) / math.cos(th)]])
            e = e + h * (w @ om)
    assert np.abs(e - target).max() < 1e-3  # the integral removes the disturbance's offset …
    np.testing.assert_allclose(integ, tau_d / INERTIA, rtol=0.05)  # … by learning it
    assert np.abs(om).max() < 1e-2
