"""The decision-latency levers (issue 12) keep every decision: light states far from obstacles (``Planner.advance``),
behaviour (2) in a helper process (``BehaviourHelper``), and abandoning a superseded decision (``interrupt``)."""
from __future__ import annotations

import numpy as np
import pytest

from cts_ros.controller.worker import Anticipator, BehaviourHelper, Job, Superseded, interrupt_check
from cts_ros.core.scenario import load_scenario
from cts_ros.core.strategy import LIGHT_SLACK, run


def _decision_state(name: str):
    """The scenario's planner and its first decision's (t, q), from a cts run."""
    sc = load_scenario(name)
    pl = sc.planner("cts")
    res = run(pl, sc.q0, sc.tolerance)
    t = res.self_motion[0]["start"]
    return sc, pl, t, res.q[t].copy()


def test_light_nested_run_is_the_full_run():
    """The trajectory look-ahead's nested run with light states: the same configurations and outcome (from the end
    of the run's first self-motion period, where the greedy strategy goes on to the goal)."""
    sc = load_scenario("wam_one_pole")
    pl = sc.planner("cts")
    res = run(pl, sc.q0, sc.tolerance)
    t = res.self_motion[0]["end"] + 1
    q = res.q[t].copy()
    outs = []
    for light in (False, True):
        nested = sc.planner("cts", lookahead="paper")
        nested.behaviors = (1,)
        nested.light_far = light
        outs.append(run(nested, q, t0=t, track_error=False))
    full, light = outs
    assert np.array_equal(full.q, light.q)
    assert (full.collision, full.no_solution, full.singular, full.self_motion) == \
        (light.collision, light.no_solution, light.singular, light.self_motion)
    # it did go light somewhere (the run is not the full one by accident) ...
    assert np.isinf(light.d).all(axis=1).any()
    # ... and only where the full run's H* is at least H_th
    assert (full.hstar[np.isinf(light.d).all(axis=1)] >= pl.p.h_threshold).all()
    assert full.task_completed and not full.collision


def test_light_state_kinematics_are_evaluates():
    sc = load_scenario("wam_two_poles")
    pl = sc.planner("cts")
    full = pl.evaluate(sc.q0)
    light = pl.field.light_state(sc.q0, 0.0)
    assert light.light and not full.light
    assert np.array_equal(full.J, light.J)
    assert np.array_equal(full.tip.homogeneous, light.tip.homogeneous)
    assert pl.field.evaluated_hstar(sc.q0) == full.hstar


def test_advance_is_full_near_an_obstacle_and_without_light_far():
    sc = load_scenario("wam_one_pole")
    pl = sc.planner("cts")
    st = pl.evaluate(sc.q0)
    q1 = sc.q0 + 1e-4
    assert not pl.advance(st, q1).light  # light_far off: always full
    pl.light_far = True
    pl.p.h_threshold = st.hstar / 2  # (the start is 0.05 m from the pole)
    bound = st.hstar - LIGHT_SLACK - float(pl.robot.reach.dot(np.abs(q1 - sc.q0)))
    assert bound >= pl.p.h_threshold
    light = pl.advance(st, q1)
    assert light.light and light.hstar == bound
    pl.p.h_threshold = st.hstar  # now within the bound: full
    assert not pl.advance(st, q1).light


def _anticipate(name: str, helper: BehaviourHelper | None) -> list:
    sc = load_scenario(name)
    params = sc.planner("cts").p
    published = []
    eng = Anticipator(sc.robot, params, lambda: 0, lambda g, r: published.append(r) or True,
                      lambda g, j, t, force=False: True, lambda g: True, helper)
    eng.run(Job(1, 1, sc.obstacles, sc.trajectory(), 0, sc.q0.copy()), 1)
    return [(r.t, r.behavior, r.w1, r.w1_prime, r.tau, r.reason, r.q.tobytes()) for r in published]


@pytest.mark.parametrize("name", ["wam_one_pole", "wam_two_poles_swivel"])
def test_parallel_behaviours_give_the_sequential_decisions(name):
    """With behaviour (2) rolled out in the helper process, the anticipation publishes exactly the sequential
    decisions (wam_one_pole's first decision takes behaviour (2), wam_two_poles_swivel's take (1) and (2))."""
    sc = load_scenario(name)
    seq = _anticipate(name, None)
    helper = BehaviourHelper(("wam7", None, None), sc.robot.velocity_limit)
    try:
        par = _anticipate(name, helper)
        assert helper.failed is None
        assert helper.asked >= len(seq) and helper.used >= 1
    finally:
        helper.close()
    assert par == seq
    assert seq and {b for _, b, *_ in seq} >= {2}


def test_interrupt_abandons_a_decision():
    sc, pl, t, q = _decision_state("wam_one_pole")
    calls = [0]

    def wanted() -> bool:
        calls[0] += 1
        return calls[0] < 5

    pl.interrupt = interrupt_check(wanted)
    with pytest.raises(Superseded):
        pl.decide(q, t)
    pl.interrupt = None
    assert pl.decide(q, t).behavior in (1, 2)  # and without it, the decision is made


@pytest.mark.parametrize("name", ["wam_two_poles_swivel", "wam_one_pole_moving"])
def test_memoized_behaviour_1_gives_the_same_run(name):
    """Behaviour (1) taken from the trajectory look-ahead's nested runs: the same run as computing it afresh (and
    it is taken at least once on the static scenario; the moving one changes the world at every decision)."""
    sc = load_scenario(name)
    out = []
    for memo in (False, True):
        pl = sc.planner("cts")
        pl.memoize = memo
        res = run(pl, sc.q0, sc.tolerance, world=sc.world(pl.p.dt))
        out.append((res, pl.memo_hits))
    (a, _), (b, hits) = out
    assert np.array_equal(a.q, b.q) and np.array_equal(a.gamma_h, b.gamma_h)
    assert np.array_equal(a.w1, b.w1, equal_nan=True)
    assert a.self_motion == b.self_motion and a.success == b.success
    if sc.world() is None:
        assert hits >= 1
