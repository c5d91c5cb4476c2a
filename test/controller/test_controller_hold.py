"""Avoidance while holding in the controller (issue 12, item 3; ``hold_loop``): the state machine on a simulated
clock with an ideal arm, the obstacles arriving as a tracker would report them (~30 Hz) from the scenario's motion.

``wam_hold_pole``: with ``hold_avoidance`` on, the idle arm moves its elbow out of the pole's way, the true
clearance stays near H_th and the tip within the task tolerance; off, the arm stays still and the pole runs into it
(the same run fails the clearance assertion). A goal taken during a hold ends it and runs as a task.
"""
from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest

from cts_ros.controller.config import ControllerConfig
from cts_ros.controller.core import ControlCore
from cts_ros.controller.status import Mode
from cts_ros.core.distance import DistanceField
from cts_ros.core.model import load_robot
from cts_ros.core.scenario import load_scenario
from cts_ros.core.trajectory import error_norms

REPORT_EVERY = 17  # ticks between obstacle reports: ~29 Hz at 500 Hz


def _core(sc, **overrides) -> ControlCore:
    knobs = {k: v for k, v in sc.params.__dict__.items() if k != "dt"}
    shapes = [{**o.shape_dict(), "position": o.position.tolist()} for o in sc.obstacles]
    values = {"robot": sc.robot.name, "rate_hz": 1.0 / sc.params.dt, "obstacle_shapes": shapes,
              "max_joint_velocity": 1.0, "decision_worker": "thread", **knobs, **overrides}
    cfg, robot = ControllerConfig.from_params(values)
    # simulated time: a tick that needs a decision waits for the worker (the arm's clock stands still meanwhile)
    return ControlCore(cfg, robot, lambda: load_robot(sc.robot.name), sim_time=True)


def _run_hold(hold_avoidance: bool, ticks: int | None = None, goal_at: int | None = None):
    """Run wam_hold_pole through the core; (min true clearance, max tip error (m, rad), states seen, core)."""
    sc = load_scenario("wam_hold_pole")
    core = _core(sc, hold_avoidance=hold_avoidance)
    world = sc.world(sc.params.dt)
    truth = DistanceField.from_params(sc.robot, list(sc.obstacles), sc.params)
    rot = np.array([o.rotation for o in sc.obstacles])
    q, now = sc.q0.copy(), 100.0
    tip0 = sc.robot.tip_pose(q)
    hmin, e_p, e_o, states = np.inf, 0.0, 0.0, set()
    try:
        for k in range(ticks or sc.steps):
            now += sc.params.dt
            core.on_joint_state(q.copy(), now, now)
            if k % REPORT_EVERY == 0:
                core.on_obstacles(world.positions(k * sc.params.dt), rot)
            if goal_at is not None and k == goal_at:
                core.on_goal(pin.SE3(tip0.rotation, tip0.translation + np.array([0.0, 0.0, 0.05])))
            out = core.tick(now, now)
            if out is not None:
                q = out
            states.add(core.status.state)
            truth.set_obstacle_poses(world.positions((k + 1) * sc.params.dt))
            hmin = min(hmin, truth.evaluate(q, "none").hstar)
            if goal_at is None:
                ep, eo = error_norms("pose", tip0, sc.robot.tip_pose(q))
                e_p, e_o = max(e_p, ep), max(e_o, eo)
    finally:
        core.stop_workers()
    return hmin, (e_p, e_o), states, core


@pytest.fixture(scope="module")
def hold_on():
    return _run_hold(True)


def test_hold_avoidance_keeps_the_arm_clear_and_the_tip_still(hold_on):
    hmin, (e_p, e_o), states, core = hold_on
    sc = load_scenario("wam_hold_pole")
    assert hmin > 0.8 * sc.params.h_threshold  # offline cts_sim: 0.0999; here the reports lag by up to 17 ticks
    assert e_p <= sc.tolerance[0] and e_o <= sc.tolerance[1]
    assert Mode.SELF_MOTION in states and Mode.NO_SOLUTION not in states
    assert core.status.decisions > 0 and core.status.self_motion_periods > 0
    assert core.status.motion == "hold"


def test_without_hold_avoidance_the_pole_runs_into_the_still_arm():
    hmin, (e_p, _), states, core = _run_hold(False)
    assert hmin <= 0.0  # the case the feature exists for: the assertion above fails here
    assert e_p == 0.0 and states == {Mode.IDLE} and core.status.decisions == 0


def test_a_goal_during_a_hold_ends_it_and_runs_as_a_task():
    _, _, states, core = _run_hold(True, ticks=3000, goal_at=1300)
    assert Mode.TRACKING in states and core.status.goals_accepted == 1
    # the task (5 cm up) ends well before tick 3000: the hold takes over again from where it left the arm
    assert core.mode == Mode.DONE and core.status.goal_reached and core._hold is not None


def test_hold_avoidance_set_live_on_an_idle_arm_arms_the_hold_at_once():
    sc = load_scenario("wam_hold_pole")
    core = _core(sc, hold_avoidance=False)
    q, now = sc.q0.copy(), 100.0
    try:
        for _ in range(3):
            now += sc.params.dt
            core.on_joint_state(q.copy(), now, now)
            core.tick(now, now)
        assert core._hold is None and core.mode == Mode.IDLE
        core.reconfigure(dataclasses.replace(core.cfg, params=dataclasses.replace(core.cfg.params,
                                                                                  hold_avoidance=True)))
        now += sc.params.dt
        core.on_joint_state(q.copy(), now, now)
        core.tick(now, now)
        assert core.cfg.params.hold_avoidance and core._hold is not None and core.status.motion == "hold"
        core.request_stop()  # ~/stop on a hold: it starts afresh from where the arm is
        now += sc.params.dt
        core.on_joint_state(q.copy(), now, now)
        core.tick(now, now)
        assert core._hold is not None and core.mode == Mode.IDLE
    finally:
        core.stop_workers()
