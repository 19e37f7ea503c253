"""Commander: modes, arming, land detector, auto-disarm, failsafes, battery — pure, with explicit times."""

import math

import pytest

from autopilot import params as P
from autopilot.battery import BatteryModel
from autopilot.commander import (
    Commander,
    Failsafe,
    Mode,
    Snapshot,
    geofence_breach,
    px4_custom_mode,
    set_position_valid,
)
from autopilot.control.nominal import NominalModel
from autopilot.geofence import Violation
from quadsil_common.mav import mavlink

M = mavlink


@pytest.fixture
def prm():
    return P.ParamStore(P.default_table()).values


def ground(z=0.0, vz=0.0):
    return Snapshot((0.0, 0.0, z), (0.0, 0.0, vz), 0.0, True)


def ready(prm) -> Commander:
    """A commander that has seen the simulator and a valid state on the ground (home set)."""
    c = Commander(prm)
    c.set_sim_link(True)
    c.update(0.0, 0.004, ground(), [0.0] * 4)
    c.drain_outbox()
    return c


# --- modes --------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "mode, custom",
    [
        (Mode.HOLD, 50593792),
        (Mode.TAKEOFF, 33816576),
        (Mode.MISSION, 67371008),
        (Mode.RTL, 84148224),
        (Mode.LAND, 100925440),
        (Mode.OFFBOARD, 393216),
        (Mode.POSCTL, 196608),
        (Mode.ALTCTL, 131072),  # main mode 2 (px4_custom_mode.h: MANUAL 1, ALTCTL 2, POSCTL 3)
    ],
)
def test_px4_custom_mode_encoding(mode, custom):
    assert mode.custom_mode == custom  # docs/mavlink.md#px4-custom-modes table
    assert Mode.from_custom(custom) is mode
    assert Mode.from_main_sub(*mode.value) is mode


def test_unsupported_modes_decode_to_none():
    assert Mode.from_custom(px4_custom_mode(1)) is None  # MANUAL
    assert Mode.from_custom(px4_custom_mode(7)) is None  # STABILIZED
    assert Mode.from_main_sub(4, 1) is None  # AUTO.READY
    assert Mode.from_main_sub(6, 1) is None


def test_heartbeat_fields_follow_arming_and_mode(prm):
    c = ready(prm)
    assert c.mode is Mode.HOLD
    assert c.base_mode() == (
        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | M.MAV_MODE_FLAG_AUTO_ENABLED
        | M.MAV_MODE_FLAG_GUIDED_ENABLED
        | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    )
    assert c.system_status() == M.MAV_STATE_STANDBY
    assert c.arm(1.0).ok
    assert c.base_mode() & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert c.system_status() == M.MAV_STATE_ACTIVE


def test_mode_entry_conditions(prm):
    c = ready(prm)
    d = c.request_mode(Mode.MISSION)
    assert not d.ok and d.result == M.MAV_RESULT_DENIED and "mission" in d.reason
    assert c.drain_outbox()[0][1].startswith("Mode change denied")
    c.mission_available = True
    assert c.request_mode(Mode.MISSION).ok and c.mode is Mode.MISSION
    assert not c.request_mode(Mode.OFFBOARD).ok
    c.offboard_fresh = True
    assert c.request_mode(Mode.OFFBOARD).ok
    assert c.request_mode(Mode.OFFBOARD).ok, "idempotent"


# --- arming -------------------------------------------------------------------------------------------------


def test_arming_denied_with_reasons(prm):
    c = Commander(prm)
    d = c.arm(0.0)
    assert not d.ok and d.result == M.MAV_RESULT_DENIED
    assert c.drain_outbox() == [(M.MAV_SEVERITY_CRITICAL, "Arming denied: no simulator link")]
    c.set_sim_link(True)
    c.drain_outbox()
    assert "no valid state estimate" in c.prearm_failures()
    c.update(0.0, 0.004, ground(), [0.0] * 4)
    assert c.home is not None and c.prearm_failures() == []
    c.set_sim_link(False)
    assert any("simulator" in r for r in c.prearm_failures())
    assert c.system_status() == M.MAV_STATE_CRITICAL


def test_arm_is_idempotent_and_force_skips_checks(prm):
    c = ready(prm)
    assert c.arm(1.0).ok and c.arm(1.1).ok
    assert [t for _, t in c.drain_outbox()] == ["Armed"], "a retransmitted ARM arms once"
    c2 = Commander(prm)
    assert not c2.arm(0.0).ok
    assert c2.arm(0.0, force=True).ok and c2.armed


def test_disarm_in_air_needs_force(prm):
    c = ready(prm)
    c.arm(0.0)
    c.takeoff_started()
    c.update(1.0, 0.004, ground(z=-3.0), [0.5] * 4)
    assert c.in_air
    d = c.disarm(1.0)
    assert not d.ok and c.armed
    assert c.disarm(1.0, force=True).ok and not c.armed


def test_home_is_set_at_arming(prm):
    c = ready(prm)
    c.update(0.5, 0.004, Snapshot((2.0, 1.0, 0.0), (0, 0, 0), 0.3, True), [0] * 4)
    c.arm(1.0)
    assert c.home.p_ned_m == (2.0, 1.0, 0.0) and c.home.yaw_rad == 0.3
    c2 = ready(prm)
    c2.set_home((5.0, 5.0, 0.0), manual=True)
    c2.arm(1.0)
    assert c2.home.p_ned_m == (5.0, 5.0, 0.0), "DO_SET_HOME is kept at arming"


# --- land detector and auto-disarm --------------------------------------------------------------------------


def test_touchdown_needs_landing_phase_low_slow_for_trigger_time(prm):
    c = ready(prm)
    c.arm(0.0)
    c.takeoff_started()
    c.nav_takeoff = False
    c.update(1.0, 0.004, ground(z=-5.0), [0.5] * 4)
    assert not c.land.landed and c.landed_state() == M.MAV_LANDED_STATE_IN_AIR
    c.update(2.0, 0.004, ground(z=-0.1), [0.5] * 4)  # low and slow, but not landing: no touchdown
    c.update(3.0, 0.004, ground(z=-0.1), [0.5] * 4)
    assert not c.land.landed
    c.nav_landing = True
    assert c.landed_state() == M.MAV_LANDED_STATE_LANDING
    c.update(4.0, 0.004, ground(z=-0.1, vz=0.5), [0.5] * 4)  # still descending fast
    c.update(4.1, 0.004, ground(z=-0.1), [0.5] * 4)
    c.update(4.1 + prm["LNDMC_TRIG_TIME"] - 0.01, 0.004, ground(z=-0.05), [0.5] * 4)
    assert not c.land.landed
    c.update(4.1 + prm["LNDMC_TRIG_TIME"], 0.004, ground(z=0.0), [0.1] * 4)
    assert c.land.landed and c.landed_state() == M.MAV_LANDED_STATE_ON_GROUND
    assert "Landing detected" in [t for _, t in c.drain_outbox()]
    t_land = 4.1 + prm["LNDMC_TRIG_TIME"]
    c.update(t_land + prm["COM_DISARM_LAND"] - 0.01, 0.004, ground(), [0.1] * 4)
    assert c.armed
    c.update(t_land + prm["COM_DISARM_LAND"], 0.004, ground(), [0.1] * 4)
    assert not c.armed and "Disarmed (landed)" in [t for _, t in c.drain_outbox()]


def test_preflight_auto_disarm_without_takeoff(prm):
    c = ready(prm)
    c.arm(10.0)
    c.update(10.0 + prm["COM_DISARM_PRFLT"] - 0.1, 0.004, ground(), [0.1] * 4)
    assert c.armed
    c.update(10.0 + prm["COM_DISARM_PRFLT"], 0.004, ground(), [0.1] * 4)
    assert not c.armed


def test_takeoff_landed_states(prm):
    c = ready(prm)
    assert c.landed_state() == M.MAV_LANDED_STATE_ON_GROUND
    c.arm(0.0)
    c.takeoff_started()
    assert c.landed_state() == M.MAV_LANDED_STATE_TAKEOFF
    c.nav_takeoff = False
    assert c.landed_state() == M.MAV_LANDED_STATE_IN_AIR


# --- failsafes ----------------------------------------------------------------------------------------------


def _flying(prm) -> Commander:
    c = ready(prm)
    c.arm(0.0)
    c.takeoff_started()
    c.nav_takeoff = False
    c.update(1.0, 0.004, ground(z=-5.0), [0.5] * 4)
    c.drain_outbox()
    return c


def test_gcs_link_loss_disabled_by_default(prm):
    c = _flying(prm)
    c.on_gcs_heartbeat(100.0)
    c.check_datalink(100.0 + 60.0, 2.0)
    assert not c.failsafes and c.mode is Mode.HOLD


@pytest.mark.parametrize(
    "act, mode", [(P.DLL_ACT_HOLD, Mode.HOLD), (P.DLL_ACT_RETURN, Mode.RTL), (P.DLL_ACT_LAND, Mode.LAND)]
)
def test_gcs_link_loss_action(act, mode):
    store = P.ParamStore(P.default_table())
    store.set("NAV_DLL_ACT", act, P.INT32)
    c = _flying(store.values)
    c.mission_available = True
    c.request_mode(Mode.MISSION)
    c.on_gcs_heartbeat(100.0)
    c.check_datalink(100.0 + store["COM_DL_LOSS_T"] - 0.1, 2.0)
    assert not c.failsafes
    c.check_datalink(100.0 + store["COM_DL_LOSS_T"] + 0.1, 2.0)
    assert Failsafe.GCS_LOST in c.failsafes and c.mode is mode
    assert c.system_status() == M.MAV_STATE_CRITICAL
    assert "Failsafe: GCS link lost" in [t for _, t in c.drain_outbox()]
    c.on_gcs_heartbeat(120.0)
    assert not c.failsafes


def test_never_seen_gcs_is_not_lost():
    store = P.ParamStore(P.default_table())
    store.set("NAV_DLL_ACT", P.DLL_ACT_LAND, P.INT32)
    c = _flying(store.values)
    c.check_datalink(1e6, 2.0)
    assert not c.failsafes


def test_simulator_lost_and_regained(prm):
    c = ready(prm)
    c.set_sim_link(False)
    assert Failsafe.SIM_LOST in c.failsafes
    assert (M.MAV_SEVERITY_CRITICAL, "Failsafe: simulator lost") in c.drain_outbox()
    assert not c.arm(1.0).ok
    c.set_sim_link(True)
    assert not c.failsafes and c.arm(1.0).ok


# --- battery ------------------------------------------------------------------------------------------------


def test_battery_current_is_the_nominal_motor_current(prm):
    b = BatteryModel()
    n = NominalModel()
    assert b.motor_current_a(0.0) == 0.0
    hover_cmd = n.hover_voltage_v / n.v_max_v
    i_hover = b.motor_current_a(hover_cmd)
    # at the hover speed Eq. (12) at rest: K_M i = d ω² (rotor drag torque)
    assert i_hover == pytest.approx(n.d_nm_s2 * n.hover_omega_rad_s**2 / n.k_m_v_s, rel=1e-6)
    # the pack delivers the motors' electrical power (lossless ESCs) through its internal resistance: at full
    # charge V_oc = n · V_charged, and V_oc i − R i² = 4 · V_hover · i_hover (energy balance, not Σ i: 2.4× more)
    n_cells, r_pack = prm["BAT1_N_CELLS"], prm["BAT1_N_CELLS"] * prm["BAT1_R_INTERNAL"]
    v_oc = n_cells * prm["BAT1_V_CHARGED"]
    s = b.step(1e-3, [hover_cmd] * 4, prm)
    i_m = s.current_a - prm["BAT_I_IDLE"]
    assert v_oc * i_m - r_pack * i_m**2 == pytest.approx(4 * n.hover_voltage_v * i_hover, rel=1e-9)
    assert i_m < 0.5 * 4 * i_hover  # at hover the motors run at ~5 V of a 12.6 V pack
    assert s.voltage_v == pytest.approx(v_oc - r_pack * s.current_a, rel=1e-6)  # 1 ms: charge ~ full
    b.reset()
    s = b.step(3600.0, [hover_cmd] * 4, prm)  # one hour at hover in one step (at the full pack's current)
    assert s.consumed_mah == pytest.approx((i_m + prm["BAT_I_IDLE"]) * 1000.0)
    assert s.remaining == 0.0 and s.voltage_v < prm["BAT1_N_CELLS"] * prm["BAT1_V_EMPTY"]


def test_battery_gives_its_maximum_power_current_when_asked_for_more(prm):
    """A pack with a large internal resistance cannot deliver more than V_oc² / 4R: it gives V_oc / 2R."""
    p = dict(prm)
    p["BAT1_R_INTERNAL"] = 0.2  # Ω a cell, the declared maximum: 0.6 Ω for 3S, at most 66 W from 12.6 V
    s = BatteryModel().step(1e-3, [1.0] * 4, p)
    r_pack, v_oc = 3 * 0.2, 3 * p["BAT1_V_CHARGED"]
    assert s.current_a - p["BAT_I_IDLE"] == pytest.approx(v_oc / (2 * r_pack))
    assert math.isfinite(s.voltage_v)


def test_full_battery_voltage(prm):
    b = BatteryModel()
    s = b.step(0.004, [0.0] * 4, prm)
    assert s.remaining == pytest.approx(1.0, abs=1e-6)
    v_ocv = prm["BAT1_N_CELLS"] * prm["BAT1_V_CHARGED"]
    assert s.voltage_v == pytest.approx(
        v_ocv - prm["BAT1_N_CELLS"] * prm["BAT1_R_INTERNAL"] * prm["BAT_I_IDLE"], abs=1e-3
    )


def _drained(c: Commander, store, threshold: str, t_s: float) -> None:
    """The pack 1 mAh past ``threshold`` (BAT_LOW_THR, BAT_CRIT_THR, ...), then one step at ``t_s`` in the air."""
    c.battery.state.consumed_mah = store["BAT1_CAPACITY"] * (1 - store[threshold]) + 1
    c.update(t_s, 0.004, ground(z=-5.0), [0.5] * 4)


def _flying_with(low_bat_act: int) -> tuple[Commander, P.ParamStore]:
    store = P.ParamStore(P.default_table())
    store.set("COM_LOW_BAT_ACT", low_bat_act, P.INT32)
    return _flying(store.values), store


def test_low_battery_warns_and_critical_lands():
    c, store = _flying_with(P.LOW_BAT_LAND)
    _drained(c, store, "BAT_LOW_THR", 2.0)
    texts = [t for _, t in c.drain_outbox()]
    assert any(t.startswith("Low battery") for t in texts) and c.mode is Mode.HOLD
    _drained(c, store, "BAT_CRIT_THR", 3.0)
    assert c.mode is Mode.LAND and c.system_status() == M.MAV_STATE_CRITICAL
    assert not math.isnan(c.battery.state.voltage_v)


def test_a_second_gcs_cannot_hide_the_loss_of_the_first():
    """The data-link watchdog follows the first GCS heard (issue 10): another sender's heartbeats keep coming,
    the real GCS falls silent for COM_DL_LOSS_T, the failsafe still triggers; the other GCS then takes over."""
    store = P.ParamStore(P.default_table())
    store.set("NAV_DLL_ACT", P.DLL_ACT_HOLD, P.INT32)
    c = _flying(store.values)
    c.mission_available = True
    c.request_mode(Mode.MISSION)
    loss = store["COM_DL_LOSS_T"]
    c.on_gcs_heartbeat(100.0, sysid=255)
    for k in range(int(loss) + 3):
        c.on_gcs_heartbeat(100.0 + k, sysid=42)  # a second sender, every second
    c.check_datalink(100.0 + loss + 0.5, 2.0)
    assert Failsafe.GCS_LOST in c.failsafes and c.mode is Mode.HOLD
    c.on_gcs_heartbeat(100.0 + loss + 1.0, sysid=42)
    assert c.datalink.primary == 42, "after the loss the next GCS heard is followed"
    assert Failsafe.GCS_LOST not in c.failsafes and c.mode is Mode.HOLD, "link regained; the action stands"


def test_failsafe_action_waits_com_fail_act_t_in_hold_and_a_mode_switch_cancels_it():
    """COM_FAIL_ACT_T (PX4 framework.cpp): a failsafe's Return or Land is preceded by that long in Hold
    (simulated time); a mode switch by the user meanwhile cancels it; 0 (quadsil's default) acts at once."""
    store = P.ParamStore(P.default_table())
    store.set("NAV_DLL_ACT", P.DLL_ACT_RETURN, P.INT32)
    store.set("COM_FAIL_ACT_T", 5.0)
    c = _flying(store.values)
    c.mission_available = True
    c.request_mode(Mode.MISSION)
    c.on_gcs_heartbeat(100.0)
    c.check_datalink(100.0 + store["COM_DL_LOSS_T"] + 0.1, 2.0)
    assert c.mode is Mode.HOLD and "GCS link lost: holding 5 s" in [t for _, t in c.drain_outbox()]
    hover = Snapshot((0.0, 0.0, -3.0), (0.0, 0.0, 0.0), 0.0, True)
    c.update(6.996, 0.004, hover, [0.5] * 4)
    assert c.mode is Mode.HOLD, "4.996 s after the trigger: still holding"
    c.update(7.0, 0.004, hover, [0.5] * 4)
    assert c.mode is Mode.RTL and "GCS link lost: returning" in [t for _, t in c.drain_outbox()]
    # the same again, but the user takes over within the delay
    c2 = _flying(store.values)
    c2.on_gcs_heartbeat(100.0)
    c2.check_datalink(100.0 + store["COM_DL_LOSS_T"] + 0.1, 2.0)
    assert c2.mode is Mode.HOLD and c2.delayed is not None
    assert c2.request_mode(Mode.LAND, 3.0).ok
    c2.update(8.0, 0.004, hover, [0.5] * 4)
    assert c2.mode is Mode.LAND and c2.delayed is None, "the user's switch cancelled the Return"


# --- the words and boundaries a GCS sees (found by `make mutation`: each of these survived a mutant) -----------


def texts(c: Commander) -> list[str]:
    return [t for _, t in c.drain_outbox()]


def test_refusals_name_their_reason(prm):
    """Each refusal's reason is the ACK's STATUSTEXT (docs/mavlink.md): the words, not only the result."""
    c = Commander(prm)  # no state yet: no home
    assert c.request_mode(None) == (M.MAV_RESULT_UNSUPPORTED, "unknown mode")
    assert c.request_mode(Mode.RTL) == (M.MAV_RESULT_DENIED, "no home position")
    assert "Mode change denied: no home position" in texts(c)
    assert c.request_mode(Mode.RTL, quiet=True).reason == "no home position" and texts(c) == []
    c = _flying(prm)
    assert c.disarm(2.0) == (M.MAV_RESULT_DENIED, "not landed")
    assert "Disarming denied: not landed" in texts(c) and c.armed


def test_prearm_names_the_missing_input_of_the_mode(prm):
    """A stick stream lost in Position mode is 'no manual control input', an offboard stream 'no offboard
    setpoint' (PX4's arming check words)."""
    c = ready(prm)
    c.manual_fresh = True
    assert c.request_mode(Mode.POSCTL).ok
    c.manual_fresh = False
    assert c.prearm_failures()[-1] == "no manual control input"
    assert c.arm(1.0) == (M.MAV_RESULT_DENIED, "no manual control input")
    c.offboard_fresh = True
    assert c.request_mode(Mode.OFFBOARD).ok
    c.offboard_fresh = False
    assert c.prearm_failures()[-1] == "no offboard setpoint"


def test_gcs_loss_is_declared_after_com_dl_loss_t_not_at_it():
    """PX4: the link is lost once no heartbeat came for longer than COM_DL_LOSS_T (a heartbeat exactly that old
    still counts)."""
    store = P.ParamStore(P.default_table())
    store.set("NAV_DLL_ACT", P.DLL_ACT_HOLD, P.INT32)
    c = _flying(store.values)
    loss = store["COM_DL_LOSS_T"]
    c.on_gcs_heartbeat(100.0)
    c.check_datalink(100.0 + loss, 2.0)
    assert Failsafe.GCS_LOST not in c.failsafes
    c.check_datalink(100.0 + loss + 1e-3, 2.0)
    assert Failsafe.GCS_LOST in c.failsafes


def test_gcs_loss_disarm_action_disarms_in_the_air_and_says_why():
    store = P.ParamStore(P.default_table())
    store.set("NAV_DLL_ACT", P.DLL_ACT_DISARM, P.INT32)
    c = _flying(store.values)
    c.on_gcs_heartbeat(100.0)
    c.check_datalink(100.0 + store["COM_DL_LOSS_T"] + 0.1, 2.0)
    assert not c.armed
    assert texts(c)[-2:] == ["Failsafe: GCS link lost", "Disarmed (GCS link lost)"]


def test_battery_failsafes_are_latched_by_level():
    """Each threshold is crossed once: its failsafe stays in the set (SYS_STATUS, pre-arm) and is not re-announced."""
    c, store = _flying_with(P.LOW_BAT_WARN)
    _drained(c, store, "BAT_CRIT_THR", 2.0)
    assert {Failsafe.BATTERY_LOW, Failsafe.BATTERY_CRITICAL} <= c.failsafes
    assert Failsafe.BATTERY_EMERGENCY not in c.failsafes
    assert sum(t.startswith("Critical battery") for t in texts(c)) == 1
    c.update(3.0, 0.004, ground(z=-5.0), [0.5] * 4)
    assert not any(t.startswith("Critical battery") for t in texts(c))


@pytest.mark.parametrize("act, mode, text", [
    (P.GF_ACT_LAND, Mode.LAND, "Geofence breached: landing"),
    (P.GF_ACT_RETURN, Mode.RTL, "Geofence breached: returning"),
    (P.GF_ACT_HOLD, Mode.HOLD, "Geofence breached: holding"),
])
def test_geofence_action_texts(act, mode, text):
    store = P.ParamStore(P.default_table())
    store.set("GF_ACTION", act, P.INT32)
    c = _flying(store.values)
    c.mission_available = True
    assert c.request_mode(Mode.MISSION).ok
    texts(c)
    geofence_breach(c, 2.0, Violation(max_dist=True))
    assert c.mode is mode and text in texts(c) and Failsafe.GEOFENCE in c.failsafes


def test_battery_exactly_at_bat_emergen_thr_is_an_emergency():
    """docs/failsafes.md: the emergency acts *at* BAT_EMERGEN_THR. 0.0625 = 1/16 and 4687.5 mAh of 5000 are exact
    in binary, so the remaining charge equals the threshold bit for bit (dt 0: the step consumes nothing)."""
    c, store = _flying_with(P.LOW_BAT_RETURN)
    store.set("BAT_EMERGEN_THR", 0.0625)
    _drained(c, store, "BAT_CRIT_THR", 2.0)
    assert c.mode is Mode.RTL and Failsafe.BATTERY_EMERGENCY not in c.failsafes
    texts(c)
    c.battery.state.consumed_mah = store["BAT1_CAPACITY"] * (1 - 0.0625)
    c.update(3.0, 0.0, ground(z=-5.0), [0.5] * 4)
    assert c.battery.state.remaining == store["BAT_EMERGEN_THR"]
    assert Failsafe.BATTERY_EMERGENCY in c.failsafes and c.mode is Mode.LAND
    assert texts(c) == ["Battery emergency: 6% remaining", "Battery emergency: landing"]


def test_termination_reports_disarmed_not_unknown(prm):
    """After flight termination the vehicle is disarmed: False, which telemetry publishes as "armed": false (a
    None would be JSON null, shown as unknown), and the HEARTBEAT shows FLIGHT_TERMINATION without SAFETY_ARMED."""
    c = _flying(prm)
    assert c.terminate(2.0).ok
    assert c.armed is False and c.terminated
    assert c.system_status() == M.MAV_STATE_FLIGHT_TERMINATION and not c.base_mode() & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert texts(c) == ["Flight termination active"]


def test_no_auto_disarm_while_flying_again_after_a_touchdown(prm):
    """Landed, still armed, took off again within COM_DISARM_LAND: once in the air the landed-disarm timer does not
    run (no "Disarming denied" STATUSTEXT every step, the vehicle stays armed)."""
    c = _flying(prm)
    c.nav_landing = True
    trig = prm["LNDMC_TRIG_TIME"]
    c.update(2.0, 0.004, ground(), [0.1] * 4)
    c.update(2.0 + trig, 0.004, ground(), [0.1] * 4)
    assert c.landed and c.armed and c.landed_at_s == 2.0 + trig
    c.takeoff_started()
    c.nav_takeoff = False  # climb done
    texts(c)
    for t in (2.0 + trig + 1.0, 2.0 + trig + prm["COM_DISARM_LAND"] + 1.0):
        c.update(t, 0.004, ground(z=-5.0), [0.5] * 4)
    assert c.armed and c.in_air and texts(c) == []


def test_link_home_and_forced_arming_announcements(prm):
    """The STATUSTEXTs (severity, words) of the links, home and a forced arming, as a GCS lists them."""
    c = Commander(prm)
    c.set_sim_link(True)
    c.update(0.0, 0.004, ground(), [0.0] * 4)
    assert c.drain_outbox() == [(M.MAV_SEVERITY_INFO, "Home position set")]
    c.set_sim_link(False)
    c.set_sim_link(True)
    assert c.drain_outbox() == [(M.MAV_SEVERITY_CRITICAL, "Failsafe: simulator lost"),
                                (M.MAV_SEVERITY_NOTICE, "Simulator link regained")]
    c.set_sim_link(False)
    c.drain_outbox()
    assert c.arm(1.0, force=True).ok
    assert c.drain_outbox() == [(M.MAV_SEVERITY_WARNING, "Arming forced: no simulator link"),
                                (M.MAV_SEVERITY_INFO, "Armed")]
    store = P.ParamStore(P.default_table())
    store.set("NAV_DLL_ACT", P.DLL_ACT_LAND, P.INT32)
    c = _flying(store.values)
    c.on_gcs_heartbeat(100.0)
    c.check_datalink(100.0 + store["COM_DL_LOSS_T"] + 0.1, 2.0)
    c.on_gcs_heartbeat(120.0)
    assert c.drain_outbox() == [(M.MAV_SEVERITY_CRITICAL, "Failsafe: GCS link lost"),
                                (M.MAV_SEVERITY_INFO, "GCS link lost: landing"),
                                (M.MAV_SEVERITY_INFO, "GCS link regained")]


def test_battery_announcements_name_the_remaining_charge():
    c, store = _flying_with(P.LOW_BAT_LAND)
    _drained(c, store, "BAT_LOW_THR", 2.0)  # 1 mAh past 15 %: 14.98 %
    assert c.drain_outbox() == [(M.MAV_SEVERITY_WARNING, "Low battery: 15% remaining")]
    _drained(c, store, "BAT_CRIT_THR", 3.0)
    assert c.drain_outbox() == [(M.MAV_SEVERITY_CRITICAL, "Critical battery: 7% remaining"),
                                (M.MAV_SEVERITY_INFO, "Battery critical: landing")]
    assert c.mode is Mode.LAND


def test_prearm_and_mode_refusals_in_px4_words(prm):
    c = Commander(prm)
    assert c.prearm_failures() == ["no simulator link", "no valid state estimate", "home position not set"]
    c = ready(prm)
    c.failsafes.add(Failsafe.BATTERY_LOW)
    c.battery.state.remaining = 0.1
    c.terminated = True
    assert c.prearm_failures() == ["battery low (10%)", "failsafe active: battery low",
                                   "flight terminated (reboot to clear)"]
    c = ready(prm)
    c.mission_available = True
    assert c.request_mode(Mode.MISSION).ok
    c.mission_available = False
    assert c.prearm_failures() == ["no mission"]
    assert c.request_mode(Mode.OFFBOARD) == (M.MAV_RESULT_DENIED, "no offboard setpoint stream")
    assert c.request_mode(Mode.ALTCTL) == (M.MAV_RESULT_DENIED, "no manual control input")
    c.position_valid = False
    assert c.request_mode(Mode.HOLD) == (M.MAV_RESULT_DENIED, "no valid position")
    assert c.request_mode(Mode.LAND).ok, "LAND needs no position: it descends"
    c.mission_available = False
    assert c.request_mode(Mode.MISSION) == (M.MAV_RESULT_DENIED, "no mission uploaded")


def test_preflight_auto_disarm_says_why(prm):
    c = ready(prm)
    c.arm(10.0)
    c.drain_outbox()
    c.update(10.0 + prm["COM_DISARM_PRFLT"], 0.004, ground(), [0.1] * 4)
    assert not c.armed and c.drain_outbox() == [(M.MAV_SEVERITY_INFO, "Disarmed (no takeoff)")]


def test_a_chosen_altitude_mode_is_not_turned_back_into_position_mode(prm):
    """The fallback to Altitude returns to Position once; after the user picks Altitude mode, a later loss and
    regain of the position leaves it in Altitude mode (the fallback flag was cleared)."""
    c = _flying(prm)
    c.manual_fresh = True
    assert c.request_mode(Mode.POSCTL).ok
    set_position_valid(c, 2.0, False, needs_position=True)
    assert c.mode is Mode.ALTCTL
    set_position_valid(c, 3.0, True, needs_position=True)
    assert c.mode is Mode.POSCTL
    assert c.request_mode(Mode.ALTCTL).ok
    set_position_valid(c, 4.0, False, needs_position=False)  # Altitude mode flies on without a position
    set_position_valid(c, 5.0, True, needs_position=False)
    assert c.mode is Mode.ALTCTL


def test_prearm_names_other_failsafes_while_the_simulator_is_lost(prm):
    """With the simulator gone its own failsafe is 'no simulator link', not a second reason; others still show."""
    c = ready(prm)
    c.failsafes.add(Failsafe.BATTERY_LOW)
    c.set_sim_link(False)
    assert c.prearm_failures() == ["no simulator link", "failsafe active: battery low"]


def test_touchdown_is_announced_as_info(prm):
    c = _flying(prm)
    c.nav_landing = True
    c.update(2.0, 0.004, ground(), [0.1] * 4)
    c.update(2.0 + prm["LNDMC_TRIG_TIME"], 0.004, ground(), [0.1] * 4)
    assert c.drain_outbox() == [(M.MAV_SEVERITY_INFO, "Landing detected")]
