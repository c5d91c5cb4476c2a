"""ControlCore: the state machine the control loop runs once per tick (no rclpy here, so all of it is unit tested
without DDS).

It never waits for the decision worker on the wall clock: a step that needs a decision not yet made is held (the
hold is published) and counted in ``decision_wait_ticks``; a new task starts moving once ``start_lead_steps`` are
planned ahead, so an early decision is ready when its step comes. A decision made against an older obstacle set
is rolled out again against the new one (``rechecks``), the arm holding meanwhile; if it now collides, Algorithm 1
decides afresh at that step. Decision latency: ticks from the start of a decision's computation to its result
(``decision_latency_ticks``); ``decision_lead_ticks``: ticks the result was ready before the loop used it.

Joint moves (``~/go_home``, ``~/joint_goal``) and the approach to start_task's start run as ruckig profiles
(``moves``, ``move_loop.MoveLoop``, a mixin of this class). A goal_pose task runs with ``task_timing`` (smooth by
default: ramps from and to rest); a TaskSpec (start_task's scenario) with the paper's constant per-step velocity.

The loop integrates the *commanded* position (the usual resolved-rate scheme for position-controlled arms): the
first command is the measured position, exactly; if it rests up to LIMIT_SLACK past the joint limits (the WAM home
pose's J4), the following commands bring each such joint in at its velocity limit (max_step per tick, reported)
before any task starts; measured states are then used for freshness (``state_timeout``), to check that the arm
follows (a task is aborted, holding, beyond ``max_tracking_error``) and for ``goal_reached`` / ``done`` (the
measured tip within the goal tolerance after the last command), not fed back into the integration, so a late or
jittery state cannot make the command jump.
"""
from __future__ import annotations

import collections
import dataclasses
import math
import threading
import time
from typing import Any, Callable

import numpy as np
import pinocchio as pin

from ..core.distance import DistanceField
from ..core.model import Robot
from ..core.strategy import Planner
from ..core.trajectory import LineTrajectory, error_norms
from .approach import Approach, TaskSpec
from .config import ControllerConfig
from .inputs import task_line, task_point
from .hold_loop import HoldLoop
from .move_loop import MoveLoop
from .obstacle_stream import ObstacleStream
from .moves import MoveRequest
from .safety import LIMIT_SLACK, IntoLimits, safe_command, velocity_limited
from .status import MOVING, GoalState, Mode, Phase, Status
from .worker import SIM_WORKER_WAIT_S, DecisionResult, Job, Period, WorkerBase, copy_obstacles, make_worker

# s: after a task's last step the command holds until the measured tip is within the goal tolerance (goal_reached,
# done); a driver's PID lags a few hundredths of a rad at speed and needs a moment to close the gap
SETTLE_TIMEOUT = 5.0


class ControlCore(MoveLoop, HoldLoop, ObstacleStream):
    """Everything the control loop does per tick, independent of ROS.

    Inputs arrive from other threads through the ``on_*`` methods (cheap, under a lock); ``tick`` runs on the
    loop thread only and returns the command to publish.

    Args:
        cfg: the configuration.
        robot: the loop's robot (its velocity limits are set to the configured ones).
        robot_factory: makes another model of the same robot (the thread worker's own: pinocchio Data is not
            thread-safe).
        start_goal: ``start_task``: a callable of the first command giving the first task (TaskSpec or Approach).
        sim_time: simulated time (the arm's clock waits for this loop): a tick that needs the worker waits for it.
    """

    def __init__(self, cfg: ControllerConfig, robot: Robot, robot_factory: Callable[[], Robot],
                 start_goal: Any = None, sim_time: bool = False) -> None:
        self.cfg = cfg
        # simulated time (a simulated arm's clock, which waits for this loop): a tick that needs the worker (its
        # plan-ahead before a start, a decision) waits for it, up to this many wall seconds, instead of holding
        # the arm; the clock stands still meanwhile, so the worker costs no simulated time and a slow host changes
        # nothing the arm does. 0 (the wall clock, a real arm): never block, hold and count the wait
        self.worker_wait = SIM_WORKER_WAIT_S if sim_time else 0.0
        # every model the planners run on carries the per-joint limits (the worker's too, so both plan alike)
        self.robot = robot = velocity_limited(robot, cfg.max_joint_velocity)
        vmax = cfg.max_joint_velocity.copy()
        factory = lambda: velocity_limited(robot_factory(), vmax)  # noqa: E731
        self._factory, self._sim_time = factory, sim_time
        # a live change of the CTS knobs (reconfigure): the params and the decision worker (started with them) that
        # the next task or approach takes (guarded by _lock)
        self._next_params: Any = None
        self._next_worker: WorkerBase | None = None
        # things worth one log line (level, text), for the node to log off the loop thread
        self.events: collections.deque[tuple[str, str]] = collections.deque(maxlen=100)
        p = cfg.params
        self.field = DistanceField.from_params(robot, [], p)
        self.lower, self.upper = robot.lower, robot.upper
        self.max_step = cfg.max_step
        self.status = Status()
        self.ticks = 0
        self._lock = threading.Lock()
        # inputs (guarded by _lock)
        self._q_meas: np.ndarray | None = None
        self._rx_time = -math.inf
        self._stamp = math.nan
        self._pending_obstacles: tuple[np.ndarray, np.ndarray] | None = None
        self._pending_goal: Any = None
        self._stop_request = False
        # loop state
        self.q_cmd: np.ndarray | None = None
        init = cfg.initial_obstacles()
        self.obstacles_known = init is not None
        self.field.set_obstacles(init if init is not None else cfg.shape_obstacles())
        self.version = 0
        self.task_id = 0
        self.traj: LineTrajectory | None = None
        self.goal = None
        self.planner: Planner | None = None
        self.t = 0
        self.period: Period | None = None
        self.mode = Mode.IDLE
        self.phase = Phase.NONE
        self.fault = False
        self._init_moves()
        self._init_hold()  # hold_avoidance (hold_loop)
        self._init_stream()  # the obstacle stream's tracker and the plan's assumption (obstacle_stream)
        self.obstacles_tick = 0  # the tick the current obstacle set arrived
        self._void_tick: tuple[int, int] | None = None  # (plan_version, tick) of the obstacles that voided the plan
        self._settle_from = 0  # phase SETTLING: the tick the task's last step was sent
        self._q_now: np.ndarray | None = None  # the measured position this tick
        self._abort_reason = ""  # mode 'fault': why the task was aborted
        self._requested: tuple | None = None  # (task_id, version, t) of the job posted for a decision at t
        # while the first command (the measured position) is outside the joint limits: the commands bringing it
        # in. ~/stop does not stop them (holding outside the limits is not a safe state to keep); stale states
        # pause them (the tick holds)
        self._into_limits: IntoLimits | None = None
        self._idle_every = max(1, int(cfg.rate_hz / 10))
        self._dirty = True
        self.status.obstacles = copy_obstacles(self.field.obstacles)
        self.obstacle_snapshot = (self.version, self.status.obstacles)
        self._start_goal = start_goal
        self.worker: WorkerBase = make_worker(cfg, factory, lambda: self.ticks, sim_time)
        self.worker.start()  # now, not in a tick: spawning a process takes a while

    # --- live parameter changes (any thread) -----------------------------------------------------------
    def reconfigure(self, cfg: ControllerConfig) -> None:
        """A checked live change (``config.live_change``; robot, joints, rate and worker kind unchanged).

        The per-tick checks (max_tracking_error, stop_clearance, state_timeout, tolerances) use ``cfg`` from the
        next tick; task_speed, approach_velocity and start_lead_steps are read when a task starts anyway. The CTS
        knobs are held by the running task's planner, the distance field and the decision worker, so they apply
        from the next task (or approach): a new worker starts with them now (a process takes a moment) and
        replaces the old one then.

        Args:
            cfg: the new configuration.
        """
        with self._lock:
            params_now = self._next_params if self._next_params is not None else self.cfg.params
            self.cfg = dataclasses.replace(cfg, params=self.cfg.params)
            if cfg.params == params_now:
                return
        worker = make_worker(cfg, self._factory, lambda: self.ticks, self._sim_time)
        worker.start()
        if worker.setup_error:
            self.events.append(("warn", worker.setup_error))
        with self._lock:
            old, self._next_worker, self._next_params = self._next_worker, worker, cfg.params
        if old is not None:
            threading.Thread(target=old.stop, name="cts-worker-stop", daemon=True).start()

    def _take_next_params(self) -> None:
        """At a task's or an approach's start (loop thread): the CTS knobs of a live change, and their worker."""
        with self._lock:
            params, worker = self._next_params, self._next_worker
            self._next_params = self._next_worker = None
            if params is None:
                return
            self.cfg = dataclasses.replace(self.cfg, params=params)
        old, self.worker = self.worker, worker
        self.field = DistanceField.from_params(self.robot, self.field.obstacles, params)
        threading.Thread(target=old.stop, name="cts-worker-stop", daemon=True).start()  # it may wait a second
        self.events.append(("info", "the CTS parameters of a live change apply from this task"))

    def stop_workers(self) -> None:
        """Stop the decision worker (and one started for a pending change)."""
        with self._lock:
            nxt, self._next_worker, self._next_params = self._next_worker, None, None
        self.worker.stop()
        if nxt is not None:
            nxt.stop()

    # --- inputs (any thread) ---------------------------------------------------------------------------
    def on_joint_state(self, q: np.ndarray, rx_time: float, stamp: float) -> None:
        """A joint state (any thread).

        A state whose nonzero stamp is not newer than the last one is the same (or an older) measurement again, e.g.
        a stuck publisher re-sending it: it does not count as fresh, so a frozen arm state ends in ``fault``.

        Args:
            q: (n,) positions in joint_names order.
            rx_time: when it was received (the loop's clock).
            stamp: its header stamp (0: unstamped).
        """
        with self._lock:
            if stamp > 0 and self._stamp > 0 and not stamp > self._stamp:
                return
            self._q_meas, self._rx_time, self._stamp = q, rx_time, stamp

    def on_obstacles(self, positions: np.ndarray, rotations: np.ndarray) -> None:
        """New obstacle poses (any thread), applied at the next tick.

        Args:
            positions: (k, 3).
            rotations: (k, 3, 3).
        """
        with self._lock:
            self._pending_obstacles = (positions, rotations)

    def on_goal(self, goal) -> None:
        """A checked goal (any thread), started at the next tick.

        Args:
            goal: an SE3 goal pose, a TaskSpec or an Approach.
        """
        with self._lock:
            self._pending_goal = goal

    def request_stop(self) -> None:
        """Cancel the task (and a pending goal) at the next tick; the arm holds (any thread)."""
        with self._lock:
            self._stop_request = True
            self._pending_goal = None

    def snapshot_command(self) -> np.ndarray | None:
        """A copy of the last command (any thread).

        Returns:
            (n,) the command, or None before the first.
        """
        q = self.q_cmd
        return None if q is None else q.copy()

    def can_accept_goal(self) -> str | None:
        """Why a goal cannot be accepted now (any thread).

        Returns:
            The reason, or None.
        """
        if self.q_cmd is None:
            return "no valid joint state has arrived yet"
        if self.fault:
            return "joint states are stale (fault)"
        te = self.status.tracking_error
        if te > self.cfg.max_tracking_error:
            return (f"the arm is not following the commands (tracking error {te:.3g} rad > max_tracking_error "
                    f"{self.cfg.max_tracking_error:g} rad)")
        if not self.obstacles_known and self._pending_obstacles is None:
            return "no obstacles message yet (obstacle_shapes have no initial poses)"
        return self._move_running()

    # --- one control tick (loop thread) ----------------------------------------------------------------
    def tick(self, now: float, wall: float | None = None) -> np.ndarray | None:
        """One control tick (the loop thread only).

        Args:
            now: the loop's clock, seconds (freshness, compared with ``rx_time``).
            wall: the clock of the states' header stamps (for the reported state age).

        Returns:
            The command to publish; None: publish nothing (no valid joint state yet).
        """
        self.ticks += 1
        with self._lock:
            q_meas, rx, stamp = self._q_meas, self._rx_time, self._stamp
        s = self.status
        fresh = q_meas is not None and now - rx <= self.cfg.state_timeout
        if self.q_cmd is None:
            return self._first_command(q_meas if fresh else None)
        into = self._into_limits is not None
        with self._lock:
            obstacles, self._pending_obstacles = self._pending_obstacles, None
            if into:
                goal = None  # it waits (kept pending) until every joint is inside its limits
            else:
                goal, self._pending_goal = self._pending_goal, None
            stop, self._stop_request = self._stop_request, False
        if self._start_goal is not None and self.obstacles_known and goal is None and not into:
            # start_task: a callable of the first measured position
            goal, self._start_goal = self._start_goal(self.q_cmd), None
        s.state_age = (wall - stamp) if (wall is not None and math.isfinite(stamp) and stamp > 0) else now - rx
        if q_meas is not None:
            s.tracking_error = te = float(np.max(np.abs(q_meas - self.q_cmd)))
            if te > s.tracking_error_max:
                s.tracking_error_max = te
        self._q_now = q_meas
        if self.fault and fresh:
            s.reason = self._abort_reason if self.mode == Mode.FAULT else ""  # fresh states: a paused task resumes
        self.fault = not fresh
        if obstacles is not None:
            self.observe_obstacles(now, obstacles[0])
            try:
                self._apply_obstacles(*obstacles)
            except Exception as exc:  # noqa: BLE001 - keep the previous set
                s.rejected_obstacles += 1
                s.reason = f"obstacles rejected: {type(exc).__name__}: {exc}"
        if stop and not self._stop_move():
            self.hold_stop()  # a hold starts afresh from here
            self._cancel("stopped")
        if goal is not None:
            try:
                self._start_task(goal)
            except Exception as exc:  # noqa: BLE001 - a goal that cannot become a task is rejected, not fatal
                s.rejected_goals += 1
                s.goal_rejection = f"cannot start the task: {type(exc).__name__}: {exc}"
                s.goals.ended(GoalState.REJECTED, s.goal_rejection)
                self._cancel("goal rejected")
        if self.fault:
            s.state, s.reason = Mode.FAULT, f"joint_states older than state_timeout ({self.cfg.state_timeout:g} s)"
            return self.q_cmd  # hold; the task (if any) is paused and resumes when fresh states return
        if self.mode in MOVING and s.tracking_error > self.cfg.max_tracking_error:
            self._abort_not_following(s.tracking_error)
        q_next = self.q_cmd
        nxt = self._next_params
        if self.mode not in MOVING and not into and nxt is not None and (nxt.hold_avoidance
                                                                       or self.cfg.params.hold_avoidance):
            # no task runs, and the hold (hold_loop) is or becomes wanted: the live change applies to it now
            self.hold_stop()
            self._take_next_params()
        hold = not into and self.hold_wanted()
        if not hold:
            self.hold_stop()
        if self.mode not in MOVING and not hold and (self.ticks % self._idle_every == 0 or self._dirty):
            # holding: distances for diagnostics and markers only, at ~10 Hz
            self._dirty = False
            st = self.field.evaluate(self.q_cmd, "none")
            s.st, s.hstar = st, st.hstar
            s.nearest_link = st.nearest_link + 1 if math.isfinite(st.hstar) else 0
        if into:
            q_next = self._into_limits.step()  # mode idle: no task runs meanwhile
        elif self.mode in MOVING:
            try:
                q_next = self._step()
            except Exception as exc:  # noqa: BLE001 - never crash the loop: hold and say why
                self._finish(Mode.NO_SOLUTION, f"internal error: {type(exc).__name__}: {exc}")
                q_next = self.q_cmd
        elif hold:
            try:
                q_next = self.hold_step()
            except Exception as exc:  # noqa: BLE001 - never crash the loop: hold still and say why
                self.hold_stop()
                self.mode = Mode.NO_SOLUTION
                self.status.reason = f"hold: internal error: {type(exc).__name__}: {exc}"
                self.events.append(("error", self.status.reason))
                q_next = self.q_cmd
        cmd, modified = safe_command(self.q_cmd, q_next, self.lower, self.upper, self.max_step)
        s.commands_filtered += int(modified and q_next is not self.q_cmd)
        self.q_cmd = cmd
        if into and np.all(cmd >= self.lower) and np.all(cmd <= self.upper):
            self._into_limits = None  # inside: a pending goal or start_task starts from the next tick
        s.state = self._hold_published if hold and self._hold is not None else self.mode
        return cmd

    # --- helpers ---------------------------------------------------------------------------------------
    def _first_command(self, q_meas: np.ndarray | None) -> np.ndarray | None:
        """The first command: the measured position ``q_meas`` (None: no fresh state yet), exactly."""
        s = self.status
        if q_meas is None:
            s.state = Mode.WAITING_FOR_STATE
            return None
        q_meas = np.array(q_meas, dtype=float)
        into = IntoLimits.of(q_meas, self.lower, self.upper, self.max_step)
        target = into.target
        clip = float(np.max(np.abs(target - q_meas)))
        if clip > LIMIT_SLACK:
            s.state, s.reason = Mode.WAITING_FOR_STATE, "measured position is outside the joint limits"
            return None
        # the first command is the measured position, exactly, even up to LIMIT_SLACK past the joint limits:
        # a joint out there is brought in at its velocity limit by the following ticks (IntoLimits),
        # never in one jump; goals and obstacles from the next tick, tasks once every joint is inside
        self.q_cmd = q_meas.copy()
        self.mode = s.state = Mode.IDLE
        s.reason = ""
        if clip > 0:
            out = np.flatnonzero(target != q_meas)
            n = into.ticks
            self._into_limits = into
            joints = ", ".join(f"{self.cfg.joint_names[j]} {q_meas[j]:.4g} "
                               f"{'>' if q_meas[j] > target[j] else '<'} {target[j]:.4g}" for j in out)
            ticks = int(n.max())
            s.first_command_clip = clip
            s.reason = (f"measured position outside the joint limits by {clip:.3g} rad ({joints}): "
                        f"brought in at the joint velocity limit over {ticks} ticks "
                        f"({ticks / self.cfg.rate_hz:.3g} s) before any task")
            self.events.append(("warn", f"first command: {s.reason}"))
        return self.q_cmd.copy()

    def _abort_not_following(self, te: float) -> None:
        """The measured arm is more than max_tracking_error from the command (a driver that rejects commands,
        e.g. an arm not activated, or lags far behind, or an arm held back): the task (approach, task or settle)
        is aborted and the current command held. It does not resume by itself: the arm, once it follows again,
        moves at most max_tracking_error (+ a step) to the held command, and nothing further without a new goal
        (accepted once the tracking error is back within max_tracking_error) or ~/stop."""
        self._abort_reason = (f"arm not following the commands (tracking error {te:.3g} rad > max_tracking_error "
                              f"{self.cfg.max_tracking_error:g} rad): task aborted, holding the last command")
        self._finish(Mode.FAULT, self._abort_reason)
        self.status.goal_reached = False
        self.events.append(("error", self._abort_reason))

    def _apply_obstacles(self, positions: np.ndarray, rotations: np.ndarray) -> None:
        obs = self.field.obstacles
        if self.obstacles_known and len(obs) == len(positions):
            dp = max((float(np.max(np.abs(o.position - positions[i]))) for i, o in enumerate(obs)), default=0.0)
            dr = max((float(np.max(np.abs(o.rotation - rotations[i]))) for i, o in enumerate(obs)), default=0.0)
            if max(dp, dr) <= self.cfg.obstacle_tolerance:
                return  # noise: keep the set (and every decision made against it)
        self.field.set_obstacle_poses(positions, rotations)
        self.obstacles_known = True
        self.version += 1
        self.obstacles_tick = self.ticks
        self._dirty = True
        self.status.obstacle_version = self.version
        self.status.obstacles = copy_obstacles(self.field.obstacles)
        self.obstacle_snapshot = (self.version, self.status.obstacles)  # one assignment: read whole by any thread
        self._recheck_move()
        if self.mode in MOVING and self._task_running():
            if not self.plan_void(positions, self.t) and np.allclose(rotations, [o.rotation for o in obs],
                                                                     rtol=0, atol=self.cfg.obstacle_tolerance):
                self.status.obstacle_updates_kept += 1  # within obstacle_recheck_tolerance of what the plan assumed
                return
            # anticipations made against another obstacle assumption are void; an active self motion is checked
            # again (an approach checks each of its steps against the current set itself, and has no job)
            self.plan_version += 1
            self._void_tick = (self.plan_version, self.ticks)
            recheck = self.period is not None and self.period.start <= self.t <= self.period.end
            self._post(recheck=recheck)

    def _task_running(self) -> bool:
        """A task's own steps (not an approach, not the wait for the arm after its last step) are due."""
        return self.phase in (Phase.PLANNING, Phase.RUNNING, Phase.RECHECK)

    def _post(self, recheck: bool = False) -> None:
        """Ask the worker to anticipate from (t, q_cmd); ``recheck``: first roll the active period out again."""
        if self.cfg.params.method != "cts" or not self._task_running():
            return
        path, v = self.assumed_path(self.t)
        # a recheck rolls the period out again (not the cheap moving.plan_collides on its remaining plan): the
        # loop computes each step against the latest obstacles, so what it will execute is not that plan
        self.worker.post(Job(self.task_id, self.plan_version, copy_obstacles(self.field.obstacles), self.traj,
                             self.t, self.q_cmd.copy(), self.period if recheck else None, recheck,
                             path if np.any(v) else None, hold_posture=self.planner.hold_posture))
        self.plan_assumes(path, self.t)
        self._requested = (self.task_id, self.plan_version, self.t) if recheck else None
        if recheck:
            self.phase = Phase.RECHECK
            self.period = None  # paused until the recheck returns as a decision at this step
        elif self.phase is Phase.RECHECK:
            self.phase = Phase.RUNNING

    def _start_task(self, goal: Any) -> None:
        """A new task: ``goal`` is an Approach, a TaskSpec or an SE3 goal pose (a line from the tip)."""
        self.hold_stop()  # a hold (hold_loop) ends when a task or move starts
        self.status.goals.started(goal)
        if isinstance(goal, Approach):
            self._start_approach(goal)
            return
        if isinstance(goal, MoveRequest):
            self._start_move(goal)
            return
        self.phase, self._move = Phase.NONE, None
        self._take_next_params()
        note = self.worker.recover()  # a failure during an earlier task must not fail this one
        if note:
            self.events.append(("warn", note))
        r = self.robot
        self.traj = task_line(r, self.q_cmd, goal, self.cfg)
        if self.cfg.task_timing == "smooth" and not isinstance(goal, TaskSpec):
            # a goal_pose: ramps from and to rest (task_ramp_time); a TaskSpec (start_task's scenario): the paper's
            self.traj = self.traj.smooth(self.cfg.task_ramp_time, self.cfg.dt)
        self.goal, n = self.traj.goal, self.traj.steps
        # its step limits are the per-joint velocity limits (velocity_limited) x dt x velocity_limit_scale (<= 0.999,
        # ControllerConfig), so a planned step never reaches max_step and the safety filter never clips one
        self.planner = Planner(r, self.field, self.cfg.params, self.traj)
        if self.planner.holding:  # a hold task (start_task's goal: hold): its posture to return to (core.hold)
            self.planner.hold_posture = self.q_cmd.copy()
        self.task_id += 1
        self.t = 0
        self.period = None
        self.mode = Mode.TRACKING
        # only CTS needs decisions (Algorithm 2); the baselines run without the worker
        go = self.cfg.start_lead_steps <= 0 or self.cfg.params.method != "cts"
        self.phase = Phase.RUNNING if go else Phase.PLANNING
        s = self.status
        s.goals_accepted += 1
        s.phase = s.motion = "task"
        s.steps, s.step, s.reason, s.goal_reached, s.progress = n, 0, "", False, 0.0
        s.position_error = s.orientation_error = math.nan
        s.traj = self.traj
        self._post()

    def _cancel(self, reason: str) -> None:
        self.status.goals.ended(GoalState.CANCELED, reason)  # the running goal, and one not started yet
        self.phase, self._move = Phase.NONE, None
        self.worker.cancel()
        self.traj = self.planner = None
        self.period = None
        self.mode = Mode.IDLE
        self.status.reason = reason

    def _finish(self, mode: Mode, reason: str) -> None:
        s = self.status
        s.goals.ended(GoalState.SUCCEEDED if mode == Mode.DONE and s.goal_reached else GoalState.ABORTED, reason)
        self.phase, self._move = Phase.NONE, None
        self.worker.cancel()
        self.period = None
        self.mode = mode
        self.status.reason = reason

    def _step(self) -> np.ndarray:
        """One tick of a running task (approach, task or settle): the next command (q_cmd: hold)."""
        if self.phase in (Phase.APPROACH, Phase.MOVE):
            return self._move_step()
        pl, s, q = self.planner, self.status, self.q_cmd
        st = pl.evaluate(q)
        s.st = st
        s.hstar = st.hstar
        s.nearest_link = st.nearest_link + 1 if math.isfinite(st.hstar) else 0
        if self.phase is Phase.SETTLING:
            return self._settle()
        if self.worker.error:
            self._finish(Mode.NO_SOLUTION, f"decision worker failed: {self.worker.error}")
            return q
        if self.phase is Phase.PLANNING:
            # start moving once the worker has planned start_lead_steps ahead (decisions included), so that a
            # decision needed early is ready when its step comes instead of stopping the arm mid-motion
            lead = min(pl.traj.steps, self.cfg.start_lead_steps)
            mine = (self.task_id, self.plan_version)
            self._wait_worker(lambda: self.worker.frontier[:2] == mine and self.worker.frontier[2] >= lead)
            fr = self.worker.frontier
            if fr[:2] != mine or fr[2] < lead:
                done = max(0, min(fr[2], lead)) if fr[:2] == mine else 0
                s.reason = f"planning ahead ({done}/{lead} steps)"
                s.start_wait_ticks += 1
                return q
            self.phase = Phase.RUNNING
            s.reason = ""
        if self.period is not None and self.t > self.period.end:
            self.period = None
        per = self.period  # its span sets the blend gain of self_motion_blend: smooth (Planner.step)
        out = pl.step(st, self.t, per.w1_at(self.t) if per is not None else None,
                      (per.start, per.end) if per is not None else None)
        if self.phase is Phase.RECHECK and out.kind != "decide":
            # with the new obstacles no self motion is wanted here: the recheck is moot, re-anticipate from here
            self._post()
        if out.kind == "decide":
            res = self._decision()
            if res is None:
                s.reason = "holding: waiting for the self-motion decision (Algorithm 2)"
                return q  # hold this step until the decision is ready
            s.reason = ""
            if res.behavior == 0:
                self._finish(Mode.NO_SOLUTION, "no collision-free self motion (Algorithm 1 line 12)")
                return q
            self.period = res.period()
            s.self_motion_periods += 1
            s.w1, s.w1_prime, s.behavior = res.w1, res.w1_prime, res.behavior
            out = pl.step(st, self.t, self.period.w1, (self.period.start, self.period.end))  # the same state
        if out.kind == "done":
            self._trajectory_sent(st.tip)
            return q
        if out.kind == "collision":
            self._finish(Mode.NO_SOLUTION, "the next step would collide: holding")
            return q
        if self.cfg.stop_clearance > 0:
            # the planner's own check (Planner.step) is against collision_margin; what is sent keeps stop_clearance
            # more, since a real arm overshoots a command that stops short of an obstacle
            hit, _, h = pl.field.swept_collision(q, out.q_next, st.hstar,
                                                 margin=pl.p.collision_margin + self.cfg.stop_clearance)
            if hit:
                self._finish(Mode.NO_SOLUTION, f"the next step would come within stop_clearance "
                                            f"{self.cfg.stop_clearance:g} m of an obstacle (H* = {h:.3g} m): holding")
                return q
        mo = out.motion
        s.gamma_h, s.gamma_s = mo.gamma_h, mo.gamma_s
        if not out.self_motion:
            s.w1 = s.w1_prime = math.nan
            s.behavior = 0
        self.mode = Mode.SELF_MOTION if out.self_motion else Mode.TRACKING
        self.t += 1
        s.step = self.t
        s.progress = self.t / pl.traj.steps
        if self.t >= pl.traj.steps:
            self._trajectory_sent(self.robot.tip_pose(out.q_next))
        return out.q_next

    def _goal_error(self, tip: pin.SE3) -> tuple[float, float, bool]:
        e_p, e_o = error_norms(self.robot.task, self.goal, task_point(self.robot, tip))
        return e_p, e_o, e_p <= self.cfg.goal_tolerance[0] and e_o <= self.cfg.goal_tolerance[1]

    def _trajectory_sent(self, tip_cmd: pin.SE3) -> None:
        """The task's last command is out: `done` once the measured arm is there (``_settle``), at once (not
        reached) if the command itself ends outside the goal tolerance."""
        s = self.status
        s.step = self.t
        self.worker.cancel()
        self.period = None
        e_p, e_o, ok = self._goal_error(tip_cmd)
        if not ok:
            s.position_error, s.orientation_error, s.goal_reached = e_p, e_o, False
            self._finish(Mode.DONE, f"trajectory finished outside the goal tolerance (commanded tip {e_p:.3g} m, "
                                 f"{e_o:.3g} rad from the goal)")
            return
        self.phase, self._settle_from = Phase.SETTLING, self.ticks
        self.mode = Mode.TRACKING
        s.reason = "the last command is sent: waiting for the measured arm to reach the goal"

    def _settle(self) -> np.ndarray:
        """After the last step: hold until the measured tip is within the goal tolerance (``goal_reached``,
        ``done``), or SETTLE_TIMEOUT (``done``, not reached; the tracking error check aborts a stuck arm first)."""
        s = self.status
        e_p, e_o, ok = self._goal_error(self.robot.tip_pose(self._q_now))
        s.position_error, s.orientation_error = e_p, e_o
        if ok:
            s.goal_reached = True
            self._finish(Mode.DONE, "goal reached")
        elif self.ticks - self._settle_from > SETTLE_TIMEOUT * self.cfg.rate_hz:
            self._finish(Mode.DONE, f"trajectory finished, but the measured tip is {e_p:.3g} m, {e_o:.3g} rad from the "
                                 f"goal after {SETTLE_TIMEOUT:g} s (outside the goal tolerance)")
        else:
            s.reason = (f"the last command is sent: waiting for the measured arm "
                        f"({e_p:.3g} m, {e_o:.3g} rad from the goal)")
        return self.q_cmd

    def _wait_worker(self, ready: Callable[[], bool]) -> bool:
        """Simulated time only (worker_wait > 0): wait (wall clock) until ``ready()`` or the worker fails."""
        if self.worker_wait <= 0:
            return ready()
        end = time.monotonic() + self.worker_wait
        while not ready():
            if self.worker.error or time.monotonic() > end:
                return False
            time.sleep(0.0005)
        return True

    def _decision(self) -> DecisionResult | None:
        """The decision for (t, q_cmd): the anticipated one if ready, else ask for it and hold (on the wall clock
        never block; on simulated time wait for it, see worker_wait)."""
        s, w = self.status, self.worker
        key = (self.task_id, self.plan_version, self.t)
        fr = w.frontier  # read before the result: the worker publishes a result before moving its frontier
        res = w.get(*key)
        if res is None and self.worker_wait > 0:
            def ready() -> bool:
                nonlocal fr, res
                fr = w.frontier
                res = w.get(*key)
                if res is None and not (fr[:2] == key[:2] and fr[2] <= self.t) and self._requested != key:
                    self._post()         # the anticipation did not predict this state: ask for exactly this step
                    self._requested = key
                return res is not None
            self._wait_worker(ready)
        if res is not None and np.max(np.abs(res.q - self.q_cmd)) <= 1e-7:
            s.decisions += 1
            s.rechecks += int(res.rechecked)
            s.decision_latency_ticks = res.latency_ticks
            s.decision_latency_max_ticks = max(s.decision_latency_max_ticks, res.latency_ticks)
            s.decision_lead_ticks = self.ticks - res.ready_tick
            if self._void_tick is not None and self._void_tick[0] == res.version:
                self.obstacle_to_decision(self.ticks - self._void_tick[1])
                self._void_tick = None
            self._requested = None
            if self.phase is Phase.RECHECK:
                self.phase = Phase.RUNNING
            return res
        s.decision_wait_ticks += 1
        on_track = fr[:2] == key[:2] and fr[2] <= self.t and res is None
        if not on_track and self._requested != key:
            # the worker's anticipation did not predict this state (or predicted no decision here): ask for
            # exactly this step
            self._post()
            self._requested = key
        return None

