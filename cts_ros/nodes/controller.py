"""``controller``: CTS at a fixed rate over ROS 2 topics (``ros2 run cts_ros controller``).

Topics (relative names, so they follow the node's namespace and remappings):
  sub  joint_states      sensor_msgs/JointState         matched by joint name; extra joints ignored
  sub  obstacles         geometry_msgs/PoseArray        obstacle poses by index of obstacle_shapes, in any URDF frame
  sub  goal_pose         geometry_msgs/PoseStamped      starts a straight-line task from the current tip pose; any
                                                        URDF frame
  pub  joint_commands    std_msgs/Float64MultiArray     command_out_type float64_multi_array (default): joint
                                                        positions in joint_names order, one per control tick
  pub  joint_trajectory  trajectory_msgs/JointTrajectory  command_out_type joint_trajectory: the same command as a
                                                        one-point trajectory (positions, velocities, one period)
  pub  ~/status          std_msgs/String (JSON)         mode, phase, the goals' lifecycle, every figure
  pub  ~/goal_status     action_msgs/GoalStatusArray    the last goals' lifecycle (transient local)
  pub  ~/tip_pose        geometry_msgs/PoseStamped      the measured tip in the base frame, stamped with its state
  pub  robot_description std_msgs/String                the URDF (transient local, as robot_state_publisher)
  pub  /diagnostics      diagnostic_msgs/DiagnosticArray  health, at diagnostics_rate_hz (1 Hz)
  pub  ~/markers         visualization_msgs/MarkerArray obstacles, nearest-point segments, the task path
  srv  ~/stop            std_srvs/Trigger               cancel the task and hold the current pose (a joint move brakes)
  srv  ~/go_home         std_srvs/Trigger               a joint move to home_position (refused with the reason)
  sub  ~/joint_goal      sensor_msgs/JointState         a joint move to these positions, by joint name (a refusal:
                                                        ~/status goal_rejection)

Frames: a goal or an obstacles message may be in any frame of the robot's URDF (pinocchio, no tf): a frame fixed
to the base (wam_shoulder: libbarrett's base frame, 0.346 m above the mounting plate wam_base) as it is; a frame
that moves with the arm (a link, the tool frame) where the latest measured joint state puts it when the message
is checked (obstacles then stay where that put them in the base frame).

Time: the wall clock on a real arm; with ``use_sim_time`` (a simulated arm publishing ``/clock``) the loop ticks on
the simulation's clock and every timeout, age and stamp is in simulated time, so a slow host changes how long a
run takes, not what the arm does.

Threads: the control loop (its own thread with absolute deadlines: a tick never waits for a callback; it takes
the joint states itself and, with publish_at_deadline, publishes at each deadline the command the tick before
computed), the executor (obstacles, goals, timers, the service), the goal checker (IK), and the decision worker
(a child process: Algorithm 2 rollouts, ahead of the loop). All of them but the worker share Python's GIL: the
loop runs SCHED_FIFO at loop_priority and the others just below it (see config/controller.yaml).
The math is in cts_ros.core; the per-tick logic in cts_ros.controller.
"""
from __future__ import annotations

import math
import sys
import threading
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseArray, PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.parameter import Parameter
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.clock import JumpThreshold
from rclpy.duration import Duration
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from ._cli import help_requested, print_help
from ._markers import clearance_marker, obstacle_markers, path_marker
from ._moves import MoveServices
from ._outputs import ControllerOutputs
from ._executor import freeze_startup_objects, own_clock, spin_until_shutdown, unknown_overrides
from ._params import SaysWhen, describe, refused
from ._waitset import give_back_to_executor, take_from_executor, take_messages
from ..controller.approach import scenario_start
from ..controller.config import (CTS_KNOBS, PARAM_INFO, PARAM_NAMES, ControllerConfig, apply_start_task,
                                 effective_values, live_change)
from ..controller.core import ControlCore
from ..controller.status import MOVING
from ..controller.inputs import frame_in_base, parse_goal, parse_joint_state, parse_obstacles, poses_to_base, reachable
from ..errors import ConfigError, InputError
from ..core import scenario as _scenario  # noqa: F401 - at start-up, not in the first goal check (loop running)
from ..core.model import load_robot
from ..names import GOAL_POSE, JOINT_STATES, MARKERS, OBSTACLES
from ..rt import DeadlineLoop, LoopStats, set_fifo, set_fifo_all

CATCH_UP = 4  # periods: a tick later than this drops the deadlines it missed (cts_ros.rt's catch-up rule)


def _stamp_s(stamp) -> float:
    return stamp.sec + 1e-9 * stamp.nanosec


class ControllerNode(MoveServices, SaysWhen, ControllerOutputs, Node):
    def __init__(self) -> None:
        super().__init__("controller")
        dyn = ParameterDescriptor(dynamic_typing=True)
        for name in PARAM_NAMES:
            self.declare_parameter(name, None, dyn)
        unknown = unknown_overrides(self, PARAM_NAMES)
        if unknown:
            raise ConfigError(f"unknown parameter(s): {', '.join(unknown)}")
        values = {n: self.get_parameter(n).value for n in PARAM_NAMES}
        start_goal = None
        scenario = apply_start_task(values)
        cfg, robot = ControllerConfig.from_params(values)
        if scenario is not None:
            start_goal = lambda q: scenario_start(robot, scenario, q)  # noqa: E731  (approach first if away)
        self.cfg = cfg
        self.robot = robot
        make_robot = lambda: load_robot(cfg.robot, tip_frame=cfg.tip_frame, task=cfg.task)  # noqa: E731
        self.goal_robot = make_robot()  # the goal checker's own model (pinocchio Data is per thread)
        self.frames_robot = make_robot()  # the executor's (obstacle frames, the tip pose)
        self._latest_state = None  # (q, header stamp) of the newest valid joint state (the loop writes it)
        # simulated time (use_sim_time: the simulated arm's /clock): the loop ticks on it, every freshness, age
        # and latency is measured in it, and a tick that needs the decision worker waits for it (the simulated
        # clock waits for this loop); the wall clock otherwise
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        if not self.sim_time and cfg.host_check:
            # a real arm: a host too slow for the rate says so before anything moves
            from ..controller.host import host_speed_check, measure_step_cost

            cost = measure_step_cost(cfg, robot)
            # CPU time: the host's speed, not a moment of load from another process
            why = host_speed_check({**cost, "p99": cost["cpu_p99"]}, cfg.rate_hz)
            if why:
                raise ConfigError(f"host too slow: {why}")
            self.get_logger().info(f"host check: control step {cost['cpu_median'] * 1e6:.0f} us median, "
                                   f"{cost['cpu_p99'] * 1e6:.0f} us p99 (CPU), period {cfg.dt * 1e3:g} ms")
        self.core = ControlCore(cfg, robot, make_robot, start_goal, sim_time=self.sim_time)
        if self.core.worker.setup_error:
            self.get_logger().warning(self.core.worker.setup_error)
        # the parameters say what is in effect: the defaults of those not given, start_task's scenario's knobs
        self._values = effective_values(values)  # a live change is checked on these merged with it
        self.set_parameters([Parameter(k, value=self._values[k]) for k in PARAM_NAMES if self._values[k] is not None
                             and (values[k] is None or (scenario is not None and k in CTS_KNOBS))])
        describe(self, PARAM_INFO)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.stats = LoopStats()
        self._index_cache: dict = {}
        self._marker_cache: dict = {}

        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # best effort matches both reliable and best-effort state publishers
        self._state_sub = self.create_subscription(JointState, JOINT_STATES, self._on_joint_state,
                                                   qos_profile_sensor_data)
        # the loop takes the joint states itself at each tick (see take_from_executor)
        self._states_in_loop = take_from_executor(self, self._state_sub)
        self.create_subscription(PoseArray, OBSTACLES, self._on_obstacles, reliable)
        self.create_subscription(PoseStamped, GOAL_POSE, self._on_goal, reliable)
        self._setup_outputs()  # the command, status, goal status, health, tip pose, robot_description
        self.marker_pub = self.create_publisher(MarkerArray, MARKERS, reliable)
        self.create_service(Trigger, "~/stop", self._on_stop)
        self._init_moves(reliable, make_robot)
        if cfg.markers_rate_hz > 0:
            self.create_timer(1.0 / cfg.markers_rate_hz, self._publish_markers)
        self._time_cv = threading.Condition()
        if self.sim_time:
            ros_clock = self.get_clock()
            self._now = lambda: ros_clock.now().nanoseconds * 1e-9  # noqa: E731
            self._wall = self._now
            # one jump callback for the node's life: each /clock update wakes a loop waiting for its deadline
            self._jump_handle = ros_clock.create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None, on_clock_change=True),
                post_callback=self._on_time_jump)
            # the loop takes /clock itself (see own_clock)
            clock = own_clock(self)
            self._clock_waiter = None if clock is None else clock[0]
            if clock is not None:
                self._clock_sub, self._clock_feed = clock[1], clock[2]
        else:
            self._now, self._wall = time.monotonic, time.time
        self._running = False
        self._loop_thread = threading.Thread(target=self._loop, name="cts-control-loop", daemon=True)
        # goal checks (IK, tens of ms for an unreachable goal) run off the executor, so state callbacks keep up
        self._goal_cv = threading.Condition()
        self._goal_msg: PoseStamped | None = None
        self._goal_thread = threading.Thread(target=self._goal_checker, name="cts-goal-check", daemon=True)
        self.get_logger().info(
            f"robot {robot.name} ({robot.n} joints, task {robot.task}), {cfg.rate_hz:g} Hz, method "
            f"{cfg.params.method}, {len(cfg.shapes)} obstacle shape(s), max step "
            f"{np.array2string(cfg.max_step, precision=4, separator=', ')} rad per joint, max tracking error "
            f"{cfg.max_tracking_error:g} rad")

    def _on_set_parameters(self, params: list[Parameter]):
        """``ros2 param set``: checked with the start-up code (config.live_change); applied at once or from the
        next task, as the result's reason says, or refused with the reason (read-only ones rclpy refuses)."""
        changes = {p.name: p.value for p in params}
        try:
            cfg, when = live_change(self._values, changes, self.robot)
        except ConfigError as exc:
            return refused(str(exc))
        self.core.reconfigure(cfg)
        self._values.update(changes)
        self.get_logger().info(f"parameters {', '.join(changes)} set: {when}")
        return self.accepted(when)

    # --- the control loop ------------------------------------------------------------------------------
    def raise_priorities(self) -> None:
        """With loop_priority > 0, every other thread of this process (executor, DDS receive threads, the decision
        worker's pipes; the goal checker sets its own when it starts) runs SCHED_FIFO at loop_priority - 1, the
        loop at loop_priority. Any of them may hold the GIL the loop needs next: one preempted by another process
        (say the arm's driver just below the loop) would hold up the loop for as long as it is kept off the CPU.
        The decision worker is a separate process with normal scheduling."""
        if self.cfg.loop_priority <= 0:
            return
        why = set_fifo_all(self._helper_priority())
        if why:
            self.get_logger().warning(f"real-time priority not applied ({why}): normal scheduling")

    def _helper_priority(self) -> int:
        return max(1, self.cfg.loop_priority - 1)

    def start_loop(self) -> None:
        self._running = True
        self._loop_thread.start()
        self._goal_thread.start()

    def stop_loop(self) -> None:
        self._running = False
        with self._goal_cv:
            self._goal_cv.notify()
        if self._loop_thread.is_alive():
            self._loop_thread.join(timeout=2.0)
        self.core.stop_workers()

    def _on_time_jump(self, _jump) -> None:
        with self._time_cv:
            self._time_cv.notify_all()

    def _wait_until(self, deadline: float) -> None:
        """Simulated time: block until the clock reaches ``deadline`` (or the node stops)."""
        now = self._now
        waiter = self._clock_waiter
        if waiter is not None:
            while self._running and now() < deadline:
                if waiter.wait(0.1):
                    got = take_messages(self._clock_sub)
                    if got:
                        self._clock_feed(got[-1][0])   # the node's clock (timers, stamps) moves with it
            return
        with self._time_cv:
            while self._running and now() < deadline:
                self._time_cv.wait(0.1)

    def _loop(self) -> None:
        cfg = self.cfg
        if cfg.loop_priority > 0:
            why = set_fifo(cfg.loop_priority)
            if why is None:
                self.get_logger().info(f"control loop thread: SCHED_FIFO priority {cfg.loop_priority}")
            else:
                self.get_logger().warning(f"loop_priority {cfg.loop_priority} not applied ({why}): the control "
                                          "loop runs with normal scheduling")
        period = 1.0 / cfg.rate_hz
        at_deadline = cfg.publish_at_deadline
        clock, wall_clock, sim = self._now, self._wall, self.sim_time
        msg = None  # the outputs keep their own message (command_out_type)
        stats = self.stats
        pending = None  # publish_at_deadline: (command, state age, wall time) computed by the tick before
        wait_until = None
        if sim:
            self._wait_until(1e-9)  # the first /clock: simulated time starts when the simulation runs
            # the simulation's clock: no wall-clock deadline, no busy wait. Half a period early: the clock arrives
            # in whole nanoseconds and the deadline is a sum of float periods, so "exactly at the deadline" can
            # read a hair before it, and a tick the driver's lockstep waits for would be missed
            wait_until = lambda deadline: self._wait_until(deadline - 0.5 * period)  # noqa: E731
        # the wall clock: the last loop_wake_ahead on the clock (waking up, and getting the GIL, is not in the
        # period). A late tick is caught up on (the command rate, and the task's duration, hold through short
        # delays; every message is still one step <= max_step) up to CATCH_UP periods, beyond which the missed
        # deadlines are dropped rather than a burst of steps sent
        loop = DeadlineLoop(period, first=clock() + period, clock=clock, catch_up=CATCH_UP,
                            wake_ahead=cfg.loop_wake_ahead, wait_until=wait_until, stats=stats)
        while self._running and rclpy.ok(context=self.context):
            start = loop.wait()
            if at_deadline and pending is not None:
                # the command computed by the last tick goes out first, at the deadline: how long a tick
                # computes (and how that varies) does not move the publication
                if not self._publish_command(msg, *pending):
                    break
                pending = None
            if self._states_in_loop:
                self._take_joint_states()
            wall = wall_clock()
            try:
                cmd = self.core.tick(start, wall)
            except Exception as exc:  # noqa: BLE001 - the core already holds on errors; this is the last net
                self.get_logger().error(f"control tick failed: {exc}", throttle_duration_sec=1.0)
                cmd = self.core.snapshot_command()
            if cmd is not None:
                if at_deadline:
                    pending = (cmd, self.core.status.state_age, wall)
                elif not self._publish_command(msg, cmd, self.core.status.state_age, wall):
                    break
            stats.tick_done(start, clock())

    def _publish_command(self, msg: None, cmd: np.ndarray, age: float, wall: float) -> bool:
        """Publish one command (as command_out_type says); False if the context is shutting down. ``age``: the
        joint state's age when the command was computed at ``wall`` (the latency reported is from the state's
        stamp to this publication)."""
        try:
            self._send_command(cmd)
        except Exception:  # noqa: BLE001 - the context is shutting down
            if not rclpy.ok(context=self.context):
                return False
            raise
        if math.isfinite(age):
            self.stats.add_latency(age + self._wall() - wall)
        return True

    # --- inputs ----------------------------------------------------------------------------------------
    def destroy_node(self) -> None:
        if getattr(self, "_clock_waiter", None) is not None:
            give_back_to_executor(self, self._clock_sub)
        if self._states_in_loop:
            give_back_to_executor(self, self._state_sub)  # destroyed with the node, as usual
        super().destroy_node()

    def _take_joint_states(self) -> None:
        """Every joint state received since the last tick, in order (the loop thread; see take_from_executor)."""
        sim = self.sim_time
        for msg, info in take_messages(self._state_sub):
            if sim:
                self._on_joint_state(msg)  # its stamp is the simulated instant it was measured
                continue
            now, wall = time.monotonic(), time.time()
            received = info.get("received_timestamp", 0) * 1e-9 if isinstance(info, dict) else 0.0
            # its reception time on the monotonic clock (it waited in the reader's queue since)
            rx = now - max(0.0, wall - received) if received > 0 else now
            self._on_joint_state(msg, rx)

    def _on_joint_state(self, msg: JointState, rx: float | None = None) -> None:
        if rx is None:
            st = msg.header.stamp
            # simulated time: a state is as old as its stamp says (the simulation stamps the instant it measured)
            rx = (st.sec + 1e-9 * st.nanosec) if self.sim_time and (st.sec or st.nanosec) else self._now()
        try:
            q = parse_joint_state(msg.name, msg.position, self.cfg.joint_names, self._index_cache)
        except InputError as exc:
            self.core.status.rejected_joint_states += 1
            self.get_logger().warning(f"joint_states ignored: {exc}", throttle_duration_sec=2.0)
            return
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        self._latest_state = (q, msg.header.stamp)  # frames that move with the arm, the tip pose
        self.core.on_joint_state(q, rx, stamp)

    def _on_obstacles(self, msg: PoseArray) -> None:
        try:
            poses = [((p.position.x, p.position.y, p.position.z),
                      (p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w)) for p in msg.poses]
            pos, rot = parse_obstacles(poses, len(self.cfg.shapes))
            frame = msg.header.frame_id
            if frame not in ("", self.cfg.base_frame):  # another frame of the URDF (no tf)
                latest = self._latest_state
                T = frame_in_base(self.frames_robot, frame, self.cfg.base_frame, None if latest is None else latest[0])
                pos, rot = poses_to_base(T, pos, rot)
        except InputError as exc:
            self.core.status.rejected_obstacles += 1
            self.get_logger().warning(f"obstacles rejected, keeping the previous set: {exc}",
                                      throttle_duration_sec=2.0)
            return
        self.core.on_obstacles(pos, rot)

    def _on_goal(self, msg: PoseStamped) -> None:
        with self._goal_cv:
            if self._goal_msg is not None:  # superseded before it was checked
                self.core.status.rejected_goals += 1
                self.core.status.goal_rejection = "superseded by a newer goal"
                self.core.status.goals.rejected(self._goal_stamp(self._goal_msg), "superseded by a newer goal")
            self._goal_msg = msg
            self._goal_cv.notify()

    def _goal_checker(self) -> None:
        if self.cfg.loop_priority > 0:  # it holds the GIL through IK: see raise_priorities
            set_fifo(self._helper_priority())  # if refused, raise_priorities already said so
        while self._running:
            with self._goal_cv:
                while self._goal_msg is None and self._running:
                    self._goal_cv.wait(timeout=0.5)
                msg, self._goal_msg = self._goal_msg, None
            if msg is not None:
                try:
                    self._check_goal(msg)
                except Exception as exc:  # noqa: BLE001 - a goal must never take the node down
                    self.core.status.rejected_goals += 1
                    self.core.status.goal_rejection = f"goal check failed: {exc}"
                    self.core.status.goals.rejected(self._goal_stamp(msg), self.core.status.goal_rejection)

    def _check_goal(self, msg: PoseStamped) -> None:
        s = self.core.status
        try:
            why = self.core.can_accept_goal()
            if why:
                raise InputError(why)
            p, o = msg.pose.position, msg.pose.orientation
            latest = self._latest_state
            goal = parse_goal(msg.header.frame_id, self.cfg.base_frame, (p.x, p.y, p.z), (o.x, o.y, o.z, o.w),
                              robot=self.goal_robot, q=None if latest is None else latest[0])
            reachable(self.goal_robot, goal, self.core.snapshot_command())
        except InputError as exc:
            s.rejected_goals += 1
            s.goal_rejection = str(exc)
            s.goals.rejected(self._goal_stamp(msg), str(exc))
            self.get_logger().warning(f"goal rejected: {exc}", throttle_duration_sec=0.5)
            return
        s.goal_rejection = ""
        self.get_logger().info(f"goal accepted: {np.round(goal.translation, 4).tolist()} (in {self.cfg.base_frame})")
        s.goals.accepted(goal, self._goal_stamp(msg))
        self.core.on_goal(goal)

    def _goal_stamp(self, msg: PoseStamped) -> float:
        """A goal's stamp in the goal lifecycle: its header stamp, else now (the node's clock)."""
        t = _stamp_s(msg.header.stamp)
        return t if t > 0 else self.get_clock().now().nanoseconds * 1e-9

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        had_task = self.core.mode in MOVING
        self.core.request_stop()
        response.success = True
        response.message = "task cancelled: holding the current pose" if had_task else "no task: holding"
        return response

    # --- outputs ---------------------------------------------------------------------------------------
    def _log_events(self) -> None:
        """The core's notes for the log (ControlCore.events), logged here, off the loop thread."""
        ev = self.core.events
        log = self.get_logger()
        while ev:
            level, text = ev.popleft()
            (log.error if level == "error" else log.warning if level == "warn" else log.info)(text)

    def _publish_markers(self) -> None:
        """Obstacles, nearest-point segments, the task path. The obstacles' and the path's markers are built
        once per obstacle set and per task (building a message field by field costs tens of microseconds of
        Python each, all of it holding the GIL the loop needs); the segments each time."""
        s = self.core.status
        stamp = self.get_clock().now().to_msg()
        cache = self._marker_cache
        obstacles, traj, frame = s.obstacles, s.traj, self.cfg.base_frame
        if cache.get("obstacles_of") is not obstacles:
            cache["obstacles"], cache["obstacles_of"] = obstacle_markers(frame, obstacles), obstacles
        if "path" not in cache or cache.get("path_of") is not traj:
            cache["path"], cache["path_of"] = path_marker(frame, traj), traj
        out = MarkerArray(markers=[*cache["obstacles"], clearance_marker(frame, s.st, self.core.cfg.params.h_threshold),
                                   cache["path"]])
        for m in out.markers:
            m.header.stamp = stamp
        self.marker_pub.publish(out)


def main(argv: list[str] | None = None) -> int:
    if help_requested(argv):
        return print_help("controller", __doc__, 'config/controller.yaml')
    rclpy.init(args=sys.argv if argv is None else argv)
    try:
        node = ControllerNode()
    except ConfigError as exc:
        print(f"controller: bad parameter: {exc}", file=sys.stderr, flush=True)
        rclpy.try_shutdown()
        return 2
    # the loop thread shares the GIL with the executor (and the goal checker): a thread waiting for the GIL asks
    # the holder to let go after this interval (Python's default 5 ms would be more than a period)
    sys.setswitchinterval(node.cfg.switch_interval)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    node.raise_priorities()
    freeze_startup_objects()
    node.start_loop()
    try:
        spin_until_shutdown(executor, node)  # the control loop holds meanwhile if the executor stumbles
    finally:
        node.stop_loop()
        executor.shutdown(timeout_sec=1.0)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
