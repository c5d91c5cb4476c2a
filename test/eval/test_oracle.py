"""The feasibility oracle (issue 11): a path where CTS succeeds, checked step by step with the core's own tests;
infeasible verdicts on cases built to be infeasible; the path replayed through cts_sim --replay."""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest
import yaml

from conftest import ROOT
from cts_ros.core.distance import DistanceField, Obstacle, copy_obstacles
from cts_ros.core.model import share_dir
from cts_ros.core.scenario import load_scenario
from cts_ros.core.trajectory import error_norms
from cts_ros.errors import ScenarioError
from cts_ros.eval._oracle_replay import evaluate_path
from cts_ros.eval.oracle import oracle


@pytest.fixture(scope="module")
def one_pole():
    sc = load_scenario("wam_one_pole")
    return sc, oracle(sc)


def test_oracle_finds_a_path_that_passes_every_step(one_pole):
    sc, res = one_pole
    assert res.feasible and res.certain, res.reason
    path = res.path
    assert path.shape == (sc.steps + 1, 7)
    assert np.array_equal(path[0], sc.q0)
    # judged here with the core's pieces directly, not through the oracle's own evaluator
    r = sc.robot
    field_ = DistanceField.from_params(r, copy_obstacles(sc.obstacles), sc.params)
    traj = sc.trajectory()
    bound = r.velocity_limit * sc.params.dt * sc.params.velocity_limit_scale
    assert np.all(path >= r.lower) and np.all(path <= r.upper)
    assert np.all(np.abs(np.diff(path, axis=0)) <= bound + 1e-12)
    for t in range(sc.steps):
        hit, _, _ = field_.swept_collision(path[t], path[t + 1], field_.hstar(path[t]))
        assert not hit, f"swept contact on step {t}"
    errs = np.array([error_norms("pose", traj.reference(t), r.tip_pose(path[t])) for t in range(sc.steps + 1)])
    assert errs[:, 0].max() <= sc.tolerance[0] and errs[:, 1].max() <= sc.tolerance[1]
    assert res.run.success and res.run.min_clearance > sc.params.collision_margin


def test_obstacle_on_the_tips_path_is_infeasible():
    sc = load_scenario("wam_one_pole")
    mid = 0.5 * (sc.start.translation + sc.goal.translation)
    sc = dataclasses.replace(sc, obstacles=[*sc.obstacles, Obstacle("sphere", mid, radius=0.03)])
    res = oracle(sc)
    assert not res.feasible and res.certain and res.path is None
    assert "no collision-free configuration" in res.reason
    t = int(res.reason.split("at step ")[1].split()[0])
    assert 0 < t < sc.steps  # blocked on the way, not at the start


def test_velocity_limits_too_low_for_the_task_are_infeasible():
    sc = load_scenario("wam_one_pole")
    # 4e-5 rad per step: the tip moves 1e-4 m per step, at under a metre from the joints
    sc = dataclasses.replace(sc, params=dataclasses.replace(sc.params, velocity_limit_scale=0.01))
    res = oracle(sc)
    assert not res.feasible and res.certain
    assert "within the velocity limits" in res.reason


def test_not_applicable_to_other_robots():
    with pytest.raises(ScenarioError, match="7-joint arm with a pose task"):
        oracle(load_scenario("planar_point"))


def cts_sim(*args):
    return subprocess.run([sys.executable, "-m", "cts_ros.cli.sim", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=600)


def test_replay_of_the_oracle_path_through_cts_sim(one_pole, tmp_path):
    sc, res = one_pole
    res.save(tmp_path / "path.npy")
    r = cts_sim("wam_one_pole", "--replay", str(tmp_path / "path.npy"), "--json", "--out", str(tmp_path / "out"))
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)
    assert m["method"] == "replay" and m["success"] is True and m["steps"] == sc.steps
    assert m["min_clearance"] == pytest.approx(res.run.min_clearance)
    assert (tmp_path / "out" / "snapshots.png").stat().st_size > 1000
    # the same path as CSV with a header
    np.savetxt(tmp_path / "path.csv", res.path, delimiter=",", header=",".join(sc.robot.joint_names))
    r = cts_sim("wam_one_pole", "--replay", str(tmp_path / "path.csv"), "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["success"] is True


def test_replay_fails_a_path_that_jumps_or_collides(one_pole, tmp_path):
    sc, res = one_pole
    jump = res.path.copy()
    jump[3001:, 0] += 0.05  # joint 1 jumps between steps 3000 and 3001
    np.save(tmp_path / "jump.npy", jump)
    r = cts_sim("wam_one_pole", "--replay", str(tmp_path / "jump.npy"), "--json")
    assert r.returncode == 1
    assert json.loads(r.stdout)["failure_reason"] == "joint 1 above its velocity limit at step 3000"
    # an obstacle where the path's elbow is at step 3000: the replay stops at a swept contact before it
    r_ = sc.robot
    r_.tip_pose(res.path[3000])
    elbow = r_.joint_origin(3).copy()
    doc = yaml.safe_load((share_dir() / "config" / "scenarios" / "wam_one_pole.yaml").read_text())
    doc["obstacles"].append({"shape": "sphere", "radius": 0.02, "position": elbow.tolist()})
    (tmp_path / "blocked.yaml").write_text(yaml.safe_dump(doc))
    np.save(tmp_path / "path.npy", res.path)
    r = cts_sim(str(tmp_path / "blocked.yaml"), "--replay", str(tmp_path / "path.npy"), "--json")
    assert r.returncode == 1, r.stderr
    m = json.loads(r.stdout)
    assert m["collision"] is True and m["collision_step"] < 3000
    # the same verdict in process
    assert evaluate_path(load_scenario(str(tmp_path / "blocked.yaml")), res.path).collision_step == \
        m["collision_step"]


def test_replay_rejects_a_path_of_the_wrong_shape(tmp_path):
    np.save(tmp_path / "bad.npy", np.zeros((10, 4)))
    r = cts_sim("wam_one_pole", "--replay", str(tmp_path / "bad.npy"))
    assert r.returncode == 2 and "(T+1, 7)" in r.stderr


def test_a_case_whose_path_crosses_the_wrist_singularity_is_feasible():
    # seed 0, case 28: CTS, gradient projection with a threshold and pink solve it, with joint 6 passing through 0.
    # The former 2-degree swivel grid called it infeasible: at the wrist singularity joints 5 and 7 turn by up to
    # pi within a degree of swivel, and its per-bin Newton solves jumped to the wrist's other branch (beyond joint
    # 7's limits). Traced in joint space, the self-motion curves keep the branch.
    from cts_ros.eval.cases import generate_case

    sc = generate_case(28, 0).scenario()
    res = oracle(sc)
    assert res.feasible and res.certain, res.reason
    assert res.path.shape == (sc.steps + 1, 7) and np.array_equal(res.path[0], sc.q0)
    again = evaluate_path(sc, res.path)
    assert again.success and again.min_clearance > sc.params.collision_margin
