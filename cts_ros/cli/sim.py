"""cts_sim: run a scenario offline with CTS or a baseline, print a summary, write metrics and plots.

    cts_sim SCENARIO [--method cts|gradient_projection|obstacle_priority] [--out DIR] [--json] [--set KEY=VALUE]
    cts_sim SCENARIO --replay PATH.npy|.npz|.csv [--out DIR] [--json]

``--replay`` judges a given joint path (e.g. the feasibility oracle's, ``cts_ros.eval.oracle``) instead of running a
method: the same swept collision test at every step, joint position and velocity limits, task error and success
rule; method "replay" in the output.

Exit codes: 0 the task succeeded, 1 it did not (collision, no solution, singular task Jacobian, task not
completed or task error above tolerance: ``failure_reason`` says which), 2 bad usage or input.

``--json`` prints one object: the run summary (``RunResult.summary``) plus ``scenario``. ``failure_reason`` is
null on success, else one phrase ('collision at step k', 'no collision-free solution at step k: ...',
'singular task Jacobian at step k', 'task error above tolerance (joint limits clipped N steps)', ...).
``min_clearance`` is null when no obstacle is seen (then ``nearest_link`` is empty). Indexing:
``self_motion`` periods count executed steps 0..T-1 (start/end inclusive), ``nearest_link`` periods count
configurations 0..T (configuration i is the one after step i-1; 0 is the start), so the last ``nearest_link``
period can end at T while no ``self_motion`` period ends after T-1. ``smoothness``: peak joint acceleration and jerk
per step (``core.smoothness``) over the run, at each switch of self motion and away from them, with the ``window``
of steps that counts as at a switch (twice ``blend_window`` with ``self_motion_blend: smooth``, so a ramp counts
as its switch); ``--out`` also plots it (acceleration.png). A scenario whose obstacles move (``core.moving``) adds
``moving_obstacles`` ({prediction, recheck_tolerance, rechecks, redecisions}); its clearances are to the obstacles
where they are at each step, and snapshots.png draws each moving obstacle's track.

``--set task_timing=smooth`` (and ``task_ramp_time=SECONDS``, default 0.5) runs the task line with a smooth time
scaling (``LineTrajectory.smooth``: the scenario's speed, reached from rest and brought to rest with bounded
acceleration; the run takes the ramp time longer); ``paper`` (the default) is the paper's constant per-step xdot.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np

from ..core.scenario import load_scenario, scenario_names
from ..core.smoothness import SWITCH_WINDOW, smoothness
from ..core.strategy import METHODS, CTSParams, RunResult, run
from ..errors import ScenarioError
from .common import json_safe


TIMING = {"task_timing": "paper", "task_ramp_time": 0.5}  # the task line's options (not CTS knobs)


def split_timing(items: list[str]) -> tuple[list[str], str, float]:
    """The ``--set`` items of the task timing (``task_timing``, ``task_ramp_time``) apart from the CTS knobs.

    Returns:
        (the other items, task_timing, task_ramp_time).

    Raises:
        ScenarioError: a task_timing other than paper or smooth, a ramp time that is not a number >= 0.
    """
    rest, timing = [], dict(TIMING)
    for item in items:
        key, _, value = item.partition("=")
        if key in TIMING:
            timing[key] = value
        else:
            rest.append(item)
    if timing["task_timing"] not in ("paper", "smooth"):
        raise ScenarioError(f"--set task_timing: '{timing['task_timing']}' is not paper or smooth")
    try:
        ramp = float(timing["task_ramp_time"])
    except ValueError:
        raise ScenarioError(f"--set task_ramp_time: '{timing['task_ramp_time']}' is not a number") from None
    if not ramp >= 0 or ramp > 60:
        raise ScenarioError(f"--set task_ramp_time: must be in [0, 60] s (got {ramp:g})")
    return rest, timing["task_timing"], ramp


def parse_overrides(items: list[str]) -> dict:
    """``--set KEY=VALUE`` items as CTSParams overrides, each converted to the type of its default.

    Raises:
        ScenarioError: a malformed item, an unknown key, or a value of the wrong type.
    """
    types = {f.name: f.type for f in fields(CTSParams)}
    out = {}
    for item in items:
        if "=" not in item:
            raise ScenarioError(f"--set needs KEY=VALUE, got '{item}'")
        key, value = item.split("=", 1)
        if key not in types or key == "method":
            known = ", ".join(sorted(set(types) - {"method"}))
            raise ScenarioError(f"--set: unknown parameter '{key}' (one of {known})")
        default = getattr(CTSParams(), key)
        try:
            out[key] = type(default)(value) if not isinstance(default, bool) else value.lower() in ("1", "true")
        except ValueError:
            raise ScenarioError(f"--set {key}: '{value}' is not a {type(default).__name__}") from None
    return out


def metrics(scenario_name: str, res: RunResult, params: CTSParams) -> dict:
    """The run's summary as written to metrics.json (and, without ``params``, printed by --json)."""
    s = res.summary()
    s["scenario"] = scenario_name
    s["self_motion"] = [{"start": p["start"], "end": p["end"], "behavior": p["behavior"], "w1": p["w1"],
                         "w1_prime": p["w1_prime"]} for p in s["self_motion"]]
    s["params"] = {f.name: getattr(params, f.name) for f in fields(CTSParams)}
    s["smoothness"] = run_smoothness(res, params)
    return json_safe(s)


def run_smoothness(res: RunResult, params: CTSParams) -> dict:
    """``smoothness`` of the executed path, with ``window`` (steps counted as at a switch): SWITCH_WINDOW, or with
    ``self_motion_blend: smooth`` twice ``blend_window`` if larger, so that a whole ramp counts as its switch."""
    w = SWITCH_WINDOW
    if params.self_motion_blend == "smooth":
        w = max(w, 2 * params.blend_window)
    return {"window": w, **smoothness(res.q, res.self_motion, w)}


def write_outputs(out: Path, sc, res: RunResult, m: dict) -> list[Path]:
    """metrics.json, run.npz and the PNG plots into ``out``; the plots' paths."""
    from .. import plots

    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(m, indent=2))
    title = f"{sc.name} — {res.method}"
    files = [out / "distances.png", out / "indicators.png", out / "joints.png", out / "snapshots.png",
             out / "acceleration.png"]
    plots.plot_distances(files[0], res.d, sc.params.h_threshold, res.self_motion, title)
    plots.plot_indicators(files[1], res.gamma_h, res.gamma_s, res.self_motion, title)
    plots.plot_joints(files[2], res.q, sc.robot.joint_names, title)
    world = sc.world(sc.params.dt)
    tracks = None if world is None else [world.at_step(t) for t in range(0, len(res.q), 10)]
    plots.plot_snapshots(files[3], sc.robot, res.q, sc.obstacles, plots.tip_path(sc.robot, res.q[::10]), title,
                         tracks=None if tracks is None else np.array(tracks))
    plots.plot_acceleration(files[4], res.q, res.self_motion, m["smoothness"], title)
    np.savez_compressed(out / "run.npz", q=res.q, d=res.d, hstar=res.hstar, gamma_h=res.gamma_h,
                        gamma_s=res.gamma_s, w1=res.w1)
    return files


def _num(v, spec: str) -> str:
    return "n/a" if v is None else format(v, spec)


def human_summary(m: dict) -> str:
    """The summary printed without --json: the verdict, then the figures."""
    verdict = "SUCCESS" if m["success"] else "FAILED"
    why = m.get("failure_reason")
    clearance = _num(m["min_clearance"], ".4f") + ("" if m["min_clearance"] is not None else " (no obstacle)")
    lines = [f"{m['scenario']} [{m['method']}]: {verdict}" + (f" — {why}" if why else ""),
             f"  steps {m['steps']}/{m['planned_steps']}, min clearance {clearance}, "
             f"max task error {_num(m['max_position_error'], '.2e')} (position), "
             f"{_num(m['max_orientation_error'], '.2e')} (orientation)"]
    sm = m["self_motion"]
    if sm:
        b = [p["behavior"] for p in sm]
        lines.append(f"  self motion: {len(sm)} period(s), behaviour (1) x{b.count(1)}, (2) x{b.count(2)}; first: "
                     + ", ".join(f"[{p['start']}-{p['end']}] b{p['behavior']} "
                                 f"w1={p['w1'] if p['w1'] is not None else float('nan'):.3g}"
                                 for p in sm[:4]) + (" ..." if len(sm) > 4 else ""))
    else:
        lines.append("  self motion: none")
    sm = m.get("smoothness")
    if sm:
        lines.append(f"  peak joint acceleration per step²: {sm['max_acceleration']:.3g}, at switches "
                     f"{sm['switch_max_acceleration']:.3g}, away from them {sm['away_max_acceleration']:.3g}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """``cts_sim``: exit status 0 (success), 1 (the task failed) or 2 (bad usage or input)."""
    ap = argparse.ArgumentParser(prog="cts_sim", description="Run a CTS scenario offline.")
    ap.add_argument("scenario", help=f"bundled name or YAML path (bundled: {', '.join(scenario_names())})")
    ap.add_argument("--method", default="cts", choices=METHODS)
    ap.add_argument("--out", type=Path, help="directory for metrics.json and PNG plots")
    ap.add_argument("--json", action="store_true",
                    help="print exactly one JSON object on stdout (the summary; see the module docstring). "
                         "self_motion periods count steps 0..T-1, nearest_link periods count configurations "
                         "0..T (0 = the start); failure_reason is null on success")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="override a CTS parameter, e.g. --set lookahead=paper --set k=0.02")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--replay", type=Path, metavar="FILE",
                    help="judge this joint path (.npy, .npz with 'path', or CSV: a row per step, (T+1) x n) by the "
                         "methods' rules instead of running a method")
    args = ap.parse_args(argv)
    try:
        sc = load_scenario(args.scenario)
        items, timing, ramp = split_timing(args.set)
        planner = sc.planner(args.method, **parse_overrides(items))  # Planner validates the overrides
        if timing == "smooth":
            planner.traj = planner.traj.smooth(ramp, planner.p.dt)
    except (ScenarioError, ValueError) as exc:
        print(f"cts_sim: error: {exc}", file=sys.stderr)
        return 2
    if args.out is not None and args.out.exists() and not args.out.is_dir():
        print(f"cts_sim: error: --out {args.out} exists and is not a directory", file=sys.stderr)
        return 2
    res = None
    if args.replay is not None:  # judge a given path (the oracle's) instead of running a method
        from ..eval._oracle_replay import evaluate_path, load_path

        try:
            res = evaluate_path(sc, load_path(args.replay))
        except ScenarioError as exc:
            print(f"cts_sim: error: --replay: {exc}", file=sys.stderr)
            return 2
    bar = None
    if res is None and not args.no_progress and sc.steps >= 1000:
        from tqdm import tqdm

        bar = tqdm(total=sc.steps, desc=f"{sc.name} [{args.method}]", unit="step", file=sys.stderr, leave=False)

    def progress(t: int) -> None:
        if bar is not None:
            bar.n = t
            bar.refresh() if t % 200 == 0 else None

    if res is None:
        res = run(planner, sc.q0, sc.tolerance, progress, world=sc.world(planner.p.dt))
    if bar is not None:
        bar.close()
    m = metrics(sc.name, res, planner.p)
    if timing == "smooth":  # only then: the default output keeps its keys
        m["task_timing"], m["task_ramp_time"] = timing, ramp
    if args.out:
        try:
            write_outputs(args.out, sc, res, m)
        except OSError as exc:
            print(f"cts_sim: error: cannot write --out {args.out}: {exc.strerror or exc}", file=sys.stderr)
            return 2
    if args.json:
        print(json.dumps({k: v for k, v in m.items() if k != "params"}))
    else:
        print(human_summary(m))
        if args.out:
            print(f"  wrote {args.out}/metrics.json and plots")
    return 0 if m["success"] else 1


if __name__ == "__main__":
    sys.exit(main())
