"""How smooth an executed joint path is: joint acceleration and jerk per step, over a run and around each switch of
self motion.

Units are per step (rad/step², rad/step³): the paper's tasks are given in steps, and a per-step figure compares
methods and modes at the same step without a period. Multiply by 1/T² or 1/T³ for SI units.
"""
from __future__ import annotations

import numpy as np

SWITCH_WINDOW = 20  # steps around a switch (half before, half after) that count as "at the switch"


def switch_steps(periods: list[dict]) -> list[tuple[int, str]]:
    """The steps at which self motion switches, from a run's self-motion periods.

    A period {start: s, end: e} covers steps s..e (step t moves q[t] to q[t+1]). Self motion switches on between
    steps s-1 and s, and off between e and e+1; the switch is indexed by the acceleration sample that sees it,
    a[i] = v[i+1] - v[i], so 'on' is at s-1 and 'off' at e. Adjacent periods (one ends at s-1, the next starts at s)
    are one continuous self motion and add no switch.

    Args:
        periods: ``RunResult.self_motion`` (dicts with 'start' and 'end').

    Returns:
        (acceleration index, 'on' | 'off') pairs, in order.
    """
    out: list[tuple[int, str]] = []
    prev_end = None
    for p in periods:
        s, e = int(p["start"]), int(p["end"])
        if prev_end is None or s != prev_end + 1:
            if prev_end is not None:
                out.append((prev_end, "off"))
            if s > 0:
                out.append((s - 1, "on"))
        prev_end = e
    if prev_end is not None:
        out.append((prev_end, "off"))
    return out


def smoothness(q: np.ndarray, periods: list[dict], window: int = SWITCH_WINDOW) -> dict:
    """Peak joint acceleration and jerk of an executed path, over the run, at the switches and away from them.

    Args:
        q: (T+1, n) executed configurations.
        periods: the run's self-motion periods (``RunResult.self_motion``).
        window: steps around a switch that count as at it.

    Returns:
        A JSON-ready dict: ``max_acceleration`` and ``max_jerk`` over the run; ``switch_max_acceleration``,
        ``switch_max_jerk`` over the windows around the switches; ``away_max_acceleration`` outside every window
        (the task motion's own peak, for comparison; the whole run if there is no switch); and ``switches``, one
        entry per switch with its step, kind and the peaks in its window. Peaks are max |.| over joints; 0.0 where
        a path is too short to have one.
    """
    q = np.asarray(q, dtype=float)
    v = np.diff(q, axis=0)
    a = np.abs(np.diff(v, axis=0)).max(axis=1) if len(v) > 1 else np.zeros(0)
    j = np.abs(np.diff(v, n=2, axis=0)).max(axis=1) if len(v) > 2 else np.zeros(0)
    half = window // 2

    def peak(x: np.ndarray, lo: int, hi: int) -> float:
        seg = x[max(lo, 0):max(min(hi, len(x)), 0)]
        return float(seg.max()) if len(seg) else 0.0

    switches = []
    near = np.zeros(len(a), dtype=bool)
    for i, kind in switch_steps(periods):
        if i >= len(a):  # the run ended in self motion: nothing after it to switch to
            continue
        lo, hi = i - half, i + half + 1
        near[max(lo, 0):max(min(hi, len(a)), 0)] = True
        # a jerk sample j[k] spans a[k] and a[k+1]: those around the switch start one earlier
        switches.append({"step": int(i), "kind": kind, "max_acceleration": peak(a, lo, hi),
                         "max_jerk": peak(j, lo - 1, hi)})
    away = a[~near] if len(a) else a
    return {
        "max_acceleration": float(a.max()) if len(a) else 0.0,
        "max_jerk": float(j.max()) if len(j) else 0.0,
        "switch_max_acceleration": max((s["max_acceleration"] for s in switches), default=0.0),
        "switch_max_jerk": max((s["max_jerk"] for s in switches), default=0.0),
        "away_max_acceleration": float(away.max()) if len(away) else 0.0,
        "switches": switches,
    }
