"""Wait for messages on a few subscriptions from a thread of the node's own, without an executor.

rclpy's executor costs a few hundred microseconds of Python per message (wait set, task, coroutine) and a thread
hand-over to whoever waits for it. On simulated time the stack runs in lockstep (the driver's clock waits for the
controller's command, the controller's loop waits for the clock), so every such hand-over is on the critical path
of every tick. :class:`MessageWaiter` waits on an rcl wait set itself, as the executor does inside, and the
caller takes the messages (``take_messages``). The subscriptions must be kept out of the executor
(``take_from_executor``); rclpy has no public API for either, so both fall back (``available`` False) where the
internals are not there.
"""
from __future__ import annotations

from contextlib import ExitStack

try:  # rclpy's own binding, as rclpy.executors uses it
    from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
except ImportError:  # pragma: no cover - another rclpy layout
    _rclpy = None


class MessageWaiter:
    """Block until one of ``subs`` has a message (or ``timeout`` s pass); returns the subscriptions ready."""

    def __init__(self, context, subs: list) -> None:
        self.context = context
        self.subs = list(subs)
        self.available = _rclpy is not None and hasattr(_rclpy, "WaitSet")
        self._ws = None

    def wait(self, timeout: float) -> list:
        if not self.available:
            return []
        with ExitStack() as stack:
            stack.enter_context(self.context.handle)
            for s in self.subs:
                stack.enter_context(s.handle)
            if self._ws is None:
                self._ws = _rclpy.WaitSet(len(self.subs), 0, 0, 0, 0, 0, self.context.handle)
            ws = self._ws
            ws.clear_entities()
            for s in self.subs:
                ws.add_subscription(s.handle)
            ws.wait(int(max(0.0, timeout) * 1e9))
            ready = set(ws.get_ready_entities("subscription"))
        return [s for s in self.subs if s.handle.pointer in ready]


def take_from_executor(node, sub) -> bool:
    """Keep subscription ``sub`` of ``node`` out of every executor's wait set: a thread of the node's own then
    takes its messages (``take_messages``). rclpy's executor costs a few hundred microseconds of Python per
    message (wait set, task, coroutine), all of it holding the GIL: at 500 Hz of joint states it was the control
    loop's main competitor for the GIL, just when a deadline came (measured: 31 % of a CPU for the executor
    thread; 2 % once the loop took the states itself). rclpy has no public API for this: the node's subscription
    list (what executors wait on) is rclpy's own attribute; where it is not there, nothing changes (False) and
    the executor delivers to the callback as usual. ``give_back_to_executor`` before destroying the node."""
    subs = getattr(node, "_subscriptions", None)
    if not isinstance(subs, list) or sub not in subs or not callable(getattr(sub.handle, "take_message", None)):
        return False
    subs.remove(sub)
    # its QoS event handlers too: the middleware wakes a wait set that holds any of them at every message of the
    # subscription (rmw_fastrtps shares one listener), and each empty wake-up is another round of the executor's
    # Python (measured: the executor thread then took a whole CPU)
    for handler in sub.event_handlers:
        node.remove_waitable(handler)
    return True


def give_back_to_executor(node, sub) -> None:
    """Undo ``take_from_executor`` (so that destroying the node destroys the subscription, as usual)."""
    if sub not in node._subscriptions:
        node._subscriptions.append(sub)
        for handler in sub.event_handlers:
            node.add_waitable(handler)


def take_messages(sub) -> list:
    """Every message waiting on ``sub``, oldest first, as (message, message info) pairs; [] when shutting down."""
    out = []
    h = sub.handle
    while True:
        try:
            with h:
                got = h.take_message(sub.msg_type, False)
        except Exception:  # noqa: BLE001 - shutting down (the handle is destroyed)
            return out
        if got is None:
            return out
        out.append(got)


def own_subscription(node, sub) -> "MessageWaiter | None":
    """Take ``sub`` out of the executor and return a waiter on it for a thread of the node's own; None (the
    executor keeps it) where rclpy's internals for either are not there. ``give_back_to_executor`` when done."""
    if not take_from_executor(node, sub):
        return None
    waiter = MessageWaiter(node.context, [sub])
    if not waiter.available:
        give_back_to_executor(node, sub)
        return None
    return waiter

