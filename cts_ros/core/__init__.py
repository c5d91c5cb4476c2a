"""Pure math: kinematics, distances, CTS, strategy, trajectories, baselines, scenarios. No ROS, no CAN."""
