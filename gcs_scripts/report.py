"""`quadsil report`: the metrics table and the paper's figures from a telemetry recording (docs/telemetry.md).

    quadsil report RECORDING_DIR [--sysid N] [--out DIR] [--case case1|case2] [--no-figures] [-v | -q]

RECORDING_DIR is what `quadsil telemetry --record DIR` (or `gcs_scripts.telemetry.Recorder`) wrote, in MCAP
or JSON Lines (or one `.mcap` file); what could not be read (a recorder killed mid-file) is said first. Every
vehicle in it (or only `--sysid N`) is cut into *flights*, the armed intervals of its `control` records, so a
recording of `quadsil compare` flying one vehicle once per controller gives one row per controller; several
vehicles give one row (or more) each.

Metrics of a flight (:class:`quadsil_common.metrics.TrackingMetrics`, via `report_data.tracking_metrics`, i.e.
scored exactly like offline runs) are taken over the rectangle's legs, found from the `mission` events as
`quadsil fly` does: from the first corner reached to the last corner reached. Without the mission items, a
"corner" is an `ItemReached` event while the vehicle is airborne (ground truth `state.landed` at that moment),
which leaves out the DO_CHANGE_SPEED executed on the ground and the NAV_LAND reached at touchdown; for the
paper's rectangle this is exactly NAV_TAKEOFF (the start corner) .. the fourth corner. Without two such events
the whole airborne part of the flight is used, and a note says so.

- position error |P − P_d|: P from `state` (ground truth, interpolated to the `control` times), P_d the
  mission executor's reference `p_ref_ned_m` (the paper's P_d(t), what `quadsil fly` and the offline runs
  use; the controller's `p_d_ned_m` if a record has no `p_ref_ned_m`);
- attitude error |Θ − Θ_d|: Θ from `state.q_wxyz`, Θ_d = `control.euler_d_rad`;
- torque: RMS of `control.torque_nm`; energy: only if `motors` records carry `power_w` (else unavailable).

Figures: `quadsil_common.figures.paper_figures` (3D path, position errors, attitude errors, η̂/ζ̂, thrust and
torques) per flight (the η̂/ζ̂ figure draws each estimate with the 1 s moving mean of its true term, η = v̇ − u
and ζ = Ω̇ − Γ(Ω) − I⁻¹τ of Eqs. 16-17, from the `state` record of the same instant:
`report_data.lumped_truth_at`; a recording without the plant's accelerations gets the estimates alone and a
note), and one overlay of all flights of a case when their controllers differ. Time axes start
at the first corner, like the paper's. `--case` names the paper case (figure numbers); by default it is
inferred from the reference (a vertical square is case2). The table also goes to `metrics.txt` and
`metrics.csv` in `--out` (default `RECORDING_DIR/report`).

Exit codes: 0 = report written; 1 = nothing to report (no such directory, an empty recording, a vehicle
without `control`/`state`, no flight), with the reason on stderr; 2 = bad arguments.
"""

from __future__ import annotations

import argparse
import csv
import logging
import math
import sys
import warnings
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot.control.nominal import NominalModel
from autopilot.trajectories import CASES
from gcs_scripts.report_data import (
    Recording,
    TopicData,
    TrackingFields,
    estimation_errors,
    interp_rows,
    load_recording,
    lumped_truth_at,
    missing_truth_fields,
    tracking_metrics,
)
from quadsil_common.cli_logging import add_verbosity, setup_logging
from quadsil_common.metrics import TrackingMetrics, euler_from_quaternion

REQUIRED_FIELDS = {"control": ("t_s",), "state": ("t_s", "p_ned_m")}  # per topic
# ζ's Γ(Ω) and I⁻¹τ use the inertia the controllers are designed on (the autopilot always flies Table 2)
NOMINAL_INERTIA_KG_M2 = NominalModel().inertia_kg_m2
LANDED_LOOKUP_S = 0.5  # how far after an event a state sample may be and still tell whether it was airborne
HEADER = (
    "sysid",
    "flight",
    "controller",
    "legs t [s]",
    "samples",
    "rms_pos_m",
    "max_pos_m",
    "rms_att_deg",
    "rms_tau_Nm",
    "energy_J",
)


class ReportError(RuntimeError):
    """Nothing to report; the message says why."""


@dataclass
class FlightReport:
    """One armed interval of one vehicle scored over its legs; `case`, `kind`, `log` are what `paper_figures`
    reads."""

    sysid: str
    index: int  # 1-based among this vehicle's flights
    controller: str
    armed_s: tuple[float, float]
    window_s: tuple[float, float]
    legs: str  # how the window was found
    from_mission: bool  # the window comes from mission events (else: the airborne part)
    metrics: TrackingMetrics
    log: dict[str, np.ndarray]
    case: str = "case2"
    notes: list[str] = field(default_factory=list)

    @property
    def kind(self) -> str:
        return self.controller

    @property
    def name(self) -> str:
        return f"sysid {self.sysid} flight {self.index}"


@dataclass
class Report:
    directory: Path
    flights: list[FlightReport]
    figures: list[Path]
    table: str
    notes: list[str]


# --- finding flights and legs ------------------------------------------------------------------------------


def _bools(values: np.ndarray) -> np.ndarray:
    """A field of booleans (maybe an object array with None where a record lacked it) -> bool array."""
    return np.array([bool(v) if isinstance(v, (bool, np.bool_)) else False for v in values], dtype=bool)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) indices of each run of True."""
    runs, start = [], None
    for i, m in enumerate(mask):
        if m and start is None:
            start = i
        elif not m and start is not None:
            runs.append((start, i - 1))
            start = None
    if start is not None:
        runs.append((start, len(mask) - 1))
    return runs


def armed_intervals(ctrl: TopicData) -> list[tuple[float, float]]:
    """[(t_first, t_last)] of each armed interval with the controller running (simulated seconds)."""
    t = ctrl.t_s
    active = np.isfinite(t)
    if "euler_d_rad" in ctrl:
        active &= np.all(np.isfinite(np.asarray(ctrl["euler_d_rad"], float).reshape(len(t), -1)), axis=1)
    else:
        active[:] = False
    armed = _bools(ctrl["armed"]) if "armed" in ctrl else np.ones(len(t), dtype=bool)
    out = []
    for a, b in _runs(armed & np.isfinite(t)):
        if np.count_nonzero(active[a : b + 1]) >= 2:
            out.append((float(t[a]), float(t[b])))
    return out


def _landed_lookup(rec: Recording, sysid: str) -> Callable[[float], bool | None] | None:
    """A function t_s -> was the vehicle landed then (ground truth, else the autopilot's status), or None."""
    for topic in ("state", "status"):
        data = rec.vehicles.get(sysid, {}).get(topic)
        if data is None or "landed" not in data or len(data) == 0:
            continue
        t = data.t_s
        landed = data["landed"]
        ok = np.isfinite(t) & np.array([isinstance(v, (bool, np.bool_)) for v in landed])
        if not ok.any():
            continue
        order = np.argsort(t[ok], kind="stable")
        ts, ls = t[ok][order], _bools(landed[ok])[order]

        def lookup(t_s: float, ts=ts, ls=ls) -> bool | None:
            i = int(np.searchsorted(ts, t_s - 1e-9, side="left"))
            if i < len(ts) and ts[i] - t_s <= LANDED_LOOKUP_S:
                return bool(ls[i])  # the first sample at or after the event
            if i > 0 and t_s - ts[i - 1] <= LANDED_LOOKUP_S:
                return bool(ls[i - 1])
            return None

        return lookup
    return None


def legs_from_mission(
    rec: Recording, sysid: str, armed_s: tuple[float, float]
) -> tuple[tuple[float, float], str] | None:
    """(t_first_corner, t_last_corner) and a description, from the `ItemReached` events in the air."""
    mission = rec.vehicles.get(sysid, {}).get("mission")
    if mission is None or "event" not in mission or "seq" not in mission or len(mission) == 0:
        return None
    landed = _landed_lookup(rec, sysid)
    t0, t1 = armed_s
    corners = []
    for t, ev, seq in zip(mission.t_s, mission["event"], mission["seq"], strict=True):
        if ev != "ItemReached" or not (math.isfinite(t) and math.isfinite(seq)):
            continue
        if not (t0 - 0.05 <= t <= t1 + 0.05):
            continue
        if landed is not None and landed(float(t)) is True:
            continue  # executed on the ground (DO_ items before takeoff) or reached at touchdown (NAV_LAND)
        corners.append((float(t), int(seq)))
    corners.sort()
    if len(corners) < 2 or corners[-1][0] <= corners[0][0]:
        return None
    (ta, sa), (tb, sb) = corners[0], corners[-1]
    return (ta, tb), f"mission items {sa}..{sb} reached in the air (t = {ta:.3f} .. {tb:.3f} s)"


def airborne_window(rec: Recording, sysid: str, armed_s: tuple[float, float]) -> tuple[float, float]:
    """The part of an armed interval during which the vehicle was not on the ground (the whole interval if no
    record says)."""
    t0, t1 = armed_s
    for topic in ("state", "status"):
        data = rec.vehicles.get(sysid, {}).get(topic)
        if data is None or "landed" not in data:
            continue
        d = data.between(t0, t1)
        known = np.array([isinstance(v, (bool, np.bool_)) for v in d["landed"]], dtype=bool)
        air = known & ~_bools(d["landed"]) & np.isfinite(d.t_s)
        if air.any():
            ts = d.t_s[air]
            return float(ts.min()), float(ts.max())
    return armed_s


def infer_case(p_d_ned_m: np.ndarray) -> str:
    """case2 (the paper's vertical square) if the reference spans height, else case1 (horizontal)."""
    p = np.asarray(p_d_ned_m, float)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) == 0:
        return "case2"
    span = p.max(axis=0) - p.min(axis=0)
    return "case2" if span[2] > 0.25 * max(span[0], span[1], 1e-9) else "case1"


# --- scoring and the figures' logs -------------------------------------------------------------------------


def _ref_field(ctrl: TopicData) -> str:
    if "p_ref_ned_m" in ctrl and np.isfinite(np.asarray(ctrl["p_ref_ned_m"], float)).any():
        return "p_ref_ned_m"
    return "p_d_ned_m"


def _vec(ctrl: TopicData, name: str, k: int) -> np.ndarray:
    """Field `name` as (N, k) floats (or (N,) for k = 1); NaN where absent or not numeric."""
    shape = (len(ctrl), k) if k > 1 else (len(ctrl),)
    if name in ctrl:
        try:
            a = np.asarray(ctrl[name], dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is not None and a.size == math.prod(shape):
            return a.reshape(shape)
    return np.full(shape, math.nan)


def flight_log(rec: Recording, sysid: str, window_s: tuple[float, float], ref: str) -> dict[str, np.ndarray]:
    """The `paper_figures` log dict at the `control` samples of the window (t_s from the first corner)."""
    t0, t1 = window_s
    ctrl = rec.topic(sysid, "control").between(t0, t1)
    state = rec.topic(sysid, "state")
    t = ctrl.t_s
    p = interp_rows(t, state.t_s, state["p_ned_m"])
    if "q_wxyz" in state:
        euler = interp_rows(t, state.t_s, euler_from_quaternion(state["q_wxyz"]), angles=True)
    else:
        euler = _vec(ctrl, "euler_rad", 3)
    log = {
        "t_s": t - t0,
        "p": p,
        "p_d": _vec(ctrl, ref, 3),
        "euler": euler,
        "euler_d": _vec(ctrl, "euler_d_rad", 3),
        "eta_hat": _vec(ctrl, "eta_hat_m_s2", 3),
        "zeta_hat": _vec(ctrl, "zeta_hat_rad_s2", 3),
        "thrust_n": _vec(ctrl, "thrust_n", 1),
        "torque_nm": _vec(ctrl, "torque_nm", 3),
    }
    truth = lumped_truth_at(ctrl, state, NOMINAL_INERTIA_KG_M2)  # η, ζ beside η̂, ζ̂ (Figs. 8/13)
    if truth is not None:
        log.update(truth)
    est = estimation_errors(ctrl)  # EKF2_EN = 1: estimate − truth, beside the tracking
    if est is not None:
        log.update({f"est_{k}_err": v for k, v in est.items()})
    ok = np.isfinite(t) & np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(log["p_d"]), axis=1)
    return {k: v[ok] for k, v in log.items()}


def _controller(ctrl: TopicData, armed_s: tuple[float, float]) -> str:
    if "controller" not in ctrl:
        return "unknown"
    names = [v for v in ctrl.between(*armed_s)["controller"] if isinstance(v, str)]
    return Counter(names).most_common(1)[0][0] if names else "unknown"


def check_vehicle(rec: Recording, sysid: str) -> None:
    """Raise ReportError unless the vehicle has non-empty `control` and `state` topics."""
    topics = rec.vehicles.get(sysid)
    if topics is None:
        have = ", ".join(rec.sysids) or "none"
        raise ReportError(f"no vehicle with sysid {sysid} in {rec.directory} (vehicles: {have})")
    for topic, names in REQUIRED_FIELDS.items():
        if topic not in topics:
            raise ReportError(
                f"sysid {sysid}: no {topic!r} topic in {rec.directory / sysid} "
                f"(have {', '.join(sorted(topics)) or 'nothing'}); record with `quadsil telemetry --record` "
                "while the simulator and the autopilot (--zenoh) publish"
            )
        if len(topics[topic]) == 0:
            raise ReportError(f"sysid {sysid}: the {topic!r} topic of {rec.directory} has no records")
        missing = [n for n in names if n not in topics[topic]]
        if missing:
            raise ReportError(
                f"sysid {sysid}: the {topic!r} records have no {', '.join(missing)} "
                "(fields of docs/telemetry.md; schema 1)"
            )


def vehicle_flights(
    rec: Recording, sysid: str, case: str | None = None
) -> tuple[list[FlightReport], list[str]]:
    """Every flight of one vehicle, scored; and notes (fallbacks, skipped intervals)."""
    check_vehicle(rec, sysid)
    ctrl = rec.topic(sysid, "control")
    notes: list[str] = []
    t = ctrl.t_s
    if np.any(np.diff(t[np.isfinite(t)]) < 0):
        notes.append(
            f"sysid {sysid}: simulated time goes back in the recording (a simulator restart?): "
            "flights of different runs may overlap in time"
        )
    intervals = armed_intervals(ctrl)
    if not intervals:
        raise ReportError(
            f"sysid {sysid}: no flight in {rec.directory}: the vehicle was never armed with its controller "
            "running while recorded"
        )
    ref = _ref_field(ctrl)
    fields = TrackingFields(ref_pos=ref)
    flights = []
    for k, armed_s in enumerate(intervals, 1):
        legs = legs_from_mission(rec, sysid, armed_s)
        if legs is not None:
            window, how = legs
        else:
            window = airborne_window(rec, sysid, armed_s)
            how = f"the whole airborne part (t = {window[0]:.3f} .. {window[1]:.3f} s)"
            notes.append(
                f"note: sysid {sysid} flight {k}: no mission events of corners reached in the air; "
                f"metrics over {how}"
            )
        try:
            m = tracking_metrics(rec, sysid, window[0], window[1], fields)
        except ValueError as e:
            notes.append(f"note: sysid {sysid} flight {k} skipped: {e}")
            continue
        log = flight_log(rec, sysid, window, ref)
        f = FlightReport(sysid, k, _controller(ctrl, armed_s), armed_s, window, how, legs is not None, m, log)
        f.case = case or infer_case(log["p_d"])
        if f.controller == "adaptive" and "eta_true" not in log:
            missing = ", ".join(missing_truth_fields(ctrl, rec.topic(sysid, "state")))
            notes.append(
                f"note: sysid {sysid} flight {k}: the records carry no {missing} (a recording older than the "
                "simulator's true accelerations): the estimates figure shows η̂ and ζ̂ without their true terms"
            )
        flights.append(f)
    return flights, notes


# --- output ------------------------------------------------------------------------------------------------


def _num(x: float, fmt: str) -> str:
    return format(x, fmt) if math.isfinite(x) else "n/a"


def table_rows(flights: list[FlightReport]) -> list[tuple[str, ...]]:
    rows = []
    for f in flights:
        m = f.metrics
        rows.append(
            (
                f.sysid,
                str(f.index),
                f.controller,
                f"{f.window_s[0]:.2f}..{f.window_s[1]:.2f}",
                str(m.samples),
                _num(m.rms_pos_err_m, ".3f"),
                _num(m.max_pos_err_m, ".3f"),
                _num(m.rms_att_err_deg, ".3f"),
                _num(m.rms_torque_nm, ".4f"),
                _num(m.energy_j, ".1f"),
            )
        )
    return rows


def format_table(rows: list[tuple[str, ...]]) -> str:
    widths = [max(len(str(x)) for x in col) for col in zip(HEADER, *rows, strict=False)]

    def line(cells) -> str:
        return "  ".join(
            str(c).rjust(w) if i >= 4 else str(c).ljust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        )

    return "\n".join([line(HEADER), line(["-" * w for w in widths])] + [line(r) for r in rows])


def draw_figures(flights: list[FlightReport], out_dir: Path) -> tuple[list[Path], list[str]]:
    """paper_figures per flight, and per case one overlay of flights flown with different controllers."""
    from quadsil_common.figures import paper_figures  # matplotlib only when figures are wanted

    paths: list[Path] = []
    notes: list[str] = []
    several = Counter(f.sysid for f in flights)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # legends of empty panels (η̂/ζ̂ without adaptive run)
        for f in flights:
            if len(f.log["t_s"]) < 2:
                notes.append(f"note: {f.name}: fewer than 2 samples over the legs, no figures")
                continue
            tag = f"sysid{f.sysid}_{f.controller}" + (f"_flight{f.index}" if several[f.sysid] > 1 else "")
            paths += paper_figures([f], out_dir, tag)
            paths += estimation_figures(f, out_dir, tag)
        for case in sorted({f.case for f in flights}):
            group = [f for f in flights if f.case == case and len(f.log["t_s"]) >= 2]
            if len(group) < 2:
                continue
            kinds = [f.kind for f in group]
            if len(set(kinds)) < len(kinds):
                notes.append(
                    f"note: {case}: no overlay figure, several flights share a controller "
                    f"({', '.join(kinds)}); see the per-flight figures"
                )
                continue
            paths += paper_figures(group, out_dir, "all")
    return paths, notes


def estimation_figures(f: FlightReport, out_dir: Path, tag: str) -> list[Path]:
    """With the EKF flying (``est_*_err`` in the log): its position and attitude errors against the truth over
    the legs, three panels each (N, E, D; φ, θ, ψ)."""
    if "est_pos_err" not in f.log or not np.isfinite(f.log["est_pos_err"]).any():
        return []
    from quadsil_common.figures import error_panels, save_figure

    t = f.log["t_s"]
    return [
        save_figure(error_panels([(t, f.log["est_pos_err"], f.kind)], ("N", "E", "D"), "m",
                                 f"{f.name}: EKF position error (estimate − truth)"),
                    out_dir / f"est_pos_{f.case}_{tag}.png"),
        save_figure(error_panels([(t, np.degrees(f.log["est_att_err"]), f.kind)], ("φ", "θ", "ψ"), "deg",
                                 f"{f.name}: EKF attitude error (estimate − truth)"),
                    out_dir / f"est_att_{f.case}_{tag}.png"),
    ]


def write_csv(path: Path, flights: list[FlightReport]) -> None:
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(
            [
                "sysid",
                "flight",
                "controller",
                "case",
                "t0_s",
                "t1_s",
                "legs",
                *TrackingMetrics.__annotations__,
            ]
        )
        for f in flights:
            w.writerow(
                [
                    f.sysid,
                    f.index,
                    f.controller,
                    f.case,
                    f"{f.window_s[0]:.6f}",
                    f"{f.window_s[1]:.6f}",
                    f.legs,
                    *f.metrics.as_dict().values(),
                ]
            )


def report(
    directory: str | Path,
    sysid: int | str | None = None,
    out_dir: str | Path | None = None,
    case: str | None = None,
    figures: bool = True,
    out: Callable[[str], None] = print,
    product: Callable[[str], None] | None = None,
) -> Report:
    """Load `directory`, score every flight (of `sysid`), print the table, write it and the figures to
    `out_dir` (default `directory/report`). Raises `ReportError` when there is nothing to report.

    `out` gets the progress lines; `product` (default `out`) the notes, the table and the files written."""
    result = product or out
    d = Path(directory)
    if not d.exists():
        raise ReportError(f"no recording directory {d}")
    if not d.is_dir() and d.suffix != ".mcap":
        raise ReportError(
            f"{d} is not a directory (give the directory that `quadsil telemetry --record` wrote, or a .mcap file)"
        )
    if case is not None and case not in CASES:
        raise ReportError(f"unknown case {case!r} (one of {', '.join(CASES)})")
    try:
        rec = load_recording(d)
    except OSError as e:
        raise ReportError(f"cannot read {d}: {e.strerror or e}") from None
    for n in rec.notes:  # before anything else: the table below covers only what could be read
        result(f"note: {n}")
    vehicles = [s for s in rec.sysids if s.isdigit()]
    if not vehicles:
        why = "; ".join(rec.notes) or "no <sysid>/<topic>.jsonl files, no recording.mcap"
        raise ReportError(
            f"{d} holds no telemetry ({why}): record one with `quadsil telemetry --record DIR` while a vehicle flies"
        )
    notes: list[str] = []
    flights: list[FlightReport] = []
    if sysid is not None:
        fl, nt = vehicle_flights(rec, str(sysid), case)
        flights, notes = fl, nt
    else:
        errors = []
        for s in vehicles:
            try:
                fl, nt = vehicle_flights(rec, s, case)
            except ReportError as e:
                errors.append(str(e))
                continue
            flights += fl
            notes += nt
        if not flights:
            raise ReportError("; ".join(errors) or f"no flight in {d}")
        notes += [f"note: skipped: {e}" for e in errors]
    if not flights:
        raise ReportError(f"no flight of sysid {sysid} could be scored in {d}: " + "; ".join(notes))

    for n in notes:
        result(n)
    out(f"report of {d}: {len(flights)} flight(s)")
    for f in flights:
        out(f"  {f.name}: {f.controller}, {f.case}, legs = {f.legs}")
    table = format_table(table_rows(flights))
    result(table)
    missing = []
    if all(not math.isfinite(f.metrics.energy_j) for f in flights):
        missing.append("energy: the motors records carry no power_w")
    if all(not math.isfinite(f.metrics.rms_torque_nm) for f in flights):
        missing.append("torque: the control records carry no torque_nm")
    for m in missing:
        result(f"n/a = unavailable ({m})")

    target = Path(out_dir) if out_dir is not None else (d if d.is_dir() else d.with_suffix("")) / "report"
    target.mkdir(parents=True, exist_ok=True)
    (target / "metrics.txt").write_text(table + "\n", encoding="utf-8")
    write_csv(target / "metrics.csv", flights)
    paths: list[Path] = []
    if figures:
        paths, fig_notes = draw_figures(flights, target)
        for n in fig_notes:
            result(n)
        notes += fig_notes
        result(f"{len(paths)} figures written to {target}/")
    result(f"table: {target / 'metrics.csv'}")
    return Report(d, flights, paths, table, [f"note: {n}" for n in rec.notes] + notes)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="quadsil report",
        description="Metrics table and the paper's figures from a telemetry recording.",
    )
    p.add_argument(
        "recording", metavar="RECORDING_DIR", help="directory written by `quadsil telemetry --record` (or a .mcap)"
    )
    p.add_argument("--sysid", type=int, default=None, help="only this vehicle (default: every vehicle)")
    p.add_argument(
        "--out",
        default=None,
        metavar="DIR",
        help="where figures and tables go (default RECORDING_DIR/report)",
    )
    p.add_argument(
        "--case",
        choices=CASES,
        default=None,
        help="the paper case for the figures' numbers (default: inferred, a vertical square is case2)",
    )
    p.add_argument("--no-figures", action="store_true", help="the table only")
    add_verbosity(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
    setup_logging(args, "quadsil report")
    log = logging.getLogger("gcs_scripts.report")  # not __name__: "__main__" when run with -m
    try:
        report(
            args.recording,
            args.sysid,
            args.out,
            args.case,
            figures=not args.no_figures,
            out=log.info,
            product=lambda s: print(s, flush=True),
        )
    except ReportError as e:
        log.error("%s", e)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
