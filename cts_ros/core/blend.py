"""Smooth switching of self motion (issue 12, an extension beyond the paper): ``self_motion_blend: smooth``.

The paper switches the self motion on and off at once, so q_dot jumps by k(I - G2 J) grad H at every switch. With
``smooth`` the self-motion term of a period is scaled by a gain that ramps linearly in over ``blend_window`` steps
and out again, and a chattering guard widens the conditions that end a period (hysteresis): a self motion starts as
in Algorithm 1 (H* < H_th and Gamma_h < 0) but ends only once

- Gamma_h >= ``blend_gamma_hysteresis`` |grad H*| |q_dot_h| (the task motion moves away from the nearest obstacle
  at that cosine, not only just so), or
- (``self_motion_stop: threshold``) H* >= H_th (1 + ``blend_h_hysteresis``).

and the ramp starts early: the on and off tests of H* use H* predicted ``blend_lead`` (W - 1) steps ahead at the
task motion's rate Gamma_h when it approaches (``Planner.lead_hstar``; 0.5 centres the ramp on the paper's switch),
so that the blended self motion is under way when the paper's would start.

Where the blend state lives: in the period. A period's gain is a pure function of its first and last steps, so
whoever holds a period (``run``'s list, the controller's ``Period``) executes the very motion its rollout
checked, and a rollout (which starts outside any period, where the gain is 0) needs no state but its start:

    level(u) = min(W, u - start + 1, N - u, end - u + 1),   gain(u) = level(u) / W

with W = ``blend_window`` and N the task's steps. The rollout does not know ``end`` while the self motion is on;
when a stop condition holds after step s it sets end = s + level(s) - 1, so the ramp out starts at the level the
ramp in had reached (a short period is a triangle), and the (N - u) term winds the self motion down before the
task's end, so a period cut by the end has the same formula. The gain changes by at most 1 / W per step,
including at the switches (0 -> 1/W -> ... and ... 1/W -> 0). With W = 1 and both hysteresis values 0,
``smooth`` executes exactly the motion of ``none``.
"""
from __future__ import annotations

import math

import numpy as np

BLENDS = ("none", "smooth")


def ramp_level(u: int, start: int, window: int, steps: int, end: int | None = None) -> int:
    """The ramp level (1 .. window) of step u of a period that starts at ``start``.

    Args:
        u: the step, start <= u (<= end).
        start: the period's first step.
        window: W, ``blend_window``.
        steps: N, the task's steps (the level winds down to 1 at step N - 1).
        end: the period's last step once known (the ramp out), else None.

    Returns:
        The level; the gain is level / window.
    """
    lv = min(window, u - start + 1, steps - u)
    return lv if end is None else min(lv, end - u + 1)


def blend_gain(u: int, start: int, window: int, steps: int, end: int | None = None) -> float:
    """The self-motion gain at step u of a period (``ramp_level`` / window; 1.0 exactly at full level).

    Args:
        u: the step.
        start: the period's first step.
        window: W.
        steps: N.
        end: the period's last step, or None while the rollout has not found it.

    Returns:
        The gain in (0, 1].
    """
    lv = ramp_level(u, start, window, steps, end)
    return 1.0 if lv >= window else lv / window


def ramp_out_end(s: int, start: int, window: int, steps: int) -> int:
    """The last step of a period whose stop condition held after step s: the ramp out from the level at s.

    Args:
        s: the last step at which the self motion was on (the stop condition holds at the state after it).
        start: the period's first step.
        window: W.
        steps: N.

    Returns:
        end = s + level(s) - 1 (= s for W = 1).
    """
    return s + ramp_level(s, start, window, steps) - 1


def gamma_off(gamma_h: float, grad_norm: float, task_norm: float, hysteresis: float) -> bool:
    """The Gamma_h condition that ends a self motion, with the chattering guard.

    Args:
        gamma_h: Gamma_h = grad H* . q_dot_h.
        grad_norm: |grad H*|.
        task_norm: |q_dot_h|.
        hysteresis: c, ``blend_gamma_hysteresis`` (0: the paper's Gamma_h >= 0).

    Returns:
        True when Gamma_h >= c |grad H*| |q_dot_h|: the task motion moves away from the obstacle at a cosine
        of at least c.
    """
    if hysteresis <= 0:
        return gamma_h >= 0
    return gamma_h >= hysteresis * grad_norm * task_norm


def check_blend_params(blend: str, window: int, h_hysteresis: float, gamma_hysteresis: float) -> None:
    """Check the blend knobs.

    Args:
        blend: ``self_motion_blend``.
        window: ``blend_window``.
        h_hysteresis: ``blend_h_hysteresis``.
        gamma_hysteresis: ``blend_gamma_hysteresis``.

    Raises:
        ValueError: a bad value (one line, names the knob).
    """
    if blend not in BLENDS:
        raise ValueError(f"self_motion_blend must be one of {', '.join(BLENDS)}, got {blend!r}")
    if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
        raise ValueError(f"blend_window must be an integer >= 1 (steps), got {window!r}")
    if not (math.isfinite(h_hysteresis) and h_hysteresis >= 0):
        raise ValueError(f"blend_h_hysteresis must be a finite number >= 0, got {h_hysteresis!r}")
    if not (math.isfinite(gamma_hysteresis) and 0 <= gamma_hysteresis < 1):
        raise ValueError(f"blend_gamma_hysteresis must be in [0, 1), got {gamma_hysteresis!r}")
