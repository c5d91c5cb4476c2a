#!/usr/bin/env python3
"""Regenerate the README's offline results table: every bundled paper scenario x method, plus the paper-faithful
CTS variant. Prints a markdown table (and, with --json, the raw metrics).

    .venv/bin/python tools/results_table.py [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cts_ros.core.scenario import load_scenario  # noqa: E402
from cts_ros.core.strategy import run  # noqa: E402

SCENARIOS = ("planar_point", "wam_one_pole", "wam_two_poles")
PAPER = {"lookahead": "paper", "self_motion_stop": "threshold"}  # the paper's Algorithm 2 as printed
VARIANTS = [
    ("cts", {}, "cts (scenario defaults)"),
    ("cts", PAPER, "cts, paper as printed"),
    ("gradient_projection", {}, "gradient_projection"),
    ("gradient_projection_threshold", {}, "gradient_projection_threshold"),
    ("obstacle_priority", {}, "obstacle_priority"),
]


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


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows, raw = [], []
    for name in SCENARIOS:
        sc = load_scenario(name)
        unit = "" if sc.robot.task == "planar" else " m"
        for method, overrides, label in VARIANTS:
            if method == "cts" and overrides and all(getattr(sc.params, k) == v for k, v in overrides.items()):
                continue  # the scenario already runs the paper variant
            res = run(sc.planner(method, **overrides), sc.q0, sc.tolerance)
            s = res.summary()
            raw.append({"scenario": name, "variant": label, **s})
            rows.append(f"| {name} | {label} | {describe(res)} | {s['min_clearance']:.3g}{unit} | "
                        f"{s['max_position_error']:.2g}{unit} | {periods(res)} |")
    print("| scenario | method | success | min clearance | max task error (position) | self-motion periods |")
    print("|---|---|---|---|---|---|")
    print("\n".join(rows))
    if args.json:
        print(json.dumps(raw, default=lambda o: None))
    return 0


if __name__ == "__main__":
    sys.exit(main())
