"""The HIL link's pieces in-process: datagram decoding, motor commands from HIL_ACTUATOR_CONTROLS, the packed
set against the ground truth, the telemetry hook, configuration errors."""

import math
import socket

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from quadsil_common.fastmav import FramePacker
from quadsil_common.geo import Origin, ned_to_geodetic
from quadsil_common.mav import mavlink, new_codec
from quadsil_common.udp import decode_datagram
from simulator.hil import (
    SIM_COMPONENT_ID,
    ExitStatus,
    HilConfig,
    HilSimulator,
    motor_cmd_from,
    open_hil_socket,
)
from simulator.scenario import Plant, load_scenario
from simulator.sensors import NO_NOISE, SensorModel, sensor_rng

ARMED = mavlink.MAV_MODE_FLAG_SAFETY_ARMED


@pytest.fixture
def hil_sock():
    s = open_hil_socket(0)
    yield s
    s.close()


def _actuators(codec, t, controls, mode=ARMED, flags=1):
    return codec.hil_actuator_controls_encode(t, list(controls) + [0.0] * (16 - len(controls)), mode, flags)


def test_decode_datagram_good_bad_truncated_concatenated():
    tx, rx = new_codec(1, 1), new_codec(1, 200)
    a = _actuators(tx, 4000, [0.5] * 4).pack(tx)
    hb = tx.heartbeat_encode(2, 12, 0, 0, 3).pack(tx)
    msgs, bad = decode_datagram(rx, a)
    assert bad == 0 and [m.time_usec for m in msgs] == [4000]
    msgs, bad = decode_datagram(rx, b"\x01\x02garbage")
    assert msgs == [] and bad >= 1
    msgs, bad = decode_datagram(rx, a[:-4])  # truncated: bad, and nothing leaks into the next datagram
    assert msgs == [] and bad == 1
    msgs, bad = decode_datagram(rx, hb + a)
    assert bad == 0 and [m.get_type() for m in msgs] == ["HEARTBEAT", "HIL_ACTUATOR_CONTROLS"]
    corrupt = bytearray(a)
    corrupt[-1] ^= 0x55  # CRC
    msgs, bad = decode_datagram(rx, bytes(corrupt))
    assert msgs == [] and bad >= 1
    assert decode_datagram(rx, b"") == ([], 0)


def test_frame_packer_is_byte_identical_to_pymavlink():
    """The fast packer (HIL_GPS on the simulator's Python path) against pymavlink's own pack(), trailing-zero
    truncation and sequence included. The jitted frames of the set: tests/test_sim_frames.py."""
    cases = [
        (mavlink.MAVLink_hil_sensor_message, "hil_sensor_encode",
         (123456, 0.1, -0.2, -9.8, 0.01, 0.02, -0.03, 0.2, 0.01, 0.4, 955.8, 0.0, 489.0, 11.8, 0x1FFF, 0)),
        (mavlink.MAVLink_hil_gps_message, "hil_gps_encode",
         (5, 3, 473977418, 85455944, 488000, 100, 100, 10, -8, 7, 0, 65535, 10, 0, 0)),
    ]
    fast_codec, ref_codec = new_codec(3, 200), new_codec(3, 200)
    for cls, encode, args in cases:
        ref = getattr(ref_codec, encode)(*args)
        values = [getattr(ref, name) for name in cls.ordered_fieldnames]
        for seq in (0, 17, 255):
            fast_codec.seq = ref_codec.seq = seq
            assert FramePacker(cls, fast_codec).pack(*values) == ref.pack(ref_codec)
            assert fast_codec.seq == (seq + 1) & 0xFF
    q = [0.9, 0.1, -0.2, 0.3]
    hsq = ref_codec.hil_state_quaternion_encode(7, q, 0.1, 0.2, 0.3, 1, 2, 3, 4, 5, -6, 7, 7, 0, 0, -1000)
    fast_codec.seq = ref_codec.seq = 9
    packer = FramePacker(mavlink.MAVLink_hil_state_quaternion_message, fast_codec)
    assert packer.pack(7, *q, 0.1, 0.2, 0.3, 1, 2, 3, 4, 5, -6, 7, 7, 0, 0, -1000) == hsq.pack(ref_codec)


def test_motor_cmd_armed_bit_nan_and_clipping():
    c = new_codec(1, 1)
    np.testing.assert_array_equal(motor_cmd_from(_actuators(c, 0, [0.5] * 4, mode=0)), np.zeros(4))
    cmd = motor_cmd_from(_actuators(c, 0, [math.nan, 1.5, -0.2, 0.25]))
    np.testing.assert_array_equal(cmd, [0.0, 1.0, 0.0, 0.25])


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=4, max_size=4), st.booleans())
def test_motor_cmd_is_the_clipped_command_for_any_floats(controls, armed):
    """Oracle: numpy's own clip of the float32 controls, NaN → 0, every value in [0, 1], zero unless armed."""
    c = new_codec(1, 1)
    cmd = motor_cmd_from(_actuators(c, 0, controls, mode=mavlink.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0))
    want = np.clip(np.nan_to_num(np.array(controls, dtype=np.float32).astype(np.float64), nan=0.0), 0.0, 1.0)
    assert cmd.dtype == np.float64 and cmd.shape == (4,)
    np.testing.assert_array_equal(cmd, want if armed else np.zeros(4))


def test_config_errors():
    with pytest.raises(ValueError, match="whole number"):
        HilConfig(control_rate_hz=300.0)
    with pytest.raises(ValueError, match="on_lost"):
        HilConfig(on_lost="retry")
    with pytest.raises(ValueError, match="speed"):
        HilConfig(speed=-1.0)
    assert HilConfig().period_usec == 4000
    assert SIM_COMPONENT_ID == mavlink.MAV_COMP_ID_IMU != mavlink.MAV_COMP_ID_AUTOPILOT1


def _sim(hil_sock, scenario="paper", **cfg) -> HilSimulator:
    sc = load_scenario(scenario)
    plant = Plant(sc)
    sensors = SensorModel(sensor_rng(0), NO_NOISE)
    return HilSimulator(plant, sensors, hil_sock, HilConfig(**cfg), log=lambda _: None)


def test_packed_set_carries_the_ground_truth(hil_sock):
    sim = _sim(hil_sock)
    sim.plant.advance(np.full(4, 0.3), 0.1)  # spin down a little: non-trivial state
    tr = sim.plant.truth()
    frames = sim.encoder.pack_truth(tr)
    rx = new_codec(1, 1)
    rpm, bad = decode_datagram(rx, frames.pop())  # with each HIL_GPS: the rotor speeds, after the set (issue 11)
    assert bad == 0 and [m.get_type() for m in rpm] == ["RAW_RPM"] * 4
    msgs = [decode_datagram(rx, f)[0][0] for f in frames]
    assert [m.get_type() for m in msgs] == ["HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "ODOMETRY"]
    assert [m.get_seq() for m in msgs] == [0, 1, 2, 3]
    assert tr.time_usec == 100_000
    assert {m.time_usec for m in msgs} == {100_000}
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, 200) for m in msgs)
    sensor, gps, hsq, odo = msgs
    assert sensor.fields_updated == 0x1FFF
    np.testing.assert_allclose([sensor.xacc, sensor.yacc, sensor.zacc], tr.specific_force_frd_m_s2, atol=1e-5)
    np.testing.assert_allclose([sensor.xgyro, sensor.ygyro, sensor.zgyro], tr.omega_frd_rad_s, atol=1e-6)
    f32 = np.float32
    assert [odo.x, odo.y, odo.z] == [float(f32(v)) for v in tr.p_ned_m]
    assert [odo.vx, odo.vy, odo.vz] == [float(f32(v)) for v in tr.v_ned_m_s]  # NED (docs/contracts.md)
    assert list(odo.q) == [float(f32(v)) for v in tr.q_wxyz]
    assert [odo.rollspeed, odo.pitchspeed, odo.yawspeed] == [float(f32(v)) for v in tr.omega_frd_rad_s]
    assert odo.estimator_type == mavlink.MAV_ESTIMATOR_TYPE_NAIVE
    assert all(math.isnan(c) for c in odo.pose_covariance + odo.velocity_covariance)
    lat, lon, alt = ned_to_geodetic(Origin(), *tr.p_ned_m)
    assert (hsq.lat, hsq.lon, hsq.alt) == (round(lat * 1e7), round(lon * 1e7), round(alt * 1000))
    assert hsq.vz == round(tr.v_ned_m_s[2] * 100)
    assert hsq.zacc == round(tr.specific_force_frd_m_s2[2] / 9.80665 * 1000)
    assert (gps.lat, gps.lon) == (hsq.lat, hsq.lon)  # no noise: GPS = truth
    # Next period: no GPS (10 Hz), sequence goes on.
    sim.plant.advance(np.zeros(4), 0.004)
    frames = sim.encoder.pack_truth(sim.plant.truth())
    assert [decode_datagram(rx, f)[0][0].get_type() for f in frames] == [
        "HIL_SENSOR", "HIL_STATE_QUATERNION", "ODOMETRY"
    ]


def test_batched_set_is_one_datagram(hil_sock):
    sim = _sim(hil_sock, batch_set=True)
    frames = sim.encoder.pack_truth(sim.plant.truth())
    assert len(frames) == 2  # the set, then (with each HIL_GPS) the four RAW_RPM
    msgs, bad = decode_datagram(new_codec(1, 1), frames[0])
    assert bad == 0
    assert [m.get_type() for m in msgs] == ["HIL_SENSOR", "HIL_GPS", "HIL_STATE_QUATERNION", "ODOMETRY"]


def test_publish_hook_decimated_on_simulated_time(hil_sock):
    records = []
    sim = _sim(hil_sock, "ground", speed=50.0, duration_s=0.2, wait_for_autopilot=False, publish_rate_hz=50.0)
    sim.publish = lambda topic, rec: records.append((topic, rec))
    assert sim.run() is ExitStatus.DURATION_REACHED
    assert sim.stats.free_run_steps == 50 and sim.stats.lockstep_steps == 0
    state = [r for t, r in records if t == "state"]
    motors = [r for t, r in records if t == "motors"]
    assert [r["t_s"] for r in state] == pytest.approx([0.02 * i for i in range(10)])
    assert len(motors) == 10
    assert set(state[0]) >= {"t_s", "p_ned_m", "v_ned_m_s", "q_wxyz", "euler_rad", "omega_frd_rad_s"}
    assert state[0]["landed"] is True
    assert motors[-1]["voltage_v"] == [0.0] * 4 and len(motors[-1]["rotor_rad_s"]) == 4


def test_publish_errors_never_stop_the_simulation(hil_sock):
    sim = _sim(hil_sock, "ground", speed=50.0, duration_s=0.1, wait_for_autopilot=False)

    def broken(_topic, _rec):
        raise RuntimeError("router gone")

    sim.publish = broken
    assert sim.run() is ExitStatus.DURATION_REACHED
    assert sim.stats.publish_errors == 5


def test_stop_while_waiting_for_the_autopilot(hil_sock):
    sim = _sim(hil_sock, "ground")
    sim.stop("test")
    assert sim.run() is ExitStatus.STOPPED
    assert sim.plant.time_usec == 0  # the world stayed paused


def test_garbage_while_waiting_does_not_make_a_peer(hil_sock):
    sim = _sim(hil_sock, "ground")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.sendto(b"not mavlink", hil_sock.getsockname())
        assert sim.link.recv(0.5) == []
    assert sim.peer is None and sim.stats.bad_packets == 1
