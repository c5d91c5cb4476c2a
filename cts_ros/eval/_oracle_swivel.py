"""The WAM's self-motion manifold by its swivel angle: for a tip pose and a swivel angle, the configuration.

The WAM is shoulder-elbow-wrist: joints 1-3 meet at the shoulder point s, joints 5-7 at the wrist centre w, which
the tip pose fixes. With the pose held, the one remaining freedom (redundancy 1) turns the elbow (joint 4's origin
e) about the line s-w: the swivel angle phi = atan2(r . b2, r . b1), r = e - s, with (b1, b2) an orthonormal pair
perpendicular to u = (w - s)/|w - s|, b1 the projection of a fixed world direction. ``SwivelIK.solve`` finds
the configuration with a given pose and swivel by Newton's method on the square 7 x 7 system (6 pose rows, the
task Jacobian; 1 swivel row, from joint 4's Jacobian), from a nearby configuration: the neighbouring grid sample,
so successive solves stay on the start's branch of the manifold. Joint limits are not imposed here (a
configuration beyond them stays a valid sample of the manifold; the oracle marks it unusable).

The oracle samples the manifold with ``SelfMotionCurves`` instead (traced in joint space, see there) and uses the
swivel angle only to report its path's: near the wrist singularity a swivel grid is too coarse in joints 5 and 7.
"""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin

from ..core.model import Robot
from ..errors import ScenarioError

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
SHOULDER_JOINT, ELBOW_JOINT, WRIST_JOINT = 1, 4, 6  # pinocchio joint ids (1-based): the points s, e, w


def not_applicable(robot: Robot) -> str:
    """Why the swivel parametrisation does not fit this robot ('' if it does).

    Args:
        robot: the robot.

    Returns:
        The reason, or ''.
    """
    if robot.task != "pose" or robot.n != 7:
        return (f"the oracle is for redundancy 1 with a swivel angle: a 7-joint arm with a pose task (the WAM); "
                f"this is {robot.name} ({robot.n} joints, task '{robot.task}', redundancy {robot.n - robot.m})")
    if robot.name != "wam7":
        return f"the oracle's swivel parametrisation is written for the bundled WAM (wam7), not {robot.name}"
    if robot.model.frames[robot.tip_id].parentJoint != robot.n:
        return "the oracle needs a tip frame on the last link (the wrist centre is then fixed by the tip pose)"
    return ""


class SwivelIK:
    """Pose + swivel -> configuration for one scenario's task line.

    Args:
        robot: the WAM.
        poses: the tip poses the solves will be asked for (they choose a fixed reference direction for b1 that
            stays away from the shoulder-wrist line on all of them).

    Raises:
        ScenarioError: the robot is not one this applies to.
    """

    def __init__(self, robot: Robot, poses: list[pin.SE3]) -> None:
        why = not_applicable(robot)
        if why:
            raise ScenarioError(why)
        self.robot = robot
        model, data = robot.model, robot.data
        q = pin.neutral(model)
        pin.framesForwardKinematics(model, data, q)
        self.shoulder = data.oMi[SHOULDER_JOINT].translation.copy()
        # the wrist centre in the tip frame: constant, joints 6 and 7 turn about axes through it
        self.w_in_tip = (data.oMf[robot.tip_id].inverse() * data.oMi[WRIST_JOINT]).translation.copy()
        axes = [self._axis(p) for p in poses]
        cands = np.eye(3)
        worst = [max(abs(float(a @ c)) for a in axes) for c in cands]
        self.ref = cands[int(np.argmin(worst))]  # the world axis least aligned with u over the task

    def _axis(self, pose: pin.SE3) -> np.ndarray:
        u = pose.act(self.w_in_tip) - self.shoulder
        return u / math.sqrt(u @ u)

    def frame(self, pose: pin.SE3) -> tuple[np.ndarray, np.ndarray]:
        """(b1, b2): the swivel's reference pair for this pose.

        Args:
            pose: the tip pose.

        Returns:
            Two orthonormal (3,) vectors perpendicular to the shoulder-wrist line.
        """
        u = self._axis(pose)
        b1 = self.ref - (self.ref @ u) * u
        b1 /= math.sqrt(b1 @ b1)
        # u x b1 written out: np.cross costs more than the rest of this function
        b2 = np.array([u[1] * b1[2] - u[2] * b1[1], u[2] * b1[0] - u[0] * b1[2], u[0] * b1[1] - u[1] * b1[0]])
        return b1, b2

    def swivel(self, q: np.ndarray, pose: pin.SE3) -> float:
        """The swivel angle of q, in the frame of ``pose`` (the pose q should have).

        Args:
            q: (n,) configuration.
            pose: the tip pose.

        Returns:
            phi (rad), in (-pi, pi].
        """
        r = self.robot
        pin.forwardKinematics(r.model, r.data, q)
        b1, b2 = self.frame(pose)
        v = r.data.oMi[ELBOW_JOINT].translation - self.shoulder
        return float(np.arctan2(v @ b2, v @ b1))

    def solve(self, pose: pin.SE3, phi: float, seed: np.ndarray, iters: int = 30, tol: float = 1e-12,
              basis: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray | None:
        """Newton's method for the configuration with tip pose ``pose`` and swivel ``phi``, from ``seed``.

        Args:
            pose: the tip pose.
            phi: the swivel angle (rad; any real, compared modulo 2 pi).
            seed: the configuration to start from (a neighbouring sample).
            iters: the most Newton steps.
            tol: converged once the squared pose error plus the squared swivel error is below this.
            basis: ``frame(pose)``, if the caller has it (many solves share a pose).

        Returns:
            The configuration, or None if Newton did not converge (or left the seed's neighbourhood by more than
            a radian in a joint, a sign of a jump to another branch).
        """
        r = self.robot
        model, data = r.model, r.data
        b1, b2 = self.frame(pose) if basis is None else basis
        p_d, R_d = pose.translation, pose.rotation
        q = np.array(seed, dtype=float)
        A = np.empty((7, 7))
        res = np.empty(7)
        for _ in range(iters):
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacement(model, data, r.tip_id)
            tip = data.oMf[r.tip_id]  # the pose error as task_error('pose', ...) has it, without its allocations
            res[:3] = p_d - tip.translation
            res[3:6] = pin.log3(R_d @ tip.rotation.T)
            v = data.oMi[ELBOW_JOINT].translation - self.shoulder
            x, y = float(v @ b1), float(v @ b2)
            d = phi - np.arctan2(y, x)
            res[6] = (d + np.pi) % (2 * np.pi) - np.pi
            if float(res @ res) < tol:
                return q
            A[:6] = pin.getFrameJacobian(model, data, r.tip_id, _LWA)
            Je = pin.getJointJacobian(model, data, ELBOW_JOINT, _LWA)[:3]
            A[6] = ((x * b2 - y * b1) @ Je) / (x * x + y * y)
            try:
                dq = np.linalg.solve(A, res)
            except np.linalg.LinAlgError:
                return None
            step = float(np.abs(dq).max())
            if step > 0.5:  # damp large steps: stay near the seed's branch
                dq *= 0.5 / step
            q = q + dq
            if np.abs(q - seed).max() > 1.0:
                return None
        return None


class SelfMotionCurves:
    """The self-motion curves of the WAM's task poses, traced in joint space (not by the swivel angle).

    The set of configurations with a given tip pose is, for redundancy 1, a union of closed curves in joint
    space. Near the wrist singularity (joint 6 near 0) the swivel angle is a poor parameter of them: joints 5 and
    7 turn by up to pi while the swivel changes by a fraction of a degree, so a swivel grid misses the
    configurations there and its Newton solves jump between the wrist's two branches. ``trace`` instead walks a
    curve by its own tangent (the Jacobian's null space) in steps of at most ``spacing`` in every joint, so
    neighbouring samples are always close in joint space, whatever the swivel does.

    Args:
        robot: the WAM.

    Raises:
        ScenarioError: the robot is not one this applies to.
    """

    def __init__(self, robot: Robot) -> None:
        why = not_applicable(robot)
        if why:
            raise ScenarioError(why)
        self.robot = robot
        self._e = np.empty(6)

    def _error_jacobian(self, pose: pin.SE3, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The pose error (as SwivelIK.solve has it) and the tip's 6 x n Jacobian at q."""
        r = self.robot
        model, data = r.model, r.data
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, r.tip_id)
        tip = data.oMf[r.tip_id]
        e = self._e
        e[:3] = pose.translation - tip.translation
        e[3:] = pin.log3(pose.rotation @ tip.rotation.T)
        return e, pin.getFrameJacobian(model, data, r.tip_id, _LWA)

    def project(self, pose: pin.SE3, q: np.ndarray, target: np.ndarray | None = None, iters: int = 20,
                tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray] | tuple[None, None]:
        """A configuration with tip pose ``pose`` near q: minimum-norm Gauss-Newton steps from q.

        Args:
            pose: the tip pose.
            q: the start (near the curve).
            target: if given, the first step also moves along the curve towards it (its null-space part), so
                the result is near the point of the curve closest to ``target``.
            iters: the most steps.
            tol: converged once the squared pose error is below this.

        Returns:
            (configuration, the tip Jacobian there), or (None, None) if it did not converge or moved a joint
            by more than a radian (another branch).
        """
        q0 = np.asarray(q, dtype=float)
        q = q0.copy()
        for it in range(iters):
            e, J = self._error_jacobian(pose, q)
            if float(e @ e) < tol:
                return q, J
            try:
                y = np.linalg.solve(J @ J.T, e)
                dq = J.T @ y
                if target is not None and it == 0:
                    d = target - q
                    dq += d - J.T @ np.linalg.solve(J @ J.T, J @ d)
            except np.linalg.LinAlgError:
                return None, None
            step = float(np.abs(dq).max())
            if step > 0.5:
                dq *= 0.5 / step
            q += dq
            if np.abs(q - q0).max() > 1.0:
                return None, None
        return None, None

    def trace(self, pose: pin.SE3, q_start: np.ndarray, spacing: float, max_samples: int = 4000,
              ) -> tuple[list[np.ndarray], bool]:
        """Samples of the curve through q_start (which has the pose), both ways from it, at most ``spacing``
        apart in every joint, until the curve closes or leaves the joint limits (the first sample beyond them
        is kept, so the caller sees where the arc ends).

        Args:
            pose: the tip pose.
            q_start: a configuration with that pose.
            spacing: the largest joint change between neighbouring samples (rad).
            max_samples: a bound on the samples of one trace.

        Returns:
            (samples, q_start first; stalled: the walk stopped at a point it could not pass, a singular point
            of the curve, rather than at a limit or the closure).
        """
        r = self.robot
        lo, hi = r.lower, r.upper
        out = [np.array(q_start, dtype=float)]
        _, J = self._error_jacobian(pose, out[0])
        n0 = np.linalg.svd(J)[2][-1]
        stalled = False
        closed = False
        for sgn in (1.0, -1.0):
            if closed:
                break
            q, n_prev, step, count = out[0], sgn * n0, spacing, 0
            while len(out) < max_samples:
                n = n_prev if count == 0 else np.linalg.svd(J)[2][-1]
                if n @ n_prev < 0:
                    n = -n
                qn, Jn = self.project(pose, q + step * n / np.abs(n).max())
                if qn is None or np.abs(qn - q).max() > 1.5 * spacing:
                    step *= 0.5
                    if step < spacing / 64:
                        stalled = True
                        break
                    continue
                out.append(qn)
                q, J, n_prev, count = qn, Jn, n, count + 1
                step = min(2.0 * step, spacing)
                if np.any(q < lo) or np.any(q > hi):
                    break
                if count > 2 and np.abs(q - out[0]).max() < 0.75 * spacing:
                    closed = True
                    break
            _, J = self._error_jacobian(pose, out[0])
        return out, stalled
