"""``wam_driver``: drive a Barrett WAM over CAN (``ros2 run cts_ros wam_driver``). A lifecycle node.

A thin rclpy adapter over :class:`cts_ros.wam.driver.WamDriver`:

* configure: open the bus (``can_interface`` socketcan | virtual, ``can_channel``), find and wake pucks 1-7 and
  the safety module, read their firmware tables and constants. With ``simulate: true`` the pucks are simulated
  in-process (:mod:`cts_ros.wam.pucks`) on a python-can virtual bus, and the pendant is activated
  automatically ``sim_activate_delay`` s after activation unless ``sim_auto_activate`` is false.
* activate: a control thread at ``rate_hz`` publishes ``joint_states`` (wam_j1..wam_j7: position, velocity,
  effort) and tracks ``joint_commands`` (std_msgs/Float64MultiArray, 7 positions) with libbarrett's PID plus
  gravity compensation. ``listen_only: true`` only reads and publishes.
* ``~/hold`` (std_srvs/Trigger) holds the measured position, latched: ``joint_commands`` are ignored (a throttled
  warning "holding: command ignored", counted in diagnostics) until ``~/release`` (std_srvs/Trigger) or a
  deactivate/activate; after a release the next command must still be within ``max_joint_step`` of the held
  target. ``/diagnostics`` reports the bus, the safety module, each puck, the cycle time, missed replies and
  ``held``.
* simulation only (these services exist only with ``simulate: true``; fault injection for tests and demos, never on
  a real arm): ``~/sim/silence`` (std_srvs/SetBool) true: the seven simulated pucks stop answering (a pulled CAN
  cable, a puck without power), false: they answer again; ``~/sim/estop`` (std_srvs/Trigger): the simulated
  E-stop (pucks unpowered and silent, the safety module in E-STOP). The driver faults on the missing replies as
  it would on a real arm.
* deactivate: zero torque, pucks idle. A fault (missing replies, bus error, over-velocity, an exception in the
  loop) is latched until an explicit deactivate/activate. With ``listen_only`` an over-velocity reading (the idled
  arm moved fast by hand) is only a throttled warning, counted in diagnostics (``overspeed_warnings``).

The driver never activates the arm: only Shift+Activate on the pendant does. Parameters: config/wam.yaml.
"""
from __future__ import annotations

import os
import sys
import threading
import time
import traceback
from typing import Optional

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool, Trigger

from ._cli import help_requested, print_help
from ..wam import arm
from ..wam.driver import MAX_LATE_PERIODS, ConfigureError, DriverConfig, WamDriver

# node parameter -> default; per-joint lists are the driver's DriverConfig fields of the same name
_D = DriverConfig()
DEFAULTS = {
    "can_interface": "socketcan",
    "can_channel": "can0",
    "rate_hz": _D.rate_hz,
    "kp": list(_D.kp), "ki": list(_D.ki), "kd": list(_D.kd),
    "control_signal_limit": list(_D.control_signal_limit),
    "integrator_limit": list(_D.integrator_limit),
    "torque_limits": list(_D.torque_limits),
    "velocity_limits": list(_D.velocity_limits),
    "velocity_fault_factor": _D.velocity_fault_factor,
    "joint_lower": list(_D.joint_lower), "joint_upper": list(_D.joint_upper),
    "command_timeout": _D.command_timeout,
    "max_joint_step": _D.max_joint_step,
    "gravity_compensation": _D.gravity_compensation,
    "listen_only": _D.listen_only,
    "simulate": False,
    "sim_auto_activate": True,
    "sim_activate_delay": 0.5,
    "sim_heartbeat_timeout": 0.1,   # simulated safety module's heartbeat (§7.1); raise it on a loaded machine
    "autostart": True,
    "robot": "wam7",
    "n56": _D.n56,
    "max_missed_ticks": _D.max_missed_ticks,
    "reply_deadline": _D.reply_deadline,
    "wake_wait": _D.wake_wait,
    "reply_timeout": _D.reply_timeout,
    "fix_groups": _D.fix_groups,
    "define_home_if_unzeroed": _D.define_home_if_unzeroed,
    "diagnostics_rate": 2.0,
    "frame_id": "",
}
_CFG_KEYS = ("rate_hz", "kp", "ki", "kd", "control_signal_limit", "integrator_limit", "torque_limits",
             "velocity_limits", "velocity_fault_factor", "joint_lower", "joint_upper", "command_timeout",
             "max_joint_step", "gravity_compensation", "listen_only", "n56", "max_missed_ticks", "reply_deadline",
             "wake_wait", "reply_timeout", "fix_groups", "define_home_if_unzeroed")


def sim_max_catchup(rate_hz: float) -> float:
    """simulate: true: the most the in-process pucks integrate at once after a late tick: the span the driver's
    PID and reference advance by (MAX_LATE_PERIODS). Less, and on a slow host the reference outruns a frozen
    arm and the PID drives it faster than commanded; more, and a stalled loop lets the arm run on its last torque
    for longer than the driver accounts for."""
    return MAX_LATE_PERIODS / rate_hz


def _f(x):
    return tuple(float(v) for v in x) if isinstance(x, (list, tuple)) else x


class WamDriverNode(LifecycleNode):
    def __init__(self) -> None:
        super().__init__("wam_driver")
        dyn = ParameterDescriptor(dynamic_typing=True)
        for k, v in DEFAULTS.items():
            self.declare_parameter(k, v, dyn)
        self.core: Optional[WamDriver] = None
        self.bus = None
        self.sim_runner = None
        self._loop: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.overruns = 0
        self.rate_measured = 0.0
        self.js_published = 0
        self.loop_exceptions = 0
        self.fault_stamp: Optional[float] = None  # wall-clock s (as header stamps) when the loop saw the fault
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.js_pub = self.create_publisher(JointState, "joint_states", qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Float64MultiArray, "joint_commands", self._on_command, qos)
        self.create_service(Trigger, "~/hold", self._on_hold)
        self.create_service(Trigger, "~/release", self._on_release)
        if self.p("simulate"):
            # fault injection into the in-process simulation: simulate mode only (a real arm has no such service)
            self.create_service(SetBool, "~/sim/silence", self._on_sim_silence)
            self.create_service(Trigger, "~/sim/estop", self._on_sim_estop)
        self.create_timer(1.0 / max(0.1, float(self.get_parameter("diagnostics_rate").value)), self._publish_diag)
        self.names = list(arm.JOINT_NAMES)

    def p(self, name):
        return self.get_parameter(name).value

    # ------------------------------------------------------------------ lifecycle

    def on_configure(self, state: State) -> TransitionCallbackReturn:
        try:
            cfg = DriverConfig(**{k: _f(self.p(k)) for k in _CFG_KEYS})
            cfg.validate()      # one line naming the parameter; NaN/inf refused
            cfg.max_missed_ticks = int(cfg.max_missed_ticks)
        except (ValueError, TypeError) as e:
            self.get_logger().error(f"bad parameter: {e}")
            return TransitionCallbackReturn.FAILURE
        model = None
        if cfg.gravity_compensation or self.p("simulate"):
            from ..core.model import load_robot

            model = load_robot(str(self.p("robot"))).model
        try:
            self._open_bus(model)
            pump = self.sim_runner.pump if self.sim_runner is not None else None
            self.core = WamDriver(self.bus, cfg, model=model, after_send=pump)
            self.core.configure()
        except (ConfigureError, ValueError, OSError) as e:
            self.get_logger().error(f"configure failed: {e}")
            self._close_bus()
            return TransitionCallbackReturn.FAILURE
        except Exception as e:  # noqa: BLE001 - python-can raises its own CanError family
            self.get_logger().error(f"configure failed: {type(e).__name__}: {e}")
            self._close_bus()
            return TransitionCallbackReturn.FAILURE
        d = self.core.diagnostics()
        self.get_logger().info(
            f"WAM found: pucks VERS {[p['vers'] for p in d['pucks']]}, IPNM {[p['ipnm'] for p in d['pucks']]}, "
            f"safety {d['safety_mode']}, q = {np.round(self.core.q, 3).tolist()}")
        return TransitionCallbackReturn.SUCCESS

    def _open_bus(self, model) -> None:
        from ..wam.pucks import open_bus

        interface, channel = str(self.p("can_interface")), str(self.p("can_channel"))
        if self.p("simulate"):
            from ..wam.pucks import FakeWam, SafetySpec, SimWam

            # the embedded default where no CAN bus exists: same codec, an in-process virtual bus
            interface = "virtual"
            channel = f"wam_sim_{os.getpid()}_{channel}"
            # the pucks answer inside the driver's own sends (FakeWam.pump): no second thread, no GIL hand-over
            safety = SafetySpec(heartbeat_timeout=float(self.p("sim_heartbeat_timeout")))
            # when this machine stalls the loop, the simulated arm waits beyond the span the driver accounts for
            # (sim_max_catchup) instead of running on the last torque: host load must not look like arm motion
            self.sim_runner = FakeWam(open_bus(interface, channel), SimWam(model, safety=safety),
                                      max_catchup=sim_max_catchup(float(self.p("rate_hz"))))
            self.sim_runner.attach_clock()
        self.bus = open_bus(interface, channel)

    def _close_bus(self) -> None:
        if self.sim_runner is not None:
            self.sim_runner.stop()
            self.sim_runner.bus.shutdown()
            self.sim_runner = None
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:  # noqa: BLE001
                pass
            self.bus = None

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        self.core.start()
        self.fault_stamp = None
        self._stop.clear()
        self._loop = threading.Thread(target=self._run, name="wam_loop", daemon=True)
        self._loop.start()
        if self.sim_runner is not None and self.p("sim_auto_activate"):
            delay = float(self.p("sim_activate_delay"))
            t = threading.Timer(delay, self._sim_pendant_activate)
            t.daemon = True
            t.start()
        self.get_logger().info(f"control loop at {self.core.cfg.rate_hz:g} Hz"
                               + (" (listen only: no torque is ever sent)" if self.core.cfg.listen_only else ""))
        return super().on_activate(state)

    def _sim_pendant_activate(self) -> None:
        if self.sim_runner is not None and not self._stop.is_set():
            ok = self.sim_runner.sim.activate()
            self.get_logger().info("simulated pendant: Shift+Activate" + ("" if ok else " refused (not idle)"))

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._stop_loop()
        self.core.stop()
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self._stop_loop()
        self._close_bus()
        self.core = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        self._stop_loop()
        if self.core is not None:
            self.core.stop()
        self._close_bus()
        return TransitionCallbackReturn.SUCCESS

    def _stop_loop(self) -> None:
        self._stop.set()
        if self._loop is not None:
            self._loop.join(timeout=2.0)
            self._loop = None

    # ------------------------------------------------------------------ loop

    def _run(self) -> None:
        core = self.core
        period = core.cfg.period
        nxt = time.monotonic()
        n, t_start = 0, time.monotonic()
        was_fault = False
        crashed = False
        overspeed = core.overspeed_warnings
        while not self._stop.is_set():
            try:
                res = core.tick()   # stamped by the core when the position request goes out
                if res.fresh:
                    self._publish_js(res)
            except Exception as e:  # noqa: BLE001 - the loop must never die with the pucks on the last torque
                self.loop_exceptions += 1
                if not crashed:     # once per activation, with the traceback; the loop then runs on, faulted
                    crashed = True
                    self.get_logger().error(f"unexpected exception in the control loop:\n{traceback.format_exc()}")
                core.trip(f"loop exception: {type(e).__name__}: {e}")
            if core.overspeed_warnings != overspeed:    # listen_only: a warning, never a fault
                overspeed = core.overspeed_warnings
                self.get_logger().warning(f"listen_only: {core.last_overspeed} (no fault: no torque is sent; "
                                          f"{overspeed} such readings)", throttle_duration_sec=1.0)
            if core.fault and not was_fault:
                # every joint state published before this instant was measured before the fault; none follows
                self.fault_stamp = self.get_clock().now().nanoseconds * 1e-9
                self.get_logger().error(f"FAULT: {core.fault} (torque zeroed, pucks idled; deactivate/activate "
                                        f"to recover)")
                was_fault = True
            n += 1
            if n % 500 == 0:
                self.rate_measured = n / (time.monotonic() - t_start)
            nxt += period
            delay = nxt - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            elif delay < -period:     # fell more than a period behind: start again from now
                self.overruns += 1
                nxt = time.monotonic()

    def _publish_js(self, res) -> None:
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = str(self.p("frame_id"))
        msg.name = self.names
        msg.position = res.q.tolist()
        msg.velocity = res.v.tolist()
        msg.effort = res.effort.tolist()
        self.js_pub.publish(msg)
        self.js_published += 1

    # ------------------------------------------------------------------ interfaces

    def _on_command(self, msg: Float64MultiArray) -> None:
        if self.core is None or not self.core.running:
            self.get_logger().warning("joint command ignored: driver not active", throttle_duration_sec=2.0)
            return
        ok, why = self.core.set_command(list(msg.data))
        if ok:
            return
        if why.startswith("holding"):
            self.get_logger().warning("holding: command ignored (call ~/release to accept joint commands again)",
                                      throttle_duration_sec=2.0)
        else:
            self.get_logger().warning(f"joint command rejected: {why}", throttle_duration_sec=1.0)

    def _on_hold(self, request, response):
        if self.core is None:
            response.success, response.message = False, "not configured"
            return response
        msg = self.core.hold()
        response.success = msg.startswith("holding")
        response.message = msg
        if response.success:
            self.get_logger().info(f"~/hold: {msg}")
        return response

    def _on_release(self, request, response):
        if self.core is None:
            response.success, response.message = False, "not configured"
            return response
        response.success, response.message = self.core.release()
        if response.success:
            self.get_logger().info(f"~/release: {response.message}")
        return response

    def _on_sim_silence(self, request, response):
        sim = self.sim_runner.sim if self.sim_runner is not None else None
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
        sim = self.sim_runner.sim if self.sim_runner is not None else None
        if sim is None:
            response.success, response.message = False, "no simulation running (not configured)"
            return response
        sim.estop()
        response.success, response.message = True, "simulation: E-STOP pressed (fault injection)"
        self.get_logger().warning(response.message)
        return response

    def _publish_diag(self) -> None:
        self.diag_pub.publish(self.diagnostics_msg())

    def diagnostics_msg(self) -> DiagnosticArray:
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        if self.core is None:
            arr.status.append(DiagnosticStatus(level=DiagnosticStatus.STALE, name="wam_driver: driver",
                                               message="unconfigured", hardware_id="wam"))
            return arr
        d = self.core.diagnostics()
        level = DiagnosticStatus.ERROR if d["state"] == "FAULT" else (
            DiagnosticStatus.WARN if d["watchdog_hold"] or d["missed_replies"] else DiagnosticStatus.OK)

        def kv(dct):
            return [KeyValue(key=k, value=str(v)) for k, v in dct.items() if k != "pucks"]

        extra = {"rate_measured_hz": round(self.rate_measured, 1), "overruns": self.overruns,
                 "joint_states_published": self.js_published, "loop_exceptions": self.loop_exceptions,
                 "fault_stamp": "" if self.fault_stamp is None else f"{self.fault_stamp:.6f}"}
        arr.status.append(DiagnosticStatus(level=level, name="wam_driver: driver", hardware_id="wam",
                                           message=d["fault"] or d["state"], values=kv({**d, **extra})))
        bus_level = DiagnosticStatus.OK if d["bus"] == "ok" else DiagnosticStatus.ERROR
        arr.status.append(DiagnosticStatus(level=bus_level, name="wam_driver: CAN bus", hardware_id="wam",
                                           message=d["bus"], values=kv({"interface": self.p("can_interface"),
                                                                        "channel": self.p("can_channel"),
                                                                        "frames_sent": d["frames_sent"]})))
        s_level = {"ACTIVE": DiagnosticStatus.OK, "IDLE": DiagnosticStatus.WARN}.get(d["safety_mode"],
                                                                                       DiagnosticStatus.ERROR)
        arr.status.append(DiagnosticStatus(level=s_level, name="wam_driver: safety module", hardware_id="wam",
                                           message=d["safety_mode"], values=kv({"zero": d["safety_zero"],
                                                                                "arm_active": d["arm_active"]})))
        for p in d["pucks"]:
            lv = DiagnosticStatus.OK if p["missed_now"] == 0 else DiagnosticStatus.WARN
            arr.status.append(DiagnosticStatus(level=lv, name=f"wam_driver: puck {p['id']}", hardware_id="wam",
                                               message=f"missed {p['missed_total']}", values=kv(p)))
        return arr


def main(argv: list[str] | None = None) -> int:
    if help_requested(argv):
        return print_help("wam_driver", __doc__, "config/wam.yaml")
    # the control thread, the executor and (with simulate) the simulated pucks share the GIL: hand it over
    # quickly so that position replies are not held up for the default 5 ms
    sys.setswitchinterval(0.0005)
    rclpy.init(args=sys.argv if argv is None else argv)
    node = WamDriverNode()
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    code = 0
    try:
        if node.p("autostart"):
            if node.trigger_configure() != TransitionCallbackReturn.SUCCESS:
                print("wam_driver: configure failed (see the log above)", file=sys.stderr, flush=True)
                code = 1
            elif node.trigger_activate() != TransitionCallbackReturn.SUCCESS:
                print("wam_driver: activate failed", file=sys.stderr, flush=True)
                code = 1
        if code == 0:
            executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            node._stop_loop()
            if node.core is not None:
                node.core.stop()
            node._close_bus()
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
