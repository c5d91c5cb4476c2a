"""The last guard before anything is published (``safe_command``) and the per-joint velocity limits every
planner of the controller runs at (``velocity_limited``)."""
from __future__ import annotations

import numpy as np

from ..core.model import Robot

# rad: a first measured position at most this far outside the model's joint limits is the first command, and is
# then brought inside at the joints' velocity limits (the WAM's home J4 = 3.13 rests past the 3.1 limit); farther
# out, the controller waits
LIMIT_SLACK = 0.05
# rad: a command step may exceed max_step by this, the rounding of a position's last bits (a step of exactly
# max_step between two positions near 3 rad comes out up to ~1e-15 over it); far below anything physical
STEP_ROUNDING = 1e-13


def safe_command(q_prev: np.ndarray, q_des: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 max_step: float) -> tuple[np.ndarray, bool]:
    """The command actually sent after ``q_prev`` (itself safe): ``q_prev`` if ``q_des`` is not finite or has
    the wrong size, else q_des with each joint's step clipped to +-max_step and then clipped to the limits.
    Returns (command, modified). Invariants: finite, |step| <= max_step (+ STEP_ROUNDING), and within [lower,
    upper] widened to q_prev: a joint q_prev has inside the limits stays inside; one q_prev has outside them
    (only the first command, the measured position up to LIMIT_SLACK out, and the ticks bringing it in) goes no
    farther out than q_prev, so by induction never farther out than the measured start, and once inside it
    stays inside."""
    q_des = np.asarray(q_des, dtype=float)
    if q_des.shape != q_prev.shape or not np.all(np.isfinite(q_des)):
        return q_prev.copy(), True
    step = q_des - q_prev
    if np.all(np.abs(step) <= max_step) and np.all(q_des >= lower) and np.all(q_des <= upper):
        # nothing to clip: q_des itself, bit for bit (q_prev + (q_des - q_prev) can differ in the last bit, and
        # the loop must execute exactly the steps the decision worker predicted and the rollout verified)
        return q_des.copy(), False
    lo, hi = np.minimum(lower, q_prev), np.maximum(upper, q_prev)
    if np.all(np.abs(step) <= max_step + STEP_ROUNDING) and np.all(q_des >= lo) and np.all(q_des <= hi):
        # no farther out than q_prev (outside the limits: the steps bringing the first command in), or a step
        # over max_step by the rounding of the positions only (a line's steps of exactly max_step, e.g. the last
        # step onto the limit, computed from the start): q_des itself too
        return q_des.copy(), False
    q = np.clip(q_prev + np.clip(step, -max_step, max_step), lo, hi)
    return q, bool(np.any(q != q_des))



def velocity_limited(robot: Robot, vmax: np.ndarray) -> Robot:
    """``robot`` with its model's velocity limits set to min(URDF, vmax) per joint (vmax where the URDF gives none),
    in place: every planner on it (the loop's, the decision worker's, the core's nested ones) then scales its
    steps to the per-joint limits the arm's driver enforces."""
    robot.model.velocityLimit = limited_velocity(robot.velocity_limit, vmax)
    return robot


def limited_velocity(urdf: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """min(URDF, vmax) per joint, vmax where the URDF gives no limit: the velocities the planners run at."""
    ok = np.isfinite(urdf) & (urdf > 0)
    return np.where(ok, np.minimum(urdf, vmax), vmax)

