"""The simulator's telemetry: the plant's ``state`` and ``motors`` records, decimated on simulated time.

Records leave through an optional ``publish(topic, record)`` callable (:mod:`quadsil_common.telemetry`; fields
in docs/telemetry.md), which must not block; an exception from it is counted, never raised.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from quadsil_common.decimation import grid_next_usec
from simulator import dynamics as dyn
from simulator.hil_stats import USEC_PER_S, HilStats

_NO_VOLTS = np.zeros(4)  # the voltages only drive the rotors' ω̇, not v̇ or Ω̇


def accelerations_of(plant) -> np.ndarray:
    """float64[6] = the true translational acceleration v̇ (NED, m/s²) and body angular acceleration Ω̇ (FRD,
    rad/s²) of a :class:`~simulator.scenario.Plant` now: :func:`simulator.dynamics.derivative` with the state,
    disturbance (wind and gusts included) and parameters it integrates from here (Eqs. 10-11, drag included);
    zeros while the ground holds it (as the specific force's v̇ = 0). Called only when a record is due."""
    dist = plant.disturbance
    if plant.time_usec >= dist.next_draw_usec:  # as Plant.truth_into: the draw held from now on
        dist.update(plant.time_usec)
    if dyn.ground_holds(plant.x, dist.force_ned_n, plant.P, plant.ground_z_ned_m, plant.ground_on):
        return np.zeros(6)
    xd = dyn.derivative(plant.x, _NO_VOLTS, dist.force_ned_n, dist.torque_frd_nm, plant.P)
    return np.concatenate((xd[dyn.IX_V:dyn.IX_V + 3], xd[dyn.IX_OMEGA:dyn.IX_OMEGA + 3]))


class PlantTelemetry:
    """When the next record is due (:attr:`next_usec`) and what it says (:meth:`publish_truth`)."""

    def __init__(self, publish: Callable[[str, dict], object] | None, rate_hz: float, vehicle, stats: HilStats):
        self.publish = publish
        self.period_usec = round(USEC_PER_S / rate_hz) if rate_hz > 0 else 0
        self.next_usec = 0
        self._veh = vehicle  # the true plant's VehicleParams (v_max_v, k_e_v_s, r_dc_ohm)
        self.stats = stats

    @property
    def on(self) -> bool:
        return self.publish is not None and self.period_usec > 0

    def taken(self, t_usec: int) -> None:
        """The record of ``t_usec`` is taken: the next one is due at the start of the next cell of the
        :class:`~quadsil_common.decimation.Decimator`'s grid (the autopilot's ``control`` records fall on the
        same instants; after a jump, one record, no burst)."""
        self.next_usec = grid_next_usec(t_usec, self.period_usec)

    def publish_truth(self, tr, cmd: np.ndarray, link: str, accel: np.ndarray | None = None) -> None:
        """The ``state`` and ``motors`` records of a :class:`~simulator.scenario.Truth`, the motor command
        (0..1) applied from then on, the link's state name and :func:`accelerations_of` the plant at the same
        instant (``state``'s ``a_ned_m_s2``, ``omega_dot_frd_rad_s2``; left out if None)."""
        t_s = tr.time_usec / USEC_PER_S
        veh = self._veh
        volts = (cmd * veh.v_max_v).tolist()
        rotor = tr.rotor_rad_s.tolist()
        k_e, r_dc = veh.k_e_v_s, veh.r_dc_ohm
        try:
            state = {
                "t_s": t_s,
                "time_usec": tr.time_usec,
                "p_ned_m": tr.p_ned_m.tolist(),
                "v_ned_m_s": tr.v_ned_m_s.tolist(),
                "q_wxyz": tr.q_wxyz.tolist(),
                "euler_rad": tr.euler_rad.tolist(),
                "omega_frd_rad_s": tr.omega_frd_rad_s.tolist(),
                "specific_force_frd_m_s2": tr.specific_force_frd_m_s2.tolist(),
                "landed": bool(tr.landed),
                "crashed": bool(tr.crashed),
                "link": link,
            }
            if accel is not None:
                state["a_ned_m_s2"] = accel[0:3].tolist()
                state["omega_dot_frd_rad_s2"] = accel[3:6].tolist()
            self.publish("state", state)
            self.publish(
                "motors",
                {
                    "t_s": t_s,
                    "motor_cmd_01": cmd.tolist(),
                    "voltage_v": volts,
                    "rotor_rad_s": rotor,
                    # Electrical power drawn by each DC motor now, V·(V − k_e·ω)/R_DC with the true plant's
                    # constants (the command just received, the rotor speed now: the offline loop's energy).
                    "power_w": [u * (u - k_e * om) / r_dc for u, om in zip(volts, rotor, strict=True)],
                },
            )
        except Exception:  # noqa: BLE001 - telemetry must never stop the simulation
            self.stats.publish_errors += 1
