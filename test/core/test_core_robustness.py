"""Robustness of the core on paths the bundled scenarios do not take: both behaviours colliding, no weight with
the requested sign, a singular task Jacobian, contact inside a step, joint limits, redundancy r > 1, and the
scenario checks that turn bad input into one-line ScenarioErrors."""
import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
from conftest import first_trigger
import yaml

from cts_ros.core import cts
from cts_ros.core.distance import DistanceField, Obstacle
from cts_ros.core.model import load_robot
from cts_ros.core.scenario import Scenario, ScenarioError, load_scenario, resolve
from cts_ros.core.strategy import CTSParams, Planner, run
from cts_ros.core.trajectory import LineTrajectory


@pytest.fixture(scope="module")
def planar():
    return load_scenario("planar_point")


# --- Algorithm 1: "no solution" and why ---------------------------------------------------------------------

def test_both_behaviour_rollouts_collide_is_no_solution(planar):
    # planar_point's point, plus a second point near where behaviour (2)'s rollout took link 2 (found by placing
    # points on that rollout's links; all of (2.6-2.69, 1.1-1.2) behave alike): now behaviour (1)
    # runs into the first point and behaviour (2) into the second, within the look-ahead
    pl = planar.planner("cts")
    pl.field.set_obstacles([Obstacle("point", [3.0, 1.0, 0.0]), Obstacle("point", [2.6, 1.15, 0.0])])
    res = run(pl, planar.q0, planar.tolerance)
    assert res.no_solution and not res.collision and not res.success and not res.task_completed
    assert res.no_solution_reason == "both rollouts collide"
    assert res.failure_reason == f"no collision-free solution at step {res.no_solution_step}: both rollouts collide"
    # check the claim independently at the state where the run stopped: both weights are valid and both
    # rollouts, swept step by step, collide
    t = res.no_solution_step
    st = pl.evaluate(res.q[-1])
    dec = pl.decide(st.q, t, st)
    assert dec.no_solution and dec.reason == "both rollouts collide"
    assert [(b, c.ok, hit) for b, c, hit in dec.tried] == [(1, True, True), (2, True, True)]
    for b, c, _ in dec.tried:
        assert np.sign(c.gamma_s) == (1 if b == 1 else -1)
        ro = pl.rollout(st.q, t, c.w1, st)
        assert ro.collision and ro.reason == "collision" and ro.tau < pl.p.lookahead_steps


def test_no_weight_with_the_sign_is_not_labelled_a_collision(planar):
    # a sphere on the end-effector's path: behaviour (1)'s rollout collides, and for behaviour (2) no positive
    # w1 gives Gamma_s < 0 (w1' <= 0): that is not a collision and is not reported as one
    pl = planar.planner("cts")
    pl.field.set_obstacles([Obstacle("sphere", [2.5, 2.5, 0.0], radius=0.3)])
    res = run(pl, planar.q0, planar.tolerance)
    assert res.no_solution and not res.collision
    st = pl.evaluate(res.q[-1])
    dec = pl.decide(st.q, res.no_solution_step, st)
    (b1, c1, hit1), (b2, c2, hit2) = dec.tried  # the (behaviour, choice, collided) shape is kept
    assert (b1, c1.ok, hit1) == (1, True, True)
    assert (b2, c2.ok, hit2) == (2, False, False)
    assert c2.w1_prime <= 0 and math.isnan(c2.w1) and "no weight gives the requested sign" in c2.reason
    assert dec.reason == "behaviour (1): the rollout collides; behaviour (2): no weight gives the requested sign"
    assert res.no_solution_reason == dec.reason and dec.reason in res.failure_reason


def test_no_weight_for_either_behaviour(planar):
    # grad H* orthogonal to every self motion (here: zero): Gamma_s = 0 for every w1, neither sign is reachable
    pl = planar.planner("cts")
    t, st = first_trigger(pl, planar.q0)
    real = pl.weight_choice
    pl.weight_choice = lambda s, u, sign: cts.choose_w1(s.J, s.grad_h, np.zeros_like(s.grad_hstar), pl.p.k, sign,
                                                        pl.p.w1_factor, pl.p.weight_joint)
    dec = pl.decide(st.q, t, st)
    pl.weight_choice = real
    assert dec.no_solution and [(b, c.ok, hit) for b, c, hit in dec.tried] == [(1, False, False), (2, False, False)]
    assert dec.reason == "no weight gives the requested sign"


def test_a_solution_has_no_reason(planar):
    pl = planar.planner("cts")
    t, st = first_trigger(pl, planar.q0)
    dec = pl.decide(st.q, t, st)
    assert not dec.no_solution and dec.reason == ""


# --- redundancy r > 1 end to end ------------------------------------------------------------------------------

def test_wam_position_task_r4_end_to_end():
    # wam_one_pole with a position task (m = 3, r = 4): start at the scenario's configuration, same obstacles,
    # same CTS knobs, the end-effector point along the same line
    base = load_scenario("wam_one_pole")
    robot = load_robot("wam7", task="position")
    assert robot.n - robot.m == 4
    start = robot.task_vector(robot.tip_pose(base.q0))
    sc = Scenario("wam_one_pole_position", robot, base.obstacles, base.params, base.q0.copy(), start,
                  np.array([0.5, -0.5, 0.5]), base.steps, base.tolerance)
    pl = sc.planner()
    res = run(pl, sc.q0, sc.tolerance)
    assert res.success and res.task_completed and not res.collision and not res.no_solution
    assert res.min_clearance > 0 and res.failure_reason is None
    assert res.self_motion
    # cts.choose_w1's r > 1 generalization: one weight on joint weight_joint; w1 = 1 (N2 = I) for behaviour (1)
    # when that already gives Gamma_s > 0 (w1' then not computed: nan), otherwise w1 on the log grid
    # 10^[-4 .. 4] (81 points) with the requested sign, and w1' the sign change nearest 1 (geometric mean of two
    # neighbouring grid points), nan if Gamma_s does not change sign on the grid
    grid = np.logspace(-4, 4, 81)
    mids = np.sqrt(grid[:-1] * grid[1:])
    for p in res.self_motion:
        s, b, w1, wp = p["start"], p["behavior"], p["w1"], p["w1_prime"]
        if w1 == 1.0 and b == 1:
            assert math.isnan(wp)
        else:
            assert np.isclose(grid, w1, rtol=1e-12).any()
            assert math.isnan(wp) or np.isclose(mids, wp, rtol=1e-12).any()
        # the period's weight is choose_w1's at the period's first state, and its Gamma_s has the behaviour's sign
        st = pl.evaluate(res.q[s])
        ch = pl.weight_choice(st, s, 1 if b == 1 else -1)
        assert ch.ok and ch.w1 == w1 and (ch.w1_prime == wp or (math.isnan(ch.w1_prime) and math.isnan(wp)))
        assert np.sign(res.gamma_s[s]) == (1 if b == 1 else -1)
        assert np.all(res.w1[s:p["end"] + 1] == w1)
    # the self motion keeps the task: the end-effector point stays on the line
    assert res.position_error.max() <= sc.tolerance[0]


# --- run results: singular Jacobian, contact inside a step, joint limits, no obstacles --------------------

@pytest.mark.filterwarnings("ignore:invalid value encountered in inv")  # pytest resets cts.py's filter
def test_singular_task_jacobian_is_a_result_not_an_exception():
    # wam7 pose task at q = 0 (the arm straight up): J J^T is singular
    robot = load_robot("wam7")
    q0 = np.zeros(7)
    start = robot.tip_pose(q0)
    goal = pin.SE3(start.rotation, start.translation + np.array([0.0, 0.0, -0.1]))
    for obstacles in ([], [Obstacle("point", [1.0, 1.0, 0.0])]):
        for method in ("cts", "gradient_projection"):
            params = CTSParams(method=method)
            pl = Planner(robot, DistanceField(robot, obstacles), params, LineTrajectory("pose", start, goal, 10))
            res = run(pl, q0)
            assert res.singular and res.singular_step == 0 and not res.success and not res.task_completed
            assert not res.collision and not res.no_solution
            assert res.failure_reason == "singular task Jacobian at step 0"
            s = res.summary()
            assert s["singular"] is True and s["singular_step"] == 0 and s["steps"] == 0


def test_contact_inside_a_step_is_in_min_clearance(planar):
    # one big step whose end-effector passes through a point halfway: both end configurations are clear, the
    # swept check finds the contact in between, and min_clearance reports it (not the endpoints' H*)
    q0 = np.array([0.3, 0.4, 0.4, 0.4])  # spread out: the tip is far from the other links
    start = planar.robot.task_vector(planar.robot.tip_pose(q0))
    sc = dataclasses.replace(planar, q0=q0, start=start, goal=start + np.array([0.0, 0.5, 0.0]), steps=1)
    pl = sc.planner("cts", h_threshold=1e-3, velocity_limit_scale=1000.0)
    st = pl.evaluate(sc.q0)
    q1 = sc.q0 + pl.motion(st, 0).dq
    mid = pl.robot.tip_pose((sc.q0 + q1) / 2).translation.copy()
    pl.field.set_obstacles([Obstacle("point", mid)])
    res = run(pl, sc.q0, sc.tolerance)
    assert res.collision and res.collision_step == 0
    assert res.hstar.min() > 0.05  # the configurations before and after the step are clear of it
    assert res.min_clearance <= pl.p.collision_margin + 1e-6  # the swept check's contact (tolerance 1e-6)
    assert res.summary()["min_clearance"] == res.min_clearance
    assert res.failure_reason == "collision at step 0"


def test_collision_reports_clearance_at_most_the_margin_plus_tolerance(planar):
    res = run(planar.planner("gradient_projection"), planar.q0, planar.tolerance)
    assert res.collision and res.min_clearance <= planar.params.collision_margin + 1e-6
    # a run that does not collide reports the min over its configurations, as before
    ok = run(planar.planner("cts"), planar.q0, planar.tolerance)
    assert not ok.collision and ok.min_clearance == float(ok.hstar.min())


def test_joint_limits_are_named_in_the_failure(planar):
    res = run(planar.planner("obstacle_priority"), planar.q0, planar.tolerance)
    assert res.task_completed and not res.success and res.limited_steps > 0
    assert res.failure_reason == f"task error above tolerance (joint limits clipped {res.limited_steps} steps)"
    assert res.summary()["failure_reason"] == res.failure_reason
    assert run(planar.planner("cts"), planar.q0, planar.tolerance).summary()["failure_reason"] is None


def test_no_obstacles_no_nearest_link(planar):
    pl = planar.planner("cts")
    pl.field.set_obstacles([])
    res = run(pl, planar.q0, planar.tolerance)
    s = res.summary()
    assert s["nearest_link"] == [] and math.isinf(s["min_clearance"])


def test_weight_joint_must_be_a_joint_of_the_robot(planar):
    with pytest.raises(ValueError, match="weight_joint must be an integer in \\[0, 3\\]"):
        planar.planner("cts", weight_joint=4)
    with pytest.raises(ValueError, match="weight_joint"):
        planar.planner("cts", weight_joint=-1)
    assert planar.planner("cts", weight_joint=3).p.weight_joint == 3


# --- scenario checks --------------------------------------------------------------------------------------

PLANAR = {"robot": "planar4", "steps": 10,
          "start": {"q": [0.0, math.pi / 2, math.pi / 2, math.pi / 2], "task": [0.0, 0.0, 3 * math.pi / 2]},
          "goal": [5.0, 5.0, math.pi / 4], "obstacles": [{"shape": "point", "position": [3.0, 1.0, 0.0]}]}


def write(tmp_path, doc, name="s.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(doc))
    return str(p)


def test_start_task_angle_is_compared_wrapped(tmp_path):
    assert load_scenario(write(tmp_path, PLANAR)).start[2] == pytest.approx(3 * math.pi / 2)
    plus_2pi = {**PLANAR, "start": {**PLANAR["start"], "task": [0.0, 0.0, 3 * math.pi / 2 + 2 * math.pi]}}
    assert load_scenario(write(tmp_path, plus_2pi)).start[2] == pytest.approx(3 * math.pi / 2 + 2 * math.pi)
    # off by pi: cos(3pi/2) = cos(pi/2) = 0, so a cos-only check accepted it
    for angle in (math.pi / 2, -3 * math.pi / 2, 5 * math.pi / 2):
        off = {**PLANAR, "start": {**PLANAR["start"], "task": [0.0, 0.0, angle]}}
        with pytest.raises(ScenarioError, match="start.task does not match start.q"):
            load_scenario(write(tmp_path, off))


@pytest.mark.parametrize("change, message", [
    ({"start": [0.0, 0.0, 3 * math.pi / 2]}, None),  # list-form start: IK from a zero seed
    ({"tolerance": 5}, "tolerance must be a mapping"),
    ({"start": {"q": [0.0, 1.57, 1.57, 100.0]}}, "start.q is outside the joint limits"),
    ({"cts": {"weight_joint": 4}}, "weight_joint must be an integer in [0, 3]"),
    ({"obstacles": [{"shape": "point", "position": [3.0, 1.0, 0.0], "rpy": [1.0, 2.0]}]},
     "obstacles[0].rpy must be 3 finite numbers"),
    ({"obstacles": [{"shape": "point", "position": [3.0, 1.0, 0.0], "rpy": [1.0, 2.0, float("nan")]}]},
     "obstacles[0].rpy must be 3 finite numbers"),
])
def test_scenario_input_errors_are_scenario_errors(tmp_path, change, message):
    doc = {**PLANAR, **change}
    if message is None:
        sc = load_scenario(write(tmp_path, doc))
        assert np.all(sc.q0 >= sc.robot.lower) and np.all(sc.q0 <= sc.robot.upper)
        return
    with pytest.raises(ScenarioError) as err:
        load_scenario(write(tmp_path, doc))
    assert message in str(err.value) and "\n" not in str(err.value)


def test_pose_start_rpy_must_be_three_numbers(tmp_path):
    doc = yaml.safe_load((resolve("wam_one_pole")).read_text())
    doc["start"]["rpy"] = [3.14, 0.0]
    with pytest.raises(ScenarioError, match="start.rpy must be 3 finite numbers"):
        load_scenario(write(tmp_path, doc))
    doc = yaml.safe_load((resolve("wam_one_pole")).read_text())
    doc["goal"]["rpy"] = "up"
    with pytest.raises(ScenarioError, match="goal.rpy must be 3 finite numbers"):
        load_scenario(write(tmp_path, doc))
