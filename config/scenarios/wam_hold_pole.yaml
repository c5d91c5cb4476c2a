# Issue 12 (beyond the paper): avoidance while holding. The WAM holds wam_one_pole's start pose (tip at
# (0.5, 0.1, 0.5) pointing down, elbow up at about (0.31, 0.06, 0.80)); a pole hanging from above (bottom at
# z = 0.70 m, 0.1 m below the elbow) stands 0.3 m to the side of the elbow for 1 s, then moves along -y at
# 0.05 m/s through the arm's vertical plane at the elbow and on, 0.3 m past it (13 s), and stays there. The hold
# lasts 14 s. hold_avoidance (default false: the arm holds still and the pole runs into its elbow) lets the arm
# swing its elbow out of the way in the null space, the tip held by the drift correction.
name: wam_hold_pole
description: WAM 7-DOF holding its pose; a hanging pole moves along -y at 0.05 m/s into its elbow and past it.
robot: wam7
steps: 7000
start:
  position: [0.5, 0.1, 0.5]
  rpy: [3.141592653589793, 0.0, 0.0]
  ik_seed: [0.2, 0.53, 0.0, 2.07, -3.13, -0.53, 0.2]
goal: hold
obstacles:
  - shape: cylinder
    radius: 0.01
    length: 0.5
    bottom: [0.31, 0.36, 0.70]
    motion:
      waypoints:
        - {t: 0.0, offset: [0.0, 0.0, 0.0]}
        - {t: 1.0, offset: [0.0, 0.0, 0.0]}
        - {t: 13.0, offset: [0.0, -0.6, 0.0]}
cts:
  k: 0.01
  h_threshold: 0.1
  delta: 0.001
  lookahead_steps: 1000
  self_motion_stop: threshold    # a hold's self motion ends at H* >= H_th whatever this says (core/hold.py)
  lookahead: paper               # a hold has no task motion ahead to finish: the paper's look-ahead
  drift_gain: 0.1                # the drift correction that holds the tip (x_dot = 0 + 0.1 x the pose error per step)
  dt: 0.002
tolerance: {position: 0.005, orientation: 0.02}
