"""The methods cts_eval compares, by name, and how one runs on a scenario.

Every planner method runs through ``cts_ros.core.strategy.run`` on the case's own knobs (the paper's: k = 0.01,
H_th = 0.1 m, delta = 0.001, Delta = 1000 steps, 2 ms steps), so they share the step, the velocity limits, the
model, the distance code, the swept collision test and the success rule; a method only overrides the knobs it
names. ``pink_barrier`` (cts_ros.eval.pink_barrier, an optional extra) follows the same rules on pink's QP.

A name may carry knob overrides after ``@``: ``cts@k=0.03`` is cts with k = 0.03 (the sweeps use this), and
``cts_all@w1_factor=2@k=0.1`` sets two.
"""
from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, fields
from typing import Callable

from ..core.results import RunResult
from ..core.scenario import Scenario
from ..core.strategy import CTSParams, run

PINK = "pink_barrier"


@dataclass(frozen=True)
class MethodSpec:
    """A named method: the planner method and the knobs it sets over the case's."""

    name: str
    method: str  # a core METHODS entry, or 'pink_barrier'
    overrides: dict
    description: str


_PAPER = {"lookahead": "paper", "self_motion_stop": "threshold", "drift_gain": 0.0}
_DRIFT = 0.02  # per step: the task error decays with a 50-step time constant
REST = "steps"  # lookahead_steps: the case's own step count, i.e. the rest of the task from any step

SPECS: dict[str, MethodSpec] = {s.name: s for s in [
    MethodSpec("cts", "cts", dict(_PAPER), "CTS as the paper prints it (Algorithms 1 and 2)"),
    MethodSpec("cts_trajectory", "cts", {**_PAPER, "lookahead": "trajectory"},
               "CTS, a rollout accepted only if the greedy strategy then finishes the task (note 9)"),
    MethodSpec("cts_gamma_h", "cts", {**_PAPER, "self_motion_stop": "gamma_h"},
               "CTS, self motion runs until Gamma_h >= 0 whatever H* (note 4)"),
    MethodSpec("cts_drift", "cts", {**_PAPER, "drift_gain": _DRIFT},
               f"CTS with closed-loop task correction (drift_gain {_DRIFT})"),
    MethodSpec("cts_all", "cts", {"lookahead": "trajectory", "self_motion_stop": "gamma_h", "drift_gain": _DRIFT},
               "CTS with all three extensions"),
    MethodSpec("cts_rest", "cts", {"lookahead": "trajectory", "self_motion_stop": "gamma_h",
                                   "lookahead_steps": REST},
               "CTS looking ahead over the rest of the task (Delta = the task's steps), trajectory and gamma_h "
               "extensions (doc/results.md's 'Delta = rest of the task')"),
    MethodSpec("gradient_projection", "gradient_projection", dict(_PAPER),
               "gradient projection, self motion always on"),
    MethodSpec("gradient_projection_threshold", "gradient_projection_threshold", dict(_PAPER),
               "gradient projection, on only below H_th"),
    MethodSpec("obstacle_priority", "obstacle_priority", dict(_PAPER),
               "moving away from the nearest obstacle first, the task in its null space, below H_th"),
    MethodSpec(PINK, PINK, {}, "pink's differential IK: a frame task, a posture task and a collision barrier"),
]}
DEFAULT_METHODS = tuple(SPECS)
SWEEPS = {"k": (0.001, 0.003, 0.01, 0.03, 0.1, 0.3), "w1_factor": (1.25, 1.5, 2.0, 4.0, 8.0, 16.0)}


def _value(key: str, text: str):
    default = getattr(CTSParams(), key)
    if isinstance(default, bool):
        return text.lower() in ("1", "true")
    return type(default)(text)


def sweep_name(base: str, key: str, value) -> str:
    """The method name of ``base`` with one knob set: 'cts@k=0.03'."""
    return f"{base}@{key}={value:g}" if isinstance(value, float) else f"{base}@{key}={value}"


def parse(name: str) -> MethodSpec:
    """The spec of a method name, overrides after '@' included.

    Args:
        name: e.g. 'cts', 'cts@k=0.03'.

    Returns:
        The spec.

    Raises:
        ValueError: an unknown method or knob, or a value of the wrong type.
    """
    base, *sets = name.split("@")
    if base not in SPECS:
        raise ValueError(f"unknown method '{base}' (one of {', '.join(SPECS)})")
    spec = SPECS[base]
    if not sets:
        return spec
    if spec.method == PINK:
        raise ValueError(f"{PINK} takes no knob overrides")
    names = {f.name for f in fields(CTSParams)} - {"method"}
    over = dict(spec.overrides)
    for item in sets:
        key, eq, text = item.partition("=")
        if not eq or key not in names:
            raise ValueError(f"'{name}': '{item}' is not KNOB=VALUE with a CTS knob")
        try:
            over[key] = _value(key, text)
        except ValueError:
            raise ValueError(f"'{name}': '{text}' is not a valid {key}") from None
    return MethodSpec(name, spec.method, over, f"{spec.description}, {', '.join(sets)}")


def unavailable(name: str) -> str | None:
    """Why a method cannot run here (None: it can).

    Args:
        name: the method.

    Returns:
        The reason, e.g. pink not installed.
    """
    if parse(name).method != PINK:
        return None
    for mod, what in (("pink", "pink is not installed (pip install .[eval])"),
                      ("cts_ros.eval.pink_barrier", "cts_ros.eval.pink_barrier is missing")):
        try:
            if importlib.util.find_spec(mod) is None:
                return what
        except (ImportError, ValueError):
            return what
    return None


def run_method(sc: Scenario, name: str, progress: Callable[[int], None] | None = None) -> RunResult:
    """Run one method on a scenario.

    Args:
        sc: the scenario.
        name: the method's name.
        progress: called with each step t before it is computed.

    Returns:
        The run.

    Raises:
        ImportError: pink_barrier, and pink or its module is missing.
        ValueError: an unknown method.
    """
    spec = parse(name)
    if spec.method == PINK:
        mod = importlib.import_module("cts_ros.eval.pink_barrier")
        return mod.run_pink_barrier(sc, progress)
    over = {k: (sc.steps if v == REST else v) for k, v in spec.overrides.items()}
    planner = sc.planner(spec.method, **over)
    return run(planner, sc.q0, sc.tolerance, progress)
