# Paper Section VI.B, one pole. Base frame = the WAM's mounting plate (shoulder 0.346 m above it, note 11).
name: wam_one_pole
description: WAM 7-DOF, end-effector along y from (0.5, 0.1, 0.5) to (0.5, -0.5, 0.5) past a 0.7 m pole at (0.35, 0).
robot: wam7
steps: 6000
start:
  position: [0.5, 0.1, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]   # "aligned with the Z axis": tool z along base -Z (pointing down), tool x along +X
  ik_seed: [0.2, 0.53, 0.0, 2.07, -3.13, -0.53, 0.2]   # elbow up, in the vertical plane through shoulder and wrist (swivel 0)
goal:
  position: [0.5, -0.5, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]
obstacles:
  - {shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.35, 0.0, 0.0]}
cts:
  k: 0.01
  h_threshold: 0.1
  delta: 0.001
  lookahead_steps: 1000
  self_motion_stop: gamma_h      # note 4: run the self motion until Gamma_h >= 0 (extension; paper: threshold)
  lookahead: trajectory          # note 9: accept a rollout only if the greedy strategy then finishes (extension; paper: paper)
  dt: 0.002
tolerance: {position: 0.005, orientation: 0.02}
