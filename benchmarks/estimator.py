"""Estimator benchmark: the paper's case 2 mission flown through MAVLink with EKF2_EN = 1 and = 0, per controller.

For each controller (adaptive, nonadaptive, pid) and each state source, one vehicle (``quadsil up --speed 0
--scenario ground``: the Table 2 vehicle with drag and disturbances, landed; instance 7, so that other vehicles
on this machine keep their ports) flies ``quadsil fly --case case2`` while ``quadsil telemetry --record``
records its Zenoh ``control`` topic. From the control records (simulated time, 50 Hz) while the controller
flies: the estimation error of the EKF against the simulator's truth beside it (RMS |p̂ − p|, |v̂ − v|,
attitude |Θ̂ − Θ|), and the tracking error |P − P_d| measured with the truth and with what the controller flew
on. Every process started here is stopped by its pid, also on failure.

Prints ``name: value unit`` lines. Run: ``python -m benchmarks.estimator [--controllers adaptive pid] [--seed 1]``
(~3 min a flight on a free 2-core machine).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from autopilot.control.gains import KINDS

REPO = Path(__file__).resolve().parents[1]
PY = sys.executable
INSTANCE = 7
SYSID = INSTANCE + 1
API_PORT = 14540 + INSTANCE
AIRBORNE_M = 0.3  # true altitude above which the vehicle counts as flying (LNDMC_ALT_MAX)


def _start(args, log_path) -> subprocess.Popen:
    log = open(log_path, "w")  # noqa: SIM115 - closed with the process
    return subprocess.Popen(args, cwd=REPO, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM to the process group this script started (by its pid), then SIGKILL."""
    if proc.poll() is not None:
        return
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def _wait_ready(log: Path, proc: subprocess.Popen, timeout_s: float) -> None:
    """Until ``quadsil up`` says the vehicle is ready (the HIL lockstep runs)."""
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if "ready (HIL lockstep established)" in log.read_text():
            return
        if proc.poll() is not None:
            raise RuntimeError(f"quadsil up exited ({proc.returncode}): {log.read_text()[-300:]}")
        time.sleep(0.5)
    raise RuntimeError(f"no vehicle ready within {timeout_s:.0f} s")


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2 * math.pi) - math.pi


def metrics(control_jsonl: Path) -> dict:
    """Errors over the control records while the controller flies (those that carry P_d) and the vehicle is
    airborne (true altitude above AIRBORNE_M), from takeoff to the first touchdown (the ground contact's kinematic
    touchdown is left out, see docs/paper.md "State estimation"), and where the vehicle came to rest (the last
    record)."""
    recs, last, landed = [], None, False
    with open(control_jsonl) as f:
        for line in f:
            r = json.loads(line)
            r = r.get("rec", r)  # the recorder's line: {"rx_s", "key", "rec": the record}
            last = r
            true_p = r.get("true_p_ned_m", r.get("p_ned_m"))
            flying = r.get("armed") and "p_d_ned_m" in r and true_p is not None and -true_p[2] > AIRBORNE_M
            if flying and not landed:
                recs.append(r)
            elif recs and not flying:
                landed = True  # the first touchdown ends the window
    if not recs:
        raise RuntimeError(f"{control_jsonl}: no control record while flying")
    arr = lambda k: np.array([r[k] for r in recs], dtype=float)  # noqa: E731
    rms = lambda e: float(np.sqrt(np.mean(np.sum(np.square(e), axis=1))))  # noqa: E731
    p, v, eu, pd = arr("p_ned_m"), arr("v_ned_m_s"), arr("euler_rad"), arr("p_d_ned_m")
    out = {"samples": len(recs), "flown_s": recs[-1]["t_s"] - recs[0]["t_s"]}
    if "true_p_ned_m" in recs[0]:
        tp, tv, te = arr("true_p_ned_m"), arr("true_v_ned_m_s"), arr("true_euler_rad")
        out.update(est_pos_rms_m=rms(p - tp), est_vel_rms_m_s=rms(v - tv), est_att_rms_rad=rms(_wrap(eu - te)),
                   est_pos_max_m=float(np.max(np.linalg.norm(p - tp, axis=1))))
    else:
        tp = p
    out["track_true_rms_m"] = rms(tp - pd)
    out["track_flown_rms_m"] = rms(p - pd)
    out["track_true_max_m"] = float(np.max(np.linalg.norm(tp - pd, axis=1)))
    rest = np.array(last.get("true_p_ned_m", last["p_ned_m"]), dtype=float)
    out["rest_from_home_m"] = float(np.hypot(rest[0], rest[1]))
    return out


def fly_once(controller: str, ekf: int, seed: int, scenario: str, work: Path, timeout_s: float) -> dict:
    tag = f"{controller}_ekf{ekf}"
    params = work / f"{tag}.params"
    params.write_text(f"EKF2_EN {ekf}\n")
    rec_dir = work / f"rec_{tag}"
    # numba's cache of a package is dropped when any of its sources changes: fill it first, so that neither
    # process compiles inside the lockstep
    subprocess.run([PY, "-m", "quadsil.jit_warm"], cwd=REPO, check=True, capture_output=True)
    subprocess.run([PY, "-c", "from autopilot.estimator.source import warm_once; warm_once()"], cwd=REPO,
                   check=True, capture_output=True)
    up = _start([PY, "-m", "quadsil", "up", "--instance", str(INSTANCE), "--speed", "0", "--seed", str(seed),
                 "--scenario", scenario, "--lockstep-timeout", "300", "--", "--params", str(params)],
                work / f"up_{tag}.log")
    tel = None
    try:
        _wait_ready(work / f"up_{tag}.log", up, timeout_s=300.0)  # start-up may compile (a stale numba cache)
        tel = _start([PY, "-m", "quadsil", "telemetry", "--record", str(rec_dir), "--format", "jsonl",
                      "--duration", str(timeout_s)],
                     work / f"tel_{tag}.log")
        fly = subprocess.run(
            [PY, "-m", "quadsil", "fly", "--connect", f"udpin:127.0.0.1:{API_PORT}", "--case", "case2",
             "--controller", controller, "--timeout", str(timeout_s), "--tlog", str(work / f"{tag}.tlog")],
            cwd=REPO, capture_output=True, text=True, timeout=timeout_s + 60,
        )
        (work / f"fly_{tag}.log").write_text(fly.stdout + fly.stderr)
        if fly.returncode != 0:
            raise RuntimeError(f"{tag}: quadsil fly failed ({fly.returncode}): {fly.stderr.strip()[-300:]}")
        time.sleep(1.0)
    finally:
        if tel is not None:
            _stop(tel)
        _stop(up)
    m = metrics(rec_dir / str(SYSID) / "control.jsonl")
    m["completed"] = 1
    return m


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    # se3 only on request: each kind is two SIL flights (~3 min each on a free machine)
    ap.add_argument("--controllers", nargs="+", default=["adaptive", "nonadaptive", "pid"],
                    choices=KINDS, help="kinds to fly (default adaptive nonadaptive pid; add se3 by name)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scenario", default="ground", help="simulator scenario with a ground to take off from")
    ap.add_argument("--timeout", type=float, default=900.0, help="wall seconds per flight")
    ap.add_argument("--keep", help="directory to keep logs and recordings in (default: a temporary one)")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(a.keep or tmp)
        work.mkdir(parents=True, exist_ok=True)
        for c in a.controllers:
            for ekf in (1, 0):
                try:
                    m = fly_once(c, ekf, a.seed, a.scenario, work, a.timeout)
                except Exception as e:  # noqa: BLE001 - report and go on with the next flight
                    print(f"{c}_ekf{ekf}_completed: 0 (error: {e})", flush=True)
                    continue
                units = {"samples": "", "flown_s": "s", "completed": ""}
                for k, v in m.items():
                    u = units.get(k, "rad" if k.endswith("_rad") else "m/s" if k.endswith("_m_s") else "m")
                    print(f"{c}_ekf{ekf}_{k.removesuffix('_' + u.replace('/', '_')) if u else k}: "
                          f"{v:.4g} {u}".rstrip(), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
