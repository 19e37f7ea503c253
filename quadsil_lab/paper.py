"""`quadsil paper`: the offline reproduction of the paper's two case studies, plus a payload-and-wind scenario.

Every case × controller × preset is flown in the in-process closed loop (quadsil_lab.closed_loop) with the paper's
drag and disturbances; one table is printed and written, and the paper's figures (Figs. 5–14) are drawn per preset.
A progress bar with ETA runs on stderr when it is a terminal; ``-q`` prints only the tables and the files written.
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import sys
import time
from pathlib import Path

from tqdm import tqdm

from autopilot.control import KINDS
from autopilot.trajectories import CASES
from quadsil_common.cli_logging import add_verbosity, setup_logging, show_progress
from quadsil_lab.closed_loop import run_case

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
    lines = ["case   controller   preset   rms_pos paper [m]  rms_pos payload+wind [m]  ratio"]
    for (case, sc, kind, preset), v in sorted(by.items()):
        if sc != "paper" or (case, "payload_wind", kind, preset) not in by:
            continue
        w = by[(case, "payload_wind", kind, preset)]
        if math.isinf(v) or math.isinf(w):
            lines.append(f"{case:6s} {kind:12s} {preset:8s} {'diverged' if math.isinf(v) else f'{v:.3f}':>17s}  "
                         f"{'diverged' if math.isinf(w) else f'{w:.3f}':>24s}      -")
            continue
        lines.append(f"{case:6s} {kind:12s} {preset:8s} {v:17.3f}  {w:24.3f}  {w / v:5.2f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadsil paper", description=__doc__)
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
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


if __name__ == "__main__":
    sys.exit(main())


# Evidence for the gap between the paper's gains and its claims: start from the `paper` adaptive preset and change
# one thing at a time (then all together) on case study 2.
ABLATION = (
    ("paper preset as published", {}),
    ("+ motor-lag compensation (MOT_LAG_COMP=1)", {"MOT_LAG_COMP": 1}),
    ("+ boundary layer (SMC_PHI=0.5)", {"SMC_PHI": 0.5}),
    ("+ faster filters (TD_R_ATT=400, TD_R_RATE=2000)", {"TD_R_ATT": 400.0, "TD_R_RATE": 2000.0}),
    ("+ K1=8/K2=25 (attitude loop)", {"BS_K1_RP": 8.0, "BS_K2_RP": 25.0, "BS_K1_Y": 3.0, "BS_K2_Y": 8.0}),
    ("+ K1/K2 and faster filters", {"BS_K1_RP": 8.0, "BS_K2_RP": 25.0, "BS_K1_Y": 3.0, "BS_K2_Y": 8.0,
                                    "TD_R_ATT": 400.0, "TD_R_RATE": 2000.0}),
    ("+ K1/K2, faster filters, motor-lag compensation", {"BS_K1_RP": 8.0, "BS_K2_RP": 25.0, "BS_K1_Y": 3.0,
                                                         "BS_K2_Y": 8.0, "TD_R_ATT": 400.0, "TD_R_RATE": 2000.0,
                                                         "MOT_LAG_COMP": 1}),
    ("+ K1/K2 and motor-lag compensation", {"BS_K1_RP": 8.0, "BS_K2_RP": 25.0, "BS_K1_Y": 3.0, "BS_K2_Y": 8.0,
                                            "MOT_LAG_COMP": 1}),
    ("+ all of the above", {"BS_K1_RP": 8.0, "BS_K2_RP": 25.0, "BS_K1_Y": 3.0, "BS_K2_Y": 8.0, "MOT_LAG_COMP": 1,
                            "SMC_PHI": 0.5, "TD_R_ATT": 400.0, "TD_R_RATE": 2000.0}),
)


def ablation_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadsil paper-ablation")
    ap.add_argument("--case", default="case2", choices=CASES)
    ap.add_argument("--duration", type=float, default=160.0)
    add_verbosity(ap)
    a = ap.parse_args(argv)
    setup_logging(a, "quadsil paper-ablation")
    print(f"{a.case}, adaptive controller, `paper` preset with one change at a time (scenario paper, seed 0)")
    print(f"{'variant':48s} {'rms_pos_m':>10s} {'max_pos_m':>10s} {'rms_att_deg':>11s}")
    with tqdm(ABLATION, unit="run", file=sys.stderr, disable=not show_progress(a), dynamic_ncols=True) as bar:
        for label, ov in bar:
            r = run_case(a.case, "adaptive", "paper", "paper", duration_s=a.duration, seed=0, overrides=ov)
            m = r.metrics
            tail = f"  (diverged at t = {r.sim_s:.1f} s)" if r.diverged else ""
            bar.write(f"{label:48s} {m.rms_pos_err_m:10.3f} {m.max_pos_err_m:10.3f} {m.rms_att_err_deg:11.2f}{tail}",
                      file=sys.stdout)
    return 0
