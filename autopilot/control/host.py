"""Controller host: which controller flies, with which gains, and its lifecycle (build, reset, step, setpoint).

``CTRL_TYPE`` / ``CTRL_PRESET`` rebuild the controller (its state starts over) and reload that preset's gains
for that kind into the gain parameters; both are refused while flying. A gain parameter changes the running
controller's gains from the next step (``Controller.set_params``), in flight too. The gains used are the
preset's exact float64 values wherever the parameter still holds them (parameters are float32 on the wire), so
an untouched vehicle flies bit-identically to the offline closed loop.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from autopilot import params as P
from autopilot.control.nominal import NominalModel, steady_speed_rad_s
from autopilot.control.types import Measurement, Reference


class AttitudeSetpoint(NamedTuple):
    """The attitude loop's setpoint of one control step (ATTITUDE_TARGET)."""

    euler_d_rad: np.ndarray  # (3,) Θ_d = (φ_d, θ_d, ψ_d)
    omega_c_rad_s: np.ndarray  # (3,) Ω_c, body FRD
    thrust_01: float  # collective thrust T / T_max


_SELECTORS = ("CTRL_TYPE", "CTRL_PRESET")


class ControllerHost:
    """Owns the controller of one flight; ``flying()`` says whether a controller switch must be refused."""

    def __init__(self, params: P.ParamStore, dt_s: float, factory: Callable | None, flying: Callable[[], bool]):
        self.params = params
        self.prm = params.values
        self.dt_s = dt_s
        self.factory = factory  # (kind, gains, dt_s) -> Controller; None: autopilot.control.make_controller
        self._flying = flying
        self._gain_names = frozenset(P.gain_names())
        self._rebuilding = False
        self._sp_cache: tuple[float, AttitudeSetpoint | None] | None = None
        self.controller = None
        self.kind = ""
        self.build()
        params.apply_first = _SELECTORS
        params.guards.append(self._guard)
        params.listeners.append(self._changed)

    def gain_values(self) -> dict[str, float]:
        """The gains the controller uses: the preset's exact value where the parameter holds it, else the
        parameter's (module docstring)."""
        kind = P.CONTROLLER_KINDS[int(self.prm["CTRL_TYPE"])]
        preset = P.preset_gains(P.PRESETS[int(self.prm["CTRL_PRESET"])], kind)
        table = self.params.table
        out = {}
        for n in P.gain_names():
            exact = preset[n]
            out[n] = exact if self.prm[n] == P.as_type(table.decl(n).ptype, exact) else self.prm[n]
        return out

    def build(self) -> None:
        kind = P.CONTROLLER_KINDS[int(self.prm["CTRL_TYPE"])]
        if self.factory is not None:
            self.controller = self.factory(kind, self.gain_values(), self.dt_s)
        else:
            from autopilot.control import make_controller

            self.controller = make_controller(kind, "default", overrides=self.gain_values(), dt_s=self.dt_s)
        self.kind = kind

    def _guard(self, name: str, old: float, new: float) -> str | None:  # noqa: ARG002
        if name in _SELECTORS and self._flying():
            return f"{name} can only change on the ground"
        return None

    def _changed(self, name: str, value: float) -> None:  # noqa: ARG002
        if name in _SELECTORS:
            kind = P.CONTROLLER_KINDS[int(self.prm["CTRL_TYPE"])]
            preset = P.PRESETS[int(self.prm["CTRL_PRESET"])]
            self._rebuilding = True
            try:
                for g, v in P.preset_gains(preset, kind).items():
                    self.params.set(g, v, force=True)  # each change is echoed by the parameter service
            finally:
                self._rebuilding = False
            self.build()
        elif name in self._gain_names and not self._rebuilding and hasattr(self.controller, "set_params"):
            self.controller.set_params({name: self.gain_values()[name]})

    def detach(self) -> None:
        """Unhook from the parameter store (before this host's flight is replaced by a new one)."""
        if self._guard in self.params.guards:
            self.params.guards.remove(self._guard)
        if self._changed in self.params.listeners:
            self.params.listeners.remove(self._changed)

    # --- lifecycle ------------------------------------------------------------------------------------------
    def reset(self, meas: Measurement | None, ref: Reference, spin_up: bool) -> None:
        """A climb from the ground (``spin_up``: rotors estimated at the idle speed) or a takeover in the air
        (rotors estimated at the nominal hover speed: an observer at rest would read as a thrust deficit and
        pin the motors at v_max for the first ~0.15 s, the start-up climb of the paper's airborne runs)."""
        rotor = self.idle_rotor_rad_s() if spin_up else hover_rotor_rad_s(self.controller)
        self.controller.reset(meas, ref, rotor_rad_s=np.full(4, rotor))

    def step(self, meas: Measurement, ref: Reference) -> np.ndarray | None:
        """The motor command 0..1 of one control step; None when the controller's output is not finite or not in
        [0, 1] (its motor stage clips to the voltage range, so anything else is a fault, never sent)."""
        cmd = self.controller.step(meas, ref).motor_cmd
        if type(cmd) is not np.ndarray:
            cmd = np.asarray(cmd, dtype=np.float64)
        c = cmd.tolist()  # plain floats: two numpy reductions on 4 values cost ~10 µs here
        if len(c) != 4 or not (min(c) >= 0.0 and max(c) <= 1.0):  # NaN fails both comparisons
            return None
        return cmd

    def attitude_ref(self, att_01) -> np.ndarray:
        """(φ_d, θ_d, ψ_d, thrust 0..1) → (φ_d, θ_d, ψ_d, T in N): thrust as a fraction of the nominal model's
        maximum thrust 4 b ω_max² (the scale ATTITUDE_TARGET reports)."""
        n = getattr(self.controller, "nominal", None) or NominalModel()
        return np.array([att_01[0], att_01[1], att_01[2], att_01[3] * n.thrust_max_n], dtype=np.float64)

    def idle_rotor_rad_s(self) -> float:
        """Steady rotor speed of the nominal motor (Eq. 12) at the idle voltage ``MOT_SPIN_ARM · v_max``."""
        n = getattr(self.controller, "nominal", None) or NominalModel()
        v = self.prm["MOT_SPIN_ARM"] * n.v_max_v
        return steady_speed_rad_s(v, n.k_e_v_s, n.k_m_v_s, n.r_dc_ohm, n.d_nm_s2) if v > 0 else 0.0

    def attitude_setpoint(self, now_s: float) -> AttitudeSetpoint | None:
        """The attitude loop's setpoint of the latest control step (computed once per step), None when the
        controller reports none.

        Θ_d is the attitude reference (Eqs. 30–31), the rates are the command-filtered Ω_c (Eq. 40; se3's
        command-filtered W(Θ_d)⁻¹Θ̇_d; the PID's rate reference Ω_r), the thrust is the wanted collective thrust
        T (Eq. 32; se3's Eq. 15) as a fraction 0..1 of the nominal model's maximum thrust (4 b ω_max²).
        """
        if self._sp_cache is not None and self._sp_cache[0] == now_s:
            return self._sp_cache[1]
        internals = getattr(self.controller, "internals", None)
        d = internals() if internals is not None else {}
        sp = None
        if "euler_d_rad" in d and "thrust_n" in d:
            rates = d.get("omega_c_rad_s", d.get("omega_ref_rad_s"))
            nominal = getattr(self.controller, "nominal", None)
            t_max = nominal.thrust_max_n if nominal is not None else math.nan
            thrust = float(d["thrust_n"]) / t_max if t_max > 0 else math.nan
            sp = AttitudeSetpoint(
                np.asarray(d["euler_d_rad"], dtype=np.float64),
                np.zeros(3) if rates is None else np.asarray(rates, dtype=np.float64),
                min(max(thrust, 0.0), 1.0) if math.isfinite(thrust) else 0.0,
            )
        self._sp_cache = (now_s, sp)
        return sp


def hover_rotor_rad_s(controller) -> float:
    """Rotor speed that holds the controller's nominal mass in hover (4 b ω² = m g, Eq. 15)."""
    n = getattr(controller, "nominal", None) or NominalModel()
    return n.hover_omega_rad_s
