"""The per-tick state machine (cts_ros.controller.core) with its decision worker, on a simulated clock: the
first command, freshness, the loop against offline Algorithm 1, obstacles that move, per-joint velocity limits,
and a first measured position outside the joint limits."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from controller_sim import (LOWER, UPPER, WAM_HOME, Sim, assert_steps_within, into_limits_ticks, make_core)

from cts_ros.controller.approach import TaskSpec
from cts_ros.controller.safety import LIMIT_SLACK
from cts_ros.core.scenario import load_scenario
from cts_ros.core.strategy import run


def test_no_command_before_state_then_first_command_is_measured():
    sc, core = make_core("planar_point")
    sim = Sim(core, sc.q0)
    try:
        assert core.tick(1.0) is None and core.status.state == "waiting_for_state"
        q_meas = sc.q0 + 0.01
        core.on_joint_state(q_meas, 1.0, 1.0)
        cmd = core.tick(1.001)
        assert np.array_equal(cmd, q_meas)
        # stale states: fault, holding; fresh again: the fault clears
        held = core.tick(5.0)
        assert core.status.state == "fault" and np.array_equal(held, q_meas)
        core.on_joint_state(q_meas, 5.0, 5.0)
        core.tick(5.001)
        assert core.status.state == "idle"
    finally:
        core.worker.stop()
        del sim


def test_a_state_re_sent_with_the_same_stamp_is_not_fresh():
    # a stuck publisher re-sending its last state (same header stamp) must not keep the controller going
    sc, core = make_core("planar_point")
    try:
        core.on_joint_state(sc.q0, 1.0, 1.0)
        core.tick(1.001)
        assert core.status.state == "idle"
        for k in range(1, 30):  # arrives every tick, always stamped 1.0
            core.on_joint_state(sc.q0, 1.0 + 0.01 * k, 1.0)
            core.tick(1.001 + 0.01 * k)
        assert core.status.state == "fault"
        core.on_joint_state(sc.q0, 1.3, 1.3)  # a new measurement: fresh again
        core.tick(1.301)
        assert core.status.state == "idle"
    finally:
        core.worker.stop()


@pytest.mark.parametrize("scenario, worker, lead", [("planar_point", "process", 500), ("planar_point", "thread", 0),
                                                     ("planar_point", "process", 0),
                                                     ("wam_two_poles", "process", 10**6)])
def test_online_loop_reproduces_offline_algorithm_1(scenario, worker, lead):
    """The loop with its worker executes exactly the offline Algorithm 1 run (core.strategy.run), step for
    step, while never waiting inside a tick: until a decision is ready it holds and publishes the hold.
    Both worker kinds (a child process, the default, and a thread), with and without plan-ahead at the start.
    Two poles planned whole before moving: the worker's predicted path is the loop's, bit for bit, through five
    self-motion periods (distances a function of q alone, the period executed exactly as rolled out), so no
    decision is ever waited for."""
    sc, core = make_core(scenario, decision_worker=worker, start_lead_steps=lead)
    offline = run(sc.planner(), sc.q0)
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        for _ in range(400000):
            sim.tick()
            if core.mode in ("done", "no_solution"):
                break
        cmds = np.array(sim.cmds)
        moved = np.concatenate([[True], np.any(np.diff(cmds, axis=0) != 0, axis=1)])
        executed = cmds[moved]  # drop the holds while waiting for decisions
        n = len(offline.q)
        assert len(executed) >= n - 1
        assert np.max(np.abs(executed[:n] - offline.q[:len(executed[:n])])) < 1e-9
        assert core.status.self_motion_periods == len(offline.self_motion)
        expected = "done" if offline.task_completed else "no_solution"
        assert core.mode == expected
        # each period's decision came from the worker, its latency measured in ticks (-1 until one is)
        assert core.status.decisions == core.status.self_motion_periods
        assert core.status.decision_latency_ticks >= 0
        s = core.status
        if lead >= sc.steps:
            # the whole task was planned before the arm moved: every decision was ready at its step
            assert s.start_wait_ticks > 0 and s.decision_wait_ticks == 0 and s.decision_lead_ticks >= 0
        else:
            # no plan-ahead: the arm moved at once; a decision not ready at its step was waited for by holding
            assert s.start_wait_ticks == 0
        # every tick published a command; each one that did not move is a tick spent waiting (at the start or for
        # a decision) or the final one, reporting done
        holds = int(np.sum(~moved))
        assert holds - (s.start_wait_ticks + s.decision_wait_ticks) in (0, 1), (holds, s)
    finally:
        core.worker.stop()


def swept_clearance(field, cmds: np.ndarray, samples: int = 11) -> float:
    """min H* along the joint-space segments between consecutive commands (the path the arm sweeps), sampled
    ``samples`` points a segment, ends included: an independent check of what the swept test promises."""
    s = np.linspace(0.0, 1.0, samples)[:, None]
    return min(field.hstar(q) for a, b in zip(cmds[:-1], cmds[1:]) for q in a + s * (b - a))


def test_obstacle_moved_onto_the_path_stops_without_collision():
    """An obstacle moved onto the end-effector's path ahead (not onto the arm: it is clear of the arm when it
    arrives), under gradient projection, which cannot steer the tip around it: the loop stops short of it
    (no_solution, holding), every command and the path swept between them keeping collision_margin +
    stop_clearance from it."""
    sc, core = make_core("planar_point", method="gradient_projection")
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.tick(50)
        ahead = np.asarray(core.traj.reference(core.t + 30), dtype=float)  # the tip's reference 30 steps on
        core.on_obstacles(np.array([[ahead[0], ahead[1], 0.0]]), np.eye(3).reshape(1, 3, 3))
        n0 = len(sim.cmds)
        sim.tick()
        assert core.version == 1 and core.field.hstar(core.q_cmd) > 0.1  # ahead of the arm, not on it
        sim.tick(60)
        assert core.mode == "no_solution" and "stop_clearance" in core.status.reason, core.status.reason
        assert core.t < 50 + 30  # it stopped before the tip got there
        held = sim.cmds[-1]
        sim.tick(10)
        assert np.array_equal(sim.cmds[-1], held)
        margin = core.cfg.params.collision_margin + core.cfg.stop_clearance
        cmds = np.array(sim.cmds[n0 - 1:])  # from the last command before the move
        assert swept_clearance(core.field, cmds) > margin
        assert not any(core.field.swept_collision(a, b, margin=margin)[0] for a, b in zip(cmds[:-1], cmds[1:]))
    finally:
        core.worker.stop()


@pytest.mark.parametrize("stop_clearance", [0.0, 0.005])
def test_commands_keep_stop_clearance_from_obstacles(stop_clearance):
    # gradient projection drives the WAM into the pole (offline it collides at step ~3619): the loop holds before
    # the step that would collide, and with stop_clearance it holds that much earlier, leaving a real arm room
    # to overshoot the stopping command
    sc, core = make_core("wam_one_pole", method="gradient_projection", stop_clearance=stop_clearance)
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("done", "no_solution"), 20000)
        assert core.mode == "no_solution"
        cmds = np.array(sim.cmds[-300:])
        h = [core.field.hstar(q) for q in cmds]
        assert min(h) > stop_clearance  # every command sent keeps the clearance
        # and so does the path the arm sweeps between them (README: a step whose swept path comes within
        # collision_margin + stop_clearance is not sent), sampled independently of the controller's swept check
        assert swept_clearance(core.field, cmds) > core.cfg.params.collision_margin + stop_clearance
        if stop_clearance > 0:
            assert "stop_clearance" in core.status.reason
        else:
            assert min(h) < 0.005  # without it the arm is commanded right up to the pole
    finally:
        core.worker.stop()


def test_obstacle_change_during_self_motion_is_rechecked():
    sc, core = make_core("planar_point")
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.run_until(("self_motion", "done", "no_solution"), 100000)
        assert core.mode == "self_motion"
        v0, pv0 = core.version, core.plan_version
        tol = core.cfg.params.obstacle_recheck_tolerance
        o = core.field.obstacles[0]
        # a change within obstacle_recheck_tolerance of what the plan assumed: the field has it, the plan stays
        core.on_obstacles((o.position + [0.0, 0.0, 0.5 * tol]).reshape(1, 3), o.rotation.reshape(1, 3, 3))
        sim.tick()
        assert core.version == v0 + 1 and core.plan_version == pv0 and core.status.obstacle_updates_kept == 1
        assert core.status.rechecks == 0 and core.mode == "self_motion"
        # beyond it: the period is rolled out again against the new set
        o = core.field.obstacles[0]
        core.on_obstacles((o.position + [0.0, 0.0, 2 * tol]).reshape(1, 3), o.rotation.reshape(1, 3, 3))
        sim.tick()
        assert core.version == v0 + 2 and core.plan_version == pv0 + 1
        for _ in range(100000):
            sim.tick()
            if core.status.rechecks or core.mode in ("done", "no_solution"):
                break
        assert core.status.rechecks >= 1  # the period was rolled out again against the new set
        assert core.period is None or core.period.version == core.plan_version
        # noise below obstacle_tolerance keeps the set (and the plan)
        v1 = core.version
        o = core.field.obstacles[0]
        core.on_obstacles((o.position + 1e-6).reshape(1, 3), o.rotation.reshape(1, 3, 3))
        sim.tick()
        assert core.version == v1
    finally:
        core.worker.stop()


def sc_tolerance(name: str) -> tuple[float, float]:
    return load_scenario(name).tolerance


@pytest.mark.parametrize("worker", ["process", "thread"])
def test_loop_off_the_predicted_path_asks_for_its_own_decision(worker):
    """If the loop's state is not the one the worker predicted (here: nudged by 1e-6 rad after the start), the
    anticipated decision does not apply; the loop asks for one at exactly its own (t, q), and is not stuck."""
    sc, core = make_core("planar_point", decision_worker=worker, start_lead_steps=0,
                         goal_position_tolerance=sc_tolerance("planar_point")[0],
                         goal_orientation_tolerance=sc_tolerance("planar_point")[1])
    offline = run(sc.planner(), sc.q0, sc.tolerance)
    assert offline.success  # offline, Algorithm 1 reaches the goal: a 1e-6 rad nudge must not change that
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.tick(3)
        core.q_cmd = core.q_cmd + 1e-6  # off the worker's predicted path (the next step absorbs it)
        sim.run_until(("done", "no_solution"), 400000)
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        assert core.status.decisions >= 1 and core.status.self_motion_periods >= 1
    finally:
        core.worker.stop()


def test_per_joint_velocity_limits_keep_the_loop_equal_to_offline_algorithm_1():
    """max_joint_velocity per joint (joint 3 slower than the task wants): the planner scales its steps to each
    joint's limit (the safety filter has nothing to clip), in the loop and in the decision worker process alike,
    so the loop still executes the offline Algorithm 1 run with those limits step for step, every decision
    ready when its step comes (planned whole before moving)."""
    vmax = np.array([10.0, 10.0, 2.0, 10.0])
    sc, core = make_core("planar_point", max_joint_velocity=vmax.tolist(), start_lead_steps=10**6)
    sim = Sim(core, sc.q0)
    try:
        sim.tick()
        core.on_goal(TaskSpec(sc.goal, sc.steps, sc.start, sc.angle_path))
        sim.tick()
        offline_pl = sc.planner()
        offline_pl.step_limit = core.planner.step_limit.copy()
        assert np.all(offline_pl.step_limit <= vmax * sc.params.dt) and offline_pl.step_limit[2] < 0.02
        offline = run(offline_pl, sc.q0)
        assert offline.limited_steps > 0  # the limit binds
        sim.run_until(("done", "no_solution"), 400000)
        cmds = np.array(sim.cmds)
        assert_steps_within(cmds, vmax * sc.params.dt)
        assert np.max(np.abs(np.diff(cmds, axis=0))[:, 2]) > 0.99 * 0.02  # joint 3 ran at its limit
        moved = np.concatenate([[True], np.any(np.diff(cmds, axis=0) != 0, axis=1)])
        executed = cmds[moved]
        n = len(offline.q)
        assert len(executed) >= n - 1
        assert np.max(np.abs(executed[:n] - offline.q[:len(executed[:n])])) == 0.0
        s = core.status
        assert s.commands_filtered == 0 and s.decision_wait_ticks == 0
        assert s.self_motion_periods == len(offline.self_motion) > 0
    finally:
        core.worker.stop()


def test_first_command_outside_the_limits_is_the_measurement_then_brought_in_at_the_velocity_limit():
    """The WAM's home pose rests J4 = 3.13 past the 3.1 limit (here J2 below its limit and J7 a hair past its own
    too): the first command is the measured position exactly, then each joint out there moves straight in at
    its own max_step per tick (monotonically, never farther out), reaching its limit exactly after
    ceil(excess / max_step) ticks, and stays inside; the others hold. Said once: diagnostics reason and value, one
    log line. A goal that arrives meanwhile waits and starts once every joint is inside."""
    vmax = np.array([0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0])
    sc, core = make_core("wam_one_pole", max_joint_velocity=vmax.tolist())  # 500 Hz; no start_task: idle
    q0 = WAM_HOME.copy()
    q0[1] = LOWER[1] - 0.0173
    q0[6] = UPPER[6] + 0.0005
    sim = Sim(core, q0)
    try:
        first = sim.tick()
        assert np.array_equal(first, q0)
        s = core.status
        ms = core.max_step
        excess = np.abs(np.clip(q0, LOWER, UPPER) - q0)
        n = np.ceil(excess / ms).astype(int)
        assert n.tolist() == [0, 18, 0, 25, 0, 0, 1] and into_limits_ticks(core, q0) == 25
        assert s.first_command_clip == pytest.approx(0.03)
        assert s.reason.startswith("measured position outside the joint limits by 0.03 rad"), s.reason
        assert "wam_j4 3.13 > 3.1" in s.reason and "wam_j2" in s.reason and "wam_j7" in s.reason
        assert "over 25 ticks" in s.reason
        sim.tick(3)
        goal = TaskSpec(core.robot.tip_pose(np.clip(q0, LOWER, UPPER)) * pin.SE3(np.eye(3), np.array([0, 0, 0.02])))
        core.on_goal(goal)
        assert core.can_accept_goal() is None  # accepted, it waits
        sim.tick(25 - 3)
        cmds = np.array(sim.cmds)
        assert len(cmds) == 26 and core.mode == "idle" and s.goals_accepted == 0  # the goal waited
        assert_steps_within(cmds, ms)
        out = np.maximum(LOWER - cmds, 0.0) + np.maximum(cmds - UPPER, 0.0)  # how far outside, per tick and joint
        assert np.all(np.diff(out, axis=0) <= 0)  # never farther out, monotonically in
        for j in range(7):
            if n[j] == 0:
                assert np.all(cmds[:, j] == q0[j])  # inside: held
                continue
            # moving in (the other way is never taken), at full max_step until the last, partial step
            d = np.diff(cmds[:, j])
            assert np.all(np.sign(d[:n[j]]) == np.sign(np.clip(q0[j], LOWER[j], UPPER[j]) - q0[j]))
            assert np.allclose(np.abs(d[:n[j] - 1]), ms[j], rtol=0, atol=1e-12)
            assert np.all(out[:n[j], j] > 0) and np.all(out[n[j]:, j] == 0)  # in after exactly n[j] ticks
            assert np.all(cmds[n[j]:, j] == np.clip(q0[j], LOWER[j], UPPER[j]))  # at the limit, and stays
        assert np.all(cmds[-1] >= LOWER) and np.all(cmds[-1] <= UPPER)
        assert s.commands_filtered == 0
        assert s.state == "idle" and "brought in" in s.reason
        sim.tick()  # every joint is inside: the waiting goal starts
        assert s.goals_accepted == 1 and core.mode in ("tracking", "self_motion") and s.phase == "task"
        assert [lvl for lvl, text in core.events if "outside the joint limits" in text] == ["warn"]
        assert_steps_within(np.array(sim.cmds), ms)
    finally:
        core.worker.stop()
    sc, core = make_core("planar_point")
    sim = Sim(core, sc.q0)
    try:
        sim.tick(3)
        assert core.status.first_command_clip == 0.0 and "outside" not in core.status.reason
        assert not core.events
    finally:
        core.worker.stop()


def test_bringing_the_first_command_in_pauses_on_stale_states():
    sc, core = make_core("wam_one_pole")
    sim = Sim(core, WAM_HOME)
    try:
        k = into_limits_ticks(core, WAM_HOME)
        assert k > 5
        sim.tick(5)  # the first command and 4 steps in
        held = sim.q.copy()
        assert UPPER[3] < held[3] < WAM_HOME[3]
        sim.now += 1.0  # the last state is older than state_timeout: fault, holding
        sim.tick(20, fresh=False)
        assert core.status.state == "fault" and np.array_equal(sim.q, held)
        assert all(np.array_equal(c, held) for c in sim.cmds[5:])
        sim.tick(k - 5)  # fresh again: it goes on, k steps in all
        assert core.status.state == "idle" and UPPER[3] < sim.q[3]
        sim.tick()
        assert sim.q[3] == UPPER[3]
        assert_steps_within(np.array(sim.cmds), core.max_step)
    finally:
        core.worker.stop()


def test_first_measured_position_farther_out_than_the_slack_waits():
    sc, core = make_core("wam_one_pole")
    q = WAM_HOME.copy()
    q[3] = UPPER[3] + LIMIT_SLACK + 0.01
    try:
        core.on_joint_state(q, 1.0, 1.0)
        assert core.tick(1.001) is None
        assert core.status.state == "waiting_for_state" and "outside the joint limits" in core.status.reason
        assert core.q_cmd is None and core.can_accept_goal() is not None
        core.on_joint_state(WAM_HOME, 1.002, 1.002)  # within the slack: taken as it is
        assert np.array_equal(core.tick(1.003), WAM_HOME)
    finally:
        core.worker.stop()
