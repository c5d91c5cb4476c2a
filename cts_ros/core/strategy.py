"""Section V: the control strategy (Algorithm 1) and self-motion generation (Algorithm 2), plus the baselines,
all on one code path selected by ``method``.

Methods
- ``cts``: q_dot = G1 x_dot + Y(w1) grad H, self motion only while H* < H_th and Gamma_h < 0, w1 chosen by
  Algorithm 1 (behaviour (1) first, behaviour (2) if the look-ahead of Algorithm 2 collides).
- ``gradient_projection``: N2 = I, q_dot = J+ x_dot + k (I - J+ J) grad H, always on.
- ``gradient_projection_threshold``: the same, on only while H* < H_th.
- ``obstacle_priority``: below H_th, moving away from the nearest obstacle (rate obstacle_gain (H_th - H*)) is
  the primary task and the end-effector task runs in its null space; above H_th, task motion only.

Steps are the paper's time steps: velocities are per step, k is per step, and a step lasts ``dt`` seconds only
for the joint velocity limits.

Documented choices for the paper's ambiguities (numbers refer to cts-paper.md's notes):
- (4) ``self_motion_stop``: 'threshold' (as printed: the self motion runs while H* <= H_th and Gamma_h < 0) or
  'gamma_h' (runs until Gamma_h >= 0 whatever H*). Default 'threshold'.
- (5) Delta = ``lookahead_steps``.
- (7) A self-motion period executes the steps u = t .. t+tau; the loop then continues at t+tau+1, the first step
  after the period, which is evaluated afresh (no step is skipped).
- "no collision-free solution" is a ``Decision``/``RunResult`` value, never an exception.

Extension ``self_motion_blend: smooth`` (issue 12, ``blend``): a period's self motion ramps in and out and its stop
has hysteresis; the gain is a function of the period's span, which ``step`` takes, so the rollout is the path.
Extensions for moving obstacles (``moving``: ``obstacle_path``, the obstacles a step sees move) and avoidance
while holding (``hold``: the rules on a hold task, ``hold_posture``).
The knobs are ``params.CTSParams``; the loop over a whole task is ``run.run`` (both re-exported here).
"""
from __future__ import annotations

import operator
from typing import Callable

import numpy as np

from .cts import WeightChoice, choose_w1, self_motion_one_weight, task_and_null, weighted_pinv, weights_vector
from .cts import self_motion as null_space_motion
from .distance import DistanceField, DistanceState
from .model import Robot
from .blend import blend_gain, gamma_off, ramp_out_end
from .hold import return_motion
from .moving import ObstaclePath, swept_collision_moving
from .params import METHODS, CTSParams
from .results import Decision, Motion, Rollout, RunResult, StepOutcome
from .run import run
from .trajectory import LineTrajectory, task_error

__all__ = ["METHODS", "CTSParams", "Outcome", "Planner", "RunResult", "run"]

# one behaviour's part of a decision (``Planner.behaviour``): (choice, rollout or None, collided, clear)
Outcome = tuple[WeightChoice, Rollout | None, bool, bool]

# A light state's bound on H* is a full state's H* less this (m, or the robot's length unit) less the reach of the
# joint motion since: it covers the distance routine's own tolerance (GJK, ~1e-6) in the two values compared, so
# that the bound holds for the H* a full evaluation would compute, not only for the exact one.
LIGHT_SLACK = 1e-4


class Planner:
    """CTS and the baselines for one robot, obstacle set and task trajectory. Not thread-safe.

    Args:
        robot: the robot (its velocity limits x ``dt`` x ``velocity_limit_scale`` are the step limits).
        field_: the distance field of the obstacles.
        params: the knobs (validated here).
        trajectory: the task, one reference per step.

    Raises:
        ValueError: a bad knob (``CTSParams.validate``).
    """

    def __init__(self, robot: Robot, field_: DistanceField, params: CTSParams,
                 trajectory: LineTrajectory) -> None:
        params.validate(robot.n)
        self.robot = robot
        self.field = field_
        self.p = params
        self.traj = trajectory
        self.step_limit = robot.velocity_limit * params.dt * params.velocity_limit_scale
        self.lower, self.upper = robot.lower, robot.upper
        self.behaviors: tuple[int, ...] = (1, 2)
        # moving obstacles: step u -> the obstacles' positions a step sees (None: the field's, still); a step
        # then sweeps them from path(u) to path(u + 1) and leaves the field at path(u + 1) (``moving``)
        self.obstacle_path: ObstaclePath | None = None
        self.hold_posture: np.ndarray | None = None  # a hold task's posture to return to (``hold``)
        # ``advance`` may return light states (kinematics only) for task-motion steps certified clear of H_th: set
        # by callers that use only the configurations and outcomes of the steps, never their distances or
        # indicators (the trajectory look-ahead's nested run, the decision worker's anticipation)
        self.light_far = False
        self.light_tail = True  # the trajectory look-ahead's nested runs set light_far (False: for comparison)
        # called before every step of a rollout and of the trajectory look-ahead's nested run: a caller's way to
        # abandon a decision no longer wanted (the decision worker's, when a newer job arrives) by raising
        self.interrupt: Callable[[], None] | None = None
        # behaviour (1)'s outcomes at (t, q) that the trajectory look-ahead's nested runs have computed already
        # (``_tail_clear``): the executed path after a decision is that nested run's path, so the next decision's
        # behaviour (1) is one of them; valid for one world (``_memo_key``), dropped when it changes
        self._memo: dict[tuple[int, bytes], Outcome] = {}
        self._memo_world: tuple | None = None
        self._record: list | None = None  # a nested run's planner: its decisions' behaviour (1), in order
        self.memoize = True  # False: every behaviour (1) computed afresh (the same outcomes, for comparison)
        self.memo_hits = 0

    @property
    def holding(self) -> bool:
        """The task is a hold (x_dot = 0, ``LineTrajectory.holds``): the rules of ``core.hold`` apply."""
        return bool(getattr(self.traj, "holds", False))

    @property
    def step_limit(self) -> np.ndarray:
        """Per-joint |dq| bound per step (velocity limit x dt); callers may tighten it (the controller does)."""
        return self._step_limit

    @step_limit.setter
    def step_limit(self, value: np.ndarray) -> None:
        self._step_limit = np.asarray(value, dtype=float)
        self._inv_step_limit = 1.0 / self._step_limit  # limit() multiplies: kept in step with the bound

    # --- one step -------------------------------------------------------------------------------------
    def evaluate(self, q: np.ndarray, t: int | None = None) -> DistanceState:
        """The state at q: distances, H, H* and their gradients (by ``params.gradient``), tip and task Jacobian.

        Args:
            q: (n,) configuration.
            t: its step: with an ``obstacle_path``, the obstacles are first put at path(t) (a decision, whose
                look-ahead moves them, may have left them elsewhere); None: where the field has them.

        Returns:
            The state; ``task_solution`` caches the task motion on it.
        """
        if t is not None and self.obstacle_path is not None:
            self.field.set_obstacle_poses(self.obstacle_path(t))
        return self.field.evaluate(q, self.p.gradient, self.p.fd_step)

    def light_ok(self) -> bool:
        """Whether ``advance`` may give light states: ``light_far`` set, and rules under which a step from a state
        with H* >= H_th is task motion whatever its distances (cts, switching 'none', no hold, obstacles still)."""
        p = self.p
        return (self.light_far and p.method == "cts" and p.self_motion_blend == "none" and not self.holding
                and self.obstacle_path is None)

    def advance(self, st: DistanceState, q_next: np.ndarray, t: int | None = None) -> DistanceState:
        """The state at q_next after a step from ``st``: ``evaluate(q_next)``, or, with ``light_ok``, a light state
        (``DistanceField.light_state``) when H* at q_next is certified >= H_th without computing it.

        The certificate is the swept test's own bound: no arm point moves more than sum_j reach_j |dq_j| on a
        joint segment, so H*(q_next) >= H*(st) - LIGHT_SLACK - reach . |q_next - st.q| (a light ``st`` carries
        that bound as its H*). Without the certificate the distances are computed, and the state is light all the
        same if they show H* - LIGHT_SLACK >= H_th (``evaluate_unless_clear``: no nearest points, no gradients).
        A step from a state with H* >= H_th needs no decision (Algorithm 1, line 3) and is
        task motion only; its swept test is certified from the bound too (``swept``). So the configurations,
        decisions and collision verdicts of the steps are exactly those of full states; only their recorded
        distances and indicators are missing (d +inf, Gamma_h 0).

        Args:
            st: the state the step started from.
            q_next: the configuration after it.
            t: its step, for ``evaluate`` (obstacles along an ``obstacle_path``, where no state is light).

        Returns:
            The state at q_next (light or full).
        """
        if self.light_ok():
            bound = st.hstar if st.light else st.hstar - LIGHT_SLACK
            bound -= float(self.robot.reach.dot(np.abs(q_next - st.q)))
            if bound >= self.p.h_threshold:
                return self.field.light_state(q_next, bound)
            # not certified: the distances decide (the gradients only below H_th + LIGHT_SLACK, where a step may
            # need a decision)
            return self.field.evaluate_unless_clear(q_next, self.p.h_threshold, LIGHT_SLACK, self.p.gradient,
                                                    self.p.fd_step)
        return self.evaluate(q_next, t)

    def task_velocity(self, st: DistanceState, t: int) -> np.ndarray:
        """x_dot at step t: the trajectory's velocity, plus ``drift_gain`` times the task error (0: the paper's open
        loop).

        Args:
            st: the state at step t.
            t: the step.

        Returns:
            (m,) task velocity per step.
        """
        xdot = self.traj.velocity(t)
        if self.p.drift_gain > 0:
            actual = st.tip if self.robot.task == "pose" else self.robot.task_vector(st.tip)
            xdot = xdot + self.p.drift_gain * task_error(self.robot.task, self.traj.reference(t), actual)
        return xdot

    def task_solution(self, st: DistanceState, t: int) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(x_dot, G1 x_dot, z) at state ``st`` and step t, from one inverse of J J^T.

        Cached on the state: a rollout asks for Gamma_h at the next state and then for the motion from it, and the
        controller's tick for Gamma_h and then the motion, all needing the same task motion.

        Args:
            st: the state.
            t: the step.

        Returns:
            x_dot, the task motion G1 x_dot, and z, the unit null vector for redundancy 1 (else None).

        Raises:
            numpy.linalg.LinAlgError: J J^T is singular.
        """
        c = st.task
        if c is not None and c[0] is self.traj and c[1] == t and c[2] == self.p.drift_gain:
            return c[3], c[4], c[5]
        xdot = self.task_velocity(st, t)
        dq_h, z = task_and_null(st.J, xdot)
        st.task = (self.traj, t, self.p.drift_gain, xdot, dq_h, z)
        return xdot, dq_h, z

    def motion(self, st: DistanceState, t: int, w1: float | None = None, self_motion: bool = False,
               gain: float = 1.0) -> Motion:
        """The step's joint motion: task motion, plus self motion Y(w1) grad H when ``self_motion`` (eq. 12), within the
        velocity and position limits (``limit``).

        Args:
            st: the state at step t.
            t: the step.
            w1: the weight (Algorithm 1); None is plain gradient projection (N2 = I). ``obstacle_priority`` ignores it.
            self_motion: add the self motion.
            gain: the self-motion term's blend gain (``self_motion_blend: smooth``; 1: the paper's).

        Returns:
            The motion, with Gamma_h and Gamma_s of its parts.

        Raises:
            numpy.linalg.LinAlgError: J J^T is singular.
        """
        J = st.J
        xdot, dq_h, z = self.task_solution(st, t)
        if not self_motion:
            dq_s = np.zeros_like(dq_h)
        elif self.p.method == "obstacle_priority":
            dq_s = self._obstacle_priority(st, J, weighted_pinv(J), xdot) - dq_h
        elif z is not None:
            dq_s = self_motion_one_weight(z, st.grad_h, self.p.k, w1, self.p.weight_joint)
        else:
            w = None if w1 is None else weights_vector(J.shape[1], w1, self.p.weight_joint)
            dq_s = null_space_motion(J, self.p.k, st.grad_h, w)
        if gain != 1.0:
            dq_s = dq_s * gain
        dq = dq_h + dq_s
        g = st.grad_hstar
        gh = float(g.dot(dq_h)) if g is not None else 0.0
        gs = float(g.dot(dq_s)) if g is not None and self_motion else 0.0
        dq, limited = self.limit(st.q, dq)
        return Motion(dq, dq_h, dq_s, gh, gs, limited)

    def weight_choice(self, st: DistanceState, t: int, sign: int) -> WeightChoice:
        """Algorithm 1's choice of w1 for behaviour (1) (sign +1) or (2) (sign -1) at this state (``choose_w1``).

        Args:
            st: the state at step t.
            t: the step.
            sign: +1 or -1.

        Returns:
            The weight choice.
        """
        z = self.task_solution(st, t)[2]
        return choose_w1(st.J, st.grad_h, st.grad_hstar, self.p.k, sign, self.p.w1_factor, self.p.weight_joint,
                         z=z)

    def gamma_h(self, st: DistanceState, t: int) -> float:
        """Gamma_h = grad H* . G1 x_dot at step t (eq. 8).

        Args:
            st: the state at step t.
            t: the step.

        Returns:
            Gamma_h; 0 without an obstacle in range (no grad H*).
        """
        if st.grad_hstar is None:
            return 0.0
        return float(st.grad_hstar.dot(self.task_solution(st, t)[1]))

    def _obstacle_priority(self, st: DistanceState, J, G1, xdot) -> np.ndarray:
        Jo = st.grad_hstar.reshape(1, -1)
        norm2 = float(st.grad_hstar @ st.grad_hstar)
        if norm2 < 1e-18:
            return G1 @ xdot
        Jo_pinv = Jo.T / norm2
        xo = self.p.obstacle_gain * max(0.0, self.p.h_threshold - st.hstar)
        Po = np.eye(J.shape[1]) - Jo_pinv @ Jo
        JP = J @ Po
        return (Jo_pinv[:, 0] * xo) + Po @ (np.linalg.pinv(JP, rcond=1e-8) @ (xdot - J @ Jo_pinv[:, 0] * xo))

    def limit(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, bool]:
        """Joint velocity limits by uniform scaling (keeps the direction), then joint position limits.

        Args:
            q: (n,) configuration.
            dq: (n,) the step wanted.

        Returns:
            (dq, limited): the step, and whether a limit changed it.
        """
        limited = False
        a = np.abs(dq)
        a *= self._inv_step_limit
        ratio = float(a[a.argmax()])  # = a.max(), NaN included (argmax stops at the first NaN), without the reduce
        if ratio > 1.0:
            dq = dq / ratio
            limited = True
        q_next = q + dq
        # the bounds test on plain floats (same comparisons, NaN never out of bounds): cheaper than 4 array ops
        qn = q_next.tolist()
        if any(map(operator.lt, qn, self.lower.tolist())) or any(map(operator.gt, qn, self.upper.tolist())):
            limited = True
            dq = np.clip(q_next, self.lower, self.upper) - q
        return dq, limited

    def step(self, st: DistanceState, t: int, w1: float | None = None,
             span: tuple[int, int | None] | None = None) -> StepOutcome:
        """One step of Algorithm 1 at step t from state ``st``: the one step shared by ``run``, the controller's
        loop and its decision worker, so all of them compute bit-identical trajectories.

        Args:
            st: the state at step t (``evaluate``); its cached task solution is reused.
            t: the step, 0 .. ``traj.steps`` - 1.
            w1: inside a self-motion period (Algorithm 1 lines 17-20), its weight: the step is task motion plus
                self motion Y(w1) grad H. None outside a period.
            span: with w1 and ``self_motion_blend: smooth``, the period's (first step, last step) that sets the
                blend gain (``blend_gain``; last None while a rollout has not found it). Ignored otherwise.

        Returns:
            ``done`` (t is past the task), ``decide`` (cts, line 3: H* < H_th and Gamma_h < 0, a decision by
            ``decide`` is needed before this step), or the step's ``q_next`` and motion, ``collision`` if the
            swept check (conservative advancement, collision_margin) finds contact on the way there, else
            ``move``.

        Raises:
            numpy.linalg.LinAlgError: J J^T is singular at ``st``.
            ValueError: ``smooth`` with w1 but without ``span``.
        """
        if t >= self.traj.steps:
            return StepOutcome("done")
        if w1 is not None:
            mo = self.motion(st, t, w1, self_motion=True, gain=self.gain(t, span))
            sm, gamma_h = True, mo.gamma_h
        elif self.p.method == "cts":
            gamma_h = self.gamma_h(st, t)
            if self.self_motion_wanted(st, gamma_h):
                return StepOutcome("decide", gamma_h=gamma_h)
            mo = self.motion(st, t, self_motion=False)
            sm = False
        else:
            sm = self.self_motion_wanted(st, 0.0)
            mo = self.motion(st, t, None, self_motion=sm)
            gamma_h = mo.gamma_h
        if not sm and w1 is None and self.holding and self.p.hold_avoidance:
            mo = return_motion(self, st, t) or mo
        q_next = st.q + mo.dq
        hit, _, h_contact = self.swept(st, q_next, t)
        return StepOutcome("collision" if hit else "move", q_next, mo, gamma_h, sm, h_contact)

    def swept(self, st: DistanceState, q_next: np.ndarray, t: int) -> tuple[bool, float, float]:
        """The swept test of step t from ``st`` to q_next, against the obstacles still or moving along
        ``obstacle_path`` (``moving.swept_collision_moving``: the field is left at path(t + 1)).

        Args:
            st: the state at step t.
            q_next: the configuration after the step.
            t: the step.

        Returns:
            (collision, s, H* at s), as ``DistanceField.swept_collision``.
        """
        if st.light:  # H* >= st.hstar (a bound, ``advance``): certified in one step, or H* computed as a full state's
            # the full test's first answer with any H* >= the bound: clear of the margin (by more than its 1e-6
            # contact tolerance) and the whole segment within the clearance
            if st.hstar - self.field.margin > max(float(self.robot.reach.dot(np.abs(q_next - st.q))), 1e-6):
                return False, 1.0, st.hstar
            return self.field.swept_collision(st.q, q_next, self.field.evaluated_hstar(st.q))
        if self.obstacle_path is None:
            return self.field.swept_collision(st.q, q_next, st.hstar)
        return swept_collision_moving(self.field, st.q, q_next, self.obstacle_path(t), self.obstacle_path(t + 1))

    def gain(self, t: int, span: tuple[int, int | None] | None) -> float:
        """The self-motion gain at step t of the period ``span`` (1.0 with ``self_motion_blend: none``).

        Args:
            t: the step.
            span: the period's (first step, last step or None).

        Returns:
            The gain (``blend.blend_gain``).

        Raises:
            ValueError: ``smooth`` without a span: the gain is the period's, never a guess.
        """
        if self.p.self_motion_blend == "none" or self.p.method != "cts":
            return 1.0
        if span is None:
            raise ValueError("self_motion_blend 'smooth': a self-motion step needs its period's span")
        return blend_gain(t, span[0], self.p.blend_window, self.traj.steps, span[1])

    def stop_wanted(self, st: DistanceState, u: int) -> str:
        """Algorithm 2's end of a self motion at the state of step u (after the rollout's step u - 1).

        Args:
            st: the state.
            u: its step.

        Returns:
            'gamma_h>=0' or 'hstar>=h_th' (``smooth`` widens both by its hysteresis, ``blend``), '' to go on.
        """
        if self.holding:  # x_dot = 0: Gamma_h ~ 0 says nothing, the clearance ends it (``hold``)
            smooth = self.p.self_motion_blend == "smooth" and self.p.method == "cts"
            return "hstar>=h_th" if st.hstar >= self.p.h_threshold * (
                1 + (self.p.blend_h_hysteresis if smooth else 0.0)) else ""
        if self.p.self_motion_blend == "none":
            if self.gamma_h(st, u) >= 0:
                return "gamma_h>=0"
            if self.p.self_motion_stop == "threshold" and st.hstar >= self.p.h_threshold:
                return "hstar>=h_th"
            return ""
        g = st.grad_hstar
        gh = self.gamma_h(st, u)
        if g is None or gamma_off(gh, float(np.linalg.norm(g)), float(np.linalg.norm(self.task_solution(st, u)[1])),
                                  self.p.blend_gamma_hysteresis):
            return "gamma_h>=0"
        if self.p.self_motion_stop == "threshold" and \
                self.lead_hstar(st, gh) >= self.p.h_threshold * (1 + self.p.blend_h_hysteresis):
            return "hstar>=h_th"
        return ""

    def self_motion_wanted(self, st: DistanceState, gamma_h: float) -> bool:
        """Algorithm 1, line 3 (and the baselines' switches): H* < H_th and Gamma_h < 0 for cts.

        Args:
            st: the state.
            gamma_h: Gamma_h at it (ignored by the baselines).

        Returns:
            True if self motion is wanted at this state.
        """
        m = self.p.method
        if self.holding and not (self.p.hold_avoidance and np.isfinite(st.hstar)):
            return False  # a holding arm moves out of the way only with hold_avoidance (``hold``)
        if self.holding and m == "cts":
            return st.hstar < self.p.h_threshold
        if m == "gradient_projection":
            return True
        if m in ("gradient_projection_threshold", "obstacle_priority") or self.p.self_motion_blend == "none":
            below = st.hstar < self.p.h_threshold
        else:  # smooth: the ramp starts early, when H* predicted blend_lead of a window ahead is below H_th
            below = self.lead_hstar(st, gamma_h) < self.p.h_threshold
        if m in ("gradient_projection_threshold", "obstacle_priority"):
            return below
        return below and gamma_h < 0

    def lead_hstar(self, st: DistanceState, gamma_h: float) -> float:
        """smooth: H* predicted ``blend_lead`` (W - 1) steps ahead at the task motion's rate Gamma_h (if it
        approaches), so that the ramp is under way when the paper's switch would come (0.5: centred on it).

        Args:
            st: the state.
            gamma_h: Gamma_h at it.

        Returns:
            H* + blend_lead (W - 1) min(Gamma_h, 0).
        """
        return st.hstar + self.p.blend_lead * (self.p.blend_window - 1) * min(gamma_h, 0.0)

    # --- Algorithm 2 -----------------------------------------------------------------------------------
    def rollout(self, q: np.ndarray, t: int, w1: float, st: DistanceState | None = None,
                max_steps: int | None = None, start: int | None = None) -> Rollout:
        """GenerateSelfMotion (Algorithm 2): roll out q_dot_h + q_dot_s(w1) from step t.

        Up to Delta (``lookahead_steps``) steps, each checked for swept collision, until Gamma_h >= 0 (or H* >= H_th
        with self_motion_stop='threshold') or the task ends. With ``self_motion_blend: smooth`` the self motion is
        blended (``blend``): the stop tests are widened by the hysteresis, and once one holds the rollout goes on
        through the ramp out; its steps t .. t + tau - 1 are the period, whose span (start, t + tau - 1) gives
        ``step`` the same gains.

        Args:
            q: the configuration at step t.
            t: the step.
            w1: the weight.
            st: the state at q, if the caller has it.
            max_steps: the look-ahead in place of Delta.
            start: smooth: the first step of the period this rollout continues (a recheck of a running period
                keeps its ramp: then the executed span is (start, t + tau - 1)); None: a new period at t.

        Returns:
            collisionFlag, tau and the rolled-out states.
        """
        st = self.evaluate(q) if st is None else st
        limit = self.p.lookahead_steps if max_steps is None else max_steps
        out = Rollout(False, [], [], [], "delta")
        smooth = self.p.self_motion_blend == "smooth" and self.p.method == "cts"
        end: int | None = None  # smooth: the period's last step, once a stop condition has held
        first = t if start is None else start
        u = t
        interrupt = self.interrupt
        while out.tau < limit or end is not None:
            if interrupt is not None:
                interrupt()
            if u >= self.traj.steps or (end is not None and u > end):
                out.reason = out.reason if end is not None else "end"
                break
            step = self.step(st, u, w1, (first, end))
            if step.kind == "collision":
                out.collision, out.reason = True, "collision"
                break
            st = self.evaluate(step.q_next)
            out.q.append(step.q_next)
            out.states.append(st)
            out.motions.append(step.motion)
            u += 1
            if end is not None:  # ramping out: no stop test until the gain is back at 0
                continue
            stop = self.stop_wanted(st, u) or ("delta" if out.tau >= limit else "")
            if stop:
                out.reason = stop
                if not smooth:
                    break
                end = ramp_out_end(u - 1, first, self.p.blend_window, self.traj.steps)
        return out

    # --- Algorithm 1, lines 4-16 -----------------------------------------------------------------------
    def behaviour(self, q: np.ndarray, t: int, st: DistanceState, behavior: int) -> Outcome:
        """One behaviour of Algorithm 1 at step t: its weight choice, its rollout and, with
        ``lookahead='trajectory'``, whether the greedy strategy finishes the task from the rollout's end.

        Args:
            q: the configuration at step t.
            t: the step.
            st: the state at q.
            behavior: 1 (sign +1) or 2 (sign -1).

        Returns:
            (choice, rollout or None when no weight fits, collided, clear): ``clear`` is the trajectory
            look-ahead's verdict (True with the paper's look-ahead; False when there is no collision-free rollout).
        """
        if behavior == 1 and self._memo:
            hit = self._memo.get((t, np.asarray(q, dtype=float).tobytes()))
            if hit is not None and self._memo_world == self._world():
                self.memo_hits += 1
                return hit
        choice = self.weight_choice(st, t, +1 if behavior == 1 else -1)
        if not choice.ok:  # no positive weight gives the requested sign: not a collision
            out: Outcome = (choice, None, False, False)
        else:
            ro = self.rollout(q, t, choice.w1, st)
            if ro.collision:
                out = (choice, ro, True, False)
            else:
                out = (choice, ro, False, self.p.lookahead != "trajectory" or self._tail_clear(ro, t))
        if self._record is not None:
            self._record.append((t, np.asarray(q, dtype=float).tobytes(), out))
        return out

    def _world(self) -> tuple:
        """What a memoized outcome depends on besides (t, q): obstacles, knobs, task, step limits."""
        return (tuple(o.position.tobytes() + o.rotation.tobytes() for o in self.field.obstacles),
                tuple(sorted(self.p.__dict__.items())), id(self.traj), self.step_limit.tobytes())

    def memo_accepts(self, q: np.ndarray, t: int) -> bool:
        """Whether behaviour (1) at (t, q) is known to be accepted (memoized, collision-free and clear): ``decide``
        then needs no behaviour (2).

        Args:
            q: the configuration at step t.
            t: the step.

        Returns:
            True if so.
        """
        hit = self._memo.get((t, np.asarray(q, dtype=float).tobytes())) if self._memo else None
        return hit is not None and hit[1] is not None and not hit[2] and hit[3] and self._memo_world == self._world()

    def decide(self, q: np.ndarray, t: int, st: DistanceState | None = None,
               outcome: Callable[[int], Outcome] | None = None) -> Decision:
        """Algorithm 1, lines 4-16: behaviour (1), and behaviour (2) if (1)'s rollout collides.

        Extension ``lookahead='trajectory'`` (note 9: a rollout can pass and still lead into a dead end): a
        collision-free rollout is accepted only if, from where it ends, the greedy strategy (behaviour (1) only,
        paper look-ahead) also finishes the task without collision or "no solution". If neither behaviour passes
        that deeper test, the first collision-free one by the paper's test is taken, as the paper would.

        Args:
            q: the configuration at step t.
            t: the step.
            st: the state at q, if the caller has it.
            outcome: ``outcome(behavior)`` in place of ``behaviour(q, t, st, behavior)``, asked only for the
                behaviours the rule needs, in order (the decision worker's parallel behaviour (2), computed
                elsewhere while (1) runs here).

        Returns:
            The decision; behaviour 0 (``no_solution``) if neither behaviour gives a collision-free rollout.
        """
        st = self.evaluate(q) if st is None else st
        dec = Decision(0, None, None)
        fallback: Decision | None = None
        for behavior in (1, 2):
            if behavior not in self.behaviors:
                continue
            choice, ro, collided, clear = (outcome or (lambda b: self.behaviour(q, t, st, b)))(behavior)
            dec.tried.append((behavior, choice, collided))
            if ro is None or collided:
                continue
            if not clear:
                fallback = fallback or Decision(behavior, choice, ro, list(dec.tried))
                continue
            dec.behavior, dec.choice, dec.rollout = behavior, choice, ro
            return dec
        if fallback is not None:
            fallback.tried = dec.tried
            return fallback
        return dec

    def _tail_clear(self, ro: Rollout, t: int) -> bool:
        nested = Planner(self.robot, self.field, CTSParams(**{**self.p.__dict__, "lookahead": "paper"}), self.traj)
        nested.behaviors = (1,)
        nested.obstacle_path, nested.hold_posture = self.obstacle_path, self.hold_posture
        nested.light_far = self.light_tail  # only whether the task finishes is used: far steps may go light
        nested.interrupt = self.interrupt
        # memoize its decisions' behaviour (1) when they are the ones this planner would compute (same obstacles,
        # standing still, same step limits; a hold has no trajectory look-ahead)
        memo = self.memoize and self.obstacle_path is None and not self.holding and \
            np.array_equal(nested.step_limit, self.step_limit)
        nested._record = [] if memo else None
        res = run(nested, ro.q[-1], t0=t + ro.tau, st0=ro.states[-1], track_error=False)
        clear = not (res.collision or res.no_solution or res.singular)
        if nested._record:
            world = self._world()
            if world != self._memo_world:
                self._memo, self._memo_world = {}, world
            else:  # a decision is never asked again for an earlier step of the same world
                self._memo = {k: v for k, v in self._memo.items() if k[0] >= t}
            for u, qb, (choice, ro_u, collided, _) in nested._record:
                # a nested decision's rollout that is collision-free was followed by the rest of this run: its
                # trajectory look-ahead verdict is this run's
                self._memo[(u, qb)] = (choice, ro_u, collided, clear if ro_u is not None and not collided else False)
        return clear
