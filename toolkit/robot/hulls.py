"""The robot's collision shapes as PyBullet builds them, in coal, for certifying self pairs clear.

PyBullet's self-collision query (``getClosestPoints`` on two links) needs the joint values
written into the simulator first, and a write costs about 50 us whatever it changes (PyBullet
updates the whole multibody), more than the query.  Many link pairs sit 1-2 cm apart by design
(a UR5's base and upper arm, its forearm and wrist 2), closer than any bounding capsule can
tell, so every state check paid that write.  Here each collision link's shapes are rebuilt in
coal, posed by the world's own forward kinematics, and a pair whose exact distance keeps its
threshold is clear without PyBullet.  What this cannot certify still goes to PyBullet, so the
answer is PyBullet's.

The shapes are those PyBullet reports (``getCollisionShapeData``): a mesh is the convex hull
of its vertices, an ``.obj`` with several objects (a V-HACD decomposition) one hull per
object; boxes, spheres and cylinders as they are.  PyBullet's hulls carry a collision margin
(:data:`~toolkit.tolerances.PYBULLET_HULL_MARGIN_M`) that reaches beyond the vertices' hull,
so the lower bound of a pair's PyBullet distance is coal's less that margin per hull in the
pair (``tests/test_world.py`` checks the bound on random configurations).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from ..errors import InputError
from ..tolerances import PYBULLET_HULL_MARGIN_M


def _obj_parts(path: Path) -> list[np.ndarray]:
    """Vertex arrays of an ``.obj``'s objects (``o`` lines), or of the whole file when it has
    none: PyBullet builds one convex hull per object."""
    parts: list[list[list[float]]] = []
    loose: list[list[float]] = []
    cur = loose
    with open(path) as f:
        for line in f:
            if line.startswith("o "):
                cur = []
                parts.append(cur)
            elif line.startswith("v "):
                cur.append([float(x) for x in line.split()[1:4]])
    if loose:
        parts.insert(0, loose)
    return [np.array(v) for v in parts if v]


def _hull(vertices: np.ndarray):
    import coal

    pts = coal.StdVec_Vec3s()
    pts.extend(list(np.asarray(vertices, dtype=float)))
    return coal.Convex.convexHull(pts, False, "")


def bounding_capsule(points: np.ndarray) -> tuple[np.ndarray, float]:
    """(ends (2, 3), radius): a segment along the points' principal axis, spanning their
    projections, and the largest distance of a point from it; the capsule contains the points
    and so their convex hull."""
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    u = vt[0]
    t = (points - c) @ u
    ends = np.stack([c + t.min() * u, c + t.max() * u])
    return ends, float(np.linalg.norm(points - (c + t[:, None] * u), axis=1).max())


def _circumscribed_ring(r: float, n: int = 32) -> np.ndarray:
    """(n, 2) vertices of a regular n-gon whose convex hull contains the circle of radius r."""
    a = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return (r / np.cos(np.pi / n)) * np.c_[np.cos(a), np.sin(a)]


def _circumscribed_sphere_points(r: float) -> np.ndarray:
    """Points whose convex hull contains the ball of radius r (rings of circumscribed polygons
    at the latitudes of a circumscribed polyhedron)."""
    n = 8
    lat = np.linspace(-np.pi / 2, np.pi / 2, n + 1)
    rr = r / np.cos(np.pi / (2 * n)) / np.cos(np.pi / 32)
    pts = [np.c_[_circumscribed_ring(rr * np.cos(b)), np.full(32, rr * np.sin(b))] for b in lat]
    return np.vstack(pts)


@dataclass(frozen=True)
class LinkShape:
    """One collision shape of a link as PyBullet builds it."""

    geometry: object | None  # the coal geometry; None: it has none here (a capsule)
    R: np.ndarray  # (3, 3) its orientation in the link's centre-of-mass frame
    t: np.ndarray  # (3,) its position there
    hull: bool  # a convex hull of mesh vertices (PyBullet gives those a margin)
    points: np.ndarray  # (n, 3) centre-of-mass frame: points whose convex hull holds the shape
    source: int  # which of the link's PyBullet shapes it is (a V-HACD mesh is several hulls)


def link_shapes(body: int, link: int, k: dict, name: str) -> list[LinkShape]:
    """The collision shapes of link ``link`` (``name``) as PyBullet reports them
    (``getCollisionShapeData``): a mesh is the convex hull of its vertices, an ``.obj`` one hull
    per object; boxes, spheres, cylinders and capsules as they are."""
    import coal
    import trimesh

    out = []
    for src, sh in enumerate(p.getCollisionShapeData(body, link, **k)):
        gtype, dims, fname, lpos, lorn = sh[2], sh[3], sh[4].decode(), sh[5], sh[6]
        R, t = np.array(p.getMatrixFromQuaternion(lorn)).reshape(3, 3), np.array(lpos, dtype=float)
        if gtype == p.GEOM_MESH:
            path = Path(fname)
            parts = _obj_parts(path) if path.suffix.lower() == ".obj" else [np.asarray(trimesh.load(path, force="mesh").vertices)]
            shapes = [(_hull(v * np.asarray(dims)), True, v * np.asarray(dims)) for v in parts]
        elif gtype == p.GEOM_BOX:
            h = np.asarray(dims, dtype=float) / 2
            shapes = [(coal.Box(*map(float, dims)), False, np.array(list(itertools.product(*[(-a, a) for a in h]))))]
        elif gtype == p.GEOM_SPHERE:
            shapes = [(coal.Sphere(float(dims[0])), False, _circumscribed_sphere_points(dims[0]))]
        elif gtype in (p.GEOM_CYLINDER, p.GEOM_CAPSULE):
            length, r = float(dims[0]), float(dims[1])
            ring = _circumscribed_ring(r)
            v = np.vstack([np.c_[ring, np.full(len(ring), z)] for z in (-length / 2, length / 2)])
            if gtype == p.GEOM_CAPSULE:
                v = np.vstack([v + (0.0, 0.0, z) for z in (-r, r)] + [v])  # end caps inside
                shapes = [(None, False, v)]
            else:
                shapes = [(coal.Cylinder(r, length), False, v)]
        else:
            raise InputError(f"link {name}: unsupported collision geometry {gtype}")
        out += [LinkShape(g, R, t, hull, v @ R.T + t, src) for g, hull, v in shapes]
    return out


class LinkHulls:
    """Exact shapes of the collision links (:func:`link_shapes` of each, in the order of the
    world's collision-link table); each shape also has a bounding capsule, tested (compiled)
    before coal's distance."""

    def __init__(self, per_link: list[list[LinkShape]]):
        import coal

        from ..kernels import near_shape_pairs, posed_frames

        self._coal = coal
        self._posed_frames, self._near_shape_pairs = posed_frames, near_shape_pairs
        self.modelled = np.array([all(sh.geometry is not None for sh in shapes) for shapes in per_link])
        geoms, link_of, rot, pos, hulls, ends, radii = [], [], [], [], [], [], []
        first = np.zeros(len(per_link) + 1, dtype=np.int64)
        for n, shapes in enumerate(per_link):
            for sh in shapes if self.modelled[n] else ():
                geoms.append(sh.geometry)
                link_of.append(n)
                rot.append(sh.R)
                pos.append(sh.t)
                hulls.append(sh.hull)
                e, r = bounding_capsule(sh.points)
                ends.append(e)
                radii.append(r)
            first[n + 1] = len(geoms)
        self._geoms = geoms
        self._first = first
        self._link_of = np.array(link_of, dtype=np.int64)
        self._rot = np.array(rot).reshape(-1, 3, 3)
        self._pos = np.array(pos).reshape(-1, 3)
        self._slack = np.array(hulls, dtype=float) * PYBULLET_HULL_MARGIN_M
        self._ends = np.array(ends).reshape(-1, 2, 3)
        self._radii = np.array(radii, dtype=float)
        self._tf = [coal.Transform3s() for _ in geoms]  # each shape's world pose, set per query
        self._box = None
        self._req = coal.DistanceRequest()
        self._res = coal.DistanceResult()

    def _pose(self, states: np.ndarray, shapes: np.ndarray) -> None:
        """Set the coal transforms of ``shapes`` to their world poses (from their links' states)."""
        R, t = self._posed_frames(states, self._link_of, self._rot, self._pos, shapes)
        for j, s in enumerate(shapes.tolist()):
            tf = self._tf[s]
            tf.setRotation(R[j])
            tf.setTranslation(t[j])

    def _distance(self, s: int, tf, other, other_tf) -> float:
        """coal's distance from shape ``s`` at ``tf`` to a posed geometry, less the shape's hull
        margin."""
        self._res.clear()
        return self._coal.distance(self._geoms[s], tf, other, other_tf, self._req, self._res) - self._slack[s]

    def clear(self, states: np.ndarray, pa: np.ndarray, pb: np.ndarray, limit: np.ndarray) -> np.ndarray:
        """(k,) bool for link pairs ``pa[k]``, ``pb[k]`` (positions in the link table) posed by
        ``states`` (m, 7: centre-of-mass position, quaternion x, y, z, w): True where
        PyBullet's distance between them is certainly at least ``limit[k]``."""
        out = self.modelled[pa] & self.modelled[pb]
        owner, sa, sb = self._near_shape_pairs(states, self._link_of, self._first, self._ends, self._radii, self._slack,
                                         pa, pb, np.asarray(limit, dtype=float))
        if len(owner):
            self._pose(states, np.unique(np.concatenate([sa, sb])))
        tf, geoms = self._tf, self._geoms
        for k, x, y in zip(owner.tolist(), sa.tolist(), sb.tolist()):
            if out[k] and self._distance(x, tf[x], geoms[y], tf[y]) - self._slack[y] < limit[k]:
                out[k] = False
        return out

    def clear_of_box(self, states: np.ndarray, rows: np.ndarray, centre: np.ndarray, half: np.ndarray, limit: float) -> bool:
        """True when PyBullet's distance from every link ``rows`` (positions in the link table)
        to a world-aligned box (``centre``, half extents ``half``) is certainly at least
        ``limit``: PyBullet's box keeps its margin inside its extents, so only the links'
        hulls count."""
        from ..kernels import capsules_box_gap

        coal = self._coal
        key = (tuple(centre), tuple(half))
        if self._box is None or self._box[0] != key:
            self._box = (key, coal.Box(*(2.0 * np.asarray(half, dtype=float))),
                         coal.Transform3s(np.eye(3), np.asarray(centre, dtype=float)))
        _, box, tb = self._box
        if not np.all(self.modelled[rows]):
            return False
        shapes = np.concatenate([np.arange(self._first[n], self._first[n + 1]) for n in rows.tolist()])
        gap = capsules_box_gap(states[self._link_of[shapes]], self._ends[shapes], self._radii[shapes], centre, half)
        near = shapes[gap - self._slack[shapes] < limit]
        if len(near):
            self._pose(states, near)
        for s in near.tolist():
            if self._distance(s, self._tf[s], box, tb) < limit:
                return False
        return True


__all__ = ["LinkHulls", "LinkShape", "bounding_capsule", "link_shapes"]
