"""The WAM driver's commands: joint position targets, checked before use, and the latched hold. No ROS.

:class:`Commands` is the part of :class:`~cts_ros.wam.driver.WamDriver` that the node's subscription and services
call, from another thread than the control loop: it takes the driver's lock.
"""
from __future__ import annotations

from typing import Optional, Sequence

import numpy as np

from . import arm


class Commands:
    """Commands to :class:`~cts_ros.wam.driver.WamDriver` (a mixin: it uses the driver's ``cfg``, ``lock``,
    ``target``, ``q``, ``pid`` and state flags)."""

    def set_command(self, positions: Sequence[float], now: Optional[float] = None) -> tuple[bool, str]:
        """Accept a 7-joint position target, or say why not (the driver then keeps its current target).

        Refused: with ``listen_only``, anything not 7 finite numbers, a joint moving further outside its limits, a
        faulted, held, idle or stopped driver, or a jump of more than ``max_joint_step`` from the current target.

        Args:
            positions: the 7 joint positions [rad].
            now: the command's time on the driver's clock; None: now.

        Returns:
            ``(True, "ok")``, or ``(False, why)``; a refusal is counted in ``rejected`` / ``last_reject``.
        """
        now = self.clock() if now is None else now
        cfg = self.cfg
        if cfg.listen_only:
            return self._reject("listen_only: the driver sends no torque, commands are ignored")
        try:
            cmd = np.asarray(positions, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return self._reject("not a list of numbers")
        if cmd.size != arm.DOF:
            return self._reject(f"expected 7 positions, got {cmd.size}")
        if not np.all(np.isfinite(cmd)):
            return self._reject("NaN or infinite position")
        lo, hi = self._c["joint_lower"], self._c["joint_upper"]
        with self.lock:
            if self.target is None or not self.running:
                return self._reject("driver not running")
            # outside the limits only on the way in: an arm resting past a limit (the WAM home pose's J4 3.13 >
            # 3.1) is brought inside by commands no further out than the current target
            tgt = self.target
            bad = np.nonzero(((cmd < lo) & ~((cmd >= tgt) & (tgt < lo)))
                             | ((cmd > hi) & ~((cmd <= tgt) & (tgt > hi))))[0]
            if bad.size:
                j = int(bad[0])
                return self._reject(f"joint {j + 1} command {cmd[j]:.3f} outside [{lo[j]:.2f}, {hi[j]:.2f}]")
            if self.fault is not None:
                return self._reject(f"driver faulted: {self.fault}")
            if self.held:
                self.ignored_while_held += 1
                return self._reject("holding: command ignored (~/release to resume)")
            if not self.active:
                return self._reject("arm not active: Shift+Activate on the pendant first")
            step = np.abs(cmd - self.target)
            if np.max(step) > cfg.max_joint_step:
                j = int(np.argmax(step))
                return self._reject(f"joint {j + 1} jumps {step[j]:.3f} rad > max_joint_step {cfg.max_joint_step}")
            self.target = cmd
            self.last_cmd_time = now
            self.watchdog_tripped = False
        return True, "ok"

    def _reject(self, why: str) -> tuple[bool, str]:
        self.rejected += 1
        self.last_reject = why
        return False, why

    def hold(self) -> str:
        """Hold the current measured position (service ~/hold), latched: every joint command is refused
        ("holding: command ignored") until :meth:`release`, or stop()/start() (lifecycle deactivate/activate).

        Returns:
            What was done, one line (the service's message).
        """
        with self.lock:
            if not self.running:
                return "not running"
            self.target = self.q.copy()
            self.pid.hold(self.q)
            self.last_cmd_time = None
            self.held = True
            return f"holding at {np.round(self.q, 4).tolist()} (joint commands ignored until ~/release)"

    def release(self) -> tuple[bool, str]:
        """End a latched hold (service ~/release). The target stays where the hold put it, so the next command
        must still pass the max_joint_step check against it.

        Returns:
            ``(success, message)`` for the service's response.
        """
        with self.lock:
            if not self.running:
                return False, "not running"
            if not self.held:
                return True, "not holding"
            self.held = False
            return True, (f"released: commands accepted again within max_joint_step {self.cfg.max_joint_step} "
                          f"of the held target {np.round(self.target, 4).tolist()}")
