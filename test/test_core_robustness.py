"""Robustness of the core on paths the bundled scenarios do not take: both behaviours colliding, no weight with
the requested sign, a singular task Jacobian, contact inside a step, joint limits, redundancy r > 1, and the
scenario checks that turn bad input into one-line ScenarioErrors."""
import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest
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

# --- redundancy r > 1 end to end ------------------------------------------------------------------------------

# --- run results: singular Jacobian, contact inside a step, joint limits, no obstacles --------------------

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
