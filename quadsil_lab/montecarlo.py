"""Monte Carlo over model mismatch: every controller flies the same sampled plants; statistics with bootstrap CIs.

The mismatch is the true plant differing from the controller's nominal model (the controller keeps its gains and
its nominal Table 2 model; only the simulator's vehicle and wind change). Per flight, from the job's own Generator
(quadsil_lab.campaign.plant_streams: keyed by root seed, scenario, seed and sample, not by controller):

- mass × U(0.6, 1.4) and the three inertias × U(0.7, 1.3) (VehicleParams.scaled);
- the drag coefficients a1..a12 of Eqs. (53)–(54) × a log-uniform factor in [0.5, 2];
- the motor time constant × U(0.7, 1.3): Eq. (12) linearised has τ = I_r / (K_E K_M / R + 2 d ω), linear in the
  rotor inertia I_r, so I_r is scaled (the rotors' gyroscopic term scales with it);
- a mean wind force of U(0, 2) N in a uniformly drawn horizontal direction, plus gusts: the simulator has no Dryden
  filter, so the gust force is the first-order Gauss–Markov process of the Dryden longitudinal form
  (g_{k+1} = a g_k + σ √(1 − a²) w_k, a = exp(−h/τ), τ = 1 s, h = 0.1 s), σ = 0.3 × the mean wind per horizontal
  axis and half that vertically, applied as back-to-back scenario gust events (simulator.faults.GustEvent);
- the paper's Gaussian disturbances (σ = 0.1) stay on, from the plant seed.

Statistics per controller × case × scenario cell: mean and p95 with percentile-bootstrap 95 % CIs (scipy.stats
.bootstrap, 2000 resamples, seeded) over the flights that did not diverge; the failure rate (diverged, or maximum
position error > FAIL_MAX_POS_M) with its Wilson 95 % interval; paired comparisons against PID on the same samples:
the mean difference and the ratio of means, each with a paired bootstrap CI.

    python -m quadsil_lab.montecarlo --per-cell 100        # or: quadsil montecarlo --per-cell 100

The flights run as a campaign (quadsil_lab.campaign: its table, its progress bar on a terminal, its resume);
``-q`` prints only the summary and the report; Ctrl-C stops the cluster and exits 130, and the same command
resumes from the flights already in ``--out``.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys
from pathlib import Path

import numpy as np

from quadsil_common.cli_logging import add_verbosity, setup_logging, show_progress
from simulator.faults import GustEvent
from simulator.scenario import Scenario

FAIL_MAX_POS_M = 1.0  # a flight whose position error ever exceeds 1 m (5 % of the 20 m square) failed
BOOT_RESAMPLES = 2000
BOOT_SEED = 20261217  # the bootstrap's own Generator: the report is reproducible from the table
REPORT_METRICS = ("rms_pos_m", "max_pos_m", "rms_att_deg", "energy_j")
CLAIM_RATIO = 0.5  # the paper's claim checked here: adaptive RMS position error <= 0.5 x the tuned PID's
MIN_PAIRS = 10  # fewer pairs than this decide nothing (their bootstrap CI would be a handful of points)
log = logging.getLogger(__name__)


def _range(v, what: str, lo: float, hi: float) -> tuple[float, float]:
    ok = isinstance(v, list | tuple) and len(v) == 2 and all(
        not isinstance(c, bool) and isinstance(c, int | float) and math.isfinite(c) for c in v)
    if not ok or not lo <= v[0] <= v[1] <= hi:
        raise ValueError(f"{what} must be [low, high] with {lo} <= low <= high <= {hi}, got {v!r}")
    return float(v[0]), float(v[1])


@dataclasses.dataclass(frozen=True)
class Mismatch:
    """The sampled plant-vs-nominal mismatch: factor ranges (uniform; drag log-uniform) and the gust model."""

    samples: int = 1  # mismatch samples per seed in a campaign
    mass: tuple = (0.6, 1.4)
    inertia: tuple = (0.7, 1.3)
    drag: tuple = (0.5, 2.0)
    motor_tau: tuple = (0.7, 1.3)
    wind_n: tuple = (0.0, 2.0)
    gust_ratio: float = 0.3  # gust σ per horizontal axis per N of mean wind
    gust_tau_s: float = 1.0
    gust_hold_s: float = 0.1

    @classmethod
    def from_dict(cls, d) -> Mismatch:
        """From a spec's [mismatch] table; ValueError names the bad key."""
        if not isinstance(d, dict):
            raise ValueError(f"must be a table, got {d!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        bad = set(d) - names
        if bad:
            raise ValueError(f"unknown keys {sorted(bad)} (allowed: {', '.join(sorted(names))})")
        kw = {}
        for k, v in d.items():
            if k == "samples":
                if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 100_000:
                    raise ValueError(f"samples must be an integer in 0..100000, got {v!r}")
                kw[k] = v
            elif k in ("mass", "inertia", "motor_tau"):
                kw[k] = _range(v, k, 0.05, 20.0)
            elif k == "drag":
                kw[k] = _range(v, k, 0.01, 100.0)
            elif k == "wind_n":
                kw[k] = _range(v, k, 0.0, 20.0)
            else:
                lo, hi = {"gust_ratio": (0.0, 5.0), "gust_tau_s": (0.01, 100.0), "gust_hold_s": (0.001, 10.0)}[k]
                if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
                    raise ValueError(f"{k} must be a number in [{lo}, {hi}], got {v!r}")
                kw[k] = float(v)
        mm = cls(**kw)
        if abs(mm.gust_hold_s * 1000 - round(mm.gust_hold_s * 1000)) > 1e-9:
            raise ValueError(f"gust_hold_s must be a whole number of milliseconds, got {mm.gust_hold_s!r}")
        return mm


def gust_events(rng: np.random.Generator, sigma_n: float, tau_s: float, hold_s: float,
                duration_s: float) -> tuple:
    """Dryden-like gust force as back-to-back GustEvents: a first-order Gauss–Markov process per NED axis (σ
    horizontal, σ/2 vertical), sampled exactly every ``hold_s`` and held (stationary from t = 0)."""
    if sigma_n <= 0.0:
        return ()
    n = int(math.ceil(duration_s / hold_s))
    a = math.exp(-hold_s / tau_s)
    s = sigma_n * np.array([1.0, 1.0, 0.5])
    w = rng.standard_normal((n, 3))
    g = np.empty((n, 3))
    g[0] = s * w[0]
    for k in range(1, n):
        g[k] = a * g[k - 1] + s * math.sqrt(1.0 - a * a) * w[k]
    return tuple(GustEvent(round(k * hold_s, 6), tuple(g[k]), hold_s) for k in range(n))


def apply_mismatch(sc: Scenario, mm: Mismatch, rng: np.random.Generator, duration_s: float) -> tuple[Scenario, dict]:
    """``sc`` with a sampled true plant (module docstring) and the factors drawn, for the table."""
    mass = rng.uniform(*mm.mass)
    inertia = rng.uniform(*mm.inertia)
    drag = math.exp(rng.uniform(math.log(mm.drag[0]), math.log(mm.drag[1])))
    tau = rng.uniform(*mm.motor_tau)
    wind = rng.uniform(*mm.wind_n)
    direction = rng.uniform(0.0, 2.0 * math.pi)
    v = sc.vehicle.scaled(mass, inertia)
    v = dataclasses.replace(v, drag_a=tuple(a * drag for a in v.drag_a), i_r_kg_m2=v.i_r_kg_m2 * tau)
    w0 = np.asarray(sc.wind_force_ned_n)
    wind_ned = (float(w0[0] + wind * math.cos(direction)), float(w0[1] + wind * math.sin(direction)), float(w0[2]))
    sigma = mm.gust_ratio * wind
    gusts = gust_events(rng, sigma, mm.gust_tau_s, mm.gust_hold_s, duration_s)
    out = dataclasses.replace(sc, vehicle=v, wind_force_ned_n=wind_ned, events=tuple(sc.events) + gusts)
    drawn = {"mass_f": float(mass), "inertia_f": float(inertia), "drag_f": float(drag), "motor_tau_f": float(tau),
             "wind_n": float(wind), "wind_dir_rad": float(direction), "gust_sigma_n": float(sigma)}
    return out, drawn


# --- statistics -------------------------------------------------------------------------------------------------


def _boot(data: tuple, stat, rng: np.random.Generator, paired: bool = False) -> tuple[float, float, float]:
    """(estimate, low, high): the statistic and its percentile-bootstrap 95 % CI (NaN bounds below 3 samples)."""
    est = float(stat(*data, axis=-1))
    if len(data[0]) < 3:
        return est, math.nan, math.nan
    if all(np.ptp(d) == 0 for d in data):  # no spread: the CI is the point
        return est, est, est
    r = __import__("scipy.stats", fromlist=["bootstrap"]).bootstrap(
        data, stat, n_resamples=BOOT_RESAMPLES, method="percentile", paired=paired, vectorized=True, rng=rng)
    return est, float(r.confidence_interval.low), float(r.confidence_interval.high)


def _mean(x, axis=-1):
    return np.mean(x, axis=axis)


def _p95(x, axis=-1):
    return np.percentile(x, 95, axis=axis)


def _diff(a, b, axis=-1):
    return np.mean(a, axis=axis) - np.mean(b, axis=axis)


def _ratio(a, b, axis=-1):
    return np.mean(a, axis=axis) / np.mean(b, axis=axis)


def failed(row: dict) -> bool:
    return bool(row["diverged"]) or not row["max_pos_m"] <= FAIL_MAX_POS_M


def _ordered(rows: list[dict]) -> list[dict]:
    """Rows in plant order: the bootstrap's resamples, and so its CIs, do not depend on the table's row order."""
    return sorted(rows, key=lambda r: (r["case"], r["scenario"], r["controller"], r["seed"], r["sample"]))


def cells(rows: list[dict]) -> dict[tuple, list[dict]]:
    out: dict[tuple, list[dict]] = {}
    for r in _ordered(rows):
        out.setdefault((r["case"], r["scenario"], r["controller"]), []).append(r)
    return out


def summarize(rows: list[dict]) -> list[dict]:
    """Per cell: n, failures (Wilson CI), and mean / p95 with bootstrap CIs of each REPORT_METRICS metric."""
    from scipy.stats import binomtest

    rng = np.random.default_rng(BOOT_SEED)
    out = []
    for (case, scen, kind), rs in sorted(cells(rows).items()):
        n, k = len(rs), sum(failed(r) for r in rs)
        ci = binomtest(k, n).proportion_ci(0.95, method="wilson")
        ok = [r for r in rs if not r["diverged"]]
        s = {"case": case, "scenario": scen, "controller": kind, "n": n, "failures": k,
             "fail_rate": (k / n, ci.low, ci.high)}
        for m in REPORT_METRICS:
            x = np.array([r[m] for r in ok])
            s[m] = {"mean": _boot((x,), _mean, rng), "p95": _boot((x,), _p95, rng)} if len(x) else None
        out.append(s)
    return out


def paired(rows: list[dict], kind: str, ref: str = "pid", metric: str = "rms_pos_m",
           where=None) -> dict | None:
    """``kind`` against ``ref`` on the same plants (seed, sample) of each case/scenario: mean difference and ratio
    of means with paired bootstrap CIs, over the samples neither diverged on (and ``where(row)`` holds)."""
    rng = np.random.default_rng(BOOT_SEED)
    by = {(r["case"], r["scenario"], r["controller"], r["seed"], r["sample"]): r for r in _ordered(rows)}
    out = {}
    for case, scen in sorted({(r["case"], r["scenario"]) for r in rows}):
        pairs = []
        for (c, s, k, seed, sample), r in by.items():
            if (c, s, k) != (case, scen, kind):
                continue
            q = by.get((case, scen, ref, seed, sample))
            if q is None or r["diverged"] or q["diverged"] or (where is not None and not where(r)):
                continue
            pairs.append((r[metric], q[metric]))
        if len(pairs) < 2:
            continue
        a, b = np.array(pairs).T
        out[(case, scen)] = {"n": len(pairs), "diff": _boot((a, b), _diff, rng, paired=True),
                             "ratio": _boot((a, b), _ratio, rng, paired=True),
                             "wins": int(np.sum(a < b))}
    return out or None


def payload_wind(row: dict) -> bool:
    """The claim's condition: a plant at least as heavy as the nominal and a mean wind of at least 1 N (a quarter of
    the samples)."""
    return row["mass_f"] >= 1.0 and row["wind_n"] >= 1.0


def claim_verdict(ratio: tuple[float, float, float], n: int) -> str:
    est, lo, hi = ratio
    if n < MIN_PAIRS or not (math.isfinite(lo) and math.isfinite(hi)):
        return f"too few pairs ({n} < {MIN_PAIRS})"
    if hi <= CLAIM_RATIO:
        return "holds (CI below 0.5)"
    if lo > CLAIM_RATIO:
        return "fails (CI above 0.5)"
    return "undecided (CI spans 0.5)"


# --- the report -------------------------------------------------------------------------------------------------


def _fmt(t: tuple[float, float, float], digits: int = 3, scale: float = 1.0) -> str:
    if not (math.isfinite(t[1]) and math.isfinite(t[2])):
        return f"{t[0] * scale:.{digits}g}"
    return f"{t[0] * scale:.{digits}g} [{t[1] * scale:.{digits}g}, {t[2] * scale:.{digits}g}]"


def report_md(rows: list[dict]) -> str:
    """The Monte Carlo tables in Markdown: per-cell statistics, then paired comparisons against PID."""
    lines = ["| case | controller | n | failures (rate, 95 % CI) | RMS pos. error mean [m] | RMS pos. p95 [m] | "
             "max pos. error mean [m] | max pos. p95 [m] | RMS att. error mean [°] | energy mean [kJ] |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for s in summarize(rows):
        fr = s["fail_rate"]
        cell = [s["case"] + ("" if s["scenario"] == "paper" else f" / {s['scenario']}"), s["controller"],
                str(s["n"]), f"{s['failures']} ({fr[0]:.0%}, {fr[1]:.0%}–{fr[2]:.0%})"]
        for m, part in (("rms_pos_m", "mean"), ("rms_pos_m", "p95"), ("max_pos_m", "mean"), ("max_pos_m", "p95"),
                        ("rms_att_deg", "mean")):
            cell.append(_fmt(s[m][part]) if s[m] else "–")
        e = s["energy_j"]["mean"] if s["energy_j"] else None
        cell.append(_fmt(e, scale=1e-3) if e else "–")
        lines.append("| " + " | ".join(cell) + " |")
    kinds = sorted({r["controller"] for r in rows} - {"pid"})
    lines += ["", "Paired against PID on the same plants (ratio = mean(controller) / mean(PID), 95 % paired "
              "bootstrap CI; wins = flights where the controller's value is lower):", "",
              "| case | controller vs PID | metric | subset | pairs | difference | ratio | wins | "
              "≤ 0.5× PID? |", "|---|---|---|---|---|---|---|---|---|"]
    for kind in kinds:
        for metric in ("rms_pos_m", "max_pos_m", "energy_j"):
            for subset, where in (("all", None), ("payload + wind", payload_wind)):
                res = paired(rows, kind, "pid", metric, where)
                for (case, scen), p in sorted((res or {}).items()):
                    verdict = claim_verdict(p["ratio"], p["n"]) if metric == "rms_pos_m" else ""
                    label = case + ("" if scen == "paper" else f" / {scen}")
                    unit = "energy_kJ" if metric == "energy_j" else metric
                    diff = _fmt(p["diff"], scale=1e-3 if metric == "energy_j" else 1.0)
                    lines.append(f"| {label} | {kind} | {unit} | {subset} | {p['n']} | {diff} | "
                                 f"{_fmt(p['ratio'])} | {p['wins']}/{p['n']} | {verdict} |")
    return "\n".join(lines) + "\n"


def spec(per_cell: int, cases: list[str], controllers="all", duration_s: float = 160.0) -> dict:
    """The Monte Carlo's campaign spec: ``per_cell`` plants (seeds 0..n-1, one mismatch sample each) per cell."""
    return {"name": "montecarlo", "controllers": controllers, "cases": cases, "scenarios": ["paper"],
            "seeds": per_cell, "duration_s": duration_s, "preset": "default", "root_seed": 2026,
            "mismatch": {"samples": 1}}


def main(argv: list[str] | None = None) -> int:
    from quadsil_lab import campaign as C

    ap = argparse.ArgumentParser(prog="quadsil montecarlo", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--per-cell", type=int, default=100, help="flights per controller and case (default 100)")
    ap.add_argument("--cases", nargs="+", default=["case1", "case2"])
    ap.add_argument("--controllers", nargs="+", default=None, help="default: every kind in KINDS at run time")
    ap.add_argument("--duration", type=float, default=160.0, help="flight length, s (default the full square)")
    ap.add_argument("--out", type=Path, default=Path("out/montecarlo/montecarlo.csv"))
    ap.add_argument("--scheduler", default=None, metavar="tcp://127.0.0.1:PORT")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--first", nargs="*", default=["adaptive", "pid"],
                    help="controllers whose flights run before the others' (the claim's pair; default adaptive pid)")
    ap.add_argument("--report-only", action="store_true", help="the tables from the existing --out, no flights")
    add_verbosity(ap)
    a = ap.parse_args(argv)
    setup_logging(a, "quadsil montecarlo")
    if not 2 <= a.per_cell <= 100_000:
        ap.error(f"--per-cell must be 2..100000, got {a.per_cell}")
    try:
        if not a.report_only:
            jobs = C.jobs_of(spec(a.per_cell, a.cases, a.controllers or "all", a.duration))
            res = C.run_campaign(jobs, a.out, a.scheduler, a.workers, progress=show_progress(a), log=log.info,
                                 first=tuple(a.first), warn=log.warning)
            print(f"montecarlo: ran {res['ran']}, skipped {res['skipped']}, failed {len(res['failed'])} in "
                  f"{res['wall_s']:.0f} s wall ({res['throughput_x']:.1f} x)")
            if res["failed"]:
                return 1
        if not a.out.exists():
            raise ValueError(f"no campaign table at {a.out}")
        rows = C.read_table(a.out)
    except ValueError as e:
        log.error("%s", e)
        return 2
    except OSError as e:  # the scheduler cannot be reached
        log.error("cannot reach the scheduler %s: %s", a.scheduler, e)
        return 2
    except KeyboardInterrupt:
        log.error("interrupted: the finished flights are in %s; the same command resumes", a.out)
        return 130
    md = report_md(rows)
    a.out.with_suffix(".md").write_text(md)
    C.figures(rows, a.out.parent, a.out.stem)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
