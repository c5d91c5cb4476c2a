"""``ideal_arm``: an ideal position-controlled arm for tests and demos (``ros2 run cts_ros ideal_arm``).

Each ``joint_commands`` (std_msgs/Float64MultiArray, joint_names order) becomes the arm's position at once; the
arm publishes ``joint_states`` (positions, velocities over the last period, header stamped) at ``rate_hz``.
Malformed commands (wrong length, NaN/Inf) are ignored with a throttled warning.

One thread of its own does both, on absolute deadlines: it takes the commands received since the last period
and publishes the state (rclpy's executor, a few hundred microseconds of Python per message, would make this
test robot cost more CPU than the controller it serves; the executor only answers parameter services here).

Parameters: ``robot`` (wam7, planar4 or a URDF path; gives joint names and limits), ``joint_names`` (override),
``initial_positions`` (default zeros clipped into the limits), ``start_scenario`` (a scenario name or YAML: start
at its start configuration; wins over initial_positions), ``rate_hz`` (default 500), ``clip_to_limits``
(default true: a real arm stops at its limits), ``frame_id`` of the header (default empty), ``priority`` (1..99:
SCHED_FIFO for the process's threads, as a real driver would run; default 0, normal scheduling).
"""
from __future__ import annotations

import sys
import threading

import numpy as np
import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ._cli import help_requested, print_help
from ._waitset import give_back_to_executor, take_from_executor, take_messages
from ..core.model import load_robot
from ..names import JOINT_COMMANDS, JOINT_STATES
from ..rt import DeadlineLoop, set_fifo, set_fifo_all


class IdealArm(Node):
    def __init__(self) -> None:
        super().__init__("ideal_arm")
        dyn = ParameterDescriptor(dynamic_typing=True)
        defaults = {"robot": "wam7", "joint_names": None, "initial_positions": None, "start_scenario": "",
                    "rate_hz": 500.0, "clip_to_limits": True, "frame_id": "", "priority": 0}
        for k, v in defaults.items():
            self.declare_parameter(k, v, dyn)
        p = {k: self.get_parameter(k).value for k in defaults}
        if p["start_scenario"]:
            from ..core.scenario import load_scenario

            sc = load_scenario(str(p["start_scenario"]))
            robot, q0 = sc.robot, sc.q0.copy()
        else:
            robot = load_robot(str(p["robot"]))
            q0 = np.clip(np.zeros(robot.n), robot.lower, robot.upper)
            if p["initial_positions"] is not None:
                q0 = np.asarray(list(p["initial_positions"]), dtype=float)
        self.names = list(p["joint_names"]) if p["joint_names"] else robot.joint_names
        if len(self.names) != robot.n or q0.shape != (robot.n,) or not np.all(np.isfinite(q0)):
            raise ValueError(f"need {robot.n} joint names and {robot.n} finite initial positions")
        rate = float(p["rate_hz"])
        if not rate > 0:
            raise ValueError("rate_hz must be > 0")
        self.lower, self.upper = robot.lower, robot.upper
        self.clip = bool(p["clip_to_limits"])
        self.frame_id = str(p["frame_id"])
        self.q = q0
        self.q_pub = q0.copy()
        self.dt = 1.0 / rate
        self.lock = threading.Lock()
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        self.pub = self.create_publisher(JointState, JOINT_STATES, qos)
        self.sub = self.create_subscription(Float64MultiArray, JOINT_COMMANDS, self._on_command, qos)
        self.priority = int(p["priority"])
        self._own_loop = take_from_executor(self, self.sub)
        if not self._own_loop:  # this rclpy cannot leave the subscription to us: the executor delivers
            self.create_timer(self.dt, self._publish)
        self._running = False
        self._thread = threading.Thread(target=self._loop, name="ideal-arm", daemon=True)
        self.get_logger().info(f"ideal arm {robot.name} at {rate:g} Hz, q0 = {np.round(q0, 4).tolist()}")

    def start(self) -> None:
        if self._own_loop:
            self._running = True
            self._thread.start()

    def stop(self) -> None:
        self._running = False
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def destroy_node(self) -> None:
        if self._own_loop:
            give_back_to_executor(self, self.sub)
        super().destroy_node()

    def _loop(self) -> None:
        if self.priority > 0:  # like a real arm driver's loop
            set_fifo(self.priority)  # if refused, main() already said so
        loop = DeadlineLoop(self.dt, catch_up=4)  # the first period at once; after a stall, no burst of states
        while self._running and rclpy.ok(context=self.context):
            loop.wait()
            for msg, _ in take_messages(self.sub):
                self._on_command(msg)
            self._publish()

    def _on_command(self, msg: Float64MultiArray) -> None:
        q = np.asarray(msg.data, dtype=float)
        if q.shape != self.q.shape or not np.all(np.isfinite(q)):
            self.get_logger().warning(f"command ignored: {len(msg.data)} values or not finite",
                                      throttle_duration_sec=2.0)
            return
        if self.clip:
            q = np.clip(q, self.lower, self.upper)
        with self.lock:
            self.q = q

    def _publish(self) -> None:
        msg = JointState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.header.frame_id = self.frame_id
        msg.name = self.names
        with self.lock:
            q = self.q.copy()
        msg.position = q.tolist()
        msg.velocity = ((q - self.q_pub) / self.dt).tolist()  # over the last publishing period
        self.q_pub = q
        self.pub.publish(msg)


def main(argv: list[str] | None = None) -> int:
    if help_requested(argv):
        return print_help("ideal_arm", __doc__, None)
    rclpy.init(args=sys.argv if argv is None else argv)
    try:
        node = IdealArm()
    except (ValueError, TypeError) as exc:
        print(f"ideal_arm: bad parameter: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    if node.priority > 0:  # like a real arm driver: SCHED_FIFO for every thread (executor, DDS)
        why = set_fifo_all(node.priority)
        if why:
            node.get_logger().warning(f"priority {node.priority} not applied: {why}")
    node.start()
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.stop()
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
