"""Executor tricks of the nodes that run a loop thread of their own beside rclpy's executor.

rclpy has no public API for some of them (the node's parameter overrides, the time source's /clock
subscription); each falls back to rclpy's ordinary behaviour where its internals are not there.
"""
from __future__ import annotations

import gc
from typing import Any, Callable

import rclpy
from rclpy.executors import ExternalShutdownException

from ._waitset import MessageWaiter, own_subscription

# overrides rclpy or the launch system passes to every node: not parameters of ours
IGNORED_OVERRIDES = ("use_sim_time", "qos_overrides", "start_type_description_service")


def unknown_overrides(node: Any, known: list[str]) -> list[str]:
    """The parameter overrides given to ``node`` (``--ros-args -p``, a params file) that are not in ``known``
    (nor rclpy's own), sorted: a typo in a parameter name is an error, not a silent default."""
    overrides = set(getattr(node, "_parameter_overrides", {}) or {})
    return sorted(n for n in overrides - set(known) if not n.startswith(IGNORED_OVERRIDES))


def own_clock(node: Any) -> tuple[MessageWaiter, Any, Callable[[Any], None]] | None:
    """Take the node's /clock subscription (its time source's, with use_sim_time) out of the executor: a loop
    thread waits on the returned waiter and feeds each message it takes to the node's clock itself (``feed``).
    In lockstep every tick waits for /clock, so the executor's hand-over would be in every tick's time.
    Returns (waiter, subscription, feed), or None (rclpy's internals are not there: the executor keeps it).
    ``give_back_to_executor(node, subscription)`` before destroying the node."""
    ts = getattr(node, "_time_source", None)
    sub = getattr(ts, "_clock_sub", None)
    waiter = own_subscription(node, sub) if sub is not None else None
    if waiter is None:
        return None
    return waiter, sub, ts.clock_callback


def freeze_startup_objects() -> None:
    """Everything allocated at start-up (models, messages, modules: ~40k objects) is permanent: a full garbage
    collection would otherwise walk it all, hundreds of ms holding the GIL, while a loop runs."""
    gc.collect()
    gc.freeze()


def spin_until_shutdown(executor: Any, node: Any) -> None:
    """Spin ``executor`` until the context shuts down or Ctrl-C. ``spin_once`` in a loop of our own: an
    exception out of rclpy (seen once under heavy load: a message that failed to convert in take_message) is
    logged (throttled) and does not end the node."""
    try:
        while rclpy.ok(context=node.context):
            try:
                executor.spin_once(timeout_sec=0.1)
            except (KeyboardInterrupt, ExternalShutdownException):
                break
            except Exception as exc:  # noqa: BLE001
                if not rclpy.ok(context=node.context):
                    break
                node.get_logger().error(f"executor: {type(exc).__name__}: {exc}", throttle_duration_sec=1.0)
    except KeyboardInterrupt:
        pass
