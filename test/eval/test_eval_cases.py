"""cts_eval's cases: reproducible from the seed, every constraint met, and the YAML export reads back the same."""
from dataclasses import replace

import numpy as np
import pytest

from cts_ros.core.scenario import load_scenario
from cts_ros.core.strategy import run
from cts_ros.eval.cases import GenConfig, check_case, generate_case, task_only, write_yaml

CFG = replace(GenConfig(), steps=1500)  # the paper's lines in a quarter of the steps: the same geometry, faster


@pytest.fixture(scope="module")
def cases():
    return [generate_case(i, 7, CFG) for i in range(4)]


def test_generation_is_deterministic_for_a_seed(cases):
    again = generate_case(2, 7, CFG)
    assert again.doc == cases[2].doc
    timing = ("generation_s", "generation_cpu_s")
    assert {k: v for k, v in again.meta.items() if k not in timing} == \
        {k: v for k, v in cases[2].meta.items() if k not in timing}
    assert generate_case(2, 8, CFG).doc != cases[2].doc  # another seed, another case
    assert cases[1].doc != cases[2].doc


def test_every_generated_case_satisfies_its_constraints(cases):
    for c in cases:
        assert check_case(c, CFG) == [], c.id
        sc = c.scenario()
        assert 1 <= len(sc.obstacles) <= 3
        for o in sc.obstacles:
            assert o.shape in ("cylinder", "sphere")
            if o.shape == "cylinder":  # a pole stands on the floor, upright
                assert np.isclose(o.position[2] - o.length / 2, 0.0) and np.allclose(o.rotation, np.eye(3))
        length = np.linalg.norm(sc.goal.translation - sc.start.translation)
        assert CFG.length[0] - 1e-9 <= length <= CFG.length[1] + 1e-9


def test_the_trivial_label_is_what_task_motion_alone_does(cases):
    for c in cases:
        _, info = task_only(c.scenario())
        assert (info["collision_step"] is None) == c.trivial
        assert c.meta["task_only_collision_step"] == info["collision_step"]


def test_check_case_catches_a_start_inside_an_obstacle(cases):
    bad = cases[0]
    sc = bad.scenario()
    elbow = sc.robot.data.oMi[4].translation.copy()  # after tip_pose(q0): the elbow joint at the start
    doc = {**bad.doc, "obstacles": bad.doc["obstacles"] + [{"shape": "sphere", "radius": 0.05,
                                                              "position": [float(x) for x in elbow]}]}
    broken = type(bad)(bad.id, bad.index, bad.seed, doc, bad.meta)
    assert any("the start is" in p for p in check_case(broken, CFG))


def test_export_round_trips_through_load_scenario(cases, tmp_path):
    c = cases[1]
    mem = c.scenario()
    disk = load_scenario(str(write_yaml(c.doc, tmp_path / f"{c.id}.yaml", "header")))
    assert np.array_equal(mem.q0, disk.q0) and mem.steps == disk.steps and mem.tolerance == disk.tolerance
    assert np.array_equal(mem.goal.homogeneous, disk.goal.homogeneous)
    assert np.array_equal(mem.start.homogeneous, disk.start.homogeneous)
    assert [(o.shape, o.radius, o.length, o.position.tolist()) for o in mem.obstacles] == \
        [(o.shape, o.radius, o.length, o.position.tolist()) for o in disk.obstacles]
    assert mem.params == disk.params
    a = run(mem.planner("gradient_projection"), mem.q0, mem.tolerance)
    b = run(disk.planner("gradient_projection"), disk.q0, disk.tolerance)
    assert np.array_equal(a.q, b.q) and a.success == b.success
