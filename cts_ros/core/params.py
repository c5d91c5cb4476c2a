"""The knobs of the planner (``CTSParams``): Section V's, the documented choices for the paper's ambiguities
(``strategy``'s module docstring lists them) and the extensions (``lookahead``, ``self_motion_blend``, moving
obstacles and avoidance while holding)."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .blend import check_blend_params

PREDICTIONS = ("none", "constant_velocity")
METHODS = ("cts", "gradient_projection", "gradient_projection_threshold", "obstacle_priority")


@dataclass
class CTSParams:
    """The CTS knobs (Section V) and the documented choices for the paper's ambiguities (see the module)."""
    method: str = "cts"
    k: float = 0.01
    h_threshold: float = 0.1
    delta: float = 0.5
    beta_gradient: str = "full"
    lookahead_steps: int = 500  # Delta
    collision_margin: float = 0.0
    gradient: str = "analytic"  # or 'fd' (eq. 6)
    fd_step: float = 1e-6
    w1_factor: float = 4.0
    weight_joint: int = 0
    self_motion_stop: str = "threshold"  # or 'gamma_h'
    drift_gain: float = 0.0  # closed-loop task correction per step; 0 = the paper's open loop
    obstacle_gain: float = 0.05  # obstacle_priority only
    dt: float = 0.002  # seconds per step, for velocity limits
    velocity_limit_scale: float = 1.0
    lookahead: str = "paper"  # or 'trajectory' (extension for note 9, see Planner.decide)
    # smooth switching (issue 12, cts only; see core/blend.py): 'none' is the paper's abrupt switch
    self_motion_blend: str = "none"  # or 'smooth'
    blend_window: int = 400  # steps of the ramp in and of the ramp out (0.8 s at 500 Hz)
    blend_h_hysteresis: float = 0.1  # threshold stop: a self motion ends at H* >= H_th (1 + this)
    blend_gamma_hysteresis: float = 0.1  # a self motion ends at Gamma_h >= this |grad H*| |q_dot_h|
    blend_lead: float = 0.5  # the ramp starts this fraction of the window early (H* predicted at Gamma_h)
    # moving obstacles (issue 12, core/moving.py): what the look-ahead assumes, and when a plan is checked again
    obstacle_prediction: str = "none"  # rollouts see the obstacles frozen; 'constant_velocity': extrapolated
    obstacle_recheck_tolerance: float = 0.002  # m: the world this far from a plan's assumption -> check it again
    # avoidance while holding (issue 12, core/hold.py): a hold task (x_dot = 0) gets out of an obstacle's way
    hold_avoidance: bool = False
    hold_return_gain: float = 0.0  # per step: null-space pull back to the hold posture once clear; 0: stay

    def validate(self, n_joints: int | None = None) -> None:
        """Check every knob.

        Args:
            n_joints: the robot's joint count, to check that ``weight_joint`` is a joint; None skips that check.

        Raises:
            ValueError: a bad value (the message, one line, names the knob).
        """
        if self.method not in METHODS:
            raise ValueError(f"unknown method '{self.method}' (one of {', '.join(METHODS)})")
        checks = [
            (self.k > 0, "k must be > 0"),
            (self.h_threshold > 0, "h_threshold must be > 0"),
            (0 < self.delta < 1, "delta must be in (0, 1)"),
            (self.beta_gradient in ("full", "frozen"), "beta_gradient must be 'full' or 'frozen'"),
            (int(self.lookahead_steps) >= 1, "lookahead_steps must be >= 1"),
            (self.collision_margin >= 0, "collision_margin must be >= 0"),
            (self.gradient in ("analytic", "fd"), "gradient must be 'analytic' or 'fd'"),
            (self.fd_step > 0, "fd_step must be > 0"),
            (self.w1_factor > 1, "w1_factor must be > 1"),
            (self.self_motion_stop in ("threshold", "gamma_h"), "self_motion_stop must be 'threshold' or 'gamma_h'"),
            (0 <= self.drift_gain <= 1, "drift_gain must be in [0, 1]"),
            (self.obstacle_gain >= 0, "obstacle_gain must be >= 0"),
            (self.dt > 0, "dt must be > 0"),
            (self.velocity_limit_scale > 0, "velocity_limit_scale must be > 0"),
            (self.lookahead in ("paper", "trajectory"), "lookahead must be 'paper' or 'trajectory'"),
        ]
        checks += [
            (self.obstacle_prediction in PREDICTIONS, "obstacle_prediction must be 'none' or 'constant_velocity'"),
            (self.obstacle_recheck_tolerance > 0, "obstacle_recheck_tolerance must be > 0 (m)"),
            (isinstance(self.hold_avoidance, (bool, np.bool_)), "hold_avoidance must be true or false"),
            (0 <= self.hold_return_gain <= 1, "hold_return_gain must be in [0, 1] (per step)"),
        ]
        for ok, msg in checks:
            if not ok:
                raise ValueError(msg)
        check_blend_params(self.self_motion_blend, self.blend_window, self.blend_h_hysteresis,
                           self.blend_gamma_hysteresis)
        if not (math.isfinite(self.blend_lead) and 0 <= self.blend_lead <= 1):
            raise ValueError(f"blend_lead must be in [0, 1], got {self.blend_lead!r}")
        for name in ("k", "h_threshold", "delta", "collision_margin", "fd_step", "w1_factor", "drift_gain",
                     "obstacle_gain", "dt", "obstacle_recheck_tolerance", "hold_return_gain"):
            if not math.isfinite(float(getattr(self, name))):
                raise ValueError(f"{name} must be finite")
        w = self.weight_joint
        if n_joints is not None and (isinstance(w, bool) or not isinstance(w, (int, np.integer))
                                     or not 0 <= w < n_joints):
            raise ValueError(f"weight_joint must be an integer in [0, {n_joints - 1}] (the robot has {n_joints} "
                             f"joints), got {w!r}")
