"""The simulated stack on a ROS 2 Jazzy install: ``ros2 launch cts_ros cts_wam.launch.py [scenario:=wam_one_pole]
[method:=cts] [bus:=vcan0 sim:=true]``.

Nodes and parameters come from ``cts_ros.stack.stack_nodes``, the function ``cts_demo`` starts its processes from,
so the two cannot drift apart. Default: ``wam_driver`` with its in-process simulated WAM; ``bus:=vcan0 sim:=true``
runs it on SocketCAN with ``fake_wam`` as its own process there. A bus without ``sim:=true`` is refused: a bus name
alone never starts a simulator (a real arm: ``cts_wam_real.launch.py``). Set ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
and a ROS_DOMAIN_ID of your own before launching. The controller's approach to the scenario's start advances only
while the arm follows its commands, so it waits for Shift+Activate.
"""
from __future__ import annotations

from pathlib import Path

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import LaunchConfiguration

from cts_ros.stack import PACKAGE, launch_actions, stack_nodes


def nodes_for(scenario: str, method: str = "", bus: str = "", sim: str = "false") -> list:
    share = Path(get_package_share_directory(PACKAGE))
    simulated = str(sim).lower() in ("true", "1", "yes")
    if bus and not simulated:
        raise RuntimeError(f"bus:={bus} needs sim:=true (fake_wam runs there); a real arm: cts_wam_real.launch.py")
    return launch_actions(stack_nodes(scenario, method or None, bus or None, sim=True), share)


def _setup(context, *args, **kwargs) -> list:
    get = lambda name: LaunchConfiguration(name).perform(context)  # noqa: E731
    return nodes_for(get("scenario"), get("method"), get("bus"), get("sim"))


def generate_launch_description() -> LaunchDescription:
    return LaunchDescription([
        DeclareLaunchArgument("scenario", default_value="wam_one_pole",
                              description="wam_one_pole, wam_two_poles, or a scenario YAML path"),
        DeclareLaunchArgument("method", default_value="",
                              description="cts (default), gradient_projection, gradient_projection_threshold, "
                                          "obstacle_priority"),
        DeclareLaunchArgument("bus", default_value="",
                              description="empty: the simulated WAM in the driver; a SocketCAN channel (vcan0), with "
                                          "sim:=true: fake_wam on it"),
        DeclareLaunchArgument("sim", default_value="false",
                              description="true: start fake_wam on bus (required with a bus: a bus name alone never "
                                          "starts a simulator)"),
        OpaqueFunction(function=_setup),
    ])
