"""Geometric tracking control on SE(3) (kind 'se3', Lee, Leok, McClamroch 2010): the error vectors against
analytic and finite-difference oracles, the moment's structure, and the linearised-hover responses predicted from
the gains, flown on an independent drag-free plant."""

import math

import numpy as np
import pytest
from scipy import signal
from scipy.spatial.transform import Rotation

from autopilot.control import Reference, make_controller, measurement
from autopilot.control.nominal import NominalModel
from autopilot.control.se3 import Se3Gains, attitude_errors, hat, rotation_from_euler, se3_moment, vee

NOM = NominalModel()
J = NOM.inertia_kg_m2
RNG_SEED = 20261217


def zyx(euler):
    return Rotation.from_euler("ZYX", np.asarray(euler)[::-1]).as_matrix()


def expm_so3(w):
    return Rotation.from_rotvec(np.asarray(w, dtype=float)).as_matrix()


def test_rotation_from_euler_is_scipy_zyx():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(20):
        e = rng.uniform([-1.4, -1.4, -3.1], [1.4, 1.4, 3.1])
        np.testing.assert_allclose(rotation_from_euler(e), zyx(e), atol=1e-14)


def test_hat_vee_round_trip_and_cross_product():
    w, a = np.array([0.3, -1.2, 2.0]), np.array([-0.7, 0.1, 0.5])
    np.testing.assert_array_equal(vee(hat(w)), w)
    np.testing.assert_allclose(hat(w) @ a, np.cross(w, a), atol=1e-15)


def test_e_r_is_sin_of_the_angle_about_the_axis():
    """Eq. (10): for R = R_c exp(θ â), RcᵀR − RᵀRc = 2 sin θ â, so e_R = sin θ a (exact, any θ in [0, π])."""
    rng = np.random.default_rng(RNG_SEED + 1)
    for theta in (1e-3, 0.3, 1.0, 2.5):
        a = rng.normal(size=3)
        a /= np.linalg.norm(a)
        rc = zyx(rng.uniform(-1.0, 1.0, 3))
        r = rc @ expm_so3(theta * a)
        e_r, _ = attitude_errors(r, np.zeros(3), rc, np.zeros(3))
        np.testing.assert_allclose(e_r, math.sin(theta) * a, atol=1e-12)


def test_psi_derivative_is_e_r_dot_e_omega():
    """Lee et al.'s error function Ψ = ½ tr(I − RcᵀR) has dΨ/dt = e_R · e_Ω (Eq. 11's e_Ω = Ω − RᵀRcΩ_c), checked
    by a central difference along R = R0 exp(tΩ^), Rc = Rc0 exp(tΩ_c^)."""
    rng = np.random.default_rng(RNG_SEED + 2)
    h = 1e-6
    for _ in range(10):
        r0, rc0 = zyx(rng.uniform(-1.0, 1.0, 3)), zyx(rng.uniform(-1.0, 1.0, 3))
        om, om_c = rng.normal(size=3), rng.normal(size=3)

        def psi(t, r0=r0, rc0=rc0, om=om, om_c=om_c):
            r, rc = r0 @ expm_so3(t * om), rc0 @ expm_so3(t * om_c)
            return 0.5 * np.trace(np.eye(3) - rc.T @ r)

        e_r, e_w = attitude_errors(r0, om, rc0, om_c)
        assert (psi(h) - psi(-h)) / (2 * h) == pytest.approx(float(e_r @ e_w), abs=1e-8)


GAINS = Se3Gains(np.array([4.0, 4.0, 6.0]), np.array([3.0, 3.0, 4.0]), np.array([150.0, 150.0, 25.0]),
                 np.array([20.0, 20.0, 8.0]))


def test_moment_on_the_reference_is_the_feed_forward_only():
    """Eq. (16) with e_R = e_Ω = 0 (R = R_c, Ω = Ω_c): M = Ω × JΩ + J Ω̇_c (the Ω^ Ω term vanishes)."""
    rc = zyx([0.2, -0.1, 1.0])
    om = np.array([0.3, -0.2, 0.5])
    om_dot = np.array([1.0, 2.0, -0.5])
    m, e_r, e_w = se3_moment(GAINS, rc, om, rc, om, om_dot, J)
    np.testing.assert_allclose(e_r, 0.0, atol=1e-15)
    np.testing.assert_allclose(e_w, 0.0, atol=1e-15)
    np.testing.assert_allclose(m, np.cross(om, J * om) + J * om_dot, atol=1e-15)


def test_moment_is_a_pd_on_small_errors():
    """Small roll error δ at rest: e_R = sin δ e1, so M = −J_x K_R sin δ e1; a roll rate p: M = −J_x K_Ω p e1."""
    delta = 0.01
    rc = np.eye(3)
    m, _, _ = se3_moment(GAINS, expm_so3([delta, 0.0, 0.0]), np.zeros(3), rc, np.zeros(3), np.zeros(3), J)
    np.testing.assert_allclose(m, [-J[0] * 150.0 * math.sin(delta), 0.0, 0.0], atol=1e-15)
    m, _, _ = se3_moment(GAINS, rc, np.array([0.2, 0.0, 0.0]), rc, np.zeros(3), np.zeros(3), J)
    np.testing.assert_allclose(m, [-J[0] * 20.0 * 0.2, 0.0, 0.0], atol=1e-15)


# ---- linearised hover: the response the gains predict, flown on an independent drag-free plant ----

def plant_deriv(x, volts):
    """Rigid body (rotation matrix) + Eq. (12) motors, no drag, no disturbance: the linearised model's plant."""
    v, rot, om, w = x[3:6], x[6:15].reshape(3, 3), x[15:18], x[18:22]
    f = NOM.b_n_s2 * w**2
    arm = NOM.arm_m
    torque = np.array([arm * (f[3] - f[1]), arm * (f[2] - f[0]), NOM.d_nm_s2 * (w[1]**2 + w[3]**2 - w[0]**2 - w[2]**2)])
    acc = np.array([0.0, 0.0, NOM.g_m_s2]) + rot @ np.array([0.0, 0.0, -f.sum()]) / NOM.mass_kg
    om_dot = (-np.cross(om, J * om) + torque) / J
    i_r, r_dc, k_e, k_m = NOM.rotor_inertia_kg_m2, NOM.r_dc_ohm, NOM.k_e_v_s, NOM.k_m_v_s
    w_dot = -(k_e * k_m) / (r_dc * i_r) * w - NOM.d_nm_s2 / i_r * w**2 + k_m / (r_dc * i_r) * volts
    return np.concatenate([v, acc, (rot @ hat(om)).ravel(), om_dot, w_dot])


def fly(overrides, p0, psi0, t_end, dt=0.004):
    """Hover at the origin (ψ_d = 0) from position p0 / yaw psi0 at rest; returns (t, positions, yaws)."""
    from autopilot.control import gains

    # the gain table's values under the overrides: the oracle must not move with the shipped (tuned) preset
    c = make_controller("se3", "default", overrides=gains.defaults() | overrides, dt_s=dt)
    x = np.zeros(22)
    x[0:3] = p0
    x[6:15] = zyx([0.0, 0.0, psi0]).ravel()
    x[18:22] = NOM.hover_omega_rad_s
    c.reset(rotor_rad_s=NOM.hover_omega_rad_s)
    ref = Reference(np.zeros(3), 0.0)
    n = int(round(t_end / dt))
    ps, yaws = np.empty((n, 3)), np.empty(n)
    for k in range(n):
        rot = x[6:15].reshape(3, 3)
        yaw = math.atan2(rot[1, 0], rot[0, 0])
        ps[k], yaws[k] = x[0:3], yaw
        euler = np.array([math.atan2(rot[2, 1], rot[2, 2]), -math.asin(max(-1.0, min(1.0, rot[2, 0]))), yaw])
        volts = c.step(measurement(x[0:3], x[3:6], euler, x[15:18]), ref).motor_cmd * NOM.v_max_v
        k1 = plant_deriv(x, volts)
        k2 = plant_deriv(x + 0.5 * dt * k1, volts)
        k3 = plant_deriv(x + 0.5 * dt * k2, volts)
        k4 = plant_deriv(x + dt * k3, volts)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return np.arange(n) * dt, ps, yaws


def predicted(kp, kd, tau, e0, t):
    """The linearised error from e(0) = e0 at rest: ë = −(kp e + kd ė) through a first-order actuator lag τ
    (MOT_TAU: the lag-compensated rotor) — (τs³ + s² + kd s + kp) e = initial-condition terms."""
    sys = signal.StateSpace([[0, 1, 0], [0, 0, 1], [-kp / tau, -kd / tau, -1 / tau]], np.zeros((3, 1)),
                            [[1, 0, 0]], [[0]])
    _, y, _ = signal.lsim(sys, np.zeros_like(t), t, X0=[e0, 0.0, -kp * e0])  # ë(0): the command acts at once
    return y


def overshoot_and_settling(t, e, e0):
    """Fractional overshoot past zero and the last time |e| > 2 % of e0."""
    over = max(0.0, -float(np.min(e * np.sign(e0)))) / abs(e0)
    outside = np.flatnonzero(np.abs(e) > 0.02 * abs(e0))
    return over, float(t[outside[-1]]) if outside.size else 0.0


@pytest.mark.parametrize(
    ("axis", "overrides"),
    [("z", {"SE3_KX_Z": 4.0, "SE3_KV_Z": 2.0}),  # ω_n = 2 rad/s, ζ = 0.5
     ("yaw", {"SE3_KR_Y": 4.0, "SE3_KW_Y": 2.0})],  # ω_n = 2 rad/s, ζ = 0.5
)
def test_linearised_hover_response_follows_the_gains(axis, overrides):
    tau = 0.03
    ov = overrides | {"MOT_TAU": tau, "MOT_LAG_COMP": 1}
    e0 = 0.2  # 0.2 m below the reference / 0.2 rad of yaw: e_R = sin(0.2) = 0.199 (linear within 0.7 %)
    t, ps, yaws = fly(ov, [0.0, 0.0, e0] if axis == "z" else [0.0, 0.0, 0.0], e0 if axis == "yaw" else 0.0, 8.0)
    e = ps[:, 2] if axis == "z" else yaws
    kp, kd = list(overrides.values())
    zeta, wn = kd / (2 * math.sqrt(kp)), math.sqrt(kp)
    ideal_over = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))  # 16.3 % with ζ = 0.5, no lag
    lin = predicted(kp, kd, tau, e0, t)
    lin_over, lin_settle = overshoot_and_settling(t, lin, e0)
    over, settle = overshoot_and_settling(t, e, e0)
    assert lin_over == pytest.approx(ideal_over, rel=0.15)  # the 30 ms lag adds a little overshoot
    # the nonlinear closed loop matches its linearisation. Measured: overshoot 17.67 % (z) / 17.60 % (yaw) against
    # 17.69 %, 2 % settling 4.008 s against 3.98 s (4/(ζω_n) = 4 s), largest deviation 6.9 mm / 6.9 mrad; bounds
    # about 1.5x those deviations
    assert over == pytest.approx(lin_over, rel=0.015), (over, lin_over)
    assert settle == pytest.approx(lin_settle, rel=0.012), (settle, lin_settle, 4 / (zeta * wn))
    np.testing.assert_allclose(e, lin, atol=0.05 * e0)  # the whole trajectory, to 5 % of the step
    if axis == "yaw":  # decoupled at hover: the position stays put
        assert np.abs(ps).max() < 4e-5  # measured 2.6e-5 m (z: the motors' ω² thrust through the yaw differential)


def test_ctrl_type_3_is_se3_with_its_preset_gains_and_4_is_refused():
    """The autopilot's CTRL_TYPE selects the kind by its index in KINDS; the host rebuilds and reloads the preset."""
    from autopilot import params as P
    from autopilot.control import gains
    from autopilot.control.host import ControllerHost

    store = P.ParamStore(P.default_table())
    host = ControllerHost(store, 0.004, None, flying=lambda: False)
    assert gains.KINDS.index("se3") == 3
    assert store.set("CTRL_TYPE", 3, P.INT32).ok
    assert host.kind == "se3" and host.controller.kind == "se3"
    assert host.gain_values()["SE3_KR_RP"] == gains.preset_values("default", "se3")["SE3_KR_RP"]
    assert store.set("CTRL_PRESET", 1, P.INT32).ok  # paper: the PID's stand-in values on SE(3)'s PD
    assert store["SE3_KR_RP"] == pytest.approx(100.0) and store["MOT_LAG_COMP"] == 0
    res = store.set("CTRL_TYPE", 4, P.INT32)
    assert not res.ok and host.kind == "se3"
