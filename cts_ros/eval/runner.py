"""Run every case x method in parallel, resumably: each finished result is a file under DIR, read back next time.

Layout of DIR:
- ``config.json``: the seed and the generation settings (a resume with other ones is refused: its case i would
  be another case);
- ``cases/case_NNNN.json``: each generated case (its scenario document and what generation found);
- ``records/case_NNNN/METHOD.json``: one case x method result (``ORACLE`` is the feasibility oracle's).
"""
from __future__ import annotations

import importlib
import json
import math
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Iterable

import numpy as np

from ..cli.common import json_safe
from ..core.smoothness import smoothness
from .cases import Case, GenConfig, case_id, generate_case
from .methods import run_method, unavailable

ORACLE = "oracle"
# CPU seconds per case x method before the run counts as failed, as a multiple of the task's own duration
# (steps x dt: 12 s for the paper's tasks): a method 5x slower than real time cannot run in the controller's loop
BUDGET_FACTOR = 5.0


class BudgetExceeded(Exception):
    """A run used up its compute budget (raised from the progress callback, between steps)."""


def write_json(path: Path, obj: object) -> None:
    """Write strict JSON atomically (a killed run leaves no half-written record behind)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(json_safe(obj), indent=1))
    os.replace(tmp, path)


def case_path(out: Path, cid: str) -> Path:
    """Where a case is kept."""
    return out / "cases" / f"{cid}.json"


def record_path(out: Path, cid: str, method: str) -> Path:
    """Where a case x method result is kept."""
    return out / "records" / cid / f"{method}.json"


def load_case(path: Path) -> Case:
    """A case written by ``save_case``."""
    d = json.loads(path.read_text())
    return Case(d["id"], d["index"], d["seed"], d["doc"], d["meta"])


def save_case(out: Path, case: Case) -> None:
    """Keep a case under DIR/cases."""
    write_json(case_path(out, case.id), {"id": case.id, "index": case.index, "seed": case.seed, "doc": case.doc,
                                         "meta": case.meta})


def step_costs(stamps: list[tuple[float, int]], t_end: float, steps_done: int) -> np.ndarray:
    """Compute per step from the progress callbacks' times: an interval between two callbacks is shared evenly by
    the steps it advanced (a CTS self-motion period executes its whole rollout between two callbacks).

    Args:
        stamps: (time, t) at each callback.
        t_end: the time the run returned.
        steps_done: the executed steps.

    Returns:
        Seconds per executed step.
    """
    if not stamps:
        return np.zeros(0)
    times = np.array([s[0] for s in stamps] + [t_end])
    ts = np.array([s[1] for s in stamps] + [max(steps_done, stamps[-1][1] + 1)])
    adv = np.maximum(np.diff(ts), 1)
    return np.repeat(np.diff(times) / adv, adv)


def _failure_kind(res) -> str | None:
    if res.success:
        return None
    if res.collision:
        return "collision"
    if res.no_solution:
        return "no_solution"
    if res.singular:
        return "singular"
    if not res.task_completed:
        return "task_not_completed"
    return "task_error"


def _oracle_record(case: Case, base: dict) -> dict:
    try:
        mod = importlib.import_module("cts_ros.eval.oracle")
    except ImportError as exc:
        return {**base, "status": "unavailable", "reason": f"cts_ros.eval.oracle is missing ({exc})"}
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        r = mod.oracle(case.scenario())
    except (NotImplementedError, ValueError, TypeError) as exc:  # not applicable to this robot
        return {**base, "status": "n/a", "reason": str(exc)}
    reason = str(getattr(r, "reason", ""))
    if "not applicable" in reason.lower():
        return {**base, "status": "n/a", "reason": reason}
    return {**base, "status": "done", "feasible": bool(r.feasible),
            "certain": bool(getattr(r, "certain", True)), "reason": reason,
            "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - t0}


def run_record(case: Case, method: str, budget: float | None = None) -> dict:
    """Run one method (or the oracle) on one case and measure it.

    Args:
        case: the case.
        method: a method name (``methods.parse``) or ``ORACLE``.
        budget: seconds of compute (CPU) after which the run stops and counts as failed ('budget'); None:
            ``BUDGET_FACTOR`` times the task's duration.

    Returns:
        The record: status ('done', 'unavailable', 'n/a', 'error'), and for a finished run success,
        failure_kind and failure_reason, min clearance, max task errors, smoothness (per step: over the run and
        around the switches of self motion), compute per step (median, p99, max interval between callbacks),
        self-motion periods and behaviours.
    """
    base = {"case": case.id, "method": method}
    if method == ORACLE:
        return _oracle_record(case, base)
    why = unavailable(method)
    if why:
        return {**base, "status": "unavailable", "reason": why}
    sc = case.scenario()
    budget = BUDGET_FACTOR * sc.steps * sc.params.dt if budget is None else float(budget)
    base["budget_s"] = budget
    stamps: list[tuple[float, int]] = []
    # compute is CPU time of this process (a shared host's other processes do not inflate it); wall time apart
    w0, t0 = time.perf_counter(), time.process_time()

    def progress(t: int) -> None:
        now = time.process_time()
        stamps.append((now, t))
        if now - t0 > budget:
            raise BudgetExceeded(t)

    try:
        res = run_method(sc, method, progress)
    except BudgetExceeded as exc:
        return {**base, "status": "done", "success": False, "failure_kind": "budget",
                "failure_reason": f"compute budget of {budget:g} s used up at step {exc.args[0]}",
                "steps": int(exc.args[0]), "planned_steps": sc.steps, "cpu_s": time.process_time() - t0,
                "wall_s": time.perf_counter() - w0}
    except ImportError as exc:
        return {**base, "status": "unavailable", "reason": str(exc)}
    except Exception as exc:  # noqa: BLE001 - one broken run must not stop a 1000-case benchmark: recorded
        return {**base, "status": "error", "reason": f"{type(exc).__name__}: {exc}"}
    t_end, w_end = time.process_time(), time.perf_counter()
    steps_done = len(res.q) - 1
    cost = step_costs(stamps, t_end, steps_done)
    sm = smoothness(res.q, res.self_motion)
    behaviours = [int(p.get("behavior", 0)) for p in res.self_motion]
    return {
        **base, "status": "done", "success": bool(res.success), "failure_kind": _failure_kind(res),
        "failure_reason": res.failure_reason, "steps": steps_done, "planned_steps": int(res.steps),
        "min_clearance": res.min_clearance,
        "max_position_error": float(np.max(res.position_error)) if len(res.position_error) else math.nan,
        "max_orientation_error": float(np.max(res.orientation_error)) if len(res.orientation_error) else math.nan,
        "limited_steps": int(res.limited_steps),
        "max_acceleration": sm["max_acceleration"], "max_jerk": sm["max_jerk"],
        "switch_max_acceleration": sm["switch_max_acceleration"], "switch_max_jerk": sm["switch_max_jerk"],
        "away_max_acceleration": sm["away_max_acceleration"], "switches": len(sm["switches"]),
        "step_median_s": float(np.median(cost)) if len(cost) else math.nan,
        "step_p99_s": float(np.percentile(cost, 99)) if len(cost) else math.nan,
        "interval_max_s": float(np.max(np.diff([s[0] for s in stamps] + [t_end]))) if stamps else math.nan,
        "cpu_s": t_end - t0, "wall_s": w_end - w0,
        "periods": len(res.self_motion), "behaviour1": behaviours.count(1), "behaviour2": behaviours.count(2),
        "self_motion": [{"start": int(p["start"]), "end": int(p["end"]), "behavior": int(p.get("behavior", 0))}
                        for p in res.self_motion],
    }


def _gen_job(args: tuple[int, int, dict]) -> Case:
    index, seed, cfg = args
    return generate_case(index, seed, GenConfig.from_dict(cfg))


def _run_job(args: tuple[Case, str, float | None]) -> dict:
    return run_record(*args)


def _bar(total: int, initial: int, desc: str, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="run", file=sys.stderr, smoothing=0.05)


def _pool(jobs: int) -> ProcessPoolExecutor:
    # spawn: workers import pinocchio afresh (no forked state, no fork-with-threads); one import per worker
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))


def _map(fn, items: list, jobs: int, bar) -> Iterable:
    """(item, fn(item)) as they finish, in a pool of ``jobs`` processes (inline with 1)."""
    if jobs <= 1 or len(items) <= 1:
        for it in items:
            yield it, fn(it)
            if bar is not None:
                bar.update(1)
        return
    ex = _pool(min(jobs, len(items)))
    try:
        futures = {ex.submit(fn, it): it for it in items}
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
            if bar is not None:
                bar.update(1)
    finally:  # on Ctrl-C (or a failing worker) drop the queued runs: what finished is kept, a rerun resumes
        ex.shutdown(wait=True, cancel_futures=True)


def check_config(out: Path, seed: int, cfg: GenConfig) -> None:
    """Write DIR/config.json, or check that a resumed DIR was made with the same seed and settings.

    Raises:
        ValueError: DIR holds a run with another seed or other settings.
    """
    want = {"seed": int(seed), "generation": cfg.to_dict()}
    path = out / "config.json"
    if path.is_file():
        have = json.loads(path.read_text())
        if have != json.loads(json.dumps(want)):
            raise ValueError(f"{out} holds a run with other settings ({path}); use another --out or the same "
                             "--seed and generation options")
        return
    write_json(path, want)


def generate(out: Path, n: int, seed: int, cfg: GenConfig, jobs: int, bar: bool = True) -> list[Case]:
    """Cases 0..n-1 of the seed: read back from DIR/cases, the missing ones generated (in parallel) and kept.

    Returns:
        The cases, by index.
    """
    check_config(out, seed, cfg)
    cases: dict[int, Case] = {}
    todo = []
    for i in range(n):
        p = case_path(out, case_id(i))
        if p.is_file():
            cases[i] = load_case(p)
        else:
            todo.append((i, seed, cfg.to_dict()))
    b = _bar(n, n - len(todo), "cases", bar and bool(todo))
    for (i, _, _), case in _map(_gen_job, todo, jobs, b):
        save_case(out, case)
        cases[i] = case
    if b is not None:
        b.close()
    return [cases[i] for i in range(n)]


def run_all(out: Path, cases: list[Case], methods: list[str], jobs: int, budget: float | None = None,
            bar: bool = True) -> dict[tuple[str, str], dict]:
    """Every case x method: finished ones read back from DIR/records, the rest run (in parallel) and kept.

    Returns:
        {(case id, method): record}.
    """
    records: dict[tuple[str, str], dict] = {}
    todo = []
    for c in cases:  # case-major: the methods of one case finish together, a stopped run leaves whole cases
        for m in methods:
            p = record_path(out, c.id, m)
            if p.is_file():
                records[(c.id, m)] = json.loads(p.read_text())
            else:
                todo.append((c, m, budget))
    b = _bar(len(cases) * len(methods), len(records), "runs", bar and bool(todo))
    for (c, m, _), rec in _map(_run_job, todo, jobs, b):
        if rec["status"] in ("done", "n/a"):  # an error or a missing extra is not kept: the next run retries it
            write_json(record_path(out, c.id, m), rec)
        records[(c.id, m)] = rec
    if b is not None:
        b.close()
    return records
