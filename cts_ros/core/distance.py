"""Section III distances: d_i per link, H* = min d_i, H = sum beta_i d_i, and their gradients.

Everything for one control step is computed from one pass of kinematics (``DistanceField.evaluate``):
joint Jacobians once, geometry placements, all link-obstacle distances through pinocchio's GeometryModel (coal
underneath), then the analytic gradients from coal's nearest points and the joint Jacobians.

Documented choices (see README, "Ambiguities"):
- ``beta_gradient='full'`` differentiates the weights beta_i(q) too, as eq. (6) read literally does (and as the
  finite difference does); ``'frozen'`` treats beta_i as constants.
- A point obstacle is a coal sphere of radius 0.
- Collision means H* <= margin, checked swept between two configurations by conservative advancement
  (``DistanceField.swept_collision``), so a link cannot pass through a point or a thin pole between samples.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from typing import Iterable

import coal
import numpy as np
import pinocchio as pin

from .model import Robot
from .transforms import quat_to_matrix, rpy_to_matrix

SHAPES = ("point", "sphere", "cylinder", "box")

# (p x n) = p[A[:3]] * n[B[:3]] - p[A[3:]] * n[B[3:]]
_CROSS_A = np.array([1, 2, 0, 2, 0, 1])
_CROSS_B = np.array([2, 0, 1, 1, 2, 0])

_LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

_NEAREST1, _NEAREST2 = coal.DistanceResult.getNearestPoint1, coal.DistanceResult.getNearestPoint2

_NO_POINTS = np.zeros((0, 3))  # a light state's nearest points (it has none); never written

try:  # np.einsum without its Python dispatch layer (same C routine, same bits)
    from numpy._core._multiarray_umath import c_einsum as _einsum
except ImportError:
    _einsum = np.einsum


@dataclass
class Obstacle:
    """An obstacle shape with a pose in the base frame. Sizes in the robot's length unit.

    point: no size; sphere: radius; cylinder (capped, flat ends, axis = local z): radius, length;
    box: size = (x, y, z) full side lengths.
    """

    shape: str
    position: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    radius: float = 0.0
    length: float = 0.0
    size: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise ValueError(f"unknown obstacle shape '{self.shape}' (one of {', '.join(SHAPES)})")
        self.position = np.asarray(self.position, dtype=float).reshape(3)
        self.rotation = np.asarray(self.rotation, dtype=float).reshape(3, 3)
        if not (np.all(np.isfinite(self.position)) and np.all(np.isfinite(self.rotation))):
            raise ValueError("obstacle pose is not finite")
        if self.shape == "sphere" and not self.radius > 0:
            raise ValueError("a sphere needs radius > 0")
        if self.shape == "cylinder" and not (self.radius > 0 and self.length > 0):
            raise ValueError("a cylinder needs radius > 0 and length > 0")
        if self.shape == "box" and not all(s > 0 for s in self.size):
            raise ValueError("a box needs size = [x, y, z] > 0")

    @property
    def placement(self) -> pin.SE3:
        """Its pose in the world (base) frame."""
        return pin.SE3(self.rotation, self.position)

    def geometry(self) -> coal.CollisionGeometry:
        """Its collision geometry (coal), at the origin."""
        if self.shape == "point":
            return coal.Sphere(0.0)
        if self.shape == "sphere":
            return coal.Sphere(self.radius)
        if self.shape == "cylinder":
            return coal.Cylinder(self.radius, self.length)
        return coal.Box(*self.size)

    def shape_dict(self) -> dict:
        """Its shape alone (no pose), as ``from_dict`` reads it.

        Returns:
            {shape, and radius, length or size as the shape has them}.
        """
        d = {"shape": self.shape}
        if self.shape in ("sphere", "cylinder"):
            d["radius"] = self.radius
        if self.shape == "cylinder":
            d["length"] = self.length
        if self.shape == "box":
            d["size"] = list(self.size)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Obstacle":
        """{shape, position, rpy | quaternion (x y z w), radius, length, size}. For a cylinder, ``bottom``
        (the centre of its lower face) may replace ``position``; the axis is then the rotated z axis."""
        d = dict(d)
        unknown = set(d) - {"shape", "position", "bottom", "rpy", "quaternion", "radius", "length", "size", "name"}
        if unknown:
            raise ValueError(f"unknown obstacle keys: {sorted(unknown)}")
        shape = d.get("shape")
        if "quaternion" in d:
            R = quat_to_matrix(d["quaternion"])
        else:
            R = rpy_to_matrix(d.get("rpy", [0.0, 0.0, 0.0]))
        radius = float(d.get("radius", 0.0))
        length = float(d.get("length", 0.0))
        if "bottom" in d:
            if shape != "cylinder":
                raise ValueError("'bottom' is only for cylinders")
            pos = np.asarray(d["bottom"], dtype=float) + R[:, 2] * length / 2
        elif "position" in d:
            pos = np.asarray(d["position"], dtype=float)
        else:
            raise ValueError("an obstacle needs a position")
        if pos.shape != (3,):
            raise ValueError("obstacle position must have 3 numbers")
        size = tuple(float(s) for s in d.get("size", (0.0, 0.0, 0.0)))
        if len(size) != 3:
            raise ValueError("box size must have 3 numbers")
        return cls(shape, pos, R, radius, length, size)  # type: ignore[arg-type]


@dataclass
class DistanceState:
    """All Section III quantities at one configuration."""

    q: np.ndarray
    d: np.ndarray  # per link, min over its geometries and all obstacles
    hstar: float
    nearest_link: int  # 0-based
    h: float
    grad_h: np.ndarray | None
    grad_hstar: np.ndarray | None
    J: np.ndarray | None  # task Jacobian at q (from the same kinematics pass)
    tip: pin.SE3 | None
    p_link: np.ndarray  # (n_links, 3) nearest point on each link
    p_obs: np.ndarray  # (n_links, 3) nearest point on the obstacle for that link
    task: tuple | None = None  # the planner's cached task solution at this state (see Planner.task_solution)
    # a light state (``DistanceField.light_state``): kinematics only, no distances; ``hstar`` is then a certified
    # lower bound on H* (not H* itself), d is +inf and there are no gradients
    light: bool = False


def copy_obstacles(obstacles: Iterable[Obstacle]) -> list[Obstacle]:
    """Independent copies (positions and rotations copied): for another thread or process, or a snapshot."""
    return [Obstacle(o.shape, o.position.copy(), o.rotation.copy(), o.radius, o.length, o.size) for o in obstacles]


def weights(d: np.ndarray, delta: float) -> np.ndarray:
    """beta_i = delta ** (d_i - d_min), eq. (5).

    A link without collision geometry has d_i = +inf and gets beta_i = 0; with no finite distance at all every
    weight is 0.

    Args:
        d: (n_links,) link-obstacle distances.
        delta: Delta in (0, 1).

    Returns:
        (n_links,) weights beta.
    """
    fin = np.isfinite(d)
    if fin.all():
        return np.power(delta, d - d.min())
    beta = np.zeros(len(d))
    if fin.any():
        beta[fin] = np.power(delta, d[fin] - d[fin].min())
    return beta


def h_of(d: np.ndarray, delta: float) -> float:
    """H = sum beta_i d_i over the links that have a distance (eq. 5).

    Summing the +inf of a link without geometry would give 0 * inf = NaN, so such links are left out.

    Args:
        d: (n_links,) link-obstacle distances.
        delta: Delta in (0, 1).

    Returns:
        H; +inf if no link has a distance (no obstacle in reach of any geometry).
    """
    fin = np.isfinite(d)
    if fin.all():
        return float(weights(d, delta).dot(d))
    if not fin.any():
        return np.inf
    return float(weights(d, delta)[fin].dot(d[fin]))


class DistanceField:
    """Link-obstacle distances of one robot against a set of obstacles."""

    @classmethod
    def from_params(cls, robot: Robot, obstacles: Iterable[Obstacle], params) -> "DistanceField":
        """The field with a parameter set's knobs: ``delta`` (eq. 5), ``beta_gradient`` and ``collision_margin``.

        Args:
            robot: the robot.
            obstacles: the obstacles (used as given, not copied).
            params: a CTSParams (or anything with those three attributes).

        Returns:
            The field.
        """
        return cls(robot, obstacles, params.delta, params.beta_gradient, params.collision_margin)

    def __init__(self, robot: Robot, obstacles: Iterable[Obstacle] = (), delta: float = 0.5,
                 beta_gradient: str = "full", margin: float = 0.0) -> None:
        if not 0.0 < delta < 1.0:
            raise ValueError(f"delta must be in (0, 1), got {delta}")
        if beta_gradient not in ("full", "frozen"):
            raise ValueError("beta_gradient must be 'full' or 'frozen'")
        self.robot = robot
        self.delta = float(delta)
        self.log_delta = float(np.log(delta))
        self.beta_gradient = beta_gradient
        self.margin = float(margin)
        self.n_links = robot.n
        self.obstacles: list[Obstacle] = []
        self.set_obstacles(list(obstacles))

    # --- obstacles ------------------------------------------------------------------------------------
    def set_obstacles(self, obstacles: list[Obstacle]) -> None:
        """Rebuild the geometry model: robot link geometries + obstacles (fixed to the world).

        Args:
            obstacles: the new set (kept, not copied).
        """
        gm = pin.GeometryModel()
        for g in self.robot.geom_model.geometryObjects:
            gm.addGeometryObject(g.copy())
        n_robot = len(self.robot.geom_model.geometryObjects)
        for k, obs in enumerate(obstacles):
            gm.addGeometryObject(pin.GeometryObject(f"obstacle_{k}", 0, obs.placement, obs.geometry()))
        pair_link, pair_obs = [], []
        for gi in range(n_robot):
            for k in range(len(obstacles)):
                gm.addCollisionPair(pin.CollisionPair(gi, n_robot + k))
                pair_link.append(int(self.robot.link_of_geom[gi]))
                pair_obs.append(k)
        self.geom_model = gm
        self.geom_data = pin.GeometryData(gm)
        for req in self.geom_data.distanceRequests:
            # no GJK warm start from the previous query: distances must be a function of q alone, so that the
            # decision worker, the control loop and an offline run compute bit-identical paths (warm-started,
            # the same q after another q differs by up to the GJK tolerance, and the paths drift apart)
            req.gjk_initial_guess = coal.GJKInitialGuess.DefaultGuess
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DeprecationWarning)
                req.enable_cached_gjk_guess = False
        self.pair_link = np.array(pair_link, dtype=int)
        self.pair_obs = np.array(pair_obs, dtype=int)
        self.obstacles = list(obstacles)
        self.n_robot_geoms = n_robot
        per_link = [np.nonzero(self.pair_link == i)[0] for i in range(self.n_links)]
        self._link_pairs = [p.tolist() for p in per_link]
        self._all_paired = all(self._link_pairs)  # every link has obstacle pairs (the usual case)
        # per link (a, b, None) for one or two pairs, compared inline, or (0, 0, pairs) for more, through min();
        # a link without pairs gets (-1, -1, None): index -1 is the +inf that _distances appends to the distances
        self._pair_sel = [(p[0], p[-1], None) if 0 < len(p) <= 2 else (-1, -1, None) if not p else (0, 0, p)
                          for p in self._link_pairs]
        # Python references to the result objects, made once: indexing geom_data.distanceResults builds a new
        # wrapper per element (about 1 us each), and computeDistances writes into these same objects in place.
        self._results = list(self.geom_data.distanceResults)
        # _support[i, k] = 1 if joint k moves link i (link i hangs on joint i+1)
        model = self.robot.model
        self._support = np.zeros((self.n_links, self.robot.n))
        for i in range(self.n_links):
            for j in model.supports[i + 1][1:]:
                self._support[i, model.joints[j].idx_v] = 1.0

    def set_obstacle_poses(self, positions: np.ndarray, rotations: np.ndarray | None = None) -> None:
        """Move the existing obstacles (shapes unchanged), e.g. from a PoseArray.

        Args:
            positions: (k, 3), one per obstacle, in order.
            rotations: (k, 3, 3); None keeps the rotations.
        """
        positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        if len(positions) != len(self.obstacles):
            raise ValueError(f"{len(positions)} poses for {len(self.obstacles)} obstacles")
        for k, obs in enumerate(self.obstacles):
            obs.position = positions[k].copy()
            if rotations is not None:
                obs.rotation = np.asarray(rotations[k], dtype=float)
            self.geom_model.geometryObjects[self.n_robot_geoms + k].placement = obs.placement

    # --- evaluation -----------------------------------------------------------------------------------
    def light_state(self, q: np.ndarray, hstar_bound: float) -> DistanceState:
        """The kinematics of ``evaluate`` at q (the same calls, so J and the tip are bit-identical to its) without
        any distance: for a step that a caller has certified to be at least ``hstar_bound`` from every obstacle
        (``Planner.advance``), where a task-motion step needs only J and the tip.

        Args:
            q: (n,) configuration.
            hstar_bound: a lower bound on H*(q), kept as the state's ``hstar``.

        Returns:
            A state with ``light`` set: d all +inf, nearest link -1, no gradients.
        """
        r = self.robot
        q = np.asarray(q, dtype=float)
        model, data, tip_id = r.model, r.data, r.tip_id
        pin.computeJointJacobians(model, data, q)
        pin.updateFramePlacement(model, data, tip_id)
        J = pin.getFrameJacobian(model, data, tip_id, _LWA)
        if r.task != "pose":
            J = J[:3] if r.task == "position" else J[[0, 1, 5]]
        n = self.n_links
        return DistanceState(q, np.full(n, np.inf), float(hstar_bound), -1, np.inf, None, None, J,
                             data.oMf[tip_id].copy(), _NO_POINTS, _NO_POINTS, light=True)

    def evaluated_hstar(self, q: np.ndarray) -> float:
        """H* at q exactly as ``evaluate`` computes it (the same kinematics and distance calls, the same minimum):
        the value a full state at q would have.

        Args:
            q: (n,) configuration.

        Returns:
            H*; +inf without obstacles.
        """
        if not self.obstacles:
            return np.inf
        d, _ = self._distances(np.asarray(q, dtype=float), with_jacobians=True)
        return float(d[d.argmin()])

    def _distances(self, q: np.ndarray, with_jacobians: bool):
        r = self.robot
        model, data = r.model, r.data
        if with_jacobians:
            pin.computeJointJacobians(model, data, q)  # includes forward kinematics
        else:
            pin.forwardKinematics(model, data, q)
        pin.updateGeometryPlacements(model, data, self.geom_model, self.geom_data)
        pin.computeDistances(self.geom_model, self.geom_data)
        dist = [res.min_distance for res in self._results]
        dist.append(np.inf)  # at index -1: the distance of a link without pairs (its best pair is -1)
        # per link: the nearest of its pairs (plain Python: a handful of floats, cheaper than array indexing), the
        # first of equal minima as min() keeps it (b replaces a only if strictly nearer)
        key = dist.__getitem__
        best = [(b if dist[b] < dist[a] else a) if more is None else min(more, key=key)
                for a, b, more in self._pair_sel]
        return np.array([dist[k] for k in best]), best

    def hstar(self, q: np.ndarray) -> float:
        """H*(q) only (no gradients): for swept checks and audits.

        Args:
            q: (n,) configuration.

        Returns:
            H*, the smallest link-obstacle distance; +inf without obstacles.
        """
        if not self.obstacles:
            return np.inf
        r = self.robot
        pin.forwardKinematics(r.model, r.data, q)
        pin.updateGeometryPlacements(r.model, r.data, self.geom_model, self.geom_data)
        # computeDistances returns the index of the nearest pair
        return float(self._results[pin.computeDistances(self.geom_model, self.geom_data)].min_distance)

    def evaluate(self, q: np.ndarray, gradient: str = "analytic", fd_step: float = 1e-6) -> DistanceState:
        """The state at q: distances, H, H*, their gradients and the task Jacobian.

        Args:
            q: (n,) configuration.
            gradient: 'analytic', 'fd' (forward differences, eq. 6) or 'none' (no gradients: diagnostics only).
            fd_step: the step of 'fd', per joint.

        Returns:
            The state (grad_h and grad_hstar None with gradient 'none').
        """
        q = np.asarray(q, dtype=float)
        if not self.obstacles:
            r, n = self.robot, self.n_links
            J = r.task_jacobian(q)
            tip = r.data.oMf[r.tip_id].copy()
            z = np.zeros(r.n)
            return DistanceState(q, np.full(n, np.inf), np.inf, -1, np.inf, z, z.copy(), J, tip,
                                 np.zeros((n, 3)), np.zeros((n, 3)))
        d, best = self._distances(q, with_jacobians=True)
        return self._evaluate_from(q, d, best, gradient, fd_step)

    def evaluate_unless_clear(self, q: np.ndarray, h_threshold: float, slack: float, gradient: str = "analytic",
                              fd_step: float = 1e-6) -> DistanceState:
        """``evaluate(q)``, except that once the distances show H* - slack >= h_threshold the rest (nearest points,
        gradients) is skipped: a light state whose H* is that bound (``light_state``; its d is the distances).

        Args:
            q: (n,) configuration.
            h_threshold: H_th.
            slack: subtracted from the computed H* for the bound (``strategy.LIGHT_SLACK``).
            gradient: as ``evaluate``.
            fd_step: as ``evaluate``.

        Returns:
            A light state, or the full state exactly as ``evaluate`` gives it.
        """
        q = np.asarray(q, dtype=float)
        if not self.obstacles:
            return self.evaluate(q, gradient, fd_step)
        d, best = self._distances(q, with_jacobians=True)
        hstar = float(d[d.argmin()])
        if hstar - slack < h_threshold:
            return self._evaluate_from(q, d, best, gradient, fd_step)
        J, tip = self._tip_jacobian()
        return DistanceState(q, d, hstar - slack, -1, np.inf, None, None, J, tip, _NO_POINTS, _NO_POINTS, light=True)

    def _tip_jacobian(self) -> tuple[np.ndarray, pin.SE3]:
        """The task Jacobian and the tip pose from the kinematics in ``robot.data`` (after ``_distances``)."""
        r = self.robot
        model, data, tip_id = r.model, r.data, r.tip_id
        pin.updateFramePlacement(model, data, tip_id)
        J = pin.getFrameJacobian(model, data, tip_id, _LWA)
        if r.task != "pose":
            J = J[:3] if r.task == "position" else J[[0, 1, 5]]
        return J, data.oMf[tip_id].copy()

    def _evaluate_from(self, q: np.ndarray, d: np.ndarray, best: list[int], gradient: str,
                       fd_step: float) -> DistanceState:
        """``evaluate`` after its ``_distances`` (the kinematics in ``robot.data`` are q's)."""
        r = self.robot
        n = self.n_links
        J, tip = self._tip_jacobian()
        results = self._results
        if self._all_paired:
            # one flat gather (np.array on a list of 3-vectors is much cheaper than on a list of pairs); the two
            # halves are contiguous views
            res = [results[k] for k in best]
            pts = np.array(list(map(_NEAREST1, res)) + list(map(_NEAREST2, res)))
            p_link, p_obs = pts[:n], pts[n:]
        else:  # a link without obstacle pairs (no geometry): zeros, masked out of the gradient
            zero = np.zeros(3)
            pts = np.array([(results[k].getNearestPoint1(), results[k].getNearestPoint2()) if k >= 0
                            else (zero, zero) for k in best])
            p_link, p_obs = pts[:, 0], pts[:, 1]
        i_star = int(d.argmin())
        hstar = float(d[i_star])
        if self._all_paired:
            beta = self.delta ** (d - hstar)  # eq. (5)
            h = float(beta.dot(d))
        else:  # links without geometry (d = +inf) have beta = 0 and no part in H or its gradient
            if not np.isfinite(hstar):
                z = np.zeros(r.n)
                return DistanceState(q, d, np.inf, -1, np.inf, z, z.copy(), J, tip, p_link, p_obs)
            beta = weights(d, self.delta)
            h = h_of(d, self.delta)
        grad_h = grad_hstar = None
        if gradient == "analytic":
            dd = self._distance_jacobian(d, hstar, best, p_link, p_obs)
            grad_hstar = dd[i_star].copy()
            if self.beta_gradient == "full":
                # d/dq sum beta_i d_i with beta_i = delta^(d_i - d_min): the d_min term lands on row i_star
                coef = beta * (1.0 + self.log_delta * (d if self._all_paired else np.where(beta > 0, d, 0.0)))
                coef[i_star] -= self.log_delta * h
                grad_h = coef.dot(dd)
            else:
                grad_h = beta.dot(dd)
        elif gradient == "fd":
            grad_h, grad_hstar = self.fd_gradients(q, h, hstar, fd_step)
            # fd_gradients ran more kinematics: restore this configuration's data for callers
            self._distances(q, with_jacobians=True)
            pin.updateFramePlacement(r.model, r.data, r.tip_id)
        elif gradient != "none":
            raise ValueError(f"unknown gradient '{gradient}' (analytic, fd, none)")
        return DistanceState(q, d, hstar, i_star, h, grad_h, grad_hstar, J, tip, p_link, p_obs)

    def _distance_jacobian(self, d: np.ndarray, hstar: float, best: list[int], p_link: np.ndarray,
                           p_obs: np.ndarray) -> np.ndarray:
        """dd[i] = d d_i / dq from the nearest points: the link's material point p moves with
        v_o + w x p (world-frame joint Jacobian data.J), and d_i changes by n . that, n the unit vector from the
        obstacle to the link. One matrix product for all links; joints outside a link's support are masked."""
        n = len(d)
        W = np.empty((n, 6))
        nrm = W[:, :3]  # the normals are built in place as W's first three columns
        np.subtract(p_link, p_obs, out=nrm)
        norm = np.sqrt(_einsum("ij,ij->i", nrm, nrm))
        if hstar < 0 or norm[norm.argmin()] < 1e-9:  # (argmin, not min: same NaN rule, a fraction of the cost)
            results = self._results
            for i in np.nonzero((norm < 1e-9) | (d < 0))[0].tolist():
                # touching or penetrating: the nearest points are unreliable, coal's normal (link -> obstacle)
                if best[i] >= 0:
                    nrm[i] = -np.asarray(results[best[i]].normal)
                    norm[i] = 1.0
            norm[norm == 0] = 1.0
        nrm /= norm[:, None]
        # rows [n, p x n]: d_i changes by n . (v_o + w x p) = n . v_o + (p x n) . w
        c = p_link.take(_CROSS_A, 1) * nrm.take(_CROSS_B, 1)  # (take: cheaper than fancy indexing)
        np.subtract(c[:, :3], c[:, 3:], out=W[:, 3:])
        dd = W.dot(self.robot.data.J)
        dd *= self._support if self._all_paired else self._support * (np.array(best) >= 0)[:, None]
        return dd

    def fd_gradients(self, q: np.ndarray, h: float, hstar: float, step: float) -> tuple[np.ndarray, np.ndarray]:
        """Eq. (6): forward differences of H and H* with a constant step per joint.

        Args:
            q: (n,) configuration.
            h: H at q.
            hstar: H* at q.
            step: the difference step, per joint.

        Returns:
            (grad H, grad H*).
        """
        grad_h = np.zeros(self.robot.n)
        grad_hstar = np.zeros(self.robot.n)
        for j in range(self.robot.n):
            qp = q.copy()
            qp[j] += step
            d, _ = self._distances(qp, with_jacobians=False)
            grad_h[j] = (h_of(d, self.delta) - h) / step
            grad_hstar[j] = (d.min() - hstar) / step
        return grad_h, grad_hstar

    # --- swept collision --------------------------------------------------------------------------------
    def swept_collision(self, q0: np.ndarray, q1: np.ndarray, hstar0: float | None = None,
                        tol: float = 1e-6, max_iter: int = 500,
                        margin: float | None = None) -> tuple[bool, float, float]:
        """Is H* <= margin (the field's, unless given) anywhere on the straight joint-space segment q0 -> q1?

        Conservative advancement: any arm point moves at most L = sum_j reach_j |dq_j| over the segment, so from a
        configuration with clearance c above the margin we may advance c / L of it without contact.

        Args:
            q0: (n,) start of the segment.
            q1: (n,) its end.
            hstar0: H* at q0, if the caller has it.
            tol: H* within this of the margin counts as contact.
            max_iter: the most advancement steps; a segment not certified by then counts as contact.
            margin: the clearance to keep (default: the field's collision margin).

        Returns:
            (collision, s, H* at s), s in [0, 1] the first parameter found in contact (1 if none).
        """
        if not self.obstacles:
            return False, 1.0, np.inf
        m = self.margin if margin is None else float(margin)
        dq = np.asarray(q1, dtype=float) - q0
        L = float(self.robot.reach.dot(np.abs(dq)))
        c = self.hstar(q0) if hstar0 is None else hstar0
        s = 0.0
        for _ in range(max_iter):
            if c <= m + tol:
                return True, s, c
            if L * (1.0 - s) < c - m:
                return False, 1.0, c if s == 0.0 else self.hstar(q1)
            s = min(1.0, s + (c - m) / L)
            c = self.hstar(q0 + s * dq)
            if s >= 1.0:
                return (c <= m + tol), 1.0, c
        return True, s, c  # could not certify clearance: treat as contact
