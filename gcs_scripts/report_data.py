"""Load a telemetry recording (`quadsil telemetry --record DIR`, `Recorder`) into numpy arrays, and score it.

Layout (docs/telemetry.md): `DIR/meta.json`, `DIR/<sysid>/<topic>.jsonl` with one line per sample
`{"rx_s": unix receive time, "key": "quadsil/<sysid>/<topic>", "rec": {...the published record...}}`, and
`DIR/<sysid>/alive.jsonl` (liveliness: `kind` put/delete); or `DIR/recording.mcap` (`--format mcap`, read by
`gcs_scripts.recording.read_mcap`, also when its recorder was killed: `Recording.notes` says what was read).

Loading is generic (any JSON object): nested objects flatten to dotted names (`a.b`), numbers become float
arrays (N,), equal-length numeric lists (N, k) arrays, anything else an object array; a field missing from a
record is NaN (or None). `tracking_metrics` aligns `state` to `control` in simulated time and reuses
`quadsil_common.metrics.tracking_metrics`, so recordings are scored exactly like offline runs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from gcs_scripts.recording import read_mcap
from quadsil_common.lumped import lumped_truth
from quadsil_common.metrics import TrackingMetrics, euler_from_quaternion, wrap_pi
from quadsil_common.metrics import tracking_metrics as _metrics_from_arrays

ALIVE_FILE = "alive.jsonl"
META_FILE = "meta.json"


def _flatten(rec: Mapping[str, Any], prefix: str = "", out: dict[str, Any] | None = None) -> dict[str, Any]:
    out = {} if out is None else out
    for k, v in rec.items():
        name = f"{prefix}{k}"
        if isinstance(v, Mapping):
            _flatten(v, name + ".", out)
        else:
            out[name] = v
    return out


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _column(values: list[Any]) -> np.ndarray:
    """One field over N records -> the most specific array that holds it (see module docstring)."""
    present = [v for v in values if v is not None]
    if present and all(_is_num(v) for v in present):
        return np.array([math.nan if v is None else float(v) for v in values], dtype=float)
    if present and all(isinstance(v, bool) for v in present) and len(present) == len(values):
        return np.array(values, dtype=bool)
    if present and all(isinstance(v, list) and all(_is_num(x) or x is None for x in v) for v in present):
        widths = {len(v) for v in present}
        if len(widths) == 1:
            k = widths.pop()
            arr = np.full((len(values), k), math.nan)
            for i, v in enumerate(values):
                if v is not None:
                    arr[i] = [math.nan if x is None else x for x in v]
            return arr
    arr = np.empty(len(values), dtype=object)
    arr[:] = values
    return arr


@dataclass
class TopicData:
    """All samples of one topic of one vehicle; `fields[name]` has one row per sample, in receive order."""

    sysid: str
    topic: str
    rx_s: np.ndarray
    fields: dict[str, np.ndarray]

    def __len__(self) -> int:
        return len(self.rx_s)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.fields[name]

    def __contains__(self, name: str) -> bool:
        return name in self.fields

    @property
    def t_s(self) -> np.ndarray:
        """Simulated time of each sample (NaN where a record had none)."""
        return self.fields.get("t_s", np.full(len(self), math.nan))

    def between(self, t0_s: float | None = None, t1_s: float | None = None) -> TopicData:
        """The samples with t0_s <= t_s <= t1_s."""
        t = self.t_s
        m = np.ones(len(t), dtype=bool)
        if t0_s is not None:
            m &= t >= t0_s
        if t1_s is not None:
            m &= t <= t1_s
        return TopicData(self.sysid, self.topic, self.rx_s[m], {k: v[m] for k, v in self.fields.items()})


def records_to_topic(sysid: str, topic: str, rx_s: Iterable[float], records: Iterable[Mapping]) -> TopicData:
    """Build a `TopicData` from parsed records (used by the loader, and by tests on in-memory data)."""
    rx = np.asarray(list(rx_s), dtype=float)
    flat = [_flatten(r) for r in records]
    names: dict[str, None] = {}
    for f in flat:
        names.update(dict.fromkeys(f))
    return TopicData(sysid, topic, rx, {n: _column([f.get(n) for f in flat]) for n in names})


def load_topic(path: str | Path, sysid: str | None = None, topic: str | None = None) -> TopicData:
    """Load one `<topic>.jsonl` file; lines without a `rec` object (deletes, non-JSON) are skipped."""
    path = Path(path)
    rx, recs = [], []
    with open(path, encoding="utf-8") as f:
        for line in f:
            if not line.strip():
                continue
            try:
                obj = json.loads(line)
            except ValueError:
                continue  # a line cut short by a crash: keep the rest
            rec = obj.get("rec")
            if isinstance(rec, dict):
                rx.append(obj.get("rx_s", math.nan))
                recs.append(rec)
    return records_to_topic(sysid or path.parent.name, topic or path.name[: -len(".jsonl")], rx, recs)


@dataclass
class Recording:
    """A loaded recording: `vehicles[sysid][topic]` -> `TopicData`, `alive[sysid]` -> [(rx_s, online)] of all
    its processes, `processes[sysid][process]` -> the same per process (`quadsil/<sysid>/alive/<process>`)."""

    directory: Path
    meta: dict[str, Any]
    vehicles: dict[str, dict[str, TopicData]] = field(default_factory=dict)
    alive: dict[str, list[tuple[float, bool]]] = field(default_factory=dict)
    processes: dict[str, dict[str, list[tuple[float, bool]]]] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)  # what could not be read (a truncated MCAP file, ...)
    files: list[Path] = field(default_factory=list)  # the MCAP files read

    @property
    def gaps(self) -> dict[str, dict[str, Any]]:
        """The recorder's sequence gaps per `<sysid>/<topic>` (meta.json "sequence"; {} for older recordings)."""
        return self.meta.get("sequence", {})

    @property
    def sysids(self) -> list[str]:
        return sorted(self.vehicles, key=lambda s: (len(s), s))

    def topic(self, sysid: int | str, topic: str) -> TopicData:
        try:
            return self.vehicles[str(sysid)][topic]
        except KeyError:
            have = {s: sorted(t) for s, t in self.vehicles.items()}
            raise KeyError(
                f"no topic {topic!r} for sysid {sysid} in {self.directory} (have {have})"
            ) from None


def load_recording(directory: str | Path) -> Recording:
    """Load every `<sysid>/<topic>.jsonl` under `directory` (topic sub-keys `a/b` are stored as `a.b`) and
    every `*.mcap` file in it; `directory` may also name one `.mcap` file."""
    d = Path(directory)
    if d.is_file() and d.suffix == ".mcap":
        rec = Recording(d, {})
        _add_mcap(rec, d)
        return rec
    if not d.is_dir():
        raise FileNotFoundError(f"no recording directory {d}")
    meta_path = d / META_FILE
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8")) if meta_path.exists() else {}
    except ValueError:
        meta = {}
    rec = Recording(d, meta if isinstance(meta, dict) else {})
    for path in sorted(d.glob("*.mcap"), key=lambda p: (len(p.name), p.name)):  # recording.mcap, recording-1, ..
        _add_mcap(rec, path)
    for vdir in sorted(p for p in d.iterdir() if p.is_dir()):
        for path in sorted(vdir.glob("*.jsonl")):
            if path.name == ALIVE_FILE:
                events = []
                for line in path.read_text(encoding="utf-8").splitlines():
                    try:
                        obj = json.loads(line)
                    except ValueError:
                        continue
                    event = (float(obj.get("rx_s", math.nan)), obj.get("kind", "put") == "put")
                    events.append(event)
                    parts = str(obj.get("key", "")).split("/")
                    process = parts[3] if len(parts) == 4 and parts[2] == "alive" else "?"
                    rec.processes.setdefault(vdir.name, {}).setdefault(process, []).append(event)
                rec.alive[vdir.name] = events
                continue
            data = load_topic(path, vdir.name, path.name[: -len(".jsonl")])
            rec.vehicles.setdefault(vdir.name, {})[data.topic] = data
    return rec


def _add_mcap(rec: Recording, path: Path) -> None:
    """Add one MCAP file's topics and liveliness to `rec` (several files of one recording follow each other)."""
    got = read_mcap(path)
    rec.files.append(path)
    rec.notes += got.notes
    if not rec.meta and got.meta:
        rec.meta = got.meta
    for what, n in sorted(got.other.items()):
        rec.notes.append(f"{path.name}: {n} messages of {what} are no JSON records (not loaded)")
    for key, rows in got.samples.items():
        sysid, _, topic = key.partition("/")[2].partition("/")
        if not key.startswith("quadsil/") or not topic:
            sysid, topic = "_", key
        topic = topic.replace("/", ".")  # as the JSON Lines files name sub-keys
        old = rec.vehicles.setdefault(sysid, {}).get(topic)
        new = records_to_topic(sysid, topic, [r for r, _ in rows], [x for _, x in rows])
        rec.vehicles[sysid][topic] = new if old is None else _concat(old, new)
    for key, events in got.alive.items():
        parts = key.split("/")
        sysid, process = (parts[1], parts[3]) if len(parts) == 4 else ("_", "?")
        rec.alive.setdefault(sysid, []).extend(events)
        rec.processes.setdefault(sysid, {}).setdefault(process, []).extend(events)
    for events in rec.alive.values():
        events.sort(key=lambda e: e[0])


def _concat(a: TopicData, b: TopicData) -> TopicData:
    """`a` then `b` (two files of one recording), fields missing in one side filled as a missing field is."""
    rows_a = [{k: _cell(v[i]) for k, v in a.fields.items()} for i in range(len(a))]
    rows_b = [{k: _cell(v[i]) for k, v in b.fields.items()} for i in range(len(b))]
    return records_to_topic(a.sysid, a.topic, np.concatenate([a.rx_s, b.rx_s]), rows_a + rows_b)


def _cell(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return [None if math.isnan(x) else float(x) for x in v]
    if isinstance(v, (np.floating, float)):
        return None if math.isnan(v) else float(v)
    return v.item() if isinstance(v, np.generic) else v


def interp_rows(t_new: np.ndarray, t: np.ndarray, y: np.ndarray, angles: bool = False) -> np.ndarray:
    """Linear interpolation of each column of `y` (N, k) at `t_new`; NaN outside `t`'s range.

    `angles`: unwrap before and wrap to (-π, π] after, so that ψ crossing ±π does not interpolate through 0.
    """
    y = np.asarray(y, dtype=float).reshape(len(t), -1)
    ok = np.isfinite(t) & np.all(np.isfinite(y), axis=1)
    t, y = np.asarray(t, dtype=float)[ok], y[ok]
    out = np.full((len(t_new), y.shape[1]), math.nan)
    if len(t) == 0:
        return out
    order = np.argsort(t, kind="stable")
    t, y = t[order], y[order]
    if angles:
        y = np.unwrap(y, axis=0)
    inside = (t_new >= t[0]) & (t_new <= t[-1])
    for j in range(y.shape[1]):
        out[inside, j] = np.interp(t_new[inside], t, y[:, j])
    return wrap_pi(out) if angles else out


@dataclass(frozen=True)
class TrackingFields:
    """Field names used for scoring; the defaults are those of docs/telemetry.md."""

    ref_pos: str = "p_d_ned_m"  # control: the paper's P_d(t)
    ref_att: str = "euler_d_rad"  # control: Θ_d (Eqs. 30-31)
    torque: str = "torque_nm"  # control: τ (Eq. 49)
    pos: str = "p_ned_m"  # state: ground-truth position
    quat: str = "q_wxyz"  # state: ground-truth attitude
    att_fallback: str = "euler_rad"  # control: measured Θ, used when state has no quaternion
    power: str = "power_w"  # motors: electrical power of all motors (optional)


def tracking_metrics(
    recording: Recording,
    sysid: int | str,
    t0_s: float | None = None,
    t1_s: float | None = None,
    fields: TrackingFields = TrackingFields(),
) -> TrackingMetrics:
    """RMS/max position error |P − P_d| and RMS attitude error |Θ − Θ_d| of one vehicle over [t0_s, t1_s].

    Evaluated at the `control` samples: the reference comes from `control`, the true position and attitude
    from `state` interpolated to the control times (both are stamped with simulated `t_s`). Samples outside
    the state's time span are left out.
    """
    ctrl = recording.topic(sysid, "control").between(t0_s, t1_s)
    state = recording.topic(sysid, "state")
    t = ctrl.t_s
    p = interp_rows(t, state.t_s, state[fields.pos])
    if fields.quat in state:
        att = interp_rows(t, state.t_s, euler_from_quaternion(state[fields.quat]), angles=True)
    else:
        att = np.asarray(ctrl[fields.att_fallback], dtype=float)
    pd = np.asarray(ctrl[fields.ref_pos], dtype=float).reshape(len(t), -1)
    attd = np.asarray(ctrl[fields.ref_att], dtype=float).reshape(len(t), -1)
    ok = np.isfinite(t) & np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(pd), axis=1)
    ok &= np.all(np.isfinite(att), axis=1) & np.all(np.isfinite(attd), axis=1)
    if not ok.any():
        raise ValueError(f"sysid {sysid}: no control sample overlaps the state samples in time")
    torque = ctrl[fields.torque][ok] if fields.torque in ctrl else None
    power = dt_s = None
    motors = recording.vehicles.get(str(sysid), {}).get("motors")
    if motors is not None and fields.power in motors:
        m = motors.between(t0_s, t1_s)
        pw = np.asarray(m[fields.power], dtype=float)
        pw = pw.sum(axis=1) if pw.ndim == 2 else pw  # per-motor powers -> vehicle
        if len(m) > 1:
            power, dt_s = pw, float(np.median(np.diff(m.t_s)))
    return _metrics_from_arrays(p[ok], pd[ok], att[ok], attd[ok], torque_nm=torque, power_w=power, dt_s=dt_s)


ESTIMATE_TRUTH = (("p_ned_m", "true_p_ned_m"), ("v_ned_m_s", "true_v_ned_m_s"), ("euler_rad", "true_euler_rad"))


def estimation_errors(ctrl: TopicData) -> dict[str, np.ndarray] | None:
    """The EKF's errors at the `control` samples that carry the truth beside the estimate (``state_source =
    ekf``, docs/telemetry.md): ``pos`` (m), ``vel`` (m/s), ``att`` (rad, wrapped to ±π), each (N, 3) estimate −
    truth, NaN rows where a sample lacks either; None when no sample carries the truth (EKF2_EN = 0)."""
    if "true_p_ned_m" not in ctrl:
        return None
    out = {}
    for (est, true), name in zip(ESTIMATE_TRUTH, ("pos", "vel", "att"), strict=True):
        e = np.full((len(ctrl), 3), math.nan)
        if est in ctrl and true in ctrl:
            a, b = np.asarray(ctrl[est]), np.asarray(ctrl[true])
            if a.dtype == float and b.dtype == float and a.shape == b.shape == e.shape:  # (N, 3), NaN = absent
                e = a - b
        out[name] = wrap_pi(e) if name == "att" else e
    return out


TRUTH_STATE_FIELDS = ("a_ned_m_s2", "omega_dot_frd_rad_s2", "omega_frd_rad_s")  # state: v̇, Ω̇, Ω (the plant's)
TRUTH_CONTROL_FIELDS = ("u_applied_m_s2", "torque_nm")  # control: u after the tilt limit, the commanded τ


def _rows3(data: TopicData, name: str) -> np.ndarray:
    """Field `name` as (N, 3) floats; NaN rows where a record lacks it (or it is not 3 numbers)."""
    a = data.fields.get(name)
    if a is not None and a.dtype == float and a.shape == (len(data), 3):
        return a
    return np.full((len(data), 3), math.nan)


def missing_truth_fields(ctrl: TopicData, state: TopicData) -> list[str]:
    """The fields `lumped_truth_at` needs that no record carries (`topic.field`); [] when it can compute."""
    return [f"state.{n}" for n in TRUTH_STATE_FIELDS if n not in state] + [
        f"control.{n}" for n in TRUTH_CONTROL_FIELDS if n not in ctrl
    ]


def lumped_truth_at(ctrl: TopicData, state: TopicData, inertia_kg_m2) -> dict[str, np.ndarray] | None:
    """The true lumped terms at the `control` samples, ``eta_true`` (Eq. 16, NED, m/s²) and ``zeta_true``
    (Eq. 17, FRD, rad/s²), each (N, 3), by :func:`quadsil_common.lumped.lumped_truth` from the `state` record
    of the same simulated instant (`t_s` equal to the microsecond: both processes stamp the HIL set's
    `time_usec`) and the control record's `u_applied_m_s2` and `torque_nm`; ``inertia_kg_m2`` is the
    controller's nominal diagonal inertia. NaN rows where no state record has that instant. None when the
    records lack a field (`missing_truth_fields`: a recording older than the simulator's accelerations)."""
    if missing_truth_fields(ctrl, state):
        return None
    tc, ts, n = ctrl.t_s, state.t_s, len(ctrl)
    idx = np.full(n, -1)  # the state row of each control sample's instant
    ok = np.isfinite(ts)
    if ok.any():
        keys, rows = np.round(ts[ok] * 1e6).astype(np.int64), np.flatnonzero(ok)
        order = np.argsort(keys, kind="stable")
        keys, rows = keys[order], rows[order]
        tc_ok = np.isfinite(tc)
        want = np.round(np.where(tc_ok, tc, 0.0) * 1e6).astype(np.int64)
        i = np.minimum(np.searchsorted(keys, want), len(keys) - 1)
        hit = tc_ok & (keys[i] == want)
        idx[hit] = rows[i[hit]]
    hit = idx >= 0

    def at(name: str) -> np.ndarray:
        out = np.full((n, 3), math.nan)
        out[hit] = _rows3(state, name)[idx[hit]]
        return out

    eta, zeta = lumped_truth(at("a_ned_m_s2"), at("omega_dot_frd_rad_s2"), at("omega_frd_rad_s"),
                             _rows3(ctrl, "u_applied_m_s2"), _rows3(ctrl, "torque_nm"), inertia_kg_m2)
    return {"eta_true": eta, "zeta_true": zeta}
