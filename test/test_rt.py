"""cts_ros.rt: the deadline loop's catch-up rule on a fake clock, its timing figures, and set_fifo."""
from __future__ import annotations

import math
import time

import pytest

from cts_ros.rt import DeadlineLoop, LoopStats, set_fifo


class FakeClock:
    """A clock that a waiting loop moves to its deadline; ``stall`` delays the next tick's start."""

    def __init__(self) -> None:
        self.now = 0.0
        self.stall = 0.0

    def __call__(self) -> float:
        return self.now

    def wait_until(self, deadline: float) -> None:
        self.now = max(self.now, deadline) + self.stall
        self.stall = 0.0


def run_ticks(loop: DeadlineLoop, clock: FakeClock, n: int, stall_at: int = -1, stall: float = 0.0) -> list[float]:
    starts = []
    for k in range(n):
        if k == stall_at:
            clock.stall = stall
        starts.append(loop.wait())
    return starts


def test_on_time_ticks_start_at_their_deadlines():
    clock = FakeClock()
    loop = DeadlineLoop(0.01, first=0.01, clock=clock, wait_until=clock.wait_until)
    starts = run_ticks(loop, clock, 5)
    assert starts == pytest.approx([0.01, 0.02, 0.03, 0.04, 0.05], abs=1e-12)
    assert loop.stats.overruns == 0 and loop.stats.skipped == 0


def test_a_short_delay_is_caught_up_keeping_every_deadline():
    """2.5 periods late (catch_up 4): the next ticks follow at once until the schedule is met again; no deadline
    is dropped, so the number of ticks by any time after the delay is the same as without it."""
    clock = FakeClock()
    loop = DeadlineLoop(0.01, first=0.01, clock=clock, catch_up=4, wait_until=clock.wait_until)
    starts = run_ticks(loop, clock, 8, stall_at=2, stall=0.025)
    assert starts[2] == pytest.approx(0.055)  # the late tick
    assert starts[3:5] == pytest.approx([0.055, 0.055])  # at once: deadlines 0.04 and 0.05 already passed
    assert starts[5:] == pytest.approx([0.06, 0.07, 0.08])  # on schedule again
    # overruns: the ticks that started more than a period late (the late one, and the first to catch up)
    assert loop.stats.overruns == 2 and loop.stats.skipped == 0


def test_a_stall_drops_the_missed_deadlines_and_keeps_the_phase():
    """7.5 periods late (catch_up 4): no burst; the 7 deadlines missed are counted as skipped, and the schedule
    goes on at the next deadline of the original phase."""
    clock = FakeClock()
    loop = DeadlineLoop(0.01, first=0.01, clock=clock, catch_up=4, wait_until=clock.wait_until)
    starts = run_ticks(loop, clock, 5, stall_at=2, stall=0.075)
    assert starts[2] == pytest.approx(0.105)
    assert starts[3:] == pytest.approx([0.11, 0.12])  # the phase of first + k * period
    assert loop.stats.overruns == 1 and loop.stats.skipped == 7


def test_catch_up_without_bound_never_drops_a_deadline():
    clock = FakeClock()
    loop = DeadlineLoop(0.01, first=0.01, clock=clock, catch_up=math.inf, wait_until=clock.wait_until)
    starts = run_ticks(loop, clock, 12, stall_at=1, stall=0.075)
    assert loop.stats.skipped == 0
    assert starts[-1] == pytest.approx(0.12)  # every deadline was served, the last ones on time again


def test_the_default_wait_sleeps_and_spins_to_the_deadline():
    loop = DeadlineLoop(0.005, first=time.monotonic() + 0.005, wake_ahead=0.001)
    for _ in range(3):
        deadline = loop.deadline
        start = loop.wait()
        assert start >= deadline


def test_loop_stats_windows():
    st = LoopStats()
    for start, end in ((0.0, 0.001), (0.01, 0.013), (0.02, 0.021)):
        st.tick_done(start, end)
    mean, mx, cmax = st.window()
    assert st.ticks == 3 and mean == pytest.approx(0.01) and mx == pytest.approx(0.01)
    assert cmax == pytest.approx(0.003)  # the 2nd tick's (a tick's compute counts once a period precedes it)
    assert all(math.isnan(x) for x in st.window()[:2])  # reset: an empty window
    st.add_latency(0.002)
    st.add_latency(0.004)
    assert st.latency_window() == pytest.approx((0.003, 0.004))


def test_a_bad_period_is_refused():
    with pytest.raises(ValueError, match="period"):
        DeadlineLoop(0.0)


def test_set_fifo_normal_scheduling_is_always_allowed():
    assert set_fifo(0) is None
    why = set_fifo(1)  # permitted with CAP_SYS_NICE only: either way an answer, never an exception
    assert why is None or (isinstance(why, str) and why)
    assert set_fifo(0) is None
