"""Force-closure metrics.

``ferrari_canny``: the L1 epsilon quality Q1 (Ferrari & Canny 1992, the paper's [38]):
the radius of the largest origin-centred ball inside the convex hull of the
primitive contact wrenches.  Each point contact with Coulomb friction ``mu`` is
linearised into a pyramid of ``cone_edges`` forces, each with unit normal
component (``f = -n + mu * t_k``, pressing into the surface); torques are taken
about ``torque_origin`` and divided by ``torque_scale_m``.

Order of work per candidate: an exact strict force-closure gate (rank 6 and a
strictly positive combination giving zero wrench, via NNLS); a cheap
upper bound of Q1 from the support function in fixed directions (rejects most
grasps below the threshold without a hull); then the qhull hull.  The search
(:func:`toolkit.contacts.search.candidate_grasps`) also screens along the nearest
facets of the hulls it found below the threshold (:func:`hull_nearest_facets`) and
rejects a pair without its hull when it finds a direction along which none of its
wrenches reaches the threshold (:func:`weak_directions`).
A grasp not in force closure, or whose hull is degenerate, scores exactly 0.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import Field
from scipy.optimize import nnls
from scipy.spatial import ConvexHull, QhullError

from .families import METRIC
from ..linalg import cross3
from ..catalog import DEFAULT_FRICTION
from ..registry import Strategy, StrategyConfig
from ..tolerances import GATE_RANK_REL, GATE_RESIDUAL_REL
from .types import Quality


def tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit tangents (k,3) orthogonal to each unit normal in ``n`` (k,3), right-handed."""
    a = np.where(np.abs(n[:, :1]) < 0.9, np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]))
    t1 = cross3(n, a)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = cross3(n, t1)
    return t1, t2


def primitive_wrenches(
    points: np.ndarray, normals: np.ndarray, mu: float, cone_edges: int, torque_origin: np.ndarray, torque_scale: float
) -> np.ndarray:
    """(k*cone_edges, 6) wrenches [f, (p - o) x f / L] of the linearised friction cones.

    ``normals`` are outward unit surface normals; the forces press inward."""
    n = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    t1, t2 = tangent_basis(n)
    th = 2.0 * np.pi * np.arange(cone_edges) / cone_edges
    f = -n[:, None, :] + mu * (np.cos(th)[None, :, None] * t1[:, None, :] + np.sin(th)[None, :, None] * t2[:, None, :])
    r = (points - torque_origin)[:, None, :]
    tau = cross3(r, f) / torque_scale
    return np.concatenate([f, tau], axis=2).reshape(-1, 6)


def strict_force_closure(W: np.ndarray) -> bool:
    """True iff the origin is strictly inside conv(W) for wrenches W (m, 6).

    Interior iff the rows span R^6 and some strictly positive weights combine them to
    zero: with lambda = 1 + x, x >= 0, solve min |W^T x + W^T 1| by NNLS."""
    return force_closure_gate(W)[0]


def force_closure_gate(W: np.ndarray) -> tuple[bool, np.ndarray | None]:
    """(:func:`strict_force_closure` of W, a unit direction d along which no wrench of W
    reaches above 0 when the NNLS shows the origin outside, else None).

    The NNLS optimum's residual r = W^T lambda (the combination nearest the origin) meets
    the optimality conditions W r >= 0, so every wrench has w . (-r) <= 0: Q1 of W, and of any
    wrenches whose support along d = -r / |r| is below the threshold, is below it too."""
    if W.shape[0] < 7:
        return False, None
    A = np.ascontiguousarray(W.T)
    b = -A.sum(axis=1)
    x, res = _nnls_solution(A, b, 50 * W.shape[0])
    if res > GATE_RESIDUAL_REL * max(1.0, float(np.linalg.norm(b))):
        if x is None:
            return False, None
        r = A @ x - b
        n = float(np.linalg.norm(r))
        return False, (-r / n if n > 0 else None)
    # rank 6 <=> sigma_min(W) > tol * max(1, sigma_max(W)); the eigenvalues of the 6x6 Gram
    # matrix are the squared singular values (cheaper than an SVD of W)
    ev = np.linalg.eigvalsh(A @ W)
    return bool(ev[0] > (GATE_RANK_REL * max(1.0, float(np.sqrt(max(ev[-1], 0.0))))) ** 2), None


def _nnls_public(A: np.ndarray, b: np.ndarray, maxiter: int) -> tuple[np.ndarray | None, float]:
    try:
        x, rnorm = nnls(A, b, maxiter=maxiter)
        return x, float(rnorm)
    except RuntimeError:
        return None, float(np.inf)


def _nnls_private(A: np.ndarray, b: np.ndarray, maxiter: int) -> tuple[np.ndarray | None, float]:
    x, rnorm, info = _nnls_core(A, b, maxiter)
    return (x, float(rnorm)) if info != 3 else (None, float(np.inf))


def _agrees_with_public_nnls() -> bool:
    """scipy's private solver is used only if this scipy's has the signature and the answers
    it was written for (checked once, on a small problem with an active bound)."""
    A = np.array([[1.0, 2.0, 0.5], [0.3, -1.0, 2.0], [2.0, 0.1, -0.7], [0.4, 0.9, 1.1]])
    b = np.array([1.0, -2.0, 0.5, 0.3])
    try:
        x, r = _nnls_private(A, b, 100)
    except Exception:  # noqa: BLE001 - any change of the private API
        return False
    x0, r0 = _nnls_public(A, b, 100)
    return x is not None and np.allclose(x, x0, atol=1e-9) and abs(r - r0) < 1e-9


try:  # scipy's compiled solver without the public wrapper's argument checks (a fixed cost per call)
    from scipy.optimize._nnls import _nnls as _nnls_core
except ImportError:  # pragma: no cover - other scipy versions
    _nnls_core = None
_nnls_solution = _nnls_private if _nnls_core is not None and _agrees_with_public_nnls() else _nnls_public


def hull_epsilon(W: np.ndarray) -> float:
    """Q1 from a qhull hull of W: min distance from the origin to a facet; 0 if the
    origin is outside or the hull is degenerate.

    qhull runs first with ``Q0`` (no pre-merging: faster, and the same Q1 as the default options
    to rounding); on a precision error it is rerun with scipy's defaults."""
    return hull_nearest_facets(W, 0)[0]


def hull_nearest_facets(W: np.ndarray, k: int) -> tuple[float, np.ndarray, np.ndarray]:
    """(:func:`hull_epsilon` of W, unit normals (<= k, 6) of the hull's k facets nearest the
    origin, nearest first, and their distances from it). Along such a normal d the support
    function of W is that facet's distance: any grasp whose wrenches reach no farther along d
    has a Q1 no larger."""
    equations = _hull_equations(W)
    if equations is None:
        return 0.0, np.zeros((0, W.shape[1])), np.zeros(0)
    # equations: normal . x + offset <= 0 inside, normals unit length
    d = -equations[:, -1]
    value = float(max(d.min(), 0.0))
    if k <= 0:
        return value, np.zeros((0, W.shape[1])), np.zeros(0)
    near = np.argsort(d, kind="stable")[:k]
    return value, equations[near, :-1], d[near]


def weak_directions(
    W: np.ndarray, seeds: np.ndarray, threshold: float, tops: tuple[int, ...] = (16,), k: int = 16
) -> np.ndarray:
    """Up to ``k`` unit directions (m, 6) along which no wrench of W reaches ``threshold``,
    weakest first; empty if none is found.  One is enough to show that Q1(W) is below the
    threshold (Q1 is the least support over all directions).

    For each subset size in ``tops`` and each seed direction, the hull of that many wrenches
    reaching farthest along the seed (16 of 48: far cheaper than the full hull) lends its
    facet normals, and the support of all of W is measured along them.  Seeded with the nearest
    facets of the circumscribed 4-edge bound, this finds such a direction for most grasps whose
    bound passes but whose hull is below the threshold, at a fraction of the hull's cost."""
    reach = [-(W @ u0) for u0 in seeds]
    for top in tops:
        if len(W) <= top:
            continue
        for r in reach:
            eq = _hull_equations(W[np.argpartition(r, top)[:top]])
            if eq is None:
                continue
            support = (W @ eq[:, :-1].T).max(axis=0)
            weak = np.flatnonzero(support < threshold)
            if len(weak):
                return eq[weak[np.argsort(support[weak], kind="stable")[:k]], :-1]
    return np.zeros((0, W.shape[1]))


def _hull_equations(W: np.ndarray) -> np.ndarray | None:
    """Facet equations (f, 7) of conv(W): qhull with ``Q0``, then scipy's default options on a
    precision error; None when the hull is degenerate.

    The first try calls scipy's qhull wrapper without ConvexHull's triangulation, neighbour
    lists and volume (only the equations are used, and they are the same): the hull costs less."""
    try:
        if _Qhull is None:  # pragma: no cover - other scipy versions
            return ConvexHull(W, qhull_options="Q0").equations
        q = _Qhull(b"i", np.array(W, dtype=np.double, order="C"), b"Q0", required_options=None)
        try:
            return q.get_simplex_facet_array()[2]
        finally:
            q.close()
    except (QhullError, ValueError):
        pass
    try:
        return ConvexHull(W).equations
    except (QhullError, ValueError):
        return None


def _qhull_agrees() -> bool:
    """scipy's private qhull wrapper is used only if this scipy's gives ConvexHull's facets
    (checked once, on a 6-D cross-polytope: 64 facets)."""
    pts = np.vstack([np.eye(6), -np.eye(6)])
    try:
        q = _Qhull(b"i", np.array(pts, dtype=np.double, order="C"), b"Q0", required_options=None)
        try:
            eq = q.get_simplex_facet_array()[2]
        finally:
            q.close()
    except Exception:  # noqa: BLE001 - any change of the private API
        return False
    ref = ConvexHull(pts).equations
    return eq.shape == ref.shape and np.allclose(np.sort(eq, axis=0), np.sort(ref, axis=0), atol=1e-9)


try:  # scipy's Cython wrapper of qhull (private; ConvexHull is the fallback)
    from scipy.spatial._qhull import _Qhull
except ImportError:  # pragma: no cover - other scipy versions
    _Qhull = None
if _Qhull is not None and not _qhull_agrees():  # pragma: no cover - other scipy versions
    _Qhull = None


def _sphere_directions(k: int, seed: int = 12345) -> np.ndarray:
    u = np.random.default_rng(seed).normal(size=(k, 6))
    return u / np.linalg.norm(u, axis=1, keepdims=True)


@dataclass(frozen=True)
class WrenchScreen:
    """What the search needs to screen pairs in wrench space (:func:`~toolkit.contacts.search.candidate_grasps`)
    for a metric whose value is Q1 over linearised cones with torques about the object."""

    directions: np.ndarray  # (K, 6) unit directions of the support-function upper bound
    threshold: float
    mu: float
    cone_edges: int
    frame: Callable  # (points (k, 3), object centre (3,), object radius) -> (torque origin (3,), torque scale)
    wrenches: Callable  # (points, normals, origin, scale) -> (k * cone_edges, 6)
    quality: Callable  # (value, force closure, origin, scale) -> Quality


@METRIC.register("ferrari_canny")
class FerrariCanny(Strategy):
    """L1 epsilon quality over linearised friction cones; non-force-closure scores 0."""

    class Config(StrategyConfig):
        name: Literal["ferrari_canny"] = "ferrari_canny"
        mu: float | None = Field(
            None, gt=0.0, description="Coulomb friction the test assumes; None: the object's (0.4 without an object)"
        )
        cone_edges: int = Field(8, ge=3, le=64, description="edges of each linearised friction cone")
        threshold: float = Field(0.03, ge=0.0, description="a grasp is accepted when Q1 >= threshold")
        torque_scale_m: float | None = Field(
            None, gt=0.0, description="torques are divided by this length; None: the object's radius"
        )
        torque_origin: Literal["object", "contacts"] = Field(
            "object", description="torques about the cloud barycenter or the contacts' centroid"
        )
        screen_directions: int = Field(96, ge=0, description="support-function directions of the upper-bound screen")

    def __init__(self, config: Config):
        super().__init__(config)
        self.mu = float(config.mu) if config.mu is not None else DEFAULT_FRICTION
        self.screen_directions = _sphere_directions(config.screen_directions) if config.screen_directions else None

    def wrench_screen(self) -> WrenchScreen | None:
        """Torques about the object and upper-bound directions: the search's vectorised screen applies."""
        if self.config.torque_origin != "object" or self.screen_directions is None:
            return None
        return WrenchScreen(self.screen_directions, self.config.threshold, self.mu, self.config.cone_edges,
                            self.frame, self.wrenches, self.quality)

    def frame(self, points: np.ndarray, object_center: np.ndarray, object_radius: float) -> tuple[np.ndarray, float]:
        c = self.config
        origin = np.asarray(object_center, float) if c.torque_origin == "object" else points.mean(axis=0)
        scale = c.torque_scale_m if c.torque_scale_m is not None else float(object_radius)
        return origin, scale

    def wrenches(self, points, normals, origin, scale) -> np.ndarray:
        return primitive_wrenches(points, normals, self.mu, self.config.cone_edges, origin, scale)

    def quality(self, value: float, fc: bool, origin, scale) -> Quality:
        c = self.config
        return Quality("ferrari_canny", value, fc, self.mu, c.cone_edges, scale, origin, c.threshold)

    def evaluate(
        self, points: np.ndarray, normals: np.ndarray, object_center: np.ndarray, object_radius: float, screen: bool = False
    ) -> Quality:
        """Quality of contacts ``points`` (k,3) with outward ``normals`` (k,3).

        With ``screen=True`` a grasp whose upper bound is below the threshold gets its upper
        bound as value without a hull (it is rejected either way; the search uses this)."""
        origin, scale = self.frame(points, object_center, object_radius)
        nn = np.linalg.norm(normals, axis=1)
        if not (np.all(np.isfinite(points)) and np.all(np.isfinite(normals)) and np.all(nn > 1e-12)):
            return self.quality(0.0, False, origin, scale)  # a contact without a normal cannot push
        W = self.wrenches(points, normals, origin, scale)
        if not strict_force_closure(W):
            return self.quality(0.0, False, origin, scale)
        if screen and self.screen_directions is not None:
            upper = float((self.screen_directions @ W.T).max(axis=1).min())
            if upper < self.config.threshold:
                return self.quality(upper, True, origin, scale)
        return self.quality(hull_epsilon(W), True, origin, scale)


@METRIC.register("holding")
class Holding(FerrariCanny):
    """Force closure and Q1 as ``ferrari_canny`` (the contact search), then, at each IK
    solution, the holding margin: per world axis direction, the largest force at the centre of
    mass, in object weights, that the six fingertips resist on top of the weight inside their
    friction cones with the fingers' rated joint torque (:func:`toolkit.robot.grip.holding_margin`).
    A grasp to be executed must carry ``gravity_threshold`` weights and resist
    ``disturbance_threshold`` weights along every axis.  With the default ``ferrari_canny``
    metric the margin is reported and required the same way, with these defaults."""

    class Config(FerrariCanny.Config):
        name: Literal["holding"] = "holding"  # type: ignore[assignment]
        gravity_threshold: float = Field(1.0, ge=0.0, description="weights the fingertips must carry with no disturbance")
        disturbance_threshold: float = Field(
            0.5, ge=0.0, description="force (in object weights) resisted along each axis direction on top of the weight"
        )
        min_normal_n: float = Field(1.0, ge=0.0, description="every fingertip presses at least this along its normal")
        torque_limit_nm: float | None = Field(
            None, gt=0.0, description="most torque of a finger joint; None: the controller's finger_torque_nm"
        )

    def quality(self, value: float, fc: bool, origin, scale) -> Quality:
        c = self.config
        return Quality("holding", value, fc, self.mu, c.cone_edges, scale, origin, c.threshold)


def holding_requirement(metric) -> "HoldingRequirement":
    """The holding thresholds of ``metric`` (a built metric strategy): its own for ``holding``,
    the defaults of ``holding`` for any other."""
    c = metric.config if isinstance(metric, Holding) else Holding.Config()
    return HoldingRequirement(c.gravity_threshold, c.disturbance_threshold, c.min_normal_n, c.torque_limit_nm)


@dataclass(frozen=True)
class HoldingRequirement:
    gravity_threshold: float
    disturbance_threshold: float
    min_normal_n: float
    torque_limit_nm: float | None
