# Parameters of the `controller` node (ros2 params format):
#   ros2 run cts_ros controller --ros-args --params-file config/controller.yaml
# `/**` applies them whatever the node is renamed to. A bad value stops the node at start-up with a one-line
# reason. Steps: one control tick is one step of the paper (dt = 1 / rate_hz); k, h_threshold and the task
# velocities are per step. A goal's line gets N = ceil(max(distance / task_speed, angle / task_angular_speed)
# * rate_hz) steps, so the paper's WAM task (0.6 m in 6000 steps at 500 Hz) is task_speed 0.05.
# Live (ros2 param set): the per-tick checks at once, task speeds and CTS knobs from the next task, the rest
# read-only (restart); see doc/parameters.md.
/**:
  ros__parameters:
    robot: wam7                 # wam7, planar4, or a URDF path (then tip_frame is required)
    base_frame: wam_base        # the URDF's root, where the controller computes; goals and obstacles may come in
                                # any URDF frame (wam_shoulder: libbarrett's base; wam_tool ...), no tf here
    tip_frame: wam_tool
    joint_names: [wam_j1, wam_j2, wam_j3, wam_j4, wam_j5, wam_j6, wam_j7]   # what wam_driver publishes
    rate_hz: 500.0              # control ticks per second = steps per second
    method: cts                 # cts, gradient_projection, gradient_projection_threshold, obstacle_priority

    # CTS knobs (per step, as in the paper; see cts_ros/core/strategy.py CTSParams)
    k: 0.01
    h_threshold: 0.1            # m
    delta: 0.001                # beta_i = delta ** (d_i - d_min)
    lookahead_steps: 1000       # Delta, Algorithm 2's bound
    collision_margin: 0.0       # m: H* <= margin counts as a collision
    gradient: analytic          # or fd (eq. 6)
    self_motion_stop: gamma_h   # or threshold (as printed in Algorithm 2)
    lookahead: trajectory       # or paper (extension for note 9, see Planner.decide)
    w1_factor: 4.0
    self_motion_blend: none     # or smooth: ramp the self motion in and out (issue 12; doc/parameters.md)
    blend_window: 400           # smooth: steps of each ramp (0.8 s at 500 Hz)
    blend_h_hysteresis: 0.1     # smooth, threshold stop: off at H* >= H_th (1 + this)
    blend_gamma_hysteresis: 0.1 # smooth: off at Gamma_h >= this |grad H*| |q_dot_h|
    blend_lead: 0.5             # smooth: the ramp starts this fraction of a window early
    obstacle_prediction: none   # or constant_velocity: rollouts extrapolate the obstacles (issue 12)
    obstacle_recheck_tolerance: 0.002   # m: obstacles this far from a plan's assumption -> the plan is checked again
    hold_avoidance: false       # true: holding (x_dot = 0), move in the null space out of an obstacle's way
    hold_return_gain: 0.0       # hold_avoidance: per step, pull back to the hold posture once clear; 0: stay

    # obstacles: one YAML mapping per index of the `obstacles` PoseArray; a pose is the shape's centre and
    # frame (cylinder axis = local z). An entry may carry an initial pose (position/rpy or quaternion, or a
    # cylinder's bottom), used until the first message; without one, goals wait for the first message.
    obstacle_shapes: ["{shape: cylinder, radius: 0.01, length: 0.7}"]
    start_lead_steps: 500       # a task starts moving once the worker has planned this many steps ahead
                                # (Algorithm 2 decisions included); 0: at once
    obstacle_tolerance: 0.0001  # m / rad: smaller pose changes are noise and keep the current plan

    task_speed: 0.05            # m/s along the straight line
    task_angular_speed: 0.5     # rad/s
    # rad/s, one per joint (joint_names order; or one number for all): no command step exceeds
    # max_joint_velocity / rate_hz, and the planner scales its steps (direction kept) to stay within it. These are
    # wam.yaml's driver velocity_limits: the driver limits its reference to them per joint, so a command faster
    # than that would leave the swept-collision-checked path
    max_joint_velocity: [0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]
    approach_velocity: 0.3      # rad/s: start_task with the arm away from the scenario's start (e.g. at the WAM
                                # home pose) first moves there on a swept-collision-checked joint line, its
                                # fastest joint at this speed (none above its max_joint_velocity, so the driver
                                # tracks the line itself); ~/status phase: approach
    # joint moves (~/go_home, ~/joint_goal) and the approach: a straight joint line, time-optimal within
    # max_joint_velocity and these (ruckig), swept-collision-checked before it starts and again when the obstacles
    # change (braking to rest if the rest would collide); see doc/parameters.md
    max_joint_acceleration: 0.5  # rad/s^2, one number or one per joint (libbarrett's moveTo default)
    max_joint_jerk: 2.0          # rad/s^3, one number or one per joint
    home_position: [0.0, -2.0, 0.0, 3.1, 0.0, 0.0, 0.0]   # ~/go_home's target (J4 at its 3.1 limit; the
                                                          # WAM rests at 3.13), within the joint limits
    # goal_pose tasks: smooth (from rest to task_speed and back over task_ramp_time: bounded acceleration, no
    # velocity step at start or end) or paper (the paper's constant per-step xdot). start_task's scenario: paper
    task_timing: smooth
    task_ramp_time: 0.5          # s
    # rad: a task (approach included) is aborted, the last command held and `fault` reported when the measured
    # arm is farther than this from the command on any joint (a driver that rejects commands, e.g. the pendant
    # not activated, or lags far behind). It does not resume by itself: once the arm follows again it moves at
    # most this much to the held command; a new goal (accepted once the arm is back within this) or ~/stop.
    # Measured: the simulated full stack (cts_demo, wam_driver's PID) lags at most 0.011-0.013 rad in the WAM
    # tasks and 0.03 rad in the approach (the home pose's J4 brought into its limit, see the README); ideal_arm
    # 0.002-0.005 rad. States stalled at the tasks' joint speeds (<= 0.5 rad/s) trip state_timeout (0.1 s) first
    max_tracking_error: 0.1
    # m: a step whose swept path comes within collision_margin + this of an obstacle is not sent (hold,
    # no_solution). A real arm overshoots a command that stops right at an obstacle: measured through the full
    # stack, gradient projection held at the pole with stop_clearance 0 and the simulated arm went on 0.5-0.6 mm
    # into it. 0 turns it off. The planner (rollouts, decisions) still works with collision_margin.
    stop_clearance: 0.005
    state_timeout: 0.1          # s: older joint_states -> fault, hold until fresh states return
    goal_position_tolerance: 0.01      # m, for `goal_reached` in diagnostics: the measured tip after the last
                                       # command (`done` once it is within, or 5 s after the last command)
    goal_orientation_tolerance: 0.02   # rad
    start_task: ""              # a scenario name or YAML: run its task when the first joint state arrives
    status_rate_hz: 10.0        # >= 5: ~/status, the machine-readable status (JSON: mode, phase, goals, figures)
    diagnostics_rate_hz: 1.0    # /diagnostics: health only
    tip_pose_rate_hz: 50.0      # ~/tip_pose: the measured tip in base_frame; 0 disables it
    command_out_type: float64_multi_array   # joint_commands (what wam_driver takes); or joint_trajectory: a
                                # one-point trajectory_msgs/JointTrajectory on joint_trajectory (as MoveIt Servo)
    markers_rate_hz: 5.0        # 0 disables ~/markers
    decision_worker: process    # Algorithm 2 in a child process (own GIL); or thread (same process)
    decision_parallel: false    # process worker: behaviour (2) rolled out in a helper process beside (1)
    loop_priority: 50           # 1..99: SCHED_FIFO for the control loop thread, and loop_priority - 1 for the
                                # node's other threads (any of them may hold the Python GIL the loop needs next);
                                # needs CAP_SYS_NICE (else a warning and normal scheduling); 0: normal scheduling

    # timing of the loop (see README, benchmarks; node_bench measures these)
    publish_at_deadline: true   # each tick first publishes, exactly at its deadline, the command the tick before
                                # computed, then computes the next: the command period does not vary with the
                                # compute time (which varies by a few hundred us). Costs one period of latency
                                # (state_to_command in diagnostics); false: compute, then publish at once
    loop_wake_ahead: 0.0002     # s: the loop wakes this much before each deadline and waits out the rest on the
                                # clock, so the kernel's wake-up latency (and getting the GIL) is not in the
                                # period; costs this much CPU per tick (10 % of a core at 500 Hz); 0: plain sleep
    switch_interval: 0.0001     # s: Python's GIL switch interval for the node's process: how long the loop
                                # waits for another thread's turn before it asks for the GIL (Python's default,
                                # 5 ms, is more than a period)
    host_check: true            # on the wall clock (a real arm): time the control step at start-up; a p99 (CPU)
                                # over half the period refuses to start, naming the rate this host can hold.
                                # With use_sim_time (a simulated arm) there is nothing to check: the clock waits
    # worker_cpus: [1]          # CPUs the decision worker process may run on (default: any); e.g. to keep it
                                # off the CPU of a driver on a small machine
