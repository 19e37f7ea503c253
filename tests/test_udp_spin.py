"""The poll-or-sleep rule of both ends' lockstep waits (``quadsil_common.udp.SpinGate``): poll after a fast answer,
keep polling through up to SLOW_STREAK − 1 slow ones in a row (a preempted peer), sleep once SLOW_STREAK came in
a row (a paced or absent peer: no CPU burnt). An independent oracle: the rule restated over the whole history."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from quadsil_common import udp
from quadsil_common.udp import SLOW_STREAK, SpinGate


@pytest.fixture(autouse=True, scope="module")
def _defaults():
    """The rule under the default constants, whatever QUADSIL_SPIN_US the shell exported (the gate reads the
    module's constants at each call; the default itself is checked in a subprocess below). Module scope: the
    hypothesis test runs many examples under one fixture."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(udp, "SPIN_S", 2e-3)
        mp.setattr(udp, "FAST_S", 500e-6)
        yield


def _constants(env_value: str | None) -> list[str]:
    code = (
        "from quadsil_common.udp import SPIN_S, FAST_S, SLOW_STREAK, SpinGate\n"
        "g = SpinGate()\n"
        "seen = []\n"
        "for w in (0.0, 1e-6, 1e-3):\n"
        "    g.waited(w); seen.append(g.spin_s)\n"
        "print(SPIN_S, FAST_S, SLOW_STREAK, seen)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "QUADSIL_SPIN_US"}
    if env_value is not None:
        env["QUADSIL_SPIN_US"] = env_value
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()


def test_the_default_budget_outlasts_the_fast_threshold():
    """The budget (2 ms) catches a fast peer preempted for a while; FAST_S (0.5 ms) decides what a fast peer is:
    a wait of 1 ms after two fast ones still polls (the streak is 1 of 3)."""
    assert _constants(None) == ["0.002", "0.0005", "3", "[0.002,", "0.002,", "0.002]"]


def test_a_new_gate_sleeps_and_one_fast_wait_makes_it_poll():
    g = SpinGate()
    assert g.spin_s == 0.0  # nothing heard yet
    g.waited(100e-6)
    assert g.spin_s == udp.SPIN_S


def test_a_paced_peer_stops_the_polling_after_the_streak():
    """At --speed 2 the autopilot's set comes every 2 ms: each wait ~1.9 ms, longer than FAST_S."""
    g = SpinGate()
    g.waited(100e-6)
    for _ in range(SLOW_STREAK - 1):
        g.waited(1.9e-3)
        assert g.spin_s == udp.SPIN_S
    g.waited(1.9e-3)
    assert g.spin_s == 0.0
    for _ in range(100):
        g.waited(1.9e-3)
        assert g.spin_s == 0.0


@given(st.lists(st.floats(min_value=0.0, max_value=0.01), max_size=60))
def test_the_gate_follows_its_rule_over_any_history(waits):
    g = SpinGate()
    for i, w in enumerate(waits):
        g.waited(w)
        recent = waits[max(0, i - SLOW_STREAK + 1) : i + 1]  # the last SLOW_STREAK waits
        assert g.spin_s == (udp.SPIN_S if any(x < udp.FAST_S for x in recent) else 0.0), (i, recent)


def test_no_budget_never_polls():
    """QUADSIL_SPIN_US=0 (machines shared with other work): FAST_S is 0 too, so no wait counts as fast."""
    assert _constants("0") == ["0.0", "0.0", "3", "[0.0,", "0.0,", "0.0]"]
