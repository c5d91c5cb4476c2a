"""Task trajectories: a straight line in position over N steps, orientation interpolated per task type.

- pose (wam7): orientation along the SO(3) geodesic R(s) = R0 exp(s log(R0^T R1)) — the shortest rotation, the
  natural "straight line" for orientation, with a constant world angular velocity.
- planar (planar4): the angle is interpolated linearly between the two numbers as given (``angle_path='as_given'``).
  The paper's task goes from 3*pi/2 to pi/4 "along a straight line in Cartesian space": taking the task
  coordinates literally, that is a decrease of 5*pi/4, not the shorter +3*pi/4 around the circle. ``'shortest'``
  is available.
- position: only the position line.

The step-s reference and its per-step task velocity (world-aligned [v; w], or (dx, dy, dtheta)) are what the
resolved-rate loop tracks; ``error`` gives the closed-loop correction term (gain 0 = the paper's open loop).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin


@dataclass
class LineTrajectory:
    """A straight task-space line from ``start`` to ``goal`` in ``steps`` equal steps (the paper's tasks): position
    linear, orientation along the geodesic.

    Raises:
        ValueError: fewer than 1 step, or an unknown ``angle_path``.
    """
    task: str  # 'pose' | 'position' | 'planar'
    start: pin.SE3 | np.ndarray
    goal: pin.SE3 | np.ndarray
    steps: int
    angle_path: str = "as_given"

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError("a trajectory needs at least 1 step")
        if self.task == "pose":
            self._p0 = self.start.translation.copy()
            self._dp = self.goal.translation - self._p0
            self._R0 = self.start.rotation.copy()
            self._axis = pin.log3(self._R0.T @ self.goal.rotation)  # body-frame rotation vector
            self._w = self._R0 @ self._axis / self.steps  # world angular velocity per step
            self._vel = np.concatenate([self._dp / self.steps, self._w])
        else:
            x0 = np.asarray(self.start, dtype=float)
            x1 = np.asarray(self.goal, dtype=float).copy()
            if self.task == "planar" and self.angle_path == "shortest":
                x1[2] = x0[2] + (x1[2] - x0[2] + np.pi) % (2 * np.pi) - np.pi
            elif self.task == "planar" and self.angle_path != "as_given":
                raise ValueError("angle_path must be 'as_given' or 'shortest'")
            self._x0, self._dx = x0, x1 - x0
            self._vel = self._dx / self.steps
        self._holds = not np.any(self._vel)

    @property
    def holds(self) -> bool:
        """A hold task: start = goal, the task velocity is zero throughout (``core.hold``)."""
        return self._holds

    @property
    def length(self) -> float:
        """The path length (m), orientation not counted."""
        return float(np.linalg.norm(self._dp if self.task == "pose" else self._dx[:2 if self.task == "planar" else 3]))

    def reference(self, t: int):
        """Desired task point at step t.

        Args:
            t: the step, clamped to 0..steps.

        Returns:
            An SE3 pose (task 'pose') or a task vector.
        """
        s = min(max(t, 0), self.steps) / self.steps
        if self.task == "pose":
            return pin.SE3(self._R0 @ pin.exp3(s * self._axis), self._p0 + s * self._dp)
        return self._x0 + s * self._dx

    def velocity(self, t: int) -> np.ndarray:
        """Feed-forward task velocity per step, for the step t -> t+1.

        Args:
            t: the step.

        Returns:
            (m,) velocity (world [v; w] for 'pose'); zero after the end.
        """
        if t >= self.steps:
            return np.zeros_like(self._vel)
        return self._vel.copy()

    def positions(self, num: int = 100) -> np.ndarray:
        """Sampled reference positions (for plots and markers).

        Args:
            num: the number of samples, start and goal included.

        Returns:
            (num, 3) positions for 'pose', else (num, m) task vectors.
        """
        ts = np.linspace(0, self.steps, num)
        if self.task == "pose":
            return np.array([self.reference(t).translation for t in ts])
        return np.array([self.reference(t) for t in ts])


def task_error(task: str, desired, actual) -> np.ndarray:
    """desired - actual in task velocity coordinates.

    Args:
        task: 'pose', 'position' or 'planar'.
        desired: the desired task point.
        actual: the actual one.

    Returns:
        World [dp; log3(Rd R^T)] for 'pose', else dx (the planar angle wrapped).
    """
    if task == "pose":
        return np.concatenate([desired.translation - actual.translation,
                               pin.log3(desired.rotation @ actual.rotation.T)])
    e = np.asarray(desired, dtype=float) - np.asarray(actual, dtype=float)
    if task == "planar":
        e[2] = (e[2] + np.pi) % (2 * np.pi) - np.pi
    return e


def error_norms(task: str, desired, actual) -> tuple[float, float]:
    """(position error, orientation error) between a desired and an actual task point.

    Args:
        task: 'pose', 'position' or 'planar'.
        desired: the desired task point.
        actual: the actual one.

    Returns:
        (m, rad); the orientation error is 0 for 'position'.
    """
    e = task_error(task, desired, actual)
    if task == "pose":
        return float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))
    if task == "planar":
        return float(np.linalg.norm(e[:2])), float(abs(e[2]))
    return float(np.linalg.norm(e)), 0.0
