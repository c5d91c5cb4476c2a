"""Inverse kinematics of the robot's task: damped least squares within the joint limits."""
from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ScenarioError
from .model import Robot
from .trajectory import task_error


def ik(robot: Robot, target: Any, seed: np.ndarray, iters: int = 2000, tol: float = 1e-10) -> np.ndarray:
    """Damped least-squares IK for the robot's task, within joint limits, from ``seed``.

    Each iteration takes dq = J^T (J J^T + 1e-6 I)^-1 e and clips q + dq into the joint limits.

    Args:
        robot: the robot; its ``task`` says what ``target`` is.
        target: an SE3 pose (task 'pose') or a task vector (position, planar).
        seed: the configuration to start from (clipped into the limits first).
        iters: the most iterations tried.
        tol: converged once the squared task error e . e is below this.

    Returns:
        The configuration reached, within the joint limits.

    Raises:
        ScenarioError: the task error did not fall below ``tol`` within ``iters`` iterations.
    """
    q = np.clip(np.asarray(seed, dtype=float), robot.lower, robot.upper)
    for _ in range(iters):
        tip = robot.tip_pose(q)
        actual = tip if robot.task == "pose" else robot.task_vector(tip)
        e = task_error(robot.task, target, actual)
        if float(e @ e) < tol:
            return q
        J = robot.task_jacobian(q)
        dq = J.T @ np.linalg.solve(J @ J.T + 1e-6 * np.eye(J.shape[0]), e)
        q = np.clip(q + dq, robot.lower, robot.upper)
    raise ScenarioError("IK did not reach the start pose from the given seed")
