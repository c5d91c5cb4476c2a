# Paper Section VI.B, two poles. Base frame = the WAM's mounting plate (shoulder 0.346 m above it, note 11).
# The same task from a start where task motion alone collides (note 12: from wam_two_poles's elbow-up start it
# does not, and the experiment is trivial). Same tip pose; the elbow swivelled 1.65 rad (joint-space arc
# length) along the start pose's self-motion manifold, the direction that lowers q3. test_core_strategy checks
# that task motion alone collides from here.
name: wam_two_poles_swivel
description: WAM 7-DOF, end-effector along y from (0.35, 0.25, 0.5) to (0.35, -0.4, 0.5) past two 0.7 m poles. From a start with the elbow swivelled, where task motion alone collides.
robot: wam7
steps: 6000                     # the paper gives 6000 steps for the one-pole task only; the same here
start:
  position: [0.35, 0.25, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]   # tool z along base -Z, as in wam_one_pole
  ik_seed: [1.166, 0.569, -0.855, 2.318, -2.319, -0.588, -0.335]   # elbow swivelled toward the pole side (see the header)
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
