"""Controller: hover equilibrium for every kind, purity, parameters, closed loop on an independent plant."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from autopilot.control import Controller, Reference, gains, make_controller, make_gains, measurement
from autopilot.control.controller import OUT_LAYOUT, S_SIZE, control_step, initial_state
from autopilot.control.nominal import NominalModel

NOM = NominalModel()
KINDS = gains.KINDS  # every kind, the geometric SE(3) one included
HOVER_CMD = NOM.hover_voltage_v / NOM.v_max_v


def hover_meas(p=(1.0, -2.0, -5.0), psi=0.3):
    return measurement(np.array(p), np.zeros(3), np.array([0.0, 0.0, psi]), np.zeros(3))


@pytest.mark.parametrize("preset", ["default", "paper"])
@pytest.mark.parametrize("kind", KINDS)
def test_hover_equilibrium(kind, preset):
    c = make_controller(kind, preset)
    meas = hover_meas()
    ref = Reference(meas.p_ned_m.copy(), 0.3)
    c.reset(meas, ref, rotor_rad_s=NOM.hover_omega_rad_s)
    for _ in range(3):
        cmd = c.step(meas, ref)
        assert cmd.thrust_n == pytest.approx(NOM.mass_kg * NOM.g_m_s2, rel=1e-9)
        np.testing.assert_allclose(cmd.torque_nm, 0.0, atol=1e-9)
        np.testing.assert_allclose(cmd.motor_cmd, HOVER_CMD, rtol=1e-9)
        np.testing.assert_allclose(cmd.euler_d_rad, [0.0, 0.0, 0.3], atol=1e-12)
    it = c.internals()
    np.testing.assert_allclose(it["omega_want_rad_s"], NOM.hover_omega_rad_s, rtol=1e-9)
    assert not it["saturated"] and not it["tilt_limited"]


def test_naive_motor_command_at_hover_needs_no_observer_state():
    c = make_controller("adaptive", "paper")  # MOT_LAG_COMP = 0
    meas = hover_meas()
    c.reset(meas, Reference(meas.p_ned_m, 0.3))  # observer at rest: irrelevant for the naive command
    np.testing.assert_allclose(c.step(meas, Reference(meas.p_ned_m, 0.3)).motor_cmd, HOVER_CMD, rtol=1e-9)


def test_lag_compensation_spins_up_from_rest():
    c = make_controller("adaptive")
    meas = hover_meas()
    c.reset(meas, Reference(meas.p_ned_m, 0.3))
    cmd = c.step(meas, Reference(meas.p_ned_m, 0.3))
    np.testing.assert_allclose(cmd.motor_cmd, 1.0)  # observer says the rotors are stopped: full voltage


@pytest.mark.parametrize("kind", KINDS)
def test_control_step_is_pure_and_matches_controller(kind):
    c = make_controller(kind)
    meas = measurement([0.1, 0.2, -1.0], [0.3, -0.1, 0.2], [0.05, -0.02, 1.0], [0.1, 0.2, -0.3])
    ref = Reference(np.array([1.0, 0.0, -2.0]), 0.8)
    st = initial_state(NOM.hover_omega_rad_s)
    st_copy = st.copy()
    g, nom = c.gains.vec, NOM.as_array()
    args = (*meas, ref.p_ned_m, ref.psi_rad, 0.004)
    out1, st1 = control_step(c._code, g, nom, st, *args)
    out2, st2 = control_step(c._code, g, nom, st, *args)
    np.testing.assert_array_equal(st, st_copy)  # input state untouched
    np.testing.assert_array_equal(out1, out2)  # deterministic
    np.testing.assert_array_equal(st1, st2)
    assert st1.shape == (S_SIZE,)
    c.reset(meas, ref, rotor_rad_s=NOM.hover_omega_rad_s)
    cmd = c.step(meas, ref)
    np.testing.assert_array_equal(c.state, st1)
    a, n = OUT_LAYOUT["motor_cmd"]
    np.testing.assert_array_equal(cmd.motor_cmd, out1[a:a + n])


def test_internals_for_telemetry():
    c = make_controller("adaptive")
    assert c.internals() == {}
    meas = hover_meas()
    c.reset(meas, Reference(meas.p_ned_m, 0.3), rotor_rad_s=NOM.hover_omega_rad_s)
    c.step(meas, Reference(meas.p_ned_m + np.array([1.0, 0.0, 0.0]), 0.3))
    it = c.internals()
    for key in ("p_d_ned_m", "pd_dot_ned_m_s", "pd_ddot_ned_m_s2", "euler_d_rad", "omega_d_rad_s",
                "omega_c_rad_s", "s_m_s", "z1_rad", "z2_rad_s", "e_rad", "alpha_rad", "eta_hat_m_s2",
                "zeta_hat_rad_s2", "u_m_s2", "thrust_n", "torque_nm", "omega_want_rad_s", "motor_cmd"):
        assert key in it
    assert it["s_m_s"][0] < 0  # behind the reference: P̃ < 0 ⇒ s = λP̃ < 0
    assert it["u_m_s2"][0] > 0  # accelerate north
    assert it["euler_d_rad"][1] < 0  # by pitching nose down
    pid = make_controller("pid")
    pid.reset(meas, Reference(meas.p_ned_m, 0.3))
    pid.step(meas, Reference(meas.p_ned_m, 0.3))
    assert {"i_pos_m_s2", "i_att_rad_s2", "omega_ref_rad_s"} <= set(pid.internals())
    assert "s_m_s" not in pid.internals()
    se3 = make_controller("se3")
    se3.reset(meas, Reference(meas.p_ned_m, 0.3), rotor_rad_s=NOM.hover_omega_rad_s)
    se3.step(measurement(meas.p_ned_m, np.zeros(3), [0.0, 0.0, 0.4], np.zeros(3)), Reference(meas.p_ned_m, 0.3))
    it = se3.internals()
    assert {"e_r", "omega_c_rad_s", "omega_c_dot_rad_s2", "omega_ref_rad_s"} <= set(it)
    assert "eta_hat_m_s2" not in it and "s_m_s" not in it  # no estimates to show
    # Eq. (10) for a pure yaw error of 0.1 rad about e3: e_R = sin(0.1) e3; Eq. (11) at rest: e_Ω = 0
    np.testing.assert_allclose(it["e_r"], [0.0, 0.0, math.sin(0.1)], atol=1e-12)
    np.testing.assert_allclose(it["z2_rad_s"], 0.0, atol=1e-12)


def test_yaw_error_takes_the_short_way():
    c = make_controller("adaptive")
    meas = measurement(np.zeros(3), np.zeros(3), [0.0, 0.0, -math.pi + 0.01], np.zeros(3))
    ref = Reference(np.zeros(3), math.pi - 0.01)
    c.reset(meas, ref, rotor_rad_s=NOM.hover_omega_rad_s)
    cmd = c.step(meas, ref)
    assert c.internals()["z1_rad"][2] == pytest.approx(0.02)
    assert cmd.torque_nm[2] < 0


# ---- parameters ----

def test_gain_table_is_well_formed():
    names = [p.name for p in gains.PARAMS]
    assert len(names) == len(set(names))
    for p in gains.PARAMS:
        assert len(p.name) <= 16 and p.name.upper() == p.name
        assert p.unit is not None and p.meaning
        assert p.min <= p.default <= p.max


def test_paper_presets_are_section_5():
    a = gains.preset_values("paper", "adaptive")
    assert (a["SMC_K_XY"], a["SMC_K_Z"], a["SMC_LAM_XY"], a["SMC_LAM_Z"]) == (1, 1, 2, 2)
    assert (a["BS_K1_RP"], a["BS_K1_Y"], a["BS_K2_RP"], a["BS_K2_Y"]) == (0.1, 0.1, 0.1, 0.1)
    assert a["TD_R_POS"] == a["TD_R_VEL"] == a["TD_R_ATT"] == a["TD_R_RATE"] == 30
    assert a["ADP_T_ETA"] == a["BS_T_ZETA"] == 0.01
    assert a["SMC_PHI"] == 0 and a["MOT_LAG_COMP"] == 0
    n = gains.preset_values("paper", "nonadaptive")
    assert (n["SMC_K_XY"], n["SMC_K_Z"]) == (3, 3)
    assert (n["BS_K1_RP"], n["BS_K2_RP"], n["BS_K1_Y"], n["BS_K2_Y"]) == (1.5, 1.5, 1.5, 1.5)
    assert n["SMC_LAM_XY"] == 2 and n["TD_R_RATE"] == 30


def test_gain_validation():
    with pytest.raises(ValueError, match="unknown gain"):
        make_gains("adaptive", overrides={"SMC_NOPE": 1.0})
    with pytest.raises(ValueError, match="outside"):
        make_gains("adaptive", overrides={"SMC_K_XY": -1.0})
    with pytest.raises(ValueError, match="not finite"):
        make_gains("adaptive", overrides={"BS_K1_RP": float("nan")})
    with pytest.raises(ValueError, match="integer"):
        make_gains("adaptive", overrides={"MOT_LAG_COMP": 0.5})
    with pytest.raises(ValueError, match="unknown preset"):
        make_gains("adaptive", preset="fast")
    with pytest.raises(ValueError, match="unknown controller kind"):
        make_controller("lqr")


def test_overrides_and_params_reach_the_kernel():
    g = make_gains("adaptive", "paper", {"BS_K2_RP": 4.0})
    assert g["BS_K2_RP"] == 4.0 and g["BS_K1_RP"] == 0.1
    c = Controller("adaptive", g, NOM, 0.004)
    meas = measurement(np.zeros(3), np.zeros(3), np.zeros(3), [0.2, 0.0, 0.0])  # rolling right
    ref = Reference(np.zeros(3), 0.0)
    c.reset(meas, ref, rotor_rad_s=NOM.hover_omega_rad_s)
    t1 = c.step(meas, ref).torque_nm[0]
    c.set_params({"BS_K2_RP": 8.0})  # e.g. a PARAM_SET
    c.reset(meas, ref, rotor_rad_s=NOM.hover_omega_rad_s)
    t2 = c.step(meas, ref).torque_nm[0]
    assert t1 < 0 and t2 < 0  # damps the roll rate
    assert t2 / t1 == pytest.approx(2.0, rel=0.02)  # τ1 ≈ −I K2 z2 dominates: doubles with K2


# ---- closed loop on an independent plant (rotation matrix, rotor geometry, Eq. 12 motors, drag) ----

POS = np.array([[-NOM.arm_m, 0, 0], [0, NOM.arm_m, 0], [NOM.arm_m, 0, 0], [0, -NOM.arm_m, 0]])
YAW_REACTION = np.array([-1.0, 1.0, -1.0, 1.0])
INERTIA = NOM.inertia_kg_m2
A_T = np.array([0.06, 0.1])
A_R = np.array([0.1, 0.15])


def skew(w):
    return np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])


def plant_deriv(x, volts, mass_kg):
    v, rot, om, w = x[3:6], x[6:15].reshape(3, 3), x[15:18], x[18:22]
    f = NOM.b_n_s2 * w**2
    torque = np.cross(POS, np.outer(-f, [0.0, 0.0, 1.0])).sum(axis=0)  # Σ r_i × (−f_i e3)
    torque[2] += NOM.d_nm_s2 * (YAW_REACTION * w**2).sum()
    gyro = NOM.rotor_inertia_kg_m2 * np.cross(om, [0.0, 0.0, 1.0]) * (w[0] - w[1] + w[2] - w[3])
    drag_t = -(A_T[0] + A_T[1] * np.abs(v)) * v
    drag_r = -(A_R[0] + A_R[1] * np.abs(om)) * om
    acc = np.array([0.0, 0.0, NOM.g_m_s2]) + (rot @ np.array([0.0, 0.0, -f.sum()]) + drag_t) / mass_kg
    om_dot = (-np.cross(om, INERTIA * om) - gyro + torque + drag_r) / INERTIA
    i_r, r_dc, k_e, k_m = NOM.rotor_inertia_kg_m2, NOM.r_dc_ohm, NOM.k_e_v_s, NOM.k_m_v_s
    w_dot = -(k_e * k_m) / (r_dc * i_r) * w - NOM.d_nm_s2 / i_r * w**2 + k_m / (r_dc * i_r) * volts
    return np.concatenate([v, acc, (rot @ skew(om)).ravel(), om_dot, w_dot])


def euler_zyx(rot):
    """(φ, θ, ψ) of R = Rz(ψ) Ry(θ) Rx(φ)."""
    return np.array([math.atan2(rot[2, 1], rot[2, 2]), -math.asin(max(-1.0, min(1.0, rot[2, 0]))),
                     math.atan2(rot[1, 0], rot[0, 0])])


def closed_loop(kind, p_d, psi_d, t_end=8.0, dt=0.004, mass_kg=NOM.mass_kg):
    """The controller flies the plant (RK4 over each control period, motor command held)."""
    c = make_controller(kind, "default", dt_s=dt)
    x = np.zeros(22)
    x[6:15] = np.eye(3).ravel()
    x[18:22] = NOM.hover_omega_rad_s
    c.reset(rotor_rad_s=NOM.hover_omega_rad_s)
    ref = Reference(np.asarray(p_d, dtype=float), psi_d)
    for _ in range(int(round(t_end / dt))):
        meas = measurement(x[0:3], x[3:6], euler_zyx(x[6:15].reshape(3, 3)), x[15:18])
        volts = c.step(meas, ref).motor_cmd * NOM.v_max_v
        k1 = plant_deriv(x, volts, mass_kg)
        k2 = plant_deriv(x + 0.5 * dt * k1, volts, mass_kg)
        k3 = plant_deriv(x + 0.5 * dt * k2, volts, mass_kg)
        k4 = plant_deriv(x + dt * k3, volts, mass_kg)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    rot = x[6:15].reshape(3, 3)
    assert np.abs(rot @ rot.T - np.eye(3)).max() < 1e-6  # the plant's integration stayed on SO(3)
    return x[0:3], x[3:6], euler_zyx(rot)[2], c


def test_euler_extraction_matches_scipy():
    e = np.array([0.3, -0.2, 2.5])
    rot = Rotation.from_euler("ZYX", e[::-1]).as_matrix()
    np.testing.assert_allclose(euler_zyx(rot), e, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
def test_closed_loop_step_north_up_and_yaw(kind):
    p_d = np.array([1.0, -0.5, -1.0])  # 1 m north, 0.5 m west, 1 m up
    p, v, psi, c = closed_loop(kind, p_d, 0.5, t_end=12.0)
    assert np.abs(p - p_d).max() < 0.05
    assert np.abs(v).max() < 0.05
    assert abs(psi - 0.5) < 0.02


def test_closed_loop_adaptation_absorbs_a_heavier_vehicle():
    """Measured (the default presets, 20 s of hover, 20 % more mass than the autopilot believes): the adaptive
    controller sags 0.0079 m (0.0226 m at 12 s: η̂ still converging), its η̂_z is 1.818 m/s², 7.3 % short of the
    0.2 g it estimates; the non-adaptive one keeps a 0.0498 m sag. Bounds 1.5x."""
    p_d = np.zeros(3)
    heavy = 1.2 * NOM.mass_kg
    p_a, _, _, c = closed_loop("adaptive", p_d, 0.0, t_end=20.0, mass_kg=heavy)
    p_n, _, _, _ = closed_loop("nonadaptive", p_d, 0.0, t_end=20.0, mass_kg=heavy)
    assert abs(p_a[2]) < 0.012
    assert p_n[2] > 0.033  # sags below the reference (NED z down)
    # hover needs u_z = g (1 − m/m_nominal), so η_z = −u_z = 0.2 g (Eq. 16)
    assert c.internals()["eta_hat_m_s2"][2] == pytest.approx(0.2 * NOM.g_m_s2, rel=0.11)


def test_yaw_reference_crossing_pi_does_not_kick_the_filter():
    c = make_controller("adaptive")
    rate = 0.5  # rad/s
    psi0 = math.pi - 0.2
    meas = measurement(np.zeros(3), np.zeros(3), [0.0, 0.0, psi0], [0.0, 0.0, rate])
    c.reset(meas, Reference(np.zeros(3), psi0), rotor_rad_s=NOM.hover_omega_rad_s)
    yaw_rates = []
    for k in range(300):  # 1.2 s: ψ_d goes through +π and comes back as −π + …
        psi_d = (psi0 + rate * k * 0.004 + math.pi) % (2 * math.pi) - math.pi
        c.step(meas, Reference(np.zeros(3), psi_d))
        yaw_rates.append(c.internals()["euler_d_dot_rad_s"][2])
    assert np.abs(np.array(yaw_rates[100:]) - rate).max() < 1e-6  # Θ̇_d stays the ramp's slope


@pytest.mark.parametrize("kind", ["adaptive", "nonadaptive", "pid", "se3"])
def test_internals_are_the_output_row_named(kind):
    """internals() against the output row read slot by slot through OUT_LAYOUT (the per-key numpy reading it
    replaced): every slot of the kind under its telemetry name, the same numbers, vectors as lists."""
    renames = {"pid": {"eta_hat_m_s2": "i_pos_m_s2", "zeta_hat_rad_s2": "i_att_rad_s2",
                       "omega_d_rad_s": "omega_ref_rad_s"},
               "se3": {"e_rad": "e_r", "omega_d_rad_s": "omega_ref_rad_s"}}.get(kind, {})
    smc_bs = {"s_m_s", "eta_hat_m_s2", "omega_d_rad_s", "omega_c_rad_s", "omega_c_dot_rad_s2", "alpha_rad", "e_rad",
              "zeta_hat_rad_s2"}
    slots = {"pid": set(), "se3": {"omega_c_rad_s", "omega_c_dot_rad_s2"}}.get(kind, smc_bs)
    c = make_controller(kind)
    meas = hover_meas()
    c.reset(meas, Reference(meas.p_ned_m, 0.3), rotor_rad_s=NOM.hover_omega_rad_s)
    for k in range(5):
        c.step(measurement(meas.p_ned_m + [0.1 * k, 0.0, 0.0], [0.2, 0.0, 0.0], [0.01 * k, 0.0, 0.3], np.zeros(3)),
               Reference(meas.p_ned_m + np.array([1.0, -0.5, 0.2]), 0.5))
    it = c.internals()
    out = c._out
    common = {"p_d_ned_m", "pd_dot_ned_m_s", "pd_ddot_ned_m_s2", "p_err_ned_m", "u_m_s2", "u_applied_m_s2", "thrust_n",
              "euler_d_rad", "euler_d_dot_rad_s", "z1_rad", "z2_rad_s", "torque_nm", "thrust_alloc_n",
              "torque_alloc_nm", "omega_want_rad_s", "omega_hat_rad_s", "voltage_v", "motor_cmd", "tilt_limited",
              "saturated"}
    want = {}
    for key in sorted(common | slots | set(renames)):
        a, n = OUT_LAYOUT[key]
        want[renames.get(key, key)] = float(out[a]) if n == 1 else list(out[a:a + n])
        if key in renames and key in common | slots:
            want[key] = float(out[a]) if n == 1 else list(out[a:a + n])
    want["tilt_limited"], want["saturated"] = bool(want["tilt_limited"]), bool(want["saturated"])
    assert it == want
    assert all(type(v) in (float, bool, list) for v in it.values())
