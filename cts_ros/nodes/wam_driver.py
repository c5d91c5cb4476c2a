"""``wam_driver``: drive a Barrett WAM over CAN (``ros2 run cts_ros wam_driver``). A lifecycle node.

A thin rclpy adapter over :class:`cts_ros.wam.driver.WamDriver`:

* configure: open the bus (``can_interface`` socketcan | virtual | sim, ``can_channel``), find and wake pucks 1-7
  and the safety module, read their firmware tables and constants. ``can_interface: sim`` (or ``simulate: true``)
  is the simulated WAM as a python-can bus backend (:mod:`cts_ros.wam.bus`); the pendant is then activated
  automatically ``sim_activate_delay`` s (simulated) after activation unless ``sim_auto_activate`` is false.
* simulated time: with a simulated arm (``can_interface: sim``, or ``sim_time: true`` with ``fake_wam`` on a vcan
  bus) the simulation is the clock. Each tick advances it by exactly one period, it is published on ``/clock``
  (rosgraph_msgs/Clock), every stamp and timeout of this node is in it, and the loop never runs ahead of real
  time (on a slow host it runs behind: ``real_time_factor`` in diagnostics). The loop then runs with normal
  scheduling. With ``sim_lockstep`` (the full stack: a controller ticking on this /clock, one command per tick)
  the clock moves on only once the command answering the last tick has arrived, so a slow host cannot make the
  arm run ahead of its controller. A real arm keeps the wall clock.
* activate: a control thread at ``rate_hz`` publishes ``joint_states`` (wam_j1..wam_j7: position, velocity,
  effort) and tracks ``joint_commands`` (std_msgs/Float64MultiArray, 7 positions) with libbarrett's PID plus
  gravity compensation. ``listen_only: true`` only reads and publishes.
* ``~/hold`` (std_srvs/Trigger) holds the measured position, latched: ``joint_commands`` are ignored (a throttled
  warning "holding: command ignored", counted in diagnostics) until ``~/release`` (std_srvs/Trigger) or a
  deactivate/activate; after a release the next command must still be within ``max_joint_step`` of the held
  target. ``/diagnostics`` reports the bus, the safety module, each puck, the cycle time, missed replies and
  ``held``.
* simulation only (these services exist only with ``can_interface: sim``; fault injection for tests and demos, never on
  a real arm): ``~/sim/silence`` (std_srvs/SetBool) true: the seven simulated pucks stop answering (a pulled CAN
  cable, a puck without power), false: they answer again; ``~/sim/estop`` (std_srvs/Trigger): the simulated
  E-stop (pucks unpowered and silent, the safety module in E-STOP). The driver faults on the missing replies as
  it would on a real arm.
* ``~/pose`` (geometry_msgs/PoseStamped, ``pose_rate`` Hz): the tool pose in libbarrett's base ``wam_shoulder``, as
  wam_node's ``pose`` topic (:mod:`._wam_pose`).
* the loop runs from configure to cleanup: its position requests are the safety module's heartbeat, as libbarrett
  polls them from the arm's creation, so they go on while inactive and after a fault (no torque then; pucks found
  in TORQUE are idled).
* deactivate: zero torque, pucks idle. A fault (missing replies, bus error, over-velocity, an exception in the
  loop) is latched until an explicit deactivate/activate. With ``listen_only`` an over-velocity reading (the idled
  arm moved fast by hand) is only a throttled warning, counted in diagnostics (``overspeed_warnings``).

The driver never activates the arm: only Shift+Activate on the pendant does. Parameters: config/wam.yaml.
"""
from __future__ import annotations

import math
import sys
import threading
import time
import traceback
from typing import Optional

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.lifecycle import LifecycleNode, State, TransitionCallbackReturn
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import SetBool, Trigger

from .. import names
from ..errors import ConfigureError
from ..rt import DeadlineLoop, set_fifo
from ..wam import arm
from ..wam.bus import SIM_INTERFACE
from ..wam.config import GAINS_AND_LIMITS, NODE_PARAM_INFO, DriverConfig, driver_config
from ..wam.driver import WamDriver
from ..wam.gravity import read_gravitycal
from ..wam.simtime import SimClock
from ._cli import help_requested, print_help
from ._params import DriverParams, describe
from ._wam_bus import DriverBus
from ._wam_diag import DriverDiagnosticsMsg
from ._wam_pose import ToolPose
from ._wam_sim import SimulatedTime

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
    "simulate": False,              # the same as can_interface: sim
    "sim_time": False,              # the arm is simulated (fake_wam on vcan): its ticks are the clock, on /clock
    "sim_real_time": True,          # simulated time never runs ahead of real time (false: as fast as it can)
    "sim_reply_wall_wait": 10.0,    # sim_time on a CAN bus: wall s a tick waits for replies due in simulated time
                                    # (an emulated VM can hold a process up for over a second)
    "sim_lockstep": False,          # simulated time: each tick waits for the command to the tick before (a
                                    # controller on this /clock: the full stack), up to sim_lockstep_timeout wall s
    "sim_lockstep_timeout": 60.0,   # a controller busy in one tick (planning its approach on a slow host) keeps it
    "loop_priority": 0,             # wall clock (a real arm): SCHED_FIFO priority of the control loop thread
                                    # (1-99, needs CAP_SYS_NICE, else a warning; 0: normal). Simulated time: ignored
    "sim_auto_activate": True,
    "sim_activate_delay": 0.5,
    "sim_heartbeat_timeout": 0.1,   # simulated safety module's heartbeat (§7.1), in simulated time
    "autostart": True,
    "robot": "wam7",
    "n56": _D.n56,
    "max_missed_ticks": _D.max_missed_ticks,
    "reply_deadline": _D.reply_deadline,
    "reply_margin": _D.reply_margin,
    "safety_reset_on_connect": _D.safety_reset_on_connect,
    "gravitycal_file": "",          # libbarrett's gravitycal.conf: its mus instead of the URDF's inertias
    "pose_rate": 50.0,              # Hz of ~/pose (the tool pose, as wam_node's pose); 0: none
    "pose_frame": "wam_shoulder",   # libbarrett's base (DH frame 0), as wam_node's pose
    "tool_frame": "wam_tool",
    "wake_wait": _D.wake_wait,
    "reply_timeout": _D.reply_timeout,
    "fix_groups": _D.fix_groups,
    "define_home_if_unzeroed": _D.define_home_if_unzeroed,
    "diagnostics_rate": 2.0,
    "frame_id": "",
}


class WamDriverNode(DriverBus, SimulatedTime, ToolPose, DriverDiagnosticsMsg, DriverParams, LifecycleNode):
    def __init__(self) -> None:
        super().__init__("wam_driver")
        dyn = ParameterDescriptor(dynamic_typing=True)
        for k, v in DEFAULTS.items():
            self.declare_parameter(k, v, dyn)
        describe(self, NODE_PARAM_INFO)
        self._configured: dict = {}  # the gains and limits the core was configured with
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.core: Optional[WamDriver] = None
        self.bus = None
        self.sim = None                      # the simulated arm (SimWam) behind can_interface: sim
        self.sim_clock: Optional[SimClock] = None
        self._activate_at: Optional[float] = None   # simulated pendant: Shift+Activate at this simulated time
        self._loop: Optional[threading.Thread] = None
        self._stop = threading.Event()
        self.overruns = 0
        self.rate_measured = 0.0
        self.rtf = math.nan               # simulated seconds per wall second (sim time only)
        self.js_published = 0
        self.commands_received = 0
        self._cmd_cv = threading.Condition()
        self.lockstep_timeouts = 0      # simulated time: ticks that gave up waiting for the command
        self.loop_exceptions = 0
        self.fault_stamp: Optional[float] = None  # s, on the clock of the header stamps, when the loop saw the fault
        self.tick_cost_warned = False
        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # /clock as rclcpp's ClockQoS: only the latest time matters
        self.clock_pub = self.create_publisher(Clock, names.CLOCK,
                                               QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        self.js_pub = self.create_publisher(JointState, names.JOINT_STATES, qos)
        self.diag_pub = self.create_publisher(DiagnosticArray, names.DIAGNOSTICS, 10)
        self.cmd_sub = self.create_subscription(Float64MultiArray, names.JOINT_COMMANDS, self._on_command, qos)
        self.create_service(Trigger, "~/hold", self._on_hold)
        self.create_service(Trigger, "~/release", self._on_release)
        if self.simulated():
            # fault injection into the in-process simulation: simulate mode only (a real arm has no such service)
            self.create_service(SetBool, "~/sim/silence", self._on_sim_silence)
            self.create_service(Trigger, "~/sim/estop", self._on_sim_estop)
        self._init_pose()
        self.create_timer(1.0 / max(0.1, float(self.get_parameter("diagnostics_rate").value)), self._publish_diag)
        self.names = list(arm.JOINT_NAMES)

    def p(self, name):
        return self.get_parameter(name).value

    def simulated(self) -> bool:
        """The arm is simulated in this process (can_interface: sim)."""
        return bool(self.p("simulate")) or str(self.p("can_interface")) == SIM_INTERFACE

    def _stamp(self):
        """Now, as a message stamp, on this node's clock (simulated time when the simulation is the clock)."""
        return self.get_clock().now().to_msg()

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9
    # ------------------------------------------------------------------ lifecycle

    def on_configure(self, state: State) -> TransitionCallbackReturn:
        try:
            values = {k: self.p(k) for k in DEFAULTS}
            if str(self.p("gravitycal_file")):
                values["gravity_mus"] = read_gravitycal(str(self.p("gravitycal_file")))
            cfg = driver_config(values)  # one line naming the parameter; NaN/inf refused
        except (ValueError, TypeError) as e:
            self.get_logger().error(f"bad parameter: {e}")
            return TransitionCallbackReturn.FAILURE
        from ..core.model import load_robot

        try:  # with gravity_compensation off too, so that it can be switched on live
            model = load_robot(str(self.p("robot"))).model
        except (ValueError, OSError, RuntimeError) as e:
            if cfg.gravity_compensation or self.simulated():
                raise
            model = None
            self.get_logger().warning(f"no gravity model (robot: {e}): gravity_compensation stays off")
        try:
            kw = self._open_bus(model)
            self.core = WamDriver(self.bus, cfg, model=model, **kw)
            self.core.configure()
        except (ConfigureError, ValueError, OSError) as e:
            self.get_logger().error(f"configure failed: {e}")
            self._close_bus()
            return TransitionCallbackReturn.FAILURE
        except Exception as e:  # noqa: BLE001 - python-can raises its own CanError family
            self.get_logger().error(f"configure failed: {type(e).__name__}: {e}")
            self._close_bus()
            return TransitionCallbackReturn.FAILURE
        self._configured = {k: self.p(k) for k in GAINS_AND_LIMITS}
        why = self._setup_pose(model, cfg.rate_hz)
        if why:
            self.get_logger().warning(f"~/pose not published: {why}")
        d = self.core.diagnostics()
        self.get_logger().info(
            f"WAM found: pucks VERS {[p['vers'] for p in d['pucks']]}, IPNM {[p['ipnm'] for p in d['pucks']]}, "
            f"safety {d['safety_mode']}, q = {np.round(self.core.q, 3).tolist()}, reply deadline "
            f"{d['reply_deadline_us']:.0f} us ({d['reply_deadline_from']}), gravity {d['gravity_model']}")
        # the loop runs from here on: its position requests are the safety module's heartbeat (§7.1), as
        # libbarrett's loop runs from the arm's creation; torques only once active
        self._start_loop()
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        if self._pending():
            self.get_logger().warning(f"{', '.join(self._pending())} set since configure: not in use until the "
                                      f"next configure (cleanup, configure)")
        self.fault_stamp = None
        self._activate_at = None

        def start() -> None:           # in the loop thread, between two ticks
            self.core.start()
            self._crashed, self._was_fault, self._overspeed = False, False, self.core.overspeed_warnings
        self._in_loop(start)
        if self.sim is not None and self.p("sim_auto_activate"):
            # the person at the arm presses Shift+Activate this long (simulated) after the driver is active
            self._activate_at = self.sim_clock.now() + float(self.p("sim_activate_delay"))
        self.get_logger().info(f"control loop at {self.core.cfg.rate_hz:g} Hz"
                               + (" (listen only: no torque is ever sent)" if self.core.cfg.listen_only else "")
                               + (" on simulated time (published on /clock)" if self.sim_clock is not None else ""))
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._in_loop(self.core.stop)    # torques zeroed, pucks idle; the position requests (heartbeat) go on
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self._stop_loop()
        self._close_bus()
        self.core = None
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        self.release()
        return TransitionCallbackReturn.SUCCESS

    def release(self) -> None:
        """The end of the node's use of the arm: the loop stopped (its tick ended), torques zeroed and the pucks
        idled, the bus closed. Lifecycle shutdown, main()'s exit and an in-process owner (tests) all end this way."""
        self._stop_loop()
        if self.core is not None:
            self.core.stop()
        self._close_bus()

    def _start_loop(self) -> None:
        """The loop thread, from configure to cleanup (inactive: positions only, no torque, no joint states)."""
        self._stop.clear()
        self._calls: list = []
        self._crashed, self._was_fault, self._overspeed = False, False, self.core.overspeed_warnings
        target = self._run if self.sim_clock is None else self._run_sim
        self._loop = threading.Thread(target=target, name="wam_loop", daemon=True)
        self._loop.start()

    def _in_loop(self, fn) -> None:
        """Run ``fn`` in the loop thread between two ticks (the bus and the core are the loop's), and wait."""
        th = self._loop
        if th is None or not th.is_alive() or threading.current_thread() is th:
            fn()
            return
        done, err = threading.Event(), []

        def call() -> None:
            try:
                fn()
            except Exception as e:  # noqa: BLE001 - raised again in the caller's thread
                err.append(e)
            finally:
                done.set()
        with self._cmd_cv:
            self._calls.append(call)
            self._cmd_cv.notify_all()          # a lockstep wait looks at the calls too
        if not done.wait(30.0):
            raise RuntimeError("the control loop did not take the call within 30 s")
        if err:
            raise err[0]

    def _run_calls(self) -> None:
        if self._calls:
            with self._cmd_cv:
                calls, self._calls = self._calls, []
            for c in calls:
                c()

    def _stop_loop(self) -> None:
        """Stop the loop thread and wait for its tick to end, so that what the caller sends next (core.stop's zero
        torques) never lands inside a cycle. A tick on the wall clock takes a period; on simulated time over CAN it
        may wait up to ``sim_reply_wall_wait`` wall seconds for its replies (an emulated VM), so wait that long."""
        self._stop.set()
        if self._loop is not None:
            limit = 2.0 + (float(self.p("sim_reply_wall_wait")) if self.p("sim_time") else 0.0)
            self._loop.join(timeout=limit)
            if self._loop.is_alive():
                self.get_logger().error(f"the control loop did not stop within {limit:g} s; stopping anyway")
            self._loop = None

    # ------------------------------------------------------------------ loop

    def _tick_body(self, core: WamDriver, now: Optional[float] = None):
        """One cycle and what follows it (joint states, the fault's first report); shared by both loops."""
        try:
            res = core.tick(now)   # without now: stamped by the core when the position request goes out
            if res.fresh:
                self._publish_js(res)
                self._maybe_publish_pose(res.q)
        except Exception as e:  # noqa: BLE001 - the loop must never die with the pucks on the last torque
            if not rclpy.ok(context=self.context):
                # Ctrl-C: the context went away under the loop (publishing fails). Not a fault: the loop ends,
                # and main() zeroes the torques and idles the pucks (core.stop) right after
                self._stop.set()
                return
            self.loop_exceptions += 1
            if not self._crashed:     # once per activation, with the traceback; the loop then runs on, faulted
                self._crashed = True
                self.get_logger().error(f"unexpected exception in the control loop:\n{traceback.format_exc()}")
            core.trip(f"loop exception: {type(e).__name__}: {e}")
        if core.overspeed_warnings != self._overspeed:    # listen_only: a warning, never a fault
            self._overspeed = core.overspeed_warnings
            self.get_logger().warning(f"listen_only: {core.last_overspeed} (no fault: no torque is sent; "
                                      f"{self._overspeed} such readings)", throttle_duration_sec=1.0)
        if core.fault and not self._was_fault:
            # every joint state published before this instant was measured before the fault; none follows
            self.fault_stamp = self._now()
            self.get_logger().error(f"FAULT: {core.fault} (torque zeroed, pucks idled; deactivate/activate "
                                    f"to recover)")
            self._was_fault = True

    def _check_tick_cost(self, core: WamDriver) -> None:
        """Warn (once per activation) when this host cannot hold the configured rate: the tick's own CPU time
        (median over the last 500) exceeds the period."""
        tt = core.tick_times[-500:]
        if self.tick_cost_warned or len(tt) < 100:
            return
        med = float(np.median(tt))
        if med > core.cfg.period:
            self.tick_cost_warned = True
            self.get_logger().warning(
                f"this host cannot hold {core.cfg.rate_hz:g} Hz: a tick costs {med * 1e3:.2f} ms of CPU (median), "
                f"over the {core.cfg.period * 1e3:.2f} ms period; it holds about {0.9 / med:.0f} Hz"
                + (" (simulated time runs slower than real time)" if self.sim_clock is not None else ""))

    def _run(self) -> None:
        """The wall clock (a real arm): absolute deadlines; a tick more than one period late drops the deadlines
        it missed rather than send a burst of torques (rt.DeadlineLoop, catch_up=1)."""
        core = self.core
        prio = int(self.p("loop_priority"))
        if prio > 0:
            why = set_fifo(prio)   # this thread only: the executor and DDS threads stay below the loop
            if why is not None:
                self.get_logger().warning(f"loop_priority {prio}: SCHED_FIFO not applied ({why}); the control loop "
                                          f"runs with normal scheduling")
        loop = DeadlineLoop(core.cfg.period, catch_up=1.0)
        n, t_start = 0, time.monotonic()
        while not self._stop.is_set():
            loop.wait()
            self._run_calls()
            self._tick_body(core)
            self.overruns = loop.stats.overruns
            n += 1
            if n % 500 == 0:
                self.rate_measured = n / (time.monotonic() - t_start)
                self._check_tick_cost(core)

    def _publish_js(self, res) -> None:
        msg = JointState()
        msg.header.stamp = self._stamp()
        msg.header.frame_id = str(self.p("frame_id"))
        msg.name = self.names
        msg.position = res.q.tolist()
        msg.velocity = res.v.tolist()
        msg.effort = res.effort.tolist()
        self.js_pub.publish(msg)
        self.js_published += 1

    # ------------------------------------------------------------------ interfaces

    def _on_command(self, msg: Float64MultiArray) -> None:
        with self._cmd_cv:
            self.commands_received += 1
            self._cmd_cv.notify_all()
        self._take_command(msg)

    def _take_command(self, msg: Float64MultiArray) -> None:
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
            node.release()
        finally:
            node.destroy_node()
            rclpy.try_shutdown()
    return code


if __name__ == "__main__":
    sys.exit(main())
