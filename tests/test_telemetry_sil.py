"""Zenoh telemetry of a real SIL vehicle (simulator + autopilot processes) in flight (docs/telemetry.md).

One Zenoh router (`python -m quadsil.zenoh_router`) on a free loopback port, one vehicle (the `conftest`
factory, `--speed 0`) whose simulator and autopilot are clients of it, and `gcs_scripts.fly_rectangle.fly` as
the ground station flying a small case-2 square (2 m at 1 m/s, takeoff to 2 m: ~18 s of simulated time):

- flight A, recorded by `gcs_scripts.telemetry.Recorder`: every record of every topic has the documented
  fields, types and units (checked by cross-topic physics: v = dp/dt, |specific force| = g at rest, rotor
  speeds near hover, thrust near m·g, the autopilot's measurement = the simulator's truth), the delivered
  rates in simulated time are the configured ones, the `control` stream has no gap and arrives in order,
  and the recording scores like `fly` (same legs; tolerance below);
- flight B, same vehicle, recorded too: the router is stopped three times in flight and restarted on the same
  port a second later each time; the vehicle does not notice (lockstep, mission, tracking), the recording has
  every mission event once and in order (MAVLink's), the streams' gaps are exactly the publishers' counted
  drops, and it scores like `fly`;
- flight C, a fresh vehicle whose telemetry points at a port with no router at all: the flight completes.

Every process is stopped by pid, also on failure (the router here, the vehicles by the conftest factory).
"""

from __future__ import annotations

import json
import math
import os
import queue
import re
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import timing
import zenoh
from conftest import stop_process

from gcs_scripts import report as rp
from gcs_scripts.fly_rectangle import FlightResult, fly
from gcs_scripts.gcs_client import GcsError
from gcs_scripts.report_data import Recording, load_recording
from gcs_scripts.telemetry import Recorder
from quadsil_common import schemas
from quadsil_common.mav import mavutil
from quadsil_common.metrics import euler_from_quaternion
from quadsil_common.zenoh_config import client_config, client_config_json5, endpoint, free_local_port

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
SYSID = 1
SQUARE = dict(case="case2", size_m=2.0, altitude_m=2.0, speed_m_s=1.0)  # legs 3..11 s, landed at ~15.4 s
STREAM_HZ = {"state": 50.0, "motors": 50.0, "control": 50.0, "status": 2.0}  # the defaults (docs)
MASS_KG, G_M_S2, V_MAX_V = 0.85, 9.81, 12.0  # Table 2 (the vehicle of the `ground` scenario)
HOVER_RAD_S = math.sqrt(MASS_KG * G_M_S2 / (4 * 54.2e-6))  # ω at hover, T = b Σ ω² = m g: ~196 rad/s
FLY_TIMEOUT_S = 90.0
OUTAGE_S = 1.0  # wall seconds without a router in flight B
RESTARTS = 3  # router restarts in flight B
# flight B's square: legs of 120 s of simulated time, so that the three restarts (~3 s of wall time each) fall in
# the flight at any pace seen (10 m legs ended after two restarts once the vehicle flew ~9x real time here)
B_SIZE_M = 30.0


# --- processes ---------------------------------------------------------------------------------------------


class RouterProcess:
    """`python -m quadsil.zenoh_router --port PORT` as a child process, restartable on the same port."""

    def __init__(self, port: int, log_dir: Path):
        self.port = port
        self.endpoint = endpoint(port)
        self.log_dir = log_dir
        self.proc: subprocess.Popen | None = None
        self.starts = 0

    def start(self, timeout_s: float = 15.0) -> tuple[float, float]:
        """Start it and wait until it says it listens; time.monotonic() of the spawn and of that line."""
        self.starts += 1
        spawned = time.monotonic()
        log = self.log_dir / f"router{self.starts}.log"
        with open(log, "w") as out:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "quadsil.zenoh_router", "--port", str(self.port), "--no-reuse"],
                cwd=REPO,
                env=dict(os.environ, PYTHONUNBUFFERED="1"),
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        deadline = time.monotonic() + timeout_s
        while "listening on" not in log.read_text():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                pytest.fail(f"the Zenoh router did not start on {self.endpoint}:\n{log.read_text()}")
            time.sleep(0.01)
        return spawned, time.monotonic()

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc)


@pytest.fixture(scope="module")
def router(tmp_path_factory):
    r = RouterProcess(free_local_port(), tmp_path_factory.mktemp("router"))
    r.start()
    try:
        yield r
    finally:
        r.stop()


def telemetry_args(ep: str, cfg_dir: Path) -> dict:
    """Both processes' options to publish to the router at `ep` (the simulator takes a config file only)."""
    cfg = cfg_dir / "sim-client.json5"
    cfg.write_text(client_config_json5([ep]))
    return {
        "ap_args": ("--zenoh", ep),
        "sim_args": ("--telemetry-rate", f"{STREAM_HZ['state']:g}", "--zenoh-config", str(cfg)),
    }


@pytest.fixture(scope="module")
def vehicle(router, module_vehicle_factory, tmp_path_factory):
    args = telemetry_args(router.endpoint, tmp_path_factory.mktemp("zenoh"))
    return module_vehicle_factory(scenario="ground", speed="0", **args)


@pytest.fixture(scope="module")
def session(router):
    conf = client_config([router.endpoint])
    conf.insert_json5("timestamping/enabled", "true")  # as `quadsil telemetry` opens it (docs/telemetry.md)
    s = zenoh.open(conf)
    try:
        yield s
    finally:
        s.close()


def fly_square(v, tlog: Path, lines: list[str], **overrides) -> FlightResult:
    """`fly` the square on vehicle `v`; a failure comes with the script's and the vehicle's output."""
    try:
        return fly(
            f"udpin:127.0.0.1:{v.api_remote}",
            **{**SQUARE, **overrides},
            tlog_path=tlog,
            timeout_s=FLY_TIMEOUT_S,
            target_system=v.sysid,
            out=lines.append,
        )
    except GcsError as e:
        sim = v.sim_log.read_text(errors="replace")[-2000:] if v.sim_log else ""
        pytest.fail(
            f"flight failed: {e}\n--- fly\n"
            + "\n".join(lines[-30:])
            + f"\n--- autopilot\n{v.ap_stderr()[-2000:]}\n--- simulator\n{sim}"
        )


def sim_problems(v) -> list[str]:
    """Lines of the simulator log that mean the lockstep was lost (it prints each state change)."""
    bad = ("autopilot lost", "back to free-run", "without lockstep", "address changed")
    text = v.sim_log.read_text(errors="replace")
    return [line for line in text.splitlines() if any(b in line for b in bad)]


# --- flight A: recorded ------------------------------------------------------------------------------------


@dataclass
class RecordedFlight:
    result: FlightResult
    rec: Recording
    directory: Path
    lines: list[str]
    counts: dict[str, int]
    wall_s: float

    def raw(self, topic: str) -> list[tuple[float, dict]]:
        return raw_records(self.directory, topic)


def raw_records(directory: Path, topic: str) -> list[tuple[float, dict]]:
    """(rx_s, record) of every line of `<sysid>/<topic>.jsonl` of a recording, in receive order."""
    out = []
    for line in (directory / str(SYSID) / f"{topic}.jsonl").read_text(encoding="utf-8").splitlines():
        obj = json.loads(line)
        out.append((obj["rx_s"], obj["rec"]))
    return out


@pytest.fixture(scope="module")
def flight_a(vehicle, session, tmp_path_factory) -> RecordedFlight:
    d = tmp_path_factory.mktemp("flight_a")
    rec = Recorder(d / "rec", session=session).start()
    try:
        # the subscription has reached the publishers once samples of both processes arrive (a ceiling, not a
        # bound: a start-up that recompiles a dropped numba cache on a loaded machine took > 30 s)
        deadline = time.monotonic() + 150.0
        while not all(rec.counts.get(f"{SYSID}/{t}", 0) > 10 for t in ("control", "state")):
            assert time.monotonic() < deadline, f"no telemetry from the vehicle: {rec.counts}"
            assert vehicle.ap.poll() is None and vehicle.sim.poll() is None, "a vehicle process died"
            time.sleep(0.05)
        lines: list[str] = []
        t0 = time.monotonic()
        result = fly_square(vehicle, d / "a.tlog", lines)
        wall = time.monotonic() - t0
        time.sleep(0.3)  # the last samples of the landed vehicle
    finally:
        counts = rec.stop()
    return RecordedFlight(result, load_recording(d / "rec"), d / "rec", lines, counts, wall)


# --- schema ------------------------------------------------------------------------------------------------
# The shipped JSON Schemas (quadsil_common/schemas, docs/telemetry.md "Records") are the one definition of every
# record's fields, types and units; the tests below add what a schema cannot say (physics across fields).

VALIDATORS = {t: jsonschema.Draft202012Validator(schemas.schema(t)) for t in schemas.TOPICS}


def schema_problems(rec: dict, topic: str) -> list[str]:
    """Where `rec` breaks its topic's shipped JSON Schema, and any null: a NaN in this nominal flight is a bug."""
    out = [f"{'/'.join(map(str, e.absolute_path)) or 'record'}: {e.message[:160]}"
           for e in VALIDATORS[topic].iter_errors(rec)]
    out += [f"{k} holds a null (NaN)" for k, v in rec.items() if v is None or (isinstance(v, list) and None in v)]
    return out


def _num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def test_the_shipped_schemas_are_valid_json_schemas():
    for topic in (*schemas.TOPICS, schemas.ALIVE):
        s = schemas.schema(topic)
        jsonschema.Draft202012Validator.check_schema(s)
        assert s["title"] == schemas.schema_name(topic) and s["type"] == "object"


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def check_records(records: list[dict], check) -> list[str]:
    problems = []
    for r in records:
        for p in check(r):
            problems.append(f"t_s={r.get('t_s')}: {p}")
    return problems


def test_state_records_follow_the_schema(flight_a):
    recs = [r for _, r in flight_a.raw("state")]

    def check(r):
        out = schema_problems(r, "state")
        if out:
            return out
        if abs(r["time_usec"] - r["t_s"] * 1e6) > 1.0:
            out.append(f"time_usec {r['time_usec']} is not t_s·1e6")
        if abs(np.linalg.norm(r["q_wxyz"]) - 1.0) > 1e-6:
            out.append("q_wxyz is not a unit quaternion")
        if np.abs(wrap(euler_from_quaternion(r["q_wxyz"])[0] - r["euler_rad"])).max() > 1e-6:
            out.append("euler_rad are not the ZYX angles of q_wxyz")
        # at rest: g, up (0.1: touchdown step). Held by the ground (a_ned 0), not lifting off: on the first steps
        # of a climb the vehicle is still on the ground plane with |v| < 1e-3 but accelerating (|f| 10.1, 2 of 11
        # module runs sampled that instant)
        held = not np.any(r["a_ned_m_s2"])
        if r["landed"] and np.linalg.norm(r["v_ned_m_s"]) < 1e-3 and held:
            f = r["specific_force_frd_m_s2"]
            if abs(np.linalg.norm(f) - G_M_S2) > 0.1 or f[2] > -9.0:
                out.append(f"specific force at rest {f} is not (0, 0, -g) m/s²")
        if r["crashed"]:
            out.append("crashed")
        return out

    assert not check_records(recs, check)[:5]
    t = np.array([r["t_s"] for r in recs])
    p = np.array([r["p_ned_m"] for r in recs])
    v = np.array([r["v_ned_m_s"] for r in recs])
    dp_dt = (p[2:] - p[:-2]) / (t[2:] - t[:-2])[:, None]
    assert np.median(np.abs(dp_dt - v[1:-1])) < 1e-3  # m and m/s, same frame (central differences at 50 Hz)
    assert np.abs(dp_dt - v[1:-1]).max() < 0.5  # at the corners' accelerations
    assert -p[:, 2].min() == pytest.approx(SQUARE["altitude_m"] + SQUARE["size_m"], abs=0.3)  # NED: up is −z
    links = [r["link"] for r in recs]
    first = links.index("lockstep")  # before it, at most the simulator's free-run start (until the first answer)
    assert set(links[:first]) <= {"free_run"} and set(links[first:]) == {"lockstep"}
    assert first <= len(links) // 10  # the flight itself was flown in lockstep


def test_motors_records_follow_the_schema(flight_a):
    recs = [r for _, r in flight_a.raw("motors")]

    def check(r):
        out = schema_problems(r, "motors")
        if out:
            return out
        cmd, volts, w = (np.array(r[k]) for k in ("motor_cmd_01", "voltage_v", "rotor_rad_s"))
        if cmd.min() < 0.0 or cmd.max() > 1.0:
            out.append(f"motor_cmd_01 {cmd} outside 0..1")
        if np.abs(volts - cmd * V_MAX_V).max() > 1e-9:
            out.append(f"voltage_v {volts} is not motor_cmd_01 · {V_MAX_V} V")
        if w.min() < 0.0:
            out.append(f"rotor_rad_s {w} negative")
        return out

    assert not check_records(recs, check)[:5]
    state = flight_a.rec.topic(SYSID, "state")
    motors = flight_a.rec.topic(SYSID, "motors")
    js, km = assert_paired(state.t_s, motors.t_s)  # published together, one pair per period
    airborne = ~state["landed"][js].astype(bool)
    assert airborne.sum() > 300
    hover = motors["rotor_rad_s"][km][airborne].mean()
    assert hover == pytest.approx(HOVER_RAD_S, rel=0.15)  # rad/s, not rpm (×9.5) nor rev/s (÷6.3)


def assert_paired(a_t_s, b_t_s) -> tuple[np.ndarray, np.ndarray]:
    """Two topics published together each period have the same simulated times, except that the recording's
    start and its stop may each fall between the two puts of one period (twice under a CPU hog: 993 state records
    with 992 motors, 996 with 995). Returns the indices of the paired records in each."""
    both, ia, ib = np.intersect1d(a_t_s, b_t_s, return_indices=True)
    assert len(both) > 0
    for t in (a_t_s, b_t_s):
        inner = t[(t >= both[0]) & (t <= both[-1])]
        assert np.array_equal(inner, both), "a period with one record of the two, inside the recording"
        assert len(t) - len(inner) <= 2, f"{len(t) - len(inner)} unpaired records at the recording's two ends"
    return ia, ib


def test_control_records_follow_the_schema(flight_a):
    recs = [r for _, r in flight_a.raw("control")]
    running = [r for r in recs if "p_d_ned_m" in r]

    def check(r):
        with_internals = "p_d_ned_m" in r  # the schema requires the adaptive controller's internals with it
        out = schema_problems(r, "control")
        if r.get("state_source") != "truth":  # docs/telemetry.md: this flight flies on ODOMETRY (EKF2_EN = 0)
            out.append(f"state_source {r.get('state_source')!r}")
        if out or not with_internals:
            return out
        if not r["armed"]:
            out.append("controller internals while disarmed")
        if np.abs(np.subtract(r["p_ned_m"], r["p_d_ned_m"]) - r["p_err_ned_m"]).max() > 1e-9:
            out.append("p_err_ned_m != p_ned_m - p_d_ned_m")
        if np.abs(wrap(np.subtract(r["euler_rad"], r["euler_d_rad"]) - r["z1_rad"])).max() > 1e-9:
            out.append("z1_rad != euler_rad - euler_d_rad")
        if np.abs(np.subtract(r["z1_rad"], r["alpha_rad"]) - r["e_rad"]).max() > 1e-9:
            out.append("e_rad != z1_rad - alpha_rad")
        if np.abs(np.divide(r["voltage_v"], V_MAX_V) - r["motor_cmd"]).max() > 1e-9:
            out.append("motor_cmd != voltage_v / v_max")
        if not 0.0 <= r["thrust_n"] <= 4 * MASS_KG * G_M_S2:
            out.append(f"thrust_n {r['thrust_n']}")
        return out

    assert not check_records(recs, check)[:5]
    assert len(running) > 500 and {r["controller"] for r in recs} == {"adaptive"}
    legs = [r for r in running if r["mode"] == "Mission" and -r["p_ref_ned_m"][2] > 1.0]
    assert np.mean([r["thrust_n"] for r in legs]) == pytest.approx(MASS_KG * G_M_S2, rel=0.2)  # N

    # the controller saw the simulator's truth (float32 on the HIL link), at the same simulated times
    ctrl, state, motors = (flight_a.rec.topic(SYSID, t) for t in ("control", "state", "motors"))
    common, ic, js = np.intersect1d(np.round(ctrl.t_s, 6), np.round(state.t_s, 6), return_indices=True)
    assert len(common) > 0.95 * len(ctrl)
    assert np.abs(ctrl["p_ned_m"][ic] - state["p_ned_m"][js]).max() < 1e-5
    assert np.abs(wrap(ctrl["euler_rad"][ic] - state["euler_rad"][js])).max() < 1e-5
    # what the simulator applied is what the autopilot says it sent, while armed (disarmed: all zero); motors by
    # its own times (its records pair with state's but for the recording's ends, test_motors_records_...)
    common, ic, km = np.intersect1d(np.round(ctrl.t_s, 6), np.round(motors.t_s, 6), return_indices=True)
    assert len(common) > 0.95 * len(ctrl)
    armed = ctrl["armed"][ic].astype(bool)
    assert np.abs(ctrl["motor_cmd"][ic][armed] - motors["motor_cmd_01"][km][armed]).max() < 1e-6


def test_status_and_mission_records_follow_the_schema(flight_a):
    status = [r for _, r in flight_a.raw("status")]
    assert not check_records(status, lambda r: schema_problems(r, "status"))[:5]
    assert any(r["armed"] and not r["landed"] and r["active"] for r in status)

    mission = [r for _, r in flight_a.raw("mission")]

    assert not check_records(mission, lambda r: schema_problems(r, "mission"))
    reached = [r["seq"] for r in mission if r["event"] == "ItemReached"]
    items = len(flight_a.result.items)
    assert reached == list(range(items))  # every item once, in order: nothing lost, nothing reordered
    assert mission[-1]["event"] == "MissionComplete"
    t = [r["t_s"] for r in mission]
    assert t == sorted(t)
    # the events carry the same (simulated) times as the GCS saw MISSION_ITEM_REACHED (± one 25 Hz stream)
    for r in mission:
        if r["event"] == "ItemReached":
            assert r["t_s"] * 1e3 == pytest.approx(flight_a.result.record.reached[r["seq"]], abs=45.0)


def test_rates_in_simulated_time_and_control_complete_in_order(flight_a):
    rates = {}
    for topic, hz in STREAM_HZ.items():
        rows = flight_a.raw(topic)
        if topic == "status":  # the 2 Hz grid; transitions between its instants come as records of their own
            on_grid = [(rx, r) for rx, r in rows if abs(r["t_s"] * hz - round(r["t_s"] * hz)) < 1e-6]
            assert len(rows) > len(on_grid), "no transition record (arm, takeoff, mission, land)"  # measured 2+
            rows = on_grid
        rx = np.array([rx for rx, _ in rows])
        t = np.array([r["t_s"] for _, r in rows])
        assert np.all(np.diff(t) > 0), f"{topic}: simulated time not increasing in receive order"
        assert np.all(np.diff(rx) >= 0)
        rate = (len(t) - 1) / (t[-1] - t[0])
        rates[topic] = (rate, (len(t) - 1) / (rx[-1] - rx[0]), len(t))
        assert rate == pytest.approx(hz, rel=0.01), f"{topic}: {rate:.2f} Hz of simulated time"
        if hz == 50.0:
            # every sample: one per 20 ms of simulated time, none missing, none twice
            gaps = np.round(np.diff(t), 6)
            assert set(gaps) == {round(1.0 / hz, 6)}, f"{topic}: gaps {sorted(set(gaps))[-3:]}"
    print(
        "\ndelivered rates (simulated Hz / wall Hz / samples): "
        + ", ".join(f"{k} {r:.2f}/{w:.1f}/{n}" for k, (r, w, n) in rates.items())
    )
    # the whole flight is in the recording, from the ground to the ground
    ctrl = flight_a.rec.topic(SYSID, "control")
    t0, t1 = (ms / 1e3 for ms in flight_a.result.window_ms)
    assert ctrl.t_s[0] < t0 - 1.0 and ctrl.t_s[-1] > t1 + 2.0


def _get(session: zenoh.Session, name: str, timeout_s: float = 30.0) -> list[dict]:
    """The replies to `get quadsil/<sysid>/<name>`, waiting for the vehicle's queryable to exist."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = [
            json.loads(r.ok.payload.to_bytes())
            for r in session.get(f"quadsil/{SYSID}/{name}", timeout=2.0)
            if r.ok
        ]
        if got or time.monotonic() > deadline:
            return got
        time.sleep(0.2)


def test_liveliness_and_queryables(vehicle, session):
    params = _get(session, "params")
    assert len(params) == 1 and params[0]["schema"] == 1 and _num(params[0]["t_s"])
    assert params[0]["params"]["CTRL_TYPE"] == 0 and params[0]["params"]["MAV_SYS_ID"] == SYSID
    status = _get(session, "status")
    # a queryable's answer is no stream record: no tx_seq/tx_dropped, otherwise a status record
    assert len(status) == 1 and "tx_seq" not in status[0] and "tx_dropped" not in status[0]
    assert not schema_problems({**status[0], "tx_seq": 0, "tx_dropped": 0}, "status")
    deadline = time.monotonic() + 10.0
    while True:  # tokens reach a new client through the router asynchronously: ask again until they are there
        alive = [
            str(r.ok.key_expr) for r in session.liveliness().get(f"quadsil/{SYSID}/alive/*", timeout=2.0) if r.ok
        ]
        if len(alive) == 2 or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    # one token per process of the vehicle (docs/telemetry.md, "Keys")
    assert sorted(alive) == [f"quadsil/{SYSID}/alive/autopilot", f"quadsil/{SYSID}/alive/simulator"]


def test_recording_reproduces_the_metrics_fly_printed(flight_a, tmp_path):
    """Same legs, same numbers within a tolerance.

    Not zero because the two see different samples of the same flight: `fly` scores LOCAL_POSITION_NED against
    POSITION_TARGET_LOCAL_NED at 25 Hz (TELEMETRY_HZ, float32 on the wire) and stamps a corner with the last
    `time_boot_ms` it had received (ms-truncated, up to one 25 Hz period early); the recording scores the
    simulator's truth against the executor's P_d at the 50 Hz `control` samples (float64) and stamps a corner
    with the exact control step. Measured: RMS and max within 0.3 %, the legs' ends within 12 ms.
    """
    fly_m = flight_a.result.metrics
    printed = "\n".join(flight_a.lines)
    assert f"rms position error : {fly_m.rms_pos_err_m:.3f} m" in printed

    result = rp.report(flight_a.directory, out_dir=tmp_path / "report", out=lambda s: None)
    (f,) = result.flights
    assert f.from_mission and f.controller == "adaptive" and f.case == "case2"
    assert "items 1..5" in f.legs  # fly's legs: NAV_TAKEOFF (the start corner) .. the fourth corner
    t0, t1 = (ms / 1e3 for ms in flight_a.result.window_ms)
    assert f.window_s[0] == pytest.approx(t0, abs=0.045) and f.window_s[1] == pytest.approx(t1, abs=0.045)
    m = f.metrics
    assert m.samples == pytest.approx(2 * fly_m.samples, abs=5)  # 50 Hz against 25 Hz
    assert m.rms_pos_err_m == pytest.approx(fly_m.rms_pos_err_m, rel=0.03, abs=0.003)
    assert m.max_pos_err_m == pytest.approx(fly_m.max_pos_err_m, rel=0.05, abs=0.005)
    # attitude error: ATTITUDE vs ATTITUDE_TARGET over MAVLink, Θ vs Θ_d in the recording
    assert m.rms_att_err_deg == pytest.approx(fly_m.rms_att_err_deg, rel=0.05, abs=0.1)
    # what MAVLink cannot carry, the recording has
    assert math.isnan(fly_m.rms_torque_nm) and 0.0 < m.rms_torque_nm < 1.0
    assert len(result.figures) == 5 and all(p.stat().st_size > 10_000 for p in result.figures)
    print(f"\nfly: {fly_m}\nrecording: {m}")


# --- flight B: the router restarts mid-flight --------------------------------------------------------------


class Watch:
    """Every sample of one vehicle with its wall receive time (callbacks only enqueue)."""

    def __init__(self, session: zenoh.Session, sysid: int):
        self.q: queue.SimpleQueue = queue.SimpleQueue()
        self.samples: list[
            tuple[float, str, dict | None]
        ] = []  # (wall, topic, record) / (wall, "alive±", None)
        q = self.q
        self._subs = [
            session.declare_subscriber(
                f"quadsil/{sysid}/**",
                lambda s: q.put((time.monotonic(), str(s.key_expr), s.payload.to_bytes())),
            ),
            session.liveliness().declare_subscriber(
                f"quadsil/{sysid}/alive/*",
                lambda s: q.put(
                    (time.monotonic(), "alive+" if s.kind == zenoh.SampleKind.PUT else "alive-", b"")
                ),
            ),
        ]

    def drain(self, timeout_s: float = 0.0) -> list[tuple[float, str, dict | None]]:
        new = []
        try:
            while True:
                wall, key, payload = self.q.get(timeout=timeout_s) if timeout_s else self.q.get_nowait()
                timeout_s = 0.0
                rec = json.loads(payload) if payload else None
                new.append((wall, key.rsplit("/", 1)[-1], rec))
        except queue.Empty:
            pass
        self.samples += new
        return new

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()


class VehicleClock:
    """The vehicle's simulated time as its GCS link shows it (`time_boot_ms`), independent of Zenoh: a thread
    listening where the autopilot sends its GCS link, recording (wall, vehicle seconds)."""

    def __init__(self, port: int, sysid: int):
        self.samples: list[tuple[float, float]] = []
        self._stop = threading.Event()
        self._conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=254)
        self._sysid = sysid
        self._thread = threading.Thread(target=self._run, name="vehicle-clock", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            m = self._conn.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_srcSystem() == self._sysid and hasattr(m, "time_boot_ms"):
                self.samples.append((time.monotonic(), m.time_boot_ms / 1e3))

    def between(self, w0: float, w1: float) -> np.ndarray:
        return np.array([s for s in list(self.samples) if w0 <= s[0] <= w1]).reshape(-1, 2)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self._conn.close()


def pace(samples: np.ndarray) -> float:
    """Simulated seconds per wall second over (wall, vehicle s) samples."""
    return float((samples[-1, 1] - samples[0, 1]) / (samples[-1, 0] - samples[0, 0]))


def test_router_restarts_mid_flight_lose_no_event_and_count_every_gap(vehicle, router, session, flight_a, tmp_path):
    """The soak (issue 17): the router is stopped RESTARTS times in flight, each time for OUTAGE_S, and restarted
    on the same port once the telemetry of the previous restart is back. The vehicle does not notice (lockstep,
    pace, tracking); the recording holds every mission event once and in order, exactly the MAVLink ones; its
    streams' gaps are exactly what the publishers counted as dropped; and it scores like `fly`."""
    watch = Watch(session, SYSID)
    clock = VehicleClock(vehicle.gcs_remote, SYSID)
    rec = Recorder(tmp_path / "rec", session=session).start()
    box: dict = {}
    lines: list[str] = []

    def run():
        try:
            box["result"] = fly_square(vehicle, tmp_path / "b.tlog", lines, size_m=B_SIZE_M)
        except BaseException as e:  # noqa: BLE001 - re-raised in the test thread
            box["error"] = e

    flight = threading.Thread(target=run, name="flight-b", daemon=True)
    flight.start()
    outages = []  # (wall of the stop, wall of the spawn, wall of 'listening', first control back (wall, t_s))
    try:
        # the first stop as soon as the takeoff is done (the first corner: the legs begin)
        deadline = time.monotonic() + 60.0
        while not any(
            t == "mission" and r.get("event") == "ItemReached" and r.get("seq") == 1
            for _, t, r in watch.drain(0.05)
        ):
            assert time.monotonic() < deadline and flight.is_alive(), "no takeoff: " + "\n".join(lines[-5:])
        for _ in range(RESTARTS):
            assert flight.is_alive(), f"the flight ended after {len(outages)} restarts: make the legs longer"
            before = [(w, r["t_s"]) for w, t, r in watch.samples if t == "control"]
            wall_stop = time.monotonic()
            router.stop()
            time.sleep(OUTAGE_S)
            during = watch.drain()
            wall_spawn, wall_up = router.start()
            first_back = None
            while first_back is None:
                for w, t, r in watch.drain(0.05):
                    if t == "control" and w > wall_spawn:
                        first_back = (w, r["t_s"])
                        break
                assert time.monotonic() < wall_up + 15.0, "telemetry did not come back after the router restart"
            # the outage really was one: nothing arrived while the router was away (but what was queued)
            assert all(w < wall_stop + 0.2 for w, t, _ in during if t == "control")
            outages.append((wall_stop, wall_spawn, wall_up, first_back, before[-1]))
            time.sleep(0.5)
        flight.join(FLY_TIMEOUT_S)
        assert not flight.is_alive(), "flight B did not end"
        time.sleep(1.0)  # the landed vehicle's last records, and any recovery in progress
        watch.drain()
    finally:
        rec.stop()
        watch.close()
        clock.close()
    if "error" in box:
        raise box["error"]
    result: FlightResult = box["result"]

    # lockstep went on meanwhile (the vehicle's own clock, seen on MAVLink): no stall, and simulated time kept
    # its pace. Lenient bounds: the router's own start-up and other processes share the CPUs with the vehicle.
    for k, (wall_stop, wall_spawn, wall_up, (w_back, t_back), (_, t_last)) in enumerate(outages, 1):
        outage = clock.between(wall_stop, w_back)
        assert len(outage) > 10 and np.all(np.diff(outage[:, 1]) >= 0)
        assert np.diff(outage[:, 0]).max() < 1.0, "the vehicle stalled while the router was away"
        pace_before = pace(clock.between(wall_stop - 1.0, wall_stop))
        pace_outage = pace(outage)
        assert pace_outage > 0.25 * pace_before, (k, pace_before, pace_outage)
        recovery_s = w_back - wall_spawn
        print(
            f"\nrestart {k}: stopped, {OUTAGE_S:g} s later a new router ('listening' {wall_up - wall_spawn:.2f} s "
            f"after its spawn); control back {recovery_s:.2f} s after the spawn ({t_back - t_last:.2f} s of "
            f"simulated time without samples); pace before/during {pace_before:.2f}/{pace_outage:.2f}x"
        )
        # docs: about a second (the clients retry at least once a second); 0.6-0.85 s idle. A wall-clock bound,
        # widened by the load factor as the suite's others (tests/timing.py): under make test-loaded one restart
        # of three took 5.66 s (the other two 0.66 s), cause not found
        assert recovery_s < timing.wall_bound(5.0), (k, recovery_s, timing.describe())
    assert "simulator lost" not in vehicle.ap_stderr()
    assert not sim_problems(vehicle)
    alive = [(round(w - outages[0][0], 2), t) for w, t, _ in watch.samples if t.startswith("alive")]
    # both processes' tokens went with each router, and came back with the new one
    assert sum(t == "alive-" for _, t in alive) >= 2 * RESTARTS and alive[-1][1] == "alive+", alive

    # the flight itself did not notice: every item reached in order, tracking like flight A's
    assert sorted(result.record.reached) == list(range(len(result.items)))
    a, b = flight_a.result.metrics, result.metrics
    assert b.rms_pos_err_m < 1.3 * a.rms_pos_err_m + 0.02  # same corners, longer legs: not worse
    assert b.max_pos_err_m < 1.3 * a.max_pos_err_m + 0.02

    # every mission event of this flight recorded exactly once, in order, the same as MAVLink's
    mission = [r for _, r in raw_records(tmp_path / "rec", "mission")]
    seqs = [r["tx_seq"] for r in mission]
    assert seqs == list(range(seqs[-1] + 1))  # once each, no gap, from the first (a recorder gets the cache too)
    a_last = flight_a.raw("mission")[-1][1]["tx_seq"]  # flight A's events come first
    ours = [r for r in mission if r["tx_seq"] > a_last]
    t_start = ours[0]["t_s"]
    reached = [r["seq"] for r in ours if r["event"] == "ItemReached"]
    assert reached == list(range(len(result.items)))
    for r in ours:
        if r["event"] == "ItemReached":  # the same (simulated) time as MAVLink's MISSION_ITEM_REACHED
            assert r["t_s"] * 1e3 == pytest.approx(result.record.reached[r["seq"]], abs=45.0)
    assert ours[-1]["event"] in ("MissionComplete", "Landed")
    lost = {
        k: telemetry_loss(g) for k, g in json.loads((tmp_path / "rec" / "meta.json").read_text())["sequence"].items()
    }
    print("sequence gaps per key (missing/dropped by the publisher/lost):", lost)
    # the streams lost nothing (an outage shorter than the publishers' hold: held, then recovered from their
    # caches), and nothing went uncounted. The publishers' drop count is an upper bound, not exact: after a
    # restart Zenoh's matching status has stayed False for ~45 s of records that did arrive, which then count
    # as pushed out of the cache (three CI-like runs: 20, 129 and 240 counted, 0 missing; docs/telemetry.md)
    for topic in ("state", "motors", "control"):
        missing, dropped, gone = lost[f"{SYSID}/{topic}"]
        assert missing == 0 and gone <= 0, (topic, missing, dropped)
    for topic in ("mission", "status"):
        assert lost[f"{SYSID}/{topic}"] == (0, 0, 0), topic
    assert rec.problems["unrecovered"] == 0 and rec.problems["dropped"] == 0

    # the recording scores like `fly` (the tolerances of flight A, over the samples the outages left)
    rep = rp.report(tmp_path / "rec", out_dir=tmp_path / "report", figures=False, out=lambda s: None)
    (f,) = [x for x in rep.flights if x.window_s[0] > t_start]
    t0, t1 = (ms / 1e3 for ms in result.window_ms)
    assert f.window_s[0] == pytest.approx(t0, abs=0.045) and f.window_s[1] == pytest.approx(t1, abs=0.045)
    m, fm = f.metrics, result.metrics
    print(f"fly: {fm}\nrecording: {m}")
    # none missing: 50 Hz over the window in simulated time (not 2x fly's count: MAVLink over UDP may lose a few
    # of its 25 Hz samples under load — seen: 994 of 1000 while the recording held all 2000)
    assert m.samples == pytest.approx(round((t1 - t0) * STREAM_HZ["state"]), abs=1)
    assert fm.samples <= m.samples / 2 + 1
    assert m.rms_pos_err_m == pytest.approx(fm.rms_pos_err_m, rel=0.03, abs=0.003)
    assert m.max_pos_err_m == pytest.approx(fm.max_pos_err_m, rel=0.05, abs=0.005)
    assert m.rms_att_err_deg == pytest.approx(fm.rms_att_err_deg, rel=0.05, abs=0.1)


def telemetry_loss(g: dict) -> tuple[int, int, int]:
    """(missing, dropped by the publisher, lost uncounted) of one key of meta.json's "sequence"."""
    return g["missing"], g["dropped"], g["lost"]


# --- flight C: no router at all ----------------------------------------------------------------------------


def test_flight_without_any_router(vehicle_factory, tmp_path):
    nobody = endpoint(free_local_port())  # nothing listens there, ever
    v = vehicle_factory(scenario="ground", speed="0", **telemetry_args(nobody, tmp_path))
    lines: list[str] = []
    result = fly_square(v, tmp_path / "c.tlog", lines, size_m=1.0)
    assert sorted(result.record.reached) == list(range(len(result.items)))
    # Measured 0.373-0.397 m over three flights (0.467-0.497 with the presets before the re-tuning): the legs
    # start wherever the GCS's commands land in simulated time, so each flight meets another stretch of the seeded
    # disturbances; the samples themselves are complete and exactly paired (no drops). 1.5x the largest.
    assert result.metrics.rms_pos_err_m < 0.60
    assert not sim_problems(v)
    t0 = time.monotonic()
    stop_process(v.ap)  # the autopilot's last line counts its errors
    t1 = time.monotonic()
    stop_process(v.sim)
    print(f"\nno router: autopilot stopped in {t1 - t0:.2f} s, simulator in {time.monotonic() - t1:.2f} s")
    assert re.search(r"stopped: \d+ control steps, .* 0 errors", v.ap_stderr()), v.ap_stderr()[-1500:]
    assert "Traceback" not in v.ap_stderr()
