# Paper Section VI.B, two poles. Base frame = the WAM's mounting plate (shoulder 0.346 m above it, note 11).
name: wam_two_poles
description: WAM 7-DOF, end-effector along y from (0.35, 0.25, 0.5) to (0.35, -0.4, 0.5) past two 0.7 m poles.
robot: wam7
steps: 6000                     # the paper gives 6000 steps for the one-pole task only; the same here
start:
  position: [0.35, 0.25, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]   # tool z along base -Z, as in wam_one_pole
  ik_seed: [0.62, 0.445, 0.0, 2.318, -3.143, -0.379, 0.621]   # elbow up, swivel 0 (vertical plane through shoulder and wrist)
goal:
  position: [0.35, -0.4, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]
obstacles:                      # diameter 0.02 m as the one-pole set-up (the paper gives only height and bottoms)
  - {shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.25, 0.1, 0.0]}
  - {shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.25, -0.1, 0.0]}
cts:
  k: 0.01
  h_threshold: 0.05
  delta: 0.001
  lookahead_steps: 1000
  self_motion_stop: gamma_h      # note 4: run the self motion until Gamma_h >= 0 (extension; paper: threshold)
  lookahead: trajectory          # note 9: accept a rollout only if the greedy strategy then finishes (extension; paper: paper)
  dt: 0.002
tolerance: {position: 0.005, orientation: 0.02}
