"""Message validation (cts_ros.controller.inputs): joint states, obstacles, goals, and a goal's step count."""
from __future__ import annotations

import math

import numpy as np
import pinocchio as pin
import pytest
from controller_sim import WAM

from cts_ros.controller.config import ControllerConfig
from cts_ros.controller.inputs import parse_goal, parse_joint_state, parse_obstacles, steps_for
from cts_ros.core.model import load_robot
from cts_ros.errors import InputError


@pytest.fixture(scope="module")
def wam():
    return load_robot("wam7")


def test_joint_state_matched_by_name_extra_ignored():
    names = ["gripper"] + WAM[::-1]
    pos = [9.0] + list(range(7))[::-1]
    assert np.allclose(parse_joint_state(names, pos, WAM), np.arange(7))


@pytest.mark.parametrize("names, pos", [
    (WAM, [0.0] * 6),  # wrong length
    (WAM[:6] + ["other"], [0.0] * 7),  # unknown name, ours missing
    (WAM, [0.0] * 6 + [math.nan]),
    (WAM, [0.0] * 6 + [math.inf]),
    ([], []),
])
def test_bad_joint_states_rejected(names, pos):
    with pytest.raises(InputError):
        parse_joint_state(names, pos, WAM)


def test_obstacles_validation():
    ok = [((0.3, 0.0, 0.35), (0.0, 0.0, 0.0, 1.0))]
    pos, rot = parse_obstacles(ok, 1)
    assert np.allclose(pos[0], [0.3, 0, 0.35]) and np.allclose(rot[0], np.eye(3))
    with pytest.raises(InputError, match="2 poses but 1"):
        parse_obstacles(ok * 2, 1)
    with pytest.raises(InputError):
        parse_obstacles([((math.nan, 0, 0), (0, 0, 0, 1))], 1)
    with pytest.raises(InputError):
        parse_obstacles([((0, 0, 0), (0, 0, 0, 0))], 1)  # zero quaternion


def test_goal_validation():
    g = parse_goal("wam_base", "wam_base", (0.5, -0.5, 0.5), (1.0, 0.0, 0.0, 0.0))
    assert np.allclose(g.rotation, np.diag([1.0, -1.0, -1.0]))
    with pytest.raises(InputError, match="frame"):
        parse_goal("world", "wam_base", (0.5, 0, 0.5), (0, 0, 0, 1))
    with pytest.raises(InputError, match="frame"):
        parse_goal("", "wam_base", (0.5, 0, 0.5), (0, 0, 0, 1))
    with pytest.raises(InputError, match="finite"):
        parse_goal("wam_base", "wam_base", (math.nan, 0, 0.5), (0, 0, 0, 1))


def test_steps_from_speeds(wam):
    cfg, _ = ControllerConfig.from_params({"task_speed": 0.05, "task_angular_speed": 0.5}, wam)
    R = pin.rpy.rpyToMatrix(np.array([math.pi, 0.0, 0.0]))
    a, b = pin.SE3(R, np.array([0.5, 0.1, 0.5])), pin.SE3(R, np.array([0.5, -0.5, 0.5]))
    assert steps_for(wam, a, b, cfg) == 6000  # the paper's WAM task: 0.6 m at 0.05 m/s, 500 Hz
    turn = pin.SE3(R @ pin.exp3(np.array([0.0, 0.0, 1.0])), a.translation)
    assert steps_for(wam, a, turn, cfg) == 1000  # 1 rad at 0.5 rad/s
