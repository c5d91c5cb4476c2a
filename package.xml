<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cts_ros</name>
  <version>0.1.0</version>
  <description>CTS (coordination of task motion and self motion) obstacle-avoiding redundancy resolution, and a Barrett WAM puck CAN driver.</description>
  <maintainer email="maintainers@cts-ros.org">cts_ros maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <!-- Every key resolves with rosdep on Jazzy / Ubuntu noble; test/cli/test_package_keys.py holds where each comes
       from. The lifecycle API (rclpy.lifecycle) is part of rclpy: there is no rclpy_lifecycle package. -->

  <!-- setup.py imports setuptools -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <!-- ROS packages (rosdistro jazzy distribution.yaml) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>unique_identifier_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>coal</exec_depend>

  <!-- system packages (rosdep python.yaml) -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-can</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- rosbags (cts_demo's rosbag2) has no Ubuntu package: its only rosdep key installs it with pip. The ROS
       buildfarm does not release packages with pip keys; a source install resolves it with rosdep install. -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <!-- candump, the vcan tier's independent sniffer (rosdep base.yaml) -->
  <test_depend>can-utils</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
