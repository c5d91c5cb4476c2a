"""Live parameter changes in the controller without ROS: config.live_change (the on-set callback's check) and
ControlCore.reconfigure (per-tick checks at once, the CTS knobs from the next task, with a new decision worker)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from controller_sim import Sim, make_core

from cts_ros.controller.approach import TaskSpec
from cts_ros.controller.config import ControllerConfig, effective_values, live_change
from cts_ros.core.strategy import run
from cts_ros.errors import ConfigError


def _values():
    values = effective_values({"robot": "planar4", "task": "planar", "max_joint_velocity": 1.0, "rate_hz": 100.0,
                               "max_tracking_error": 0.1})
    cfg, robot = ControllerConfig.from_params(values)
    return values, cfg, robot


def test_live_change_says_when_and_refuses_with_the_start_up_reason():
    values, cfg, robot = _values()
    new, when = live_change(values, {"stop_clearance": 0.02, "k": 0.05}, robot)
    assert new.stop_clearance == 0.02 and new.params.k == 0.05
    assert when == "stop_clearance: applied at once; k: applies from the next task"
    with pytest.raises(ConfigError, match="max_tracking_error must be > one step"):
        live_change(values, {"max_tracking_error": 0.005}, robot)  # one step: 1.0 / 100 = 0.01 rad
    with pytest.raises(ConfigError, match="delta"):
        live_change(values, {"delta": 1.5}, robot)
    with pytest.raises(ConfigError, match="rate_hz, use_sim_time: read only at start-up"):
        live_change(values, {"rate_hz": 50.0, "use_sim_time": True}, robot)


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_cts_knobs_changed_live_apply_from_the_next_task(worker):
    """A change of k and h_threshold: the per-tick max_tracking_error at once, the knobs not before the next
    task; that task then runs exactly as offline Algorithm 1 with the new knobs (so the new decision worker has
    them too)."""
    sc, core = make_core("planar_point", decision_worker=worker, start_lead_steps=0)
    try:
        old = core.cfg.params
        knobs = {"k": old.k * 1.5, "h_threshold": old.h_threshold * 1.2}
        new = dataclasses.replace(core.cfg, params=dataclasses.replace(old, **knobs),
                                  max_tracking_error=core.cfg.max_tracking_error * 2)
        sim = Sim(core, sc.q0)
        sim.tick()
        first_worker = core.worker
        core.reconfigure(new)
        assert core.cfg.max_tracking_error == new.max_tracking_error  # at once
        assert core.cfg.params is old and core.worker is first_worker  # the knobs wait for the next task
        sim.tick(5)
        assert core.cfg.params is old
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.tick()
        assert core.cfg.params == new.params and core.worker is not first_worker
        for _ in range(400000):
            sim.tick()
            if core.mode in ("done", "no_solution"):
                break
        offline = run(sc.planner(**knobs), sc.q0)
        cmds = np.array(sim.cmds)
        moved = np.concatenate([[True], np.any(np.diff(cmds, axis=0) != 0, axis=1)])
        executed = cmds[moved]
        n = len(offline.q)
        assert np.max(np.abs(executed[:n] - offline.q[:len(executed[:n])])) < 1e-9
        assert core.status.self_motion_periods == len(offline.self_motion)
    finally:
        core.stop_workers()
