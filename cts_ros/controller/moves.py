"""Joint moves (``~/go_home``, ``~/joint_goal``, the approach to a scenario's start): time-optimal, jerk-limited
joint motions from ``ruckig``, swept-collision-checked before they start and again whenever the obstacles change.

A move is a sequence of straight joint legs, each a rest-to-rest ruckig profile of the path parameter: every joint
follows the same normalised profile, so the arm stays on the straight segment between the leg's ends, and the swept
test of that segment (``DistanceField.swept_collision``, the planner's) covers the whole motion. The
profile is sampled at the control ticks (its duration a whole number of ticks), so per tick the step, its change
and the change of that stay within the velocity x dt, acceleration x dt^2 and jerk x dt^3 limits, and the last
command of a leg is its end exactly.

Obstacles that change during a move: the rest of the path (from the current command) is checked again. If it
would now collide, the move brakes to rest on a ruckig profile (it stays on the leg's line, short of the leg's
end), provided that braking path is itself clear by ``collision_margin + stop_clearance``; if even braking would
come too close, the command holds at once (a velocity step, the lesser harm). Either way the move ends in
``no_solution`` with the reason. ``~/stop`` brakes the same way and ends ``idle``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from ruckig import (ControlInterface, DurationDiscretization, InputParameter, Result, Ruckig, RuckigError,
                    Trajectory)

from ..core.distance import DistanceField
from ..errors import InputError

MOVE_CLEARANCE = 0.01  # m: a move's path keeps at least collision_margin + this H* (the driver tracks it closely)
# rad: a move advances only while the measured arm follows within this (a driver that rejects commands, e.g. an arm
# not yet activated, must not let the command run ahead and then jump); at most max_tracking_error / 2. A move
# that pauses for it holds (the arm is not following anyway) and resumes from rest on a new profile
MOVE_FOLLOW = 0.03
# rad: a move is done (goal_reached) once the measured arm is within this of its target on every joint
MOVE_TOLERANCE = 0.01
# the profiles run at this fraction of the limits, so that sampling and rounding never make a step that the safety
# filter (max_step = max_joint_velocity / rate_hz) would clip; the planners use the same (velocity_limit_scale)
LIMIT_SCALE = 0.999


@dataclass
class MoveLimits:
    """Per-joint limits of a move: rad/s, rad/s^2, rad/s^3 (each (n,))."""

    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    def scaled(self, velocity: np.ndarray | None = None) -> "MoveLimits":
        """These limits x LIMIT_SCALE, the velocity capped at ``velocity`` (e.g. the approach's) if given."""
        v = self.velocity if velocity is None else np.minimum(self.velocity, velocity)
        return MoveLimits(v * LIMIT_SCALE, self.acceleration * LIMIT_SCALE, self.jerk * LIMIT_SCALE)


class JointProfile:
    """A time-optimal, jerk-limited straight joint motion from ``q0`` to ``q1``, sampled at the control ticks.

    A ruckig profile of the path parameter s (0 -> 1, q = q0 + s (q1 - q0)), its limits each joint's limits over
    its share of the motion: the arm stays on the straight segment (the swept test's path), and the joint that
    needs longest runs at its own limits (what ruckig's phase synchronization gives, here by construction). ``brake``
    gives the profile that brings the motion from a tick to rest as fast as the limits allow, on the same line.

    Args:
        q0: (n,) the start.
        q1: (n,) the end.
        limits: the limits the profile keeps (already scaled).
        dt: the control period, s.

    Raises:
        ValueError: no profile (a non-finite value, a non-positive limit).
    """

    def __init__(self, q0: np.ndarray, q1: np.ndarray, limits: MoveLimits, dt: float,
                 _from: tuple[float, float, float] | None = None) -> None:
        self.q0 = np.array(q0, dtype=float)
        self.d = np.asarray(q1, dtype=float) - self.q0
        self.dt, self.limits = dt, limits
        moving = np.abs(self.d) > 0
        self.ticks, self._traj, self._s_end = 0, None, 1.0
        if not np.all(np.isfinite(self.d)):
            raise ValueError("no joint profile: a non-finite position")
        s0, v0, a0 = (0.0, 0.0, 0.0) if _from is None else _from
        self.start = self.q0.copy() if _from is None else self._at(s0)  # the command before the first tick
        if not np.any(moving) or (_from is not None and v0 == 0.0 and a0 == 0.0):
            self._s_end = 1.0 if _from is None else s0
            self.q1 = np.asarray(q1, dtype=float).copy() if _from is None else self.start.copy()
            return
        span = np.abs(self.d[moving])
        inp = InputParameter(1)
        inp.current_position, inp.current_velocity, inp.current_acceleration = [s0], [v0], [a0]
        if _from is None:
            inp.target_position = [1.0]
        else:
            inp.control_interface = ControlInterface.Velocity
            inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
        inp.max_velocity = [float(np.min(limits.velocity[moving] / span))]
        inp.max_acceleration = [float(np.min(limits.acceleration[moving] / span))]
        inp.max_jerk = [float(np.min(limits.jerk[moving] / span))]
        inp.duration_discretization = DurationDiscretization.Discrete  # ends on a tick
        traj = Trajectory(1)
        try:
            res = Ruckig(1, dt).calculate(inp, traj)
        except RuckigError as exc:
            raise ValueError(f"no joint profile: {str(exc).strip()}") from None
        if res not in (Result.Working, Result.Finished):
            raise ValueError(f"no joint profile (ruckig: {res})")
        self._traj = traj
        self.ticks = int(round(traj.duration / dt))  # ticks until at rest
        self._s_end = 1.0 if _from is None else float(traj.at_time(traj.duration)[0][0])
        self.q1 = np.asarray(q1, dtype=float).copy() if _from is None else self._at(self._s_end)

    def _at(self, s: float) -> np.ndarray:
        return self.q0 + s * self.d

    @property
    def duration(self) -> float:
        """Seconds until at rest."""
        return self.ticks * self.dt

    def command(self, k: int) -> np.ndarray:
        """The command after tick ``k`` (k >= ticks: the end, exactly).

        Args:
            k: ticks since the start.

        Returns:
            (n,) positions.
        """
        if k >= self.ticks:
            return self.q1.copy()
        return self._at(self._traj.at_time(k * self.dt)[0][0])

    def brake(self, k: int) -> "JointProfile":
        """The motion from tick ``k`` brought to rest as fast as the limits allow, on the same line.

        Args:
            k: the tick (its command is the brake's start).

        Returns:
            The braking profile (its ``q1`` where it comes to rest).
        """
        if k >= self.ticks:
            return JointProfile(self.q0, self.q0 + self.d, self.limits, self.dt, (self._s_end, 0.0, 0.0))
        s, v, a = (x[0] for x in self._traj.at_time(k * self.dt))
        return JointProfile(self.q0, self.q0 + self.d, self.limits, self.dt, (s, v, a))

    def samples(self) -> np.ndarray:
        """(ticks + 1, n): the start and every command."""
        return np.array([self.start] + [self.command(k) for k in range(1, self.ticks + 1)])


def path_collision(f: DistanceField, profile_or_points: JointProfile | Sequence[np.ndarray], margin: float
                   ) -> str | None:
    """Why a path comes within ``margin`` of an obstacle, or None: the straight segments between the points (for a
    profile: its chord if it stays on it, else every tick's step), swept-checked as the planner does.

    Args:
        f: the distance field with the current obstacles.
        profile_or_points: a JointProfile, or waypoints of straight legs.
        margin: the H* to keep, m.

    Returns:
        The reason (with H* and where), or None.
    """
    if isinstance(profile_or_points, JointProfile):
        p = profile_or_points
        pts = [p.start, p.q1]  # it stays on this line
    else:
        pts = [np.asarray(q, dtype=float) for q in profile_or_points]
    for i, (a, b) in enumerate(zip(pts, pts[1:])):
        hit, s, h = f.swept_collision(a, b, max_iter=100000, margin=margin)
        if hit:
            at = (i + s) / max(1, len(pts) - 1)
            return f"the path would come within {margin:.3g} m of an obstacle (H* = {h:.3g} m at {at:.0%} of it)"
    return None


def joint_target(names: Sequence[str], positions: Sequence[float], joint_names: Sequence[str],
                 lower: np.ndarray, upper: np.ndarray) -> np.ndarray:
    """A joint goal by name: every joint of ``joint_names`` given once, finite, within the joint limits.

    Args:
        names: the message's joint names.
        positions: its positions.
        joint_names: the controller's joints, in q's order.
        lower: (n,) lower limits.
        upper: (n,) upper limits.

    Returns:
        (n,) the target in joint_names order.

    Raises:
        InputError: the reason (unknown, missing or repeated names, a count mismatch, NaN, outside a limit).
    """
    names = list(names)
    if len(positions) != len(names):
        raise InputError(f"{len(names)} names but {len(positions)} positions")
    unknown = [nm for nm in names if nm not in joint_names]
    if unknown:
        raise InputError(f"unknown joint name(s) {unknown[:8]} (the controller's joints: {list(joint_names)})")
    if len(set(names)) != len(names):
        raise InputError("a joint name is given more than once")
    missing = [j for j in joint_names if j not in names]
    if missing:
        raise InputError(f"missing joint(s) {missing[:8]}: a joint goal gives every joint")
    q = np.array([float(positions[names.index(j)]) for j in joint_names])
    bad = [j for j, x in zip(joint_names, q) if not math.isfinite(x)]
    if bad:
        raise InputError(f"non-finite target for {bad[:8]}")
    out = [f"{j} {x:.4g} outside [{lo:.4g}, {hi:.4g}]" for j, x, lo, hi in zip(joint_names, q, lower, upper)
           if not lo <= x <= hi]
    if out:
        raise InputError(f"target outside the joint limits: {', '.join(out)}")
    return q


@dataclass
class JointMove:
    """A joint move in progress: straight legs through ``waypoints`` (each rest to rest), then ``then``.

    ``kind`` names it in the status (go_home, joint_goal, approach). ``then`` (the approach's task) runs once the
    last command is the last waypoint; without it the move waits for the measured arm (``MOVE_TOLERANCE``).
    """

    kind: str
    waypoints: list[np.ndarray]
    limits: MoveLimits
    dt: float
    then: Callable[[np.ndarray], object] | None = None
    leg: int = 0
    k: int = 0  # ticks into the current profile
    done_ticks: int = 0  # commands sent, all legs
    profile: JointProfile | None = None
    braking: str = ""  # why it brakes ("" = it does not)
    total_ticks: int = 0
    _legs: list[JointProfile] = field(default_factory=list)

    def plan(self) -> None:
        """The profiles of every leg (from rest at each waypoint).

        Raises:
            ValueError: no profile (ruckig refused the input).
        """
        self._legs = [JointProfile(a, b, self.limits, self.dt) for a, b in zip(self.waypoints, self.waypoints[1:])]
        self.total_ticks = sum(p.ticks for p in self._legs)
        self.leg, self.k, self.done_ticks = 0, 0, 0
        self.profile = self._legs[0] if self._legs else None

    @property
    def target(self) -> np.ndarray:
        """The last waypoint."""
        return self.waypoints[-1]

    @property
    def progress(self) -> float:
        """Fraction of the planned ticks sent (1 once the last command is out)."""
        if self.total_ticks <= 0:
            return 1.0
        return min(1.0, self.done_ticks / self.total_ticks)

    def finished(self) -> bool:
        """The last command (of the move, or of its brake) is out: the command is at rest."""
        return self.profile is None or (self.k >= self.profile.ticks and (self.braking or
                                                                         self.leg >= len(self._legs) - 1))

    def next_command(self) -> np.ndarray:
        """The next command (advances one tick; a finished leg hands over to the next, from rest)."""
        if self.k >= self.profile.ticks and not self.braking and self.leg < len(self._legs) - 1:
            self.leg += 1
            self.profile, self.k = self._legs[self.leg], 0
        self.k += 1
        self.done_ticks += 1
        return self.profile.command(self.k)

    def remaining(self, q_cmd: np.ndarray) -> list[np.ndarray]:
        """The rest of the path from ``q_cmd`` (on the current leg's line): the waypoints still ahead."""
        return [q_cmd, *self.waypoints[self.leg + 1:]]

    def pause(self, q_cmd: np.ndarray) -> None:
        """Hold at ``q_cmd`` (the arm is not following); ``resume`` continues from rest there."""
        self._legs[self.leg] = self.profile = JointProfile(q_cmd, q_cmd, self.limits, self.dt)
        self.k = 0

    def resume(self, q_cmd: np.ndarray) -> None:
        """Continue the current leg from rest at ``q_cmd`` (after ``pause``)."""
        p = JointProfile(q_cmd, self.waypoints[self.leg + 1], self.limits, self.dt)
        self.total_ticks = self.done_ticks + p.ticks + sum(x.ticks for x in self._legs[self.leg + 1:])
        self._legs[self.leg] = self.profile = p
        self.k = 0

    def brake(self, why: str) -> JointProfile:
        """Brake to rest from the current state, as fast as the limits allow (it stays on the leg's line).

        Args:
            why: the reason, kept in ``braking``.

        Returns:
            The braking profile (now the move's).
        """
        b = self.profile.brake(self.k)
        self.profile, self.k, self.braking = b, 0, why
        self.total_ticks = self.done_ticks + b.ticks
        return b


@dataclass
class MoveRequest:
    """A joint move asked for (``~/go_home``, ``~/joint_goal``), for ControlCore.on_goal.

    ``checked``: (obstacle version, start) that the node's own check (``plan_move``) passed with; the core skips
    its check only if both are still current, else plans and checks again from its command.
    """

    kind: str
    target: np.ndarray
    checked: tuple[int, np.ndarray] | None = None


def plan_move(kind: str, q_from: np.ndarray, q_to: np.ndarray, f: DistanceField | None, limits: MoveLimits,
              dt: float, margin: float) -> JointMove:
    """A straight joint move q_from -> q_to, planned and (with ``f``) swept-checked against the obstacles.

    Args:
        kind: its name (go_home, joint_goal).
        q_from: the current command.
        q_to: the target (within the joint limits: ``joint_target``).
        f: the distance field with the current obstacles; None: not checked (the caller did).
        limits: the limits (scaled).
        dt: the control period, s.
        margin: the H* the path keeps, m.

    Returns:
        The move, planned.

    Raises:
        InputError: the reason: it would collide, or no profile.
    """
    mv = JointMove(kind, [np.array(q_from, dtype=float), np.array(q_to, dtype=float)], limits, dt)
    try:
        mv.plan()
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if f is not None:
        why = path_collision(f, mv.profile, margin)
        if why is not None:
            raise InputError(f"{why}: refused")
    return mv
