"""What the controller publishes about itself: its mode (one str Enum: the published state strings), the
internal phase of a task, ``Status``, the figures ``~/status``, diagnostics and markers show, and ``GoalLog``,
each goal's lifecycle (accepted, executing, succeeded, canceled, aborted, rejected, with the reason)."""
from __future__ import annotations

import collections
import dataclasses
import functools
import math
import threading
import uuid
from dataclasses import dataclass, field
from enum import Enum, StrEnum
from typing import Any, Callable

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
    obstacle_updates_kept: int = 0  # obstacle changes within obstacle_recheck_tolerance of what the plan assumed
    # ticks from the obstacles message that voided the plan (a hold: that the decision was asked against) to the
    # loop using a decision made against it: last, and largest
    obstacle_to_decision_ticks: int = -1
    obstacle_to_decision_max_ticks: int = -1
    tracking_error: float = math.nan  # max |q_measured - q_commanded|
    tracking_error_max: float = 0.0  # its largest value since the node's last diagnostics message (it resets it)
    # rad the first measured position (the first command) was outside the joint limits by; the following commands
    # brought it in at the joints' velocity limits
    first_command_clip: float = 0.0
    state_age: float = math.nan  # s, age of the newest joint state at the last command
    st: DistanceState | None = None
    traj: LineTrajectory | None = None
    obstacles: list[Obstacle] = field(default_factory=list)
    goals: "GoalLog" = field(default_factory=lambda: GoalLog())


class GoalState(StrEnum):
    """Where a goal is (``~/status`` ``goal.status``); ``code`` is its action_msgs/GoalStatus value."""

    ACCEPTED = "accepted"  # checked (frame, reach) and handed to the loop, not started yet
    EXECUTING = "executing"  # its approach, task or settling runs
    SUCCEEDED = "succeeded"  # done, the measured tip within the goal tolerance
    CANCELED = "canceled"  # ~/stop, or superseded by a newer goal
    ABORTED = "aborted"  # ended without reaching the goal: no_solution, fault, or done outside the tolerance
    REJECTED = "rejected"  # refused (unknown frame, out of reach, not now): never executed

    @property
    def code(self) -> int:
        """action_msgs/GoalStatus.status (a rejected goal is STATUS_ABORTED there: that message has no rejected)."""
        return {"accepted": 1, "executing": 2, "succeeded": 4, "canceled": 5, "aborted": 6, "rejected": 6}[self]

    @property
    def terminal(self) -> bool:
        """The goal's last state."""
        return self not in (GoalState.ACCEPTED, GoalState.EXECUTING)


@dataclass
class GoalRecord:
    """One goal's lifecycle: its id (16 bytes, a UUID), its stamp (s: the goal message's header stamp, else when it
    arrived), its source, its state and the reason of the last change."""

    goal_id: bytes
    stamp: float
    source: str
    state: GoalState
    reason: str = ""
    ref: Any = None  # the goal object handed to the core (to find the record when its task starts)

    def as_dict(self) -> dict:
        """JSON-ready: id as 32 hex digits."""
        return {"id": self.goal_id.hex(), "stamp": self.stamp, "source": self.source, "status": str(self.state),
                "code": self.state.code, "reason": self.reason}


class GoalLog:
    """The last goals and where each is: written by the goal checker (accepted, rejected) and the loop (started,
    ended), read by the node's status timers. Thread-safe; ``version`` counts the changes.

    Args:
        keep: how many goals to keep (the newest).
    """

    def __init__(self, keep: int = 10) -> None:
        self._lock = threading.Lock()
        self._records: collections.deque[GoalRecord] = collections.deque(maxlen=keep)
        self.version = 0
        self.clock: Callable[[], float] = lambda: math.nan  # stamps the node's own goals (the node sets it)

    def _add(self, rec: GoalRecord) -> GoalRecord:
        self._records.append(rec)
        self.version += 1
        return rec

    def accepted(self, ref: Any, stamp: float, source: str = "goal_pose") -> GoalRecord:
        """A goal handed to the core (any thread); one still waiting to start is canceled (superseded)."""
        with self._lock:
            for r in self._records:
                if r.state is GoalState.ACCEPTED:
                    r.state, r.reason, r.ref = GoalState.CANCELED, "superseded by a newer goal", None
            return self._add(GoalRecord(uuid.uuid4().bytes, stamp, source, GoalState.ACCEPTED, "", ref))

    def rejected(self, stamp: float, reason: str, source: str = "goal_pose") -> GoalRecord:
        """A goal refused before it reached the core (any thread)."""
        with self._lock:
            return self._add(GoalRecord(uuid.uuid4().bytes, stamp, source, GoalState.REJECTED, reason))

    def started(self, ref: Any, stamp: float = math.nan) -> None:
        """The loop starts a task, an approach or a move for ``ref``: its record executes, any other executing one
        is canceled (superseded). ``ref`` without a record: the next part of the executing goal (an approach's
        task) if one executes, else recorded now, its source ``ref.kind`` if it has one (a joint move's
        ``go_home``, ``joint_goal``), else ``start_task`` (the node's own goal)."""
        with self._lock:
            mine = next((r for r in self._records if r.ref is ref and r.state is GoalState.ACCEPTED), None)
            running = [r for r in self._records if r.state is GoalState.EXECUTING]
            if mine is None and running:
                return  # the same goal goes on
            for r in running:
                r.state, r.reason, r.ref = GoalState.CANCELED, "superseded by a newer goal", None
            if mine is None:
                t = stamp if math.isfinite(stamp) else self.clock()
                kind = getattr(ref, "kind", None)
                source = kind if isinstance(kind, str) and kind else "start_task"
                mine = self._add(GoalRecord(uuid.uuid4().bytes, t, source, GoalState.EXECUTING))
            mine.state, mine.reason = GoalState.EXECUTING, ""
            self.version += 1

    def ended(self, state: GoalState, reason: str) -> None:
        """The executing goal (the loop) ends in ``state``; also ends an accepted one that never started when
        ``state`` is canceled or rejected (~/stop, or the core could not start it)."""
        with self._lock:
            pick = [r for r in self._records if r.state is GoalState.EXECUTING]
            if state in (GoalState.CANCELED, GoalState.REJECTED):
                pick += [r for r in self._records if r.state is GoalState.ACCEPTED]
            for r in pick:
                r.state, r.reason, r.ref = state, reason, None
            if pick:
                self.version += 1

    def snapshot(self) -> tuple[int, list[GoalRecord]]:
        """(version, copies of the records, oldest first)."""
        with self._lock:
            return self.version, [dataclasses.replace(r, ref=None) for r in self._records]


SKIP_FIELDS = ("st", "traj", "obstacles", "goals")  # Status fields that are objects, not figures


@functools.cache
def _figure_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls) if f.name not in SKIP_FIELDS)


def status_values(s: Status) -> dict[str, Any]:
    """Every figure of ``s`` (its fields but the objects), JSON-ready: a field added to Status shows here, in
    ``~/status``, with no other edit. ``state`` (the mode) as its string; a float NaN as None.

    Args:
        s: the status.

    Returns:
        name -> value (str, int, float, bool or None).
    """
    out: dict[str, Any] = {}
    for name in _figure_names(type(s)):
        v = getattr(s, name)
        if isinstance(v, Enum):
            v = v.value
        elif isinstance(v, float) and not math.isfinite(v):
            v = None
        elif not isinstance(v, (str, int, float, bool)) and v is not None:
            continue  # another object: not a figure
        out[name] = v
    out["task_progress"] = (s.step / s.steps) if s.steps else 0.0
    return out
