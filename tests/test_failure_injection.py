"""Failure injection (issue 11): MAV_CMD_INJECT_FAILURE gated by SYS_FAILURE_EN, the simulator's faults (motors,
sensors, payload, gust) at defined steps of simulated time, scenario-scheduled events, the failure detector.

In process and fast, except one real flight (simulator + autopilot at --speed 0) where motor 1 is switched off in
a hover: the vehicle cannot hold on three rotors, the failure detector reports it and, with CBRK_FLIGHTTERM = 0,
terminates the flight.
"""

import dataclasses
import math

import numpy as np
import pytest

from autopilot import failure_detector as fd
from autopilot import params as P
from autopilot.services import failure_injection as fi
from quadsil_common.mav import mavlink as M
from simulator import faults as F
from simulator.dynamics import euler_from_quat
from simulator.hil_set import SetEncoder
from simulator.hil_stats import HilStats
from simulator.scenario import Plant, load_scenario, scenario_from_dict, scenario_to_toml
from simulator.sensors import SensorModel, sensor_rng

NAN = math.nan
PAPER = load_scenario("paper")
HOVER = PAPER.vehicle.hover_motor_cmd()
PERIOD_S = 0.004


def fly(events=(), steps=250, cmd=None):
    """A plant of the paper scenario (seed 0) with ``events``, hover command held: (plant, states per step)."""
    p = Plant(dataclasses.replace(PAPER, events=tuple(events)))
    u = np.full(4, HOVER) if cmd is None else np.asarray(cmd, dtype=np.float64)
    xs = []
    for _ in range(steps):
        p.advance(u, PERIOD_S)
        xs.append(p.x.copy())
    return p, np.array(xs)


# --- the simulator's faults ---------------------------------------------------------------------------------


def test_autopilot_and_simulator_agree_on_what_the_simulator_implements():
    assert fi.SIM_SUPPORTED == F.SUPPORTED
    assert {u: n for u, n in fi.INSTANCES.items() if u in F.UNIT_NAMES} == F.INSTANCES


def test_motor_off_at_a_defined_step_and_the_same_flight_twice():
    """Motor 1 off at t = 0.2 s: the flight equals the healthy one up to the step at 0.2 s (50 periods) and
    differs from the next; the same events give the same flight bit for bit; on three rotors it tips over."""
    _, healthy = fly()
    p, a = fly([F.FaultEvent(0.2, "motor", "off", 1)])
    _, b = fly([F.FaultEvent(0.2, "motor", "off", 1)])
    assert np.array_equal(a, b)
    assert np.array_equal(a[:50], healthy[:50]) and not np.array_equal(a[50], healthy[50])
    assert p.faults.applied == [(200_000, "fault motor 1 off")]
    assert p.motor_cmd_01[0] == 0.0 and p.motor_cmd_01[1] == HOVER
    tilt = np.degrees(np.abs(euler_from_quat(a[-1, 6:10])[:2])).max()
    assert tilt > 30.0, tilt  # measured 49° after 0.8 s on three rotors (healthy: 8°)


def test_motor_stuck_keeps_its_command_and_slow_lags():
    cmd = np.full(4, HOVER)
    p = Plant(dataclasses.replace(PAPER, events=(F.FaultEvent(0.004, "motor", "stuck", 2),
                                                 F.FaultEvent(0.004, "motor", "slow", 3))))
    p.advance(cmd, PERIOD_S)
    p.advance(np.full(4, 0.9), PERIOD_S)  # the fault comes at this step: motor 2 keeps HOVER
    assert p.motor_cmd_01[1] == HOVER and p.motor_cmd_01[0] == 0.9
    a = 1 - math.exp(-PERIOD_S / F.MOTOR_SLOW_TAU_S)  # first-order lag of one period
    assert p.motor_cmd_01[2] == pytest.approx(HOVER + (0.9 - HOVER) * a, rel=1e-12)
    p.advance(np.full(4, 0.9), PERIOD_S)
    assert p.motor_cmd_01[2] == pytest.approx(0.9 - (0.9 - HOVER) * (1 - a) ** 2, rel=1e-12)
    p.faults.command(F.MOTOR, F.OK, 0, p.time_usec + 4000)  # from the next step
    p.advance(np.full(4, 0.9), PERIOD_S)
    assert p.motor_cmd_01[1] == HOVER
    p.advance(np.full(4, 0.9), PERIOD_S)
    assert np.all(p.motor_cmd_01 == 0.9)


def test_payload_drop_and_gust_change_the_physics_not_the_random_draws():
    p, _ = fly([F.PayloadEvent(0.1, -0.2), F.GustEvent(0.2, (2.0, 0.0, -1.0), 0.4)], steps=100)
    assert p.params.m_kg == pytest.approx(0.65) and p.P[0] == p.params.m_kg
    ref, _ = fly(steps=60)  # t = 0.24 s: the gust is on
    p2, _ = fly([F.GustEvent(0.2, (2.0, 0.0, -1.0), 0.4)], steps=60)
    assert np.array_equal(p2.disturbance.force_ned_n - ref.disturbance.force_ned_n, [2.0, 0.0, -1.0])
    assert np.array_equal(p2.disturbance.torque_frd_nm, ref.disturbance.torque_frd_nm)
    assert [w for _, w in p.faults.applied] == [
        "payload dropped: mass 0.65 kg (-0.2 kg)", "gust (2, 0, -1) N NED starts",
    ]


def _encoder(plant):
    return SetEncoder(SensorModel(sensor_rng(0)), 1, 200, PERIOD_S, 10.0, (47.397742, 8.545594, 488.0), False,
                      HilStats(), faults=plant.faults)


def _decode(frames):
    from quadsil_common.mav import new_codec

    codec = new_codec(1, 1)
    out = {}
    for f in frames:
        for m in codec.parse_buffer(f) or []:
            out[m.get_type()] = m
    return out


def test_sensor_faults_change_what_the_simulator_sends():
    """GPS off/stuck/wrong, baro off, gyro stuck, accel garbage: HIL_SENSOR and HIL_GPS as module doc says;
    ODOMETRY (the truth) is untouched."""
    plant = Plant(PAPER)
    enc = _encoder(plant)

    def set_at(usec):
        plant.truth_into(enc.tv)
        return _decode(enc.pack(usec))

    healthy = set_at(0)  # HIL_GPS at 10 Hz: every set on the 100 ms grid carries one
    assert healthy["HIL_GPS"].fix_type == 3 and healthy["HIL_SENSOR"].fields_updated == 0x1FFF
    for unit, ftype in ((F.GPS, F.STUCK), (F.BARO, F.OFF), (F.GYRO, F.STUCK), (F.ACCEL, F.GARBAGE)):
        assert plant.faults.command(unit, ftype, 0, 200_000)[0] == M.MAV_RESULT_ACCEPTED
    before = set_at(100_000)  # not yet
    s1 = set_at(200_000)
    s2 = set_at(300_000)
    assert before["HIL_SENSOR"].fields_updated == 0x1FFF
    gyro = lambda s: (s["HIL_SENSOR"].xgyro, s["HIL_SENSOR"].ygyro, s["HIL_SENSOR"].zgyro)  # noqa: E731
    for s in (s1, s2):
        sen = s["HIL_SENSOR"]
        assert sen.fields_updated == 0x1FFF & ~0x1A00  # abs pressure, pressure altitude, temperature
        assert gyro(s) == gyro(before)
        assert max(abs(sen.xacc), abs(sen.yacc), abs(sen.zacc)) <= F.GARBAGE_ACCEL_M_S2
    assert s1["HIL_SENSOR"].xacc != s2["HIL_SENSOR"].xacc  # garbage is drawn anew
    assert s1["HIL_GPS"].lat == s2["HIL_GPS"].lat == before["HIL_GPS"].lat
    assert s2["ODOMETRY"].x == healthy["ODOMETRY"].x  # the truth: the plant did not move
    plant.faults.command(F.GPS, F.WRONG, 0, 400_000)
    jump = set_at(400_000)["HIL_GPS"].lat - healthy["HIL_GPS"].lat
    assert abs(jump - round(F.GPS_WRONG_OFFSET_DEG * 1e7)) < 500, jump  # 111 m, give or take the GPS noise (< 5 m)
    plant.faults.command(F.GPS, F.OFF, 0, 500_000)
    off = set_at(500_000)["HIL_GPS"]
    assert (off.fix_type, off.satellites_visible, off.eph) == (0, 0, 65535)
    for unit in (F.GPS, F.BARO, F.GYRO, F.ACCEL):
        plant.faults.command(unit, F.OK, 0, 600_000)
    ok = set_at(600_000)
    assert ok["HIL_GPS"].fix_type == 3 and ok["HIL_SENSOR"].fields_updated == 0x1FFF
    assert gyro(ok) != gyro(before)
    assert plant.faults.imu_mask == 0 and not plant.faults.garbage


def test_forwarded_commands_refusals_repeats_and_late_ones():
    plant = Plant(PAPER)
    f = plant.faults
    assert f.command(F.MOTOR, F.GARBAGE, 1, 8000)[0] == M.MAV_RESULT_UNSUPPORTED
    assert f.command(F.MOTOR, F.OFF, 5, 8000)[0] == M.MAV_RESULT_DENIED
    assert f.command(F.GYRO, F.STUCK, 2, 8000)[0] == M.MAV_RESULT_DENIED
    for _ in range(3):  # the autopilot's retries: answered each time, scheduled once
        assert f.command(F.MOTOR, F.OFF, 1, 8000) == (M.MAV_RESULT_ACCEPTED, "")
    plant.advance(np.full(4, HOVER), PERIOD_S)
    plant.advance(np.full(4, HOVER), PERIOD_S)
    plant.advance(np.full(4, HOVER), PERIOD_S)  # t = 8 ms: applied
    assert f.applied == [(8000, "fault motor 1 off")] and f.late == 0
    # Already past (the plant is at 12 ms, about to integrate): from the step after it, as if it came in time.
    f.command(F.MOTOR, F.OK, 1, 4000)
    plant.advance(np.full(4, HOVER), PERIOD_S)
    assert f.late == 1 and len(f.applied) == 1
    plant.advance(np.full(4, HOVER), PERIOD_S)
    assert f.applied[-1] == (16000, "fault motor 1 ok")


# --- scenario files -------------------------------------------------------------------------------------------


def test_scenario_events_parse_round_trip_and_refuse_bad_ones():
    doc = {
        "name": "faults", "airborne": True,
        "fault": [{"t_s": 5.0, "unit": "motor", "type": "off", "instance": 2}, {"t_s": 6, "unit": 4, "type": 2}],
        "payload": [{"t_s": 8.0, "mass_change_kg": -0.2}],
        "gust": [{"t_s": 10.0, "force_ned_n": [2.0, 0.0, 0.0], "duration_s": 1.5}],
    }
    s = scenario_from_dict(doc)
    assert s.events == (F.FaultEvent(5.0, F.MOTOR, F.OFF, 2), F.FaultEvent(6.0, F.GPS, F.STUCK, 0),
                        F.PayloadEvent(8.0, -0.2), F.GustEvent(10.0, (2.0, 0.0, 0.0), 1.5))
    import tomllib

    assert scenario_from_dict(tomllib.loads(scenario_to_toml(s))) == s
    bad = [
        ({"fault": [{"t_s": 1.0, "unit": "motor", "type": "garbage"}]}, "not simulated"),
        ({"fault": [{"t_s": 1.0, "unit": "motor", "type": "off", "instance": 7}]}, "1..4"),
        ({"fault": [{"t_s": -1.0, "unit": "motor", "type": "off"}]}, ">= 0"),
        ({"fault": [{"t_s": 1.0, "unit": "rotor", "type": "off"}]}, "unknown"),
        ({"fault": [{"t_s": 1.0, "type": "off"}]}, "missing unit"),
        ({"fault": [{"t_s": 1.0, "unit": "gps", "type": "off", "when": 2}]}, "unknown key"),
        ({"payload": [{"t_s": 1.0, "mass_change_kg": -0.85}]}, "must stay > 0"),
        ({"gust": [{"t_s": 1.0, "force_ned_n": [1, 2], "duration_s": 1.0}]}, "3 finite numbers"),
        ({"gust": [{"t_s": 1.0, "force_ned_n": [1, 2, 3], "duration_s": 0.0}]}, "> 0"),
        ({"gust": {"t_s": 1.0}}, "array of tables"),
    ]
    for extra, why in bad:
        with pytest.raises(ValueError, match=why):
            scenario_from_dict({"name": "bad", **extra})


def test_builtin_motor_failure_scenario_replays_by_seed():
    s = load_scenario("motor_failure")
    assert any(isinstance(e, F.FaultEvent) and e.unit == F.MOTOR for e in s.events)
    assert any(isinstance(e, F.PayloadEvent) for e in s.events) and any(isinstance(e, F.GustEvent) for e in s.events)


# --- the failure detector (pure, simulated time) --------------------------------------------------------------


def _prm(**kw):
    prm = P.ParamStore(P.default_table()).as_dict()
    prm.update(kw)
    return prm


def test_failure_detector_triggers_after_the_trigger_time_and_acts_as_px4():
    prm = _prm()
    d = fd.FailureDetector()
    tilt = (math.radians(70.0), 0.0, 0.0)
    acts = [d.update(10.0 + k * PERIOD_S, tilt, True, 0.0, prm) for k in range(76)]  # 0 .. 0.300 s
    assert acts[:75] == [fd.Action.NONE] * 75  # FD_FAIL_R_TTRI = 0.3 s not yet reached at 0.296 s
    assert acts[75] is fd.Action.REPORT and d.flags == ["roll"] and d.critical  # breaker set: report
    assert d.update(10.304, tilt, True, 0.0, prm) is fd.Action.NONE  # latched: acts once
    assert d.update(10.308, (0.0, 0.0, 0.0), True, 0.0, prm) is fd.Action.NONE and d.flags == [] and d.critical
    d.update(10.4, tilt, False, 0.0, prm)
    assert not d.critical  # disarmed: cleared
    assert fd.action_for(3.9, 0.0, prm) is fd.Action.LOCKDOWN  # COM_SPOOLUP_TIME 1 + COM_LKDOWN_TKO 3 after arming
    assert fd.action_for(4.0, 0.0, prm) is fd.Action.REPORT
    assert fd.action_for(4.0, 0.0, _prm(CBRK_FLIGHTTERM=0)) is fd.Action.TERMINATE
    d2 = fd.FailureDetector()
    pitch = (0.0, math.radians(-61.0), 0.0)
    for k in range(75):
        d2.update(k * PERIOD_S, pitch, True, 0.0, _prm(FD_FAIL_P=0.0))  # 0 = off
    assert d2.status == 0
    # Beyond the limit for 0.196 s at a time (level every 50th step): never the 0.3 s it takes.
    flicker = [d2.update(k * PERIOD_S, pitch if k % 50 else (0, 0, 0), True, 0.0, prm) for k in range(150)]
    assert flicker == [fd.Action.NONE] * 150 and not d2.critical


def test_motor_check_compares_rotor_speed_with_the_command():
    prm = _prm()
    d = fd.FailureDetector()
    cmd = [0.5, 0.5, 0.5, 0.1]
    healthy = [d.nominal_rpm(u) for u in cmd]
    # Eq. 12 at 6 V, the nominal Table 2 motor: the simulator's own solution of it as the oracle (211 rad/s)
    assert healthy[0] == pytest.approx(PAPER.vehicle.steady_rotor_speed_rad_s(6.0) * 60 / (2 * math.pi), rel=1e-12)
    assert all(d.update_motors(k * 0.1, healthy, cmd, True, prm) == [] for k in range(10))
    slow = [healthy[0], 0.49 * healthy[1], healthy[2], 0.0]  # motor 4 is below FD_ACT_MOT_THR: not checked
    found = [d.update_motors(1.0 + k * 0.1, slow, cmd, True, prm) for k in range(5)]
    assert found == [[], [], [], [2], []]  # beyond the ratio at 1.0 .. 1.3 s: FD_ACT_MOT_TOUT = 300 ms
    assert d.flags == ["motor 2"]
    d.update(2.0, (0.0, 0.0, 0.0), False, 0.0, prm)
    assert d.flags == []  # disarmed: cleared
    off = fd.FailureDetector()
    assert all(off.update_motors(k * 0.1, [0.0] * 4, cmd, True, _prm(FD_ACT_EN=0)) == [] for k in range(10))


def test_the_simulator_reports_rotor_speeds_with_each_gps_fix():
    plant = Plant(PAPER)
    enc = _encoder(plant)
    plant.truth_into(enc.tv)
    out = enc.pack(0)
    rpm = _decode(out[-1:])
    assert "RAW_RPM" in rpm and len(out) == 5  # HIL_SENSOR, HIL_GPS, HIL_STATE_QUATERNION, ODOMETRY, then RAW_RPM
    from quadsil_common.mav import new_codec

    msgs = new_codec(1, 1).parse_buffer(out[-1])
    assert [m.index for m in msgs] == [0, 1, 2, 3]
    want = PAPER.vehicle.hover_rotor_speed_rad_s() * 60 / (2 * math.pi)
    assert all(m.frequency == pytest.approx(want, rel=1e-6) for m in msgs)  # float32 on the wire


# --- with real processes ------------------------------------------------------------------------------------


def _param(gcs, sysid, name: str, value: float, ptype=M.MAV_PARAM_TYPE_INT32):
    wire = P.encode_value(ptype, value)
    gcs.mav.param_set_send(sysid, 1, name.encode(), wire, ptype)
    got = gcs.wait("PARAM_VALUE", lambda m: m.param_id == name and P.decode_value(ptype, m.param_value) == value, 3)
    assert got is not None, name


def test_inject_motor_off_denied_when_disabled_then_the_vehicle_falls_and_terminates(vehicle_factory):
    """SYS_FAILURE_EN = 0: DENIED and said why. Enabled: motor 1 off in an 8 m hover is ACCEPTED, applied by the
    simulator, and the vehicle cannot hold on three rotors: the failure detector finds the stopped motor, the vehicle
    tilts (24-32° at most in four measured flights without the termination, 21-23° when it terminates: below PX4's
    60° default, so the limits are 15° here) and the detector terminates the flight (CBRK_FLIGHTTERM = 0)."""
    v = vehicle_factory(scenario="ground", speed="0")
    gcs = v.gcs()
    gcs.connect()
    inject = (M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 1)
    ack = gcs.call(*inject)
    assert ack is not None and ack.result == M.MAV_RESULT_DENIED, "SYS_FAILURE_EN = 0 (default)"
    assert gcs.wait("STATUSTEXT", lambda m: "SYS_FAILURE_EN" in m.text, 2.0) is not None
    _param(gcs, v.sysid, "SYS_FAILURE_EN", 1)
    _param(gcs, v.sysid, "CBRK_FLIGHTTERM", 0)
    for name in ("FD_FAIL_R", "FD_FAIL_P"):
        _param(gcs, v.sysid, name, 15.0, M.MAV_PARAM_TYPE_REAL32)
    # The GCS link goes quiet after the ACK (it still listens: OK brings it back, with its ACK).
    signal = (M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL)
    assert gcs.call(*signal, M.FAILURE_TYPE_OFF, 1).result == M.MAV_RESULT_ACCEPTED
    # What the vehicle sent before the fault took effect (the ACK and the rest of its outbox) is read first
    assert gcs.drain_until_quiet(), "the vehicle fell silent"
    assert gcs.collect(["HEARTBEAT", "ATTITUDE"], 1.5) == [], "nothing from the vehicle on a quiet link"
    assert gcs.call(*signal, M.FAILURE_TYPE_OK, 0).result == M.MAV_RESULT_ACCEPTED
    assert gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, 2.0) is not None
    garbage = (M.MAV_CMD_INJECT_FAILURE, M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_GARBAGE, 1)
    assert gcs.call(*garbage).result == M.MAV_RESULT_UNSUPPORTED
    assert gcs.call(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, 50000).result == 0
    home = gcs.wait("HOME_POSITION", timeout_s=10.0)
    assert gcs.call(M.MAV_CMD_NAV_TAKEOFF, -1, 0, 0, NAN, NAN, NAN, home.altitude / 1000.0 + 8.0).result == 0
    assert gcs.call(M.MAV_CMD_COMPONENT_ARM_DISARM, 1).result == M.MAV_RESULT_ACCEPTED
    up = gcs.wait("LOCAL_POSITION_NED", lambda m: m.z < -7.0 and m.time_boot_ms > 5000, 40.0)
    assert up is not None, "climbed to 8 m, past the lockdown window (COM_SPOOLUP_TIME + COM_LKDOWN_TKO = 4 s)"
    ack = gcs.call(*inject)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    term = gcs.wait("STATUSTEXT", lambda m: "terminate flight" in m.text, 20.0)
    assert term is not None, gcs.statustexts
    assert "Failure injected: motor 1 off" in gcs.statustexts
    # The rotor stops within FD_ACT_MOT_TOUT (300 ms) of rotor-speed reports; the attitude passes 15° later.
    texts = gcs.statustexts
    said = [ln for ln in v.ap_stderr().splitlines() if "failure" in ln.lower()]  # the vehicle's own record
    assert "Motor failure detected: motor 1" in texts, (texts, said)
    assert texts.index("Motor failure detected: motor 1") < texts.index("Critical failure detected: terminate flight")
    assert any(t.startswith("Attitude failure: roll") for t in gcs.statustexts), gcs.statustexts
    hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1
                  and m.system_status == M.MAV_STATE_FLIGHT_TERMINATION, 3.0)
    assert hb is not None and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    down = gcs.wait("LOCAL_POSITION_NED", lambda m: m.z > -0.5, 20.0)
    assert down is not None, "terminated: it falls to the ground"
    # Measured: the ground 2.15-2.9 s of simulated time after the climb (five flights; 2.7-3.3 s in four without
    # the termination).
    assert down.time_boot_ms - up.time_boot_ms < 4500, (up.time_boot_ms, down.time_boot_ms)
    assert "fault motor 1 off" in v.sim_log.read_text()


# --- the autopilot's side (in process, fakes for the links) ---------------------------------------------------


class _FakeHil:
    def __init__(self):
        self.last_answered_usec = 1_000_000
        self.sent = []
        self.command_acks = []

    def send_command(self, command, params, x, y):
        self.sent.append((command, params, x, y))


class _FakeLink:
    """UdpLink's sending surface: ``_sendto`` (one datagram of ``frames`` frames) and ``flush_batches``."""

    def __init__(self, name):
        self.name = name
        self.out = []
        self.batched = []  # datagrams a batch holds, sent by flush_batches

    def _sendto(self, buf, addr, frames):
        self.out.append(buf)

    def flush_batches(self):
        for buf in self.batched:
            self._sendto(buf, None, 2)
        self.batched.clear()


def _injector(**prm):
    from autopilot.battery import BatteryModel

    store = P.ParamStore(P.default_table())
    for k, val in prm.items():
        store.set(k, val, force=True)
    said, wall = [], [0.0]
    links = [_FakeLink("gcs"), _FakeLink("api")]
    battery = BatteryModel()
    inj = fi.FailureInjection(store, _FakeHil(), links, lambda: battery, lambda sev, text: said.append(text),
                              lambda: True, lambda: True, 4000, lambda: wall[0])
    return inj, said, links, battery, wall


def test_injector_denies_when_disabled_and_checks_every_parameter():
    inj, said, *_ = _injector()
    d = inj.handle(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 1)
    assert d.result == M.MAV_RESULT_DENIED and "SYS_FAILURE_EN" in d.reason and inj.hil.sent == []
    inj, said, *_ = _injector(SYS_FAILURE_EN=1)
    for p in ((NAN, 1, 1), (101, 1.5, 1), (101, 1, -1), (101, 1, math.inf), (101, 1, 5), (4, 1, 2)):
        assert inj.handle(*p).result == M.MAV_RESULT_DENIED, p
    for p in ((5, 1, 0), (101, 3, 1), (4, 6, 0), (105, 2, 0), (104, 1, 0)):  # flow, motor garbage, ...
        assert inj.handle(*p).result == M.MAV_RESULT_UNSUPPORTED, p
    assert inj.hil.sent == [] and said == []


def test_injector_forwards_with_the_apply_time_retries_and_reports_the_simulator():
    inj, said, _links, _b, wall = _injector(SYS_FAILURE_EN=1)
    assert inj.handle(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OFF, 2).ok
    # Two control periods (4 ms) after the last answered step (1 s): x = whole seconds, y = µs.
    assert inj.hil.sent == [(M.MAV_CMD_INJECT_FAILURE, (101, 1, 2), 1, 8000)]
    assert inj.summary == ["motor 2 off"] and said == ["Failure injected: motor 2 off"]
    wall[0] = 0.3
    inj.tick(wall[0])
    assert len(inj.hil.sent) == 2  # no answer within RETRY_S: sent again, the same stamp
    inj.hil.command_acks = [(M.MAV_CMD_INJECT_FAILURE, M.MAV_RESULT_ACCEPTED, 1_008_000)]
    inj.tick(0.4)
    inj.tick(5.0)
    assert len(inj.hil.sent) == 2 and said == ["Failure injected: motor 2 off"]  # answered: no more, no warning
    assert inj.handle(M.FAILURE_UNIT_SENSOR_GPS, M.FAILURE_TYPE_WRONG, 0).ok
    inj.hil.command_acks = [(M.MAV_CMD_INJECT_FAILURE, M.MAV_RESULT_UNSUPPORTED, 1_008_000)]
    inj.tick(5.1)
    assert said[-1] == "Simulator refused failure gps wrong" and inj.summary == ["motor 2 off"]
    assert inj.handle(M.FAILURE_UNIT_SENSOR_BARO, M.FAILURE_TYPE_OFF, 0).ok
    for k in range(fi.RETRIES + 1):
        inj.tick(5.1 + (k + 1) * fi.RETRY_S)
    assert said[-1] == "Simulator did not confirm failure baro off"
    assert inj.handle(M.FAILURE_UNIT_SYSTEM_MOTOR, M.FAILURE_TYPE_OK, 0).ok and inj.summary == ["baro off"]


def test_injector_battery_drop_and_the_quiet_link():
    inj, said, links, battery, _ = _injector(SYS_FAILURE_EN=1)
    battery.state.consumed_mah = 1000.0
    assert inj.handle(M.FAILURE_UNIT_SYSTEM_BATTERY, M.FAILURE_TYPE_WRONG, 0).ok
    assert battery.state.consumed_mah == 3000.0  # half of the 4000 mAh left, at once
    battery.step(0.004, np.zeros(4), inj.prm)
    assert battery.state.remaining == pytest.approx(0.4, abs=1e-5)
    assert inj.handle(M.FAILURE_UNIT_SYSTEM_BATTERY, M.FAILURE_TYPE_OFF, 0).ok
    battery.step(0.004, np.zeros(4), inj.prm)
    assert battery.state.remaining == 0.0
    assert inj.handle(M.FAILURE_UNIT_SYSTEM_BATTERY, M.FAILURE_TYPE_OK, 0).ok
    assert battery.state.consumed_mah == pytest.approx(1000.0, abs=0.01)  # given back (plus two steps' idle)
    gcs, api = links
    assert inj.handle(M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, M.FAILURE_TYPE_OFF, 1).ok
    gcs._sendto(b"ack", None, 1)  # the ACK still goes out: the link goes quiet at the next tick
    gcs.batched.append(b"batched")  # and what the link had batched before it goes quiet
    inj.tick(0.0)
    gcs._sendto(b"x", None, 3)  # a batch of 3 frames dropped: 3 counted
    api._sendto(b"y", None, 1)
    assert gcs.out == [b"ack", b"batched"] and api.out == [b"y"] and inj.dropped() == {"gcs": 3, "api": 0}
    assert inj.summary == ["mavlink signal 1 off"]
    assert inj.handle(M.FAILURE_UNIT_SYSTEM_MAVLINK_SIGNAL, M.FAILURE_TYPE_OK, 0).ok
    gcs._sendto(b"z", None, 1)
    assert gcs.out == [b"ack", b"batched", b"z"] and inj.summary == []


def test_status_record_carries_the_failure_fields():
    """docs/telemetry.md's status record: the detector's flags and latch, the faults injected (a Vehicle in process,
    on free ports, no simulator)."""
    from conftest import free_udp_port

    from autopilot.runtime import Config, Vehicle

    ports = [("127.0.0.1", free_udp_port()) for _ in range(5)]
    v = Vehicle(Config(hil_addr=ports[0], gcs_bind=ports[1], gcs_remotes=[ports[2]], api_bind=ports[3],
                       api_remotes=[ports[4]]))
    try:
        rec = v.flight_status()
        assert (rec["failure_detector"], rec["critical_failure"], rec["failures_injected"]) == ([], False, [])
        v.params.set("SYS_FAILURE_EN", 1)
        assert v.failures.handle(M.FAILURE_UNIT_SYSTEM_BATTERY, M.FAILURE_TYPE_WRONG, 0).ok
        assert v.flight_status()["failures_injected"] == ["battery wrong"]
    finally:
        v.close()


def test_the_published_status_record_carries_the_failure_fields():
    """telemetry_out.publish_step adds the runtime's failure fields to the Zenoh ``status`` record."""
    from autopilot import telemetry_out

    class Tel:
        def __init__(self):
            self.records = {}

        def should_publish(self, topic, t_s):
            return topic == "status"

        def changed(self, topic, key):
            return False

        def publish(self, topic, rec):
            self.records[topic] = rec

    from autopilot.flight import Flight
    from autopilot.mission.plan import Plans
    from quadsil_common.geo import Origin

    f = Flight(P.ParamStore(P.default_table()), PERIOD_S, Origin(), Plans())
    tel = Tel()
    fields = {"failure_detector": ["motor 1"], "critical_failure": False, "failures_injected": ["motor 1 off"]}
    telemetry_out.publish_step(tel, 0.0, f, None, lambda: fields)
    assert {k: tel.records["status"][k] for k in fields} == fields and "mode" in tel.records["status"]


def test_scheduled_events_replay_in_the_sil_exactly_as_offline(vehicle_factory, tmp_path):
    """A scenario file with a gust, a payload drop and a slow motor (simulator.faults): the SIL bench flight of case 2
    equals the offline closed loop on the same scenario bit for bit — the events apply at the same steps in both —
    and differs from the flight without them from the gust's step on."""
    from test_sil_equivalence import assert_same_flight

    from quadsil_lab.closed_loop import run_case

    seconds = 3.0
    events = (F.GustEvent(1.0, (1.5, -0.5, 0.0), 0.5), F.PayloadEvent(1.5, -0.1), F.FaultEvent(2.0, "motor", "slow", 2))
    sc = dataclasses.replace(PAPER, name="events", events=events)
    path = tmp_path / "events.toml"
    path.write_text(scenario_to_toml(sc))
    rec = tmp_path / "events.npz"
    v = vehicle_factory(
        scenario=str(path), speed="0",
        sim_args=("--seed", "0", "--hold-start", "--batch-set", "--duration", f"{seconds:g}", "--record", str(rec)),
        ap_args=("--trajectory", "case2", "--auto-arm", "--controller", "adaptive", "--preset", "default"),
    )
    assert v.sim.wait(timeout=120) == 0, v.sim_log.read_text()[-2000:]
    log = v.sim_log.read_text()
    for line in ("t=1.000 s: gust (1.5, -0.5, 0) N NED starts", "t=1.500 s: payload dropped: mass 0.75 kg (-0.1 kg)",
                 "t=1.500 s: gust (1.5, -0.5, 0) N NED ends", "t=2.000 s: fault motor 2 slow"):
        assert line in log, log
    r = np.load(rec)
    offline = run_case("case2", "adaptive", "default", sc, duration_s=seconds, seed=0, log_every=1)
    assert_same_flight(r, offline)
    plain = run_case("case2", "adaptive", "default", "paper", duration_s=seconds, seed=0, log_every=1)
    same = np.all(plain.log["p"] == offline.log["p"], axis=1)
    assert same[:251].all() and not same[251:].any()  # the gust acts from the step at t = 1.000 s (250)
