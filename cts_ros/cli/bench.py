"""cts_bench: time the CTS control step, gradient projection, and rollout throughput on wam7 with two poles.

    cts_bench [--json] [--samples N]

A CTS control step = one kinematics/distance/gradient pass (DistanceField.evaluate) + task motion + the choice
of w1 for behaviour (1) + self motion + indicators + limits; a GP step = the same pass + task motion + plain
gradient projection. Both run in this process on the same configurations, so their ratio is meaningful.
(`cts_bench --node` is the controller benchmark: see `node_bench`.)
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from ..core.scenario import load_scenario
from ..core.strategy import run


def _stats(samples_s: list[float]) -> dict:
    a = np.array(samples_s) * 1e6
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean())}


def bench(samples: int = 3000) -> dict:
    """CTS and GP control steps timed on ``samples`` configurations of a GP run, and the rollout rates."""
    sc = load_scenario("wam_two_poles")
    cts = sc.planner("cts")
    gp = sc.planner("gradient_projection")
    # configurations along a real run, so the distances are the ones a controller sees
    ref = run(sc.planner("gradient_projection"), sc.q0, sc.tolerance)
    qs = ref.q[np.linspace(0, len(ref.q) - 1, samples).astype(int)]

    def cts_step(q, t):
        st = cts.evaluate(q)
        ch = cts.weight_choice(st, t, +1)
        return cts.motion(st, t, ch.w1 if ch.ok else None, self_motion=True)

    def gp_step(q, t):
        st = gp.evaluate(q)
        return gp.motion(st, t, None, self_motion=True)

    for f in (cts_step, gp_step):  # warm-up
        for q in qs[:50]:
            f(q, 0)
    t_cts, t_gp, c_cts, c_gp = [], [], [], []
    wall, cpu = time.perf_counter, time.thread_time
    for i, q in enumerate(qs):  # interleaved, so machine load affects both alike
        t0, c0 = wall(), cpu()
        cts_step(q, i)
        t1, c1 = wall(), cpu()
        gp_step(q, i)
        t2, c2 = wall(), cpu()
        t_cts.append(t1 - t0)
        t_gp.append(t2 - t1)
        c_cts.append(c1 - c0)
        c_gp.append(c2 - c1)
    out = {"cts_step_us": _stats(t_cts), "gp_step_us": _stats(t_gp),
           # thread CPU time: what the step costs, without the time other processes held the core
           "cts_step_cpu_us": _stats(c_cts), "gp_step_cpu_us": _stats(c_gp)}
    out["ratio_cts_gp"] = out["cts_step_us"]["median"] / out["gp_step_us"]["median"]
    out["load_average"] = list(os.getloadavg())
    rates, cpu_rates = {}, {}
    for grad in ("analytic", "fd"):
        pl = sc.planner("cts", gradient=grad, lookahead_steps=400 if grad == "analytic" else 100)
        st = pl.evaluate(sc.q0)
        key = "analytic" if grad == "analytic" else "finite_difference"
        t0, c0 = wall(), cpu()
        n = 0
        while wall() - t0 < 2.0:
            ro = pl.rollout(sc.q0, 0, 1.0, st)
            n += ro.tau
        rates[key] = n / (wall() - t0)
        cpu_rates[key] = n / (cpu() - c0)
    out["rollout_steps_per_s"] = rates
    out["rollout_steps_per_cpu_s"] = cpu_rates  # per second of this thread's CPU time
    out["targets"] = {"cts_step_us": {"median": 100, "p99": 300}, "ratio_cts_gp": 1.5, "rollout_steps_per_s": 10000}
    out["samples"] = samples
    return out


def main(argv: list[str] | None = None) -> int:
    """``cts_bench`` (``--node``: node_bench): exit status."""
    ap = argparse.ArgumentParser(prog="cts_bench", description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--node", action="store_true", help="benchmark the controller node instead (node_bench)")
    args, rest = ap.parse_known_args(argv)
    if args.node:
        from . import node_bench

        return node_bench.main(rest + (["--json"] if args.json else []))
    r = bench(args.samples)
    if args.json:
        print(json.dumps(r))
        return 0
    c, g = r["cts_step_us"], r["gp_step_us"]
    cc, gc = r["cts_step_cpu_us"], r["gp_step_cpu_us"]
    print(f"CTS step   median {c['median']:7.1f} us   p99 {c['p99']:7.1f} us   (target <= 100 / 300)"
          f"   CPU: {cc['median']:6.1f} / {cc['p99']:6.1f} us")
    print(f"GP step    median {g['median']:7.1f} us   p99 {g['p99']:7.1f} us"
          f"                      CPU: {gc['median']:6.1f} / {gc['p99']:6.1f} us")
    print(f"CTS / GP   {r['ratio_cts_gp']:.2f}                               (target <= 1.5)")
    ro = r["rollout_steps_per_s"]
    rc = r["rollout_steps_per_cpu_s"]
    print(f"rollout    {ro['analytic']:8.0f} steps/s analytic, {ro['finite_difference']:8.0f} steps/s finite difference"
          "   (target >= 10000)")
    print(f"           {rc['analytic']:8.0f} and {rc['finite_difference']:8.0f} steps per CPU second")
    print(f"load average {r['load_average'][0]:.1f} (other processes share these cores: wall times include them)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
