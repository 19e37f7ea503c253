"""quadsil campaign: spec validation, job identity and pairing, the crash-safe table, and real dask processes.

The process test starts a `dask scheduler` and `dask worker` processes on 127.0.0.1 (no nanny: the pid we start is
the worker) and always stops them by pid. Flights are 2 s long: the test is about the runner, not the controllers.
"""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import stop_process, wait_until

from autopilot.control import gains as G
from quadsil_lab import campaign as C

DASK = str(Path(sys.executable).with_name("dask"))
TINY = {"name": "tiny", "controllers": ["adaptive", "pid"], "cases": ["case2"], "scenarios": ["paper"], "seeds": 2,
        "duration_s": 2.0, "root_seed": 7, "mismatch": {"samples": 1}}


@pytest.mark.parametrize("doc, message", [
    ({"controlers": ["pid"]}, "unknown spec keys ['controlers']"),
    ({"controllers": ["pdi"]}, "unknown ['pdi']"),
    ({"controllers": []}, "non-empty list"),
    ({"cases": ["case9"]}, "unknown ['case9']"),
    ({"scenarios": ["nowhere.toml"]}, "no scenario file"),
    ({"seeds": 0}, "integer >= 1"),
    ({"seeds": [1, 1]}, "distinct"),
    ({"seeds": [-1]}, "integer >= 0"),
    ({"duration_s": float("nan")}, "duration_s"),
    ({"preset": "best"}, "preset"),
    ({"mismatch": {"mass": [1.4, 0.6]}}, "mass must be [low, high]"),
    ({"mismatch": {"windn": [0, 1]}}, "unknown keys ['windn']"),
    ({"mismatch": {"samples": True}}, "samples must be an integer"),
])
def test_a_bad_spec_is_refused_naming_the_key(doc, message):
    with pytest.raises(C.SpecError) as e:
        C.jobs_of(doc)
    assert message in str(e.value)


def test_spec_files_toml_json_and_unreadable(tmp_path):
    (tmp_path / "s.json").write_text('{"controllers": ["pid"], "seeds": [3]}')
    (tmp_path / "s.toml").write_text('controllers = ["pid"]\nseeds = [3]\n')
    (tmp_path / "bad.toml").write_text("controllers = [\n")
    a, b = (C.jobs_of(C.load_spec(tmp_path / n)) for n in ("s.json", "s.toml"))
    assert [j.id for j in a] == [j.id for j in b] == ["pid/case2/paper/3/0"]
    with pytest.raises(C.SpecError, match="invalid TOML"):
        C.load_spec(tmp_path / "bad.toml")
    with pytest.raises(C.SpecError, match="cannot read"):
        C.load_spec(tmp_path / "missing.toml")


def test_all_controllers_are_the_kinds_known_at_run_time_and_jobs_are_keyed_by_identity():
    jobs = C.jobs_of({"controllers": "all", "seeds": 3, "mismatch": {"samples": 2}})
    assert sorted({j.controller for j in jobs}) == sorted(G.KINDS)
    assert len({j.id for j in jobs}) == len(jobs) == len(G.KINDS) * 3 * 2
    # a plant is keyed by (root seed, scenario, seed, sample), never by the controller: paired comparisons
    assert C.plant_streams(7, "paper", 1, 0)[0] == C.plant_streams(7, "paper", 1, 0)[0]
    others = {C.plant_streams(7, "paper", 2, 0)[0], C.plant_streams(7, "paper", 1, 1)[0],
              C.plant_streams(7, "ground", 1, 0)[0], C.plant_streams(8, "paper", 1, 0)[0]}
    assert C.plant_streams(7, "paper", 1, 0)[0] not in others and len(others) == 4
    # the configuration hash differs between controllers (gains) and with a setting, not between seeds
    assert len({j.config for j in jobs}) == len(G.KINDS)
    assert C.jobs_of({"controllers": ["pid"], "duration_s": 5.0})[0].config != C.jobs_of({"controllers": ["pid"]})[
        0].config


def test_the_same_plant_for_every_controller_and_a_result_independent_of_order():
    jobs = C.jobs_of({**TINY, "duration_s": 0.2})
    rows = [C.run_job(j) for j in reversed(jobs)]
    by = {r["job"]: r for r in rows}
    plant_cols = ("plant_seed", "mass_f", "inertia_f", "drag_f", "motor_tau_f", "wind_n", "gust_sigma_n")
    for s in (0, 1):
        a, p = by[f"adaptive/case2/paper/{s}/0"], by[f"pid/case2/paper/{s}/0"]
        assert [a[k] for k in plant_cols] == [p[k] for k in plant_cols]
    assert by["pid/case2/paper/0/0"]["mass_f"] != by["pid/case2/paper/1/0"]["mass_f"]
    assert C.run_job(jobs[0]) == by[jobs[0].id]  # the same job, run again: the same row


def _row(job: C.Job, value: float) -> dict:
    row = dict.fromkeys(C.COLUMNS, "0")
    row.update(job=job.id, config=job.config, controller=job.controller, rms_pos_m=repr(value))
    return row


def test_table_drops_a_torn_line_and_refuses_a_changed_configuration(tmp_path):
    jobs = C.jobs_of({**TINY, "duration_s": 1.0})
    t = C.Table(tmp_path / "t.csv")
    t.append(_row(jobs[0], 0.1))
    t.append(_row(jobs[1], 0.2))
    with open(t.path, "a") as f:
        f.write(jobs[2].id + ",abc")  # a campaign killed in the middle of a write
    t2 = C.Table(t.path)
    assert sorted(t2.rows) == sorted([jobs[0].id, jobs[1].id])
    assert t.path.read_text().endswith("\n") and t.path.read_text().count("\n") == 3  # header + 2 rows
    assert [j.id for j in t2.check(jobs)] == [j.id for j in jobs[2:]]
    changed = C.jobs_of({**TINY, "duration_s": 1.5})
    with pytest.raises(C.SpecError, match="another configuration"):
        t2.check(changed)
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    with pytest.raises(C.SpecError, match="not a campaign table"):
        C.Table(tmp_path / "other.csv")


@pytest.mark.parametrize("address", ["tcp://10.0.0.1:8786", "tcp://example.org:8786", "127.0.0.1:8786",
                                     "tcp://127.0.0.1", "inproc://x"])
def test_only_a_loopback_scheduler_is_accepted(address, capsys):
    with pytest.raises(ValueError, match="loopback only"):
        C.check_scheduler(address)
    assert C.main(["/nonexistent.toml", "--scheduler", address]) == 2
    assert "loopback only" in capsys.readouterr().err


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _worker(address: str, name: str) -> subprocess.Popen:
    return subprocess.Popen([DASK, "worker", address, "--no-nanny", "--nthreads", "1", "--host", "127.0.0.1",
                             "--no-dashboard", "--name", name], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _wait_workers(address: str, n: int, scheduler: subprocess.Popen, timeout_s: float = 180.0) -> None:
    """Until the scheduler answers and has ``n`` workers (wall-clock start-up only: imports take long on a loaded
    machine); fails at once if the scheduler process has exited."""
    from dask.distributed import Client

    assert wait_until(lambda: scheduler.poll() is not None or _listening(address), timeout_s, 0.2)
    assert scheduler.poll() is None, "dask scheduler exited"
    with Client(address, timeout=f"{timeout_s}s") as c:
        c.wait_for_workers(n, timeout=timeout_s)


def _listening(address: str) -> bool:
    host, port = address.removeprefix("tcp://").rsplit(":", 1)
    with socket.socket() as s:
        return s.connect_ex((host, int(port))) == 0


@pytest.fixture(scope="module")
def one_worker_table(tmp_path_factory):
    """The tiny campaign on the default cluster (a LocalCluster), with one worker: (its result, the table)."""
    path = tmp_path_factory.mktemp("campaign") / "one.csv"
    res = C.run_campaign(C.jobs_of(TINY), path, None, workers=1, progress=False, log=lambda _: None)
    return res, path


@pytest.mark.slow
def test_campaign_on_a_local_cluster(one_worker_table):
    """The default cluster: every job ran, and a row is what the same job gives in this process."""
    res, path = one_worker_table
    assert (res["ran"], res["skipped"], res["failed"]) == (4, 0, {})
    assert res["sim_s"] == 4 * TINY["duration_s"] and res["throughput_x"] > 0
    job = C.jobs_of(TINY)[0]
    assert C.Table(path).rows[job.id] == C.run_job(job)


@pytest.mark.slow
def test_campaign_on_scheduler_and_worker_processes(tmp_path, one_worker_table):
    """2 worker processes give the 1-worker LocalCluster's table byte for byte; a rerun skips every finished job; a
    killed campaign (a torn line, two rows lost) reruns exactly the lost jobs and ends with the same table."""
    _, one = one_worker_table
    port = _free_tcp_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard",
                               "--dashboard-address", "127.0.0.1:0"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs += [_worker(address, "w1"), _worker(address, "w2")]
        jobs = C.jobs_of(TINY)
        _wait_workers(address, 2, procs[0])
        two = C.run_campaign(jobs, tmp_path / "two.csv", address, progress=False, log=lambda _: None)
        assert (two["ran"], two["failed"]) == (4, {})
        assert (tmp_path / "two.csv").read_bytes() == one.read_bytes()
        shutil.copy(one, tmp_path / "again.csv")
        again = C.run_campaign(jobs, tmp_path / "again.csv", address, progress=False, log=lambda _: None)
        assert (again["ran"], again["skipped"]) == (0, 4)
        assert (tmp_path / "again.csv").read_bytes() == one.read_bytes()
        lines = one.read_text().splitlines(keepends=True)
        (tmp_path / "killed.csv").write_text("".join(lines[:3]) + lines[3][:20])  # header, 2 rows, a torn row
        resumed = C.run_campaign(jobs, tmp_path / "killed.csv", address, progress=False, log=lambda _: None)
        assert (resumed["ran"], resumed["skipped"]) == (2, 2)
        assert (tmp_path / "killed.csv").read_bytes() == one.read_bytes()
        # the command on the same cluster (everything already done: skipped), figures written
        shutil.copy(one, tmp_path / "cli.csv")
        spec = tmp_path / "tiny.json"
        spec.write_text(json.dumps(TINY))
        assert C.main([str(spec), "--out", str(tmp_path / "cli.csv"), "--scheduler", address, "--no-progress"]) == 0
        assert (tmp_path / "cli_rms_pos_m.png").stat().st_size > 1000
    finally:
        for p in reversed(procs):
            stop_process(p, timeout_s=10.0)
    assert all(p.poll() is not None for p in procs)


def test_closing_its_own_cluster_quiets_the_workers_heartbeat_race_only():
    """Ctrl-C under a CPU hog once printed a worker's "Failed to communicate with scheduler during heartbeat"
    traceback: the scheduler had closed under the heartbeat. Before the campaign closes the LocalCluster it started,
    each worker drops that one record; every other worker error still shows, and a --scheduler's workers (not the
    campaign's) are left alone."""
    import logging

    calls = []

    class Fake:
        def __init__(self, name):
            self.name = name

        def run(self, fn, on_error):
            calls.append((self.name, "run", fn.__name__, on_error))

        def close(self):
            calls.append((self.name, "close"))

    C._close(Fake("client"), None)  # --scheduler: the client only
    assert calls == [("client", "close")]
    calls.clear()
    C._close(Fake("client"), Fake("cluster"))
    assert calls == [("client", "run", "quiet_heartbeat_at_close", "ignore"), ("client", "close"), ("cluster", "close")]

    worker_log = logging.getLogger("distributed.worker")
    seen = []
    handler = logging.Handler(logging.ERROR)
    handler.emit = lambda record: seen.append(record.getMessage())
    before = list(worker_log.filters)
    worker_log.addHandler(handler)
    try:
        C.quiet_heartbeat_at_close()
        C.quiet_heartbeat_at_close()  # once per worker, however often it is run
        assert len(worker_log.filters) == len(before) + 1
        try:
            raise OSError("Stream is closed")
        except OSError:
            worker_log.exception("Failed to communicate with scheduler during heartbeat.")
            worker_log.exception("Unexpected exception during heartbeat. Closing worker.")
        assert seen == ["Unexpected exception during heartbeat. Closing worker."]
    finally:
        worker_log.removeHandler(handler)
        worker_log.filters[:] = before
