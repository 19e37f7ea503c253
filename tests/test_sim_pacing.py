"""Pacing with a fake clock: deadlines from the anchor (no drift), speed scaling, unpaced speed 0,
re-anchoring after a stall, jitter statistics."""

import pytest

from simulator.pacing import Pacer

PERIOD_S = 0.004


class FakeClock:
    """Wall clock that advances only when slept on (plus a fixed overshoot per sleep, like a real OS)."""

    def __init__(self, overshoot_s: float = 0.0, tick_s: float = 1e-6):
        self.t = 100.0
        self.overshoot_s = overshoot_s
        self.tick_s = tick_s  # each clock read costs a little time (the spin loop must terminate)
        self.sleeps: list[float] = []

    def __call__(self) -> float:
        self.t += self.tick_s
        return self.t

    def sleep(self, dt_s: float) -> None:
        assert dt_s >= 0
        self.sleeps.append(dt_s)
        self.t += dt_s + self.overshoot_s


def _pacer(clock: FakeClock, speed: float = 1.0, **kw) -> Pacer:
    return Pacer(PERIOD_S, speed, clock=clock, sleep=clock.sleep, **kw)


@pytest.mark.parametrize("overshoot_s", [0.0, 1.5e-4, 5e-4])
def test_deadlines_do_not_drift_with_sleep_overshoot(overshoot_s):
    """Sleeps that overshoot by less than the spin margin (200 µs) are absorbed exactly; larger ones make each
    wake-up late by the excess, but never accumulate: step k stays due at t0 + k·period."""
    clock = FakeClock(overshoot_s=overshoot_s)
    p = _pacer(clock)
    t0 = clock.t
    excess_s = max(0.0, overshoot_s - p.spin_s)
    for k in range(1, 1001):
        late = p.wait(k)
        assert clock.t == pytest.approx(t0 + k * PERIOD_S + excess_s, abs=2e-5)
        assert late == pytest.approx(excess_s, abs=2e-5)
    assert p.slips == 0


def test_speed_scales_the_period():
    for speed, expected_s in ((2.0, PERIOD_S / 2), (0.5, PERIOD_S * 2), (10.0, PERIOD_S / 10)):
        clock = FakeClock()
        p = _pacer(clock, speed)
        t0 = clock.t
        p.wait(100)
        assert clock.t == pytest.approx(t0 + 100 * expected_s, abs=2e-5)


def test_speed_zero_never_sleeps():
    clock = FakeClock()
    p = _pacer(clock, 0.0)
    for k in range(1, 100):
        assert p.wait(k) == 0.0
    assert clock.sleeps == []


def test_work_inside_the_period_is_absorbed():
    clock = FakeClock()
    p = _pacer(clock)
    t0 = clock.t
    clock.t += 0.003  # 3 ms of work in a 4 ms period
    p.wait(1)
    assert clock.t == pytest.approx(t0 + PERIOD_S, abs=2e-5)
    assert clock.sleeps[-1] == pytest.approx(0.001 - p.spin_s, abs=2e-5)


def test_late_step_is_reported_and_followed_by_catch_up_without_reanchoring():
    clock = FakeClock()
    p = _pacer(clock)
    t0 = clock.t
    clock.t += 0.010  # a 10 ms hiccup: steps 1 and 2 are late
    assert p.wait(1) == pytest.approx(0.006, abs=2e-5)
    assert p.wait(2) == pytest.approx(0.002, abs=2e-5)
    p.wait(3)
    assert clock.t == pytest.approx(t0 + 3 * PERIOD_S, abs=2e-5)  # back on the original grid
    assert p.slips == 0


def test_far_behind_reanchors_instead_of_bursting():
    clock = FakeClock()
    p = _pacer(clock, max_lag_s=0.25)
    clock.t += 1.0  # a suspended laptop
    p.wait(1)
    assert p.slips == 1
    t_resume = clock.t
    p.wait(2)
    assert clock.t == pytest.approx(t_resume + PERIOD_S, abs=2e-5)


def test_set_speed_reanchors_at_the_given_step():
    clock = FakeClock()
    p = _pacer(clock, 1.0)
    p.wait(10)
    p.set_speed(4.0, 10)
    t = clock.t
    p.wait(14)
    assert clock.t == pytest.approx(t + 4 * PERIOD_S / 4, abs=2e-5)
    with pytest.raises(ValueError):
        p.set_speed(-1.0, 0)


def test_jitter_statistics():
    clock = FakeClock()
    p = _pacer(clock)
    assert p.jitter_stats_s()["count"] == 0
    for k in range(1, 101):
        if k == 50:
            clock.t += PERIOD_S + 0.001  # step 50 wakes 1 ms late
        p.wait(k)
    j = p.jitter_stats_s()
    assert j["count"] == 100
    assert j["max"] == pytest.approx(0.001, abs=2e-5)
    assert j["mean"] < 5e-5
