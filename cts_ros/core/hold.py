"""Avoidance while holding (issue 12, beyond the paper): ``hold_avoidance`` and ``hold_return_gain``.

A hold task is a trajectory whose task velocity is zero (``LineTrajectory.holds``: start = goal), tracked with the
drift correction ``drift_gain`` on the tip pose. On it the CTS rules run with x_dot = 0:

- ``hold_avoidance: false`` (default): no self motion at all, whatever the method: a holding arm does not move
  (an obstacle that moves into it collides).
- ``hold_avoidance: true``: a self motion is wanted once H* < H_th. Algorithm 1's second condition, Gamma_h < 0,
  is left out: with x_dot = 0 the task motion is (nearly) zero and Gamma_h ~ 0, and it is the obstacle's motion,
  not the task's, that closes the distance. Behaviour (1) is tried first, behaviour (2) if its rollout collides
  (against what the look-ahead assumes of the obstacles, ``obstacle_prediction``); no collision-free one: "no
  solution", the arm holds still. A self motion ends once H* >= H_th (``self_motion_stop`` does not apply: the
  Gamma_h stop would end it at once), or H* >= H_th (1 + ``blend_h_hysteresis``) with ``self_motion_blend: smooth``.
  The baselines use their own switches (gradient projection: always on).
- ``hold_return_gain`` g > 0: once the arm is well clear (H* >= ``RETURN_CLEARANCE`` H_th, or no obstacle), and no
  self motion runs, the null-space motion g P (q_hold - q), P the projector onto null(J), pulls it back toward the
  hold posture q_hold (its configuration when the hold started), without moving the tip.

The tip moves only by the drift of discrete null-space steps, which the drift correction removes; ``run`` checks it
against the task tolerance like any task error.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .cts import weighted_pinv
from .results import Motion

if TYPE_CHECKING:
    from .distance import DistanceState
    from .strategy import Planner

RETURN_CLEARANCE = 1.2  # the return runs only at H* >= this x H_th: a dead band above H_th, no chatter


def return_motion(planner: Planner, st: DistanceState, t: int) -> Motion | None:
    """The step's motion back toward the hold posture (task motion plus g P (q_hold - q)), or None when no return is
    wanted (gain 0, no hold posture, not clear, or already there).

    Args:
        planner: the planner (its ``hold_posture`` and knobs).
        st: the state at step t.
        t: the step.

    Returns:
        The motion within the limits (``Planner.limit``), or None.
    """
    g, q_hold = planner.p.hold_return_gain, planner.hold_posture
    if g <= 0 or q_hold is None or st.hstar < RETURN_CLEARANCE * planner.p.h_threshold:
        return None
    e = q_hold - st.q
    if not np.any(np.abs(e) > 1e-9):
        return None
    _, dq_h, z = planner.task_solution(st, t)
    if z is not None:
        dq_r = z * (g * float(z.dot(e)))
    else:
        J = st.J
        dq_r = g * (e - weighted_pinv(J) @ (J @ e))
    dq, limited = planner.limit(st.q, dq_h + dq_r)
    g_star = st.grad_hstar
    gs = float(g_star.dot(dq_r)) if g_star is not None else 0.0
    gh = float(g_star.dot(dq_h)) if g_star is not None else 0.0
    return Motion(dq, dq_h, dq_r, gh, gs, limited)
