"""The benchmark's outputs from its records: results.csv, summary.json, results.md and plots.

Rates count the finished runs of a method ('done'); a method that could not run here ('unavailable', e.g. pink
not installed) is listed with its reason and no rates. ``completeness`` is the success rate among the cases the
oracle calls feasible; ``solved_infeasible`` lists the cases it calls infeasible that the method still solves
(there must be none: each is a bug in the method's checks or in the oracle).
"""
from __future__ import annotations

import csv
import math
from collections import Counter
from pathlib import Path

import numpy as np

from .cases import Case
from .methods import SWEEPS
from .runner import ORACLE, write_json

COLUMNS = ["case", "method", "status", "trivial", "n_obstacles", "kinds", "length", "turn", "feasible", "success",
           "failure_kind", "failure_reason", "min_clearance", "max_position_error", "max_orientation_error", "steps",
           "planned_steps", "limited_steps", "max_acceleration", "max_jerk", "switch_max_acceleration",
           "switch_max_jerk", "away_max_acceleration", "switches", "step_median_s", "step_p99_s",
           "interval_max_s", "cpu_s", "wall_s", "periods", "behaviour1", "behaviour2", "reason"]


def _feasible(records: dict, cid: str) -> bool | None:
    """The oracle's verdict: True (a path), False (none at its resolution), None (not run, or undecided: a
    search that was not certain of its 'no path')."""
    r = records.get((cid, ORACLE))
    if not r or r.get("status") != "done":
        return None
    if r["feasible"]:
        return True
    return False if r.get("certain", True) else None


def rows(cases: list[Case], methods: list[str], records: dict) -> list[dict]:
    """One flat row per case x method (the CSV's), with the case's labels and the oracle's verdict."""
    out = []
    for c in cases:
        feas = _feasible(records, c.id)
        for m in methods:
            r = records.get((c.id, m), {"status": "missing"})
            row = {k: r.get(k) for k in COLUMNS}
            row.update(case=c.id, method=m, trivial=c.trivial, n_obstacles=c.meta["n_obstacles"],
                       kinds="+".join(c.meta["kinds"]), length=c.meta["length"], turn=c.meta["turn"],
                       feasible=feas)
            out.append(row)
    return out


def _rate(rs: list[dict]) -> float | None:
    return sum(bool(r["success"]) for r in rs) / len(rs) if rs else None


def _q(values: list[float], p: float) -> float | None:
    v = [x for x in values if x is not None and math.isfinite(x)]
    return float(np.percentile(v, p)) if v else None


def method_summary(rs: list[dict]) -> dict:
    """A method's figures over its rows."""
    done = [r for r in rs if r["status"] == "done"]
    status = Counter(r["status"] for r in rs)
    s: dict = {"runs": len(done), "status": dict(status)}
    if not done:
        reasons = sorted({r.get("reason") for r in rs if r.get("reason")})
        s["reason"] = "; ".join(reasons)
        return s
    feas = [r for r in done if r["feasible"] is True]
    s.update({
        "success_rate": _rate(done),
        "success_trivial": _rate([r for r in done if r["trivial"]]),
        "success_non_trivial": _rate([r for r in done if not r["trivial"]]),
        "success_by_obstacles": {str(k): _rate([r for r in done if r["n_obstacles"] == k]) for k in (1, 2, 3)},
        "completeness": _rate(feas),
        "feasible_cases": len(feas),
        "solved_infeasible": [r["case"] for r in done if r["feasible"] is False and r["success"]],
        "failures": dict(Counter(r["failure_kind"] for r in done if not r["success"])),
        "min_clearance": {"p5": _q([r.get("min_clearance") for r in done], 5),
                          "median": _q([r.get("min_clearance") for r in done], 50)},
        "step_median_us": _scale(_q([r.get("step_median_s") for r in done], 50), 1e6),
        "step_p99_us": _scale(_q([r.get("step_p99_s") for r in done], 50), 1e6),
        # the mean holds the decisions' cost that a median step hides (a look-ahead's nested runs)
        "step_mean_us": _scale(_q([r["cpu_s"] / r["steps"] for r in done if r.get("steps") and r.get("cpu_s")],
                                  50), 1e6),
        "cpu_s_mean": float(np.mean([r["cpu_s"] for r in done])),
        "cpu_s_total": float(np.sum([r["cpu_s"] for r in done])),
        "switch_max_acceleration_median": _q([r.get("switch_max_acceleration") for r in done if r.get("switches")],
                                             50),
        "switch_max_jerk_median": _q([r.get("switch_max_jerk") for r in done if r.get("switches")], 50),
        "away_max_acceleration_median": _q([r.get("away_max_acceleration") for r in done], 50),
        "periods_mean": float(np.mean([r.get("periods") or 0 for r in done])),
        "cases_with_behaviour2": sum(1 for r in done if (r.get("behaviour2") or 0) > 0),
    })
    return s


def _scale(v: float | None, f: float) -> float | None:
    return None if v is None else v * f


def _sweeps(by_method: dict[str, list[dict]], summaries: dict) -> dict:
    out: dict = {}
    for key in SWEEPS:
        for name in by_method:
            if f"@{key}=" not in name or name.count("@") != 1:
                continue
            base, val = name.split("@")[0], float(name.split("=")[1])
            s = summaries[name]
            out.setdefault(key, {}).setdefault(base, []).append({
                key: val, "success_rate": s.get("success_rate"), "success_non_trivial": s.get("success_non_trivial"),
                "switch_max_acceleration_median": s.get("switch_max_acceleration_median"),
                "switch_max_jerk_median": s.get("switch_max_jerk_median"), "runs": s["runs"]})
    for key in out:
        for base in out[key]:
            out[key][base].sort(key=lambda e, k=key: e[k])
    return out


def _k_range(entries: list[dict]) -> list[float] | None:
    """The k values of the grid within 5 points of the best success rate (the 'considerably large interval')."""
    rates = [e["success_rate"] for e in entries if e["success_rate"] is not None]
    if not rates:
        return None
    best = max(rates)
    good = [e["k"] for e in entries if e["success_rate"] is not None and e["success_rate"] >= best - 0.05]
    return [min(good), max(good)]


def claims(summaries: dict, sweeps: dict) -> dict:
    """The paper's four conclusions, measured (see doc/eval.md for how each is read)."""
    c: dict = {}
    base = {m: s for m, s in summaries.items() if "@" not in m and s["runs"]}
    c["success_non_trivial"] = {m: s["success_non_trivial"] for m, s in base.items()}
    gp = base.get("gradient_projection", {}).get("step_median_us")
    c["step_cost_vs_gradient_projection"] = {
        m: (s["step_median_us"] / gp if gp and s.get("step_median_us") else None)
        for m, s in base.items() if m.startswith("cts")}
    gpm = base.get("gradient_projection", {}).get("step_mean_us")
    c["mean_step_cost_vs_gradient_projection"] = {
        m: (s["step_mean_us"] / gpm if gpm and s.get("step_mean_us") else None)
        for m, s in base.items() if m.startswith("cts")}
    if "k" in sweeps:
        c["k_interval_within_5_points_of_best"] = {b: _k_range(e) for b, e in sweeps["k"].items()}
    if "w1_factor" in sweeps:
        c["switch_smoothness_vs_w1_factor"] = {
            b: [(e["w1_factor"], e["switch_max_acceleration_median"], e["switch_max_jerk_median"]) for e in es]
            for b, es in sweeps["w1_factor"].items()}
    return c


def summarize(cases: list[Case], methods: list[str], records: dict) -> tuple[list[dict], dict]:
    """(the rows, summary.json's content)."""
    rs = rows(cases, methods, records)
    by_method = {m: [r for r in rs if r["method"] == m] for m in methods}
    summaries = {m: method_summary(by_method[m]) for m in methods}
    oracle = [records.get((c.id, ORACLE), {"status": "missing"}) for c in cases]
    feasible = [c.id for c, r in zip(cases, oracle) if r.get("status") == "done" and r["feasible"]]
    main = [m for m in methods if "@" not in m and summaries[m]["runs"]]
    solved = {c.id: {m for m in main if (records.get((c.id, m)) or {}).get("success")} for c in cases}
    for m in main:
        summaries[m]["only_it_solves"] = [cid for cid, s in solved.items() if s == {m}]
    sweeps = _sweeps(by_method, summaries)
    summary = {
        "cases": len(cases),
        "trivial": sum(c.trivial for c in cases),
        "non_trivial": sum(not c.trivial for c in cases),
        "by_obstacles": {str(k): sum(c.meta["n_obstacles"] == k for c in cases) for k in (1, 2, 3)},
        "oracle": {"status": dict(Counter(r.get("status") for r in oracle)), "feasible": len(feasible),
                   "infeasible": sum(1 for c in cases if _feasible(records, c.id) is False),
                   "undecided": sum(1 for r in oracle if r.get("status") == "done" and not r["feasible"]
                                    and not r.get("certain", True)),
                   "reason": "; ".join(sorted({r.get("reason", "") for r in oracle
                                               if r.get("status") not in ("done", None)}))[:300]},
        "methods": summaries,
        "no_method_solves": [cid for cid, s in solved.items() if not s] if main else [],
        # any entry is a bug in a method's checks or in the oracle (the paper's completeness claim, read back)
        "solved_infeasible": sorted({cid for m in methods for cid in summaries[m].get("solved_infeasible", [])}),
        "sweeps": sweeps,
        "claims": claims(summaries, sweeps),
    }
    return rs, summary


def claim_lines(summary: dict) -> list[str]:
    """One plain sentence per measurable claim: the figures and whether they hold on these cases."""
    ms = {m: v for m, v in summary["methods"].items() if "@" not in m and v["runs"]}
    out = []
    nt = {m: v["success_non_trivial"] for m, v in ms.items() if v["success_non_trivial"] is not None}
    cts = {m: v for m, v in nt.items() if m.startswith("cts")}
    alt = {m: v for m, v in nt.items() if not m.startswith("cts")}
    if cts and alt:
        bc, ba = max(cts, key=cts.get), max(alt, key=alt.get)
        verdict = "holds" if cts[bc] > alt[ba] else "does not hold"
        out.append(f"1. More effective: the best CTS variant ({bc}) succeeds on {_pct(cts[bc])} of the non-trivial "
                   f"cases, the best alternative ({ba}) on {_pct(alt[ba])}: {verdict} here.")
    ratio = summary["claims"].get("step_cost_vs_gradient_projection", {}).get("cts")
    mean = summary["claims"].get("mean_step_cost_vs_gradient_projection", {}).get("cts")
    if ratio is not None:
        out.append(f"2. Cheap: a cts step costs {ratio:.2f}× a gradient projection step (median CPU time per step; "
                   f"{_num(mean, '.2f')}× on the mean per step, decisions included).")
    for base, rng in (summary["claims"].get("k_interval_within_5_points_of_best") or {}).items():
        if rng:
            out.append(f"3. Insensitive to k ({base}): success within 5 points of its best for k in "
                       f"[{rng[0]:g}, {rng[1]:g}] of the grid {', '.join(f'{k:g}' for k in SWEEPS['k'])}.")
    for base, es in (summary["claims"].get("switch_smoothness_vs_w1_factor") or {}).items():
        acc = [(f, a) for f, a, _ in es if a is not None]
        if len(acc) >= 2:
            verdict = "holds" if acc[0][1] < acc[-1][1] else "does not hold"
            out.append(f"4. w1 near w1' is smoother ({base}): median peak acceleration at the switches "
                       + ", ".join(f"{a:.3g} at factor {f:g}" for f, a in acc) + f" (rad/step²): {verdict} here.")
    return out or ["not measured (run the methods and --sweep k / --sweep w1_factor)"]


def _pct(v: float | None) -> str:
    return "–" if v is None else f"{100 * v:.1f} %"


def _num(v: float | None, spec: str) -> str:
    return "–" if v is None else format(v, spec)


def markdown(summary: dict, methods: list[str]) -> str:
    """results.md: the table per method, then the oracle, the sweeps and the per-case lists."""
    s = summary
    lines = [f"# cts_eval results: {s['cases']} cases ({s['trivial']} trivial, {s['non_trivial']} non-trivial; "
             f"1/2/3 obstacles: {s['by_obstacles']['1']}/{s['by_obstacles']['2']}/{s['by_obstacles']['3']})", "",
             f"Oracle: {s['oracle']['feasible']} feasible, {s['oracle']['infeasible']} infeasible, "
             f"{s['oracle'].get('undecided', 0)} undecided "
             f"(status {s['oracle']['status']}{'; ' + s['oracle']['reason'] if s['oracle']['reason'] else ''}).",
             "", "| method | runs | success | trivial | non-trivial | 1 / 2 / 3 obstacles | completeness | "
             "min clearance p5 / median (m) | step median / p99 / mean (µs) | mean CPU s per case | failures |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in methods:
        ms = s["methods"][m]
        if not ms["runs"]:
            lines.append(f"| {m} | 0 | {ms.get('reason', 'not run')} | | | | | | | | |")
            continue
        ob = " / ".join(_pct(ms["success_by_obstacles"][k]) for k in ("1", "2", "3"))
        fails = ", ".join(f"{k} {v}" for k, v in sorted(ms["failures"].items()))
        lines.append(f"| {m} | {ms['runs']} | {_pct(ms['success_rate'])} | {_pct(ms['success_trivial'])} | "
                     f"{_pct(ms['success_non_trivial'])} | {ob} | {_pct(ms['completeness'])} "
                     f"({ms['feasible_cases']}) | {_num(ms['min_clearance']['p5'], '.4f')} / "
                     f"{_num(ms['min_clearance']['median'], '.4f')} | {_num(ms['step_median_us'], '.0f')} / "
                     f"{_num(ms['step_p99_us'], '.0f')} / {_num(ms['step_mean_us'], '.0f')} | {ms['cpu_s_mean']:.2f} | "
                     f"{fails} |")
    lines += ["", f"Cases no method solves ({len(s['no_method_solves'])}): "
              + (", ".join(s["no_method_solves"][:40]) or "none") + (" …" if len(s["no_method_solves"]) > 40 else "")]
    lines.append(f"Cases the oracle calls infeasible that a method solves ({len(s['solved_infeasible'])}, must be "
                 "none): " + (", ".join(s["solved_infeasible"]) or "none"))
    for m in methods:
        ms = s["methods"][m]
        if "only_it_solves" in ms:
            lines.append(f"- only {m} solves ({len(ms['only_it_solves'])}): "
                         + (", ".join(ms["only_it_solves"][:20]) or "none"))
        if ms.get("solved_infeasible"):
            lines.append(f"- **{m} solves cases the oracle calls infeasible**: {', '.join(ms['solved_infeasible'])}")
    for key, bases in s["sweeps"].items():
        for base, es in bases.items():
            lines += ["", f"Sweep of {key} ({base}):", "", f"| {key} | runs | success | non-trivial | "
                      "switch max acceleration (median, rad/step²) | switch max jerk (median, rad/step³) |",
                      "|---|---|---|---|---|---|"]
            lines += [f"| {e[key]:g} | {e['runs']} | {_pct(e['success_rate'])} | {_pct(e['success_non_trivial'])} "
                      f"| {_num(e['switch_max_acceleration_median'], '.3g')} | "
                      f"{_num(e['switch_max_jerk_median'], '.3g')} |" for e in es]
    lines += ["", "## The paper's claims on these cases", ""] + claim_lines(s)
    cost = {m: v for m, v in s["claims"].get("step_cost_vs_gradient_projection", {}).items() if v is not None}
    if cost:
        mean = s["claims"].get("mean_step_cost_vs_gradient_projection", {})
        lines += ["", "Compute per step against gradient projection (median over cases of the median step; of the "
                  "mean step): " + ", ".join(f"{m} {_num(v, '.2f')}× ({_num(mean.get(m), '.2f')}×)"
                                           for m, v in cost.items())]
    return "\n".join(lines) + "\n"


def plots(out: Path, rs: list[dict], summary: dict, methods: list[str]) -> list[Path]:
    """success.png, success_by_obstacles.png, clearance.png, failures.png and one png per sweep."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ms = [m for m in methods if summary["methods"][m]["runs"] and "@" not in m]
    files = []
    x = np.arange(len(ms))

    def bars(path: Path, groups: list[tuple[str, str]], title: str, get) -> None:
        fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(ms) + 2), 4))
        w = 0.8 / max(len(groups), 1)
        for i, (key, label) in enumerate(groups):
            vals = [get(summary["methods"][m], key) for m in ms]
            ax.bar(x + (i - (len(groups) - 1) / 2) * w, [np.nan if v is None else 100 * v for v in vals], w,
                   label=label)
        ax.set_xticks(x, ms, rotation=30, ha="right")
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 100)
        ax.set_title(title)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
        files.append(path)

    if ms:
        bars(out / "success.png", [("success_rate", "all"), ("success_trivial", "trivial"),
                                   ("success_non_trivial", "non-trivial")], "success rate per method",
             lambda s, k: s[k])
        bars(out / "success_by_obstacles.png", [(k, f"{k} obstacle(s)") for k in ("1", "2", "3")],
             "success rate by number of obstacles", lambda s, k: s["success_by_obstacles"][k])
        fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(ms) + 2), 4))
        data = [[r["min_clearance"] for r in rs if r["method"] == m and r["status"] == "done"
                 and r["min_clearance"] is not None and math.isfinite(r["min_clearance"])] for m in ms]
        ax.boxplot([d or [np.nan] for d in data], tick_labels=ms)
        ax.axhline(0, color="k", lw=0.8)
        ax.set_ylabel("min clearance (m)")
        ax.set_title("min clearance per run")
        plt.setp(ax.get_xticklabels(), rotation=30, ha="right")
        fig.tight_layout()
        fig.savefig(out / "clearance.png", dpi=110)
        plt.close(fig)
        files.append(out / "clearance.png")
        kinds = sorted({k for m in ms for k in summary["methods"][m]["failures"]})
        fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(ms) + 2), 4))
        bottom = np.zeros(len(ms))
        for k in kinds:
            v = np.array([summary["methods"][m]["failures"].get(k, 0) for m in ms], dtype=float)
            ax.bar(x, v, 0.6, bottom=bottom, label=k)
            bottom += v
        ax.set_xticks(x, ms, rotation=30, ha="right")
        ax.set_ylabel("failed runs")
        ax.set_title("failure reasons")
        if kinds:
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(out / "failures.png", dpi=110)
        plt.close(fig)
        files.append(out / "failures.png")
    for key, bases in summary["sweeps"].items():
        fig, ax = plt.subplots(figsize=(6, 4))
        ax2 = ax.twinx() if key == "w1_factor" else None
        xs = []
        for i, (base, es) in enumerate(bases.items()):
            xs = [e[key] for e in es]
            ax.plot(xs, [np.nan if e["success_rate"] is None else 100 * e["success_rate"] for e in es], "o-",
                    color=f"C{2 * i}", label=f"{base} success")
            if ax2 is not None:
                ax2.plot(xs, [np.nan if e["switch_max_acceleration_median"] is None
                              else e["switch_max_acceleration_median"] for e in es], "s--",
                         color=f"C{2 * i + 1}", label=f"{base} switch accel.")
        ax.set_xscale("log")
        ax.set_xticks(xs, [f"{v:g}" for v in xs])
        ax.minorticks_off()
        ax.set_xlabel(key)
        ax.set_ylabel("success (%)")
        ax.set_ylim(0, 100)
        ax.legend(fontsize=8, loc="upper left")
        if ax2 is not None:
            ax2.set_ylabel("median max |accel.| at switches (rad/step²)")
            ax2.legend(fontsize=8, loc="upper right")
        ax.set_title(f"sweep of {key}")
        fig.tight_layout()
        fig.savefig(out / f"sweep_{key}.png", dpi=110)
        plt.close(fig)
        files.append(out / f"sweep_{key}.png")
    return files


def write_report(out: Path, cases: list[Case], methods: list[str], records: dict,
                 with_plots: bool = True) -> dict:
    """Write results.csv, summary.json, results.md and the plots into DIR.

    Args:
        out: DIR.
        cases: the cases.
        methods: the methods, in table order (without the oracle).
        records: {(case id, method): record}, the oracle's included.
        with_plots: also the PNGs.

    Returns:
        The summary.
    """
    rs, summary = summarize(cases, methods, records)
    out.mkdir(parents=True, exist_ok=True)
    with (out / "results.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS)
        w.writeheader()
        w.writerows(rs)
    summary["files"] = ["results.csv", "summary.json", "results.md"]
    if with_plots:
        summary["files"] += [p.name for p in plots(out, rs, summary, methods)]
    write_json(out / "summary.json", summary)
    (out / "results.md").write_text(markdown(summary, methods))
    return summary
