"""The simulator's TRUE vehicle: the seed paper's Table 2 quadrotor with the drag of Eqs. (53)–(54).

The autopilot never sees these numbers; it has its own nominal declaration. The mismatch (and the payload
scenario's scaling) is what the paper's adaptive laws estimate.
"""

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from simulator import dynamics as dyn

# Section 5, after Eq. (54): a1..a12.
PAPER_DRAG_A = (0.06, 0.1, 0.06, 0.1, 0.06, 0.1, 0.1, 0.15, 0.1, 0.15, 0.1, 0.15)


@dataclass(frozen=True)
class VehicleParams:
    """True plant parameters, defaults = Table 2 (symbols of the paper in brackets).

    ``drag_a`` = (a1, …, a12) of Eqs. (53)–(54): a1, a3, a5 in N·s/m and a2, a4, a6 in N·s²/m² (translation,
    NED axes); a7, a9, a11 in N·m·s/rad and a8, a10, a12 in N·m·s²/rad² (rotation, FRD axes).
    """

    m_kg: float = 0.85  # [m] mass
    g_m_s2: float = 9.81  # [g] gravity
    l_m: float = 0.24  # [l] rotor distance from the centre of mass
    i_r_kg_m2: float = 104e-6  # [I_r = I_TP] rotor + motor inertia about the rotor axis
    ix_kg_m2: float = 8.1e-3  # [I_x] body inertia, FRD
    iy_kg_m2: float = 8.1e-3  # [I_y]
    iz_kg_m2: float = 14.2e-3  # [I_z]
    b_n_s2: float = 54.2e-6  # [b] thrust factor, N·s²/rad² (f_i = b ω_i², Eq. 13)
    d_nm_s2: float = 1.1e-6  # [d] rotor drag factor, N·m·s²/rad² (Q_i = d ω_i², Eqs. 12, 14)
    k_e_v_s: float = 6.3e-3  # [K_E] back-EMF constant, V·s/rad
    k_m_nm_a: float = 6.3e-3  # [K_M] motor torque constant, N·m/A (= V·s/rad)
    r_dc_ohm: float = 0.6  # [R_DC] motor resistance
    v_max_v: float = 12.0  # supply voltage: a motor command of 1.0 (HIL_ACTUATOR_CONTROLS)
    drag_a: tuple = PAPER_DRAG_A  # [a1..a12] Eqs. (53)-(54)

    def __post_init__(self):
        positive = (
            "m_kg", "l_m", "i_r_kg_m2", "ix_kg_m2", "iy_kg_m2", "iz_kg_m2", "k_m_nm_a", "r_dc_ohm", "v_max_v"
        )
        for f in dataclasses.fields(self):
            if f.name == "drag_a":
                continue
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"VehicleParams.{f.name} must be a finite number, got {v!r}")
            if f.name in positive and not v > 0:
                raise ValueError(f"VehicleParams.{f.name} must be > 0, got {v!r}")
            if v < 0:
                raise ValueError(f"VehicleParams.{f.name} must be >= 0, got {v!r}")
            object.__setattr__(self, f.name, float(v))
        a = tuple(self.drag_a) if isinstance(self.drag_a, tuple | list) else ()
        if len(a) != 12 or any(
            isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0 for v in a
        ):
            raise ValueError(
                f"VehicleParams.drag_a must be 12 finite numbers >= 0 (a1..a12), got {self.drag_a!r}"
            )
        object.__setattr__(self, "drag_a", tuple(float(v) for v in a))

    def as_array(self) -> np.ndarray:
        """Flat float64[N_PARAMS] for the jitted code; layout in :mod:`simulator.dynamics` (P_* indices)."""
        P = np.empty(dyn.N_PARAMS)
        P[dyn.P_M] = self.m_kg
        P[dyn.P_G] = self.g_m_s2
        P[dyn.P_L] = self.l_m
        P[dyn.P_IR] = self.i_r_kg_m2
        P[dyn.P_IX] = self.ix_kg_m2
        P[dyn.P_IY] = self.iy_kg_m2
        P[dyn.P_IZ] = self.iz_kg_m2
        P[dyn.P_B] = self.b_n_s2
        P[dyn.P_D] = self.d_nm_s2
        P[dyn.P_KE] = self.k_e_v_s
        P[dyn.P_KM] = self.k_m_nm_a
        P[dyn.P_RDC] = self.r_dc_ohm
        P[dyn.P_VMAX] = self.v_max_v
        P[dyn.P_A1 : dyn.P_A1 + 12] = self.drag_a
        return P

    def scaled(self, mass_factor: float, inertia_factor: float) -> "VehicleParams":
        """The vehicle with a payload: m × mass_factor; Ix, Iy, Iz × inertia_factor (rotors unchanged)."""
        if not (mass_factor > 0 and inertia_factor > 0):
            raise ValueError(f"scale factors must be > 0, got {mass_factor!r}, {inertia_factor!r}")
        return dataclasses.replace(
            self,
            m_kg=self.m_kg * mass_factor,
            ix_kg_m2=self.ix_kg_m2 * inertia_factor,
            iy_kg_m2=self.iy_kg_m2 * inertia_factor,
            iz_kg_m2=self.iz_kg_m2 * inertia_factor,
        )

    # --- Eq. (12) in steady state and linearised ---------------------------------------------------------
    # I_r ω̇ = −(K_E K_M / R) ω − d ω² + (K_M / R) v

    def steady_voltage_v(self, omega_rad_s: float) -> float:
        """Voltage holding a rotor at ``omega_rad_s`` (Eq. 12 with ω̇ = 0)."""
        w = omega_rad_s
        load_nm = self.k_e_v_s * self.k_m_nm_a / self.r_dc_ohm * w + self.d_nm_s2 * w * w
        return load_nm * self.r_dc_ohm / self.k_m_nm_a

    def steady_rotor_speed_rad_s(self, voltage_v: float) -> float:
        """Rotor speed reached at a constant voltage (positive root of Eq. 12 with ω̇ = 0)."""
        c1 = self.k_e_v_s * self.k_m_nm_a / self.r_dc_ohm
        c0 = self.k_m_nm_a / self.r_dc_ohm * max(voltage_v, 0.0)
        if self.d_nm_s2 == 0.0:
            return c0 / c1
        return (-c1 + math.sqrt(c1 * c1 + 4.0 * self.d_nm_s2 * c0)) / (2.0 * self.d_nm_s2)

    def motor_time_constant_s(self, omega_rad_s: float) -> float:
        """Time constant of Eq. (12) linearised at ``omega_rad_s``: I_r / (K_E K_M / R + 2 d ω)."""
        damping = self.k_e_v_s * self.k_m_nm_a / self.r_dc_ohm + 2.0 * self.d_nm_s2 * omega_rad_s
        return self.i_r_kg_m2 / damping

    def hover_rotor_speed_rad_s(self) -> float:
        """Equal rotor speed whose total thrust (Eq. 13) equals the weight: sqrt(m g / (4 b))."""
        return math.sqrt(self.m_kg * self.g_m_s2 / (4.0 * self.b_n_s2))

    def hover_voltage_v(self) -> float:
        """Motor voltage holding the hover rotor speed."""
        return self.steady_voltage_v(self.hover_rotor_speed_rad_s())

    def hover_motor_cmd(self) -> float:
        """Hover voltage as the 0..1 motor command of HIL_ACTUATOR_CONTROLS."""
        return self.hover_voltage_v() / self.v_max_v

    def max_rotor_speed_rad_s(self) -> float:
        """Steady rotor speed at v_max."""
        return self.steady_rotor_speed_rad_s(self.v_max_v)

    def max_thrust_n(self) -> float:
        """Total steady thrust with all motors at v_max (Eq. 13)."""
        return 4.0 * self.b_n_s2 * self.max_rotor_speed_rad_s() ** 2
