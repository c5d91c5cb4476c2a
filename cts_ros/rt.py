"""Fixed-rate loops: absolute deadlines (``DeadlineLoop``), their timing figures (``LoopStats``) and real-time
scheduling (``set_fifo``). Shared by the loops that tick at a rate: the controller's, ideal_arm's, the WAM
driver's and wam_bench's.

Catch-up rule after a late tick (one rule for every loop, its bound a parameter): deadline k is
``first + k * period``. A tick that starts late by at most ``catch_up`` periods keeps the schedule: the next
ticks follow at once until it is met again, so the number of ticks per second (and a task's duration) holds
through short delays. A tick later than that (a stall) drops the deadlines it missed, counted in
``LoopStats.skipped``, rather than run a burst of ticks; the schedule keeps its phase, so the next deadline is
the first one still ahead. ``catch_up=math.inf``: never drop a deadline; ``catch_up=1``: catch up at most one.
A tick more than one period late counts as an overrun (``LoopStats.overruns``), whichever way it goes on.
"""
from __future__ import annotations

import math
import os
import threading
import time
from typing import Callable


def set_fifo(priority: int, tid: int = 0) -> str | None:
    """Schedule a thread SCHED_FIFO at ``priority``, or normally (SCHED_OTHER) for priority 0.

    Args:
        priority: 1..99 for SCHED_FIFO; 0 for normal scheduling.
        tid: the thread (a Linux thread id); 0 is the calling thread.

    Returns:
        None if applied, else why not in a few words (no CAP_SYS_NICE, not Linux, no such thread).
    """
    try:
        if priority > 0:
            os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        else:
            os.sched_setscheduler(tid, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError) as exc:
        return str(exc) or type(exc).__name__
    return None


def set_fifo_all(priority: int) -> str | None:
    """``set_fifo`` for every thread of this process now (executor, DDS threads ...): None, or the first reason
    one was not applied (the others are still tried)."""
    try:
        tids = [int(t) for t in os.listdir("/proc/self/task")]
    except OSError as exc:
        return str(exc)
    why = None
    for tid in tids:
        err = set_fifo(priority, tid)
        why = why or err
    return why


class LoopStats:
    """Tick timing of a loop: periods between tick starts, compute time, lateness, and a latency figure.

    ``ticks``, ``overruns`` and ``skipped`` count since the start; ``window`` and ``latency_window`` report (and
    reset) the figures since their last call. Written by the loop thread, read by another (under ``lock``).
    """

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.ticks = 0
        self.overruns = 0  # ticks that started more than one period late
        self.skipped = 0  # deadlines dropped after a stall (see the catch-up rule)
        self.sum = 0.0
        self.count = 0
        self.max = 0.0
        self.compute_max = 0.0
        self.total_max = 0.0
        self.lat_sum = 0.0
        self.lat_count = 0
        self.lat_max = 0.0
        self._last_start: float | None = None

    def tick_done(self, start: float, end: float) -> None:
        """A tick that started at ``start`` ended at ``end`` (the loop's clock)."""
        if self._last_start is not None:
            self.add(start - self._last_start, end - start)
        self.ticks += 1
        self._last_start = start

    def add(self, period: float, compute: float) -> None:
        """One period between tick starts and the tick's compute time, in seconds."""
        with self.lock:
            self.sum += period
            self.count += 1
            self.max = max(self.max, period)
            self.total_max = max(self.total_max, period)
            self.compute_max = max(self.compute_max, compute)

    def window(self) -> tuple[float, float, float]:
        """(mean, max, compute max) since the last call, in seconds."""
        with self.lock:
            mean = self.sum / self.count if self.count else math.nan
            out = (mean, self.max if self.count else math.nan, self.compute_max)
            self.sum, self.count, self.max, self.compute_max = 0.0, 0, 0.0, 0.0
        return out

    def add_latency(self, latency: float) -> None:
        """One latency sample in seconds (the controller: joint_state stamp -> command publish)."""
        with self.lock:
            self.lat_sum += latency
            self.lat_count += 1
            self.lat_max = max(self.lat_max, latency)

    def latency_window(self) -> tuple[float, float]:
        """(mean, max) latency since the last call, in seconds."""
        with self.lock:
            out = (self.lat_sum / self.lat_count if self.lat_count else math.nan,
                   self.lat_max if self.lat_count else math.nan)
            self.lat_sum, self.lat_count, self.lat_max = 0.0, 0, 0.0
        return out


class DeadlineLoop:
    """Absolute deadlines every ``period`` on ``clock``, with the module's catch-up rule.

    Use: ``while running: start = loop.wait(); work(); loop.stats.tick_done(start, clock())``.

    Args:
        period: seconds between deadlines.
        first: the first deadline (default: now, so the first ``wait`` returns at once).
        clock: the loop's clock (seconds).
        catch_up: the most periods a tick may start late and still keep every deadline (see the module).
        wake_ahead: the default wait sleeps until this long before the deadline and spins on the clock for the
            rest (waking up, and getting the GIL, is then not in the period).
        wait_until: waits until the clock reaches a deadline in place of sleeping and spinning (simulated time:
            the clock is a topic).
        stats: the LoopStats to count overruns and skipped deadlines in (default: a new one).
    """

    def __init__(self, period: float, first: float | None = None, clock: Callable[[], float] = time.monotonic,
                 catch_up: float = 4.0, wake_ahead: float = 0.0,
                 wait_until: Callable[[float], None] | None = None, stats: LoopStats | None = None) -> None:
        if not period > 0:
            raise ValueError(f"period must be > 0 (got {period})")
        self.period = float(period)
        self.clock = clock
        self.catch_up = catch_up
        self.wake_ahead = wake_ahead
        self._wait_until = wait_until
        self.deadline = clock() if first is None else first
        self.stats = LoopStats() if stats is None else stats

    def _sleep_until(self, deadline: float) -> None:
        delay = deadline - self.clock() - self.wake_ahead
        if delay > 0:
            time.sleep(delay)  # releases the GIL
        while self.clock() < deadline:
            pass  # the last wake_ahead on the clock

    def wait(self) -> float:
        """Wait for the next deadline and move the schedule on; returns the tick's start on the clock."""
        period = self.period
        (self._wait_until or self._sleep_until)(self.deadline)
        start = self.clock()
        late = start - self.deadline
        if late > period:
            self.stats.overruns += 1
        if late > self.catch_up * period:
            missed = math.floor(late / period)
            self.stats.skipped += missed
            self.deadline += missed * period
        self.deadline += period
        return start
