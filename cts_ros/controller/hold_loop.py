"""Avoidance while holding (issue 12, item 3), the controller's part: ``HoldLoop``, a mixin of ``ControlCore`` (the
same state, the loop thread only).

With ``hold_avoidance: true`` (a CTS knob, default false), whenever no task or move runs (idle, done, after
``~/stop``, after a task's ``no_solution``) and the joint states are fresh, the loop runs a *hold*: a planner over
the zero-length line ``LineTrajectory(task, tip, tip, HOLD_STEPS)`` from the command's tip when the hold began, so
``Planner.holding`` applies the hold rules of ``core.hold`` (x_dot = 0, self motion once H* < H_th, behaviour (1)
then (2), the return to the hold posture with ``hold_return_gain``). The hold's knobs are the controller's CTS
knobs with the drift correction on (``HOLD_DRIFT_GAIN`` if ``drift_gain`` is 0: it is what holds the tip) and the
paper's look-ahead (a hold has no task motion ahead to finish).

Decisions come from the decision worker, one at a time (``Job.once``: a hold is endless, there is nothing to
anticipate along it), against the obstacles as the ``ObstacleTracker`` has them (frozen, or extrapolated with
``obstacle_prediction: constant_velocity``). On simulated time the loop waits for each; on the wall clock the self
motion goes on with the newest decision meanwhile (``_hold_decision``). A self-motion period is rolled out again
once the obstacles are more than ``obstacle_recheck_tolerance`` from what its decision assumed (not the cheap
``moving.plan_collides`` on its remaining plan: the loop computes each step against the latest obstacles, so what
it executes is not that plan); a period that now collides is decided afresh. No collision-free self motion: the
arm holds, the state is ``no_solution`` (the hold stays armed: the next obstacle change tries again). The tip is
never moved by more than the drift of a null-space step, which the drift correction removes; a step that would
collide, or come within ``stop_clearance``, is not sent.

Published: state ``self_motion`` while a hold's self motion (or its return) runs, else the mode the hold began in
(idle / done); ``motion: hold``; the reason says what the hold does.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ..core.distance import copy_obstacles
from ..core.moving import LinearPath, deviation
from ..core.strategy import Planner
from ..core.trajectory import LineTrajectory
from .inputs import task_point
from .status import MOVING, Mode
from .worker import DecisionResult, Job, Period

HOLD_STEPS = 10**8  # a hold's length in steps (it is restarted before it ends: 2.3 days at 500 Hz)
HOLD_DRIFT_GAIN = 0.1  # the hold's drift correction when the knobs have none (drift_gain 0: the paper's open loop)


@dataclass
class Hold:
    """A running hold: its planner, step, period and the decision it waits for."""

    task_id: int
    planner: Planner
    tip: object  # the held task point (SE3 or task vector)
    posture: np.ndarray
    base_mode: Mode  # the mode the hold began in (idle, done, no_solution)
    t: int = 0
    period: Period | None = None
    assumed: LinearPath | None = None  # what the running period's decision assumed of the obstacles
    assumed_tick: int = 0  # the tick ``assumed`` is at its step
    waiting: tuple[int, int, int] | None = None  # the (task, version, step) of the job posted
    waiting_path: LinearPath | None = None
    waiting_tick: int = 0
    waiting_obs_tick: int = 0  # the tick the obstacles it was asked against arrived
    no_solution_version: int = -1  # the obstacle set a decision found no solution against (no retry until new)
    self_motion: bool = False  # the last step was a self-motion step
    last: DecisionResult | None = None  # the newest decision come (the wall clock goes on with it meanwhile)


class HoldLoop:
    """The hold for ControlCore (which provides cfg, robot, field, status, q_cmd, worker, version, ticks, events,
    mode, task_id, ``assumed_path`` / ``latest_positions`` (ObstacleStream) and ``_take_next_params``)."""

    def _init_hold(self) -> None:
        self._hold: Hold | None = None
        self._hold_published = Mode.IDLE

    def hold_wanted(self) -> bool:
        """A hold runs now: hold_avoidance on, obstacles known, no task or move, not aborted (fault)."""
        return bool(self.cfg.params.hold_avoidance) and self.obstacles_known and self.mode not in MOVING \
            and self.mode not in (Mode.FAULT, Mode.WAITING_FOR_STATE) and self.q_cmd is not None

    def hold_stop(self) -> None:
        """End the hold (a task or move starts, or hold_avoidance is off)."""
        if self._hold is not None:
            self._hold = None
            self.worker.cancel()

    def _hold_start(self) -> Hold:
        self._take_next_params()
        note = self.worker.recover()
        if note:
            self.events.append(("warn", note))
        p = self.cfg.params
        params = dataclasses.replace(p, lookahead="paper", drift_gain=p.drift_gain or HOLD_DRIFT_GAIN)
        tip = task_point(self.robot, self.robot.tip_pose(self.q_cmd))
        pl = Planner(self.robot, self.field, params, LineTrajectory(self.robot.task, tip, tip, HOLD_STEPS))
        pl.hold_posture = self.q_cmd.copy()
        self.task_id += 1
        base = self.mode if self.mode in (Mode.IDLE, Mode.DONE) else Mode.IDLE
        h = self._hold = Hold(self.task_id, pl, tip, self.q_cmd.copy(), base)
        self.events.append(("info", "hold_avoidance: holding the tip, moving out of obstacles' way"))
        return h

    def hold_step(self) -> np.ndarray:
        """One tick of the hold: the next command (q_cmd: hold still)."""
        h = self._hold
        if h is None or h.t >= HOLD_STEPS - 2 * self.cfg.params.lookahead_steps - 2:
            h = self._hold_start()
        pl, s, q = h.planner, self.status, self.q_cmd
        s.motion = "hold"
        st = pl.evaluate(q)
        s.st, s.hstar = st, st.hstar
        s.nearest_link = st.nearest_link + 1 if math.isfinite(st.hstar) else 0
        if h.period is not None and h.t > h.period.end:
            h.period = h.assumed = None
        if h.period is not None and self._hold_moved(h):
            # the obstacles are off what the period's decision assumed: roll it out again against them (holding
            # meanwhile on simulated time); if it now collides, it is decided afresh
            self._hold_post(h, recheck=True)
            h.period = h.assumed = None
        per = h.period
        out = pl.step(st, h.t, per.w1_at(h.t) if per is not None else None,
                      (per.start, per.end) if per is not None else None)
        if out.kind == "decide" or h.waiting is not None:
            if out.kind != "decide":  # a recheck is moot: no self motion wanted here any more
                h.waiting = None
                self.worker.cancel()
            else:
                res = self._hold_decision(h)
                if res is None:
                    return q
                if res.behavior == 0:
                    h.no_solution_version, h.waiting = self.version, None
                    self._hold_state(Mode.NO_SOLUTION, "hold: no collision-free self motion: holding "
                                                       "(Algorithm 1 line 12)")
                    return q
                h.period = res.period()
                h.assumed, h.assumed_tick = h.waiting_path, h.waiting_tick
                s.w1, s.w1_prime, s.behavior = res.w1, res.w1_prime, res.behavior
                out = pl.step(st, h.t, h.period.w1, (h.period.start, h.period.end))
        if out.kind == "collision":
            self._hold_state(Mode.NO_SOLUTION, "hold: the next step would collide: holding")
            return q
        if out.kind != "move":
            return q
        moving = bool(np.any(out.q_next != q))
        if moving and self.cfg.stop_clearance > 0:
            hit, _, hc = pl.field.swept_collision(q, out.q_next, st.hstar,
                                                  margin=pl.p.collision_margin + self.cfg.stop_clearance)
            if hit:
                self._hold_state(Mode.NO_SOLUTION, f"hold: the next step would come within stop_clearance "
                                                   f"{self.cfg.stop_clearance:g} m of an obstacle (H* = {hc:.3g} "
                                                   f"m): holding")
                return q
        s.gamma_h, s.gamma_s = out.motion.gamma_h, out.motion.gamma_s
        h.t += 1
        if out.self_motion and not h.self_motion:
            s.self_motion_periods += 1  # a run of self-motion steps (periods of one step follow each other)
        h.self_motion = out.self_motion
        if out.self_motion:
            self._hold_state(Mode.SELF_MOTION, "hold: moving out of an obstacle's way in the null space, the tip "
                                               "held (hold_avoidance)")
        elif moving and h.planner.p.hold_return_gain > 0 and np.any(out.motion.dq_s):
            self._hold_state(Mode.SELF_MOTION, "hold: returning toward the hold posture (hold_return_gain)")
        else:
            s.behavior, s.w1, s.w1_prime = 0, math.nan, math.nan
            self._hold_state(h.base_mode, "hold: holding the tip (hold_avoidance)")
        return out.q_next

    def _hold_state(self, mode: Mode, reason: str) -> None:
        """What the hold publishes (not ``self.mode``: a hold is no task; goals are taken as when idle)."""
        self._hold_published = mode
        self.status.reason = reason

    def _hold_moved(self, h: Hold) -> bool:
        """The obstacles are more than obstacle_recheck_tolerance from what the running period assumed."""
        if h.assumed is None:
            return False
        if h.assumed.positions.shape != self.latest_positions().shape:
            return True
        at = h.assumed.positions + h.assumed.velocity * (self.ticks - h.assumed_tick)
        return deviation(self.latest_positions(), at) > self.cfg.params.obstacle_recheck_tolerance

    def _hold_post(self, h: Hold, recheck: bool = False) -> None:
        path, v = self.assumed_path(h.t)
        self.worker.post(Job(h.task_id, self.version, copy_obstacles(self.field.obstacles), h.planner.traj, h.t,
                             self.q_cmd.copy(), h.period if recheck else None, recheck,
                             path if np.any(v) else None, h.planner.p, h.posture, True))
        h.waiting, h.waiting_path, h.waiting_tick = (h.task_id, self.version, h.t), path, self.ticks
        h.waiting_obs_tick = self.obstacles_tick

    def _hold_decision(self, h: Hold) -> DecisionResult | None:
        """The decision for the hold's step (None: asked for, or still computed; the arm holds).

        On simulated time the loop waits for the decision of exactly this state. On the wall clock it never
        waits once a first decision has come: a hold's self motion under the paper's threshold stop is periods
        of one step, and one worker round trip per step would leave the arm far slower than the obstacle. So
        the self motion goes on with the newest decision's behaviour and weight (``Hold.last``; a decision made
        for an earlier state of this hold is adopted when it arrives) while the decision for the current state
        is computed; every step is still swept-checked against the latest obstacles (and ``stop_clearance``)."""
        s = self.status
        if h.no_solution_version == self.version:
            return DecisionResult(h.task_id, self.version, h.t, self.q_cmd, 0, math.nan, math.nan, 0,
                                  "no solution against this obstacle set", 0, self.ticks)
        wall = self.worker_wait <= 0
        if h.waiting is None or (not wall and h.waiting[2] != h.t):
            self._hold_post(h)
        self._wait_worker(lambda: self.worker.get(*h.waiting) is not None)
        res = self.worker.get(*h.waiting)
        exact = res is not None and h.waiting[2] == h.t and np.max(np.abs(res.q - self.q_cmd)) <= 1e-7
        if res is not None:
            s.decisions += 1
            s.rechecks += int(res.rechecked)
            s.decision_latency_ticks = res.latency_ticks
            s.decision_latency_max_ticks = max(s.decision_latency_max_ticks, res.latency_ticks)
            s.decision_lead_ticks = self.ticks - res.ready_tick
            self.obstacle_to_decision(self.ticks - h.waiting_obs_tick)
            h.last, h.waiting = res, None
            if exact or res.behavior == 0:
                return res
            if wall:
                self._hold_post(h)  # the decision for the state the arm is in now
        if wall and h.last is not None and h.last.behavior != 0:
            r = h.last
            h.waiting_path = None  # a one-step period: nothing to recheck
            return DecisionResult(h.task_id, self.version, h.t, self.q_cmd.copy(), r.behavior, r.w1, r.w1_prime,
                                  1, "the newest decision, continued", 0, self.ticks, True)
        s.decision_wait_ticks += 1
        self._hold_state(Mode.SELF_MOTION if h.period is not None else h.base_mode,
                         "hold: waiting for the self-motion decision (Algorithm 2)")
        return None
