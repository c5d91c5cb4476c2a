"""The command safety filter (cts_ros.controller.safety.safe_command), property-tested."""
from __future__ import annotations

import math

import numpy as np
from controller_sim import LOWER, UPPER
from hypothesis import given, settings
from hypothesis import strategies as hs

from cts_ros.controller.safety import LIMIT_SLACK, safe_command


finite_or_not = hs.one_of(hs.floats(-10, 10), hs.just(math.nan), hs.just(math.inf), hs.just(-math.inf),
                          hs.floats(-1e300, 1e300))
# one limit for every joint, or one per joint (max_joint_velocity may give either)
step_limits = hs.one_of(hs.floats(1e-6, 0.1), hs.lists(hs.floats(1e-6, 0.1), min_size=7, max_size=7))


def _expected(prev: np.ndarray, q_des: np.ndarray, ms: np.ndarray) -> np.ndarray:
    """The filter's specification, written out independently: hold on a non-finite command, else each joint's
    step clipped to +-its max_step, then into the limits."""
    if not np.all(np.isfinite(q_des)):
        return prev
    return np.clip(prev + np.clip(q_des - prev, -ms, ms), LOWER, UPPER)


@settings(max_examples=300, deadline=None)
@given(q_prev=hs.lists(hs.floats(0.0, 1.0), min_size=7, max_size=7),
       q_des=hs.lists(finite_or_not, min_size=7, max_size=7),
       max_step=step_limits)
def test_safe_command_invariants(q_prev, q_des, max_step):
    lo, hi = LOWER, UPPER
    ms = np.broadcast_to(np.asarray(max_step, dtype=float), (7,))
    prev = np.clip(lo + np.asarray(q_prev) * (hi - lo), lo, hi)
    q_des = np.asarray(q_des, dtype=float)
    q, modified = safe_command(prev, q_des, lo, hi, ms)
    assert np.all(np.isfinite(q))
    assert np.all(q >= lo) and np.all(q <= hi)
    assert np.all(np.abs(q - prev) <= ms + 1e-12)  # each joint within its own limit (+ rounding of q_prev + step)
    # not merely safe: the command asked for, as far as the limits allow (a filter that always held q_prev would
    # pass the three lines above)
    assert np.allclose(q, _expected(prev, q_des, ms), rtol=0.0, atol=1e-12)
    assert modified == (not np.array_equal(q, q_des))


@settings(max_examples=300, deadline=None)
@given(q_prev=hs.lists(hs.floats(0.0, 1.0), min_size=7, max_size=7),
       frac=hs.lists(hs.floats(-1.0, 1.0), min_size=7, max_size=7),
       max_step=step_limits)
def test_safe_command_passes_a_feasible_command_bit_for_bit(q_prev, frac, max_step):
    """A command within every joint's step limit and the joint limits comes back unmodified, bit for bit (the
    loop must execute exactly the steps the decision worker predicted), as a copy."""
    lo, hi = LOWER, UPPER
    ms = np.broadcast_to(np.asarray(max_step, dtype=float), (7,))
    prev = np.clip(lo + np.asarray(q_prev) * (hi - lo), lo, hi)
    q_des = np.clip(prev + np.asarray(frac) * ms, lo, hi)  # clipping into the limits only shortens a step
    # up to max_step, give or take the rounding of prev + step (a step of exactly max_step is feasible)
    assert np.all(np.abs(q_des - prev) <= ms + 1e-13)
    q, modified = safe_command(prev, q_des, lo, hi, ms)
    assert not modified and q.tobytes() == q_des.tobytes() and q is not q_des


def test_safe_command_clips_each_joint_to_its_own_step_limit():
    ms = np.array([0.001, 0.002, 0.003, 0.004, 0.005, 0.006, 0.007])
    prev = 0.5 * (LOWER + UPPER)
    q, modified = safe_command(prev, prev + 0.1, LOWER, UPPER, ms)
    assert modified and np.allclose(q - prev, ms, rtol=0.0, atol=1e-15)  # every joint at its own limit, no more
    q, modified = safe_command(prev, prev + 0.5 * ms, LOWER, UPPER, ms)
    assert not modified and np.array_equal(q, prev + 0.5 * ms)


@settings(max_examples=300, deadline=None)
@given(q_prev=hs.lists(hs.floats(-LIMIT_SLACK, LIMIT_SLACK), min_size=7, max_size=7),
       q_des=hs.lists(finite_or_not, min_size=7, max_size=7),
       max_step=step_limits)
def test_safe_command_from_outside_the_limits_goes_no_farther_out(q_prev, q_des, max_step):
    """q_prev past the limits (the first command, the measured position, up to LIMIT_SLACK out): a joint outside
    goes no farther out than q_prev, a joint inside stays inside, and the step stays within max_step."""
    lo, hi = LOWER, UPPER
    ms = np.broadcast_to(np.asarray(max_step, dtype=float), (7,))
    off = np.asarray(q_prev)
    prev = np.where(off > 0, hi + off, np.where(off < 0, lo + off, 0.5 * (lo + hi)))
    q, _ = safe_command(prev, np.asarray(q_des), lo, hi, ms)

    def outside(x):
        return np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)

    assert np.all(np.isfinite(q))
    assert np.all(outside(q) <= outside(prev))
    inside = outside(prev) == 0
    assert np.all(outside(q)[inside] == 0)
    assert np.all(np.abs(q - prev) <= ms + 1e-12)


def test_safe_command_wrong_size_holds():
    prev = np.zeros(7)
    q, modified = safe_command(prev, np.ones(3), LOWER, UPPER, 0.01)
    assert modified and np.array_equal(q, prev)
