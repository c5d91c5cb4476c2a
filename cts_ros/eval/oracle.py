"""A feasibility oracle for redundancy 1 (the WAM, pose task): does a collision-free path that does the task exist?

The self-motion manifold of each step's tip pose is one-dimensional: the elbow's swivel about the shoulder-wrist
line (``_oracle_swivel``). The oracle

1. samples the task at layers every ``stride`` steps (and at the last step), and each layer's manifold on a grid of
   ``bins`` swivel angles spaced 2 pi / bins, starting at the start configuration's swivel: at layer 0 by Newton
   continuation from q0 around the circle in both directions, at each later layer by Newton from the same bin of
   the layer before (a short solve: the pose moves a few millimetres), so every sample stays on q0's branch;
2. marks the samples within the joint limits and clear of every obstacle (H* above the collision margin);
3. searches layers x bins by dynamic programming for a path from q0 whose every joint moves at most
   ``velocity_slack`` x its velocity limit over each layer's steps (the slack leaves room for the dense path's
   non-uniform speed), least total squared normalised joint motion first;
4. makes the path dense: at every step between two layers, the configuration with that step's reference pose and
   the swivel interpolated linearly, by Newton from the step before; each step is checked for the joint and
   velocity limits and swept collision (the methods' conservative-advancement test). A segment that fails is
   blocked and the search repeated (at most ``max_repairs`` times);
5. judges the whole dense path with ``evaluate_path`` (the same code as ``cts_sim --replay``): swept test at every
   step, limits, task error within the scenario's tolerance.

``feasible`` means a path passed step 5. ``feasible`` False with ``certain`` True means no path on the grid: at
this resolution (bins, stride), no collision-free task-satisfying motion from q0 within the velocity limits exists.
``certain`` False means the search ran out of repairs (undecided). See doc/eval-oracle.md.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..core.results import RunResult
from ..core.scenario import Scenario
from ._oracle_replay import POSITION_SLACK, evaluate_path, scenario_field, step_limit
from ._oracle_swivel import SwivelIK, not_applicable

SWEPT_TOL = 1e-6  # the swept test's contact tolerance: a sample at H* <= margin + this is in contact


@dataclass
class OracleParams:
    """The oracle's resolution and budgets."""

    bins: int = 180  # swivel samples per full turn (2 degrees)
    stride: int = 50  # steps between layers
    velocity_slack: float = 0.9  # fraction of the velocity limit a layer-to-layer move may use
    max_repairs: int = 200  # dense segments that may fail (and be blocked) before the search gives up
    clearance_soft: float = 0.05  # m: samples nearer than this above the margin cost extra (prefer clear paths)
    clearance_weight: float = 1.0  # that cost at contact, per layer (a layer's motion costs up to n)


@dataclass
class OracleResult:
    """The oracle's verdict on one scenario."""

    feasible: bool
    path: np.ndarray | None  # (T+1, n) joints, every step, when feasible
    reason: str
    certain: bool = True  # False: undecided (repairs exhausted)
    swivel: np.ndarray | None = None  # (T+1,) the path's swivel angle per step (rad, unwrapped)
    run: RunResult | None = None  # the path judged by evaluate_path
    layers: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))  # the layers' steps
    # (layers, bins): samples found within the joint limits and clear; False also where not checked (out of the
    # search's reach, or layers after the one where it stopped)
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
    """One scenario's grid, dynamic program and dense segments."""

    def __init__(self, sc: Scenario, p: OracleParams) -> None:
        self.sc, self.p = sc, p
        self.robot = sc.robot
        self.traj = sc.trajectory()
        N = self.traj.steps
        self.layers = np.unique(np.r_[np.arange(0, N, max(1, p.stride)), N])
        self.ik = SwivelIK(self.robot, [self.traj.reference(int(t)) for t in self.layers])
        self.field = scenario_field(sc)
        self.step_bound = step_limit(sc)
        self.margin = sc.params.collision_margin
        B = p.bins
        self.delta = 2 * np.pi / B
        self.offsets = np.where(np.arange(B) <= B // 2, np.arange(B), np.arange(B) - B)  # signed bin offsets
        self.phi0 = self.ik.swivel(sc.q0, self.traj.reference(0))
        self.phis = self.phi0 + self.offsets * self.delta
        L, n = len(self.layers), self.robot.n
        self.Q = np.full((L, B, n), np.nan)
        self.free = np.zeros((L, B), dtype=bool)
        self.node_cost = np.zeros((L, B))
        self.sampled = np.zeros(L, dtype=bool)
        self.checked = np.zeros((L, B), dtype=bool)
        self.cost = np.full((L, B), np.inf)
        self.parent = np.full((L, B), -1, dtype=int)
        self.blocked: set[tuple[int, int, int]] = set()
        self.dense: dict[tuple[int, int, int], np.ndarray | None] = {}

    # --- the grid -----------------------------------------------------------------------------------
    def _clearance(self, q: np.ndarray) -> float:
        """H* - margin at q, or -inf outside the joint limits."""
        r = self.robot
        if np.any(q < r.lower - POSITION_SLACK) or np.any(q > r.upper + POSITION_SLACK):
            return -np.inf
        return self.field.hstar(q) - self.margin

    def sample(self, k: int) -> None:
        """Layer k's swivel samples (Newton from layer k-1's, or at layer 0 around the circle from q0)."""
        if self.sampled[k]:
            return
        B = self.p.bins
        pose = self.traj.reference(int(self.layers[k]))
        basis = self.ik.frame(pose)
        if k == 0:
            self.Q[0, 0] = self.sc.q0
            for order in (range(1, B // 2 + 1), range(B - 1, B // 2, -1)):  # +phi, then -phi, around from q0
                seed = self.sc.q0
                for i in order:
                    q = self.ik.solve(pose, self.phis[i], seed, basis=basis)
                    if q is not None:
                        self.Q[0, i] = seed = q
        else:
            self.sample(k - 1)
            for i in range(B):
                if np.isfinite(self.Q[k - 1, i, 0]):
                    q = self.ik.solve(pose, self.phis[i], self.Q[k - 1, i], basis=basis)
                    if q is not None:
                        self.Q[k, i] = q
            # a bin lost (Newton failed here or before, e.g. near a singularity) is sought again from a solved
            # neighbour of this layer, both ways round
            for order in (range(B), range(B - 1, -1, -1)):
                for i in order:
                    nb = (i - 1) % B if order.step == 1 else (i + 1) % B
                    if not np.isfinite(self.Q[k, i, 0]) and np.isfinite(self.Q[k, nb, 0]):
                        q = self.ik.solve(pose, self.phis[i], self.Q[k, nb], basis=basis)
                        if q is not None:
                            self.Q[k, i] = q
        self.sampled[k] = True

    def check(self, k: int, bins) -> None:
        """Mark layer k's samples ``bins`` free or not (once each): only samples the search can reach are checked."""
        soft = self.p.clearance_soft
        for i in bins:
            if self.checked[k, i]:
                continue
            c = self._clearance(self.Q[k, i]) if np.isfinite(self.Q[k, i, 0]) else -np.inf
            self.free[k, i] = c > SWEPT_TOL
            # prefer samples away from the obstacles: the dense steps between two samples that graze an obstacle
            # are the ones that fail the swept test
            self.node_cost[k, i] = self.p.clearance_weight * max(0.0, 1.0 - c / soft) ** 2 if c > 0 else 0.0
            self.checked[k, i] = True

    # --- the dynamic program ------------------------------------------------------------------------
    def propagate(self, k0: int) -> int:
        """Costs and parents of layers k0.. from layer k0-1's; returns the last layer with a reachable sample."""
        for k in range(k0, len(self.layers)):
            self.sample(k)
            bound = self.p.velocity_slack * (self.layers[k] - self.layers[k - 1]) * self.step_bound
            with np.errstate(invalid="ignore"):
                D = np.abs(self.Q[k][None, :, :] - self.Q[k - 1][:, None, :]) / bound  # (from, to, joint)
                ok = np.all(D <= 1.0, axis=2)
            ok &= np.isfinite(self.cost[k - 1])[:, None]
            self.check(k, np.nonzero(ok.any(axis=0))[0].tolist())
            ok &= self.free[k][None, :]
            for (kb, i, j) in self.blocked:
                if kb == k - 1:
                    ok[i, j] = False
            edge = np.where(ok, (D ** 2).sum(axis=2), 0.0) + self.node_cost[k][None, :]
            tot = np.where(ok, self.cost[k - 1][:, None] + edge, np.inf)
            self.parent[k] = np.argmin(tot, axis=0)
            self.cost[k] = tot[self.parent[k], np.arange(self.p.bins)]
            if not np.isfinite(self.cost[k]).any():
                self.cost[k + 1:] = np.inf
                return k - 1
        return len(self.layers) - 1

    def backtrack(self) -> list[int]:
        L = len(self.layers)
        j = int(np.argmin(self.cost[L - 1]))
        bins = [j]
        for k in range(L - 1, 0, -1):
            j = int(self.parent[k, j])
            bins.append(j)
        return bins[::-1]

    # --- dense segments -----------------------------------------------------------------------------
    def _turn(self, i: int, j: int) -> float:
        """The swivel change from bin i to bin j the short way round (bins B/2 and B/2 + 1 are neighbours)."""
        d = self.phis[j] - self.phis[i]
        return float((d + np.pi) % (2 * np.pi) - np.pi)

    def segment(self, k: int, i: int, j: int) -> np.ndarray | None:
        """Steps layers[k]+1 .. layers[k+1] from sample (k, i) to sample (k+1, j), each checked; None if one fails.

        The segment starts at the sample and ends exactly on the next one (its last step goes to that sample,
        checked like the others: a jump to another branch fails the velocity test), so segments join into a path.
        """
        key = (k, i, j)
        if key in self.dense:
            return self.dense[key]
        a, b = int(self.layers[k]), int(self.layers[k + 1])
        out = np.empty((b - a, self.robot.n))
        q = self.Q[k, i]
        h = self.field.hstar(q)
        r = self.robot
        for s, t in enumerate(range(a + 1, b + 1)):
            phi = self.phis[i] + self._turn(i, j) * (t - a) / (b - a)
            qn = self.Q[k + 1, j] if t == b else self.ik.solve(self.traj.reference(t), phi, q)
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

    def search(self) -> tuple[np.ndarray | None, np.ndarray | None, str, bool, int]:
        """(path, swivel per step, reason, certain, repairs)."""
        self.sample(0)
        self.check(0, [0])
        if not self.free[0, 0]:
            return None, None, "the start configuration is in collision or outside the joint limits", True, 0
        self.cost[0, 0] = 0.0
        last = self.propagate(1)
        repairs = 0
        while True:
            if last < len(self.layers) - 1:
                return None, None, self._why(last, repairs), True, repairs
            bins = self.backtrack()
            parts, phis = [self.sc.q0[None, :]], [np.array([self.phi0])]
            failed = None
            for k in range(len(self.layers) - 1):
                seg = self.segment(k, bins[k], bins[k + 1])
                if seg is None:
                    failed = k
                    break
                a, b = int(self.layers[k]), int(self.layers[k + 1])
                i, j = bins[k], bins[k + 1]
                phis.append(self.phis[i] + self._turn(i, j) * np.arange(1, b - a + 1) / (b - a))
                parts.append(seg)
            if failed is None:
                return np.vstack(parts), np.concatenate(phis), f"path found ({repairs} segment repairs)", True, \
                    repairs
            if repairs >= self.p.max_repairs:
                return None, None, (f"undecided: {repairs} dense segments failed the step checks (raise "
                                    f"max_repairs or refine the grid)"), False, repairs
            repairs += 1
            self.blocked.add((failed, bins[failed], bins[failed + 1]))
            last = self.propagate(failed + 1)

    def _why(self, last: int, repairs: int) -> str:
        k = last + 1
        t = int(self.layers[k])
        self.check(k, range(self.p.bins))  # the whole layer, for the reason
        blocked = f" ({repairs} segments blocked by the dense step checks)" if repairs else ""
        if not self.free[k].any():
            return (f"infeasible: no collision-free configuration within the joint limits at step {t} on any of the "
                    f"{self.p.bins} swivel samples{blocked}")
        return (f"infeasible: no swivel path within the velocity limits reaches step {t} from the start "
                f"({int(self.free[k].sum())} of {self.p.bins} samples there are free){blocked}")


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
    s = _Search(sc, p)  # raises ScenarioError when not applicable
    path, swivel, reason, certain, repairs = s.search()
    res = None
    feasible = path is not None
    if feasible:
        res = evaluate_path(sc, path, "oracle", s.field)
        if not res.success:  # the dense checks should have caught it: a disagreement is a bug, say so
            feasible, reason = False, f"the path failed the final check: {res.failure_reason}"
            certain = False
    return OracleResult(feasible, path if feasible else None, reason, certain, swivel if feasible else None, res,
                        s.layers, s.free, repairs, time.perf_counter() - t0)


def main(argv: list[str] | None = None) -> int:
    """``python -m cts_ros.eval.oracle SCENARIO [--save FILE] [--bins B] [--stride S] [--json]``: the verdict, and the
    path for ``cts_sim SCENARIO --replay FILE``. Exit status 0 feasible, 1 infeasible or undecided, 2 bad input."""
    import argparse
    import json
    import sys

    from ..core.scenario import load_scenario
    from ..errors import ScenarioError

    ap = argparse.ArgumentParser(prog="python -m cts_ros.eval.oracle", description=main.__doc__)
    ap.add_argument("scenario", help="bundled name or YAML path (a WAM pose task)")
    ap.add_argument("--save", type=Path, metavar="FILE", help="write the path (.npy or .npz) when feasible")
    ap.add_argument("--bins", type=int, default=OracleParams.bins)
    ap.add_argument("--stride", type=int, default=OracleParams.stride)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    if args.save is not None and args.save.suffix not in (".npy", ".npz"):
        print("oracle: error: --save needs a .npy or .npz file", file=sys.stderr)
        return 2
    try:
        sc = load_scenario(args.scenario)
        res = oracle(sc, OracleParams(bins=args.bins, stride=args.stride))
    except (ScenarioError, ValueError) as exc:
        print(f"oracle: error: {exc}", file=sys.stderr)
        return 2
    if args.save is not None and res.feasible:
        res.save(args.save)
    out = {"scenario": sc.name, "feasible": res.feasible, "certain": res.certain, "reason": res.reason,
           "seconds": round(res.seconds, 3), "repairs": res.repairs, "layers": int(len(res.layers)),
           "bins": args.bins, "free_fraction": float(res.free.mean()) if res.free.size else 0.0,
           "min_clearance": res.run.min_clearance if res.run is not None else None,
           "saved": str(args.save) if args.save is not None and res.feasible else None}
    print(json.dumps(out) if args.json else
          f"{sc.name}: {'FEASIBLE' if res.feasible else 'not feasible'} — {res.reason} ({res.seconds:.1f} s)"
          + (f"\n  wrote {args.save}" if out["saved"] else ""))
    return 0 if res.feasible else 1


if __name__ == "__main__":
    raise SystemExit(main())
