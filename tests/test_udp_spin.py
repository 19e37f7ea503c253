"""The poll-or-sleep rule of both ends' lockstep waits (``quadsil_common.udp.SpinGate``): poll after a fast answer,
keep polling through up to SLOW_STREAK − 1 slow ones in a row (a preempted peer), sleep once SLOW_STREAK came in
a row (a paced or absent peer: no CPU burnt). An independent oracle: the rule restated over the whole history."""

from __future__ import annotations

import os
import subprocess
import sys

from hypothesis import given
from hypothesis import strategies as st

from quadsil_common.udp import FAST_S, SLOW_STREAK, SPIN_S, SpinGate


def test_the_default_budget_outlasts_the_fast_threshold():
    # the budget catches a fast peer preempted for a while; FAST_S decides what a fast peer is (docs: udp.py)
    assert SPIN_S == 2e-3 and FAST_S == 500e-6 and SLOW_STREAK == 3


def test_a_new_gate_sleeps_and_one_fast_wait_makes_it_poll():
    g = SpinGate()
    assert g.spin_s == 0.0  # nothing heard yet
    g.waited(100e-6)
    assert g.spin_s == SPIN_S


def test_a_paced_peer_stops_the_polling_after_the_streak():
    """At --speed 2 the autopilot's set comes every 2 ms: each wait ~1.9 ms, longer than FAST_S."""
    g = SpinGate()
    g.waited(100e-6)
    for _ in range(SLOW_STREAK - 1):
        g.waited(1.9e-3)
        assert g.spin_s == SPIN_S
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
        assert g.spin_s == (SPIN_S if any(x < FAST_S for x in recent) else 0.0), (i, recent)


def test_no_budget_never_polls():
    """QUADSIL_SPIN_US=0 (machines shared with other work): FAST_S is 0 too, so no wait counts as fast."""
    code = (
        "from quadsil_common.udp import SPIN_S, FAST_S, SpinGate\n"
        "g = SpinGate()\n"
        "seen = []\n"
        "for w in (0.0, 1e-6, 1e-3):\n"
        "    g.waited(w); seen.append(g.spin_s)\n"
        "print(SPIN_S, FAST_S, seen)\n"
    )
    env = dict(os.environ, QUADSIL_SPIN_US="0")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["0.0", "0.0", "[0.0,", "0.0,", "0.0]"]
