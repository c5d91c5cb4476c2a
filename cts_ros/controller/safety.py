"""The last guard before anything is published (``safe_command``) and the per-joint velocity limits every
planner of the controller runs at (``velocity_limited``)."""
from __future__ import annotations

from dataclasses import dataclass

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
    """The command actually sent after ``q_prev`` (itself safe).

    ``q_prev`` if ``q_des`` is not finite or has the wrong size, else q_des with each joint's step clipped to
    +-max_step and then clipped to the limits. Invariants: finite, |step| <= max_step (+ STEP_ROUNDING), and
    within [lower, upper] widened to q_prev: a joint q_prev has inside the limits stays inside; one q_prev has
    outside them (only the first command, the measured position up to LIMIT_SLACK out, and the ticks bringing
    it in) goes no farther out than q_prev, so by induction never farther out than the measured start, and once
    inside it stays inside. A command that needs no clipping is returned bit for bit.

    Args:
        q_prev: (n,) the last command sent.
        q_des: the command wanted.
        lower: (n,) lower joint limits.
        upper: (n,) upper joint limits.
        max_step: the largest step per tick, one for every joint or (n,) one per joint.

    Returns:
        (command, modified): a new array, and whether it differs from q_des.
    """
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
    """``robot`` with its model's velocity limits set to min(URDF, vmax) per joint (vmax where the URDF gives none).

    In place: every planner on it (the loop's, the decision worker's, the core's nested ones) then scales its steps
    to the per-joint limits the arm's driver enforces.

    Args:
        robot: the robot (changed).
        vmax: (n,) rad/s, ``max_joint_velocity``.

    Returns:
        ``robot``.
    """
    robot.model.velocityLimit = limited_velocity(robot.velocity_limit, vmax)
    return robot


def limited_velocity(urdf: np.ndarray, vmax: np.ndarray) -> np.ndarray:
    """min(URDF, vmax) per joint, vmax where the URDF gives no limit: the velocities the planners run at.

    Args:
        urdf: (n,) the model's velocity limits (0 or non-finite: none).
        vmax: (n,) ``max_joint_velocity``.

    Returns:
        (n,) rad/s.
    """
    ok = np.isfinite(urdf) & (urdf > 0)
    return np.where(ok, np.minimum(urdf, vmax), vmax)



@dataclass
class IntoLimits:
    """The commands that bring a first command (the measured position, up to LIMIT_SLACK past the joint limits:
    the WAM's home J4) inside: each joint out there moves straight in at its max_step per tick, reaching its
    limit exactly after ceil(excess / max_step) ticks (computed from the start, so no rounding piles up); the
    others hold."""

    q0: np.ndarray
    target: np.ndarray  # q0 clipped into the limits
    ticks: np.ndarray  # (n,) ticks each joint takes to reach its limit (0: inside)
    max_step: np.ndarray
    done: int = 0  # ticks taken

    @classmethod
    def of(cls, q0: np.ndarray, lower: np.ndarray, upper: np.ndarray, max_step: np.ndarray) -> "IntoLimits":
        """The path in from ``q0`` (``ticks`` all 0 if q0 is inside the limits)."""
        target = np.clip(q0, lower, upper)
        out = target != q0
        n = np.zeros(len(q0), dtype=int)
        n[out] = np.ceil(np.abs(target - q0)[out] / max_step[out]).astype(int)
        return cls(q0.copy(), target, n, np.asarray(max_step, dtype=float))

    def step(self) -> np.ndarray:
        """The next command (call once per tick).

        Returns:
            (n,) the command.
        """
        self.done += 1
        k = self.done
        toward = np.sign(self.target - self.q0)
        q = self.q0 + toward * (k * self.max_step)
        q = np.where(toward > 0, np.minimum(q, self.target), np.maximum(q, self.target))  # never past the limit
        return np.where(k >= self.ticks, self.target, q)
