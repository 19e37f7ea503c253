"""The Monte Carlo over model mismatch: the sampled plant, the gust process, and the statistics (in-process, fast)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from quadsil_lab import montecarlo as MC
from simulator.scenario import load_scenario

PAPER = load_scenario("paper")


def test_the_mismatch_changes_the_plant_by_the_drawn_factors():
    rng = np.random.default_rng(3)
    mm = MC.Mismatch()
    v0 = PAPER.vehicle
    w_hover = v0.hover_rotor_speed_rad_s()
    for _ in range(50):
        sc, d = MC.apply_mismatch(PAPER, mm, rng, 3.0)
        v = sc.vehicle
        assert 0.6 <= d["mass_f"] <= 1.4 and 0.7 <= d["inertia_f"] <= 1.3 and 0.5 <= d["drag_f"] <= 2.0
        assert 0.7 <= d["motor_tau_f"] <= 1.3 and 0.0 <= d["wind_n"] <= 2.0
        assert v.m_kg == pytest.approx(v0.m_kg * d["mass_f"], rel=1e-12)
        assert (v.ix_kg_m2, v.iy_kg_m2, v.iz_kg_m2) == pytest.approx(
            (v0.ix_kg_m2 * d["inertia_f"], v0.iy_kg_m2 * d["inertia_f"], v0.iz_kg_m2 * d["inertia_f"]), rel=1e-12)
        assert v.drag_a == pytest.approx([a * d["drag_f"] for a in v0.drag_a], rel=1e-12)
        # Eq. (12) linearised: tau = I_r / (K_E K_M / R + 2 d w) is linear in I_r, so tau scales by the factor
        assert v.motor_time_constant_s(w_hover) / v0.motor_time_constant_s(w_hover) == pytest.approx(
            d["motor_tau_f"], rel=1e-12)
        wind = np.asarray(sc.wind_force_ned_n)
        assert np.hypot(wind[0], wind[1]) == pytest.approx(d["wind_n"], abs=1e-12) and wind[2] == 0.0
        assert d["gust_sigma_n"] == pytest.approx(0.3 * d["wind_n"])
        assert len(sc.events) == 30  # 3 s of 0.1 s gust holds
        assert sc.seed == PAPER.seed and sc.force_sigma_n == PAPER.force_sigma_n  # the paper's noise stays on
    assert PAPER.vehicle.m_kg == 0.85  # the scenario given is not changed


def test_the_same_generator_state_gives_the_same_plant():
    a = MC.apply_mismatch(PAPER, MC.Mismatch(), np.random.default_rng(11), 1.0)
    b = MC.apply_mismatch(PAPER, MC.Mismatch(), np.random.default_rng(11), 1.0)
    assert a == b


def test_the_gust_force_has_the_first_order_dryden_statistics():
    """sigma 1 N (horizontal), 0.5 N (vertical), lag-one correlation exp(-h/tau) = exp(-0.1) = 0.9048; measured with
    this seed over 8000 holds: std within 4.7 % of sigma, correlation within 0.0088 (bounds 1.5x that)."""
    g = np.array([e.force_ned_n for e in MC.gust_events(np.random.default_rng(5), 1.0, 1.0, 0.1, 800.0)])
    assert g.shape == (8000, 3)
    assert g.std(axis=0) / np.array([1.0, 1.0, 0.5]) == pytest.approx([1, 1, 1], abs=0.07)
    rho = [np.corrcoef(g[:-1, i], g[1:, i])[0, 1] for i in range(3)]
    assert rho == pytest.approx([math.exp(-0.1)] * 3, abs=0.013)
    assert MC.gust_events(np.random.default_rng(5), 0.0, 1.0, 0.1, 10.0) == ()  # no wind, no gusts


@pytest.mark.parametrize("d, message", [
    ({"mass": [0.9]}, "mass must be [low, high]"),
    ({"drag": [0.0, 2.0]}, "drag must be [low, high]"),
    ({"wind_n": [0, float("inf")]}, "wind_n must be"),
    ({"gust_tau_s": 0}, "gust_tau_s must be"),
    ({"gust_hold_s": 0.0015}, "whole number of milliseconds"),
    ({"samples": -1}, "samples must be"),
    ({"wind": [0, 1]}, "unknown keys ['wind']"),
    ([1, 2], "must be a table"),
])
def test_a_bad_mismatch_table_is_refused(d, message):
    with pytest.raises(ValueError) as e:
        MC.Mismatch.from_dict(d)
    assert message in str(e.value)


def _rows(kind: str, values, *, diverged=(), max_pos=None, mass=1.2, wind=1.5):
    rows = []
    for k, v in enumerate(values):
        rows.append({"case": "case2", "scenario": "paper", "controller": kind, "seed": k, "sample": 0,
                     "rms_pos_m": float(v), "max_pos_m": 3 * float(v) if max_pos is None else max_pos[k],
                     "rms_att_deg": 1.0, "energy_j": 1000.0 + k, "diverged": int(k in diverged),
                     "mass_f": mass if k % 2 == 0 else 0.8, "wind_n": wind})
    return rows


def test_the_mean_ci_has_the_normal_theory_width():
    """100 draws of N(0.1, 0.02): the percentile-bootstrap 95 % CI of the mean is about 2 x 1.96 s / sqrt(n) wide
    (measured with this seed: 0.0065 against 0.0067) and holds the sample mean."""
    x = np.random.default_rng(1).normal(0.1, 0.02, 100)
    s = MC.summarize(_rows("pid", x))[0]
    est, lo, hi = s["rms_pos_m"]["mean"]
    normal = 2 * 1.96 * x.std(ddof=1) / 10
    assert est == pytest.approx(x.mean(), rel=1e-12) and lo < est < hi
    assert normal / 1.5 <= hi - lo <= normal * 1.5
    p95, lo95, hi95 = s["rms_pos_m"]["p95"]
    assert p95 == pytest.approx(np.percentile(x, 95)) and lo95 <= p95 <= hi95


def test_failures_count_divergence_and_a_large_error_with_a_wilson_interval():
    x = np.full(100, 0.1)
    maxes = [0.3] * 100
    maxes[5] = 1.2  # beyond FAIL_MAX_POS_M
    s = MC.summarize(_rows("pid", x, diverged={7, 9}, max_pos=maxes))[0]
    assert (s["n"], s["failures"]) == (100, 3)
    # Wilson 95 % interval of 3 / 100 (z = 1.96): [1.03 %, 8.45 %]
    assert s["fail_rate"] == pytest.approx((0.03, 0.0103, 0.0845), abs=5e-4)
    assert s["rms_pos_m"]["mean"] == pytest.approx((0.1, 0.1, 0.1), rel=1e-12)  # no spread: the CI is the point
    assert MC.summarize(_rows("pid", x))[0]["fail_rate"][2] == pytest.approx(0.0370, abs=5e-4)  # 0 / 100


@pytest.mark.parametrize("factor, verdict", [(0.4, "holds"), (0.5, "undecided"), (0.6, "fails")])
def test_the_paired_ratio_decides_the_claim_by_its_ci(factor, verdict):
    rng = np.random.default_rng(4)
    pid = rng.uniform(0.1, 0.2, 100)
    adaptive = factor * pid * rng.normal(1.0, 0.05, 100)
    rows = _rows("pid", pid) + _rows("adaptive", adaptive)
    p = MC.paired(rows, "adaptive")[("case2", "paper")]
    assert p["n"] == 100 and p["wins"] == 100
    est, lo, hi = p["ratio"]
    assert est == pytest.approx(adaptive.mean() / pid.mean()) and lo < est < hi
    assert p["diff"][0] == pytest.approx(adaptive.mean() - pid.mean())
    assert MC.claim_verdict(p["ratio"], p["n"]).startswith(verdict)
    assert MC.claim_verdict(p["ratio"], MC.MIN_PAIRS - 1).startswith("too few pairs")


def test_pairs_leave_out_diverged_flights_and_honour_the_subset():
    pid, ada = _rows("pid", np.full(10, 0.2), diverged={0}), _rows("adaptive", np.full(10, 0.1), diverged={1})
    p = MC.paired(pid + ada, "adaptive")[("case2", "paper")]
    assert p["n"] == 8 and p["ratio"][0] == pytest.approx(0.5)
    sub = MC.paired(pid + ada, "adaptive", where=MC.payload_wind)[("case2", "paper")]
    assert sub["n"] == 4  # even seeds are heavy (1.2) and windy (1.5 N); seed 0 diverged
    assert MC.paired(pid + _rows("adaptive", [0.1], mass=0.8), "adaptive", where=MC.payload_wind) is None
    two = MC.paired(pid + ada, "adaptive", where=lambda r: r["seed"] in (2, 3))[("case2", "paper")]
    assert two["n"] == 2 and math.isnan(two["ratio"][1])  # no CI from two pairs


def test_the_report_has_a_row_per_cell_and_the_claim_column():
    rng = np.random.default_rng(6)
    pid = rng.uniform(0.1, 0.2, 20)
    md = MC.report_md(_rows("pid", pid) + _rows("adaptive", 0.4 * pid))
    assert MC.report_md(_rows("adaptive", 0.4 * pid)[::-1] + _rows("pid", pid)[::-1]) == md  # order-free
    assert "| case2 | adaptive | 20 |" in md and "| case2 | pid | 20 |" in md
    assert "| case2 | adaptive | rms_pos_m | all | 20 |" in md and "holds (CI below 0.5)" in md
