"""`quadsil fly` and `quadsil compare` against a real vehicle (simulator + autopilot processes, --speed 0)
over loopback: whole missions flown to landing and disarm, the metrics, the .tlog, and the failure paths.

One vehicle serves the module (conftest ``module_vehicle_factory``: free ports, stopped by pid afterwards,
also on failure); each flight ends landed and disarmed, so the next test starts from the ground.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from autopilot.control.gains import KINDS
from gcs_scripts import compare, fly_rectangle
from gcs_scripts.gcs_client import GcsClient, GcsTimeout, load_tlog
from quadsil_common.mav import mavlink

M = mavlink
DATA = Path(__file__).parent / "data"

# Adaptive controller, 4 m horizontal square at 1 m/s (case 1 shape), ground scenario with the paper's drag
# and disturbances. Measured (three flights: the legs start wherever the GCS's commands land in simulated time):
# rms 0.167-0.178 m, max 0.478-0.512 m (at the corners: the reference turns 90 deg at 1 m/s). 1.5x the largest.
RMS_BOUND_M = 0.27
MAX_BOUND_M = 0.77
STARTUP_TIMEOUT_S = 90.0

@pytest.fixture(scope="module")
def vehicle_url(module_vehicle_factory):
    """The API-link URL of a vehicle that is up (its first HEARTBEAT seen: the autopilot's JIT warm-up can
    take tens of seconds on a busy machine after its code changed)."""
    v = module_vehicle_factory()
    url = f"udpin:127.0.0.1:{v.api_remote}"
    with GcsClient(url) as probe:
        try:
            probe.connect(STARTUP_TIMEOUT_S)
        except GcsTimeout as e:
            pytest.fail(f"{e}\nautopilot log:\n{v.ap_stderr()[-3000:]}")
    return url


def test_rectangle_flown_to_landing_with_metrics_and_tlog(vehicle_url, tmp_path):
    tlog = tmp_path / "flight.tlog"
    lines: list[str] = []
    result = fly_rectangle.fly(vehicle_url, case="case1", size_m=4.0, altitude_m=2.0, speed_m_s=1.0,
                               controller="adaptive", tlog_path=tlog, timeout_s=120.0, out=lines.append)
    n = len(result.items)
    assert n == 7  # DO_CHANGE_SPEED, TAKEOFF, 4 corners, LAND
    assert sorted(result.record.reached) == list(range(n)), "\n".join(lines)
    assert result.controller == "adaptive"
    assert any("landed" in line for line in lines) and lines[-1].startswith("tlog:")
    assert result.metrics.rms_pos_err_m < RMS_BOUND_M, result.metrics
    assert result.metrics.max_pos_err_m < MAX_BOUND_M, result.metrics
    assert result.metrics.samples > 300  # 16 s of legs at 25 Hz
    legs_s = (result.window_ms[1] - result.window_ms[0]) / 1e3
    assert legs_s == pytest.approx(16.0, abs=1.5)  # 4 x 4 m at 1 m/s

    msgs = load_tlog(tlog)
    assert len(msgs) == result.messages
    by_type: dict[str, list] = {}
    for m in msgs:
        by_type.setdefault(m.get_type(), []).append(m)
    for mtype in ("HEARTBEAT", "LOCAL_POSITION_NED", "POSITION_TARGET_LOCAL_NED", "ATTITUDE", "SYS_STATUS",
                  "EXTENDED_SYS_STATE", "MISSION_CURRENT", "MISSION_ACK", "COMMAND_ACK"):
        assert by_type.get(mtype), f"no {mtype} in the tlog"
    assert sorted({m.seq for m in by_type["MISSION_ITEM_REACHED"]}) == list(range(n))
    vehicle_hb = [m for m in by_type["HEARTBEAT"] if m.get_srcComponent() == M.MAV_COMP_ID_AUTOPILOT1]
    assert any(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED for m in vehicle_hb)
    assert not vehicle_hb[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED  # ended disarmed
    states = [m.landed_state for m in by_type["EXTENDED_SYS_STATE"]]
    assert M.MAV_LANDED_STATE_IN_AIR in states and states[-1] == M.MAV_LANDED_STATE_ON_GROUND


def test_cli_flies_a_plan_file_without_land_and_lands_it(vehicle_url, tmp_path, capsys):
    """A QGC .plan whose last item is a waypoint: the script commands NAV_LAND when the mission completes."""
    plan = DATA / "vertical_square_no_land.plan"
    rc = fly_rectangle.main(["--connect", vehicle_url, "--mission", str(plan), "--controller", "pid",
                             "--tlog", str(tmp_path / "plan.tlog"), "--timeout", "120",
                             "--plot", str(tmp_path / "fig")])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert "item 6/6 reached (NAV_WAYPOINT)" in out.out
    assert "mission complete: landing here (NAV_LAND)" in out.out
    assert "disarmed" in out.out and "rms position error" in out.out
    assert "controller: CTRL_TYPE = 2 (pid), echo checked" in out.out
    assert (tmp_path / "fig" / "sil_vertical_square_no_land_pid_3d.png").stat().st_size > 0


def test_invalid_item_is_reported_with_its_mav_mission_code(vehicle_url, tmp_path, capsys):
    rc = fly_rectangle.main(["--connect", vehicle_url, "--mission", str(DATA / "invalid_frame.plan"),
                             "--tlog", str(tmp_path / "bad.tlog")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "mission upload rejected: MAV_MISSION_UNSUPPORTED_FRAME" in err


def test_missing_mission_file_fails_before_connecting(tmp_path, capsys):
    rc = fly_rectangle.main(["--connect", "udpin:127.0.0.1:9", "--mission", str(tmp_path / "nope.plan")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "nope.plan: no such file" in err


def test_unreadable_mission_file_says_why(tmp_path, capsys):
    bad = tmp_path / "bad.plan"
    bad.write_text("this is not a plan")
    rc = fly_rectangle.main(["--mission", str(bad)])
    assert rc == 1
    assert "bad.plan: not JSON" in capsys.readouterr().err


def test_compare_flies_every_controller_on_a_running_vehicle(vehicle_url, tmp_path, capsys):
    rc = compare.main(["--connect", vehicle_url, "--case", "case1", "--size", "3", "--altitude", "1.5",
                       "--leg-speed", "1.5", "--out", str(tmp_path), "--timeout", "120"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    table = json.loads((tmp_path / "compare_case1.json").read_text())
    assert [r["controller"] for r in table] == list(KINDS)  # every kind, se3 included, in CTRL_TYPE order
    for r in table:
        assert 0.0 < float(r["rms_pos_m"]) < 1.0, r
        assert Path(r["tlog"]).stat().st_size > 0
        assert f"case1  {r['controller']}" in out.out  # the printed table
    assert (tmp_path / "sil_case1_compare_pos_err.png").stat().st_size > 0
