"""Tracking differentiator (TD): the seed paper's Eq. (25), discretised without chatter.

The paper ("Adaptive Tracking Control of a Quadrotor Unmanned Vehicle", Section 3.1; the text cites it as Eq.
(23), it is Eq. (25)) uses Han's continuous second-order time-optimal tracking differentiator

    ẋ1 = x2,   ẋ2 = −r sign(x1 − w(t) + x2|x2| / (2r))                                         # Eq. (25)

where x1 tracks the input w, x2 tracks ẇ and r bounds |ẋ2| (units of w per s²). Integrated with a plain Euler
step at the control rate, the bang-bang law chatters with amplitude r·h around the input. quadsil uses instead
Han's discrete time-optimal synthesis function fhan, the standard discretisation of Eq. (25):

    J. Han, "From PID to Active Disturbance Rejection Control", IEEE Trans. Ind. Electron. 56(3):900–906,
    2009, Eqs. (9)–(10):
        fh = fhan(x1(k) − w(k), x2(k), r, h0);   x1(k+1) = x1(k) + h x2(k);   x2(k+1) = x2(k) + h fh

With h0 = h the discrete state reaches a constant input in finitely many steps and stays there (no chatter);
h0 > h smooths more (filter factor). Symbol map: r → `r` (gains TD_R_POS, TD_R_VEL, TD_R_ATT, TD_R_RATE), h →
`dt_s`, h0 → `h0` (quadsil uses h0 = dt_s).

Use in quadsil (Sections 3.1 and 3.3): two cascaded TDs give Ṗ_d and P̈_d from P_d (the first TD's x2 is the
second's input); one gives Θ̇_d from Θ_d; one is the command filter Ω_d → (Ω_c, Ω̇_c). Each is vectorised over
3 axes with one r per axis. Deviation from the paper: the discrete fhan law above replaces the
Euler-integrated sign law; TD states are initialised on the first sample (x1 = input, x2 = 0) so that a start
does not kick the filters.

Properties (tested): x2 recovers a ramp's slope exactly, with x1 lagging on Eq. (25)'s switching curve,
x1 − w ≈ −x2|x2|/(2r); on a constant-acceleration input x2 grows at ẅ/(1 + ẅ/r) instead of ẅ (a relative
bias ẅ/r: pick r well above the reference's second derivative). |ẋ2| ≤ r always.
"""

import math
from typing import NamedTuple

import numpy as np

from autopilot._jit import jit


class TDState(NamedTuple):
    """State of a 3-axis tracking differentiator: x1 tracks the input, x2 its derivative."""

    x1: np.ndarray  # (3,)
    x2: np.ndarray  # (3,)


@jit
def fhan(x1: float, x2: float, r: float, h0: float) -> float:
    """Han's time-optimal synthesis function (Han 2009, Eq. 9), the discrete counterpart of Eq. (25)'s law.

    x1 is the tracking error (x1 − input), x2 its rate; returns the acceleration that brings (x1, x2) to the
    origin fastest under |ẋ2| ≤ r for a discrete system with step h0.
    """
    d = r * h0 * h0
    a0 = h0 * x2
    y = x1 + a0
    if abs(y) > d:
        a = a0 + math.copysign(0.5 * (math.sqrt(d * (d + 8.0 * abs(y))) - d), y)
    else:
        a = a0 + y
    if abs(a) > d:
        return -r * math.copysign(1.0, a)
    return -r * a / d


@jit
def td_update(x1: float, x2: float, w: float, r: float, h0: float, dt_s: float):
    """One discrete TD step (Han 2009, Eq. 10) for one axis; returns (x1, x2) at the next sample."""
    fh = fhan(x1 - w, x2, r, h0)  # Eq. (25), discretised
    return x1 + dt_s * x2, x2 + dt_s * fh


@jit
def td_step(r: np.ndarray, x1: np.ndarray, x2: np.ndarray, w: np.ndarray, dt_s: float):
    """Pure 3-axis TD step: returns new (x1, x2) arrays; r, x1, x2, w are (3,) arrays, h0 = dt_s."""
    n = w.shape[0]
    x1n = np.empty(n)
    x2n = np.empty(n)
    for i in range(n):
        x1n[i], x2n[i] = td_update(x1[i], x2[i], w[i], r[i], dt_s, dt_s)
    return x1n, x2n


@jit
def td_step_into(r, x1, x2, w, dt_s, x1_out, x2_out):
    """The same step writing into caller-owned arrays (the control kernel's allocation-free form)."""
    for i in range(w.shape[0]):
        x1_out[i], x2_out[i] = td_update(x1[i], x2[i], w[i], r[i], dt_s, dt_s)


def td_init(w: np.ndarray) -> TDState:
    """First-sample initialisation: x1 = input, x2 = 0."""
    w = np.asarray(w, dtype=np.float64)
    return TDState(w.copy(), np.zeros_like(w))


def run_td(r, w_samples: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Filter samples (N, 3) through a TD initialised on the first one; returns (x1, x2), each (N, 3).

    Helper for tests and offline analysis; the controllers call td_step inside their jitted step.
    """
    w_samples = np.asarray(w_samples, dtype=np.float64)
    r = np.broadcast_to(np.asarray(r, dtype=np.float64), w_samples.shape[1:]).copy()
    st = td_init(w_samples[0])
    x1s = np.empty_like(w_samples)
    x2s = np.empty_like(w_samples)
    x1, x2 = st.x1, st.x2
    for k in range(w_samples.shape[0]):
        x1, x2 = td_step(r, x1, x2, w_samples[k], dt_s)
        x1s[k] = x1
        x2s[k] = x2
    return x1s, x2s
