# Paper Section VI.B, one pole. Base frame = the WAM's mounting plate (shoulder 0.346 m above it, note 11).
# The same task from a start where task motion alone collides (note 12: from wam_one_pole's elbow-up start it
# does not, and the experiment is trivial). Same tip pose; the elbow swivelled 1.65 rad (joint-space arc
# length) along the start pose's self-motion manifold, the direction that lowers q3. test_core_strategy checks
# that task motion alone collides from here.
name: wam_one_pole_swivel
description: WAM 7-DOF, end-effector along y from (0.5, 0.1, 0.5) to (0.5, -0.5, 0.5) past a 0.7 m pole at (0.35, 0). From a start with the elbow swivelled, where task motion alone collides.
robot: wam7
steps: 6000
start:
  position: [0.5, 0.1, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]   # "aligned with the Z axis": tool z along base -Z (pointing down), tool x along +X
  ik_seed: [0.7399, 0.6944, -0.9258, 2.0746, -2.3321, -0.7843, -0.695]   # elbow swivelled toward the pole side (see the header)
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
