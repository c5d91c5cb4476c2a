# A short WAM task for the vcan tier's whole-stack test (a software-emulated VM runs the stack far slower than
# real time): a start 0.3 rad from the home pose, so the approach is short, and a 2 cm line in 500 steps (1 s at
# 500 Hz) past a pole that stays clear of the arm.
name: wam_short
description: WAM 7-DOF near its home pose, end-effector 2 cm along -y; a 0.7 m pole 0.25 m beside it.
robot: wam7
steps: 500
start:
  position: [-0.2381, 0.0, 0.4454]
  rpy: [0.0, 1.5, 0.0]
  ik_seed: [0.0, -1.8, 0.0, 2.9, 0.0, 0.4, 0.0]
goal:
  position: [-0.2381, -0.02, 0.4454]
  rpy: [0.0, 1.5, 0.0]
obstacles:
  - {shape: cylinder, radius: 0.01, length: 0.7, bottom: [-0.2381, 0.25, 0.0]}
cts:
  k: 0.01
  h_threshold: 0.1
  delta: 0.001
  lookahead_steps: 200
  self_motion_stop: gamma_h
  lookahead: trajectory
  dt: 0.002
tolerance: {position: 0.005, orientation: 0.02}
