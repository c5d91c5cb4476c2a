"""Simulated time for a simulated arm. No ROS.

When the arm is simulated, the simulation is the clock: :class:`SimClock` advances by exactly one control period
per driver tick (:meth:`SimClock.advance`), and never runs ahead of real time: on a fast host it waits out the
rest of each period, on a slow one it runs behind and the real-time factor (simulated seconds per wall second)
drops below 1. What the simulated arm does is a function of simulated time alone; the host's speed changes only
how long it takes.
"""
from __future__ import annotations

import time
from functools import partial
from typing import Callable


class SimClock:
    """Simulated seconds, advanced by its owner.

    Args:
        t0: the start time [s].
        real_time: pace :meth:`advance` to at most real time (False: as fast as the host can, for offline runs and
            tests).
        wall: the wall clock that pacing reads.
        wall_sleep: the wall-clock wait that pacing uses.
    """

    def __init__(self, t0: float = 0.0, real_time: bool = True, wall: Callable[[], float] = time.monotonic,
                 wall_sleep: Callable[[float], None] = time.sleep) -> None:
        self.t = float(t0)
        self.real_time = real_time
        self.wall, self.wall_sleep = wall, wall_sleep
        self._anchor: tuple[float, float] | None = None   # (wall, sim) the pacing counts from
        self._wall0: float | None = None
        self._sim0 = self.t
        self.behind = 0          # advances that found the wall clock more than a step past their instant
        if type(self).now is SimClock.now:
            # now() is read ~20 times a tick (the driver's loop, the simulated bus): getattr(self, "t") as a C-level
            # partial costs a fraction of a bound method's Python frame (a subclass's own now() is kept)
            self.now = partial(getattr, self, "t")

    def now(self) -> float:
        """Returns the simulated time [s]."""
        return self.t

    def sleep(self, dt: float) -> None:
        """A wait in simulated time (the driver's start-up waits): the clock moves on, no wall time is spent.

        Args:
            dt: simulated seconds; none for dt <= 0.
        """
        if dt > 0:
            self.t += dt

    def advance(self, dt: float) -> float:
        """One step of the simulation: the clock moves ``dt`` on; with ``real_time``, first wait (wall) until
        that instant is due, so the simulation never runs faster than real time.

        Args:
            dt: the step [s] (the driver: one control period).

        Returns:
            The new simulated time [s].
        """
        self.t += dt
        if self.real_time:
            w = self.wall()
            if self._anchor is None:
                self._anchor, self._wall0, self._sim0 = (w, self.t - dt), w, self.t - dt
            due = self._anchor[0] + (self.t - self._anchor[1])
            if due > w:
                self.wall_sleep(due - w)
            elif w - due > dt:
                # behind (a slow host, a stall): no burst to catch up, the pace counts from here; within one step
                # of its instant it catches up, so a late wake-up from the sleep costs no simulated time
                self.behind += 1
                self._anchor = (w, self.t)
        return self.t

    def real_time_factor(self) -> float:
        """Returns simulated seconds per wall second since the first advance (nan before)."""
        if self._wall0 is None:
            return float("nan")
        elapsed = self.wall() - self._wall0
        return (self.t - self._sim0) / elapsed if elapsed > 0 else float("nan")
