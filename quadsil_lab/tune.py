"""`quadsil tune`: a fair tuning of every controller — same optimizer, same budget, same cost, same training flights.

The paper tuned its PID "by trial and error" and compared it with hand-picked adaptive gains. quadsil instead tunes
each controller kind (adaptive, non-adaptive, PID, geometric SE(3)) in log-gain space with one optimizer, from the
same kind of starting point (the table defaults, or ``--start default``: the shipped preset), with the same budget
of closed-loop evaluations, on a training trajectory that is neither case study: a 3D chain of straight
constant-speed legs at 0.5–1.5 m/s with climbs and descents, flown in the `paper` scenario (drag, disturbances).

Optimizers (``--optimizer``): ``nelder-mead`` (scipy's bounded Nelder–Mead, restarted ``--rounds`` times from the
best point: local) or ``cma`` (CMA-ES from the `cma` package, bounded, population ``--popsize``, seeded by
``--cma-seed``: global). Either spends ``--evals × --rounds`` evaluations per kind.

Seeds: one evaluation flies the training trajectory once per training seed (``--train-seeds``, disturbance
streams the case studies do not use) and per scenario (``--scenarios``, default ``paper``; ``paper payload_wind``
adds the heavier vehicle in wind, so the cost asks for robustness to a bias as well) and averages the costs;
the result is then scored on held-out test seeds
(``--test-seeds``) that the optimizer never saw, as are the start point and the shipped `default` preset.

Cost (lower is better): RMS position error + 0.2 · max position error + 0.1 · RMS torque [N·m] (the last term
punishes chattering); a diverged run costs 100 + the fraction of the run it did not survive.

Nothing is written unless asked: ``--write PATH`` stores the result (values, train and test costs, the command) as
JSON at PATH, merged over PATH's previous content or, for a new file, over the shipped preset (so tuning one kind
keeps the others). A kind's result replaces the preset it would supersede only if its held-out test cost is lower
than that preset's; otherwise the old entry stays and the output says so. The shipped `default` preset is the
data file autopilot/control/tuned_default.json, read by autopilot.control.gains at import; a developer updates it
from a source checkout by naming that file:

    quadsil tune --write autopilot/control/tuned_default.json

and commits it with the docs/paper.md numbers it changes. An installed package is never written into.

Output: the results and the summary table on stdout; each new best point is a progress line (hidden by ``-q``);
a progress bar with ETA per evaluation on stderr when it is a terminal (not with ``-q``).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

import cma
import numpy as np
from scipy.optimize import minimize
from tqdm import tqdm

from autopilot.control import KINDS
from autopilot.control import gains as G
from quadsil_common.cli_logging import add_verbosity, setup_logging, show_progress
from quadsil_lab.closed_loop import run_case

log = logging.getLogger(__name__)

TRAIN_SEED = 12345
TRAIN_SEEDS = (12345, 12346)
TEST_SEEDS = (31001, 31002, 31003)  # held out: never flown by the optimizer
OPTIMIZERS = ("nelder-mead", "cma")
CONTROL_RATE_HZ = 250.0
# (north, east, down) waypoints relative to the start and the speed of the leg that reaches each one
TRAIN_LEGS = (
    ((6.0, 0.0, -3.0), 1.0),
    ((6.0, 6.0, -3.0), 0.5),
    ((0.0, 8.0, -7.0), 1.5),
    ((-3.0, 2.0, -2.0), 0.8),
    ((0.0, 0.0, 0.0), 1.0),
)
TRAIN_HOLD_S = 3.0  # hover at the start and at the end
SIMPLEX_STEP = 0.5

TUNED = {
    "adaptive": ("SMC_K_XY", "SMC_K_Z", "SMC_LAM_XY", "SMC_LAM_Z", "SMC_PHI", "ADP_T_ETA", "BS_K1_RP", "BS_K2_RP",
                 "BS_T_ZETA", "TD_R_POS", "TD_R_VEL", "MOT_TAU"),
    "nonadaptive": ("SMC_K_XY", "SMC_K_Z", "SMC_LAM_XY", "SMC_LAM_Z", "SMC_PHI", "BS_K1_RP", "BS_K2_RP",
                    "TD_R_POS", "TD_R_VEL", "MOT_TAU"),
    "pid": ("PID_XY_P", "PID_XY_I", "PID_XY_D", "PID_Z_P", "PID_Z_I", "PID_Z_D", "PID_RP_P", "PID_RP_I",
            "PID_RP_D", "TD_R_POS", "TD_R_VEL", "MOT_TAU"),
    "se3": ("SE3_KX_XY", "SE3_KX_Z", "SE3_KV_XY", "SE3_KV_Z", "SE3_KR_RP", "SE3_KW_RP", "SE3_KR_Y", "SE3_KW_Y",
            "TD_R_POS", "TD_R_VEL", "MOT_TAU"),
}
assert set(TUNED) == set(KINDS)
FIXED = {"MOT_LAG_COMP": 1}  # every kind gets the same motor-lag compensation


def training_reference(rate_hz: float = CONTROL_RATE_HZ) -> np.ndarray:
    """P_d(t) of the training trajectory, one row per control step (piecewise linear, constant-speed legs)."""
    dt = 1.0 / rate_hz
    rows = [np.zeros(3)] * int(TRAIN_HOLD_S * rate_hz)
    p = np.zeros(3)
    for target, speed in TRAIN_LEGS:
        target = np.asarray(target)
        n = max(1, int(round(np.linalg.norm(target - p) / speed / dt)))
        rows.extend(p + (target - p) * (k + 1) / n for k in range(n))
        p = target
    rows.extend([p] * int(TRAIN_HOLD_S * rate_hz))
    return np.array(rows)


def flight_cost(kind: str, values: dict, ref: np.ndarray, seed: int, scenario: str = "paper") -> float:
    """The cost of one flight of the training trajectory in ``scenario`` with disturbance seed ``seed``,
    ``values`` over the `default` preset (every tuned gain is in ``values``, the preset holds no others)."""
    duration = len(ref) / CONTROL_RATE_HZ
    r = run_case("train", kind, "default", scenario, duration_s=duration, seed=seed, overrides=values,
                 reference=ref, log_every=5)
    if r.diverged:
        return 100.0 + (1.0 - r.sim_s / duration)
    m = r.metrics
    return m.rms_pos_err_m + 0.2 * m.max_pos_err_m + 0.1 * m.rms_torque_nm


def cost_of(kind: str, values: dict, ref: np.ndarray, seeds=(TRAIN_SEED,), scenarios=("paper",)) -> float:
    """The mean flight cost over ``scenarios`` × ``seeds``."""
    return float(np.mean([flight_cost(kind, values, ref, s, sc) for sc in scenarios for s in seeds]))


def _bounds(name: str) -> tuple[float, float]:
    p = G.PARAM_BY_NAME[name]
    lo = max(p.min, 1e-3)
    return math.log(lo), math.log(p.max)


def start_values(kind: str, start: str = "table") -> dict[str, float]:
    """The tuned gains' start: the gain table's defaults ('table') or the shipped `default` preset ('default')."""
    src = G.defaults() if start == "table" else G.preset_values("default", kind)
    return {n: float(src[n]) for n in TUNED[kind]}


class _Objective:
    """Log-gain vector → mean training cost; counts evaluations (``tick()`` after each) and keeps the best point."""

    def __init__(self, kind: str, ref: np.ndarray, seeds, log, tick=None, scenarios=("paper",)):
        self.kind, self.ref, self.seeds, self.log, self.tick = kind, ref, tuple(seeds), log, tick
        self.scenarios = tuple(scenarios)
        self.names = TUNED[kind]
        self.evals = 0
        self.best = {"cost": math.inf, "values": None, "x": None}

    def values(self, x) -> dict[str, float]:
        return {n: float(math.exp(v)) for n, v in zip(self.names, x, strict=True)} | FIXED

    def __call__(self, x) -> float:
        values = self.values(x)
        try:
            c = cost_of(self.kind, values, self.ref, self.seeds, self.scenarios)
        except ValueError:  # outside a gain's declared range
            c = 1e3
        self.evals += 1
        if self.tick is not None:
            self.tick()
        if c < self.best["cost"]:
            self.best.update(cost=c, values=values, x=np.array(x, dtype=float))
            self.log(f"  {self.kind:11s} eval {self.evals:4d}  cost {c:.4f}  (best)")
        return c


def tune_kind(kind: str, max_evals: int, ref: np.ndarray, rounds: int = 2, log=print, seeds=(TRAIN_SEED,),
              start: str = "table", tick=None, scenarios=("paper",)) -> dict:
    """Bounded Nelder–Mead in log-gain space, restarted ``rounds`` times from the best point (a fresh simplex
    escapes the collapsed one); ``max_evals`` closed-loop evaluations per round."""
    f = _Objective(kind, ref, seeds, log, tick, scenarios)
    x = np.array([math.log(max(v, 1e-3)) for v in start_values(kind, start).values()])
    bounds = [_bounds(n) for n in f.names]
    lo, hi = np.array([b[0] for b in bounds]), np.array([b[1] for b in bounds])
    c0 = f(x)
    for _ in range(rounds):
        x = f.best["x"]
        # initial simplex: each gain ×1.65 (0.5 in log space) — scipy's default 5 % steps barely move a log gain
        simplex = np.clip(np.vstack([x, x + SIMPLEX_STEP * np.eye(len(x))]), lo, hi)
        minimize(f, x, method="Nelder-Mead", bounds=bounds,
                 options={"maxfev": max_evals, "xatol": 1e-3, "fatol": 1e-5, "adaptive": True,
                          "initial_simplex": simplex})
    return {"cost": f.best["cost"], "start_cost": c0, "evaluations": f.evals, "values": f.best["values"]}


def tune_kind_cma(kind: str, budget: int, ref: np.ndarray, seeds=TRAIN_SEEDS, popsize: int = 8,
                  sigma0: float = SIMPLEX_STEP, cma_seed: int = 1, start: str = "table", log=print,
                  tick=None, scenarios=("paper",)) -> dict:
    """CMA-ES in log-gain space within the gains' declared ranges: at most ``budget`` evaluations (whole
    generations of ``popsize``), step size ``sigma0`` (0.5 = ×1.65 per gain), seeded by ``cma_seed``."""
    f = _Objective(kind, ref, seeds, log, tick, scenarios)
    x0 = np.array([math.log(max(v, 1e-3)) for v in start_values(kind, start).values()])
    bounds = [_bounds(n) for n in f.names]
    c0 = f(x0)
    opts = {"bounds": [[b[0] for b in bounds], [b[1] for b in bounds]], "popsize": popsize,
            "maxfevals": budget - 1, "seed": cma_seed, "verbose": -9}
    es = cma.CMAEvolutionStrategy(x0, sigma0, opts)
    while not es.stop() and f.evals + popsize <= budget:
        xs = es.ask()
        es.tell(xs, [f(x) for x in xs])
    return {"cost": f.best["cost"], "start_cost": c0, "evaluations": f.evals, "values": f.best["values"]}


def held_out(kind: str, values: dict, ref: np.ndarray, seeds=TEST_SEEDS, scenarios=("paper",)) -> float:
    """The mean cost on the held-out test seeds (in the training scenarios)."""
    return cost_of(kind, values, ref, seeds, scenarios)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadsil tune", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--controllers", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--optimizer", default="nelder-mead", choices=OPTIMIZERS)
    ap.add_argument("--evals", type=int, default=150, help="closed-loop evaluations per round (same for all)")
    ap.add_argument("--rounds", type=int, default=2, help="Nelder-Mead restarts from the best point (same for all); "
                    "cma: the budget is evals x rounds")
    ap.add_argument("--train-seeds", type=int, nargs="+", default=list(TRAIN_SEEDS))
    ap.add_argument("--test-seeds", type=int, nargs="+", default=list(TEST_SEEDS))
    ap.add_argument("--scenarios", nargs="+", default=["paper"], metavar="SCENARIO",
                    help="scenarios every evaluation flies (the cost is the mean over scenarios x seeds); e.g. "
                    "paper payload_wind tunes for the nominal vehicle and a heavier one in wind together")
    ap.add_argument("--start", choices=("table", "default"), default="table",
                    help="start point: the gain table's defaults or the shipped default preset")
    ap.add_argument("--popsize", type=int, default=8, help="cma population size")
    ap.add_argument("--sigma0", type=float, default=SIMPLEX_STEP, help="cma initial step in log-gain space")
    ap.add_argument("--cma-seed", type=int, default=1)
    ap.add_argument("--write", type=Path, default=None, metavar="PATH",
                    help="store the result as JSON at PATH (the shipped preset: autopilot/control/tuned_default.json "
                    "in a source checkout)")
    add_verbosity(ap)
    a = ap.parse_args(argv)
    setup_logging(a, "quadsil tune")
    if a.evals < 1 or a.rounds < 1 or a.popsize < 2 or not (0.0 < a.sigma0 < 10.0):
        ap.error("--evals, --rounds must be >= 1, --popsize >= 2, 0 < --sigma0 < 10")
    if set(a.train_seeds) & set(a.test_seeds):
        ap.error("training and test seeds must differ (the test set is held out)")
    from simulator.scenario import load_scenario

    for sc in a.scenarios:
        try:
            load_scenario(sc)
        except (ValueError, OSError, KeyError) as e:
            ap.error(f"--scenarios: {e}")
    ref = training_reference()
    budget = a.evals * a.rounds
    log.info(f"training trajectory: {len(ref) / CONTROL_RATE_HZ:.1f} s, {len(TRAIN_LEGS)} legs; {a.optimizer}, "
             f"{budget} evaluations per controller x {len(a.train_seeds)} training seeds {a.train_seeds} x "
             f"scenarios {a.scenarios}; "
             f"held-out test seeds {a.test_seeds}")
    base = a.write if a.write is not None and a.write.exists() else G.TUNED_FILE
    result = json.loads(base.read_text()) if base.exists() else {}
    command = ("quadsil tune" + (f" --write {a.write}" if a.write else "") + f" --optimizer {a.optimizer}"
               f" --evals {a.evals} --rounds {a.rounds} --start {a.start}"
               f" --train-seeds {' '.join(map(str, a.train_seeds))} --test-seeds {' '.join(map(str, a.test_seeds))}"
               + (f" --scenarios {' '.join(a.scenarios)}" if a.scenarios != ["paper"] else "")
               + (f" --popsize {a.popsize} --sigma0 {a.sigma0:g} --cma-seed {a.cma_seed}"
                  if a.optimizer == "cma" else ""))
    t0 = time.perf_counter()
    summary = []
    # per kind: the start point, the budget, three held-out scores (the bar's unit: one evaluation)
    per_kind = budget + 4
    bar = tqdm(total=per_kind * len(a.controllers), unit="eval", file=sys.stderr, disable=not show_progress(a),
               dynamic_ncols=True)
    tick = lambda: bar.update(1)  # noqa: E731
    product = lambda s: tqdm.write(s, file=sys.stdout)  # noqa: E731 — a line above the bar, never through it
    with bar:
        for i, kind in enumerate(a.controllers):
            bar.set_description(kind, refresh=False)
            tk = time.perf_counter()
            if a.optimizer == "cma":
                r = tune_kind_cma(kind, budget, ref, a.train_seeds, a.popsize, a.sigma0, a.cma_seed, a.start,
                                  log=log.info, tick=tick, scenarios=a.scenarios)
            else:
                r = tune_kind(kind, a.evals, ref, a.rounds, seeds=a.train_seeds, start=a.start, log=log.info,
                              tick=tick, scenarios=a.scenarios)
            bar.n = i * per_kind + budget + 1  # Nelder-Mead may end a few evaluations off its budget
            start = start_values(kind, a.start) | FIXED
            r["test_cost"] = held_out(kind, r["values"], ref, a.test_seeds, a.scenarios)
            tick()
            r["start_test_cost"] = held_out(kind, start, ref, a.test_seeds, a.scenarios)
            tick()
            incumbent_test = held_out(kind, {n: G.preset_values("default", kind)[n] for n in TUNED[kind]} | FIXED,
                                      ref, a.test_seeds, a.scenarios)
            tick()
            r.update(optimizer=a.optimizer, command=command, train_seeds=list(a.train_seeds),
                     test_seeds=list(a.test_seeds), scenarios=list(a.scenarios),
                     wall_s=round(time.perf_counter() - tk, 1))
            better = r["test_cost"] < incumbent_test
            product(f"{kind}: train {r['start_cost']:.4f} -> {r['cost']:.4f} in {r['evaluations']} evaluations; "
                    f"test {r['start_test_cost']:.4f} -> {r['test_cost']:.4f} (shipped default: "
                    f"{incumbent_test:.4f})"
                    f"{'' if better else ' - not better on the test seeds: the shipped entry stays'}")
            product("  " + ", ".join(f"{k}={v:.4g}" for k, v in r["values"].items()))
            summary.append((kind, r["start_cost"], r["cost"], r["start_test_cost"], r["test_cost"], incumbent_test))
            if better:
                result[kind] = r
    print(f"\n{'kind':11s} {'train start':>11s} {'train tuned':>11s} {'test start':>10s} {'test tuned':>10s} "
          f"{'test shipped':>12s}")
    for row in summary:
        print(f"{row[0]:11s} {row[1]:11.4f} {row[2]:11.4f} {row[3]:10.4f} {row[4]:10.4f} {row[5]:12.4f}")
    result["_about"] = {
        "command": command,
        "optimizer": "each kind's entry names its optimizer, seeds and command",
        "cost": "mean over the scenarios x seeds of rms_pos_m + 0.2 max_pos_m + 0.1 rms_torque_nm on the training "
                "trajectory",
    }
    log.info("tuning took %.0f s", time.perf_counter() - t0)
    if a.write is not None:
        a.write.write_text(json.dumps(result, indent=1, sort_keys=True) + "\n")
        print(f"wrote {a.write}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
