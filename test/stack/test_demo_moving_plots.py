"""cts_demo's analysis of a recording with a moving obstacle (issue 12), without processes: the obstacle poses the
recorder received reach the clearance, summary.json's ``obstacle_track`` and the scene plot, a still scenario's
figures stay as they were, and the commanded path's smoothness is in the summary.

The recordings are made here as the recorder keeps them (serialized messages on simulated time), from a
scenario's own start configuration and its obstacle's scripted motion."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from cts_ros.core.scenario import load_scenario
from cts_ros.demo import analysis
from cts_ros.demo.recorder import Recording
from cts_ros.names import CONTROLLER_STATUS_TOPIC, JOINT_COMMANDS, JOINT_STATES, OBSTACLES

RATE = 500.0  # Hz: joint states and commands, one per control tick
STATUS_DT = 0.1  # s: the controller's ~/status


def _pose_array(positions: np.ndarray, ns: int, frame: str):
    from geometry_msgs.msg import Pose, PoseArray

    m = PoseArray()
    m.header.frame_id = frame
    m.header.stamp.sec, m.header.stamp.nanosec = ns // 10**9, ns % 10**9
    for p in positions:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = (float(v) for v in p)
        pose.orientation.w = 1.0
        m.poses.append(pose)
    return m


def _recording(sc, seconds: float, obstacle_at, switch_at: float | None = None) -> Recording:
    """A recording of ``seconds`` of simulated time: the arm at the scenario's start, its joint 1 swinging slowly
    (and, from ``switch_at`` on, at a second velocity: a velocity step, as self motion switching on abruptly), the
    controller's status (approach for 0.5 s, then the task, self motion from ``switch_at``, done at the end), and
    the obstacles at ``obstacle_at(t)`` ((k, 3)) at 30 Hz, in stamp order but for one late message."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String

    rec = Recording()
    names = list(sc.robot.joint_names)
    n = int(seconds * RATE)
    q = np.array(sc.q0, dtype=float)
    for i in range(n):
        t = i / RATE
        v = 1e-4 + (5e-4 if switch_at is not None and t >= switch_at else 0.0)  # rad per tick
        q = q.copy()
        q[0] += v
        ns = int(round(t * 1e9))
        js = JointState(name=names, position=[float(x) for x in q])
        js.header.stamp.sec, js.header.stamp.nanosec = ns // 10**9, ns % 10**9
        rec.raw[JOINT_STATES].append((ns, bytes(serialize_message(js))))
        rec.raw[JOINT_COMMANDS].append((ns, bytes(serialize_message(Float64MultiArray(data=[float(x) for x in q])))))
    for t in np.arange(0.0, seconds, STATUS_DT):
        if t < 0.5:
            d = {"state": "tracking", "phase": "approach"}
        elif t >= seconds - STATUS_DT:
            d = {"state": "done", "phase": "task", "goal_reached": True}
        elif switch_at is not None and t >= switch_at:
            d = {"state": "self_motion", "phase": "task", "behavior": 1}
        else:
            d = {"state": "tracking", "phase": "task"}
        d["stamp"] = float(t)
        rec.ctl.append((float(t), d))
        rec.raw[CONTROLLER_STATUS_TOPIC].append((int(t * 1e9), bytes(serialize_message(String(data=json.dumps(d))))))
    stamps = list(np.arange(0.0, seconds, 1 / 30.0))
    stamps[3], stamps[4] = stamps[4], stamps[3]  # arrival order is not stamp order
    for t in stamps:
        ns = int(round(t * 1e9))
        m = _pose_array(obstacle_at(t), ns, sc.robot.base_frame)
        rec.raw[OBSTACLES].append((ns, bytes(serialize_message(m))))
    return rec


def _hstar(sc, rec: Recording, at) -> np.ndarray:
    """H* of each recorded joint state against the obstacles at ``at(t)``, computed here."""
    from cts_ros.core.distance import DistanceField

    ts, qs, _, _ = analysis._series(rec, list(sc.robot.joint_names))
    field = DistanceField(sc.robot, sc.obstacles)
    out = []
    for q, t in zip(qs, ts):
        field.set_obstacle_poses(at(t))
        out.append(field.hstar(q))
    return np.array(out)


@pytest.fixture(scope="module")
def moving():
    sc = load_scenario("wam_one_pole_moving")
    world = sc.world()
    dt = sc.params.dt

    def at(t: float) -> np.ndarray:
        return np.asarray(world.at_step(int(round(t / dt))), dtype=float).reshape(-1, 3)

    return sc, at


def _spy_plots(monkeypatch) -> dict:
    """Wrap the scene and clearance plots: each still draws, and what it was given for the moving obstacles lands
    in the returned dict (``tracks``, ``obstacle_travel``)."""
    from cts_ros import plots

    seen = {}
    for name, key in (("plot_snapshots", "tracks"), ("plot_distances", "obstacle_travel")):
        real = getattr(plots, name)

        def keep(*a, _real=real, _key=key, **kw):  # the real plot, and what it was given
            seen[_key] = kw.get(_key)
            return _real(*a, **kw)

        monkeypatch.setattr(plots, name, keep)
    return seen


def test_a_moving_pole_reaches_clearance_summary_and_plots(moving, tmp_path, monkeypatch):
    sc, at = moving
    seconds = 3.0
    # the pole's recorded poses: its scripted motion, 30 Hz
    rec = _recording(sc, seconds, at)
    seen = _spy_plots(monkeypatch)
    res = analysis.analyse(rec, sc, tmp_path)
    for f in ("distances.png", "snapshots.png", "joints.png", "indicators.png"):
        assert (tmp_path / f).stat().st_size > 0
    # the clearance of the measured arm against the pole where it was (the newest pose at or before each state),
    # not against its first pose
    def held(t: float) -> np.ndarray:
        k = math.floor(t * 30.0 + 1e-9)
        return at(k / 30.0)

    h = _hstar(sc, rec, held)
    assert res["min_clearance"] == pytest.approx(float(h.min()), abs=1e-9)
    still = _hstar(sc, rec, lambda t: at(0.0))
    assert abs(res["min_clearance"] - float(still.min())) > 1e-3  # the pole's motion matters here
    tr = res["obstacle_track"]
    assert tr["messages"] == len(rec.raw[OBSTACLES])
    assert np.allclose(tr["first"], at(0.0), atol=1e-12) and tr["t_first"] == 0.0
    last_t = max(t for t, _ in rec.raw[OBSTACLES]) * 1e-9
    assert tr["t_last"] == pytest.approx(last_t) and np.allclose(tr["last"], at(last_t), atol=1e-9)
    travel = np.linalg.norm(at(last_t) - at(0.0), axis=1)
    assert tr["max_displacement"] == pytest.approx(travel.tolist(), abs=1e-9) and travel[0] > 0.1
    # the scene plot got the pole's path over the task phase (from 0.5 s), from where it was to where it went
    tracks = seen["tracks"]
    assert tracks is not None and tracks.shape[1:] == (1, 3)
    assert tracks[0, 0] == pytest.approx(held(0.5)[0], abs=1e-9)
    assert np.linalg.norm(tracks[-1, 0] - tracks[0, 0]) > 0.1
    # the clearance plot: the pole's travel from its first pose over time, on the plot's time grid
    grid = np.arange(0.0, seconds - 1 / RATE, analysis.PLOT_DT)
    assert seen["obstacle_travel"].shape == (len(grid), 1)
    assert seen["obstacle_travel"][-1, 0] == pytest.approx(np.linalg.norm(held(grid[-1]) - at(0.0)), abs=1e-9)
    assert json.loads(json.dumps(res, default=str))  # JSON-ready


def test_a_still_scenario_has_no_track_and_its_plots_get_none(tmp_path, monkeypatch):
    sc = load_scenario("wam_one_pole")
    first = np.array([o.position for o in sc.obstacles])
    rec = _recording(sc, 2.0, lambda t: first)  # what the demo itself publishes for a still scenario
    seen = _spy_plots(monkeypatch)
    res = analysis.analyse(rec, sc, tmp_path)
    assert "obstacle_track" not in res
    assert seen == {"tracks": None, "obstacle_travel": None}
    assert res["min_clearance"] == pytest.approx(float(_hstar(sc, rec, lambda t: first).min()), abs=1e-12)


def test_the_summary_has_the_commanded_paths_smoothness_at_its_switch(moving, tmp_path):
    sc, at = moving
    rec = _recording(sc, 3.0, at, switch_at=2.0)
    res = analysis.analyse(rec, sc, tmp_path, plots=False)
    sm = res["smoothness"]
    assert sm["source"].startswith("joint_commands")
    # the task phase: 0.5 s .. the done status (2.9 s), one command per tick
    assert sm["steps"] == pytest.approx((2.9 - 0.5) * RATE, abs=2)
    # the velocity step of 5e-4 rad/tick at 2.0 s is the run's peak acceleration, and it is at the switch on
    assert sm["max_acceleration"] == pytest.approx(5e-4, rel=1e-6)
    on = [s for s in sm["switches"] if s["kind"] == "on"]
    assert len(on) == 1 and on[0]["max_acceleration"] == pytest.approx(5e-4, rel=1e-6)
    assert sm["away_max_acceleration"] < 1e-9
    # smooth switching: the window that counts as at a switch covers its ramps (twice blend_window), plus the
    # status's resolution
    wide = analysis.analyse(rec, sc, tmp_path, plots=False, blend_window=400)["smoothness"]
    assert wide["window"] == sm["window"] + 800 - 20


def test_the_smoothness_counts_the_task_steps_only():
    # the approach comes to rest at the start, planning holds it, the steps (a velocity step from rest: the
    # paper's constant task velocity), then settling holds the goal: only the steps count, as in cts_sim, whose
    # path starts at its first step. ~/status first shows the task at 0.03 s, 3 steps in
    tick = 0.002
    t = np.arange(30) * tick
    q = np.zeros((30, 2))
    q[:6, 1] = np.linspace(-1e-3, 0.0, 6)  # the approach's end
    q[10:20, 0] = np.arange(1, 11) * 1e-3  # steps 1..10 from 9 * tick
    q[20:, 0] = q[19, 0]
    ctl = [(0.0, {"phase": "approach"}), (0.026, {"phase": "task", "task_step": 4}), (0.05, {"state": "done"})]
    span = analysis.task_steps(t, q, ctl, 0.05)
    assert (span.start, span.stop) == (9, 20)  # the start pose once, then the 10 steps
    sm = analysis.path_smoothness(analysis._task_path(t, q, span, [], np.array([0.0, 0.026, 0.05])))
    assert sm["steps"] == 11 and sm["max_acceleration"] < 1e-15  # constant velocity in between
    assert analysis.task_steps(t, np.zeros((30, 2)), ctl, 0.05) is None  # never moves
    assert analysis.task_steps(t, q, ctl[:1], 0.05) is None  # no task


def test_a_run_read_back_from_its_bag_analyses_the_same(moving, tmp_path):
    from cts_ros.demo.recorder import read_bag, write_bag

    sc, at = moving
    rec = _recording(sc, 3.0, at, switch_at=2.0)
    assert write_bag(rec, tmp_path / "bag") > 0
    back = read_bag(tmp_path / "bag")
    assert [d for _, d in back.ctl] == [d for _, d in rec.ctl]
    live = analysis.analyse(rec, sc, tmp_path, plots=False)
    again = analysis.analyse(back, sc, tmp_path, plots=False)
    # nan (no driver diagnostics here) is not equal to itself: compare as summary.json has them
    assert json.dumps(again, default=str) == json.dumps(live, default=str)
    assert again["obstacle_track"]["messages"] == len(rec.raw[OBSTACLES]) and again["smoothness"]["switches"]
