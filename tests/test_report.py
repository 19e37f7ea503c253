"""`quadsil report` on synthetic recordings: known errors over the legs give known metrics, figures written.

The recordings are written in the layout of `gcs_scripts.telemetry.Recorder` (docs/telemetry.md): one flight
is the paper's case-2 square (2 m at 1 m/s) at 50 Hz of simulated time — arm at 1 s, the start corner
(NAV_TAKEOFF) reached at 3 s, the four corners at 5, 7, 9, 11 s, touchdown (NAV_LAND reached) at 15 s, disarm
at 16 s. Over the legs (3..11 s) the truth is off the reference by a known error; outside them by much more,
so a wrong window shows in every metric.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from gcs_scripts import report as rp
from quadsil import cli

RATE_HZ = 50.0
T_END_S = 18.0
ARM_S, LIFTOFF_S, TAKEOFF_DONE_S, TOUCHDOWN_S, DISARM_S = 1.0, 1.2, 3.0, 15.0, 16.0
CORNERS_S = (5.0, 7.0, 9.0, 11.0)
LEGS_S = (TAKEOFF_DONE_S, CORNERS_S[-1])
ALT_M = 2.0
# reference corners (NED): start corner at 2 m altitude, then north, up, south, down (case 2, side 2 m)
POINTS = [(0.0, 0.0, -2.0), (2.0, 0.0, -2.0), (2.0, 0.0, -4.0), (0.0, 0.0, -4.0), (0.0, 0.0, -2.0)]

ATT_ERR_RAD = np.array([0.02, -0.01, 0.0])  # over the legs: |e| = 0.02236 rad
TORQUE_NM = np.array([0.03, -0.04, 0.0])  # over the legs: |tau| = 0.05 N m
OUTSIDE_ERR_M = np.array([0.0, 1.5, 0.0])  # before/after the legs: 1.5 m, 0.3 rad, 1 N m
OUTSIDE_ATT_RAD = np.array([0.3, 0.0, 0.0])
OUTSIDE_TORQUE_NM = np.array([1.0, 0.0, 0.0])


def reference(t: float) -> np.ndarray:
    """The executor's P_d(t): on the ground, climb, the four legs, descent."""
    if t < ARM_S:
        return np.zeros(3)
    if t < TAKEOFF_DONE_S:
        return np.array([0.0, 0.0, -ALT_M * (t - ARM_S) / (TAKEOFF_DONE_S - ARM_S)])
    if t < CORNERS_S[-1]:
        k = int((t - TAKEOFF_DONE_S) // 2.0)
        a, b = np.array(POINTS[k]), np.array(POINTS[k + 1])
        return a + (b - a) * ((t - TAKEOFF_DONE_S - 2.0 * k) / 2.0)
    if t < TOUCHDOWN_S:
        return np.array([0.0, 0.0, -ALT_M * (1.0 - (t - CORNERS_S[-1]) / (TOUCHDOWN_S - CORNERS_S[-1]))])
    return np.zeros(3)


def pos_error(t: float, amp_m: float) -> np.ndarray:
    """The known position error over the legs: (amp·cos(π(t−3)), 0.4·amp, 0); |e| peaks at 1.077·amp."""
    if LEGS_S[0] <= t <= LEGS_S[1]:
        return np.array([amp_m * math.cos(math.pi * (t - LEGS_S[0])), 0.4 * amp_m, 0.0])
    return OUTSIDE_ERR_M


def quat_wxyz(euler: np.ndarray) -> list[float]:
    """Body FRD -> NED unit quaternion of ZYX Euler angles (phi, theta, psi)."""
    cr, sr = math.cos(euler[0] / 2), math.sin(euler[0] / 2)
    cp, sp = math.cos(euler[1] / 2), math.sin(euler[1] / 2)
    cy, sy = math.cos(euler[2] / 2), math.sin(euler[2] / 2)
    return [
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ]


def grid(t0_s: float = 0.0) -> np.ndarray:
    return t0_s + np.arange(int(round(T_END_S * RATE_HZ)) + 1) / RATE_HZ


def flight_records(controller: str = "adaptive", amp_m: float = 0.3, t0_s: float = 0.0, with_mission=True,
                   truth=True):
    """{topic: [record]} of one flight, simulated time offset by t0_s; `truth`: with the plant's accelerations
    and the applied u (`_truth_inputs`), as this simulator and autopilot publish (False: an older recording)."""
    out: dict[str, list[dict]] = {"control": [], "state": [], "motors": [], "status": [], "mission": []}
    for t_abs in grid(t0_s):
        t = round(t_abs - t0_s, 6)
        armed = bool(ARM_S <= t < DISARM_S)
        landed = not (LIFTOFF_S <= t < TOUCHDOWN_S - 0.2)
        p_ref = reference(t)
        in_legs = LEGS_S[0] <= t <= LEGS_S[1]
        p = p_ref + pos_error(t, amp_m)
        euler_d = np.array([0.05 * math.sin(t), -0.04 * math.cos(t), 0.0])
        euler = euler_d + (ATT_ERR_RAD if in_legs else OUTSIDE_ATT_RAD)
        rec = {
            "schema": 1,
            "t_s": t_abs,
            "mode": "Mission",
            "armed": armed,
            "controller": controller,
            "p_ned_m": list(p),
            "v_ned_m_s": [0.0, 0.0, 0.0],
            "euler_rad": list(euler),
            "omega_frd_rad_s": [0.0, 0.0, 0.0],
            "p_ref_ned_m": list(p_ref),
            "psi_ref_rad": 0.0,
            "motor_cmd": [0.5] * 4,
        }
        if armed:
            rec.update(
                {
                    "p_d_ned_m": list(p_ref),
                    "euler_d_rad": list(euler_d),
                    "z1_rad": list(euler - euler_d),
                    "thrust_n": 8.34,
                    "torque_nm": list(TORQUE_NM if in_legs else OUTSIDE_TORQUE_NM),
                }
            )
            if controller == "pid":
                rec["i_pos_m_s2"] = [0.1, 0.0, 0.0]
            else:
                rec["eta_hat_m_s2"] = [0.1 * math.sin(t), 0.0, 0.2]
                rec["zeta_hat_rad_s2"] = [0.0, 0.3, 0.0]
        out["control"].append(rec)
        out["state"].append(
            {
                "schema": 1,
                "t_s": t_abs,
                "time_usec": int(round(t_abs * 1e6)),
                "p_ned_m": list(p),
                "v_ned_m_s": [0.0, 0.0, 0.0],
                "q_wxyz": quat_wxyz(euler),
                "euler_rad": list(euler),
                "omega_frd_rad_s": [0.0, 0.0, 0.0],
                "landed": landed,
                "crashed": False,
                "link": "lockstep",
            }
        )
        out["motors"].append(
            {
                "schema": 1,
                "t_s": t_abs,
                "motor_cmd_01": [0.5] * 4,
                "voltage_v": [6.0] * 4,
                "rotor_rad_s": [190.0] * 4,
            }
        )
        if abs(t * 2 - round(t * 2)) < 1e-9:
            out["status"].append(
                {
                    "schema": 1,
                    "t_s": t_abs,
                    "mode": "Mission",
                    "armed": armed,
                    "landed": landed,
                    "controller": controller,
                }
            )
    if with_mission:
        events = [
            (0.5, {"event": "plan", "mission_type": 0, "what": "accepted (7 items)"}),
            (ARM_S, {"event": "ItemReached", "seq": 0}),  # DO_CHANGE_SPEED, on the ground
            (TAKEOFF_DONE_S, {"event": "ItemReached", "seq": 1}),
        ]
        events += [(t, {"event": "ItemReached", "seq": 2 + i}) for i, t in enumerate(CORNERS_S)]
        events += [
            (TOUCHDOWN_S, {"event": "Landed"}),
            (TOUCHDOWN_S, {"event": "ItemReached", "seq": 6}),
            (TOUCHDOWN_S, {"event": "MissionComplete"}),
        ]
        out["mission"] = [{"schema": 1, "t_s": t0_s + t, **e} for t, e in events]
    return _with_truth(out) if truth else out


def write_recording(directory: Path, vehicles: dict[int, list[dict[str, list[dict]]]]) -> Path:
    """Write {sysid: [flight records, ...]} as a Recorder would."""
    counts = {}
    for sysid, flights in vehicles.items():
        d = directory / str(sysid)
        d.mkdir(parents=True, exist_ok=True)
        topics = {}
        for fl in flights:
            for topic, recs in fl.items():
                topics.setdefault(topic, []).extend(recs)
        for topic, recs in topics.items():
            if not recs:
                continue
            with open(d / f"{topic}.jsonl", "w", encoding="utf-8") as f:
                for i, r in enumerate(recs):
                    line = {"rx_s": 1.7e9 + i * 0.01, "key": f"quadsil/{sysid}/{topic}", "rec": r}
                    f.write(json.dumps(line) + "\n")
            counts[f"{sysid}/{topic}"] = len(recs)
        (d / "alive.jsonl").write_text(
            json.dumps({"rx_s": 1.7e9, "key": f"quadsil/{sysid}/alive", "kind": "put"}) + "\n"
        )
    (directory / "meta.json").write_text(
        json.dumps({"key_expr": "quadsil/**", "schema": 1, "counts": counts})
    )
    return directory


def expected_pos(amp_m: float, window=LEGS_S) -> tuple[float, float]:
    """RMS and max of |P − P_d| over the 50 Hz samples of the window, straight from the definition."""
    ts = [t for t in np.round(grid(), 6) if window[0] <= t <= window[1]]
    e = np.array([np.linalg.norm(pos_error(t, amp_m)) for t in ts])
    return float(np.sqrt(np.mean(e**2))), float(e.max())


def run_report(tmp_path, rec_dir, **kwargs):
    out = tmp_path / "out"
    lines: list[str] = []
    result = rp.report(rec_dir, out_dir=out, out=lines.append, **kwargs)
    return result, lines, out


def test_metrics_over_the_legs_and_figures(tmp_path, capsys):
    rec = write_recording(tmp_path / "rec", {1: [flight_records("adaptive", 0.3)]})
    out = tmp_path / "out"
    assert cli.main(["report", str(rec), "--out", str(out)]) == 0
    printed = capsys.readouterr().out

    result = rp.report(rec, out_dir=tmp_path / "out2", figures=False, out=lambda s: None)
    (f,) = result.flights
    assert f.from_mission and f.window_s == pytest.approx(LEGS_S)
    # the takeoff (start corner) .. the fourth corner: neither seq 0 (on the ground) nor the landing
    assert "items 1..5" in f.legs
    rms, mx = expected_pos(0.3)
    m = f.metrics
    assert m.samples == 401  # 3.00 .. 11.00 s at 50 Hz, both ends included
    assert m.rms_pos_err_m == pytest.approx(rms, rel=1e-9)
    assert m.max_pos_err_m == pytest.approx(mx, rel=1e-9)
    assert m.max_pos_err_m == pytest.approx(0.3 * math.hypot(1.0, 0.4), rel=1e-9)
    assert m.rms_att_err_deg == pytest.approx(math.degrees(np.linalg.norm(ATT_ERR_RAD)), rel=1e-6)
    assert m.rms_torque_nm == pytest.approx(0.05, rel=1e-12)
    assert math.isnan(m.energy_j)  # the motors records carry no power_w
    assert f.controller == "adaptive" and f.case == "case2"

    # the printed table has the numbers, and says what is unavailable
    assert f"{rms:.3f}" in printed and f"{mx:.3f}" in printed and "0.0500" in printed
    assert "unavailable (energy" in printed
    # the five paper figures (Figs. 10-14 for case 2), non-empty PNGs, and the table files
    figs = sorted(p.name for p in out.glob("*.png"))
    assert figs == [
        f"fig{n}_case2_{w}_sysid1_adaptive.png"
        for n, w in zip(
            range(10, 15), ("3d", "pos_err", "att_err", "estimates", "thrust_torque"), strict=True
        )
    ]
    assert all((out / n).stat().st_size > 10_000 for n in figs)
    assert (out / "metrics.csv").read_text().count("\n") == 2
    # the figures' log: time from the first corner, the legs only
    assert f.log["t_s"][0] == pytest.approx(0.0) and f.log["t_s"][-1] == pytest.approx(8.0)
    assert f.log["eta_hat"].shape == (401, 3) and np.isfinite(f.log["eta_hat"]).all()


def test_case_option_and_default_out_dir(tmp_path):
    rec = write_recording(tmp_path / "rec", {1: [flight_records()]})
    assert rp.main([str(rec), "--case", "case1", "--no-figures"]) == 0
    assert (rec / "report" / "metrics.csv").exists()
    assert not list((rec / "report").glob("*.png"))
    assert rp.main([str(rec), "--case", "case1"]) == 0
    assert sorted(p.name[:5] for p in (rec / "report").glob("*.png")) == [f"fig0{n}" for n in range(5, 10)]


def test_several_vehicles_and_controllers(tmp_path):
    one_vehicle_twice = [flight_records("adaptive", 0.3), flight_records("nonadaptive", 0.5, t0_s=20.0)]
    rec = write_recording(tmp_path / "rec", {1: one_vehicle_twice, 2: [flight_records("pid", 0.8)]})
    result, lines, out = run_report(tmp_path, rec)
    got = [(f.sysid, f.index, f.controller) for f in result.flights]
    assert got == [("1", 1, "adaptive"), ("1", 2, "nonadaptive"), ("2", 1, "pid")]
    for f, amp in zip(result.flights, (0.3, 0.5, 0.8), strict=True):
        rms, mx = expected_pos(amp)
        assert f.metrics.rms_pos_err_m == pytest.approx(rms, rel=1e-9)
        assert f.metrics.max_pos_err_m == pytest.approx(mx, rel=1e-9)
        assert f.window_s[1] - f.window_s[0] == pytest.approx(8.0)
    assert result.flights[1].window_s == pytest.approx((23.0, 31.0))
    names = {p.name for p in out.glob("*.png")}
    assert "fig10_case2_3d_sysid1_adaptive_flight1.png" in names
    assert "fig10_case2_3d_sysid1_nonadaptive_flight2.png" in names
    assert "fig13_case2_estimates_sysid2_pid.png" in names
    assert "fig11_case2_pos_err_all.png" in names  # all three controllers overlaid
    assert len(names) == 4 * 5
    table = "\n".join(lines)
    assert "pid" in table and "nonadaptive" in table

    # only one vehicle
    result, _, _ = run_report(tmp_path, rec, sysid=2, figures=False)
    assert [f.sysid for f in result.flights] == ["2"]


def test_same_controller_twice_skips_the_overlay(tmp_path):
    rec = write_recording(
        tmp_path / "rec", {1: [flight_records("adaptive")], 2: [flight_records("adaptive")]}
    )
    result, lines, out = run_report(tmp_path, rec)
    assert len(result.flights) == 2
    assert any("no overlay figure" in n for n in lines)
    assert len(list(out.glob("*.png"))) == 10


def test_without_mission_events_uses_the_airborne_part(tmp_path):
    rec = write_recording(tmp_path / "rec", {1: [flight_records(with_mission=False)]})
    result, lines, _ = run_report(tmp_path, rec, figures=False)
    (f,) = result.flights
    assert not f.from_mission
    assert any(line.startswith("note: sysid 1 flight 1: no mission events") for line in lines)
    window = (LIFTOFF_S, TOUCHDOWN_S - 0.2 - 1 / RATE_HZ)
    assert f.window_s == pytest.approx(window)
    rms, mx = expected_pos(0.3, window)
    assert f.metrics.rms_pos_err_m == pytest.approx(rms, rel=1e-9)
    assert f.metrics.max_pos_err_m == pytest.approx(1.5)


def test_errors_exit_non_zero_with_a_reason(tmp_path, capsys):
    def fails(args, *needles):
        assert rp.main([str(a) for a in args]) == 1
        err = capsys.readouterr().err
        assert err.startswith("quadsil report: ")
        for n in needles:
            assert n in err, err
        return err

    fails([tmp_path / "nope"], "no recording directory")
    (tmp_path / "empty").mkdir()
    fails([tmp_path / "empty"], "holds no telemetry")
    (tmp_path / "file").write_text("x")
    fails([tmp_path / "file"], "is not a directory")

    recs = flight_records()
    del recs["state"]
    rec = write_recording(tmp_path / "nostate", {1: [recs]})
    fails([rec], "sysid 1", "no 'state' topic")

    recs = flight_records()
    for r in recs["state"]:
        del r["p_ned_m"]
    rec = write_recording(tmp_path / "nopos", {1: [recs]})
    fails([rec], "'state' records have no p_ned_m")

    rec = write_recording(tmp_path / "rec", {1: [flight_records()]})
    fails([rec, "--sysid", "7"], "no vehicle with sysid 7", "vehicles: 1")

    (tmp_path / "rec" / "1" / "control.jsonl").write_text("")
    fails([rec], "'control' topic", "no records")

    on_ground = flight_records()
    for r in on_ground["control"]:
        r["armed"] = False
    rec = write_recording(tmp_path / "ground", {1: [on_ground]})
    fails([rec], "no flight", "never armed")

    with pytest.raises(SystemExit) as e:
        rp.main([str(rec), "--case", "case3"])
    assert e.value.code == 2


# --- the estimates figure against the true lumped terms (Eqs. 16-17) ---------------------------------------

INERTIA_NOM = np.array([8.1e-3, 8.1e-3, 14.2e-3])  # Table 2, the autopilot's nominal model


def _truth_inputs(t: float) -> dict[str, list[float]]:
    """Known state and control fields at t: v̇, Ω̇, Ω (state) and u (control)."""
    return {
        "a_ned_m_s2": [0.2 * math.sin(t), 0.1, -0.3 * math.cos(t)],
        "omega_dot_frd_rad_s2": [1.0 * math.cos(t), 0.5, -0.2],
        "omega_frd_rad_s": [0.5, -0.4, 0.3 * math.sin(t)],
        "u_applied_m_s2": [0.05, -0.02 * t, 0.1],
    }


def _with_truth(recs: dict[str, list[dict]]) -> dict[str, list[dict]]:
    for r in recs["state"]:
        k = _truth_inputs(r["t_s"])
        r.update(a_ned_m_s2=k["a_ned_m_s2"], omega_dot_frd_rad_s2=k["omega_dot_frd_rad_s2"],
                 omega_frd_rad_s=k["omega_frd_rad_s"])
    for r in recs["control"]:
        r["u_applied_m_s2"] = _truth_inputs(r["t_s"])["u_applied_m_s2"]
    return recs


@pytest.fixture
def kept_figures(monkeypatch):
    """{file name: figure} of every figure the report makes, kept open and not rendered (PNG writing is most of
    a report's time; what is drawn is the same)."""
    import matplotlib.pyplot as plt

    from quadsil_common import figures

    kept = {}

    def keep(fig, path):
        kept[path.name] = fig
        return path

    monkeypatch.setattr(figures, "save_figure", keep)
    yield kept
    for fig in kept.values():
        plt.close(fig)


def _estimate_lines(fig, axis: int) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {ln.get_label(): (np.asarray(ln.get_xdata()), np.asarray(ln.get_ydata())) for ln in fig.axes[axis].lines}


def test_estimates_figure_draws_the_true_lumped_terms_from_the_records(tmp_path, kept_figures):
    """η = v̇ − u and ζ = Ω̇ − Γ(Ω) − I_nom⁻¹τ per control sample, computed here by hand from the records of the
    same instant (Γ row by row: −(q r (Iz − Iy)/Ix, r p (Ix − Iz)/Iy, p q (Iy − Ix)/Iz)); a lost state record
    leaves its sample NaN and the 1 s mean goes on over the rest."""
    from quadsil_common import figures

    lost_s = 6.0
    recs = flight_records("adaptive")
    recs["state"] = [r for r in recs["state"] if abs(r["t_s"] - lost_s) > 1e-9]  # one lost in transit
    rec = write_recording(tmp_path / "rec", {1: [recs]})
    result, lines, _ = run_report(tmp_path, rec)
    (f,) = result.flights
    assert not any("true terms" in n for n in lines)
    t = f.log["t_s"] + f.window_s[0]
    want_eta, want_zeta = np.full((len(t), 3), math.nan), np.full((len(t), 3), math.nan)
    ix, iy, iz = INERTIA_NOM
    for k, tk in enumerate(t):
        if abs(tk - lost_s) < 1e-9:
            continue
        i = _truth_inputs(tk)
        p, q, r = i["omega_frd_rad_s"]
        g = np.array([-q * r * (iz - iy) / ix, -r * p * (ix - iz) / iy, -p * q * (iy - ix) / iz])
        want_eta[k] = np.array(i["a_ned_m_s2"]) - np.array(i["u_applied_m_s2"])
        want_zeta[k] = np.array(i["omega_dot_frd_rad_s2"]) - g - TORQUE_NM / INERTIA_NOM  # over the legs
    np.testing.assert_allclose(f.log["eta_true"], want_eta, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(f.log["zeta_true"], want_zeta, rtol=1e-12, atol=1e-12)
    assert np.isnan(f.log["eta_true"]).any(axis=1).sum() == 1  # only the lost instant

    fig = kept_figures["fig13_case2_estimates_sysid1_adaptive.png"]
    for axis, est, true, sym in ((0, "eta_hat", "eta_true", "η"), (1, "zeta_hat", "zeta_true", "ζ")):
        got = _estimate_lines(fig, axis)
        assert len(got) == 6  # three estimates, three true 1 s means
        for i, c in enumerate("xyz"):
            np.testing.assert_array_equal(got[f"{sym}̂_{c}"][1], f.log[est][:, i])
            tx, ty = got[f"{sym}_{c} (true, 1 s mean)"]
            want_t, want_y = figures.moving_mean(f.log["t_s"], f.log[true][:, i], 1.0)
            np.testing.assert_array_equal(tx, want_t)
            np.testing.assert_array_equal(ty, want_y)
            assert len(ty) == 401 - 50 + 1 and np.isfinite(ty).all()  # every full window, the lost one too


def test_a_recording_without_the_accelerations_shows_the_estimates_alone(tmp_path, kept_figures):
    """An older simulator published no v̇, Ω̇: the report still runs, draws η̂, ζ̂ only, and says why."""
    rec = write_recording(tmp_path / "rec", {1: [flight_records("adaptive", truth=False)]})
    result, lines, _ = run_report(tmp_path, rec)
    (f,) = result.flights
    assert "eta_true" not in f.log
    (note,) = [n for n in lines if "without their true terms" in n]
    assert "state.a_ned_m_s2" in note and "control.u_applied_m_s2" in note, note
    fig = kept_figures["fig13_case2_estimates_sysid1_adaptive.png"]
    assert sorted(_estimate_lines(fig, 0)) == ["η̂_x", "η̂_y", "η̂_z"]
