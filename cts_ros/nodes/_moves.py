"""The controller node's joint moves: ``~/go_home`` (std_srvs/Trigger, to ``home_position``) and ``~/joint_goal``
(sensor_msgs/JointState, by joint name). A mixin of ControllerNode (its core, cfg, robot and logger).

Each request is checked on the executor thread against the current command and obstacles (``moves.plan_move``:
the target, the ruckig profile, the planner's swept test of its path), so a refusal answers with its reason (the
service's message; for the topic, diagnostics ``goal_rejection`` and the log); the core's loop then runs it, and
plans and checks it again if the command or the obstacles changed meanwhile.
"""
from __future__ import annotations

import numpy as np
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

from ..controller.moves import MoveRequest, joint_target, plan_move
from ..core.distance import DistanceField, copy_obstacles
from ..errors import InputError


class MoveServices:
    """~/go_home and ~/joint_goal for ControllerNode."""

    def _init_moves(self, qos: QoSProfile, make_robot) -> None:
        """Checked here, on the executor (a refusal answers with its reason); run by the core's loop."""
        self._move_field_robot = make_robot()  # the executor's own model (pinocchio Data is per thread)
        self.create_service(Trigger, "~/go_home", self._on_go_home)
        self.create_subscription(JointState, "~/joint_goal", self._on_joint_goal, qos)

    def _request_move(self, kind: str, target: np.ndarray) -> str:
        """Plan and swept-check a move from the current command against the current obstacles, then hand it to
        the core. Returns what it will do; InputError: why it is refused."""
        core = self.core
        why = core.can_accept_goal()
        if why:
            raise InputError(why)
        version, obstacles = core.obstacle_snapshot  # one tuple: the set and its version together
        q = core.snapshot_command()
        f = DistanceField.from_params(self._move_field_robot, copy_obstacles(obstacles), core.cfg.params)
        mv = plan_move(kind, q, target, f, core.move_limits(), core.cfg.dt, core.move_margin())
        core.on_goal(MoveRequest(kind, target, (version, q)))
        return f"{kind}: moving, {mv.total_ticks / core.cfg.rate_hz:.3g} s to {np.round(target, 4).tolist()}"

    def _move_refused(self, kind: str, why: str) -> str:
        s = self.core.status
        s.rejected_goals += 1
        s.goal_rejection = f"{kind}: {why}"
        # in ~/goal_status and ~/status like a refused goal_pose, stamped with the node's clock
        s.goals.rejected(self.get_clock().now().nanoseconds * 1e-9, why, source=kind)
        self.get_logger().warning(f"{kind} refused: {why}", throttle_duration_sec=0.5)
        return f"{kind} refused: {why}"

    def _on_go_home(self, _request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        try:
            response.message = self._request_move("go_home", self.core.cfg.home_position.copy())
            response.success = True
        except InputError as exc:
            response.success, response.message = False, self._move_refused("go_home", str(exc))
        return response

    def _on_joint_goal(self, msg: JointState) -> None:
        try:
            target = joint_target(msg.name, msg.position, self.cfg.joint_names, self.robot.lower, self.robot.upper)
            self.get_logger().info(self._request_move("joint_goal", target))
            self.core.status.goal_rejection = ""
        except InputError as exc:
            self._move_refused("joint_goal", str(exc))

