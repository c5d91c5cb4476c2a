"""Host speed: the control step timed on the configured robot (``measure_step_cost``) and the one-line reason
to refuse a rate whose period this host cannot hold (``host_speed_check``: p99 over half the period)."""
from __future__ import annotations

import math
import time

import numpy as np
import pinocchio as pin

from ..core.distance import DistanceField, Obstacle, copy_obstacles
from ..core.model import Robot
from ..core.strategy import Planner
from ..core.trajectory import LineTrajectory
from .config import ControllerConfig
from .inputs import task_point
from .safety import limited_velocity, safe_command
from .worker import Period

def _representative_obstacles(cfg: ControllerConfig, robot: Robot, field_: DistanceField, q: np.ndarray
                              ) -> list[Obstacle]:
    """The configured shapes (one cylinder like the paper's 0.7 m pole if there are none), placed beside the arm
    at ``q``: upright beside the middle of its middle link (the WAM's forearm), at the first of a few distances
    at which H* lies between the stop margin and h_threshold (self motion wanted, the steps checked against a
    near obstacle). Leaves them in ``field_``."""
    shapes = cfg.shape_obstacles() or [Obstacle("cylinder", np.zeros(3), radius=0.01, length=0.7)]
    tip = robot.tip_pose(q).translation  # forward kinematics: also the joint origins at q
    k = robot.n // 2  # the WAM's forearm: elbow (joint 4) to wrist (joint 5)
    a = robot.joint_origin(k).copy()
    b = robot.joint_origin(k + 1).copy() if k + 1 < robot.n else tip
    centre = 0.5 * (a + b)
    side = np.cross(np.array([0.0, 0.0, 1.0]), b - a)
    if np.linalg.norm(side) < 1e-9:
        side = np.array([1.0, 0.0, 0.0])
    side /= np.linalg.norm(side)
    p = cfg.params
    lo, hi = p.collision_margin + cfg.stop_clearance, p.h_threshold
    best: list[Obstacle] = []
    for f in (0.5, 0.75, 1.0, 0.25, 1.5, 2.0, 3.0):
        placed = [Obstacle(o.shape, centre + side * (f * hi + max(o.radius, 0.5 * max(o.size))), np.eye(3),
                           o.radius, o.length, o.size) for o in shapes]
        field_.set_obstacles(placed)
        h = field_.hstar(q)
        if lo < h < hi:
            return placed
        if h > lo and not best:
            best = placed
    return best or placed


def _measuring_configuration(robot: Robot, samples: int = 32) -> np.ndarray:
    """A configuration well inside the joint limits and far from singular: of a fixed set of samples in the middle
    half of each joint's range, the one with the largest manipulability sqrt(det(J J^T))."""
    lo, hi = robot.lower, robot.upper
    ok = np.isfinite(lo) & np.isfinite(hi)
    lo, hi = np.where(ok, lo, -np.pi), np.where(ok, hi, np.pi)
    rng = np.random.default_rng(0)
    best, best_m = 0.5 * (lo + hi), -1.0
    for u in rng.uniform(0.25, 0.75, size=(samples, robot.n)):
        q = lo + u * (hi - lo)
        J = robot.task_jacobian(q)
        m = float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))
        if m > best_m:
            best, best_m = q, m
    return best


def measure_step_cost(cfg: ControllerConfig, robot: Robot, steps: int = 300) -> dict:
    """Time the control loop's per-tick work of a task on ``robot`` (the configured one) on this host.

    What ``ControlCore._step`` and ``tick`` run for a task step of a self-motion period (``Planner.step``:
    distances, task and self motion with the period's w1, limits, the swept check; then the stop_clearance check
    and the safety filter), ``steps`` ticks after a warm-up. As ``cts_bench`` times its CTS step: the same code on
    the configurations of a real motion, wall and thread CPU time. Self-motion ticks are the loop's costliest
    kind (outside a period a tick computes the task motion only, after Algorithm 1 line 3's Gamma_h test).

    The ticks integrate a straight line at ``task_speed`` from a configuration well inside the joint limits.
    Obstacles: the configured shapes at their initial poses if they all have one and the arm is clear of them
    there, else the configured shapes (a 0.7 m pole if none) beside the arm, within h_threshold.

    Args:
        cfg: the configuration.
        robot: the configured robot. It is not changed (its planner gets the node's per-joint step limits), but its
            pinocchio Data is used: call this before a ControlCore on the same robot runs (at configure time).
        steps: the ticks timed.

    Returns:
        Seconds: ``median``, ``p99``, ``mean``, ``max`` (wall clock), ``cpu_median``, ``cpu_p99`` (this thread's
        CPU time, without the time other processes held the core), and ``steps``, ``obstacles``.
    """
    steps = max(1, int(steps))
    p = cfg.params
    q = _measuring_configuration(robot)
    field_ = DistanceField.from_params(robot, [], p)
    obstacles = cfg.initial_obstacles() or []
    if obstacles:
        field_.set_obstacles(copy_obstacles(obstacles))
    if not obstacles or field_.hstar(q) <= p.collision_margin + cfg.stop_clearance:
        obstacles = _representative_obstacles(cfg, robot, field_, q)
    warmup = 50
    n_ticks = warmup + steps
    start = task_point(robot, robot.tip_pose(q))
    length = cfg.task_speed * (n_ticks + 1) / cfg.rate_hz
    if robot.task == "pose":
        goal = pin.SE3(start.rotation, start.translation + np.array([length, 0.0, 0.0]))
    else:
        goal = np.asarray(start, dtype=float) + np.eye(len(start))[0] * length
    traj = LineTrajectory(robot.task, start, goal, n_ticks + 1, "shortest" if robot.task == "planar" else "as_given")
    max_step = cfg.max_step
    pl = Planner(robot, field_, p, traj)
    # the per-joint step limits of the loop's planner (velocity_limited's model limits), without changing robot
    pl.step_limit = limited_velocity(robot.velocity_limit, cfg.max_joint_velocity) * cfg.dt * p.velocity_limit_scale
    st = pl.evaluate(q)
    w1 = 1.0
    if p.method == "cts" and st.grad_hstar is not None and math.isfinite(st.hstar):
        ch = pl.weight_choice(st, 0, +1)
        w1 = ch.w1 if ch.ok else 1.0
    period = Period(1, w1, w1, 0, n_ticks, 0)
    margin = p.collision_margin + cfg.stop_clearance
    wall, cpu = time.perf_counter, time.thread_time
    t_wall, t_cpu = [], []
    for t in range(n_ticks):
        t0, c0 = wall(), cpu()
        st = pl.evaluate(q)
        out = pl.step(st, t, period.w1_at(t), (period.start, period.end))  # the span: self_motion_blend smooth needs it
        q_next = q
        if out.kind == "move":
            hit = cfg.stop_clearance > 0 and field_.swept_collision(q, out.q_next, st.hstar, margin=margin)[0]
            if not hit:
                q_next = out.q_next
        cmd, _ = safe_command(q, q_next, robot.lower, robot.upper, max_step)
        t1, c1 = wall(), cpu()
        q = cmd
        if t >= warmup:
            t_wall.append(t1 - t0)
            t_cpu.append(c1 - c0)
    a, c = np.array(t_wall), np.array(t_cpu)
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean()),
            "max": float(a.max()), "cpu_median": float(np.median(c)), "cpu_p99": float(np.percentile(c, 99)),
            "steps": steps, "obstacles": len(obstacles)}


def _ms(seconds: float) -> str:
    v = seconds * 1e3
    return f"{v:.0f}" if v >= 10 else f"{v:.1f}" if v >= 0.95 else f"{v:.2g}"


def host_speed_check(cost: dict, rate_hz: float) -> str | None:
    """Whether this host's control step leaves half the period free at ``rate_hz`` (p99 <= period / 2).

    Args:
        cost: ``measure_step_cost``'s figures (its ``p99`` is used).
        rate_hz: the rate to hold.

    Returns:
        None if it does, else the one-line reason to refuse to start, naming the rate it can hold: floor(0.5 / p99)
        rounded down to two significant digits.
    """
    p99 = float(cost.get("p99", math.nan))
    period = 1.0 / float(rate_hz)
    if not (math.isfinite(p99) and p99 >= 0):
        return f"this host's control step could not be timed (p99 = {p99}): not starting at {rate_hz:g} Hz"
    if p99 <= 0.5 * period:
        return None
    hold = math.floor(0.5 / p99)
    if hold >= 100:
        e = 10 ** (len(str(hold)) - 2)
        hold = hold // e * e
    head = (f"this host's control step p99 is {_ms(p99)} ms, over half the {_ms(period)} ms period at "
            f"{rate_hz:g} Hz: ")
    if hold < 1:
        return head + "it cannot hold even 1 Hz"
    return head + f"it can hold about {hold} Hz (set rate_hz <= {hold})"

