"""Message contents -> arrays, or ``InputError`` with the reason; goal pose -> task and step count."""
from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pinocchio as pin

from ..core.ik import ik
from ..core.model import Robot
from ..core.transforms import quat_to_matrix
from ..errors import InputError, ScenarioError
from .config import ControllerConfig

POSITION_LIMIT = 1e3  # m: poses farther than this are garbage, not obstacles or goals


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
    try:
        return ik(robot, task_point(robot, goal), seed, iters=iters, tol=1e-8)
    except ScenarioError:
        raise InputError("goal is out of reach (IK within joint limits did not converge)") from None

