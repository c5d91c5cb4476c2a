"""The ``pink_barrier`` baseline: pink's QP differential IK with a collision barrier, on our model and obstacles.

What a robotics user would pick instead of CTS: pink (https://github.com/stephane-caron/pink) on pinocchio and
coal, the same stack as ours. Each step solves one QP over the joint displacement dq:

- a ``FrameTask`` on the tip frame with the scenario's task-line reference of the next step as its target (gain 1,
  dead-beat: the tip error is corrected within the step, as far as the constraints allow);
- a light ``PostureTask`` towards the start configuration (regularises the self motion);
- a ``SelfCollisionBarrier`` over every (link capsule, obstacle) pair of a pinocchio GeometryModel holding the
  arm's capsules (``cts_ros.core.model``) and the obstacles (the same model ``DistanceField`` builds): a discrete
  control-barrier condition d_i(q + dq) - d_min >= (1 - gain dt) (d_i(q) - d_min), linearised;
- pink's position limits and velocity limits (the robot's limits x ``velocity_limit_scale``, over ``dt``).

The QP goes through qpsolvers to **daqp**: a dual active-set solver for small dense QPs (here 7 variables and a few
dozen inequalities), the fastest of the PyPI solvers qpsolvers offers on problems of this size, exact up to
round-off (no ADMM tolerance to tune) and a self-contained wheel (quadprog needs a strictly convex Hessian and
re-factorises each call; proxsuite is an interior-point/ALM solver aimed at larger problems).

The executed step is then judged exactly as ``cts_ros.core.strategy.run`` judges the other methods: ``Planner.limit``
(velocity scaling, then position clipping), the swept conservative-advancement collision test of every executed
step (the run stops at the first contact), the task error at every step, the same success rule. pink is an optional
extra (``pip install .[eval]``): it is imported when a run starts, with a clear error when missing.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pinocchio as pin

from ..core.results import RunResult
from ..core.scenario import Scenario
from ._oracle_replay import PathRecord

METHOD = "pink_barrier"
SOLVER = "daqp"


@dataclass
class PinkParams:
    """The baseline's knobs (defaults: what its tests and cts_eval use)."""

    barrier: bool = True  # False: the same QP without the collision barrier (a check that the barrier matters)
    barrier_gain: float = 20.0  # 1/s: the allowed relative decrease of (d - d_min) per second
    barrier_margin: float = 0.01  # m, added to the scenario's collision_margin: the barrier's d_min
    position_cost: float = 1.0  # cost per m of tip error
    orientation_cost: float = 1.0  # cost per rad
    posture_cost: float = 1e-3  # cost per rad, towards the start configuration
    damping: float = 1e-12  # pink's Tikhonov damping
    solver: str = SOLVER


def _import_pink(solver: str):
    try:
        import pink  # noqa: F401
        import qpsolvers
        from pink import barriers, limits, tasks
    except ImportError as exc:
        raise ImportError(f"the pink_barrier baseline needs pin-pink, qpsolvers and {solver} "
                          f"(pip install .[eval], or pip install -r requirements-eval.txt): {exc}") from None
    if solver not in qpsolvers.available_solvers:
        raise ImportError(f"the pink_barrier baseline needs the QP solver '{solver}' (pip install {solver}; "
                          f"installed: {', '.join(qpsolvers.available_solvers) or 'none'})")
    return pink, barriers, limits, tasks


def run_pink_barrier(sc: Scenario, progress: Callable[[int], None] | None = None,
                     params: PinkParams | None = None) -> RunResult:
    """Run the scenario's task with pink's differential IK and a collision barrier.

    Same step (``sc.params.dt``), velocity and position limits, swept collision test of every executed step and
    success rule as ``cts_ros.core.strategy.run``. A QP without a solution ends the run as "no solution" at that
    step. The result's ``self_motion`` lists the periods in which the barrier constrains the step (a constraint
    active at the QP's solution; ``behavior`` 0: not a CTS behaviour); gamma_h, gamma_s and w1 are NaN.

    Args:
        sc: the scenario.
        progress: called with each step t before it is computed.
        params: the baseline's knobs (default ``PinkParams()``).

    Returns:
        The run, method "pink_barrier".

    Raises:
        ImportError: pink, qpsolvers or the solver (daqp) is not installed.
    """
    p = params or PinkParams()
    pink, barriers, limits, tasks = _import_pink(p.solver)
    from pink.exceptions import NoSolutionFound

    robot = sc.robot
    planner = sc.planner()  # its limit() and field: the same rules and distances as the other methods
    field_ = planner.field
    dt = sc.params.dt
    model = robot.model
    traj = sc.trajectory()
    q = np.array(sc.q0, dtype=float)
    if np.any(q < robot.lower - 1e-9) or np.any(q > robot.upper + 1e-9):
        raise ValueError("start configuration is outside the joint limits")
    # the field's GeometryModel is the arm's capsules + the obstacles with every (link, obstacle) pair: pink's
    # configuration gets its own data for it
    gm = field_.geom_model
    conf = pink.Configuration(model, model.createData(), q, collision_model=gm)
    frame = tasks.FrameTask(robot.tip_frame, position_cost=p.position_cost,
                            orientation_cost=0.0 if robot.task == "position" else p.orientation_cost)
    posture = tasks.PostureTask(cost=p.posture_cost)
    posture.set_target(q)
    lims = [limits.ConfigurationLimit(model),
            limits.VelocityLimit(model, robot.velocity_limit * sc.params.velocity_limit_scale)]
    n_pairs = len(gm.collisionPairs)
    bars = []
    if p.barrier and n_pairs:
        bars = [barriers.SelfCollisionBarrier(n_pairs, gain=p.barrier_gain, safe_displacement_gain=0.0,
                                              d_min=sc.params.collision_margin + p.barrier_margin)]
    rec = PathRecord(sc, field_, METHOD)
    h = rec.add(q)
    for t in range(traj.steps):
        if progress:
            progress(t)
        conf.update(q)
        frame.set_target(_target(robot.task, traj.reference(t + 1), conf.get_transform_frame_to_world(
            robot.tip_frame)))
        try:
            v = pink.solve_ik(conf, [frame, posture], dt, solver=p.solver, damping=p.damping, limits=lims,
                              barriers=bars, safety_break=False)
        except NoSolutionFound:
            return rec.result(no_solution_step=t, no_solution_reason=f"the QP has no solution ({p.solver})")
        dq, limited = planner.limit(q, v * dt)
        if bars and _barrier_active(bars[0], conf, dt, v * dt):
            _extend_period(rec.periods, t)
        q_next = q + dq
        hit, _, h_contact = field_.swept_collision(q, q_next, h)
        rec.limited += int(limited)
        h = rec.add(q_next)
        q = q_next
        if hit:
            return rec.result(collision_step=t, contact=h_contact)
    return rec.result()


def _target(task: str, ref, tip: pin.SE3) -> pin.SE3:
    """The frame task's target for a task reference: the pose; a position with the tip's current orientation
    (not weighted); (x, y, angle) as a rotation about z at the tip's height (planar arms move in z = const)."""
    if task == "pose":
        return ref
    if task == "position":
        return pin.SE3(tip.rotation, np.asarray(ref, dtype=float))
    c, s = np.cos(ref[2]), np.sin(ref[2])
    return pin.SE3(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]),
                   np.array([ref[0], ref[1], tip.translation[2]]))


def _barrier_active(barrier, conf, dt: float, dq: np.ndarray) -> bool:
    """A barrier row holds with equality at the QP's solution (G dq = h up to the solver's round-off)."""
    G, h = barrier.compute_qp_inequalities(conf, dt)  # cached for this q by pink
    slack = h - G @ dq
    return bool(np.any(slack <= 1e-6 * np.maximum(1.0, np.abs(h))))


def _extend_period(periods: list[dict], t: int) -> None:
    if periods and periods[-1]["end"] == t - 1:
        periods[-1]["end"] = t
    else:
        periods.append({"start": t, "end": t, "behavior": 0, "w1": math.nan, "w1_prime": math.nan,
                        "reason": "barrier active"})
