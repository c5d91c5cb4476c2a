"""start_task from away (cts_ros.controller.approach), the measured arm (tracking error, goal_reached), and a
failed decision worker that must not poison later tasks: the state machine on a simulated clock."""
from __future__ import annotations

import time

import numpy as np
import pinocchio as pin
import pytest
from controller_sim import (LOWER, UPPER, WAM_HOME, LaggingSim, Sim, assert_steps_within, into_limits_ticks,
                            make_core, make_start_core)

from cts_ros.controller.approach import TaskSpec
from cts_ros.controller.core import ControlCore
from cts_ros.core.scenario import load_scenario
from cts_ros.core.trajectory import error_norms


def test_start_task_away_from_start_approaches_on_a_joint_line_then_runs_the_scenario_task():
    sc, core = make_start_core("wam_one_pole")
    sim = Sim(core, WAM_HOME)
    try:
        first = sim.tick()
        assert first is not None and np.array_equal(first, WAM_HOME)  # home is the first command, as measured
        k = into_limits_ticks(core, WAM_HOME)
        sim.tick(k)  # J4 brought into its limit first
        assert k == 15 and np.array_equal(sim.q, np.clip(WAM_HOME, LOWER, UPPER)) and core.status.phase == ""
        sim.tick()
        assert core.status.state == "tracking" and core.status.phase == "approach"
        n = core.status.steps
        sim.tick(n + 1)
        cmds = np.array(sim.cmds[k + 1:])  # the approach
        steps = np.abs(np.diff(np.array(sim.cmds[k:]), axis=0))
        assert np.max(steps) <= 0.3 / 500.0 + 1e-12
        assert np.max(np.abs(sim.q - sc.q0)) < 1e-12  # exactly at the scenario's start
        # the straight joint line from home passes through the pole: the path turns joint 1 aside, never near it
        assert min(core.field.hstar(q) for q in cmds[::10]) > 0.005
        # then the scenario's own task (its step count and start), not a line from wherever the arm was
        assert core.status.phase == "task" and core.status.steps == sc.steps
        assert core.status.state in ("tracking", "self_motion")
        assert np.allclose(core.traj.start.translation, sc.start.translation)
    finally:
        core.worker.stop()


def test_start_task_approach_that_collides_is_no_solution_and_holds():
    sc = load_scenario("wam_one_pole")
    # a ball around the scenario's start tip: no path can reach the start
    tip = sc.robot.tip_pose(sc.q0).translation
    sc2, core = make_start_core("wam_one_pole", [{"shape": "sphere", "radius": 0.05, "position": tip.tolist()}])
    sim = Sim(core, WAM_HOME)
    try:
        sim.tick(3 + into_limits_ticks(core, WAM_HOME))
        assert core.status.state == "no_solution" and "approach" in core.status.reason
        held = sim.q.copy()
        sim.tick(20)
        assert np.array_equal(sim.q, held) and core.status.state == "no_solution"
    finally:
        core.worker.stop()


def test_start_task_at_the_start_skips_the_approach():
    sc, core = make_start_core("wam_one_pole")
    sim = Sim(core, sc.q0)
    try:
        sim.tick(2)
        assert core.status.phase == "task" and core.status.steps == sc.steps
    finally:
        core.worker.stop()


def test_approach_waits_while_the_arm_does_not_follow():
    sc, core = make_start_core("wam_one_pole")
    sim = Sim(core, WAM_HOME)
    try:
        sim.tick(2 + into_limits_ticks(core, WAM_HOME))
        assert core.status.phase == "approach"
        stuck = sim.q.copy()
        # the driver rejects the commands (e.g. the arm is not active yet): the measured arm stays put
        for _ in range(600):
            sim.now += core.cfg.dt
            core.on_joint_state(stuck, sim.now, sim.now)
            cmd = core.tick(sim.now, sim.now)
        # the command did not run away from the arm: mid-leg it holds beyond half max_tracking_error (a driver's
        # lag at speed is less; holding earlier would put velocity steps into a normal move)
        assert np.max(np.abs(cmd - stuck)) <= 0.5 * core.cfg.max_tracking_error + 0.3 / 500 + 1e-9
        assert np.array_equal(core.tick(sim.now + core.cfg.dt, sim.now + core.cfg.dt), cmd)  # holding
        assert "follow" in core.status.reason and core.status.phase == "approach"
        step_before = core.status.step
        sim.q = cmd.copy()  # the arm catches up: the approach goes on
        sim.tick(10)
        assert core.status.step > step_before and core.status.reason == ""
    finally:
        core.worker.stop()


# --- a failed decision worker does not poison later tasks ----------------------------------------------------
def _planar_start_core(worker: str, **overrides):
    """planar_point from away: an approach (0.3 rad on joint 1), then the scenario's task, its knobs and
    tolerance; 100 Hz as the scenario's dt."""
    sc = load_scenario("planar_point")
    knobs = {k: v for k, v in sc.params.__dict__.items() if k != "dt"}
    sc, core = make_start_core("planar_point", rate_hz=1.0 / sc.params.dt,
                               max_joint_velocity=float(np.min(sc.robot.velocity_limit)), decision_worker=worker,
                               goal_position_tolerance=sc.tolerance[0], goal_orientation_tolerance=sc.tolerance[1],
                               max_tracking_error=0.3, **{**knobs, **overrides})
    return sc, core, Sim(core, sc.q0 + np.array([0.3, 0.0, 0.0, 0.0]))


def _second_goal(core: ControlCore, sim: Sim) -> None:
    """A short line from where the arm is; it must run to the goal."""
    assert core.can_accept_goal() is None
    tip = core.robot.task_vector(core.robot.tip_pose(core.q_cmd))
    core.on_goal(TaskSpec(tip + np.array([0.0, -0.2, 0.0])))
    sim.tick(2)
    assert core.mode in ("tracking", "self_motion") and core.status.phase == "task"
    sim.run_until(("done", "no_solution", "fault"), 100000)
    assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_obstacles_update_during_the_approach_then_the_task_and_a_second_goal_succeed(worker):
    """An `obstacles` message while start_task approaches the scenario's start (no task trajectory yet) is used
    by the approach's own checks and posts no decision job (the worker had crashed on it, and its error had
    failed every later task: `no_solution: decision worker failed`)."""
    sc, core, sim = _planar_start_core(worker)
    try:
        sim.tick(20)
        assert core.status.phase == "approach" and core.mode == "tracking"
        o = core.field.obstacles[0]
        core.on_obstacles((o.position + [0.0, 0.01, 0.0]).reshape(1, 3), o.rotation.reshape(1, 3, 3))
        sim.tick(5)
        assert core.version == 1 and core.status.phase == "approach"
        time.sleep(0.5)  # time for a (wrongly) posted job to fail in the worker
        assert core.worker.error is None
        sim.run_until(("done", "no_solution", "fault"), 100000)
        assert core.status.phase == "task" and core.status.steps == sc.steps
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        assert core.status.self_motion_periods > 0
        _second_goal(core, sim)
    finally:
        core.worker.stop()


@pytest.mark.parametrize("worker", ["thread", "process"])
def test_a_failed_decision_worker_is_reset_for_the_next_task(worker):
    """A worker failure fails its own task (no_solution, holding) but not the next: a new task clears the error
    and, if the worker process died, starts a new one."""
    import os
    import signal

    sc, core, sim = _planar_start_core(worker)
    try:
        sim.run_until(("done", "no_solution", "fault"), 100000)
        assert core.mode == "done"
        if worker == "process":
            pid = core.worker._proc.pid
            os.kill(pid, signal.SIGKILL)
            for _ in range(100):
                if core.worker.error:
                    break
                time.sleep(0.05)
            assert "process ended" in core.worker.error
        else:
            core.worker.error = "RuntimeError: injected"  # what the worker records when a job raises
        tip = core.robot.task_vector(core.robot.tip_pose(core.q_cmd))
        core.on_goal(TaskSpec(tip + np.array([0.0, -0.2, 0.0])))
        sim.tick(3)
        assert core.worker.error is None and core.mode in ("tracking", "self_motion"), core.status.reason
        if worker == "process":
            assert core.worker._proc.pid != pid and core.worker._proc.poll() is None
        assert any("decision worker" in text for _, text in core.events)
        sim.run_until(("done", "no_solution", "fault"), 100000)
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        _second_goal(core, sim)
    finally:
        core.worker.stop()


def _wam_task_core(**overrides):
    sc, core = make_core("wam_one_pole", decision_worker="thread", start_lead_steps=0, max_joint_velocity=1.0,
                         **overrides)
    return sc, core


def test_task_aborted_when_the_arm_does_not_follow_the_commands():
    """The driver rejects every command (the arm stays where it was): the controller must not run the task on
    its own commands and report done; beyond max_tracking_error it aborts the task (fault, reason), holds the
    last command, and does not resume by itself once the arm follows again; a new goal is accepted then."""
    sc, core = _wam_task_core()
    sim = LaggingSim(core, sc.q0)
    try:
        sim.tick()
        sim.frozen = True
        stuck = sim.q.copy()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("done", "no_solution", "fault", "idle"), 400000)
        s = core.status
        assert s.state == "fault" and "not following" in s.reason and "tracking error" in s.reason, s.reason
        assert not s.goal_reached and s.step < sc.steps
        held = sim.cmds[-1].copy()
        limit = core.cfg.max_tracking_error
        assert limit < np.max(np.abs(held - stuck)) <= limit + float(np.max(core.max_step)) + 1e-12
        assert [lvl for lvl, text in core.events if "not following" in text] == ["error"]  # logged once
        assert core.can_accept_goal() and "not following" in core.can_accept_goal()  # no goal while it lags
        sim.tick(200)
        assert s.state == "fault" and np.array_equal(sim.cmds[-1], held)
        # the arm follows again (activated): it reaches the held command, and the task does not resume
        sim.frozen = False
        sim.tick(200)
        assert s.state == "fault" and np.array_equal(sim.cmds[-1], held) and np.array_equal(sim.q, held)
        assert core.can_accept_goal() is None
        assert_steps_within(np.array(sim.cmds), core.max_step)
        # a new goal runs (from the held pose, where the arm now is)
        core.on_goal(TaskSpec(core.robot.tip_pose(held) * pin.SE3(np.eye(3), np.array([0.0, 0.0, 0.02]))))
        sim.tick(2)
        assert core.mode in ("tracking", "self_motion")
        sim.run_until(("done", "no_solution", "fault"), 20000)
        assert (core.mode, s.goal_reached) == ("done", True), s.reason
    finally:
        core.worker.stop()


def test_goal_reached_and_done_come_from_the_measured_arm():
    """`done` and `goal_reached` say where the measured arm is, not where the last command is: a lagging arm
    (100 ticks behind) is waited for; an arm that settles outside the goal tolerance (a 0.02 rad steady-state error
    on joint 1, within max_tracking_error) is `done` but not `goal_reached`, with the measured error."""
    sc, core = _wam_task_core(goal_position_tolerance=0.005)
    sim = LaggingSim(core, sc.q0, lag=100)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("done", "no_solution", "fault"), 400000)
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        n_last = next(i for i in range(len(sim.cmds) - 1, 0, -1) if np.any(sim.cmds[i] != sim.cmds[i - 1]))
        waited = len(sim.cmds) - 1 - n_last
        assert 20 <= waited <= 101, waited  # until the measured arm was within the tolerance of the goal
        e_p, _ = error_norms("pose", sc.goal, core.robot.tip_pose(sim.q))
        assert e_p <= 0.005 and core.status.position_error == pytest.approx(e_p)
    finally:
        core.worker.stop()
    sc, core = _wam_task_core(goal_position_tolerance=0.005)
    sim = LaggingSim(core, sc.q0)
    try:
        sim.tick()
        sim.offset = np.array([0.02, 0, 0, 0, 0, 0, 0])
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("done", "no_solution", "fault"), 400000)
        s = core.status
        assert s.state == "done" and not s.goal_reached, s.reason
        assert "measured tip" in s.reason and s.position_error > 0.005
        assert len(sim.cmds) > sc.steps + 5.0 * core.cfg.rate_hz  # it waited SETTLE_TIMEOUT for the arm
    finally:
        core.worker.stop()


def test_approach_keeps_every_joint_within_its_own_velocity_limit():
    sc, core = make_start_core("wam_one_pole", max_joint_velocity=[0.1, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0])
    sim = Sim(core, WAM_HOME)
    try:
        k = into_limits_ticks(core, WAM_HOME)  # J4 brought into its limit at its own 0.6 rad/s first
        sim.tick(2 + k)
        assert core.status.phase == "approach"
        sim.tick(core.status.steps + 1)
        assert np.max(np.abs(sim.q - sc.q0)) < 1e-12 and core.status.phase == "task"
        assert_steps_within(np.array(sim.cmds[:k + 1]), core.max_step)
        steps = np.abs(np.diff(np.array(sim.cmds[k:]), axis=0))
        assert np.all(steps <= np.array([0.1, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]) / 500 + 1e-12)
        assert np.max(steps[:, 0]) > 0.99 * 0.1 / 500  # joint 1 (it turns aside to pass the pole) at its limit
    finally:
        core.worker.stop()
