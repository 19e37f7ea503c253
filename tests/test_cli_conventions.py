"""Every user-facing command takes -v/-q; info lines on stdout, warnings and errors on stderr; -q keeps the results.

In process and cheap (the failing paths fail before anything starts; `paper` flies one 2-s run, `tune` a stand-in
cost), except the Ctrl-C test, which starts `quadsil montecarlo` with a tiny budget and stops it by pid.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from quadsil.cli import COMMANDS
from quadsil_common import cli_logging

REPO = Path(__file__).resolve().parents[1]
# every command of `quadsil`, plus the two tools started as `python -m`
MAINS = {**COMMANDS, "plotjuggler-relay": "gcs_scripts.plotjuggler_relay", "zenoh-router": "quadsil.zenoh_router"}


def _main(target: str):
    module, _, func = target.partition(":")
    return getattr(importlib.import_module(module), func or "main")


@pytest.fixture(autouse=True)
def _restore_logging():
    yield
    cli_logging.reset_logging()  # the next test module sees logging as it was


@pytest.mark.parametrize("name", sorted(MAINS))
def test_help_shows_verbose_and_quiet(name, capsys):
    with pytest.raises(SystemExit) as e:
        _main(MAINS[name])(["--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "-v, --verbose" in out and "-q, --quiet" in out, out


@pytest.mark.parametrize("name", sorted(set(MAINS) - {"up"}))  # `up` counts -v and -q on its own (launcher)
def test_verbose_and_quiet_together_is_a_usage_error(name, capsys):
    argv = ["/nonexistent"] if name in ("report", "campaign") else []  # their positional argument
    with pytest.raises(SystemExit) as e:
        _main(MAINS[name])([*argv, "-v", "-q"])
    assert e.value.code == 2  # argparse's usage error
    assert "not allowed with argument" in capsys.readouterr().err


def test_levels_streams_and_the_libraries_lines(capsys):
    """INFO/DEBUG of ours to stdout as the bare message, WARNING+ to stderr as 'NAME: [warning: ]message'; the
    libraries' lines only from ERROR up by default (dask logs INFO to the root), from WARNING with -v."""
    ours, lib = logging.getLogger("quadsil_lab.x"), logging.getLogger("distributed.scheduler")
    lib.setLevel(logging.INFO)  # as distributed configures itself
    try:
        for argv, out, err in (
            ([], "info\n", "tool: warning: warn\ntool: error\ntool: lib error\n"),
            (["-q"], "", "tool: warning: warn\ntool: error\ntool: lib error\n"),
            (["-v"], "debug\ninfo\n", "tool: warning: warn\ntool: error\ntool: warning: lib warn\ntool: lib error\n"),
        ):
            cli_logging.setup_logging(cli_logging.add_verbosity(argparse.ArgumentParser()).parse_args(argv), "tool")
            ours.debug("debug")
            ours.info("info")
            ours.warning("warn")
            ours.error("error")
            lib.info("lib info")
            lib.warning("lib warn")
            lib.error("lib error")
            got = capsys.readouterr()
            assert (got.out, got.err) == (out, err), argv
    finally:
        lib.setLevel(logging.NOTSET)


def test_report_of_a_broken_file_is_one_line_on_stderr(tmp_path, capsys):
    """Nothing to report is exit 1 (gcs_scripts/report.py: 2 is for bad arguments), the reason on stderr."""
    from gcs_scripts import report

    (tmp_path / "x.mcap").write_bytes(b"garbage")
    for argv in ([str(tmp_path / "x.mcap")], [str(tmp_path / "x.mcap"), "-q"]):
        assert report.main(argv) == 1
        got = capsys.readouterr()
        assert got.err.startswith("quadsil report: ") and "holds no telemetry" in got.err, got.err
        assert got.err.count("\n") == 1 and "Traceback" not in got.err
        assert "not closed by its recorder" in got.out  # the note says what could not be read, even with -q


def test_report_quiet_keeps_the_table(tmp_path, capsys):
    from test_report import flight_records, write_recording

    from gcs_scripts import report

    rec = write_recording(tmp_path / "rec", {1: [flight_records("adaptive", 0.3)]})
    assert report.main([str(rec), "--no-figures", "--out", str(tmp_path / "a")]) == 0
    default = capsys.readouterr()
    assert report.main([str(rec), "--no-figures", "--out", str(tmp_path / "b"), "-q"]) == 0
    quiet = capsys.readouterr()
    assert "report of " in default.out and "report of " not in quiet.out  # chatter
    for text in ("rms_pos", "adaptive", "n/a = unavailable", "table: "):  # the product
        assert text in quiet.out and text in default.out, text
    assert quiet.err == default.err == ""


def _default_and_quiet(main, argv: list[str], capsys):
    """What ``main(argv)`` printed, then what ``main(argv + ["-q"])`` did (both must exit 0)."""
    assert main(argv) == 0
    default = capsys.readouterr()
    assert main([*argv, "-q"]) == 0
    return default, capsys.readouterr()


def test_paper_quiet_prints_only_the_tables(tmp_path, capsys):
    from quadsil_lab import paper

    argv = ["--cases", "case2", "--controllers", "pid", "--presets", "default", "--scenarios", "paper",
            "--duration", "2", "--no-figures", "--out", str(tmp_path)]
    default, quiet = _default_and_quiet(paper.main, argv, capsys)
    assert "done in" in default.out and "total " in default.out
    assert "done in" not in quiet.out and "total " not in quiet.out
    assert "case2  paper     pid" in quiet.out and "rms_pos paper [m]" in quiet.out
    assert quiet.err == default.err == ""  # stderr is not a terminal here: no progress bar


def test_tune_quiet_prints_the_results_not_the_search(tmp_path, monkeypatch, capsys):
    """A stand-in cost (the closed loop is tests/test_closed_loop.py's): 7 evaluations, no flight."""
    from quadsil_lab import tune

    monkeypatch.setattr(tune, "cost_of",
                        lambda kind, values, ref, seeds=(), scenarios=(): sum(v * v for v in values.values()))
    monkeypatch.setattr(tune, "held_out", lambda kind, values, ref, seeds, scenarios: 1.0)
    argv = ["--controllers", "pid", "--optimizer", "cma", "--evals", "7", "--rounds", "1", "--popsize", "3"]
    default, quiet = _default_and_quiet(tune.main, argv, capsys)
    assert "(best)" in default.out and "training trajectory" in default.out
    assert "(best)" not in quiet.out and "training trajectory" not in quiet.out
    assert "pid: train" in quiet.out and "test shipped" in quiet.out
    assert quiet.err == default.err == ""


def test_progress_bars_have_an_eta_on_a_terminal(tmp_path, monkeypatch, capsys):
    """As on a terminal (show_progress true unless -q): the bar on stderr, with elapsed<remaining; the results on
    stdout above it."""
    from quadsil_lab import paper, tune

    for module in (paper, tune):
        monkeypatch.setattr(module, "show_progress", lambda args: not args.quiet)
    monkeypatch.setattr(tune, "cost_of",
                        lambda kind, values, ref, seeds=(), scenarios=(): sum(v * v for v in values.values()))
    monkeypatch.setattr(tune, "held_out", lambda kind, values, ref, seeds, scenarios: 1.0)
    assert tune.main(["--controllers", "pid", "--optimizer", "cma", "--evals", "7", "--rounds", "1",
                      "--popsize", "3"]) == 0
    got = capsys.readouterr()
    assert "pid: " in got.err and "11/11" in got.err and "eval" in got.err, got.err  # 1 + 7 + 3 held-out scores
    assert "<00:00" in got.err and "pid: train" in got.out
    assert paper.main(["--cases", "case2", "--controllers", "pid", "--presets", "default", "--scenarios", "paper",
                       "--duration", "2", "--no-figures", "--out", str(tmp_path)]) == 0
    got = capsys.readouterr()
    assert "1.0/1 runs [" in got.err and "<00:00]" in got.err, got.err
    assert "case2  paper     pid" in got.out
    assert tune.main(["--controllers", "pid", "--optimizer", "cma", "--evals", "7", "--rounds", "1",
                      "--popsize", "3", "-q"]) == 0
    assert capsys.readouterr().err == ""  # -q: no bar


@pytest.mark.parametrize("name, argv, err", [
    ("fly", ["--size", "-4", "-q"], "quadsil fly: --size, --altitude and --speed must be > 0"),
    ("fly", ["--mission", "{tmp}/nope.plan", "-q"], "quadsil fly: FAILED: mission file {tmp}/nope.plan: no such file"),
    ("compare", ["--connect", "udpin:127.0.0.1:9", "--mission", "{tmp}/nope.plan", "--out", "{tmp}/c", "-q"],
     "quadsil compare: FAILED: mission file {tmp}/nope.plan: no such file"),
    ("telemetry", ["--connect", "tcp/10.1.2.3:7447", "-q"], "telemetry: "),
    ("plotjuggler-relay", ["--udp", "10.0.0.1:9870"], "plotjuggler relay: UDP target '10.0.0.1:9870' is not on"),
    ("zenoh-router", ["--config", "{tmp}/none.json5"], "zenoh router: cannot load Zenoh config"),
    ("campaign", ["{tmp}/none.toml", "-q"], "quadsil campaign: "),
    ("montecarlo", ["--report-only", "--out", "{tmp}/none.csv", "-q"],
     "quadsil montecarlo: no campaign table at {tmp}/none.csv"),
    ("demo", ["--size", "0", "-q"], "quadsil demo: --size, --altitude and --speed must be > 0"),
])
def test_errors_are_one_clear_line_on_stderr(name, argv, err, tmp_path, capsys):
    """Each fails before starting anything; nothing on stdout, no traceback."""
    rc = _main(MAINS[name])([a.format(tmp=tmp_path) for a in argv])
    got = capsys.readouterr()
    assert rc in (1, 2)
    assert got.err.startswith(err.format(tmp=tmp_path)), got.err
    assert got.err.count("\n") == 1 and "Traceback" not in got.err
    assert got.out == ""


def test_ctrl_c_stops_montecarlo_with_130_and_no_traceback(tmp_path):
    """SIGINT to the process group, as a terminal's Ctrl-C: the workers get it too. The command is started in a
    session of its own and stopped by its pid (its process group) in any case. 40 jobs: after the first is in the
    table the other 39 take ~11 s on one worker (measured: all 40 in 16.8 s with start-up), so the campaign is
    still running when the signal lands; an interrupted campaign stops without running them.

    The child starts with SIGINT's default disposition, as from a terminal: a suite started in the background by
    a non-interactive shell has SIGINT ignored (POSIX, no job control), a child inherits that, Python then never
    raises KeyboardInterrupt and the campaign ran to its end (exit 0, twice under `make test-loaded` run so)."""
    out = tmp_path / "mc.csv"
    before = signal.signal(signal.SIGINT, signal.default_int_handler)  # a handler (not SIG_IGN) is reset at exec
    try:
        proc = subprocess.Popen(
            [sys.executable, "-m", "quadsil", "montecarlo", "--per-cell", "20", "--cases", "case2", "--controllers",
             "pid", "adaptive", "--duration", "20", "--workers", "1", "--out", str(out)],
            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    finally:
        signal.signal(signal.SIGINT, before)
    try:
        deadline = time.monotonic() + 60.0  # start-up: dask's LocalCluster, the worker's JIT cache load
        while not out.exists():  # the first flight is in the table: the cluster runs the others
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no flight finished within 60 s"
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(10)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr and "KeyboardInterrupt" not in stderr, stderr
    assert stderr.strip().splitlines() == [f"quadsil montecarlo: interrupted: the finished flights are in {out}; "
                                           "the same command resumes"], stderr
    assert "campaign: 40 jobs" in stdout
