"""Barrett WAM: puck CAN protocol codec, property tables, arm data, simulated pucks. No ROS."""
