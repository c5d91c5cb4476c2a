"""The joint moves' part of ``ControlCore`` (a mixin: the same state, the loop thread only): starting a move
(``~/go_home``, ``~/joint_goal``) or the approach, one tick of it, its re-check when the obstacles change, and
braking it on ``~/stop``. The profiles and checks are in ``moves``.

A move's phase is MOVE (the approach's APPROACH), its mode ``tracking``; it ends ``done`` once the measured arm is
within MOVE_TOLERANCE of the target (``goal_reached``), or SETTLE_TIMEOUT after the last command (not reached);
``no_solution`` with the reason if it is refused at its start, or braked because new obstacles block its path.
"""
from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from .approach import Approach
from .moves import (MOVE_CLEARANCE, MOVE_FOLLOW, MOVE_TOLERANCE, JointMove, MoveLimits, MoveRequest, path_collision,
                    plan_move)
from .status import MOVING, Mode, Phase

# s: after a move's last command it waits this long for the measured arm (as a task does, core.SETTLE_TIMEOUT)
MOVE_SETTLE_TIMEOUT = 5.0


class MoveLoop:
    """Joint moves for ControlCore (which provides cfg, robot, field, status, q_cmd, the tick's measured state,
    and ``_finish`` / ``_cancel`` / ``_start_task`` / ``_take_next_params``)."""

    def _init_moves(self) -> None:
        self._move: JointMove | None = None  # phases MOVE and APPROACH: the move being executed
        self._move_paused = False  # held mid-leg while the arm does not follow; resumes from rest
        self._move_stopping = False  # ~/stop brakes it: idle once at rest
        self._move_end_tick = -1  # the tick its last command was sent (waiting for the measured arm)
        self._move_sent = -1  # the last tick that sent a command of its profile

    def move_limits(self, velocity: float | None = None) -> MoveLimits:
        """The moves' limits now (scaled: no step the safety filter would clip).

        Args:
            velocity: a cap on every joint's velocity (the approach's approach_velocity), rad/s.

        Returns:
            The limits (velocity: min(URDF, max_joint_velocity) per joint, as the planners use).
        """
        lim = MoveLimits(self.robot.velocity_limit.copy(), self.cfg.max_joint_acceleration.copy(),
                         self.cfg.max_joint_jerk.copy())
        return lim.scaled(None if velocity is None else np.full(self.robot.n, velocity))

    def move_margin(self) -> float:
        """The H* a move's path keeps: collision_margin + MOVE_CLEARANCE."""
        return self.cfg.params.collision_margin + MOVE_CLEARANCE

    def _move_running(self) -> str | None:
        """Why no goal is taken now: a joint move runs (it is not replaced mid-way; ~/stop brakes it)."""
        mv = self._move
        if mv is not None and self.phase is Phase.MOVE and self.mode in MOVING:
            return f"a joint move ({mv.kind}) is running: wait for it to end, or call ~/stop"
        return None

    def _start_move(self, req: MoveRequest) -> None:
        """A checked MoveRequest from the node: planned again from q_cmd and re-checked, unless the node's check
        was against this very command and obstacle set."""
        self._take_next_params()
        self.worker.cancel()
        self.traj = self.planner = None
        self.period = None
        s = self.status
        checked = (req.checked is not None and req.checked[0] == self.version
                   and np.array_equal(req.checked[1], self.q_cmd))
        try:
            mv = plan_move(req.kind, self.q_cmd.copy(), req.target, None if checked else self.field,
                           self.move_limits(), self.cfg.dt, self.move_margin())
        except InputError as exc:
            s.rejected_goals += 1
            s.goal_rejection = f"{req.kind}: {exc}"
            s.motion, s.phase = req.kind, "move"
            self._finish(Mode.NO_SOLUTION, f"{req.kind} refused: {exc}")
            return
        s.goals_accepted += 1
        self._run_move(mv, Phase.MOVE)

    def _start_approach(self, ap: Approach) -> None:
        """The approach: a joint move on a path q_cmd -> ap.q_target (velocity capped at approach_velocity),
        swept-checked whole before moving."""
        self._take_next_params()
        self.worker.cancel()
        self.traj = self.planner = None
        self.period = None
        self.phase, self._move = Phase.NONE, None
        why = ap.plan(self.robot, self.field.obstacles, self.cfg.params, self.q_cmd.copy(),
                      self.move_limits(self.cfg.approach_velocity), self.cfg.dt)
        if why is not None:
            self._finish(Mode.NO_SOLUTION, why)
            return
        self._run_move(ap.move, Phase.APPROACH)

    def _run_move(self, mv: JointMove, phase: Phase) -> None:
        self.phase, self._move = phase, mv
        self._move_paused = self._move_stopping = False
        self._move_end_tick = -1
        self.t = 0
        self.mode = Mode.TRACKING
        s = self.status
        s.phase = "approach" if phase is Phase.APPROACH else "move"
        s.motion = mv.kind
        s.steps, s.step, s.progress, s.reason, s.goal_reached = mv.total_ticks, 0, 0.0, "", False
        s.position_error = s.orientation_error = math.nan
        s.traj = None

    def _move_step(self) -> np.ndarray:
        """One tick of a move (or the approach): the next command (q_cmd: hold)."""
        mv, q, s = self._move, self.q_cmd, self.status
        if mv.finished():
            return self._move_end(mv, q)
        if 0 < mv.k < mv.profile.ticks and not self._move_paused and self._move_sent != self.ticks - 1:
            # the loop held meanwhile (stale joint states): the command is at rest, so go on from rest there rather
            # than at the profile's speed (a brake is simply over)
            if mv.braking:
                mv.k = mv.profile.ticks
                return self._move_end(mv, q)
            mv.resume(q)
        te = s.tracking_error
        at_rest = mv.k == 0 or mv.k >= mv.profile.ticks
        # the arm must be there before a leg starts (a driver not yet accepting commands), and keep up during it
        # (beyond half max_tracking_error it is not following: hold rather than run on to the fault)
        follow = min(MOVE_FOLLOW, 0.5 * self.cfg.max_tracking_error) if at_rest or self._move_paused else \
            0.5 * self.cfg.max_tracking_error
        if not mv.braking and not te <= follow:
            if not self._move_paused and not at_rest:
                mv.pause(q)
            self._move_paused = True
            s.reason = f"{mv.kind}: waiting for the arm to follow (|q_measured - q_commanded| = {te:.3g} rad)"
            return q
        if self._move_paused:
            mv.resume(q)
            self._move_paused = False
        if mv.braking:
            s.reason = "stopping: braking to rest (~/stop)" if self._move_stopping else mv.braking
        else:
            s.reason = ""
        q_next = mv.next_command()
        # every step again (the obstacles may have moved since the path was checked)
        hit, _, h = self.field.swept_collision(q, q_next)
        s.hstar = h
        if hit:
            self._finish(Mode.NO_SOLUTION, f"{mv.kind}: the next step would collide (H* = {h:.3g} m): holding")
            return q
        self.t, self._move_sent = mv.done_ticks, self.ticks
        s.step, s.steps, s.progress = mv.done_ticks, mv.total_ticks, mv.progress
        if mv.finished():
            self._move_end_tick = self.ticks
        return q_next

    def _move_end(self, mv: JointMove, q: np.ndarray) -> np.ndarray:
        """The move's last command is out (or its brake is at rest): the next task, or wait for the arm."""
        s = self.status
        s.progress = mv.progress
        if mv.braking:
            if self._move_stopping:
                self._cancel("stopped: braked to rest (~/stop)")
            else:
                self._finish(Mode.NO_SOLUTION, mv.braking)
            return q
        if mv.then is not None:  # the approach: the scenario's task from here (q_cmd is its start exactly)
            then = mv.then
            self.phase, self._move = Phase.NONE, None
            self._start_task(then(q))
            return q
        if self._move_end_tick < 0:
            self._move_end_tick = self.ticks
        err = float(np.max(np.abs(self._q_now - mv.target))) if self._q_now is not None else math.inf
        s.position_error = err  # rad here: the largest joint error of the measured arm
        if err <= MOVE_TOLERANCE:
            s.goal_reached = True
            self._finish(Mode.DONE, f"{mv.kind} done: the arm is at the target (largest joint error {err:.3g} rad)")
        elif self.ticks - self._move_end_tick > MOVE_SETTLE_TIMEOUT * self.cfg.rate_hz:
            self._finish(Mode.DONE, f"{mv.kind} finished, but the measured arm is {err:.3g} rad from the target "
                                    f"after {MOVE_SETTLE_TIMEOUT:g} s (more than {MOVE_TOLERANCE:g} rad)")
        else:
            s.reason = f"{mv.kind}: the last command is sent: waiting for the measured arm ({err:.3g} rad away)"
        return q

    def _recheck_move(self) -> None:
        """New obstacles (from _apply_obstacles): the rest of a running move's path again; if it would now
        collide, brake to rest on a clear braking path, or hold at once if even that would come too close."""
        mv = self._move
        if mv is None or self.phase not in (Phase.MOVE, Phase.APPROACH) or mv.braking or mv.finished():
            return
        why = path_collision(self.field, mv.remaining(self.q_cmd), self.move_margin())
        if why is None:
            return
        b = mv.brake(f"{mv.kind} stopped: with the new obstacles {why}; braked to rest, holding")
        margin = self.cfg.params.collision_margin + self.cfg.stop_clearance
        why_b = path_collision(self.field, b, margin)
        if why_b is not None:
            self._finish(Mode.NO_SOLUTION, f"{mv.kind} stopped at once: with the new obstacles {why}, and braking "
                                           f"would too ({why_b}): holding")
            self.events.append(("error", self.status.reason))
            return
        self.status.reason = mv.braking
        self.events.append(("warn", mv.braking))

    def _stop_move(self) -> bool:
        """~/stop during a move: brake it to rest on its own (checked) line (True), instead of holding at once."""
        mv = self._move
        if mv is None or self.phase not in (Phase.MOVE, Phase.APPROACH) or self.mode not in MOVING:
            return False
        if not mv.braking:
            if self._move_paused or mv.finished():
                return False  # at rest already: hold
            mv.brake("stopped")
            self._move_stopping = True
            self.status.reason = "stopping: braking to rest (~/stop)"
        return True
