"""A feasibility oracle for redundancy 1 (the WAM, pose task): does a collision-free path that does the task exist?

The configurations with a given tip pose form closed curves in joint space (the self-motion manifold, one
dimension). The oracle

1. samples the task at layers every ``stride`` steps (and at the last step), and each layer's curves by tracing
   them in joint space (``_oracle_swivel.SelfMotionCurves``: steps along the Jacobian's null space, each corrected
   back onto the pose, at most ``spacing`` apart in every joint), both ways until a curve closes or leaves the
   joint limits. Layer 0's curve is the one through q0 (q0 its sample 0); each later layer's are the curves
   through the reachable samples of the layer before (projected onto the new pose), each traced once. The swivel
   angle is not the parameter: near the wrist singularity (joint 6 through 0) joints 5 and 7 turn by up to pi
   within a degree of swivel, and a swivel grid there loses the start's wrist branch;
2. marks the samples within the joint limits and clear of every obstacle (H* above the collision margin);
3. searches layers x samples by dynamic programming for a path from q0 whose every joint moves at most
   ``velocity_slack`` x its velocity limit over each layer's steps, least total squared normalised joint motion
   first;
4. makes the path dense: at every step between two layers, the configuration with that step's reference pose
   nearest the straight joint-space line between the two samples (Gauss-Newton from the step before); each step
   is checked for the joint and velocity limits and swept collision (the methods' conservative-advancement test).
   A segment that fails is blocked and the search repeated (at most ``max_repairs`` times);
5. judges the whole dense path with ``evaluate_path`` (the same code as ``cts_sim --replay``): swept test at every
   step, limits, task error within the scenario's tolerance.

A search that finds no path is repeated at a finer resolution (``confirm``: half the spacing and stride, the
whole velocity limit), which gives the verdict. ``feasible`` means a path passed step 5. ``feasible`` False with
``certain`` True means no path at that resolution: no sampled motion from q0 stays on the task, clear of the
obstacles and within the limits. ``certain`` False means undecided: repairs exhausted, a trace stopped at a
singular point or hit ``max_samples``, or (a bug) the dense path failed step 5. See doc/eval-oracle.md.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..core.results import RunResult
from ..core.scenario import Scenario
from ._oracle_replay import POSITION_SLACK, evaluate_path, scenario_field, step_limit
from ._oracle_swivel import SelfMotionCurves, SwivelIK, not_applicable

SWEPT_TOL = 1e-6  # the swept test's contact tolerance: a sample at H* <= margin + this is in contact


@dataclass
class OracleParams:
    """The oracle's resolution and budgets."""

    spacing: float = 0.04  # rad: the most any joint changes between neighbouring samples of a self-motion curve
    stride: int = 50  # steps between layers
    velocity_slack: float = 0.95  # fraction of the velocity limit a layer-to-layer move may use
    max_samples: int = 4000  # per layer: a bound on the tracing
    max_repairs: int = 200  # dense segments that may fail (and be blocked) before the search gives up
    clearance_soft: float = 0.05  # m: samples nearer than this above the margin cost extra (prefer clear paths)
    clearance_weight: float = 1.0  # that cost at contact, per layer (a layer's motion costs up to n)
    # a verdict other than feasible is searched for again at a finer resolution, which gives the verdict: half the
    # spacing, half the stride, the whole velocity limit between layers (the dense checks judge the steps)
    confirm: bool = True
    fine_spacing: float = 0.02
    fine_stride: int = 25
    fine_slack: float = 1.0


@dataclass
class OracleResult:
    """The oracle's verdict on one scenario."""

    feasible: bool
    path: np.ndarray | None  # (T+1, n) joints, every step, when feasible
    reason: str
    certain: bool = True  # False: undecided (see the module docstring)
    swivel: np.ndarray | None = None  # (T+1,) the path's swivel angle per step (rad, unwrapped)
    run: RunResult | None = None  # the path judged by evaluate_path
    layers: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # the layers' steps
    # (layers, most samples of a layer): samples found within the joint limits and clear; False also where not
    # checked (out of the search's reach, or layers after the one where it stopped) and past a layer's samples
    free: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), dtype=bool))
    repairs: int = 0
    seconds: float = 0.0

    def save(self, file: Path) -> None:
        """The path as a file cts_sim --replay reads: .npy (the (T+1, n) array) or .npz (path, swivel, layers,
        free).

        Args:
            file: .npy or .npz.

        Raises:
            ValueError: no path (infeasible), or another suffix.
        """
        if self.path is None:
            raise ValueError(f"no path to save: {self.reason}")
        file = Path(file)
        if file.suffix == ".npy":
            np.save(file, self.path)
        elif file.suffix == ".npz":
            np.savez_compressed(file, path=self.path, swivel=self.swivel, layers=self.layers, free=self.free)
        else:
            raise ValueError("save the oracle's path as .npy or .npz")


def oracle_applicable(sc: Scenario) -> str:
    """'' if the oracle applies to the scenario's robot, else why not.

    Args:
        sc: the scenario.

    Returns:
        The reason, or ''.
    """
    return not_applicable(sc.robot)


class _Search:
    """One scenario's layers of self-motion samples, dynamic program and dense segments."""

    def __init__(self, sc: Scenario, p: OracleParams) -> None:
        self.sc, self.p = sc, p
        self.robot = sc.robot
        self.traj = sc.trajectory()
        N = self.traj.steps
        self.layers = np.unique(np.r_[np.arange(0, N, max(1, p.stride)), N])
        self.curves = SelfMotionCurves(self.robot)  # raises ScenarioError when not applicable
        self.field = scenario_field(sc)
        self.step_bound = step_limit(sc)
        self.margin = sc.params.collision_margin
        L = len(self.layers)
        n = self.robot.n
        self.Q: list[np.ndarray] = [np.zeros((0, n))] * L  # per layer: (samples, n)
        self.free: list[np.ndarray] = [np.zeros(0, dtype=bool)] * L
        self.checked: list[np.ndarray] = [np.zeros(0, dtype=bool)] * L
        self.node_cost: list[np.ndarray] = [np.zeros(0)] * L
        self.cost: list[np.ndarray] = [np.zeros(0)] * L
        self.parent: list[np.ndarray] = [np.zeros(0, dtype=int)] * L
        self.sampled = np.zeros(L, dtype=bool)
        # where the sampling may have missed part of a curve (a trace stopped at a point it could not pass, or a
        # layer hit max_samples): an infeasible verdict is then undecided
        self.gaps: list[str] = []
        self.blocked: set[tuple[int, int, int]] = set()
        self.dense: dict[tuple[int, int, int], np.ndarray | None] = {}

    # --- the samples ----------------------------------------------------------------------------------
    def _clearance(self, q: np.ndarray) -> float:
        """H* - margin at q, or -inf outside the joint limits."""
        r = self.robot
        if np.any(q < r.lower - POSITION_SLACK) or np.any(q > r.upper + POSITION_SLACK):
            return -np.inf
        return self.field.hstar(q) - self.margin

    def sample(self, k: int) -> None:
        """Layer k's samples: the self-motion curves of its pose through the reachable samples of layer k-1
        (layer 0: the curve through q0, q0 its sample 0), each traced once."""
        if self.sampled[k]:
            return
        pose = self.traj.reference(int(self.layers[k]))
        h = self.p.spacing
        if k == 0:
            seeds = [self.sc.q0]
        else:
            reach = np.nonzero(np.isfinite(self.cost[k - 1]))[0]
            seeds = list(self.Q[k - 1][reach[np.argsort(self.cost[k - 1][reach])]])
        nodes = np.zeros((0, self.robot.n))
        cover = 0.5 * self.p.stride * float(self.step_bound.min())  # a seed this near a sample is on its curve
        for seed in seeds:
            if len(nodes) and np.abs(nodes - seed).max(axis=1).min() <= cover:
                continue
            q = seed if k == 0 else self.curves.project(pose, seed)[0]
            if q is None or (len(nodes) and np.abs(nodes - q).max(axis=1).min() <= h):
                continue
            arc, stalled = self.curves.trace(pose, q, h, self.p.max_samples)
            if stalled:
                self.gaps.append(f"a self-motion curve's trace stopped at a singular point at step {self.layers[k]}")
            nodes = np.vstack([nodes, np.array(arc)])
            if len(nodes) >= self.p.max_samples:
                self.gaps.append(f"step {self.layers[k]} has more than max_samples = {self.p.max_samples} samples")
                break
        m = len(nodes)
        self.Q[k] = nodes
        self.free[k] = np.zeros(m, dtype=bool)
        self.checked[k] = np.zeros(m, dtype=bool)
        self.node_cost[k] = np.zeros(m)
        self.cost[k] = np.full(m, np.inf)
        self.parent[k] = np.full(m, -1, dtype=int)
        self.sampled[k] = True

    def check(self, k: int, idx) -> None:
        """Mark layer k's samples ``idx`` free or not (once each): only samples the search can reach are checked."""
        soft = self.p.clearance_soft
        for i in idx:
            if self.checked[k][i]:
                continue
            c = self._clearance(self.Q[k][i])
            self.free[k][i] = c > SWEPT_TOL
            # prefer samples away from the obstacles: the dense steps between two samples that graze an obstacle
            # are the ones that fail the swept test
            self.node_cost[k][i] = self.p.clearance_weight * max(0.0, 1.0 - c / soft) ** 2 if c > 0 else 0.0
            self.checked[k][i] = True

    # --- the dynamic program ------------------------------------------------------------------------
    def propagate(self, k0: int) -> int:
        """Costs and parents of layers k0.. from layer k0-1's; returns the last layer with a reachable sample."""
        for k in range(k0, len(self.layers)):
            self.sample(k)
            m = len(self.Q[k])
            self.cost[k] = np.full(m, np.inf)
            self.parent[k] = np.full(m, -1, dtype=int)
            src = np.nonzero(np.isfinite(self.cost[k - 1]))[0]
            if m and len(src):
                bound = self.p.velocity_slack * (self.layers[k] - self.layers[k - 1]) * self.step_bound
                D = np.abs(self.Q[k][None, :, :] - self.Q[k - 1][src][:, None, :]) / bound  # (from, to, joint)
                ok = np.all(D <= 1.0, axis=2)
                self.check(k, np.nonzero(ok.any(axis=0))[0].tolist())
                ok &= self.free[k][None, :]
                for (kb, i, j) in self.blocked:
                    if kb == k - 1:
                        r = np.searchsorted(src, i)
                        if r < len(src) and src[r] == i:
                            ok[r, j] = False
                edge = np.where(ok, (D ** 2).sum(axis=2), 0.0) + self.node_cost[k][None, :]
                tot = np.where(ok, self.cost[k - 1][src][:, None] + edge, np.inf)
                best = np.argmin(tot, axis=0)
                self.parent[k] = src[best]
                self.cost[k] = tot[best, np.arange(m)]
            if not np.isfinite(self.cost[k]).any():
                for j in range(k + 1, len(self.layers)):
                    self.cost[j] = np.full(len(self.Q[j]), np.inf)
                return k - 1
        return len(self.layers) - 1

    def backtrack(self) -> list[int]:
        L = len(self.layers)
        j = int(np.argmin(self.cost[L - 1]))
        idx = [j]
        for k in range(L - 1, 0, -1):
            j = int(self.parent[k][j])
            idx.append(j)
        return idx[::-1]

    # --- dense segments -----------------------------------------------------------------------------
    def segment(self, k: int, i: int, j: int) -> np.ndarray | None:
        """Steps layers[k]+1 .. layers[k+1] from sample (k, i) to sample (k+1, j), each checked; None if one fails.

        Each step is the configuration with that step's reference pose nearest the straight joint-space line
        between the two samples (Gauss-Newton from the step before); the last step goes to the next sample
        itself, checked like the others, so segments join into a path.
        """
        key = (k, i, j)
        if key in self.dense:
            return self.dense[key]
        a, b = int(self.layers[k]), int(self.layers[k + 1])
        out = np.empty((b - a, self.robot.n))
        qa, qb = self.Q[k][i], self.Q[k + 1][j]
        inc = (qb - qa) / (b - a)
        q = qa
        h = self.field.hstar(q)
        r = self.robot
        for s, t in enumerate(range(a + 1, b + 1)):
            if t == b:
                qn = qb
            else:
                qn = self.curves.project(self.traj.reference(t), q + inc, target=qa + inc * (t - a))[0]
            ok = qn is not None and not (np.any(qn < r.lower - POSITION_SLACK) or np.any(qn > r.upper + POSITION_SLACK)
                                         or np.any(np.abs(qn - q) > self.step_bound))
            if ok:
                ok = not self.field.swept_collision(q, qn, h)[0]
                h = self.field.hstar(qn)  # (the test returns H* at its last probe, not always at qn)
            if not ok:
                self.dense[key] = None
                return None
            out[s] = q = qn
        self.dense[key] = out
        return out

    def search(self) -> tuple[np.ndarray | None, str, bool, int]:
        """(path, reason, certain, repairs)."""
        self.sample(0)
        self.check(0, [0])
        if not self.free[0][0]:
            return None, "the start configuration is in collision or outside the joint limits", True, 0
        self.cost[0][0] = 0.0
        last = self.propagate(1)
        repairs = 0
        while True:
            if last < len(self.layers) - 1:
                why = self._why(last, repairs)
                if self.gaps:  # the sampling may have missed the way: not a verdict
                    return None, f"undecided: {why}, but {self.gaps[0]}", False, repairs
                return None, f"infeasible: {why}", True, repairs
            idx = self.backtrack()
            parts = [self.sc.q0[None, :]]
            failed = None
            for k in range(len(self.layers) - 1):
                seg = self.segment(k, idx[k], idx[k + 1])
                if seg is None:
                    failed = k
                    break
                parts.append(seg)
            if failed is None:
                return np.vstack(parts), f"path found ({repairs} segment repairs)", True, repairs
            if repairs >= self.p.max_repairs:
                return None, (f"undecided: {repairs} dense segments failed the step checks (raise "
                              f"max_repairs or refine the grid)"), False, repairs
            repairs += 1
            self.blocked.add((failed, idx[failed], idx[failed + 1]))
            last = self.propagate(failed + 1)

    def _why(self, last: int, repairs: int) -> str:
        k = last + 1
        t = int(self.layers[k])
        m = len(self.Q[k])
        self.check(k, range(m))  # the whole layer, for the reason
        blocked = f" ({repairs} segments blocked by the dense step checks)" if repairs else ""
        if not self.free[k].any():
            return (f"no collision-free configuration within the joint limits at step {t} on the self-motion "
                    f"curves the search reaches there ({m} samples){blocked}")
        return (f"no path within the velocity limits reaches step {t} from the start ({int(self.free[k].sum())} of "
                f"{m} samples there are free){blocked}")

    def padded_free(self) -> np.ndarray:
        """(layers, most samples in a layer) free flags, False past a layer's own samples."""
        m = max((len(f) for f in self.free), default=0)
        out = np.zeros((len(self.layers), m), dtype=bool)
        for k, f in enumerate(self.free):
            out[k, :len(f)] = f
        return out


def oracle(sc: Scenario, params: OracleParams | None = None) -> OracleResult:
    """Decide whether the scenario's task can be done from its start without collision within the limits, and
    give such a path (see the module docstring for how and at what resolution).

    Args:
        sc: a WAM scenario (pose task, redundancy 1).
        params: the grid and budgets (default ``OracleParams()``).

    Returns:
        The verdict; when feasible, the (T+1, n) path, which passed ``evaluate_path`` (swept test at every step,
        joint and velocity limits, task error within the scenario's tolerance).

    Raises:
        ScenarioError: the oracle does not apply to the scenario's robot (``oracle_applicable`` says why).
    """
    t0 = time.perf_counter()
    p = params or OracleParams()
    s, path, reason, certain, repairs, res = _attempt(sc, p)  # raises ScenarioError when not applicable
    if path is None and p.confirm:
        fine = replace(p, spacing=p.fine_spacing, stride=p.fine_stride, velocity_slack=p.fine_slack, confirm=False)
        s2, path, reason2, certain, repairs2, res = _attempt(sc, fine)
        what = f"at spacing {fine.spacing:g} rad, stride {fine.stride}, slack {fine.velocity_slack:g}"
        reason = f"{reason2} ({what}; at spacing {p.spacing:g} rad, stride {p.stride}: {reason})"
        s, repairs = s2, repairs + repairs2
    swivel = None
    if path is not None:
        ik = SwivelIK(sc.robot, [s.traj.reference(int(t)) for t in s.layers])
        swivel = np.unwrap([ik.swivel(q, s.traj.reference(t)) for t, q in enumerate(path)])
    return OracleResult(path is not None, path, reason, certain, swivel, res, s.layers, s.padded_free(), repairs,
                        time.perf_counter() - t0)


def _attempt(sc: Scenario, p: OracleParams) -> tuple[_Search, np.ndarray | None, str, bool, int, RunResult | None]:
    """One search at p's resolution and the final check of its path: (search, path or None, reason, certain,
    repairs, the path's run)."""
    s = _Search(sc, p)
    path, reason, certain, repairs = s.search()
    res = None
    if path is not None:
        res = evaluate_path(sc, path, "oracle", s.field)
        if not res.success:  # the dense checks should have caught it: a disagreement is a bug, say so
            path, reason, certain = None, f"undecided: the path failed the final check: {res.failure_reason}", False
    return s, path, reason, certain, repairs, res


def main(argv: list[str] | None = None) -> int:
    """``python -m cts_ros.eval.oracle SCENARIO [--save FILE] [--spacing H] [--stride S] [--json]``: the verdict, and
    the path for ``cts_sim SCENARIO --replay FILE``. Exit status 0 feasible, 1 infeasible or undecided, 2 bad input."""
    import argparse
    import json
    import sys

    from ..core.scenario import load_scenario
    from ..errors import ScenarioError

    ap = argparse.ArgumentParser(prog="python -m cts_ros.eval.oracle", description=main.__doc__)
    ap.add_argument("scenario", help="bundled name or YAML path (a WAM pose task)")
    ap.add_argument("--save", type=Path, metavar="FILE", help="write the path (.npy or .npz) when feasible")
    ap.add_argument("--spacing", type=float, default=OracleParams.spacing,
                    help="rad between neighbouring samples of a self-motion curve")
    ap.add_argument("--stride", type=int, default=OracleParams.stride)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.save is not None and args.save.suffix not in (".npy", ".npz"):
        print("oracle: error: --save needs a .npy or .npz file", file=sys.stderr)
        return 2
    try:
        sc = load_scenario(args.scenario)
        res = oracle(sc, OracleParams(spacing=args.spacing, stride=args.stride))
    except (ScenarioError, ValueError) as exc:
        print(f"oracle: error: {exc}", file=sys.stderr)
        return 2
    if args.save is not None and res.feasible:
        res.save(args.save)
    out = {"scenario": sc.name, "feasible": res.feasible, "certain": res.certain, "reason": res.reason,
           "seconds": round(res.seconds, 3), "repairs": res.repairs, "layers": int(len(res.layers)),
           "spacing": args.spacing, "free_fraction": float(res.free.mean()) if res.free.size else 0.0,
           "min_clearance": res.run.min_clearance if res.run is not None else None,
           "saved": str(args.save) if args.save is not None and res.feasible else None}
    print(json.dumps(out) if args.json else
          f"{sc.name}: {'FEASIBLE' if res.feasible else 'not feasible'} — {res.reason} ({res.seconds:.1f} s)"
          + (f"\n  wrote {args.save}" if out["saved"] else ""))
    return 0 if res.feasible else 1


if __name__ == "__main__":
    raise SystemExit(main())
