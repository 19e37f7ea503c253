"""`quadsil report`'s true lumped terms on a real SIL recording: a hover of the payload_wind vehicle.

One Zenoh router, one vehicle (simulator + autopilot processes, `--speed 0`, lockstep from t = 0, the adaptive
controller flying `--trajectory hover`) recorded by `gcs_scripts.telemetry.Recorder`, then `report` on it.
The payload_wind plant has 1.3× Table 2's mass and a steady wind F = (1.0, 0.5, 0) N (NED); in a steady hover
v̇ = 0 and T R e3 = m g e3 + F, so Eq. 16 gives the true lumped term the autopilot does not know,
η = (m/m_nom − 1) g e3 + F/m_nom = (1.176, 0.588, 2.943) m/s² (docs/paper.md; the offline loop's oracle in
tests/test_closed_loop.py). The report's η_true must sit there, the estimate η̂ must be moving to it, and the
true ζ must be the torque disturbance seen through the true inertia.
Every process is stopped by pid (the router here, the vehicle by the conftest factory), also on failure.
"""

from __future__ import annotations

import time

import numpy as np
import pytest
import zenoh
from test_telemetry_sil import RouterProcess, telemetry_args

from gcs_scripts import report as rp
from gcs_scripts.report_data import load_recording
from gcs_scripts.telemetry import Recorder
from quadsil_common.zenoh_config import client_config, free_local_port
from simulator.scenario import load_scenario

FLIGHT_S = 8.0  # simulated seconds of hover (the simulator's --duration)
M_NOM, G = 0.85, 9.81  # Table 2, the autopilot's nominal model
G_SIM = 9.81  # the plant's g (simulator.model.VehicleParams)
WIND_N = np.array([1.0, 0.5, 0.0])


def oracle() -> np.ndarray:
    m = load_scenario("payload_wind").vehicle.m_kg
    return (m / M_NOM - 1.0) * G * np.array([0.0, 0.0, 1.0]) + WIND_N / M_NOM


@pytest.fixture(scope="module")
def hover(module_vehicle_factory, tmp_path_factory):
    """(report, wall seconds of the flight, the recording) of FLIGHT_S of recorded hover."""
    d = tmp_path_factory.mktemp("hover")
    router = RouterProcess(free_local_port(), d)
    router.start()
    try:
        conf = client_config([router.endpoint])
        conf.insert_json5("timestamping/enabled", "true")  # as `quadsil telemetry` opens it
        with zenoh.open(conf) as session:
            rec = Recorder(d / "rec", session=session).start()
            try:
                args = telemetry_args(router.endpoint, d)
                t0 = time.monotonic()
                v = module_vehicle_factory(
                    scenario="payload_wind",
                    speed="0",
                    sim_args=("--seed", "0", "--hold-start", "--duration", f"{FLIGHT_S:g}", *args["sim_args"]),
                    ap_args=("--trajectory", "hover", "--auto-arm", "--controller", "adaptive", "--preset",
                             "default", *args["ap_args"]),
                )
                assert v.sim.wait(timeout=240) == 0, v.sim_log.read_text()[-3000:]
                wall = time.monotonic() - t0
                time.sleep(0.5)  # the last records on their way
            finally:
                rec.stop()
    finally:
        router.stop()
    result = rp.report(d / "rec", out_dir=d / "report", figures=False, out=lambda _s: None)
    return result, wall, load_recording(d / "rec")


def test_state_records_acceleration_is_the_specific_force_plus_gravity(hover):
    """Two fields of one record from two code paths (the truth vector's specific force R^T(v̇ − g e3), and the
    record's own derivative taken when it is due): v̇ = R f + g e3 in every airborne record, to rounding, so the
    accelerations are of the record's instant, state and disturbance."""
    _, _, rec = hover
    st = rec.topic(1, "state")
    air = ~np.array([bool(x) for x in st["landed"]])
    assert air.sum() >= 0.9 * FLIGHT_S * 50  # the whole hover at 50 Hz
    q = st["q_wxyz"][air]
    w, x, y, z = q.T
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                  [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                  [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]).transpose(2, 0, 1)
    a = np.einsum("nij,nj->ni", r, st["specific_force_frd_m_s2"][air]) + np.array([0.0, 0.0, G_SIM])
    np.testing.assert_allclose(st["a_ned_m_s2"][air], a, atol=1e-9)
    assert np.isfinite(st["omega_dot_frd_rad_s2"][air]).all() and np.ptp(st["omega_dot_frd_rad_s2"][air]) > 0


def test_hover_true_eta_is_the_unmodelled_payload_and_wind(hover):
    result, wall, _ = hover
    (f,) = result.flights
    assert f.controller == "adaptive"
    t = f.log["t_s"] + f.window_s[0]  # simulated time
    eta, eta_hat, zeta = f.log["eta_true"], f.log["eta_hat"], f.log["zeta_true"]
    late = t >= FLIGHT_S - 4.0  # the hover has settled (the offline loop's 1 s means are there within ~2 s)
    assert late.sum() >= 190 and np.isfinite(eta[late]).all()  # 50 Hz, every state record matched
    want = oracle()
    np.testing.assert_allclose(want, [1.176, 0.588, 2.943], atol=1e-3)
    got = eta[late].mean(axis=0)
    sc = load_scenario("payload_wind")
    inertia = np.array([sc.vehicle.ix_kg_m2, sc.vehicle.iy_kg_m2, sc.vehicle.iz_kg_m2])
    ratio = zeta[late].std(axis=0) / (sc.torque_sigma_nm / inertia)
    print(f"\n{FLIGHT_S:g} s of hover simulated in {wall:.1f} s wall; mean η_true over the last 4 s {got.round(4)}, "
          f"η̂ at the end {eta_hat[-1].round(4)}; ζ_true mean {zeta[late].mean(axis=0).round(3)}, "
          f"std / (σ_τ/I) {ratio.round(3)}")
    # measured (seed 0, lockstep: reproducible for given gains): (1.194, 0.608, 2.966) with the shipped `default`
    # preset, (1.181, 0.610, 2.966) and (1.205, 0.604, 2.962) with two earlier ones: at most 0.029 m/s² off the
    # oracle; bound 1.5x that
    np.testing.assert_allclose(got, want, atol=0.045)
    # η̂ starts at 0 and adapts towards it (Eq. 24): closer after 4 s than after 1 s, closer at the end than after
    # 4 s, on every axis, and not past it. Measured at 8 s: 84 %, 87 %, 67 % of the way (68 %, 70 %, 90 % and
    # 24-36 % with two earlier presets: how far it gets is the gains', so no bound on it)
    err = [np.abs(eta_hat[t >= s][0] - want) for s in (1.0, 4.0)] + [np.abs(eta_hat[-1] - want)]
    assert ((err[1] < err[0]) & (err[2] < err[1])).all(), err
    frac = eta_hat[-1] / want
    assert (frac < 1.0).all(), frac
    # ζ (Eq. 17) has zero mean in a hover (no steady torque) and its spread is the torque disturbance through the
    # true inertia, σ_τ/I (samples ~independent: held 10 ms, recorded every 20 ms). Measured std ratios 1.219,
    # 1.131, 0.987 (1.200, 1.139, 0.981 and 1.112, 1.068, 0.988 with two earlier presets; the offline loop's 1.12,
    # 1.13, 0.99: roll and pitch add the controller's reaction): at most 0.22 from 1; bounds 0.3 (1.4x that)
    se = zeta[late].std(axis=0) / np.sqrt(late.sum())
    assert (np.abs(zeta[late].mean(axis=0)) < 3.0 * se).all()
    assert ((ratio > 0.7) & (ratio < 1.3)).all(), ratio
