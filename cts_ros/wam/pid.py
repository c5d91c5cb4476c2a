"""libbarrett's joint-position PID (§8.5 of the WAM CAN fact sheet) behind a rate-limited reference. No ROS.

The arithmetic is per joint in Python floats: for 7 elements that is cheaper than numpy calls. Every clamp is
written ``lo if x < lo else x`` then ``hi if x > hi else x``, which is np.minimum(np.maximum(x, lo), hi), NaN
included.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from . import arm
from .config import DriverConfig, joint_array

# the PID takes a late tick's measured period as its time step, up to this many periods (the reference moves by
# velocity limit × that step); on simulated time a tick is always exactly one period
MAX_LATE_PERIODS = 3.0


class JointPid:
    """The PID of all 7 joints with its state: the reference, the integral and the last error.

    The reference ``ref`` moves towards the commanded target no faster than ``velocity_limits``; the PID tracks
    the reference, and the PID output plus gravity is clamped to ``torque_limits``.

    Args:
        cfg: the gains and limits (``kp``, ``ki``, ``kd``, ``integrator_limit``, ``control_signal_limit``,
            ``torque_limits``, ``velocity_limits``), read once here, and ``period``, read on every step.
    """

    def __init__(self, cfg: DriverConfig) -> None:
        self.cfg = cfg
        lim = {k: joint_array(getattr(cfg, k)).tolist() for k in (
            "velocity_limits", "ki", "kp", "kd", "integrator_limit", "control_signal_limit", "torque_limits")}
        neg = {k: (-joint_array(getattr(cfg, k))).tolist()
               for k in ("integrator_limit", "control_signal_limit", "torque_limits")}
        # per joint: (velocity limit, ki, kp, kd, -/+ integrator limit, -/+ control signal limit, -/+ torque limit)
        self._joint_gains = tuple(zip(
            lim["velocity_limits"], lim["ki"], lim["kp"], lim["kd"], neg["integrator_limit"], lim["integrator_limit"],
            neg["control_signal_limit"], lim["control_signal_limit"], neg["torque_limits"], lim["torque_limits"]))
        self.reset()

    def reset(self) -> None:
        """Forget everything: no reference, zero integral and error, no previous step."""
        self.ref: Optional[np.ndarray] = None
        self.integral = np.zeros(arm.DOF)
        self.e_prev = np.zeros(arm.DOF)
        self._prev_now: Optional[float] = None
        self.ref_dt: Optional[float] = None

    def time_step(self, now: float) -> float:
        """The step ``Ts`` of the PID at time ``now``, and ``now`` remembered for the next one.

        libbarrett uses the nominal period; the measured one (bounded to 0.5 ... MAX_LATE_PERIODS periods) keeps
        the D term right when a tick is late.

        Args:
            now: this step's time [s].

        Returns:
            Ts [s].
        """
        period = self.cfg.period
        ts = period
        self.ref_dt = period
        if self._prev_now is not None:
            elapsed = now - self._prev_now
            # min(late, max(lo, elapsed)), written out (every tick): max(a, b) is b only if b > a, min(a, b) is b
            # only if b < a
            late = MAX_LATE_PERIODS * period
            lo = 0.5 * period
            ts = elapsed if elapsed > lo else lo
            ts = ts if ts < late else late
            # the reference's step: the time that really passed (an early tick after a late one moves it less),
            # so that it never moves faster than velocity_limits
            dt = elapsed if elapsed > 0.0 else 0.0
            self.ref_dt = dt if dt < late else late
        self._prev_now = now
        return ts

    def follow(self, q: np.ndarray) -> None:
        """Track the arm instead of controlling it (pucks idle): the reference is ``q``, integral and error 0.

        Args:
            q: the measured joint positions [rad].
        """
        self.ref = q.copy()
        self.integral[:] = 0.0
        self.e_prev[:] = 0.0

    def hold(self, q: np.ndarray) -> None:
        """Put the reference at ``q`` (the integral is kept).

        Args:
            q: the joint positions [rad] to hold.
        """
        self.ref = q.copy()

    def torques(self, q: Sequence[float], target: Sequence[float], gravity: Sequence[float], ts: float,
                ref_dt: Optional[float] = None) -> tuple:
        """One step: move the reference towards ``target``, then PID (§8.5) plus gravity, clamped.

        libbarrett's PID: integral += ki·Ts·e(k-1), clamped; u = kp·e + integral + kd·(e - e(k-1))/Ts, clamped to
        the control signal limit; then + gravity, clamped to the torque limit.

        Args:
            q: the measured joint positions [rad], 7 floats.
            target: the commanded joint positions [rad], 7 floats.
            gravity: the gravity torque [N·m] to add, 7 floats (zeros without gravity compensation).
            ts: the time step from :meth:`time_step` [s].
            ref_dt: how far in time the reference moves on [s] (:attr:`ref_dt` after :meth:`time_step`: the elapsed
                time, bounded to MAX_LATE_PERIODS periods); None: ``ts``.

        Returns:
            The 7 joint torques [N·m] (non-finite values pass through; the puck conversion refuses them).
        """
        rows = []
        dt_ref = ts if ref_dt is None else ref_dt
        for qj, r0, tg, i0, ep, g, (vl, ki, kp, kd, nil, il, ncsl, csl, ntl, tl) in zip(
                q, self.ref.tolist(), target, self.integral.tolist(), self.e_prev.tolist(), gravity,
                self._joint_gains):
            # the reference moves to the target no faster than the velocity limits
            step = vl * dt_ref
            d = tg - r0
            d = -step if d < -step else d
            r = r0 + (step if d > step else d)
            e = r - qj
            i = i0 + ki * ts * ep
            i = nil if i < nil else i
            i = il if i > il else i
            u = kp * e + i + kd * (e - ep) / ts
            u = ncsl if u < ncsl else u
            u = (csl if u > csl else u) + g      # + gravity (0.0 without gravity compensation)
            u = ntl if u < ntl else u
            rows.append((r, i, e, tl if u > tl else u))
        ref, integral, err, tau = zip(*rows)
        self.ref, self.integral, self.e_prev = np.array(ref), np.array(integral), np.array(err)
        return tau
