"""cts_sim's command-line contract, and the package as ROS 2 sees it (colcon, `ros2 run` resolution)."""
import json
import re
import subprocess
import sys

import pytest

from conftest import ROOT, VENV_BIN, installed_env, resolve_executable


def cts_sim(*args, env=None):
    return subprocess.run([sys.executable, "-m", "cts_ros.cli.sim", *args], cwd=ROOT, capture_output=True,
                          text=True, env=env, timeout=600)


def test_json_is_exactly_one_object_with_contract_fields(tmp_path):
    r = cts_sim("planar_point", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout)  # the whole of stdout is one JSON object
    for key in ("scenario", "method", "success", "collision", "task_completed", "no_solution", "steps",
                "min_clearance", "max_position_error", "max_orientation_error", "self_motion", "nearest_link"):
        assert key in m
    assert m["scenario"] == "planar_point" and m["method"] == "cts" and m["success"] is True
    for p in m["self_motion"]:
        assert set(p) == {"start", "end", "behavior", "w1", "w1_prime"} and 0 <= p["start"] <= p["end"] < 500
    links = m["nearest_link"]
    assert links[0]["start"] == 0 and all(1 <= p["link"] <= 4 for p in links)
    assert all(b["start"] == a["end"] + 1 for a, b in zip(links, links[1:]))  # contiguous, 0-based steps
    for name in ("metrics.json", "distances.png", "indicators.png", "joints.png", "snapshots.png"):
        assert (tmp_path / name).stat().st_size > 1000 or name == "metrics.json"
    assert json.loads((tmp_path / "metrics.json").read_text())["success"] is True


def test_failed_task_exits_1():
    r = cts_sim("planar_point", "--method", "gradient_projection", "--json")
    assert r.returncode == 1
    m = json.loads(r.stdout)
    assert m["collision"] is True
    assert m["failure_reason"] == f"collision at step {m['collision_step']}"
    assert m["min_clearance"] <= 0.0 + 1e-6  # collision_margin 0: the swept contact is in it (check tolerance 1e-6)


def test_joint_limited_failure_says_so():
    r = cts_sim("planar_point", "--method", "obstacle_priority")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "task error above tolerance (joint limits clipped" in r.stdout.splitlines()[0]


@pytest.mark.parametrize("args, message", [
    (["no_such_scenario"], "unknown scenario"),
    (["planar_point", "--set", "k=-1"], "k must be > 0"),
    (["planar_point", "--set", "bogus=1"], "unknown parameter"),
])
def test_bad_input_is_one_line_exit_2(args, message):
    r = cts_sim(*args)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0]


def test_bad_yaml_file_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("robot: planar4\nsteps: [unclosed\n")
    r = cts_sim(str(bad))
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text("robot: planar4\nsteps: 10\nstart: {q: [0, 0]}\ngoal: [1, 1, 0]\n")
    r = cts_sim(str(wrong))
    assert r.returncode == 2 and "start.q must have 4" in r.stderr


PLANAR = """robot: planar4
steps: 10
start: {q: [0.0, 1.5707963267948966, 1.5707963267948966, 1.5707963267948966]}
goal: [5.0, 5.0, 0.7853981633974483]
"""
POLE = "obstacles:\n  - {shape: point, position: [3.0, 1.0, 0.0]}\n"


@pytest.mark.parametrize("text, message", [
    (PLANAR + POLE + "tolerance: 5\n", "tolerance must be a mapping"),
    (PLANAR.replace("1.5707963267948966]}", "100.0]}") + POLE, "start.q is outside the joint limits"),
    (PLANAR + POLE + "cts: {weight_joint: 7}\n", "weight_joint must be an integer in [0, 3]"),
    (PLANAR + "obstacles:\n  - {shape: point, position: [3.0, 1.0, 0.0], rpy: [1, 2]}\n",
     "obstacles[0].rpy must be 3 finite numbers"),
    ("robot: wam7\nsteps: 10\nstart: {position: [0.5, 0.1, 0.5], rpy: [3.14, 0]}\n"
     "goal: {position: [0.5, -0.5, 0.5]}\n", "start.rpy must be 3 finite numbers"),
])
def test_bad_scenario_values_are_one_line_exit_2(tmp_path, text, message):
    f = tmp_path / "s.yaml"
    f.write_text(text)
    r = cts_sim(str(f), "--json")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and "Traceback" not in r.stderr and r.stdout == ""
    assert len(lines) == 1 and message in lines[0], r.stderr


def test_weight_joint_override_is_checked_against_the_robot():
    r = cts_sim("planar_point", "--set", "weight_joint=4")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "weight_joint must be an integer in [0, 3]" in lines[0]


def test_list_form_start_runs(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(PLANAR.replace("start: {q: [0.0, 1.5707963267948966, 1.5707963267948966, 1.5707963267948966]}",
                                "start: [0.0, 0.0, 4.71238898038469]") + POLE)
    r = cts_sim(str(f), "--json")
    assert r.returncode in (0, 1) and "Traceback" not in r.stderr, r.stderr
    assert json.loads(r.stdout)["planned_steps"] == 10


def test_no_obstacles_summary_and_json(tmp_path):
    f = tmp_path / "s.yaml"
    f.write_text(PLANAR.replace("goal: [5.0, 5.0, 0.7853981633974483]", "goal: [0.05, 0.05, -1.5707963267948966]"))
    r = cts_sim(str(f))
    assert r.returncode == 0 and r.stderr == "", r.stderr
    assert "min clearance n/a" in r.stdout
    r = cts_sim(str(f), "--json")
    m = json.loads(r.stdout)
    assert m["success"] is True and m["min_clearance"] is None and m["nearest_link"] == []
    assert m["failure_reason"] is None


def test_singular_jacobian_is_reported_not_raised(tmp_path):
    f = tmp_path / "s.yaml"  # wam7 pose task from q = 0: the arm straight up, J J^T singular
    f.write_text("robot: wam7\nsteps: 10\nstart: {q: [0, 0, 0, 0, 0, 0, 0]}\ngoal: {position: [0.0, 0.0, 1.0]}\n"
                 "obstacles:\n  - {shape: point, position: [1.0, 1.0, 0.0]}\n")
    r = cts_sim(str(f), "--json")
    assert r.returncode == 1 and r.stderr == "", r.stderr  # no traceback, no warning
    m = json.loads(r.stdout)
    assert m["singular"] is True and m["singular_step"] == 0
    assert m["failure_reason"] == "singular task Jacobian at step 0"
    r = cts_sim(str(f))
    assert r.returncode == 1 and "singular task Jacobian at step 0" in r.stdout.splitlines()[0]


def test_out_that_is_a_file_is_one_line_exit_2(tmp_path):
    f = tmp_path / "taken"
    f.write_text("x")
    r = cts_sim("planar_point", "--out", str(f))
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(lines) == 1 and "--out" in lines[0]
    r = cts_sim("planar_point", "--out", str(f / "sub"))
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(lines) == 1 and "--out" in lines[0]


def test_json_help_documents_the_period_indexing(capsys):
    from cts_ros.cli import sim as mod

    with pytest.raises(SystemExit):
        mod.main(["--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "self_motion periods count steps 0..T-1" in out and "nearest_link periods count configurations 0..T" in out
    doc = " ".join(mod.__doc__.split())
    assert "``nearest_link`` periods count configurations 0..T" in doc


def test_package_xml_declares_directly_imported_dependencies():
    deps = set(re.findall(r"<exec_depend>([^<]+)</exec_depend>", (ROOT / "package.xml").read_text()))
    for key in ("coal", "pinocchio", "python3-numpy", "python3-yaml", "python3-can"):  # rosdep keys
        assert key in deps, key


def test_bad_usage_exits_2():
    assert cts_sim("planar_point", "--method", "magic").returncode == 2


def console_scripts() -> list[str]:
    text = (ROOT / "setup.py").read_text()
    block = text[text.index("ENTRY_POINTS = ["):text.index("]", text.index("ENTRY_POINTS = ["))]
    return re.findall(r'"(\w+) = ', block)


def test_colcon_sees_an_ament_python_package(installed):
    out = subprocess.run([str(VENV_BIN / "colcon"), "list", "--base-paths", str(ROOT)], capture_output=True,
                         text=True, check=True).stdout
    assert re.search(r"^cts_ros\s+\S+\s+\(ros\.ament_python\)$", out, re.M), out
    share = installed / "cts_ros" / "share" / "cts_ros"
    for f in ("package.xml", "urdf/wam7.urdf", "urdf/planar4.urdf", "config/scenarios/wam_one_pole.yaml"):
        assert (share / f).is_file(), f


@pytest.mark.parametrize("exe", console_scripts())
def test_every_executable_resolves_like_ros2_run(installed, exe):
    env = installed_env()
    path = resolve_executable("cts_ros", exe, env)
    assert path == installed / "cts_ros" / "lib" / "cts_ros" / exe
    r = subprocess.run([str(path), "--help"], env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage" in (r.stdout + r.stderr).lower()


def test_installed_cts_sim_uses_installed_data(installed, tmp_path):
    env = installed_env()
    r = subprocess.run([str(resolve_executable("cts_ros", "cts_sim", env)), "planar_point", "--json"], env=env,
                       capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0 and json.loads(r.stdout)["success"] is True
