"""Avoidance while holding through real processes over DDS (issue 12, item 3): the controller (no task: idle),
an ideal arm at wam_hold_pole's start, and ``obstacle_player`` as its own process playing wam_hold_pole's pole
(~30 Hz, moving along -y at 0.05 m/s into the elbow). This probe records the commands and the obstacle poses.

With ``hold_avoidance: true`` the idle arm moves its elbow out of the way (``~/status`` state ``self_motion``,
motion ``hold``): every command keeps clear of the pole as the probe last saw it, and the commanded tip stays
within the scenario's tolerance. With it false (the default) the arm never moves and the pole passes through its
elbow: the same clearance assertion would fail. No test asserts a rate or a duration.
"""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from rclpy.qos import QoSProfile, ReliabilityPolicy

from test_controller_node import RATE, START_TIMEOUT, Probe, Proc, assert_safe, node_env, write_params
from cts_ros.core.distance import DistanceField
from cts_ros.core.scenario import load_scenario
from cts_ros.core.trajectory import error_norms
from cts_ros.stack import scenario_obstacle_shapes

SCENARIO = "wam_hold_pole"
PLAY_TIMEOUT = 600.0  # s: the 13 s of the pole's motion on a loaded machine


class ObstacleLog:
    """The obstacle poses as the probe receives them, and the commands in between (each command paired with
    the newest pose received before it)."""

    def __init__(self, probe: Probe) -> None:
        self.lock = threading.Lock()
        self.poses: list[np.ndarray] = []
        self.cmd_index: list[int] = []  # commands received when each pose arrived
        self.probe = probe
        probe.node.create_subscription(PoseArray, "obstacles", self._on,
                                       QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))

    def _on(self, msg: PoseArray) -> None:
        pos = np.array([[p.position.x, p.position.y, p.position.z] for p in msg.poses], dtype=float)
        with self.probe.lock:
            n = len(self.probe.cmds)
        with self.lock:
            self.poses.append(pos)
            self.cmd_index.append(n)

    def last(self) -> np.ndarray | None:
        with self.lock:
            return self.poses[-1] if self.poses else None


def _run(request, tmp_path_factory, hold_avoidance: bool) -> dict:
    sc = load_scenario(SCENARIO)
    p = sc.params
    env = node_env(request)
    tmp = tmp_path_factory.mktemp(f"hold_{hold_avoidance}")
    mp = pytest.MonkeyPatch()
    mp.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    mp.setenv("ROS_DOMAIN_ID", env["ROS_DOMAIN_ID"])
    params = write_params(tmp / "c.yaml", rate_hz=RATE, max_joint_velocity=1.0, state_timeout=0.5,
                          max_tracking_error=0.6, loop_priority=0,
                          obstacle_shapes=scenario_obstacle_shapes(SCENARIO), k=p.k, h_threshold=p.h_threshold,
                          delta=p.delta, lookahead_steps=p.lookahead_steps, self_motion_stop=p.self_motion_stop,
                          lookahead=p.lookahead, drift_gain=p.drift_gain, hold_avoidance=hold_avoidance)
    procs: list[Proc] = []
    probe = None
    try:
        ctl = Proc(env, "controller", ["--params-file", str(params)], tmp / "controller.log")
        procs.append(ctl)
        probe = Probe(env)
        obs = ObstacleLog(probe)
        procs.append(Proc(env, "ideal_arm", ["-p", f"start_scenario:={SCENARIO}"], tmp / "arm.log"))
        probe.wait(lambda: probe.diag().get("state") == "idle" and len(probe.cmds) > 0, START_TIMEOUT,
                   "controller idle with commands", ctl)
        procs.append(Proc(env, "obstacle_player", ["-p", f"scenario:={SCENARIO}", "-p", "time_origin:=start"],
                          tmp / "player.log"))
        end_y = float(sc.world(p.dt).positions(1e9)[0][1])
        seen: set[str] = set()

        def played() -> bool:
            seen.add(probe.diag().get("state", ""))
            last = obs.last()
            return last is not None and abs(last[0][1] - end_y) < 1e-9

        probe.wait(played, PLAY_TIMEOUT, "the pole's motion to end", procs[-1])
        time.sleep(1.0)  # the commands after the last pose
        d = probe.wait_fresh_diag()
        with obs.lock:
            poses, idx = list(obs.poses), list(obs.cmd_index)
        return {"cmds": probe.commands(), "poses": poses, "idx": idx, "states": seen, "diag": d, "sc": sc}
    finally:
        if probe is not None:
            probe.close()
        for pr in reversed(procs):
            pr.stop()
        mp.undo()


def _clearance_and_tip(out: dict) -> tuple[float, float, float]:
    """The least clearance of any command to the newest pole pose received before it; the commanded tip's
    largest error (m, rad) from the first command's."""
    sc, cmds = out["sc"], out["cmds"]
    field = DistanceField.from_params(sc.robot, list(sc.obstacles), sc.params)
    hmin = np.inf
    bounds = out["idx"][1:] + [len(cmds)]
    for pos, a, b in zip(out["poses"], out["idx"], bounds):
        field.set_obstacle_poses(pos)
        for q in cmds[a:b]:
            hmin = min(hmin, field.evaluate(q, "none").hstar)
    tip0 = sc.robot.tip_pose(cmds[0])
    errs = np.array([error_norms("pose", tip0, sc.robot.tip_pose(q)) for q in cmds[::10]])
    return hmin, float(errs[:, 0].max()), float(errs[:, 1].max())


@pytest.fixture(scope="module")
def hold_on(request, tmp_path_factory):
    return _run(request, tmp_path_factory, True)


def test_holding_arm_gets_out_of_the_poles_way(hold_on):
    out = hold_on
    sc = out["sc"]
    hmin, e_p, e_o = _clearance_and_tip(out)
    print(f"hold_avoidance on: min clearance {hmin:.4f} m, tip {e_p:.2e} m / {e_o:.2e} rad, "
          f"{out['diag']['decisions']} decisions, obstacle to decision {out['diag']['obstacle_to_decision_ticks']} "
          f"ticks (max {out['diag']['obstacle_to_decision_max_ticks']}), decision latency max "
          f"{out['diag']['decision_latency_max_ticks']} ticks")
    # offline cts_sim: 0.0999 m; here the pole's pose is up to a period old, and the decisions take wall time
    assert hmin > 0.5 * sc.params.h_threshold
    assert e_p <= sc.tolerance[0] and e_o <= sc.tolerance[1]
    # the self motion shows in the decisions and the swing below: its periods are one tick each under the
    # threshold stop, so ~/status sampled at 10 Hz may never catch the state self_motion (it did not on a CI run)
    assert "no_solution" not in out["states"]
    assert out["diag"]["motion"] == "hold" and out["diag"]["decisions"] > 0
    assert np.ptp(out["cmds"], axis=0).max() > 0.1  # the elbow swung out of the way
    assert_safe(out["cmds"], sc.robot, 1.0 / RATE + 1e-12)


def test_without_hold_avoidance_the_pole_runs_into_the_elbow(request, tmp_path_factory):
    out = _run(request, tmp_path_factory, False)
    hmin, e_p, _ = _clearance_and_tip(out)
    assert hmin <= 0.0  # the assertion the test above makes fails here
    assert np.ptp(out["cmds"], axis=0).max() == 0.0 and e_p == 0.0
    assert out["states"] <= {"idle", ""}
