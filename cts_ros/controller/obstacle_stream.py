"""The obstacle stream's part of ``ControlCore`` (a mixin, the loop thread only; issue 12, item 2): every
obstacles message goes to an ``ObstacleTracker``; a decision job carries what its look-ahead assumes of the
obstacles from its step on (``assumed_path``: frozen at the latest poses, or extrapolated at their estimated
velocity with ``obstacle_prediction: constant_velocity``); and a task's plan (its anticipated decisions, its
running self-motion period) is void only once the obstacles are more than ``obstacle_recheck_tolerance`` from
what the plan assumed (``plan_void``), not at every change above ``obstacle_tolerance``. A stream of poses from a
tracker (30 Hz, a few mm apart) then re-plans when the world has moved off the plan, not 30 times a second.

The distance field always has the latest poses: the loop's own per-step checks (the swept test, stop_clearance,
Algorithm 1's line 3) are against them whatever the plan assumed.
"""
from __future__ import annotations

import numpy as np

from ..core.moving import LinearPath, ObstacleTracker, deviation


class ObstacleStream:
    """Tracker and plan assumption for ControlCore (which provides cfg, field)."""

    def _init_stream(self) -> None:
        self.tracker = ObstacleTracker()
        self.plan_version = 0  # the obstacle assumption decisions are keyed by (bumped when the plan is void)
        self._assumed: tuple[LinearPath, int] | None = None  # the running plan's assumption and its step

    def observe_obstacles(self, now: float, positions: np.ndarray) -> None:
        """Every obstacles message, for the velocity estimate (before it is applied).

        Args:
            now: the loop's clock, s.
            positions: (k, 3).
        """
        pos = np.asarray(positions, dtype=float).reshape(-1, 3)
        if self.tracker._obs and (self.tracker.latest[1].shape != pos.shape or now < self.tracker.latest[0]):
            self.tracker = ObstacleTracker()  # another set, or the clock went back: start afresh
        self.tracker.observe(now, pos)

    def latest_positions(self) -> np.ndarray:
        """The obstacles' positions the loop knows now (k, 3)."""
        return np.array([o.position for o in self.field.obstacles], dtype=float).reshape(-1, 3)

    def assumed_path(self, t: int) -> tuple[LinearPath, np.ndarray]:
        """What a look-ahead from step t assumes: the tracker's path (``obstacle_prediction``) from the field's
        positions (the ones the loop applied), frozen before the tracker has two reports.

        Args:
            t: the step the look-ahead starts at.

        Returns:
            (path, velocity per step); the velocity is zero for a frozen path.
        """
        pos = self.latest_positions()
        v = np.zeros_like(pos)
        p = self.cfg.params
        if p.obstacle_prediction == "constant_velocity" and self.tracker._obs:
            est = self.tracker.velocity() * p.dt
            if est.shape == pos.shape:
                v = est
        return LinearPath(pos, v, t), v

    def obstacle_to_decision(self, ticks: int) -> None:
        """A decision against new obstacles is used, ``ticks`` after they arrived (``~/status`` figures)."""
        s = self.status
        s.obstacle_to_decision_ticks = ticks
        s.obstacle_to_decision_max_ticks = max(s.obstacle_to_decision_max_ticks, ticks)

    def plan_assumes(self, path: LinearPath, t: int) -> None:
        """The plan posted at step t assumes ``path``."""
        self._assumed = (path, t)

    def plan_void(self, positions: np.ndarray, t: int) -> bool:
        """Whether new obstacle positions are off what the plan assumed at step t by more than
        obstacle_recheck_tolerance (True without an assumption, or for another number of obstacles).

        Args:
            positions: (k, 3) the new positions.
            t: the loop's step now.
        """
        if self._assumed is None:
            return True
        path, _ = self._assumed
        at = path(t)
        if at.shape != np.shape(positions):
            return True
        return deviation(positions, at) > self.cfg.params.obstacle_recheck_tolerance
