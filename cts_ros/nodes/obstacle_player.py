"""``obstacle_player``: a scenario's obstacles, moving as its ``motion`` says, published on ``obstacles`` as a
tracker would (``ros2 run cts_ros obstacle_player --ros-args -p scenario:=wam_hold_pole``; issue 12, item 2).

Each period (``rate_hz``, default 30 Hz, on the node's clock: ``use_sim_time`` follows a simulation's /clock) it
publishes a geometry_msgs/PoseArray, stamped now, ``frame_id`` the robot's base frame (or the ``frame_id``
parameter), one pose per obstacle in the scenario's order (the index of the controller's ``obstacle_shapes``): its
given pose plus the offset of its motion at the scenario time t (``core.moving``).

``time_origin``: where t = 0 is.
  * ``task`` (default): the scenario's time is the controller's task time, as in ``cts_sim``: t = step x dt of the
    controller's running task (``/controller/status`` ``motion: task``, ``task_step``), moved on by the node's
    clock between status messages; before the task (the approach), t = 0.
  * ``start``: the node's first period (an obstacle that moves into an idle, holding arm).

Parameters: ``scenario`` (a name or YAML path; required), ``rate_hz``, ``time_origin``, ``frame_id``.
"""
from __future__ import annotations

import json
import sys

import numpy as np
import rclpy
from geometry_msgs.msg import Pose, PoseArray
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

from ._cli import help_requested, print_help
from ..core.scenario import load_scenario
from ..names import CONTROLLER_STATUS_TOPIC, OBSTACLES
from ..core.transforms import matrix_to_quat_xyzw

TIME_ORIGINS = ("task", "start")


class ObstaclePlayer(Node):
    def __init__(self) -> None:
        super().__init__("obstacle_player")
        dyn = ParameterDescriptor(dynamic_typing=True)
        defaults = {"scenario": "", "rate_hz": 30.0, "time_origin": "task", "frame_id": ""}
        for k, v in defaults.items():
            self.declare_parameter(k, v, dyn)
        p = {k: self.get_parameter(k).value for k in defaults}
        if not p["scenario"]:
            raise ValueError("scenario is required (a name or a YAML path)")
        sc = load_scenario(str(p["scenario"]))
        rate = float(p["rate_hz"])
        if not rate > 0:
            raise ValueError("rate_hz must be > 0")
        self.origin = str(p["time_origin"])
        if self.origin not in TIME_ORIGINS:
            raise ValueError(f"time_origin must be one of {', '.join(TIME_ORIGINS)}, got {self.origin!r}")
        self.world = sc.world(sc.params.dt)
        self.dt = sc.params.dt
        self.base = np.array([o.position for o in sc.obstacles], dtype=float).reshape(-1, 3)
        self.quats = [matrix_to_quat_xyzw(o.rotation) for o in sc.obstacles]
        self.frame = str(p["frame_id"]) or sc.robot.base_frame
        self.pub = self.create_publisher(PoseArray, OBSTACLES, QoSProfile(depth=10,
                                                                          reliability=ReliabilityPolicy.RELIABLE))
        self._t0: float | None = None  # 'start': the clock at the first period
        self._task: tuple[float, float] | None = None  # 'task': (clock, scenario time) of the newest task status
        if self.origin == "task":
            self.create_subscription(String, CONTROLLER_STATUS_TOPIC, self._on_status, QoSProfile(depth=10))
        self.published = 0
        self.create_timer(1.0 / rate, self._publish)
        self.get_logger().info(f"playing {sc.name}'s {len(self.base)} obstacles at {rate:g} Hz "
                               f"(time origin: {self.origin})")

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_status(self, msg: String) -> None:
        try:
            d = json.loads(msg.data)
        except ValueError:
            return
        if d.get("motion") == "task" and isinstance(d.get("task_step"), (int, float)):
            self._task = (self._now(), float(d["task_step"]) * self.dt)

    def scenario_time(self) -> float:
        """The scenario time now (s), by ``time_origin``."""
        now = self._now()
        if self.origin == "start":
            if self._t0 is None:
                self._t0 = now
            return now - self._t0
        if self._task is None:
            return 0.0
        return self._task[1] + max(0.0, now - self._task[0])

    def _publish(self) -> None:
        pos = self.world.positions(self.scenario_time()) if self.world is not None else self.base
        msg = PoseArray()
        msg.header.frame_id = self.frame
        msg.header.stamp = self.get_clock().now().to_msg()
        for x, q in zip(pos, self.quats):
            ps = Pose()
            ps.position.x, ps.position.y, ps.position.z = (float(v) for v in x)
            ps.orientation.x, ps.orientation.y, ps.orientation.z, ps.orientation.w = (float(v) for v in q)
            msg.poses.append(ps)
        self.pub.publish(msg)
        self.published += 1


def main(argv: list[str] | None = None) -> int:
    if help_requested(argv):
        return print_help("obstacle_player", __doc__, None)
    rclpy.init(args=sys.argv if argv is None else argv)
    try:
        node = ObstaclePlayer()
    except Exception as exc:  # noqa: BLE001 - a bad parameter or scenario: one line, exit 2
        print(f"obstacle_player: {type(exc).__name__}: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
