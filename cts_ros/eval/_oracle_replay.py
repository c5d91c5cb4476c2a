"""A given joint path judged by the methods' rules: the oracle's final check, cts_sim --replay, and pink's record.

``PathRecord`` collects a run one configuration at a time (distances, H*, nearest link and task error at each,
from one ``DistanceField.evaluate``) and builds the ``RunResult`` that ``cts_ros.core.strategy.run`` would: the
same fields, the same success rule (task completed, every executed step swept-checked, errors within the
tolerance). ``evaluate_path`` replays a whole (T+1, n) path step by step with the same swept test and stops at the
first collision, as a run does; a path that leaves the joint limits or moves a joint faster than its velocity limit
fails too (``ReplayResult.limit_violation`` says where).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..core.distance import DistanceField, copy_obstacles
from ..core.results import RunResult
from ..core.scenario import Scenario
from ..core.trajectory import error_norms
from ..errors import ScenarioError

# a path computed in floating point may sit on a bound: tolerances for the limit checks (rad)
POSITION_SLACK = 1e-9
VELOCITY_SLACK = 1e-9


@dataclass
class ReplayResult(RunResult):
    """A replayed path's result: a ``RunResult`` plus the first joint-limit violation, if any."""

    limit_violation: str = ""  # '' or e.g. 'joint 3 above its velocity limit at step 17'

    @property
    def failure_reason(self) -> str | None:
        """Why the path does not succeed (None if it does): a limit violation, else as ``RunResult``."""
        if self.limit_violation:
            return self.limit_violation
        return RunResult.failure_reason.fget(self)


def scenario_field(sc: Scenario) -> DistanceField:
    """The scenario's distance field with its own copies of the obstacles (the knobs of ``sc.params``).

    Args:
        sc: the scenario.

    Returns:
        The field.
    """
    return DistanceField.from_params(sc.robot, copy_obstacles(sc.obstacles), sc.params)


def step_limit(sc: Scenario) -> np.ndarray:
    """Per-joint |dq| bound per step, as the planner has it (velocity limit x dt x velocity_limit_scale).

    Args:
        sc: the scenario.

    Returns:
        (n,) bound.
    """
    return sc.robot.velocity_limit * sc.params.dt * sc.params.velocity_limit_scale


class PathRecord:
    """A run's configurations and what was measured at each, built up one executed step at a time.

    Args:
        sc: the scenario (robot, task line, tolerance).
        field_: its distance field.
        method: the name the result carries.
    """

    def __init__(self, sc: Scenario, field_: DistanceField, method: str) -> None:
        self.sc, self.field, self.method = sc, field_, method
        self.traj = sc.trajectory()
        self.qs: list[np.ndarray] = []
        self.ds: list[np.ndarray] = []
        self.hs: list[float] = []
        self.near: list[int] = []
        self.pos_err: list[float] = []
        self.ori_err: list[float] = []
        self.limited = 0
        self.periods: list[dict] = []

    def add(self, q: np.ndarray) -> float:
        """Record configuration q as the one after the steps recorded so far.

        Args:
            q: (n,) configuration.

        Returns:
            H* at q.
        """
        robot = self.sc.robot
        st = self.field.evaluate(q, "none")
        t = len(self.qs)
        actual = st.tip if robot.task == "pose" else robot.task_vector(st.tip)
        e_p, e_o = error_norms(robot.task, self.traj.reference(t), actual)
        self.qs.append(np.array(q, dtype=float))
        self.ds.append(st.d.copy())
        self.hs.append(st.hstar)
        self.near.append(st.nearest_link)
        self.pos_err.append(e_p)
        self.ori_err.append(e_o)
        return st.hstar

    def result(self, collision_step: int | None = None, contact: float = math.inf,
               no_solution_step: int | None = None, no_solution_reason: str = "",
               limit_violation: str = "") -> ReplayResult:
        """The run as ``strategy.run`` reports one.

        Args:
            collision_step: the step whose swept check found contact (it is recorded), or None.
            contact: H* at that contact.
            no_solution_step: the step at which the method found no motion, or None.
            no_solution_reason: why.
            limit_violation: a joint-limit violation (replay only), or ''.

        Returns:
            The result; ``success`` by the methods' rule.
        """
        T = len(self.qs) - 1
        N = self.traj.steps
        collision = collision_step is not None
        no_solution = no_solution_step is not None
        task_completed = not collision and not no_solution and not limit_violation and T >= N
        pe, oe = np.array(self.pos_err), np.array(self.ori_err)
        tol = self.sc.tolerance
        success = bool(task_completed and pe.max() <= tol[0] and oe.max() <= tol[1])
        nan = np.full(T, np.nan)
        return ReplayResult(self.method, N, np.array(self.qs), np.array(self.ds), np.array(self.hs), nan, nan.copy(),
                            nan.copy(), nan.copy(), np.array(self.near), pe, oe, self.periods, collision,
                            collision_step, no_solution, no_solution_step, task_completed, self.limited, success,
                            tol, no_solution_reason, False, None, contact, limit_violation=limit_violation)


def _limit_violation(sc: Scenario, q_prev: np.ndarray, q: np.ndarray, t: int, bound: np.ndarray) -> str:
    """'' or the first limit that the step t (q_prev -> q) violates."""
    r = sc.robot
    out = (q < r.lower - POSITION_SLACK) | (q > r.upper + POSITION_SLACK)
    if out.any():
        j = int(np.argmax(out))
        return f"joint {j + 1} outside its position limits at step {t}"
    fast = np.abs(q - q_prev) > bound + VELOCITY_SLACK
    if fast.any():
        j = int(np.argmax(fast))
        return f"joint {j + 1} above its velocity limit at step {t}"
    return ""


def evaluate_path(sc: Scenario, path: np.ndarray, method: str = "replay",
                  field_: DistanceField | None = None) -> ReplayResult:
    """Judge a joint path by the methods' rules: every step swept-checked (stop at the first contact), joint
    position and velocity limits, task error against the scenario's line at every step, the success rule.

    Args:
        sc: the scenario.
        path: (T+1, n) configurations, path[0] the start (T = the scenario's steps for a complete task).
        method: the name the result carries.
        field_: the scenario's distance field, if the caller has one.

    Returns:
        The result (``summary()`` is cts_sim's JSON).

    Raises:
        ScenarioError: the path has the wrong shape or is not finite.
    """
    path = np.asarray(path, dtype=float)
    n = sc.robot.n
    if path.ndim != 2 or path.shape[1] != n or len(path) < 1:
        raise ScenarioError(f"a joint path must be (T+1, {n}) for {sc.robot.name}, got shape {path.shape}")
    if not np.all(np.isfinite(path)):
        raise ScenarioError("the joint path has values that are not finite")
    if len(path) > sc.steps + 1:
        raise ScenarioError(f"the joint path has {len(path) - 1} steps, the scenario {sc.steps}")
    field_ = scenario_field(sc) if field_ is None else field_
    bound = step_limit(sc)
    rec = PathRecord(sc, field_, method)
    h = rec.add(path[0])
    first = _limit_violation(sc, path[0], path[0], 0, bound)
    if first:
        return rec.result(limit_violation=first.replace("at step 0", "at the start"))
    for t in range(len(path) - 1):
        q0, q1 = path[t], path[t + 1]
        hit, _, h_contact = field_.swept_collision(q0, q1, h)
        h = rec.add(q1)
        if hit:
            return rec.result(collision_step=t, contact=h_contact)
        bad = _limit_violation(sc, q0, q1, t, bound)
        if bad:
            return rec.result(limit_violation=bad)
    return rec.result()


def load_path(file: Path) -> np.ndarray:
    """A joint path from a file: .npy (an array, or the oracle's .npz with key 'path'), or CSV (a row per
    configuration, '#' comments and a non-numeric header line skipped).

    Args:
        file: the file.

    Returns:
        (T+1, n) configurations.

    Raises:
        ScenarioError: the file cannot be read as a path.
    """
    file = Path(file)
    try:
        if file.suffix == ".npy":
            return np.load(file, allow_pickle=False)
        if file.suffix == ".npz":
            with np.load(file, allow_pickle=False) as z:
                if "path" not in z:
                    raise ScenarioError(f"{file}: no 'path' array in the .npz (has {sorted(z.files)})")
                return z["path"]
        lines = [ln for ln in file.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
        if lines and not _numeric(lines[0]):
            lines = lines[1:]
        return np.array([[float(v) for v in ln.split(",")] for ln in lines], dtype=float).reshape(len(lines), -1)
    except (OSError, ValueError) as exc:
        raise ScenarioError(f"cannot read a joint path from {file}: {exc}") from None


def _numeric(line: str) -> bool:
    try:
        [float(v) for v in line.split(",")]
    except ValueError:
        return False
    return True
