"""``start_task`` from away: the scenario's task, after an approach on a joint path to its start.

A real arm, like the simulated WAM, starts at its home pose, not at the scenario's start. The approach is a
joint-space path there: a joint move (``moves.JointMove``: each straight leg a time-optimal, jerk-limited ruckig
profile from rest to rest, its velocity capped at ``approach_velocity``), swept-checked whole before it moves,
again whenever the obstacles change (braking to rest if the rest would collide), and each step while it moves.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from ..core.distance import DistanceField, Obstacle, copy_obstacles
from ..core.model import Robot
from ..core.strategy import CTSParams
from .moves import MOVE_CLEARANCE, MOVE_FOLLOW, JointMove, MoveLimits

# the approach is a joint move (moves.py): its path keeps MOVE_CLEARANCE, it advances while the arm follows within
# MOVE_FOLLOW (the names below are the approach's since before the moves)
APPROACH_CLEARANCE = MOVE_CLEARANCE
APPROACH_FOLLOW = MOVE_FOLLOW
APPROACH_VIA_OFFSETS = (0.8, -0.8, 1.2, -1.2, 0.4, -0.4)  # rad on joint 1, tried in this order
AT_START = 1e-3  # rad: an arm this close to the scenario's start (every joint) runs the scenario's own task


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
    """A joint path to ``q_target`` (the scenario's start), then ``then(q)``, the task.

    ``plan`` finds the path and makes it a joint move (``move``), whose last command is ``q_target`` exactly.
    """

    q_target: np.ndarray
    then: Callable[[np.ndarray], Any]
    move: JointMove | None = None

    @property
    def steps(self) -> int:
        """Ticks of the whole path."""
        return 0 if self.move is None else self.move.total_ticks

    def plan(self, robot: Robot, obstacles: Sequence[Obstacle], params: CTSParams, q_from: np.ndarray,
             limits: MoveLimits, dt: float) -> str | None:
        """Plan the path from ``q_from`` and its profiles.

        Args:
            robot: the controller's robot.
            obstacles: the current obstacle set (copied).
            params: the knobs (the path keeps collision_margin + APPROACH_CLEARANCE).
            q_from: the current command.
            limits: the move's limits (scaled; the velocity capped at approach_velocity).
            dt: the control period, s.

        Returns:
            None when planned, else why there is no approach.
        """
        q_to = np.asarray(self.q_target, dtype=float)
        if np.any(q_to < robot.lower) or np.any(q_to > robot.upper):
            return "approach: the scenario's start configuration is outside the joint limits"
        path = approach_path(robot, obstacles, params, q_from, q_to)
        if path is None:
            return ("approach: every joint path tried to the scenario's start (straight, or via the base joint "
                    "turned aside) collides: holding")
        self.move = JointMove("approach", path, limits, dt, then=self.then)
        try:
            self.move.plan()
        except ValueError as exc:
            return f"approach: {exc}"
        return None


def approach_path(robot: Robot, obstacles: Sequence[Obstacle], params: CTSParams, q_from: np.ndarray,
                  q_to: np.ndarray) -> list[np.ndarray] | None:
    """Waypoints of a collision-free joint path q_from -> q_to.

    The straight line if it keeps APPROACH_CLEARANCE, else one via point (q_to with the base joint turned aside,
    so the arm unfolds beside the obstacles and then swings in; from the WAM home pose the straight line to the
    paper's starts passes through the pole).

    Args:
        robot: the robot.
        obstacles: the obstacles (copied).
        params: the knobs (delta, beta_gradient, collision_margin).
        q_from: the start.
        q_to: the end.

    Returns:
        The waypoints, or None if no candidate is free.
    """
    f = DistanceField(robot, copy_obstacles(obstacles), params.delta, params.beta_gradient,
                      params.collision_margin + APPROACH_CLEARANCE)

    def free(path: list[np.ndarray]) -> bool:
        return not any(f.swept_collision(a, b, max_iter=100000)[0] for a, b in zip(path, path[1:]))

    if free([q_from, q_to]):
        return [q_from, q_to]
    for off in APPROACH_VIA_OFFSETS:
        via = q_to.copy()
        via[0] += off
        if robot.lower[0] <= via[0] <= robot.upper[0] and free([q_from, via, q_to]):
            return [q_from, via, q_to]
    return None


def scenario_start(robot: Robot, scenario: Any, q: np.ndarray) -> TaskSpec | Approach:
    """``start_task``: the scenario's own task if the arm is at its start configuration, else first an approach to it.

    Args:
        robot: the controller's robot.
        scenario: the scenario.
        q: the first command (the measured position).

    Returns:
        The task, or the approach followed by it.
    """
    if np.max(np.abs(np.asarray(q) - scenario.q0)) <= AT_START:
        return scenario_task(robot, scenario, q)
    return Approach(np.asarray(scenario.q0, dtype=float).copy(), lambda qq: scenario_task(robot, scenario, qq))


def scenario_task(robot: Robot, scenario: Any, q: np.ndarray) -> TaskSpec:
    """``start_task``: the scenario's own task (its start, steps and angle path) when the arm is at its start
    configuration, else a line from the current tip to the scenario's goal at the configured speeds.

    Args:
        robot: the controller's robot.
        scenario: the scenario.
        q: the current command.

    Returns:
        The task.
    """
    if np.max(np.abs(np.asarray(q) - scenario.q0)) <= AT_START:
        return TaskSpec(scenario.goal, scenario.steps, scenario.start, scenario.angle_path)
    return TaskSpec(scenario.goal)
