"""Objects nobody tuned for: a seeded set of bulky shapes the toolkit makes itself.

``generated_set(n, seed)`` draws ``n`` shapes in turn from six kinds, each with random
proportions: superquadrics (from nearly a box to a spiky star, through ellipsoids),
boxes with sharp edges, prisms over star-shaped polygons (sharp vertical edges), tori lying or
standing, capsules lying along a horizontal axis, and lumpy blobs (a sphere with a few low
frequencies of radial bumps).  Each is watertight, in metres, z up, turned about z by up to
45 degrees, and scaled so that its extent along the arm-base line (x) is 0.25-0.7 m: bulky
enough to need two hands, small enough for the robot to reach around; one flatter than 12 cm
is stretched to that height.

The set is a benchmark (``toolkit bench e2e --generated N``): report on one seed and develop on
others, so that nothing is tuned on the figures reported.  The same ``(n, seed)`` gives the
same shapes on every machine.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

KINDS = ("superquadric", "box", "prism", "torus", "capsule", "blob")
MIN_EXTENT_M, MAX_EXTENT_M = 0.25, 0.7  # along x after the turn; no extent above the max
MIN_HEIGHT_M = 0.12  # a flatter shape is stretched up to this: fingertips need room above the table
MAX_TURN_RAD = np.pi / 4


@dataclass(frozen=True)
class GeneratedShape:
    name: str  # e.g. "gen0-07-prism": set seed, index, kind
    kind: str
    mesh: object = field(repr=False)  # trimesh.Trimesh, bounding-box centre at the origin
    params: dict = field(default_factory=dict)


NAME_RE = re.compile(r"^gen(\d+)-(\d+)-([a-z]+)$")


def generated_set(n: int = 30, seed: int = 0) -> list[GeneratedShape]:
    """``n`` shapes, the kinds in turn (``KINDS``), each from its own stream of ``seed``."""
    if n < 1:
        raise ValueError(f"generated_set: n must be at least 1, got {n}")
    return [generated_shape(seed, k) for k in range(n)]


def generated_shape(seed: int, k: int) -> GeneratedShape:
    """Shape ``k`` of the set of ``seed`` (the same whatever the set's size)."""
    stream = np.random.SeedSequence(int(seed)).spawn(k + 1)[k]
    return _shape(k, KINDS[k % len(KINDS)], np.random.default_rng(stream), seed)


def parse_name(name: str) -> tuple[int, int] | None:
    """``(seed, k)`` of a generated shape's name (``gen0-07-box``), None when it is not one (the
    kind must be shape k's)."""
    m = NAME_RE.match(name)
    if m is None:
        return None
    seed, k, kind = int(m.group(1)), int(m.group(2)), m.group(3)
    return (seed, k) if kind == KINDS[k % len(KINDS)] else None


def write_set(shapes: list[GeneratedShape], folder: str | Path) -> list[Path]:
    """Each shape as ``<folder>/<name>.obj`` (for ``toolkit grasp FILE``); returns the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for s in shapes:
        p = folder / f"{s.name}.obj"
        s.mesh.export(p)
        out.append(p)
    return out


def _shape(k: int, kind: str, rng: np.random.Generator, seed: int) -> GeneratedShape:
    import trimesh

    mesh, params = _MAKERS[kind](rng)
    turn = float(rng.uniform(-MAX_TURN_RAD, MAX_TURN_RAD))
    mesh.apply_transform(trimesh.transformations.rotation_matrix(turn, [0, 0, 1]))
    ext = mesh.bounds[1] - mesh.bounds[0]
    target = float(rng.uniform(MIN_EXTENT_M, MAX_EXTENT_M))
    scale = min(target / ext[0], MAX_EXTENT_M / ext.max())
    mesh.apply_scale(scale)
    height = mesh.bounds[1, 2] - mesh.bounds[0, 2]
    if height < MIN_HEIGHT_M:
        mesh.apply_transform(np.diag([1.0, 1.0, MIN_HEIGHT_M / height, 1.0]))
        params["stretched_z"] = round(float(MIN_HEIGHT_M / height), 3)
    mesh.apply_translation(-mesh.bounds.mean(axis=0))
    params = {**params, "turn_rad": round(turn, 4), "scale": round(float(scale), 4)}
    if not mesh.is_watertight:  # every maker builds closed surfaces; a failure here is a bug
        raise RuntimeError(f"generated shape {k} ({kind}) is not watertight")
    return GeneratedShape(f"gen{seed}-{k:02d}-{kind}", kind, mesh, params)


def _sphere():
    import trimesh

    return trimesh.creation.icosphere(subdivisions=4)


def _superquadric(rng):
    """|x/a|^(2/e2) + |y/b|^(2/e2))^(e2/e1) + |z/c|^(2/e1) = 1, through the sphere's angles."""
    import trimesh

    e1, e2 = rng.uniform(0.25, 1.6, size=2)
    abc = rng.uniform(0.5, 1.0, size=3)
    s = _sphere()
    v = np.asarray(s.vertices)
    eta = np.arcsin(np.clip(v[:, 2], -1, 1))
    omega = np.arctan2(v[:, 1], v[:, 0])

    def f(w, e):
        return np.sign(w) * np.abs(w) ** e

    ce, se = np.cos(eta), np.sin(eta)
    pts = np.c_[abc[0] * f(ce, e1) * f(np.cos(omega), e2), abc[1] * f(ce, e1) * f(np.sin(omega), e2), abc[2] * f(se, e1)]
    m = trimesh.Trimesh(pts, s.faces, process=True)
    return m, {"e1": round(float(e1), 3), "e2": round(float(e2), 3), "axes": [round(float(x), 3) for x in abc]}


def _box(rng):
    import trimesh

    ext = rng.uniform(0.3, 1.0, size=3)
    return trimesh.creation.box(ext), {"extents": [round(float(x), 3) for x in ext]}


def _prism(rng):
    """A star-shaped polygon of 3-8 corners, extruded along z (or lying along y)."""
    import trimesh

    n = int(rng.integers(3, 9))
    ang = np.sort(rng.uniform(0, 2 * np.pi, size=n)) if n > 4 else np.linspace(0, 2 * np.pi, n, endpoint=False)
    ang = ang + rng.uniform(0, 2 * np.pi)
    r = rng.uniform(0.6, 1.0, size=n)
    poly = np.c_[r * np.cos(ang), r * np.sin(ang)]
    h = float(rng.uniform(0.4, 1.6))
    bottom = np.c_[poly, np.zeros(n)]
    top = np.c_[poly, np.full(n, h)]
    verts = np.vstack([bottom, top, [[0.0, 0.0, 0.0], [0.0, 0.0, h]]])
    cb, ct = 2 * n, 2 * n + 1
    faces = []
    for i in range(n):
        j = (i + 1) % n
        faces += [[i, j, n + j], [i, n + j, n + i], [cb, j, i], [ct, n + i, n + j]]
    m = trimesh.Trimesh(verts, np.array(faces), process=True)
    trimesh.repair.fix_normals(m)
    lying = bool(rng.random() < 0.5)
    if lying:
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))
    return m, {"corners": n, "height": round(h, 3), "lying": lying}


def _torus(rng):
    import trimesh

    minor = float(rng.uniform(0.12, 0.4))
    m = trimesh.creation.torus(major_radius=1.0, minor_radius=minor, major_sections=48, minor_sections=24)
    standing = bool(rng.random() < 0.4)
    if standing:  # on its rim, the hole facing the robot
        m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    return m, {"minor_over_major": round(minor, 3), "standing": standing}


def _capsule(rng):
    import trimesh

    radius = float(rng.uniform(0.15, 0.35))
    m = trimesh.creation.capsule(height=1.0, radius=radius, count=[24, 24])
    m.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))  # lying along x
    return m, {"radius_over_length": round(radius, 3)}


def _blob(rng):
    """A sphere whose radius varies with a few random low-frequency waves, then stretched."""
    import trimesh

    s = _sphere()
    v = np.asarray(s.vertices)
    r = np.ones(len(v))
    for _ in range(int(rng.integers(3, 7))):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        r += rng.uniform(0.05, 0.2) * np.cos(rng.uniform(1.0, 3.5) * (v @ d) * np.pi + rng.uniform(0, 2 * np.pi))
    stretch = rng.uniform(0.55, 1.0, size=3)
    m = trimesh.Trimesh(v * np.maximum(r, 0.3)[:, None] * stretch, s.faces, process=True)
    return m, {"stretch": [round(float(x), 3) for x in stretch]}


_MAKERS = {"superquadric": _superquadric, "box": _box, "prism": _prism, "torus": _torus, "capsule": _capsule, "blob": _blob}
