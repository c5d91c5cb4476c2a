"""Reproducible benchmark cases: random straight-line WAM tasks with 1-3 obstacles that matter.

A case is generated from (seed, index) alone (``numpy.random.default_rng([seed, index])``), so case i is the same
whatever the number of cases asked for, and a run can be resumed or extended.

How a case is built (every constraint is checked again by ``check_case`` and the tests):
1. A start tip pose in the WAM's front workspace, the tool pointing down with a random yaw and a tilt of at most
   ``max_tilt``; a straight line of ``length`` metres (the paper's WAM tasks: 0.6 and 0.65 m in 6000 steps of
   2 ms) in a random near-horizontal direction; the orientation fixed, or (``turn_fraction`` of the cases) turning
   slowly by up to ``max_turn`` rad about a random axis over the task.
2. The goal pose must have an IK solution within the joint limits (from random seeds).
3. The start: IK of the start pose from random seeds, i.e. random points of the start pose's self-motion manifold.
   A start is kept only if task motion alone (no obstacles) completes the task within the tolerance without
   touching a joint limit, so the goal is reachable by the task line itself and any failure is the obstacles'.
4. 1-3 obstacles, poles (vertical capped cylinders standing on the floor) and spheres: each placed next to a
   point of the upper arm, elbow or forearm at a random step of the task-motion-only path, at most ``near``
   from that path's links, at least ``tip_clearance`` from the wrist and tool links along it (the links the task
   itself fixes: no self motion can move them out of the way), and at least ``start_clearance`` from the start.
5. Label: ``trivial`` if task motion alone stays clear of every obstacle (same swept test as the methods).
"""
from __future__ import annotations

import functools
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pinocchio as pin
import yaml

from ..core.distance import DistanceField, Obstacle
from ..core.ik import ik
from ..core.model import Robot, load_robot
from ..core.scenario import Scenario
from ..core.strategy import CTSParams, run
from ..core.transforms import rpy_to_matrix
from ..errors import ScenarioError

SHOULDER = np.array([0.0, 0.0, 0.346])  # the WAM's shoulder above its mounting plate (the base frame)
ARM_LINKS = (2, 3)  # 0-based: upper arm with elbow, forearm: where an obstacle forces a choice of self motion
TIP_LINKS = (4, 5, 6)  # wrist base, wrist pitch, tool plate: fixed (nearly) by the task pose itself


@dataclass(frozen=True)
class GenConfig:
    """What a generated case may be. Defaults: the paper's WAM tasks and knobs (Section VI.B)."""

    robot: str = "wam7"
    steps: int = 6000
    length: tuple[float, float] = (0.6, 0.65)
    max_tilt: float = 0.4  # rad, of the tool from pointing straight down
    turn_fraction: float = 0.5
    max_turn: float = 0.3  # rad over the whole task
    obstacles: tuple[int, int] = (1, 3)
    pole_radius: tuple[float, float] = (0.01, 0.03)
    sphere_radius: tuple[float, float] = (0.03, 0.08)
    near: float = 0.03  # m: an obstacle comes at least this close to the task-only path's links
    overlap: float = 0.03  # m: placed from this deep into a link at a step of that path to ``near`` outside it
    tip_clearance: float = 0.05  # m: from the wrist and tool links along the task-only path
    start_clearance: float = 0.02  # m: from the start configuration
    ik_seeds: int = 8
    max_attempts: int = 100
    cts: dict = field(default_factory=lambda: {"k": 0.01, "h_threshold": 0.1, "delta": 0.001,
                                                "lookahead_steps": 1000, "dt": 0.002, "lookahead": "paper",
                                                "self_motion_stop": "threshold"})
    tolerance: tuple[float, float] = (0.005, 0.02)

    def to_dict(self) -> dict:
        """JSON-ready (tuples as lists)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "GenConfig":
        """The inverse of ``to_dict``."""
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


@dataclass
class Case:
    """One generated case: its scenario document (what ``--export`` writes) and what generation found."""

    id: str
    index: int
    seed: int
    doc: dict  # a scenario YAML document: load_scenario reads it back
    meta: dict  # trivial, n_obstacles, kinds, task-only path figures, per-obstacle distances

    @property
    def trivial(self) -> bool:
        """Task motion alone stays clear of every obstacle."""
        return bool(self.meta["trivial"])

    def scenario(self, robot: Robot | None = None) -> Scenario:
        """The case as an in-memory scenario, built the way ``load_scenario`` builds its YAML file."""
        return scenario_from_doc(self.doc, robot)


@functools.lru_cache(maxsize=4)
def cached_robot(name: str) -> Robot:
    """One robot model per process and name (loading parses the URDF; runs in one process are sequential)."""
    return load_robot(name)


def case_id(index: int) -> str:
    """The case's name: case_0042."""
    return f"case_{index:04d}"


def scenario_from_doc(doc: dict, robot: Robot | None = None) -> Scenario:
    """A generated case's scenario document as a Scenario, bit-identical to ``load_scenario`` of its YAML file.

    Only the document's form that ``scenario_doc`` writes is read: start.q, goal position + rpy, obstacles with
    centre positions (and rpy), the cts knobs and the tolerance.

    Args:
        doc: the document.
        robot: a loaded robot of ``doc['robot']`` to share (default: this process's cached one).

    Returns:
        The scenario.
    """
    robot = robot or cached_robot(doc["robot"])
    q0 = np.asarray(doc["start"]["q"], dtype=float)
    g = doc["goal"]
    goal = pin.SE3(rpy_to_matrix(np.asarray(g["rpy"], dtype=float)), np.asarray(g["position"], dtype=float))
    obstacles = [Obstacle.from_dict({**o, "rpy": np.asarray(o["rpy"], dtype=float)} if "rpy" in o else o)
                 for o in doc.get("obstacles") or []]
    params = CTSParams(**doc.get("cts", {}))
    params.validate(robot.n)
    tol = doc.get("tolerance", {})
    return Scenario(doc["name"], robot, obstacles, params, q0, robot.tip_pose(q0), goal, int(doc["steps"]),
                    (float(tol.get("position", 1e-2)), float(tol.get("orientation", 1e-2))), "as_given",
                    str(doc.get("description", "")))


def write_yaml(doc: dict, path: Path, header: str = "") -> Path:
    """Write a scenario document as YAML (floats as repr: they read back exactly)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=200)
    path.write_text("".join(f"# {line}\n" for line in header.splitlines()) + text)
    return path


# --- geometry ---------------------------------------------------------------------------------------------
def _floats(v) -> list[float]:
    return [float(x) for x in np.asarray(v, dtype=float).ravel()]


def _random_unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def _start_pose(rng: np.random.Generator, cfg: GenConfig) -> pin.SE3:
    r, a, z = rng.uniform(0.3, 0.7), rng.uniform(-1.2, 1.2), rng.uniform(0.2, 0.7)
    down = rpy_to_matrix([math.pi, 0.0, 0.0])
    yaw = rpy_to_matrix([0.0, 0.0, rng.uniform(-math.pi, math.pi)])
    tilt_axis = np.array([math.cos(b := rng.uniform(0, 2 * math.pi)), math.sin(b), 0.0])
    R = pin.exp3(tilt_axis * rng.uniform(0.0, cfg.max_tilt)) @ yaw @ down
    return pin.SE3(R, np.array([r * math.cos(a), r * math.sin(a), z]))


def _goal_pose(rng: np.random.Generator, cfg: GenConfig, start: pin.SE3) -> tuple[pin.SE3, float, float]:
    b, e = rng.uniform(0, 2 * math.pi), rng.uniform(-0.35, 0.35)
    length = rng.uniform(*cfg.length)
    p = start.translation + length * np.array([math.cos(b) * math.cos(e), math.sin(b) * math.cos(e), math.sin(e)])
    turn = rng.uniform(0.05, cfg.max_turn) if rng.uniform() < cfg.turn_fraction else 0.0
    R = start.rotation @ pin.exp3(_random_unit(rng) * turn) if turn else start.rotation.copy()
    # the goal as the YAML stores it (rpy), so that the in-memory case and its file are the same task
    R = rpy_to_matrix(pin.rpy.matrixToRpy(R))
    return pin.SE3(R, p), length, turn


def _in_workspace(p: np.ndarray) -> bool:
    r = float(np.linalg.norm(p - SHOULDER))
    return 0.3 <= r <= 0.8 and 0.1 <= p[2] <= 0.8 and math.hypot(p[0], p[1]) >= 0.2


def _ik_solutions(robot: Robot, target: pin.SE3, rng: np.random.Generator, tries: int) -> list[np.ndarray]:
    lo, hi = robot.lower, robot.upper
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * 0.9
    out = []
    for _ in range(tries):
        try:
            out.append(ik(robot, target, rng.uniform(mid - half, mid + half), iters=300))
        except ScenarioError:
            continue
    return out


def _link_capsules(robot: Robot, q: np.ndarray, links: tuple[int, ...]) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """(centre, axis times half length, radius) of each capsule of the given links at q."""
    gd = pin.GeometryData(robot.geom_model)
    pin.updateGeometryPlacements(robot.model, robot.data, robot.geom_model, gd, q)
    out = []
    for gi, g in enumerate(robot.geom_model.geometryObjects):
        if int(robot.link_of_geom[gi]) in links:
            M = gd.oMg[gi]
            half = float(getattr(g.geometry, "halfLength", 0.0))
            out.append((M.translation.copy(), M.rotation[:, 2] * half, float(g.geometry.radius)))
    return out


def _obstacle_doc(o: Obstacle) -> dict:
    d = {"shape": o.shape, "position": _floats(o.position)}
    if o.shape in ("sphere", "cylinder"):
        d["radius"] = float(o.radius)
    if o.shape == "cylinder":
        d["length"] = float(o.length)
    return d


def _obstacle_at(kind: str, radius: float, centre: np.ndarray, top: float) -> Obstacle:
    if kind == "pole":
        return Obstacle.from_dict({"shape": "cylinder", "radius": radius, "length": top,
                                   "position": [centre[0], centre[1], top / 2]})
    return Obstacle.from_dict({"shape": "sphere", "radius": radius, "position": centre})


def _propose_obstacle(rng: np.random.Generator, cfg: GenConfig, robot: Robot,
                      path: np.ndarray) -> tuple[Obstacle, dict]:
    """An obstacle next to a point of an arm link at a random step, moved along a random direction until its
    clearance to the whole task-only path is a drawn gap in [-overlap, near] (the path sweeps the links past the
    point: placing it by that one step alone would nearly always put it deep inside the swept volume)."""
    N = len(path) - 1
    t = int(rng.integers(int(0.15 * N), int(0.9 * N) + 1))
    caps = _link_capsules(robot, path[t], ARM_LINKS)
    c, half, r_link = caps[int(rng.integers(len(caps)))]
    p = c + rng.uniform(-1.0, 1.0) * half
    kind = "pole" if rng.uniform() < 0.5 else "sphere"
    if kind == "pole":  # standing on the floor, its top above the arm's point
        radius = rng.uniform(*cfg.pole_radius)
        b = rng.uniform(0, 2 * math.pi)
        u = np.array([math.cos(b), math.sin(b), 0.0])
        top = p[2] + rng.uniform(0.05, 0.3)
    else:
        radius = rng.uniform(*cfg.sphere_radius)
        u, top = _random_unit(rng), 0.0
    gap = rng.uniform(-cfg.overlap, cfg.near)
    s = r_link + radius + gap
    for _ in range(6):  # d(s) grows at most 1:1 with s: a few fixed-point steps land near the gap
        o = _obstacle_at(kind, radius, p + s * u, top)
        d = obstacle_distances(robot, o, path)
        if abs(d["near"] - gap) < 0.003:
            break
        s = max(0.0, s + gap - d["near"])
    return o, d


def _sample_steps(N: int) -> np.ndarray:
    return np.unique(np.r_[np.arange(0, N + 1, max(1, N // 300)), N])


def obstacle_distances(robot: Robot, obstacle: Obstacle, path: np.ndarray) -> dict:
    """An obstacle against a path, sampled (every N/300 steps, the start and the end included).

    Args:
        robot: the robot.
        obstacle: the obstacle.
        path: (N+1, n) configurations.

    Returns:
        {near: min distance to any link, tip: min distance to the wrist and tool links, start: distance at
        path[0]}.
    """
    f = DistanceField(robot, [obstacle])
    ts = _sample_steps(len(path) - 1)
    d = np.array([f.evaluate(path[t], "none").d for t in ts])
    return {"near": float(d.min()), "tip": float(d[:, list(TIP_LINKS)].min()), "start": float(d[0].min())}


def task_only(sc: Scenario) -> tuple[np.ndarray, dict]:
    """Task motion alone (no self motion) from the start, and what it meets.

    Args:
        sc: the scenario.

    Returns:
        (path, info): the (N+1, n) path task motion alone executes without obstacles, and {clear_run: that run
        completes within the tolerance without touching a joint limit, collision_step: the first step whose swept
        segment touches an obstacle (None if none), min_clearance: min H* over the path's configurations}.
    """
    free = Scenario(sc.name, sc.robot, [], sc.params, sc.q0, sc.start, sc.goal, sc.steps, sc.tolerance)
    res = run(free.planner(), sc.q0, sc.tolerance)
    info = {"clear_run": bool(res.success and res.limited_steps == 0), "collision_step": None,
            "min_clearance": math.inf}
    if sc.obstacles and info["clear_run"]:
        f = DistanceField.from_params(sc.robot, sc.obstacles, sc.params)
        h = [f.hstar(q) for q in res.q]
        info["min_clearance"] = float(min(h))
        for t in range(len(res.q) - 1):
            if f.swept_collision(res.q[t], res.q[t + 1], h[t])[0]:
                info["collision_step"] = t
                break
    return res.q, info


def scenario_doc(name: str, description: str, cfg: GenConfig, q0: np.ndarray, goal: pin.SE3,
                 obstacles: list[Obstacle]) -> dict:
    """The scenario document of a case (load_scenario's format, start given as q)."""
    return {
        "name": name,
        "description": description,
        "robot": cfg.robot,
        "steps": int(cfg.steps),
        "start": {"q": _floats(q0)},
        "goal": {"position": _floats(goal.translation), "rpy": _floats(pin.rpy.matrixToRpy(goal.rotation))},
        "obstacles": [_obstacle_doc(o) for o in obstacles],
        "cts": dict(cfg.cts),
        "tolerance": {"position": float(cfg.tolerance[0]), "orientation": float(cfg.tolerance[1])},
    }


def generate_case(index: int, seed: int = 0, cfg: GenConfig | None = None) -> Case:
    """Case ``index`` of ``seed`` (see the module for how it is built).

    Args:
        index: the case's index.
        seed: the run's seed.
        cfg: the generation settings.

    Returns:
        The case.

    Raises:
        ScenarioError: no valid case within ``cfg.max_attempts`` task draws (not met with the defaults).
    """
    cfg = cfg or GenConfig()
    if cfg.robot != "wam7":
        raise ScenarioError(f"case generation supports the wam7 only, not '{cfg.robot}'")
    robot = cached_robot(cfg.robot)
    rng = np.random.default_rng([seed, index])
    t_start, c_start = time.perf_counter(), time.process_time()
    name = case_id(index)
    for attempt in range(1, cfg.max_attempts + 1):
        start = _start_pose(rng, cfg)
        goal, length, turn = _goal_pose(rng, cfg, start)
        if not (_in_workspace(start.translation) and _in_workspace(goal.translation)):
            continue
        if not _ik_solutions(robot, goal, rng, cfg.ik_seeds):
            continue
        starts = _ik_solutions(robot, start, rng, cfg.ik_seeds)
        n_obs = int(rng.integers(cfg.obstacles[0], cfg.obstacles[1] + 1))
        for q0 in starts:
            doc = scenario_doc(name, "", cfg, q0, goal, [])
            path, info = task_only(scenario_from_doc(doc, robot))
            if not info["clear_run"]:
                continue
            obstacles, dists = [], []
            for _ in range(n_obs):
                for _try in range(40):
                    o, d = _propose_obstacle(rng, cfg, robot, path)
                    if d["near"] <= cfg.near and d["tip"] >= cfg.tip_clearance and d["start"] >= cfg.start_clearance:
                        obstacles.append(o)
                        dists.append(d)
                        break
                else:
                    break
            if len(obstacles) < n_obs:
                continue
            doc = scenario_doc(name, "", cfg, q0, goal, obstacles)
            _, info = task_only(scenario_from_doc(doc, robot))
            kinds = ["pole" if o.shape == "cylinder" else "sphere" for o in obstacles]
            trivial = info["collision_step"] is None
            doc["description"] = (f"cts_eval case {index} of seed {seed}: {length:.3f} m line, "
                                  f"{'orientation turning %.2f rad' % turn if turn else 'fixed orientation'}, "
                                  f"{n_obs} obstacle(s) ({', '.join(kinds)}); task motion alone "
                                  + ("stays clear" if trivial else f"collides at step {info['collision_step']}"))
            meta = {"trivial": trivial, "n_obstacles": n_obs, "kinds": kinds, "length": float(length),
                    "turn": float(turn), "task_only_collision_step": info["collision_step"],
                    "task_only_min_clearance": info["min_clearance"], "obstacle_distances": dists,
                    "attempts": attempt, "generation_s": time.perf_counter() - t_start,
                    "generation_cpu_s": time.process_time() - c_start}
            return Case(name, index, seed, doc, meta)
    raise ScenarioError(f"no valid case {index} of seed {seed} within {cfg.max_attempts} attempts (too few steps "
                        "for the joint velocity limits? the paper's lines need about 500 or more)")


def check_case(case: Case, cfg: GenConfig | None = None) -> list[str]:
    """Every constraint a generated case must satisfy, checked afresh from its document.

    Args:
        case: the case.
        cfg: the settings it was generated with.

    Returns:
        The violated constraints (empty: the case is valid).
    """
    cfg = cfg or GenConfig()
    sc = case.scenario()
    robot = sc.robot
    bad = []
    if np.any(sc.q0 < robot.lower) or np.any(sc.q0 > robot.upper):
        bad.append("start outside the joint limits")
    path, info = task_only(sc)
    if not info["clear_run"]:
        bad.append("task motion alone does not reach the goal within the tolerance without obstacles")
    if not cfg.obstacles[0] <= len(sc.obstacles) <= cfg.obstacles[1]:
        bad.append(f"{len(sc.obstacles)} obstacles")
    for k, o in enumerate(sc.obstacles):
        d = obstacle_distances(robot, o, path)
        if d["start"] < cfg.start_clearance:
            bad.append(f"obstacle {k}: the start is {d['start']:.4f} m from it")
        if d["near"] > cfg.near + 1e-9:
            bad.append(f"obstacle {k}: {d['near']:.4f} m from the task-only path's links (not near)")
        if d["tip"] < cfg.tip_clearance - 1e-9:
            bad.append(f"obstacle {k}: {d['tip']:.4f} m from the wrist and tool links (on the tip's path)")
    if (info["collision_step"] is None) != case.trivial:
        bad.append("trivial label does not match task motion alone")
    return bad
