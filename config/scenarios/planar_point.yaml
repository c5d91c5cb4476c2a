# Paper Section VI.A: planar 4-DOF arm (links 2 units long, 1 unit = 25 cm), one point obstacle.
name: planar_point
description: Planar 4-DOF, straight line from (0, 0, 3pi/2) to (5, 5, pi/4) in 500 steps past a point at (3, 1).
robot: planar4
steps: 500
start:
  q: [0.0, 1.5707963267948966, 1.5707963267948966, 1.5707963267948966]
  task: [0.0, 0.0, 4.71238898038469]        # (x1, x2, x3): the paper's 3pi/2, kept unwrapped
goal: [5.0, 5.0, 0.7853981633974483]        # (5, 5, pi/4)
angle_path: as_given                        # 3pi/2 -> pi/4 linearly, as the coordinates are given
obstacles:
  - {shape: point, position: [3.0, 1.0, 0.0]}
cts:
  k: 0.02                 # paper
  h_threshold: 0.5        # paper, units
  delta: 0.1              # not given by the paper (note 1): our choice, per unit of length
  lookahead_steps: 100    # Delta, not given (note 5): a fifth of the task
  collision_margin: 0.0
  gradient: analytic
  dt: 0.01                # only for joint velocity limits (10 rad/s in the URDF)
tolerance: {position: 0.05, orientation: 0.05}
