"""The Zenoh Recorder under hostile keys and failing disks (issue 10): it writes only inside its directory,
counts what it refuses, drops or fails to write, never dies, never truncates an earlier recording.

The recorder is driven through `Recorder.offer` (what its Zenoh callbacks call) with a stand-in session, so no
router is needed: the properties are about the writer, not about Zenoh delivery (tests/test_zenoh_tools.py).
"""

from __future__ import annotations

import json
import os
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gcs_scripts.recording import read_mcap
from gcs_scripts.report_data import load_recording
from gcs_scripts.telemetry import META_FILE, Recorder, unsafe_key_part


class _Sub:
    def undeclare(self) -> None:
        pass


class _Session:
    """What Recorder.start() needs of a zenoh.Session; samples arrive through Recorder.offer instead."""

    def declare_subscriber(self, *a, **k):
        return _Sub()

    def liveliness(self):
        return self


def _recorder(directory, **kw) -> Recorder:
    return Recorder(directory, session=_Session(), **kw).start()


def _sample(key: str, payload: bytes = b'{"t_s": 0}') -> tuple:
    return (time.time(), key, "put", payload, "application/json")


def _files_under(root) -> set[str]:
    return {os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs}


_part = st.one_of(
    st.sampled_from(["..", ".", "", "\x00", "a\x00b", "a\\b", "1", "state", ".hidden", "x" * 70, "é", " ", "-1"]),
    st.text(max_size=8),
)
_key = st.one_of(
    st.lists(_part, min_size=1, max_size=4).map(lambda ps: "quadsil/" + "/".join(ps)),
    st.lists(_part, min_size=1, max_size=4).map("/".join),
    st.text(max_size=40),
)


@settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_key, min_size=1, max_size=25))
def test_any_keys_stay_inside_the_recording_and_every_sample_is_written_or_counted(tmp_path_factory, keys):
    base = tmp_path_factory.mktemp("r")
    rec_dir = base / "rec"
    rec = _recorder(rec_dir)
    for key in keys:
        rec.offer("s", _sample(key))
        rec.offer("a", (time.time(), key, "put", b"", ""))
    counts = rec.stop()
    problems = rec.problems
    # every offered sample is written once or counted once: none vanishes
    assert sum(counts.values()) + problems["refused"] + problems["write_errors"] + problems["dropped"] == 2 * len(keys)
    assert problems["write_errors"] == 0 and problems["dropped"] == 0  # safe names never fail on a sane disk
    assert _files_under(base) == {f"rec/{p}" for p in _files_under(rec_dir)}  # nothing outside rec/
    for path in _files_under(rec_dir):
        assert all(part and not part.startswith(".") for part in path.split(os.sep)), path
    meta = json.loads((rec_dir / META_FILE).read_text())
    assert meta["counts"] == counts and meta["problems"] == problems


@pytest.mark.parametrize("part", ["..", ".", "", "a\x00", "a/b", "a\\b", ".x", "x" * 65])
def test_unsafe_key_parts_are_refused(part):
    assert unsafe_key_part(part)


@pytest.mark.parametrize("part", ["1", "255", "state", "control_2", "a-b.c"])
def test_safe_key_parts_are_kept(part):
    assert unsafe_key_part(part) == ""


def test_dot_dot_sysid_is_refused_and_counted_not_written_outside(tmp_path):
    rec = _recorder(tmp_path / "rec")
    rec.offer("s", _sample("quadsil/../state"))
    rec.offer("s", _sample("quadsil/1/../../../etc"))
    rec.offer("s", _sample("quadsil/1/state"))
    assert rec.stop() == {"1/state": 1}
    assert rec.problems["refused"] == 2
    assert _files_under(tmp_path) == {"rec/meta.json", "rec/1/state.jsonl"}


def test_an_existing_recording_is_moved_aside_never_truncated(tmp_path):
    first = _recorder(tmp_path / "rec")
    first.offer("s", _sample("quadsil/1/state", b'{"t_s": 1}'))
    first.stop()
    old = (tmp_path / "rec" / "1" / "state.jsonl").read_text()
    second = _recorder(tmp_path / "rec")
    second.offer("s", _sample("quadsil/1/state", b'{"t_s": 2}'))
    second.stop()
    assert second.rotated_to == tmp_path / "rec.1"
    assert (tmp_path / "rec.1" / "1" / "state.jsonl").read_text() == old
    assert '"t_s": 2' in (tmp_path / "rec" / "1" / "state.jsonl").read_text()
    with pytest.raises(FileExistsError, match="holds a recording"):
        _recorder(tmp_path / "rec", existing="refuse")
    assert '"t_s": 2' in (tmp_path / "rec" / "1" / "state.jsonl").read_text()


def test_a_symlinked_directory_is_refused(tmp_path):
    (tmp_path / "elsewhere").mkdir()
    os.symlink(tmp_path / "elsewhere", tmp_path / "rec")
    with pytest.raises(FileExistsError, match="symlink"):
        _recorder(tmp_path / "rec")


def test_a_restarted_recorder_appends_to_its_own_files(tmp_path):
    rec = _recorder(tmp_path / "rec")
    rec.offer("s", _sample("quadsil/1/state"))
    rec.stop()
    rec.start()
    rec.offer("s", _sample("quadsil/1/state"))
    rec.stop()
    assert rec.rotated_to is None
    assert len((tmp_path / "rec" / "1" / "state.jsonl").read_text().splitlines()) == 2


def test_a_full_queue_drops_and_counts_instead_of_growing(tmp_path):
    rec = Recorder(tmp_path / "rec", session=_Session(), max_queue=10)  # not started: nothing drains the queue
    for _ in range(25):
        rec.offer("s", _sample("quadsil/1/state"))
    assert rec.problems["dropped"] == 15 and rec._queue.qsize() == 10


def test_too_many_topics_are_refused_not_opened(tmp_path):
    rec = _recorder(tmp_path / "rec", max_files=3)
    for n in range(10):
        rec.offer("s", _sample(f"quadsil/1/t{n}"))
    assert sum(rec.stop().values()) == 3 and rec.problems["refused"] == 7


def test_a_writer_error_is_counted_and_reported_and_the_recorder_goes_on(tmp_path, capsys, monkeypatch):
    rec = _recorder(tmp_path / "rec")
    real = rec._file
    calls = {"n": 0}

    def failing(sysid, name):
        calls["n"] += 1
        if calls["n"] <= 3:
            raise OSError(28, "No space left on device")
        return real(sysid, name)

    monkeypatch.setattr(rec, "_file", failing)
    for _ in range(5):
        rec.offer("s", _sample("quadsil/1/state"))
    assert rec.stop() == {"1/state": 2}
    assert rec.problems["write_errors"] == 3
    err = capsys.readouterr().err
    assert err.count("No space left on device") == 1  # said once, counted every time
    assert json.loads((tmp_path / "rec" / META_FILE).read_text())["problems"]["write_errors"] == 3


def test_meta_json_is_replaced_atomically_leaving_no_temp_files(tmp_path, monkeypatch):
    rec = _recorder(tmp_path / "rec")
    before = (tmp_path / "rec" / META_FILE).read_text()

    def boom(fd):
        raise OSError(5, "I/O error")

    monkeypatch.setattr(os, "fsync", boom)
    with pytest.raises(OSError):
        rec._write_meta(stopped_s=1.0)
    assert (tmp_path / "rec" / META_FILE).read_text() == before
    monkeypatch.undo()
    rec.stop()
    assert sorted(os.listdir(tmp_path / "rec")) == [META_FILE]


# --- the same recorder writing MCAP (format="mcap", gcs_scripts.recording) ----------------------------------


@settings(max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(_key, min_size=1, max_size=25), st.lists(st.binary(max_size=40), min_size=1, max_size=5))
def test_mcap_any_keys_and_payloads_are_written_or_counted_in_one_file(tmp_path_factory, keys, payloads):
    """Hostile keys are refused as for JSON Lines; any payload (not JSON, not an object, binary) is kept on a
    channel of its own; the file reads back with exactly the written samples, and nothing else is created."""
    base = tmp_path_factory.mktemp("m")
    rec = _recorder(base / "rec", format="mcap")
    for i, key in enumerate(keys):
        rec.offer("s", _sample(key, payloads[i % len(payloads)]))
        rec.offer("a", (time.time(), key, "put", b"", ""))
    counts = rec.stop()
    problems = rec.problems
    assert sum(counts.values()) + problems["refused"] == 2 * len(keys)
    assert problems["write_errors"] == 0 and problems["dropped"] == 0
    assert _files_under(base) == {"rec/meta.json", "rec/recording.mcap"}
    got = read_mcap(base / "rec" / "recording.mcap")
    assert got.complete and not got.notes and got.messages == sum(counts.values())


def test_mcap_a_restarted_recorder_starts_the_next_file_and_both_are_read(tmp_path):
    rec = _recorder(tmp_path / "rec", format="mcap")
    rec.offer("s", _sample("quadsil/1/state", b'{"t_s": 1}'))
    rec.stop()
    rec.start()
    rec.offer("s", _sample("quadsil/1/state", b'{"t_s": 2}'))
    rec.stop()
    assert sorted(os.listdir(tmp_path / "rec")) == ["meta.json", "recording-1.mcap", "recording.mcap"]
    assert list(load_recording(tmp_path / "rec").topic(1, "state").t_s) == [1.0, 2.0]


def test_mcap_an_unknown_format_is_refused():
    with pytest.raises(ValueError, match="format must be one of mcap, jsonl"):
        Recorder("unused", session=_Session(), format="csv")


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.sampled_from("sa"), _key), min_size=1, max_size=60))
def test_the_writers_remembered_routes_are_what_the_key_says_and_stay_bounded(tmp_path_factory, keyed):
    """The writer remembers each key's file, count key and verdict (Recorder._route). Oracle: the same computed
    afresh from the key (split_key, topic_file, unsafe_key_part, unsafe_topic), for any key, asked in any order
    and again, with a memory of 8 keys (the bound applies: the oldest go, the answers stay right)."""
    from gcs_scripts import telemetry as T

    rec = Recorder(tmp_path_factory.mktemp("r") / "rec", session=_Session())
    old = T.ROUTES_KEPT
    T.ROUTES_KEPT = 8
    try:
        for what, key in keyed + keyed[::-1]:
            sysid, topic = T.split_key(key)
            if what == "a":
                want = (sysid, T.ALIVE_FILE, f"{sysid}/alive", T.unsafe_key_part(sysid) or T.unsafe_topic("alive"))
            else:
                want = (sysid, T.topic_file(topic), f"{sysid}/{topic}",
                        T.unsafe_key_part(sysid) or T.unsafe_topic(topic))
            assert rec._route(what, key) == want
            assert len(rec._routes) <= 8
    finally:
        T.ROUTES_KEPT = old
