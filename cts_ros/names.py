"""Names that more than one process uses: topics and the names of the diagnostic statuses.

Nodes, cts_demo, the benchmarks and the tests all import these, so a rename is one edit.
"""
from __future__ import annotations

# topics (relative names resolve in the node's namespace; "/..." are global by ROS convention)
JOINT_STATES = "joint_states"
JOINT_COMMANDS = "joint_commands"
OBSTACLES = "obstacles"
GOAL_POSE = "goal_pose"
DIAGNOSTICS = "/diagnostics"
CLOCK = "/clock"
MARKERS = "~/markers"
# the controller's outputs for other ROS software
JOINT_TRAJECTORY = "joint_trajectory"  # command_out_type joint_trajectory: remap to a joint_trajectory_controller's
STATUS = "~/status"  # std_msgs/String, JSON: mode, phase, the goal's lifecycle, every figure
GOAL_STATUS = "~/goal_status"  # action_msgs/GoalStatusArray: the last goals' lifecycle
TIP_POSE = "~/tip_pose"  # geometry_msgs/PoseStamped: the measured tip in the base frame
ROBOT_DESCRIPTION = "robot_description"  # std_msgs/String, transient local: the URDF (as robot_state_publisher)
# the same, as other processes see them (the controller node is named "controller")
CONTROLLER_NODE = "controller"
CONTROLLER_STATUS_TOPIC = f"/{CONTROLLER_NODE}/status"
CONTROLLER_GOAL_STATUS_TOPIC = f"/{CONTROLLER_NODE}/goal_status"
CONTROLLER_TIP_POSE_TOPIC = f"/{CONTROLLER_NODE}/tip_pose"

# diagnostic_msgs/DiagnosticStatus.name of each node's status
CONTROLLER_STATUS = "cts_ros: controller"
DRIVER_STATUS = "wam_driver: driver"
BUS_STATUS = "wam_driver: CAN bus"
SAFETY_STATUS = "wam_driver: safety module"


def puck_status(node_id: int) -> str:
    """Status name of one puck's diagnostics."""
    return f"wam_driver: puck {node_id}"
