"""Scenario files: built-ins, TOML round trip, clear errors for unknown keys and bad values."""

import dataclasses

import numpy as np
import pytest

from simulator import dynamics as dyn
from simulator.model import PAPER_DRAG_A, VehicleParams
from simulator.scenario import (
    BUILTIN_DIR,
    BUILTIN_SCENARIOS,
    Plant,
    Scenario,
    initial_state,
    load_scenario,
    save_scenario,
    scenario_to_toml,
)


def test_builtin_paper_is_table2():
    s = load_scenario("paper")
    v = s.vehicle
    table2 = (0.85, 9.81, 0.24, 104e-6, 8.1e-3, 8.1e-3, 14.2e-3, 54.2e-6, 1.1e-6, 6.3e-3, 6.3e-3, 0.6)
    got = (v.m_kg, v.g_m_s2, v.l_m, v.i_r_kg_m2, v.ix_kg_m2, v.iy_kg_m2, v.iz_kg_m2, v.b_n_s2, v.d_nm_s2,
           v.k_e_v_s, v.k_m_nm_a, v.r_dc_ohm)
    assert got == table2
    assert v.drag_a == (0.06, 0.1, 0.06, 0.1, 0.06, 0.1, 0.1, 0.15, 0.1, 0.15, 0.1, 0.15) == PAPER_DRAG_A
    assert v.v_max_v == 12.0
    assert s.airborne and not s.ground_on
    assert (s.force_sigma_n, s.torque_sigma_nm, s.disturbance_hold_s) == (0.1, 0.1, 0.01)
    x0 = initial_state(s)
    np.testing.assert_array_equal(x0[13:17], v.hover_rotor_speed_rad_s())


def test_builtin_ground_and_payload_wind():
    g = load_scenario("ground")
    assert not g.airborne and g.ground_on
    x0 = initial_state(g)
    assert x0[2] == g.ground_z_ned_m and np.all(x0[13:17] == 0.0)
    pw = load_scenario("payload_wind")
    assert pw.vehicle == VehicleParams().scaled(1.3, 1.2)
    assert pw.vehicle.m_kg == pytest.approx(1.105) and pw.vehicle.iz_kg_m2 == pytest.approx(14.2e-3 * 1.2)
    assert pw.vehicle.i_r_kg_m2 == 104e-6  # rotors are not the payload
    assert pw.wind_force_ned_n == (1.0, 0.5, 0.0)
    assert pw.vehicle.max_thrust_n() > 1.5 * pw.vehicle.m_kg * pw.vehicle.g_m_s2  # still flyable


@pytest.mark.parametrize("name", BUILTIN_SCENARIOS)
def test_round_trip(tmp_path, name):
    s = load_scenario(name)
    assert load_scenario(BUILTIN_DIR / f"{name}.toml") == s
    path = tmp_path / "s.toml"
    save_scenario(s, path)
    assert load_scenario(path) == s
    assert scenario_to_toml(load_scenario(path)) == path.read_text()


def test_round_trip_of_non_default_values(tmp_path):
    s = Scenario(
        name="odd \"one\"",
        description="ünïcode and \\ backslash",
        vehicle=dataclasses.replace(VehicleParams(), m_kg=1.0 / 3.0, drag_a=(0.0,) * 12),
        physics_dt_s=0.0005,
        airborne=False,
        initial_p_ned_m=(1.5, -2.25, -7.0),
        initial_psi_rad=0.1,
        ground_z_ned_m=-7.0,
        crash_speed_m_s=2.0,
        seed=123456789,
        force_sigma_n=0.0,
        torque_sigma_nm=0.05,
        disturbance_hold_s=0.02,
        wind_force_ned_n=(1e-7, 0.0, -0.3),
    )
    path = tmp_path / "s.toml"
    save_scenario(s, path)
    assert load_scenario(path) == s


@pytest.mark.parametrize(
    "text, match",
    [
        ("airbourne = true\n", "unknown key 'airbourne'"),
        ("[vehicle]\nmass_kg = 1.0\n", r"\[vehicle\]: unknown key 'mass_kg'"),
        ("[disturbance]\nsigma = 0.1\n", r"\[disturbance\]: unknown key 'sigma'"),
        ("[wind]\nx = 1\n", "unknown key 'wind'"),
        ("physics_dt_s = -0.001\n", "physics_dt_s must be > 0"),
        ("physics_dt_s = 0.0000005\n", "whole number of microseconds"),
        ("physics_dt_s = 0.003\n", "multiple"),
        ("physics_dt_s = \"fast\"\n", "physics_dt_s must be a finite number"),
        ("airborne = 1\n", "airborne must be true or false"),
        ("seed = -3\n", "seed must be an integer"),
        ("seed = 1.5\n", "seed must be an integer"),
        ("initial_p_ned_m = [0.0, 1.0]\n", "initial_p_ned_m must be 3 numbers"),
        ("[disturbance]\nforce_sigma_n = -0.1\n", "force_sigma_n must be >= 0"),
        ("[disturbance]\nwind_force_ned_n = [1, 2, \"x\"]\n", "wind_force_ned_n must be a finite number"),
        ("[vehicle]\nm_kg = 0.0\n", "m_kg must be > 0"),
        ("[vehicle]\nb_n_s2 = true\n", "b_n_s2 must be a finite number"),
        ("[vehicle]\ndrag_a = [0.1, 0.2]\n", "drag_a must be 12"),
        ("[vehicle]\nmass_factor = -1.3\n", "scale factors must be > 0"),
        ("vehicle = 3\n", r"\[vehicle\] must be a table"),
        ("name = \n", "invalid TOML"),
    ],
)
def test_bad_files_give_clear_errors(tmp_path, text, match):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as err:
        load_scenario(path)
    assert "bad.toml" in str(err.value)


def test_missing_file_names_builtins():
    with pytest.raises(ValueError, match="built-ins: paper, ground, payload_wind"):
        load_scenario("no_such_scenario")


def test_scenario_start_matches_its_description():
    s = dataclasses.replace(load_scenario("paper"), initial_p_ned_m=(3.0, 4.0, -5.0), initial_psi_rad=1.0)
    truth = Plant(s).truth()
    np.testing.assert_array_equal(truth.p_ned_m, (3.0, 4.0, -5.0))
    np.testing.assert_allclose(truth.euler_rad, (0.0, 0.0, 1.0), atol=1e-15)
    np.testing.assert_array_equal(truth.q_wxyz, dyn.quat_from_euler(0.0, 0.0, 1.0))
    assert not truth.landed
