"""The controller node's outputs for other ROS software (a mixin of ``ControllerNode``): the command in the chosen
message type, ``~/tip_pose``, ``robot_description``, the machine-readable ``~/status`` and ``~/goal_status``, and
the health on ``/diagnostics``.

- ``~/status`` (std_msgs/String, JSON, at status_rate_hz, transient local): every figure of the controller's Status
  (``status_values``: a field added there shows here), the mode (``state``), the phase, the loop's figures, and
  ``goal`` (the newest goal: id, stamp, source, status, code, reason) and ``goals`` (the last ten).
- ``~/goal_status`` (action_msgs/GoalStatusArray, transient local, on change): the same goals' lifecycle with
  action_msgs codes; a goal's ``goal_info.stamp`` is its goal_pose header stamp (else its arrival time), so a
  client finds its own goal. A rejected goal is STATUS_ABORTED there (the message has no rejected state);
  ``~/status`` says ``rejected`` and why.
- ``/diagnostics`` (at diagnostics_rate_hz, 1 Hz by default): health only, diagnostic_updater's way: one status
  named ``names.CONTROLLER_STATUS``, hardware_id the robot, OK / WARN / ERROR with what is wrong as the message.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from action_msgs.msg import GoalInfo, GoalStatus, GoalStatusArray
from builtin_interfaces.msg import Duration as DurationMsg
from builtin_interfaces.msg import Time as TimeMsg
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
from unique_identifier_msgs.msg import UUID

from ..controller.status import Mode, status_values
from ..core.model import BUNDLED, share_dir
from ..core.transforms import matrix_to_quat_xyzw
from ..names import (CONTROLLER_STATUS, DIAGNOSTICS, GOAL_STATUS, JOINT_COMMANDS, JOINT_TRAJECTORY,
                     ROBOT_DESCRIPTION, STATUS, TIP_POSE)

# the health figures /diagnostics carries (the rest is in ~/status)
HEALTH_KEYS = ("state", "rate_hz", "method", "ticks", "overruns", "skipped_ticks", "loop_period_mean_ms",
               "loop_period_max_ms", "loop_compute_max_ms", "state_age_ms", "tracking_error", "tracking_error_max",
               "max_tracking_error", "state_to_command_mean_ms", "state_to_command_max_ms", "rejected_joint_states",
               "rejected_obstacles", "rejected_goals", "commands_filtered", "first_command_clip")


def urdf_text(robot: str) -> str:
    """The URDF of the controller's ``robot`` parameter (a bundled robot's file, or the path given).

    Args:
        robot: 'wam7', 'planar4' or a URDF path.

    Returns:
        The file's text.
    """
    path = share_dir() / BUNDLED[robot].urdf if robot in BUNDLED else Path(robot)
    return path.read_text()


def _fmt(x: Any) -> str:
    if isinstance(x, bool):
        return "true" if x else "false"
    if isinstance(x, float):
        return "nan" if math.isnan(x) else f"{x:.6g}"
    if x is None:
        return "nan"
    return str(x)


def _json_ready(v: Any) -> Any:
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.integer):
        return int(v)
    if isinstance(v, dict):
        return {k: _json_ready(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_ready(x) for x in v]
    return v


def _time_msg(t: float) -> TimeMsg:
    if not (math.isfinite(t) and t > 0):
        return TimeMsg()
    sec = int(math.floor(t))
    return TimeMsg(sec=sec, nanosec=min(999_999_999, int(round((t - sec) * 1e9))))


class ControllerOutputs:
    """The outputs (a mixin of ControllerNode: uses its cfg, core, robot, stats and clocks)."""

    def _setup_outputs(self) -> None:
        """Publishers and timers of every output; robot_description is published once, here."""
        cfg = self.cfg
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        if cfg.command_out_type == "joint_trajectory":
            # one point, one period ahead, positions and velocities (what a joint_trajectory_controller takes);
            # the header stamp stays zero: "start on receipt", as MoveIt Servo sends its trajectories
            self._traj_pub = self.create_publisher(JointTrajectory, JOINT_TRAJECTORY, deep)
            self._traj_msg = JointTrajectory(joint_names=list(cfg.joint_names))
            self._traj_point = JointTrajectoryPoint(
                time_from_start=DurationMsg(sec=int(cfg.dt), nanosec=int(round((cfg.dt % 1.0) * 1e9))))
            self._traj_msg.points = [self._traj_point]
            self._prev_cmd: np.ndarray | None = None
            self._send_command = self._send_trajectory
        else:
            # deep history (2 s at 500 Hz): a reliable reader that falls behind for a moment sees every command
            self.cmd_pub = self.create_publisher(Float64MultiArray, JOINT_COMMANDS, deep)
            self._cmd_msg = Float64MultiArray()
            self._send_command = self._send_array
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, reliable)
        self._status_pub = self.create_publisher(
            String, STATUS, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                       durability=DurabilityPolicy.TRANSIENT_LOCAL))
        self._goal_status_pub = self.create_publisher(GoalStatusArray, GOAL_STATUS, latched)
        self._goal_version = -1
        self._description_pub = self.create_publisher(String, ROBOT_DESCRIPTION, latched)
        self._description_pub.publish(String(data=urdf_text(cfg.robot)))
        self.core.status.goals.clock = lambda: self.get_clock().now().nanoseconds * 1e-9  # start_task's goal
        self._health_acc: dict[str, float] = {}
        self._health_counts = (0, 0, 0)  # overruns, skipped, rejected joint states at the last health message
        self.create_timer(1.0 / cfg.status_rate_hz, self._publish_status)
        self.create_timer(1.0 / cfg.diagnostics_rate_hz, self._publish_health)
        self._tip_of = None  # the joint state the last tip pose was computed from
        if cfg.tip_pose_rate_hz > 0:
            self._tip_pub = self.create_publisher(PoseStamped, TIP_POSE, reliable)
            self._tip_msg = PoseStamped()
            self._tip_msg.header.frame_id = cfg.base_frame
            self.create_timer(1.0 / cfg.tip_pose_rate_hz, self._publish_tip_pose)

    # --- the command (the loop thread) -----------------------------------------------------------------
    def _send_array(self, cmd: np.ndarray) -> None:
        self._cmd_msg.data = cmd.tolist()
        self.cmd_pub.publish(self._cmd_msg)

    def _send_trajectory(self, cmd: np.ndarray) -> None:
        prev = self._prev_cmd
        pt = self._traj_point
        pt.positions = cmd.tolist()
        # the velocity of the step to this point (the command one period ago to this one); zero at the first
        pt.velocities = [0.0] * len(cmd) if prev is None else ((cmd - prev) * self.cfg.rate_hz).tolist()
        self._prev_cmd = cmd.copy()
        self._traj_pub.publish(self._traj_msg)

    # --- the tip pose (executor) -----------------------------------------------------------------------
    def _publish_tip_pose(self) -> None:
        """The tip of the newest measured joint state, stamped with that state's stamp, once per state."""
        latest = self._latest_state
        if latest is None or latest is self._tip_of:
            return
        self._tip_of = latest
        q, stamp = latest
        T = self.frames_robot.tip_pose(q)
        m = self._tip_msg
        m.header.stamp = stamp if (stamp.sec or stamp.nanosec) else self.get_clock().now().to_msg()
        p, o = m.pose.position, m.pose.orientation
        p.x, p.y, p.z = (float(v) for v in T.translation)
        o.x, o.y, o.z, o.w = matrix_to_quat_xyzw(T.rotation)
        self._tip_pub.publish(m)

    # --- status (executor) -----------------------------------------------------------------------------
    def status_dict(self) -> dict[str, Any]:
        """The controller's status as published on ``~/status``: every Status field (status_values), under the
        names diagnostics used before too, the loop's figures, and the goals. Resets the windowed figures."""
        s = self.core.status
        te_max, s.tracking_error_max = s.tracking_error_max, 0.0  # the window's largest, then a new window
        mean, mx, cmax = self.stats.window()
        lat_mean, lat_max = self.stats.latency_window()
        _, goals = s.goals.snapshot()
        v = status_values(s)
        v.update({
            "mode": v["state"], "task_step": s.step, "task_steps": s.steps,
            "loop_period_mean_ms": mean * 1e3, "loop_period_max_ms": mx * 1e3, "loop_compute_max_ms": cmax * 1e3,
            "overruns": self.stats.overruns, "skipped_ticks": self.stats.skipped, "ticks": self.stats.ticks,
            "rate_hz": self.cfg.rate_hz, "state_age_ms": s.state_age * 1e3, "tracking_error_max": te_max,
            "max_tracking_error": self.core.cfg.max_tracking_error,
            "state_to_command_mean_ms": lat_mean * 1e3, "state_to_command_max_ms": lat_max * 1e3,
            "method": self.core.cfg.params.method, "command_out_type": self.cfg.command_out_type,
            "worker_error": self.core.worker.error or "",
            "goal": goals[-1].as_dict() if goals else None, "goals": [g.as_dict() for g in goals],
        })
        return _json_ready(v)

    def _publish_status(self) -> None:
        self._log_events()
        v = self.status_dict()
        v["stamp"] = self.get_clock().now().nanoseconds * 1e-9
        acc = self._health_acc
        for k in ("loop_period_max_ms", "loop_compute_max_ms", "tracking_error_max", "state_to_command_max_ms"):
            x = v.get(k)
            if x is not None:
                acc[k] = max(acc.get(k, x), x)
        self._last_status = v
        self._status_pub.publish(String(data=json.dumps(v, allow_nan=False)))
        self._publish_goal_status()

    def _publish_goal_status(self) -> None:
        version, goals = self.core.status.goals.snapshot()
        if version == self._goal_version:
            return
        self._goal_version = version
        arr = GoalStatusArray()
        for g in goals:
            arr.status_list.append(GoalStatus(goal_info=GoalInfo(goal_id=UUID(uuid=list(g.goal_id)),
                                                                 stamp=_time_msg(g.stamp)), status=g.state.code))
        self._goal_status_pub.publish(arr)

    def health(self) -> tuple[int, str, dict[str, Any]]:
        """The controller's health since the last health message: (level, message, figures)."""
        v = dict(getattr(self, "_last_status", None) or self.status_dict())
        v.update(self._health_acc)
        self._health_acc = {}
        overruns, skipped, rejected = v["overruns"], v["skipped_ticks"], v["rejected_joint_states"]
        o0, s0, r0 = self._health_counts
        self._health_counts = (overruns, skipped, rejected)
        errors, warnings = [], []
        state = v["state"]
        if state == Mode.FAULT:
            errors.append(v.get("reason") or "fault")
        if v.get("worker_error"):
            errors.append(f"decision worker failed: {v['worker_error']}")
        if state == Mode.WAITING_FOR_STATE:
            warnings.append("waiting for a valid joint state")
        if overruns > o0 or skipped > s0:
            warnings.append(f"control loop late: {overruns - o0} overrun(s), {skipped - s0} skipped tick(s)")
        if rejected > r0:
            warnings.append(f"{rejected - r0} invalid joint state(s) ignored")
        level = DiagnosticStatus.ERROR if errors else DiagnosticStatus.WARN if warnings else DiagnosticStatus.OK
        message = "; ".join(errors + warnings) or f"ok ({state})"
        return level, message, {k: v.get(k) for k in HEALTH_KEYS}

    def _publish_health(self) -> None:
        level, message, figures = self.health()
        st = DiagnosticStatus(level=level, name=CONTROLLER_STATUS, message=message, hardware_id=self.robot.name,
                              values=[KeyValue(key=k, value=_fmt(x)) for k, x in figures.items()])
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        arr.status = [st]
        self.diag_pub.publish(arr)
