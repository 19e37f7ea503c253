"""Offboard setpoints of every kind PX4 takes (issue 12), decoded and turned into P_d, ψ_d, against analytic values.

Each case's expected reference is computed by hand from the message: a position is P_d itself, a velocity is
integrated once (P_d += v·dt), an acceleration twice (v += a·dt, P_d += v·dt), a position with a velocity moves on
at that velocity from the instant it arrived, BODY_NED is rotated by the vehicle's yaw.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from autopilot.commander import Mode
from autopilot.setpoints.offboard import Offboard, decode_position_target, decode_position_target_global
from quadsil_common.geo import Origin, ned_to_geodetic
from quadsil_common.mav import mavlink, new_codec

M = mavlink
DT = 0.004
TX = new_codec(255, 190)
POS, VEL, ACC = 0b1_1111_1000 | 3072, 0b1_1100_0111 | 3072, 0b0_0011_1111 | 3072  # yaw and yaw rate ignored


def local(mask, frame=M.MAV_FRAME_LOCAL_NED, p=(0.0, 0.0, 0.0), v=(0.0, 0.0, 0.0), a=(0.0, 0.0, 0.0), yaw=0.0,
          yaw_rate=0.0):
    return TX.set_position_target_local_ned_encode(0, 1, 1, frame, mask, *p, *v, *a, yaw, yaw_rate)


def fly(target, steps: int, here=(0.0, 0.0, -2.0), t0: float = 0.0) -> tuple[Offboard, np.ndarray]:
    src = Offboard(DT)
    src.activate(Mode.OFFBOARD, t0, np.array(here), 0.0)
    target.t_s = t0
    src.receive(target)
    sp = None
    for k in range(steps):
        sp = src.setpoint(t0 + (k + 1) * DT, np.array(here))
    return src, np.asarray(sp.p_ned_m)


def test_position_is_the_reference():
    _, p = fly(decode_position_target(local(POS, p=(1.0, 2.0, -3.0)), 0.0), 3)
    assert np.allclose(p, [1.0, 2.0, -3.0])


def test_velocity_is_integrated_once():
    _, p = fly(decode_position_target(local(VEL, v=(0.5, -1.0, 0.0)), 0.0), 250)  # 1 s
    assert np.allclose(p, [0.5, -1.0, -2.0], atol=1e-9)


def test_acceleration_is_integrated_twice():
    src, p = fly(decode_position_target(local(ACC, a=(1.0, 0.0, -0.5)), 0.0), 250)
    # semi-implicit Euler: x = a·dt²·n(n+1)/2, v = a·n·dt
    n = 250
    assert p[0] == pytest.approx(1.0 * DT * DT * n * (n + 1) / 2, rel=1e-9)
    assert p[2] == pytest.approx(-2.0 - 0.5 * DT * DT * n * (n + 1) / 2, rel=1e-9)
    assert src.vel_ned_m_s[0] == pytest.approx(1.0, rel=1e-9)


def test_position_with_velocity_moves_on_at_that_velocity():
    _, p = fly(decode_position_target(local(0b1_1100_0000 | 3072, p=(1.0, 0.0, -2.0), v=(2.0, 0.0, 0.0)), 0.0), 50)
    assert p[0] == pytest.approx(1.0 + 2.0 * 50 * DT, rel=1e-9), "P_d = p + v·(t − t_arrival)"


def test_mixed_axes_altitude_held_by_position_xy_by_velocity():
    mask = (M.POSITION_TARGET_TYPEMASK_X_IGNORE | M.POSITION_TARGET_TYPEMASK_Y_IGNORE
            | M.POSITION_TARGET_TYPEMASK_VZ_IGNORE | 0b1_1100_0000 | 3072)
    _, p = fly(decode_position_target(local(mask, p=(9.0, 9.0, -5.0), v=(1.0, 0.0, 9.0)), 0.0), 250)
    assert np.allclose(p, [1.0, 0.0, -5.0], atol=1e-9)


def test_body_velocity_is_rotated_by_the_vehicle_yaw():
    t = decode_position_target(local(VEL, frame=M.MAV_FRAME_BODY_NED, v=(1.0, 0.0, 0.2)), 0.0, yaw_rad=math.pi / 2)
    assert np.allclose(t.v_ned_m_s, [0.0, 1.0, 0.2], atol=1e-12), "forward at heading 90° is east"
    assert isinstance(decode_position_target(local(POS, frame=M.MAV_FRAME_BODY_NED), 0.0), str)


def test_yaw_and_yaw_rate():
    src, _ = fly(decode_position_target(local(POS & ~1024, yaw=1.0), 0.0), 2)
    assert src.yaw_rad == 1.0
    src, _ = fly(decode_position_target(local(POS & ~2048, yaw_rate=0.5), 0.0), 250)
    assert src.yaw_rad == pytest.approx(0.5, abs=1e-9)


@pytest.mark.parametrize("mask, frame, why", [
    (0b1_1111_1111 | 3072, M.MAV_FRAME_LOCAL_NED, "needs a position"),
    (POS | M.POSITION_TARGET_TYPEMASK_FORCE_SET, M.MAV_FRAME_LOCAL_NED, "FORCE_SET"),
    (POS, M.MAV_FRAME_LOCAL_OFFSET_NED, "frame 7 unsupported"),
])
def test_what_px4_drops_is_refused_with_a_reason(mask, frame, why):
    got = decode_position_target(local(mask, frame=frame), 0.0)
    assert isinstance(got, str) and why in got


def test_global_position_relative_altitude():
    o = Origin()
    lat, lon, _ = ned_to_geodetic(o, 10.0, -5.0, 0.0)
    msg = TX.set_position_target_global_int_encode(0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS,
                                                   round(lat * 1e7), round(lon * 1e7), 3.0, 0, 0, 0, 0, 0, 0, 0, 0)
    t = decode_position_target_global(msg, 0.0, o, home_amsl_m=o.alt_amsl_m)
    assert np.allclose(t.p_ned_m, [10.0, -5.0, -3.0], atol=0.02), "degE7 is ~1 cm"
    amsl = TX.set_position_target_global_int_encode(0, 1, 1, M.MAV_FRAME_GLOBAL_INT, POS, round(lat * 1e7),
                                                    round(lon * 1e7), o.alt_amsl_m + 4.0, 0, 0, 0, 0, 0, 0, 0, 0)
    assert decode_position_target_global(amsl, 0.0, o, o.alt_amsl_m).p_ned_m[2] == pytest.approx(-4.0, abs=1e-3)
    far = TX.set_position_target_global_int_encode(0, 1, 1, M.MAV_FRAME_GLOBAL_INT, POS, 95 * 10**7, 0, 10.0,
                                                   0, 0, 0, 0, 0, 0, 0, 0)
    assert "latitude" in decode_position_target_global(far, 0.0, o, o.alt_amsl_m)


# --- SET_ATTITUDE_TARGET ----------------------------------------------------------------------------------------


def attitude(mask, q=(1.0, 0.0, 0.0, 0.0), rates=(0.0, 0.0, 0.0), thrust=0.5):
    return TX.set_attitude_target_encode(0, 1, 1, mask, list(q), *rates, thrust)


def test_attitude_target_decoding():
    from autopilot.setpoints.offboard import decode_attitude_target

    half = math.radians(10.0) / 2
    t = decode_attitude_target(attitude(7, q=(math.cos(half), math.sin(half), 0.0, 0.0), thrust=0.6), 0.0)
    assert np.allclose(t.euler_rad, [math.radians(10.0), 0.0, 0.0]) and t.thrust_01 == pytest.approx(0.6)
    r = decode_attitude_target(attitude(128, rates=(0.1, -0.2, 0.3)), 0.0)  # MAVSDK set_attitude_rate
    assert r.euler_rad is None and np.allclose(r.body_rates_rad_s, [0.1, -0.2, 0.3], atol=1e-7)
    for bad, why in [(attitude(7, thrust=1.5), "thrust"), (attitude(7 | 64), "thrust"),
                     (attitude(7, q=(0.0, 0.0, 0.0, 0.0)), "quaternion"), (attitude(128 | 7), "attitude or body"),
                     (attitude(128, rates=(100.0, 0.0, 0.0)), "body rate")]:
        got = decode_attitude_target(bad, 0.0)
        assert isinstance(got, str) and why in got, got


def test_body_rates_integrate_into_the_attitude_reference():
    """Θ̇ = W(Θ) Ω (Eq. 9): from level, a pure yaw rate turns ψ_d only, at that rate."""
    from autopilot.setpoints.offboard import decode_attitude_target

    t = decode_attitude_target(attitude(128, rates=(0.0, 0.0, 0.5)), 0.0)
    t.euler_now_rad = np.zeros(3)
    src = Offboard(DT)
    src.activate(Mode.OFFBOARD, 0.0, np.zeros(3), 0.0)
    src.receive(t)
    for k in range(250):
        sp = src.setpoint((k + 1) * DT, np.zeros(3))
    assert np.allclose(sp.attitude, [0.0, 0.0, 0.5, 0.5], atol=1e-9)


def test_the_backstepping_loop_tracks_an_external_attitude_on_the_plant():
    """The adaptive controller with an external Θ_d and T (its position law off) on the simulator's plant (paper
    scenario, seeded disturbances): a 10° roll step is tracked. Measured: |φ − φ_d| ≤ 1.38° over 1–3 s after the
    step; the bound is 1.5× that. The thrust asked for is the one given, the position law's estimate holds."""
    from autopilot.control import make_controller
    from autopilot.control.types import Reference
    from quadsil_lab.closed_loop import measurement_of, wire_motor_cmd
    from simulator.scenario import Plant, load_scenario

    plant = Plant(load_scenario("paper"))  # airborne at hover
    ctrl = make_controller("adaptive", dt_s=DT)
    t_hover = ctrl.nominal.mass_kg * 9.81
    ctrl.reset(measurement_of(plant.x), Reference(plant.x[0:3].copy(), 0.0))
    roll = math.radians(10.0)
    errs = []
    for _ in range(750):
        meas = measurement_of(plant.x)
        ref = Reference(meas.p_ned_m.copy(), 0.0, np.array([roll, 0.0, 0.0, t_hover]))
        cmd = ctrl.step(meas, ref)
        plant.advance(wire_motor_cmd(cmd.motor_cmd), DT)
        errs.append(measurement_of(plant.x).euler_rad[0] - roll)
    assert np.abs(errs[250:]).max() < 1.5 * math.radians(1.38)
    assert cmd.thrust_n == pytest.approx(t_hover) and np.allclose(cmd.euler_d_rad, [roll, 0.0, 0.0])
    assert np.allclose(ctrl.internals()["eta_hat_m_s2"], 0.0), "the position law's estimate holds"


def test_manual_control_decoding():
    from autopilot.setpoints.manual import decode_manual_control

    s = decode_manual_control(TX.manual_control_encode(1, 500, -1000, 750, 32767, 0), 2.0)
    assert (s.x, s.y, s.throttle, s.r, s.wall_s) == (0.5, -1.0, 0.75, 0.0, 2.0), "INT16_MAX: axis not sent"
    for bad in (TX.manual_control_encode(1, 0, 0, 1500, 0, 0), TX.manual_control_encode(1, -1001, 0, 0, 0, 0),
                TX.manual_control_encode(1, 0, 0, -1, 0, 0)):
        assert isinstance(decode_manual_control(bad, 0.0), str)
