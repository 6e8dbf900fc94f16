"""Point clouds: validation, normal estimation (least-squares plane fit), outward orientation.

Pure numpy + open3d; no simulator.  Shapes: points ``(n, 3)`` float64 metres,
normals ``(n, 3)`` unit vectors pointing out of the object.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .errors import CloudError

# Named tolerances, in one place.
FLAT_STD_M = 1e-4  # a cloud whose smallest principal std is below this is flat
MIN_POINTS = 50


@dataclass(frozen=True)
class Cloud:
    """An object surface as points with outward unit normals (world frame)."""

    points: np.ndarray  # (n, 3)
    normals: np.ndarray  # (n, 3)

    def __post_init__(self) -> None:
        assert self.points.shape == self.normals.shape and self.points.shape[1:] == (3,)

    def __len__(self) -> int:
        return int(self.points.shape[0])

    @cached_property
    def barycenter(self) -> np.ndarray:
        return self.points.mean(axis=0)

    @cached_property
    def radius(self) -> float:
        """Largest distance of a point from the barycenter (the torque length of Q1)."""
        return float(np.sqrt(((self.points - self.barycenter) ** 2).sum(axis=1).max()))


def check_points(points: np.ndarray, where: str) -> np.ndarray:
    """Validate an (n,3) cloud; raises CloudError naming ``where``."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise CloudError(f"{where}: expected points of shape (n, 3), got {pts.shape}")
    if pts.shape[0] == 0:
        raise CloudError(f"{where}: the point cloud is empty")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise CloudError(f"{where}: {int(bad.sum())} of {len(pts)} points are NaN or infinite")
    if pts.shape[0] < MIN_POINTS:
        raise CloudError(f"{where}: only {pts.shape[0]} points; at least {MIN_POINTS} are needed")
    std = np.sqrt(np.clip(np.linalg.eigvalsh(np.cov(pts.T)), 0, None))
    if std[1] < FLAT_STD_M:
        raise CloudError(f"{where}: the points are collinear (or all equal); a surface is needed")
    if std[0] < FLAT_STD_M:
        raise CloudError(f"{where}: the points are flat (all in one plane); a 3-D object surface is needed")
    return pts


_o3d = None


def open3d():
    """Import open3d, loading the libusb it links against first (see shared/FACTS.md)."""
    global _o3d
    if _o3d is None:
        try:
            import libusb_package

            ctypes.CDLL(libusb_package.get_library_path(), mode=ctypes.RTLD_GLOBAL)
        except Exception:  # a system libusb may be present; let open3d try
            pass
        import open3d as o3d

        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        _o3d = o3d
    return _o3d


def estimate_normals(
    points: np.ndarray,
    k: int = 12,
    reference_normals: np.ndarray | None = None,
    viewpoint: np.ndarray | None = None,
    radius_m: float | None = None,
    with_variation: bool = False,
):
    """Least-squares plane-fit normals over the ``k`` nearest neighbours (open3d), oriented outward;
    with ``radius_m``, over the neighbours within that radius instead (:func:`radius_normals`), and
    with ``with_variation`` that fit's surface variation too: returns (normals, variation), the
    variation None for the k-NN fit.

    Orientation, in order of preference:
    ``reference_normals`` (n,3): flip each normal to agree with it (mesh face normals);
    ``viewpoint`` (3,), or (n, 3) per point for fused views: flip towards the sensor that saw the
    point (a scan sees only outward faces);
    otherwise away from the barycenter, then made consistent over the k-NN graph
    (open3d's tangent-plane propagation) so concave parts are not flipped wholesale.
    """
    o3d = open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    variation = None
    if radius_m is not None and radius_m > 0:
        n, variation = radius_normals(points, radius_m)
    else:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=int(k)))
        n = np.asarray(pc.normals)
    n = orient_normals(points, n, reference_normals, viewpoint)
    if reference_normals is None and viewpoint is None:
        pc.normals = o3d.utility.Vector3dVector(n)
        try:
            pc.orient_normals_consistent_tangent_plane(int(k))
            n2 = np.asarray(pc.normals)
            # keep the global sense "outward" chosen above
            if ((n2 * n).sum(axis=1) < 0).mean() > 0.5:
                n2 = -n2
            n = n2
        except RuntimeError:
            pass
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    norm[norm == 0] = 1.0
    return (n / norm, variation) if with_variation else n / norm


def radius_normals(points: np.ndarray, radius_m: float, max_nn: int = 150) -> tuple[np.ndarray, np.ndarray]:
    """Plane-fit normals over the neighbours within ``radius_m`` (at most ``max_nn``; open3d's
    covariances) and their surface variation
    ``l0 / (l0 + l1 + l2)`` (the covariance's least
    eigenvalue over its trace: 0 on a plane, about 1/3 where the neighbourhood has no plane --
    an edge, a corner, or noise as wide as the radius).  Unoriented (orient with
    :func:`orient_normals`)."""
    o3d = open3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.estimate_covariances(o3d.geometry.KDTreeSearchParamHybrid(radius=float(radius_m), max_nn=int(max_nn)))
    cov = np.asarray(pc.covariances)
    w, v = np.linalg.eigh(cov)  # ascending eigenvalues, batched
    trace = w.sum(axis=1)
    variation = np.where(trace > 0, w[:, 0] / np.where(trace > 0, trace, 1.0), 1.0 / 3.0)
    return v[:, :, 0], variation


def orient_normals(points: np.ndarray, normals: np.ndarray, reference_normals=None, viewpoint=None) -> np.ndarray:
    """Flip each normal to agree with ``reference_normals``, else towards ``viewpoint``, else
    away from the barycenter (as :func:`estimate_normals`, without its graph propagation)."""
    if reference_normals is not None:
        sign = np.sign((normals * reference_normals).sum(axis=1))
    elif viewpoint is not None:
        sign = np.sign(((np.asarray(viewpoint) - points) * normals).sum(axis=1))
    else:
        sign = np.sign(((points - points.mean(axis=0)) * normals).sum(axis=1))
    sign[sign == 0] = 1.0
    n = normals * sign[:, None]
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def near_mesh_creases(mesh, points: np.ndarray, radius_m: float, max_angle_deg: float) -> np.ndarray:
    """(n,) bool: True where a point lies within ``radius_m`` of an edge of ``mesh`` whose two
    faces' normals differ by more than ``max_angle_deg`` (a crease; a smooth surface's fine
    tessellation has none).  A fingertip of that radius there rests on both faces."""
    from scipy.spatial import cKDTree

    near = np.zeros(len(points), dtype=bool)
    if radius_m <= 0 or len(mesh.face_adjacency) == 0:
        return near
    sharp = mesh.face_adjacency_angles > np.radians(max_angle_deg)
    if not sharp.any():
        return near
    seg = mesh.vertices[mesh.face_adjacency_edges[sharp]]  # (e, 2, 3)
    # the creases as dense points (spacing a tenth of the radius), then a range query per point
    step = 0.1 * radius_m
    lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    counts = np.maximum(1, np.ceil(lengths / step).astype(int)) + 1
    which = np.repeat(np.arange(len(seg)), counts)
    t = (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)) / np.repeat(counts - 1, counts)
    samples = seg[which, 0] + t[:, None] * (seg[which, 1] - seg[which, 0])
    d, _ = cKDTree(samples).query(points, distance_upper_bound=radius_m + 0.5 * step)
    return np.isfinite(d)


def mirror_complete(
    points: np.ndarray, normals: np.ndarray, viewpoint: np.ndarray, bin_m: float = 0.005, widest: float = 0.99,
    sources: bool = False,
):
    """Complete a single-view cloud by symmetry (after Bohg et al., "Mind the gap", ICRA 2011).

    The hidden side of most household objects mirrors the visible one about a vertical plane
    facing the sensor, through the object's widest section across the view (the silhouette of
    a convex object).  The visible points are binned by depth along the horizontal viewing
    direction (``bin_m``); the plane goes through the deepest bin whose width across the view
    is at least ``widest`` of the largest width (a sphere: its equator; a box seen from above:
    the back edge of its top face).  Points in front of the plane are mirrored behind it, normals
    with them.  Returns the visible and mirrored points together (and normals; with ``sources``
    also the index of the visible point each returned point is or mirrors)."""
    c = points.mean(axis=0)
    v = c - np.asarray(viewpoint, float)
    v[2] = 0.0
    nv = np.linalg.norm(v)
    if nv < 1e-9:  # looking straight down: nothing to mirror horizontally
        return (points, normals, np.arange(len(points))) if sources else (points, normals)
    v /= nv
    u = np.array([-v[1], v[0], 0.0])
    depth, lateral = points @ v, points @ u
    b = np.floor((depth - depth.min()) / bin_m).astype(np.int64)
    nb = int(b.max()) + 1
    lo = np.full(nb, np.inf)
    hi = np.full(nb, -np.inf)
    np.minimum.at(lo, b, lateral)
    np.maximum.at(hi, b, lateral)
    width = np.where(np.isfinite(lo), hi - lo, 0.0)
    k = int(np.flatnonzero(width >= widest * width.max()).max())
    s0 = depth.min() + (k + 0.5) * bin_m
    front = depth < s0
    mp = points[front] + 2.0 * (s0 - depth[front])[:, None] * v
    mn = normals[front] - 2.0 * (normals[front] @ v)[:, None] * v
    if sources:
        return np.vstack([points, mp]), np.vstack([normals, mn]), np.concatenate([np.arange(len(points)), np.flatnonzero(front)])
    return np.vstack([points, mp]), np.vstack([normals, mn])
