"""The load factor that scales the suite's few wall-clock bounds (README, "Tests": timing).

Behaviour defined in simulated time is asserted in simulated time. Where the wall clock is the point — pacing at
``--speed 1``, an answer a GCS waits for, a process noticing a dead peer — the bound was measured on an idle
machine and holds only while the processes get the CPU they ask for. On a loaded machine the scheduler delays
every wake-up in proportion to the run queue, so such a bound is multiplied by

    load_factor = max(1, 1-minute load average / number of CPUs)

(1 on an idle machine; ~2 with a 2-process CPU hog beside the suite on this 2-core VM). The factor only widens
bounds that the idle machine already meets with ~1.5x margin; it never narrows one, and it is printed in the
assertion message so a failure shows the load it was judged under.
"""

from __future__ import annotations

import os


def load_factor() -> float:
    """max(1, the 1-minute load average per CPU), read now."""
    try:
        load1 = os.getloadavg()[0]
    except OSError:  # not available on this platform: judge as idle
        return 1.0
    return max(1.0, load1 / (os.cpu_count() or 1))


def wall_bound(idle_s: float) -> float:
    """A wall-clock bound measured idle (with its margin), widened by the current load factor."""
    return idle_s * load_factor()


def describe() -> str:
    """For assertion messages: the factor and the raw load it came from."""
    try:
        load1 = os.getloadavg()[0]
    except OSError:
        return "load factor 1.0 (no load average)"
    return f"load factor {load_factor():.2f} (load1 {load1:.2f} on {os.cpu_count()} CPUs)"
