"""cts_demo's parts that need no processes: the verdict, the task window and self-motion periods read from the
controller's diagnostics, the driver's fault wait, and summary.json."""
import argparse
import json
import math

from cts_ros.demo.analysis import _phase_window, _self_motion_periods
from cts_ros.demo.main import _verdict
from cts_ros.demo.report import fmt_value, write_summary
from cts_ros.demo.supervise import DRIVER_VERDICT_S, Outcome, driver_verdict_wait
from cts_ros.stack import apply_sets, stack_nodes

GOOD = {"min_clearance": 0.02, "goal_reached": True, "measured_final_position_error": 0.001,
        "measured_final_orientation_error": 0.001}


def test_verdict_names_the_first_failure():
    assert _verdict(GOOD, Outcome(True, "done"), 0.0) == (True, "goal reached without collision")
    assert _verdict(GOOD, Outcome(False, "timeout after 3 s", ""), 0.0) == (False, "timeout after 3 s")
    ok, why = _verdict({**GOOD, "min_clearance": -0.001}, Outcome(True, "done"), 0.0)
    assert not ok and why == "collision: min clearance -0.001 m"
    ok, why = _verdict({**GOOD, "min_clearance": 0.004}, Outcome(True, "done"), 0.005)  # inside the margin
    assert not ok and why.startswith("collision")
    ok, why = _verdict({k: v for k, v in GOOD.items() if k != "min_clearance"}, Outcome(True, "done"), 0.0)
    assert not ok and why == "collision: min clearance n/a"  # no joint state seen: never a success
    ok, why = _verdict({**GOOD, "goal_reached": False, "final_reason": "no_solution"}, Outcome(True, "done"), 0.0)
    assert (ok, why) == (False, "no_solution")
    ok, why = _verdict({**GOOD, "measured_final_position_error": 0.05}, Outcome(True, "done"), 0.0)
    assert not ok and why == "the controller finished, but the measured arm is 0.05 m from the goal"


def test_task_window_and_self_motion_periods_from_diagnostics():
    ctl = [(1.0, {"state": "tracking", "phase": "approach"}), (2.0, {"state": "tracking", "phase": "task"}),
           (2.1, {"state": "self_motion", "phase": "task", "behavior": "2"}),
           (2.2, {"state": "self_motion", "phase": "task", "behavior": "2"}),
           (2.3, {"state": "self_motion", "phase": "task", "behavior": "1"}),
           (2.4, {"state": "tracking", "phase": "task"}),
           (2.5, {"state": "self_motion", "phase": "task", "behavior": "1"}),
           (3.0, {"state": "done", "phase": "task"})]
    assert _phase_window(ctl) == (2.0, 3.0)
    periods = [(p["t_start"], p["t_end"], p["behavior"]) for p in _self_motion_periods(ctl)]
    assert periods == [(2.1, 2.2, 2), (2.3, 2.3, 1), (2.5, 2.5, 1)]
    start, end = _phase_window(ctl[:1])
    assert math.isnan(start) and math.isnan(end)
    assert _phase_window(ctl[:3]) == (2.0, math.inf)  # the task has not ended


def test_driver_verdict_wait_follows_the_driver_parameters():
    specs = stack_nodes("wam_one_pole", None, None, sim=True)
    assert driver_verdict_wait(specs) == DRIVER_VERDICT_S
    slow = apply_sets(specs, ["wam_driver.rate_hz=1", "controller.rate_hz=1", "wam_driver.max_missed_ticks=5"])
    assert driver_verdict_wait(slow) == 15.0
    assert driver_verdict_wait(apply_sets(specs, ["wam_driver.max_missed_ticks=x"])) == DRIVER_VERDICT_S


def test_summary_json_is_strict_json(tmp_path):
    args = argparse.Namespace(scenario="wam_one_pole", method=None, bus=None)
    res = {"min_clearance": math.nan, "periods": [(1.0, 2.0, 1)], "cpu_per_sim_second": {"controller": math.nan}}
    write_summary(tmp_path / "s.json", res, False, "why", "controller", args)
    data = json.loads((tmp_path / "s.json").read_text(), parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    assert data == {"scenario": "wam_one_pole", "method": "", "bus": "", "success": False, "why": "why",
                    "failed_part": "controller", "min_clearance": None, "periods": [[1.0, 2.0, 1]],
                    "cpu_per_sim_second": {"controller": None}}
    assert fmt_value(math.inf, " m") == "n/a" and fmt_value(0.0123456, " m") == "0.01235 m" and fmt_value(3) == "3"


def test_a_set_that_start_task_replaces_is_named_and_smooth_switching_is_read_as_the_controller_takes_it():
    from pathlib import Path

    from cts_ros.demo.main import _blend_window, _controller_values, overridden_sets

    share = Path(__file__).resolve().parents[2]  # the source tree has the share directory's config/
    sets = ["controller.self_motion_blend=smooth", "controller.k=0.03", "controller.hold_avoidance=true",
            "wam_driver.rate_hz=500"]
    before, after = _controller_values(apply_sets(stack_nodes("wam_one_pole", None, None, sim=True), sets), share)
    # the scenario's CTS knobs win over the parameters (not its options, e.g. hold_avoidance and smooth switching):
    # a --set of one is lost, and named
    warnings = overridden_sets(sets, before, after)
    assert len(warnings) == 1 and warnings[0].startswith("--set controller.k=0.03:"), warnings
    assert after["hold_avoidance"] is True and after["self_motion_blend"] == "smooth"
    assert _blend_window(after) == after["blend_window"] > 0
    assert _blend_window({"self_motion_blend": "smooth", "blend_window": 400}) == 400
