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
    # 0: the wait for the position replies comes from the protocol's timing (cts_ros.wam.timing, §9), the same at
    # every rate; > 0: this fraction of the period instead
    reply_deadline: float = 0.0
    reply_margin: float = 250e-6            # s added to the protocol's reply window: the host's receive path
    max_missed_ticks: int = 5
    status_poll_ticks: int = 25             # alternately safety MODE and puck 1 MODE
    reply_timeout: float = 0.05
    retries: int = 3
    wake_spacing: float = 0.010             # §3.2 step 4
    wake_wait: float = 1.0
    # ≥ 10 ms between configuration messages to ID 10 (WIKI-SAFE), twice that: a host thread can run late
    safety_spacing: float = 0.020
    define_home_if_unzeroed: bool = False   # §3.2 step 8: only with the arm in its home pose
    home: Sequence[float] = tuple(arm.HOME)
    ifault_on_define: int = 5
    # libbarrett at every connection (§3.2 steps 10-11): IFAULT = 5 (motion while no program ran must not trip a
    # velocity fault) and VL1/VL2/TL1/TL2 back to their EEPROM values; never with listen_only
    safety_reset_on_connect: bool = True
    # libbarrett's calibrated gravity model (gravitycal.conf "mus", 7 x 3 values, kg·m in each DH link frame)
    # instead of the URDF's inertias; empty: the URDF
    gravity_mus: Sequence[float] = ()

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
        num("reply_deadline", strict=False, hi=1.0)     # 0: from the protocol; else a fraction of the period
        num("reply_margin", strict=False, hi=0.1)
        for name in ("wake_spacing", "wake_wait", "safety_spacing"):
            num(name, strict=False)
        num("max_missed_ticks", 1.0, strict=False, integer=True)
        num("retries", 1.0, strict=False, integer=True)
        num("status_poll_ticks", strict=False, integer=True)   # 0: no status reads in the loop
        num("ifault_on_define", strict=False, integer=True)
        mus = np.asarray(self.gravity_mus, dtype=float).reshape(-1) if len(self.gravity_mus) else np.zeros(0)
        if mus.size not in (0, 3 * arm.DOF) or not np.all(np.isfinite(mus)):
            raise ConfigError(f"gravity_mus must be empty or 21 finite numbers (7 links x 3, gravitycal.conf), got "
                              f"{mus.size} values")
        for name in ("gravity_compensation", "listen_only", "fix_groups", "define_home_if_unzeroed",
                     "safety_reset_on_connect"):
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


_INF = math.inf
_J = "one number or 7 (one per joint)"
# the wam_driver node's parameters: name -> (kind, one-line meaning, range, read_only) for their descriptors
# (nodes/_params.py). Gains and limits may change while the arm is not active (used at the next configure);
# gravity_compensation and frame_id at any time, at once; the rest need a restart
NODE_PARAM_INFO: dict[str, tuple] = {
    "can_interface": ("string", "socketcan (a real arm or vcan), virtual (tests) or sim (the simulated WAM)", None,
                      True),
    "can_channel": ("string", "the SocketCAN channel", None, True),
    "rate_hz": ("double", "control loop rate, Hz", (1.0, 1000.0), True),
    "kp": ("any", f"PID proportional gain, N·m/rad, {_J}, >= 0", None, False),
    "ki": ("any", f"PID integral gain, N·m/(rad·s), {_J}, >= 0", None, False),
    "kd": ("any", f"PID derivative gain, N·m/(rad/s), {_J}, >= 0", None, False),
    "control_signal_limit": ("any", f"clamp of the PID output, N·m, {_J}, > 0", None, False),
    "integrator_limit": ("any", f"clamp of the integral term, N·m, {_J}, >= 0", None, False),
    "torque_limits": ("any", f"total joint torque limit (PID + gravity), N·m, {_J}, > 0", None, False),
    "velocity_limits": ("any", f"the PID's reference never moves faster, rad/s, {_J}, > 0", None, False),
    "velocity_fault_factor": ("double", "a measured speed above factor x velocity_limits is a fault", (0.0, _INF),
                              False),
    "joint_lower": ("any", f"commands below are rejected, rad, {_J}", None, False),
    "joint_upper": ("any", f"commands above are rejected, rad, {_J}", None, False),
    "command_timeout": ("double", "no command for this long: hold the measured position, s", (0.0, _INF), False),
    "max_joint_step": ("double", "a command farther than this from the current target is rejected, rad",
                       (0.0, _INF), False),
    "gravity_compensation": ("bool", "add the model's gravity torques (at once, at any time)", None, False),
    "listen_only": ("bool", "read and publish positions, never send a torque", None, True),
    "simulate": ("bool", "the same as can_interface: sim", None, True),
    "sim_time": ("bool", "fake_wam on a vcan channel: its ticks are the clock, published on /clock", None, True),
    "sim_real_time": ("bool", "simulated time never runs ahead of real time", None, True),
    "sim_reply_wall_wait": ("double", "sim_time on CAN: wall s a tick waits for replies due in simulated time",
                            (0.0, _INF), True),
    "sim_lockstep": ("bool", "each simulated tick waits for the controller's command to the tick before", None,
                     True),
    "sim_lockstep_timeout": ("double", "the longest lockstep wait, wall s", (0.0, _INF), True),
    "loop_priority": ("integer", "wall clock: SCHED_FIFO priority of the control loop thread; 0: normal",
                      (0, 99), True),
    "sim_auto_activate": ("bool", "can_interface sim: press Shift+Activate after activation", None, True),
    "sim_activate_delay": ("double", "how long after activation, simulated s", (0.0, _INF), True),
    "sim_heartbeat_timeout": ("double", "the simulated safety module's heartbeat timeout, simulated s",
                              (0.0, _INF), True),
    "autostart": ("bool", "configure and activate at launch", None, True),
    "robot": ("string", "the model for gravity compensation and the simulated arm", None, True),
    "n56": ("double", "wrist differential ratio: 9.7 (libbarrett) or 9.48 (older wrists)", (0.0, _INF), True),
    "max_missed_ticks": ("integer", "consecutive ticks without a puck's position reply before a fault",
                         (1, 10**6), True),
    "reply_deadline": ("double", "0: a tick waits for the position replies as long as the protocol's worst-case "
                       "bus time (§9) plus reply_margin; > 0: this fraction of the period", (0.0, 1.0), True),
    "reply_margin": ("double", "added to the protocol's reply window for the host's receive path, s", (0.0, 0.1),
                     True),
    "safety_reset_on_connect": ("bool", "as libbarrett at every connection: IFAULT = 5 and VL1/VL2/TL1/TL2 back "
                                "to their EEPROM values (never with listen_only)", None, True),
    "gravitycal_file": ("string", "libbarrett's gravitycal.conf: gravity from its calibrated mus instead of the "
                        "URDF's inertias; empty: the URDF", None, True),
    "pose_rate": ("double", "rate of ~/pose (the tool pose, as wam_node's pose), Hz; 0: none", (0.0, 1000.0), True),
    "pose_frame": ("string", "the frame of ~/pose (header.frame_id): wam_shoulder is libbarrett's base", None,
                   True),
    "tool_frame": ("string", "the URDF frame whose pose ~/pose gives", None, True),
    "wake_wait": ("double", "wait after waking the pucks, s", (0.0, _INF), True),
    "reply_timeout": ("double", "wait for one property reply during start-up, s", (0.0, _INF), True),
    "fix_groups": ("bool", "rewrite GRPB/GRPC/PIDX to the driver's layout instead of refusing", None, True),
    "define_home_if_unzeroed": ("bool", "an unzeroed arm: define the current pose (the home pose) as home", None,
                                True),
    "diagnostics_rate": ("double", "rate of /diagnostics, Hz (at least 0.1)", (0.0, _INF), True),
    "frame_id": ("string", "header.frame_id of joint_states (at once)", None, False),
}
GAINS_AND_LIMITS = ("kp", "ki", "kd", "control_signal_limit", "integrator_limit", "torque_limits",
                    "velocity_limits", "velocity_fault_factor", "joint_lower", "joint_upper", "command_timeout",
                    "max_joint_step")
LIVE_AT_ONCE = ("gravity_compensation", "frame_id")


def driver_config(values: dict) -> DriverConfig:
    """A checked :class:`DriverConfig` from the node's parameter values (lists as tuples of floats).

    Args:
        values: parameter name -> value; the DriverConfig fields among them are used.

    Returns:
        The configuration (``max_missed_ticks`` an int).

    Raises:
        ConfigError: (a ValueError) a bad value, naming the parameter; TypeError: a value of no usable type.
    """
    keys = {f for f in DriverConfig.__dataclass_fields__ if f in values}
    cfg = DriverConfig(**{k: tuple(float(x) for x in v) if isinstance(v, (list, tuple)) else v
                          for k, v in values.items() if k in keys})
    cfg.validate()
    cfg.max_missed_ticks = int(cfg.max_missed_ticks)
    return cfg


def driver_change(values: dict, changes: dict, active: bool) -> str:
    """Check a live parameter change of the wam_driver node with the configure-time validation.

    Args:
        values: the parameter values now.
        changes: name -> new value.
        active: the lifecycle state is active (the arm is controlled).

    Returns:
        When it applies (the set result's reason).

    Raises:
        ConfigError: refused, with the reason.
    """
    other = sorted(n for n in changes if n not in GAINS_AND_LIMITS and n not in LIVE_AT_ONCE)
    if other:
        raise ConfigError(f"{', '.join(other)}: read only at start-up; restart the node to change it")
    gains = [n for n in changes if n in GAINS_AND_LIMITS]
    if gains and active:
        raise ConfigError(f"{', '.join(gains)}: the arm is active; deactivate first (gains and limits change only "
                          f"while it is not controlled)")
    try:
        driver_config({**values, **changes})
    except (TypeError, ValueError) as e:
        raise ConfigError(str(e)) from None
    now = [n for n in changes if n in LIVE_AT_ONCE]
    parts = ([f"{', '.join(now)}: applied at once"] if now else []) + (
        [f"{', '.join(gains)}: applies at the next configure (cleanup, configure, activate)"] if gains else [])
    return "; ".join(parts)
