"""The in-process closed loop (real plant + real controllers): seeded, shortened case-study runs with tracking
bounds per controller, determinism, and the paper-preset finding documented in docs/paper.md."""

import dataclasses

import numpy as np
import pytest

from quadsil_common.metrics import tracking_metrics
from quadsil_lab.closed_loop import reference_rows, reference_table, run_case, wire_motor_cmd
from simulator.faults import GustEvent
from simulator.scenario import load_scenario

SHORT_S = 50.0  # the first leg and the first corner of case 2 (x forward 20 m, then up)


# Measured (seed 3, 50 s, the rotor observer starting at hover as the autopilot's airborne takeover does, the
# default presets of tuned_default.json): RMS / max position error / RMS attitude error = adaptive 0.0163 m /
# 0.127 m / 2.33°, nonadaptive 0.0161 m / 0.129 m / 3.28°, pid 0.0185 m / 0.140 m / 1.91°, se3 0.0169 m /
# 0.130 m / 2.97°. The max is in the first 2 s: P_d starts at 0.5 m/s from a vehicle at rest. Bounds are 1.5x.
@pytest.mark.parametrize(
    ("kind", "rms_max_m", "max_max_m", "att_max_deg"),
    [("adaptive", 0.025, 0.19, 3.5), ("nonadaptive", 0.024, 0.19, 4.9), ("pid", 0.028, 0.21, 2.9),
     ("se3", 0.025, 0.20, 4.5)],
)
def test_default_presets_track_case2_within_bounds(kind, rms_max_m, max_max_m, att_max_deg):
    r = run_case("case2", kind, "default", "paper", duration_s=SHORT_S, seed=3)
    assert not r.diverged
    assert r.metrics.rms_pos_err_m < rms_max_m
    assert r.metrics.max_pos_err_m < max_max_m
    assert r.metrics.rms_att_err_deg < att_max_deg
    # the vehicle really went along the square: 20 m north, then climbing
    assert r.log["p"][-1][0] == pytest.approx(20.0, abs=0.5)
    assert r.log["p"][-1][2] < -4.0


# The compiled loop against the step-by-step one (Plant.advance + Controller.step): a second implementation of
# the same flight, so every logged value and every metric must be equal to the bit, for every kind, airborne and
# landed (the ground plane), with wind and payload mismatch, and through a divergence.
@pytest.mark.parametrize("kind", ["adaptive", "nonadaptive", "pid", "se3"])
@pytest.mark.parametrize("scenario", ["paper", "ground", "payload_wind"])
def test_compiled_loop_is_the_stepwise_loop_bit_for_bit(kind, scenario):
    kw = dict(duration_s=6.0, seed=11, log_every=3)
    a = run_case("case2", kind, "default", scenario, compiled=True, **kw)
    b = run_case("case2", kind, "default", scenario, compiled=False, **kw)
    assert a.log.keys() == b.log.keys()
    for key in a.log:
        np.testing.assert_array_equal(a.log[key], b.log[key], err_msg=key)
    assert a.metrics == b.metrics and a.sim_s == b.sim_s == 6.0
    assert len(a.log["p"]) == 500  # ceil(1500 steps / 3)
    assert np.ptp(a.log["p"][:, 0]) > 1.0  # it flew (case 2's first leg), not a vehicle at rest


def test_compiled_loop_diverges_where_the_stepwise_loop_does():
    """The paper's adaptive gains diverge (docs/paper.md): both loops stop at the same check, 30–80 s in."""
    kw = dict(duration_s=80.0, seed=0)
    a = run_case("case2", "adaptive", "paper", "paper", compiled=True, **kw)
    b = run_case("case2", "adaptive", "paper", "paper", compiled=False, **kw)
    assert a.diverged and b.diverged
    assert a.sim_s == b.sim_s and 30.0 < a.sim_s < 80.0
    np.testing.assert_array_equal(a.log["p"], b.log["p"])


def test_compiled_loop_applies_gusts_as_the_plant_does():
    """Gusts are the Monte Carlo's events: the compiled loop applies them from the plant's own schedule. Overlapping
    gusts, one from t = 0, one starting inside a disturbance hold period (t = 0.012 s: control step 3, 2 ms after
    a hold boundary), one ending on a hold boundary: the same flight to the bit as Plant.advance flies it."""
    sc = dataclasses.replace(load_scenario("paper"), events=(
        GustEvent(0.0, (0.5, 0.0, 0.0), 1.0),
        GustEvent(0.012, (0.0, -0.8, 0.3), 2.0),
        GustEvent(1.5, (1.2, 0.4, 0.0), 2.5),
    ))
    kw = dict(duration_s=5.0, seed=4, log_every=1)
    a = run_case("case2", "adaptive", "default", sc, compiled=True, **kw)
    b = run_case("case2", "adaptive", "default", sc, compiled=False, **kw)
    for key in a.log:
        np.testing.assert_array_equal(a.log[key], b.log[key], err_msg=key)
    assert a.metrics == b.metrics
    calm = run_case("case2", "adaptive", "default", "paper", **kw)
    assert np.abs(a.log["p"] - calm.log["p"]).max() > 1e-3  # the gusts moved the vehicle


def test_scheduled_events_take_the_stepwise_loop():
    sc = load_scenario("motor_failure")
    assert sc.events
    with pytest.raises(ValueError, match="no scheduled faults or payload"):
        run_case("case2", "adaptive", "default", sc, duration_s=1.0, compiled=True)
    r = run_case("case2", "adaptive", "default", sc, duration_s=1.0)  # default: the stepwise loop, no error
    assert r.sim_s == 1.0


def test_progress_is_reported_between_compiled_spans():
    seen = []
    run_case("case2", "pid", "default", "paper", duration_s=12.0, progress=seen.append)
    assert seen == [0.0, 1250 / 3000, 2500 / 3000]  # one call per 1250-step span (5 s at 250 Hz)


def test_same_seed_same_flight_other_seed_other_flight():
    a = run_case("case1", "adaptive", "default", "paper", duration_s=8.0, seed=7)
    b = run_case("case1", "adaptive", "default", "paper", duration_s=8.0, seed=7)
    c = run_case("case1", "adaptive", "default", "paper", duration_s=8.0, seed=8)
    np.testing.assert_array_equal(a.log["p"], b.log["p"])
    assert np.abs(a.log["p"] - c.log["p"]).max() > 1e-6


def test_paper_adaptive_gains_diverge_as_documented():
    """docs/paper.md: Section 5's adaptive gains (K1 = K2 = 0.1) diverge in a faithful simulation."""
    r = run_case("case2", "adaptive", "paper", "paper", duration_s=80.0, seed=0)
    assert r.diverged and 30.0 < r.sim_s < 80.0


def test_adaptive_absorbs_payload_and_wind_better_than_nonadaptive():
    """docs/paper.md's payload table: over case 2 (160 s, seed 0) the adaptive controller flies 0.0351 m RMS,
    0.386x the non-adaptive one's 0.0911 m, which keeps a steady offset; bound 1.5x that ratio. (Over the first
    30 s it is 0.83x: η̂ starts at 0 and takes tens of seconds to reach the payload's 2.9 m/s².)"""
    ad = run_case("case2", "adaptive", "default", "payload_wind", seed=0)
    na = run_case("case2", "nonadaptive", "default", "payload_wind", seed=0)
    assert ad.metrics.rms_pos_err_m < 0.58 * na.metrics.rms_pos_err_m


def test_reference_is_eq56():
    t = np.array([0.0, 20.0, 40.0, 60.0, 100.0, 140.0, 160.0])
    p = reference_table("case2", t)
    np.testing.assert_allclose(p[:, 0], [0, 10, 20, 20, 10, 0, 0])
    np.testing.assert_allclose(-p[:, 2], [0, 0, 0, 10, 20, 10, 0])  # altitude up
    np.testing.assert_allclose(p[:, 1], 0.0)


def test_wire_motor_cmd_is_what_the_simulator_applies():
    np.testing.assert_array_equal(wire_motor_cmd(np.array([np.nan, -0.2, 0.1, 1.7])), [0.0, 0.0, np.float32(0.1), 1.0])


def test_metrics_oracle():
    t = np.linspace(0, 1, 101)
    p_d = np.zeros((101, 3))
    p = np.zeros((101, 3))
    p[:, 0] = 0.3  # constant 0.3 m error
    p[50, 1] = 0.4  # one sample 0.5 m off
    eul = np.zeros((101, 3))
    eul_d = np.zeros((101, 3))
    eul_d[:, 2] = np.radians(359.0)  # 1 deg error across the wrap
    m = tracking_metrics(p, p_d, eul, eul_d, np.zeros((101, 3)), np.full(101, 10.0), 0.01)
    assert m.max_pos_err_m == pytest.approx(0.5)
    assert m.rms_pos_err_m == pytest.approx(np.sqrt((100 * 0.09 + 0.25) / 101))
    assert m.rms_att_err_deg == pytest.approx(1.0)
    assert m.energy_j == pytest.approx(10.1)
    assert t.size == m.samples


def test_the_adaptive_estimates_are_logged_not_zeros():
    """Figs. 8 and 13 plot η̂ and ζ̂ from the offline log: they must be the controller's estimates (they move
    under the paper's disturbances), not the zeros a wrong key gave (issue 13)."""
    r = run_case("case2", "adaptive", "default", "paper", duration_s=2.0)
    # measured (seed 0, the default preset): max |η̂| 0.198 m/s², max |ζ̂| 10.6 rad/s² over the first 2 s;
    # bounds 1/1.5 of those
    assert np.abs(r.log["eta_hat"]).max() > 0.198 / 1.5 and np.abs(r.log["zeta_hat"]).max() > 10.6 / 1.5


def test_true_lumped_terms_in_a_hover_are_what_the_autopilot_does_not_know():
    """Figs. 8/13's truth, against an analytic oracle. In a steady hover of the payload_wind vehicle (mass 1.3×,
    inertia 1.2× Table 2, wind (1.0, 0.5, 0) N) the mean acceleration is zero, so Eq. 16 gives
    η = −u = (m/m_nom − 1) g e3 + F_wind/m_nom = (1.176, 0.588, 2.943) m/s² NED, and the converged η̂ must be
    there too. ζ (Eq. 17) has zero mean in a hover (no steady torque) and its spread is the paper's torque
    disturbance seen through the true inertia, σ_τ/I."""
    sc = load_scenario("payload_wind")
    n = 40 * 250
    r = run_case("case2", "adaptive", "default", sc, duration_s=40.0, seed=3, reference=np.zeros((n, 3)))
    late = r.log["t_s"] >= 20.0  # after the adaptation (η̂ starts at 0)
    m_nom, g = 0.85, 9.81  # Table 2, the autopilot's nominal model
    oracle = np.array([1.0 / m_nom, 0.5 / m_nom, (sc.vehicle.m_kg / m_nom - 1.0) * g])
    eta = r.log["eta_true"][late]
    # measured (seed 3, the default preset): mean (1.1780, 0.5939, 2.9673), within 0.96 % of the oracle (the
    # attitude's jitter shortens the thrust's vertical part a little); bound 1.5x the 1.1 % of an earlier preset
    np.testing.assert_allclose(eta.mean(axis=0), oracle, rtol=0.017)
    # the estimate: measured mean (1.1771, 0.5909, 2.8941), within 2.5 % of the true mean; bound 1.5x
    np.testing.assert_allclose(r.log["eta_hat"][late].mean(axis=0), eta.mean(axis=0), rtol=0.038)
    zeta = r.log["zeta_true"][late]
    se = zeta.std(axis=0) / np.sqrt(len(zeta))  # the samples are ~independent (held 10 ms, logged every 20 ms)
    assert (np.abs(zeta.mean(axis=0)) < 3.0 * se).all()
    inertia = np.array([sc.vehicle.ix_kg_m2, sc.vehicle.iy_kg_m2, sc.vehicle.iz_kg_m2])
    ratio = zeta.std(axis=0) / (sc.torque_sigma_nm / inertia)
    # measured 1.13, 1.15, 0.99 (roll and pitch add the controller's reaction to the noise); bounds around them
    assert ((ratio > 0.9) & (ratio < 1.2)).all(), ratio


# ---- quadsil tune: the optimizers' budget and the held-out rule, on a stand-in cost (no flights) ----

def _bowl(target_scale):
    """A stand-in for the closed-loop cost: squared log-distance of the tuned gains from target_scale × defaults."""
    from autopilot.control import gains as G
    from quadsil_lab import tune

    def cost(kind, values, ref, seeds=(), scenarios=()):
        d = G.defaults()
        return float(sum((np.log(values[n]) - np.log(target_scale * max(d[n], 1e-3))) ** 2 for n in tune.TUNED[kind]))
    return cost


@pytest.mark.parametrize("kind", ["adaptive", "nonadaptive", "pid", "se3"])
def test_cma_spends_the_same_budget_on_every_kind_within_the_declared_ranges(kind, monkeypatch):
    from autopilot.control import gains as G
    from quadsil_lab import tune

    monkeypatch.setattr(tune, "cost_of", _bowl(3.0))
    r = tune.tune_kind_cma(kind, budget=1 + 5 * 6, ref=np.zeros((10, 3)), popsize=6, cma_seed=3, log=lambda s: None)
    assert r["evaluations"] == 31  # the start + five whole generations, the same for every kind
    assert r["cost"] < 0.8 * r["start_cost"]  # the start is 3x off in every gain: log(3)^2 per gain
    for n, v in r["values"].items():
        p = G.PARAM_BY_NAME[n]
        assert p.min <= v <= p.max
    assert r["values"]["MOT_LAG_COMP"] == 1


def test_tune_writes_a_kind_only_when_it_beats_the_shipped_preset_on_the_held_out_seeds(monkeypatch, tmp_path):
    import json

    from quadsil_lab import tune

    bowl = _bowl(3.0)
    monkeypatch.setattr(tune, "cost_of", bowl)
    # on the test seeds se3 scores as in training, pid the opposite way (its tuned values generalise worse)
    monkeypatch.setattr(tune, "held_out", lambda kind, values, ref, seeds, scenarios: bowl(kind, values, ref) * (
        1.0 if kind == "se3" else -1.0))
    out = tmp_path / "tuned.json"
    shipped = json.loads(tune.G.TUNED_FILE.read_text())
    assert tune.main(["--controllers", "pid", "se3", "--optimizer", "cma", "--evals", "31", "--rounds", "1",
                      "--popsize", "6", "--write", str(out)]) == 0
    got = json.loads(out.read_text())
    assert got["pid"] == shipped["pid"]  # not better on the test seeds: the shipped entry stays
    assert got["se3"]["optimizer"] == "cma" and got["se3"]["evaluations"] == 31
    assert got["se3"]["test_cost"] < got["se3"]["start_test_cost"]
    assert got["adaptive"] == shipped["adaptive"]  # kinds not tuned are kept


def test_tune_cost_is_the_mean_over_every_scenario_and_seed(monkeypatch):
    from quadsil_lab import tune

    flown = []

    def flight(kind, values, ref, seed, scenario="paper"):
        flown.append((scenario, seed))
        return {"paper": 1.0, "payload_wind": 3.0}[scenario] + seed / 100

    monkeypatch.setattr(tune, "flight_cost", flight)
    c = tune.cost_of("pid", {}, np.zeros((10, 3)), seeds=(1, 2), scenarios=("paper", "payload_wind"))
    assert sorted(flown) == [("paper", 1), ("paper", 2), ("payload_wind", 1), ("payload_wind", 2)]
    assert c == pytest.approx((1.01 + 1.02 + 3.01 + 3.02) / 4)
    with pytest.raises(SystemExit):  # an unknown scenario is refused before any flight
        tune.main(["--scenarios", "paper", "no_such_scenario"])


def test_tune_refuses_overlapping_train_and_test_seeds():
    from quadsil_lab import tune

    with pytest.raises(SystemExit):
        tune.main(["--train-seeds", "1", "2", "--test-seeds", "2", "3"])


def test_attitude_error_poles_closed_forms():
    """Without drag the (e, z2) errors are the paper's −K ± 1j for K1 = K2 = K; with Eq. (54)'s drag the product of
    the poles stays K1 K2 + 1 and their sum is −(K1 + K2 + d) (the matrix's determinant and trace)."""
    from quadsil_lab.paper import attitude_error_poles

    np.testing.assert_allclose(attitude_error_poles(0.1, 0.1, 0.0), [-0.1 - 1j, -0.1 + 1j], atol=1e-12)
    d = 0.1 / 8.1e-3  # a7 / I_x of Table 2 and Eq. (54)
    p = attitude_error_poles(0.1, 0.1, d)
    assert np.all(np.abs(p.imag) < 1e-12)  # real: the drag damps the 1 rad/s oscillation away
    assert np.prod(p).real == pytest.approx(0.1 * 0.1 + 1.0, rel=1e-12)
    assert np.sum(p).real == pytest.approx(-(0.2 + d), rel=1e-12)
    assert p[1].real == pytest.approx(-0.081, abs=5e-4)  # the slow pole: a 12 s time constant


def test_paper_attitude_loop_decays_at_the_predicted_slow_pole():
    """The linearisation against the real nonlinear loop: the paper's adaptive gains hold a 0.05 rad roll setpoint
    (offboard attitude, hover thrust; disturbances off), plant with drag and motors. The roll error must decay
    monotonically (no 1 rad/s oscillation, which the drag-free analysis predicts) at the slow pole's rate.
    Measured: −0.0825 1/s over t = 5–15 s against the predicted −0.0810 (1.8 % apart); bound 3 %."""
    from autopilot.control.controller import make_controller
    from autopilot.control.host import hover_rotor_rad_s
    from autopilot.control.types import Reference
    from quadsil_lab.closed_loop import measurement_of
    from quadsil_lab.paper import attitude_error_poles
    from simulator.scenario import Plant

    plant = Plant(dataclasses.replace(load_scenario("paper"), force_sigma_n=0.0, torque_sigma_nm=0.0))
    ctrl = make_controller("adaptive", preset="paper", dt_s=0.004)
    ref = Reference(np.zeros(3), 0.0, attitude=np.array([0.05, 0.0, 0.0, 0.85 * 9.81]))
    ctrl.reset(measurement_of(plant.x), ref, rotor_rad_s=np.full(4, hover_rotor_rad_s(ctrl)))
    t, err = [], []
    for k in range(int(15.0 / 0.004)):
        meas = measurement_of(plant.x)
        plant.advance(wire_motor_cmd(ctrl.step(meas, ref).motor_cmd), 0.004)
        t.append(k * 0.004)
        err.append(meas.euler_rad[0] - 0.05)
    t, err = np.array(t), np.array(err)
    late = t >= 5.0
    assert np.all(err[t >= 1.0] < 0.0)  # one sign from 1 s on: no oscillation
    slope = np.polyfit(t[late], np.log(-err[late]), 1)[0]
    slow = attitude_error_poles(0.1, 0.1, 0.1 / 8.1e-3)[1].real
    assert slope == pytest.approx(slow, rel=0.03)


def test_run_case_refuses_a_reference_or_log_rate_it_cannot_fly():
    """The compiled loop indexes the reference table without bounds checks: a wrong shape must be refused first."""
    with pytest.raises(ValueError, match=r"shape \(250, 3\) or"):
        run_case("case2", "pid", "default", "paper", duration_s=1.0, reference=np.zeros((249, 3)))
    with pytest.raises(ValueError, match="log_every"):
        run_case("case2", "pid", "default", "paper", duration_s=1.0, log_every=0)


def test_run_case_takes_a_reference_with_yaw_and_refuses_other_widths():
    n = 250
    ref = np.zeros((n, 4))
    ref[:, 3] = 0.3  # hold position, yaw 0.3 rad
    r = run_case("hover", "pid", "default", "paper", duration_s=1.0, reference=ref, log_every=1)
    np.testing.assert_allclose(r.log["euler_d"][:, 2], 0.3)  # ψ_d reached the controller as given
    with pytest.raises(ValueError, match=r"\(250, 3\) or \(250, 4\)"):
        run_case("case2", "pid", "default", "paper", duration_s=1.0, reference=np.zeros((n, 5)))


def test_case1_yaw_is_case1_with_one_constant_rate_turn():
    """ψ_d turns at π/80 rad/s, wrapped to (−π, π], crossing ±π at t = 80 s; the path is case 1's."""
    t = np.array([0.0, 40.0, 79.9, 80.1, 120.0, 159.9])
    p, psi = reference_rows("case1_yaw", t)
    np.testing.assert_array_equal(p, reference_table("case1", t))
    want = np.array([0.0, np.pi / 2, np.pi - 0.1 * np.pi / 80, -np.pi + 0.1 * np.pi / 80, -np.pi / 2,
                     -0.1 * np.pi / 80])
    np.testing.assert_allclose(psi, want, atol=1e-12)


def test_compiled_loop_flies_a_turning_yaw_as_the_stepwise_loop():
    """A second implementation again, now with ψ_d ≠ 0 and through its ±π wrap (t = 80 s): the kernel's ψ_d path."""
    kw = dict(duration_s=6.0, seed=5, log_every=3)
    t = np.arange(1500) * 0.004
    p, psi = reference_rows("case1_yaw", t)
    ref = np.c_[p, np.angle(np.exp(1j * (psi + np.pi - 0.05)))]  # starts 0.05 rad before the wrap
    for kind in ("adaptive", "se3"):
        a = run_case("case1", kind, "default", "paper", compiled=True, reference=ref, **kw)
        b = run_case("case1", kind, "default", "paper", compiled=False, reference=ref, **kw)
        for key in a.log:
            np.testing.assert_array_equal(a.log[key], b.log[key], err_msg=f"{kind} {key}")
        assert a.metrics == b.metrics


# Measured (seed 0, 160 s, the default presets as shipped in tuned_default.json): case1_yaw, adaptive: RMS attitude
# error 3.25°; heading error ψ_d − ψ after t = 5 s: mean 0.086°, max 5.63° (at the corners). Bounds 1.5x.
def test_the_adaptive_controller_follows_a_turning_yaw():
    r = run_case("case1_yaw", "adaptive", "default", "paper", seed=0)
    assert not r.diverged
    assert r.metrics.rms_att_err_deg < 4.9
    e = np.degrees(np.angle(np.exp(1j * (r.log["euler_d"][:, 2] - r.log["euler"][:, 2]))))[r.log["t_s"] > 5.0]
    assert abs(e.mean()) < 0.13  # the yaw loop's integral action leaves no lag behind a constant-rate turn
    assert np.abs(e).max() < 8.4
    # it did turn: ψ went through every quadrant
    assert set(np.floor(r.log["euler"][:, 2] / (np.pi / 2)).astype(int)) == {-2, -1, 0, 1}


def test_ideal_actuators_apply_the_commanded_thrust_and_torques():
    """Oracle: with ideal actuators (the paper's Section 4) the plant's thrust and torques (Eqs. 13–14 from the
    logged rotor speeds) are the controller's commands up to the float32 wire: relative error ≤ 2 · 2 · 2⁻²⁴
    (ω ∝ V near the operating point, T ∝ ω²; measured 4.2e-8). With the motors' lag (Eq. 12) the same flight
    misses by up to 18 % (measured), so the check can fail."""
    from simulator.model import VehicleParams

    v = VehicleParams()
    errs = {}
    for ideal in (True, False):
        r = run_case("case2", "pid", "default", "paper", duration_s=10.0, seed=0, log_every=1,
                     overrides={"MOT_LAG_COMP": 0}, ideal_actuators=ideal)  # the voltage is the steady map's
        w2 = r.log["rotor_rad_s"] ** 2
        thrust = v.b_n_s2 * w2.sum(axis=1)
        tau = np.c_[v.b_n_s2 * v.l_m * (w2[:, 3] - w2[:, 1]), v.b_n_s2 * v.l_m * (w2[:, 2] - w2[:, 0]),
                    v.d_nm_s2 * (w2[:, 1] + w2[:, 3] - w2[:, 0] - w2[:, 2])]
        errs[ideal] = np.max(np.abs(thrust - r.log["thrust_n"]) / r.log["thrust_n"])
        if ideal:
            assert errs[ideal] <= 4 * 2.0**-24
            np.testing.assert_allclose(tau, r.log["torque_nm"], rtol=0, atol=4 * 2.0**-24 * thrust.max() * v.l_m)
    assert errs[False] > 0.1
    with pytest.raises(ValueError, match="step by step"):
        run_case("case2", "pid", "default", "paper", duration_s=1.0, compiled=True, ideal_actuators=True)


def test_the_adaptive_estimate_does_not_wind_up_when_braking_from_speed():
    """Position mode's brake, offline: P_d runs at 5 m/s for 2 s, then stops at 10 m. ADP_ETA_MAX (6 m/s², 1.5x the
    Monte Carlo's heaviest plant's 0.4 g) keeps η̂ from winding up on the large error. Measured (seed 0, default
    preset): overshoot 1.53 m, 0.010 m off at t = 7 s; bounds 1.5x. With the bound at 20 m/s² η̂ reached 16.8 m/s²
    and the vehicle swung: 4.0 m overshoot, still −0.94 m off at 7 s and −1.58 m at 9 s."""
    n = 14 * 250
    t = np.arange(n) * 0.004
    ref = np.c_[np.clip(5.0 * (t - 1.0), 0.0, 10.0), np.zeros(n), np.zeros(n)]
    kw = dict(duration_s=14.0, seed=0, reference=ref)
    r = run_case("hover", "adaptive", "default", "paper", **kw)
    x, ts = r.log["p"][:, 0] - 10.0, r.log["t_s"]
    assert x.max() < 2.3
    assert abs(x[np.searchsorted(ts, 7.0)]) < 0.015
    assert np.abs(r.log["eta_hat"]).max() <= 6.0
    wound = run_case("hover", "adaptive", "default", "paper", overrides={"ADP_ETA_MAX": 20.0}, **kw)
    assert wound.log["p"][:, 0].max() - 10.0 > 3.0  # the check can fail: without the bound it does
