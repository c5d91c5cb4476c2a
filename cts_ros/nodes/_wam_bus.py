"""The wam_driver node's bus and clock: open the CAN bus (or the simulated arm behind ``can_interface: sim``) and,
with a simulated arm, make the simulation the node's clock. A mixin of
:class:`cts_ros.nodes.wam_driver.WamDriverNode`."""
from __future__ import annotations

import time

from rclpy.time import Time

from ..wam.bus import SIM_INTERFACE, open_bus
from ..wam.simtime import SimClock


class DriverBus:
    """Opening and closing the driver's bus (a mixin: it uses the node's parameters, ``sim``, ``sim_clock``)."""

    def _open_bus(self, model) -> dict:
        """Open the bus; returns the driver core's time keywords (clock, sleep, reply_wall_wait)."""
        interface, channel = str(self.p("can_interface")), str(self.p("can_channel"))
        if self.simulated():
            from ..wam.sim import SafetySpec, SimWam

            # the simulation is the clock: it starts at 0 and moves only with this node (start-up waits, ticks)
            self.sim_clock = SimClock(real_time=bool(self.p("sim_real_time")))
            safety = SafetySpec(heartbeat_timeout=float(self.p("sim_heartbeat_timeout")))
            self.sim = SimWam(model, safety=safety, t0=self.sim_clock.now())
            self._use_sim_clock()
            self.bus = open_bus(SIM_INTERFACE, channel, sim=self.sim, clock=self.sim_clock.now)
            return {"clock": self.sim_clock.now, "sleep": self.sim_clock.sleep}
        if self.p("sim_time"):
            # the arm is simulated by fake_wam on this bus, its clock moved on by each of our position requests;
            # never on a real arm (a real arm's physics run on the wall clock)
            if interface != "socketcan" or not channel.startswith("vcan"):
                raise ValueError(f"sim_time: true needs a simulated arm (can_interface: sim, or fake_wam on a vcan "
                                 f"channel), not {interface}:{channel}")
            self.sim_clock = clock = SimClock(real_time=bool(self.p("sim_real_time")))
            self._use_sim_clock()

            def sleep(dt: float) -> None:      # start-up waits: the fake's clock follows the wall clock then
                time.sleep(dt)
                clock.sleep(dt)
            self.bus = open_bus(interface, channel)
            return {"clock": clock.now, "sleep": sleep, "reply_wall_wait": float(self.p("sim_reply_wall_wait"))}
        self.bus = open_bus(interface, channel)
        return {}

    def _use_sim_clock(self) -> None:
        """This node's own clock is the simulation's: stamps, timers and throttled logs run on it (as they would
        with use_sim_time, without subscribing to the /clock this node publishes)."""
        c = self.get_clock()
        c._set_ros_time_is_active(True)   # rclpy's TimeSource does the same for use_sim_time
        self._set_time(self.sim_clock.now())

    def _set_time(self, t: float) -> None:
        self.get_clock().set_ros_time_override(Time(nanoseconds=int(round(t * 1e9))))

    def _close_bus(self) -> None:
        self.sim = None
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:  # noqa: BLE001
                pass
            self.bus = None
