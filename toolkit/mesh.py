"""Mesh utilities with no simulator: content hashes, the convex decomposition cache, the
interior occupancy of a closed mesh and its signed distance on a grid.

Meshes are ``trimesh.Trimesh`` in world coordinates, metres.  The grids are what the
collision queries (:mod:`toolkit.robot.world`) and the IK's clearance terms
(:mod:`toolkit.robot.clearance`) read.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy import ndimage

from .tolerances import SDF_ERROR_PITCHES

GRID_PITCH_M = 0.004  # occupancy grid of the object's interior (collision queries)
SDF_PITCH_M = 0.005  # grid pitch of the object's signed distance
SDF_PAD_M = 0.06  # the signed-distance grid reaches this far outside the object's bounds


def mesh_hash(mesh) -> str:
    """Content hash of a trimesh (vertices and faces)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(mesh.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(mesh.faces, dtype=np.int64).tobytes())
    return h.hexdigest()[:20]


_DECOMP_MEMO: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}


def convex_decomposition(mesh, **vhacd_args) -> list[tuple[np.ndarray, np.ndarray]]:
    """Approximate convex decomposition of ``mesh`` as [(vertices (k,3), faces (f,3))], through
    trimesh/vhacdx (slow: seconds); cached per mesh hash in memory and on disk
    (:mod:`toolkit.diskcache`)."""
    from .diskcache import key as cache_key, read as cache_read, write as cache_write

    key = cache_key("vhacd", mesh_hash(mesh), sorted(vhacd_args.items()))
    if key in _DECOMP_MEMO:
        return _DECOMP_MEMO[key]
    hit = cache_read("vhacd", key)
    parts: list[tuple[np.ndarray, np.ndarray]] = []
    if hit is not None:
        parts = [(hit[f"v{i}"], hit[f"f{i}"]) for i in range(int(hit["n"]))]
    else:
        from trimesh.decomposition import convex_decomposition as _vhacd

        out = _vhacd(mesh, **vhacd_args)
        out = out if isinstance(out, list) else [out]
        for d in out:
            v, f = (d["vertices"], d["faces"]) if isinstance(d, dict) else (d.vertices, d.faces)
            parts.append((np.asarray(v, dtype=float), np.asarray(f, dtype=np.int64)))
        arrays = {f"v{i}": v for i, (v, _) in enumerate(parts)} | {f"f{i}": f for i, (_, f) in enumerate(parts)}
        cache_write("vhacd", key, n=np.int64(len(parts)), **arrays)
    _DECOMP_MEMO[key] = parts
    return parts


def interior_occupancy(mesh, lo: np.ndarray, pitch: float, shape) -> np.ndarray:
    """(nx, ny, nz) bool: is the grid node ``lo + pitch * (i, j, k)`` inside the closed
    ``mesh``?  One ray cast along +z per column, parity of the crossings below each node."""
    shape = tuple(int(s) for s in shape)
    xs = lo[0] + pitch * np.arange(shape[0])
    ys = lo[1] + pitch * np.arange(shape[1])
    zs = lo[2] + pitch * np.arange(shape[2])
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    # a tiny irrational offset keeps the rays off edges and vertices of axis-aligned meshes
    ox = gx.ravel() + pitch * 1.234567e-3
    oy = gy.ravel() + pitch * 2.345678e-3
    origins = np.c_[ox, oy, np.full(ox.size, mesh.bounds[0][2] - 1.0)]
    dirs = np.tile([0.0, 0.0, 1.0], (ox.size, 1))
    locs, ray_idx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    occ = np.zeros(shape, dtype=bool)
    order = np.argsort(ray_idx, kind="stable")
    ray_idx, hz = ray_idx[order], locs[order, 2]
    bounds = np.searchsorted(ray_idx, np.arange(ox.size + 1))
    for r in np.nonzero(np.diff(bounds))[0]:
        h = np.sort(hz[bounds[r] : bounds[r + 1]])
        if h.size < 2:
            continue
        below = np.searchsorted(h, zs)  # crossings below each node
        occ.flat[r * shape[2] : (r + 1) * shape[2]] = (below % 2) == 1
    return occ


class InteriorGrid:
    """Occupancy of a closed mesh's interior on a regular grid (:func:`interior_occupancy`)."""

    def __init__(self, mesh, pitch: float = GRID_PITCH_M):
        lo, hi = mesh.bounds
        self.lo = lo - pitch
        shape = np.ceil((hi - lo + 2 * pitch) / pitch).astype(int) + 1
        self.pitch = pitch
        self.occ = interior_occupancy(mesh, self.lo, pitch, shape)

    def contains(self, pts: np.ndarray) -> np.ndarray:
        ijk = np.round((pts - self.lo) / self.pitch).astype(int)
        ok = np.all((ijk >= 0) & (ijk < np.array(self.occ.shape)), axis=1)
        out = np.zeros(len(pts), dtype=bool)
        i = ijk[ok]
        out[ok] = self.occ[i[:, 0], i[:, 1], i[:, 2]]
        return out


_NO_GRID = np.zeros((0, 0, 0))  # (no outer grid, for kernels.sdf_lower_bound)


@dataclass(frozen=True)
class SignedDistance:
    """Signed distance to a mesh on a regular grid (negative inside), trilinear between nodes.

    Built from the interior occupancy (ray parity) by two Euclidean distance transforms;
    a mesh that is not closed is treated as a shell one pitch thick."""

    lo: np.ndarray  # (3,) world position of node (0, 0, 0)
    pitch: float
    values: np.ndarray  # (nx, ny, nz) metres
    pad: float = 0.0  # the grid reaches at least this far beyond the mesh's bounds
    #: (nx, ny, nz) distance from each node to the nearest node of a cell the mesh occupies
    #: (interior or surface); what :meth:`lower_bound` reads.  None: ``values`` stand in
    outer: np.ndarray | None = None

    @classmethod
    def from_mesh(cls, mesh, pitch: float = SDF_PITCH_M, pad: float = SDF_PAD_M) -> "SignedDistance":
        return _sdf_cached(mesh_hash(mesh), mesh, float(pitch), float(pad))

    @cached_property
    def _strides(self) -> np.ndarray:
        """Flat-index steps of the grid's three axes (C order)."""
        _, ny, nz = self.values.shape
        return np.array([ny * nz, nz, 1])

    @cached_property
    def _corners(self) -> np.ndarray:
        """Flat-index offsets of a cell's 8 corners, in (a, b, e) order."""
        sx, sy, sz = self._strides
        return np.array([a * sx + b * sy + e * sz for a in (0, 1) for b in (0, 1) for e in (0, 1)])

    def lower_bound(self, pts: np.ndarray) -> np.ndarray:
        """(m,) a distance that the true distance from ``pts`` to the mesh is not below: at the
        nearest node, the distance to the nearest occupied cell's node (:attr:`outer`), less
        the distance to that node (distances are 1-Lipschitz) and :data:`SDF_ERROR_PITCHES`
        pitches (a cell's half diagonal, 0.87, and slack for surface cells the samples
        missed); in an occupied cell, the signed value (at most 0) less the same; off the grid,
        the distance to the grid's box plus its padding (the mesh is inside the padding)."""
        from .kernels import sdf_lower_bound

        outer = self.outer if self.outer is not None else _NO_GRID
        return sdf_lower_bound(self.values, outer, np.asarray(self.lo, dtype=float), float(self.pitch), float(self.pad),
                               SDF_ERROR_PITCHES * self.pitch, np.ascontiguousarray(pts, dtype=float).reshape(-1, 3))

    def query(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance (m,), gradient (m, 3)) at ``pts`` (m, 3); outside the grid the distance
        grows with the distance to the grid's box (the gradient points away from it)."""
        from .kernels import sdf_query

        return sdf_query(self.values, self.lo, float(self.pitch), np.ascontiguousarray(pts, dtype=float).reshape(-1, 3))


_SDF_MEMO: dict = {}


def _sdf_cached(key, mesh, pitch, pad) -> SignedDistance:
    """In memory per process, on disk across processes (:mod:`toolkit.diskcache`)."""
    from .diskcache import key as cache_key, read as cache_read, write as cache_write

    k = (key, pitch, pad)
    if k not in _SDF_MEMO:
        if len(_SDF_MEMO) > 16:
            _SDF_MEMO.clear()
        name = cache_key("sdf", key, pitch, pad, SDF_ERROR_PITCHES)
        hit = cache_read("sdf", name)
        if hit is not None:
            sdf = SignedDistance(hit["lo"], float(hit["pitch"]), hit["values"], float(hit["pad"]), hit["outer"])
        else:
            sdf = _build_sdf(mesh, pitch, pad)
            cache_write("sdf", name, lo=sdf.lo, pitch=np.float64(sdf.pitch), values=sdf.values, pad=np.float64(sdf.pad),
                            outer=sdf.outer)
        _SDF_MEMO[k] = sdf
    return _SDF_MEMO[k]


def _build_sdf(mesh, pitch: float, pad: float) -> SignedDistance:
    lo = np.asarray(mesh.bounds[0], float) - pad
    hi = np.asarray(mesh.bounds[1], float) + pad
    shape = np.ceil((hi - lo) / pitch).astype(int) + 1
    import trimesh

    # the cells the surface passes through (dense surface samples, fixed seed)
    n = int(min(2_000_000, max(20_000, mesh.area / pitch**2 * 16)))
    pts = trimesh.sample.sample_surface(mesh, n, seed=0)[0]
    ijk = np.clip(np.round((pts - lo) / pitch).astype(int), 0, shape - 1)
    surface = np.zeros(shape, dtype=bool)
    surface[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    inside = interior_occupancy(mesh, lo, pitch, shape) if mesh.is_watertight else None
    if inside is None or not inside.any():
        inside = surface  # a shell
    out_d = ndimage.distance_transform_edt(~inside, sampling=pitch)
    in_d = ndimage.distance_transform_edt(inside, sampling=pitch)
    # node-to-node distances put the surface half a pitch from the cells on either side
    values = np.where(inside, -(in_d - 0.5 * pitch), out_d - 0.5 * pitch)
    # the certificate's distance: to the nearest cell the object occupies, surface cells
    # included (a wall thinner than a pitch can leave no node inside by ray parity)
    outer = ndimage.distance_transform_edt(~(inside | surface), sampling=pitch)
    return SignedDistance(lo, pitch, values, pad, outer)
