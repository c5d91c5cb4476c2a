"""cts_eval's runner and report: a small run's outputs, resuming, the compute budget, and how rates are counted.
No success rate is asserted: those are results, not behaviours."""
import csv
import json
import numpy as np
import pytest

from cts_ros.cli import eval as cli
from cts_ros.eval import methods as M
from cts_ros.eval.report import summarize
from cts_ros.eval.runner import ORACLE, load_case, record_path, run_record, step_costs

CASES, STEPS = 20, 600  # 20 cases of 600 steps (the paper's lines, 10x faster): about 20 CPU-s, mostly generation
METHODS = ["cts", "gradient_projection", "pink_barrier"]


def _argv(out, *extra):
    return ["--cases", str(CASES), "--steps", str(STEPS), "--methods", ",".join(METHODS), "--jobs", "2",
            "--out", str(out), "--no-progress", "--seed", "3", *extra]


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    assert cli.main(_argv(out, "--json")) == 0
    return out


def test_a_small_run_writes_every_output(small_run, capsys):
    out = small_run
    for f in ("results.csv", "summary.json", "results.md", "success.png", "success_by_obstacles.png",
              "clearance.png", "failures.png"):
        assert (out / f).is_file(), f
    with (out / "results.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == CASES * len(METHODS)
    assert {(r["case"], r["method"]) for r in rows} == {(f"case_{i:04d}", m) for i in range(CASES) for m in METHODS}
    s = json.loads((out / "summary.json").read_text())
    assert s["cases"] == CASES and s["trivial"] + s["non_trivial"] == CASES
    assert set(s["methods"]) == set(METHODS)
    for m in ("cts", "gradient_projection"):
        ms = s["methods"][m]
        assert ms["runs"] == CASES
        assert sum(ms["failures"].values()) == round(CASES * (1 - ms["success_rate"]))
        for key in ("success_trivial", "success_non_trivial", "success_by_obstacles", "completeness",
                    "solved_infeasible", "min_clearance", "step_median_us", "step_p99_us", "only_it_solves"):
            assert key in ms, key
    pink = s["methods"]["pink_barrier"]
    assert pink["runs"] == CASES or pink["reason"]  # runs where pink is installed, else says why not
    for r in rows:
        if r["method"] != "pink_barrier" or r["status"] == "done":
            assert r["status"] == "done" and r["success"] in ("True", "False")
            assert r["step_median_s"] and float(r["step_median_s"]) > 0
    assert "| method | runs | success |" in (out / "results.md").read_text()
    assert "no_method_solves" in s and "claims" in s and "oracle" in s


def test_records_hold_the_per_run_measurements(small_run):
    rec = json.loads(record_path(small_run, "case_0000", "cts").read_text())
    for key in ("success", "failure_kind", "failure_reason", "min_clearance", "max_position_error",
                "max_orientation_error", "max_acceleration", "max_jerk", "switch_max_acceleration",
                "switch_max_jerk", "step_median_s", "step_p99_s", "periods", "behaviour1", "behaviour2",
                "self_motion"):
        assert key in rec, key
    assert rec["periods"] == len(rec["self_motion"]) == rec["behaviour1"] + rec["behaviour2"]
    assert (rec["failure_reason"] is None) == rec["success"]


def test_a_resumed_run_does_not_rerun_finished_cases(small_run):
    out = small_run
    recs = sorted((out / "records").rglob("*.json"))
    before = {p: p.stat().st_mtime_ns for p in recs}
    cases_before = {p: p.stat().st_mtime_ns for p in (out / "cases").glob("*.json")}
    gone = record_path(out, "case_0002", "gradient_projection")
    gone.unlink()
    assert cli.main(_argv(out)) == 0
    after = {p: p.stat().st_mtime_ns for p in sorted((out / "records").rglob("*.json"))}
    assert gone in after  # the missing one was run again ...
    assert all(after[p] == t for p, t in before.items() if p != gone)  # ... and nothing else
    assert {p: p.stat().st_mtime_ns for p in (out / "cases").glob("*.json")} == cases_before


def test_a_directory_of_another_seed_is_refused(small_run, capsys):
    argv = _argv(small_run)
    argv[argv.index("--seed") + 1] = "4"
    assert cli.main(argv) == 2
    assert "other settings" in capsys.readouterr().err


def test_export_writes_scenarios_cts_sim_reads(tmp_path):
    from cts_ros.cli import sim

    assert cli.main(["--export", "2", "--steps", "600", "--out", str(tmp_path), "--no-progress", "--jobs", "1"]) == 0
    files = sorted((tmp_path / "scenarios").glob("*.yaml"))
    assert [f.name for f in files] == ["case_0000.yaml", "case_0001.yaml"]
    assert not (tmp_path / "records").exists()
    assert sim.main([str(files[0]), "--method", "gradient_projection", "--json", "--no-progress"]) in (0, 1)


def _cases(out, n):
    return [load_case(p) for p in sorted((out / "cases").glob("*.json"))[:n]]


def test_the_compute_budget_stops_a_run_as_a_failure(small_run):
    case = _cases(small_run, 1)[0]
    rec = run_record(case, "cts", budget=1e-9)
    assert rec["status"] == "done" and rec["success"] is False and rec["failure_kind"] == "budget"


def test_step_costs_share_an_interval_among_the_steps_it_advanced():
    # callbacks at t = 0, 1, 4 (a 3-step self-motion period), the run ends after step 4
    cost = step_costs([(0.0, 0), (1.0, 1), (2.5, 4)], 4.5, 5)
    assert np.allclose(cost, [1.0, 0.5, 0.5, 0.5, 2.0])


def test_method_names_carry_knob_overrides():
    spec = M.parse("cts@k=0.03@w1_factor=2")
    assert spec.method == "cts" and spec.overrides["k"] == 0.03 and spec.overrides["w1_factor"] == 2.0
    assert spec.overrides["lookahead"] == "paper"  # the base method's own knobs stay
    assert M.sweep_name("cts", "k", 0.001) == "cts@k=0.001"
    for bad in ("magic", "cts@nope=1", "cts@k=abc", "pink_barrier@k=0.1"):
        with pytest.raises(ValueError):
            M.parse(bad)


def test_completeness_counts_feasible_cases_and_flags_solved_infeasible_ones(small_run):
    cases = _cases(small_run, 3)
    recs = {}
    for c, feasible, ok in zip(cases, (True, True, False), (True, False, True)):
        recs[(c.id, ORACLE)] = {"status": "done", "feasible": feasible, "reason": ""}
        recs[(c.id, "cts")] = {"case": c.id, "method": "cts", "status": "done", "success": ok,
                               "failure_kind": None if ok else "collision", "min_clearance": 0.01,
                               "step_median_s": 1e-4, "step_p99_s": 2e-4, "cpu_s": 1.0}
    _, s = summarize(cases, ["cts"], recs)
    assert s["methods"]["cts"]["completeness"] == 0.5
    assert s["methods"]["cts"]["solved_infeasible"] == s["solved_infeasible"] == [cases[2].id]
    assert s["oracle"]["feasible"] == 2 and s["oracle"]["infeasible"] == 1
    # an undecided 'no path' (the search not certain of it) is no verdict: not infeasible, and not flagged
    recs[(cases[2].id, ORACLE)]["certain"] = False
    _, s = summarize(cases, ["cts"], recs)
    assert s["oracle"]["infeasible"] == 0 and s["oracle"]["undecided"] == 1 and s["solved_infeasible"] == []


def test_sweep_variants_are_tabled_by_knob_and_kept_out_of_the_per_case_lists(small_run):
    cases = _cases(small_run, 2)
    names = [M.sweep_name("cts", "k", v) for v in (0.1, 0.001, 0.01)]
    recs = {}
    for c in cases:
        for name, ok in zip(names, (False, True, True)):
            recs[(c.id, name)] = {"status": "done", "success": ok, "failure_kind": None if ok else "no_solution",
                                  "min_clearance": 0.01, "step_median_s": 1e-4, "step_p99_s": 2e-4, "cpu_s": 1.0}
    _, s = summarize(cases, names, recs)
    entries = s["sweeps"]["k"]["cts"]
    assert [e["k"] for e in entries] == [0.001, 0.01, 0.1]
    assert [e["success_rate"] for e in entries] == [1.0, 1.0, 0.0]
    assert s["claims"]["k_interval_within_5_points_of_best"]["cts"] == [0.001, 0.01]
    assert s["no_method_solves"] == [] and all("only_it_solves" not in s["methods"][n] for n in names)
