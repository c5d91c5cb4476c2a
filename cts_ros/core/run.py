"""Algorithm 1 over a whole task (``run``): ``Planner.step`` at a time, a decision's rollout executed as checked."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

import numpy as np

from .distance import DistanceState
from .moving import MovingWorld, ObstacleTracker, deviation, plan_collides, swept_collision_moving
from .results import Decision, Motion, Rollout, RunResult
from .trajectory import error_norms

if TYPE_CHECKING:
    from .strategy import Planner


def run(planner: Planner, q0: np.ndarray, tolerance: tuple[float, float] = (1e-2, 1e-2),
        progress: Callable[[int], None] | None = None, t0: int = 0,
        st0: DistanceState | None = None, track_error: bool = True, world: MovingWorld | None = None) -> RunResult:
    """Execute the whole task with Algorithm 1 (cts) or a baseline, from configuration q0, one ``Planner.step`` at a
    time.

    Every executed step is checked for swept collision by the same conservative-advancement test (the rollouts
    of CTS already were; baselines are checked here). The run stops at a collision, at "no solution" or at a
    singular task Jacobian met while computing step t (at the state or in its look-ahead): ``singular`` and
    ``singular_step = t``, a result like "no solution", not an exception.

    With a ``world`` whose obstacles move: step t sees them at their pose at time t dt, and its swept test sweeps
    them to step t + 1's (``moving``). A decision's look-ahead sees what ``obstacle_prediction`` says (frozen at
    the latest pose, or extrapolated at the velocity an ``ObstacleTracker`` estimates from every step's poses), and
    its rollout is then executed step by step against the true obstacles: once they are more than
    ``obstacle_recheck_tolerance`` from what the rollout assumed, the rest of the plan is checked again against
    the latest poses (``rechecks``); if it now collides, the period ends there and Algorithm 1 decides again
    (``redecisions``); else the plan goes on with the latest poses as its assumption.

    Args:
        planner: the planner (robot, obstacles, knobs, trajectory).
        q0: the start configuration.
        tolerance: (position, orientation) task error bounds for ``success``.
        progress: called with each step t before it is computed.
        t0: the first step (a look-ahead run starts mid-task).
        st0: the state at q0, if the caller has it.
        track_error: False skips the task-error bookkeeping (the errors are then nan and ``success`` only means
            completed without collision): for look-ahead runs that only ask whether the task can be finished.
        world: the true obstacles over time, if they may move (None: the field's, still).

    Returns:
        The run.

    Raises:
        ValueError: q0 is outside the joint limits.
    """
    p, robot, traj = planner.p, planner.robot, planner.traj
    N = traj.steps
    q = np.asarray(q0, dtype=float).copy()
    if np.any(q < robot.lower - 1e-9) or np.any(q > robot.upper + 1e-9):
        raise ValueError("start configuration is outside the joint limits")
    live = world is not None and world.moving
    if planner.holding and planner.hold_posture is None:
        planner.hold_posture = q.copy()
    tracker = ObstacleTracker()
    path_before = planner.obstacle_path
    if live:
        planner.obstacle_path = world.at_step  # the true motion, for the steps run takes itself
        tracker.observe((t0 - 1) * p.dt, world.at_step(t0 - 1))
        planner.field.set_obstacle_poses(world.at_step(t0))
        st0 = None
    counts = {"rechecks": 0, "redecisions": 0}
    st = planner.evaluate(q) if st0 is None else st0
    qs, ds, hs, near = [q.copy()], [st.d.copy()], [st.hstar], [st.nearest_link]
    gh, gs, w1s, w1ps = [], [], [], []
    pos_err, ori_err = [], []
    periods: list[dict] = []
    collision = no_solution = singular = False
    collision_step = no_solution_step = singular_step = None
    no_solution_reason = ""
    contact = math.inf
    limited = 0

    def record_error(state: DistanceState, t: int) -> None:
        if not track_error:
            return
        actual = state.tip if robot.task == "pose" else robot.task_vector(state.tip)
        e_p, e_o = error_norms(robot.task, traj.reference(t), actual)
        pos_err.append(e_p)
        ori_err.append(e_o)

    record_error(st, t0)

    def commit(state: DistanceState, mo: Motion, w1: float, w1p: float) -> None:
        nonlocal limited
        qs.append(state.q.copy())
        ds.append(state.d.copy())
        hs.append(state.hstar)
        near.append(state.nearest_link)
        gh.append(mo.gamma_h)
        gs.append(mo.gamma_s)
        w1s.append(w1)
        w1ps.append(w1p)
        limited += int(mo.limited)
        record_error(state, t0 + len(qs) - 1)

    t = t0
    interrupt = planner.interrupt
    while t < N:
        if progress:
            progress(t)
        if interrupt is not None:
            interrupt()
        try:  # everything before the step is committed: a singular J J^T leaves the run as it was at t
            if live:
                tracker.observe(t * p.dt, world.at_step(t))
            out = planner.step(st, t)
            if out.kind == "decide":
                dec = planner.decide(st.q, t, st) if not live else _decide_assuming(planner, st, t, world, tracker)
                if dec.no_solution:
                    no_solution, no_solution_step, no_solution_reason = True, t, dec.reason
                    break
                ro = dec.rollout
                if live:
                    n, st, hit, h_contact = _execute(planner, dec, st, t, world, tracker, commit, counts)
                    periods.append({"start": t, "end": t + n - 1, "behavior": dec.behavior, "w1": dec.choice.w1,
                                    "w1_prime": dec.choice.w1_prime, "reason": ro.reason if n == ro.tau else
                                    "recheck"})
                    t += n
                    if hit:
                        collision, collision_step, contact = True, t - 1, h_contact
                        break
                    continue
                for s_next, mo in zip(ro.states, ro.motions):
                    commit(s_next, mo, dec.choice.w1, dec.choice.w1_prime)
                periods.append({"start": t, "end": t + ro.tau - 1, "behavior": dec.behavior,
                                "w1": dec.choice.w1, "w1_prime": dec.choice.w1_prime, "reason": ro.reason})
                st = ro.states[-1]
                t += ro.tau
                continue
        except np.linalg.LinAlgError:
            singular, singular_step = True, t
            break
        mo = out.motion
        w1, w1p = math.nan, math.nan
        if p.method != "cts" and out.self_motion:  # a baseline's switch: its periods are the steps it is on
            w1 = 1.0 if p.method != "obstacle_priority" else math.nan
            if periods and periods[-1]["end"] == t - 1:
                periods[-1]["end"] = t
            else:
                periods.append({"start": t, "end": t, "behavior": 1 if mo.gamma_s >= 0 else 2,
                                "w1": w1, "w1_prime": math.nan})
        st = planner.advance(st, out.q_next)  # evaluate(q_next) unless the planner allows light states
        commit(st, mo, w1, w1p)
        t += 1
        if out.kind == "collision":
            collision, collision_step, contact = True, t - 1, out.contact_hstar
            break
    planner.obstacle_path = path_before
    T = len(gh)
    task_completed = (not collision) and (not no_solution) and (not singular) and t0 + T >= N
    if track_error:
        pe, oe = np.array(pos_err), np.array(ori_err)
        success = task_completed and pe.max() <= tolerance[0] and oe.max() <= tolerance[1]
    else:
        pe = oe = np.full(T + 1, np.nan)
        success = task_completed
    res = RunResult(p.method, N, np.array(qs), np.array(ds), np.array(hs), np.array(gh), np.array(gs),
                    np.array(w1s), np.array(w1ps), np.array(near), pe, oe, periods, collision, collision_step,
                    no_solution, no_solution_step, task_completed, limited, success, tolerance, no_solution_reason,
                    singular, singular_step, contact)
    if live:
        res.moving = {"prediction": p.obstacle_prediction, "recheck_tolerance": p.obstacle_recheck_tolerance,
                      **counts}
    return res


def _decide_assuming(planner: Planner, st: DistanceState, t: int, world: MovingWorld,
                     tracker: ObstacleTracker) -> Decision:
    """Algorithm 1's decision at step t with the look-ahead seeing what ``obstacle_prediction`` says."""
    path, v = tracker.path(t, planner.p.dt, planner.p.obstacle_prediction)
    saved = planner.obstacle_path
    planner.obstacle_path = path if np.any(v) else None  # frozen: the field at the latest poses, still
    planner.field.set_obstacle_poses(path(t))
    try:
        return planner.decide(st.q, t, st)
    finally:
        planner.obstacle_path = saved
        planner.field.set_obstacle_poses(world.at_step(t))


def _execute(planner: Planner, dec: Decision, st: DistanceState, t: int, world: MovingWorld,
             tracker: ObstacleTracker, commit, counts: dict) -> tuple[int, DistanceState, bool, float]:
    """Execute a decision's rollout from step t against the true (moving) obstacles, checking the plan again once
    the world is more than ``obstacle_recheck_tolerance`` from what it assumed (see ``run``).

    Returns:
        (steps executed, the state after them, whether the last one collided, H* at the contact).
    """
    p = planner.p
    frozen = p.obstacle_prediction == "none"
    assumed, _ = tracker.path(t, p.dt, p.obstacle_prediction)
    ro: Rollout = dec.rollout
    w1, w1p = dec.choice.w1, dec.choice.w1_prime
    for i, (q_next, mo) in enumerate(zip(ro.q, ro.motions)):
        u = t + i
        truth = world.at_step(u)
        if i > 0:
            tracker.observe(u * p.dt, truth)
            if deviation(truth, assumed(u)) > p.obstacle_recheck_tolerance:
                counts["rechecks"] += 1
                latest, _ = tracker.path(u, p.dt, p.obstacle_prediction)
                collides = plan_collides(planner.field, st.q, ro.q[i:], u, latest, frozen)
                planner.field.set_obstacle_poses(truth)
                if collides:
                    counts["redecisions"] += 1
                    return i, st, False, math.inf
                assumed = latest
        hit, _, contact = swept_collision_moving(planner.field, st.q, q_next, truth, world.at_step(u + 1))
        st = planner.evaluate(q_next)
        commit(st, mo, w1, w1p)
        if hit:
            return i + 1, st, True, contact
    return ro.tau, st, False, math.inf
