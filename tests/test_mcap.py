"""MCAP recordings (`quadsil telemetry --record DIR`, the default format; gcs_scripts.recording): standard readers
open them, every message is valid against its channel's JSON Schema, and a killed recorder leaves a file that
`quadsil report` reads as far as it goes and says so (docs/telemetry.md, "Recording formats").

- In-process (no router): the writer's layout read back with the `mcap` package's own reader; the synthetic
  flight of tests/test_report.py scores the same from MCAP as from JSON Lines; a recording cut at every byte
  offset of its last chunks is read up to the last complete chunk, never raising; non-JSON payloads and
  deletes are kept beside the data, not lost.
- One real vehicle (simulator + autopilot, `--speed 0`) publishing to an in-process Zenoh router, flying the
  small case-2 square with `fly` while two `quadsil telemetry --record` processes record it: one stopped
  by SIGTERM (a closed file: summary, statistics), one SIGKILLed mid-flight (no summary).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import zenoh
from conftest import stop_process
from mcap.reader import make_reader
from test_fuzz_recorder import _Session  # a zenoh.Session stand-in: samples arrive through Recorder.offer
from test_report import flight_records, write_recording

from autopilot.control import Reference, make_controller, measurement
from autopilot.control.gains import KINDS
from gcs_scripts import report as rp
from gcs_scripts.fly_rectangle import fly
from gcs_scripts.recording import MCAP_FILE, META_NAME, McapRecordingWriter, read_mcap
from gcs_scripts.report_data import load_recording
from gcs_scripts.telemetry import Recorder
from quadsil_common import schemas
from quadsil_common.telemetry import encode_record
from quadsil_common.zenoh_config import client_config_json5, endpoint, free_local_port, router_config

REPO = Path(__file__).resolve().parents[1]
SQUARE = dict(case="case2", size_m=2.0, altitude_m=2.0, speed_m_s=1.0)  # as tests/test_telemetry_sil.py
FLUSH_S = 0.5  # McapRecordingWriter.flush_every_s: what a SIGKILL may cost at most (+ the writer's 0.2 s wake)


def _validators(reader_schemas) -> dict[int, jsonschema.Draft202012Validator]:
    return {sid: jsonschema.Draft202012Validator(json.loads(s.data)) for sid, s in reader_schemas.items()}


def _mcap_from_records(path: Path, vehicles: dict[int, list[dict[str, list[dict]]]]) -> None:
    """The records of tests/test_report.py written as the recorder writes MCAP (receive order = list order)."""
    w = McapRecordingWriter(path)
    i = 0
    for sysid, flights in vehicles.items():
        for fl in flights:
            for topic, recs in fl.items():
                for r in recs:
                    i += 1
                    w.write_sample(1.7e9 + i * 0.001, f"quadsil/{sysid}/{topic}", "put", json.dumps(r).encode(),
                                   "application/json")
        w.write_alive(1.7e9, f"quadsil/{sysid}/alive/autopilot", "put")
    w.close({"format": "mcap"})


# --- in-process --------------------------------------------------------------------------------------------


def test_the_mcap_reader_sees_a_channel_with_its_schema_per_key(tmp_path):
    rec = Recorder(tmp_path / "rec", session=_Session(), format="mcap").start()
    t0 = time.time()
    for i in range(3):
        body = {"schema": 1, "tx_seq": i, "tx_dropped": 0, "t_s": 0.02 * i, "mode": "Hold"}
        payload = json.dumps(body, separators=(",", ":")).encode()  # compact, as TelemetryPublisher encodes
        rec.offer("s", (t0 + i, "quadsil/7/status", "put", payload, "application/json"))
    rec.offer("a", (t0, "quadsil/7/alive/autopilot", "put", b"", ""))
    rec.offer("s", (t0, "quadsil/7/weird", "put", b"\xff not json", "zenoh/bytes"))
    rec.offer("s", (t0, "quadsil/7/status", "delete", b"", ""))
    counts = rec.stop()
    assert counts == {"7/status": 4, "7/alive": 1, "7/weird": 1}
    with open(tmp_path / "rec" / MCAP_FILE, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == 6
        chans = {(c.topic, c.message_encoding): c for c in summary.channels.values()}
        assert set(chans) == {("quadsil/7/status", "json"), ("quadsil/7/alive/autopilot", "json"),
                              ("quadsil/7/weird", "zenoh/bytes"), ("quadsil/7/status", "quadsil/delete")}
        status = chans[("quadsil/7/status", "json")]
        sch = summary.schemas[status.schema_id]
        assert (sch.name, sch.encoding, json.loads(sch.data)) == ("quadsil.status", "jsonschema",
                                                                  schemas.schema("status"))
        assert status.metadata == {"sysid": "7", "topic": "status"}
        assert summary.schemas[chans[("quadsil/7/alive/autopilot", "json")].schema_id].name == "quadsil.alive"
        assert chans[("quadsil/7/weird", "zenoh/bytes")].schema_id == 0  # no schema: not a JSON record
        msgs = [(c.topic, m) for _, c, m in reader.iter_messages(log_time_order=False)]
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    got = [(m.sequence, m.log_time, m.publish_time) for t, m in msgs if t == "quadsil/7/status" and m.data]
    # sequence = tx_seq; log_time = receive time (unix ns); publish_time = the record's simulated t_s (ns)
    assert got == [(i, round((t0 + i) * 1e9), round(0.02 * i * 1e9)) for i in range(3)]
    assert json.loads(meta[META_NAME]["counts"]) == counts
    assert json.loads((tmp_path / "rec" / "meta.json").read_text())["format"] == "mcap"
    loaded = load_recording(tmp_path / "rec")
    assert len(loaded.topic(7, "status")) == 3 and loaded.processes["7"]["autopilot"][0][1] is True
    assert any("quadsil/7/weird (zenoh/bytes)" in n for n in loaded.notes)  # kept, and said not loaded


def test_a_json_payload_no_parser_can_take_is_kept_beside_the_json_channel(tmp_path):
    """A nesting deeper than any parser's stack (json.loads raised RecursionError: the sample was lost as a
    write error) and a NaN literal are recorded, on the key's channel of their own encoding, not as records."""
    rec = Recorder(tmp_path / "rec", session=_Session(), format="mcap").start()
    for payload in (b"[" * 5000 + b"]" * 5000, b'{"t_s":NaN}'):
        rec.offer("s", (time.time(), "quadsil/7/status", "put", payload, "application/json"))
    assert rec.stop() == {"7/status": 2}
    assert json.loads((tmp_path / "rec" / "meta.json").read_text())["problems"]["write_errors"] == 0
    with open(tmp_path / "rec" / MCAP_FILE, "rb") as f:
        chans = {c.message_encoding for _, c, _ in make_reader(f).iter_messages()}
    assert chans == {"application/json"}  # not the "json" channel, whose messages must be records


def test_report_scores_an_mcap_recording_as_the_same_jsonl_one(tmp_path):
    vehicles = {1: [flight_records("adaptive", 0.3)], 2: [flight_records("pid", 0.8)]}
    jsonl = rp.report(write_recording(tmp_path / "jsonl", vehicles), figures=False, out=lambda s: None)
    (tmp_path / "mcap").mkdir()
    _mcap_from_records(tmp_path / "mcap" / MCAP_FILE, vehicles)
    lines: list[str] = []
    from_mcap = rp.report(tmp_path / "mcap", figures=False, out=lines.append)
    np.testing.assert_equal([f.metrics.as_dict() for f in from_mcap.flights],  # bit for bit (NaN = NaN)
                            [f.metrics.as_dict() for f in jsonl.flights])
    assert [f.legs for f in from_mcap.flights] == [f.legs for f in jsonl.flights]
    assert not any(line.startswith("note:") for line in lines)  # a closed file: nothing to say
    one_file = rp.report(tmp_path / "mcap" / MCAP_FILE, figures=False, out=lambda s: None)  # a .mcap file too
    np.testing.assert_equal([f.metrics.as_dict() for f in one_file.flights],
                            [f.metrics.as_dict() for f in jsonl.flights])


def test_a_cut_file_is_read_up_to_its_last_complete_chunk(tmp_path):
    """A recorder killed at any moment: every cut of the file reads without raising, as many messages as its
    complete chunks hold (the writer flushes a chunk each FLUSH_S; here one chunk per 100 messages)."""
    path = tmp_path / "full.mcap"
    w = McapRecordingWriter(path, flush_every_s=0.0)
    ends = []  # file size after each flushed chunk
    for i in range(500):
        body = json.dumps({"schema": 1, "tx_seq": i, "tx_dropped": 0, "t_s": i * 0.02}).encode()
        w.write_sample(1.7e9 + i * 0.02, "quadsil/1/state", "put", body, "application/json", i)
        if i % 100 == 99:
            w.maybe_flush(force=True)
            ends.append(path.stat().st_size)
    w.close({})
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    read_at: dict[int, int] = {}
    for size in [*range(0, 64), *range(ends[0] - 40, ends[0] + 40), ends[-1] - 1, ends[-1], len(data) - 1]:
        cut.write_bytes(data[:size])
        got = read_mcap(cut)  # never raises
        read_at[size] = got.messages
        assert got.notes and (size > ends[-1] or not got.complete)  # (a cut in the closing magic: footer read)
        seqs = [r["tx_seq"] for _, r in got.samples.get("quadsil/1/state", [])]
        assert seqs == list(range(len(seqs)))  # a prefix, in order
    sizes = sorted(read_at)
    assert [read_at[x] for x in sizes] == sorted(read_at[x] for x in sizes)  # longer files never read less
    assert {v % 100 for v in read_at.values()} == {0}  # whole chunks, never part of one
    assert read_at[ends[0]] == 100 and read_at[ends[-1]] == 500 and read_at[63] == 0
    assert "not closed by its recorder" in read_mcap(cut).notes[0]
    cut.write_bytes(b"not an mcap file at all")
    assert "not an MCAP file" in read_mcap(cut).notes[0]
    full = read_mcap(path)
    assert full.complete and full.messages == 500 and not full.notes


def test_the_schemas_refuse_what_docs_telemetry_md_does_not_allow():
    """Each shipped schema accepts a documented record and refuses each kind of mistake (so a validation
    that passes means something)."""
    common = {"schema": 1, "tx_seq": 0, "tx_dropped": 0, "t_s": 1.0}
    v3 = [0.1, -0.2, 0.3]
    state = {**common, "time_usec": 1_000_000, "p_ned_m": v3, "v_ned_m_s": v3, "q_wxyz": [1.0, 0.0, 0.0, 0.0],
             "euler_rad": v3, "omega_frd_rad_s": v3, "specific_force_frd_m_s2": [0.0, 0.0, -9.81], "landed": True,
             "crashed": False, "link": "lockstep"}
    control = {**common, "mode": "Hold", "armed": False, "controller": "adaptive", "p_ned_m": v3, "v_ned_m_s": v3,
               "euler_rad": v3, "omega_frd_rad_s": v3, "p_ref_ned_m": v3, "psi_ref_rad": 0.0,
               "motor_cmd": [0.0] * 4, "state_source": "truth"}
    mission = {**common, "event": "ItemReached", "seq": 3}

    def ok(topic, rec) -> bool:
        return jsonschema.Draft202012Validator(schemas.schema(topic)).is_valid(rec)

    assert ok("state", state) and ok("control", control) and ok("mission", mission)
    assert ok("state", {**state, "p_ned_m": [None, 0.0, 0.0]})  # a NaN arrives as null (docs)
    assert ok("control", {**control, "state_source": "ekf", "true_p_ned_m": v3})
    refused = [
        ("state", {**state, "undocumented": 1}),  # a new field needs its line in the schema
        ("state", {**state, "p_ned_m": [0.0, 0.0]}),  # vector length
        ("state", {**state, "link": "bogus"}),  # enum
        ("state", {**state, "landed": 1}),  # bool, not a number
        ("state", {k: x for k, x in state.items() if k != "tx_seq"}),  # the sequence numbers are required
        ("state", {**state, "schema": 2}),  # another schema version
        ("control", {**control, "p_d_ned_m": v3}),  # internals come all together
        ("control", {**control, "true_p_ned_m": v3}),  # the truth only beside the EKF's estimate
        ("control", {**control, "controller": "mpc"}),
        ("mission", {**common, "event": "ItemReached"}),  # an event's data
        ("mission", {**mission, "reason": "x"}),  # another event's field
        ("mission", {**common, "event": "Teleported"}),
    ]
    assert [(t, r) for t, r in refused if ok(t, r)] == []


# --- a real vehicle ----------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def router():
    port = free_local_port()
    r = zenoh.open(router_config(port))
    try:
        yield endpoint(port)
    finally:
        r.close()


@pytest.fixture(scope="module")
def vehicle(router, module_vehicle_factory, tmp_path_factory):
    cfg = tmp_path_factory.mktemp("zenoh") / "sim-client.json5"
    cfg.write_text(client_config_json5([router]))
    return module_vehicle_factory(scenario="ground", speed="0", ap_args=("--zenoh", router),
                                  sim_args=("--telemetry-rate", "50", "--zenoh-config", str(cfg)))


def _recorder(router: str, directory: Path, log: Path) -> subprocess.Popen:
    """`quadsil telemetry --record DIR` as a user runs it (MCAP, the default)."""
    with open(log, "w") as out:
        return subprocess.Popen(
            [sys.executable, "-m", "quadsil", "telemetry", "--connect", router, "--record", str(directory),
             "--duration", "120", "--interval", "5"],
            cwd=REPO, env=dict(os.environ, PYTHONUNBUFFERED="1"), stdout=out, stderr=subprocess.STDOUT,
        )


@pytest.fixture(scope="module")
def recorded(vehicle, router, tmp_path_factory):
    """The square flown while recorder A (stopped by SIGTERM after landing) and B (SIGKILLed in flight) record."""
    d = tmp_path_factory.mktemp("mcap")
    a = _recorder(router, d / "a", d / "a.log")
    b = _recorder(router, d / "b", d / "b.log")
    try:
        deadline = time.monotonic() + 90.0  # the vehicle's start (JIT cache load) on a loaded 2-core machine
        while not all((d / x / MCAP_FILE).exists() and read_mcap(d / x / MCAP_FILE).messages > 50 for x in "ab"):
            assert time.monotonic() < deadline, (d / "a.log").read_text() + (d / "b.log").read_text()
            assert a.poll() is None and b.poll() is None and vehicle.ap.poll() is None
            time.sleep(0.2)
        killed_at: list[float] = []

        def kill_b() -> None:
            killed_at.append(time.time())
            os.kill(b.pid, signal.SIGKILL)

        timer = threading.Timer(4.0, kill_b)  # in flight: the square's legs take ~3 s of wall time
        timer.start()
        lines: list[str] = []
        result = fly(f"udpin:127.0.0.1:{vehicle.api_remote}", **SQUARE, timeout_s=90.0, target_system=vehicle.sysid,
                     out=lines.append)
        timer.join()
        time.sleep(0.5)  # the landed vehicle's last samples
        a.send_signal(signal.SIGTERM)
        assert a.wait(timeout=15.0) == 0, (d / "a.log").read_text()
        assert b.wait(timeout=5.0) == -signal.SIGKILL
    finally:
        for p in (a, b):
            stop_process(p)
    return d, result, killed_at[0]


def test_a_flight_recorded_in_mcap_reads_back_valid(recorded):
    """The done-when of issue 15: every topic a channel with a schema, every message valid against it."""
    d, result, _ = recorded
    with open(d / "a" / MCAP_FILE, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "a recorder stopped by SIGTERM closes its file"
        validators = _validators(summary.schemas)
        topics = {c.topic: c for c in summary.channels.values()}
        want = {f"quadsil/1/{t}" for t in schemas.TOPICS}
        want |= {f"quadsil/1/alive/{p}" for p in ("simulator", "autopilot")}
        assert want <= set(topics), sorted(topics)
        for c in summary.channels.values():
            sch = summary.schemas[c.schema_id]  # every channel has a schema: JSON Schema, the shipped one
            topic = c.metadata["topic"] if "/alive/" not in c.topic else schemas.ALIVE
            assert (c.message_encoding, sch.encoding) == ("json", "jsonschema")
            assert json.loads(sch.data) == schemas.schema(topic)
        n, bad, t_s = 0, [], {}
        for _, channel, message in reader.iter_messages(log_time_order=False):
            n += 1
            rec = json.loads(message.data)
            errors = list(validators[channel.schema_id].iter_errors(rec))
            if errors:
                bad.append(f"{channel.topic}: {errors[0].message[:120]}")
            t_s.setdefault(channel.topic, []).append(rec.get("t_s"))
        assert n == summary.statistics.message_count and not bad[:5]
    span = t_s["quadsil/1/state"][-1] - t_s["quadsil/1/state"][0]
    assert span >= 10.0, f"{span:.1f} s of simulated time"  # the flight: takeoff .. landing, ~15 s
    assert len(t_s["quadsil/1/state"]) == pytest.approx(50.0 * span + 1, abs=1)  # 50 Hz, none lost
    print(f"\nMCAP recording: {n} messages, {span:.1f} s of simulated time, "
          f"{(d / 'a' / MCAP_FILE).stat().st_size} bytes")
    # the whole flight is in it (report on MCAP: test_report_scores_an_mcap_recording_as_the_same_jsonl_one)
    with open(d / "a" / MCAP_FILE, "rb") as f:
        events = [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=["quadsil/1/mission"])]
    reached = [e["seq"] for e in events if e["event"] == "ItemReached"]
    assert reached == list(range(len(result.items))) and events[-1]["event"] == "MissionComplete"


def test_a_killed_recorder_leaves_what_it_had_flushed(recorded):
    d, _, killed_s = recorded
    cut = read_mcap(d / "b" / MCAP_FILE)
    full = read_mcap(d / "a" / MCAP_FILE)
    assert not cut.complete and "not closed by its recorder" in cut.notes[0]
    seq_b = [r["tx_seq"] for _, r in cut.samples["quadsil/1/state"]]
    seq_a = {r["tx_seq"] for _, r in full.samples["quadsil/1/state"]}
    assert seq_b and set(seq_b) <= seq_a  # the same records
    last_rx = max(rx for rows in cut.samples.values() for rx, _ in rows)
    lost_s = killed_s - last_rx
    print(f"\nSIGKILLed recorder: {cut.messages} messages read, the last received {lost_s:.2f} s before the kill")
    assert lost_s < 1.5 * (FLUSH_S + 0.2 + 0.3)  # a flush period, the writer's wake, the queue (measured ~0.5)
    lines: list[str] = []
    try:
        rp.report(d / "b", figures=False, out=lines.append)
    except rp.ReportError as e:
        lines.append(str(e))
    assert lines[0].startswith("note: recording.mcap: not closed by its recorder")  # said first
    assert np.isfinite(cut.samples["quadsil/1/state"][-1][1]["t_s"])


@pytest.mark.parametrize("kind", KINDS)
def test_every_controller_kinds_control_record_is_valid(kind):
    """The control record as the autopilot publishes it (autopilot/telemetry_out.publish_step: the fixed fields,
    then the controller's internals(), encoded by quadsil_common.telemetry) validates for every kind, so a SIL
    flight with CTRL_TYPE of any kind records valid samples (the se3 kind once lacked its e_R and enum entry)."""
    c = make_controller(kind)
    meas = measurement([0.0, 0.0, -5.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.3], [0.0, 0.0, 0.0])
    ref = Reference(np.array([0.5, 0.0, -5.0]), 0.3)
    c.reset(meas, ref)
    c.step(meas, ref)
    rec = {"t_s": 0.004, "mode": "Hold", "armed": True, "p_ned_m": meas.p_ned_m, "v_ned_m_s": meas.v_ned_m_s,
           "euler_rad": meas.euler_rad, "omega_frd_rad_s": meas.omega_frd_rad_s, "p_ref_ned_m": ref.p_ned_m,
           "psi_ref_rad": 0.3, "motor_cmd": [0.5] * 4, "controller": kind, **c.internals(), "state_source": "truth"}
    doc = json.loads(encode_record(rec, (0, 0)))
    errors = [e.message for e in jsonschema.Draft202012Validator(schemas.schema("control")).iter_errors(doc)]
    assert errors == []
