"""Task trajectories: a straight line in position over N steps, orientation interpolated per task type.

- pose (wam7): orientation along the SO(3) geodesic R(s) = R0 exp(s log(R0^T R1)) — the shortest rotation, the
  natural "straight line" for orientation, with a constant world angular velocity.
- planar (planar4): the angle is interpolated linearly between the two numbers as given (``angle_path='as_given'``).
  The paper's task goes from 3*pi/2 to pi/4 "along a straight line in Cartesian space": taking the task
  coordinates literally, that is a decrease of 5*pi/4, not the shorter +3*pi/4 around the circle. ``'shortest'``
  is available.
- position: only the position line.

Timing: the paper's constant per-step velocity (``scaling`` None), or a time scaling s(t) along the same line
(``smooth_scaling``: the same cruise speed, reached from rest and brought back to rest with bounded acceleration, so
a task starts and ends without a velocity step; it takes the ramp time longer).

The step-s reference and its per-step task velocity (world-aligned [v; w], or (dx, dy, dtheta)) are what the
resolved-rate loop tracks; ``error`` gives the closed-loop correction term (gain 0 = the paper's open loop).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin
from ruckig import DurationDiscretization, InputParameter, Result, Ruckig, Trajectory


@dataclass
class LineTrajectory:
    """A straight task-space line from ``start`` to ``goal`` in ``steps`` equal steps (the paper's tasks): position
    linear, orientation along the geodesic.

    ``scaling``: s(t) at steps 0..steps (0 to 1, see ``smooth_scaling``) in place of the paper's t / steps.

    Raises:
        ValueError: fewer than 1 step, an unknown ``angle_path``, or a scaling that is not steps + 1 values from 0
            to 1.
    """
    task: str  # 'pose' | 'position' | 'planar'
    start: pin.SE3 | np.ndarray
    goal: pin.SE3 | np.ndarray
    steps: int
    angle_path: str = "as_given"
    scaling: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.steps < 1:
            raise ValueError("a trajectory needs at least 1 step")
        if self.scaling is not None:
            sc = self.scaling = np.asarray(self.scaling, dtype=float)
            if sc.shape != (self.steps + 1,) or sc[0] != 0.0 or sc[-1] != 1.0 or np.any(np.diff(sc) < 0):
                raise ValueError("a scaling is steps + 1 values rising from 0 to 1")
        if self.task == "pose":
            self._p0 = self.start.translation.copy()
            self._dp = self.goal.translation - self._p0
            self._R0 = self.start.rotation.copy()
            self._axis = pin.log3(self._R0.T @ self.goal.rotation)  # body-frame rotation vector
            if np.linalg.norm(self._axis) < 1e-12:  # R^T R of one rotation is not I to the bit: a hold, exactly
                self._axis = np.zeros(3)
            self._w = self._R0 @ self._axis / self.steps  # world angular velocity per step
            self._vel = np.concatenate([self._dp / self.steps, self._w])
            self._full = np.concatenate([self._dp, self._R0 @ self._axis])  # the whole line's [dp; w]
        else:
            x0 = np.asarray(self.start, dtype=float)
            x1 = np.asarray(self.goal, dtype=float).copy()
            if self.task == "planar" and self.angle_path == "shortest":
                x1[2] = x0[2] + (x1[2] - x0[2] + np.pi) % (2 * np.pi) - np.pi
            elif self.task == "planar" and self.angle_path != "as_given":
                raise ValueError("angle_path must be 'as_given' or 'shortest'")
            self._x0, self._dx = x0, x1 - x0
            self._vel = self._dx / self.steps
            self._full = self._dx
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
        if self.scaling is None:
            s = min(max(t, 0), self.steps) / self.steps
        else:
            s = float(np.interp(t, np.arange(self.steps + 1), self.scaling))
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
        if t >= self.steps or t < 0:
            return np.zeros_like(self._vel)
        if self.scaling is not None:
            return self._full * (self.scaling[t + 1] - self.scaling[t])
        return self._vel.copy()

    def smooth(self, ramp_time: float, dt: float) -> "LineTrajectory":
        """The same line with ``smooth_scaling``: this line's speed, reached and left over ``ramp_time``.

        Args:
            ramp_time: s from rest to the speed (and back); 0: this trajectory (the paper's timing).
            dt: s per step.

        Returns:
            The trajectory (``ramp_time`` more steps, about).
        """
        if ramp_time <= 0:
            return self
        sc = smooth_scaling(self.steps * dt, ramp_time, dt)
        return LineTrajectory(self.task, self.start, self.goal, len(sc) - 1, self.angle_path, sc)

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


def smooth_scaling(duration: float, ramp_time: float, dt: float) -> np.ndarray:
    """A time scaling s(k dt), 0 -> 1 at rest at both ends: at most the speed 1 / duration (a line's paper speed),
    acceleration at most that / ramp_time (a ruckig profile with no jerk limit: a trapezoid, or a triangle for a
    line shorter than a ramp), sampled per step and ending on a step at s = 1 exactly.

    Args:
        duration: the paper's duration of the line, s (its steps x dt).
        ramp_time: s from rest to the speed.
        dt: s per step.

    Returns:
        (steps + 1,) s at each step.

    Raises:
        ValueError: a non-positive duration, ramp time or step.
    """
    if not (duration > 0 and ramp_time > 0 and dt > 0):
        raise ValueError("smooth_scaling needs duration, ramp_time and dt > 0")
    v = 1.0 / duration
    inp = InputParameter(1)
    inp.current_position, inp.target_position = [0.0], [1.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [v], [v / ramp_time], [math.inf]
    inp.duration_discretization = DurationDiscretization.Discrete
    traj = Trajectory(1)
    if Ruckig(1, dt).calculate(inp, traj) not in (Result.Working, Result.Finished):
        raise ValueError("no time scaling for this line")
    n = max(1, int(round(traj.duration / dt)))
    s = np.array([traj.at_time(k * dt)[0][0] for k in range(n + 1)])
    s[0], s[-1] = 0.0, 1.0
    return np.maximum.accumulate(np.clip(s, 0.0, 1.0))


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
