"""cts_eval: the randomized benchmark of CTS against gradient projection, obstacle priority and pink's barrier IK.

    cts_eval [--robot wam7] [--cases N] [--seed S] [--methods m1,m2,...] [--jobs J] [--out DIR] [--json]
             [--sweep k|w1_factor] [--sweep-methods cts,...] [--steps N] [--budget S] [--export N]

Generates N cases from the seed (cts_ros.eval.cases), runs every case x method over J processes and writes
DIR/results.csv, DIR/summary.json, DIR/results.md and plots. Resumable: finished cases and runs are read back from
DIR, so the same command continues a stopped run (or extends it with more cases or methods). ``--export N`` writes
the first N cases as scenario YAML files into DIR/scenarios (for ``cts_sim DIR/scenarios/case_0003.yaml``) and
runs nothing. ``--json`` prints summary.json as one object.

Exit codes: 0 done, 2 bad usage or a DIR made with another seed or other generation settings.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import replace
from pathlib import Path

from ..errors import ScenarioError
from ..eval import methods as M
from ..eval.cases import GenConfig, write_yaml
from ..eval.report import write_report
from ..eval.runner import BUDGET_FACTOR, ORACLE, generate, run_all


def _methods(text: str) -> list[str]:
    out = [m.strip() for m in text.split(",") if m.strip()]
    for m in out:
        M.parse(m)  # ValueError names a bad one
    return out


def build_parser() -> argparse.ArgumentParser:
    """The command line (doc/eval.md lists every option)."""
    ap = argparse.ArgumentParser(prog="cts_eval", description="Randomized benchmark of CTS and the alternatives.")
    ap.add_argument("--robot", default="wam7", choices=["wam7"], help="the arm (the generator knows the WAM)")
    ap.add_argument("--cases", type=int, default=20, help="number of cases (default 20)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", default=",".join(M.DEFAULT_METHODS),
                    help=f"comma-separated (default all: {','.join(M.DEFAULT_METHODS)}); a name may set knobs: "
                         "cts@k=0.03")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="processes (default: all cores)")
    ap.add_argument("--out", type=Path, default=Path("out/eval"), help="results directory (default out/eval)")
    ap.add_argument("--json", action="store_true", help="print summary.json as one JSON object")
    ap.add_argument("--sweep", action="append", default=[], choices=sorted(M.SWEEPS),
                    help="also run --sweep-methods over a grid of this knob: k on 0.001..0.3 (log), w1_factor "
                         "on 1.25..16")
    ap.add_argument("--sweep-methods", default="cts", help="the methods swept (default cts)")
    ap.add_argument("--steps", type=int, default=GenConfig.steps,
                    help=f"steps per task (default {GenConfig.steps}, the paper's; shorter for quick runs)")
    ap.add_argument("--budget", type=float, default=None,
                    help="CPU seconds per case x method before the run stops and counts as failed (default "
                         f"{BUDGET_FACTOR:g} x the task's duration, steps x dt: 60 s for 6000 steps of 2 ms)")
    ap.add_argument("--no-oracle", action="store_true", help="skip the feasibility oracle")
    ap.add_argument("--no-plots", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--export", type=int, metavar="N", help="write the first N cases as scenario YAML files into "
                    "DIR/scenarios and run nothing")
    return ap


def main(argv: list[str] | None = None) -> int:
    """``cts_eval``: exit status 0 (done) or 2 (bad usage or input)."""
    ap = build_parser()
    args = ap.parse_args(argv)
    try:
        methods = _methods(args.methods)
        swept = _methods(args.sweep_methods) if args.sweep else []
        if args.cases < 1 or args.jobs < 1 or args.steps < 1 or (args.budget is not None and not args.budget > 0):
            raise ValueError("--cases, --jobs, --steps and --budget must be positive")
        if args.export is not None and args.export < 1:
            raise ValueError("--export needs N >= 1")
    except ValueError as exc:
        print(f"cts_eval: error: {exc}", file=sys.stderr)
        return 2
    for key in args.sweep:
        for base in swept:
            methods += [M.sweep_name(base, key, v) for v in M.SWEEPS[key] if M.sweep_name(base, key, v) not in methods]
    cfg = replace(GenConfig(), robot=args.robot, steps=args.steps)
    bar = not args.no_progress
    try:
        cases = generate(args.out, args.export or args.cases, args.seed, cfg, args.jobs, bar)
    except (ValueError, ScenarioError) as exc:
        print(f"cts_eval: error: {exc}", file=sys.stderr)
        return 2
    if args.export is not None:
        for c in cases:
            write_yaml(c.doc, args.out / "scenarios" / f"{c.id}.yaml",
                       f"cts_eval --seed {args.seed} --steps {args.steps}, {c.id}: {c.doc['description']}\n"
                       f"The cts knobs are the paper's (method cts); other methods: cts_sim --method M "
                       f"--set KEY=VALUE (see doc/eval.md).")
        print(f"wrote {len(cases)} scenario(s) to {args.out / 'scenarios'}", file=sys.stderr)
        return 0
    runs = methods + ([] if args.no_oracle else [ORACLE])
    records = run_all(args.out, cases, runs, args.jobs, args.budget, bar)
    summary = write_report(args.out, cases, methods, records, with_plots=not args.no_plots)
    if args.json:
        print(json.dumps(json.loads((args.out / "summary.json").read_text())))
    else:
        print((args.out / "results.md").read_text())
        print(f"wrote {', '.join(summary['files'])} to {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
