"""Thin rclpy adapters around cts_ros.core and cts_ros.wam."""
