"""The pink_barrier baseline (issue 11): on a case where task motion alone hits the pole, pink's collision barrier
holds the arm's clearance above its margin; the same QP without the barrier comes closer (and collides)."""
import os

import numpy as np
import pytest

from cts_ros.core.scenario import load_scenario

# tools/test.sh (the README's test command, CI) installs the extra and sets CTS_ROS_REQUIRE_EVAL: there a missing
# pink is a failure, not a skip
if not os.environ.get("CTS_ROS_REQUIRE_EVAL"):
    pytest.importorskip("pink", reason="the pink_barrier baseline is an optional extra (pip install .[eval])")

from cts_ros.eval.pink_barrier import PinkParams, run_pink_barrier  # noqa: E402


@pytest.fixture(scope="module")
def swivel():
    # wam_one_pole_swivel: from its start, task motion alone collides with the pole (test_core_strategy checks it)
    return load_scenario("wam_one_pole_swivel")


@pytest.fixture(scope="module")
def with_barrier(swivel):
    seen = []
    res = run_pink_barrier(swivel, seen.append)
    return res, seen


def test_barrier_keeps_clearance_above_its_margin(swivel, with_barrier):
    res, seen = with_barrier
    p = PinkParams()
    d_min = swivel.params.collision_margin + p.barrier_margin
    assert res.method == "pink_barrier"
    assert not res.collision and not res.no_solution
    assert len(res.q) == swivel.steps + 1  # ran the whole task
    # the barrier is a linearised discrete condition: its margin holds up to second-order terms (well under 0.1 mm)
    assert res.min_clearance >= d_min - 1e-4
    assert res.self_motion, "the barrier never acted: the case does not test it"
    assert seen == list(range(swivel.steps))  # progress(t) before each step


def test_without_the_barrier_the_arm_gets_closer(swivel, with_barrier):
    res, _ = with_barrier
    free = run_pink_barrier(swivel, params=PinkParams(barrier=False))
    assert free.min_clearance < PinkParams().barrier_margin
    assert free.min_clearance < res.min_clearance
    assert free.collision and free.failure_reason == f"collision at step {free.collision_step}"


def test_steps_respect_the_velocity_and_joint_limits(swivel, with_barrier):
    res, _ = with_barrier
    r = swivel.robot
    bound = r.velocity_limit * swivel.params.dt * swivel.params.velocity_limit_scale
    assert np.all(np.abs(np.diff(res.q, axis=0)) <= bound + 1e-12)
    assert np.all(res.q >= r.lower) and np.all(res.q <= r.upper)
