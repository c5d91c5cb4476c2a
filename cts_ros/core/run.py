"""Algorithm 1 over a whole task (``run``): ``Planner.step`` at a time, a decision's rollout executed as checked."""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Callable

import numpy as np

from .distance import DistanceState
from .results import Motion, RunResult
from .trajectory import error_norms

if TYPE_CHECKING:
    from .strategy import Planner


def run(planner: Planner, q0: np.ndarray, tolerance: tuple[float, float] = (1e-2, 1e-2),
        progress: Callable[[int], None] | None = None, t0: int = 0,
        st0: DistanceState | None = None, track_error: bool = True) -> RunResult:
    """Execute the whole task with Algorithm 1 (cts) or a baseline, from configuration q0, one ``Planner.step`` at a
    time.

    Every executed step is checked for swept collision by the same conservative-advancement test (the rollouts
    of CTS already were; baselines are checked here). The run stops at a collision, at "no solution" or at a
    singular task Jacobian met while computing step t (at the state or in its look-ahead): ``singular`` and
    ``singular_step = t``, a result like "no solution", not an exception.

    Args:
        planner: the planner (robot, obstacles, knobs, trajectory).
        q0: the start configuration.
        tolerance: (position, orientation) task error bounds for ``success``.
        progress: called with each step t before it is computed.
        t0: the first step (a look-ahead run starts mid-task).
        st0: the state at q0, if the caller has it.
        track_error: False skips the task-error bookkeeping (the errors are then nan and ``success`` only means
            completed without collision): for look-ahead runs that only ask whether the task can be finished.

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
    while t < N:
        if progress:
            progress(t)
        try:  # everything before the step is committed: a singular J J^T leaves the run as it was at t
            out = planner.step(st, t)
            if out.kind == "decide":
                dec = planner.decide(st.q, t, st)
                if dec.no_solution:
                    no_solution, no_solution_step, no_solution_reason = True, t, dec.reason
                    break
                ro = dec.rollout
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
        st = planner.evaluate(out.q_next)
        commit(st, mo, w1, w1p)
        t += 1
        if out.kind == "collision":
            collision, collision_step, contact = True, t - 1, out.contact_hstar
            break
    T = len(gh)
    task_completed = (not collision) and (not no_solution) and (not singular) and t0 + T >= N
    if track_error:
        pe, oe = np.array(pos_err), np.array(ori_err)
        success = task_completed and pe.max() <= tolerance[0] and oe.max() <= tolerance[1]
    else:
        pe = oe = np.full(T + 1, np.nan)
        success = task_completed
    return RunResult(p.method, N, np.array(qs), np.array(ds), np.array(hs), np.array(gh), np.array(gs),
                     np.array(w1s), np.array(w1ps), np.array(near), pe, oe, periods, collision, collision_step,
                     no_solution, no_solution_step, task_completed, limited, success, tolerance, no_solution_reason,
                     singular, singular_step, contact)
