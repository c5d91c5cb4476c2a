"""Pure logic of the ``controller`` node (no rclpy here, so all of it is unit tested without DDS).

- ``ControllerConfig.from_params``: parameter values -> a checked configuration, or a one-line ``ConfigError``.
- ``parse_joint_state`` / ``parse_obstacles`` / ``parse_goal``: message contents -> arrays, or ``InputError``
  with the reason.
- ``safe_command``: the last guard before anything is published (finite, joint limits, step <= max step).
- ``plan_step``: one step of Algorithm 1, shared by the control loop and the decision worker, so both compute
  bit-identical trajectories and the worker's anticipated decisions apply exactly at the loop's trigger steps.
- ``Anticipator``: Algorithm 1 run ahead of the loop along the known task trajectory, with its own
  Robot/DistanceField/Planner (pinocchio Data is not thread-safe), computing the decisions (Algorithm 2
  rollouts) before the loop reaches their trigger steps. It runs in a child process (``ProcessDecisionWorker``,
  the default: a rollout is seconds of pure Python and would otherwise hold the loop's GIL) or in a thread of
  the node (``DecisionWorker``, ``decision_worker: thread``).
- ``ControlCore``: the state machine run once per control tick. It never waits for the worker: a step that needs
  a decision not yet made is held (the hold is published) and counted in ``decision_wait_ticks``; a new task
  starts moving once ``start_lead_steps`` are planned ahead, so an early decision is ready when its step comes.
  A decision made against an older obstacle set is rolled out again against the new one (``rechecks``), the
  arm holding meanwhile; if it now collides, Algorithm 1 decides afresh at that step.

Decision latency: ticks from the start of a decision's computation to its result (``decision_latency_ticks``);
``decision_lead_ticks``: ticks the result was ready before the loop used it.

Steps and time: one control tick is one step of the paper, dt = 1 / rate_hz; k, H_th and the task velocities
are per step as in the paper. A goal's straight line from the current tip pose gets
N = ceil(max(distance / task_speed, angle / task_angular_speed) * rate_hz) steps (at least 1), so task_speed
(m/s) and task_angular_speed (rad/s) set its duration independently of the rate. The paper's WAM task (0.6 m in
6000 steps at 500 Hz) is task_speed = 0.05.

The loop integrates the *commanded* position (the usual resolved-rate scheme for position-controlled arms): the
first command is the measured position, exactly; if it rests up to LIMIT_SLACK past the joint limits (the WAM home
pose's J4), the following commands bring each such joint in at its velocity limit (max_step per tick, reported)
before any task starts; measured states are then used for freshness (``state_timeout``), to check that the arm
follows (a task is aborted, holding, beyond ``max_tracking_error``) and for ``goal_reached`` / ``done`` (the
measured tip within the goal tolerance after the last command), not fed back into the integration, so a late or
jittery state cannot make the command jump.

Host speed (``measure_step_cost``, ``host_speed_check``): the control step timed on the configured robot, and the
one-line reason to refuse a rate whose period this host cannot hold (p99 over half the period).
"""
from __future__ import annotations

import collections
import math
import os
import threading
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import pinocchio as pin
import yaml

from .core.cts import weighted_pinv
from .errors import ConfigError, InputError
from .core.distance import SHAPES, DistanceField, DistanceState, Obstacle, quat_to_matrix
from .core.model import Robot, load_robot
from .core.strategy import METHODS, CTSParams, Decision, Motion, Planner
from .core.trajectory import LineTrajectory, error_norms

STATES = ("waiting_for_state", "idle", "tracking", "self_motion", "done", "no_solution", "fault")

# Node-level parameters (name -> default). The CTS knobs are added from CTSParams below (except dt, which is
# 1 / rate_hz). None means "the robot's default".
NODE_DEFAULTS: dict[str, Any] = {
    "robot": "wam7",
    "task": None,  # 'pose' | 'position' | 'planar'; None: the robot's default
    "base_frame": None,
    "tip_frame": None,
    "joint_names": None,
    "rate_hz": 500.0,
    "obstacle_shapes": None,  # list of YAML mappings, one per PoseArray index
    "task_speed": 0.05,  # m/s along the line
    "task_angular_speed": 0.5,  # rad/s about the geodesic axis
    "max_joint_velocity": 1.0,  # rad/s: one number (every joint) or one per joint; the planner uses min(this, URDF)
    "approach_velocity": 0.3,  # rad/s, fastest joint of the start_task approach line (capped by max_joint_velocity)
    "max_tracking_error": 0.1,  # rad: |q_measured - q_commanded| above this during a task aborts it (fault)
    # m: a step whose swept path comes within collision_margin + this of an obstacle is not sent (hold,
    # no_solution): room for a real arm's tracking overshoot when the command stops at the obstacle; 0: off
    "stop_clearance": 0.005,
    "state_timeout": 0.1,  # s
    "start_task": "",  # scenario name or YAML path
    "start_lead_steps": 500,  # a task starts moving once this many steps are planned ahead (0: at once)
    "obstacle_tolerance": 1e-4,  # m / rad: smaller pose changes are noise, not a new obstacle set
    "goal_position_tolerance": 0.01,  # m, reported as goal_reached in diagnostics
    "goal_orientation_tolerance": 0.02,  # rad
    "diagnostics_rate_hz": 10.0,
    "markers_rate_hz": 5.0,
    "decision_worker": "process",  # 'process' (own GIL) or 'thread' (same process)
    "loop_priority": 50,  # 1..99: SCHED_FIFO for the loop thread (needs CAP_SYS_NICE, else a warning); 0: off
    "publish_at_deadline": True,  # a tick publishes at its deadline the command computed in the tick before
    "loop_wake_ahead": 2e-4,  # s: the loop wakes this early and waits out the rest of the period on the clock
    "switch_interval": 1e-4,  # s: Python's GIL switch interval in the node's process (sys.setswitchinterval)
    "worker_cpus": None,  # CPUs the decision worker process may run on (None / []: any)
    # on the wall clock (a real arm), time the control step at start-up and refuse to start if its p99 (CPU
    # time) exceeds half the period; false: skip the check
    "host_check": True,
}
CTS_KNOBS = [f.name for f in fields(CTSParams) if f.name not in ("dt",)]
PARAM_NAMES = list(NODE_DEFAULTS) + CTS_KNOBS
WORKER_NICE = 10
SIM_WORKER_WAIT_S = 120.0  # simulated time: wall s a tick may wait for the decision worker
# rad: a first measured position at most this far outside the model's joint limits is the first command, and is
# then brought inside at the joints' velocity limits (the WAM's home J4 = 3.13 rests past the 3.1 limit); farther
# out, the controller waits
LIMIT_SLACK = 0.05
# rad: a command step may exceed max_step by this, the rounding of a position's last bits (a step of exactly
# max_step between two positions near 3 rad comes out up to ~1e-15 over it); far below anything physical
STEP_ROUNDING = 1e-13
APPROACH_CLEARANCE = 0.01  # m: the start_task approach path keeps at least this H* (the driver tracks it closely)
# rad: the approach advances only while the measured arm follows within this (a driver that rejects commands, e.g.
# an arm not yet activated, must not let the command run ahead and then jump); at most max_tracking_error / 2
APPROACH_FOLLOW = 0.03
# s: after a task's last step the command holds until the measured tip is within the goal tolerance (goal_reached,
# done); a driver's PID lags a few hundredths of a rad at speed and needs a moment to close the gap
SETTLE_TIMEOUT = 5.0
APPROACH_VIA_OFFSETS = (0.8, -0.8, 1.2, -1.2, 0.4, -0.4)  # rad on joint 1, tried in this order
POSITION_LIMIT = 1e3  # m: poses farther than this are garbage, not obstacles or goals




def _float(name: str, v: Any, lo: float | None = None, lo_open: bool = True) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(f"{name} must be a number (got {v!r})")
    v = float(v)
    if not math.isfinite(v):
        raise ConfigError(f"{name} must be finite (got {v})")
    if lo is not None and (v <= lo if lo_open else v < lo):
        raise ConfigError(f"{name} must be {'>' if lo_open else '>='} {lo:g} (got {v:g})")
    return v


def _int_range(name: str, v: Any, lo: int, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or float(v) != int(v) or not lo <= int(v) <= hi:
        raise ConfigError(f"{name} must be an integer in [{lo}, {hi}] (got {v!r})")
    return int(v)


def _bool(name: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise ConfigError(f"{name} must be true or false (got {v!r})")
    return v


def _cpus(name: str, v: Any) -> list[int]:
    if v is None or (isinstance(v, (list, tuple)) and len(v) == 0):
        return []
    if not isinstance(v, (list, tuple)) or not all(isinstance(c, int) and not isinstance(c, bool) and c >= 0
                                                   for c in v):
        raise ConfigError(f"{name} must be a list of CPU numbers >= 0 (got {v!r})")
    return sorted(set(int(c) for c in v))


def _per_joint(name: str, v: Any, n: int) -> np.ndarray:
    """One number for every joint, or a list of n numbers (joint_names order); each finite and > 0."""
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return np.full(n, _float(name, v, 0.0))
    if isinstance(v, (str, bytes, dict)) or not hasattr(v, "__len__"):
        raise ConfigError(f"{name} must be a number or a list of {n} numbers, one per joint (got {v!r})")
    if len(v) != n:
        raise ConfigError(f"{name} must be one number or a list of {n} (one per joint; got {len(v)} values)")
    return np.array([_float(f"{name}[{i}]", x, 0.0) for i, x in enumerate(v)])


def _str(name: str, v: Any) -> str:
    if not isinstance(v, str):
        raise ConfigError(f"{name} must be a string (got {v!r})")
    return v


def parse_shape(text: Any, index: int) -> dict:
    """One ``obstacle_shapes`` entry: a YAML/JSON mapping such as ``{shape: cylinder, radius: 0.01, length: 0.7}``.
    It may carry an initial pose (position/rpy/quaternion/bottom) used until the first ``obstacles`` message."""
    where = f"obstacle_shapes[{index}]"
    if isinstance(text, str):
        try:
            d = yaml.safe_load(text)
        except yaml.YAMLError as exc:
            raise ConfigError(f"{where}: not YAML ({str(exc).splitlines()[0]})") from None
    else:
        d = text
    if not isinstance(d, dict):
        raise ConfigError(f"{where}: must be a mapping like {{shape: sphere, radius: 0.05}} (got {text!r})")
    if d.get("shape") not in SHAPES:
        raise ConfigError(f"{where}: shape must be one of {', '.join(SHAPES)} (got {d.get('shape')!r})")
    probe = dict(d)
    has_pose = any(k in probe for k in ("position", "bottom"))
    if not has_pose:
        probe["position"] = [0.0, 0.0, 0.0]
    try:
        Obstacle.from_dict(probe)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
    d["_has_pose"] = has_pose
    return d


@dataclass
class ControllerConfig:
    robot: str
    task: str | None
    base_frame: str
    tip_frame: str
    joint_names: list[str]
    rate_hz: float
    shapes: list[dict]
    task_speed: float
    task_angular_speed: float
    max_joint_velocity: np.ndarray  # (n,) rad/s per joint
    approach_velocity: float
    max_tracking_error: float
    stop_clearance: float
    state_timeout: float
    start_task: str
    obstacle_tolerance: float
    goal_tolerance: tuple[float, float]
    diagnostics_rate_hz: float
    markers_rate_hz: float
    loop_priority: int
    publish_at_deadline: bool
    loop_wake_ahead: float
    switch_interval: float
    worker_cpus: list[int]
    decision_worker: str
    start_lead_steps: int
    params: CTSParams
    host_check: bool = True

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def max_step(self) -> np.ndarray:
        """(n,) rad: the largest command step per tick of each joint."""
        return self.max_joint_velocity / self.rate_hz

    @classmethod
    def from_params(cls, values: dict[str, Any], robot: Robot | None = None) -> tuple["ControllerConfig", Robot]:
        """Check every parameter; ``values`` maps names to raw values (None or missing = default). Returns the
        configuration and the loaded robot (loading it is part of checking ``robot``/``tip_frame``/``task``)."""
        unknown = set(values) - set(PARAM_NAMES)
        if unknown:
            raise ConfigError(f"unknown parameter(s): {', '.join(sorted(unknown))}")
        v = {**NODE_DEFAULTS, **{k: getattr(CTSParams(), k) for k in CTS_KNOBS}}
        v.update({k: x for k, x in values.items() if x is not None})
        robot_name = _str("robot", v["robot"])
        task = None if v["task"] in (None, "") else _str("task", v["task"])
        tip = None if v["tip_frame"] in (None, "") else _str("tip_frame", v["tip_frame"])
        if robot is None:
            try:
                robot = load_robot(robot_name, tip_frame=tip, task=task)
            except (ValueError, OSError, RuntimeError) as exc:
                raise ConfigError(f"robot: {str(exc).splitlines()[0] if str(exc) else type(exc).__name__}") from None
        base = robot.base_frame if v["base_frame"] in (None, "") else _str("base_frame", v["base_frame"])
        names = v["joint_names"]
        if names in (None, [], ()):
            names = robot.joint_names
        if not isinstance(names, (list, tuple)) or not all(isinstance(s, str) and s for s in names):
            raise ConfigError(f"joint_names must be a list of non-empty strings (got {names!r})")
        names = list(names)
        if len(names) != robot.n:
            raise ConfigError(f"joint_names has {len(names)} names, robot '{robot.name}' has {robot.n} joints")
        if len(set(names)) != len(names):
            raise ConfigError("joint_names has duplicates")
        rate = _float("rate_hz", v["rate_hz"], 0.0)
        if rate > 5000:
            raise ConfigError(f"rate_hz must be <= 5000 (got {rate:g})")
        raw_shapes = v["obstacle_shapes"] or []
        if isinstance(raw_shapes, str):
            raw_shapes = [raw_shapes]
        if not isinstance(raw_shapes, (list, tuple)):
            raise ConfigError("obstacle_shapes must be a list of YAML mappings")
        shapes = [parse_shape(s, i) for i, s in enumerate(raw_shapes)]
        method = _str("method", v["method"])
        if method not in METHODS:
            raise ConfigError(f"method must be one of {', '.join(METHODS)} (got '{method}')")
        knobs: dict[str, Any] = {}
        for f in fields(CTSParams):
            if f.name == "dt":
                continue
            default = getattr(CTSParams(), f.name)
            x = v[f.name]
            if isinstance(default, str):
                knobs[f.name] = _str(f.name, x)
            elif isinstance(default, bool):
                if not isinstance(x, bool):
                    raise ConfigError(f"{f.name} must be true or false (got {x!r})")
                knobs[f.name] = x
            elif isinstance(default, int):
                if isinstance(x, bool) or not isinstance(x, (int, float)) or float(x) != int(x):
                    raise ConfigError(f"{f.name} must be an integer (got {x!r})")
                knobs[f.name] = int(x)
            else:
                knobs[f.name] = _float(f.name, x)
        params = CTSParams(**{**knobs, "dt": 1.0 / rate})
        vmax = _per_joint("max_joint_velocity", v["max_joint_velocity"], robot.n)
        # the planner's own velocity limit (model limit x scale) stays inside max_joint_velocity, so no planned
        # step is ever clipped by the safety filter (clipping per joint would change the direction): the
        # controller's models of the arm carry min(URDF, max_joint_velocity) per joint (velocity_limited), and
        # through the params the scale also holds for the core's nested planners
        params.velocity_limit_scale = min(params.velocity_limit_scale, 0.999)
        try:
            params.validate(robot.n)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        start_task = _str("start_task", v["start_task"] or "")
        cfg = cls(
            robot=robot_name, task=task, base_frame=base, tip_frame=robot.tip_frame, joint_names=names,
            rate_hz=rate, shapes=shapes,
            task_speed=_float("task_speed", v["task_speed"], 0.0),
            task_angular_speed=_float("task_angular_speed", v["task_angular_speed"], 0.0),
            max_joint_velocity=vmax,
            approach_velocity=_float("approach_velocity", v["approach_velocity"], 0.0),
            max_tracking_error=_float("max_tracking_error", v["max_tracking_error"], 0.0),
            stop_clearance=_float("stop_clearance", v["stop_clearance"], 0.0, lo_open=False),
            state_timeout=_float("state_timeout", v["state_timeout"], 0.0),
            start_task=start_task,
            obstacle_tolerance=_float("obstacle_tolerance", v["obstacle_tolerance"], 0.0, lo_open=False),
            goal_tolerance=(_float("goal_position_tolerance", v["goal_position_tolerance"], 0.0),
                            _float("goal_orientation_tolerance", v["goal_orientation_tolerance"], 0.0)),
            diagnostics_rate_hz=_float("diagnostics_rate_hz", v["diagnostics_rate_hz"], 0.0),
            markers_rate_hz=_float("markers_rate_hz", v["markers_rate_hz"], 0.0, lo_open=False),
            loop_priority=_int_range("loop_priority", v["loop_priority"], 0, 99),
            publish_at_deadline=_bool("publish_at_deadline", v["publish_at_deadline"]),
            loop_wake_ahead=_float("loop_wake_ahead", v["loop_wake_ahead"], 0.0, lo_open=False),
            switch_interval=_float("switch_interval", v["switch_interval"], 0.0),
            worker_cpus=_cpus("worker_cpus", v["worker_cpus"]),
            decision_worker=_str("decision_worker", v["decision_worker"]),
            start_lead_steps=_int_range("start_lead_steps", v["start_lead_steps"], 0, 10**9),
            params=params,
            host_check=_bool("host_check", v["host_check"]),
        )
        if cfg.decision_worker not in ("process", "thread"):
            raise ConfigError(f"decision_worker must be 'process' or 'thread' (got '{cfg.decision_worker}')")
        if cfg.loop_wake_ahead >= cfg.dt:
            raise ConfigError(f"loop_wake_ahead must be < one period (1 / rate_hz = {cfg.dt:g} s; got "
                              f"{cfg.loop_wake_ahead:g})")
        if cfg.switch_interval > 0.1:
            raise ConfigError(f"switch_interval must be <= 0.1 s (got {cfg.switch_interval:g})")
        if cfg.diagnostics_rate_hz < 5.0:
            raise ConfigError(f"diagnostics_rate_hz must be >= 5 (got {cfg.diagnostics_rate_hz:g})")
        if cfg.max_tracking_error <= float(np.max(cfg.max_step)):
            raise ConfigError(f"max_tracking_error must be > one step of the fastest joint (max_joint_velocity / "
                              f"rate_hz = {float(np.max(cfg.max_step)):.3g} rad: the measured arm lags the command "
                              f"by a tick or more; got {cfg.max_tracking_error:g})")
        return cfg, robot

    def initial_obstacles(self) -> list[Obstacle] | None:
        """The obstacle set before any ``obstacles`` message: from the shapes' own poses if all have one, [] if
        there are no shapes, else None (poses unknown: goals are refused until a message arrives)."""
        if not self.shapes:
            return []
        if not all(s["_has_pose"] for s in self.shapes):
            return None
        return [Obstacle.from_dict({k: x for k, x in s.items() if k != "_has_pose"}) for s in self.shapes]

    def shape_obstacles(self) -> list[Obstacle]:
        """One Obstacle per shape at the origin (poses come from messages)."""
        out = []
        for s in self.shapes:
            d = {k: x for k, x in s.items() if k not in ("_has_pose", "position", "bottom", "rpy", "quaternion")}
            out.append(Obstacle.from_dict({**d, "position": [0.0, 0.0, 0.0]}))
        return out


# --- input validation --------------------------------------------------------------------------------------
def parse_joint_state(names: Sequence[str], positions: Sequence[float], joint_names: Sequence[str],
                      index_cache: dict | None = None) -> np.ndarray:
    """Positions in ``joint_names`` order; extra joints are ignored. Raises InputError on wrong lengths, missing
    (unknown) names or non-finite values of our joints."""
    names = list(names)
    if len(positions) != len(names):
        raise InputError(f"{len(names)} names but {len(positions)} positions")
    key = tuple(names)
    idx = index_cache.get(key) if index_cache is not None else None
    if idx is None:
        lookup = {n: i for i, n in enumerate(names)}
        missing = [j for j in joint_names if j not in lookup]
        if missing:
            raise InputError(f"joint names {names[:8]} do not include {missing[:8]}")
        idx = np.array([lookup[j] for j in joint_names], dtype=int)
        if index_cache is not None and len(index_cache) < 16:
            index_cache[key] = idx
    q = np.asarray(positions, dtype=float)[idx]
    if not np.all(np.isfinite(q)):
        raise InputError("non-finite joint position")
    return q


def parse_obstacles(poses: Sequence[tuple[Sequence[float], Sequence[float]]], count: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(positions (k,3), rotations (k,3,3)) from (position xyz, quaternion xyzw) pairs. Raises InputError."""
    if len(poses) != count:
        raise InputError(f"{len(poses)} poses but {count} obstacle_shapes")
    pos = np.zeros((count, 3))
    rot = np.zeros((count, 3, 3))
    for i, (p, qxyzw) in enumerate(poses):
        p = np.asarray(p, dtype=float)
        if not np.all(np.isfinite(p)) or np.any(np.abs(p) > POSITION_LIMIT):
            raise InputError(f"pose {i}: position is not finite or absurdly far")
        try:
            rot[i] = quat_to_matrix(qxyzw)
        except ValueError as exc:
            raise InputError(f"pose {i}: {exc}") from None
        pos[i] = p
    return pos, rot


def parse_goal(frame_id: str, base_frame: str, position: Sequence[float], xyzw: Sequence[float]) -> pin.SE3:
    """The goal pose in the base frame. Raises InputError (tf is not available: no frame is transformed)."""
    if frame_id != base_frame:
        raise InputError(f"goal frame '{frame_id}' is not the base frame '{base_frame}' (frames are not transformed)")
    p = np.asarray(position, dtype=float)
    if not np.all(np.isfinite(p)) or not np.all(np.isfinite(np.asarray(xyzw, dtype=float))):
        raise InputError("goal pose is not finite")
    if np.any(np.abs(p) > POSITION_LIMIT):
        raise InputError("goal position is absurdly far")
    try:
        R = quat_to_matrix(xyzw)
    except ValueError as exc:
        raise InputError(f"goal orientation: {exc}") from None
    return pin.SE3(R, p)


def velocity_limited(robot: Robot, vmax: np.ndarray) -> Robot:
    """``robot`` with its model's velocity limits set to min(URDF, vmax) per joint (vmax where the URDF gives none),
    in place: every planner on it (the loop's, the decision worker's, the core's nested ones) then scales its
    steps to the per-joint limits the arm's driver enforces."""
    robot.model.velocityLimit = limited_velocity(robot.velocity_limit, vmax)
    return robot


def limited_velocity(urdf: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """min(URDF, vmax) per joint, vmax where the URDF gives no limit: the velocities the planners run at."""
    ok = np.isfinite(urdf) & (urdf > 0)
    return np.where(ok, np.minimum(urdf, vmax), vmax)


def task_point(robot: Robot, pose: pin.SE3):
    return pose if robot.task == "pose" else robot.task_vector(pose)


def steps_for(robot: Robot, start, goal, cfg: ControllerConfig) -> int:
    """N = ceil(max(distance / task_speed, angle / task_angular_speed) * rate_hz), at least 1."""
    if robot.task == "pose":
        dist = float(np.linalg.norm(goal.translation - start.translation))
        angle = float(np.linalg.norm(pin.log3(start.rotation.T @ goal.rotation)))
    else:
        d = np.asarray(goal, dtype=float) - np.asarray(start, dtype=float)
        if robot.task == "planar":
            dist = float(np.linalg.norm(d[:2]))
            angle = abs((d[2] + np.pi) % (2 * np.pi) - np.pi)
        else:
            dist, angle = float(np.linalg.norm(d)), 0.0
    seconds = max(dist / cfg.task_speed, angle / cfg.task_angular_speed)
    return max(1, int(math.ceil(seconds * cfg.rate_hz - 1e-6)))  # a rounding error is not one more step


def reachable(robot: Robot, goal: pin.SE3, seed: np.ndarray, iters: int = 1000) -> np.ndarray:
    """IK for the goal from ``seed`` within joint limits (damped least squares); InputError if out of reach."""
    from .core.scenario import ScenarioError, ik

    try:
        return ik(robot, task_point(robot, goal), seed, iters=iters, tol=1e-8)
    except ScenarioError:
        raise InputError("goal is out of reach (IK within joint limits did not converge)") from None


# --- the command safety filter -----------------------------------------------------------------------------
def safe_command(q_prev: np.ndarray, q_des: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 max_step: float) -> tuple[np.ndarray, bool]:
    """The command actually sent after ``q_prev`` (itself safe): ``q_prev`` if ``q_des`` is not finite or has
    the wrong size, else q_des with each joint's step clipped to +-max_step and then clipped to the limits.
    Returns (command, modified). Invariants: finite, |step| <= max_step (+ STEP_ROUNDING), and within [lower,
    upper] widened to q_prev: a joint q_prev has inside the limits stays inside; one q_prev has outside them
    (only the first command, the measured position up to LIMIT_SLACK out, and the ticks bringing it in) goes no
    farther out than q_prev, so by induction never farther out than the measured start, and once inside it
    stays inside."""
    q_des = np.asarray(q_des, dtype=float)
    if q_des.shape != q_prev.shape or not np.all(np.isfinite(q_des)):
        return q_prev.copy(), True
    step = q_des - q_prev
    if np.all(np.abs(step) <= max_step) and np.all(q_des >= lower) and np.all(q_des <= upper):
        # nothing to clip: q_des itself, bit for bit (q_prev + (q_des - q_prev) can differ in the last bit, and
        # the loop must execute exactly the steps the decision worker predicted and the rollout verified)
        return q_des.copy(), False
    lo, hi = np.minimum(lower, q_prev), np.maximum(upper, q_prev)
    if np.all(np.abs(step) <= max_step + STEP_ROUNDING) and np.all(q_des >= lo) and np.all(q_des <= hi):
        # no farther out than q_prev (outside the limits: the steps bringing the first command in), or a step
        # over max_step by the rounding of the positions only (a line's steps of exactly max_step, e.g. the last
        # step onto the limit, computed from the start): q_des itself too
        return q_des.copy(), False
    q = np.clip(q_prev + np.clip(step, -max_step, max_step), lo, hi)
    return q, bool(np.any(q != q_des))


# --- Algorithm 1, one step ---------------------------------------------------------------------------------
@dataclass
class Period:
    """A self-motion period being executed: steps start..end (inclusive) with weight w1 (Algorithm 1 l. 17-20)."""

    behavior: int
    w1: float
    w1_prime: float
    start: int
    end: int
    version: int  # obstacle set it was verified against


@dataclass
class StepOutcome:
    kind: str  # 'move' | 'decide' (Algorithm 1 line 3 holds: a decision is needed) | 'done' | 'collision'
    q_next: np.ndarray | None = None
    motion: Motion | None = None
    gamma_h: float = math.nan
    self_motion: bool = False


def make_planner(robot: Robot, field_: DistanceField, params: CTSParams, traj: LineTrajectory,
                 max_step: float) -> Planner:
    pl = Planner(robot, field_, params, traj)
    # The planner's own velocity scaling (which keeps the direction) stays inside the node's max step, so the
    # safety filter never has to clip a planned step (clipping per joint would change the direction).
    pl.step_limit = np.minimum(pl.step_limit, 0.999 * max_step)
    return pl


def plan_step(pl: Planner, st: DistanceState, t: int, period: Period | None, max_step: float) -> StepOutcome:
    """Algorithm 1 at step t from state ``st``; mirrors core.strategy.run. Used by loop and worker alike."""
    if t >= pl.traj.steps:
        return StepOutcome("done")
    p = pl.p
    if p.method == "cts":
        if period is not None and period.start <= t <= period.end:
            mo = pl.motion(st, t, period.w1, self_motion=True)
            sm = True
            gamma_h = mo.gamma_h
        else:
            dq_h = weighted_pinv(st.J) @ pl.task_velocity(st, t)
            gamma_h = float(st.grad_hstar @ dq_h) if st.grad_hstar is not None else 0.0
            if pl.self_motion_wanted(st, gamma_h):
                return StepOutcome("decide", gamma_h=gamma_h)
            mo = pl.motion(st, t, self_motion=False)
            sm = False
    else:
        sm = pl.self_motion_wanted(st, 0.0)
        mo = pl.motion(st, t, None, self_motion=sm)
        gamma_h = mo.gamma_h
    q_next, _ = safe_command(st.q, st.q + mo.dq, pl.lower, pl.upper, max_step)
    hit, _, _ = pl.field.swept_collision(st.q, q_next, st.hstar)
    if hit:
        return StepOutcome("collision", None, mo, gamma_h, sm)
    return StepOutcome("move", q_next, mo, gamma_h, sm)


# --- host speed ------------------------------------------------------------------------------------------
def _representative_obstacles(cfg: ControllerConfig, robot: Robot, field_: DistanceField, q: np.ndarray
                              ) -> list[Obstacle]:
    """The configured shapes (one cylinder like the paper's 0.7 m pole if there are none), placed beside the arm
    at ``q``: upright beside the middle of its middle link (the WAM's forearm), at the first of a few distances
    at which H* lies between the stop margin and h_threshold (self motion wanted, the steps checked against a
    near obstacle). Leaves them in ``field_``."""
    shapes = cfg.shape_obstacles() or [Obstacle("cylinder", np.zeros(3), radius=0.01, length=0.7)]
    tip = robot.tip_pose(q).translation  # forward kinematics: also the joint origins at q
    k = robot.n // 2  # the WAM's forearm: elbow (joint 4) to wrist (joint 5)
    a = robot.joint_origin(k).copy()
    b = robot.joint_origin(k + 1).copy() if k + 1 < robot.n else tip
    centre = 0.5 * (a + b)
    side = np.cross(np.array([0.0, 0.0, 1.0]), b - a)
    if np.linalg.norm(side) < 1e-9:
        side = np.array([1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    p = cfg.params
    lo, hi = p.collision_margin + cfg.stop_clearance, p.h_threshold
    best: list[Obstacle] = []
    for f in (0.5, 0.75, 1.0, 0.25, 1.5, 2.0, 3.0):
        placed = [Obstacle(o.shape, centre + side * (f * hi + max(o.radius, 0.5 * max(o.size))), np.eye(3),
                           o.radius, o.length, o.size) for o in shapes]
        field_.set_obstacles(placed)
        h = field_.hstar(q)
        if lo < h < hi:
            return placed
        if h > lo and not best:
            best = placed
    return best or placed


def _measuring_configuration(robot: Robot, samples: int = 32) -> np.ndarray:
    """A configuration well inside the joint limits and far from singular: of a fixed set of samples in the middle
    half of each joint's range, the one with the largest manipulability sqrt(det(J J^T))."""
    lo, hi = robot.lower, robot.upper
    ok = np.isfinite(lo) & np.isfinite(hi)
    lo, hi = np.where(ok, lo, -np.pi), np.where(ok, hi, np.pi)
    rng = np.random.default_rng(0)
    best, best_m = 0.5 * (lo + hi), -1.0
    for u in rng.uniform(0.25, 0.75, size=(samples, robot.n)):
        q = lo + u * (hi - lo)
        J = robot.task_jacobian(q)
        m = float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))
        if m > best_m:
            best, best_m = q, m
    return best


def measure_step_cost(cfg: ControllerConfig, robot: Robot, steps: int = 300) -> dict:
    """Time the control loop's per-tick work of a task on ``robot`` (the configured one) on this host: what
    ``ControlCore._step`` and ``tick`` run for a task step of a self-motion period (``plan_step``: distances,
    task and self motion with the period's w1, limits, the swept check; then the stop_clearance check and the
    safety filter), ``steps`` ticks after a warm-up. As ``cts_bench`` times its CTS step: the same code on the
    configurations of a real motion, wall and thread CPU time. Self-motion ticks are the loop's costliest kind
    (outside a period a tick computes the task motion only, after Algorithm 1 line 3's Gamma_h test).

    The ticks integrate a straight line at ``task_speed`` from a configuration well inside the joint limits.
    Obstacles: the configured shapes at their initial poses if they all have one and the arm is clear of them
    there, else the configured shapes (a 0.7 m pole if none) beside the arm, within h_threshold.
    ``robot`` is not changed (its planner gets the node's per-joint step limits), but its pinocchio Data is
    used: call this before a ControlCore on the same robot runs (at configure time).

    Returns seconds: ``median``, ``p99``, ``mean``, ``max`` (wall clock), ``cpu_median``, ``cpu_p99`` (this
    thread's CPU time, without the time other processes held the core), and ``steps``, ``obstacles``."""
    steps = max(1, int(steps))
    p = cfg.params
    q = _measuring_configuration(robot)
    field_ = DistanceField(robot, [], p.delta, p.beta_gradient, p.collision_margin)
    obstacles = cfg.initial_obstacles() or []
    if obstacles:
        field_.set_obstacles(copy_obstacles(obstacles))
    if not obstacles or field_.hstar(q) <= p.collision_margin + cfg.stop_clearance:
        obstacles = _representative_obstacles(cfg, robot, field_, q)
    warmup = 50
    n_ticks = warmup + steps
    start = task_point(robot, robot.tip_pose(q))
    length = cfg.task_speed * (n_ticks + 1) / cfg.rate_hz
    if robot.task == "pose":
        goal = pin.SE3(start.rotation, start.translation + np.array([length, 0.0, 0.0]))
    else:
        goal = np.asarray(start, dtype=float) + np.eye(len(start))[0] * length
    traj = LineTrajectory(robot.task, start, goal, n_ticks + 1, "shortest" if robot.task == "planar" else "as_given")
    max_step = cfg.max_step
    pl = make_planner(robot, field_, p, traj, max_step)
    # the per-joint step limits of the loop's planner (velocity_limited's model limits), without changing robot
    vel = limited_velocity(robot.velocity_limit, cfg.max_joint_velocity)
    pl.step_limit = np.minimum(vel * cfg.dt * p.velocity_limit_scale, 0.999 * max_step)
    st = pl.evaluate(q)
    w1 = 1.0
    if p.method == "cts" and st.grad_hstar is not None and math.isfinite(st.hstar):
        ch = pl.weight_choice(st, 0, +1)
        w1 = ch.w1 if ch.ok else 1.0
    period = Period(1, w1, w1, 0, n_ticks, 0)
    margin = p.collision_margin + cfg.stop_clearance
    wall, cpu = time.perf_counter, time.thread_time
    t_wall, t_cpu = [], []
    for t in range(n_ticks):
        t0, c0 = wall(), cpu()
        st = pl.evaluate(q)
        out = plan_step(pl, st, t, period, max_step)
        q_next = q
        if out.kind == "move":
            hit = cfg.stop_clearance > 0 and field_.swept_collision(q, out.q_next, st.hstar, margin=margin)[0]
            if not hit:
                q_next = out.q_next
        cmd, _ = safe_command(q, q_next, robot.lower, robot.upper, max_step)
        t1, c1 = wall(), cpu()
        q = cmd
        if t >= warmup:
            t_wall.append(t1 - t0)
            t_cpu.append(c1 - c0)
    a, c = np.array(t_wall), np.array(t_cpu)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean()),
            "max": float(a.max()), "cpu_median": float(np.median(c)), "cpu_p99": float(np.percentile(c, 99)),
            "steps": steps, "obstacles": len(obstacles)}


def _ms(seconds: float) -> str:
    v = seconds * 1e3
    return f"{v:.0f}" if v >= 10 else f"{v:.1f}" if v >= 0.95 else f"{v:.2g}"


def host_speed_check(cost: dict, rate_hz: float) -> str | None:
    """None if this host's control step (``measure_step_cost``) leaves half the period free at ``rate_hz`` (p99 <=
    period / 2), else the one-line reason to refuse to start, naming the rate it can hold: floor(0.5 / p99)
    rounded down to two significant digits."""
    p99 = float(cost.get("p99", math.nan))
    period = 1.0 / float(rate_hz)
    if not (math.isfinite(p99) and p99 >= 0):
        return f"this host's control step could not be timed (p99 = {p99}): not starting at {rate_hz:g} Hz"
    if p99 <= 0.5 * period:
        return None
    hold = math.floor(0.5 / p99)
    if hold >= 100:
        e = 10 ** (len(str(hold)) - 2)
        hold = hold // e * e
    head = (f"this host's control step p99 is {_ms(p99)} ms, over half the {_ms(period)} ms period at "
            f"{rate_hz:g} Hz: ")
    if hold < 1:
        return head + "it cannot hold even 1 Hz"
    return head + f"it can hold about {hold} Hz (set rate_hz <= {hold})"


# --- the decision worker -----------------------------------------------------------------------------------
@dataclass
class Job:
    task_id: int
    version: int
    obstacles: list[Obstacle]
    traj: LineTrajectory
    t: int
    q: np.ndarray
    period: Period | None = None  # the loop's active period at (t, q)
    recheck: bool = False  # re-verify ``period`` against this (newer) obstacle set first


@dataclass
class DecisionResult:
    task_id: int
    version: int
    t: int
    q: np.ndarray
    behavior: int  # 1, 2, or 0 = no collision-free solution
    w1: float
    w1_prime: float
    tau: int
    reason: str
    latency_ticks: int  # control ticks from the start of the computation to its result
    ready_tick: int
    rechecked: bool = False

    def period(self) -> Period:
        return Period(self.behavior, self.w1, self.w1_prime, self.t, self.t + self.tau - 1, self.version)


def copy_obstacles(obstacles: Sequence[Obstacle]) -> list[Obstacle]:
    return [Obstacle(o.shape, o.position.copy(), o.rotation.copy(), o.radius, o.length, o.size) for o in obstacles]


class Anticipator:
    """Algorithm 1 run ahead of the control loop along the known trajectory, with its own robot model.

    Deterministic: from the same (t, q, period, obstacles) it computes exactly the steps the loop will execute
    (``plan_step``), so a decision found at step t* is the one the loop needs when it arrives at t*. Results go
    out through ``publish``; ``current(gen)`` says whether the job is still wanted (a new job, a cancel)."""

    def __init__(self, robot: Robot, params: CTSParams, max_step: float, tick: Callable[[], int],
                 publish: Callable[[int, DecisionResult], bool], frontier: Callable[..., bool],
                 current: Callable[[int], bool]) -> None:
        self.robot, self.params, self.max_step = robot, params, max_step
        self.tick, self.publish, self.frontier, self.current = tick, publish, frontier, current
        self.field = DistanceField(robot, [], params.delta, params.beta_gradient, params.collision_margin)

    def _result(self, job: Job, t: int, q: np.ndarray, dec: Decision, t0: int, rechecked: bool) -> DecisionResult:
        ch = dec.choice
        now = self.tick()
        return DecisionResult(job.task_id, job.version, t, q.copy(), dec.behavior,
                              ch.w1 if ch else math.nan, ch.w1_prime if ch else math.nan,
                              dec.rollout.tau if dec.rollout else 0,
                              dec.rollout.reason if dec.rollout else "no collision-free self motion",
                              now - t0, now, rechecked)

    def run(self, job: Job, gen: int) -> None:
        try:
            self._run(job, gen)
        finally:
            # however it ended: nothing more will come for this job, so a loop that arrives at a step needing a
            # decision the anticipation did not predict asks for exactly that step instead of waiting
            self.frontier(gen, job, JOB_OVER)

    def _run(self, job: Job, gen: int) -> None:
        self.field.set_obstacles(copy_obstacles(job.obstacles))
        pl = make_planner(self.robot, self.field, self.params, job.traj, self.max_step)
        t, q, period = job.t, job.q.copy(), job.period
        if job.recheck and period is not None:
            # the active self motion was verified against an older obstacle set: roll it out again (Algorithm 2
            # with the same w1); if it now collides, decide afresh (behaviour 1, then 2) at this step
            t0 = self.tick()
            st = pl.evaluate(q)
            ro = pl.rollout(q, t, period.w1, st)
            if ro.collision:
                dec = pl.decide(q, t, st)
            else:
                from .core.cts import WeightChoice

                dec = Decision(period.behavior, WeightChoice(period.w1, period.w1_prime, 0.0, True), ro)
            res = self._result(job, t, q, dec, t0, True)
            if not self.publish(gen, res) or res.behavior == 0:
                return
            q, t, period = dec.rollout.q[-1].copy(), t + res.tau, None
        while t < pl.traj.steps:
            if not self.frontier(gen, job, t):
                return
            st = pl.evaluate(q)
            out = plan_step(pl, st, t, period, self.max_step)
            if out.kind == "decide":
                # say exactly where we are before a long computation: a loop that needs a decision at an earlier
                # step (a path we did not predict) must learn it now, not after this rollout
                if not self.frontier(gen, job, t, True):
                    return
                t0 = self.tick()
                dec = pl.decide(q, t, st)
                res = self._result(job, t, q, dec, t0, False)
                if not self.publish(gen, res) or res.behavior == 0:
                    return
                # the loop will execute the rollout's steps exactly: continue after the period
                q, t, period = dec.rollout.q[-1].copy(), t + res.tau, None
                continue
            if out.kind != "move":
                return
            q = out.q_next
            t += 1
            if period is not None and t > period.end:
                period = None


class _WorkerBase:
    """The loop's side of a decision worker: post jobs, read results keyed by (task, version, step)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._gen = 0
        self.results: dict[tuple[int, int, int], DecisionResult] = {}
        self.frontier: tuple[int, int, int] = (-1, -1, -1)  # (task_id, version, step simulated up to)
        self.error: str | None = None
        self.setup_error: str | None = None  # e.g. a CPU affinity not applied (the node logs it)

    def get(self, task_id: int, version: int, t: int) -> DecisionResult | None:
        return self.results.get((task_id, version, t))

    def _new_job(self, job: Job | None) -> int:
        with self._lock:
            self._gen += 1
            if job is None:
                self.results, self.frontier = {}, (-1, -1, -1)
            else:
                # results of older tasks/versions, or from this step on (a different predicted path), are void
                self.results = {k: r for k, r in self.results.items()
                                if (k[0], k[1]) == (job.task_id, job.version) and k[2] < job.t}
                self.frontier = (job.task_id, job.version, job.t)
            return self._gen

    def _accept(self, gen: int, res: DecisionResult | None = None, frontier: tuple | None = None) -> bool:
        with self._lock:
            if gen != self._gen:
                return False
            if res is not None:
                self.results[(res.task_id, res.version, res.t)] = res
            if frontier is not None:
                self.frontier = frontier
            return True

    def _fail(self, gen: int | None, reason: str) -> None:
        """A job failed (``gen``: its generation; an older job's failure is void) or, gen None, the worker itself."""
        with self._lock:
            if gen is None or gen == self._gen:
                self.error = reason

    def recover(self) -> str | None:
        """Before a new task: an earlier task's failure must not poison it. Voids the current job, clears the
        error and restarts a worker that can no longer serve (its process or thread ended). Returns a line for
        the log if something was wrong, else None."""
        with self._lock:
            self._gen += 1
            self.results, self.frontier = {}, (-1, -1, -1)
            err, self.error = self.error, None
        restarted = self._restart_if_dead()
        if err is None and not restarted:
            return None
        return (f"decision worker {'restarted' if restarted else 'reset'} for the new task"
                + (f" (it had failed: {err})" if err else ""))

    def _restart_if_dead(self) -> bool:
        return False


class DecisionWorker(_WorkerBase):
    """The anticipator in a thread of this process, with its own Robot/DistanceField/Planner (pinocchio Data is
    not thread-safe). It shares the GIL with the loop: see ProcessDecisionWorker. A running Algorithm 2 rollout
    cannot be interrupted; when a newer job supersedes it, its result is dropped."""

    def __init__(self, robot_factory: Callable[[], Robot], params: CTSParams, max_step: float,
                 tick: Callable[[], int]) -> None:
        super().__init__()
        self._engine = Anticipator(robot_factory(), params, max_step, tick,
                                   lambda g, r: self._accept(g, res=r),
                                   lambda g, j, t, force=False: self._accept(g, frontier=(j.task_id, j.version, t)),
                                   lambda g: g == self._gen)
        self._cv = threading.Condition()
        self._job: tuple[int, Job] | None = None
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="cts-decision-worker", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def _restart_if_dead(self) -> bool:
        if self._stop or self._thread.is_alive():
            return False
        self._thread = threading.Thread(target=self._run, name="cts-decision-worker", daemon=True)
        self._thread.start()
        return True

    def stop(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._new_job(None)
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def post(self, job: Job) -> None:
        gen = self._new_job(job)
        with self._cv:
            self._job = (gen, job)
            self._cv.notify()

    def cancel(self) -> None:
        self._new_job(None)
        with self._cv:
            self._job = None

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._job is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                (gen, job), self._job = self._job, None
            try:
                self._engine.run(job, gen)
            except Exception as exc:  # noqa: BLE001 - reported in diagnostics; the loop then holds
                self._fail(gen, f"{type(exc).__name__}: {exc}")


JOB_OVER = 2**62  # frontier value: the job's anticipation has ended
FRONTIER_EVERY = 25  # steps between frontier reports from a worker process


def _worker_main(fd: int) -> None:
    """The child process of ProcessDecisionWorker (``python -m cts_ros.control --decision-worker FD``): jobs in,
    results and frontiers out, pickled over one socket. No ROS here."""
    import signal
    from multiprocessing.connection import Connection

    try:  # Linux: die with the node (PR_SET_PDEATHSIG), and yield the CPU to the loop and DDS
        import ctypes

        ctypes.CDLL(None).prctl(1, signal.SIGTERM)
    except (OSError, AttributeError):
        pass
    conn = Connection(fd)
    _, robot_args, params, max_step, rate_hz, nice, vmax = conn.recv()
    try:  # normal scheduling even if started from the real-time loop thread (a restart after a failure)
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError):
        pass
    try:  # without a real-time loop, yield the CPU to the loop and DDS; with one, compete fairly (faster decisions)
        os.nice(nice)
    except OSError:
        pass
    robot = velocity_limited(load_robot(robot_args[0], tip_frame=robot_args[1], task=robot_args[2]), vmax)
    latest = {"gen": 0, "job": None, "stop": False}
    last_frontier = [0]

    def drain() -> None:
        while conn.poll():
            msg = conn.recv()
            if msg[0] == "stop":
                latest["stop"] = True
            else:  # ("job", gen, job) or ("cancel", gen, None)
                latest["gen"], latest["job"] = msg[1], msg[2]

    def current(g: int) -> bool:
        drain()
        return g == latest["gen"] and not latest["stop"]

    def publish(g: int, res: DecisionResult) -> bool:
        if not current(g):
            return False
        conn.send(("result", g, res))
        return True

    def frontier(g: int, job: Job, t: int, force: bool = False) -> bool:
        if not current(g):
            return False
        if force or t - last_frontier[0] >= FRONTIER_EVERY or t < last_frontier[0] or t >= job.traj.steps:
            last_frontier[0] = t
            conn.send(("frontier", g, (job.task_id, job.version, t)))
        return True

    # ticks here are the monotonic clock in control periods; the parent stamps the loop's own tick on receipt
    engine = Anticipator(robot, params, max_step, lambda: time.monotonic() * rate_hz, publish, frontier, current)
    try:
        while True:
            if latest["job"] is None and not latest["stop"]:
                msg = conn.recv()  # block until there is work
                if msg[0] == "stop":
                    return
                latest["gen"], latest["job"] = msg[1], msg[2]
            drain()
            if latest["stop"]:
                return
            g, job = latest["gen"], latest["job"]
            latest["job"] = None
            if job is None:
                continue
            last_frontier[0] = job.t
            try:
                engine.run(job, g)
            except Exception as exc:  # noqa: BLE001 - reported in diagnostics; the loop then holds
                conn.send(("error", g, f"{type(exc).__name__}: {exc}"))
    except (EOFError, OSError, KeyboardInterrupt):
        return  # the node went away


class ProcessDecisionWorker(_WorkerBase):
    """The anticipator in a child process (no ROS in it): the same computation as DecisionWorker, but
    Algorithm 2's long pure-Python rollouts never hold this process's GIL, so they cannot delay a control tick
    or a joint-state callback. A superseded job stops at its next simulated step; a rollout already running
    finishes and its result is dropped."""

    def __init__(self, robot_args: tuple, params: CTSParams, max_step: np.ndarray, rate_hz: float,
                 tick: Callable[[], int], nice: int = WORKER_NICE, cpus: Sequence[int] = (),
                 vmax: np.ndarray | None = None) -> None:
        super().__init__()
        self._init = ("init", robot_args, params, max_step, rate_hz, nice,
                      np.asarray(max_step, dtype=float) * rate_hz if vmax is None else np.asarray(vmax, dtype=float))
        self._cpus = list(cpus)
        self._tick = tick
        self._proc: Any = None
        self._conn: Any = None
        self._rx: threading.Thread | None = None
        self._epoch = 0  # one per started process: the threads of an earlier one stand down
        # jobs go out from a thread of their own: a socket write can block while the child is inside a long
        # rollout, and the loop must never wait for that; only the newest message is sent
        self._tx_cv = threading.Condition()
        self._tx_msg: tuple | None = None
        self._stopping = False

    def start(self) -> None:
        import socket
        import subprocess
        import sys
        from multiprocessing.connection import Connection

        mine, child = socket.socketpair()
        env = dict(os.environ)
        pkg_parent = str(Path(__file__).resolve().parents[1])
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [pkg_parent, env.get("PYTHONPATH", "")]))
        self._proc = subprocess.Popen([sys.executable, "-m", "cts_ros.control", "--decision-worker",
                                       str(child.fileno())], pass_fds=(child.fileno(),), env=env,
                                      stdin=subprocess.DEVNULL)
        child.close()
        if self._cpus:
            try:
                os.sched_setaffinity(self._proc.pid, self._cpus)
            except (AttributeError, OSError, ValueError) as exc:
                self.setup_error = f"worker_cpus {self._cpus} not applied ({exc}): any CPU"
        conn = Connection(mine.detach())
        conn.send(self._init)
        with self._tx_cv:
            self._epoch += 1
            epoch = self._epoch
            self._conn = conn
            self._tx_cv.notify_all()  # an earlier process's sender stands down
        self._rx = threading.Thread(target=self._receive, args=(conn, epoch), name="cts-decision-rx", daemon=True)
        self._rx.start()
        threading.Thread(target=self._send, args=(conn, epoch), name="cts-decision-tx", daemon=True).start()

    def _restart_if_dead(self) -> bool:
        """A worker process that ended (or whose messages can no longer be read) is replaced by a new one. Its
        threads start from the calling thread (the loop's real-time priority; the child resets its own)."""
        if self._stopping or self._proc is None:
            return False
        if self._proc.poll() is None and self._rx is not None and self._rx.is_alive():
            return False
        old, old_conn = self._proc, self._conn
        with self._tx_cv:
            self._epoch += 1  # first: the old threads' view of its end (EOF once killed) is no failure of the new
            self._tx_msg = None  # it was for the old process
            self._tx_cv.notify_all()
        if old.poll() is None:
            old.kill()
        try:
            old.wait(timeout=1.0)
        except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired: left to the OS (it was killed)
            pass
        try:
            old_conn.close()
        except OSError:
            pass
        self.start()
        return True

    def _send(self, conn: Any, epoch: int) -> None:
        while True:
            with self._tx_cv:
                while self._tx_msg is None and epoch == self._epoch:
                    self._tx_cv.wait()
                if epoch != self._epoch:
                    return
                msg, self._tx_msg = self._tx_msg, None
            try:
                conn.send(msg)
            except (OSError, ValueError):
                return
            if msg[0] == "stop":
                return

    def _queue(self, msg: tuple) -> None:
        with self._tx_cv:
            if self._tx_msg is not None and self._tx_msg[0] == "stop":
                return
            self._tx_msg = msg
            self._tx_cv.notify()

    def post(self, job: Job) -> None:
        gen = self._new_job(job)
        if self._conn is not None:
            self._queue(("job", gen, job))

    def cancel(self) -> None:
        gen = self._new_job(None)
        if self._conn is not None:
            self._queue(("cancel", gen, None))

    def stop(self) -> None:
        self._stopping = True
        self._new_job(None)
        if self._proc is None:
            return
        self._queue(("stop",))
        try:
            self._proc.wait(timeout=1.0)  # inside a rollout it reads "stop" only afterwards: no state to lose
        except Exception:  # noqa: BLE001 - subprocess.TimeoutExpired
            self._proc.terminate()
            try:
                self._proc.wait(timeout=5.0)
            except Exception:  # noqa: BLE001
                self._proc.kill()

    def _receive(self, conn: Any, epoch: int) -> None:
        proc = self._proc
        while True:
            try:
                kind, gen, payload = conn.recv()
            except (EOFError, OSError):
                if not self._stopping and epoch == self._epoch:
                    self._fail(None, f"decision worker process ended (exit code {proc.poll()})")
                return
            except Exception as exc:  # noqa: BLE001 - e.g. an unpicklable message: the loop must hear of it
                if epoch == self._epoch:
                    self._fail(None, f"decision worker message: {type(exc).__name__}: {exc}")
                return
            if epoch != self._epoch:
                return
            if kind == "result":
                payload.latency_ticks = int(round(payload.latency_ticks))
                payload.ready_tick = self._tick()
                self._accept(gen, res=payload)
            elif kind == "frontier":
                self._accept(gen, frontier=payload)
            elif kind == "error":
                self._fail(gen, payload)


# --- the per-tick state machine ----------------------------------------------------------------------------
@dataclass
class TaskSpec:
    """A task given as a target in task coordinates, optionally with its own step count and start (a
    scenario's task, for ``start_task``); a plain SE3 goal gets N from the speeds and starts at the tip."""

    target: Any
    steps: int | None = None
    start: Any = None
    angle_path: str | None = None


@dataclass
class Approach:
    """A straight joint-space line to ``q_target`` (the scenario's start), then ``then(q)``, the task."""

    q_target: np.ndarray
    then: Callable[[np.ndarray], Any]


def scenario_start(robot: Robot, scenario, q: np.ndarray) -> "TaskSpec | Approach":
    """``start_task``: the scenario's own task if the arm is at its start configuration, else first an approach
    to it (a real arm, like the simulated WAM, starts at its home pose, not at the scenario's start)."""
    if np.max(np.abs(np.asarray(q) - scenario.q0)) <= 1e-3:
        return scenario_task(robot, scenario, q)
    return Approach(np.asarray(scenario.q0, dtype=float).copy(), lambda qq: scenario_task(robot, scenario, qq))


def scenario_task(robot: Robot, scenario, q: np.ndarray) -> TaskSpec:
    """``start_task``: the scenario's own task (its start, steps and angle path) when the arm is at its start
    configuration, else a line from the current tip to the scenario's goal at the configured speeds."""
    if np.max(np.abs(np.asarray(q) - scenario.q0)) <= 1e-3:
        return TaskSpec(scenario.goal, scenario.steps, scenario.start, scenario.angle_path)
    return TaskSpec(scenario.goal)


@dataclass
class Status:
    """What diagnostics and markers show; written by the loop, read by the node's timers."""

    state: str = "waiting_for_state"
    reason: str = ""
    hstar: float = math.nan
    gamma_h: float = math.nan
    gamma_s: float = math.nan
    w1: float = math.nan
    w1_prime: float = math.nan
    behavior: int = 0
    nearest_link: int = 0  # 1-based as in the paper; 0 = none
    step: int = 0
    steps: int = 0
    position_error: float = math.nan
    orientation_error: float = math.nan
    goal_reached: bool = False
    phase: str = ""  # "approach" (joint line to the start_task's start) or "task" while a task runs
    self_motion_periods: int = 0
    decisions: int = 0
    rechecks: int = 0
    decision_latency_ticks: int = -1  # last
    decision_latency_max_ticks: int = -1
    decision_lead_ticks: int = 0  # last: ticks between the result being ready and the loop using it (>= 0)
    decision_wait_ticks: int = 0  # total ticks the loop held mid-task waiting for a decision
    start_wait_ticks: int = 0  # total ticks tasks waited at their start for the worker's plan-ahead
    commands_filtered: int = 0
    rejected_joint_states: int = 0
    rejected_obstacles: int = 0
    rejected_goals: int = 0
    goals_accepted: int = 0  # tasks started
    goal_rejection: str = ""
    obstacle_version: int = 0
    tracking_error: float = math.nan  # max |q_measured - q_commanded|
    tracking_error_max: float = 0.0  # its largest value since the node's last diagnostics message (it resets it)
    # rad the first measured position (the first command) was outside the joint limits by; the following commands
    # brought it in at the joints' velocity limits
    first_command_clip: float = 0.0
    state_age: float = math.nan  # s, age of the newest joint state at the last command
    st: DistanceState | None = None
    traj: LineTrajectory | None = None
    obstacles: list[Obstacle] = field(default_factory=list)


class ControlCore:
    """Everything the control loop does per tick, independent of ROS. Inputs arrive from other threads through
    the ``on_*`` methods (cheap, under a lock); ``tick`` runs on the loop thread only and returns the command to
    publish (None: publish nothing, no valid joint state yet)."""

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
        # things worth one log line (level, text), for the node to log off the loop thread
        self.events: collections.deque[tuple[str, str]] = collections.deque(maxlen=100)
        p = cfg.params
        self.field = DistanceField(robot, [], p.delta, p.beta_gradient, p.collision_margin)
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
        self.mode = "idle"
        self.fault = False
        self._approach: tuple | None = None  # (q_from, q_target, steps, then) while approaching
        self._settle_from: int | None = None  # tick the task's last step was sent; then waiting for the arm
        self._q_now: np.ndarray | None = None  # the measured position this tick
        self._abort_reason = ""  # mode 'fault': why the task was aborted
        self._requested: tuple | None = None  # (task_id, version, t) of the job posted for a decision at t
        self._recheck_pending = False
        self._started = False
        # while the first command (the measured position) is outside the joint limits: (start, target, ticks per
        # joint, ticks done); see _into_limits_step
        self._into_limits: tuple[np.ndarray, np.ndarray, np.ndarray, int] | None = None
        self._idle_every = max(1, int(cfg.rate_hz / 10))
        self._dirty = True
        self.status.obstacles = copy_obstacles(self.field.obstacles)
        self._start_goal = start_goal
        if cfg.decision_worker == "process":
            self.worker: _WorkerBase = ProcessDecisionWorker((cfg.robot, cfg.tip_frame, cfg.task), p, self.max_step,
                                                             cfg.rate_hz, lambda: self.ticks,
                                                             0 if cfg.loop_priority > 0 or sim_time else WORKER_NICE,
                                                             cfg.worker_cpus, vmax)
        else:
            self.worker = DecisionWorker(factory, p, self.max_step, lambda: self.ticks)
        self.worker.start()  # now, not in a tick: spawning a process takes a while

    # --- inputs (any thread) ---------------------------------------------------------------------------
    def on_joint_state(self, q: np.ndarray, rx_time: float, stamp: float) -> None:
        """A joint state received at ``rx_time`` (monotonic), stamped ``stamp`` (0: unstamped). A state whose
        nonzero stamp is not newer than the last one is the same (or an older) measurement again, e.g. a stuck
        publisher re-sending it: it does not count as fresh, so a frozen arm state ends in ``fault``."""
        with self._lock:
            if stamp > 0 and self._stamp > 0 and not stamp > self._stamp:
                return
            self._q_meas, self._rx_time, self._stamp = q, rx_time, stamp

    def on_obstacles(self, positions: np.ndarray, rotations: np.ndarray) -> None:
        with self._lock:
            self._pending_obstacles = (positions, rotations)

    def on_goal(self, goal) -> None:
        with self._lock:
            self._pending_goal = goal

    def request_stop(self) -> None:
        with self._lock:
            self._stop_request = True
            self._pending_goal = None

    def snapshot_command(self) -> np.ndarray | None:
        q = self.q_cmd
        return None if q is None else q.copy()

    def can_accept_goal(self) -> str | None:
        """Why a goal cannot be accepted now, or None."""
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
        return None

    # --- one control tick (loop thread) ----------------------------------------------------------------
    def tick(self, now: float, wall: float | None = None) -> np.ndarray | None:
        """``now``: monotonic seconds (freshness, compared with ``rx_time``); ``wall``: the clock of the
        states' header stamps (for the reported state age)."""
        self.ticks += 1
        with self._lock:
            q_meas, rx, stamp = self._q_meas, self._rx_time, self._stamp
        s = self.status
        fresh = q_meas is not None and now - rx <= self.cfg.state_timeout
        if self.q_cmd is None:
            if not fresh:
                s.state = "waiting_for_state"
                return None
            q_meas = np.array(q_meas, dtype=float)
            target = np.clip(q_meas, self.lower, self.upper)
            clip = float(np.max(np.abs(target - q_meas)))
            if clip > LIMIT_SLACK:
                s.state, s.reason = "waiting_for_state", "measured position is outside the joint limits"
                return None
            # the first command is the measured position, exactly, even up to LIMIT_SLACK past the joint limits:
            # a joint out there is brought in at its velocity limit by the following ticks (_into_limits_step),
            # never in one jump; goals and obstacles from the next tick, tasks once every joint is inside
            self.q_cmd = q_meas.copy()
            self.mode = s.state = "idle"
            s.reason = ""
            if clip > 0:
                out = np.flatnonzero(target != q_meas)
                n = np.zeros(len(q_meas), dtype=int)
                n[out] = np.ceil(np.abs(target - q_meas)[out] / self.max_step[out]).astype(int)
                self._into_limits = (q_meas.copy(), target, n, 0)
                joints = ", ".join(f"{self.cfg.joint_names[j]} {q_meas[j]:.4g} "
                                   f"{'>' if q_meas[j] > target[j] else '<'} {target[j]:.4g}" for j in out)
                ticks = int(n.max())
                s.first_command_clip = clip
                s.reason = (f"measured position outside the joint limits by {clip:.3g} rad ({joints}): "
                            f"brought in at the joint velocity limit over {ticks} ticks "
                            f"({ticks / self.cfg.rate_hz:.3g} s) before any task")
                self.events.append(("warn", f"first command: {s.reason}"))
            return self.q_cmd.copy()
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
            s.reason = self._abort_reason if self.mode == "fault" else ""  # fresh states: a paused task resumes
        self.fault = not fresh
        if obstacles is not None:
            try:
                self._apply_obstacles(*obstacles)
            except Exception as exc:  # noqa: BLE001 - keep the previous set
                s.rejected_obstacles += 1
                s.reason = f"obstacles rejected: {type(exc).__name__}: {exc}"
        if stop:
            self._cancel("stopped")
        if goal is not None:
            try:
                self._start_task(goal)
            except Exception as exc:  # noqa: BLE001 - a goal that cannot become a task is rejected, not fatal
                s.rejected_goals += 1
                s.goal_rejection = f"cannot start the task: {type(exc).__name__}: {exc}"
                self._cancel("goal rejected")
        if self.fault:
            s.state, s.reason = "fault", f"joint_states older than state_timeout ({self.cfg.state_timeout:g} s)"
            return self.q_cmd  # hold; the task (if any) is paused and resumes when fresh states return
        if self.mode in ("tracking", "self_motion") and s.tracking_error > self.cfg.max_tracking_error:
            self._abort_not_following(s.tracking_error)
        q_next = self.q_cmd
        if self.mode not in ("tracking", "self_motion") and (self.ticks % self._idle_every == 0 or self._dirty):
            # holding: distances for diagnostics and markers only, at ~10 Hz
            self._dirty = False
            st = self.field.evaluate(self.q_cmd, "none")
            s.st, s.hstar = st, st.hstar
            s.nearest_link = st.nearest_link + 1 if math.isfinite(st.hstar) else 0
        if into:
            q_next = self._into_limits_step()  # mode idle: no task runs meanwhile
        elif self.mode in ("tracking", "self_motion"):
            try:
                q_next = self._step()
            except Exception as exc:  # noqa: BLE001 - never crash the loop: hold and say why
                self._finish("no_solution", f"internal error: {type(exc).__name__}: {exc}")
                q_next = self.q_cmd
        cmd, modified = safe_command(self.q_cmd, q_next, self.lower, self.upper, self.max_step)
        s.commands_filtered += int(modified and q_next is not self.q_cmd)
        self.q_cmd = cmd
        if into and np.all(cmd >= self.lower) and np.all(cmd <= self.upper):
            self._into_limits = None  # inside: a pending goal or start_task starts from the next tick
        s.state = self.mode
        return cmd

    # --- helpers ---------------------------------------------------------------------------------------
    def _into_limits_step(self) -> np.ndarray:
        """The next command while the first one (the measured position) is outside the joint limits: each joint
        out there moves straight in at max_step per tick, reaching its limit exactly after ceil(excess /
        max_step) ticks (computed from the start, so no rounding piles up); the others hold. ~/stop does not
        stop it (holding outside the limits is not a safe state to keep); stale states pause it (the caller
        holds)."""
        q0, target, n, k = self._into_limits
        k += 1
        self._into_limits = (q0, target, n, k)
        toward = np.sign(target - q0)
        q = q0 + toward * (k * self.max_step)
        q = np.where(toward > 0, np.minimum(q, target), np.maximum(q, target))  # never past the limit
        return np.where(k >= n, target, q)

    def _abort_not_following(self, te: float) -> None:
        """The measured arm is more than max_tracking_error from the command (a driver that rejects commands,
        e.g. an arm not activated, or lags far behind, or an arm held back): the task (approach, task or settle)
        is aborted and the current command held. It does not resume by itself: the arm, once it follows again,
        moves at most max_tracking_error (+ a step) to the held command, and nothing further without a new goal
        (accepted once the tracking error is back within max_tracking_error) or ~/stop."""
        self._abort_reason = (f"arm not following the commands (tracking error {te:.3g} rad > max_tracking_error "
                              f"{self.cfg.max_tracking_error:g} rad): task aborted, holding the last command")
        self._finish("fault", self._abort_reason)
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
        self._dirty = True
        self.status.obstacle_version = self.version
        self.status.obstacles = copy_obstacles(self.field.obstacles)
        if self.mode in ("tracking", "self_motion") and self._task_running():
            # anticipations made against the old set are void; an active self motion is checked again (an
            # approach checks each of its steps against the current set itself, and has no job)
            recheck = self.period is not None and self.period.start <= self.t <= self.period.end
            self._post(recheck=recheck)

    def _task_running(self) -> bool:
        """A CTS task (not an approach, not the wait for the arm after its last step) is running."""
        return self.traj is not None and self._approach is None and self._settle_from is None

    def _post(self, recheck: bool = False) -> None:
        if self.cfg.params.method != "cts" or not self._task_running():
            return
        self.worker.post(Job(self.task_id, self.version, copy_obstacles(self.field.obstacles), self.traj,
                             self.t, self.q_cmd.copy(), self.period if recheck else None, recheck))
        self._requested = (self.task_id, self.version, self.t) if recheck else None
        self._recheck_pending = recheck
        if recheck:
            self.period = None  # paused until the recheck returns as a decision at this step

    def _approach_path(self, q_from: np.ndarray, q_to: np.ndarray) -> list[np.ndarray] | None:
        """Waypoints of a collision-free joint path q_from -> q_to: the straight line if it keeps
        APPROACH_CLEARANCE, else one via point (q_to with the base joint turned aside, so the arm unfolds beside
        the obstacles and then swings in; from the WAM home pose the straight line to the paper's starts passes
        through the pole). None if no candidate is free."""
        obs = copy_obstacles(self.field.obstacles)
        f = DistanceField(self.robot, obs, self.cfg.params.delta, self.cfg.params.beta_gradient,
                          self.cfg.params.collision_margin + APPROACH_CLEARANCE)

        def free(path: list[np.ndarray]) -> bool:
            return not any(f.swept_collision(a, b, max_iter=100000)[0] for a, b in zip(path, path[1:]))

        if free([q_from, q_to]):
            return [q_from, q_to]
        for off in APPROACH_VIA_OFFSETS:
            via = q_to.copy()
            via[0] += off
            if self.lower[0] <= via[0] <= self.upper[0] and free([q_from, via, q_to]):
                return [q_from, via, q_to]
        return None

    def _start_approach(self, ap: Approach) -> None:
        """A joint path q_cmd -> ap.q_target at approach_velocity, swept-checked whole before moving."""
        s = self.status
        self.worker.cancel()
        self.traj = self.planner = None
        self.period = None
        self._approach = None
        self._settle_from = None
        q_from, q_to = self.q_cmd.copy(), np.asarray(ap.q_target, dtype=float)
        if np.any(q_to < self.lower) or np.any(q_to > self.upper):
            self._finish("no_solution", "approach: the scenario's start configuration is outside the joint limits")
            return
        path = self._approach_path(q_from, q_to)
        if path is None:
            self._finish("no_solution", "approach: every joint path tried to the scenario's start (straight, "
                                        "or via the base joint turned aside) collides: holding")
            return
        # the fastest joint at approach_velocity, none above its own max_joint_velocity
        step = np.minimum(self.cfg.approach_velocity, self.cfg.max_joint_velocity) / self.cfg.rate_hz
        segs = [(a, b, max(1, math.ceil(float(np.max(np.abs(b - a) / step))))) for a, b in zip(path, path[1:])]
        self._approach = [segs, 0, ap.then]
        self.t = 0
        self.mode = "tracking"
        s.phase, s.steps, s.step, s.reason, s.goal_reached = "approach", sum(n for *_, n in segs), 0, "", False
        s.position_error = s.orientation_error = math.nan
        s.traj = None

    def _approach_step(self) -> np.ndarray:
        segs, k, then = self._approach
        q, s = self.q_cmd, self.status
        q_from, q_to, n = segs[k]
        done_before = sum(m for *_, m in segs[:k])
        if self.t - done_before >= n:
            if k + 1 < len(segs):
                self._approach[1] = k = k + 1
                q_from, q_to, n = segs[k]
                done_before += segs[k - 1][2]
            else:
                # at the start (q_cmd is q_to exactly): hand over to the scenario's own task, holding this tick
                self._approach = None
                self._start_task(then(q))
                return q
        if not s.tracking_error <= min(APPROACH_FOLLOW, 0.5 * self.cfg.max_tracking_error):
            s.reason = f"approach: waiting for the arm to follow (|q_measured - q_commanded| = {s.tracking_error:.3g} rad)"
            return q
        s.reason = ""
        i = self.t - done_before + 1
        q_next = q_to.copy() if i >= n else q_from + i / n * (q_to - q_from)
        # every step again: the obstacles may have moved since the path was checked
        hit, _, h = self.field.swept_collision(q, q_next)
        s.hstar = h
        if hit:
            self._finish("no_solution", f"approach: the next step would collide (H* = {h:.3g} m): holding")
            return q
        self.t += 1
        s.step = self.t
        return q_next

    def _start_task(self, goal) -> None:
        if isinstance(goal, Approach):
            self._start_approach(goal)
            return
        self._approach = None
        self._settle_from = None
        note = self.worker.recover()  # a failure during an earlier task must not fail this one
        if note:
            self.events.append(("warn", note))
        r = self.robot
        start = task_point(r, r.tip_pose(self.q_cmd))
        angle_path = "shortest" if r.task == "planar" else "as_given"
        if isinstance(goal, TaskSpec):
            target = goal.target
            n = goal.steps or steps_for(r, start, target, self.cfg)
            if goal.start is not None:
                start = goal.start
            angle_path = goal.angle_path or angle_path
        else:
            target = task_point(r, goal)
            n = steps_for(r, start, target, self.cfg)
        self.traj = LineTrajectory(r.task, start, target, n, angle_path)
        self.goal = target
        self.planner = make_planner(r, self.field, self.cfg.params, self.traj, self.max_step)
        self.task_id += 1
        self.t = 0
        self.period = None
        self.mode = "tracking"
        # only CTS needs decisions (Algorithm 2); the baselines run without the worker
        self._started = self.cfg.start_lead_steps <= 0 or self.cfg.params.method != "cts"
        s = self.status
        s.goals_accepted += 1
        s.phase = "task"
        s.steps, s.step, s.reason, s.goal_reached = n, 0, "", False
        s.position_error = s.orientation_error = math.nan
        s.traj = self.traj
        self._post()

    def _cancel(self, reason: str) -> None:
        self._approach = None
        self._settle_from = None
        self.worker.cancel()
        self.traj = self.planner = None
        self.period = None
        self.mode = "idle"
        self.status.reason = reason

    def _finish(self, mode: str, reason: str) -> None:
        self._approach = None
        self._settle_from = None
        self.worker.cancel()
        self.period = None
        self.mode = mode
        self.status.reason = reason

    def _step(self) -> np.ndarray:
        if self._approach is not None:
            return self._approach_step()
        pl, s, q = self.planner, self.status, self.q_cmd
        st = pl.evaluate(q)
        s.st = st
        s.hstar = st.hstar
        s.nearest_link = st.nearest_link + 1 if math.isfinite(st.hstar) else 0
        if self._settle_from is not None:
            return self._settle()
        if self.worker.error:
            self._finish("no_solution", f"decision worker failed: {self.worker.error}")
            return q
        if not self._started:
            # start moving once the worker has planned start_lead_steps ahead (decisions included), so that a
            # decision needed early is ready when its step comes instead of stopping the arm mid-motion
            lead = min(pl.traj.steps, self.cfg.start_lead_steps)
            mine = (self.task_id, self.version)
            self._wait_worker(lambda: self.worker.frontier[:2] == mine and self.worker.frontier[2] >= lead)
            fr = self.worker.frontier
            if fr[:2] != mine or fr[2] < lead:
                s.reason = f"planning ahead ({max(0, min(fr[2], lead)) if fr[:2] == (self.task_id, self.version) else 0}/{lead} steps)"
                s.start_wait_ticks += 1
                return q
            self._started = True
            s.reason = ""
        if self.period is not None and self.t > self.period.end:
            self.period = None
        out = plan_step(pl, st, self.t, self.period, self.max_step)
        if self._recheck_pending and out.kind != "decide":
            # with the new obstacles no self motion is wanted here: the recheck is moot, re-anticipate from here
            self._post()
        if out.kind == "decide":
            res = self._decision()
            if res is None:
                s.reason = "holding: waiting for the self-motion decision (Algorithm 2)"
                return q  # hold this step until the decision is ready
            s.reason = ""
            if res.behavior == 0:
                self._finish("no_solution", "no collision-free self motion (Algorithm 1 line 12)")
                return q
            self.period = res.period()
            s.self_motion_periods += 1
            s.w1, s.w1_prime, s.behavior = res.w1, res.w1_prime, res.behavior
            out = plan_step(pl, st, self.t, self.period, self.max_step)
        if out.kind == "done":
            self._trajectory_sent(st.tip)
            return q
        if out.kind == "collision":
            self._finish("no_solution", "the next step would collide: holding")
            return q
        if self.cfg.stop_clearance > 0:
            # the planner's own check (plan_step) is against collision_margin; what is sent keeps stop_clearance
            # more, since a real arm overshoots a command that stops short of an obstacle
            hit, _, h = pl.field.swept_collision(q, out.q_next, st.hstar,
                                                 margin=pl.p.collision_margin + self.cfg.stop_clearance)
            if hit:
                self._finish("no_solution", f"the next step would come within stop_clearance "
                                            f"{self.cfg.stop_clearance:g} m of an obstacle (H* = {h:.3g} m): holding")
                return q
        mo = out.motion
        s.gamma_h, s.gamma_s = mo.gamma_h, mo.gamma_s
        if not out.self_motion:
            s.w1 = s.w1_prime = math.nan
            s.behavior = 0
        self.mode = "self_motion" if out.self_motion else "tracking"
        self.t += 1
        s.step = self.t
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
            self._finish("done", f"trajectory finished outside the goal tolerance (commanded tip {e_p:.3g} m, "
                                 f"{e_o:.3g} rad from the goal)")
            return
        self._settle_from = self.ticks
        self.mode = "tracking"
        s.reason = "the last command is sent: waiting for the measured arm to reach the goal"

    def _settle(self) -> np.ndarray:
        """After the last step: hold until the measured tip is within the goal tolerance (``goal_reached``,
        ``done``), or SETTLE_TIMEOUT (``done``, not reached; the tracking error check aborts a stuck arm first)."""
        s = self.status
        e_p, e_o, ok = self._goal_error(self.robot.tip_pose(self._q_now))
        s.position_error, s.orientation_error = e_p, e_o
        if ok:
            s.goal_reached = True
            self._finish("done", "goal reached")
        elif self.ticks - self._settle_from > SETTLE_TIMEOUT * self.cfg.rate_hz:
            self._finish("done", f"trajectory finished, but the measured tip is {e_p:.3g} m, {e_o:.3g} rad from the "
                                 f"goal after {SETTLE_TIMEOUT:g} s (outside the goal tolerance)")
        else:
            s.reason = f"the last command is sent: waiting for the measured arm ({e_p:.3g} m, {e_o:.3g} rad from the goal)"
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
        key = (self.task_id, self.version, self.t)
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
            self._requested = None
            self._recheck_pending = False
            return res
        s.decision_wait_ticks += 1
        on_track = fr[:2] == key[:2] and fr[2] <= self.t and res is None
        if not on_track and self._requested != key:
            # the worker's anticipation did not predict this state (or predicted no decision here): ask for
            # exactly this step
            self._post()
            self._requested = key
        return None


if __name__ == "__main__":
    import sys

    if len(sys.argv) == 3 and sys.argv[1] == "--decision-worker":
        # through the package module, so that pickled results name cts_ros.control classes, not __main__'s
        from cts_ros.control import _worker_main as worker_main

        worker_main(int(sys.argv[2]))
    else:
        sys.exit("usage: python -m cts_ros.control --decision-worker FD  (started by the controller node)")
