"""Joint moves (cts_ros.controller.moves, move_loop): the ruckig profiles per tick, the refusals, and the moves in
ControlCore on a simulated clock (arrival, a refused colliding move, braking for new obstacles and on ~/stop);
the smooth task timing (cts_ros.core.trajectory)."""
from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from controller_sim import Sim, assert_steps_within, make_core

from cts_ros.controller.moves import (LIMIT_SCALE, JointProfile, MoveLimits, MoveRequest, joint_target,
                                      path_collision, plan_move)
from cts_ros.controller.safety import safe_command
from cts_ros.core.distance import DistanceField
from cts_ros.core.model import load_robot
from cts_ros.core.scenario import load_scenario
from cts_ros.core.trajectory import LineTrajectory, smooth_scaling
from cts_ros.errors import InputError

WAM = load_robot("wam7")
NAMES = WAM.joint_names
DT = 0.002
LIM = MoveLimits(np.array([0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0]), np.full(7, 1.0), np.full(7, 5.0))


def _diffs(cmds: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d1 = np.diff(cmds, axis=0)
    return d1, np.diff(d1, axis=0), np.diff(d1, n=2, axis=0)


@pytest.mark.parametrize("seed", range(6))
def test_profile_keeps_the_limits_per_tick_reaches_the_target_and_ends_at_rest(seed):
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(WAM.lower, WAM.upper)
    q1 = rng.uniform(WAM.lower, WAM.upper)
    lim = LIM.scaled()
    p = JointProfile(q0, q1, lim, DT)
    cmds = p.samples()
    assert len(cmds) == p.ticks + 1 and p.ticks > 10
    assert np.array_equal(cmds[-1], q1) and np.array_equal(p.command(p.ticks + 5), q1)  # exactly, and it stays
    d1, d2, d3 = _diffs(cmds)
    # the differences of samples of a profile within the limits: |step| <= v dt, |change| <= a dt^2, ... <= j dt^3
    assert np.all(np.abs(d1) <= lim.velocity * DT + 1e-12)
    assert np.all(np.abs(d2) <= lim.acceleration * DT ** 2 + 1e-12)
    assert np.all(np.abs(d3) <= lim.jerk * DT ** 3 + 1e-12)
    # time-optimal: some joint reaches its velocity, acceleration or jerk limit
    assert np.max(np.abs(d1) / (lim.velocity * DT)) > 0.99 or np.max(np.abs(d2) / (lim.acceleration * DT ** 2)) > 0.99
    # from rest to rest: the first and last steps are tiny next to the largest
    big = np.max(np.abs(d1))
    assert np.max(np.abs(d1[0])) < 0.01 * big and np.max(np.abs(d1[-1])) < 0.01 * big
    # every sample on the straight segment (the swept test's path)
    t = (cmds - q0) @ (q1 - q0) / ((q1 - q0) @ (q1 - q0))
    assert np.all(np.diff(t) >= 0) and np.allclose(q0 + t[:, None] * (q1 - q0), cmds, atol=1e-12)
    lo, hi = np.minimum(q0, q1), np.maximum(q0, q1)
    assert np.all(cmds >= lo - 1e-12) and np.all(cmds <= hi + 1e-12)
    # the safety filter never changes a step of it (max_step = max_joint_velocity / rate, the limits unscaled)
    for a_, b_ in zip(cmds, cmds[1:]):
        assert not safe_command(a_, b_, WAM.lower, WAM.upper, LIM.velocity * DT)[1]


def test_brake_from_mid_profile_comes_to_rest_on_the_line_within_the_limits():
    q0, q1 = np.zeros(7), np.array([1.5, 0.5, 0.0, 1.0, 0.0, 0.0, 0.0])
    lim = LIM.scaled()
    p = JointProfile(q0, q1, lim, DT)
    k = p.ticks // 3
    b = p.brake(k)
    assert np.array_equal(b.start, p.command(k))
    cmds = np.vstack([p.samples()[:k + 1], b.samples()[1:]])
    d1, d2, d3 = _diffs(cmds)
    assert np.all(np.abs(d1) <= lim.velocity * DT + 1e-12)
    assert np.all(np.abs(d2) <= lim.acceleration * DT ** 2 + 1e-12)
    assert np.all(np.abs(d3) <= lim.jerk * DT ** 3 + 1e-9)
    assert b.ticks > 0 and np.max(np.abs(d1[-1])) < 0.01 * np.max(np.abs(d1))
    # short of the target, on the segment q0 -> q1
    s = (b.q1 - q0) @ (q1 - q0) / ((q1 - q0) @ (q1 - q0))
    assert 0 < s < 1 and np.allclose(q0 + s * (q1 - q0), b.q1, atol=1e-9)


def test_joint_target_refuses_with_the_reason():
    ok = joint_target(list(reversed(NAMES)), [0.1] * 7, NAMES, WAM.lower, WAM.upper)
    assert np.allclose(ok, 0.1)
    cases = [
        (NAMES[:6], [0.0] * 6, "missing joint(s) ['wam_j7']"),
        ([*NAMES[:6], "elbow"], [0.0] * 7, "unknown joint name(s) ['elbow']"),
        ([*NAMES[:6], NAMES[0]], [0.0] * 7, "more than once"),
        (NAMES, [0.0] * 6, "7 names but 6 positions"),
        (NAMES, [0.0, float("nan"), 0, 0, 0, 0, 0], "non-finite target for ['wam_j2']"),
        (NAMES, [0.0, 0.0, 0.0, 3.2, 0.0, 0.0, 0.0], "wam_j4 3.2 outside [-0.9, 3.1]"),
    ]
    for names, pos, why in cases:
        with pytest.raises(InputError) as err:
            joint_target(names, pos, NAMES, WAM.lower, WAM.upper)
        assert why in str(err.value), (why, str(err.value))


def test_a_move_through_an_obstacle_is_refused_with_the_reason():
    """From the WAM's home the straight joint line to wam_one_pole's start sweeps through the pole (the approach
    turns joint 1 aside for it): a joint move there is refused; its first half is clear and accepted."""
    sc = load_scenario("wam_one_pole")
    f = DistanceField(sc.robot, sc.obstacles)
    home = np.array([0.0, -2.0, 0.0, 3.1, 0.0, 0.0, 0.0])
    with pytest.raises(InputError) as err:
        plan_move("joint_goal", home, sc.q0, f, LIM.scaled(), DT, 0.01)
    assert "would come within 0.01 m of an obstacle" in str(err.value) and "refused" in str(err.value)
    assert path_collision(f, [home, sc.q0], 0.0) is not None  # it would really collide, not only come close
    mv = plan_move("joint_goal", sc.q0, sc.q0 + np.array([0.2, 0, 0, 0, 0, 0, 0]), f, LIM.scaled(), DT, 0.01)
    assert mv.total_ticks > 0


# --- moves in the control loop -------------------------------------------------------------------------------
def _move_core(**overrides):
    sc, core = make_core("wam_one_pole", decision_worker="thread", start_lead_steps=0,
                         max_joint_velocity=[0.5, 0.5, 0.6, 0.6, 1.0, 1.0, 1.0], **overrides)
    return sc, core, Sim(core, sc.q0)


def test_joint_move_arrives_with_progress_and_status_and_keeps_the_limits():
    sc, core, sim = _move_core()
    try:
        sim.tick()
        target = sc.q0 + np.array([0.3, -0.1, 0.2, 0.1, -0.3, 0.2, 0.4])
        core.on_goal(MoveRequest("joint_goal", target))
        sim.tick()
        s = core.status
        assert (s.state, s.phase, s.motion) == ("tracking", "move", "joint_goal") and s.steps > 0
        assert core.can_accept_goal() and "joint move (joint_goal) is running" in core.can_accept_goal()
        seen = []
        while core.mode == "tracking":
            sim.tick()
            seen.append(s.progress)
        assert (s.state, s.goal_reached, s.progress) == ("done", True, 1.0) and "joint_goal done" in s.reason
        assert np.array_equal(sim.q, target) and core.can_accept_goal() is None
        assert np.all(np.diff(seen) >= 0) and 0 < seen[0] < 0.1
        cmds = np.array(sim.cmds)
        assert_steps_within(cmds, core.max_step)
        _, d2, _ = _diffs(cmds)
        assert np.all(np.abs(d2) <= core.cfg.max_joint_acceleration * core.cfg.dt ** 2 + 1e-12)
        assert s.commands_filtered == 0
    finally:
        core.worker.stop()


def test_joint_move_that_would_collide_is_refused_in_the_loop_and_holds():
    sc, core, sim = _move_core()
    try:
        home = np.array([0.0, -2.0, 0.0, 3.1, 0.0, 0.0, 0.0])
        sim.tick()
        core.on_goal(MoveRequest("go_home", home))  # sc.q0 -> home sweeps through the pole
        sim.tick(3)
        s = core.status
        assert s.state == "no_solution" and s.reason.startswith("go_home refused: the path would come within")
        assert s.goal_rejection.startswith("go_home:") and s.rejected_goals == 1
        assert np.array_equal(sim.q, sc.q0)
    finally:
        core.worker.stop()


def _moving(core, sim, target, ticks):
    sim.tick()
    core.on_goal(MoveRequest("joint_goal", target))
    sim.tick(ticks)
    assert core.mode == "tracking" and core.status.phase == "move"


def test_new_obstacle_on_the_path_brakes_the_move_to_rest_without_a_velocity_step():
    sc, core, sim = _move_core()
    try:
        target = sc.q0 + np.array([0.8, 0, 0, 0, 0, 0, 0])
        _moving(core, sim, target, 300)
        # the pole moved to where the tip will be at the target
        tip = core.robot.tip_pose(target).translation
        o = core.field.obstacles[0]
        core.on_obstacles(tip.reshape(1, 3), o.rotation.reshape(1, 3, 3))
        sim.tick()
        s = core.status
        assert core.mode == "tracking" and "with the new obstacles" in s.reason and "braked" in s.reason
        sim.run_until(("no_solution", "done", "idle", "fault"), 5000)
        assert s.state == "no_solution" and "with the new obstacles" in s.reason, s.reason
        cmds = np.array(sim.cmds)
        d1, d2, _ = _diffs(cmds)
        assert np.all(np.abs(d2) <= core.cfg.max_joint_acceleration * core.cfg.dt ** 2 + 1e-12)  # no step
        assert np.max(np.abs(d1[-1])) < 1e-5  # at rest
        assert core.field.hstar(sim.q) > 0.01 and np.max(np.abs(sim.q - target)) > 0.1
        held = sim.q.copy()
        sim.tick(50)
        assert np.array_equal(sim.q, held)
    finally:
        core.worker.stop()


def test_stop_brakes_a_move_to_rest_then_idle():
    sc, core, sim = _move_core()
    try:
        target = sc.q0 + np.array([0.8, 0, 0, 0, 0, 0, 0])
        _moving(core, sim, target, 400)
        core.request_stop()
        sim.tick()
        assert core.mode == "tracking" and "braking to rest" in core.status.reason
        sim.run_until(("idle", "no_solution", "done", "fault"), 5000)
        assert core.mode == "idle" and "stopped" in core.status.reason
        d1, d2, _ = _diffs(np.array(sim.cmds))
        assert np.all(np.abs(d2) <= core.cfg.max_joint_acceleration * core.cfg.dt ** 2 + 1e-12)
        assert np.max(np.abs(d1[-1])) < 1e-5 and np.max(np.abs(sim.q - target)) > 0.05
    finally:
        core.worker.stop()


# --- task timing ----------------------------------------------------------------------------------------------
def test_smooth_scaling_is_the_paper_speed_with_bounded_acceleration():
    n, ramp = 1000, 0.25
    s = smooth_scaling(n * DT, ramp, DT)
    ds = np.diff(s)
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(ds >= 0)
    assert np.max(ds) <= 1.0 / n + 1e-12 and np.max(ds) > 0.999 / n  # cruises at the paper's per-step speed
    assert np.max(np.abs(np.diff(ds))) <= (1.0 / n) / (ramp / DT) + 1e-12  # acceleration bound per step
    assert ds[0] < 0.01 / n and ds[-1] < 0.01 / n  # from rest, to rest
    assert abs(len(ds) - (n + ramp / DT)) <= 2  # the ramp time longer
    tr = LineTrajectory("position", np.zeros(3), np.array([0.3, 0.0, 0.0]), n)
    sm = tr.smooth(ramp, DT)
    assert sm.steps == len(ds) and np.allclose(sm.reference(sm.steps), tr.goal)
    assert np.allclose(sum(sm.velocity(t) for t in range(sm.steps)), tr.goal)  # the steps add up to the line
    assert tr.smooth(0.0, DT) is tr


@pytest.mark.parametrize("timing", ["smooth", "paper"])
def test_task_timing_smooth_starts_and_ends_a_goal_pose_task_without_a_velocity_step(timing):
    # the pole far away: no self motion (H* > H_th), the commands are the task's alone
    far = [{"shape": "cylinder", "radius": 0.01, "length": 0.7, "position": [3.0, 3.0, 0.0]}]
    sc, core, sim = _move_core(task_timing=timing, task_ramp_time=0.5, obstacle_shapes=far)
    try:
        sim.tick()
        goal = core.robot.tip_pose(sc.q0) * pin.SE3(np.eye(3), np.array([0.0, 0.0, -0.05]))
        core.on_goal(goal)
        sim.run_until(("done", "no_solution", "fault"), 20000)
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        cmds = np.array(sim.cmds)
        moving = np.flatnonzero(np.max(np.abs(np.diff(cmds, axis=0)), axis=1) > 0)
        d1 = np.diff(cmds, axis=0)[moving[0]:moving[-1] + 1]
        big = np.max(np.linalg.norm(d1, axis=1))
        first, last = np.linalg.norm(d1[0]), np.linalg.norm(d1[-1])
        if timing == "smooth":
            assert first < 0.01 * big and last < 0.01 * big
            n_paper = int(np.ceil(0.05 / core.cfg.task_speed * core.cfg.rate_hz))
            assert abs(core.status.steps - (n_paper + 0.5 * core.cfg.rate_hz)) <= 2
        else:  # the paper's constant per-step xdot: full speed from the first step
            assert first > 0.9 * big and core.status.steps == int(np.ceil(0.05 / core.cfg.task_speed * 500))
    finally:
        core.worker.stop()


def test_limits_are_scaled_below_the_safety_filter():
    lim = LIM.scaled(np.full(7, 0.3))
    assert np.allclose(lim.velocity, np.minimum(LIM.velocity, 0.3) * LIMIT_SCALE)
    assert np.allclose(lim.acceleration, LIM.acceleration * LIMIT_SCALE)


def test_cts_sim_runs_a_scenario_with_smooth_task_timing(capsys):
    """cts_sim --set task_timing=smooth: the scenario's line with the ramps (the ramp time longer), still a
    success; the default output has no timing keys (paper); a bad value is refused (exit 2)."""
    import json

    from cts_ros.cli.sim import main

    assert main(["planar_point", "--json", "--no-progress", "--set", "task_timing=smooth",
                 "--set", "task_ramp_time=0.5"]) == 0
    smooth = json.loads(capsys.readouterr().out)
    assert main(["planar_point", "--json", "--no-progress"]) == 0
    paper = json.loads(capsys.readouterr().out)
    sc = load_scenario("planar_point")
    assert paper["steps"] == sc.steps and "task_timing" not in paper
    assert smooth["success"] and smooth["task_timing"] == "smooth"
    assert abs(smooth["steps"] - (sc.steps + 0.5 / sc.params.dt)) <= 2
    assert main(["planar_point", "--json", "--set", "task_timing=fast"]) == 2
    assert "not paper or smooth" in capsys.readouterr().err


def test_a_move_held_for_stale_states_goes_on_from_rest():
    """Stale joint states mid-move hold the command (fault); with fresh states again the move goes on from rest on
    a new profile (no jump to the old profile's speed) and arrives."""
    sc, core, sim = _move_core()
    try:
        target = sc.q0 + np.array([0.8, 0, 0, 0, 0, 0, 0])
        _moving(core, sim, target, 300)
        sim.tick(80, fresh=False)  # > state_timeout (0.1 s at 500 Hz)
        assert core.status.state == "fault"
        n = len(sim.cmds)
        sim.run_until(("done", "no_solution", "fault"), 20000)
        assert (core.mode, core.status.goal_reached) == ("done", True), core.status.reason
        assert np.array_equal(sim.q, target)
        _, d2, _ = _diffs(np.array(sim.cmds[n - 2:]))  # from the held command on
        assert np.all(np.abs(d2) <= core.cfg.max_joint_acceleration * core.cfg.dt ** 2 + 1e-12)
    finally:
        core.worker.stop()
