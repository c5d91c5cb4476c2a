"""The controller's parameters: ``ControllerConfig.from_params`` turns raw parameter values into a checked
configuration, or a one-line ``ConfigError`` naming the parameter.

Steps and time: one control tick is one step of the paper, dt = 1 / rate_hz; k, H_th and the task velocities
are per step as in the paper. task_speed (m/s) and task_angular_speed (rad/s) set a goal's duration
independently of the rate (see ``inputs.steps_for``). The paper's WAM task (0.6 m in 6000 steps at 500 Hz) is
task_speed = 0.05.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
import yaml

from ..core.distance import SHAPES, Obstacle
from ..core.model import Robot, load_robot
from ..core.strategy import METHODS, CTSParams
from ..errors import ConfigError, ScenarioError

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
    "max_joint_acceleration": 1.0,  # rad/s^2 (one number or one per joint): joint moves and the approach
    "max_joint_jerk": 5.0,  # rad/s^3 (one number or one per joint)
    "home_position": None,  # ~/go_home's pose, one value per joint; None: the robot's (HOME_POSITIONS, else zeros)
    "task_timing": "smooth",  # goal_pose tasks: 'smooth' (ramps, task_ramp_time) or 'paper' (constant xdot)
    "task_ramp_time": 0.5,  # s: a smooth task reaches its speed from rest (and stops) in this time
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
    "diagnostics_rate_hz": 1.0,  # /diagnostics: health only (diagnostic_updater's 1 Hz)
    "status_rate_hz": 10.0,  # ~/status: the machine-readable status (mode, phase, goal, figures)
    "tip_pose_rate_hz": 50.0,  # ~/tip_pose; 0: off
    "command_out_type": "float64_multi_array",  # or joint_trajectory (as MoveIt Servo's command_out_type)
    "markers_rate_hz": 5.0,
    "decision_worker": "process",  # 'process' (own GIL) or 'thread' (same process)
    "decision_parallel": False,  # the process worker rolls behaviour (2) out in a helper process beside (1)
    "loop_priority": 50,  # 1..99: SCHED_FIFO for the loop thread (needs CAP_SYS_NICE, else a warning); 0: off
    "publish_at_deadline": True,  # a tick publishes at its deadline the command computed in the tick before
    "loop_wake_ahead": 2e-4,  # s: the loop wakes this early and waits out the rest of the period on the clock
    "switch_interval": 1e-4,  # s: Python's GIL switch interval in the node's process (sys.setswitchinterval)
    "worker_cpus": None,  # CPUs the decision worker process may run on (None / []: any)
    # on the wall clock (a real arm), time the control step at start-up and refuse to start if its p99 (CPU
    # time) exceeds half the period; false: skip the check
    "host_check": True,
}
COMMAND_OUT_TYPES = ("float64_multi_array", "joint_trajectory")
CTS_KNOBS = [f.name for f in fields(CTSParams) if f.name not in ("dt",)]
# the robots' home poses (the default home_position): the WAM's rest pose, J4 at its 3.1 limit (it rests at 3.13)
HOME_POSITIONS = {"wam7": [0.0, -2.0, 0.0, 3.1, 0.0, 0.0, 0.0]}
TASK_TIMINGS = ("paper", "smooth")
PARAM_NAMES = list(NODE_DEFAULTS) + CTS_KNOBS

_INF = math.inf
# name -> (kind, one-line meaning, range, read_only): the parameters' descriptors (nodes/_params.py). read_only:
# read once at start-up (the models, the loop, the worker, the timers are built from them): a restart
INFO_NODE: dict[str, tuple] = {
    "robot": ("string", "wam7, planar4, or a URDF path (then tip_frame is required)", None, True),
    "task": ("any", "pose, position or planar; empty: the robot's default", None, True),
    "base_frame": ("any", "the frame the controller works in (goals and obstacles in other URDF frames are "
                   "transformed into it); empty: the robot's base", None, True),
    "tip_frame": ("any", "end-effector frame of the task; empty: the robot's tip", None, True),
    "joint_names": ("any", "joint names matched in joint_states, the order of joint_commands; empty: the URDF's",
                    None, True),
    "rate_hz": ("double", "control ticks per second (one tick is one step of the paper), Hz", (0.0, 5000.0), True),
    "obstacle_shapes": ("any", "one YAML mapping per index of the obstacles PoseArray ({shape, radius, ...})",
                        None, True),
    "task_speed": ("double", "speed along a goal's straight line, m/s (from the next task)", (0.0, _INF), False),
    "task_angular_speed": ("double", "rotation speed about the geodesic axis, rad/s (from the next task)",
                           (0.0, _INF), False),
    "max_joint_velocity": ("any", "per-joint command velocity limit, rad/s (one number or one per joint)", None,
                           True),
    "approach_velocity": ("double", "speed of the fastest joint on the approach to start_task's start, rad/s "
                          "(from the next approach)", (0.0, _INF), False),
    "max_joint_acceleration": ("any", "joint acceleration limit of joint moves (go_home, joint_goal) and the "
                               "approach, rad/s^2 (one number or one per joint; from the next move)", None, False),
    "max_joint_jerk": ("any", "joint jerk limit of joint moves and the approach, rad/s^3 (one number or one per "
                       "joint; from the next move)", None, False),
    "home_position": ("any", "~/go_home's joint positions, one per joint within the joint limits; empty: the "
                      "robot's home (from the next move)", None, False),
    "task_timing": ("string", "goal_pose tasks: smooth (bounded acceleration, no velocity step at start and end) "
                    "or paper (constant xdot; start_task's scenario always) (from the next task)", None, False),
    "task_ramp_time": ("double", "smooth task timing: seconds to reach the task speed from rest and to stop "
                       "(from the next task)", (0.0, 60.0), False),
    "max_tracking_error": ("double", "a task is aborted when the measured arm is farther than this from the "
                           "command, rad (at once)", (0.0, _INF), False),
    "stop_clearance": ("double", "a step whose swept path comes within collision_margin + this of an obstacle is "
                       "not sent, m; 0: off (at once)", (0.0, _INF), False),
    "state_timeout": ("double", "a joint state is fresh this long, s (at once)", (0.0, _INF), False),
    "start_task": ("string", "a scenario name or YAML path run once the first joint state arrives", None, True),
    "start_lead_steps": ("integer", "a CTS task starts moving once the decision worker has planned this many "
                         "steps ahead (from the next task)", (0, 10**9), False),
    "obstacle_tolerance": ("double", "obstacle pose changes smaller than this are noise, m and rad (at once)",
                           (0.0, _INF), False),
    "goal_position_tolerance": ("double", "goal_reached: the measured tip within this of the goal, m (at once)",
                                (0.0, _INF), False),
    "goal_orientation_tolerance": ("double", "goal_reached: and within this, rad (at once)", (0.0, _INF), False),
    "diagnostics_rate_hz": ("double", "rate of the health status on /diagnostics, Hz", (0.0, _INF), True),
    "status_rate_hz": ("double", "rate of ~/status (mode, phase, goal, figures), Hz (>= 5)", (5.0, _INF), True),
    "tip_pose_rate_hz": ("double", "rate of ~/tip_pose (the measured tip in the base frame), Hz; 0: off",
                         (0.0, _INF), True),
    "command_out_type": ("string", "float64_multi_array (joint_commands) or joint_trajectory (a one-point "
                         "trajectory_msgs/JointTrajectory on joint_trajectory)", None, True),
    "markers_rate_hz": ("double", "rate of ~/markers, Hz; 0: off", (0.0, _INF), True),
    "decision_worker": ("string", "Algorithm 2 in a child 'process' or a 'thread' of the node", None, True),
    "decision_parallel": ("bool", "the process worker rolls behaviour (2) out in a helper process while it rolls "
                          "(1) out (same decisions; a second process busy)", None, True),
    "loop_priority": ("integer", "SCHED_FIFO priority of the control loop; 0: normal scheduling", (0, 99), True),
    "publish_at_deadline": ("bool", "publish at each deadline the command the tick before computed", None, True),
    "loop_wake_ahead": ("double", "the loop wakes this much before a deadline and waits out the rest, s",
                        (0.0, _INF), True),
    "switch_interval": ("double", "Python's GIL switch interval for the node's process, s", (0.0, 0.1), True),
    "worker_cpus": ("any", "CPUs the decision worker process may run on; empty: any", None, True),
    "host_check": ("bool", "time the control step at start-up and refuse a host too slow for rate_hz", None,
                   True),
}
# the CTS knobs: all from the next task (the planner, the distance field and the decision worker take them there)
INFO_CTS: dict[str, tuple] = {
    "method": ("string", "cts, gradient_projection, gradient_projection_threshold or obstacle_priority", None),
    "k": ("double", "gain of the null-space term k(I - G2 J) grad H, per step", (0.0, _INF)),
    "h_threshold": ("double", "H_th: self motion is considered only while H* < H_th, m", (0.0, _INF)),
    "delta": ("double", "delta of beta_i = delta^(d_i - d_min) (eq. 5), in (0, 1)", (0.0, 1.0)),
    "beta_gradient": ("string", "full or frozen: whether the analytic gradient differentiates beta_i", None),
    "lookahead_steps": ("integer", "Delta, the longest Algorithm 2 rollout, steps", (1, 10**9)),
    "collision_margin": ("double", "H* <= this counts as a collision, m", (0.0, _INF)),
    "gradient": ("string", "analytic or fd (eq. 6)", None),
    "fd_step": ("double", "forward-difference step of gradient: fd, rad", (0.0, _INF)),
    "w1_factor": ("double", "f: w1 = w1' f or w1' / f (> 1)", (1.0, _INF)),
    "weight_joint": ("integer", "the joint whose weight in N2 carries the parameter (0: the paper's w1)",
                     (0, 10**6)),
    "self_motion_stop": ("string", "threshold (H* >= H_th) or gamma_h (once Gamma_h >= 0)", None),
    "lookahead": ("string", "paper or trajectory: how a rollout is accepted", None),
    "self_motion_blend": ("string", "none (the paper's abrupt switch) or smooth (ramped self-motion gain)", None),
    "blend_window": ("integer", "smooth: steps of the self-motion gain's ramp in and of its ramp out", (1, 10**9)),
    "blend_h_hysteresis": ("double", "smooth, threshold stop: a self motion ends at H* >= H_th (1 + this)",
                           (0.0, _INF)),
    "blend_gamma_hysteresis": ("double", "smooth: a self motion ends at Gamma_h >= this |grad H*| |q_dot_h|",
                               (0.0, 1.0)),
    "blend_lead": ("double", "smooth: the ramp starts this fraction of blend_window early (H* predicted)",
                   (0.0, 1.0)),
    "obstacle_prediction": ("string", "none (look-ahead sees the obstacles frozen) or constant_velocity "
                            "(extrapolated from their recent poses)", None),
    "obstacle_recheck_tolerance": ("double", "a plan is checked again once the obstacles are this far from what "
                                   "it assumed, m", (0.0, _INF)),
    "hold_avoidance": ("bool", "on a hold (x_dot = 0), move in the null space out of an obstacle's way", None),
    "hold_return_gain": ("double", "hold_avoidance: null-space pull back to the hold posture per step once "
                         "clear; 0: stay", (0.0, 1.0)),
    "drift_gain": ("double", "closed-loop correction of the task error per step; 0: the paper's open loop",
                   (0.0, 1.0)),
    "obstacle_gain": ("double", "obstacle_priority only: rate of moving away, m per step", (0.0, _INF)),
    "velocity_limit_scale": ("double", "scales the planner's joint velocity limits (capped at 0.999)",
                             (0.0, _INF)),
}
PARAM_INFO: dict[str, tuple] = {**INFO_NODE, **{k: (*v, False) for k, v in INFO_CTS.items()}}
# live changes: the checks of every tick take these at once; the others (and the CTS knobs) are read when a
# task or an approach starts
LIVE_AT_ONCE = ("max_tracking_error", "stop_clearance", "state_timeout", "obstacle_tolerance",
                "goal_position_tolerance", "goal_orientation_tolerance")
LIVE_NEXT_TASK = ("task_speed", "task_angular_speed", "approach_velocity", "start_lead_steps", "max_joint_acceleration",
                  "max_joint_jerk", "home_position", "task_timing", "task_ramp_time", *CTS_KNOBS)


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


def _home(v: Any, robot: Robot) -> np.ndarray:
    """home_position: one finite value per joint within the joint limits (None / []: the robot's home)."""
    if v is None or (isinstance(v, (list, tuple)) and len(v) == 0):
        v = HOME_POSITIONS.get(robot.name, np.clip(np.zeros(robot.n), robot.lower, robot.upper).tolist())
    if isinstance(v, (str, bytes, dict)) or not hasattr(v, "__len__") or len(v) != robot.n:
        raise ConfigError(f"home_position must be a list of {robot.n} numbers, one per joint (got {v!r})")
    q = np.array([_float(f"home_position[{i}]", x) for i, x in enumerate(v)])
    out = [f"[{i}] {x:.4g} outside [{lo:.4g}, {hi:.4g}]" for i, (x, lo, hi) in enumerate(zip(q, robot.lower,
                                                                                            robot.upper))
           if not lo <= x <= hi]
    if out:
        raise ConfigError(f"home_position outside the joint limits: {', '.join(out)}")
    return q


def _is_root_frame(robot: Robot, frame: str) -> bool:
    """A frame of the URDF at the model's origin, fixed to it (the root link, or a frame that coincides with it)."""
    import pinocchio as pin

    model = robot.model
    if not model.existFrame(frame):
        return False
    f = model.frames[model.getFrameId(frame)]
    return f.parentJoint == 0 and f.placement.isApprox(pin.SE3.Identity(), 1e-12)


def _str(name: str, v: Any) -> str:
    if not isinstance(v, str):
        raise ConfigError(f"{name} must be a string (got {v!r})")
    return v


def _cts_params(v: dict[str, Any], rate: float) -> CTSParams:
    """The CTS knobs of ``v`` (each checked for its type; ranges by CTSParams.validate), dt = 1 / rate."""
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
    # the planner's own velocity limit (model limit x scale) stays inside max_joint_velocity, so no planned step
    # is ever clipped by the safety filter (clipping per joint would change the direction): the controller's
    # models of the arm carry min(URDF, max_joint_velocity) per joint (velocity_limited), and through the params
    # the scale also holds for the core's nested planners and the decision worker's. This is the planners' one
    # max-step guard; safe_command is the last one before publishing
    params.velocity_limit_scale = min(params.velocity_limit_scale, 0.999)
    return params


def parse_shape(text: Any, index: int) -> dict:
    """One ``obstacle_shapes`` entry: a YAML/JSON mapping such as ``{shape: cylinder, radius: 0.01, length: 0.7}``.

    It may carry an initial pose (position/rpy/quaternion/bottom) used until the first ``obstacles`` message.

    Args:
        text: the entry (YAML text or a mapping).
        index: its index, for the message.

    Returns:
        The mapping, with ``_has_pose`` added.

    Raises:
        ConfigError: not a mapping of a known shape with valid dimensions.
    """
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
    """The controller's checked configuration (``from_params``); ``params`` holds the CTS knobs."""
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
    decision_parallel: bool = False
    max_joint_acceleration: np.ndarray = field(default_factory=lambda: np.ones(1))  # (n,) rad/s^2
    max_joint_jerk: np.ndarray = field(default_factory=lambda: np.full(1, 5.0))  # (n,) rad/s^3
    home_position: np.ndarray = field(default_factory=lambda: np.zeros(1))  # (n,) rad
    task_timing: str = "smooth"
    task_ramp_time: float = 0.5
    status_rate_hz: float = 10.0
    tip_pose_rate_hz: float = 50.0
    command_out_type: str = "float64_multi_array"

    @property
    def dt(self) -> float:
        """Seconds per tick, 1 / rate_hz: one step of the paper."""
        return 1.0 / self.rate_hz

    @property
    def max_step(self) -> np.ndarray:
        """(n,) rad: the largest command step per tick of each joint."""
        return self.max_joint_velocity / self.rate_hz

    @classmethod
    def from_params(cls, values: dict[str, Any], robot: Robot | None = None) -> tuple["ControllerConfig", Robot]:
        """Check every parameter.

        Args:
            values: parameter names to raw values (None or missing: the default).
            robot: the robot, if loaded already (else it is loaded from ``robot``/``tip_frame``/``task``).

        Returns:
            The configuration and the robot (loading it is part of checking ``robot``/``tip_frame``/``task``).

        Raises:
            ConfigError: an unknown parameter or a bad value (one line, naming the parameter).
        """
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
        params = _cts_params(v, rate)
        vmax = _per_joint("max_joint_velocity", v["max_joint_velocity"], robot.n)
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
            decision_parallel=_bool("decision_parallel", v["decision_parallel"]),
            start_lead_steps=_int_range("start_lead_steps", v["start_lead_steps"], 0, 10**9),
            params=params,
            host_check=_bool("host_check", v["host_check"]),
            max_joint_acceleration=_per_joint("max_joint_acceleration", v["max_joint_acceleration"], robot.n),
            max_joint_jerk=_per_joint("max_joint_jerk", v["max_joint_jerk"], robot.n),
            home_position=_home(v["home_position"], robot),
            task_timing=_str("task_timing", v["task_timing"]),
            task_ramp_time=_float("task_ramp_time", v["task_ramp_time"], 0.0, lo_open=False),
            status_rate_hz=_float("status_rate_hz", v["status_rate_hz"], 0.0),
            tip_pose_rate_hz=_float("tip_pose_rate_hz", v["tip_pose_rate_hz"], 0.0, lo_open=False),
            command_out_type=_str("command_out_type", v["command_out_type"]),
        )
        if cfg.task_timing not in TASK_TIMINGS:
            raise ConfigError(f"task_timing must be 'paper' or 'smooth' (got '{cfg.task_timing}')")
        if cfg.task_ramp_time > 60.0:
            raise ConfigError(f"task_ramp_time must be <= 60 s (got {cfg.task_ramp_time:g})")
        if cfg.decision_worker not in ("process", "thread"):
            raise ConfigError(f"decision_worker must be 'process' or 'thread' (got '{cfg.decision_worker}')")
        if cfg.loop_wake_ahead >= cfg.dt:
            raise ConfigError(f"loop_wake_ahead must be < one period (1 / rate_hz = {cfg.dt:g} s; got "
                              f"{cfg.loop_wake_ahead:g})")
        if cfg.switch_interval > 0.1:
            raise ConfigError(f"switch_interval must be <= 0.1 s (got {cfg.switch_interval:g})")
        if cfg.status_rate_hz < 5.0:
            raise ConfigError(f"status_rate_hz must be >= 5 (got {cfg.status_rate_hz:g})")
        if cfg.command_out_type not in COMMAND_OUT_TYPES:
            raise ConfigError(f"command_out_type must be one of {', '.join(COMMAND_OUT_TYPES)} "
                              f"(got '{cfg.command_out_type}')")
        if base != robot.base_frame and not _is_root_frame(robot, base):
            raise ConfigError(f"base_frame must be the root frame of robot {robot.name}'s URDF ('{robot.base_frame}'"
                              f", the frame the controller computes in; got '{base}'): give goals and obstacles "
                              "in any other frame of the URDF instead")
        if cfg.max_tracking_error <= float(np.max(cfg.max_step)):
            raise ConfigError(f"max_tracking_error must be > one step of the fastest joint (max_joint_velocity / "
                              f"rate_hz = {float(np.max(cfg.max_step)):.3g} rad: the measured arm lags the command "
                              f"by a tick or more; got {cfg.max_tracking_error:g})")
        return cfg, robot

    def initial_obstacles(self) -> list[Obstacle] | None:
        """The obstacle set before any ``obstacles`` message.

        Returns:
            The shapes at their own poses if all have one, [] if there are no shapes, else None (poses unknown:
            goals are refused until a message arrives).
        """
        if not self.shapes:
            return []
        if not all(s["_has_pose"] for s in self.shapes):
            return None
        return [Obstacle.from_dict({k: x for k, x in s.items() if k != "_has_pose"}) for s in self.shapes]

    def shape_obstacles(self) -> list[Obstacle]:
        """One Obstacle per shape at the origin (poses come from messages).

        Returns:
            The obstacles.
        """
        out = []
        for s in self.shapes:
            d = {k: x for k, x in s.items() if k not in ("_has_pose", "position", "bottom", "rpy", "quaternion")}
            out.append(Obstacle.from_dict({**d, "position": [0.0, 0.0, 0.0]}))
        return out



def effective_values(values: dict[str, Any]) -> dict[str, Any]:
    """``values`` with each None replaced by its default (those whose default is None, "the robot's", stay None).

    Args:
        values: parameter name -> raw value (None: not given).

    Returns:
        Every parameter's value.
    """
    v = {**NODE_DEFAULTS, **{k: getattr(CTSParams(), k) for k in CTS_KNOBS}}
    v.update({k: x for k, x in values.items() if x is not None})
    return v


def live_change(values: dict[str, Any], changes: dict[str, Any], robot: Robot) -> tuple[ControllerConfig, str]:
    """Check a live parameter change (``ros2 param set``) with the start-up code, on the merged values.

    Args:
        values: the values in effect (start_task's scenario applied).
        changes: the parameters to change, name -> new value.
        robot: the controller's robot (robot, task and frames are read-only).

    Returns:
        The new configuration and when it applies: "applied at once", "applies from the next task", or both,
        each naming its parameters.

    Raises:
        ConfigError: refused: a parameter read only at start-up, or a bad value (from_params' message).
    """
    restart = sorted(n for n in changes if n not in LIVE_AT_ONCE and n not in LIVE_NEXT_TASK)
    if restart:
        raise ConfigError(f"{', '.join(restart)}: read only at start-up; restart the node to change it")
    cfg, _ = ControllerConfig.from_params({**values, **changes}, robot=robot)
    now = [n for n in changes if n in LIVE_AT_ONCE]
    later = [n for n in changes if n in LIVE_NEXT_TASK]
    parts = ([f"{', '.join(now)}: applied at once"] if now else []) + (
        [f"{', '.join(later)}: applies from the next task"] if later else [])
    return cfg, "; ".join(parts)


# issue 12's options on top of a scenario (like ``method``, what to compare): start_task takes them from its
# scenario only where its ``cts`` block states them, so e.g. ``cts_demo wam_hold_pole --set
# controller.hold_avoidance=true`` runs the scenario with the option; likewise smooth switching, as cts_sim --set
# self_motion_blend=smooth does offline
OPTION_KNOBS = ("hold_avoidance", "hold_return_gain", "obstacle_prediction", "obstacle_recheck_tolerance", "drift_gain",
                "self_motion_blend", "blend_window", "blend_h_hysteresis", "blend_gamma_hysteresis", "blend_lead")


def _stated_knobs(name_or_path: str) -> set[str]:
    """The keys a scenario's YAML states in its ``cts`` block."""
    import yaml

    from ..core.scenario import resolve

    try:
        doc = yaml.safe_load(resolve(name_or_path).read_text())
    except (OSError, yaml.YAMLError, ScenarioError):
        return set()
    cts = doc.get("cts") if isinstance(doc, dict) else None
    return set(cts) if isinstance(cts, dict) else set()


def apply_start_task(values: dict[str, Any]) -> Any:
    """``start_task``: load its scenario and take from it the robot, the CTS knobs (not the method: the
    ``method`` parameter picks the baseline to compare, e.g. cts_demo --method; nor the OPTION_KNOBS its YAML does
    not state) and the obstacles (shapes and
    initial poses; ``obstacles`` messages may then move them), so a demo runs the scenario as specified.
    Returns the scenario (None without start_task); ConfigError if it cannot be used."""
    if not values.get("start_task"):
        return None
    from ..core.scenario import load_scenario
    from ..core.transforms import matrix_to_quat_xyzw

    try:
        scenario = load_scenario(str(values["start_task"]))
    except ScenarioError as exc:
        raise ConfigError(f"start_task: {exc}") from None
    if values.get("robot") not in (None, scenario.robot.name):
        raise ConfigError(f"start_task: scenario robot '{scenario.robot.name}' is not robot '{values.get('robot')}'")
    values["robot"] = scenario.robot.name
    stated = _stated_knobs(str(values["start_task"]))
    for k, x in scenario.params.__dict__.items():
        if k not in ("dt", "method") and k in values and (k not in OPTION_KNOBS or k in stated):
            values[k] = x
    values["obstacle_shapes"] = [
        {**o.shape_dict(), "position": o.position.tolist(), "quaternion": matrix_to_quat_xyzw(o.rotation)}
        for o in scenario.obstacles]
    return scenario
