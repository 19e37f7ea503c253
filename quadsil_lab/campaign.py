"""`quadsil campaign SPEC`: many offline flights (closed_loop.run_case) on dask.distributed, one table row per flight.

A SPEC (TOML or JSON) names controllers × cases × scenarios × seeds × mismatch samples; every combination is a job.
The plant each job flies (disturbance seed, sampled model mismatch, gusts) is drawn from a numpy SeedSequence keyed
by the job's identity without the controller — ``(root_seed, scenario, seed, sample)`` — so every controller flies
the same plants (paired comparisons) and no result depends on which worker ran it, or when. Layout::

    name = "example"
    controllers = ["adaptive", "pid"]  # or "all": every kind in autopilot.control.gains.KINDS when the campaign runs
    cases = ["case2"]                  # autopilot.trajectories.TRAJECTORIES
    scenarios = ["paper"]              # built-in names or scenario TOML files (paths relative to the SPEC)
    seeds = 4                          # n (seeds 0..n-1) or a list of integers >= 0
    duration_s = 160.0
    preset = "default"
    root_seed = 13
    [mismatch]                         # optional: the plant differs from the controller's nominal model
    samples = 5                        # mismatch samples per seed; ranges: quadsil_lab.montecarlo.Mismatch

Results are appended to a CSV table (``--out``, default ``out/campaign/NAME.csv``) one fsync'ed line per finished
job, so a killed campaign loses only the jobs that were running; a rerun skips the jobs already in the table (a
job whose configuration — settings, scenario, resolved gains — changed is refused, not silently mixed). When all
jobs are done the table is rewritten in job order, so two runs give byte-identical tables whatever the number of
workers. Figures (box plots per metric) go beside the table.

The cluster: by default a LocalCluster (``--workers 2`` processes, one thread each, no dashboard, 127.0.0.1 only);
``--scheduler tcp://127.0.0.1:PORT`` uses an existing one (``dask scheduler`` + ``dask worker`` processes).

Output: the progress bar (stderr, only on a terminal and not with ``-q``), progress lines (hidden by ``-q``),
then the summary and the files written. Ctrl-C stops the cluster and exits 130; the finished flights stay in the
table and the same command resumes from there.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import math
import os
import signal
import sys
import threading
import time
import tomllib
import zlib
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from autopilot import trajectories
from autopilot.control import gains as G
from quadsil_common.cli_logging import add_verbosity, setup_logging, show_progress
from simulator.scenario import BUILTIN_SCENARIOS, Scenario, load_scenario, scenario_to_toml

SPEC_KEYS = {"name", "controllers", "cases", "scenarios", "seeds", "duration_s", "preset", "root_seed", "mismatch"}
METRICS = ("rms_pos_m", "max_pos_m", "rms_att_deg", "rms_torque_nm", "energy_j")
COLUMNS = ("job", "config", "controller", "case", "scenario", "seed", "sample", "plant_seed", "mass_f", "inertia_f",
           "drag_f", "motor_tau_f", "wind_n", "wind_dir_rad", "gust_sigma_n") + METRICS + ("diverged", "sim_s")
LOOPBACK = ("127.0.0.1", "localhost")
log = logging.getLogger(__name__)


class SpecError(ValueError):
    """A campaign SPEC (or its table) that cannot be run; the message names the key or file."""


@dataclasses.dataclass(frozen=True)
class Job:
    """One flight: its identity (``id``), what it flies, and the hash of everything its result depends on."""

    controller: str
    case: str
    scenario: str  # the label in the table
    seed: int
    sample: int
    plant: Scenario  # the scenario as written (mismatch is applied on the worker from the job's seeds)
    duration_s: float
    preset: str
    root_seed: int
    mismatch: dict | None  # quadsil_lab.montecarlo.Mismatch fields, or None
    config: str

    @property
    def id(self) -> str:
        return f"{self.controller}/{self.case}/{self.scenario}/{self.seed}/{self.sample}"


# --- the spec ---------------------------------------------------------------------------------------------------


def load_spec(path: str | Path) -> dict:
    """A SPEC file (TOML, or JSON by its .json suffix) as a dict; SpecError on a missing or unreadable file."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise SpecError(f"cannot read campaign spec {str(path)!r}: {e.strerror}") from None
    try:
        doc = json.loads(raw) if path.suffix == ".json" else tomllib.loads(raw.decode())
    except (json.JSONDecodeError, tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SpecError(f"campaign spec {str(path)!r}: invalid {'JSON' if path.suffix == '.json' else 'TOML'}: "
                        f"{e}") from None
    if not isinstance(doc, dict):
        raise SpecError(f"campaign spec {str(path)!r}: the top level must be a table")
    doc.setdefault("_dir", str(path.parent))
    return doc


def _str_list(doc: dict, key: str, allowed=None) -> list[str]:
    v = doc.get(key)
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not v or not all(isinstance(s, str) and s for s in v):
        raise SpecError(f"spec key {key!r} must be a non-empty list of names, got {v!r}")
    if allowed is not None:
        bad = [s for s in v if s not in allowed]
        if bad:
            raise SpecError(f"spec key {key!r}: unknown {bad} (choose from {', '.join(allowed)})")
    if len(set(v)) != len(v):
        raise SpecError(f"spec key {key!r} names one entry twice: {v!r}")
    return v


def _int(v, what: str, lo: int = 0) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise SpecError(f"{what} must be an integer >= {lo}, got {v!r}")
    return v


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=repr).encode()).hexdigest()[:12]


def jobs_of(doc: dict) -> list[Job]:
    """Every job of a spec, in a fixed order (controllers, cases, scenarios, seeds, samples); SpecError if invalid."""
    from quadsil_lab.montecarlo import Mismatch  # the mismatch model lives with the Monte Carlo

    unknown = set(doc) - SPEC_KEYS - {"_dir"}
    if unknown:
        raise SpecError(f"unknown spec keys {sorted(unknown)} (allowed: {', '.join(sorted(SPEC_KEYS))})")
    kinds = G.KINDS  # read now: a controller kind added to KINDS is in an "all" campaign
    ctrl = doc.get("controllers", "all")
    controllers = list(kinds) if ctrl == "all" else _str_list(doc, "controllers", kinds)
    cases = _str_list({"cases": doc.get("cases", ["case2"])}, "cases", tuple(trajectories.TRAJECTORIES))
    names = _str_list({"scenarios": doc.get("scenarios", ["paper"])}, "scenarios")
    seeds = doc.get("seeds", 1)
    if isinstance(seeds, list):
        seeds = [_int(s, "each of spec key 'seeds'") for s in seeds]
        if not seeds or len(set(seeds)) != len(seeds):
            raise SpecError(f"spec key 'seeds' must list distinct integers, got {seeds!r}")
    else:
        seeds = list(range(_int(seeds, "spec key 'seeds'", 1)))
    duration = doc.get("duration_s", trajectories.CASE_DURATION_S)
    if isinstance(duration, bool) or not isinstance(duration, int | float) or not (0 < duration <= 3600):
        raise SpecError(f"spec key 'duration_s' must be a number of seconds in (0, 3600], got {duration!r}")
    preset = doc.get("preset", "default")
    if preset not in G.PRESETS:
        raise SpecError(f"spec key 'preset' must be one of {sorted(G.PRESETS)}, got {preset!r}")
    root = _int(doc.get("root_seed", 0), "spec key 'root_seed'")
    mm = doc.get("mismatch")
    try:
        mismatch = None if mm is None else Mismatch.from_dict(mm)
    except ValueError as e:
        raise SpecError(f"spec [mismatch]: {e}") from None
    samples = 1 if mismatch is None else max(mismatch.samples, 1)
    plants = {}
    for name in names:
        where = name if name in BUILTIN_SCENARIOS else str(Path(doc.get("_dir", ".")) / name)
        try:
            plants[name] = load_scenario(where)
        except ValueError as e:
            raise SpecError(f"spec key 'scenarios': {e}") from None
    mm_fields = None if mismatch is None else dataclasses.asdict(mismatch)
    settings = {"duration_s": float(duration), "preset": preset, "root_seed": root, "mismatch": mm_fields}
    jobs = []
    for c in controllers:
        gains = G.preset_values(preset, c)
        for case in cases:
            for name in names:
                config = _digest([settings, case, scenario_to_toml(plants[name]), gains])
                for s in seeds:
                    for k in range(samples):
                        jobs.append(Job(c, case, name, s, k, plants[name], float(duration), preset, root,
                                        mm_fields, config))
    return jobs


# --- one job (runs on a worker) ---------------------------------------------------------------------------------


def plant_streams(root_seed: int, scenario: str, seed: int, sample: int) -> tuple[int, np.random.Generator]:
    """The plant's disturbance seed and the mismatch Generator of one (scenario, seed, sample): a SeedSequence keyed
    by that identity, the controller not part of it (every controller flies the same plants)."""
    key = (zlib.crc32(scenario.encode()), seed, sample)
    plant_seed = int(np.random.SeedSequence(root_seed, spawn_key=key + (0,)).generate_state(1)[0])
    return plant_seed, np.random.default_rng(np.random.SeedSequence(root_seed, spawn_key=key + (1,)))


def run_job(job: Job) -> dict:
    """Fly one job and return its table row (strings keyed by COLUMNS); deterministic given the job."""
    from quadsil_lab.closed_loop import run_case
    from quadsil_lab.montecarlo import Mismatch, apply_mismatch

    plant_seed, rng = plant_streams(job.root_seed, job.scenario, job.seed, job.sample)
    sc = dataclasses.replace(job.plant, seed=plant_seed)
    drawn = {"mass_f": 1.0, "inertia_f": 1.0, "drag_f": 1.0, "motor_tau_f": 1.0, "wind_n": 0.0,
             "wind_dir_rad": 0.0, "gust_sigma_n": 0.0}
    if job.mismatch is not None:
        sc, drawn = apply_mismatch(sc, Mismatch(**job.mismatch), rng, job.duration_s)
    r = run_case(job.case, job.controller, job.preset, sc, duration_s=job.duration_s, seed=None, log_every=5)
    m = r.metrics
    row = {"job": job.id, "config": job.config, "controller": job.controller, "case": job.case,
           "scenario": job.scenario, "seed": job.seed, "sample": job.sample, "plant_seed": plant_seed, **drawn,
           "rms_pos_m": m.rms_pos_err_m, "max_pos_m": m.max_pos_err_m, "rms_att_deg": m.rms_att_err_deg,
           "rms_torque_nm": m.rms_torque_nm, "energy_j": m.energy_j, "diverged": int(r.diverged),
           "sim_s": r.sim_s}
    return {k: repr(v) if isinstance(v, float) else str(v) for k, v in row.items()}  # repr: exact round trip


# --- the table --------------------------------------------------------------------------------------------------


class Table:
    """The campaign's CSV table: one line per finished job, appended and fsync'ed (a torn last line is dropped)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.rows: dict[str, dict] = {}
        if self.path.exists():
            self._load()

    def _load(self) -> None:
        import csv

        text = self.path.read_text()
        lines = text.splitlines(keepends=True)
        complete = [ln for ln in lines if ln.endswith("\n")]
        if not complete:
            self.path.unlink()  # an empty or torn header: nothing was finished
            return
        reader = csv.DictReader(complete)
        if tuple(reader.fieldnames or ()) != COLUMNS:
            raise SpecError(f"{self.path} is not a campaign table of this version (columns {reader.fieldnames})")
        for row in reader:
            self.rows[row["job"]] = row
        if len(complete) != len(lines):  # killed mid-write: keep the finished rows only
            self._rewrite(list(self.rows.values()))

    def check(self, jobs: list[Job]) -> list[Job]:
        """The jobs still to run; SpecError if the table holds one of them with a different configuration."""
        pending = []
        for j in jobs:
            row = self.rows.get(j.id)
            if row is None:
                pending.append(j)
            elif row["config"] != j.config:
                raise SpecError(f"{self.path} holds {j.id} with another configuration ({row['config']}, now "
                                f"{j.config}: settings, scenario or gains changed); use another --out or delete it")
        return pending

    def append(self, row: dict) -> None:
        import csv
        import io

        new = not self.path.exists()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        buf = io.StringIO()
        w = csv.DictWriter(buf, COLUMNS, lineterminator="\n")
        if new:
            w.writeheader()
        w.writerow(row)
        with open(self.path, "a") as f:  # one write per row, then fsync: crash-safe to the last finished job
            f.write(buf.getvalue())
            f.flush()
            os.fsync(f.fileno())
        self.rows[row["job"]] = row

    def _rewrite(self, rows: list[dict]) -> None:
        import csv

        tmp = self.path.with_suffix(".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, COLUMNS, lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.path)

    def finalize(self, jobs: list[Job]) -> None:
        """Rewrite in job order (the spec's), other rows after them by id: byte-identical for equal campaigns."""
        order = {j.id: k for k, j in enumerate(jobs)}
        rows = sorted(self.rows.values(), key=lambda r: (order.get(r["job"], len(order)), r["job"]))
        self._rewrite(rows)


def read_table(path: str | Path) -> list[dict]:
    """The rows of a campaign table, numbers as floats (ints for seed, sample, plant_seed, diverged)."""
    out = []
    for row in Table(Path(path)).rows.values():
        r = dict(row)
        for k in COLUMNS[5:]:
            r[k] = int(r[k]) if k in ("seed", "sample", "plant_seed", "diverged") else float(r[k])
        out.append(r)
    return out


# --- the runner -------------------------------------------------------------------------------------------------


def check_scheduler(address: str) -> str:
    """``address`` if it is a tcp:// address on the loopback; ValueError otherwise (quadsil talks to 127.0.0.1)."""
    host = address.removeprefix("tcp://").rsplit(":", 1)[0].strip("[]")
    if not address.startswith("tcp://") or host not in LOOPBACK or ":" not in address.removeprefix("tcp://"):
        raise ValueError(f"--scheduler must be tcp://127.0.0.1:PORT (loopback only), got {address!r}")
    return address


def open_client(scheduler: str | None, workers: int):
    """A dask Client: on ``scheduler`` (an existing cluster), or on a new LocalCluster bound to 127.0.0.1."""
    import logging

    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        return Client(check_scheduler(scheduler), timeout="10s"), None
    # no dashboard; the scheduler's HTTP routes (health, metrics) on a free loopback port, not 8787 of all hosts;
    # ERROR: a nanny's "still alive after 4 s, killing" at close is no news (the jobs are done)
    # the worker processes inherit SIGINT ignored: a terminal's Ctrl-C (sent to the whole process group) stops the
    # campaign here, which closes them, instead of a traceback from each
    with _sigint_ignored():
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, scheduler_port=0, silence_logs=logging.ERROR,
                               scheduler_kwargs={"dashboard_address": "127.0.0.1:0"})
    return Client(cluster), cluster


def priorities(jobs: list[Job], first=()) -> list[int]:
    """Dask priorities (higher runs first): plant by plant — every controller's flight of one (seed, sample) before
    the next — so a campaign stopped early has equal cells of complete pairs; controllers in ``first`` before all."""
    plants = sorted({(j.seed, j.sample) for j in jobs})
    rank = {p: k for k, p in enumerate(plants)}
    return [(len(plants) if j.controller in first else 0) + len(plants) - rank[(j.seed, j.sample)] for j in jobs]


# A worker whose heartbeat is in flight when the scheduler closes logs this at ERROR with a traceback (distributed's
# shutdown race, seen under a CPU hog on Ctrl-C); the campaign is over by then, so it is no news to the user.
_HEARTBEAT_AT_CLOSE = "Failed to communicate with scheduler during heartbeat"


class _HeartbeatAtClose(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return not str(record.msg).startswith(_HEARTBEAT_AT_CLOSE)


def quiet_heartbeat_at_close() -> None:
    """Run on each worker of the campaign's own LocalCluster just before it closes (never on a --scheduler's)."""
    worker_log = logging.getLogger("distributed.worker")
    if not any(isinstance(f, _HeartbeatAtClose) for f in worker_log.filters):
        worker_log.addFilter(_HeartbeatAtClose())


def _close(client, cluster) -> None:
    """The client, then the LocalCluster if the campaign started one (its workers told first to keep quiet about
    the scheduler closing under them)."""
    with _sigint_ignored():
        if cluster is not None:
            try:
                client.run(quiet_heartbeat_at_close, on_error="ignore")
            except Exception:  # noqa: BLE001 - best effort: a worker already gone has nothing left to say
                pass
        client.close()
        if cluster is not None:
            cluster.close()


@contextmanager
def _sigint_ignored():
    """SIGINT ignored meanwhile (in the main thread): while the cluster closes, a second Ctrl-C would leave its
    processes behind; while it starts, the worker processes inherit it."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def run_campaign(jobs: list[Job], out: Path, scheduler: str | None = None, workers: int = 2,
                 progress: bool = True, log=print, first=(), warn=None) -> dict:
    """Run the jobs not yet in the table at ``out`` (in :func:`priorities` order); returns counts, failures and the
    throughput. ``throughput_x``: simulated seconds flown per wall second of the campaign, all workers together.
    ``log`` gets progress lines, ``warn`` (default ``log``) the failed jobs. KeyboardInterrupt closes the client
    and the cluster, then propagates (the finished jobs are in the table)."""
    warn = warn or log
    from dask.distributed import as_completed
    from tqdm import tqdm

    table = Table(out)
    pending = table.check(jobs)
    log(f"campaign: {len(jobs)} jobs, {len(jobs) - len(pending)} already in {out}, {len(pending)} to run")
    failed: dict[str, str] = {}
    sim_s = 0.0
    t0 = time.perf_counter()
    if pending:
        client, cluster = open_client(scheduler, workers)
        try:
            tag = _digest([j.config for j in pending])
            futures = {client.submit(run_job, j, key=f"quadsil-{tag}-{j.id}", pure=False, priority=prio): j
                       for j, prio in zip(pending, priorities(pending, first), strict=True)}
            with tqdm(total=len(pending), unit="flight", file=sys.stderr, disable=not progress,
                      dynamic_ncols=True) as bar:
                for fut in as_completed(futures):
                    job = futures[fut]
                    try:
                        row = fut.result()
                    except Exception as e:  # noqa: BLE001 — a job's error is reported, the others go on
                        failed[job.id] = f"{type(e).__name__}: {e}"
                    else:
                        table.append(row)
                        sim_s += float(row["sim_s"])
                    bar.update(1)
                    fut.release()
        finally:
            _close(client, cluster)
    wall = time.perf_counter() - t0
    if not failed:
        table.finalize(jobs)
    for jid, why in failed.items():
        warn(f"campaign: job {jid} failed: {why}")
    return {"jobs": len(jobs), "ran": len(pending) - len(failed), "skipped": len(jobs) - len(pending),
            "failed": failed, "wall_s": wall, "sim_s": sim_s, "throughput_x": sim_s / wall if pending else 0.0}


# --- figures ----------------------------------------------------------------------------------------------------


def figures(rows: list[dict], out_dir: Path, stem: str) -> list[Path]:
    """One box plot per metric: a box per controller in each (case, scenario) cell (diverged flights left out)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = sorted({(r["case"], r["scenario"]) for r in rows})
    kinds = [k for k in G.KINDS if any(r["controller"] == k for r in rows)]
    paths = []
    for metric in METRICS:
        fig, axes = plt.subplots(1, len(cells), figsize=(4.0 * len(cells) + 1, 3.6), squeeze=False)
        for ax, (case, scen) in zip(axes[0], cells, strict=True):
            data = [[r[metric] for r in rows if (r["case"], r["scenario"], r["controller"]) == (case, scen, k)
                     and not r["diverged"] and math.isfinite(r[metric])] for k in kinds]
            ax.boxplot([d if d else [math.nan] for d in data], tick_labels=kinds, showfliers=True)
            ax.set_title(f"{case} / {scen}", fontsize=9)
            ax.set_ylabel(metric)
            ax.grid(alpha=0.3)
        fig.tight_layout()
        p = out_dir / f"{stem}_{metric}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="quadsil campaign", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("spec", type=Path, help="campaign SPEC, TOML or JSON")
    ap.add_argument("--out", type=Path, default=None, help="results table (CSV); default out/campaign/NAME.csv")
    ap.add_argument("--scheduler", default=None, metavar="tcp://127.0.0.1:PORT",
                    help="an existing dask scheduler (default: a LocalCluster)")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster worker processes (default 2)")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--no-figures", action="store_true", help="write no figures")
    add_verbosity(ap)
    a = ap.parse_args(argv)
    setup_logging(a, "quadsil campaign")
    if not 1 <= a.workers <= 64:
        ap.error(f"--workers must be 1..64, got {a.workers}")
    try:
        if a.scheduler is not None:
            check_scheduler(a.scheduler)
        doc = load_spec(a.spec)
        jobs = jobs_of(doc)
        name = str(doc.get("name", a.spec.stem))
        out = a.out or Path("out/campaign") / f"{name}.csv"
        res = run_campaign(jobs, out, a.scheduler, a.workers, progress=not a.no_progress and show_progress(a),
                           log=log.info, warn=log.warning)
    except (SpecError, ValueError) as e:
        log.error("%s", e)
        return 2
    except OSError as e:  # the scheduler cannot be reached
        log.error("cannot reach the scheduler %s: %s", a.scheduler, e)
        return 2
    except KeyboardInterrupt:
        log.error("interrupted: the finished flights are in the table; the same command resumes")
        return 130
    print(f"campaign: ran {res['ran']}, skipped {res['skipped']}, failed {len(res['failed'])} of {res['jobs']} "
          f"in {res['wall_s']:.1f} s wall ({res['throughput_x']:.1f} x: simulated s per wall s, all workers)")
    print(f"table: {out}")
    if not a.no_figures and not res["failed"]:
        for p in figures(read_table(out), out.parent, out.stem):
            print(f"figure: {p}")
    return 1 if res["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
