"""The simulated WAM on a python-can bus: :class:`FakeWam` runs a :class:`~cts_ros.wam.sim.wam.SimWam` over any
``can.BusABC`` (``virtual`` in tests, ``socketcan`` on vcan0, the ``fake_wam`` node). No ROS.

§ numbers refer to the WAM CAN fact sheet (barrett-wam-can.md).
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Optional

from .. import protocol as pr
from .wam import SimWam

log = logging.getLogger(__name__)


class FakeWam:
    """Runs a :class:`SimWam` over a python-can bus (``virtual`` in tests, ``socketcan`` on vcan0).

    Stepped use (deterministic): call :meth:`poll` with the simulated time. Threaded use: :meth:`start`. Its
    clock is either the wall clock (mapped onto the simulation's) or, with ``tick_period``, the host's position
    requests: each one advances the simulation by exactly one control period, so a host that is slow, or a
    reply late in wall time, changes nothing the arm does (the driver then runs on the same simulated time,
    ``wam_driver`` ``sim_time``). Before the first position request (start-up) the clock follows the wall clock, so
    pucks boot; so it does again once no request has come for ``free_after`` wall seconds (a stopped host: the
    heartbeat then lapses). That is long, because a live host in lockstep may wait that long for its controller
    (a slow host planning a move) and its simulated time must stand still meanwhile.
    (The in-process simulation is not this class: it is the bus backend ``sim``, :mod:`cts_ros.wam.bus`.)

    Args:
        bus: the python-can bus the host is on.
        sim: the simulated arm.
        max_catchup: wall-clock threaded use: never integrate more than this backlog [s] at once.
        clock: the wall clock that threaded use maps onto simulation time.
        tick_period: the host's position requests are the clock, one period each; None: the wall clock.
        free_after: tick clock: wall seconds without a request after which the clock follows the wall clock.

    Raises:
        ValueError: ``tick_period`` not > 0.
    """

    def __init__(self, bus, sim: SimWam, max_catchup: float = 0.05, clock: Callable[[], float] = time.monotonic,
                 tick_period: Optional[float] = None, free_after: float = 60.0):
        self.bus = bus
        self.clock = clock               # the wall clock that threaded use maps onto simulation time
        self.max_catchup = max_catchup   # wall-clock threaded use: never integrate more than this backlog at once
        self.sim = sim
        sim.params.bit_rate = 0.0        # the frames go over a real bus, which takes its own time
        if tick_period is not None and not tick_period > 0:
            raise ValueError(f"tick_period must be > 0, got {tick_period}")
        self.tick_period = tick_period
        self.free_after = free_after
        self._pending: list[tuple[float, pr.Frame]] = []
        self._thread: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self.sent = 0
        self._clock_base: Optional[tuple[float, float]] = None
        self._wall_mark: Optional[float] = None       # tick clock: the wall time the simulated clock last moved at
        self._last_request_wall: Optional[float] = None

    def poll(self, now: float, timeout: float = 0.0, advance_first: bool = True) -> int:
        """Take every frame waiting on the bus (waiting up to ``timeout`` for the first), handle it, send the
        replies that are due, and integrate the arm to ``now``.

        Args:
            now: the simulation time [s].
            timeout: wall seconds to wait for the first frame.
            advance_first: (stepped use) integrate to ``now`` before answering, so replies show the arm at
                ``now``. The thread answers first and integrates afterwards, as a puck samples its encoder at once;
                a slow host then delays the dynamics, not the replies.

        Returns:
            The number of frames taken.
        """
        n = 0
        if advance_first:
            self.sim.advance_to(now)
        msg = self.bus.recv(timeout=timeout) if timeout > 0 else self.bus.recv(timeout=0.0)
        while msg is not None:
            if not msg.is_error_frame:
                t = now if advance_first else None
                self._pending.extend(self.sim.handle(pr.from_message(msg), t, is_extended=msg.is_extended_id,
                                                     is_remote=msg.is_remote_frame))
            n += 1
            msg = self.bus.recv(timeout=0.0)
        self.flush(now)
        if not advance_first:
            self.sim.advance_to(now)
        return n

    def flush(self, now: float) -> None:
        """Send the replies due by ``now`` (simulation time); a failed send is logged, never raised."""
        if not self._pending:
            return
        self._pending.sort(key=lambda x: x[0])
        while self._pending and self._pending[0][0] <= now + 1e-9:
            _, fr = self._pending.pop(0)
            try:
                self.bus.send(pr.to_message(fr))
                self.sent += 1
            except Exception as e:  # noqa: BLE001 - a full queue must not kill the fake
                log.warning("fake_wam send failed: %s", e)

    # ------------------------------------------------------------------ the host's ticks as the clock

    def poll_ticks(self, timeout: float = 0.0) -> int:
        """Tick-clock use (``tick_period``): take the frames waiting on the bus, each at the simulated time it
        arrives at (a position request first moves the clock one period on), answer at once.

        Args:
            timeout: wall seconds to wait for the first frame.

        Returns:
            The number of frames taken.
        """
        n = 0
        msg = self.bus.recv(timeout=timeout)
        while True:
            wall = self.clock()
            self._follow_wall(wall)
            if msg is None:
                break
            if not msg.is_error_frame:
                frame = pr.from_message(msg)
                if self._is_position_request(frame, msg):
                    if self._last_request_wall is not None and wall - self._last_request_wall <= self.free_after:
                        self.sim.advance_to(self.sim.t + self.tick_period)
                    self._last_request_wall = wall
                self._pending.extend(self.sim.handle(frame, self.sim.t, is_extended=msg.is_extended_id,
                                                     is_remote=msg.is_remote_frame))
                self.flush(self.sim.t)
            n += 1
            msg = self.bus.recv(timeout=0.0)
        self.flush(self.sim.t)
        return n

    def _follow_wall(self, wall: float) -> None:
        """No host loop (no position request for free_after wall seconds): the clock follows the wall clock."""
        mark, self._wall_mark = self._wall_mark, wall
        if mark is None:
            return
        if self._last_request_wall is None or wall - self._last_request_wall > self.free_after:
            self.sim.advance_to(self.sim.t + max(0.0, min(wall - mark, self.max_catchup)))

    def _is_position_request(self, frame: pr.Frame, msg) -> bool:
        if len(frame.data) != 1 or msg.is_extended_id or msg.is_remote_frame:
            return False
        try:
            cid = pr.parse_id(frame.arbitration_id)
        except pr.ProtocolError:
            return False
        with self.sim.lock:
            return self.sim._is_p_get(frame, cid)

    # ------------------------------------------------------------------ threaded

    def now(self) -> float:
        """Returns the simulation time [s] (mapped from the wall clock in wall-clock threaded use)."""
        base = self._clock_base
        if base is None or self.tick_period is not None:
            return self.sim.t
        return base[1] + (self.clock() - base[0])

    def start(self, idle_wait: float = 0.0005) -> None:
        """Run in a daemon thread of its own (no-op when it runs already).

        Args:
            idle_wait: wall seconds the thread waits for a frame before it looks at its clock again.
        """
        if self._thread is not None:
            return
        self._stop.clear()
        self._clock_base = (self.clock(), self.sim.t)
        target = self._run_ticks if self.tick_period is not None else self._run
        self._thread = threading.Thread(target=target, args=(idle_wait,), name="fake_wam", daemon=True)
        self._thread.start()

    def _run(self, idle_wait: float) -> None:
        while not self._stop.is_set():
            wait = idle_wait
            if self._pending:
                wait = max(0.0, min(wait, self._pending[0][0] - self.now()))
            try:
                now = self.now()
                if now - self.sim.t > self.max_catchup:
                    self.sim.skip_to(now - self.max_catchup)
                self.poll(now, timeout=wait, advance_first=False)
            except Exception:  # noqa: BLE001
                if self._stop.is_set():
                    break
                log.exception("fake_wam loop error")
                time.sleep(0.01)

    def _run_ticks(self, idle_wait: float) -> None:
        # frames wait in the socket; the loop blocks on them (idle_wait bounds the wait so the wall-following
        # clock and the stop flag are looked at)
        while not self._stop.is_set():
            try:
                self.poll_ticks(timeout=max(idle_wait, 0.01))
            except Exception:  # noqa: BLE001
                if self._stop.is_set():
                    break
                log.exception("fake_wam loop error")
                time.sleep(0.01)

    def stop(self) -> None:
        """Stop the thread (waits up to 2 s for it)."""
        if self._thread is None:
            return
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._thread = None
        self._clock_base = None

    def __enter__(self) -> "FakeWam":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
