"""The in-process closed loop: the simulator's plant and the autopilot's controller composed from outside both.

No network: each control period the plant state is turned into the autopilot's Measurement exactly as the SIL link
does (float32 ODOMETRY fields through ``autopilot.state_source``), one controller step runs, and the plant integrates
the motor command over the control period at the physics step. The same seed gives the same flight, in this loop and
over MAVLink.

Two implementations of that loop, which take the same float64 steps: a compiled one (:func:`_fly_span`, one call
per few seconds of flight: the plant's RK4, the state source and the controller kernels, called from machine code)
for scenarios whose only scheduled events are gusts (the Monte Carlo's), and the step-by-step Python one through
``Plant`` and ``Controller``, which also applies faults and payload changes. ``tests/test_closed_loop.py`` holds
them bit-identical.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from autopilot import trajectories
from autopilot.control.controller import (
    O_CMD,
    O_ETA,
    O_EULD,
    O_SIZE,
    O_T,
    O_TAU,
    O_UAPP,
    O_ZETA,
    control_step_into,
    make_controller,
)
from autopilot.control.host import hover_rotor_rad_s
from autopilot.control.nominal import N_IX
from autopilot.control.types import Reference
from autopilot.state_source import measurement_from_odometry, measurement_rows_into
from quadsil_common.metrics import TrackingMetrics, tracking_metrics
from quadsil_lab._jit import jit
from simulator.dynamics import integrate_cmd_into
from simulator.faults import GustEvent
from simulator.scenario import Plant, Scenario, load_scenario

CONTROL_RATE_HZ = 250.0


def measurement_of(x: np.ndarray):
    """What the autopilot sees of plant state ``x``: the ODOMETRY message's float32 fields (contracts.md)."""
    f = x.astype(np.float32)
    return measurement_from_odometry(f[0:3], f[3:6], f[6:10], f[10:13])


def wire_motor_cmd(motor_cmd: np.ndarray) -> np.ndarray:
    """The motor command as the simulator applies it after HIL_ACTUATOR_CONTROLS: float32, NaN → 0, clipped."""
    c = np.asarray(motor_cmd, dtype=np.float32).astype(np.float64)
    return np.fmin(np.fmax(c, 0.0), 1.0)  # fmax/fmin drop NaN: NaN -> 0


@jit
def motor_power_w(volts, omega_r, k_e: float, r_dc: float) -> float:
    """Σ electrical power of the four motors, W: V_i (V_i − k_e ω_i) / R (Eq. 12's armature current times its
    voltage), summed in motor order (as the equivalence test's numpy sum over a row)."""
    s = 0.0
    for i in range(4):
        s += volts[i] * (volts[i] - k_e * omega_r[i])
    return s / r_dc


@jit
def lumped_truth_into(v0, v1, w0, w1, u_applied, torque_nm, inertia, dt_s: float, out) -> None:
    """The true lumped uncertainties over one control period, as the paper defines them, into ``out`` (6,):

    - η (Eq. 16, ``v̇ = u + η``): the plant's mean acceleration over the period, (v1 − v0)/dt, minus the virtual
      control the step applied, ``u = g e3 − (T/m) R_d e3`` (``u_applied``, after the tilt limit); NED, m/s².
    - ζ (Eq. 17, ``Ω̇ = Γ(Ω) + ū + ζ``): (Ω1 − Ω0)/dt minus ``Γ(Ω0) = −I⁻¹(Ω0 × I Ω0)`` and ``ū = I⁻¹τ``, with the
      controller's nominal inertia I and its commanded torque τ (so motor lag, saturation and the unknown
      inertia all land in ζ, as they do for the estimate ζ̂); body FRD, rad/s².

    v0, w0: the true velocity and body rates at the step; v1, w1: one control period later."""
    for i in range(3):
        out[i] = (v1[i] - v0[i]) / dt_s - u_applied[i]
    ix, iy, iz = inertia[0], inertia[1], inertia[2]
    p, q, r = w0[0], w0[1], w0[2]
    gamma0 = -(q * r * (iz - iy)) / ix  # −I⁻¹(Ω × IΩ), row by row for a diagonal I
    gamma1 = -(r * p * (ix - iz)) / iy
    gamma2 = -(p * q * (iy - ix)) / iz
    out[3] = (w1[0] - w0[0]) / dt_s - gamma0 - torque_nm[0] / ix
    out[4] = (w1[1] - w0[1]) / dt_s - gamma1 - torque_nm[1] / iy
    out[5] = (w1[2] - w0[2]) / dt_s - gamma2 - torque_nm[2] / iz


@dataclass
class RunLog:
    """Samples at the log rate; arrays with one row per sample."""

    t_s: list = field(default_factory=list)
    p: list = field(default_factory=list)
    p_d: list = field(default_factory=list)
    euler: list = field(default_factory=list)
    euler_d: list = field(default_factory=list)
    eta_hat: list = field(default_factory=list)
    zeta_hat: list = field(default_factory=list)
    eta_true: list = field(default_factory=list)
    zeta_true: list = field(default_factory=list)
    thrust_n: list = field(default_factory=list)
    torque_nm: list = field(default_factory=list)
    volts: list = field(default_factory=list)
    rotor_rad_s: list = field(default_factory=list)

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.__dict__.items()}


@dataclass
class RunResult:
    case: str
    kind: str
    preset: str
    scenario: str
    metrics: TrackingMetrics
    log: dict[str, np.ndarray]
    wall_s: float
    sim_s: float
    diverged: bool = False


def reference_table(case: str, t_s: np.ndarray) -> np.ndarray:
    """P_d(t) for every control step (rows), NED."""
    return reference_rows(case, t_s)[0]


def reference_rows(case: str, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P_d(t) (rows, NED) and ψ_d(t) (rad) for every control step."""
    fn = trajectories.TRAJECTORIES[case]
    rows = [fn(float(t)) for t in t_s]
    return np.array([p for p, _ in rows]).reshape(len(rows), 3), np.array([psi for _, psi in rows], dtype=np.float64)


def resolve_scenario(scenario: str | Scenario, seed: int | None) -> Scenario:
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if seed is not None:
        sc = sc.with_seed(seed) if hasattr(sc, "with_seed") else _replace(sc, seed=seed)
    return sc


def _replace(sc, **kw):
    import dataclasses

    return dataclasses.replace(sc, **kw)


def run_case(
    case: str = "case2",
    kind: str = "adaptive",
    preset: str = "default",
    scenario: str | Scenario = "paper",
    duration_s: float = trajectories.CASE_DURATION_S,
    seed: int | None = 0,
    overrides: dict | None = None,
    control_rate_hz: float = CONTROL_RATE_HZ,
    log_every: int = 5,
    progress: Callable[[float], None] | None = None,
    reference: np.ndarray | None = None,
    divergence_m: float = 50.0,
    compiled: bool | None = None,
    ideal_actuators: bool = False,
) -> RunResult:
    """Fly ``case``'s P_d(t), ψ_d(t) with one controller; metrics over the whole run (the rectangle's legs).

    ``reference``: P_d rows (n, 3) with ψ_d = 0, or (n, 4) rows (north, east, down, ψ_d) instead of the case's.
    ``compiled``: None (default) takes the compiled loop unless the scenario schedules faults or payload
    changes, or ``ideal_actuators`` is set; False forces the step-by-step loop (the same flight, bit for bit).
    ``ideal_actuators``: the paper's Section 4 assumption, T and τ applied as commanded: before each control
    period the rotors are set to the steady speed of their commanded voltage (Eq. 12 with ω̇ = 0), so they hold
    it through the period and no motor lag is left; the voltage limit stays. Step by step only."""
    sc = resolve_scenario(scenario, seed)
    plant = Plant(sc)
    dt = 1.0 / control_rate_hz
    n = int(round(duration_s * control_rate_hz))
    t_grid = np.arange(n) * dt
    if isinstance(log_every, bool) or not isinstance(log_every, int) or log_every < 1:
        raise ValueError(f"log_every must be a whole number >= 1, got {log_every!r}")
    if reference is not None:
        reference = np.asarray(reference, dtype=np.float64)
        if reference.shape not in ((n, 3), (n, 4)):  # the compiled loop indexes it without bounds checks
            raise ValueError(f"reference must have one row per control step, shape ({n}, 3) or ({n}, 4) with "
                             f"ψ_d; got {reference.shape}")
        p_ref = np.ascontiguousarray(reference[:, :3])
        psi_ref = np.ascontiguousarray(reference[:, 3]) if reference.shape[1] == 4 else np.zeros(n)
    else:
        p_ref, psi_ref = reference_rows(case, t_grid)
    p0 = plant.x[0:3].copy()
    p_ref = p_ref + p0  # trajectories start at the vehicle's initial position (the paper's p0 = 0)
    ctrl = make_controller(kind, preset=preset, overrides=overrides, dt_s=dt)
    meas = measurement_of(plant.x)
    # as the autopilot takes over an airborne vehicle (ControllerHost.reset): the rotor observer at the nominal
    # hover speed (the airborne plant starts there); landed, at rest
    rotor = hover_rotor_rad_s(ctrl) if sc.airborne else 0.0
    ctrl.reset(meas, Reference(p_ref[0], float(psi_ref[0])), rotor_rad_s=np.full(4, rotor))
    k_e = plant_param(plant, "k_e")
    r_dc = plant_param(plant, "r_dc")
    v_max = plant_param(plant, "v_max")
    only_gusts = all(isinstance(e, GustEvent) for e in sc.events)
    if compiled is None:
        compiled = only_gusts and not ideal_actuators  # faults and payload changes: the Plant, step by step
    elif compiled and not only_gusts:
        raise ValueError("the compiled loop applies no scheduled faults or payload changes; use compiled=False")
    elif compiled and ideal_actuators:
        raise ValueError("ideal actuators fly step by step only; use compiled=False or None")
    t0 = time.perf_counter()
    if compiled:
        arr, power, k, diverged = _fly_compiled(plant, ctrl, p_ref, psi_ref, t_grid, kind, log_every, divergence_m,
                                                progress, k_e, r_dc, v_max)
    else:
        arr, power, k, diverged = _fly_stepwise(plant, ctrl, p_ref, psi_ref, t_grid, kind, log_every, divergence_m,
                                                progress, k_e, r_dc, v_max, ideal_actuators)
    wall = time.perf_counter() - t0
    m = tracking_metrics(arr["p"], arr["p_d"], arr["euler"], arr["euler_d"], arr["torque_nm"],
                         power[: k + 1], dt)
    if diverged:
        m = TrackingMetrics(float("inf"), float("inf"), m.rms_att_err_deg, m.rms_torque_nm, m.energy_j, m.samples)
    name = scenario if isinstance(scenario, str) else getattr(scenario, "name", "custom")
    return RunResult(case, kind, preset, name, m, arr, wall, (k + 1) * dt, diverged)


def _fly_stepwise(plant, ctrl, p_ref, psi_ref, t_grid, kind, log_every, divergence_m, progress, k_e, r_dc, v_max,
                  ideal_actuators=False):
    """The loop step by step through Plant.advance and Controller.step: (log arrays, power, last k, diverged)."""
    n = len(t_grid)
    dt = ctrl.dt_s
    log = RunLog()
    power = np.empty(n)
    diverged = False
    inertia = ctrl.kernel_inputs()[2][N_IX:N_IX + 3]
    for k in range(n):
        ref = Reference(p_ref[k], float(psi_ref[k]))
        meas = measurement_of(plant.x)
        cmd = ctrl.step(meas, ref)
        applied = wire_motor_cmd(cmd.motor_cmd)
        volts = applied * v_max
        if ideal_actuators:  # the rotors at their commanded steady speed at once (Eq. 12, ω̇ = 0): no lag
            x_ideal = plant.x.copy()
            x_ideal[13:17] = [plant.params.steady_rotor_speed_rad_s(v) for v in volts]
            plant.x = x_ideal
        omega_r = plant.x[13:17]
        power[k] = motor_power_w(volts, omega_r, k_e, r_dc)
        if k % log_every == 0:
            it = ctrl.internals()
            log.t_s.append(t_grid[k])
            log.p.append(meas.p_ned_m)
            log.p_d.append(p_ref[k])
            log.euler.append(meas.euler_rad)
            log.euler_d.append(cmd.euler_d_rad)
            # the adaptive estimates η̂, ζ̂ (Eqs. 24, 52); the PID has none to show (its integrators are not estimates)
            log.eta_hat.append(it.get("eta_hat_m_s2", np.zeros(3)) if kind != "pid" else np.zeros(3))
            log.zeta_hat.append(it.get("zeta_hat_rad_s2", np.zeros(3)) if kind != "pid" else np.zeros(3))
            log.thrust_n.append(cmd.thrust_n)
            log.torque_nm.append(cmd.torque_nm)
            log.volts.append(volts)
            log.rotor_rad_s.append(omega_r.copy())
            if progress is not None and k % (log_every * 250) == 0:
                progress(k / n)
        x0 = plant.x
        plant.advance(applied, dt)
        if k % log_every == 0:  # η, ζ over this control period (the plant replaces x, never changes it in place)
            truth = np.empty(6)
            lumped_truth_into(x0[3:6], plant.x[3:6], x0[10:13], plant.x[10:13], it["u_applied_m_s2"],
                              cmd.torque_nm, inertia, dt, truth)
            log.eta_true.append(truth[0:3])
            log.zeta_true.append(truth[3:6])
        if k % 25 == 0 and not (np.linalg.norm(plant.x[0:3] - p_ref[k]) <= divergence_m):  # NaN fails too
            diverged = True
            break
    return log.arrays(), power, k, diverged


# the compiled loop's log: one float64 table, these columns in RunLog's order
_LOG_COLUMNS = (("t_s", 1), ("p", 3), ("p_d", 3), ("euler", 3), ("euler_d", 3), ("eta_hat", 3), ("zeta_hat", 3),
                ("eta_true", 3), ("zeta_true", 3), ("thrust_n", 1), ("torque_nm", 3), ("volts", 4),
                ("rotor_rad_s", 4))
_LOG_WIDTH = sum(w for _, w in _LOG_COLUMNS)
_SPAN_STEPS = 1250  # control steps per compiled call (5 s at 250 Hz): the progress callback runs between calls


@jit
def _fly_span(k0, k1, kind, g, nom, st, st_next, dt_ctrl, att, p_ref, psi_ref, x, P, dt_phys, dt_us, n_phys, t_us,
              hold_us, forces, torques, gust, gust_on, ground_z, ground_on, v_max, k_e, r_dc, log_every, show_estimates,
              divergence_m, power, log):
    """Control steps k0..k1-1 of :func:`_fly_stepwise`, the same arithmetic in one call: the float32 ODOMETRY
    measurement (state_source), one controller step (Eqs. 16–52), the wire's float32 motor command, the plant's
    RK4 (Eqs. 1–15, 53–54) over the control period with the disturbance held per hold period (rows of
    forces/torques), plus ``gust[k]`` where ``gust_on[k]`` (the scheduled gusts' sum during step k, added as
    the Plant adds it). Updates x, st, power and log in place; returns (last k, diverged, t_us)."""
    src = np.empty(13)
    m = np.empty((4, 3))
    out = np.empty(O_SIZE)
    cmd = np.empty(4)
    volts = np.empty(4)
    omega = np.empty(4)
    v0 = np.empty(3)
    w0 = np.empty(3)
    truth = np.empty(6)
    f_ext = np.empty(3)
    for k in range(k0, k1):
        for i in range(3):  # ODOMETRY's order: x y z, q w x y z, vx vy vz, rates
            src[i] = np.float32(x[i])
            src[7 + i] = np.float32(x[3 + i])
            src[10 + i] = np.float32(x[10 + i])
        for i in range(4):
            src[3 + i] = np.float32(x[6 + i])
        measurement_rows_into(src, m)
        control_step_into(kind, g, nom, st, m[0], m[1], m[2], m[3], p_ref[k], psi_ref[k], dt_ctrl, att,
                          st_next, out)
        for i in range(st.shape[0]):
            st[i] = st_next[i]
        for i in range(4):  # wire_motor_cmd: float32, then np.fmin(np.fmax(c, 0), 1) (NaN -> 0, -0.0 kept)
            c = np.float64(np.float32(out[O_CMD + i]))
            c = c if c >= 0.0 else 0.0
            c = c if c <= 1.0 else 1.0
            cmd[i] = c
            volts[i] = c * v_max
            omega[i] = x[13 + i]
        power[k] = motor_power_w(volts, omega, k_e, r_dc)
        if k % log_every == 0:
            row = log[k // log_every]
            row[0] = k * dt_ctrl
            for i in range(3):
                row[1 + i] = m[0, i]
                row[4 + i] = p_ref[k, i]
                row[7 + i] = m[2, i]
                row[10 + i] = out[O_EULD + i]
                row[13 + i] = out[O_ETA + i] if show_estimates else 0.0
                row[16 + i] = out[O_ZETA + i] if show_estimates else 0.0
                row[26 + i] = out[O_TAU + i]
                v0[i] = x[3 + i]
                w0[i] = x[10 + i]
            row[25] = out[O_T]
            for i in range(4):
                row[29 + i] = volts[i]
                row[33 + i] = omega[i]
        n_left = n_phys  # Plant.advance: split at the disturbance's hold boundaries
        while n_left > 0:
            j = t_us // hold_us
            n = ((j + 1) * hold_us - t_us) // dt_us
            if n > n_left:
                n = n_left
            if gust_on[k]:
                for i in range(3):
                    f_ext[i] = forces[j, i] + gust[k, i]
                integrate_cmd_into(x, cmd, f_ext, torques[j], P, dt_phys, n, ground_z, ground_on, x)
            else:
                integrate_cmd_into(x, cmd, forces[j], torques[j], P, dt_phys, n, ground_z, ground_on, x)
            t_us += n * dt_us
            n_left -= n
        if k % log_every == 0:  # η, ζ over this control period (columns 19..24)
            row = log[k // log_every]
            lumped_truth_into(v0, x[3:6], w0, x[10:13], out[O_UAPP:O_UAPP + 3], out[O_TAU:O_TAU + 3],
                              nom[N_IX:N_IX + 3], dt_ctrl, truth)
            for i in range(6):
                row[19 + i] = truth[i]
        if k % 25 == 0:
            d2 = 0.0
            for i in range(3):
                d2 += (x[i] - p_ref[k, i]) ** 2
            if not (np.sqrt(d2) <= divergence_m):  # NaN fails too
                return k, True, t_us
    return k1 - 1, False, t_us


def _gust_schedule(plant: Plant, n: int, ctrl_us: int) -> tuple[np.ndarray, np.ndarray]:
    """The gust force (N, NED) during each control step and whether one blows: the plant's own event schedule run
    at the step boundaries where Plant.advance runs it (simulator.faults; gust events only)."""
    gust = np.zeros((n, 3))
    on = np.zeros(n, dtype=np.bool_)
    faults, dist = plant.faults, plant.disturbance
    for k in range(n):
        t = k * ctrl_us
        if t >= faults.next_usec:
            faults.apply_due(t)
        if dist.gust_ned_n is not None:
            gust[k] = dist.gust_ned_n
            on[k] = True
    return gust, on


def _fly_compiled(plant, ctrl, p_ref, psi_ref, t_grid, kind, log_every, divergence_m, progress, k_e, r_dc, v_max):
    """:func:`_fly_stepwise` through :func:`_fly_span`; the plant object is left at t = 0."""
    n = len(t_grid)
    code, g, nom, st, dt = ctrl.kernel_inputs()
    n_phys = plant.steps_for(dt)
    ctrl_us = n_phys * plant.dt_usec
    hold_us = plant.disturbance.hold_usec
    forces, torques = plant.disturbance.samples_from_start((max(n, 1) * ctrl_us - 1) // hold_us + 1)
    x = plant.x.copy()
    power = np.empty(n)
    log = np.zeros(((n + log_every - 1) // log_every, _LOG_WIDTH))
    att = np.full(4, np.nan)  # no external attitude setpoint: the paper's cascade
    gust, gust_on = _gust_schedule(plant, n, ctrl_us)
    st_next = np.empty_like(st)
    show = kind not in ("pid", "se3")  # the kinds with estimates η̂, ζ̂ (Eqs. 24, 52)
    t_us, k, diverged = 0, -1, False
    for k0 in range(0, n, _SPAN_STEPS):
        if progress is not None:
            progress(k0 / n)
        k, diverged, t_us = _fly_span(
            k0, min(n, k0 + _SPAN_STEPS), code, g, nom, st, st_next, dt, att, p_ref, psi_ref, x, plant.P, plant.dt_s,
            plant.dt_usec, n_phys, t_us, hold_us, forces, torques, gust, gust_on, plant.ground_z_ned_m,
            plant.ground_on, v_max, k_e, r_dc, log_every, show, divergence_m, power, log,
        )
        if diverged:
            break
    rows = log[: k // log_every + 1]
    arr, col = {}, 0
    for name, w in _LOG_COLUMNS:
        arr[name] = rows[:, col] if w == 1 else rows[:, col:col + w]
        col += w
    return arr, power, k, diverged


def plant_param(plant: Plant, what: str) -> float:
    """A few true-plant values the energy metric needs (the closed loop may know the truth; the autopilot may not)."""
    v = plant.scenario.vehicle
    return {"k_e": v.k_e_v_s, "r_dc": v.r_dc_ohm, "v_max": v.v_max_v}[what]
