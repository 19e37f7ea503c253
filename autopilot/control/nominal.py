"""The autopilot's own declaration of the vehicle: the nominal model its controllers are designed on.

Values are the seed paper's Table 2 ("Adaptive Tracking Control of a Quadrotor Unmanned Vehicle"). This is a
separate declaration from the simulator's true plant and never imports it: the mismatch between the two (and
the effects the nominal model leaves out: drag Eqs. 53–54, disturbances, gyroscopic torque Eq. 7) is what the
adaptive laws (Eqs. 24 and 52) are for.

Derived quantities follow from the nominal DC-motor model, Eq. (12):

    ω̇ = −(K_E K_M / (R_DC I_r)) ω − (d / I_r) ω² + (K_M / (R_DC I_r)) v

whose steady state at v = v_max gives ω_max, the largest rotor speed the motors can hold.
"""

import math
from typing import NamedTuple

import numpy as np

# Layout of NominalModel.as_array(), the form the jitted control step reads.
N_MASS = 0  # m, kg
N_G = 1  # g, m/s²
N_ARM = 2  # l, m
N_IR = 3  # I_r, rotor inertia kg m²
N_IX = 4  # I_x, kg m²  (N_IX..N_IX+2 = diag(I))
N_IY = 5
N_IZ = 6
N_B = 7  # b, thrust factor N s²/rad²
N_D = 8  # d, rotor drag factor N m s²/rad²
N_KE = 9  # K_E, V s/rad
N_KM = 10  # K_M, V s/rad (= N m/A)
N_RDC = 11  # R_DC, Ω
N_VMAX = 12  # v_max, V
N_W2MAX = 13  # ω_max², rad²/s² (derived)
N_SIZE = 14


def steady_speed_rad_s(voltage_v: float, k_e: float, k_m: float, r_dc: float, d: float) -> float:
    """Rotor speed at which Eq. (12) rests for a constant voltage: d ω² + (K_E K_M/R) ω − (K_M/R) v = 0."""
    a = k_e * k_m / r_dc
    c = k_m * voltage_v / r_dc
    return (-a + math.sqrt(a * a + 4.0 * d * c)) / (2.0 * d)


class NominalModel(NamedTuple):
    """Nominal quadrotor + DC-motor parameters (Table 2), SI units."""

    mass_kg: float = 0.85
    g_m_s2: float = 9.81
    arm_m: float = 0.24  # l
    rotor_inertia_kg_m2: float = 104e-6  # I_r (the paper's I_TP)
    ix_kg_m2: float = 8.1e-3
    iy_kg_m2: float = 8.1e-3
    iz_kg_m2: float = 14.2e-3
    b_n_s2: float = 54.2e-6  # thrust factor b, N s²/rad²
    d_nm_s2: float = 1.1e-6  # rotor drag factor d, N m s²/rad²
    k_e_v_s: float = 6.3e-3  # K_E
    k_m_v_s: float = 6.3e-3  # K_M
    r_dc_ohm: float = 0.6  # R_DC
    v_max_v: float = 12.0

    @property
    def inertia_kg_m2(self) -> np.ndarray:
        return np.array([self.ix_kg_m2, self.iy_kg_m2, self.iz_kg_m2])

    @property
    def omega_max_rad_s(self) -> float:
        """Steady rotor speed of Eq. (12) at v_max."""
        return steady_speed_rad_s(self.v_max_v, self.k_e_v_s, self.k_m_v_s, self.r_dc_ohm, self.d_nm_s2)

    @property
    def thrust_max_n(self) -> float:
        return 4.0 * self.b_n_s2 * self.omega_max_rad_s**2

    @property
    def hover_omega_rad_s(self) -> float:
        return math.sqrt(self.mass_kg * self.g_m_s2 / (4.0 * self.b_n_s2))

    def steady_voltage_v(self, omega_rad_s: float) -> float:
        """Voltage that holds Eq. (12) at rest at the given rotor speed."""
        return self.k_e_v_s * omega_rad_s + self.r_dc_ohm * self.d_nm_s2 * omega_rad_s**2 / self.k_m_v_s

    @property
    def hover_voltage_v(self) -> float:
        return self.steady_voltage_v(self.hover_omega_rad_s)

    @property
    def motor_time_constant_s(self) -> float:
        """Time constant of Eq. (12) linearised at hover (about 0.2 s with Table 2)."""
        w = self.hover_omega_rad_s
        i_r = self.rotor_inertia_kg_m2
        rate = self.k_e_v_s * self.k_m_v_s / (self.r_dc_ohm * i_r) + 2.0 * self.d_nm_s2 * w / i_r
        return 1.0 / rate

    def as_array(self) -> np.ndarray:
        """Packed float64 layout (N_* indices) read by the jitted control step."""
        a = np.empty(N_SIZE)
        a[N_MASS] = self.mass_kg
        a[N_G] = self.g_m_s2
        a[N_ARM] = self.arm_m
        a[N_IR] = self.rotor_inertia_kg_m2
        a[N_IX] = self.ix_kg_m2
        a[N_IY] = self.iy_kg_m2
        a[N_IZ] = self.iz_kg_m2
        a[N_B] = self.b_n_s2
        a[N_D] = self.d_nm_s2
        a[N_KE] = self.k_e_v_s
        a[N_KM] = self.k_m_v_s
        a[N_RDC] = self.r_dc_ohm
        a[N_VMAX] = self.v_max_v
        a[N_W2MAX] = self.omega_max_rad_s**2
        return a


PAPER_TABLE2 = NominalModel()
