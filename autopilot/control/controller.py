"""The whole control step of one controller, as one jitted call: references → position → attitude → motors.

Seed: "Adaptive Tracking Control of a Quadrotor Unmanned Vehicle", Section 4 (the control algorithm):
1. P_d → two cascaded tracking differentiators (td.py, Eq. 25) → Ṗ_d, P̈_d;
2. position law → virtual acceleration u: adaptive sliding mode (position_smc.py, Eqs. 18–24), the same with
   the adaptation off (kind 'nonadaptive'), the baseline PID (pid.py), or the PD of Lee et al.'s geometric
   controller ('se3', se3.py, their Eqs. 6, 7, 12);
3. u, ψ_d → thrust T and Θ_d (attitude_ref.py, Eqs. 27–32 in NED; 'se3': T by Lee et al.'s Eq. 15, the force
   projected on the current thrust axis); Θ_d → TD → Θ̇_d;
4. attitude law → torque τ: adaptive command-filtered backstepping (backstepping.py, Eqs. 33–52), without ζ̂
   ('nonadaptive'), the attitude PID ('pid'), or the moment on SO(3) of Lee et al.'s Eqs. (10), (11), (16)
   ('se3', R_c = R(Θ_d), Ω_c = W(Θ_d)⁻¹Θ̇_d through the command filter);
5. (T, τ) → rotor speeds (allocation.py, inverse of Eq. 15, with saturation priorities) → motor voltages
   (motor.py, Eq. 12, optional lag compensation) → motor_cmd = v / v_max.

`control_step` is the pure form `(out, new_state) = control_step(kind, gains, nominal, state, meas..., ref...,
dt)`; `Controller` is the thin Python wrapper the autopilot uses. Its whole mutable state is one float64
vector (layout S_*), double-buffered so that the jitted kernel never writes its input state. Deviations from
the paper are listed in each block's module docstring.

As in the paper, the position error uses the raw reference (P̃ = P − P_d) and the TDs supply only Ṗ_d and
P̈_d; likewise z1 = Θ − Θ_d, with a TD supplying Θ̇_d. Mission references are piecewise linear, so the TDs'
lag (td.py) does not enter P̃.

The first step after `reset` initialises every tracking differentiator on its first input (x1 = input,
x2 = 0). Θ_d's yaw is unwrapped relative to its TD state before filtering, so ψ_d crossing ±π does not kick
Θ̇_d.
"""

import math
from collections.abc import Mapping

import numpy as np

from autopilot._jit import jit
from autopilot.control.allocation import allocate, mixer
from autopilot.control.attitude_ref import attitude_reference
from autopilot.control.backstepping import (
    BsGains,
    BsState,
    attitude_error,
    bs_step,
    euler_rate_matrix_inv,
    wrap_pi,
)
from autopilot.control.gains import (
    G_BS_K1,
    G_BS_K2,
    G_ETA_MAX,
    G_MOT_COMP,
    G_MOT_TAU,
    G_PA_D,
    G_PA_I,
    G_PA_IMAX,
    G_PA_P,
    G_PP_D,
    G_PP_I,
    G_PP_IMAX,
    G_PP_P,
    G_R_ATT,
    G_R_POS,
    G_R_RATE,
    G_R_VEL,
    G_SE3_KR,
    G_SE3_KV,
    G_SE3_KW,
    G_SE3_KX,
    G_SIZE,
    G_SMC_K,
    G_SMC_LAM,
    G_SMC_PHI,
    G_T_ETA,
    G_T_ZETA,
    G_THR_MIN,
    G_TILT_MAX,
    G_ZETA_MAX,
    KINDS,
    Gains,
    gains_from_params,
    make_gains,
)
from autopilot.control.motor import motor_command
from autopilot.control.nominal import (
    N_ARM,
    N_B,
    N_D,
    N_G,
    N_IR,
    N_IX,
    N_KE,
    N_KM,
    N_MASS,
    N_RDC,
    N_SIZE,
    N_VMAX,
    N_W2MAX,
    NominalModel,
)
from autopilot.control.pid import PidGains, pid_attitude_step, pid_position_step
from autopilot.control.position_smc import SmcGains, smc_step
from autopilot.control.se3 import Se3Gains, rotation_from_euler, se3_moment, se3_position_step, se3_thrust
from autopilot.control.td import td_step_into
from autopilot.control.types import Command, Measurement, Reference

KIND_ADAPTIVE = 0
KIND_NONADAPTIVE = 1
KIND_PID = 2
KIND_SE3 = 3
KIND_CODES = {"adaptive": KIND_ADAPTIVE, "nonadaptive": KIND_NONADAPTIVE, "pid": KIND_PID, "se3": KIND_SE3}
assert tuple(KIND_CODES) == KINDS  # CTRL_TYPE = the index in KINDS


def _layout(fields):
    offsets, n = {}, 0
    for name, size in fields:
        offsets[name] = (n, size)
        n += size
    return offsets, n


# ---- controller state vector ----
_STATE_FIELDS = (
    ("td_pos_x1", 3), ("td_pos_x2", 3),  # TD P_d → Ṗ_d
    ("td_vel_x1", 3), ("td_vel_x2", 3),  # TD Ṗ_d → P̈_d
    ("td_att_x1", 3), ("td_att_x2", 3),  # TD Θ_d → Θ̇_d
    ("cf_x1", 3), ("cf_x2", 3),  # command filter Ω_d → Ω_c, Ω̇_c (backstepping)
    ("alpha", 3),  # α, Eq. (40)
    ("eta", 3),  # η̂ (Eq. 24) — or the position PID integrator
    ("zeta", 3),  # ζ̂ (Eq. 52) — or the attitude PID integrator
    ("omega_hat", 4),  # rotor-speed observer, predicted at the next step
    ("started", 1),  # 0 until the first step has initialised the filters
)
STATE_LAYOUT, S_SIZE = _layout(_STATE_FIELDS)
S_TDP1 = STATE_LAYOUT["td_pos_x1"][0]
S_TDP2 = STATE_LAYOUT["td_pos_x2"][0]
S_TDV1 = STATE_LAYOUT["td_vel_x1"][0]
S_TDV2 = STATE_LAYOUT["td_vel_x2"][0]
S_TDA1 = STATE_LAYOUT["td_att_x1"][0]
S_TDA2 = STATE_LAYOUT["td_att_x2"][0]
S_CF1 = STATE_LAYOUT["cf_x1"][0]
S_CF2 = STATE_LAYOUT["cf_x2"][0]
S_ALPHA = STATE_LAYOUT["alpha"][0]
S_ETA = STATE_LAYOUT["eta"][0]
S_ZETA = STATE_LAYOUT["zeta"][0]
S_WHAT = STATE_LAYOUT["omega_hat"][0]
S_STARTED = STATE_LAYOUT["started"][0]

# ---- output vector (command + every internal for telemetry) ----
_OUT_FIELDS = (
    ("p_d_ned_m", 3), ("pd_dot_ned_m_s", 3), ("pd_ddot_ned_m_s2", 3), ("p_err_ned_m", 3),
    ("s_m_s", 3), ("eta_hat_m_s2", 3), ("u_m_s2", 3), ("u_applied_m_s2", 3), ("thrust_n", 1),
    ("euler_d_rad", 3), ("euler_d_dot_rad_s", 3), ("z1_rad", 3), ("omega_d_rad_s", 3), ("omega_c_rad_s", 3),
    ("omega_c_dot_rad_s2", 3), ("alpha_rad", 3), ("e_rad", 3), ("z2_rad_s", 3), ("zeta_hat_rad_s2", 3),
    ("torque_nm", 3), ("thrust_alloc_n", 1), ("torque_alloc_nm", 3), ("omega_want_rad_s", 4),
    ("omega_hat_rad_s", 4), ("voltage_v", 4), ("motor_cmd", 4), ("tilt_limited", 1), ("saturated", 1),
)
OUT_LAYOUT, O_SIZE = _layout(_OUT_FIELDS)
O_PD = OUT_LAYOUT["p_d_ned_m"][0]
O_PDD = OUT_LAYOUT["pd_dot_ned_m_s"][0]
O_PDDD = OUT_LAYOUT["pd_ddot_ned_m_s2"][0]
O_PERR = OUT_LAYOUT["p_err_ned_m"][0]
O_S = OUT_LAYOUT["s_m_s"][0]
O_ETA = OUT_LAYOUT["eta_hat_m_s2"][0]
O_U = OUT_LAYOUT["u_m_s2"][0]
O_UAPP = OUT_LAYOUT["u_applied_m_s2"][0]
O_T = OUT_LAYOUT["thrust_n"][0]
O_EULD = OUT_LAYOUT["euler_d_rad"][0]
O_EULDD = OUT_LAYOUT["euler_d_dot_rad_s"][0]
O_Z1 = OUT_LAYOUT["z1_rad"][0]
O_OMD = OUT_LAYOUT["omega_d_rad_s"][0]
O_OMC = OUT_LAYOUT["omega_c_rad_s"][0]
O_OMCD = OUT_LAYOUT["omega_c_dot_rad_s2"][0]
O_ALPHA = OUT_LAYOUT["alpha_rad"][0]
O_E = OUT_LAYOUT["e_rad"][0]
O_Z2 = OUT_LAYOUT["z2_rad_s"][0]
O_ZETA = OUT_LAYOUT["zeta_hat_rad_s2"][0]
O_TAU = OUT_LAYOUT["torque_nm"][0]
O_TA = OUT_LAYOUT["thrust_alloc_n"][0]
O_TAUA = OUT_LAYOUT["torque_alloc_nm"][0]
O_WW = OUT_LAYOUT["omega_want_rad_s"][0]
O_WH = OUT_LAYOUT["omega_hat_rad_s"][0]
O_V = OUT_LAYOUT["voltage_v"][0]
O_CMD = OUT_LAYOUT["motor_cmd"][0]
O_LIM = OUT_LAYOUT["tilt_limited"][0]
O_SAT = OUT_LAYOUT["saturated"][0]

# internals() keys per kind (the PID reuses the η̂/ζ̂ slots for its integrators and Ω_d for Ω_r = W⁻¹Θ̇_d)
_COMMON_KEYS = (
    "p_d_ned_m", "pd_dot_ned_m_s", "pd_ddot_ned_m_s2", "p_err_ned_m", "u_m_s2", "u_applied_m_s2",
    "thrust_n", "euler_d_rad", "euler_d_dot_rad_s", "z1_rad", "z2_rad_s", "torque_nm", "thrust_alloc_n",
    "torque_alloc_nm", "omega_want_rad_s", "omega_hat_rad_s", "voltage_v", "motor_cmd", "tilt_limited",
    "saturated",
)
_SMC_BS_KEYS = ("s_m_s", "eta_hat_m_s2", "omega_d_rad_s", "omega_c_rad_s", "omega_c_dot_rad_s2", "alpha_rad",
                "e_rad", "zeta_hat_rad_s2")
_PID_RENAMES = {
    "eta_hat_m_s2": "i_pos_m_s2",
    "zeta_hat_rad_s2": "i_att_rad_s2",
    "omega_d_rad_s": "omega_ref_rad_s",
}
# se3: z2 is e_Ω (Eq. 11), the e slot holds e_R (Eq. 10), Ω_d the unfiltered W(Θ_d)⁻¹Θ̇_d
_SE3_KEYS = ("omega_c_rad_s", "omega_c_dot_rad_s2")
_SE3_RENAMES = {"e_rad": "e_r", "omega_d_rad_s": "omega_ref_rad_s"}


@jit
def control_step_into(kind: int, g, nom, st, p_ned_m, v_ned_m_s, euler_rad, omega_frd_rad_s, p_ref_ned_m,
                      psi_ref_rad: float, dt_s: float, att_ref, st_new, out):
    """One control step.

    Reads g (gains vector, G_*), nom (NominalModel.as_array(), N_*) and st (state, S_*); writes the next state
    into st_new and every output (O_*) into out. st is not modified. ``att_ref`` = (φ_d, θ_d, ψ_d, T) of an
    external attitude setpoint (offboard SET_ATTITUDE_TARGET): when T is not NaN, the position law is skipped
    (u = 0, its estimates hold) and the attitude loop tracks that Θ_d with collective thrust T; NaN: the
    paper's cascade (Θ_d and T from Eqs. 27–32).
    """
    for i in range(st.shape[0]):
        st_new[i] = st[i]
    first = st[S_STARTED] == 0.0
    adaptive = kind == KIND_ADAPTIVE
    mass = nom[N_MASS]
    grav = nom[N_G]
    inertia = nom[N_IX:N_IX + 3]

    # 1. references: two cascaded TDs, P_d → Ṗ_d → P̈_d (Section 3.1, Eq. 25)
    tdp1 = st_new[S_TDP1:S_TDP1 + 3]
    tdp2 = st_new[S_TDP2:S_TDP2 + 3]
    tdv1 = st_new[S_TDV1:S_TDV1 + 3]
    tdv2 = st_new[S_TDV2:S_TDV2 + 3]
    if first:
        for i in range(3):
            tdp1[i] = p_ref_ned_m[i]
            tdp2[i] = 0.0
            tdv1[i] = 0.0
            tdv2[i] = 0.0
    td_step_into(g[G_R_POS:G_R_POS + 3], tdp1, tdp2, p_ref_ned_m, dt_s, tdp1, tdp2)
    td_step_into(g[G_R_VEL:G_R_VEL + 3], tdv1, tdv2, tdp2, dt_s, tdv1, tdv2)  # input: the first TD's x2
    pd_dot = tdp2
    pd_ddot = tdv2

    # 2. position law → virtual acceleration u
    eta = st_new[S_ETA:S_ETA + 3]
    external = att_ref[3] == att_ref[3]
    if external:  # an external attitude setpoint flies: no position law this step
        u = np.zeros(3)
        s = np.zeros(3)
        p_err = p_ned_m - p_ref_ned_m
        eta_new = eta.copy()
    elif kind == KIND_SE3:
        eg = Se3Gains(g[G_SE3_KX:G_SE3_KX + 3], g[G_SE3_KV:G_SE3_KV + 3], g[G_SE3_KR:G_SE3_KR + 3],
                      g[G_SE3_KW:G_SE3_KW + 3])
        u, p_err = se3_position_step(eg, p_ned_m, v_ned_m_s, p_ref_ned_m, pd_dot, pd_ddot)
        s = np.zeros(3)
        eta_new = eta.copy()
    elif kind == KIND_PID:
        pg = PidGains(g[G_PP_P:G_PP_P + 3], g[G_PP_I:G_PP_I + 3], g[G_PP_D:G_PP_D + 3],
                      g[G_PP_IMAX:G_PP_IMAX + 3])
        u, p_err, eta_new = pid_position_step(pg, eta, p_ned_m, v_ned_m_s, p_ref_ned_m, pd_dot, dt_s)
        s = np.zeros(3)
    else:
        sg = SmcGains(g[G_SMC_K:G_SMC_K + 3], g[G_SMC_LAM:G_SMC_LAM + 3], g[G_SMC_PHI],
                      g[G_T_ETA:G_T_ETA + 3], g[G_ETA_MAX])
        u, s, eta_new = smc_step(sg, eta, p_ned_m, v_ned_m_s, p_ref_ned_m, pd_dot, pd_ddot, adaptive, dt_s)
        p_err = p_ned_m - p_ref_ned_m
    eta_used = eta.copy()
    eta[:] = eta_new

    # 3. attitude reference (Eqs. 27-32, NED) and its TD Θ_d → Θ̇_d
    if external:
        thrust, euler_d, u_app, limited = att_ref[3], att_ref[0:3].copy(), np.zeros(3), False
    else:
        thrust, euler_d, u_app, limited = attitude_reference(u, psi_ref_rad, mass, grav, g[G_TILT_MAX],
                                                             g[G_THR_MIN])
        if kind == KIND_SE3:  # Lee et al.'s Eq. (15): m f on the current thrust axis, f = g e3 − u (limited)
            f_lim = -u_app
            f_lim[2] += grav
            thrust = se3_thrust(mass, f_lim, rotation_from_euler(euler_rad))
    euler_d[2] = wrap_pi(euler_d[2])
    tda1 = st_new[S_TDA1:S_TDA1 + 3]
    tda2 = st_new[S_TDA2:S_TDA2 + 3]
    if first:
        for i in range(3):
            tda1[i] = euler_d[i]
            tda2[i] = 0.0
    w_att = euler_d.copy()
    w_att[2] = tda1[2] + wrap_pi(euler_d[2] - tda1[2])  # unwrap ψ_d relative to the filter
    td_step_into(g[G_R_ATT:G_R_ATT + 3], tda1, tda2, w_att, dt_s, tda1, tda2)
    if abs(tda1[2]) > math.pi:  # keep the filter's yaw bounded (a 2π shift changes nothing downstream)
        shift = tda1[2] - wrap_pi(tda1[2])
        tda1[2] -= shift
    euler_d_dot = tda2

    # 4. attitude law → torque τ
    zeta = st_new[S_ZETA:S_ZETA + 3]
    zeta_used = zeta.copy()
    alpha = st_new[S_ALPHA:S_ALPHA + 3]
    cf1 = st_new[S_CF1:S_CF1 + 3]
    cf2 = st_new[S_CF2:S_CF2 + 3]
    if kind == KIND_PID:
        ag = PidGains(g[G_PA_P:G_PA_P + 3], g[G_PA_I:G_PA_I + 3], g[G_PA_D:G_PA_D + 3],
                      g[G_PA_IMAX:G_PA_IMAX + 3])
        torque, z1, omega_ref, zeta_new = pid_attitude_step(ag, zeta, euler_rad, omega_frd_rad_s, euler_d,
                                                             euler_d_dot, inertia, dt_s)
        zeta[:] = zeta_new
        omega_d = omega_ref
        omega_c = omega_ref
        omega_c_dot = np.zeros(3)
        e = z1
        z2 = omega_frd_rad_s - omega_ref
        alpha_used = np.zeros(3)
    elif kind == KIND_SE3:
        eg = Se3Gains(g[G_SE3_KX:G_SE3_KX + 3], g[G_SE3_KV:G_SE3_KV + 3], g[G_SE3_KR:G_SE3_KR + 3],
                      g[G_SE3_KW:G_SE3_KW + 3])
        omega_d = euler_rate_matrix_inv(euler_d) @ euler_d_dot  # body rates of R_c = R(Θ_d)
        if first:
            for i in range(3):
                cf1[i] = omega_d[i]
                cf2[i] = 0.0
        td_step_into(g[G_R_RATE:G_R_RATE + 3], cf1, cf2, omega_d, dt_s, cf1, cf2)  # command filter → Ω_c, Ω̇_c
        omega_c = cf1.copy()
        omega_c_dot = cf2.copy()
        torque, e, z2 = se3_moment(eg, rotation_from_euler(euler_rad), omega_frd_rad_s,
                                   rotation_from_euler(euler_d), omega_c, omega_c_dot, inertia)
        z1 = attitude_error(euler_rad, euler_d)
        alpha_used = np.zeros(3)
    else:
        bg = BsGains(g[G_BS_K1:G_BS_K1 + 3], g[G_BS_K2:G_BS_K2 + 3], g[G_T_ZETA:G_T_ZETA + 3], g[G_ZETA_MAX],
                     g[G_R_RATE:G_R_RATE + 3])
        bst = BsState(alpha, zeta, cf1, cf2)
        bo, bnew = bs_step(bg, bst, euler_rad, omega_frd_rad_s, euler_d, euler_d_dot, inertia, adaptive,
                           first, dt_s)
        torque = bo.torque_nm
        z1 = bo.z1_rad
        omega_d = bo.omega_d_rad_s
        omega_c = bo.omega_c_rad_s
        omega_c_dot = bo.omega_c_dot_rad_s2
        e = bo.e_rad
        z2 = bo.z2_rad_s
        alpha_used = alpha.copy()
        alpha[:] = bnew.alpha_rad
        zeta[:] = bnew.zeta_hat_rad_s2
        cf1[:] = bnew.omega_c_rad_s
        cf2[:] = bnew.omega_c_dot_rad_s2

    # 5. allocation (inverse of Eq. 15) and motor voltages (Eq. 12)
    b = nom[N_B]
    arm = nom[N_ARM]
    drag = nom[N_D]
    w2, saturated = allocate(thrust, torque, b, arm, drag, nom[N_W2MAX])
    thrust_alloc, torque_alloc = mixer(w2, b, arm, drag)
    omega_want = np.sqrt(w2)
    what = st_new[S_WHAT:S_WHAT + 4]
    what_used = what.copy()
    volts, cmd, what_next = motor_command(what, omega_want, g[G_MOT_COMP] > 0.5, g[G_MOT_TAU], dt_s,
                                          nom[N_KE], nom[N_KM], nom[N_RDC], nom[N_IR], drag, nom[N_VMAX])
    what[:] = what_next
    st_new[S_STARTED] = 1.0

    for i in range(3):
        out[O_PD + i] = p_ref_ned_m[i]
        out[O_PDD + i] = pd_dot[i]
        out[O_PDDD + i] = pd_ddot[i]
        out[O_PERR + i] = p_err[i]
        out[O_S + i] = s[i]
        out[O_ETA + i] = eta_used[i]
        out[O_U + i] = u[i]
        out[O_UAPP + i] = u_app[i]
        out[O_EULD + i] = euler_d[i]
        out[O_EULDD + i] = euler_d_dot[i]
        out[O_Z1 + i] = z1[i]
        out[O_OMD + i] = omega_d[i]
        out[O_OMC + i] = omega_c[i]
        out[O_OMCD + i] = omega_c_dot[i]
        out[O_ALPHA + i] = alpha_used[i]
        out[O_E + i] = e[i]
        out[O_Z2 + i] = z2[i]
        out[O_ZETA + i] = zeta_used[i]
        out[O_TAU + i] = torque[i]
        out[O_TAUA + i] = torque_alloc[i]
    for i in range(4):
        out[O_WW + i] = omega_want[i]
        out[O_WH + i] = what_used[i]
        out[O_V + i] = volts[i]
        out[O_CMD + i] = cmd[i]
    out[O_T] = thrust
    out[O_TA] = thrust_alloc
    out[O_LIM] = 1.0 if limited else 0.0
    out[O_SAT] = 1.0 if saturated else 0.0


@jit
def control_step(kind: int, g, nom, st, p_ned_m, v_ned_m_s, euler_rad, omega_frd_rad_s, p_ref_ned_m,
                 psi_ref_rad: float, dt_s: float):
    """Pure form of control_step_into: returns (out, new_state)."""
    st_new = np.empty_like(st)
    out = np.empty(O_SIZE)
    att_ref = np.full(4, np.nan)
    control_step_into(kind, g, nom, st, p_ned_m, v_ned_m_s, euler_rad, omega_frd_rad_s, p_ref_ned_m,
                      psi_ref_rad, dt_s, att_ref, st_new, out)
    return out, st_new


def initial_state(rotor_rad_s=None) -> np.ndarray:
    """A fresh state vector.

    Filters uninitialised (they take the first step's inputs), estimates and integrators zero, rotor observer
    at `rotor_rad_s` (scalar or (4,); default 0 = motors at rest).
    """
    st = np.zeros(S_SIZE)
    if rotor_rad_s is not None:
        st[S_WHAT:S_WHAT + 4] = np.broadcast_to(np.asarray(rotor_rad_s, dtype=np.float64), (4,))
    return st


def _check_finite(name, a) -> None:
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} is not finite: {a!r}")


_NO_ATTITUDE = np.full(4, np.nan)  # no external attitude setpoint: the paper's cascade


class Controller:
    """One controller of kind 'adaptive', 'nonadaptive', 'pid' or 'se3' at a fixed control period.

    step(meas, ref) → Command is one jitted call. Measurement and Reference arrays must be float64 (3,) arrays
    (types.measurement() builds them); anything else costs a one-off recompilation or fails in the kernel.
    """

    def __init__(self, kind: str, gains: Gains, nominal: NominalModel | None = None, dt_s: float = 0.004):
        if kind not in KIND_CODES:
            raise ValueError(f"unknown controller kind {kind!r}; choose from {KINDS}")
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise ValueError(f"dt_s must be a positive number, got {dt_s!r}")
        self.kind = kind
        self._code = KIND_CODES[kind]
        self.nominal = nominal if nominal is not None else NominalModel()
        self._nom = self.nominal.as_array()
        assert self._nom.shape == (N_SIZE,)
        self.dt_s = float(dt_s)
        self.set_gains(gains)
        self._st = initial_state()
        self._st_next = np.empty(S_SIZE)
        self._out = None

    # --- parameters ---
    def set_gains(self, gains: Gains) -> None:
        """Swap the gain set (e.g. after a PARAM_SET); takes effect at the next step, no re-JIT."""
        if gains.vec.shape != (G_SIZE,):
            raise ValueError("gains vector has the wrong layout")
        self.gains = gains
        self._g = np.ascontiguousarray(gains.vec, dtype=np.float64)

    def set_params(self, params: Mapping[str, float]) -> None:
        """Merge name → value over the current gains (validated) and use them from the next step."""
        self.set_gains(gains_from_params(params, base=self.gains.values))

    # --- running ---
    def reset(self, meas: Measurement | None = None, ref: Reference | None = None, rotor_rad_s=None) -> None:
        """Start over: estimates and integrators to zero, filters re-initialised on the next step's inputs,
        rotor observer at `rotor_rad_s` (default 0 rad/s, motors at rest — pass the hover speed when taking
        over in flight). meas and ref, if given, are checked to be finite (the state they describe is where
        the next
        step starts)."""
        if meas is not None:
            for name, a in zip(Measurement._fields, meas, strict=True):
                _check_finite(name, a)
        if ref is not None:
            _check_finite("ref.p_ned_m", ref.p_ned_m)
            _check_finite("ref.psi_rad", ref.psi_rad)
        self._st = initial_state(rotor_rad_s)
        self._out = None

    def step(self, meas: Measurement, ref: Reference) -> Command:
        out = np.empty(O_SIZE)  # a new array each step: the Command's slices and internals() keep this step's
        att = ref.attitude if ref.attitude is not None else _NO_ATTITUDE
        control_step_into(self._code, self._g, self._nom, self._st, meas.p_ned_m, meas.v_ned_m_s,
                          meas.euler_rad, meas.omega_frd_rad_s, ref.p_ned_m, float(ref.psi_rad), self.dt_s, att,
                          self._st_next, out)
        self._st, self._st_next = self._st_next, self._st
        self._out = out
        return Command(out[O_CMD:O_CMD + 4], float(out[O_T]), out[O_TAU:O_TAU + 3], out[O_EULD:O_EULD + 3])

    def kernel_inputs(self) -> tuple:
        """(kind code, gains vector, nominal vector, a copy of the state, dt_s): what a compiled caller passes to
        :func:`control_step_into` to take the same steps as :meth:`step` (quadsil_lab's closed loop)."""
        return self._code, self._g, self._nom, self._st.copy(), self.dt_s

    # --- inspection ---
    @property
    def state(self) -> np.ndarray:
        """A copy of the state vector (layout STATE_LAYOUT)."""
        return self._st.copy()

    def internals(self) -> dict:
        """The latest step's internals for telemetry (names carry units; empty before the first step): floats,
        two bools, and lists of floats for vectors (one ``tolist`` of the output row and list slices: 5.9 µs
        where a numpy slice and copy per key took 14.1 µs, adaptive kind, hot loop; once per control record)."""
        if self._out is None:
            return {}
        row = self._out.tolist()
        d = {k: (row[a] if n == 1 else row[a:a + n]) for k, a, n in _INTERNALS[self._code]}
        d["tilt_limited"] = bool(d["tilt_limited"])
        d["saturated"] = bool(d["saturated"])
        return d


def _internals_layout(keys: tuple[str, ...], renames: dict[str, str]) -> tuple[tuple[str, int, int], ...]:
    """(name in the record, offset in the output row, length) of a kind's internals, renamed slots last."""
    return tuple((k, *OUT_LAYOUT[k]) for k in keys) + tuple((new, *OUT_LAYOUT[k]) for k, new in renames.items())


_INTERNALS = {
    KIND_ADAPTIVE: _internals_layout(_COMMON_KEYS + _SMC_BS_KEYS, {}),
    KIND_NONADAPTIVE: _internals_layout(_COMMON_KEYS + _SMC_BS_KEYS, {}),
    KIND_PID: _internals_layout(_COMMON_KEYS, _PID_RENAMES),
    KIND_SE3: _internals_layout(_COMMON_KEYS + _SE3_KEYS, _SE3_RENAMES),
}


def make_controller(kind: str, preset: str = "default", overrides: Mapping[str, float] | None = None,
                    dt_s: float = 0.004, nominal: NominalModel | None = None) -> Controller:
    """A controller with a preset's gains ('default' or 'paper') and optional name → value overrides."""
    return Controller(kind, make_gains(kind, preset, overrides), nominal, dt_s)
