"""Smoothness metrics: per-step acceleration and jerk, and where the switches of self motion are."""
import numpy as np

from cts_ros.core.smoothness import smoothness, switch_steps


def test_switch_steps_merge_adjacent_periods_and_index_by_acceleration_sample():
    periods = [{"start": 5, "end": 7}, {"start": 8, "end": 9}, {"start": 20, "end": 20}]
    assert switch_steps(periods) == [(4, "on"), (9, "off"), (19, "on"), (20, "off")]
    assert switch_steps([{"start": 0, "end": 3}]) == [(3, "off")]
    assert switch_steps([]) == []


def test_a_velocity_step_shows_at_its_switch_and_not_away_from_it():
    # constant velocity 0.01 rad/step, then from step 50 on an extra 0.05 on joint 1 (a self-motion switch)
    v = np.full((100, 2), 0.01)
    v[50:, 1] += 0.05
    q = np.vstack([np.zeros(2), np.cumsum(v, axis=0)])
    m = smoothness(q, [{"start": 50, "end": 99}])
    assert m["switches"] == [{"step": 49, "kind": "on", "max_acceleration": m["switch_max_acceleration"],
                              "max_jerk": m["switch_max_jerk"]}]
    assert np.isclose(m["max_acceleration"], 0.05)
    assert np.isclose(m["switch_max_acceleration"], 0.05)
    assert np.isclose(m["switch_max_jerk"], 0.05)  # the step in a is a jerk pair +0.05, -0.05
    assert m["away_max_acceleration"] < 1e-12


def test_a_path_without_switches_reports_its_own_peak_as_away():
    t = np.arange(30, dtype=float)
    q = np.stack([0.001 * t ** 2, np.zeros_like(t)], axis=1)  # constant acceleration 0.002 rad/step^2
    m = smoothness(q, [])
    assert np.isclose(m["max_acceleration"], 0.002) and np.isclose(m["away_max_acceleration"], 0.002)
    assert m["max_jerk"] < 1e-12 and m["switches"] == [] and m["switch_max_acceleration"] == 0.0
    assert smoothness(q[:2], [])["max_acceleration"] == 0.0
