"""What the controller publishes about itself: its mode (one str Enum: the published state strings), the
internal phase of a task, and ``Status``, the figures diagnostics and markers show."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum, StrEnum

from ..core.distance import DistanceState, Obstacle
from ..core.trajectory import LineTrajectory


class Mode(StrEnum):
    """The controller's state as published (diagnostics ``state``): each member is its published string."""

    WAITING_FOR_STATE = "waiting_for_state"
    IDLE = "idle"
    TRACKING = "tracking"
    SELF_MOTION = "self_motion"
    DONE = "done"
    NO_SOLUTION = "no_solution"
    FAULT = "fault"


MOVING = (Mode.TRACKING, Mode.SELF_MOTION)


class Phase(Enum):
    """Where a task is (internal; ``Status.phase`` is the published part). One field in place of four flags."""

    NONE = "none"  # no task: idle, or finished (done, no_solution, fault)
    APPROACH = "approach"  # the joint path to start_task's start (a joint move)
    MOVE = "move"  # a joint move: ~/go_home or ~/joint_goal (moves.JointMove), until the measured arm is there
    PLANNING = "planning"  # a CTS task waits at its start until the worker has planned start_lead_steps ahead
    RUNNING = "running"  # a task's steps are being sent
    RECHECK = "recheck"  # running, its active self motion being rolled out again against new obstacles (held)
    SETTLING = "settling"  # the last step is sent: waiting for the measured arm to reach the goal


@dataclass
class Status:
    """What diagnostics and markers show; written by the loop, read by the node's timers."""

    state: Mode = Mode.WAITING_FOR_STATE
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
    # "approach" (joint path to the start_task's start), "move" (~/go_home, ~/joint_goal) or "task" while one runs
    phase: str = ""
    motion: str = ""  # what runs or ran last: "task", "approach", "go_home" or "joint_goal"
    progress: float = 0.0  # fraction of the motion's commands sent (a task's steps, a move's ticks), 0..1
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
