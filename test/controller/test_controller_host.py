"""Host speed (cts_ros.controller.host): the refusal of a rate this host cannot hold, and the timed step."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from cts_ros.controller.config import ControllerConfig
from cts_ros.controller.host import host_speed_check, measure_step_cost


def test_host_speed_check_passes_below_half_the_period():
    assert host_speed_check({"p99": 0.9e-3, "median": 0.3e-3}, 500.0) is None
    assert host_speed_check({"p99": 1.0e-3}, 500.0) is None  # exactly half the 2 ms period
    assert host_speed_check({"p99": 40e-6}, 5000.0) is None


def test_host_speed_check_names_a_rate_the_host_can_hold():
    why = host_speed_check({"p99": 1.9e-3, "median": 0.8e-3}, 500.0)
    assert why == ("this host's control step p99 is 1.9 ms, over half the 2.0 ms period at 500 Hz: it can hold "
                   "about 260 Hz (set rate_hz <= 260)")
    assert "41 Hz" in host_speed_check({"p99": 0.012}, 100.0)  # floor(0.5 / 0.012) = 41
    assert "1200 Hz" in host_speed_check({"p99": 0.4e-3}, 2000.0)  # 1250 -> 1200
    assert "cannot hold" in host_speed_check({"p99": 0.7}, 500.0)
    assert "could not be timed" in host_speed_check({"p99": math.nan}, 500.0)


@settings(max_examples=300, deadline=None)
@given(p99=hs.floats(1e-6, 0.4), rate=hs.floats(1.0, 5000.0))
def test_host_speed_check_rate_named_passes_its_own_check(p99, rate):
    why = host_speed_check({"p99": p99}, rate)
    if p99 <= 0.5 / rate:
        assert why is None
        return
    assert why and "\n" not in why
    hold = int(why.rsplit("rate_hz <= ", 1)[1].rstrip(")"))
    assert host_speed_check({"p99": p99}, hold) is None  # the rate it names is one it holds
    assert hold > 0.5 / p99 - max(1.0, 0.1 * 0.5 / p99)  # rounded down to a nice number, not far


@pytest.mark.parametrize("shapes, count", [
    ([], 1),  # no shapes: a pole beside the arm
    (["{shape: cylinder, radius: 0.01, length: 0.7}"], 1),  # no pose: placed beside the arm
    (["{shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.25, 0.1, 0.0]}",
      "{shape: cylinder, radius: 0.01, length: 0.7, bottom: [0.25, -0.1, 0.0]}"], 2),  # as configured
])
def test_measure_step_cost_gives_finite_figures_for_the_wam(shapes, count):
    """No assertion on the figures' size: wall-clock times depend on the machine and its load."""
    cfg, robot = ControllerConfig.from_params({"obstacle_shapes": shapes,
                                               "max_joint_velocity": [0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]})
    vel = robot.velocity_limit
    cost = measure_step_cost(cfg, robot, steps=60)
    for key in ("median", "p99", "mean", "max", "cpu_median", "cpu_p99"):
        assert math.isfinite(cost[key]) and cost[key] > 0, (key, cost)
    assert cost["median"] <= cost["p99"] <= cost["max"]
    assert cost["steps"] == 60 and cost["obstacles"] == count
    assert np.array_equal(robot.velocity_limit, vel)  # the robot is not changed
    why = host_speed_check(cost, cfg.rate_hz)
    assert why is None or "rate_hz <=" in why


def test_measure_step_cost_on_another_robot():
    cfg, robot = ControllerConfig.from_params({"robot": "planar4"})
    cost = measure_step_cost(cfg, robot, steps=30)
    assert all(math.isfinite(cost[k]) and cost[k] > 0 for k in ("median", "p99"))
