"""Frames of the URDF for goals and obstacles (pinocchio, no tf), the goal lifecycle (GoalLog) through the
control core, and the machine-readable status values (no DDS)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pinocchio as pin
import pytest

from controller_sim import Sim, make_core
from cts_ros.controller.inputs import frame_in_base, parse_goal, poses_to_base
from cts_ros.controller.status import GoalLog, GoalState, Status, status_values
from cts_ros.core.model import load_robot
from cts_ros.errors import InputError

# barrett-wam-can.md §8.1: Spong DH rows (a, alpha, d) from libbarrett's base frame (world_to_base = identity)
DH = [(0.0, -math.pi / 2, 0.0), (0.0, math.pi / 2, 0.0), (0.045, -math.pi / 2, 0.55), (-0.045, math.pi / 2, 0.0),
      (0.0, -math.pi / 2, 0.3), (0.0, math.pi / 2, 0.0), (0.0, 0.0, 0.0609)]


def _dh(q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    for (a, alpha, d), th in zip(DH, q):
        ct, st, ca, sa = math.cos(th), math.sin(th), math.cos(alpha), math.sin(alpha)
        T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st], [0, sa, ca, d],
                          [0, 0, 0, 1.0]])
    return T


@pytest.fixture(scope="module")
def wam():
    return load_robot("wam7")


def test_wam_shoulder_is_libbarretts_base_frame_0346_m_above_the_plate(wam):
    """wam_shoulder is where libbarrett's kinematics start: its DH chain from there gives the URDF's tool frame,
    and it sits 0.346 m straight above wam_base (the mounting plate, the controller's base frame)."""
    T = frame_in_base(wam, "wam_shoulder", "wam_base", None)  # fixed: no joint state needed
    assert np.allclose(T.translation, [0, 0, 0.346]) and np.allclose(T.rotation, np.eye(3))
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(wam.lower, wam.upper)
        tool_in_shoulder = frame_in_base(wam, "wam_tool", "wam_shoulder", q)
        assert np.allclose(tool_in_shoulder.homogeneous, _dh(q), atol=1e-9)


def test_a_goal_in_wam_shoulder_or_in_the_tool_frame_lands_in_the_base_frame(wam):
    g = parse_goal("wam_shoulder", "wam_base", (0.4, -0.1, 0.2), (0, 0, 0, 1), robot=wam)
    assert np.allclose(g.translation, [0.4, -0.1, 0.546]) and np.allclose(g.rotation, np.eye(3))
    q = np.array([0.3, -1.0, 0.2, 2.0, 0.1, 0.4, -0.2])
    # the identity in the tool frame is the tool's pose where this joint state puts it
    g = parse_goal("wam_tool", "wam_base", (0, 0, 0), (0, 0, 0, 1), robot=wam, q=q)
    assert g.isApprox(wam.tip_pose(q), 1e-9)
    # 5 cm along the tool's z
    g = parse_goal("wam_tool", "wam_base", (0, 0, 0.05), (0, 0, 0, 1), robot=wam, q=q)
    tip = wam.tip_pose(q)
    assert np.allclose(g.translation, tip.translation + 0.05 * tip.rotation[:, 2])


def test_unknown_or_unplaceable_frames_are_refused_with_the_reason(wam):
    with pytest.raises(InputError, match="'world' is not a frame of robot wam7's URDF"):
        parse_goal("world", "wam_base", (0.5, 0, 0.5), (0, 0, 0, 1), robot=wam)
    with pytest.raises(InputError, match="frame '' is not a frame"):
        parse_goal("", "wam_base", (0.5, 0, 0.5), (0, 0, 0, 1), robot=wam)
    with pytest.raises(InputError, match="moves with the arm and no joint state"):
        parse_goal("wam_link3", "wam_base", (0.5, 0, 0.5), (0, 0, 0, 1), robot=wam, q=None)
    with pytest.raises(InputError, match="frames are not transformed"):  # without a model: the base frame only
        parse_goal("wam_shoulder", "wam_base", (0.5, 0, 0.5), (0, 0, 0, 1))


def test_obstacle_poses_are_moved_into_the_base_frame():
    T = pin.SE3(pin.utils.rpyToMatrix(0.1, -0.2, 0.7), np.array([0.1, 0.2, 0.3]))
    pos = np.array([[0.5, 0.0, 0.1], [0.0, -0.4, 0.2]])
    rot = np.stack([pin.utils.rpyToMatrix(0.3, 0, 0), np.eye(3)])
    p2, r2 = poses_to_base(T, pos, rot)
    for i in range(2):
        want = T * pin.SE3(rot[i], pos[i])
        assert np.allclose(p2[i], want.translation) and np.allclose(r2[i], want.rotation)


def test_goal_log_supersedes_and_continues():
    log = GoalLog()
    a, b = object(), object()
    log.accepted(a, 1.0)
    log.accepted(b, 2.0)  # a never started: canceled
    log.started(b)
    log.started("the approach's task")  # no record of its own: the same goal goes on
    v, recs = log.snapshot()
    assert [(r.stamp, r.state) for r in recs] == [(1.0, GoalState.CANCELED), (2.0, GoalState.EXECUTING)]
    assert recs[0].reason == "superseded by a newer goal"
    log.ended(GoalState.ABORTED, "no collision-free self motion")
    log.rejected(3.0, "goal is out of reach")
    v2, recs = log.snapshot()
    assert v2 > v and [r.state for r in recs] == [GoalState.CANCELED, GoalState.ABORTED, GoalState.REJECTED]
    assert recs[1].reason == "no collision-free self motion" and recs[2].state.code == 6
    assert len({r.goal_id for r in recs}) == 3 and all(len(r.goal_id) == 16 for r in recs)


def test_goal_log_records_the_loops_own_goals_by_their_kind():
    """A goal the loop starts without an accepted record is recorded then: a joint move by its kind, the node's
    own scenario as start_task; ~/stop cancels it."""
    log = GoalLog()
    log.clock = lambda: 7.5

    class Move:
        kind = "go_home"
    log.started(Move())
    log.ended(GoalState.CANCELED, "stopped")
    log.started(object())
    v, recs = log.snapshot()
    assert [(r.source, r.state, r.stamp) for r in recs] == [("go_home", GoalState.CANCELED, 7.5),
                                                            ("start_task", GoalState.EXECUTING, 7.5)]


def test_status_values_carry_every_figure_of_status_typed():
    s = Status()
    v = status_values(s)
    figures = {f.name for f in dataclasses.fields(Status)} - {"st", "traj", "obstacles", "goals"}
    assert figures <= set(v)
    assert v["state"] == "waiting_for_state" and v["hstar"] is None and v["goal_reached"] is False
    assert isinstance(v["decisions"], int)


def test_a_goal_runs_to_succeeded_and_a_stopped_one_is_canceled():
    """The core writes the lifecycle: the goal handed over executes, then succeeds when the measured tip is
    there; a goal stopped mid-way is canceled."""
    sc, core = make_core("planar_point", start_lead_steps=0)
    try:
        sim = Sim(core, sc.q0)
        sim.tick(2)
        tip = core.robot.tip_pose(sc.q0)
        goal = pin.SE3(tip.rotation, tip.translation + np.array([0.02, 0.0, 0.0]))
        log = core.status.goals
        log.accepted(goal, 5.0)
        core.on_goal(goal)
        sim.tick(1)
        assert log.snapshot()[1][-1].state is GoalState.EXECUTING
        sim.run_until(("done", "no_solution", "fault"), 20000)
        rec = log.snapshot()[1][-1]
        assert core.mode == "done" and rec.state is GoalState.SUCCEEDED and rec.reason == "goal reached"
        goal2 = pin.SE3(tip.rotation, tip.translation + np.array([0.5, 0.3, 0.0]))
        log.accepted(goal2, 6.0)
        core.on_goal(goal2)
        sim.tick(3)
        core.request_stop()
        sim.tick(1)
        rec = log.snapshot()[1][-1]
        assert rec.stamp == 6.0 and rec.state is GoalState.CANCELED and "stop" in rec.reason
    finally:
        core.stop_workers()
