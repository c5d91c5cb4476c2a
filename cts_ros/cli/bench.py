"""cts_bench: time the CTS control step, gradient projection, and rollout throughput on wam7 with two poles.

    cts_bench [--json] [--samples N]
    cts_bench --decisions [SCENARIO ...] [--repeats N] [--no-parallel]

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


def _decision_states(sc) -> list:
    """The top-level decisions of a cts run of ``sc`` (each self-motion period starts with one): (t, q, the
    obstacles' positions then) each, in order (a moving world's look-ahead sees them frozen, the default)."""
    pl = sc.planner("cts")
    world = sc.world(pl.p.dt)
    res = run(pl, sc.q0, sc.tolerance, world=world)
    pos = np.array([o.position for o in sc.obstacles]).reshape(-1, 3)
    return [(p["start"], res.q[p["start"]].copy(), world.at_step(p["start"]) if world is not None else pos)
            for p in res.self_motion]


def bench_decisions(names: list[str], repeats: int = 1, parallel: bool = True) -> dict:
    """Algorithm 1's decisions of each scenario's cts run, replayed in order on one planner per variant, timed:
    ``before`` (every nested step a full state, nothing memoized: the computation before issue 12's levers),
    ``after`` (light states, memoized behaviour (1)), and ``after_parallel`` (the same with behaviour (2) in a
    BehaviourHelper process; wall time, its CPU is the helper's too). Variants alternate per repeat, so the machine's
    load affects them alike; every variant's decisions are checked equal to ``before``'s."""
    from ..controller.worker import BehaviourHelper, Job
    from ..core.distance import DistanceField
    from ..core.strategy import Planner

    wall, cpu = time.perf_counter, time.process_time
    out: dict = {}
    helper = BehaviourHelper(("wam7", None, None), load_scenario("wam_one_pole").robot.velocity_limit) \
        if parallel else None
    try:
        for name in names:
            sc = load_scenario(name)
            states = _decision_states(sc)
            variants = ["before", "after"] + (["after_parallel"] if helper is not None else [])
            times = {v: {"wall_ms": [], "cpu_ms": []} for v in variants}
            ref = None
            for _ in range(repeats):
                for v in variants:
                    pl = Planner(sc.robot, DistanceField.from_params(sc.robot, sc.obstacles, sc.params), sc.params,
                                 sc.trajectory())
                    pl.light_tail = pl.memoize = v != "before"
                    got = []
                    for t, q, pos in states:
                        pl.field.set_obstacle_poses(pos)
                        st = pl.evaluate(q, t)
                        w0, c0 = wall(), cpu()
                        if v == "after_parallel":
                            job = Job(0, 0, pl.field.obstacles, pl.traj, t, q)
                            dec = helper.decide(pl, job, q, t, st)
                        else:
                            dec = pl.decide(q, t, st)
                        times[v]["wall_ms"].append((wall() - w0) * 1e3)
                        times[v]["cpu_ms"].append((cpu() - c0) * 1e3)
                        ro = dec.rollout
                        got.append((t, dec.behavior, dec.choice.w1 if dec.choice else None,
                                    ro.tau if ro else 0, ro.reason if ro else "", ro.q[-1].tobytes() if ro else b""))
                    if ref is None:
                        ref = got
                    elif got != ref:
                        raise RuntimeError(f"{name}: variant {v} decided differently from 'before'")
            out[name] = {"decisions": len(states), **{v: {k: _ms(a) for k, a in d.items()} for v, d in times.items()}}
    finally:
        if helper is not None:
            helper.close()
    out["load_average"] = list(os.getloadavg())
    return out


def _ms(a: list[float]) -> dict:
    x = np.array(a)
    return {"median": float(np.median(x)), "p99": float(np.percentile(x, 99)), "max": float(x.max()),
            "total": float(x.sum())}


def bench_steps(samples: int = 400) -> dict:
    """Per rollout step on wam_one_pole (in this process, interleaved): a full step (``evaluate`` + ``step`` with
    self motion), a task-motion step from a full state, and one from a light state (``light_state``)."""
    sc = load_scenario("wam_one_pole")
    pl = sc.planner("cts")
    ref = run(sc.planner("gradient_projection"), sc.q0, sc.tolerance)
    qs = ref.q[np.linspace(0, len(ref.q) - 1, samples).astype(int)]
    wall = time.perf_counter
    res: dict[str, list[float]] = {"self_motion_step_us": [], "task_step_us": [], "light_task_step_us": []}
    for i, q in enumerate(qs):
        t0 = wall()
        pl.step(pl.evaluate(q), i, 1.0, (i, None))
        t1 = wall()
        pl.step(pl.evaluate(q), i)
        t2 = wall()
        st = pl.field.light_state(q, 1.0)
        pl.step(st, i)
        t3 = wall()
        res["self_motion_step_us"].append((t1 - t0) * 1e6)
        res["task_step_us"].append((t2 - t1) * 1e6)
        res["light_task_step_us"].append((t3 - t2) * 1e6)
    return {k: float(np.median(v)) for k, v in res.items()}


def main(argv: list[str] | None = None) -> int:
    """``cts_bench`` (``--node``: node_bench): exit status."""
    ap = argparse.ArgumentParser(prog="cts_bench", description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--samples", type=int, default=3000)
    ap.add_argument("--node", action="store_true", help="benchmark the controller node instead (node_bench)")
    ap.add_argument("--decisions", nargs="*", metavar="SCENARIO",
                    help="time Algorithm 1's decisions of these scenarios' cts runs (default: the WAM ones) before and "
                         "after issue 12's levers, and the rollout step kinds (JSON)")
    ap.add_argument("--repeats", type=int, default=1, help="with --decisions: rounds of the variants")
    ap.add_argument("--no-parallel", action="store_true", help="with --decisions: no behaviour helper process")
    args, rest = ap.parse_known_args(argv)
    if args.decisions is not None:
        names = args.decisions or ["wam_one_pole", "wam_one_pole_swivel", "wam_two_poles", "wam_two_poles_swivel",
                                   "wam_one_pole_moving"]
        print(json.dumps({"steps_us_median": bench_steps(), **bench_decisions(names, args.repeats,
                                                                              not args.no_parallel)}, indent=1))
        return 0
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
