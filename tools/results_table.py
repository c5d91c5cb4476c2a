#!/usr/bin/env python3
"""Regenerate the README's results tables: every bundled paper scenario x method offline, plus the paper-faithful
CTS variant; with --full-stack also every WAM scenario x method through the whole stack (cts_demo: controller +
wam_driver + simulated WAM as processes over DDS; needs the colcon install sourced). Prints markdown tables (and,
with --json, the raw metrics).

    .venv/bin/python tools/results_table.py [--json] [--full-stack [--out DIR]]
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cts_ros.core.scenario import load_scenario  # noqa: E402
from cts_ros.core.strategy import run  # noqa: E402

SCENARIOS = ("planar_point", "wam_one_pole", "wam_two_poles", "wam_one_pole_swivel", "wam_two_poles_swivel")
PAPER = {"lookahead": "paper", "self_motion_stop": "threshold"}  # the paper's Algorithm 2 as printed
VARIANTS = [
    ("cts", {"h_threshold": 1e-12}, "task motion only"),  # self motion never on: is the scenario trivial (note 12)?
    ("cts", {}, "cts (scenario defaults)"),
    ("cts", PAPER, "cts, paper as printed"),
    # note 5 (Delta not given): look ahead over the whole rest of the task instead of the scenario's Delta
    ("cts", {"lookahead_steps": "rest of the task"}, "cts, scenario defaults with Δ = rest of the task"),
    ("gradient_projection", {}, "gradient_projection"),
    ("gradient_projection_threshold", {}, "gradient_projection_threshold"),
    ("obstacle_priority", {}, "obstacle_priority"),
]


SENSITIVITY = [{}, {"k": 0.003}, {"k": 0.03}, {"k": 0.1}, {"k": 0.3}, {"w1_factor": 2.0}, {"w1_factor": 10.0},
               {"delta": 0.01}, {"delta": 0.1}, {"delta": 0.5}, {"lookahead_steps": 3000}]


def describe(res) -> str:
    if res.collision:
        return f"**collision** (step {res.collision_step})"
    if res.no_solution:
        return f"no solution (step {res.no_solution_step})"
    if res.success:
        return "yes"
    return "no (task error)" if res.task_completed else "no (not completed)"


def periods(res) -> str:
    sm = res.self_motion
    if not sm:
        return "none"
    b = [p["behavior"] for p in sm]
    first = sm[0]
    return f"{len(sm)}: (1)x{b.count(1)}, (2)x{b.count(2)}; first {first['start']}-{first['end']} b{first['behavior']}"


# planar4 has no driver: the full stack is the WAM's
FULL_STACK_SCENARIOS = ("wam_one_pole", "wam_two_poles", "wam_one_pole_swivel", "wam_two_poles_swivel")
FULL_STACK_METHODS = ("cts", "gradient_projection", "obstacle_priority")


def full_stack_row(name: str, method: str, r: dict) -> str:
    verdict = "yes" if r["success"] else f"no ({r['why']})"
    per = r.get("periods") or []
    b = [p[2] for p in per]
    if not per:
        periods_ = "none"
    elif method == "cts":
        periods_ = f"{len(per)}: (1)x{b.count(1)}, (2)x{b.count(2)}"
    else:
        periods_ = f"{len(per)} (always-on / below H_th)"

    def f(key: str) -> str:
        v = r.get(key)
        return "—" if v is None else f"{v:.3g} m"
    return (f"| {name} | {method} | {verdict} | {f('min_clearance_task')} | {f('max_position_error')} | "
            f"{f('measured_final_position_error')} | {periods_} | {r.get('decision_wait_ticks', 0)} |")


def full_stack(out: Path, timeout: float) -> tuple[list[str], list[dict]]:
    """Each WAM scenario x method through cts_demo; the figures are the ones cts_demo measured from the topics."""
    rows, raw = [], []
    for k, name in enumerate(FULL_STACK_SCENARIOS):
        for j, method in enumerate(FULL_STACK_METHODS):
            d = out / f"{name}_{method}"
            cmd = [sys.executable, "-m", "cts_ros.demo", name, "--method", method, "--out", str(d),
                   "--no-record", "--no-plots", "--timeout", str(timeout), "--domain-id", str(60 + 3 * k + j)]
            env = {**os.environ, "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}
            proc = subprocess.run(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            (out / f"{name}_{method}.log").write_text(proc.stdout)
            try:
                r = json.loads((d / "summary.json").read_text())
            except (OSError, ValueError):
                rows.append(f"| {name} | {method} | demo ended without a summary (exit {proc.returncode}) | | | | | |")
                continue
            raw.append(r)
            rows.append(full_stack_row(name, method, r))
    return rows, raw


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--full-stack", action="store_true", help="also run the WAM scenarios through cts_demo")
    ap.add_argument("--out", type=Path, default=Path("results_full_stack"), help="cts_demo output (--full-stack)")
    ap.add_argument("--timeout", type=float, default=600.0, help="s per cts_demo run (--full-stack)")
    args = ap.parse_args(argv)
    rows, raw = [], []
    for name in SCENARIOS:
        sc = load_scenario(name)
        unit = "" if sc.robot.task == "planar" else " m"
        for method, overrides, label in VARIANTS:
            if method == "cts" and overrides is PAPER and all(getattr(sc.params, k) == v for k, v in overrides.items()):
                continue  # the scenario already runs the paper variant
            ov = {k: (sc.steps if v == "rest of the task" else v) for k, v in overrides.items()}
            res = run(sc.planner(method, **ov), sc.q0, sc.tolerance)
            s = res.summary()
            raw.append({"scenario": name, "variant": label, **s})
            rows.append(f"| {name} | {label} | {describe(res)} | {s['min_clearance']:.3g}{unit} | "
                        f"{s['max_position_error']:.2g}{unit} | {periods(res)} |")
    print("| scenario | method | success | min clearance | max task error (position) | self-motion periods |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    print("\nSensitivity on wam_one_pole_swivel (CTS, scenario defaults with one value changed; a study of how "
          "narrow the working range is, not a tuning: the bundled scenario keeps the paper's values):\n")
    print("| change | success | min clearance | max task error (position) | self-motion periods |")
    print("|---|---|---|---|---|")
    sc = load_scenario("wam_one_pole_swivel")
    for overrides in SENSITIVITY:
        res = run(sc.planner("cts", **overrides), sc.q0, sc.tolerance)
        s = res.summary()
        raw.append({"scenario": sc.name, "variant": f"sensitivity {overrides}", **s})
        label = ", ".join(f"{k} = {v}" for k, v in overrides.items()) or "none (k = 0.01, w1_factor = 4, delta = 0.001)"
        print(f"| {label} | {describe(res)} | {s['min_clearance']:.3g} m | {s['max_position_error']:.2g} m | "
              f"{periods(res)} |")
    if args.full_stack:
        args.out.mkdir(parents=True, exist_ok=True)
        fs_rows, fs_raw = full_stack(args.out, args.timeout)
        raw += fs_raw
        print("\nThrough the full stack (cts_demo; min clearance and task error from the recorded joint_states, "
              "task phase):\n")
        print("| scenario | method | success | min clearance | max task error (position) | final tip error | "
              "self-motion periods | loop waited for decisions (ticks) |")
        print("|---|---|---|---|---|---|---|---|")
        print("\n".join(fs_rows))
    if args.json:
        print(json.dumps(raw, default=lambda o: None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
