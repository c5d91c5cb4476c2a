"""The WAM driver's parameters: :class:`DriverConfig` and its validation. No ROS, no bus.

§ numbers refer to the Barrett WAM CAN fact sheet (barrett-wam-can.md, see README); "LB" is libbarrett.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np

from ..errors import ConfigError
from . import arm
from . import protocol as pr


def joint_array(x, n: int = arm.DOF) -> np.ndarray:
    """One float per joint from a scalar (the same on every joint) or a sequence.

    Args:
        x: a number or ``n`` numbers.
        n: the number of joints.

    Returns:
        A float array of shape ``(n,)``.

    Raises:
        ValueError: ``x`` has neither 1 nor ``n`` values.
    """
    a = np.asarray(x, dtype=float).reshape(-1)
    if a.size == 1:
        a = np.full(n, float(a[0]))
    if a.size != n:
        raise ValueError(f"expected {n} values, got {a.size}")
    return a


@dataclass
class DriverConfig:
    """Everything :class:`~cts_ros.wam.driver.WamDriver` is configured with; per-joint values are 7 numbers.

    The defaults are libbarrett's where it has one (§8.4 rate, §8.5 PID gains, §3.2 start-up timing).
    """

    rate_hz: float = arm.DEFAULT_RATE_HZ
    kp: Sequence[float] = tuple(arm.KP)
    ki: Sequence[float] = tuple(arm.KI)
    kd: Sequence[float] = tuple(arm.KD)
    control_signal_limit: Sequence[float] = tuple(arm.CONTROL_SIGNAL_LIMIT)
    integrator_limit: Sequence[float] = (5.0, 5.0, 5.0, 5.0, 1.0, 1.0, 1.0)
    # total joint torque (PID + gravity) limit. ➗ libbarrett's control_signal_limit plus the largest gravity
    # torque of the wam7w model over the joint box, rounded up.
    torque_limits: Sequence[float] = (25.0, 50.0, 22.0, 21.0, 6.0, 6.0, 5.0)
    # rad/s: the reference never moves faster. Chosen (not from a source) to keep the elbow and wrist under the
    # safety module's default VL2 of 1 m/s (§7.1) in most poses.
    velocity_limits: Sequence[float] = (0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0)
    velocity_fault_factor: float = 2.0      # measured speed above factor × limit is a fault
    joint_lower: Sequence[float] = tuple(arm.JOINT_LOWER)
    joint_upper: Sequence[float] = tuple(arm.JOINT_UPPER)
    command_timeout: float = 0.3            # as Barrett's wam_node
    max_joint_step: float = 0.25            # rad, |command - current target|
    gravity_compensation: bool = True
    listen_only: bool = False
    n56: float = arm.N56_LIBBARRETT
    velocity_filter_omega: float = arm.VELOCITY_FILTER_OMEGA    # rad/s (LB wam7w.conf)
    puck_ids: Sequence[int] = tuple(range(1, 8))
    safety_id: int = pr.SAFETY_ID
    position_group: int = pr.GROUP_WAM
    lower_group: int = pr.GROUP_LOWER_WAM
    upper_group: int = pr.GROUP_UPPER_WAM
    fix_groups: bool = False                # rewrite GRPB/GRPC/PIDX instead of refusing (§1.4 advice)
    reply_deadline: float = 0.5             # fraction of the period to wait for position replies
    max_missed_ticks: int = 5
    status_poll_ticks: int = 25             # alternately safety MODE and puck 1 MODE
    reply_timeout: float = 0.05
    retries: int = 3
    wake_spacing: float = 0.010             # §3.2 step 4
    wake_wait: float = 1.0
    safety_spacing: float = 0.011           # ≥ 10 ms between configuration messages to ID 10
    define_home_if_unzeroed: bool = False   # §3.2 step 8: only with the arm in its home pose
    home: Sequence[float] = tuple(arm.HOME)
    ifault_on_define: int = 5

    @property
    def period(self) -> float:
        """Returns the control period [s], 1 / ``rate_hz``."""
        return 1.0 / self.rate_hz

    def validate(self) -> None:
        """Check every value the loop cannot run safely with.

        NaN must never get through: every comparison with it is false, so a NaN timeout, step or factor would
        silently switch off the watchdog, the jump check or the over-velocity fault.

        Raises:
            ConfigError: (a ValueError) one line naming the parameter and the bad value.
        """
        def num(name: str, lo: float = 0.0, strict: bool = True, hi: Optional[float] = None,
                integer: bool = False) -> None:
            v = getattr(self, name)
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise ConfigError(f"{name} must be a number, got {v!r}")
            if not math.isfinite(v):
                raise ConfigError(f"{name} must be finite, got {v}")
            if integer and float(v) != int(v):
                raise ConfigError(f"{name} must be an integer, got {v}")
            if (v <= lo) if strict else (v < lo):
                raise ConfigError(f"{name} must be {'>' if strict else '>='} {lo:g}, got {v}")
            if hi is not None and v > hi:
                raise ConfigError(f"{name} must be <= {hi:g}, got {v}")

        def vec(name: str, lo: Optional[float] = None, strict: bool = True) -> np.ndarray:
            try:
                a = joint_array(getattr(self, name))
            except (TypeError, ValueError) as e:
                raise ConfigError(f"{name}: {e}") from None
            if not np.all(np.isfinite(a)):
                raise ConfigError(f"{name} has non-finite values: {a.tolist()}")
            if lo is not None and np.any((a <= lo) if strict else (a < lo)):
                raise ConfigError(f"{name} must be {'>' if strict else '>='} {lo:g} on every joint, "
                                  f"got {a.tolist()}")
            return a

        num("rate_hz", 1.0, strict=False, hi=1000.0)   # the bus limits the loop to about 1 kHz (§9)
        for name in ("kp", "ki", "kd", "integrator_limit"):
            vec(name, 0.0, strict=False)
        for name in ("control_signal_limit", "torque_limits", "velocity_limits"):
            vec(name, 0.0)
        lower, upper = vec("joint_lower"), vec("joint_upper")
        vec("home")
        if np.any(lower >= upper):
            raise ConfigError("joint_lower must be below joint_upper on every joint")
        for name in ("velocity_fault_factor", "command_timeout", "max_joint_step", "n56", "velocity_filter_omega",
                     "reply_timeout"):
            num(name)
        num("reply_deadline", hi=1.0)                   # a fraction of the period
        for name in ("wake_spacing", "wake_wait", "safety_spacing"):
            num(name, strict=False)
        num("max_missed_ticks", 1.0, strict=False, integer=True)
        num("retries", 1.0, strict=False, integer=True)
        num("status_poll_ticks", strict=False, integer=True)   # 0: no status reads in the loop
        num("ifault_on_define", strict=False, integer=True)
        for name in ("gravity_compensation", "listen_only", "fix_groups", "define_home_if_unzeroed"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise ConfigError(f"{name} must be true or false, got {getattr(self, name)!r}")
        ids = list(self.puck_ids)
        if len(ids) != arm.DOF or len(set(ids)) != arm.DOF:
            raise ConfigError("puck_ids: the WAM driver needs 7 distinct pucks")
        for name, v in [("puck_ids", i) for i in ids] + [("safety_id", self.safety_id)]:
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not pr.MIN_NODE_ID <= v <= pr.MAX_NODE_ID:
                raise ConfigError(f"{name}: node ID {v!r} outside {pr.MIN_NODE_ID}..{pr.MAX_NODE_ID}")
        for name in ("position_group", "lower_group", "upper_group"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= pr.MAX_NODE_ID:
                raise ConfigError(f"{name}: group {v!r} outside 0..{pr.MAX_NODE_ID}")
