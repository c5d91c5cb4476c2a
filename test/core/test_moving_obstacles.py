"""Moving obstacles (issue 12, core/moving.py): the scenario schema, an obstacle's pose at a time, the tracker's
estimate, and the swept test of a step during which an obstacle moves."""
import textwrap

import numpy as np
import pinocchio as pin
import pytest
import yaml

from cts_ros.core.distance import DistanceField, Obstacle
from cts_ros.core.moving import (LinearPath, MovingWorld, ObstacleMotion, ObstacleTracker, deviation, plan_collides,
                                 swept_collision_moving)
from cts_ros.core.scenario import load_scenario, resolve
from cts_ros.core.strategy import run
from cts_ros.errors import ScenarioError

POLE = "{shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.35, -0.3, 0.0]"


def scenario_with(tmp_path, obstacle: str):
    text = textwrap.dedent(f"""\
        name: t
        robot: planar4
        steps: 10
        start: {{q: [0.0, 1.5707963267948966, 1.5707963267948966, 1.5707963267948966]}}
        goal: [0.1, 0.1, 4.7]
        obstacles:
          - {obstacle}
        """)
    path = tmp_path / "s.yaml"
    path.write_text(text)
    return load_scenario(str(path))


@pytest.mark.parametrize("motion, words", [
    ("motion: [0, 1, 0]", "must be a mapping"),
    ("motion: {}", "exactly one of velocity or waypoints"),
    ("motion: {velocity: [0, 1, 0], waypoints: []}", "exactly one of velocity or waypoints"),
    ("motion: {speed: 1}", "unknown keys ['speed']"),
    ("motion: {velocity: [0, 1]}", "obstacles[0].motion.velocity must be 3 finite numbers"),
    ("motion: {velocity: [0, .nan, 0]}", "velocity must be 3 finite numbers"),
    ("motion: {velocity: [0, 1, 0], until: -1}", "until must be a number of seconds > 0"),
    ("motion: {waypoints: [{t: 0, offset: [0, 0, 0]}], until: 2}", "until goes with velocity"),
    ("motion: {waypoints: [{t: 0, offset: [0, 0, 0]}]}", "at least two"),
    ("motion: {waypoints: [{t: 0, offset: [0, 0, 0]}, {t: 1}]}", "waypoints[1] must be a mapping with exactly t"),
    ("motion: {waypoints: [{t: 1, offset: [0, 0, 0]}, {t: 1, offset: [1, 0, 0]}]}",
     "waypoints[1].t must be after the waypoint before it"),
    ("motion: {waypoints: [{t: -1, offset: [0, 0, 0]}, {t: 1, offset: [1, 0, 0]}]}", "t must be a number of seconds"),
    ("motion: {waypoints: [{t: 0, offset: [0, 0, 0]}, {t: 1, offset: [1, 0]}]}", "waypoints[1].offset must be 3"),
])
def test_a_malformed_motion_is_a_one_line_scenario_error(tmp_path, motion, words):
    with pytest.raises(ScenarioError) as exc:
        scenario_with(tmp_path, POLE + ", " + motion + "}")
    msg = str(exc.value)
    assert words in msg and "s.yaml" in msg and "\n" not in msg


def test_still_obstacles_make_no_world_and_a_moving_one_does(tmp_path):
    assert load_scenario("wam_one_pole").world() is None
    sc = scenario_with(tmp_path, POLE + ", motion: {velocity: [0.0, 0.05, 0.0]}}")
    w = sc.world()
    assert w is not None and w.moving and w.dt == sc.params.dt
    # step t is time t dt: the pole's centre (bottom + half its length) moved 0.05 m/s x t dt along y
    np.testing.assert_allclose(w.at_step(0), [[0.35, -0.3, 0.35]])
    np.testing.assert_allclose(w.at_step(1000), [[0.35, -0.3 + 0.05 * 1000 * sc.params.dt, 0.35]])


def test_pose_at_t_velocity_until_and_waypoints():
    v = ObstacleMotion.from_dict({"velocity": [0.1, 0, 0]}, "m")
    np.testing.assert_allclose(v.offset(2.0), [0.2, 0, 0])
    np.testing.assert_allclose(v.offset(-1.0), [0, 0, 0])  # before the task: where it was given
    u = ObstacleMotion.from_dict({"velocity": [0.1, 0, 0], "until": 1.5}, "m")
    np.testing.assert_allclose(u.offset(1.0), [0.1, 0, 0])
    np.testing.assert_allclose(u.offset(5.0), [0.15, 0, 0])  # stopped at 1.5 s
    w = ObstacleMotion.from_dict({"waypoints": [{"t": 1, "offset": [0, 0, 0]}, {"t": 3, "offset": [0, -0.4, 0.2]},
                                                {"t": 4, "offset": [0, 0, 0]}]}, "m")
    np.testing.assert_allclose(w.offset(0.0), [0, 0, 0])  # held before the first
    np.testing.assert_allclose(w.offset(2.0), [0, -0.2, 0.1])  # linear in between
    np.testing.assert_allclose(w.offset(3.5), [0, -0.2, 0.1])
    np.testing.assert_allclose(w.offset(9.0), [0, 0, 0])  # held after the last
    world = MovingWorld([Obstacle("point", [1.0, 2.0, 0.0]), Obstacle("point", [0.0, 0.0, 0.0])], [w, None], 0.5)
    np.testing.assert_allclose(world.at_step(4), [[1.0, 1.8, 0.1], [0.0, 0.0, 0.0]])


def test_the_tracker_estimates_a_constant_velocity_and_extrapolates_it():
    tr = ObstacleTracker(window=0.1)
    tr.observe(0.0, [[0.0, 0.0, 0.0]])
    path, v = tr.path(0, 0.01, "constant_velocity")
    np.testing.assert_allclose(v, 0.0)  # one report: no velocity yet
    for i in range(1, 40):
        tr.observe(i * 0.01, [[0.05 * i * 0.01, 0.0, 0.0]])
    np.testing.assert_allclose(tr.velocity(), [[0.05, 0.0, 0.0]])
    frozen, v0 = tr.path(39, 0.01, "none")
    predicted, v1 = tr.path(39, 0.01, "constant_velocity")
    np.testing.assert_allclose(frozen(139), tr.latest[1])
    np.testing.assert_allclose(predicted(139), tr.latest[1] + [[0.05, 0.0, 0.0]])  # 100 steps of 0.01 s
    assert not np.any(v0) and np.any(v1)


def test_the_swept_test_catches_a_pole_crossing_a_still_arm_within_one_step():
    sc = load_scenario("wam_one_pole")
    robot, q = sc.robot, sc.q0
    field = DistanceField(robot, [Obstacle("cylinder", [0.0, 0.0, 0.0], radius=0.01, length=0.7)])
    # the forearm's midpoint (elbow to wrist): a vertical pole through it, moved 0.1 m either side along y
    pin.forwardKinematics(robot.model, robot.data, q)
    mid = (robot.data.oMi[4].translation + robot.data.oMi[6].translation) / 2
    p0 = np.array([[mid[0], mid[1] + 0.1, mid[2]]])
    p1 = np.array([[mid[0], mid[1] - 0.1, mid[2]]])
    for p in (p0, p1):  # either end alone is clear: a test of the end poses misses the crossing
        field.set_obstacle_poses(p)
        assert field.hstar(q) > 0.03 and not field.swept_collision(q, q)[0]
    hit, s, c = swept_collision_moving(field, q, q, p0, p1)
    assert hit and 0.0 < s < 1.0 and c <= 1e-6
    np.testing.assert_allclose(field.obstacles[0].position, p1[0])  # left where the step ends
    # the same motion away from the arm (along +y, further out) is certified clear
    hit, s, c = swept_collision_moving(field, q, q, p0, p0 + [[0.0, 0.1, 0.0]])
    assert not hit and s == 1.0 and c == pytest.approx(field.hstar(q))


def test_a_world_that_never_moves_runs_the_same_path_as_a_still_one(tmp_path):
    # the moving-world loop (true poses every step, rollouts executed step by step, the recheck test) on an obstacle
    # whose waypoints never move it: bit for bit the still run
    doc = yaml.safe_load(resolve("planar_point").read_text())
    doc["obstacles"][0]["motion"] = {"waypoints": [{"t": 0, "offset": [0, 0, 0]}, {"t": 1, "offset": [0, 0, 0]}]}
    path = tmp_path / "still_moving.yaml"
    path.write_text(yaml.safe_dump(doc))
    moving, still = load_scenario(str(path)), load_scenario("planar_point")
    a = run(moving.planner(), moving.q0, moving.tolerance, world=moving.world())
    b = run(still.planner(), still.q0, still.tolerance)
    assert a.moving == {"prediction": "none", "recheck_tolerance": 0.002, "rechecks": 0, "redecisions": 0}
    assert b.moving is None and len(b.self_motion) > 10  # premise: many decisions, each executed step by step
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.hstar, b.hstar)
    assert a.self_motion == b.self_motion and a.success == b.success


def test_a_plan_is_found_colliding_once_the_obstacle_moves_into_it():
    sc = load_scenario("wam_one_pole")
    field = DistanceField(sc.robot, [Obstacle("cylinder", [0.0, 0.0, 0.0], radius=0.01, length=0.7)])
    pin.forwardKinematics(sc.robot.model, sc.robot.data, sc.q0)
    mid = (sc.robot.data.oMi[4].translation + sc.robot.data.oMi[6].translation) / 2
    plan = [sc.q0.copy() for _ in range(100)]  # an arm that stays for 100 steps
    start = np.array([[mid[0], mid[1] + 0.1, mid[2]]])  # clear of the still arm (as above)
    tr = ObstacleTracker()
    tr.observe(0.0, start - [[0.0, -0.002, 0.0]])
    tr.observe(0.01, start)  # moving -0.2 m/s along y: through the forearm within 100 steps
    frozen, _ = tr.path(1, 0.01, "none")
    predicted, v = tr.path(1, 0.01, "constant_velocity")
    np.testing.assert_allclose(v, [[0.0, -0.002, 0.0]])
    assert not plan_collides(field, sc.q0, plan, 1, frozen, frozen=True)
    assert plan_collides(field, sc.q0, plan, 1, predicted, frozen=False)
    assert deviation(frozen(60), predicted(60)) == pytest.approx(0.118)


def test_a_planner_with_an_obstacle_path_evaluates_a_step_with_the_obstacles_of_that_step():
    sc = load_scenario("wam_one_pole")
    pl = sc.planner()
    start = pl.field.obstacles[0].position.copy()
    pl.obstacle_path = LinearPath(start[None], np.array([[0.0, 0.001, 0.0]]), 0)
    st = pl.evaluate(sc.q0, 50)  # the look-ahead may have left the field anywhere: t puts the pole at path(50)
    np.testing.assert_allclose(pl.field.obstacles[0].position, start + [0.0, 0.05, 0.0])
    ref = DistanceField(sc.robot, [Obstacle("cylinder", start + [0.0, 0.05, 0.0], radius=0.01, length=0.7)],
                        sc.params.delta).evaluate(sc.q0)
    assert st.hstar == pytest.approx(ref.hstar)
    # a step with the path sweeps the pole to the next step's pose and leaves it there
    out = pl.step(st, 50, w1=1.0, span=(50, None))
    assert out.kind == "move"
    np.testing.assert_allclose(pl.field.obstacles[0].position, start + [0.0, 0.051, 0.0])
