"""Scenarios: YAML files describing a robot, a start, a straight-line task, obstacles and the CTS knobs.

Bundled: config/scenarios/{planar_point,wam_one_pole,wam_two_poles}.yaml (the paper's Section VI set-ups).
A WAM start configuration is found by IK from ``start.ik_seed`` (the paper gives only the end-effector pose);
the seed is part of the scenario, so the start is reproducible and documented.

Beyond the paper (issue 12): an obstacle may move (its ``motion``, schema in ``core.moving``), and ``goal: hold``
makes the task a hold of the start pose for ``steps`` steps (x_dot = 0, ``core.hold``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml

from .distance import DistanceField, Obstacle, copy_obstacles
from .ik import ik
from .moving import MovingWorld, ObstacleMotion
from .model import Robot, load_robot, share_dir
from .strategy import CTSParams, Planner
from ..errors import ScenarioError
from .trajectory import LineTrajectory
from .transforms import rpy_to_matrix




def scenario_names() -> list[str]:
    """The bundled scenarios.

    Returns:
        Their names, sorted.
    """
    return sorted(p.stem for p in (share_dir() / "config" / "scenarios").glob("*.yaml"))


def resolve(name_or_path: str) -> Path:
    """A scenario's file.

    Args:
        name_or_path: a bundled scenario's name or a .yaml path.

    Returns:
        The path.

    Raises:
        ScenarioError: no such file or bundled scenario.
    """
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise ScenarioError(f"no such scenario file: {p}")
        return p
    bundled = share_dir() / "config" / "scenarios" / f"{name_or_path}.yaml"
    if bundled.is_file():
        return bundled
    raise ScenarioError(f"unknown scenario '{name_or_path}' (bundled: {', '.join(scenario_names())}; "
                        "or give a .yaml path)")


@dataclass
class Scenario:
    """A loaded scenario: robot, start (by IK), straight-line task, obstacles, knobs and tolerance."""
    name: str
    robot: Robot
    obstacles: list[Obstacle]
    params: CTSParams
    q0: np.ndarray
    start: object  # SE3 or task vector
    goal: object
    steps: int
    tolerance: tuple[float, float]
    angle_path: str = "as_given"
    description: str = ""
    motions: list[ObstacleMotion | None] | None = None  # per obstacle (``core.moving``); None: all still

    def world(self, dt: float | None = None) -> MovingWorld | None:
        """The obstacles over time, if any moves.

        Args:
            dt: seconds per step (default: the scenario's ``dt``).

        Returns:
            The world, or None when every obstacle is still.
        """
        if not self.motions or all(m is None for m in self.motions):
            return None
        return MovingWorld(self.obstacles, self.motions, self.params.dt if dt is None else dt)

    def trajectory(self, steps: int | None = None) -> LineTrajectory:
        """The scenario's task line.

        Args:
            steps: in place of the scenario's step count.

        Returns:
            The trajectory.
        """
        return LineTrajectory(self.robot.task, self.start, self.goal, steps or self.steps, self.angle_path)

    def planner(self, method: str | None = None, **overrides) -> Planner:
        """A planner for the scenario, with its own copies of the knobs and obstacles.

        Args:
            method: in place of the scenario's method.
            **overrides: knobs in place of the scenario's.

        Returns:
            The planner.
        """
        params = CTSParams(**{f.name: getattr(self.params, f.name) for f in fields(CTSParams)})
        if method:
            params.method = method
        for k, v in overrides.items():
            setattr(params, k, v)
        field_ = DistanceField.from_params(self.robot, copy_obstacles(self.obstacles), params)
        return Planner(self.robot, field_, params, self.trajectory())


def _rpy(value, what: str) -> np.ndarray:
    """3 finite numbers (checked here: pinocchio's own error is a multi-line signature dump)."""
    try:
        rpy = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        rpy = None
    if rpy is None or rpy.shape != (3,) or not np.all(np.isfinite(rpy)):
        raise ScenarioError(f"{what}.rpy must be 3 finite numbers (roll, pitch, yaw), got {value!r}")
    return rpy


def _pose(d: dict, what: str) -> pin.SE3:
    if "position" not in d:
        raise ScenarioError(f"{what} needs a position")
    pos = np.asarray(d["position"], dtype=float)
    if pos.shape != (3,) or not np.all(np.isfinite(pos)):
        raise ScenarioError(f"{what}.position must be 3 finite numbers")
    return pin.SE3(rpy_to_matrix(_rpy(d.get("rpy", [0.0, 0.0, 0.0]), what)), pos)


def _obstacle(o, i: int) -> tuple[Obstacle, ObstacleMotion | None]:
    if not isinstance(o, dict):
        raise ScenarioError(f"obstacles[{i}] must be a mapping")
    o = dict(o)
    motion = o.pop("motion", None)
    if "rpy" in o:
        o = {**o, "rpy": _rpy(o["rpy"], f"obstacles[{i}]")}
    return Obstacle.from_dict(o), (None if motion is None else ObstacleMotion.from_dict(motion,
                                                                                        f"obstacles[{i}].motion"))


def _task_point(robot: Robot, d, what: str):
    if robot.task == "pose":
        if not isinstance(d, dict):
            raise ScenarioError(f"{what} must be a mapping with position and rpy")
        return _pose(d, what)
    v = np.asarray(d.get("task") if isinstance(d, dict) else d, dtype=float)
    if v.shape != (robot.m,) or not np.all(np.isfinite(v)):
        raise ScenarioError(f"{what} must be {robot.m} finite numbers for a {robot.task} task")
    return v


def load_scenario(name_or_path: str) -> Scenario:
    """Load and check a scenario.

    Args:
        name_or_path: a bundled scenario's name or a .yaml path.

    Returns:
        The scenario.

    Raises:
        ScenarioError: any problem, in one line.
    """
    path = resolve(name_or_path)
    try:
        doc = yaml.safe_load(path.read_text())
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise ScenarioError(f"{path}: a scenario must be a YAML mapping")
    try:
        return _build(doc, path)
    except ScenarioError:
        raise
    except (ValueError, TypeError, KeyError) as exc:
        raise ScenarioError(f"{path.name}: {exc}") from None


def _build(doc: dict, path: Path) -> Scenario:
    known = {"name", "description", "robot", "tip_frame", "task", "steps", "start", "goal", "obstacles", "cts",
             "tolerance", "angle_path"}
    unknown = set(doc) - known
    if unknown:
        raise ScenarioError(f"{path.name}: unknown keys {sorted(unknown)}")
    robot = load_robot(str(doc.get("robot", "")), tip_frame=doc.get("tip_frame"), task=doc.get("task"))
    steps = int(doc.get("steps", 0))
    if steps < 1:
        raise ScenarioError(f"{path.name}: steps must be >= 1")
    cts = dict(doc.get("cts") or {})
    names = {f.name for f in fields(CTSParams)}
    bad = set(cts) - names
    if bad:
        raise ScenarioError(f"{path.name}: unknown cts keys {sorted(bad)}")
    params = CTSParams(**cts)
    try:
        params.validate(robot.n)
    except ValueError as exc:
        raise ScenarioError(f"{path.name}: {exc}") from None
    obs_doc = doc.get("obstacles") or []
    if not isinstance(obs_doc, list):
        raise ScenarioError(f"{path.name}: obstacles must be a list")
    try:
        parsed = [_obstacle(o, i) for i, o in enumerate(obs_doc)]
    except ScenarioError as exc:
        raise ScenarioError(f"{path.name}: {exc}") from None
    obstacles, motions = [o for o, _ in parsed], [m for _, m in parsed]
    start_doc = doc.get("start")
    if start_doc is None:
        raise ScenarioError(f"{path.name}: needs a start")
    if isinstance(start_doc, dict) and "q" in start_doc:
        q0 = np.asarray(start_doc["q"], dtype=float)
        if q0.shape != (robot.n,):
            raise ScenarioError(f"{path.name}: start.q must have {robot.n} joint values")
        if not np.all(np.isfinite(q0)):
            raise ScenarioError(f"{path.name}: start.q must be finite numbers")
        out = (q0 < robot.lower - 1e-9) | (q0 > robot.upper + 1e-9)
        if out.any():
            j = int(np.argmax(out))
            raise ScenarioError(f"{path.name}: start.q is outside the joint limits (joint {j}: {q0[j]:.6g} not in "
                                f"[{robot.lower[j]:.6g}, {robot.upper[j]:.6g}])")
        tip = robot.tip_pose(q0)
        start = tip if robot.task == "pose" else robot.task_vector(tip)
        if robot.task == "planar" and "task" in start_doc:  # keep the paper's unwrapped angle (3*pi/2)
            given = np.asarray(start_doc["task"], dtype=float)
            if given.shape != (3,) or not np.all(np.isfinite(given)):
                raise ScenarioError(f"{path.name}: start.task must be 3 finite numbers")
            dangle = given[2] - start[2]
            if abs(math.atan2(math.sin(dangle), math.cos(dangle))) > 1e-6 \
                    or np.linalg.norm(given[:2] - start[:2]) > 1e-6:
                raise ScenarioError(f"{path.name}: start.task does not match start.q")
            start = given
    else:
        start = _task_point(robot, start_doc, "start")
        seed = start_doc.get("ik_seed") if isinstance(start_doc, dict) else None
        seed = np.zeros(robot.n) if seed is None else np.asarray(seed, dtype=float)
        if seed.shape != (robot.n,) or not np.all(np.isfinite(seed)):
            raise ScenarioError(f"{path.name}: start.ik_seed must be {robot.n} finite joint values")
        q0 = ik(robot, start, seed)
    goal = start if doc.get("goal") == "hold" else _task_point(robot, doc.get("goal"), "goal")
    tol = doc.get("tolerance") or {}
    if not isinstance(tol, dict):
        raise ScenarioError(f"{path.name}: tolerance must be a mapping {{position: .., orientation: ..}}, "
                            f"got {tol!r}")
    tolerance = (float(tol.get("position", 1e-2)), float(tol.get("orientation", 1e-2)))
    if not all(math.isfinite(t) and t > 0 for t in tolerance):
        raise ScenarioError(f"{path.name}: tolerances must be > 0")
    return Scenario(str(doc.get("name", path.stem)), robot, obstacles, params, q0, start, goal, steps, tolerance,
                    str(doc.get("angle_path", "as_given")), str(doc.get("description", "")),
                    motions if any(m is not None for m in motions) else None)
