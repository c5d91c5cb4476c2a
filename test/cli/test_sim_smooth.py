"""cts_sim with self_motion_blend: the smoothness metrics in its JSON and plots, and the outcome of smooth switching
on planar_point (the chattering case) and on a WAM scenario, side by side with the paper's abrupt switch."""
import json

import pytest

from cts_ros.cli.sim import main


def sim_json(capsys, *args):
    rc = main([*args, "--json", "--no-progress"])
    return rc, json.loads(capsys.readouterr().out)


def test_smoothness_is_in_the_json_and_the_acceleration_plot_is_written(capsys, tmp_path):
    rc, m = sim_json(capsys, "planar_point", "--out", str(tmp_path))
    assert rc == 0
    s = m["smoothness"]
    # the paper's switch: 37 periods apart from each other, 74 switches, each a velocity step far above the
    # task motion's own acceleration
    assert len(s["switches"]) == 74 and s["window"] == 20
    assert s["switch_max_acceleration"] > 10 * s["away_max_acceleration"] > 0
    assert (tmp_path / "acceleration.png").stat().st_size > 1000
    assert json.loads((tmp_path / "metrics.json").read_text())["params"]["self_motion_blend"] == "none"


def test_a_bad_blend_is_a_usage_error(capsys):
    assert main(["planar_point", "--set", "self_motion_blend=soft", "--no-progress"]) == 2
    assert "self_motion_blend" in capsys.readouterr().err


def test_smooth_on_planar_point_ends_the_chatter_and_keeps_the_clearance(capsys):
    _, none = sim_json(capsys, "planar_point")
    rc, smooth = sim_json(capsys, "planar_point", "--set", "self_motion_blend=smooth", "--set", "blend_window=20")
    assert rc == 0 and smooth["success"]
    assert smooth["min_clearance"] >= 0.9 * none["min_clearance"]
    assert len(smooth["self_motion"]) <= 3 < len(none["self_motion"])
    a, b = none["smoothness"], smooth["smoothness"]
    assert b["window"] == 40
    # each switch is a ramp: its peak is an order of magnitude below the paper's velocity step; it still exceeds
    # the task motion's own peak here (doc/results.md: no window meets both goals on this 500-step task)
    assert b["switch_max_acceleration"] < a["switch_max_acceleration"] / 10
    assert b["switch_max_jerk"] < a["switch_max_jerk"] / 20


@pytest.mark.parametrize("scenario", ["wam_one_pole", "wam_two_poles_swivel"])
def test_smooth_on_a_wam_scenario_meets_the_goal(capsys, scenario):
    # the goal of issue 12: the same success, clearance no more than 10 % smaller, and no switch whose peak
    # acceleration exceeds the task motion's own peak (away from the switches), with the default window
    _, none = sim_json(capsys, scenario)
    rc, smooth = sim_json(capsys, scenario, "--set", "self_motion_blend=smooth")
    assert rc == 0 and smooth["success"] and none["success"]
    assert smooth["min_clearance"] >= 0.9 * none["min_clearance"]
    s = smooth["smoothness"]
    assert s["switches"] and all(sw["max_acceleration"] <= s["away_max_acceleration"] for sw in s["switches"])
    assert none["smoothness"]["switch_max_acceleration"] > 3 * s["switch_max_acceleration"]
