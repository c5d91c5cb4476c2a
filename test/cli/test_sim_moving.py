"""cts_sim on the issue-12 scenarios: wam_one_pole_moving (the pole crossing toward the arm) for CTS and the
baselines, and wam_hold_pole with ``--set hold_avoidance=true`` and without.

Marked as in test_core_strategy: independent (a claim checked by other means, or one that fails if the code is
wrong) or pinned (what this code measured; it guards against unintended change only)."""
import json

import pytest

from cts_ros.cli.sim import main


def sim_json(capsys, *args):
    rc = main([*args, "--json", "--no-progress"])
    return rc, json.loads(capsys.readouterr().out)


def test_cts_passes_the_moving_pole_and_the_plots_show_its_track(capsys, tmp_path):
    rc, m = sim_json(capsys, "wam_one_pole_moving", "--out", str(tmp_path))
    assert rc == 0 and m["success"] and not m["collision"]  # independent: the swept test checks every step
    assert m["min_clearance"] > 0.01  # pinned: 0.0165
    mo = m["moving_obstacles"]
    assert mo["prediction"] == "none" and mo["recheck_tolerance"] == 0.002
    assert mo["rechecks"] > 0  # independent: the pole moves ~0.1 mm a step, periods last hundreds of steps
    assert [p["behavior"] for p in m["self_motion"]] == [1, 2, 1]  # pinned
    for name in ("distances.png", "snapshots.png"):
        assert (tmp_path / name).stat().st_size > 1000
    assert json.loads((tmp_path / "metrics.json").read_text())["params"]["obstacle_prediction"] == "none"


@pytest.mark.parametrize("method", ["gradient_projection", "gradient_projection_threshold", "obstacle_priority"])
def test_the_baselines_collide_with_the_moving_pole(capsys, method):
    rc, m = sim_json(capsys, "wam_one_pole_moving", "--method", method)
    # pinned (as on the still pole, where the paper reports the gradient projections fail)
    assert rc == 1 and m["collision"] and m["failure_reason"].startswith("collision at step")
    assert m["min_clearance"] <= 1e-6


def test_a_still_scenario_has_no_moving_key(capsys):
    rc, m = sim_json(capsys, "planar_point")
    assert rc == 0 and "moving_obstacles" not in m


def test_hold_avoidance_through_set(capsys):
    rc, on = sim_json(capsys, "wam_hold_pole", "--set", "hold_avoidance=true")
    assert rc == 0 and on["success"] and on["min_clearance"] > 0.05  # independent: swept-checked, tip in tolerance
    assert on["max_position_error"] <= 0.005 and on["max_orientation_error"] <= 0.02
    rc, off = sim_json(capsys, "wam_hold_pole")
    assert rc == 1 and off["collision"] and off["self_motion"] == []  # the default: the arm holds, the pole hits


def test_bad_moving_and_hold_knobs_are_usage_errors(capsys):
    assert main(["wam_hold_pole", "--set", "obstacle_prediction=kalman", "--no-progress"]) == 2
    assert "obstacle_prediction" in capsys.readouterr().err
    assert main(["wam_hold_pole", "--set", "hold_return_gain=2", "--no-progress"]) == 2
    assert "hold_return_gain" in capsys.readouterr().err
