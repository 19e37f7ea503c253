"""`quadsil paper`: the offline reproduction of the paper's two case studies, plus a payload-and-wind scenario.

Every case × controller × preset is flown in the in-process closed loop (quadsil_lab.closed_loop) with the paper's
drag and disturbances; one table is printed and written, and the paper's figures (Figs. 5–14) are drawn per preset.
A progress bar with ETA runs on stderr when it is a terminal; ``-q`` prints only the tables and the files written.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

from autopilot.control import KINDS
from autopilot.trajectories import OFFLINE_CASES
from quadsil_common.cli_logging import add_verbosity, setup_logging, show_progress
from quadsil_lab.closed_loop import run_case
from simulator.scenario import load_scenario

log = logging.getLogger(__name__)

PRESETS = ("paper", "default")
SCENARIOS = ("paper", "payload_wind")

HEADER = ("case", "scenario", "controller", "preset", "rms_pos_m", "max_pos_m", "rms_att_deg", "rms_tau_Nm",
          "energy_kJ")


def _row(r) -> tuple:
    m = r.metrics
    if r.diverged:  # position error beyond 50 m: say when, not "inf"
        where = f"div@{r.sim_s:.0f}s"
        return (r.case, r.scenario, r.kind, r.preset, where, where, f"{m.rms_att_err_deg:.3f}",
                f"{m.rms_torque_nm:.4f}", f"{m.energy_j / 1e3:.2f}")
    return (r.case, r.scenario, r.kind, r.preset, f"{m.rms_pos_err_m:.3f}", f"{m.max_pos_err_m:.3f}",
            f"{m.rms_att_err_deg:.3f}", f"{m.rms_torque_nm:.4f}", f"{m.energy_j / 1e3:.2f}")


def format_table(rows: list[tuple]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(HEADER, *rows, strict=False)]
    line = lambda cells: "  ".join(str(c).rjust(w) if i >= 4 else str(c).ljust(w)  # noqa: E731
                                   for i, (c, w) in enumerate(zip(cells, widths, strict=True)))
    return "\n".join([line(HEADER), line(["-" * w for w in widths])] + [line(r) for r in rows])


def degradation_table(results) -> str:
    """How much each controller's RMS position error grows from the paper scenario to payload + wind."""
    by = {(r.case, r.scenario, r.kind, r.preset): r.metrics.rms_pos_err_m for r in results}
    cw = max([4] + [len(r.case) for r in results])  # case1_yaw is wider than case1
    lines = [f"{'case':{cw}s} controller   preset   rms_pos paper [m]  rms_pos payload+wind [m]  ratio"]
    for (case, sc, kind, preset), v in sorted(by.items()):
        if sc != "paper" or (case, "payload_wind", kind, preset) not in by:
            continue
        w = by[(case, "payload_wind", kind, preset)]
        if math.isinf(v) or math.isinf(w):
            lines.append(f"{case:{cw}s} {kind:12s} {preset:8s} {'diverged' if math.isinf(v) else f'{v:.3f}':>17s}  "
                         f"{'diverged' if math.isinf(w) else f'{w:.3f}':>24s}      -")
            continue
        lines.append(f"{case:{cw}s} {kind:12s} {preset:8s} {v:17.3f}  {w:24.3f}  {w / v:5.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadsil paper", description=__doc__)
    ap.add_argument("--cases", nargs="+", default=list(OFFLINE_CASES), choices=OFFLINE_CASES)
    ap.add_argument("--controllers", nargs="+", default=list(KINDS), choices=KINDS)
    ap.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    ap.add_argument("--scenarios", nargs="+", default=list(SCENARIOS))
    ap.add_argument("--duration", type=float, default=160.0, help="simulated seconds per run (paper: 160)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("out/paper"))
    ap.add_argument("--no-figures", action="store_true")
    add_verbosity(ap)
    a = ap.parse_args(argv)
    setup_logging(a, "quadsil paper")

    combos = [(c, s, k, p) for c in a.cases for s in a.scenarios for p in a.presets for k in a.controllers]
    results = []
    t0 = time.perf_counter()
    # the bar counts runs, advanced by each run's simulated fraction, so its ETA moves within a run too
    with tqdm(total=len(combos), unit="run", file=sys.stderr, disable=not show_progress(a), dynamic_ncols=True,
              bar_format="{l_bar}{bar}| {n:.1f}/{total_fmt} runs [{elapsed}<{remaining}]") as bar:
        for i, (case, sc, kind, preset) in enumerate(combos, 1):
            label = f"[{i:2d}/{len(combos)}] {case} {sc:12s} {kind:11s} {preset:7s}"
            bar.set_description(f"{case} {sc} {kind} {preset}", refresh=False)
            done = [0.0]  # the fraction of this run already counted

            def progress(f, done=done):
                bar.update(f - done[0])
                done[0] = f

            r = run_case(case, kind, preset, sc, duration_s=a.duration, seed=a.seed, progress=progress)
            bar.update(1.0 - done[0])
            results.append(r)
            status = "DIVERGED" if r.diverged else f"rms {r.metrics.rms_pos_err_m:.3f} m"
            log.info("%s done in %5.2f s (%5.0fx real time), %s", label, r.wall_s, r.sim_s / r.wall_s, status)

    rows = [_row(r) for r in results]
    table = format_table(rows)
    deg = degradation_table(results)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "table.txt").write_text(table + "\n\n" + deg + "\n")
    with open(a.out / "table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HEADER)
        w.writerows(rows)
    print()
    print(table)
    print()
    print(deg)
    if not a.no_figures:
        from quadsil_common.figures import paper_figures

        n = 0
        for case in a.cases:
            for sc in a.scenarios:
                for preset in a.presets:
                    group = [r for r in results if (r.case, r.scenario, r.preset) == (case, sc, preset)]
                    if group:
                        n += len(paper_figures(group, a.out, f"{preset}_{sc}"))
        print(f"\n{n} figures written to {a.out}/")
    log.info("total %.1f s", time.perf_counter() - t0)
    return 0




# Evidence for the gap between the paper's gains and its claims: start from the `paper` adaptive preset and change
# one thing at a time (then all together) on case study 2. A row is (label, parameter overrides, scenario
# changes[, run_case options]); the last rows separate the paper's assumptions from quadsil's additions: the
# disturbance (off, or its hold period, which the paper does not give and which scales the noise's low-frequency
# power), a fast ζ̂, and ideal actuators (T and τ applied as commanded, the paper's Section 4: no motor lag).
_BS = {"BS_K1_RP": 8.0, "BS_K2_RP": 25.0, "BS_K1_Y": 3.0, "BS_K2_Y": 8.0}
_TD = {"TD_R_ATT": 400.0, "TD_R_RATE": 2000.0}
ABLATION = (
    ("paper preset as published", {}, {}),
    ("+ motor-lag compensation (MOT_LAG_COMP=1)", {"MOT_LAG_COMP": 1}, {}),
    ("+ boundary layer (SMC_PHI=0.5)", {"SMC_PHI": 0.5}, {}),
    ("+ faster filters (TD_R_ATT=400, TD_R_RATE=2000)", _TD, {}),
    ("+ K1=8/K2=25 (attitude loop)", _BS, {}),
    ("+ K1/K2 and faster filters", {**_BS, **_TD}, {}),
    ("+ K1/K2, faster filters, motor-lag compensation", {**_BS, **_TD, "MOT_LAG_COMP": 1}, {}),
    ("+ K1/K2 and motor-lag compensation", {**_BS, "MOT_LAG_COMP": 1}, {}),
    ("+ all of the above", {**_BS, **_TD, "MOT_LAG_COMP": 1, "SMC_PHI": 0.5}, {}),
    ("+ T_zeta = 1 (BS_T_ZETA, 100x the paper's)", {"BS_T_ZETA": 1.0}, {}),
    ("no disturbance (d_t = d_r = 0)", {}, {"force_sigma_n": 0.0, "torque_sigma_nm": 0.0}),
    ("disturbance held 1 ms (quadsil: 10 ms)", {}, {"disturbance_hold_s": 0.001}),
    ("disturbance held 50 ms", {}, {"disturbance_hold_s": 0.05}),
    ("ideal actuators (no motor lag)", {}, {}, {"ideal_actuators": True}),
    ("ideal actuators, no disturbance", {}, {"force_sigma_n": 0.0, "torque_sigma_nm": 0.0},
     {"ideal_actuators": True}),
)


def attitude_error_poles(k1: float, k2: float, drag_over_inertia: float) -> np.ndarray:
    """Eigenvalues of the backstepping attitude errors (e, z2) of one axis, linearised at hover (W ≈ I, Θ_d
    constant, the command filter settled so α = 0 and Ω_c = Ω_d = −K1 e, ζ̂ frozen: T_ζ is 0.01).

    Eqs. (33)–(48) give ė = −K1 e + z2 and ż2 = −e − K2 z2 + ζ. The paper treats ζ as an unknown to be estimated;
    the rotational drag of Eq. (54) is in it, ζ ⊃ −(a7/I_x) Ω with Ω = z2 + Ω_c = z2 − K1 e, so
    ż2 = (−1 + d K1) e − (K2 + d) z2 with d = a7/I_x. Without drag (d = 0): −K ± 1j for K1 = K2 = K."""
    d = float(drag_over_inertia)
    a = np.array([[-k1, 1.0], [-1.0 + d * k1, -(k2 + d)]])
    return np.sort_complex(np.linalg.eigvals(a))


def ablation_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadsil paper-ablation")
    ap.add_argument("--case", default="case2", choices=OFFLINE_CASES)
    ap.add_argument("--duration", type=float, default=160.0)
    ap.add_argument("--seeds", type=int, default=5, help="disturbance seeds 0..N-1 per row (default 5)")
    add_verbosity(ap)
    a = ap.parse_args(argv)
    setup_logging(a, "quadsil paper-ablation")
    if a.seeds < 1 or not (math.isfinite(a.duration) and a.duration > 0):
        print("quadsil paper-ablation: --seeds must be >= 1 and --duration > 0", file=sys.stderr)
        return 2
    from simulator.model import VehicleParams

    v = VehicleParams()
    d = v.drag_a[6] / v.ix_kg_m2  # a7 / I_x (Eq. 54, roll)
    print(f"attitude error poles, paper gains K1 = K2 = 0.1 (roll, linearised at hover): with Eq. (54)'s drag "
          f"a7/I_x = {d:.2f} 1/s: {_poles(attitude_error_poles(0.1, 0.1, d))}; without: "
          f"{_poles(attitude_error_poles(0.1, 0.1, 0.0))}")
    print(f"{a.case}, adaptive controller, `paper` preset with one change at a time (scenario paper, seeds "
          f"0..{a.seeds - 1}; means over the flights that did not diverge)")
    print(f"{'variant':48s} {'diverged':>12s} {'rms_pos_m':>10s} {'max_pos_m':>10s} {'rms_att_deg':>11s}")
    base = load_scenario("paper")
    with tqdm(ABLATION, unit="row", file=sys.stderr, disable=not show_progress(a), dynamic_ncols=True) as bar:
        for label, ov, changes, *opts in bar:
            sc = dataclasses.replace(base, **changes) if changes else base
            kw = opts[0] if opts else {}
            runs = [run_case(a.case, "adaptive", "paper", sc, duration_s=a.duration, seed=k, overrides=ov, **kw)
                    for k in range(a.seeds)]
            div = [r for r in runs if r.diverged]
            ok = [r.metrics for r in runs if not r.diverged]
            when = f" (t~{np.mean([r.sim_s for r in div]):.0f} s)" if div else ""
            cols = (f"{np.mean([m.rms_pos_err_m for m in ok]):10.3f} {np.mean([m.max_pos_err_m for m in ok]):10.3f} "
                    f"{np.mean([m.rms_att_err_deg for m in ok]):11.2f}") if ok else f"{'-':>10s} {'-':>10s} {'-':>11s}"
            bar.write(f"{label:48s} {f'{len(div)}/{len(runs)}{when}':>12s} {cols}", file=sys.stdout)
    return 0


def _poles(p: np.ndarray) -> str:
    return ", ".join(f"{z.real:.3f}" if abs(z.imag) < 1e-12 else f"{z.real:.3f}{z.imag:+.3f}j" for z in p)


if __name__ == "__main__":
    sys.exit(main())
