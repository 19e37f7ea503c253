"""`make mutation`: the mutation score of the pure cores (mutmut), estimated from a seeded sample of mutants.

mutmut (configured in pyproject.toml's [tool.mutmut]) mutates the pure cores — autopilot/mission/*,
autopilot/commander.py and the parameter validation in autopilot/params.py — and runs, for each mutant, the
in-process tests of the cores (the list in [tool.mutmut]) that executed the mutated function in its statistics
run (the cores hold no numba kernel, so the tests run compiled as in `make test`). The cores hold a few
thousand mutants and each costs a pytest start on this 2-core machine, so every mutant is generated but only a
uniform random sample of ``--per-module`` mutants per source file (seeded: the same sample every run) is run.
The score per module is killed / (killed + survived + no tests), with a Wilson 95 % interval for the sampling
error; a mutant that times out counts as killed (the tests noticed), one no test reaches counts as a survivor.

Printed as `name: value unit`; the survivors' diffs go to out/mutation/survivors.txt, to be killed by a test or
judged equivalent (e.g. a changed STATUSTEXT wording that no behaviour depends on).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np

MUTANTS = Path("mutants")
OUT = Path("out/mutation")
KILLED = {1, 3, 36, 37, -24, 24, 152, 255}  # mutmut's exit codes for killed, timeout and type-check kills
SURVIVED = {0}
NO_TESTS = {5, 33}
CHUNK = 100  # mutant names per `mutmut run` call (argv length)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a proportion k/n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def _mutmut(*args: str) -> int:
    return subprocess.run([sys.executable, "-m", "mutmut", *args]).returncode


def _metas() -> dict[str, dict[str, int | None]]:
    """Source file → {mutant name: exit code or None (not run)} from mutmut's .meta files."""
    out = {}
    for meta in sorted(MUTANTS.rglob("*.py.meta")):
        src = meta.relative_to(MUTANTS).as_posix()[: -len(".meta")]
        out[src] = json.loads(meta.read_text())["exit_code_by_key"]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.mutation", description=__doc__.splitlines()[0])
    ap.add_argument("--per-module", type=int, default=40, help="mutants sampled per source file (default 40)")
    ap.add_argument("--seed", type=int, default=2026, help="the sample's seed")
    ap.add_argument("--max-children", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--report-only", action="store_true",
                    help="run nothing: count the verdicts mutmut already holds for the sample (unrun ones unjudged)")
    args = ap.parse_args(argv)

    # 1. generate every mutant and run the statistics (which tests reach which function); no mutant matches
    if not args.report_only:
        _mutmut("run", "--max-children", str(args.max_children), "no.such.mutant")
    metas = _metas()
    if not metas:
        print("mutation: mutmut generated no mutants (see its output above)", file=sys.stderr)
        return 1
    rng = np.random.default_rng(args.seed)
    sample: dict[str, list[str]] = {}
    for src, codes in metas.items():
        names = sorted(codes)
        k = min(args.per_module, len(names))
        sample[src] = sorted(rng.choice(names, size=k, replace=False).tolist()) if k else []
    # 2. run the sample (mutmut keeps earlier verdicts of unchanged functions)
    todo = [n for src in sample for n in sample[src] if metas[src][n] is None]
    for i in range(0, 0 if args.report_only else len(todo), CHUNK):
        _mutmut("run", "--max-children", str(args.max_children), *todo[i:i + CHUNK])
    metas = _metas()

    OUT.mkdir(parents=True, exist_ok=True)
    survivors: list[str] = []
    total = Counter()
    for src, names in sample.items():
        c = Counter()
        for n in names:
            code = metas[src].get(n)
            kind = ("killed" if code in KILLED else "survived" if code in SURVIVED
                    else "no_tests" if code in NO_TESTS else "other")
            c[kind] += 1
            if kind in ("survived", "no_tests"):
                survivors.append(n)
        judged = c["killed"] + c["survived"] + c["no_tests"]
        mod = src[: -len(".py")].replace("/", "_")
        if not metas[src]:
            continue  # a file without mutable code (a package's __init__)
        print(f"mutation_mutants_{mod}: {len(metas[src])} count")
        print(f"mutation_sampled_{mod}: {judged} count")
        if judged:
            lo, hi = wilson(c["killed"], judged)
            print(f"mutation_score_{mod}: {100.0 * c['killed'] / judged:.1f} %")
            print(f"mutation_score_ci95_{mod}: {100 * lo:.1f}-{100 * hi:.1f} %")
        else:
            print(f"# mutation_score_{mod}: not measured (no sampled mutant has a verdict yet)")
        if c["other"]:
            print(f"mutation_unjudged_{mod}: {c['other']} count")
        total += c
    judged = total["killed"] + total["survived"] + total["no_tests"]
    lo, hi = wilson(total["killed"], judged)
    print(f"mutation_score_pure_cores: {100.0 * total['killed'] / max(judged, 1):.1f} %")
    print(f"mutation_score_ci95_pure_cores: {100 * lo:.1f}-{100 * hi:.1f} %")
    print(f"mutation_sampled_pure_cores: {judged} count")
    with open(OUT / "survivors.txt", "w") as f:
        for n in survivors:
            f.write(subprocess.run([sys.executable, "-m", "mutmut", "show", n], capture_output=True,
                                   text=True).stdout + "\n")
    print(f"# survivors' diffs: {OUT / 'survivors.txt'} ({len(survivors)})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
