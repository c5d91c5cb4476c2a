"""The full stack's parts for moving obstacles (issue 12): the obstacle player joins the stack for a scenario whose
obstacles move (its own process, on the stack's clock, the scenario's time the controller's task time), and
start_task leaves issue 12's options to the parameters unless its scenario states them."""
from __future__ import annotations

from cts_ros.controller.config import apply_start_task
from cts_ros.stack import stack_nodes


def test_a_moving_scenario_gets_an_obstacle_player_a_still_one_none():
    names = [s.name for s in stack_nodes("wam_one_pole", sim=True)]
    assert "obstacle_player" not in names
    specs = {s.name: s for s in stack_nodes("wam_hold_pole", sim=True)}
    pl = specs["obstacle_player"]
    assert pl.ros and pl.executable == "obstacle_player"
    assert pl.parameters == {"scenario": "wam_hold_pole", "time_origin": "task", "use_sim_time": True}
    assert list(specs)[-1] == "obstacle_player"  # after the controller


def test_start_task_keeps_an_option_its_scenario_does_not_state():
    # wam_hold_pole states drift_gain (0.1) but not hold_avoidance: a --set of the latter survives start_task
    values = {"start_task": "wam_hold_pole", "robot": None, "hold_avoidance": True, "drift_gain": 0.0,
              "k": 0.5, "obstacle_prediction": "constant_velocity"}
    apply_start_task(values)
    assert values["hold_avoidance"] is True and values["obstacle_prediction"] == "constant_velocity"
    assert values["drift_gain"] == 0.1 and values["k"] == 0.01  # stated, or not an option: the scenario's


def test_start_task_keeps_a_smooth_switching_set_its_scenario_does_not_state():
    # wam_one_pole does not state self_motion_blend: cts_demo wam_one_pole --set
    # controller.self_motion_blend=smooth must run it smooth, as cts_sim --set self_motion_blend=smooth does
    values = {"start_task": "wam_one_pole", "robot": None, "self_motion_blend": "smooth", "blend_window": 300}
    apply_start_task(values)
    assert values["self_motion_blend"] == "smooth" and values["blend_window"] == 300
