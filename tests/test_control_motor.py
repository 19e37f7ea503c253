"""Motor command for Eq. (12): exact observer, steady-state voltage, lag compensation vs the naive command."""

import numpy as np
import pytest

from autopilot.control.motor import motor_command, motor_speed_after, steady_voltage
from autopilot.control.nominal import NominalModel

NOM = NominalModel()
KE, KM, R, IR, D, VMAX = (NOM.k_e_v_s, NOM.k_m_v_s, NOM.r_dc_ohm, NOM.rotor_inertia_kg_m2, NOM.d_nm_s2,
                          NOM.v_max_v)
DT = 0.004


def eq12(w, v):
    return -(KE * KM) / (R * IR) * w - D / IR * w * w + KM / (R * IR) * v


def rk4_motor(w, v, t, n=400):
    """Oracle: fine RK4 of Eq. (12) with constant v."""
    h = t / n
    for _ in range(n):
        k1 = eq12(w, v)
        k2 = eq12(w + 0.5 * h * k1, v)
        k3 = eq12(w + 0.5 * h * k2, v)
        k4 = eq12(w + h * k3, v)
        w = w + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return w


@pytest.mark.parametrize("w0,v,t", [(0.0, 12.0, 0.004), (196.0, 5.0, 0.004), (300.0, 0.0, 0.05),
                                    (50.0, 8.0, 1.0), (0.0, 0.0, 0.1)])
def test_observer_is_the_exact_solution_of_eq12(w0, v, t):
    exact = motor_speed_after(w0, v, t, KE, KM, R, IR, D)
    assert exact == pytest.approx(rk4_motor(w0, v, t), rel=1e-10, abs=1e-9)


def test_steady_voltage_holds_the_speed():
    for w in (0.0, 100.0, NOM.hover_omega_rad_s, 300.0):
        assert abs(eq12(w, steady_voltage(w, KE, KM, R, D))) < 1e-9
    assert steady_voltage(NOM.hover_omega_rad_s, KE, KM, R, D) == pytest.approx(NOM.hover_voltage_v)


def test_hover_time_constant_is_about_0_2_s():
    assert NOM.motor_time_constant_s == pytest.approx(0.209, abs=0.002)
    # a small naive voltage step reaches 63 % at the time constant
    w0 = NOM.hover_omega_rad_s
    v1 = steady_voltage(w0 + 1.0, KE, KM, R, D)
    w_tau = rk4_motor(w0, v1, NOM.motor_time_constant_s)
    assert (w_tau - w0) == pytest.approx(1 - np.exp(-1), abs=0.01)


def respond(lag_comp, w_want, t_end=0.6, tau_m=0.03):
    """Apply the command to the nominal Eq. (12) (RK4 oracle) with ZOH at the control rate."""
    w_true = np.full(4, NOM.hover_omega_rad_s)
    w_hat = w_true.copy()
    hist = []
    for _ in range(int(t_end / DT)):
        volts, cmd, w_hat = motor_command(w_hat, w_want, lag_comp, tau_m, DT, KE, KM, R, IR, D, VMAX)
        assert np.all((cmd >= 0) & (cmd <= 1))
        np.testing.assert_allclose(cmd * VMAX, volts)
        w_true = np.array([rk4_motor(w_true[i], volts[i], DT, n=8) for i in range(4)])
        hist.append(w_true.copy())
        np.testing.assert_allclose(w_hat, w_true, rtol=1e-8)  # observer = plant when the plant is nominal
    return np.array(hist)


def settle_time(hist, w0, w_want, frac=0.9):
    done = np.abs(hist - w0) >= frac * np.abs(w_want - w0)
    return np.argmax(done, axis=0) * DT + DT


def test_lag_compensation_is_much_faster_than_naive():
    w0 = NOM.hover_omega_rad_s
    w_want = w0 + np.array([20.0, -20.0, 40.0, -5.0])
    naive = respond(False, w_want)
    comp = respond(True, w_want)
    t_naive = settle_time(naive, w0, w_want)
    t_comp = settle_time(comp, w0, w_want)
    assert np.all(t_comp < t_naive / 3)
    assert np.all(t_naive > 0.3)  # the uncompensated ~0.2 s lag: 90 % takes about 2.3 τ
    np.testing.assert_allclose(comp[-1], w_want, atol=1e-3)
    np.testing.assert_allclose(naive[-1], w_want, atol=0.1 * 20)  # still converging


def test_compensated_response_follows_tau_m_when_not_voltage_limited():
    w0 = NOM.hover_omega_rad_s
    tau_m = 0.05
    w_want = np.full(4, w0 + 10.0)
    hist = respond(True, w_want, t_end=0.3, tau_m=tau_m)
    k = int(round(tau_m / DT)) - 1
    assert (hist[k, 0] - w0) / 10.0 == pytest.approx(1 - np.exp(-1), abs=0.05)


def test_voltage_is_clipped_and_rests_at_the_steady_voltage():
    w_hat = np.zeros(4)
    volts, cmd, _ = motor_command(w_hat, np.full(4, 300.0), True, 0.03, DT, KE, KM, R, IR, D, VMAX)
    np.testing.assert_allclose(cmd, 1.0)  # spin-up asks for full voltage
    w = np.full(4, NOM.hover_omega_rad_s)
    v_comp, _, _ = motor_command(w, w, True, 0.03, DT, KE, KM, R, IR, D, VMAX)
    v_naive, _, _ = motor_command(w, w, False, 0.03, DT, KE, KM, R, IR, D, VMAX)
    np.testing.assert_allclose(v_comp, NOM.hover_voltage_v)
    np.testing.assert_allclose(v_naive, NOM.hover_voltage_v)
    v_zero, cmd_zero, _ = motor_command(w, np.zeros(4), True, 0.03, DT, KE, KM, R, IR, D, VMAX)
    np.testing.assert_allclose(cmd_zero, 0.0)
