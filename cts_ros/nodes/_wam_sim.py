"""The wam_driver node's simulated-arm side: the loop on simulated time (the simulation is the clock, published on
/clock; lockstep with the controller), the simulated pendant and the fault-injection services. A mixin of
:class:`cts_ros.nodes.wam_driver.WamDriverNode`: it uses the node's core, bus, clock and command subscription."""
from __future__ import annotations

import time

import rclpy
from rosgraph_msgs.msg import Clock

from ._waitset import give_back_to_executor, own_subscription, take_messages


class SimulatedTime:
    """The simulated arm's loop and services (only with ``can_interface: sim`` or ``sim_time``)."""

    def _sim_pendant(self, now: float) -> None:
        if self._activate_at is not None and now >= self._activate_at and self.sim is not None:
            self._activate_at = None
            ok = self.sim.activate()
            self.get_logger().info("simulated pendant: Shift+Activate" + ("" if ok else " refused (not idle)"))

    def _run_sim(self) -> None:
        """The simulation is the clock: each tick is stamped with the simulated time, then the clock moves one
        period on (waiting out the rest of it in wall time on a fast host) and is published on /clock. No
        real-time priority: the simulation must not take the CPU from the processes it simulates for."""
        core, clock = self.core, self.sim_clock
        period = core.cfg.period
        self._lockstep_on = True
        self._clock_msg = msg = Clock()
        n, w0, s0 = 0, time.monotonic(), clock.now()
        timeout = float(self.p("sim_lockstep_timeout"))
        lockstep = bool(self.p("sim_lockstep"))
        # lockstep: this loop waits for the commands and takes them itself (no executor hand-over per tick)
        self._cmd_waiter = own_subscription(self, self.cmd_sub) if lockstep else None
        seen = self.commands_received
        while not self._stop.is_set():
            self._run_calls()          # activate / deactivate, between two ticks
            now = clock.now()
            self._sim_pendant(now)
            self._tick_body(core, now)
            if lockstep:
                seen = self._lockstep(seen, timeout)
            self._set_time(clock.advance(period))
            msg.clock = self.get_clock().now().to_msg()
            try:
                self.clock_pub.publish(msg)
            except Exception:  # noqa: BLE001 - shutting down: the context went away under the loop
                if not rclpy.ok(context=self.context):
                    break
                raise
            n += 1
            if n % 500 == 0:
                w = time.monotonic()
                self.rate_measured = n / (w - w0)            # ticks per wall second
                self.rtf = (clock.now() - s0) / (w - w0)
                self.overruns = clock.behind    # ticks that ran more than a period behind real time
                self._check_tick_cost(core)
        if self._cmd_waiter is not None:
            give_back_to_executor(self, self.cmd_sub)   # the executor takes the commands again
            self._cmd_waiter = None

    def _lockstep(self, seen: int, timeout: float) -> int:
        """Simulated time waits for the controller: once commands are coming (one per tick of a controller on
        this /clock), the clock moves on only after the command that answers the last tick has arrived, so a
        slow host cannot make the arm run ahead of its commands. Up to ``timeout`` wall seconds, or until the
        controller's publisher is gone; a tick that gives up runs free until commands come again."""
        self._take_commands()
        if seen == 0 or self.commands_received == 0 or self.commands_received > seen:
            if self.commands_received > seen:
                self._lockstep_on = True
            return self.commands_received
        if not self._lockstep_on:
            return self.commands_received
        end = time.monotonic() + timeout
        last_say = time.monotonic()
        while self.commands_received == seen and not self._stop.is_set() and not self._calls:
            if self._wait_command(seen, 0.1):
                continue
            w = time.monotonic()
            if w >= end or self.cmd_sub.get_publisher_count() == 0:
                self.lockstep_timeouts += 1
                self._lockstep_on = False
                self.get_logger().warning("simulated time: no joint command (the controller stopped, or "
                                          f"{timeout:g} s of wall time passed): running on without it")
                break
            if w - last_say >= 0.5:
                last_say = w
                self.clock_pub.publish(self._clock_msg)   # /clock is best effort: say the time again
        return self.commands_received

    def _take_commands(self) -> None:
        """The commands waiting on the subscription, when this loop takes them itself (else the executor does)."""
        if self._cmd_waiter is not None:
            for msg, _ in take_messages(self.cmd_sub):
                self._on_command(msg)

    def _wait_command(self, seen: int, timeout: float) -> bool:
        """Wait up to ``timeout`` s for a command after the ``seen`` th; True when one came."""
        if self._cmd_waiter is not None:
            if self._cmd_waiter.wait(timeout):
                self._take_commands()
        else:
            with self._cmd_cv:
                self._cmd_cv.wait_for(lambda: self.commands_received > seen or self._stop.is_set() or self._calls,
                                      timeout)
        return self.commands_received > seen

    def _on_sim_silence(self, request, response):
        sim = self.sim
        if sim is None:
            response.success, response.message = False, "no simulation running (not configured)"
            return response
        # one assignment: the simulation reads the set per reply, in the control thread
        sim.faults.silent = set(sim.pucks) if request.data else set()
        response.success = True
        response.message = (f"simulation: pucks {sorted(sim.pucks)} silenced (fault injection)" if request.data
                            else "simulation: pucks answer again (a latched driver fault stays until "
                                 "deactivate/activate)")
        self.get_logger().warning(response.message)
        return response

    def _on_sim_estop(self, request, response):
        sim = self.sim
        if sim is None:
            response.success, response.message = False, "no simulation running (not configured)"
            return response
        with sim.lock:       # the loop thread drives the simulation through the bus
            sim.estop()
        response.success, response.message = True, "simulation: E-STOP pressed (fault injection)"
        self.get_logger().warning(response.message)
        return response
