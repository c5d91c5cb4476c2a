"""Message contents -> arrays, or ``InputError`` with the reason; frames of the robot's URDF -> the base frame;
goal pose -> task and step count."""
from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import pinocchio as pin

from ..core.ik import ik
from ..core.model import Robot
from ..core.trajectory import LineTrajectory
from ..core.transforms import quat_to_matrix
from ..errors import InputError, ScenarioError
from .approach import TaskSpec
from .config import ControllerConfig

POSITION_LIMIT = 1e3  # m: poses farther than this are garbage, not obstacles or goals


def parse_joint_state(names: Sequence[str], positions: Sequence[float], joint_names: Sequence[str],
                      index_cache: dict | None = None) -> np.ndarray:
    """Positions in ``joint_names`` order from a JointState's names and positions; extra joints are ignored.

    Args:
        names: the message's joint names.
        positions: its positions.
        joint_names: the controller's joints, in q's order.
        index_cache: a dict to keep the name lookup of each names list in (up to 16).

    Returns:
        (n,) positions.

    Raises:
        InputError: wrong lengths, missing (unknown) names or non-finite values of our joints.
    """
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
    """Obstacle poses from a PoseArray's (position xyz, quaternion xyzw) pairs, one per configured shape.

    Args:
        poses: the pairs, in ``obstacle_shapes`` order.
        count: the number of configured shapes.

    Returns:
        (positions (k, 3), rotations (k, 3, 3)).

    Raises:
        InputError: a wrong count, a non-finite or absurdly far position, or a bad quaternion.
    """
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


def frame_in_base(robot: Robot, frame: str, base_frame: str, q: np.ndarray | None) -> pin.SE3:
    """Where a frame of the robot's URDF is in the base frame (pinocchio; tf is not used).

    A frame fixed to the base (``wam_shoulder``, libbarrett's base; the mounting plate ``wam_base``) needs no
    joint state; a frame that moves with the arm (a link, the tool frame) is placed at ``q``.

    Args:
        robot: a model of the robot (its ``data`` is used: one per thread).
        frame: a frame (link or joint) name of the URDF.
        base_frame: the controller's base frame.
        q: (n,) the configuration moving frames are placed at (the latest measured joint state), or None.

    Returns:
        T_base_frame: a pose given in ``frame`` is T_base_frame * pose in the base frame.

    Raises:
        InputError: the URDF has no such frame, or it moves with the arm and ``q`` is None.
    """
    model = robot.model
    for f in (frame, base_frame):
        if not f or not model.existFrame(f):
            raise InputError(f"frame '{f}' is not a frame of robot {robot.name}'s URDF (frames are transformed "
                             "within the URDF only; there is no tf lookup)")
    if frame == base_frame:
        return pin.SE3.Identity()
    fid, bid = model.getFrameId(frame), model.getFrameId(base_frame)
    moving = model.frames[fid].parentJoint != 0 or model.frames[bid].parentJoint != 0
    if moving and q is None:
        raise InputError(f"frame '{frame}' moves with the arm and no joint state has arrived yet")
    data = robot.data
    pin.framesForwardKinematics(model, data, q if moving else pin.neutral(model))
    return data.oMf[bid].actInv(data.oMf[fid])


def frame_moves(robot: Robot, frame: str) -> bool:
    """Whether a frame of the URDF moves with the arm (False for an unknown one).

    Args:
        robot: the robot.
        frame: the frame's name.

    Returns:
        True if a joint moves it.
    """
    model = robot.model
    return bool(frame) and model.existFrame(frame) and model.frames[model.getFrameId(frame)].parentJoint != 0


def poses_to_base(T: pin.SE3, positions: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Poses given in a frame at T (T_base_frame) in the base frame.

    Args:
        T: the frame's pose in the base frame.
        positions: (k, 3).
        rotations: (k, 3, 3).

    Returns:
        (positions (k, 3), rotations (k, 3, 3)) in the base frame.
    """
    R, p = T.rotation, T.translation
    return positions @ R.T + p, np.einsum("ij,kjl->kil", R, rotations)


def parse_goal(frame_id: str, base_frame: str, position: Sequence[float], xyzw: Sequence[float],
               robot: Robot | None = None, q: np.ndarray | None = None) -> pin.SE3:
    """The goal pose in the base frame.

    Args:
        frame_id: the goal's header frame: the base frame, or (with ``robot``) any frame of the robot's URDF.
        base_frame: the controller's base frame.
        position: (x, y, z).
        xyzw: the orientation as a quaternion.
        robot: the robot whose URDF frames may be given (its model's ``data`` is used); None: the base frame only.
        q: (n,) the latest measured joint state, for a frame that moves with the arm (``frame_in_base``).

    Returns:
        The goal pose.

    Raises:
        InputError: an unknown frame (or a moving one before any joint state), a non-finite or absurdly far
            pose, or a bad quaternion.
    """
    if frame_id != base_frame and robot is None:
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
    goal = pin.SE3(R, p)
    if frame_id != base_frame:
        goal = frame_in_base(robot, frame_id, base_frame, q) * goal
    return goal


def task_point(robot: Robot, pose: pin.SE3):
    """The task point of a tip pose: the pose itself for the pose task, else its task vector.

    Args:
        robot: the robot.
        pose: the tip pose.

    Returns:
        An SE3 pose or a task vector.
    """
    return pose if robot.task == "pose" else robot.task_vector(pose)


def steps_for(robot: Robot, start, goal, cfg: ControllerConfig) -> int:
    """N = ceil(max(distance / task_speed, angle / task_angular_speed) * rate_hz), at least 1.

    Args:
        robot: the robot (its task).
        start: the start task point.
        goal: the goal task point.
        cfg: the configuration (speeds, rate).

    Returns:
        The number of steps of the line.
    """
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
    """IK for the goal from ``seed`` within joint limits (damped least squares, ``core.ik``).

    Args:
        robot: the goal checker's own robot model.
        goal: the goal pose.
        seed: the configuration to start from (the current command).
        iters: the most iterations.

    Returns:
        A configuration reaching the goal.

    Raises:
        InputError: the goal is out of reach.
    """
    try:
        return ik(robot, task_point(robot, goal), seed, iters=iters, tol=1e-8)
    except ScenarioError:
        raise InputError("goal is out of reach (IK within joint limits did not converge)") from None


def task_line(robot: Robot, q_cmd: np.ndarray, goal: Any, cfg: ControllerConfig) -> LineTrajectory:
    """The task of a goal: a straight line in task space.

    Args:
        robot: the controller's robot.
        q_cmd: the current command (the line starts at its tip unless the goal gives a start).
        goal: an SE3 goal pose (N from the speeds, ``steps_for``) or a TaskSpec (its target, and its own steps,
            start and angle path where given).
        cfg: the configuration.

    Returns:
        The trajectory; its ``goal`` is the target in task coordinates.
    """
    start = task_point(robot, robot.tip_pose(q_cmd))
    angle_path = "shortest" if robot.task == "planar" else "as_given"
    if isinstance(goal, TaskSpec):
        target = goal.target
        n = goal.steps or steps_for(robot, start, target, cfg)
        if goal.start is not None:
            start = goal.start
        angle_path = goal.angle_path or angle_path
    else:
        target = task_point(robot, goal)
        n = steps_for(robot, start, target, cfg)
    return LineTrajectory(robot.task, start, target, n, angle_path)
