"""Avoidance while holding (issue 12, core/hold.py): wam_hold_pole with hold_avoidance on and off, the return to
the hold posture, and "no solution" while holding (the arm holds, the tip never moves)."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from cts_ros.core.scenario import load_scenario
from cts_ros.core.strategy import run

ROOT = Path(__file__).resolve().parents[2]


def hold_variant(tmp_path, name: str, obstacles: list, steps: int | None = None) -> object:
    doc = yaml.safe_load((ROOT / "config" / "scenarios" / "wam_hold_pole.yaml").read_text())
    doc["obstacles"] = obstacles
    doc["steps"] = steps or doc["steps"]
    path = tmp_path / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return load_scenario(str(path))


def run_hold(sc, **knobs):
    return run(sc.planner(**knobs), sc.q0, sc.tolerance, world=sc.world())


@pytest.fixture(scope="module")
def hold_pole():
    return load_scenario("wam_hold_pole")


def test_the_hold_pole_scenario_is_a_hold_and_its_pole_reaches_the_elbow(hold_pole):
    sc = hold_pole
    assert sc.trajectory().holds and not load_scenario("wam_one_pole").trajectory().holds
    assert sc.params.hold_avoidance is False  # the default: the arm holds still
    world = sc.world()
    # premise, checked without the planner: with the arm still at q0, the pole's path crosses it
    pl = sc.planner()
    hs = []
    for t in range(0, sc.steps, 50):
        pl.field.set_obstacle_poses(world.at_step(t))
        hs.append(pl.field.hstar(sc.q0))
    assert hs[0] > sc.params.h_threshold and min(hs) <= 0.0


def test_with_hold_avoidance_the_arm_gets_out_of_the_way_and_the_tip_stays(hold_pole):
    sc = hold_pole
    res = run_hold(sc, hold_avoidance=True)
    assert res.success and not res.collision and not res.no_solution and res.task_completed
    assert res.min_clearance > 0.05  # measured 0.0999: the self motion keeps it at H_th
    assert res.position_error.max() <= sc.tolerance[0] and res.orientation_error.max() <= sc.tolerance[1]
    assert len(res.self_motion) > 0 and np.abs(res.q - sc.q0).max() > 0.5  # it did move (the elbow swung)
    # every self-motion step kept the tip: J dq_s = 0 up to the drift the correction removes
    tips = np.array([sc.robot.tip_pose(q).translation for q in res.q[::100]])
    assert np.linalg.norm(tips - sc.start.translation, axis=1).max() <= sc.tolerance[0]


def test_without_hold_avoidance_the_same_case_collides(hold_pole):
    sc = hold_pole
    res = run_hold(sc)
    assert res.collision and not res.success and res.self_motion == []
    assert np.abs(res.q - sc.q0).max() < 1e-6  # a holding arm does not move
    assert res.min_clearance <= 1e-6


def test_an_arm_without_obstacles_near_does_not_move(tmp_path):
    sc = hold_variant(tmp_path, "far", [{"shape": "sphere", "radius": 0.05, "position": [-0.5, -0.5, 0.5],
                                         "motion": {"velocity": [0.0, 0.01, 0.0]}}], steps=1500)
    res = run_hold(sc, hold_avoidance=True, hold_return_gain=0.05)
    assert res.success and res.self_motion == []
    assert np.abs(res.q - sc.q0).max() < 1e-6


def test_the_return_gain_brings_the_arm_back_once_the_pole_has_gone(tmp_path):
    # the pole comes 0.05 m past the elbow (6 s), goes back where it started (11 s) and stays
    sc = hold_variant(tmp_path, "in_out", [{
        "shape": "cylinder", "radius": 0.01, "length": 0.5, "bottom": [0.31, 0.36, 0.70],
        "motion": {"waypoints": [{"t": 0.0, "offset": [0, 0, 0]}, {"t": 1.0, "offset": [0, 0, 0]},
                                 {"t": 6.0, "offset": [0, -0.35, 0]}, {"t": 11.0, "offset": [0, 0, 0]}]}}])
    stay = run_hold(sc, hold_avoidance=True)
    back = run_hold(sc, hold_avoidance=True, hold_return_gain=0.01)
    for res in (stay, back):
        assert res.success and res.min_clearance > 0.05
        assert res.position_error.max() <= sc.tolerance[0] and res.orientation_error.max() <= sc.tolerance[1]
    moved = np.abs(stay.q - sc.q0).max()
    assert moved > 0.5 and np.abs(stay.q[-1] - sc.q0).max() > 0.5  # without the return it stays where it went
    assert np.abs(back.q[-1] - sc.q0).max() < 1e-3  # measured 0.0: back at the hold posture


def test_no_solution_while_holding_holds_and_never_moves_the_tip(tmp_path):
    # a large sphere rushing at the elbow at 1 m/s: with the look-ahead extrapolating it, no self motion escapes
    sc = hold_variant(tmp_path, "rush", [{"shape": "sphere", "radius": 0.15, "position": [0.31, 0.5, 0.8],
                                          "motion": {"velocity": [0.0, -1.0, 0.0]}}])
    res = run_hold(sc, hold_avoidance=True, obstacle_prediction="constant_velocity")
    assert res.no_solution and not res.collision and not res.success
    assert "no collision-free solution" in res.failure_reason
    assert np.abs(res.q - sc.q0).max() < 1e-6 and res.position_error.max() < 1e-6  # it held
    # frozen (reactive), the same arm tries to get away and is caught: the prediction is what sees it coming
    frozen = run_hold(sc, hold_avoidance=True)
    assert frozen.collision
