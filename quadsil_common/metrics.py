"""Tracking metrics, computed the same way for offline runs, SIL flights and recordings.

Also the angle helpers every GCS and lab consumer shares: :func:`wrap_pi`, :func:`euler_from_quaternion` and its
one-quaternion form :func:`euler_of_quaternion` (the autopilot keeps its own jitted ones).
"""

import math
from dataclasses import asdict, dataclass

import numpy as np


@dataclass(frozen=True)
class TrackingMetrics:
    rms_pos_err_m: float  # RMS over time of |P − P_d|
    max_pos_err_m: float
    rms_att_err_deg: float  # RMS over time of |Θ − Θ_d| (roll, pitch, yaw wrapped)
    rms_torque_nm: float  # RMS of |τ| commanded (control effort, attitude loop)
    energy_j: float  # electrical energy drawn by the four motors (control effort, whole vehicle)
    samples: int

    def as_dict(self) -> dict:
        return asdict(self)


def wrap_pi(a):
    """Angles wrapped to [-π, π)."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def euler_from_quaternion(q_wxyz) -> np.ndarray:
    """ZYX Euler angles (φ, θ, ψ) of body FRD → NED unit quaternions (w, x, y, z), as rows: (N, 4) → (N, 3).

    One quaternion (4,) gives one row (1, 3). θ is clipped to ±π/2 (|2(wy − zx)| may exceed 1 by rounding).
    """
    q = np.atleast_2d(np.asarray(q_wxyz, dtype=float))
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    phi = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    theta = np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0))
    psi = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return np.stack([phi, theta, psi], axis=1)


def euler_of_quaternion(w: float, x: float, y: float, z: float) -> tuple[float, float, float]:
    """:func:`euler_from_quaternion` of one quaternion, in plain floats: a GCS script converts one per message,
    where numpy's per-call overhead is ~30× the arithmetic."""
    s = 2.0 * (w * y - z * x)
    return (
        math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)),
        math.asin(-1.0 if s < -1.0 else 1.0 if s > 1.0 else s),
        math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )


def tracking_metrics(p_ned_m, p_d_ned_m, euler_rad, euler_d_rad, torque_nm=None, power_w=None, dt_s=None):
    """Metrics over aligned samples (rows = time). ``power_w`` and ``dt_s`` give the energy by the rectangle rule."""
    p = np.asarray(p_ned_m, float)
    pd = np.asarray(p_d_ned_m, float)
    e_pos = np.linalg.norm(p - pd, axis=1)
    e_att = np.linalg.norm(wrap_pi(np.asarray(euler_rad, float) - np.asarray(euler_d_rad, float)), axis=1)
    rms_tau = float("nan")
    if torque_nm is not None:
        rms_tau = float(np.sqrt(np.mean(np.sum(np.asarray(torque_nm) ** 2, axis=1))))
    energy = float(np.sum(power_w) * dt_s) if power_w is not None and dt_s else float("nan")
    return TrackingMetrics(
        rms_pos_err_m=float(np.sqrt(np.mean(e_pos**2))),
        max_pos_err_m=float(np.max(e_pos)),
        rms_att_err_deg=float(np.degrees(np.sqrt(np.mean(e_att**2)))),
        rms_torque_nm=rms_tau,
        energy_j=energy,
        samples=len(e_pos),
    )
