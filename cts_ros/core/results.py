"""What the planner returns (Section V): one step's motion (``Motion``, ``StepOutcome``), Algorithm 2's rollout,
Algorithm 1's decision, and a whole run (``RunResult``, whose ``summary`` is cts_sim's JSON)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .cts import WeightChoice
from .distance import DistanceState


@dataclass
class Motion:
    """One step's joint motion and its indicators."""

    dq: np.ndarray
    dq_h: np.ndarray
    dq_s: np.ndarray
    gamma_h: float
    gamma_s: float
    limited: bool  # velocity scaling or a joint position limit changed the step


@dataclass
class Rollout:
    """Algorithm 2's result: collisionFlag, tau and the rolled-out states."""

    collision: bool
    q: list[np.ndarray]  # configurations after each executed step
    states: list[DistanceState]
    motions: list[Motion]
    reason: str  # why it stopped: 'gamma_h>=0', 'hstar>=h_th', 'delta', 'end', 'collision'

    @property
    def tau(self) -> int:
        """tau: the steps executed (Algorithm 2)."""
        return len(self.q)


@dataclass
class Decision:
    """The outcome of Algorithm 1, lines 4-16 at one step: the behaviour chosen, its weight and rollout."""
    behavior: int  # 1, 2, or 0 for no solution
    choice: WeightChoice | None
    rollout: Rollout | None
    # (behaviour, choice, collided): collided is True only when the behaviour's rollout collided; a behaviour
    # for which no weight gives the requested sign has collided False and choice.ok False (choice.reason says why)
    tried: list[tuple[int, WeightChoice, bool]] = field(default_factory=list)

    @property
    def no_solution(self) -> bool:
        """No collision-free self motion (Algorithm 1 line 12): behaviour 0."""
        return self.behavior == 0

    @property
    def reason(self) -> str:
        """Why there is no solution ('' when there is one): per behaviour tried, 'no weight gives the requested
        sign' or 'the rollout collides'; 'both rollouts collide' when both behaviours were rolled out and
        collided."""
        if not self.no_solution:
            return ""
        if not self.tried:
            return "no behaviour tried"
        if len(self.tried) > 1 and all(c.ok and hit for _, c, hit in self.tried):
            return "both rollouts collide"
        if all(not c.ok for _, c, _ in self.tried):
            return "no weight gives the requested sign"
        parts = []
        for b, c, hit in self.tried:
            if not c.ok:
                parts.append(f"behaviour ({b}): no weight gives the requested sign")
            elif hit:
                parts.append(f"behaviour ({b}): the rollout collides")
            else:  # collision-free, rejected by lookahead='trajectory' (not reached: the fallback is taken)
                parts.append(f"behaviour ({b}): rejected")
        return "; ".join(parts)


@dataclass
class StepOutcome:
    """What ``Planner.step`` found at one step of Algorithm 1."""

    kind: str  # 'move' | 'decide' (Algorithm 1 line 3 holds: a decision is needed) | 'done' | 'collision'
    q_next: np.ndarray | None = None
    motion: Motion | None = None
    gamma_h: float = math.nan
    self_motion: bool = False
    contact_hstar: float = math.inf  # 'collision': H* at the contact the swept check found


@dataclass
class RunResult:
    """A whole run of ``run``: the executed configurations, distances and indicators, and its outcome."""
    method: str
    steps: int
    q: np.ndarray  # (T+1, n)
    d: np.ndarray  # (T+1, n_links)
    hstar: np.ndarray
    gamma_h: np.ndarray  # (T,) per executed step
    gamma_s: np.ndarray
    w1: np.ndarray  # nan where no self motion
    w1_prime: np.ndarray
    nearest: np.ndarray  # (T+1,) 0-based
    position_error: np.ndarray
    orientation_error: np.ndarray
    self_motion: list[dict]
    collision: bool
    collision_step: int | None
    no_solution: bool
    no_solution_step: int | None
    task_completed: bool
    limited_steps: int
    success: bool
    tolerance: tuple[float, float]
    no_solution_reason: str = ""  # Decision.reason at no_solution_step
    singular: bool = False  # the task Jacobian was singular (J J^T not invertible): the run stopped
    singular_step: int | None = None
    contact_hstar: float = math.inf  # H* where the swept check of the colliding step found contact
    moving: dict | None = None  # moving obstacles (``run``): prediction, recheck tolerance, rechecks, redecisions

    @property
    def min_clearance(self) -> float:
        """min H* over the executed configurations and, for a run that collided, the H* at the contact the
        swept check found inside the colliding step (<= collision_margin + the check's 1e-6 tolerance)."""
        return float(min(np.min(self.hstar), self.contact_hstar))

    @property
    def failure_reason(self) -> str | None:
        """Why the run did not succeed, in one phrase (None if it succeeded)."""
        if self.success:
            return None
        if self.collision:
            return f"collision at step {self.collision_step}"
        if self.no_solution:
            return f"no collision-free solution at step {self.no_solution_step}" + (
                f": {self.no_solution_reason}" if self.no_solution_reason else "")
        if self.singular:
            return f"singular task Jacobian at step {self.singular_step}"
        clipped = f" (joint limits clipped {self.limited_steps} steps)" if self.limited_steps else ""
        if not self.task_completed:
            return "task not completed" + clipped
        return "task error above tolerance" + clipped

    def summary(self) -> dict:
        """The run's metrics.

        ``nearest_link`` periods count configurations 0..T (T executed steps), while ``self_motion`` periods count
        steps 0..T-1; with no obstacle seen (H* = inf throughout) there is no nearest link and the list is empty.

        Returns:
            A JSON-ready dict (cts_sim --json prints it).
        """
        periods = []
        link = self.nearest
        start = 0
        if not np.isfinite(self.hstar).any():
            link = []
        for i in range(1, len(link) + 1):
            if i == len(link) or link[i] != link[start]:
                periods.append({"start": int(start), "end": int(i - 1), "link": int(link[start]) + 1})
                start = i
        return {
            "method": self.method,
            "success": bool(self.success),
            "collision": bool(self.collision),
            "collision_step": self.collision_step,
            "task_completed": bool(self.task_completed),
            "no_solution": bool(self.no_solution),
            "no_solution_step": self.no_solution_step,
            "steps": int(len(self.gamma_h)),
            "planned_steps": int(self.steps),
            "min_clearance": self.min_clearance,
            "max_position_error": float(np.max(self.position_error)),
            "max_orientation_error": float(np.max(self.orientation_error)),
            "final_position_error": float(self.position_error[-1]),
            "limited_steps": int(self.limited_steps),
            "singular": bool(self.singular),
            "singular_step": self.singular_step,
            "failure_reason": self.failure_reason,
            "self_motion": self.self_motion,
            "nearest_link": periods,
            **({"moving_obstacles": self.moving} if self.moving is not None else {}),
        }
