"""``start_task`` from away: the scenario's task, after an approach on a joint path to its start.

A real arm, like the simulated WAM, starts at its home pose, not at the scenario's start. The approach is a
joint-space path there at ``approach_velocity``, swept-checked whole before it moves and each step again while it
moves (the obstacles may move meanwhile).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

from ..core.distance import DistanceField, Obstacle, copy_obstacles
from ..core.model import Robot
from ..core.strategy import CTSParams

APPROACH_CLEARANCE = 0.01  # m: the approach path keeps at least this H* (the driver tracks it closely)
# rad: the approach advances only while the measured arm follows within this (a driver that rejects commands, e.g.
# an arm not yet activated, must not let the command run ahead and then jump); at most max_tracking_error / 2
APPROACH_FOLLOW = 0.03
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

    ``plan`` finds the path and cuts it into straight segments of whole ticks; ``command(t)`` is then the
    command after approach step t, or None once the arm is at ``q_target`` (exactly).
    """

    q_target: np.ndarray
    then: Callable[[np.ndarray], Any]
    segments: list[tuple[np.ndarray, np.ndarray, int]] = field(default_factory=list)  # (from, to, ticks)
    segment: int = 0  # the one being executed

    @property
    def steps(self) -> int:
        """Ticks of the whole path."""
        return sum(n for *_, n in self.segments)

    def plan(self, robot: Robot, obstacles: Sequence[Obstacle], params: CTSParams, q_from: np.ndarray,
             step: np.ndarray) -> str | None:
        """Plan the path from ``q_from``, cut into straight segments of whole ticks.

        Args:
            robot: the controller's robot.
            obstacles: the current obstacle set (copied).
            params: the knobs (the path keeps collision_margin + APPROACH_CLEARANCE).
            q_from: the current command.
            step: (n,) the most rad per tick per joint (the fastest joint at it).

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
        self.segments = [(a, b, max(1, math.ceil(float(np.max(np.abs(b - a) / step)))))
                         for a, b in zip(path, path[1:])]
        self.segment = 0
        return None

    def command(self, t: int) -> np.ndarray | None:
        """The command after approach step ``t``.

        Args:
            t: the approach steps done.

        Returns:
            The next command, or None: the path is done (the last command was ``q_target`` exactly).
        """
        q_from, q_to, n = self.segments[self.segment]
        done_before = sum(m for *_, m in self.segments[:self.segment])
        if t - done_before >= n:
            if self.segment + 1 >= len(self.segments):
                return None
            self.segment += 1
            done_before += n
            q_from, q_to, n = self.segments[self.segment]
        i = t - done_before + 1
        return q_to.copy() if i >= n else q_from + i / n * (q_to - q_from)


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
