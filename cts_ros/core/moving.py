"""Moving obstacles (issue 12, beyond the paper): how an obstacle moves, where it is at a time, what a look-ahead
assumes about it, and the swept test of a step during which it moves.

Scenario schema (an obstacle's optional ``motion``, translation only: the shape keeps its rotation):

    motion: {velocity: [vx, vy, vz]}                      # m/s from t = 0 on (optional ``until: s``: then it stops)
    motion: {waypoints: [{t: 0.0, offset: [0, 0, 0]},     # s and m: the offset from the obstacle's given pose,
                         {t: 4.0, offset: [0, 0.3, 0]}]}  # linear in between, held before the first and after the
                                                          # last (t strictly increasing, >= 0, at least two)

Time is t = step x ``dt``. The world of step t has the obstacles at their pose at time t dt.

The swept test of a step during which obstacles move (``swept_collision_moving``): the arm moves on the joint
segment q0 -> q1 and each obstacle on the straight segment from its pose at the step's start to its pose at its end,
both parametrised by the same s in [0, 1]. Conservative advancement over that joint motion: the distance between
the arm and an obstacle changes by at most L = sum_j reach_j |dq_j| + max_k |p_k(1) - p_k(0)| over the segment, so
from a clearance c we may advance (c - margin) / L without contact. That certifies the continuous motion (arm and
obstacles both interpolated linearly within the step), as the static test does for the arm alone.

What a look-ahead sees (``CTSParams.obstacle_prediction``): ``none``, the obstacles frozen at their latest pose
(what a reactive controller knows); ``constant_velocity``, extrapolated from their recent poses at the velocity
``ObstacleTracker`` estimates. A plan made against an assumption is checked again once the world is more than
``obstacle_recheck_tolerance`` away from it (``run.run``).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..errors import ScenarioError
from .distance import DistanceField, Obstacle

ObstaclePath = Callable[[int], np.ndarray]  # step -> (k, 3) obstacle positions


def _vec3(value, what: str) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        v = None
    if v is None or v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ScenarioError(f"{what} must be 3 finite numbers, got {value!r}")
    return v


@dataclass
class ObstacleMotion:
    """An obstacle's translation over time: offsets (m) from its given pose at waypoint times (s), piecewise linear.

    A constant velocity v is the two waypoints (0, 0) and (until, v until); without ``until`` it never stops.
    """

    times: np.ndarray  # (w,) s, strictly increasing
    offsets: np.ndarray  # (w, 3) m
    velocity: np.ndarray | None = None  # constant velocity without an end (then times/offsets are unused)

    def offset(self, time: float) -> np.ndarray:
        """The offset from the given pose at ``time`` (s).

        Args:
            time: seconds since the task's start.

        Returns:
            (3,) m.
        """
        if self.velocity is not None:
            return self.velocity * max(time, 0.0)
        ts = self.times
        return np.array([np.interp(time, ts, self.offsets[:, i]) for i in range(3)])

    @classmethod
    def from_dict(cls, d, what: str) -> "ObstacleMotion":
        """Parse a scenario's ``motion`` mapping (schema in the module docstring).

        Args:
            d: the mapping.
            what: where it is, for messages (e.g. 'obstacles[0].motion').

        Returns:
            The motion.

        Raises:
            ScenarioError: a malformed motion, in one line naming the key.
        """
        if not isinstance(d, dict):
            raise ScenarioError(f"{what} must be a mapping {{velocity: [..]}} or {{waypoints: [..]}}, got {d!r}")
        unknown = set(d) - {"velocity", "until", "waypoints"}
        if unknown:
            raise ScenarioError(f"{what}: unknown keys {sorted(unknown)} (velocity, until, waypoints)")
        if ("velocity" in d) == ("waypoints" in d):
            raise ScenarioError(f"{what} needs exactly one of velocity or waypoints")
        if "velocity" in d:
            v = _vec3(d["velocity"], f"{what}.velocity")
            if "until" not in d:
                return cls(np.zeros(1), np.zeros((1, 3)), v)
            until = d["until"]
            if isinstance(until, bool) or not isinstance(until, (int, float)) or not (math.isfinite(until)
                                                                                        and until > 0):
                raise ScenarioError(f"{what}.until must be a number of seconds > 0, got {until!r}")
            return cls(np.array([0.0, float(until)]), np.array([np.zeros(3), v * float(until)]))
        if "until" in d:
            raise ScenarioError(f"{what}.until goes with velocity, not waypoints")
        wps = d["waypoints"]
        if not isinstance(wps, list) or len(wps) < 2:
            raise ScenarioError(f"{what}.waypoints must be a list of at least two {{t, offset}} mappings")
        times, offsets = [], []
        for i, w in enumerate(wps):
            where = f"{what}.waypoints[{i}]"
            if not isinstance(w, dict) or set(w) != {"t", "offset"}:
                raise ScenarioError(f"{where} must be a mapping with exactly t (s) and offset ([dx, dy, dz] m), "
                                    f"got {w!r}")
            t = w["t"]
            if isinstance(t, bool) or not isinstance(t, (int, float)) or not (math.isfinite(t) and t >= 0):
                raise ScenarioError(f"{where}.t must be a number of seconds >= 0, got {t!r}")
            if times and t <= times[-1]:
                raise ScenarioError(f"{where}.t must be after the waypoint before it ({t} <= {times[-1]})")
            times.append(float(t))
            offsets.append(_vec3(w["offset"], f"{where}.offset"))
        return cls(np.array(times), np.array(offsets))


class MovingWorld:
    """The true obstacles of a simulated run: their given poses and motions.

    Args:
        obstacles: the scenario's obstacles (their given poses are time 0's before the offsets).
        motions: one per obstacle, None for a still one.
        dt: seconds per step.
    """

    def __init__(self, obstacles: list[Obstacle], motions: list[ObstacleMotion | None], dt: float) -> None:
        if len(motions) != len(obstacles):
            raise ValueError(f"{len(motions)} motions for {len(obstacles)} obstacles")
        self.base = np.array([o.position for o in obstacles], dtype=float).reshape(-1, 3)
        self.motions = list(motions)
        self.dt = float(dt)

    @property
    def moving(self) -> bool:
        """Whether any obstacle moves."""
        return any(m is not None for m in self.motions)

    def positions(self, time: float) -> np.ndarray:
        """The obstacles' positions at ``time`` (s).

        Args:
            time: seconds.

        Returns:
            (k, 3).
        """
        out = self.base.copy()
        for k, m in enumerate(self.motions):
            if m is not None:
                out[k] += m.offset(time)
        return out

    def at_step(self, t: int) -> np.ndarray:
        """The positions at step t (time t dt).

        Args:
            t: the step.

        Returns:
            (k, 3).
        """
        return self.positions(t * self.dt)


class ObstacleTracker:
    """The obstacles' recent poses, as a tracker reports them, and a constant-velocity estimate from them.

    Args:
        window: seconds of poses kept for the velocity (the oldest kept and the latest give it).
    """

    def __init__(self, window: float = 0.1) -> None:
        if not window > 0:
            raise ValueError("window must be > 0 (s)")
        self.window = float(window)
        self._obs: deque[tuple[float, np.ndarray]] = deque()

    def observe(self, time: float, positions: np.ndarray) -> None:
        """Add a report (a new time replaces nothing: reports must come in time order).

        Args:
            time: seconds.
            positions: (k, 3).
        """
        self._obs.append((float(time), np.asarray(positions, dtype=float).reshape(-1, 3).copy()))
        while len(self._obs) > 2 and self._obs[1][0] <= time - self.window:
            self._obs.popleft()

    @property
    def latest(self) -> tuple[float, np.ndarray]:
        """(time, positions) of the latest report."""
        return self._obs[-1]

    def velocity(self) -> np.ndarray:
        """The constant-velocity estimate (k, 3) m/s: zero with fewer than two reports."""
        (t0, p0), (t1, p1) = self._obs[0], self._obs[-1]
        if len(self._obs) < 2 or t1 <= t0:
            return np.zeros_like(p1)
        return (p1 - p0) / (t1 - t0)

    def path(self, t: int, dt: float, prediction: str) -> tuple["LinearPath", np.ndarray]:
        """What a look-ahead from step t assumes: frozen at the latest poses, or extrapolated.

        Args:
            t: the step the look-ahead starts at (the latest report's).
            dt: seconds per step.
            prediction: ``obstacle_prediction`` ('none' or 'constant_velocity').

        Returns:
            (path, velocity): step u -> positions, and the velocity per step it extrapolates with (zero frozen).
        """
        p = self._obs[-1][1].copy()
        v = self.velocity() * dt if prediction == "constant_velocity" else np.zeros_like(p)
        return LinearPath(p, v, t), v


@dataclass
class LinearPath:
    """Obstacles at ``positions`` at step ``t``, moving ``velocity`` per step: an ``ObstaclePath`` that pickles (for
    the controller's decision worker process)."""

    positions: np.ndarray  # (k, 3)
    velocity: np.ndarray  # (k, 3) per step
    t: int

    def __call__(self, u: int) -> np.ndarray:
        return self.positions + self.velocity * (u - self.t)


def deviation(a: np.ndarray, b: np.ndarray) -> float:
    """The largest distance between two sets of obstacle positions (k, 3), m."""
    d = np.asarray(a, dtype=float) - b
    return float(np.sqrt((d * d).sum(axis=1)).max()) if len(d) else 0.0


def plan_collides(field: DistanceField, q: np.ndarray, rest: list[np.ndarray], u: int, path: ObstaclePath,
                  frozen: bool) -> bool:
    """Whether the rest of a plan collides with the obstacles along ``path``: the check of a plan made against
    obstacles that have since moved (``run``; the controller's recheck of a stream).

    Args:
        field: the distance field (its obstacles are moved).
        q: the configuration at step u.
        rest: the plan's configurations after steps u, u + 1, ...
        u: the step.
        path: step -> obstacle positions (the latest poses, frozen or extrapolated).
        frozen: the path does not move (then each step's test is the static one, at path(u)).

    Returns:
        True at the first step whose swept test finds contact.
    """
    if frozen:
        field.set_obstacle_poses(path(u))
    prev = q
    for j, qn in enumerate(rest):
        hit = field.swept_collision(prev, qn)[0] if frozen else \
            swept_collision_moving(field, prev, qn, path(u + j), path(u + j + 1))[0]
        if hit:
            return True
        prev = qn
    return False


def swept_collision_moving(field: DistanceField, q0: np.ndarray, q1: np.ndarray, p0: np.ndarray, p1: np.ndarray,
                           tol: float = 1e-6, max_iter: int = 500) -> tuple[bool, float, float]:
    """The swept test of a step while the obstacles move from ``p0`` to ``p1`` (see the module). Leaves the field's
    obstacles at ``p1``.

    Args:
        field: the distance field (its obstacles are moved).
        q0: (n,) the step's start.
        q1: (n,) its end.
        p0: (k, 3) the obstacles' positions at the start.
        p1: (k, 3) at the end.
        tol: H* within this of the margin counts as contact.
        max_iter: the most advancement steps; a segment not certified by then counts as contact.

    Returns:
        (collision, s, H* at s), as ``DistanceField.swept_collision``.
    """
    dp = p1 - p0
    move = float(np.sqrt((dp * dp).sum(axis=1)).max()) if len(dp) else 0.0
    if move == 0.0:
        field.set_obstacle_poses(p1)
        return field.swept_collision(q0, q1)
    m = field.margin
    dq = np.asarray(q1, dtype=float) - q0
    L = float(field.robot.reach.dot(np.abs(dq))) + move
    s = 0.0
    field.set_obstacle_poses(p0)
    c = field.hstar(q0)
    hit = True  # a segment not certified within max_iter counts as contact
    for _ in range(max_iter):
        if c <= m + tol:
            break
        if L * (1.0 - s) < c - m:
            hit, s = False, 1.0
            field.set_obstacle_poses(p1)
            c = field.hstar(q1)
            break
        s = min(1.0, s + (c - m) / L)
        field.set_obstacle_poses(p0 + s * dp)
        c = field.hstar(q0 + s * dq)
        if s >= 1.0:
            hit = c <= m + tol
            break
    field.set_obstacle_poses(p1)
    return hit, s, c
