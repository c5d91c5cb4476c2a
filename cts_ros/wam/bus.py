"""The CAN buses of the WAM stack: :func:`open_bus`, and the simulated WAM as a python-can backend. No ROS.

``can_interface: sim`` is :class:`SimBus`, registered with python-can as the interface ``sim`` (the
``can.interface`` entry point in setup.py: ``can.Bus(interface="sim", channel=..., sim=..., clock=...)``). It is one
``can.BusABC`` like socketcan or virtual: :meth:`SimBus.send` hands each frame, through the codec, to the
simulated pucks and safety module (:class:`cts_ros.wam.sim.SimWam`) at the bus clock's time, and
:meth:`SimBus.recv` returns the replies that are due by then. The driver drives it exactly as it drives a real
bus; the bus has no threads and copies no frames beyond the codec's.

Time on the simulated bus is the simulation's own (:class:`cts_ros.wam.simtime.SimClock`): it moves only when its
owner (the driver's loop: one control period per tick) advances it, so nothing the simulated arm does depends on
how fast or punctual the host is.
"""
from __future__ import annotations

import heapq
import itertools
from functools import partial
from typing import Any, Callable, Optional

import can

from . import protocol as pr

_heappush, _heappop = heapq.heappush, heapq.heappop

SIM_INTERFACE = "sim"
INTERFACES = ("socketcan", "virtual", SIM_INTERFACE)


class SimBus(can.BusABC):
    """A simulated WAM behind a python-can bus (interface ``sim``).

    A reply due later than ``clock() + timeout`` is not returned: in simulated time it has not arrived by the
    receiver's deadline. Waiting costs no wall time: ``recv`` never blocks.

    Args:
        channel: a name, for python-can's messages only.
        sim: the simulated arm, a :class:`~cts_ros.wam.sim.SimWam`.
        clock: the simulated time in seconds (e.g. ``SimClock.now``); None: the simulation's own ``t``.
        can_filters: python-can's receive filters.
        **kwargs: passed to ``can.BusABC``.

    Raises:
        ValueError: no ``sim``.
    """

    def __init__(self, channel: Any = "wam", sim=None, clock: Optional[Callable[[], float]] = None,
                 can_filters=None, **kwargs) -> None:
        if sim is None:
            raise ValueError("SimBus needs sim=SimWam(...): the simulated arm behind the bus")
        super().__init__(channel=channel, can_filters=can_filters, **kwargs)
        self.sim = sim
        self.clock: Callable[[], float] = clock if clock is not None else partial(getattr, sim, "t")
        self.channel_info = f"simulated WAM ({channel})"
        self._due: list[tuple[float, int, can.Message]] = []   # replies not yet received: (due, order, message)
        self._order = itertools.count()

    def send(self, msg: can.Message, timeout: Optional[float] = None) -> None:
        """The host's frame reaches every simulated device at the clock's time (the codec decodes it there).

        Args:
            msg: the host's frame.
            timeout: unused: the simulated bus never blocks.

        Raises:
            can.CanOperationError: the bus is shut down.
        """
        if self._is_shutdown:
            raise can.CanOperationError("the simulated bus is shut down")
        replies = self.sim.handle(pr.from_message(msg), self.clock(), msg.is_extended_id, msg.is_remote_frame)
        if replies:
            queue, order, to_message = self._due, self._order, pr.to_message   # seven replies a tick
            for due, frame in replies:
                _heappush(queue, (due, next(order), to_message(frame, due)))

    def deliver(self, msg: can.Message) -> None:
        """Fault injection: a frame the host receives now as if it came off the bus (e.g. an error frame).

        Args:
            msg: the frame; its timestamp is set to now.
        """
        msg.timestamp = self.clock()
        heapq.heappush(self._due, (msg.timestamp, next(self._order), msg))

    def recv(self, timeout: Optional[float] = None) -> Optional[can.Message]:
        """The earliest reply due by ``clock() + timeout``, else None at once.

        Args:
            timeout: simulated seconds from now; None: any queued reply, however late it is due.

        Returns:
            The reply (its ``timestamp`` the simulated time it was due), or None.
        """
        # _recv_internal's body, inline: eight calls a tick (the driver's collect loop)
        queue = self._due
        if not queue:
            return None
        if timeout is not None and queue[0][0] > self.clock() + timeout + 1e-12:
            return None
        return _heappop(queue)[2]

    def _recv_internal(self, timeout: Optional[float]) -> tuple[Optional[can.Message], bool]:
        if not self._due:
            return None, True
        due = self._due[0][0]
        if timeout is not None and due > self.clock() + timeout + 1e-12:
            return None, True
        _, _, msg = heapq.heappop(self._due)
        return msg, True

    def shutdown(self) -> None:
        """Drop the replies still queued and close the bus."""
        self._due.clear()
        super().shutdown()


def open_bus(interface: str, channel: str, **kw) -> can.BusABC:
    """A python-can bus for the driver or the fake. UDP multicast is refused: traffic must stay on this machine.

    Args:
        interface: ``socketcan`` (a real arm, vcan), ``virtual`` (in-process tests) or ``sim`` (a simulated WAM).
        channel: the CAN device (``can0``, ``vcan0``) or the virtual channel's name.
        **kw: passed to the bus; ``sim`` needs ``sim=`` and ``clock=`` (see :class:`SimBus`).

    Returns:
        The open bus.

    Raises:
        ValueError: another interface.
    """
    if interface not in INTERFACES:
        raise ValueError(f"unsupported CAN interface {interface!r}: use one of {', '.join(INTERFACES)}")
    if interface == "virtual":
        kw.setdefault("receive_own_messages", False)
    if interface == SIM_INTERFACE:
        return SimBus(channel, **kw)      # the same class the entry point names, also where it is not installed
    return can.Bus(interface=interface, channel=channel, **kw)
