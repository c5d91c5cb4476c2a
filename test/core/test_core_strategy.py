"""Section V: Algorithms 1 and 2 on constructed cases, and the bundled scenarios as measured.

The scenario expectations ("as measured") are of two kinds, marked on each assertion:
- independent: what the paper claims for its set-up (CTS passes, gradient projection collides, obstacle priority
  avoids the obstacle but loses the task), or a property checked by other means than the verdict under test
  (a swept re-check, the premise a scenario was built for). Such an assertion can fail if the code is wrong.
- pinned: what this code measured, copied from its own output (step counts of periods, which behaviour, where
  it differs from the paper). It only guards today's behaviour against unintended change; it is not evidence
  that the behaviour is right. Where it differs from the paper's claims the README says so.
None of them is tuned to pass.
"""
import numpy as np
import pytest
from conftest import first_trigger

from cts_ros.core.distance import Obstacle
from cts_ros.core.scenario import load_scenario
from cts_ros.core.strategy import run


@pytest.fixture(scope="module")
def planar():
    return load_scenario("planar_point")


def test_algorithm2_behaviour1_collides_then_behaviour2(planar):
    pl = planar.planner("cts")
    t, st = first_trigger(pl, planar.q0)
    assert st.hstar < pl.p.h_threshold
    dec = pl.decide(st.q, t, st)
    b1 = dec.tried[0]
    assert b1[0] == 1 and b1[1].ok and b1[1].gamma_s > 0 and b1[2] is True  # behaviour (1) collides
    # check that claim independently: roll behaviour (1) out and sweep every step
    ro = pl.rollout(st.q, t, b1[1].w1, st)
    assert ro.collision and ro.reason == "collision"
    assert dec.behavior == 2 and dec.choice.gamma_s < 0 and not dec.rollout.collision
    assert dec.rollout.tau >= 1
    # every rolled-out step keeps the task: J dq_s = 0
    for s, mo in zip([st] + dec.rollout.states[:-1], dec.rollout.motions):
        assert np.linalg.norm(s.J @ mo.dq_s) < 1e-10


def test_no_solution_is_a_result_not_an_exception(planar):
    sc = planar
    pl = sc.planner("cts")
    # a sphere straddling the end-effector's straight path: no self motion can keep the task and avoid it
    pl.field.set_obstacles([Obstacle("sphere", [2.5, 2.5, 0.0], radius=0.3)])
    res = run(pl, sc.q0, sc.tolerance)
    assert res.no_solution and not res.success and not res.collision
    assert res.no_solution_step is not None and res.no_solution_step < sc.steps
    assert res.summary()["no_solution"] is True


def test_self_motion_only_below_threshold_with_negative_gamma_h(planar):
    pl = planar.planner("cts")
    res = run(pl, planar.q0, planar.tolerance)
    for p in res.self_motion:
        s = p["start"]
        assert res.hstar[s] < pl.p.h_threshold
        assert res.gamma_h[s] < 0


def test_planar_point_as_measured(planar):
    cts = run(planar.planner("cts"), planar.q0, planar.tolerance)
    assert cts.success and not cts.collision and cts.hstar.min() > 0  # independent: the paper's claim
    assert any(p["behavior"] == 2 for p in cts.self_motion)  # independent: the paper's behaviour (2) solves it
    gp = run(planar.planner("gradient_projection"), planar.q0, planar.tolerance)
    assert gp.collision and not gp.success  # independent: the paper, methods that only increase the distance fail
    op = run(planar.planner("obstacle_priority"), planar.q0, planar.tolerance)
    # independent: avoids, loses the task (the paper); pinned: the 1.0 bound on how far off it ends
    assert not op.collision and not op.success and op.position_error.max() > 1.0


@pytest.fixture(scope="module")
def one_pole():
    return load_scenario("wam_one_pole")


def _baselines_as_measured(sc, op_error: float | None = None) -> None:
    """As the paper says of its WAM set-ups (independent): gradient projection collides; obstacle priority avoids
    the obstacle but loses the task (and, with ``op_error``, pinned: ends more than that far off the line)."""
    gp = run(sc.planner("gradient_projection"), sc.q0, sc.tolerance)
    assert gp.collision
    op = run(sc.planner("obstacle_priority"), sc.q0, sc.tolerance)
    assert not op.success and not op.collision
    if op_error is not None:
        assert op.position_error.max() > op_error


def test_wam_one_pole_as_measured(one_pole):
    sc = one_pole
    cts = run(sc.planner("cts"), sc.q0, sc.tolerance)
    assert cts.success and cts.hstar.min() > 0  # independent: the paper's claim
    assert [p["behavior"] for p in cts.self_motion] == [2]  # pinned: one behaviour (2) period, over the pole
    # pinned (differs from the paper): the paper's own look-ahead (note 9) ends in "no solution" here
    paper = run(sc.planner("cts", lookahead="paper"), sc.q0, sc.tolerance)
    assert paper.no_solution and not paper.collision
    _baselines_as_measured(sc, op_error=0.1)


def test_wam_two_poles_as_measured():
    sc = load_scenario("wam_two_poles")
    cts = run(sc.planner("cts"), sc.q0, sc.tolerance)
    # independent: the paper's claim; pinned: at least two self-motion periods
    assert cts.success and cts.hstar.min() > 0 and len(cts.self_motion) >= 2
    # pinned, differs from the paper (which reports a local minimum for plain gradient projection): GP succeeds
    gp = run(sc.planner("gradient_projection"), sc.q0, sc.tolerance)
    assert gp.success


def _task_only(sc):
    """Task motion alone: self motion never switches on (H* < H_th only at contact)."""
    return run(sc.planner("cts", h_threshold=1e-12), sc.q0, sc.tolerance)


def test_elbow_up_starts_are_trivial(one_pole):
    # pinned (note 12, as measured): from the elbow-up starts of wam_one_pole and wam_two_poles, task motion alone
    # already clears the poles, so those runs do not test the paper's claim (the _swivel scenarios do)
    for sc in (one_pole, load_scenario("wam_two_poles")):
        res = _task_only(sc)
        assert res.success and not res.self_motion and res.hstar.min() > 0, sc.name


@pytest.fixture(scope="module")
def one_pole_swivel():
    return load_scenario("wam_one_pole_swivel")


def test_wam_one_pole_swivel_as_measured(one_pole_swivel):
    sc = one_pole_swivel
    task_only = _task_only(sc)
    assert task_only.collision  # independent: the premise the scenario was built for (the paper's hard case)
    # pinned (differs from the paper): CTS (with or without our extensions) does not solve it, "no
    # collision-free solution"; independent: the arm stops short of the pole rather than hitting it
    for overrides in ({}, {"self_motion_stop": "threshold", "lookahead": "paper"}):
        cts = run(sc.planner("cts", **overrides), sc.q0, sc.tolerance)
        assert cts.no_solution and not cts.collision and cts.hstar.min() > 0, overrides
        assert all(p["behavior"] == 1 for p in cts.self_motion), overrides
    # pinned: a look-ahead over the whole rest of the task (note 5) instead of Delta = 1000 steps finds it,
    # through a behaviour (2) period; the paper's own Algorithm 2 with that look-ahead still does not
    to_end = run(sc.planner("cts", lookahead_steps=sc.steps), sc.q0, sc.tolerance)
    assert to_end.success and to_end.hstar.min() > 0
    assert any(p["behavior"] == 2 for p in to_end.self_motion)
    printed = run(sc.planner("cts", lookahead_steps=sc.steps, self_motion_stop="threshold", lookahead="paper"),
                  sc.q0, sc.tolerance)
    assert printed.no_solution and not printed.collision
    _baselines_as_measured(sc, op_error=0.1)


def test_wam_two_poles_swivel_as_measured():
    sc = load_scenario("wam_two_poles_swivel")
    assert _task_only(sc).collision  # independent: the premise the scenario was built for
    # independent, agrees with the paper: gradient projection collides, CTS passes with a behaviour (2) period
    for overrides in ({}, {"self_motion_stop": "threshold", "lookahead": "paper"}):
        cts = run(sc.planner("cts", **overrides), sc.q0, sc.tolerance)
        assert cts.success and cts.hstar.min() > 0, overrides
        assert any(p["behavior"] == 2 for p in cts.self_motion), overrides
    _baselines_as_measured(sc)


def test_joint_limits_hold_and_infeasible_task_is_reported(one_pole):
    sc = one_pole
    pl = sc.planner("cts")
    pl.field.set_obstacles([])  # only the limits matter here
    pl.traj = type(pl.traj)("pose", pl.traj.start, type(pl.traj.goal)(pl.traj.goal.rotation, np.array([1.6, 0, 0.5])),
                            2000)
    res = run(pl, sc.q0, sc.tolerance)
    assert not res.success
    assert res.limited_steps > 0
    assert np.all(res.q >= sc.robot.lower - 1e-12) and np.all(res.q <= sc.robot.upper + 1e-12)
    steps = np.abs(np.diff(res.q, axis=0))
    assert np.all(steps <= pl.step_limit + 1e-12)
