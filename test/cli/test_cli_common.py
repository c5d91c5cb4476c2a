"""cts_ros.cli.common: the helpers the command-line tools and the demo share (no processes)."""
import json
import math
import sys

import numpy as np
import pytest

from cts_ros.cli import common


def test_json_safe_makes_strict_json_through_nested_values():
    obj = {"a": math.nan, "b": [np.float64(1.5), (np.int64(2), np.inf)], "c": {"d": -math.inf, "e": np.bool_(True)},
           "f": True, "g": "text", "h": None, "i": np.float32(0.25)}
    out = common.json_safe(obj)
    assert out == {"a": None, "b": [1.5, [2, None]], "c": {"d": None, "e": True}, "f": True, "g": "text",
                   "h": None, "i": 0.25}
    assert type(out["b"][0]) is float and type(out["b"][1][0]) is int and type(out["c"]["e"]) is bool
    json.dumps(out, allow_nan=False)  # strict JSON: raises on any NaN left


def test_diag_float_reads_diagnostics_values():
    d = {"x": "1.5", "bad": "n/a", "nan": "nan"}
    assert common.diag_float(d, "x") == 1.5
    assert math.isnan(common.diag_float(d, "missing")) and math.isnan(common.diag_float(d, "nan"))
    assert common.diag_float(d, "bad", 0) == 0 and common.diag_float(d, "missing", -1.0) == -1.0


def test_node_command_falls_back_to_the_module(monkeypatch, tmp_path):
    def not_installed():
        raise LookupError("no ament index")

    monkeypatch.setattr(common, "lib_dir", not_installed)
    assert common.node_command("controller") == [sys.executable, "-m", "cts_ros.nodes.controller"]
    monkeypatch.setattr(common, "lib_dir", lambda: tmp_path)
    assert common.node_command("controller") == [sys.executable, "-m", "cts_ros.nodes.controller"]  # no such file
    (tmp_path / "controller").write_text("#!/bin/sh\n")
    assert common.node_command("controller") == [str(tmp_path / "controller")]


def test_obstacle_poses_are_the_shape_centres_and_orientations():
    pytest.importorskip("geometry_msgs.msg")
    from cts_ros.core.scenario import load_scenario
    from cts_ros.core.transforms import quat_to_matrix

    sc = load_scenario("wam_two_poles")
    poses = common.obstacle_poses(sc.obstacles)
    assert len(poses) == len(sc.obstacles) == 2
    for p, o in zip(poses, sc.obstacles):
        assert [p.position.x, p.position.y, p.position.z] == [float(v) for v in o.position]
        o4 = p.orientation
        np.testing.assert_allclose(quat_to_matrix([o4.x, o4.y, o4.z, o4.w]), o.rotation, atol=1e-12)
