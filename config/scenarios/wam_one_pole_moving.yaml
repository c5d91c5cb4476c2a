# Issue 12 (beyond the paper): wam_one_pole with the pole crossing toward the arm. Base frame = the WAM's mounting
# plate, as wam_one_pole. The pole starts 0.3 m to the side of its place in wam_one_pole and moves along +y at
# 0.05 m/s (the tip moves along -y at 0.05 m/s): it meets the arm's vertical plane after ~4.4 s (y ~ -0.08).
name: wam_one_pole_moving
description: wam_one_pole with the 0.7 m pole moving along +y at 0.05 m/s from (0.35, -0.3), crossing toward the arm.
robot: wam7
steps: 6000
start:
  position: [0.5, 0.1, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]
  ik_seed: [0.2, 0.53, 0.0, 2.07, -3.13, -0.53, 0.2]
goal:
  position: [0.5, -0.5, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]
obstacles:
  - shape: cylinder
    radius: 0.01
    length: 0.7
    bottom: [0.35, -0.3, 0.0]
    motion: {velocity: [0.0, 0.05, 0.0]}     # m/s, for the whole task (12 s: it ends at y = +0.3)
cts:
  k: 0.01
  h_threshold: 0.1
  delta: 0.001
  lookahead_steps: 1000
  self_motion_stop: gamma_h
  lookahead: trajectory
  dt: 0.002
tolerance: {position: 0.005, orientation: 0.02}
