"""The paper's true lumped uncertainties η (Eq. 16) and ζ (Eq. 17) from the plant's own accelerations.

Pure numpy, row-wise (one row per sample, or one sample of shape (3,)). The offline loop takes the same
definitions over one control period (:func:`quadsil_lab.closed_loop.lumped_truth_into`, finite differences of
the true state); a recording (`quadsil report`) has the plant's instantaneous derivative instead
(docs/telemetry.md, `state.a_ned_m_s2` / `state.omega_dot_frd_rad_s2`), so the two agree when v1 = v0 + a·dt.
"""

from __future__ import annotations

import numpy as np


def gamma(omega_frd_rad_s, inertia_kg_m2) -> np.ndarray:
    """Γ(Ω) = −I⁻¹(Ω × IΩ) (Eq. 17) for a diagonal inertia ``(Ix, Iy, Iz)``; rad/s², rows like ``omega``."""
    w = np.asarray(omega_frd_rad_s, dtype=float)
    i = np.asarray(inertia_kg_m2, dtype=float)
    return -np.cross(w, w * i) / i


def lumped_truth(a_ned_m_s2, omega_dot_frd_rad_s2, omega_frd_rad_s, u_applied_m_s2, torque_nm,
                 inertia_kg_m2) -> tuple[np.ndarray, np.ndarray]:
    """(η, ζ) as the paper defines them, each with the rows of the inputs:

    - η = v̇ − u (Eq. 16, ``v̇ = u + η``), NED, m/s²: ``a_ned_m_s2`` the true acceleration, ``u_applied_m_s2``
      the virtual control the step applied (after the tilt limit);
    - ζ = Ω̇ − Γ(Ω) − I⁻¹τ (Eq. 17, ``Ω̇ = Γ(Ω) + ū + ζ``), body FRD, rad/s²: the true body rates and angular
      acceleration, the commanded torque τ and the controller's *nominal* inertia (so the unknown inertia,
      motor lag and saturation land in ζ, as they do for the estimate ζ̂).
    """
    i = np.asarray(inertia_kg_m2, dtype=float)
    eta = np.asarray(a_ned_m_s2, dtype=float) - np.asarray(u_applied_m_s2, dtype=float)
    zeta = (np.asarray(omega_dot_frd_rad_s2, dtype=float) - gamma(omega_frd_rad_s, i)
            - np.asarray(torque_nm, dtype=float) / i)
    return eta, zeta
