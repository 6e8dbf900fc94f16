"""Clearance terms for collision-aware IK: the object's signed distance on a grid and the
hand and wrist links as spheres.

Without them the solvers find fingertip solutions that put the palm or a proximal phalanx
inside the object, which the IK stage's PyBullet check can only reject: most triplets would
fail that way.  With these terms the solvers push those links out while they put the
fingertips on the contacts: one residual row per sphere that comes closer than its
clearance to the object (the distal phalanges, which touch, are exempt) or to the table.

The spheres approximate the URDF collision boxes and meshes (a line of spheres along each
box's longest side, a grid over the palm's face); the grid distance is accurate to about
half its pitch.  Neither is the final check: every answer is still verified by PyBullet
on the exact geometry, with its own margin.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..mesh import SignedDistance
from ..tolerances import DISTAL_SINK_M
from .description import SIDES

HAND_LINKS = ("hand_support", "palm_link") + tuple(f"link_{k}.0" for k in range(16)) + tuple(f"link_{k}.0_tip" for k in (3, 7, 11, 15))
WRIST_LINKS = ("wrist_1_link", "wrist_2_link", "wrist_3_link")
RIGID_LINKS = ("palm_link", "hand_support", "wrist_3_link")  # fixed to the palm
EDGE_STEP_M = 0.01  # spacing of the edge points of a box


# --------------------------------------------------------------------------- link spheres
@dataclass(frozen=True)
class LinkSpheres:
    """Spheres fixed to links: ``links[k]`` names the link of sphere k, ``centres`` (m, 3)
    in that link's frame, ``radii`` (m,)."""

    links: tuple[str, ...]
    centres: np.ndarray
    radii: np.ndarray


def _box_spheres(size: np.ndarray, origin_xyz: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Spheres covering a box: radius half its thinnest side, centres on the mid-plane of the
    thinnest side, spaced by the radius over the other two (a line for a finger phalanx,
    a grid for the palm); plus points of radius 0 along the twelve edges, at most
    EDGE_STEP_M apart, which the inscribed spheres leave uncovered by up to 4 mm."""
    size = np.asarray(size, float)
    thin = int(np.argmin(size))
    r = size[thin] / 2
    others = [k for k in range(3) if k != thin]
    axes = []
    for k in others:
        half = max(size[k] / 2 - r, 0.0)
        n = max(1, int(np.ceil(2 * half / r)) + 1)
        axes.append(np.linspace(-half, half, n))
    a, b = np.meshgrid(*axes, indexing="ij")
    local = np.zeros((a.size, 3))
    local[:, others[0]], local[:, others[1]] = a.ravel(), b.ravel()
    edges = []
    h = size / 2
    for k in range(3):  # edges parallel to axis k
        n = max(2, int(np.ceil(size[k] / EDGE_STEP_M)) + 1)
        t = np.linspace(-h[k], h[k], n)
        j, l = [m for m in range(3) if m != k]
        for sj in (-1, 1):
            for sl in (-1, 1):
                e = np.zeros((n, 3))
                e[:, k], e[:, j], e[:, l] = t, sj * h[j], sl * h[l]
                edges.append(e)
    local = np.vstack([local] + edges)
    radii = np.concatenate([np.full(a.size, r), np.zeros(len(local) - a.size)])
    return local @ R.T + origin_xyz, radii


def _rpy(rpy) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler("xyz", rpy).as_matrix()


@lru_cache(maxsize=4)
def link_spheres(urdf: str, side: str) -> LinkSpheres:
    """Spheres of one side's hand and wrist links from the URDF's collision geometry."""
    import trimesh

    from .urdf import resolved_urdf

    root = ET.parse(resolved_urdf(urdf)).getroot()
    wanted = {f"{side}_{n}" for n in HAND_LINKS + WRIST_LINKS}
    names, cs, rs = [], [], []
    for link in root.findall("link"):
        name = link.get("name")
        if name not in wanted:
            continue
        for col in link.findall("collision"):
            geo = col.find("geometry")[0]
            o = col.find("origin")
            xyz = np.array([float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()])
            R = _rpy([float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()])
            if geo.tag == "box":
                c, r = _box_spheres(np.array([float(v) for v in geo.get("size").split()]), xyz, R)
            elif geo.tag == "sphere":
                c, r = xyz[None], np.array([float(geo.get("radius"))])
            elif geo.tag == "cylinder":
                rad, length = float(geo.get("radius")), float(geo.get("length"))
                zs = np.linspace(-max(length / 2 - rad, 0), max(length / 2 - rad, 0), max(1, int(np.ceil(length / rad))))
                c = (np.c_[np.zeros_like(zs), np.zeros_like(zs), zs]) @ R.T + xyz
                r = np.full(len(zs), rad)
            elif geo.tag == "mesh":
                m = trimesh.load(Path(geo.get("filename")), force="mesh")
                scale = np.array([float(v) for v in geo.get("scale", "1 1 1").split()])
                v = np.asarray(m.vertices) * scale
                box_lo, box_hi = v.min(axis=0), v.max(axis=0)
                c, r = _box_spheres(box_hi - box_lo, R @ ((box_lo + box_hi) / 2) + xyz, R)
            else:
                continue
            names += [name] * len(c)
            cs.append(c)
            rs.append(r)
    if not names:
        raise ValueError(f"{urdf}: no collision geometry for the {side} hand")
    return LinkSpheres(tuple(names), np.vstack(cs), np.concatenate(rs))


@dataclass
class Clearance:
    """The clearance residual of one side: rows ``w * (r_k + clearance - distance_k)`` for
    the spheres closer than their clearance to the object (touching links exempt) or to the
    table top, with their Jacobians over the side's joints."""

    kin: object  # Kinematics
    side: str
    sdf: SignedDistance | None
    table_z: float | None
    touch_links: frozenset[str]
    clearance_m: float = 0.004
    weight: float = 1.0

    def __post_init__(self):
        sp = link_spheres(self.kin.urdf, self.side)
        m = self.kin.model
        names = sorted(set(sp.links))
        self.frame_ids = [int(m.getFrameId(n)) for n in names]
        bad = [n for n, f in zip(names, self.frame_ids) if f >= m.nframes]
        if bad:
            raise ValueError(f"{self.kin.urdf}: no frames {bad}")
        pos = {n: i for i, n in enumerate(names)}
        self.sphere_link = np.array([pos[n] for n in sp.links], dtype=np.int64)
        self.centres = sp.centres
        self.radii = sp.radii
        # the fingertip spheres touch the object; the distal phalanges may sink in a little
        # (the PyBullet check allows 5 mm); every other link keeps the clearance
        self.object_ok = np.array([not n.endswith("_tip") for n in sp.links], dtype=bool)
        self.object_need = sp.radii + np.where(
            [n in self.touch_links for n in sp.links], -DISTAL_SINK_M, self.clearance_m
        )
        self.link_names = names
        # spheres of the links fixed to the palm, in the palm frame (for scoring palm poses)
        q = self.kin.clip(np.zeros(self.kin.nq))
        self.kin.update(q)
        Pp, Rp = self.kin.frame_pose(self.kin.palm_frames[self.side])
        rigid = [f"{self.side}_{n}" for n in RIGID_LINKS]
        rows, cs = [], []
        for li, n in enumerate(names):
            if n in rigid:
                p, R = self.kin.frame_pose(self.frame_ids[li])
                k = np.flatnonzero(self.sphere_link == li)
                rows.append(k)
                cs.append((self.centres[k] @ R.T + p - Pp) @ Rp)
        k = np.concatenate(rows)
        self._rigid_rows, self._rigid_centres = k, np.vstack(cs)
        # a bounding sphere per link (centre of its spheres' box, radius to the farthest one)
        self._bound_c = np.empty((len(names), 3))
        self._bound_r = np.empty(len(names))
        for li in range(len(names)):
            k = np.flatnonzero(self.sphere_link == li)
            c = 0.5 * (self.centres[k].min(axis=0) + self.centres[k].max(axis=0))
            self._bound_c[li] = c
            self._bound_r[li] = float((np.linalg.norm(self.centres[k] - c, axis=1) + self.radii[k]).max())
        self._kernel_tables()

    def rigid_penetration_batch(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        """:meth:`rigid_penetration` for m palm poses (rotations (m, 3, 3), positions (m, 3))."""
        from ..kernels import deepest_violation

        if not len(self._rigid_rows):
            return np.zeros(len(R))
        return deepest_violation(np.ascontiguousarray(R, dtype=float), np.ascontiguousarray(t, dtype=float),
                                 self._kernel_rigid, self._kernel_grid, self._kernel_params)

    def rigid_penetration(self, T_palm: np.ndarray) -> float:
        """Deepest violation of the palm, hand support and wrist spheres with the palm at
        ``T_palm`` (4, 4) (the fingers do not matter for these links)."""
        C = self._rigid_centres @ T_palm[:3, :3].T + T_palm[:3, 3]
        pen, _ = self.penetration(C, self._rigid_rows)
        return float(pen.max()) if len(pen) else 0.0

    def link_poses(self) -> np.ndarray:
        """(l, 4, 4) poses of the sphere links at the kinematics' current state."""
        oMf = self.kin.data.oMf
        return np.array([oMf[f].homogeneous for f in self.frame_ids])

    def penetration(self, C: np.ndarray, rows: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Per sphere (m,): how far inside its clearance it is (>= 0), and the gradient of the
        distance (m, 3), which points out; object and table, whichever is worse.  ``rows``:
        which spheres the centres ``C`` are (default: all, in order)."""
        rows = np.arange(len(self.radii)) if rows is None else rows
        pen = np.zeros(len(C))
        dirs = np.zeros((len(C), 3))
        if self.sdf is not None:
            k = np.flatnonzero(self.object_ok[rows])
            d, g = self.sdf.query(C[k])
            pen[k] = np.maximum(self.object_need[rows][k] - d, 0.0)
            dirs[k] = g  # the interpolant's own gradient, so the Jacobian is its exact derivative
        if self.table_z is not None:
            pt = np.maximum(self.radii[rows] + self.clearance_m - (C[:, 2] - self.table_z), 0.0)
            w = pt > pen
            pen[w] = pt[w]
            dirs[w] = (0.0, 0.0, 1.0)
        return pen, dirs

    def violations(self, M: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The spheres in violation with the links at ``M`` (:meth:`link_poses`): (indices,
        penetration (> 0), its derivative by the link's twist (m, 6)), by the compiled kernel; links whose
        bounding sphere keeps its clearance are skipped (none of their spheres can be in violation)."""
        from ..kernels import clearance_rows

        return clearance_rows(M, self._kernel_spheres, self._kernel_bounds, self._kernel_grid, self._kernel_params)

    def _kernel_tables(self) -> None:
        """The sphere table, link bounds and parameters :func:`~toolkit.kernels.clearance_rows` reads."""
        sdf = self.sdf
        self._kernel_spheres = np.ascontiguousarray(np.column_stack(
            [self.centres, self.radii, self.object_need, self.object_ok.astype(float), self.sphere_link.astype(float)]))
        self._kernel_bounds = np.ascontiguousarray(np.column_stack([self._bound_c, self._bound_r]))
        rigid = self._kernel_spheres[self._rigid_rows].copy()  # the palm-fixed spheres, centres in the palm frame
        rigid[:, :3] = self._rigid_centres
        self._kernel_rigid = np.ascontiguousarray(rigid)
        self._kernel_grid = sdf.values if sdf is not None else np.zeros((2, 2, 2))
        self._kernel_params = np.array([
            self.clearance_m, float(sdf is not None), self.table_z if self.table_z is not None else 0.0,
            float(self.table_z is not None), *(sdf.lo if sdf is not None else np.zeros(3)), sdf.pitch if sdf is not None else 1.0,
        ], dtype=float)

    def residual(self, dofs: np.ndarray, jac: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
        """Rows of the spheres in violation (after ``kin.update(q, jacobians=jac)``)."""
        rows, pen, A = self.violations(self.link_poses())
        r = self.weight * pen if self.weight != 1.0 else pen
        if not jac:
            return r, None
        n = len(rows)
        J = np.empty((n, len(dofs)))
        if n:
            # a row's Jacobian: its twist derivative times its link's; a link's spheres are
            # consecutive (link_spheres), so are its rows
            La = self.sphere_link[rows]
            cuts = np.flatnonzero(La[1:] != La[:-1]) + 1
            starts, ends = np.r_[0, cuts].tolist(), np.r_[cuts, n].tolist()
            for a, b in zip(starts, ends):
                J[a:b] = A[a:b] @ self.kin.frame_jacobian(self.frame_ids[La[a]])[:, dofs]
            if self.weight != 1.0:
                J *= self.weight
        return r, J


__all__ = ["Clearance", "LinkSpheres", "link_spheres"]
