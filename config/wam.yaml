# Parameters of the `wam_driver` node (ros2 params format):
#   ros2 run cts_ros wam_driver --ros-args --params-file config/wam.yaml
# Sections (§) refer to the Barrett WAM CAN fact sheet (shared/reference/barrett-wam-can.md).
# First contact with a real arm: listen_only: true (reads and publishes positions, never sends a torque).
# Live (ros2 param set): gravity_compensation at once; gains and limits only while not active, used at the next
# configure; the rest read-only (restart); see doc/parameters.md.
/**:
  ros__parameters:
    can_interface: socketcan      # socketcan | virtual
    can_channel: can0             # bring it up at 1 Mbit/s: ip link set can0 up type can bitrate 1000000
    simulate: false               # true: simulated pucks in-process on a python-can virtual bus
    sim_auto_activate: true       # simulation only: press Shift+Activate after start-up
    sim_activate_delay: 0.5       # s
    autostart: true               # configure + activate at launch (it is a lifecycle node)
    listen_only: false
    rate_hz: 500.0                # libbarrett's default (§8.4); the bus allows about 1 kHz at most (§9)
    loop_priority: 0              # a real arm: SCHED_FIFO priority (1-99) of the control loop thread, above the
                                  # controller's (50), as libbarrett runs it; cts_wam_real.launch.py sets 60

    # PC-side joint PID, libbarrett wam7w.conf joint_position_control (§8.5), output in joint N·m
    kp: [900.0, 2500.0, 600.0, 500.0, 50.0, 50.0, 8.0]
    ki: [2.5, 5.0, 2.0, 0.5, 0.5, 0.5, 0.1]
    kd: [10.0, 20.0, 5.0, 2.0, 0.5, 0.5, 0.05]
    control_signal_limit: [25.0, 20.0, 15.0, 15.0, 5.0, 5.0, 5.0]
    integrator_limit: [5.0, 5.0, 5.0, 5.0, 1.0, 1.0, 1.0]
    gravity_compensation: true    # pinocchio RNEA on urdf/wam7.urdf (libbarrett wam7w.conf inertias)
    gravitycal_file: ""           # or your arm's calibration, libbarrett's gravitycal.conf (bt-wam-gravitycal
                                  # writes ~/.barrett/calibration_data/wam7w/gravitycal.conf): its mus instead
    robot: wam7

    # limits, always enforced on what is sent
    torque_limits: [25.0, 50.0, 22.0, 21.0, 6.0, 6.0, 5.0]      # N·m per joint (PID + gravity); pucks also clamp to MT and TL2
    velocity_limits: [0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]         # rad/s: the reference never moves faster
    velocity_fault_factor: 2.0                                   # measured speed > factor × limit is a fault
    joint_lower: [-2.6, -2.0, -2.8, -0.9, -4.76, -1.6, -3.0]     # §8.2 (commands outside are rejected)
    joint_upper: [2.6, 2.0, 2.8, 3.1, 1.24, 1.6, 3.0]
    command_timeout: 0.3          # s without a command -> hold the measured position
    max_joint_step: 0.25          # rad: a command further than this from the current target is rejected

    # arm variant and start-up
    n56: 9.7                      # wrist differential ratio: 9.7 (libbarrett) or 9.48 (older wrists, §8.3)
    max_missed_ticks: 5           # consecutive missing position replies from one puck -> fault
    reply_deadline: 0.0           # 0: wait for the position replies as long as the protocol's worst case takes
                                  # (§9: 0.92 ms for 7 replies of DLC 3 at 1 Mbit/s) + reply_margin; > 0: this
                                  # fraction of the period
    reply_margin: 0.00025         # s: the host's receive path (SocketCAN, the loop thread's wake-up)
    safety_reset_on_connect: true # as libbarrett: IFAULT = 5 and VL1/VL2/TL1/TL2 to their EEPROM values (§3.2)
    wake_wait: 1.0                # s after waking the pucks (libbarrett: 1 s)
    reply_timeout: 0.05           # s to wait for one property reply during start-up (3 tries)
    fix_groups: false             # rewrite GRPB/GRPC/PIDX if they differ from the driver's layout (§1.4)
    define_home_if_unzeroed: false  # only with the arm in its home pose: set P = home (§3.2 step 8)
    diagnostics_rate: 2.0         # Hz
    pose_rate: 50.0               # Hz of ~/pose (geometry_msgs/PoseStamped, the tool pose as wam_node's pose)
    pose_frame: wam_shoulder      # libbarrett's base (DH frame 0), named in the header
    tool_frame: wam_tool
    frame_id: ""
